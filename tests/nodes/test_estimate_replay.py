"""``airpulse estimate`` is the node's own code path: replaying a bag recorded from the live
``estimator`` reproduces its ``attitude`` messages to 1e-9, freshness decisions included.

The node runs on sim time driven by this test's ``/clock``, so each input's receive time on the
node clock is known exactly; the bag logs every message at it (as a recorder on the same clock
does). The flight has the magnetometer going stale and coming back, the CPG state going stale,
disarmed and back, and IMU samples about ``rls_cpg_timeout`` after the last CPG state (the comparison on the
node clock's floats decides those): the node's decisions must come out the same offline.
"""

from __future__ import annotations

import math

import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, MagneticField

from airpulse_bringup.analysis.estimate_offline import main as estimate_main
from airpulse_bringup.recording import reader
from airpulse_bringup.recording.writer import BagWriter
from airpulse_estimator.estimator_node import EstimatorNode
from airpulse_estimator.madgwick import euler_to_quat, quat_rotate
from airpulse_msgs.msg import AttitudeEstimate, CpgState
from airpulse_ros import COMMAND_QOS, SENSOR_QOS, ns_to_stamp, stamp_to_ns

T0_NS = 1_700_000_000 * 10**9
STEP_NS = 10_000_000
STEPS = 320
W = 2 * math.pi * 3.25
G = 9.80665
FIELDS = ('roll', 'pitch', 'yaw', 'roll_rate', 'pitch_rate', 'yaw_rate', 'pitch_slow',
          'pitch_harmonic_amplitude', 'pitch_harmonic_phase', 'roll_slow', 'roll_harmonic_amplitude',
          'roll_harmonic_phase')
FLAGS = ('rls_adaptive', 'accel_rejected', 'gyro_saturated')
PARAMS = {'use_mag': True, 'rls_use_cpg_phase': True, 'rls_cpg_timeout': 0.1, 'mag_timeout': 0.1}


def mag_at(k: int) -> bool:
    """The magnetometer at 25 Hz, silent for 0.5 s from step 100."""
    return k % 4 == 0 and not 100 <= k < 150


def cpg_at(k: int) -> bool | None:
    """The CPG state at 100 Hz (armed); silent from step 170 to 199 (the last state, at 169, is
    rls_cpg_timeout old at step 179); disarmed from 230 to 259. None: no state this step."""
    if 170 <= k < 200:
        return None
    return not 230 <= k < 260


def body(q, v):
    w, x, y, z = q
    return quat_rotate((w, -x, -y, -z), v)


def imu_msg(k: int, stamp_ns: int) -> Imu:
    """A body rocking +-20 deg in pitch at the wingbeat about -15 deg, yawing slowly."""
    t = k * STEP_NS * 1e-9
    pitch = math.radians(-15.0) + math.radians(20.0) * math.sin(W * t)
    q = euler_to_quat(0.05, pitch, 0.3 * t)
    msg = Imu()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = 'imu_link'
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = \
        0.0, math.radians(20.0) * W * math.cos(W * t), 0.3
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = body(q, (0.0, 0.0, G))
    return msg


def mag_msg(k: int) -> MagneticField:
    t = k * STEP_NS * 1e-9
    pitch = math.radians(-15.0) + math.radians(20.0) * math.sin(W * t)
    msg = MagneticField()
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = \
        body(euler_to_quat(0.05, pitch, 0.3 * t), (0.0, 2e-5, -4e-5))
    return msg


def cpg_msg(k: int, now_ns: int, armed: bool) -> CpgState:
    msg = CpgState()
    msg.header.stamp = ns_to_stamp(now_ns - 1_000_000)
    msg.phase_left = msg.phase_right = W * (k * STEP_NS - 1_000_000) * 1e-9
    msg.phase_rate_left = msg.phase_rate_right = W
    msg.armed = armed
    return msg


