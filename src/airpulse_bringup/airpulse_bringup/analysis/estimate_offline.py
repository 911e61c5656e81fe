"""``airpulse estimate INPUT -o OUTPUT``: run the estimator over a recorded flight, offline.

Runs the estimator core (:class:`airpulse_estimator.madgwick.AttitudeEstimator`,
the same object the ``estimator`` node wraps: Madgwick + wingbeat RLS, paper
appendix "State estimation and PID tuning" and Methods "Online pitch
estimation using recursive least squares") over every IMU sample of a flight,
as fast as the CPU allows, and writes what the node would have published.

INPUT
- a bag (rosbag2 directory or ``.mcap`` file) with ``imu/data_raw``
  (sensor_msgs/Imu); ``imu/mag`` is used with ``use_mag``, ``cpg/state`` gives
  the adaptive RLS phase (as the node: mean of the wing phases, extrapolated
  to the IMU stamp, when within ``rls_cpg_timeout`` of it and armed),
  ``baro/pressure`` gives ``altitude``. Sample time = the message header stamp.
- a legacy ground-station CSV (``*.csv``, read by
  :mod:`airpulse_bringup.analysis.legacy_log`): the documented mounting is applied
  (printed), the gyro's int16 wrap-around is undone against the onboard
  angles (``--no-unwrap`` to keep it as logged), time = receive time. The
  board's own 6-axis pitch and RLS pitch are written beside ours for
  comparison, and the RMSE between them is printed.

OUTPUT
- ``*.csv``: one row per published estimate (SI units, radians), columns
  :data:`CSV_COLUMNS` (plus ``legacy_pitch``, ``legacy_pitch_slow``,
  ``legacy_roll``, ``legacy_roll_slow`` for a legacy input). Blank = not
  available (never NaN).
- anything else: a bag directory (:class:`airpulse_bringup.recording.writer.BagWriter`)
  with ``attitude`` (airpulse_msgs/AttitudeEstimate), ``imu/data``
  (sensor_msgs/Imu) and ``altitude`` (geometry_msgs/PointStamped) at the IMU
  stamps; ``--csv PATH`` writes the CSV too.

Parameters: the node's (``estimator_node.PARAMETERS``) with their defaults,
overridden by the ``estimator`` section of ``--params-file`` (ROS 2 params-file
format) and by ``-p name:=value``; each is coerced and range-checked by the
node's own code (:func:`airpulse_ros.params.resolve_parameters`).

The run is the node's own code path: :class:`airpulse_estimator.core.EstimatorCore`
built by its ``from_params``, fed in receive order with the bag's log times as
receive times, so the magnetometer and CPG freshness are decided as the node
decided them (docs/architecture.md, "Time").
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from airpulse_bringup.analysis.errors import AnalysisError
from airpulse_bringup.analysis.flightlog import FlightLog, open_log, stamp_s
from airpulse_bringup.analysis.legacy_log import MOUNTING_NOTE, LegacyLog

CSV_COLUMNS = ('t', 'roll', 'pitch', 'yaw', 'roll_rate', 'pitch_rate', 'yaw_rate', 'pitch_slow',
               'pitch_harmonic_amplitude', 'pitch_harmonic_phase', 'roll_slow', 'roll_harmonic_amplitude',
               'roll_harmonic_phase', 'rls_adaptive', 'accel_rejected', 'gyro_saturated',
               'qw', 'qx', 'qy', 'qz', 'altitude')
LEGACY_COLUMNS = ('legacy_pitch', 'legacy_pitch_slow', 'legacy_roll', 'legacy_roll_slow')



# --------------------------------------------------------------------------- parameters
def parameter_table():
    from airpulse_estimator.estimator_node import PARAMETERS

    return {p.name: p for p in PARAMETERS}


def resolve_parameters(params_file: str | None = None, overrides: list[str] | None = None,
                       node_name: str = 'estimator') -> dict[str, Any]:
    """The node's parameters: defaults <- params file section <- ``name:=value`` overrides, resolved,
    coerced and range-checked by :func:`airpulse_ros.params.resolve_parameters` as the node's are."""
    from airpulse_ros.params import ParameterRangeError
    from airpulse_ros.params import resolve_parameters as resolve

    table = parameter_table()
    given: dict[str, Any] = {}
    for item in overrides or []:
        name, sep, text = item.partition(':=')
        if not sep:
            name, sep, text = item.partition('=')
        if not sep or name not in table:
            raise AnalysisError(f'-p {item!r}: expected NAME:=VALUE with NAME one of {", ".join(table)}')
        try:
            given[name] = yaml.safe_load(text)
        except yaml.YAMLError:
            given[name] = text
    try:
        return resolve(node_name, list(table.values()), params_file, given)
    except (OSError, yaml.YAMLError) as exc:
        raise AnalysisError(f'--params-file {params_file}: {exc}') from None
    except ParameterRangeError as exc:
        raise AnalysisError(str(exc)) from None


