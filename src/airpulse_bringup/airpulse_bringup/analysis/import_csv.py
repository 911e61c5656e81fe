"""``airpulse import-csv LOG.csv BAG``: a legacy ground-station CSV as a rosbag2 bag.

The paper's flights were logged by the robot's original ground station (paper
Results "Demonstration of undulatory free flight", Fig. 5 F to M; format in
``examples/flight_logs/README.md``). This command converts such a log into a bag of
the same format the recorder writes (:class:`airpulse_bringup.recording.writer.BagWriter`:
rosbag2 layout, MCAP, ros2msg schemas, CDR), so a real flight can be replayed
through our nodes (``imu/data_raw`` into the estimator), plotted
(``airpulse report``) and analysed next to a simulated one.

Parsing and the mounting quirk are :mod:`airpulse_bringup.analysis.legacy_log`'s
(:func:`read_legacy_csv`, whose :class:`AnalysisError` names the line of a
malformed file; exit status 2 here). The first data row (a start-up artefact)
is dropped, as the reader does. Times are the ground station's receive times
(ms since the Unix epoch -> ns); the board sent three packets per ~10 ms
period (IMU; Euler angles; controller state), each with its own receive time,
so every message below is stamped with the receive time of the packet its
main field came from, and a field from another packet is its latest value
received at or before that time (zero-order hold; before the first one, the
first value).

Our topics (SI units, radians, REP 103 body FLU; what the bridge publishes):

- ``imu/data_raw`` (sensor_msgs/Imu, frame ``imu_link``, as the bridge stamps
  it: the IMU frame, aligned with body FLU; README "Frames"): one per complete
  IMU row (all of ax..wz present). Mounting applied: body forward = -ay,
  left = ax, up = az; accel g -> m/s^2 (9.80665), gyro deg/s -> rad/s. The
  legacy gyro telemetry wraps modulo 655.36 deg/s (int16 centi-deg/s); by
  default each gyro sample is unwrapped against the derivative of the onboard
  6-axis angle about the same axis (``LegacyLog.body_gyro_rad_s(unwrap=True)``),
  ``--no-unwrap-gyro`` keeps the values as logged. No orientation
  (``orientation_covariance[0] = -1``, the message's convention).
- ``servo/command`` (airpulse_msgs/ServoCommand): ``pulse_us`` = (pwm1, pwm2)
  (left, right, us, as logged); ``angle`` from the pulses through the default
  servo calibration (:mod:`airpulse_cpg.servo`: neutral 1400/1600 us,
  896 us/rad, directions +1/-1); ``armed`` true from the first to the last
  command whose pulses differ from the disarmed 1400/1600 us pair (the
  flapping interval: 4.9..18.3 s of the example log).
- ``board/power`` (airpulse_msgs/PowerStatus): ``servo_current`` = (adc, vol)
  mA -> A (left, right; the columns are currents despite their names),
  ``bus_voltage`` 8.2 V (the servo rail; not measured in the log),
  ``power`` = 8.2 V * (sum of the currents).
- ``attitude/setpoint`` (airpulse_msgs/AttitudeSetpoint): ``pitch`` =
  Target_pitch (deg -> rad, the same REP 103 sign: -34..-6 deg is nose-up);
  in yaw trials ``yaw`` = Target_roll (the yaw reference, board yaw axis =
  body up) and ``track_yaw`` true; else yaw 0 and ``track_yaw`` false.
- ``altitude`` (geometry_msgs/PointStamped, frame ``map``): ``point.z`` = alt,
  the board's barometric altitude [m], as logged (absolute, not zeroed).

The board's own estimates and commands, under ``legacy/``:

- ``legacy/attitude`` (airpulse_msgs/AttitudeEstimate, stamped with the Euler
  packet): the board's 6-axis Madgwick, mounted: ``pitch`` = roll_6,
  ``roll`` = -pitch_6, ``yaw`` = yaw_6; ``pitch_slow`` = LRS_pitch,
  ``roll_slow`` = -LRS_roll (the board's RLS slow means); rates = the body
  gyro as in ``imu/data_raw``; harmonic amplitude/phase are not logged (0);
  ``gyro_saturated`` = a logged gyro axis at the telemetry limit.
- ``legacy/euler9`` (geometry_msgs/Vector3Stamped): the 9-axis Euler angles,
  mounted like the 6-axis ones: x = roll = -pitch, y = pitch = roll,
  z = yaw [rad].
- ``legacy/quaternion`` (geometry_msgs/QuaternionStamped, frame ``board``):
  q0..q3 as logged (w, x, y, z), in the BOARD frame (mounting not applied).
- ``legacy/mag`` (geometry_msgs/Vector3Stamped, frame ``board``): mx, my, mz
  in the logged raw units and board axes (no documented scale).
- ``legacy/modulation`` (airpulse_msgs/Modulation): ``delta_s`` =
  Pitch_offset, ``delta_d`` = Roll_offset (deg -> rad); per wing
  ``delta_left/right`` = delta_s -/+ delta_d (delta_0 is not logged: 0);
  ``a_left``/``a_right`` = Left_A/Right_A as logged, ``a_s`` = (A_L + A_R)/2,
  ``a_d`` = (A_R - A_L)/2 (paper "Mapping forces and torques"); ``channel``
  STAR if Left_A/Right_A ever differ from 0, else OFFSET (or ``--channel``);
  amplitude and frequency are not logged (0); Pitch_p (1/p) has no field.
  Sign check on the example log: Pitch_offset = +0.64 (Target_pitch -
  LRS_pitch) - 1.0 deg (correlation 0.96), i.e. a positive pitch error
  (reference more nose-down) gives a positive offset, which is Modulation's
  "up = nose-down" delta_s with g_theta = +1; so no sign change.

A trial is a yaw trial if Roll_offset (the differential command) is ever
non-zero, else a pitch trial (``--trial`` overrides). The ``ang1``/``ang2``
columns (not servo angles), ``freq`` (not in Hz), ``v*``, ``*_Mocap``,
``Target_pos*`` and ``LRS_pos*`` are not imported.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from pathlib import Path

import numpy as np

SERVO_RAIL_V = 8.2
"""The servo rail voltage (paper Methods: a boost circuit delivers 8.2 V to the servos)."""

DISARMED_PULSES_US = (1400.0, 1600.0)

# frame_id of the IMU in every bag, simulated, real or imported (README "Frames"): the bridge's default
IMU_FRAME_ID = 'imu_link'

TOPICS = {
    'imu/data_raw': 'sensor_msgs/msg/Imu',
    'servo/command': 'airpulse_msgs/msg/ServoCommand',
    'board/power': 'airpulse_msgs/msg/PowerStatus',
    'attitude/setpoint': 'airpulse_msgs/msg/AttitudeSetpoint',
    'altitude': 'geometry_msgs/msg/PointStamped',
    'legacy/attitude': 'airpulse_msgs/msg/AttitudeEstimate',
    'legacy/euler9': 'geometry_msgs/msg/Vector3Stamped',
    'legacy/quaternion': 'geometry_msgs/msg/QuaternionStamped',
    'legacy/mag': 'geometry_msgs/msg/Vector3Stamped',
    'legacy/modulation': 'airpulse_msgs/msg/Modulation',
}


def hold(t_src: np.ndarray, y_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold: the latest ``y_src`` received at or before each ``t``
    (the first value before the first sample). ``t_src`` ascending."""
    y_src = np.asarray(y_src)
    if len(t_src) == 0:
        return np.zeros((len(t),) + y_src.shape[1:])
    idx = np.searchsorted(t_src, t, side='right') - 1
    return y_src[np.clip(idx, 0, len(t_src) - 1)]