@pytest.fixture
def live_bag(ros_context, tmp_path):
    """Fly the scenario through the live node on sim time; the bag of its inputs and attitude."""
    ros = ros_context
    overrides = [Parameter('use_sim_time', value=True), Parameter('bridge_node', value='replay_probe'),
                 Parameter('cpg_node', value='replay_probe')]
    overrides += [Parameter(k, value=v) for k, v in PARAMS.items()]
    node = ros.add_node(EstimatorNode(context=ros.context, parameter_overrides=overrides))
    probe = ros.create_node('replay_probe')
    clock_pub = probe.create_publisher(Clock, '/clock', QoSProfile(depth=1))
    imu_pub = probe.create_publisher(Imu, 'imu/data_raw', SENSOR_QOS)
    mag_pub = probe.create_publisher(MagneticField, 'imu/mag', SENSOR_QOS)
    cpg_pub = probe.create_publisher(CpgState, 'cpg/state', COMMAND_QOS)
    attitude: list[AttitudeEstimate] = []
    probe.create_subscription(AttitudeEstimate, 'attitude', attitude.append,
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    assert ros.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in (clock_pub, imu_pub, mag_pub,
                                                                              cpg_pub))
                          and node.pub_att.get_subscription_count() >= 1, 10.0), 'discovery'
    path = tmp_path / 'live'
    bag = BagWriter(path)
    for k in range(STEPS):
        now_ns = T0_NS + k * STEP_NS
        clock = Clock()
        clock.clock = ns_to_stamp(now_ns)
        clock_pub.publish(clock)
        assert ros.spin_until(lambda t=now_ns: node.get_clock().now().nanoseconds == t, 5.0), 'clock'
        if mag_at(k):
            msg = mag_msg(k)
            mag_pub.publish(msg)
            field = (msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z)
            assert ros.spin_until(lambda f=field: node.inputs.mag_field == f, 5.0), 'mag'
            bag.write_message('imu/mag', msg, now_ns)
        armed = cpg_at(k)
        if armed is not None:
            msg = cpg_msg(k, now_ns, armed)
            cpg_pub.publish(msg)
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            assert ros.spin_until(lambda s=stamp, a=armed: node.inputs.cpg is not None
                                  and node.inputs.cpg[2:] == (s, a), 5.0), 'cpg'
            bag.write_message('cpg/state', msg, now_ns)
        n = len(attitude)
        msg = imu_msg(k, now_ns - 2_000_000)
        imu_pub.publish(msg)
        assert ros.spin_until(lambda n=n: len(attitude) > n, 5.0), f'no attitude for step {k}'
        bag.write_message('imu/data_raw', msg, now_ns)
        bag.write_message('attitude', attitude[-1], now_ns)
    bag.close()
    return path, attitude, node.counters()


def test_estimate_reproduces_the_live_attitude(live_bag, tmp_path, capsys):
    path, live, live_counters = live_bag
    # the scenario exercised both sides of each freshness decision
    adaptive = [a.rls_adaptive for a in live]
    assert 0 < sum(adaptive) < len(adaptive)
    assert adaptive[178] and not adaptive[181]        # the last CPG state 0.09 s old, then 0.12 s
    assert 0 < live_counters['mag_rejected'] < len(live)
    out = tmp_path / 'replay'
    args = [str(path), '-o', str(out)]
    args += [x for k, v in PARAMS.items() for x in ('-p', f'{k}:={str(v).lower()}')]
    assert estimate_main(args) == 0
    printed = capsys.readouterr().out
    for key in ('samples', 'published', 'mag_rejected', 'cpg_phase_used'):
        assert f'{key}={live_counters[key]}' in printed, (key, live_counters[key], printed)
    replay = [m for _, m, _ in reader.read_messages(out, ['attitude'])]
    assert len(replay) == len(live) == STEPS
    for k, (a, b) in enumerate(zip(live, replay, strict=True)):
        assert stamp_to_ns(a.header.stamp) == stamp_to_ns(b.header.stamp)
        for f in FIELDS:
            assert getattr(b, f) == pytest.approx(getattr(a, f), abs=1e-9), (k, f)
        for f in FLAGS:
            assert getattr(b, f) == getattr(a, f), (k, f)
