"""Publisher process for the recorder test: deterministic values per topic index k, reliable QoS.

``python -m tests.helpers.recorder_publishers RATE DURATION LATE_S SUBS NAMESPACE``: node
``test_publishers`` in NAMESPACE publishes ``imu/data_raw``, ``control/modulation`` and
``cpg/state`` at RATE Hz for DURATION s, ``attitude`` from LATE_S s on, and a latched
``board/link`` once; a topic is published on only once it has SUBS subscribers (the recorder
picked it up). At the end it waits for every ack and prints ``SENT {json counts} ACKED``.
"""

from __future__ import annotations

import json
import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu

from airpulse_msgs.msg import AttitudeEstimate, CpgState, LinkStatus, Modulation


def imu(k: int) -> Imu:
    m = Imu()
    t = time.time_ns()
    m.header.stamp.sec, m.header.stamp.nanosec = t // 10**9, t % 10**9
    m.header.frame_id = 'imu_link'
    m.angular_velocity.x = k * 1e-3
    m.linear_acceleration.z = 9.81
    m.orientation_covariance[0] = -1.0
    return m


def modulation(k: int) -> Modulation:
    return Modulation(channel=Modulation.CHANNEL_STAR, armed=(k % 2 == 0), a_s=k * 1e-4, delta_d=-k * 1e-5)


def attitude(k: int) -> AttitudeEstimate:
    return AttitudeEstimate(pitch=-k * 1e-3, pitch_slow=0.5, rls_adaptive=(k % 3 == 0))


def cpg(k: int) -> CpgState:
    return CpgState(phase_left=k * 0.1, frequency=8.0, a_clamped=(k % 5 == 0))


class Topic:
    """One publisher, its message maker, the count sent, and whether the recorder has it."""

    def __init__(self, node, msg_type, name: str, make, qos):
        self.pub = node.create_publisher(msg_type, name, qos)
        self.make = make
        self.sent = 0
        self.recorded = False


def main(argv: list[str]) -> int:
    rate, duration, late_s, subs, namespace = float(argv[0]), float(argv[1]), float(argv[2]), int(argv[3]), \
        argv[4]
    rclpy.init()
    node = rclpy.create_node('test_publishers', namespace=namespace)
    rel = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    link = node.create_publisher(LinkStatus, 'board/link', latched)
    link.publish(LinkStatus(connected=True, port='sim://test', frames_rx=42))
    topics = {'imu/data_raw': Topic(node, Imu, 'imu/data_raw', imu, rel),
              'control/modulation': Topic(node, Modulation, 'control/modulation', modulation, rel),
              'cpg/state': Topic(node, CpgState, 'cpg/state', cpg, rel)}
    deadline = time.monotonic() + 20
    while not any(t.pub.get_subscription_count() >= subs for t in topics.values()) \
            and time.monotonic() < deadline:
        time.sleep(0.01)   # polling the graph for the recorder (no event to wait on), bounded
    print('STARTED', flush=True)
    t0 = time.monotonic()
    n = 0
    while (now := time.monotonic() - t0) < duration:
        if now >= late_s and 'attitude' not in topics:
            topics['attitude'] = Topic(node, AttitudeEstimate, 'attitude', attitude, rel)
        for t in topics.values():
            t.recorded = t.recorded or t.pub.get_subscription_count() >= subs
            if t.recorded:
                t.pub.publish(t.make(t.sent))
                t.sent += 1
        n += 1
        time.sleep(max(0.0, t0 + n / rate - time.monotonic()))   # pacing at RATE, not synchronisation
    ok = all(p.wait_for_all_acked(Duration(seconds=5)) for p in [*(t.pub for t in topics.values()), link])
    sent = {name: t.sent for name, t in topics.items()}
    sent['board/link'] = 1
    print('SENT ' + json.dumps(sent) + (' ACKED' if ok else ' NOT-ACKED'), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
