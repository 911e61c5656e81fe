"""Madgwick filter, the per-sample estimator loop, mounting and barometric altitude (ROS-free)."""

import math

import numpy as np
import pytest

from airpulse_estimator.altitude import BaroAltitude, pressure_altitude
from airpulse_estimator.bench import synthetic_flight, tilt_error_rad
from airpulse_estimator.madgwick import (
    AttitudeEstimator,
    Madgwick,
    euler_to_quat,
    orientation_from_vectors,
    quat_rotate,
    quat_to_euler,
)
from airpulse_estimator.mounting import (
    LEGACY_BOARD_RPY_DEG,
    SensorToBody,
    rotation_from_axes,
    rotation_from_rpy_deg,
)

G = 9.80665


def body_vector(q, v):
    """R(q)^T v: a world vector seen in the body frame."""
    w, x, y, z = q
    return quat_rotate((w, -x, -y, -z), v)


def angle_between(q1, q2):
    """Rotation angle between two unit quaternions (rad; accurate for tiny angles)."""
    d = min(math.dist(q1, q2), math.dist(q1, [-v for v in q2]))
    return 4.0 * math.asin(min(1.0, d / 2.0))


# ----------------------------------------------------------------------------- conventions
def test_euler_round_trip_and_rep103_pitch_sign():
    for rpy in [(0.1, -0.4, 2.0), (-1.0, 0.3, -3.0), (0.0, 1.2, 0.5)]:
        assert quat_to_euler(*euler_to_quat(*rpy)) == pytest.approx(rpy, abs=1e-12)
    # nose down by 0.3 rad: the accelerometer sees gravity's reaction tilted backwards
    theta = 0.3
    q = orientation_from_vectors((-G * math.sin(theta), 0.0, G * math.cos(theta)))
    roll, pitch, yaw = quat_to_euler(*q)
    assert pitch == pytest.approx(theta) and roll == pytest.approx(0.0) and yaw == 0.0
    # right wing down (positive roll about x forward): +y (left) rises, gravity reaction has +y part
    q = orientation_from_vectors((0.0, G * math.sin(0.2), G * math.cos(0.2)))
    assert quat_to_euler(*q)[0] == pytest.approx(0.2)


def test_asin_clamp_never_gives_nan():
    assert math.isfinite(quat_to_euler(0.7071067811865476, 0.0, 0.7071067811865476 * (1 + 1e-15), 0.0)[1])


# ----------------------------------------------------------------------------- reference equality
def test_identical_to_ahrs_madgwick_on_the_same_samples():
    """Our scalar update is the same algorithm (Madgwick 2011 eq. 25-26, 33-34) as ahrs'."""
    from ahrs.filters import Madgwick as AhrsMadgwick

    fl = synthetic_flight(seconds=3.0)
    q0 = tuple(fl['q_true'][0])
    ours = Madgwick(gain=0.1, orientation=q0)
    ref = AhrsMadgwick(gain=0.1, frequency=100.0)
    q = np.asarray(q0)
    for g, a in zip(fl['gyro'], fl['accel'], strict=True):
        ours.update_imu(tuple(g.tolist()), tuple(a.tolist()), 0.01)
        q = ref.updateIMU(q, g, a, dt=0.01)
        assert angle_between(ours.orientation, q) < 1e-9


