"""``estimator``: the board's attitude estimator (Madgwick + wingbeat RLS) as a ROS 2 node.

Thin layer over the ROS-free core :class:`airpulse_estimator.core.EstimatorCore`, which
owns the attitude estimator (:class:`airpulse_estimator.madgwick.AttitudeEstimator`), the
input freshness and the RLS phase source, and which ``airpulse estimate`` replays offline
(paper appendix "State estimation and PID tuning": 6-axis Madgwick at 100 Hz,
yaw zero at start-up; Methods "Online pitch estimation using recursive least
squares": the slow pitch c of y = a sin(phi) + b cos(phi) + c, with the
adaptive regressor phi from the CPG). Contract and parameter names follow
``imu_filter_madgwick`` where they overlap.

Topics
- in  ``imu/data_raw`` (sensor_msgs/Imu, SENSOR_QOS): gyro rad/s, accel m/s^2,
  sensor frame. Everything is computed and published IN THIS CALLBACK, one
  output per accepted sample, so the chain downstream runs at the IMU rate.
- in  ``imu/mag`` (sensor_msgs/MagneticField, SENSOR_QOS), only when ``use_mag``:
  the latest field is used with each IMU sample (if older than ``mag_timeout``
  the 6-axis update is used and counted as ``mag_rejected``).
- in  ``cpg/state`` (airpulse_msgs/CpgState, COMMAND_QOS): when
  ``rls_use_cpg_phase`` and the state is fresh (received within
  ``rls_cpg_timeout``) and armed, the RLS regressor phase is the mean of
  ``phase_left`` and ``phase_right`` extrapolated to the IMU stamp with their
  mean rate (the paper's adaptive regressor, needed under STAR modulation);
  otherwise the fixed ``rls_frequency_hz`` regressor.
- in  ``baro/pressure`` (sensor_msgs/FluidPressure, SENSOR_QOS).
- every input only from the graph's own nodes (publisher identity,
  :mod:`airpulse_ros.identity`): ``imu/data_raw``, ``imu/mag`` and
  ``baro/pressure`` from ``bridge_node`` (board_bridge), ``cpg/state`` from
  ``cpg_node`` (star_cpg); another publisher is reported once by name,
  counted (``foreign_messages``) and ignored.
- out ``imu/data`` (sensor_msgs/Imu, SENSOR_QOS): the input with orientation
  filled (body -> world ``world_frame``), ``orientation_covariance`` diagonal
  ``orientation_stddev^2``; angular velocity bias-corrected, and rates and
  acceleration rotated into the body frame (``sensor_to_body_rpy_deg``;
  covariances rotated likewise). frame_id: ``body_frame_id`` or, if empty,
  the input's.
- out ``attitude`` (airpulse_msgs/AttitudeEstimate, COMMAND_QOS, reliable): one
  per accepted IMU sample; ``header.stamp`` = that IMU sample's stamp
  (downstream latency tracing depends on it).
- out ``altitude`` (geometry_msgs/PointStamped, SENSOR_QOS): barometric
  altitude in metres above the level at start-up in ``point.z`` (ISA
  pressure-height relation; the reference is the mean of the first
  ``baro_reference_samples`` pressures); ``point.x`` = ``point.y`` = 0 (not
  measured); header = the pressure message's. Stamped so it aligns with the
  other streams in a bag.
- out ``diagnostics`` (diagnostic_msgs/DiagnosticArray, every
  ``diagnostics_period``): the input-policy counters of the core (samples,
  published, accel_rejected, gyro_rejected, gyro_saturated, mag_rejected,
  stamp_rejected, stamp_ahead, non_monotonic, time_gaps, time_resets,
  nonfinite_outputs)
  plus cpg_phase_used, baro_rejected, dropped_nonfinite_msgs, foreign_messages; level WARN when
  a sample was dropped or rejected during the last period.

Bad input (see the core's docstring for the policy): a non-finite stamp or
gyro drops the sample, so does a stamp ahead of its receipt on the node clock
by more than ``max_stamp_lead`` (``stamp_ahead``: no sample arrives before it
was taken; a foreign ``imu/data_raw`` stamped ahead would otherwise take the
filter over, the real samples all looking out of order); a non-finite or zero accelerometer makes it gyro-only
(``accel_rejected`` in the message); non-monotonic stamps are dropped, gaps
longer than ``max_dt`` integrate over ``max_dt``, jumps beyond
``time_jump_reset`` reset the filter; saturated gyro samples are flagged
(``gyro_saturated``). No NaN or inf is ever published.
"""