def _ns(t_s: np.ndarray) -> np.ndarray:
    """Seconds since the epoch (float) -> integer nanoseconds, microsecond-rounded as logged."""
    return np.round(np.asarray(t_s, dtype=np.float64) * 1e6).astype(np.int64) * 1000


def _has(log, name: str) -> bool:
    return name in log.signals and len(log.signals[name][0]) > 0


def _nonzero(log, *names: str) -> bool:
    return any(_has(log, n) and np.any(log.signals[n][1] != 0.0) for n in names)


def convert(csv_path: str | Path, bag_path: str | Path, *, trial: str = 'auto', channel: str = 'auto',
            unwrap_gyro: bool = True, log=print) -> dict:
    """Convert a legacy CSV into a bag at ``bag_path``; returns a summary dict.

    ``summary['counts']`` maps each topic to its message count (``imu/data_raw``
    equals ``LegacyLog.rows``, the complete IMU rows); ``summary['nonfinite_cells']``
    counts the NaN/inf cells per signal (not imported, like blanks) and
    ``summary['imu_rows_nonfinite']`` the IMU rows that lost their sample to one. Raises
    :class:`airpulse_bringup.analysis.errors.AnalysisError` for a malformed file
    (before anything is written) and FileExistsError if the bag exists.
    """
    from geometry_msgs.msg import PointStamped, QuaternionStamped, Vector3Stamped
    from sensor_msgs.msg import Imu

    from airpulse_bringup.analysis.errors import AnalysisError
    from airpulse_bringup.analysis.legacy_log import MOUNTING_NOTE, read_legacy_csv
    from airpulse_bringup.recording.cdr import serialize
    from airpulse_bringup.recording.writer import BagWriter
    from airpulse_cpg.servo import LEFT_DEFAULT, RIGHT_DEFAULT
    from airpulse_msgs.msg import AttitudeEstimate, AttitudeSetpoint, Modulation, PowerStatus, ServoCommand
    from airpulse_ros.qos import COMMAND_QOS, SENSOR_QOS
    from airpulse_ros.stamps import ns_to_stamp

    def _stamped(msg, t_ns: int, frame_id: str = ''):
        """``msg`` with its header stamped ``t_ns`` [ns] in frame ``frame_id``."""
        msg.header.stamp = ns_to_stamp(t_ns)
        msg.header.frame_id = frame_id
        return msg

    bag_path = Path(bag_path)
    if bag_path.exists() and (not bag_path.is_dir() or any(bag_path.iterdir())):
        raise FileExistsError(f'bag {bag_path} already exists and is not an empty directory')
    legacy = read_legacy_csv(csv_path)
    missing = [n for n in ('ax', 'ay', 'az', 'wx', 'wy', 'wz') if n not in legacy.signals]
    if missing:
        raise AnalysisError(f'{csv_path}: no IMU signal(s) {missing}; cannot import')

    if trial == 'auto':
        trial = 'yaw' if _nonzero(legacy, 'Roll_offset') else 'pitch'
    if channel == 'auto':
        channel = 'star' if _nonzero(legacy, 'Left_A', 'Right_A') else 'offset'

    def sig(name: str, scale: float = 1.0):
        """(t_s, y*scale) of a signal, empty arrays if the log lacks it."""
        if not _has(legacy, name):
            return np.zeros(0), np.zeros(0)
        t, y = legacy.signals[name]
        return t, y * scale

    rad = math.pi / 180.0
    rows: list[tuple[int, str, bytes]] = []   # (log time ns, topic, cdr with zero padding)

    def add(topic: str, t_ns: int, msg) -> None:
        rows.append((int(t_ns), topic, serialize(msg, TOPICS[topic])))

    # --- IMU packet: imu/data_raw, legacy/quaternion, legacy/mag --------------------------------
    t_imu, accel = legacy.body_accel_mps2()
    _, gyro = legacy.body_gyro_rad_s(unwrap=unwrap_gyro)
    saturated = legacy.gyro_saturated()
    ns_imu = _ns(t_imu)
    for k in range(len(t_imu)):
        m = _stamped(Imu(), ns_imu[k], IMU_FRAME_ID)
        m.orientation_covariance[0] = -1.0
        a, w = m.linear_acceleration, m.angular_velocity
        a.x, a.y, a.z = (float(v) for v in accel[k])
        w.x, w.y, w.z = (float(v) for v in gyro[k])
        add('imu/data_raw', ns_imu[k], m)
    if all(_has(legacy, n) for n in ('q0', 'q1', 'q2', 'q3')):
        tq = legacy.signals['q0'][0]
        q = np.column_stack([hold(*legacy.signals[n], tq) for n in ('q0', 'q1', 'q2', 'q3')])
        for t_ns, v in zip(_ns(tq), q, strict=True):
            m = _stamped(QuaternionStamped(), t_ns, 'board')
            qq = m.quaternion
            qq.w, qq.x, qq.y, qq.z = (float(c) for c in v)
            add('legacy/quaternion', t_ns, m)
    if all(_has(legacy, n) for n in ('mx', 'my', 'mz')):
        tm = legacy.signals['mx'][0]
        mag = np.column_stack([hold(*legacy.signals[n], tm) for n in ('mx', 'my', 'mz')])
        for t_ns, v in zip(_ns(tm), mag, strict=True):
            m = _stamped(Vector3Stamped(), t_ns, 'board')
            m.vector.x, m.vector.y, m.vector.z = (float(c) for c in v)
            add('legacy/mag', t_ns, m)

    # --- Euler packet: legacy/attitude (+ RLS slow means held), legacy/euler9 -------------------
    if _has(legacy, 'roll_6'):
        te, pitch6 = legacy.body_pitch_rad()
        roll6 = hold(*legacy.body_roll_rad(), te) if _has(legacy, 'pitch_6') else np.zeros(len(te))
        yaw6 = hold(*sig('yaw_6', rad), te)
        slow_p = hold(*legacy.rls_pitch_rad(), te) if _has(legacy, 'LRS_pitch') else np.zeros(len(te))
        slow_r = hold(*legacy.rls_roll_rad(), te) if _has(legacy, 'LRS_roll') else np.zeros(len(te))
        rates = hold(t_imu, gyro, te)
        sat = hold(t_imu, saturated, te)
        for k, t_ns in enumerate(_ns(te)):
            m = _stamped(AttitudeEstimate(), t_ns, 'base_link')
            m.roll, m.pitch, m.yaw = float(roll6[k]), float(pitch6[k]), float(yaw6[k])
            m.roll_rate, m.pitch_rate, m.yaw_rate = (float(v) for v in rates[k])
            m.pitch_slow, m.roll_slow = float(slow_p[k]), float(slow_r[k])
            m.gyro_saturated = bool(sat[k])
            add('legacy/attitude', t_ns, m)
    if _has(legacy, 'roll'):
        t9, pitch9 = sig('roll', rad)
        roll9 = -hold(*sig('pitch', rad), t9)
        yaw9 = hold(*sig('yaw', rad), t9)
        for k, t_ns in enumerate(_ns(t9)):
            m = _stamped(Vector3Stamped(), t_ns, 'base_link')
            m.vector.x, m.vector.y, m.vector.z = float(roll9[k]), float(pitch9[k]), float(yaw9[k])
            add('legacy/euler9', t_ns, m)

    # --- controller packet: setpoint, servo command, power, altitude, modulation ----------------
    if _has(legacy, 'Target_pitch'):
        tc, ref_p = sig('Target_pitch', rad)
        ref_y = hold(*sig('Target_roll', rad), tc) if trial == 'yaw' else np.zeros(len(tc))
        for k, t_ns in enumerate(_ns(tc)):
            m = _stamped(AttitudeSetpoint(), t_ns, 'base_link')
            m.pitch, m.yaw, m.track_yaw = float(ref_p[k]), float(ref_y[k]), trial == 'yaw'
            add('attitude/setpoint', t_ns, m)
    if _has(legacy, 'pwm1') and _has(legacy, 'pwm2'):
        tp, p1 = sig('pwm1')
        p2 = hold(*sig('pwm2'), tp)
        moved = (p1 != DISARMED_PULSES_US[0]) | (p2 != DISARMED_PULSES_US[1])
        armed = (np.cumsum(moved) > 0) & (np.cumsum(moved[::-1])[::-1] > 0)
        for k, t_ns in enumerate(_ns(tp)):
            m = _stamped(ServoCommand(), t_ns, 'base_link')
            m.source_stamp = m.header.stamp
            m.sequence = k
            pulses = [int(min(max(round(float(v)), 0), 65535)) for v in (p1[k], p2[k])]
            m.pulse_us = pulses
            m.angle = [LEFT_DEFAULT.pulse_to_angle(pulses[0]), RIGHT_DEFAULT.pulse_to_angle(pulses[1])]
            m.armed = bool(armed[k])
            add('servo/command', t_ns, m)
    if _has(legacy, 'adc') and _has(legacy, 'vol'):
        tw, i_left = sig('adc', 1e-3)
        i_right = hold(*sig('vol', 1e-3), tw)
        for k, t_ns in enumerate(_ns(tw)):
            m = _stamped(PowerStatus(), t_ns)
            m.bus_voltage = SERVO_RAIL_V
            m.servo_current = [float(i_left[k]), float(i_right[k])]
            m.power = SERVO_RAIL_V * (float(i_left[k]) + float(i_right[k]))
            add('board/power', t_ns, m)
    if _has(legacy, 'alt'):
        ta, alt = sig('alt')
        for t_ns, z in zip(_ns(ta), alt, strict=True):
            m = _stamped(PointStamped(), t_ns, 'map')
            m.point.z = float(z)
            add('altitude', t_ns, m)
    if _has(legacy, 'Pitch_offset'):
        to, d_s = sig('Pitch_offset', rad)
        d_d = hold(*sig('Roll_offset', rad), to)
        a_l = hold(*sig('Left_A'), to)
        a_r = hold(*sig('Right_A'), to)
        if np.any(np.abs(a_l) >= 0.5) or np.any(np.abs(a_r) >= 0.5):
            log('[WARN] Left_A/Right_A reach |A| >= 0.5 (outside the STAR range); imported as logged')
        ch = Modulation.CHANNEL_STAR if channel == 'star' else Modulation.CHANNEL_OFFSET
        for k, t_ns in enumerate(_ns(to)):
            m = _stamped(Modulation(), t_ns, 'base_link')
            m.source_stamp = m.header.stamp
            m.channel = ch
            m.armed = True
            m.delta_s, m.delta_d = float(d_s[k]), float(d_d[k])
            m.delta_left, m.delta_right = m.delta_s - m.delta_d, m.delta_s + m.delta_d
            m.a_left, m.a_right = float(a_l[k]), float(a_r[k])
            m.a_s, m.a_d = (m.a_left + m.a_right) / 2.0, (m.a_right - m.a_left) / 2.0
            add('legacy/modulation', t_ns, m)

    rows.sort(key=lambda r: r[0])
    present = sorted({topic for _, topic, _ in rows}, key=list(TOPICS).index)
    custom = {
        'source': str(Path(csv_path).resolve()),
        'importer': 'airpulse import-csv',
        'mounting': MOUNTING_NOTE,
        'trial': trial,
        'channel': channel,
        'gyro': 'unwrapped against the onboard angles' if unwrap_gyro else 'as logged (wrapped)',
    }
    created = not bag_path.exists()
    try:
        with BagWriter(bag_path, custom_data=custom) as writer:
            for topic in present:
                # the QoS the graph's publishers offer: sensor data for the IMU, reliable otherwise
                qos = SENSOR_QOS if topic == 'imu/data_raw' else COMMAND_QOS
                writer.add_topic(topic, TOPICS[topic], [qos])
            for t_ns, topic, cdr in rows:
                writer.write(topic, cdr, t_ns)
            counts = {name.lstrip('/'): n for name, n in writer.topic_counts().items()}
    except BaseException:
        if created and bag_path.exists():
            shutil.rmtree(bag_path, ignore_errors=True)
        raise
    span = (rows[-1][0] - rows[0][0]) * 1e-9 if rows else 0.0
    return {'bag': str(bag_path), 'counts': counts, 'imu_rows': legacy.rows, 'trial': trial,
            'channel': channel, 'duration_s': span, 'mounting': MOUNTING_NOTE,
            'first_line': legacy.first_line, 'nonfinite_cells': legacy.nonfinite_cells(),
            'imu_rows_nonfinite': legacy.imu_rows_nonfinite()}


