"""``airpulse estimate``: the estimator over a recorded flight (bag or legacy CSV), to CSV or bag."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from airpulse_bringup.analysis.estimate_offline import CSV_COLUMNS, LEGACY_COLUMNS, main
from airpulse_bringup.flight.cli import main as airpulse
from airpulse_estimator.bench import synthetic_flight, tilt_error_rad
from tests.conftest import FLIGHT_LOG

TRIAL = FLIGHT_LOG
T0_NS = 1_700_000_000 * 10**9


def read_csv(path):
    with open(path, newline='') as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def make_bag(path: Path, seconds=6.0, with_cpg=True, bad_rows=()):
    """A bag of a synthetic flight: imu/data_raw (+ cpg/state, baro/pressure) with known truth."""
    from sensor_msgs.msg import FluidPressure, Imu

    from airpulse_bringup.recording.writer import BagWriter
    from airpulse_msgs.msg import CpgState
    from airpulse_ros import ns_to_stamp

    fl = synthetic_flight(seconds=seconds, seed=5)
    w = 2 * math.pi * 3.25
    with BagWriter(path) as bag:
        for i, (t, g, a) in enumerate(zip(fl['t'].tolist(), fl['gyro'].tolist(), fl['accel'].tolist(),
                                          strict=True)):
            ns = T0_NS + int(round(t * 1e9))
            if with_cpg:
                c = CpgState()
                c.header.stamp = ns_to_stamp(ns - 2_000_000)
                c.phase_left = c.phase_right = w * (t - 0.002)
                c.phase_rate_left = c.phase_rate_right = w
                c.armed = True
                bag.write_message('cpg/state', c, ns - 2_000_000)
            m = Imu()
            m.header.stamp = ns_to_stamp(ns)
            m.header.frame_id = 'imu_link'
            if i in bad_rows:
                a = [math.nan, 0.0, 0.0]
            m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = g
            m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = a
            bag.write_message('imu/data_raw', m, ns)
            if i % 4 == 0:
                b = FluidPressure()
                b.header.stamp = ns_to_stamp(ns)
                b.fluid_pressure = 100_000.0 - 12.0 * t     # climbing ~1 m/s
                bag.write_message('baro/pressure', b, ns)
    return fl


def test_bag_in_bag_and_csv_out(tmp_path, capsys):
    from airpulse_bringup.recording.reader import load_topics

    fl = make_bag(tmp_path / 'flight', bad_rows=(100, 101))
    out_bag, out_csv = tmp_path / 'estimated', tmp_path / 'estimated.csv'
    assert main([str(tmp_path / 'flight'), '-o', str(out_bag), '--csv', str(out_csv)]) == 0
    printed = capsys.readouterr().out
    assert 'accel_rejected=2' in printed and 'x real time' in printed
    n = len(fl['t'])
    msgs = load_topics(out_bag, ['attitude', 'imu/data', 'altitude'])
    assert len(msgs['attitude']) == n and len(msgs['imu/data']) == n
    # header.stamp of every estimate = its IMU sample's stamp
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs['attitude']]
    assert stamps == [T0_NS + int(round(t * 1e9)) for t in fl['t'].tolist()]
    assert all(m.rls_adaptive for _, m in msgs['attitude'])           # phase from cpg/state
    assert [m.accel_rejected for _, m in msgs['attitude']].count(True) == 2
    q = np.array([[m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z]
                  for _, m in msgs['imu/data']])
    err = np.degrees(tilt_error_rad(q, fl['q_true']))[100:]
    assert np.sqrt(np.mean(err ** 2)) < 4.0
    alt = [m.point.z for _, m in msgs['altitude']]
    assert alt and alt[-1] == pytest.approx(12.0 * 5.9 * 0.0833, rel=0.15)   # ~0.083 m/Pa
    header, rows = read_csv(out_csv)
    assert header == list(CSV_COLUMNS) and len(rows) == n
    col = {name: i for i, name in enumerate(header)}
    slow = np.array([float(r[col['pitch_slow']]) for r in rows])
    raw_rms = np.sqrt(np.mean((fl['pitch'] - fl['pitch_slow'])[200:] ** 2))     # the wingbeat, ~18 deg
    assert np.sqrt(np.mean((slow - fl['pitch_slow'])[200:] ** 2)) < 0.4 * raw_rms
    for r in rows:           # blank or finite, never nan/inf
        assert all(v == '' or math.isfinite(float(v)) for v in r)


def test_legacy_csv_in_csv_out(tmp_path, capsys):
    out = tmp_path / 'trial2.csv'
    assert main([str(TRIAL), '-o', str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'forward = -ay' in printed            # the mounting is said
    assert 'wrap-around' in printed and 'RMSE pitch_slow vs onboard LRS_pitch' in printed
    header, rows = read_csv(out)
    assert header == list(CSV_COLUMNS) + list(LEGACY_COLUMNS)
    assert len(rows) == 1983
    col = {name: i for i, name in enumerate(header)}
    t = np.array([float(r[col['t']]) for r in rows])
    assert np.all(np.diff(t) > 0) and t[-1] - t[0] == pytest.approx(20.1, abs=0.2)
    legacy_pitch = np.array([float(r[col['legacy_pitch']]) for r in rows])
    assert np.degrees(np.std(legacy_pitch)) == pytest.approx(24.4, abs=1.0)
    ours = np.array([float(r[col['pitch']]) for r in rows])
    assert np.all(np.isfinite(ours))
    # our replay follows the board's pitch, if loosely (the log holds a wrapped, decimated gyro)
    assert np.corrcoef(ours[100:], legacy_pitch[100:])[0, 1] > 0.6


def test_params_file_and_overrides(tmp_path, capsys):
    make_bag(tmp_path / 'flight', seconds=2.0, with_cpg=True)
    params = tmp_path / 'p.yaml'
    params.write_text('estimator:\n  ros__parameters:\n    rls_use_cpg_phase: false\n    gain: 0.2\n')
    out = tmp_path / 'o.csv'
    assert main([str(tmp_path / 'flight'), '-o', str(out), '--params-file', str(params),
                 '-p', 'rls_roll:=false']) == 0
    header, rows = read_csv(out)
    col = {name: i for i, name in enumerate(header)}
    assert all(r[col['rls_adaptive']] == '0' for r in rows)
    assert all(r[col['roll_slow']] == r[col['roll']] for r in rows)   # RLS on roll disabled
    assert 'cpg_phase_used=0' in capsys.readouterr().out


@pytest.mark.parametrize('args, message', [
    (['-p', 'gain:=-1'], "'gain' = -1.0 is out of range"),
    (['-p', 'nope:=1'], 'NAME one of'),
    (['-p', 'use_mag:=3'], 'allowed: a bool'),
])
def test_bad_parameters_are_refused(tmp_path, capsys, args, message):
    make_bag(tmp_path / 'flight', seconds=0.2, with_cpg=False)
    assert airpulse(['estimate', str(tmp_path / 'flight'), '-o', str(tmp_path / 'o.csv'), *args]) == 2
    assert message in capsys.readouterr().err


def test_bad_inputs_are_reported(tmp_path, capsys):
    assert airpulse(['estimate', str(tmp_path / 'missing'), '-o', str(tmp_path / 'o.csv')]) == 2
    assert 'no such file' in capsys.readouterr().err
    broken = tmp_path / 'broken.csv'
    broken.write_text('ax_x,ax_y\n1000,0.1\n1010,abc\n')
    assert airpulse(['estimate', str(broken), '-o', str(tmp_path / 'o.csv')]) == 2
    assert 'broken.csv:3' in capsys.readouterr().err
    from std_msgs.msg import Float64

    from airpulse_bringup.recording.writer import BagWriter

    with BagWriter(tmp_path / 'other') as bag:
        bag.write_message('something', Float64(data=1.0), T0_NS)
    assert airpulse(['estimate', str(tmp_path / 'other'), '-o', str(tmp_path / 'o.csv')]) == 2
    assert 'no imu/data_raw' in capsys.readouterr().err
    # an existing, non-empty output bag is not overwritten
    make_bag(tmp_path / 'flight', seconds=0.2, with_cpg=False)
    assert airpulse(['estimate', str(tmp_path / 'flight'), '-o', str(tmp_path / 'other')]) == 2
    assert 'already exists' in capsys.readouterr().err