def test_synthetic_truth_orientation_error_is_bounded():
    """Wingbeat-like motion (+-25 deg pitch at 3.25 Hz), flapping specific force, noise and bias."""
    fl = synthetic_flight(seconds=20.0, seed=3)
    est = AttitudeEstimator(gain=0.1)
    q_est, slow = [], []
    for t, g, a in zip(fl['t'].tolist(), fl['gyro'].tolist(), fl['accel'].tolist(), strict=True):
        assert est.update(t, g, a)
        q_est.append(est.q)
        slow.append(est.pitch_slow)
    err = np.degrees(tilt_error_rad(np.asarray(q_est), fl['q_true']))[100:]
    rms = float(np.sqrt(np.mean(err ** 2)))
    print(f'tilt error vs truth: RMS {rms:.2f} deg, max {err.max():.2f} deg')
    assert rms < 4.0 and err.max() < 8.0
    # RLS slow pitch follows the true slow pitch (the controller's feedback), not the wingbeat
    slow_err = np.degrees(np.asarray(slow) - fl['pitch_slow'])[100:]
    raw_err = np.degrees(fl['pitch'] - fl['pitch_slow'])[100:]
    assert np.sqrt(np.mean(slow_err ** 2)) < 0.4 * np.sqrt(np.mean(raw_err ** 2))
    amp, _ = est.pitch_harmonic
    assert amp == pytest.approx(math.radians(25.0), rel=0.2)


def test_converges_from_identity_to_a_static_tilt():
    q_true = euler_to_quat(0.4, -0.5, 0.0)
    acc = body_vector(q_true, (0.0, 0.0, G))
    f = Madgwick(gain=0.5, orientation=(1.0, 0.0, 0.0, 0.0))
    for _ in range(2000):
        f.update_imu((0.0, 0.0, 0.0), acc, 0.01)
    roll, pitch, _ = f.euler()
    assert (roll, pitch) == pytest.approx((0.4, -0.5), abs=1e-3)


def test_initial_attitude_from_the_first_accelerometer_sample():
    q_true = euler_to_quat(-0.2, 0.6, 0.0)
    f = Madgwick(gain=0.1)
    assert not f.initialized
    assert f.update_imu((0.0, 0.0, 0.0), body_vector(q_true, (0.0, 0.0, 9.7)), 0.01)
    assert f.initialized and angle_between(f.orientation, q_true) < 1e-9


@pytest.mark.parametrize('frame, field', [('enu', (0.0, 0.2, -0.4)), ('nwu', (0.2, 0.0, -0.4))])
def test_marg_yaw_converges_and_initialises_from_the_magnetometer(frame, field):
    """9-axis: yaw from the field with north along world +y (ENU) or +x (NWU)."""
    q_true = euler_to_quat(0.1, -0.3, 1.1)
    acc = body_vector(q_true, (0.0, 0.0, G))
    mag = body_vector(q_true, field)
    f = Madgwick(gain=0.1, world_frame=frame)
    f.update_marg((0.0, 0.0, 0.0), acc, mag, 0.01)          # initialises
    assert angle_between(f.orientation, q_true) < 1e-9
    f.orientation = euler_to_quat(0.0, 0.0, -0.5)           # a wrong start, then converge
    for _ in range(3000):
        f.update_marg((0.0, 0.0, 0.0), acc, mag, 0.01)
    assert angle_between(f.orientation, q_true) < math.radians(0.5)


def test_ned_orientation_is_the_nwu_one_turned_about_north():
    q_true = euler_to_quat(0.1, -0.3, 0.7)
    acc = body_vector(q_true, (0.0, 0.0, G))
    mag = body_vector(q_true, (0.2, 0.0, -0.4))
    nwu, ned = Madgwick(world_frame='nwu'), Madgwick(world_frame='ned')
    for _ in range(10):
        nwu.update_marg((0.01, 0.02, 0.03), acc, mag, 0.01)
        ned.update_marg((0.01, 0.02, 0.03), acc, mag, 0.01)
    # world up in NWU is world -z in NED: the body's world-up direction must agree
    up_nwu = body_vector(nwu.orientation, (0.0, 0.0, 1.0))
    up_ned = body_vector(ned.orientation, (0.0, 0.0, -1.0))
    assert up_nwu == pytest.approx(up_ned, abs=1e-12)


def test_zeta_estimates_a_constant_gyro_bias():
    bias = (0.03, -0.02, 0.0)
    acc = (0.0, 0.0, G)
    plain, drift = Madgwick(gain=0.05, zeta=0.0), Madgwick(gain=0.05, zeta=0.02)
    for _ in range(6000):
        plain.update_imu(bias, acc, 0.01)
        drift.update_imu(bias, acc, 0.01)
    assert drift.gyro_bias[:2] == pytest.approx(bias[:2], abs=3e-3)
    tilt = [math.hypot(*f.euler()[:2]) for f in (plain, drift)]
    assert tilt[1] < 0.2 * tilt[0]