def main(argv: list[str] | None = None) -> int:
    """``airpulse import-csv LOG.csv BAG [--trial auto|pitch|yaw] [--channel auto|offset|star]``."""
    parser = argparse.ArgumentParser(
        prog='airpulse import-csv',
        description='Convert a legacy ground-station CSV (examples/flight_logs/README.md) '
                    'into a rosbag2 MCAP bag.')
    parser.add_argument('csv', help='the legacy log, e.g. examples/flight_logs/pitch_offset_trial2.csv.gz')
    parser.add_argument('bag', help='bag directory to create (must not exist or be empty)')
    parser.add_argument('--trial', choices=('auto', 'pitch', 'yaw'), default='auto',
                        help='yaw trial: Target_roll is the yaw reference (auto: Roll_offset ever non-zero)')
    parser.add_argument('--channel', choices=('auto', 'offset', 'star'), default='auto',
                        help='modulation channel of the flight (auto: STAR if Left_A/Right_A ever non-zero)')
    parser.add_argument('--no-unwrap-gyro', dest='unwrap_gyro', action='store_false',
                        help='keep the legacy gyro as logged (it wraps modulo 655.36 deg/s)')
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))

    # bad input (AnalysisError, OSError) ends in one line at the `airpulse` dispatcher (flight/cli.py)
    summary = convert(args.csv, args.bag, trial=args.trial, channel=args.channel,
                      unwrap_gyro=args.unwrap_gyro)
    print(summary['mounting'])
    print(f'{args.csv} -> {summary["bag"]}: {summary["trial"]} trial, {summary["channel"]} channel, '
          f'{summary["duration_s"]:.2f} s, {summary["imu_rows"]} complete IMU rows '
          f'(from line {summary["first_line"]}; the first data row is dropped as the start-up artefact)')
    if summary['nonfinite_cells']:
        print(f'{args.csv}: {sum(summary["nonfinite_cells"].values())} NaN/inf cells not imported ('
              + ', '.join(f'{name} {n}' for name, n in summary['nonfinite_cells'].items())
              + f'); {summary["imu_rows_nonfinite"]} IMU rows with one are not IMU samples', file=sys.stderr)
    width = max(len(t) for t in summary['counts'])
    for topic, n in summary['counts'].items():
        print(f'  {topic:<{width}}  {TOPICS[topic]:<38} {n:>6} msgs')
    return 0


if __name__ == '__main__':
    sys.exit(main())
