"""airpulse compare (the twin fit of a simulated flight against a real one) and the replayed
reference of airpulse sim --reference-from, on the example real log and on designed bags."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from airpulse_bringup.analysis import compare as cmp
from airpulse_bringup.analysis.errors import AnalysisError
from airpulse_bringup.flight import replay
from tests.conftest import FLIGHT_LOG


def test_twin_fit_is_the_paper_fit_definition():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert cmp.twin_fit(y, y) == pytest.approx(100.0)
    assert cmp.twin_fit(np.full(4, 2.5), y) == pytest.approx(0.0)       # the mean: 0 %
    assert cmp.twin_fit(y + 1.0, y) == pytest.approx(100.0 * (1.0 - 2.0 / math.sqrt(5.0)))


def test_replayed_reference_of_the_example_log():
    """Target_pitch over the flapping interval (4.90..18.31 s of the log): -34 deg, a 1 deg/step
    ramp to -6 deg after 6 s, ..., released at the hand-held pitch before the flapping starts."""
    r = replay.reference_from_log(FLIGHT_LOG)
    assert r.duration_s == pytest.approx(13.41, abs=0.05)
    assert r.step_times[0] == 0.0 and np.all(np.diff(r.step_times) > 0)
    assert r.step_pitch_deg[0] == -34.0
    assert min(r.step_pitch_deg) == -34.0 and max(r.step_pitch_deg) == -6.0
    assert 5.5 < r.step_times[1] < 6.5                      # the first change, 6 s into the flight
    assert -30.0 < r.initial_pitch_deg < -15.0               # roll_6 in the hand (-22.6 deg)
    o = r.overrides()
    assert o['attitude_controller']['profile'] == 'step'
    assert len(o['attitude_controller']['step_times']) == len(o['attitude_controller']['step_pitch_deg'])
    assert o['sim_board']['initial_pitch_deg'] == r.initial_pitch_deg
    c = o['attitude_controller']          # the board's own PID, from its command, in our stroke terms
    assert c['pitch_ki'] == pytest.approx(0.45 * 0.62, abs=0.05) and 0.6 < c['pitch_integral_limit_deg'] < 1.1
    assert c['delta_s_max_deg'] == pytest.approx(15.0 * 0.62, abs=0.5)


def test_real_log_against_itself_fits_100_percent(tmp_path):
    doc = cmp.compare(FLIGHT_LOG, FLIGHT_LOG, with_identify=False)
    assert doc['pitch_fit_pct'] == pytest.approx(100.0) and doc['pitch_rmse_deg'] == pytest.approx(0.0)
    assert doc['yaw_rmse_deg'] == pytest.approx(0.0) and doc['reference_rmse_deg'] == 0.0
    real = doc['body']['real']
    # the paper's numbers for this flight (Results, Fig. 5A and G)
    assert real['accel_mean_g'] == pytest.approx(1.594, abs=0.05)
    assert real['accel_std_g'] == pytest.approx(0.816, abs=0.05)
    assert real['forward_mean_g'] == pytest.approx(0.32, abs=0.05)
    assert real['power_w'] == pytest.approx(5.88, abs=0.15)
    assert 3.1 < real['wingbeat_hz'] < 3.4
    w = real['waveforms']['pitch_deg']
    assert w['cycles'] > 30 and 15.0 < w['phase_std'] < 40.0           # the wingbeat pitch swing
    assert doc['power_error_pct'] == pytest.approx(0.0)


def _designed_bag(path, t_shift=0.0, pitch_bias_deg=0.0):
    """A flight of our topics: slow pitch following the log's reference with a lag, a wingbeat."""
    from sensor_msgs.msg import Imu

    from airpulse_bringup.recording.writer import BagWriter
    from airpulse_msgs.msg import AttitudeEstimate, ControllerStatus, Modulation, PowerStatus, ServoCommand
    from airpulse_ros.stamps import ns_to_stamp

    r = replay.reference_from_log(FLIGHT_LOG)
    t0 = 1_765_000_000 * 10**9
    slow = math.radians(r.step_pitch_deg[0])
    with BagWriter(path) as w:
        for k in range(1500):
            t = k / 100.0 - 1.0 - t_shift          # flight starts at 1 s (+ t_shift) of the bag
            ns = t0 + k * 10_000_000
            stamp = ns_to_stamp(ns)
            armed = 0.0 <= t <= 13.0
            i = max(0, int(np.searchsorted(r.step_times, max(t, 0.0), 'right')) - 1)
            ref = math.radians(r.step_pitch_deg[i])
            slow += (ref - slow) * 0.01 / 0.5
            wing = math.sin(2 * math.pi * 3.25 * t)
            att = AttitudeEstimate(pitch=slow + math.radians(25.0) * wing, roll=0.0, yaw=0.0,
                                   pitch_slow=slow + math.radians(pitch_bias_deg))
            att.header.stamp = stamp
            w.write_message('attitude', att, ns)
            st = ControllerStatus(armed=armed, pitch_reference=ref)
            st.header.stamp = stamp
            w.write_message('control/status', st, ns)
            mod = Modulation(channel=0, armed=armed)
            mod.header.stamp = stamp
            w.write_message('control/modulation', mod, ns)
            y = -0.78 * math.sin(2 * math.pi * 3.25 * t) if armed else 0.0
            cmd = ServoCommand(angle=[y, -y], armed=armed, sequence=k)
            cmd.header.stamp = stamp
            w.write_message('servo/command', cmd, ns)
            pw = PowerStatus(bus_voltage=8.2, servo_current=[0.4, 0.4], power=6.0 if armed else 0.1)
            pw.header.stamp = stamp
            w.write_message('board/power', pw, ns)
            imu = Imu()
            imu.header.stamp = stamp
            imu.linear_acceleration.x = 9.80665 * (0.3 + wing)
            imu.linear_acceleration.z = 9.80665
            w.write_message('imu/data_raw', imu, ns)