# ----------------------------------------------------------------------------- bad input, core
@pytest.mark.parametrize('acc', [(math.nan, 0.0, 9.8), (0.0, math.inf, 9.8), (0.0, 0.0, 0.0)])
def test_unusable_accel_is_gyro_only(acc):
    f = Madgwick(gain=0.5, orientation=euler_to_quat(0.2, 0.1, 0.0))
    g = Madgwick(gain=0.0, orientation=euler_to_quat(0.2, 0.1, 0.0))
    assert f.update_imu((0.1, -0.2, 0.3), acc, 0.01) is False
    g.update_imu((0.1, -0.2, 0.3), (0.0, 0.0, 1.0), 0.01)
    assert f.orientation == pytest.approx(g.orientation, abs=1e-15)
    assert all(math.isfinite(v) for v in f.orientation)
    # MARG falls back likewise; a bad magnetometer falls back to 6-axis
    assert f.update_marg((0.0, 0.0, 0.0), acc, (0.2, 0.0, -0.4), 0.01) is False
    assert f.update_marg((0.0, 0.0, 0.0), (0.0, 0.0, 9.8), (math.nan, 0.0, 0.0), 0.01) is True


@pytest.mark.parametrize('gyro, dt', [((math.nan, 0.0, 0.0), 0.01), ((0.0, 0.0, math.inf), 0.01),
                                      ((0.0, 0.0, 0.0), -0.01), ((0.0, 0.0, 0.0), math.nan)])
def test_non_finite_gyro_or_bad_dt_raise_and_leave_state(gyro, dt):
    f = Madgwick(orientation=euler_to_quat(0.2, 0.1, 0.3))
    before = f.orientation
    with pytest.raises(ValueError, match='gyro|dt'):
        f.update_imu(gyro, (0.0, 0.0, 9.8), dt)
    assert f.orientation == before
    assert f.gyro_bias == (0.0, 0.0, 0.0)


def test_bad_construction_is_refused():
    with pytest.raises(ValueError, match='gain'):
        Madgwick(gain=-1.0)
    with pytest.raises(ValueError, match='world_frame'):
        Madgwick(world_frame='xyz')
    with pytest.raises(ValueError, match='orientation'):
        Madgwick(orientation=(0.0, 0.0, 0.0, 0.0))


# ----------------------------------------------------------------------------- estimator loop policy
def feed(est, n=50, t0=0.0, dt=0.01, gyro=(0.0, 0.0, 0.0), acc=(0.0, 0.0, G)):
    for k in range(n):
        est.update(t0 + k * dt, gyro, acc)


def outputs_finite(est):
    vals = [*est.q, est.roll, est.pitch, est.yaw, *est.rates, est.pitch_slow, est.roll_slow,
            *est.pitch_harmonic, *est.roll_harmonic]
    return all(math.isfinite(v) for v in vals)


def test_policy_bad_accel_counted_and_gyro_only():
    est = AttitudeEstimator()
    feed(est)
    assert est.update(0.5, (0.1, 0.0, 0.0), (math.nan, 0.0, 0.0)) is True
    assert est.accel_rejected
    assert est.update(0.51, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0)) is True
    assert est.counters['accel_rejected'] == 2 and est.counters['published'] == 52
    assert est.update(0.52, (0.0, 0.0, 0.0), (0.0, 0.0, G)) and not est.accel_rejected
    assert outputs_finite(est)


def test_policy_non_finite_gyro_and_stamp_dropped():
    est = AttitudeEstimator()
    feed(est)
    q = est.q
    assert est.update(0.5, (math.nan, 0.0, 0.0), (0.0, 0.0, G)) is False
    assert est.update(math.inf, (0.0, 0.0, 0.0), (0.0, 0.0, G)) is False
    c = est.counters
    assert c['gyro_rejected'] == 1 and c['stamp_rejected'] == 1 and c['samples'] == 52
    assert est.q == q and outputs_finite(est)