from __future__ import annotations

import math
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, Imu, MagneticField

from airpulse_estimator.core import EstimatorCore
from airpulse_msgs.msg import AttitudeEstimate, CpgState
from airpulse_ros import COMMAND_QOS, SENSOR_QOS, run_node
from airpulse_ros.identity import create_gated_subscription
from airpulse_ros.params import Param, declare_parameters
from airpulse_ros.realtime import declare_realtime, timer_callback
from airpulse_ros.stamps import clock_ns

DEG = math.pi / 180.0


def _rpy_check(value):
    try:
        values = [float(v) for v in value]
    except (TypeError, ValueError):
        return 'three angles [deg] (roll, pitch, yaw), each in [-360, 360]'
    if len(values) != 3 or any(not (math.isfinite(v) and -360.0 <= v <= 360.0) for v in values):
        return 'three angles [deg] (roll, pitch, yaw), each in [-360, 360]'
    return None


PARAMETERS = [
    # imu_filter_madgwick names
    Param('gain', 0.1, 'Madgwick beta [rad/s] (Madgwick 2011 eq. 43); 0.1 = the reference code default, '
          'the paper does not state the board value', low=0.0, high=10.0),
    Param('zeta', 0.0, 'gyro bias drift gain (Madgwick 2011 eq. 48); 0 disables', low=0.0, high=1.0),
    Param('use_mag', False, '9-axis (MARG) update with imu/mag; the paper flew 6-axis indoors',
          read_only=True),
    Param('world_frame', 'enu', 'world frame of the orientation', choices=('enu', 'nwu', 'ned'),
          read_only=True),
    Param('constant_dt', 0.0, 'if > 0, the dt [s] of every step instead of stamp differences',
          low=0.0, high=1.0, read_only=True),
    Param('orientation_stddev', 0.05, 'standard deviation [rad] for imu/data orientation_covariance',
          low=0.0, high=math.pi),
    Param('mag_bias_x', 0.0, 'magnetometer bias subtracted before use (sensor frame, input units)',
          low=-1e3, high=1e3, read_only=True),
    Param('mag_bias_y', 0.0, 'magnetometer bias y', low=-1e3, high=1e3, read_only=True),
    Param('mag_bias_z', 0.0, 'magnetometer bias z', low=-1e3, high=1e3, read_only=True),
    # mounting and input policy
    Param('sensor_to_body_rpy_deg', [0.0, 0.0, 0.0],
          'Z-Y-X Euler angles [deg] of the sensor->body rotation (v_body = R v_sensor); the legacy board '
          'as logged by its ground station: [0, 0, 90] (body x = -sensor y)', read_only=True,
          validate=_rpy_check),
    Param('body_frame_id', '', 'frame_id of imu/data and attitude; empty: the input frame_id',
          read_only=True),
    Param('gyro_saturation_deg_s', 1990.0, 'a gyro axis at or beyond this [deg/s] is flagged saturated '
          '(ICM-42688-P range 2000 deg/s)', low=1.0, high=10000.0, read_only=True),
    Param('max_dt', 0.1, 'longest step [s] integrated; a longer gap integrates max_dt and is counted',
          low=0.001, high=1.0, read_only=True),
    Param('time_jump_reset', 1.0, 'a stamp jump [s] (forward or back) beyond this resets the filter',
          low=0.01, high=3600.0, read_only=True),
    Param('max_stamp_lead', 0.05, 'an imu/data_raw stamped later than its receipt on the node clock by '
          'more than this [s] is dropped (stamp_ahead): forged or mis-stamped', low=0.001, high=10.0,
          read_only=True),
    Param('mag_timeout', 0.1, 'a magnetometer sample older than this [s] is not used', low=0.001,
          high=10.0),
    # RLS (paper Methods)
    Param('rls_pitch', True, 'RLS slow pitch (the controller feedback); false: pitch_slow = pitch',
          read_only=True),
    Param('rls_roll', True, 'RLS slow roll; false: roll_slow = roll', read_only=True),
    Param('rls_frequency_hz', 3.25, 'fixed-regressor wingbeat frequency [Hz] (paper: ~3.25 Hz)',
          low=0.1, high=50.0),
    Param('rls_forgetting', 0.97, 'RLS forgetting factor lambda (the board: 0.97)', low=0.5, high=1.0,
          read_only=True),
    Param('rls_p0', 100.0, 'initial RLS covariance p0 I', low=1e-6, high=1e6, read_only=True),
    Param('rls_p_max', 1.0e4, 'covariance guard: eigenvalue bound of P', low=1e-3, high=1e9,
          read_only=True),
    Param('rls_use_cpg_phase', True, 'adaptive regressor: phase from cpg/state when fresh and armed'),
    Param('rls_cpg_timeout', 0.1, 'cpg/state older than this [s] -> fixed-frequency regressor',
          low=0.001, high=10.0),
    # publisher identity (airpulse_ros.identity): anyone else's samples are reported once and ignored
    Param('bridge_node', 'board_bridge', 'the only node whose imu/data_raw, imu/mag and baro/pressure are '
          'used', read_only=True),
    Param('cpg_node', 'star_cpg', 'the only node whose cpg/state is used', read_only=True),
    # barometer and diagnostics
    Param('baro_reference_samples', 10, 'pressures averaged for the start-up level', low=1, high=10000,
          read_only=True),
    Param('diagnostics_period', 1.0, 'period [s] of the diagnostics counters', low=0.05, high=60.0,
          read_only=True),
]