# --------------------------------------------------------------------------- inputs
@dataclass
class EstimatorInput:
    """A flight's estimator inputs in receive order, each with its receive time ``rx`` [s] (a bag's
    log time; a legacy log's time): ('imu', rx, t, gyro, accel, frame, stamp_ns), ('mag', rx, xyz),
    ('cpg', rx, t, phase_left, phase_right, rate_left, rate_right, armed), ('baro', rx, pressure,
    stamp_ns); ``t`` is the header stamp [s]."""

    events: list[tuple]
    source: str
    legacy: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def read_legacy(log: LegacyLog, unwrap: bool = True) -> EstimatorInput:
    try:
        t, acc = log.body_accel_mps2()
        _, gyro = log.body_gyro_rad_s(unwrap=unwrap)
        _, raw = log.body_gyro_rad_s()
    except KeyError as exc:
        raise AnalysisError(str(exc)) from None
    notes = [MOUNTING_NOTE]
    if unwrap:
        fixed = int(np.count_nonzero(np.any(np.abs(gyro - raw) > 1e-9, axis=1)))
        notes.append(f'gyro wrap-around (655.36 deg/s) undone on {fixed} of {len(t)} samples '
                     '(--no-unwrap keeps it as logged)')
    from airpulse_bringup.analysis.import_csv import IMU_FRAME_ID

    events = [('imu', ti, ti, tuple(g), tuple(a), IMU_FRAME_ID, int(round(ti * 1e9)))
              for ti, g, a in zip(t.tolist(), gyro.tolist(), acc.tolist(), strict=True)]
    legacy = {}
    for key, fn in (('legacy_pitch', log.body_pitch_rad), ('legacy_pitch_slow', log.rls_pitch_rad),
                    ('legacy_roll', log.body_roll_rad), ('legacy_roll_slow', log.rls_roll_rad)):
        try:
            legacy[key] = fn()
        except KeyError:
            pass
    return EstimatorInput(events, f'legacy CSV {log.path}', legacy, notes)


def read_bag(log: FlightLog) -> EstimatorInput:
    if not log.rows('imu/data_raw'):
        raise AnalysisError(f'{log.path}: no imu/data_raw topic (has: {log.describe_topics()})')
    wanted = [n for n in ('imu/data_raw', 'imu/mag', 'cpg/state', 'baro/pressure') if log.rows(n)]
    events: list[tuple] = []
    skipped = 0
    for topic, msg, log_ns in log.messages:
        rx = log_ns * 1e-9   # the recorder's receive time stands for the estimator's
        try:
            if topic == 'imu/data_raw':
                st = msg.header.stamp
                w, a = msg.angular_velocity, msg.linear_acceleration
                events.append(('imu', rx, stamp_s(st), (float(w.x), float(w.y), float(w.z)),
                               (float(a.x), float(a.y), float(a.z)), str(msg.header.frame_id),
                               st.sec * 1_000_000_000 + st.nanosec))
            elif topic == 'imu/mag':
                f = msg.magnetic_field
                events.append(('mag', rx, (float(f.x), float(f.y), float(f.z))))
            elif topic == 'cpg/state':
                events.append(('cpg', rx, stamp_s(msg.header.stamp), float(msg.phase_left),
                               float(msg.phase_right), float(msg.phase_rate_left),
                               float(msg.phase_rate_right), bool(msg.armed)))
            elif topic == 'baro/pressure':
                st = msg.header.stamp
                events.append(('baro', rx, float(msg.fluid_pressure), st.sec * 1_000_000_000 + st.nanosec))
        except AttributeError:
            skipped += 1
    notes = [f'topics used: {", ".join(wanted)}']
    if skipped:
        notes.append(f'{skipped} messages without the expected fields skipped')
    return EstimatorInput(events, f'bag {log.path}', {}, notes)


def read_input(path: str | Path, unwrap: bool = True) -> EstimatorInput:
    log = open_log(path, ('imu', 'mag', 'cpg', 'baro'))
    if isinstance(log, LegacyLog):
        return read_legacy(log, unwrap)
    return read_bag(log)


# --------------------------------------------------------------------------- the run
@dataclass
class RunResult:
    rows: list[tuple]              # CSV_COLUMNS values per published estimate
    imu_meta: list[tuple]          # (stamp_ns, frame_id, accel body) per row, for the bag
    altitude: list[tuple]          # (stamp_ns, altitude m)
    counters: dict[str, int]
    seconds: float                 # flight span
    cpu_seconds: float


