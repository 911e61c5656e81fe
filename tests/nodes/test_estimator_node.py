"""The ``estimator`` node on real rclpy/DDS: outputs per IMU sample, bad input, CPG phase, altitude."""

import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, Imu, MagneticField

from airpulse_estimator.estimator_node import EstimatorNode
from airpulse_estimator.madgwick import euler_to_quat, quat_rotate, quat_to_euler
from airpulse_msgs.msg import AttitudeEstimate, CpgState
from airpulse_ros import COMMAND_QOS, SENSOR_QOS, ns_to_stamp, stamp_to_ns

RECORD_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
RECORD_SENSOR_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
G = 9.80665
T0_NS = 1_700_000_000 * 10**9


def body_vector(q, v):
    w, x, y, z = q
    return quat_rotate((w, -x, -y, -z), v)


class Harness:
    """The node under test plus a probe node publishing its inputs and collecting its outputs."""

    def __init__(self, ros, **params):
        overrides = [Parameter('diagnostics_period', value=0.05)]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        self.ros = ros
        self.node = ros.add_node(EstimatorNode(context=ros.context, parameter_overrides=overrides))
        # the inputs come from nodes named as the graph's (publisher identity): the bridge's and the CPG's
        self.probe = ros.create_node('board_bridge')
        self.imu_pub = self.probe.create_publisher(Imu, 'imu/data_raw', SENSOR_QOS)
        self.mag_pub = self.probe.create_publisher(MagneticField, 'imu/mag', SENSOR_QOS)
        self.cpg_pub = ros.create_node('star_cpg').create_publisher(CpgState, 'cpg/state', COMMAND_QOS)
        self.baro_pub = self.probe.create_publisher(FluidPressure, 'baro/pressure', SENSOR_QOS)
        self.att, self.imu, self.alt, self.diag = [], [], [], []
        # record every output: each topic's reliability, but a deep history (a depth-10 or sensor-data
        # depth-5 reader drops the oldest samples when the shared executor falls behind under load)
        self.probe.create_subscription(AttitudeEstimate, 'attitude', self.att.append, RECORD_QOS)
        self.probe.create_subscription(Imu, 'imu/data', self.imu.append, RECORD_SENSOR_QOS)
        self.probe.create_subscription(PointStamped, 'altitude', self.alt.append, RECORD_SENSOR_QOS)
        self.probe.create_subscription(DiagnosticArray, 'diagnostics', self.diag.append, RECORD_QOS)
        assert ros.spin_until(lambda: all(
            p.get_subscription_count() >= 1 for p in (self.imu_pub, self.cpg_pub, self.baro_pub))
            and self.node.pub_att.get_subscription_count() >= 1
            and self.node.pub_imu.get_subscription_count() >= 1, 10.0), 'discovery'

    def imu_msg(self, t_ns, gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, G), frame='imu_link'):
        msg = Imu()
        msg.header.stamp = ns_to_stamp(t_ns) if t_ns >= 0 else msg.header.stamp
        msg.header.frame_id = frame
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = gyro
        msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = accel
        msg.linear_acceleration_covariance = [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.01]
        return msg

    def send(self, msg, expect_output=True, timeout=5.0):
        """Publish one IMU sample; wait for its attitude (or for the node to have counted it)."""
        n_att = len(self.att)
        n_seen = self.node.core.counters['samples']
        self.imu_pub.publish(msg)
        if expect_output:
            assert self.ros.spin_until(lambda: len(self.att) > n_att, timeout), 'no attitude'
            return self.att[-1]
        assert self.ros.spin_until(lambda: self.node.core.counters['samples'] > n_seen, timeout), 'not seen'
        self.ros.spin_until(lambda: len(self.att) > n_att, 0.2)   # an output would arrive by now
        assert len(self.att) == n_att, 'unexpected attitude output'
        return None

    def diagnostics(self, **expected):
        """Latest diagnostics values once they report ``expected`` (ints)."""
        def values():
            if not self.diag:
                return {}
            return {kv.key: kv.value for kv in self.diag[-1].status[0].values}

        ok = self.ros.spin_until(lambda: all(values().get(k) == str(v) for k, v in expected.items()), 5.0)
        assert ok, f'diagnostics {values()} lack {expected}'
        return self.diag[-1].status[0]


@pytest.fixture
def harness(ros_context):
    def make(**params):
        return Harness(ros_context, **params)
    return make


def finite_attitude(att):
    fields = ('roll', 'pitch', 'yaw', 'roll_rate', 'pitch_rate', 'yaw_rate', 'pitch_slow',
              'pitch_harmonic_amplitude', 'pitch_harmonic_phase', 'roll_slow', 'roll_harmonic_amplitude',
              'roll_harmonic_phase')
    return all(math.isfinite(getattr(att, f)) for f in fields)


