"""``airpulse bench sim-speed``: how fast a simulated flight runs on simulated time.

Flies ``airpulse sim --speed max`` (docs/simulation.md, "Time": strict lockstep,
as fast as the graph answers) for ``--duration`` seconds of sim time in both
process models and prints the achieved speed (sim seconds flown per wall
second, from the director's own line) side by side with the plant alone: the
simulated board's firmware and plant (:class:`~airpulse_bridge.sim.firmware.SimFirmware`)
stepped in lockstep by an in-process host that answers every IMU sample at
once, measured in the same run: the ceiling the graph's message passing is
compared to. Targets (issue 15, a 2-core machine): a 20 s flight in <= 8 s of
wall time per process (>= 2.5x), <= 5 s composed (>= 4x). The flights are the
default ``airpulse sim`` (recorder and live view on). A second table gives
the CPU time [ms] per IMU frame of every process over the armed flight (all
its threads, ``/proc/PID/task/*/schedstat``): where the lockstep frame's time
goes, the main thread (a node's executor: callbacks, rclpy's take and publish)
beside the whole process (with the middleware's threads). The machine's load
average is printed with the table: the benchmark shares the CPU with it.

The ``relay floor`` rows fly the same graph with the flight nodes replaced by
relays that do no work (:mod:`airpulse_bringup.benches.relay_floor`: the same
processes, topics, message types, QoS, executors, timers and ``/clock``, a
pre-built message published on each output as soon as the input arrives): the
speed the topology itself allows on rclpy and the middleware, measured in the
same run. A target above its floor row is out of reach of the node code.
``--no-observers`` flies every row without the recorder and the live view (the
bare control loop).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS = {'per-process': 2.5, 'composed': 4.0}
IMU_RATE_HZ = 100.0      # config/sim.yaml: one lockstep frame per IMU period


def plant_alone(duration: float) -> tuple[float, float]:
    """(wall s, speed) of the firmware + plant over ``duration`` s in lockstep, a host answering at once."""
    from airpulse_bridge.link import protocol as proto
    from airpulse_bridge.sim.firmware import FirmwareConfig, SimFirmware

    fw = SimFirmware(config=FirmwareConfig(lockstep=True, sim_clock=True, launch_delay=0.5))
    enc = proto.Encoder()
    dec = proto.Decoder()
    fw.engage_lockstep(1)
    n = int(round(duration * 100))
    t0 = time.perf_counter()
    for k in range(n):
        if k % 20 == 0:
            fw.receive(enc.encode(proto.Heartbeat(sender=proto.SENDER_HOST, armed=True)))
        dec.feed(fw.advance(0.01))
        y = 0.785 * math.sin(2 * math.pi * 3.25 * k * 0.01)
        fw.receive(enc.encode(proto.ServoCmd(sequence=k, armed=True,
                                             pulse_us=(int(1400 + 896 * y), int(1600 - 896 * y)))))
    wall = time.perf_counter() - t0
    return wall, fw.physics_time / wall


def fly(duration: float, composed: bool, domain_id: int, workdir: Path, relay_floor: bool = False,
        observers: bool = True) -> dict:
    """One ``airpulse sim --speed max`` (recording, live view on: the default flight; ``observers``
    False: neither), of the real flight nodes or (``relay_floor``) their relays: its flight wall
    time [s], achieved speed, whole-run wall time [s] and the CPU [ms] per IMU frame of each process
    over the armed flight (``cpu``: {process: (all threads, main thread) ms}; ``airpulse`` is the
    director, composed the host)."""
    from airpulse_bringup.benches.latency import node_processes, thread_cpu_ns
    from airpulse_bringup.flight.graph import NODES

    exe = str(Path(sys.executable).parent / 'airpulse')
    bag = workdir / (('composed' if composed else 'process') + ('-relay' if relay_floor else ''))
    cmd = [exe, 'sim', '--speed', 'max', '--duration', str(duration), '--no-report', '--bag', str(bag),
           '--domain-id', str(domain_id)] + (['--composed'] if composed else []) \
        + (['--relay-floor'] if relay_floor else []) + ([] if observers else ['--no-record', '--no-live'])
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=workdir)
    lines: list[str] = []
    snapshots: list[dict[str, dict[str, int]]] = []
    pids: dict[str, int] = {}
    try:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith(('armed (', 'disarmed after')):
                if not pids:
                    pids = node_processes(f'{bag}.logs', tuple(NODES)) | {'airpulse': proc.pid}
                snapshots.append({k: thread_cpu_ns(v) for k, v in pids.items()})
        proc.wait(timeout=300 + 10 * duration)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    total = time.monotonic() - t0
    out = ''.join(lines)
    m = re.search(r'achieved speed ([0-9.]+)x real time \(([0-9.]+) s of sim time in ([0-9.]+) s', out)
    if proc.returncode != 0 or not m:
        raise RuntimeError(f'airpulse sim exited {proc.returncode}:\n{out[-2000:]}')
    frames = float(m.group(2)) * IMU_RATE_HZ
    cpu = {}
    if len(snapshots) == 2:
        a, b = snapshots
        for k, pid in pids.items():
            if str(pid) not in a[k] or str(pid) not in b[k]:
                continue
            # a thread started in between counts in full, one ended in between is not seen
            whole = sum(ns - a[k].get(t, 0) for t, ns in b[k].items()) / 1e6 / frames
            main = (b[k].get(str(pid), 0) - a[k].get(str(pid), 0)) / 1e6 / frames
            cpu[k] = (whole, main)
    return {'wall': float(m.group(3)), 'speed': float(m.group(1)), 'total': total, 'cpu': cpu}


RUNS = (  # (label, composed, relay floor)
    ('per-process', False, False),
    ('per-process, relay floor', False, True),
    ('composed', True, False),
    ('composed, relay floor', True, True),
)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog='airpulse bench sim-speed', description=__doc__.splitlines()[0])
    p.add_argument('--duration', type=float, default=20.0, help='sim seconds per flight (20)')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID of the flights (default: random)')
    p.add_argument('--no-floor', action='store_true', help='skip the relay floor rows')
    p.add_argument('--no-observers', action='store_true',
                   help='fly without the recorder and the live view (the bare control loop)')
    p.add_argument('--models', choices=('both', 'per-process', 'composed'), default='both',
                   help='process models to fly (both)')
    args = p.parse_args(argv)
    from airpulse_bringup.flight.graph import pick_domain_id

    domain = args.domain_id if args.domain_id is not None else pick_domain_id()
    load0 = os.getloadavg()[0]
    rows = []
    wall, speed = plant_alone(args.duration)
    rows.append(('plant alone (firmware + plant, lockstep)', wall, speed, None, None))
    runs = [r for r in RUNS if not (args.no_floor and r[2])
            and args.models in ('both', 'composed' if r[1] else 'per-process')]
    cpu: dict[str, dict[str, tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory(prefix='airpulse-sim-speed-') as tmp:
        for name, composed, relay in runs:
            run = fly(args.duration, composed, domain, Path(tmp), relay_floor=relay,
                      observers=not args.no_observers)
            target = TARGETS['composed' if composed else 'per-process']
            rows.append((f'airpulse sim --speed max, {name}', run['wall'], run['speed'], run['total'],
                         target))
            cpu[name] = run['cpu']
    observers = 'no recorder, no live view' if args.no_observers else 'recorder and live view on'
    print(f'{args.duration:g} s of sim time per run ({observers}); load average {load0:.2f} '
          f'at the start, {os.getloadavg()[0]:.2f} at the end, {os.cpu_count()} CPUs')
    print(f'{"run":<56} {"flight wall [s]":>15} {"speed [x]":>10} {"whole run [s]":>14} {"target":>14}')
    for name, wall, speed, total, target in rows:
        tgt = '' if target is None else f'>= {target:g}x ({args.duration / target:.0f} s)'
        whole = '' if total is None else f'{total:.1f}'
        print(f'{name:<56} {wall:>15.2f} {speed:>10.2f} {whole:>14} {tgt:>14}')
    plant_ms = rows[0][1] * 1e3 / (args.duration * IMU_RATE_HZ)
    print(f'\nCPU per IMU frame over the armed flight [ms], main thread / whole process '
          f'(plant alone: {plant_ms:.3f})')
    names = list(dict.fromkeys(k for c in cpu.values() for k in c))
    width = max(16, *(len(m) for m in cpu)) if cpu else 16
    print(f'{"process":<40} ' + ' '.join(f'{m:>{width}}' for m in cpu))
    for k in names + ['total']:
        label = {'airpulse': 'airpulse (director; composed: the host)'}.get(k, k)
        cells = []
        for c in cpu.values():
            if k == 'total':
                v = (sum(x[0] for x in c.values()), sum(x[1] for x in c.values())) if c else None
            else:
                v = c.get(k)
            cells.append('' if v is None else f'{v[1]:.3f} / {v[0]:.3f}')
        print(f'{label:<40} ' + ' '.join(f'{x:>{width}}' for x in cells))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