def run(flight: EstimatorInput, p: dict[str, Any]) -> RunResult:
    """Feed every event to the node's core (:class:`airpulse_estimator.core.EstimatorCore`) in receive
    order, on its receive time, as the node does; collect what the node would have published."""
    from airpulse_estimator.core import EstimatorCore

    core = EstimatorCore.from_params(p)
    est = core.estimator
    rows: list[tuple] = []
    meta: list[tuple] = []
    alts: list[tuple] = []
    alt_now: Any = ''
    rotate = est.mounting.apply
    t_first = t_last = None
    start = time.perf_counter()
    for ev in flight.events:
        kind = ev[0]
        if kind == 'imu':
            _, rx, t, gyro, accel, frame, stamp_ns = ev
            if not core.on_imu(t, gyro, accel, rx):
                continue
            if t_first is None:
                t_first = t
            t_last = t
            hp, hr = est.pitch_harmonic, est.roll_harmonic
            rows.append((t, est.roll, est.pitch, est.yaw, *est.rates, est.pitch_slow, hp[0], hp[1],
                         est.roll_slow, hr[0], hr[1], int(est.rls_adaptive), int(est.accel_rejected),
                         int(est.gyro_saturated), *est.q, alt_now))
            meta.append((stamp_ns, frame, rotate(*accel)))
        elif kind == 'mag':
            core.on_mag(ev[2], ev[1])
        elif kind == 'cpg':
            _, rx, t, phase_left, phase_right, rate_left, rate_right, armed = ev
            core.on_cpg(phase_left, phase_right, rate_left, rate_right, t, armed, rx)
        elif kind == 'baro':
            alt = core.on_baro(ev[2])
            if alt is not None:
                alt_now = alt
                alts.append((ev[3], alt))
    cpu = time.perf_counter() - start
    span = (t_last - t_first) if t_first is not None else 0.0
    return RunResult(rows, meta, alts, core.counters, span, cpu)


# --------------------------------------------------------------------------- outputs
def _fmt(v) -> str:
    if v == '' or v is None:
        return ''
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ''
    return str(v)


def legacy_columns(flight: EstimatorInput, t: np.ndarray) -> list[np.ndarray]:
    out = []
    for key in LEGACY_COLUMNS:
        if key in flight.legacy and len(flight.legacy[key][0]):
            tt, yy = flight.legacy[key]
            out.append(np.interp(t, tt, yy))
        else:
            out.append(np.full(len(t), np.nan))
    return out


def write_csv(path: Path, result: RunResult, flight: EstimatorInput) -> None:
    header = list(CSV_COLUMNS)
    extra = []
    if flight.legacy:
        header += LEGACY_COLUMNS
        t = np.array([r[0] for r in result.rows])
        extra = legacy_columns(flight, t)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, 'w', newline='') as fh:
            w = csv.writer(fh)
            w.writerow(header)
            for i, row in enumerate(result.rows):
                values = [_fmt(v) for v in row]
                values += [_fmt(float(col[i])) for col in extra]
                w.writerow(values)
    except OSError as exc:
        raise AnalysisError(f'{path}: cannot write: {exc.strerror}') from None


