"""``airpulse bench cpg``: timing jitter of ``servo/command`` from ``star_cpg`` at 100 Hz and 1 kHz.

For each case ``star_cpg`` runs as its own process (as ``ros2 run`` starts it), a second process
publishes ``control/modulation`` (armed, nominal rhythm, ``source_stamp`` = its publish time) at the
servo rate, and this process subscribes ``servo/command`` and ``control/modulation`` and stamps
every arrival with the monotonic clock. Reported: the deviation ``|dt - 1/f_servo|`` of the
``servo/command`` inter-arrival times (p50, p99, max), lost commands (sequence gaps), side by side
with the same statistics of the ``control/modulation`` stream that drives it (the reference for
``slaved`` mode, whose steps follow it), and the latency from the modulation's ``source_stamp`` to
the command's arrival (two DDS hops plus the CPG step; includes up to one period of waiting in
``timer`` mode). The graph is isolated: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a private
``ROS_DOMAIN_ID`` (random in 120..230) set here.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CASES = [('slaved', 100.0), ('slaved', 1000.0), ('timer', 100.0), ('timer', 1000.0)]


def _isolate() -> int:
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    if 'AIRPULSE_BENCH_DOMAIN' in os.environ:
        domain = int(os.environ['AIRPULSE_BENCH_DOMAIN'])
    else:
        domain = random.randint(120, 230)
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    return domain


def _publisher(rate_hz: float) -> int:
    """Child process: publish armed nominal modulation at ``rate_hz`` until SIGINT."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from airpulse_msgs.msg import Modulation
    from airpulse_ros import COMMAND_QOS, ns_to_stamp

    rclpy.init()
    node = rclpy.create_node('attitude_controller')   # stands in for it: star_cpg follows no other node
    pub = node.create_publisher(Modulation, 'control/modulation', COMMAND_QOS)

    def tick():
        m = Modulation()
        stamp = ns_to_stamp(node.get_clock().now().nanoseconds)
        m.header.stamp = stamp
        m.source_stamp = stamp
        m.armed = True
        m.amplitude = math.radians(45.0)
        m.frequency = 3.25
        pub.publish(m)

    node.create_timer(1.0 / rate_hz, tick)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _stats(arrivals_ns: list[int], period_s: float) -> dict:
    if len(arrivals_ns) < 3:
        return {'n': len(arrivals_ns)}
    dev_ms = np.abs(np.diff(np.asarray(arrivals_ns, dtype=np.int64)) * 1e-9 - period_s) * 1e3
    return {'n': len(arrivals_ns), 'p50': float(np.percentile(dev_ms, 50)),
            'p99': float(np.percentile(dev_ms, 99)), 'max': float(dev_ms.max())}