def test_policy_non_monotonic_dropped_gap_clamped_jump_resets():
    est = AttitudeEstimator(max_dt=0.1, time_jump_reset=1.0, rls_pitch=False, rls_roll=False)
    feed(est)                                             # t = 0 .. 0.49
    assert est.update(0.49, (0.0, 0.0, 0.0), (0.0, 0.0, G)) is False      # duplicate
    assert est.update(0.30, (0.0, 0.0, 0.0), (0.0, 0.0, G)) is False      # out of order
    assert est.counters['non_monotonic'] == 2
    # a 0.5 s gap: counted, and the gyro integrated over max_dt only (1 rad/s -> 0.1 rad of yaw)
    yaw0 = est.yaw
    assert est.update(0.99, (0.0, 0.0, 1.0), (0.0, 0.0, G)) is True
    assert est.counters['time_gaps'] == 1
    assert est.yaw - yaw0 == pytest.approx(0.1, abs=1e-3)   # first-order integration: 2 atan(0.05)
    # forward jump beyond time_jump_reset: reset, re-initialised from this sample (yaw back to 0)
    tilted = body_vector(euler_to_quat(0.0, 0.3, 0.0), (0.0, 0.0, G))
    assert est.update(5.0, (0.0, 0.0, 0.0), tilted) is True
    assert est.counters['time_resets'] == 1
    assert (est.pitch, est.yaw) == pytest.approx((0.3, 0.0), abs=1e-9)
    # backward jump beyond the threshold (looped bag): also a reset, not a drop
    assert est.update(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, G)) is True
    assert est.counters['time_resets'] == 2
    assert outputs_finite(est)


def test_policy_constant_dt_overrides_stamps():
    est = AttitudeEstimator(constant_dt=0.01, rls_pitch=False, rls_roll=False)
    est.update(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, G))
    est.update(0.05, (0.0, 0.0, 1.0), (0.0, 0.0, G))      # 50 ms apart, but dt = 10 ms
    assert est.yaw == pytest.approx(0.01, abs=1e-6)


def test_policy_saturated_gyro_flagged():
    est = AttitudeEstimator(gyro_saturation=math.radians(1990.0))
    feed(est)
    assert est.update(0.5, (0.0, math.radians(2000.0), 0.0), (0.0, 0.0, G)) is True
    assert est.gyro_saturated and est.counters['gyro_saturated'] == 1
    est.update(0.51, (0.0, 0.0, 0.0), (0.0, 0.0, G))
    assert not est.gyro_saturated


def test_policy_fuzz_nothing_non_finite_ever_comes_out():
    rng = np.random.default_rng(7)
    est = AttitudeEstimator(use_mag=True)
    specials = [math.nan, math.inf, -math.inf, 0.0, 1e308, -1e308]
    t = 0.0
    for _ in range(3000):
        t += float(rng.choice([0.01, 0.01, 0.01, -0.02, 0.3, 2.0, 0.0]))
        vals = rng.normal(0.0, 5.0, 9)
        for i in range(9):
            if rng.random() < 0.05:
                vals[i] = rng.choice(specials)
        stamp = t if rng.random() > 0.02 else math.nan
        v = vals.tolist()
        if est.update(stamp, tuple(v[:3]), tuple(v[3:6]), tuple(v[6:]),
                      phase=None if rng.random() < 0.5 else float(rng.normal(0, 100))):
            assert outputs_finite(est)
    c = est.counters
    assert c['samples'] == 3000
    assert min(c['accel_rejected'], c['gyro_rejected'], c['mag_rejected'], c['non_monotonic'],
               c['time_gaps'], c['time_resets'], c['stamp_rejected']) > 0