def _rotate_cov(R, cov):
    """R C R^T for a row-major 3x3 covariance (9 floats); -1 in cov[0] (unknown) is kept."""
    c = [float(v) for v in cov]
    if c[0] == -1.0 or not any(c):
        return c
    C = (c[0:3], c[3:6], c[6:9])
    RC = [[sum(R[i][k] * C[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    return [sum(RC[i][k] * R[j][k] for k in range(3)) for i in range(3) for j in range(3)]


class EstimatorNode(Node):
    """The ``estimator`` node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('estimator', **kwargs)
        p = declare_parameters(self, PARAMETERS)
        self.realtime = declare_realtime(self, priority=43)   # applied by run_node / the composed graph
        self.p = p
        self.inputs = EstimatorCore.from_params(p)   # freshness and phase source, on receive times
        self.core = self.inputs.estimator
        self._cov_diag = p['orientation_stddev'] ** 2
        self._bad_msgs = 0          # non-finite covariances (the core counts its own inputs)
        self._last_report: dict[str, int] = {}
        self._mounting = self.core.mounting
        self._body_frame = p['body_frame_id']
        self._att = AttitudeEstimate(check_fields=False)
        self._imu_out = Imu(check_fields=False)
        self._cov_set = None
        self._gcov_key = self._acov_key = None
        self._clock_ns = clock_ns(self.get_clock())   # the node clock, read once per message

        self.pub_imu = self.create_publisher(Imu, 'imu/data', SENSOR_QOS)
        self.pub_att = self.create_publisher(AttitudeEstimate, 'attitude', COMMAND_QOS)
        self.pub_alt = self.create_publisher(PointStamped, 'altitude', SENSOR_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, 'diagnostics', COMMAND_QOS)
        # inputs only from the graph's own bridge and CPG (publisher identity, airpulse_ros.identity)
        bridge, cpg = p['bridge_node'], p['cpg_node']
        self.gates = [create_gated_subscription(self, Imu, 'imu/data_raw', self.on_imu, SENSOR_QOS, bridge)]
        if p['use_mag']:
            self.gates.append(create_gated_subscription(
                self, MagneticField, 'imu/mag', self.on_mag, SENSOR_QOS, bridge))
        self.gates.append(create_gated_subscription(
            self, CpgState, 'cpg/state', self.on_cpg, COMMAND_QOS, cpg))
        self.gates.append(create_gated_subscription(
            self, FluidPressure, 'baro/pressure', self.on_baro, SENSOR_QOS, bridge))
        self.create_timer(p['diagnostics_period'], timer_callback(self.publish_diagnostics))
        self.add_post_set_parameters_callback(self._on_params)
        self.get_logger().info(
            f'estimator: {"9" if p["use_mag"] else "6"}-axis Madgwick gain {p["gain"]:g}, '
            f'RLS pitch={p["rls_pitch"]} roll={p["rls_roll"]} at {p["rls_frequency_hz"]:g} Hz '
            f'(lambda {p["rls_forgetting"]:g}, CPG phase {"on" if p["rls_use_cpg_phase"] else "off"}), '
            f'mounting rpy {list(p["sensor_to_body_rpy_deg"])} deg')

    # ------------------------------------------------------------------ parameters at run time
    def _on_params(self, params) -> None:
        for prm in params:
            if prm.name == 'orientation_stddev':
                self._cov_diag = float(prm.value) ** 2
            self.inputs.set_parameter(prm.name, prm.value)
            self.p[prm.name] = prm.value

    # ------------------------------------------------------------------ inputs
    # receive times: the node clock at the callback, the clock of the stamps (docs/architecture.md, "Time")
    def _now(self) -> float:
        return self._clock_ns() * 1e-9

    def on_mag(self, msg: MagneticField) -> None:
        f = msg.magnetic_field
        self.inputs.on_mag((f.x, f.y, f.z), self._now())

    def on_cpg(self, msg: CpgState) -> None:
        st = msg.header.stamp
        self.inputs.on_cpg(msg.phase_left, msg.phase_right, msg.phase_rate_left, msg.phase_rate_right,
                           st.sec + st.nanosec * 1e-9, msg.armed, self._now())

    def on_baro(self, msg: FluidPressure) -> None:
        alt = self.inputs.on_baro(msg.fluid_pressure)
        if alt is None:
            return
        out = PointStamped()
        out.header = msg.header
        out.point.z = alt
        self.pub_alt.publish(out)

    def on_imu(self, msg: Imu) -> None:
        st = msg.header.stamp
        t = st.sec + st.nanosec * 1e-9
        w = msg.angular_velocity
        a = msg.linear_acceleration
        gyro = (w.x, w.y, w.z)
        accel = (a.x, a.y, a.z)
        core = self.core
        if not self.inputs.on_imu(t, gyro, accel, self._now()):
            return
        frame = self._body_frame or msg.header.frame_id
        qw, qx, qy, qz = core.q
        wx, wy, wz = core.rates

        # the two outputs are pre-built (check_fields off: every value here is a finite float)
        # and refilled per sample; publish() serialises at once, so reuse is safe
        att = self._att
        att.header.stamp = st
        att.header.frame_id = frame
        att.roll = core.roll
        att.pitch = core.pitch
        att.yaw = core.yaw
        att.roll_rate = wx
        att.pitch_rate = wy
        att.yaw_rate = wz
        att.pitch_slow = core.pitch_slow
        att.pitch_harmonic_amplitude, att.pitch_harmonic_phase = core.pitch_harmonic
        att.roll_slow = core.roll_slow
        att.roll_harmonic_amplitude, att.roll_harmonic_phase = core.roll_harmonic
        att.rls_adaptive = core.rls_adaptive
        att.accel_rejected = core.accel_rejected
        att.gyro_saturated = core.gyro_saturated
        self.pub_att.publish(att)

        if not self.pub_imu.get_subscription_count():
            return   # imu/data has no reader (the flight path needs attitude only): not built
        out = self._imu_out
        out.header.stamp = st
        out.header.frame_id = frame
        o = out.orientation
        o.w, o.x, o.y, o.z = qw, qx, qy, qz
        if self._cov_diag != self._cov_set:
            d = self._cov_set = self._cov_diag
            out.orientation_covariance = [d, 0.0, 0.0, 0.0, d, 0.0, 0.0, 0.0, d]
        av = out.angular_velocity
        av.x, av.y, av.z = wx, wy, wz
        ax, ay, az = accel if self._mounting.is_identity else self._mounting.apply(*accel)
        if core.accel_rejected:  # never republish a non-finite accelerometer
            ax, ay, az = (v if math.isfinite(v) else 0.0 for v in (ax, ay, az))
        la = out.linear_acceleration
        la.x, la.y, la.z = ax, ay, az
        gkey = tuple(msg.angular_velocity_covariance)
        akey = (core.accel_rejected, tuple(msg.linear_acceleration_covariance))
        if gkey != self._gcov_key or akey != self._acov_key:
            self._set_covariances(out, gkey, akey)
        self.pub_imu.publish(out)

    def _set_covariances(self, out: Imu, gkey, akey) -> None:
        """Rotated, finite input covariances on imu/data (recomputed only when they change)."""
        self._gcov_key, self._acov_key = gkey, akey
        rejected, acov_in = akey
        if self._mounting.is_identity:
            gcov, acov = [float(v) for v in gkey], [float(v) for v in acov_in]
        else:
            R = self._mounting.matrix
            gcov, acov = _rotate_cov(R, gkey), _rotate_cov(R, acov_in)
        if rejected:
            acov = [-1.0] + [0.0] * 8      # sensor_msgs/Imu: element 0 = -1 means "no estimate"
        if not all(math.isfinite(v) for v in gcov):
            self._bad_msgs += 1
            gcov = [-1.0] + [0.0] * 8
        if not all(math.isfinite(v) for v in acov):
            self._bad_msgs += 1
            acov = [-1.0] + [0.0] * 8
        out.angular_velocity_covariance = gcov
        out.linear_acceleration_covariance = acov

    # ------------------------------------------------------------------ diagnostics
    def counters(self) -> dict[str, int]:
        c = self.inputs.counters
        c['dropped_nonfinite_msgs'] += self._bad_msgs
        c['foreign_messages'] = sum(g.foreign for g in self.gates)
        return c

    def publish_diagnostics(self) -> None:
        c = self.counters()
        last = self._last_report
        watched = ('accel_rejected', 'gyro_rejected', 'stamp_rejected', 'stamp_ahead', 'non_monotonic',
                   'time_gaps', 'time_resets', 'nonfinite_outputs', 'gyro_saturated', 'mag_rejected',
                   'foreign_messages')
        new = {k: c[k] - last.get(k, 0) for k in watched if c[k] != last.get(k, 0)}
        self._last_report = dict(c)
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: input'
        status.hardware_id = 'imu'
        if new:
            status.level = DiagnosticStatus.WARN
            status.message = 'in the last period: ' + ', '.join(f'{k} +{v}' for k, v in new.items())
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'ok' if c['published'] else 'waiting for imu/data_raw'
        status.values = [KeyValue(key=k, value=str(v)) for k, v in c.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [status]
        self.pub_diag.publish(arr)


def main(args=None) -> int:
    return run_node(EstimatorNode, args)


if __name__ == '__main__':
    sys.exit(main())