def measure(mode: str, rate_hz: float, duration: float, warmup: float = 1.5) -> dict:
    """One case: star_cpg + modulation publisher as processes, this process subscribing."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from airpulse_msgs.msg import Modulation, ServoCommand
    from airpulse_ros import COMMAND_QOS, stamp_to_ns

    bin_dir = Path(sys.executable).parent
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    cpg = subprocess.Popen([str(bin_dir / 'star_cpg'), '--ros-args', '-p', f'mode:={mode}',
                            '-p', f'servo_rate_hz:={rate_hz}', '--log-level', 'warn'],
                           env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           start_new_session=True)
    pub = subprocess.Popen([sys.executable, '-m', 'airpulse_cpg.bench', '--publisher', str(rate_hz)],
                           env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    servo: list[tuple[int, int, int, int]] = []   # arrival monotonic, arrival ROS time, sequence, source
    mods: list[int] = []
    recording = [False]

    def on_servo(msg: ServoCommand):
        if recording[0]:
            servo.append((time.monotonic_ns(), node.get_clock().now().nanoseconds, msg.sequence,
                          stamp_to_ns(msg.source_stamp)))

    def on_mod(msg: Modulation):
        if recording[0]:
            mods.append(time.monotonic_ns())

    node.create_subscription(ServoCommand, 'servo/command', on_servo, COMMAND_QOS)
    node.create_subscription(Modulation, 'control/modulation', on_mod, COMMAND_QOS)
    result: dict = {}
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not (node.count_publishers('/servo/command') >= 1
                                                   and node.count_publishers('/control/modulation') >= 1):
            executor.spin_once(timeout_sec=0.05)
            if cpg.poll() is not None:
                raise RuntimeError('star_cpg exited: ' + cpg.stderr.read().decode(errors='replace')[-500:])
        warm_end = time.monotonic() + warmup
        while time.monotonic() < warm_end:
            executor.spin_once(timeout_sec=0.01)
        recording[0] = True
        end = time.monotonic() + duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        recording[0] = False
        period = 1.0 / rate_hz
        result['servo'] = _stats([s[0] for s in servo], period)
        result['modulation'] = _stats(mods, period)
        if servo:
            seq = np.array([s[2] for s in servo], dtype=np.int64)
            result['lost'] = int(np.sum(np.clip(np.diff(seq) - 1, 0, None)))
            lat = np.array([(s[1] - s[3]) * 1e-6 for s in servo if s[3] > 0])
            if lat.size:
                result['latency_p50'] = float(np.percentile(lat, 50))
                result['latency_p99'] = float(np.percentile(lat, 99))
    finally:
        for proc in (pub, cpg):
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        for proc in (pub, cpg):
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return result


def _fmt(v) -> str:
    return '-' if v is None else f'{v:.3f}'


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) == 2 and argv[0] == '--publisher':
        _isolate()
        return _publisher(float(argv[1]))
    p = argparse.ArgumentParser(prog='airpulse bench cpg', description=__doc__.splitlines()[0])
    p.add_argument('--duration', type=float, default=10.0, help='recorded seconds per case (10)')
    p.add_argument('--cases', default='all', help='comma-separated case indices into '
                   + ', '.join(f'{i}={m}@{r:g}' for i, (m, r) in enumerate(CASES)) + ' (default all)')
    args = p.parse_args(argv)
    cases = CASES if args.cases == 'all' else [CASES[int(i)] for i in args.cases.split(',')]
    domain = _isolate()
    os.environ['AIRPULSE_BENCH_DOMAIN'] = str(domain)
    from rich.console import Console
    from rich.table import Table

    rows = []
    for mode, rate in cases:
        print(f'  measuring {mode} at {rate:g} Hz for {args.duration:g} s (domain {domain}) ...', flush=True)
        try:
            rows.append((mode, rate, measure(mode, rate, args.duration)))
        except Exception as exc:  # report and go on
            rows.append((mode, rate, {'error': str(exc)}))
    table = Table(title='servo/command inter-arrival deviation |dt - 1/f_servo| at a subscriber in '
                  'another process [ms]')
    for col in ('mode', 'rate Hz', 'period ms', 'cmds', 'p50', 'p99', 'max', 'lost',
                'modulation in p50', 'p99', 'latency p50', 'p99'):
        table.add_column(col, justify='right')
    for mode, rate, r in rows:
        if 'error' in r:
            table.add_row(mode, f'{rate:g}', f'{1e3 / rate:g}', 'error: ' + r['error'][:60], *[''] * 8)
            continue
        s, m = r.get('servo', {}), r.get('modulation', {})
        table.add_row(mode, f'{rate:g}', f'{1e3 / rate:g}', str(s.get('n', 0)), _fmt(s.get('p50')),
                      _fmt(s.get('p99')), _fmt(s.get('max')), str(r.get('lost', '-')), _fmt(m.get('p50')),
                      _fmt(m.get('p99')), _fmt(r.get('latency_p50')), _fmt(r.get('latency_p99')))
    Console(width=170).print(table)
    print('modulation in: the same statistics of control/modulation (the driving stream, the reference '
          'in slaved mode); latency: modulation source_stamp -> servo/command arrival.')
    return 0 if all('error' not in r for _, _, r in rows) else 1


if __name__ == '__main__':
    sys.exit(main())