def test_mounting_parameter_recovers_body_attitude_from_a_rotated_board():
    """The real board: body (x, y, z) = sensor (-y, x, z), i.e. yawed +90 deg (LEGACY_BOARD_RPY_DEG)."""
    q_body = euler_to_quat(0.1, -0.4, 0.0)
    acc_body = body_vector(q_body, (0.0, 0.0, G))
    gyro_body = (0.2, -0.1, 0.05)
    to_sensor = lambda v: (v[1], -v[0], v[2])  # inverse of the mounting  # noqa: E731
    est_b, est_s = AttitudeEstimator(), AttitudeEstimator(sensor_to_body_rpy_deg=LEGACY_BOARD_RPY_DEG)
    for k in range(20):
        est_b.update(k * 0.01, gyro_body, acc_body)
        est_s.update(k * 0.01, to_sensor(gyro_body), to_sensor(acc_body))
    assert est_s.q == pytest.approx(est_b.q, abs=1e-12)
    assert est_s.rates == pytest.approx(gyro_body, abs=1e-12)


def test_rotation_helpers():
    assert rotation_from_rpy_deg(*LEGACY_BOARD_RPY_DEG) == rotation_from_axes('-y,x,z')
    assert SensorToBody().is_identity
    assert SensorToBody(LEGACY_BOARD_RPY_DEG).apply(1.0, 2.0, 3.0) == (-2.0, 1.0, 3.0)
    with pytest.raises(ValueError, match='reflection'):
        rotation_from_axes('y,x,z')
    with pytest.raises(ValueError, match='exactly once'):
        rotation_from_axes('x,x,z')
    with pytest.raises(ValueError, match='not one of'):
        rotation_from_axes('x,q,z')
    with pytest.raises(ValueError, match='orthonormal'):
        SensorToBody(matrix=((2, 0, 0), (0, 1, 0), (0, 0, 1)))
    with pytest.raises(ValueError, match='not finite'):
        SensorToBody((math.nan, 0.0, 0.0))


def test_adaptive_phase_flag_follows_the_cpg_phase():
    est = AttitudeEstimator()
    est.update(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, G), phase=1.0)
    assert est.rls_adaptive
    est.update(0.01, (0.0, 0.0, 0.0), (0.0, 0.0, G))
    assert not est.rls_adaptive


# ----------------------------------------------------------------------------- altitude
def test_baro_altitude_above_start_up_level():
    baro = BaroAltitude(reference_samples=5)
    for _ in range(4):
        assert baro.update(100_000.0) is None
    assert baro.update(100_000.0) == pytest.approx(0.0)
    assert baro.update(100_000.0 - 100.0) == pytest.approx(8.4, abs=0.1)   # ~8.4 m per hPa here
    assert baro.update(math.nan) is None and baro.update(-5.0) is None and baro.rejected == 2
    assert pressure_altitude(101_325.0 * 0.5, 101_325.0) == pytest.approx(5_470.0, rel=0.02)


def test_stamp_ahead_of_receipt_is_dropped_and_leaves_the_time_base():
    from airpulse_estimator.madgwick import AttitudeEstimator

    est = AttitudeEstimator(max_stamp_lead=0.05)
    g = (0.0, 0.0, 9.80665)
    assert est.update(100.00, (0.0, 0.0, 0.0), g, now=100.001)
    assert not est.update(100.21, (5.0, 0.0, 0.0), g, now=100.011)   # 200 ms ahead of receipt
    assert est.counters['stamp_ahead'] == 1
    assert est.update(100.01, (0.0, 0.0, 0.0), g, now=100.012)        # the real one still in order
    assert est.update(100.06, (0.0, 0.0, 0.0), g, now=100.02)         # 40 ms lead: tolerated
    assert est.counters['non_monotonic'] == 0 and est.counters['time_gaps'] == 0
    assert est.update(100.07, (0.0, 0.0, 0.0), g)                     # no receipt time: no check
    with pytest.raises(ValueError, match='max_stamp_lead'):
        AttitudeEstimator(max_stamp_lead=0.0)
