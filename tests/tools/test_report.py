"""airpulse report: Fig. 5-style figures and the summary, on the imported example log and on a
synthetic bag shaped like a recorded sim flight (our topics), whose numbers are known by design."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from airpulse_bringup.analysis import import_csv, metrics, report
from airpulse_bringup.flight.cli import main as airpulse

FIGURES = ('pitch.png', 'yaw.png', 'servo.png', 'power.png', 'accel.png')
G0 = 9.80665


def assert_nontrivial_png(path: Path) -> None:
    """A real picture: PNG signature, a sensible size, and enough ink with contrast."""
    from matplotlib.image import imread

    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n', path
    assert len(data) > 20_000, (path, len(data))
    img = imread(path)[..., :3]
    assert img.shape[0] > 300 and img.shape[1] > 600, img.shape
    gray = img.mean(axis=2)
    assert gray.std() > 0.05, (path, gray.std())
    assert np.mean(gray < 0.9) > 0.02, path          # drawn pixels, not a blank canvas
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50, path   # lines, text, colours


# ---- the example legacy log -----------------------------------------------------------------------

@pytest.fixture(scope='module')
def legacy_report(flight_log, tmp_path_factory):
    """`airpulse import-csv` then `airpulse report BAG -o DIR` on the example flight log."""
    root = tmp_path_factory.mktemp('legacy')
    bag = root / 'trial2'
    log = flight_log
    assert import_csv.main([str(log), str(bag)]) == 0
    out = root / 'report'
    assert report.main([str(bag), '-o', str(out)]) == 0
    return json.loads((out / 'summary.json').read_text()), out


@pytest.mark.slow
def test_legacy_log_figures_and_summary(legacy_report):
    summary, out = legacy_report
    for name in FIGURES:
        assert_nontrivial_png(out / name)
    assert summary['skipped'] == {}
    assert sorted(Path(p).name for p in summary['figures']) == sorted(FIGURES)

    # the flight is the flapping interval of the log (servo pulses away from 1400/1600 us)
    assert summary['flight_from'] == 'servo/command armed'
    assert summary['flight_start_s'] == pytest.approx(4.90, abs=0.05)
    assert summary['flight_end_s'] == pytest.approx(18.31, abs=0.05)
    assert summary['attitude_topic'] == 'legacy/attitude' and summary['channel'] == 'offset'
    # the paper's numbers for this flight (Results, Fig. 5 A and G): mean power 5.88 W; forward
    # 0.32 +- 1.027 g, vertical 0.74 +- 1.203 g, magnitude 1.594 +- 0.816 g
    assert summary['mean_power_w'] == pytest.approx(5.88, abs=0.15)
    acc = summary['accel_g']
    assert acc['mean'][0] == pytest.approx(0.32, abs=0.05) and acc['std'][0] == pytest.approx(1.027, abs=0.05)
    assert acc['mean'][2] == pytest.approx(0.74, abs=0.05) and acc['std'][2] == pytest.approx(1.203, abs=0.05)
    assert acc['magnitude_mean'] == pytest.approx(1.594, abs=0.05)
    assert acc['magnitude_std'] == pytest.approx(0.816, abs=0.05)
    # wingbeat ~3.25 Hz (data README: 3.23 Hz), large raw oscillation, slow pitch much calmer
    assert 3.1 < summary['oscillation_frequency_hz'] < 3.4
    assert summary['oscillation_amplitude_deg'] > 20
    assert summary['pitch']['slow_std_deg'] < summary['pitch']['std_deg'] / 2
    # tracking: the slow pitch follows the reference far better than the raw pitch
    p = summary['pitch']
    assert p['settled_samples'] > 500
    assert 0 < summary['pitch_rmse_deg'] < 10 < summary['pitch_raw_rmse_deg']
    assert p['reference_min_deg'] == pytest.approx(-34) and p['reference_max_deg'] == pytest.approx(-6)
    assert summary['link_errors'] is None   # a legacy log has no link status


def test_printed_summary(legacy_report):
    summary, _ = legacy_report
    text = metrics.format_summary(summary)
    assert f'pitch tracking RMSE {summary["pitch_rmse_deg"]:.2f} deg' in text
    assert f'mean power          {summary["mean_power_w"]:.2f} W' in text
    assert 'settling: samples from 2 s after the flight start' in text
    assert 'no board/link' in text


# ---- a synthetic sim-like flight -----------------------------------------------------------------

F_WB = 3.25          # wingbeat [Hz]
AMP_DEG = 20.0       # raw-pitch wingbeat amplitude
BIAS_DEG = 1.5       # slow pitch - reference, once settled
ARM, DISARM, STEP, END = 1.0, 11.0, 6.0, 12.0   # [s]
I_LEFT, I_RIGHT = 0.35, 0.37
YAW_REF, YAW_ERR_DEG = 3.13, 2.0   # across +-pi: the yaw error must be wrapped


def make_sim_bag(path: Path, failsafe: tuple[float, float] | None = None) -> None:
    """A designed flight; ``failsafe=(t0, t1)``: the controller in failsafe over [t0, t1), then the
    slow pitch 10 deg off for 1.5 s while the loop re-settles."""
    from sensor_msgs.msg import Imu

    from airpulse_bringup.recording.writer import BagWriter
    from airpulse_msgs.msg import (
        AttitudeEstimate,
        AttitudeSetpoint,
        ControllerStatus,
        LinkStatus,
        Modulation,
        PowerStatus,
        ServoCommand,
    )
    from airpulse_ros.stamps import ns_to_stamp

    t0 = 1_765_000_000 * 10**9
    with BagWriter(path) as w:
        for k in range(int(END * 100)):
            t = k / 100.0
            ns = t0 + k * 10_000_000
            stamp = ns_to_stamp(ns)
            armed = ARM <= t <= DISARM
            ref = math.radians(-34.0 if t < STEP else -20.0)
            lag = math.radians(14.0) * math.exp(-(t - STEP) / 0.1) if t >= STEP else 0.0
            slow = ref - lag + math.radians(BIAS_DEG)
            in_failsafe = failsafe is not None and failsafe[0] <= t < failsafe[1]
            if failsafe is not None and failsafe[0] <= t < failsafe[1] + 1.5:
                slow += math.radians(10.0)
            wing = math.sin(2 * math.pi * F_WB * t)
            pitch = slow + math.radians(AMP_DEG) * wing
            yaw = math.remainder(YAW_REF + math.radians(YAW_ERR_DEG), 2 * math.pi)   # wrapped: about -3.12
            att = AttitudeEstimate(pitch=pitch, pitch_slow=slow, roll=0.0, yaw=yaw)
            att.header.stamp = stamp
            w.write_message('attitude', att, ns)
            st = ControllerStatus(armed=armed, pitch_reference=ref, pitch_feedback=slow,
                                  pitch_error=ref - slow, channel=0, yaw_reference=YAW_REF,
                                  failsafe=in_failsafe)
            st.header.stamp = stamp
            w.write_message('control/status', st, ns)
            sp = AttitudeSetpoint(pitch=ref, yaw=YAW_REF, track_yaw=True)
            sp.header.stamp = stamp
            w.write_message('attitude/setpoint', sp, ns)
            mod = Modulation(channel=0, armed=armed, delta_s=0.6 * (ref - slow))
            mod.header.stamp = stamp
            w.write_message('control/modulation', mod, ns)
            swing = 700.0 * wing if armed else 0.0
            cmd = ServoCommand(pulse_us=[int(1400 + swing), int(1600 - swing)], armed=armed, sequence=k)
            cmd.header.stamp = stamp
            w.write_message('servo/command', cmd, ns)
            cur = (I_LEFT, I_RIGHT) if armed else (0.01, 0.01)
            pw = PowerStatus(bus_voltage=8.2, servo_current=list(cur), power=8.2 * sum(cur))
            pw.header.stamp = stamp
            w.write_message('board/power', pw, ns)
            imu = Imu()
            imu.header.stamp = stamp
            imu.linear_acceleration.x = 0.3 * G0 + (G0 * wing if armed else 0.0)
            imu.linear_acceleration.z = G0
            w.write_message('imu/data_raw', imu, ns)
            if k % 100 == 0:
                link = LinkStatus(connected=True, frames_rx=1000 * k, crc_errors=k // 300,
                                  dropped_sequence=2 if k > 500 else 0, rx_frame_rate=400.0)
                link.header.stamp = stamp
                w.write_message('board/link', link, ns)


@pytest.fixture(scope='module')
def sim_report(tmp_path_factory):
    bag = tmp_path_factory.mktemp('sim') / 'flight'
    make_sim_bag(bag)
    return report.write_report(bag), bag


@pytest.mark.slow
def test_sim_flight_numbers_by_design(sim_report):
    summary, bag = sim_report
    out = bag / 'report'   # the default output directory, as `airpulse sim` uses it
    for name in FIGURES:
        assert_nontrivial_png(out / name)
    assert json.loads((out / 'summary.json').read_text()) == summary
    assert summary['attitude_topic'] == 'attitude' and summary['reference_topic'] == 'control/status'
    assert summary['modulation_topic'] == 'control/modulation'
    assert summary['flight_from'] == 'control/status armed'
    assert (summary['flight_start_s'], summary['flight_end_s']) == pytest.approx((ARM, DISARM), abs=0.011)

    p = summary['pitch']
    # settled: from ARM + 2 s to DISARM, minus the 2 s after the step: 8 s - 2 s = 6 s of 100 Hz samples
    assert p['settled_samples'] == pytest.approx(600, abs=3)
    assert summary['pitch_rmse_deg'] == pytest.approx(BIAS_DEG, abs=1e-3)   # the lag is gone 2 s after
    assert p['mean_error_deg'] == pytest.approx(BIAS_DEG, abs=1e-3)
    raw = math.hypot(BIAS_DEG, AMP_DEG / math.sqrt(2))
    assert summary['pitch_raw_rmse_deg'] == pytest.approx(raw, rel=0.02)
    assert summary['oscillation_frequency_hz'] == pytest.approx(F_WB, abs=0.02)
    assert summary['oscillation_amplitude_deg'] == pytest.approx(AMP_DEG, rel=0.01)
    assert summary['mean_power_w'] == pytest.approx(8.2 * (I_LEFT + I_RIGHT), rel=1e-9)
    assert summary['power']['mean_current_a'] == pytest.approx([I_LEFT, I_RIGHT])
    assert summary['accel_g']['mean'][0] == pytest.approx(0.3, abs=0.01)
    assert summary['accel_g']['std'][0] == pytest.approx(1 / math.sqrt(2), abs=0.01)
    # link errors: the last board/link status (k = 1100): crc 3 + dropped 2
    assert summary['link_errors'] == 5
    assert summary['link']['crc_errors'] == 3 and summary['link']['dropped_sequence'] == 2
    assert summary['controller']['failsafe_count'] == 0
    # yaw tracked: constant reference, settled from ARM + 2 s to DISARM
    assert summary['yaw']['settled_samples'] == pytest.approx(800, abs=3)
    assert summary['yaw']['rmse_deg'] == pytest.approx(YAW_ERR_DEG, abs=1e-6)
    assert summary['yaw']['max_abs_error_deg'] == pytest.approx(YAW_ERR_DEG, abs=1e-6)


def test_yaw_is_the_heading_through_minus_90_pitch(tmp_path):
    """The wingbeat swings the pitch through -90 deg: the message's Euler yaw flips by ~180 deg there,
    the report's yaw (the heading, the twist about the world vertical) stays on the designed 2 deg."""
    from airpulse_bringup.recording.writer import BagWriter
    from airpulse_estimator.madgwick import quat_multiply, quat_to_euler
    from airpulse_msgs.msg import AttitudeEstimate, ControllerStatus
    from airpulse_ros.stamps import ns_to_stamp

    heading = math.radians(40.0 + YAW_ERR_DEG)
    twist = (math.cos(0.5 * heading), 0.0, 0.0, math.sin(0.5 * heading))
    axis = np.array([0.1, 1.0, 0.0]) / math.hypot(0.1, 1.0)      # horizontal: a swing, no twist
    t0, yaw_off = 1_765_000_000 * 10**9, 0.0
    with BagWriter(tmp_path / 'flight') as w:
        for k in range(600):
            ns = t0 + k * 10_000_000
            angle = math.radians(-55.0 + 45.0 * math.sin(2 * math.pi * F_WB * k / 100.0))
            swing = (math.cos(0.5 * angle), *(math.sin(0.5 * angle) * axis))
            roll, pitch, yaw = quat_to_euler(*quat_multiply(twist, swing))
            yaw_off = max(yaw_off, abs(math.remainder(yaw - heading, 2 * math.pi)))
            att = AttitudeEstimate(roll=roll, pitch=pitch, pitch_slow=math.radians(-55.0), yaw=yaw)
            att.header.stamp = ns_to_stamp(ns)
            w.write_message('attitude', att, ns)
            st = ControllerStatus(armed=True, pitch_reference=math.radians(-55.0),
                                  yaw_reference=math.radians(40.0))
            st.header.stamp = ns_to_stamp(ns)
            w.write_message('control/status', st, ns)
    assert yaw_off > math.radians(120.0)                          # the Euler yaw flips
    summary = metrics.summarize(tmp_path / 'flight')
    assert summary['yaw']['rmse_deg'] == pytest.approx(YAW_ERR_DEG, abs=1e-6)
    assert summary['yaw']['max_abs_error_deg'] == pytest.approx(YAW_ERR_DEG, abs=1e-6)