def finite_imu(msg):
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    vals = [o.w, o.x, o.y, o.z, w.x, w.y, w.z, a.x, a.y, a.z, *msg.orientation_covariance,
            *msg.angular_velocity_covariance, *msg.linear_acceleration_covariance]
    return all(math.isfinite(v) for v in vals)


def test_one_attitude_per_imu_sample_with_the_imu_stamp(harness):
    h = harness(orientation_stddev=0.02)
    q_true = euler_to_quat(0.1, -0.35, 0.0)       # nose up 20 deg, right wing down
    acc = body_vector(q_true, (0.0, 0.0, G))
    for k in range(30):
        t_ns = T0_NS + k * 10_000_000
        att = h.send(h.imu_msg(t_ns, accel=acc))
        assert att.header.stamp.sec * 10**9 + att.header.stamp.nanosec == t_ns
        assert finite_attitude(att)
    assert len(h.att) == 30
    assert (att.roll, att.pitch) == pytest.approx((0.1, -0.35), abs=1e-6)
    assert att.pitch_slow == pytest.approx(-0.35, abs=1e-3)     # no wingbeat: the slow pitch is the pitch
    assert not (att.accel_rejected or att.gyro_saturated or att.rls_adaptive)
    assert h.ros.spin_until(lambda: len(h.imu) >= 30, 5.0)
    out = h.imu[-1]
    o = out.orientation
    assert quat_to_euler(o.w, o.x, o.y, o.z)[:2] == pytest.approx((0.1, -0.35), abs=1e-6)
    assert list(out.orientation_covariance) == pytest.approx([4e-4, 0, 0, 0, 4e-4, 0, 0, 0, 4e-4])
    assert out.header.frame_id == 'imu_link' and finite_imu(out)
    status = h.diagnostics(published=30, samples=30)
    assert status.level == status.OK


def test_bad_inputs_through_the_node(harness):
    h = harness(max_dt=0.1, time_jump_reset=1.0)
    t = T0_NS
    for _ in range(10):
        t += 10_000_000
        h.send(h.imu_msg(t))
    # non-finite and zero accelerometer: gyro-only, flagged, still published and finite
    t += 10_000_000
    att = h.send(h.imu_msg(t, accel=(math.nan, 0.0, G)))
    assert att.accel_rejected and finite_attitude(att)
    t += 10_000_000
    att = h.send(h.imu_msg(t, accel=(0.0, 0.0, 0.0)))
    assert att.accel_rejected and finite_attitude(att)
    assert h.ros.spin_until(lambda: len(h.imu) >= 12, 5.0)
    assert finite_imu(h.imu[-1]) and h.imu[-1].linear_acceleration_covariance[0] == -1.0
    # non-finite gyro: dropped
    t += 10_000_000
    h.send(h.imu_msg(t, gyro=(math.inf, 0.0, 0.0)), expect_output=False)
    # duplicate (the last accepted stamp) and backwards stamps: dropped
    h.send(h.imu_msg(t - 10_000_000), expect_output=False)
    h.send(h.imu_msg(t - 50_000_000), expect_output=False)
    # a 0.5 s gap: published, counted
    t += 500_000_000
    assert finite_attitude(h.send(h.imu_msg(t)))
    # a 5 s jump: reset, counted
    t += 5_000_000_000
    assert finite_attitude(h.send(h.imu_msg(t)))
    # saturated gyro: flagged
    t += 10_000_000
    att = h.send(h.imu_msg(t, gyro=(0.0, math.radians(2000.0), 0.0)))
    assert att.gyro_saturated and finite_attitude(att)
    status = h.diagnostics(accel_rejected=2, gyro_rejected=1, non_monotonic=2, time_gaps=1, time_resets=1,
                           gyro_saturated=1, published=15, samples=18, nonfinite_outputs=0)
    assert all(finite_attitude(a) for a in h.att)
    assert h.ros.spin_until(lambda: len(h.imu) >= 15, 5.0)
    assert all(finite_imu(m) for m in h.imu)
    warned = [d.status[0].message for d in h.diag if d.status[0].level == d.status[0].WARN]
    assert any('accel_rejected +' in m for m in warned) and any('time_resets +1' in m for m in warned)
    assert status.values and status.hardware_id == 'imu'