@pytest.mark.slow
def test_compare_aligns_flights_at_their_start(tmp_path, capsys):
    a, b = tmp_path / 'a', tmp_path / 'b'
    _designed_bag(a)
    _designed_bag(b, t_shift=2.0, pitch_bias_deg=1.0)       # starts 2 s later in its bag, 1 deg off
    doc = cmp.compare(a, b, with_identify=False)
    assert doc['reference_rmse_deg'] < 0.2          # aligned references (to a sample on the ramps)
    assert doc['pitch_rmse_deg'] == pytest.approx(1.0, abs=0.02)
    assert 50.0 < doc['pitch_fit_pct'] < 100.0
    assert doc['body']['sim']['power_w'] == pytest.approx(6.0)
    assert doc['body']['sim']['forward_mean_g'] == pytest.approx(0.3, abs=0.02)
    # the command: JSON keys, a figure, a clear error on a log without a flight
    out, png = tmp_path / 'c.json', tmp_path / 'c.png'
    assert cmp.main([str(a), str(FLIGHT_LOG), '--no-identify', '--json', str(out), '--plot', str(png)]) == 0
    got = json.loads(out.read_text())
    for key in ('pitch_fit_pct', 'pitch_rmse_deg', 'yaw_fit_pct', 'yaw_rmse_deg', 'accel_mean_g_sim',
                'accel_mean_g_real', 'forward_mean_g_sim', 'power_w_real', 'power_error_pct'):
        assert key in got, key
    assert png.stat().st_size > 20_000
    assert 'twin fit' in capsys.readouterr().out
    assert cmp.main([str(tmp_path / 'nothing'), str(FLIGHT_LOG)]) == 2
    assert 'no such file' in capsys.readouterr().err
    with pytest.raises(AnalysisError):
        replay.reference_from_log(tmp_path / 'nothing')


def test_sim_reference_from_a_log_without_a_flight_is_refused(tmp_path, capsys):
    from airpulse_bringup.flight import commands

    rc = commands.sim_main(['--reference-from', str(tmp_path / 'nothing.csv'), '--bag', str(tmp_path / 'b'),
                            '--domain-id', '121'])
    assert rc == 2
    err = capsys.readouterr().err
    assert '--reference-from' in err and 'nothing.csv' in err and 'Traceback' not in err