@pytest.mark.slow   # among the slowest of tests/tools: make test runs it, make test-fast not
def test_resettling_after_a_failsafe_is_not_tracking(tmp_path):
    bag = tmp_path / 'flight'
    make_sim_bag(bag, failsafe=(8.0, 8.2))
    summary = metrics.summarize(bag)
    # 600 settled samples without it, minus 0.2 s in failsafe and the 2 s after it ended
    assert summary['pitch']['settled_samples'] == pytest.approx(600 - 20 - 200, abs=3)
    assert summary['pitch_rmse_deg'] == pytest.approx(BIAS_DEG, abs=1e-3)
    # with a shorter exclusion the re-settling error is counted
    short = metrics.summarize(bag, step_exclusion_s=1.0)
    assert short['pitch_rmse_deg'] > BIAS_DEG + 2.0


def test_within_after():
    t = np.arange(0.0, 5.0, 0.5)
    assert list(t[metrics.within_after(t, np.array([1.0, 3.2]), 1.0)]) == [1.0, 1.5, 3.5, 4.0]
    assert not metrics.within_after(t, np.zeros(0), 1.0).any()


def test_settled_mask_definition():
    t = np.arange(0.0, 10.0, 0.5)
    t_ref = np.array([0.0, 4.0, 4.5, 8.0])
    ref = np.array([0.0, 0.1, 0.2, 0.2])   # a two-sample ramp at 4.0..4.5 s, then constant
    mask = metrics.settled_mask(t, t_ref, ref, t_start=1.0, settle_s=2.0, step_exclusion_s=1.0)
    assert list(t[mask]) == [3.0, 3.5, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 8.5, 9.0, 9.5]


def test_bag_without_attitude_is_refused(tmp_path, capsys):
    from airpulse_bringup.recording.writer import BagWriter
    from airpulse_msgs.msg import PowerStatus

    with BagWriter(tmp_path / 'b') as w:
        w.write_message('board/power', PowerStatus(bus_voltage=8.2), 10**18)
    assert airpulse(['report', str(tmp_path / 'b')]) == 2
    err = capsys.readouterr().err
    assert 'no attitude estimate' in err and 'board/power' in err