def test_imu_stamped_ahead_of_its_receipt_cannot_take_the_estimator_over(harness):
    """A foreign imu/data_raw stamped 200 ms ahead, interleaved with the real samples (stamped as
    the bridge does: at or before their receipt on the node clock): every spoofed sample is dropped
    and counted (stamp_ahead), every real one still produces an estimate (none looks out of order)."""
    h = harness()
    clock = h.node.get_clock()
    n_real = 30
    real_stamps = []
    for _ in range(n_real):
        t = clock.now().nanoseconds - 2_000_000   # sampled 2 ms before it is sent
        real_stamps.append(t)
        h.send(h.imu_msg(t))
        spoof = h.imu_msg(clock.now().nanoseconds + 200_000_000, gyro=(5.0, 0.0, 0.0))
        h.send(spoof, expect_output=False)
    h.diagnostics(stamp_ahead=n_real, non_monotonic=0, published=n_real, samples=2 * n_real)
    assert [stamp_to_ns(a.header.stamp) for a in h.att] == real_stamps
    assert all(abs(a.roll_rate) < 1.0 for a in h.att)   # the spoofed 5 rad/s roll never got in


def test_inputs_from_another_node_than_the_graphs_bridge_and_cpg_are_ignored(harness):
    """Attack: a foreign node publishes imu/data_raw (fresh stamps, 5 rad/s of roll), imu/mag and
    cpg/state (armed, a phase) beside the graph's bridge and CPG. It used to be filtered like the
    real samples (a fresh foreign sample was integrated; its stamps could push the real ones out
    of order). Now none of its messages reaches the core: each topic's publisher is reported once
    by name, counted and ignored, and every real sample still gives one estimate."""
    from rcl_interfaces.msg import Log

    h = harness(use_mag=True, rls_cpg_timeout=0.5)
    rogue = h.ros.create_node('rogue')
    logs = []
    h.ros.create_node('log_watch').create_subscription(Log, '/rosout', logs.append, RECORD_QOS)
    imu = rogue.create_publisher(Imu, 'imu/data_raw', SENSOR_QOS)
    mag = rogue.create_publisher(MagneticField, 'imu/mag', SENSOR_QOS)
    cpg = rogue.create_publisher(CpgState, 'cpg/state', COMMAND_QOS)
    assert h.ros.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in (imu, mag, cpg)), 10.0)
    clock = h.node.get_clock()
    real_stamps = []
    for _ in range(20):
        t = clock.now().nanoseconds - 2_000_000
        real_stamps.append(t)
        h.send(h.imu_msg(t))
        imu.publish(h.imu_msg(clock.now().nanoseconds, gyro=(5.0, 0.0, 0.0)))
        field = MagneticField()
        field.magnetic_field.x = 1e9
        mag.publish(field)
        state = CpgState(phase_left=1.0, phase_right=1.0, phase_rate_left=20.0, phase_rate_right=20.0,
                         armed=True)
        state.header.stamp = ns_to_stamp(t)
        cpg.publish(state)
    # every message handled: refused (foreign_messages), or (the old behaviour) taken as a sample
    assert h.ros.spin_until(lambda: h.node.counters().get('foreign_messages', 0) >= 60
                            or h.node.core.counters['samples'] >= 40, 5.0), h.node.counters()
    assert [stamp_to_ns(a.header.stamp) for a in h.att] == real_stamps
    assert all(abs(a.roll_rate) < 1.0 and not a.rls_adaptive for a in h.att)
    c = h.node.counters()
    assert c['samples'] == 20 and c['cpg_phase_used'] == 0, c
    assert h.node.inputs.cpg is None and h.node.inputs.mag_field is None
    for gate in h.node.gates:
        if gate.topic != '/baro/pressure':
            assert gate.reported == {'/rogue'}, (gate.topic, gate.reported)
    assert h.ros.spin_until(lambda: sum('from /rogue ignored' in m.msg for m in logs) >= 3, 5.0)
    reports = sorted(m.msg for m in logs if 'from /rogue ignored' in m.msg)
    assert len(reports) == 3, reports   # once per topic, not once per message
    assert all("not the graph's" in m for m in reports) and any(m.startswith('imu/data_raw') for m in reports)
    h.diagnostics(foreign_messages=c['foreign_messages'])


