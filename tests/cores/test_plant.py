"""The sim_board physics plant (ROS-free) against the paper's numbers.

Paper: Results "Wing-body inertial coupling", "Mapping forces and torques",
"Demonstration of undulatory free flight" (accelerometer 1.594 +- 0.816 g,
peak 5.475 g; pitch undulation approaching 70 deg), appendix
"Experimental force-torque mapping" (~3.5 / ~2.1 mN m vs ~21 / ~15 mN m).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from airpulse_bridge.sim.plant import (
    NOMINAL_AMPLITUDE_RAD,
    NOMINAL_FREQUENCY_HZ,
    Plant,
    PlantParams,
    ServoPair,
    servo_step,
    star_phase_command,
)
from airpulse_bridge.sim.sensors import Imu

DEG = math.pi / 180.0
PAPER_ACC_MEAN_G, PAPER_ACC_STD_G, PAPER_ACC_PEAK_G = 1.594, 0.816, 5.475


def fly_open_loop(duration=10.0, delta_s=0.0, a_s=0.0, delta_d=0.0, a_d=0.0, plant=None):
    """Fly the nominal rhythm through the servo pulses at 100 Hz; record attitude and the IMU at 100 Hz."""
    plant = plant or Plant()
    zeta = NOMINAL_AMPLITUDE_RAD
    left = star_phase_command(zeta, delta_s - delta_d, a_s - a_d, NOMINAL_FREQUENCY_HZ)
    right = star_phase_command(zeta, delta_s + delta_d, a_s + a_d, NOMINAL_FREQUENCY_HZ)
    cal = plant.calibration
    per_cmd = int(round(0.01 / plant.p.dt))
    imu = Imu(100.0, seed=1)
    rows = []
    for k in range(int(duration * 100)):
        t = k * 0.01
        plant.set_servo_pulses(cal.angle_to_pulse(left(t), 0), cal.angle_to_pulse(right(t), 1))
        for _ in range(per_cmd):
            plant.step()
            imu.accumulate(plant.specific_force, plant.omega)
        s = plant.state()
        rows.append((s.t, *s.euler, *imu.sample(plant.t).accel))
    return np.array(rows)


@pytest.fixture(scope='module')
def nominal_flight():
    return fly_open_loop(12.0)


def test_open_loop_pitch_undulation_40_to_80_deg_at_flapping_frequency(nominal_flight):
    r = nominal_flight[600:]
    pitch = np.degrees(r[:, 2])
    n = int(round(100 / NOMINAL_FREQUENCY_HZ))
    pp = [np.ptp(pitch[i:i + n]) for i in range(0, len(pitch) - n, n)]
    assert 40.0 <= np.median(pp) <= 80.0
    spec = np.abs(np.fft.rfft(pitch - pitch.mean()))
    freqs = np.fft.rfftfreq(len(pitch), 0.01)
    assert abs(freqs[np.argmax(spec)] - NOMINAL_FREQUENCY_HZ) < 0.2
    # a trim attitude in the flights' range (Target_pitch -34..-6 deg, nose up)
    assert -34.0 <= pitch.mean() <= -6.0


def test_open_loop_accelerometer_statistics_of_the_paper_flight_order(nominal_flight):
    acc = nominal_flight[600:, 4:7] / 9.81
    mag = np.linalg.norm(acc, axis=1)
    assert 0.5 <= mag.mean() / PAPER_ACC_MEAN_G <= 2.0
    assert 0.5 <= mag.std() / PAPER_ACC_STD_G <= 2.0
    assert 0.5 <= mag.max() / PAPER_ACC_PEAK_G <= 2.0
    assert np.all(np.isfinite(nominal_flight))


@pytest.fixture(scope='module')
def rig():
    return Plant()


def _pitch_moment(rig, delta=0.0, a=0.0, zeta=NOMINAL_AMPLITUDE_RAD, f=NOMINAL_FREQUENCY_HZ):
    cmd = star_phase_command(zeta, delta, a, f)
    _, m = rig.cycle_average_wrench(cmd, cmd, frequency_hz=f)
    return m[1]


def test_symmetric_offset_up_gives_monotonic_nose_down_moment(rig):
    deltas = np.array([-15, -7.5, 0, 7.5, 15]) * DEG
    my = np.array([_pitch_moment(rig, delta=d) for d in deltas])
    assert np.all(np.diff(my) > 0)          # REP 103: +My = nose down
    assert 0.010 <= np.ptp(my) <= 0.040     # paper ~21 mN m over the sweep


def test_symmetric_star_positive_gives_monotonic_nose_up_moment(rig):
    a_values = np.array([-0.3, -0.15, 0.0, 0.15, 0.3])
    my = np.array([_pitch_moment(rig, a=a) for a in a_values])
    assert np.all(np.diff(my) < 0)
    assert 0.007 <= np.ptp(my) <= 0.030     # paper ~15 mN m


def test_amplitude_and_frequency_change_mainly_body_x_force_small_pitch_moment(rig):
    offs = [_pitch_moment(rig, delta=d) for d in (-15 * DEG, 15 * DEG)]
    amps = []
    fx = []
    for z in (40 * DEG, 55 * DEG, 70 * DEG):
        cmd = star_phase_command(z, 0.0, 0.0, NOMINAL_FREQUENCY_HZ)
        F, M = rig.cycle_average_wrench(cmd, cmd)
        amps.append(M[1])
        fx.append(F[0])
    freqs = [_pitch_moment(rig, f=f) for f in (2.5, 3.25, 4.0)]
    assert np.all(np.diff(fx) > 0)           # more amplitude, more body-x force
    assert np.ptp(amps) < 0.5 * abs(offs[1] - offs[0])
    assert np.ptp(freqs) < 0.5 * abs(offs[1] - offs[0])


@pytest.mark.parametrize('channel', ['offset', 'star'])
def test_differential_inputs_roll_dominant_and_turn_the_heading(rig, channel):
    zeta = NOMINAL_AMPLITUDE_RAD
    if channel == 'offset':
        u = 8 * DEG
        left = star_phase_command(zeta, -u, 0.0, NOMINAL_FREQUENCY_HZ)
        right = star_phase_command(zeta, u, 0.0, NOMINAL_FREQUENCY_HZ)
    else:
        u = 0.1
        left = star_phase_command(zeta, 0.0, -u, NOMINAL_FREQUENCY_HZ)
        right = star_phase_command(zeta, 0.0, u, NOMINAL_FREQUENCY_HZ)
    _, m = rig.cycle_average_wrench(left, right)
    assert abs(m[0]) > 2 * abs(m[2])         # dominant roll, minor yaw
    kw = {'delta_d': u} if channel == 'offset' else {'a_d': u}
    r = fly_open_loop(6.0, **kw)
    yaw = np.unwrap(r[:, 3])
    turn = yaw[-1] - yaw[200]
    # delta_d > 0 (right wing higher, less force): right roll, clockwise turn;
    # A_d > 0 (right wing faster downstroke, more force): left roll, counter-clockwise
    if channel == 'offset':
        assert m[0] > 0 and turn < -10 * DEG
    else:
        assert m[0] < 0 and turn > 10 * DEG


def test_servo_first_order_lag_and_rate_limit():
    p = PlantParams()
    a, r = 0.0, 0.0
    a, r = servo_step(a, r, 1.0, p, 0.001)
    assert r == pytest.approx(p.servo_rate_max)   # a step saturates the rate
    a, r = 0.0, 0.0
    a, r = servo_step(a, r, 0.001, p, 0.001)
    assert a == pytest.approx(0.001 * (1 - math.exp(-0.001 / p.servo_tau)))


def test_default_servo_calibration_inverts_the_cpg_default_exactly():
    servo = pytest.importorskip('airpulse_cpg.servo')
    cal = ServoPair()
    for i, cpg_cal in enumerate((servo.LEFT_DEFAULT, servo.RIGHT_DEFAULT)):
        for angle in (-0.6, -0.1, 0.0, 0.25, 0.7):
            pulse, _ = cpg_cal.angle_to_pulse(angle)
            assert cal.pulse_to_angle(pulse, i) == pytest.approx(angle, abs=0.6 / cpg_cal.us_per_rad)


def test_servo_calibration_mirrored_and_inverse():
    cal = ServoPair()
    for i in (0, 1):
        assert cal.pulse_to_angle(cal.angle_to_pulse(0.3, i), i) == pytest.approx(0.3)
    up_left = cal.angle_to_pulse(0.2, 0) - cal.neutral_us[0]
    assert up_left == pytest.approx(cal.neutral_us[1] - cal.angle_to_pulse(0.2, 1))


def test_neutral_pulses_park_wings_and_nothing_is_nan():
    plant = Plant()
    plant.set_servo_pulses(*plant.calibration.neutral_us)
    plant.step(2000)
    s = plant.state()
    assert s.wing_angle == pytest.approx((0.0, 0.0), abs=1e-6)
    assert all(math.isfinite(v) for v in (*s.position, *s.omega, *s.specific_force))


def test_servo_power_about_6_w_at_the_nominal_rhythm_and_idle_when_parked():
    from airpulse_bridge.sim.sensors import PowerModel
    plant = Plant()
    fly_open_loop(6.0, plant=plant)
    power = PowerModel().mean_power_of(plant)
    assert 5.5 <= power <= 6.5                  # paper 5.87-6.04 W
    parked = Plant()
    parked.set_servo_pulses(*parked.calibration.neutral_us)
    parked.step(1000)
    assert PowerModel().mean_power_of(parked) < 3.0


def test_imu_saturates_at_16_g_and_2000_dps_and_samples_at_its_rate():
    from airpulse_bridge.sim.sensors import ACCEL_RANGE, GYRO_RANGE, Imu
    imu = Imu(rate_hz=250.0, seed=4)
    imu.accumulate((500.0, 0.0, -500.0), (100.0, -100.0, 0.0))
    s = imu.sample(0.004)
    assert s.accel[0] == pytest.approx(ACCEL_RANGE) and s.accel[2] == pytest.approx(-ACCEL_RANGE)
    assert s.gyro[0] == pytest.approx(GYRO_RANGE) and s.gyro[1] == pytest.approx(-GYRO_RANGE)
    assert imu.saturated == 1
    assert not imu.due(0.0079) and imu.due(0.008)
    with pytest.raises(ValueError, match='rate_hz'):
        Imu(rate_hz=2000.0)


def test_imu_noise_and_bias_are_small_and_seeded():
    from airpulse_bridge.sim.sensors import Imu
    a = Imu(seed=7)
    b = Imu(seed=7)
    sa = [a.sample(0.01 * (k + 1)) for k in range(200) if not a.accumulate((0, 0, 9.81), (0, 0, 0))]
    sb = [b.sample(0.01 * (k + 1)) for k in range(200) if not b.accumulate((0, 0, 9.81), (0, 0, 0))]
    z = np.array([s.accel[2] for s in sa])
    assert [s.accel for s in sa] == [s.accel for s in sb]
    assert abs(z.mean() - 9.81) < 0.15 and 0.01 < z.std() < 0.1


def test_parked_wings_lose_the_support_and_the_robot_falls():
    plant = Plant()
    fly_open_loop(3.0, plant=plant)
    z0 = plant.state().position[2]
    plant.set_servo_pulses(*plant.calibration.neutral_us)
    plant.step(int(1.0 / plant.p.dt))
    assert plant.state().position[2] < z0 - 0.3


# ----------------------------------------------------------------------------
# closed loop with the paper's gains (the end-to-end flight of tests/graph/test_flight.py, ROS-free):
# plant -> body pitch -> RLS slow pitch -> PID + allocation -> STAR CPG -> pulses


class _Rls:
    """Paper Methods "Online pitch estimation": theta = [a, b, c], phi = [sin, cos, 1]."""

    def __init__(self, forgetting=0.97):
        self.theta = np.zeros(3)
        self.P = np.eye(3) * 100.0
        self.lam = forgetting

    def update(self, phase, y):
        f = np.array([math.sin(phase), math.cos(phase), 1.0])
        Pf = self.P @ f
        k = Pf / (self.lam + f @ Pf)
        self.theta = self.theta + k * (y - f @ self.theta)
        P = (self.P - np.outer(k, Pf)) / self.lam
        self.P = 0.5 * (P + P.T)
        return self.theta[2]


def fly_closed_loop(channel, duration, pitch_ref, yaw_ref=None):
    star = pytest.importorskip('airpulse_cpg.star')
    servo = pytest.importorskip('airpulse_cpg.servo')
    alloc = pytest.importorskip('airpulse_controller.allocation')
    pid = pytest.importorskip('airpulse_controller.pid')
    plant = Plant()
    cpg = star.StarCpg(100.0, NOMINAL_FREQUENCY_HZ, NOMINAL_AMPLITUDE_RAD)
    if channel == 'offset':   # paper appendix "State estimation and PID tuning"
        ch, pg, yg = alloc.Channel.OFFSET, pid.PidGains(0.6, 0.45, 0.05), pid.PidGains(0.15, 0.0, 0.0)
    else:
        ch, pg, yg = alloc.Channel.STAR, pid.PidGains(0.6, 0.7, 0.07), pid.PidGains(0.17, 0.0, 0.0)
    control_law = pytest.importorskip('airpulse_controller.control_law')
    law = control_law.AttitudeControlLaw(pg, yg, alloc.AllocationConfig(channel=ch))
    rls = _Rls()
    per_cmd = int(round(0.01 / plant.p.dt))
    rows = []
    for k in range(int(duration * 100)):
        t = k * 0.01
        plant.step(per_cmd)
        _, pitch, yaw = plant.state().euler
        slow = rls.update(cpg.left.phase, pitch)
        track_yaw = yaw_ref is not None
        cmd = law.step(pitch_ref(t), slow, yaw_ref(t) if track_yaw else yaw, yaw, 0.01,
                       track_yaw=track_yaw).command
        cpg.set(delta_left=cmd.delta_left, delta_right=cmd.delta_right, a_left=cmd.a_left,
                a_right=cmd.a_right)
        left, right = cpg.step()
        plant.set_servo_pulses(servo.LEFT_DEFAULT.angle_to_pulse(left)[0],
                               servo.RIGHT_DEFAULT.angle_to_pulse(right)[0])
        rows.append((t, pitch_ref(t), slow, pitch, cmd.pitch_command, yaw,
                     yaw_ref(t) if track_yaw else 0.0, plant.state().position[2]))
    return np.array(rows)


def _steps_like_fig5f(t):
    """-20 deg, then steps between -34 and -6 deg every 8 s (Target_pitch of the flight log)."""
    if t < 5.0:
        return -20 * DEG
    return (-34 if int((t - 5.0) // 8.0) % 2 == 0 else -6) * DEG


def _settled_rmse_deg(r, settle=3.0):
    change = np.r_[0, np.flatnonzero(np.diff(r[:, 1]) != 0) + 1]
    mask = np.ones(len(r), bool)
    for i in change:
        mask[i:i + int(settle * 100)] = False
    return math.degrees(math.sqrt(np.mean((r[mask, 2] - r[mask, 1]) ** 2)))


@pytest.mark.parametrize('channel', ['offset', 'star'])
def test_closed_loop_pitch_steps_with_the_paper_gains(channel):
    r = fly_closed_loop(channel, 29.0, _steps_like_fig5f)
    assert _settled_rmse_deg(r) <= 5.0
    held = r[r[:, 0] > 8.0, 4]                 # the command that holds -34 / -6 deg
    bound = 20 * DEG if channel == 'offset' else 0.3
    assert np.percentile(np.abs(held), 90) <= bound
    pitch = np.degrees(r[1600:2000, 3])        # still undulating 40-80 deg p-p under control
    n = int(round(100 / NOMINAL_FREQUENCY_HZ))
    assert 40 <= np.median([np.ptp(pitch[i:i + n]) for i in range(0, len(pitch) - n, n)]) <= 80
    assert np.ptp(r[:, 7]) < 3.0               # altitude roughly held


@pytest.mark.parametrize('channel', ['offset', 'star'])
def test_closed_loop_yaw_turn_with_p_only_converges(channel):
    def yaw_ref(t):
        return 0.0 if t < 3.0 else 45 * DEG
    r = fly_closed_loop(channel, 24.0, lambda t: -20 * DEG, yaw_ref)
    n = int(round(100 / NOMINAL_FREQUENCY_HZ))           # wingbeat-averaged heading error
    err = np.degrees(np.abs(np.convolve(r[-300:, 5] - r[-300:, 6], np.ones(n) / n, mode='valid')))
    assert err.max() < 5.0
    assert np.degrees(r[600, 5]) > 5.0        # turning the right way early on


@pytest.mark.parametrize('imu_offset', [(0.0, 0.0, 0.0), (-0.03, 0.0, -0.007)])
def test_specific_force_is_the_imu_points_acceleration_in_the_body_frame(imu_offset):
    """The accelerometer model f = F/m + w' x rho + w x (w x rho) + 2 w x rho' + rho'' (rho = IMU - CG,
    the CG moving in the body: the Coriolis term -2 w x c') against the kinematics it stands for: the
    IMU point's world position, differentiated twice, plus g, rotated into the body. A wrong sign of any
    term (the Coriolis term gives ~-0.5 g of mean forward specific force in a replay, docs/twin.md)
    fails both the mean and the waveform."""
    from airpulse_bridge.sim.plant import G0, _rot

    plant = Plant(PlantParams(imu_offset=imu_offset))
    plant.reset(pitch=math.radians(-25.0))
    dt = plant.p.dt
    per_cmd = int(round(0.01 / dt))
    pos, rot, sf = [], [], []
    for k in range(int(6.0 / dt)):
        if k % per_cmd == 0:
            y = -NOMINAL_AMPLITUDE_RAD * math.sin(2 * math.pi * NOMINAL_FREQUENCY_HZ * k * dt)
            plant.set_wing_targets(y, y)
        plant.step()
        r = np.array(_rot(plant.q))
        pos.append(np.array(plant.state().imu_position) + r @ np.array(imu_offset))
        rot.append(r)
        sf.append(plant.specific_force)
    pos, rot, sf = np.array(pos), np.array(rot), np.array(sf)
    acc = (pos[2:] - 2 * pos[1:-1] + pos[:-2]) / dt ** 2 + np.array([0.0, 0.0, G0])
    kin = np.einsum('nji,nj->ni', rot[1:-1], acc)[500:]     # body axes; the first second dropped
    model = sf[2:][500:]                                     # the step's force gives the centred difference
    assert np.std(model[:, 0]) > 0.3 * G0 and np.std(model[:, 2]) > 0.8 * G0     # a strong wingbeat signal
    assert np.abs(model.mean(axis=0) - kin.mean(axis=0)).max() < 0.005 * G0
    assert np.sqrt(np.mean((model - kin) ** 2, axis=0)).max() < 0.25 * np.std(model, axis=0).max()


def test_servo_delay_is_a_pure_transport_delay_of_the_command():
    """``servo_delay``: the wings of a delayed plant move as the undelayed plant's did that long before
    (same lag and rate limit, no attenuation), and the rig wrench over whole cycles is unchanged."""
    delay = 0.05
    plants = [Plant(PlantParams(servo_delay=d)) for d in (0.0, delay)]
    dt = plants[0].p.dt
    per_cmd = int(round(0.01 / dt))
    phi = [[], []]
    for k in range(int(2.0 / dt)):
        for i, pl in enumerate(plants):
            if k % per_cmd == 0:
                y = -NOMINAL_AMPLITUDE_RAD * math.sin(2 * math.pi * NOMINAL_FREQUENCY_HZ * k * dt)
                pl.set_wing_targets(y, 0.5 * y)
            pl.hold()
            pl.step()
            phi[i].append(pl.phi[0])
    shift = int(round(delay / dt))
    undelayed, delayed = np.array(phi[0]), np.array(phi[1])
    assert np.abs(delayed[:shift]).max() == 0.0                   # nothing moves before the delay
    assert np.abs(delayed[shift:] - undelayed[:-shift]).max() < 1e-9
    cmd = star_phase_command(NOMINAL_AMPLITUDE_RAD, 0.0, 0.0, NOMINAL_FREQUENCY_HZ)
    f0, m0 = plants[0].cycle_average_wrench(cmd, cmd, cycles=6)
    f1, m1 = plants[1].cycle_average_wrench(cmd, cmd, cycles=6)
    assert np.allclose(f0, f1, atol=0.01) and np.allclose(m0, m1, atol=5e-4)


def test_aero_phase_delays_the_flapping_force_behind_the_wing_motion():
    """``aero_phase``: the rig profile's force acts that fraction of a cycle later over the same
    wing motion (the compliant wing's lag); the wing motion itself is unchanged."""
    cmd = star_phase_command(NOMINAL_AMPLITUDE_RAD, 0.0, 0.0, NOMINAL_FREQUENCY_HZ)
    series = []
    for phase in (0.0, 0.1):
        pl = Plant(PlantParams(aero_phase=phase))
        dt = pl.p.dt
        fz, phi = [], []
        for k in range(int(3.0 / dt)):
            if k % 5 == 0:
                pl.set_wing_targets(cmd(k * dt), cmd(k * dt))
            pl.hold()
            pl.step()
            fz.append(pl.flap_force[2])
            phi.append(pl.phi[0])
        series.append((np.array(fz[-int(2.0 / dt):]), np.array(phi[-int(2.0 / dt):])))
    (fz0, phi0), (fz1, phi1) = series
    assert np.array_equal(phi0, phi1)
    n = len(fz0)
    lags = np.arange(0, int(0.3 / dt))
    corr = [np.dot(fz0[:n - L], fz1[L:]) for L in lags]
    lag_s = lags[int(np.argmax(corr))] * dt
    assert lag_s == pytest.approx(0.1 / NOMINAL_FREQUENCY_HZ, abs=0.006)
