"""``airpulse bench latency``: IMU-in to SERVO_CMD-out latency of the whole graph.

For each IMU frame, the time from its arrival at ``board_bridge`` to the first
SERVO_CMD reflecting it leaving ``board_bridge``: the IMU stamp is carried
through ``attitude`` -> ``control/modulation`` -> ``servo/command``
(``source_stamp``) and the bridge logs ``imu_stamp_ns,arrival_ns,sent_ns``
(parameter ``latency_log``). Reported per process model (one process per node
vs composed on the EventsExecutor), IMU rate (100 Hz, 1 kHz) and CPG mode
(``slaved``: one servo step per modulation; ``timer``: own 100 Hz/1 kHz timer,
which adds up to one servo period of waiting), with message loss = IMU frames
that arrived at the bridge in the armed window and never produced a SERVO_CMD
(overtaken by a later frame). The armed window runs from the first to the last
frame whose SERVO_CMD was armed (the bridge's latency log says so per frame); the
last column gives p99 and loss over the whole run as well, from the first commanded
frame of the disarmed start-up (the graph still forming: discovery, the identity
gates learning the publishers, the controller's failsafe until fresh estimates).
Frames the simulated board never sent (its clock holds while its process is not
scheduled) are not loss; they are counted apart.

Every case runs twice: with the flight nodes' real-time scheduling (their ``realtime``
sections: SCHED_FIFO, locked memory, frozen GC; airpulse_ros/realtime.py) and without
(``--no-realtime``). The floor rows are a bare Python loop's wake-up lateness from a
1 ms sleep, under normal scheduling and under SCHED_FIFO. The second table is the
CPU each node process spends per IMU frame in the armed window (all its threads:
callbacks, rclpy and the middleware; ``/proc/PID/task/*/schedstat``), the composed
model's host process as a whole. ``--json FILE`` writes the latency table, one
object per row. ``--relay-floor`` runs each case a second time with the flight nodes replaced by
relays that do no work (:mod:`airpulse_bringup.benches.relay_floor`: the same processes, topics,
QoS, executors and timers): the latency and CPU the topology itself costs on rclpy and the
middleware, in the same run.

Targets (README, "Benchmarks"): per process p99 <= 3 ms at 100 Hz with no loss and at
1 kHz with loss <= 0.1 %; composed p99 <= 2 ms with no loss at both rates; each
within 4x the floor row of the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

CASES = [  # (process model, imu rate, cpg mode)
    ('process', 100, 'slaved'),
    ('composed', 100, 'slaved'),
    ('process', 1000, 'slaved'),
    ('composed', 1000, 'slaved'),
    ('process', 100, 'timer'),
    ('composed', 1000, 'timer'),
]
TARGETS = {  # (model, rate) of the slaved cases -> (p99 ms, loss %)
    ('process', 100): (3.0, 0.0), ('composed', 100): (2.0, 0.0),
    ('process', 1000): (3.0, 0.1), ('composed', 1000): (2.0, 0.0),
}
FLOOR_PRIORITY = 48   # the bridge reader's default: the floor of the highest thread of the chain
RELAY_SUFFIX = ', relay floor'   # a case flown on the relay floor (airpulse_bringup.benches.relay_floor)
NODE_COLUMNS = ('sim_board', 'board_bridge', 'estimator', 'attitude_controller', 'star_cpg')


def thread_cpu_ns(pid: int) -> dict[str, int]:
    """{thread id: CPU time [ns]} of process ``pid`` (``/proc/PID/task/*/schedstat``); empty if gone."""
    out = {}
    try:
        tids = os.listdir(f'/proc/{pid}/task')
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f'/proc/{pid}/task/{tid}/schedstat') as f:
                out[tid] = int(f.read().split()[0])
        except (OSError, ValueError, IndexError):
            continue
    return out


def process_cpu_ns(pid: int) -> tuple[int, int]:
    """(every thread, the main thread) CPU time [ns] of process ``pid`` from
    ``/proc/PID/task/*/schedstat``; zeros for a process that is gone."""
    threads = thread_cpu_ns(pid)
    return sum(threads.values()), threads.get(str(pid), 0)


def node_processes(marker: str, names: tuple[str, ...] = NODE_COLUMNS) -> dict[str, int]:
    """{node name: pid} of the node processes (``names``) with ``marker`` on their command line."""
    found = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/cmdline', 'rb') as f:
                argv = f.read().decode(errors='replace').split('\0')
        except OSError:
            continue
        if not any(marker in a for a in argv):
            continue
        executables = [Path(a).name for a in argv[:4]]   # a relay: python -m MODULE EXE
        for name in names:
            if name in executables:
                found[name] = int(entry)
    return found


class CpuSampler:
    """CPU time [ns] of the run's node processes (or of this process), sampled every ``period``:
    ``/proc/PID/task/*/schedstat`` summed over every thread, and of the main thread alone (in a
    node process the executor: the callbacks with rclpy's take and publish), keyed by node name."""

    def __init__(self, marker: str, composed: bool, period: float = 0.2):
        self.marker = marker          # a path every node process of the run has on its command line
        self.composed = composed
        self.period = period
        self.samples: list[tuple[int, dict[str, int]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='cpu sampler', daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5)

    def _processes(self) -> dict[str, int]:
        return node_processes(self.marker)

    def _run(self) -> None:
        pids: dict[str, int] = {}
        while not self._stop.is_set():
            if self.composed:
                pids = {'composed host': os.getpid()} | {k: v for k, v in self._processes().items()
                                                          if k == 'sim_board'}
            elif len(pids) < len(NODE_COLUMNS):
                pids = self._processes()
            self.samples.append((time.monotonic_ns(), {k: process_cpu_ns(v) for k, v in pids.items()}))
            self._stop.wait(self.period)

    def per_frame_ms(self, arrivals: np.ndarray, settle_ns: int = 1_000_000_000) -> dict[str, list[float]]:
        """CPU ms per IMU frame of each process (whole, main thread) between two samples inside
        the armed window, after a settling time of ``settle_ns`` (at most a quarter of the window,
        so a short run still has a split)."""
        first, t1 = int(arrivals.min()), int(arrivals.max())
        t0 = first + min(settle_ns, (t1 - first) // 4)
        inside = [(t, cpu) for t, cpu in self.samples if t0 <= t <= t1]
        if len(inside) < 2:
            return {}
        (ta, a), (tb, b) = inside[0], inside[-1]
        frames = int(((arrivals >= ta) & (arrivals <= tb)).sum())
        if frames == 0:
            return {}
        return {k: [(b[k][i] - a[k][i]) / 1e6 / frames for i in (0, 1)]
                for k in b if k in a and b[k][0] >= a[k][0] > 0}


def measure(composed: bool, imu_rate: int, cpg_mode: str, realtime: bool, duration: float,
            work: Path, domain_id: int | None = None, sets: tuple[str, ...] = (),
            relay_floor: bool = False) -> dict:
    from airpulse_bringup.flight.commands import fly_graph
    from airpulse_bringup.flight.options import sim_parser

    model = 'composed' if composed else 'process'
    stem = f'latency-{model}-{imu_rate}-{cpg_mode}-{"rt" if realtime else "normal"}' + (
        '-relay' if relay_floor else '')
    log = work / f'{stem}.csv'
    bag = work / f'bag-{stem}'
    argv = ['--duration', str(duration), '--bag', str(bag), '--no-record', '--no-report', '--no-live',
            *(['--composed'] if composed else []), *(['--no-realtime'] if not realtime else []),
            *(['--relay-floor'] if relay_floor else []),
            *(['--domain-id', str(domain_id)] if domain_id is not None else [])]
    for item in ('sim_board.lockstep=false',  # a free-running board, as the real one
                 # on the wall clock, as the real board's graph (no /clock, no use_sim_time)
                 'sim_board.publish_clock=false', 'board_bridge.use_sim_time=false',
                 'estimator.use_sim_time=false', 'attitude_controller.use_sim_time=false',
                 'star_cpg.use_sim_time=false', 'recorder.use_sim_time=false',
                 f'sim_board.imu_rate_hz={imu_rate}', f'board_bridge.latency_log={log}',
                 f'star_cpg.mode={cpg_mode}', f'star_cpg.servo_rate_hz={imu_rate}',
                 f'estimator.constant_dt={1.0 / imu_rate}',
                 # one IMU frame on the link per sample, as the real board sends them (the
                 # simulator's default 2 ms chunk sends a 1 kHz stream in pairs: the second of
                 # each pair would wait behind the first)
                 f'sim_board.chunk_ms={min(2.0, max(1.0, 1000.0 / imu_rate)):g}', *sets):
        argv += ['--set', item]
    args = sim_parser().parse_args(argv)   # every option of airpulse sim at its default otherwise
    with CpuSampler(f'{bag}.logs', composed) as sampler:
        code = fly_graph(args, simulated=True, port=None)
    if code != 0 or not log.is_file():
        return {'error': f'flight exited {code}'}
    data = np.loadtxt(log, delimiter=',', ndmin=2)
    if data.size == 0 or not (data[:, 2] >= 0).any():
        return {'error': 'no IMU frame reached a SERVO_CMD'}
    flight = _window_figures(data, imu_rate, armed_only=True)
    whole = _window_figures(data, imu_rate, armed_only=False)
    if 'error' in flight:
        return flight
    whole.pop('arrivals', None)
    cpu = sampler.per_frame_ms(flight.pop('arrivals'))
    return {**flight, 'whole': whole, 'cpu': cpu, 'realtime': _realtime_in_force(bag) if realtime else False}


def _window_figures(data: np.ndarray, imu_rate: int, armed_only: bool) -> dict:
    """Latency and loss of the frames in one window of the bridge's latency log (rows
    ``imu_stamp_ns,arrival_ns,sent_ns,armed``; ``sent_ns`` -1: overtaken, never commanded).

    ``armed_only``: the flight, from the first to the last frame whose SERVO_CMD was armed;
    else the whole run, from the first to the last commanded frame (the disarmed start-up of the
    graph and its disarmed end included: discovery, the identity gates learning the publishers,
    the controller's failsafe until fresh estimates, the arming itself)."""
    commanded = data[:, 2] >= 0
    if armed_only and data.shape[1] > 3:
        commanded &= data[:, 3] > 0
    if not commanded.any():
        return {'error': 'no IMU frame reached an armed SERVO_CMD' if armed_only
                else 'no IMU frame reached a SERVO_CMD'}
    t0, t1 = data[commanded, 1].min(), data[commanded, 1].max()
    inside = data[(data[:, 1] >= t0) & (data[:, 1] <= t1)]
    matched = inside[inside[:, 2] >= 0]
    # lost: frames that arrived at the bridge within the window and never got a SERVO_CMD
    lost = inside[inside[:, 2] < 0]
    lat_ms = (matched[:, 2] - matched[:, 1]) / 1e6
    sent_stamps = np.sort(inside[:, 0])
    return {
        'n': len(matched),
        'seconds': float((t1 - t0) / 1e9),
        'p50': float(np.percentile(lat_ms, 50)),
        'p99': float(np.percentile(lat_ms, 99)),
        'max': float(lat_ms.max()),
        'loss': len(lost) / len(inside),
        'lost': len(lost),
        # frames the board never sent: the simulated board's clock held while it was not scheduled
        'gaps': int(np.clip(np.round(np.diff(sent_stamps) * imu_rate / 1e9) - 1, 0, None).sum()),
        'arrivals': inside[:, 1],
    }


def _realtime_in_force(bag: Path) -> bool | None:
    """Whether the nodes said SCHED_FIFO is in force (per-process logs); None when unknown
    (the composed model logs to this process)."""
    logs = list(Path(f'{bag}.logs').glob('*.log'))
    text = ''.join(p.read_text(errors='replace') for p in logs)
    if 'running with normal scheduling' in text:
        return False
    return True if 'realtime: SCHED_FIFO' in text else None


def machine_baseline(seconds: float = 5.0, period: float = 1e-3, priority: int | None = None) -> dict:
    """The floor under every row: how late a bare Python loop wakes from a 1 ms sleep (no ROS,
    no DDS); with ``priority``, in a thread of its own under SCHED_FIFO at that priority.
    Scheduling stalls of the machine show here."""
    result: dict = {}

    def loop():
        if priority is not None:
            from airpulse_ros.realtime import set_fifo

            try:
                set_fifo(0, priority)
            except OSError as exc:
                result['error'] = f'SCHED_FIFO not permitted ({exc.strerror})'
                return
        late = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            t = time.monotonic()
            time.sleep(period)
            late.append(time.monotonic() - t - period)
        ms = np.array(late) * 1e3
        result.update(n=len(ms), p50=float(np.percentile(ms, 50)), p99=float(np.percentile(ms, 99)),
                      max=float(ms.max()))

    thread = threading.Thread(target=loop, name='floor')
    thread.start()
    thread.join()
    return result


def _cpu_split(name: str, value: list[float]) -> dict:
    # the composed host's main thread is the flight director's, not an executor
    return {'process': value[0]} if name == 'composed host' else {'executor': value[1], 'process': value[0]}


def _cpu_cell(c: dict, name: str) -> str:
    if name not in c:
        return '-'
    split = _cpu_split(name, c[name])
    return ' / '.join(f'{v:.3f}' for v in (split.get('executor'), split['process']) if v is not None)


def rows_json(results, floors) -> list[dict]:
    rows = []
    for realtime, f in floors:
        rows.append({'model': 'floor: bare 1 ms sleep', 'imu_rate_hz': 1000, 'realtime': realtime,
                     'p50_ms': f.get('p50'), 'p99_ms': f.get('p99'), 'max_ms': f.get('max'),
                     'loss_pct': None, **({'error': f['error']} if 'error' in f else {})})
    for model, rate, mode, realtime, r in results:
        row = {'model': model.removesuffix(RELAY_SUFFIX), 'imu_rate_hz': rate, 'cpg_mode': mode,
               'realtime': realtime, 'relay_floor': model.endswith(RELAY_SUFFIX)}
        if 'error' in r:
            row.update(p50_ms=None, p99_ms=None, max_ms=None, loss_pct=None, error=r['error'])
        else:
            w = r['whole']
            row.update(p50_ms=r['p50'], p99_ms=r['p99'], max_ms=r['max'], loss_pct=100 * r['loss'],
                       frames=r['n'], lost=r['lost'], not_sent=r['gaps'], armed_seconds=r['seconds'],
                       realtime_in_force=r['realtime'],
                       cpu_ms_per_frame={k: _cpu_split(k, v) for k, v in r['cpu'].items()},
                       whole_run=({'error': w['error']} if 'error' in w else
                                  {'p50_ms': w['p50'], 'p99_ms': w['p99'], 'max_ms': w['max'],
                                   'loss_pct': 100 * w['loss'], 'frames': w['n'], 'lost': w['lost'],
                                   'seconds': w['seconds']}))
        rows.append(row)
    return rows


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog='airpulse bench latency', description=__doc__.splitlines()[0])
    p.add_argument('--duration', type=float, default=8.0, help='armed seconds per case (8)')
    p.add_argument('--cases', default='all', help='comma-separated case indices (default all)')
    p.add_argument('--realtime', choices=('both', 'on', 'off'), default='both',
                   help='run each case with and without real-time scheduling (both)')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID of every case (default: a random one per case)')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='one more parameter override for every case (as airpulse sim --set)')
    p.add_argument('--floor-seconds', type=float, default=5.0, help='seconds of each floor row (5)')
    p.add_argument('--relay-floor', action='store_true',
                   help='run each case a second time on the relay floor (airpulse sim --relay-floor: the '
                        'flight nodes replaced by relays that do no work)')
    p.add_argument('--json', type=Path, default=None, metavar='FILE', help='also write the table as JSON')
    args = p.parse_args(argv)
    cases = CASES if args.cases == 'all' else [CASES[int(i)] for i in args.cases.split(',')]
    modes = {'both': (False, True), 'on': (True,), 'off': (False,)}[args.realtime]
    from rich.console import Console
    from rich.table import Table

    load = os.getloadavg()
    fs = args.floor_seconds
    floors = [(False, machine_baseline(fs)), (True, machine_baseline(fs, priority=FLOOR_PRIORITY))]
    results = []
    with tempfile.TemporaryDirectory(prefix='airpulse-latency-') as tmp:
        for model, rate, mode in cases:
            for relay in (False, True) if args.relay_floor else (False,):
                for realtime in modes:
                    r = measure(model == 'composed', rate, mode, realtime, args.duration, Path(tmp),
                                args.domain_id, tuple(args.set), relay_floor=relay)
                    results.append((f'{model}, relay floor' if relay else model, rate, mode, realtime, r))
    floors.append((True, machine_baseline(fs, priority=FLOOR_PRIORITY)))   # after: the load may have moved
    floors.append((False, machine_baseline(fs)))
    floor_p99 = {}
    for realtime, f in floors:
        if 'p99' in f:
            floor_p99[realtime] = max(floor_p99.get(realtime, 0.0), f['p99'])

    table = Table(title=f'IMU arrival -> SERVO_CMD sent, at board_bridge, in the armed flight (load '
                        f'average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at the start); last column: the '
                        'whole run, disarmed start-up and end included')
    for col in ('process model', 'IMU rate', 'CPG mode', 'scheduling', 'frames', 'p50 ms', 'p99 ms',
                'max ms', 'loss', 'not sent', 'p99 / floor', 'target', 'whole run p99 / loss'):
        table.add_column(col)
    for realtime, f in floors:
        sched = f'SCHED_FIFO {FLOOR_PRIORITY}' if realtime else 'normal'
        if 'error' in f:
            table.add_row('floor', '1 ms sleep', '-', sched, *['-'] * 7, f['error'], '-')
        else:
            table.add_row('floor', '1 ms sleep', '-', sched, str(f['n']), f'{f["p50"]:.2f}',
                          f'{f["p99"]:.2f}', f'{f["max"]:.2f}', '-', '-', '1',
                          'wake-up lateness of a bare Python loop', '-')
    for model, rate, mode, realtime, r in results:
        sched = 'realtime' if realtime else 'normal'
        if realtime and r.get('realtime') is False:
            sched = 'realtime refused'
        target = ''
        if mode == 'slaved' and (model.removesuffix(RELAY_SUFFIX), rate) in TARGETS:
            p99_max, loss_max = TARGETS[model.removesuffix(RELAY_SUFFIX), rate]
            target = f'p99 <= {p99_max:g} ms, loss <= {loss_max:g} %'
            if 'error' not in r:
                ok = r['p99'] <= p99_max and 100 * r['loss'] <= loss_max
                target += ': met' if ok else ': missed'
        if 'error' in r:
            table.add_row(model, f'{rate} Hz', mode, sched, *['-'] * 7, r['error'], '-')
            continue
        floor = floor_p99.get(realtime)
        ratio = f'{r["p99"] / floor:.1f}' if floor else '-'
        w = r['whole']
        whole = w['error'] if 'error' in w else f'{w["p99"]:.2f} ms / {100 * w["loss"]:.2f} %'
        table.add_row(model, f'{rate} Hz', mode, sched, str(r['n']), f'{r["p50"]:.2f}', f'{r["p99"]:.2f}',
                      f'{r["max"]:.2f}', f'{100 * r["loss"]:.2f} %', str(r['gaps']), ratio, target, whole)
    console = Console(width=200)
    console.print(table)

    cpu = Table(title='CPU per IMU frame [ms] in the armed window: executor thread (callbacks with '
                      "rclpy's take and publish) / whole process (with the middleware's threads)")
    columns = ['process model', 'IMU rate', 'CPG mode', 'scheduling', *NODE_COLUMNS, 'composed host']
    for col in columns:
        cpu.add_column(col)
    for model, rate, mode, realtime, r in results:
        if 'error' in r:
            continue
        c = r['cpu']
        cpu.add_row(model, f'{rate} Hz', mode, 'realtime' if realtime else 'normal',
                    *(_cpu_cell(c, k) for k in (*NODE_COLUMNS, 'composed host')))
    console.print(cpu)
    if args.json is not None:
        args.json.write_text(json.dumps(rows_json(results, floors), indent=1) + '\n')
        print(f'table written to {args.json}')
    return 0