def test_rls_regressor_phase_from_the_cpg_when_fresh_and_armed(harness):
    h = harness(rls_cpg_timeout=0.5)
    t = T0_NS
    att = h.send(h.imu_msg(t))
    assert not att.rls_adaptive
    cpg = CpgState()
    cpg.header.stamp = ns_to_stamp(t)
    cpg.phase_left, cpg.phase_right = 1.0, 1.2
    cpg.phase_rate_left = cpg.phase_rate_right = 2 * math.pi * 3.25
    cpg.armed = True
    h.cpg_pub.publish(cpg)
    assert h.ros.spin_until(lambda: h.node.inputs.cpg is not None, 5.0)
    t += 10_000_000
    att = h.send(h.imu_msg(t))
    assert att.rls_adaptive
    assert h.node.counters()['cpg_phase_used'] == 1
    cpg.armed = False          # wings parked: no wingbeat to regress on -> fixed regressor
    h.cpg_pub.publish(cpg)
    assert h.ros.spin_until(lambda: h.node.inputs.cpg is not None and not h.node.inputs.cpg[3], 5.0)
    t += 10_000_000
    assert not h.send(h.imu_msg(t)).rls_adaptive
    cpg.phase_left = math.nan  # a non-finite CPG state is ignored and counted
    h.cpg_pub.publish(cpg)
    assert h.ros.spin_until(lambda: h.node.counters()['dropped_nonfinite_msgs'] == 1, 5.0)


def test_rls_separates_the_slow_pitch_from_a_wingbeat(harness):
    """A static IMU rocking +-20 deg in pitch at 3.25 Hz: pitch_slow settles on the mean."""
    h = harness()
    w = 2 * math.pi * 3.25
    amp = math.radians(20.0)
    mean = math.radians(-15.0)
    for k in range(200):
        t = k * 0.01
        pitch = mean + amp * math.sin(w * t)
        acc = body_vector(euler_to_quat(0.0, pitch, 0.0), (0.0, 0.0, G))
        att = h.send(h.imu_msg(T0_NS + k * 10_000_000, gyro=(0.0, amp * w * math.cos(w * t), 0.0),
                               accel=acc))
    assert att.pitch_slow == pytest.approx(mean, abs=math.radians(1.5))
    assert att.pitch_harmonic_amplitude == pytest.approx(amp, rel=0.15)


def test_altitude_above_the_start_up_level(harness):
    h = harness(baro_reference_samples=5)
    assert h.ros.spin_until(lambda: h.node.pub_alt.get_subscription_count() >= 1, 10.0)
    for k in range(6):
        msg = FluidPressure()
        msg.header.stamp = ns_to_stamp(T0_NS + k * 20_000_000)
        msg.fluid_pressure = 100_000.0 if k < 5 else 99_900.0
        h.baro_pub.publish(msg)
        if k < 5:   # best-effort QoS: pace the warm-up so no sample is overwritten in the queue
            assert h.ros.spin_until(lambda n=k + 1: h.node.inputs.baro_samples == n, 5.0)
    assert h.ros.spin_until(lambda: len(h.alt) >= 2, 5.0)
    assert h.alt[0].point.z == pytest.approx(0.0)
    assert h.alt[-1].point.z == pytest.approx(8.4, abs=0.1)
    bad = FluidPressure()
    bad.fluid_pressure = math.nan
    h.baro_pub.publish(bad)
    h.diagnostics(baro_rejected=1)
    assert all(math.isfinite(m.point.z) for m in h.alt)


def test_marg_with_mounting_uses_the_magnetometer(harness):
    """9-axis with the legacy board mounting: the body yaw comes from the field (ENU: north = +y)."""
    h = harness(use_mag=True, sensor_to_body_rpy_deg=[0.0, 0.0, 90.0], body_frame_id='base_link')
    q_body = euler_to_quat(0.05, -0.3, 0.8)
    acc_b = body_vector(q_body, (0.0, 0.0, G))
    mag_b = body_vector(q_body, (0.0, 2e-5, -4e-5))      # tesla, north along world +y
    to_sensor = lambda v: (v[1], -v[0], v[2])            # noqa: E731  inverse of body = (-y, x, z)
    mag = MagneticField()
    mag.magnetic_field.x, mag.magnetic_field.y, mag.magnetic_field.z = to_sensor(mag_b)
    h.mag_pub.publish(mag)
    assert h.ros.spin_until(lambda: h.node.inputs.mag_field is not None, 5.0)
    att = h.send(h.imu_msg(T0_NS, accel=to_sensor(acc_b)))
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.05, -0.3, 0.8), abs=1e-6)
    assert att.header.frame_id == 'base_link'


def test_bad_parameter_stops_the_node_with_name_value_and_range(ros_graph):
    proc = ros_graph.start('estimator', '-p', 'rls_forgetting:=1.5', name='estimator_bad')
    assert proc.wait(timeout=30) == 2
    out = ros_graph.output(proc)
    assert 'rls_forgetting' in out and '1.5' in out and '[0.5, 1.0]' in out
    proc = ros_graph.start('estimator', '-p', 'sensor_to_body_rpy_deg:=[0.0, 0.0]', name='estimator_bad2')
    assert proc.wait(timeout=30) == 2
    assert 'sensor_to_body_rpy_deg' in ros_graph.output(proc)
