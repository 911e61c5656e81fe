"""``airpulse bench recorder``: the recorder's sustained rate with the IMU at 1 kHz.

Issue 8: "a benchmark prints the recorder's sustained rate with the IMU at 1 kHz
(target: no loss; messages/s and MB/s written; CPU share)". A publisher process
sends ``sensor_msgs/Imu`` on ``imu/data_raw`` at the given rate; the ``recorder``
executable (its own process, as ``ros2 run`` would start it) records it. Printed
side by side with the reference: a bare raw subscriber process that only counts
(the ceiling of Python reception on this machine, no writing). Each is run with
the graph's sensor QoS (best effort, as ``imu/data_raw`` really is) and with
reliable QoS. The benchmark sets its own ``ROS_DOMAIN_ID`` (random, 120..230) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from mcap.reader import make_reader

_PUBLISHER = r'''
import random, sys, time
import rclpy
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Imu
rate, duration, qos_name = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
qos = qos_profile_sensor_data if qos_name == 'sensor' else QoSProfile(depth=1000,
                                                                     reliability=ReliabilityPolicy.RELIABLE)
rclpy.init()
node = rclpy.create_node('bench_imu')
pub = node.create_publisher(Imu, 'imu/data_raw', qos)
deadline = time.monotonic() + 30
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    time.sleep(0.01)
time.sleep(0.5)  # let the subscriber's matching settle on both sides
print('STARTED', flush=True)
m = Imu(); m.header.frame_id = 'imu_link'
t0 = time.monotonic(); n = 0; total = int(rate * duration)
while n < total:
    t = time.time_ns()
    m.header.stamp.sec, m.header.stamp.nanosec = t // 10**9, t % 10**9
    m.angular_velocity.x = n * 1e-3   # realistic (noisy) values, so compression is not flattered
    m.angular_velocity.y, m.angular_velocity.z = random.gauss(0, 2.0), random.gauss(0, 0.5)
    a = m.linear_acceleration
    a.x, a.y, a.z = random.gauss(0, 3.0), random.gauss(0, 1.0), random.gauss(9.81, 4.0)
    pub.publish(m)
    n += 1
    delay = t0 + n / rate - time.monotonic()
    if delay > 0:
        time.sleep(delay)
elapsed = time.monotonic() - t0
pub.wait_for_all_acked(Duration(seconds=5))
print(f'SENT {n} {elapsed:.6f}', flush=True)
node.destroy_node(); rclpy.shutdown()
'''

_COUNTER = r'''
import signal, sys
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu
qos_name = sys.argv[1]
qos = QoSProfile(depth=1000, reliability=(ReliabilityPolicy.BEST_EFFORT if qos_name == 'sensor'
                                          else ReliabilityPolicy.RELIABLE))
rclpy.init()
node = rclpy.create_node('bench_counter')
n = [0]
def cb(data):
    n[0] += 1
node.create_subscription(Imu, 'imu/data_raw', cb, qos, raw=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):  # the bench's SIGINT ends the count
    pass
print(f'COUNT {n[0]}', flush=True)
'''


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process [s] from /proc (0 if unavailable)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return 0.0


def _wait_line(proc: subprocess.Popen, prefix: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        if line.startswith(prefix):
            return line.strip()
    raise RuntimeError(f'benchmark process did not print {prefix!r} within {timeout} s')


def run_case(kind: str, qos: str, rate: float, duration: float, env: dict, workdir: Path) -> dict:
    """One run: the publisher plus the ``recorder`` (kind 'recorder') or the counting subscriber."""
    py = sys.executable
    bag_path = workdir / f'{kind}_{qos}'
    if kind == 'recorder':
        rec_cmd = [str(Path(py).parent / 'recorder'), '--ros-args', '-p', f'bag:={bag_path}',
                   '-p', 'topics:=[imu/data_raw]']
    else:
        rec_cmd = [py, '-c', _COUNTER, qos]
    rec = subprocess.Popen(rec_cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           start_new_session=True)
    pub = subprocess.Popen([py, '-c', _PUBLISHER, str(rate), str(duration), qos], env=env, text=True,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        _wait_line(pub, 'STARTED', 40)
        cpu0, wall0 = _cpu_seconds(rec.pid), time.monotonic()
        pub_cpu0 = _cpu_seconds(pub.pid)
        sent_line = _wait_line(pub, 'SENT', duration + 40)
        cpu1, wall1 = _cpu_seconds(rec.pid), time.monotonic()
        pub_cpu1 = _cpu_seconds(pub.pid)
        _, sent, elapsed = sent_line.split()
        pub.wait(timeout=10)
        rec.send_signal(signal.SIGINT)
        out, _ = rec.communicate(timeout=20)
    finally:
        for p in (pub, rec):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    sent, elapsed = int(sent), float(elapsed)
    window = max(wall1 - wall0, 1e-9)
    result = {'kind': kind, 'qos': qos, 'sent': sent, 'publish_s': elapsed, 'pub_rate': sent / elapsed,
              'cpu': (cpu1 - cpu0) / window, 'pub_cpu': (pub_cpu1 - pub_cpu0) / window}
    if kind == 'recorder':
        meta = yaml.safe_load((bag_path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        got = sum(t['message_count'] for t in meta['topics_with_message_count']
                  if t['topic_metadata']['name'] == '/imu/data_raw')
        size = sum((bag_path / f).stat().st_size for f in meta['relative_file_paths'])
        raw = 0
        for f in meta['relative_file_paths']:
            with open(bag_path / f, 'rb') as stream:
                summary = make_reader(stream).get_summary()
                raw += sum(ci.uncompressed_size for ci in summary.chunk_indexes)
        result.update(received=got, mb_s=size / 1e6 / elapsed, raw_mb_s=raw / 1e6 / elapsed,
                      bag_mb=size / 1e6)
    else:
        line = next((ln for ln in out.splitlines() if ln.startswith('COUNT ')), 'COUNT 0')
        nan = float('nan')
        result.update(received=int(line.split()[1]), mb_s=nan, raw_mb_s=nan, bag_mb=nan)
    result['lost'] = result['sent'] - result['received']
    result['rate'] = result['received'] / elapsed
    return result


def format_table(rows: list[dict], rate: float) -> str:
    head = (f'{"process":<26} {"QoS":<12} {"sent":>7} {"recorded":>9} {"lost":>6} {"loss %":>7} '
            f'{"msg/s":>8} {"MB/s":>7} {"CDR MB/s":>8} {"bag MB":>7} {"CPU %":>6} {"pub CPU %":>9}')
    lines = [head, '-' * len(head)]
    for r in rows:
        name = 'recorder (writes MCAP)' if r['kind'] == 'recorder' else 'reference: raw counter'
        qos = 'best effort' if r['qos'] == 'sensor' else 'reliable'
        mb = f'{r["mb_s"]:7.3f}' if r['mb_s'] == r['mb_s'] else f'{"-":>7}'
        raw = f'{r["raw_mb_s"]:8.3f}' if r['raw_mb_s'] == r['raw_mb_s'] else f'{"-":>8}'
        bag_mb = f'{r["bag_mb"]:7.2f}' if r['bag_mb'] == r['bag_mb'] else f'{"-":>7}'
        lines.append(f'{name:<26} {qos:<12} {r["sent"]:>7} {r["received"]:>9} {r["lost"]:>6} '
                     f'{100 * r["lost"] / max(r["sent"], 1):>7.2f} {r["rate"]:>8.1f} {mb} {raw} {bag_mb} '
                     f'{100 * r["cpu"]:>6.1f} {100 * r["pub_cpu"]:>9.1f}')
    lines.append(f'target: {rate:.0f} msg/s sustained, no loss. MB/s: bag file bytes per s; '
                 'CDR MB/s: uncompressed message bytes per s.')
    lines.append(f'CPU % = share of one core over the publishing window ({os.cpu_count()} cores on this '
                 'machine, shared); the reference only counts raw messages (no writing).')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='airpulse bench recorder', description=__doc__.split('\n')[0])
    parser.add_argument('--rate', type=float, default=1000.0, help='IMU rate [Hz] (default 1000)')
    parser.add_argument('--duration', type=float, default=10.0, help='publishing time per run [s]')
    parser.add_argument('--qos', choices=('sensor', 'reliable', 'both'), default='both')
    parser.add_argument('--no-reference', action='store_true', help='skip the raw counting subscriber')
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    domain = random.randint(120, 230)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.pop('ROS_STATIC_PEERS', None)
    qoses = ['sensor', 'reliable'] if args.qos == 'both' else [args.qos]
    kinds = ['recorder'] if args.no_reference else ['recorder', 'counter']
    print(f'recorder benchmark: sensor_msgs/Imu at {args.rate:.0f} Hz for {args.duration:.0f} s per run, '
          f'ROS_DOMAIN_ID={domain}, discovery LOCALHOST', flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix='airpulse_recorder_bench_') as tmp:
        for qos in qoses:
            for kind in kinds:
                rows.append(run_case(kind, qos, args.rate, args.duration, env, Path(tmp)))
                print(f'  done: {kind}, {qos}', flush=True)
    print(format_table(rows, args.rate))
    return 0


if __name__ == '__main__':
    sys.exit(main())