def write_bag(path: Path, result: RunResult, p: dict[str, Any]) -> dict[str, int]:
    from geometry_msgs.msg import PointStamped
    from sensor_msgs.msg import Imu

    from airpulse_bringup.recording.writer import BagWriter
    from airpulse_msgs.msg import AttitudeEstimate
    from airpulse_ros import COMMAND_QOS, SENSOR_QOS, ns_to_stamp

    try:
        writer = BagWriter(path)
    except (FileExistsError, OSError) as exc:
        raise AnalysisError(f'{path}: {exc}') from None
    d = p['orientation_stddev'] ** 2
    body_frame = p['body_frame_id']
    with writer:
        writer.add_topic('attitude', 'airpulse_msgs/msg/AttitudeEstimate', [COMMAND_QOS])
        writer.add_topic('imu/data', 'sensor_msgs/msg/Imu', [SENSOR_QOS])
        writer.add_topic('altitude', 'geometry_msgs/msg/PointStamped', [SENSOR_QOS])
        alts = iter(result.altitude)
        next_alt = next(alts, None)
        for row, (stamp_ns, frame, accel) in zip(result.rows, result.imu_meta, strict=True):
            while next_alt is not None and next_alt[0] <= stamp_ns:
                a = PointStamped()
                a.header.stamp = ns_to_stamp(max(0, next_alt[0]))
                a.point.z = float(next_alt[1])
                writer.write_message('altitude', a, max(0, next_alt[0]))
                next_alt = next(alts, None)
            stamp = ns_to_stamp(max(0, stamp_ns))
            fid = body_frame or frame
            att = AttitudeEstimate()
            att.header.stamp = stamp
            att.header.frame_id = fid
            (_, att.roll, att.pitch, att.yaw, att.roll_rate, att.pitch_rate, att.yaw_rate, att.pitch_slow,
             att.pitch_harmonic_amplitude, att.pitch_harmonic_phase, att.roll_slow,
             att.roll_harmonic_amplitude, att.roll_harmonic_phase, adaptive, rejected, saturated,
             qw, qx, qy, qz, _) = row
            att.rls_adaptive, att.accel_rejected, att.gyro_saturated = bool(adaptive), bool(rejected), \
                bool(saturated)
            writer.write_message('attitude', att, max(0, stamp_ns))
            imu = Imu()
            imu.header.stamp = stamp
            imu.header.frame_id = fid
            imu.orientation.w, imu.orientation.x, imu.orientation.y, imu.orientation.z = qw, qx, qy, qz
            imu.orientation_covariance = [d, 0.0, 0.0, 0.0, d, 0.0, 0.0, 0.0, d]
            imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = \
                att.roll_rate, att.pitch_rate, att.yaw_rate
            ax, ay, az = (v if math.isfinite(v) else 0.0 for v in accel)
            imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = ax, ay, az
            imu.angular_velocity_covariance[0] = -1.0    # unknown (not in the input summary)
            imu.linear_acceleration_covariance[0] = -1.0
            writer.write_message('imu/data', imu, max(0, stamp_ns))
    return writer.topic_counts


# --------------------------------------------------------------------------- command
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog='airpulse estimate',
        description='Run the estimator (Madgwick + wingbeat RLS) over a recorded flight, faster than real '
                    'time, and write its outputs to a CSV or a bag.')
    ap.add_argument('input', help='bag directory / .mcap with imu/data_raw, or a legacy ground-station .csv')
    ap.add_argument('-o', '--output', required=True,
                    help='OUTPUT.csv, or a bag directory (anything not ending in .csv)')
    ap.add_argument('--csv', dest='csv_too', help='with a bag OUTPUT: also write this CSV')
    ap.add_argument('--params-file', help='ROS 2 params file; its `estimator` section is used')
    ap.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                    help='override one estimator parameter (repeatable)')
    ap.add_argument('--no-unwrap', action='store_true',
                    help='legacy CSV: keep the gyro as logged (wrapped modulo 655.36 deg/s)')
    args = ap.parse_args(argv)
    # bad input (AnalysisError, OSError) ends in one line at the `airpulse` dispatcher (flight/cli.py)
    p = resolve_parameters(args.params_file, args.param)
    flight = read_input(args.input, unwrap=not args.no_unwrap)
    print(f'airpulse estimate: {flight.source}')
    for note in flight.notes:
        print(f'  {note}')
    result = run(flight, p)
    if not result.rows:
        raise AnalysisError(f'{args.input}: no IMU sample produced an estimate '
                            f'(counters: {result.counters})')
    out = Path(args.output)
    written = []
    if out.suffix.lower() == '.csv':
        write_csv(out, result, flight)
        written.append(f'{out} ({len(result.rows)} rows)')
    else:
        counts = write_bag(out, result, p)
        written.append(f'{out} (bag: ' + ', '.join(f'{k} {v}' for k, v in counts().items()) + ')')
        if args.csv_too:
            write_csv(Path(args.csv_too), result, flight)
            written.append(f'{args.csv_too} ({len(result.rows)} rows)')
    c = result.counters
    speed = result.seconds / result.cpu_seconds if result.cpu_seconds > 0 else math.inf
    print(f'  {c["published"]} estimates from {c["samples"]} IMU samples over {result.seconds:.2f} s of '
          f'flight in {result.cpu_seconds:.3f} s CPU ({speed:.0f}x real time)')
    print('  counters: ' + ', '.join(f'{k}={v}' for k, v in c.items()))
    if flight.legacy and result.rows:
        t = np.array([r[0] for r in result.rows])
        keep = t - t[0] > 1.0
        lp, lps, _, _ = legacy_columns(flight, t)
        ours_pitch = np.array([r[2] for r in result.rows])
        ours_slow = np.array([r[7] for r in result.rows])
        for label, a, b in (('pitch vs onboard roll_6', ours_pitch, lp),
                            ('pitch_slow vs onboard LRS_pitch', ours_slow, lps)):
            ok = keep & np.isfinite(b)
            if ok.any():
                rmse = math.degrees(float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2))))
                print(f'  RMSE {label} (after 1 s): {rmse:.2f} deg')
    for w in written:
        print(f'  wrote {w}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
