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
(overtaken by a later frame). Frames the simulated board never sent (its clock
holds while its process is not scheduled) are not loss; they are counted apart.

Targets (issue 10): composed p99 <= 2 ms at 1 kHz with no loss; one process per
node p99 <= 10 ms at 100 Hz.
"""

from __future__ import annotations

import argparse
import tempfile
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


def measure(composed: bool, imu_rate: int, cpg_mode: str, duration: float, work: Path) -> dict:
    from airpulse_bringup.flight.director import fly_graph

    log = work / f'latency-{"composed" if composed else "process"}-{imu_rate}-{cpg_mode}.csv'
    args = argparse.Namespace(
        duration=duration, channel='offset', profile=None, bag=work / f'bag-{log.stem}',
        no_record=True, no_report=True, report_dir=None, composed=composed, domain_id=None,
        params_file=[], set=['sim_board.lockstep=false',  # a free-running board, as the real one
                             f'sim_board.imu_rate_hz={imu_rate}', f'board_bridge.latency_log={log}',
                             f'star_cpg.mode={cpg_mode}', f'star_cpg.servo_rate_hz={imu_rate}',
                             f'estimator.constant_dt={1.0 / imu_rate}'])
    code = fly_graph(args, simulated=True, port=None)
    if code != 0 or not log.is_file():
        return {'error': f'flight exited {code}'}
    data = np.loadtxt(log, delimiter=',', ndmin=2)
    if data.size == 0 or not (data[:, 2] >= 0).any():
        return {'error': 'no IMU frame reached a SERVO_CMD'}
    matched = data[data[:, 2] >= 0]
    arrival, sent = matched[:, 1], matched[:, 2]
    # lost: frames that arrived at the bridge within the matched window and never got a SERVO_CMD
    lost = data[(data[:, 2] < 0) & (data[:, 1] >= arrival.min()) & (data[:, 1] <= arrival.max())]
    lat_ms = (sent - arrival) / 1e6
    sent_stamps = np.sort(np.r_[matched[:, 0], lost[:, 0]])
    return {
        'n': len(matched),
        'p50': float(np.percentile(lat_ms, 50)),
        'p99': float(np.percentile(lat_ms, 99)),
        'max': float(lat_ms.max()),
        'loss': len(lost) / (len(lost) + len(matched)),
        # frames the board never sent: the simulated board's clock held while it was not scheduled
        'gaps': int(np.clip(np.round(np.diff(sent_stamps) * imu_rate / 1e9) - 1, 0, None).sum()),
    }


def machine_baseline(seconds: float = 5.0, period: float = 1e-3) -> dict:
    """The floor under every row: how late a bare Python loop wakes from a 1 ms sleep
    (no ROS, no DDS, nothing else running). Scheduling stalls of the machine show here."""
    import time

    late = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t = time.monotonic()
        time.sleep(period)
        late.append(time.monotonic() - t - period)
    ms = np.array(late) * 1e3
    return {'n': len(ms), 'p50': float(np.percentile(ms, 50)), 'p99': float(np.percentile(ms, 99)),
            'max': float(ms.max())}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog='airpulse bench latency', description=__doc__.splitlines()[0])
    p.add_argument('--duration', type=float, default=8.0, help='armed seconds per case (8)')
    p.add_argument('--cases', default='all', help='comma-separated case indices (default all)')
    args = p.parse_args(argv)
    cases = CASES if args.cases == 'all' else [CASES[int(i)] for i in args.cases.split(',')]
    from rich.console import Console
    from rich.table import Table

    baseline = machine_baseline()
    results = []
    with tempfile.TemporaryDirectory(prefix='airpulse-latency-') as tmp:
        for model, rate, mode in cases:
            r = measure(model == 'composed', rate, mode, args.duration, Path(tmp))
            results.append((model, rate, mode, r))
    table = Table(title='IMU arrival -> SERVO_CMD sent, at board_bridge')
    for col in ('process model', 'IMU rate', 'CPG mode', 'frames', 'p50 ms', 'p99 ms', 'max ms', 'loss',
                'not sent', 'target'):
        table.add_column(col)
    for model, rate, mode, r in results:
        target = ''
        if mode == 'slaved' and model == 'composed' and rate == 1000:
            target = 'p99 <= 2 ms, no loss'
        elif mode == 'slaved' and model == 'process' and rate == 100:
            target = 'p99 <= 10 ms'
        if 'error' in r:
            table.add_row(model, f'{rate} Hz', mode, '-', '-', '-', '-', '-', '-', r['error'])
        else:
            table.add_row(model, f'{rate} Hz', mode, str(r['n']), f'{r["p50"]:.2f}', f'{r["p99"]:.2f}',
                          f'{r["max"]:.2f}', f'{100 * r["loss"]:.2f} %', str(r['gaps']), target)
    table.add_row('baseline', '1 ms sleep', '-', str(baseline['n']), f'{baseline["p50"]:.2f}',
                  f'{baseline["p99"]:.2f}', f'{baseline["max"]:.2f}', '-', '-',
                  'wake-up lateness of a bare Python loop: the floor')
    Console(width=150).print(table)
    return 0
