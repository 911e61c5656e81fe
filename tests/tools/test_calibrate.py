"""The in-process twin (analysis/twin.py) and airpulse calibrate: named parameters within physical
bounds, the twin flies a replayed reference like the graph, and calibration recovers a parameter
from a flight whose truth is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from airpulse_bridge.sim.plant import Plant, PlantParams
from airpulse_bringup.analysis import calibrate as cal
from airpulse_bringup.analysis import twin
from tests.conftest import FLIGHT_LOG


def test_parameters_are_named_bounded_and_mapped_onto_the_plant():
    assert {p.name for p in twin.PARAMETERS} >= {'eff_pitch_offset', 'rot_damping_pitch', 'servo_tau',
                                                   'servo_rate_max', 'cg_offset_x', 'imu_offset_x',
                                                   'imu_mount_pitch_deg', 'accel_bias_x'}
    base = PlantParams()
    for p in twin.PARAMETERS:
        assert p.low < p.high and p.meaning
        assert p.low <= p.default(base) <= p.high, p.name          # the defaults lie within the bounds
    q = twin.plant_params({'eff_pitch_offset': 0.05, 'rot_damping_pitch': 6e-3, 'servo_tau': 0.02,
                           'cg_offset_x': 0.01, 'imu_offset_x': -0.02})
    assert q.effectiveness[0] == 0.05 and q.effectiveness[1:] == base.effectiveness[1:]
    assert q.rot_damping == (base.rot_damping[0], 6e-3, base.rot_damping[2]) and q.servo_tau == 0.02
    assert q.ac[0] == pytest.approx(base.ac[0] - 0.01) and q.imu_offset == (-0.02, 0.0, 0.0)
    assert twin.BY_NAME['cg_offset_x'].default(q) == pytest.approx(0.01)
    z = twin.plant_params({'cg_offset_z': -0.01})                  # CG lower: the support further above it
    assert z.ac[2] == pytest.approx(base.ac[2] + 0.01)
    assert z.drag_point[2] == pytest.approx(base.drag_point[2] + 0.01)
    d = twin.plant_params({'servo_delay_s': 0.1, 'aero_phase': 0.15, 'pitch_damping_on_rate': 0.5})
    assert d.servo_delay == 0.1 and d.aero_phase == 0.15 and d.servo_tau == base.servo_tau
    assert d.pitch_damping_on_rate == 0.5 and d.rot_damping == base.rot_damping
    assert twin.BY_NAME['servo_delay_s'].default(d) == 0.1 and twin.BY_NAME['aero_phase'].default(d) == 0.15
    with pytest.raises(ValueError, match='servo_delay_s'):
        twin.plant_params({'servo_delay_s': 0.3})
    with pytest.raises(ValueError, match='servo_tau'):
        twin.plant_params({'servo_tau': 1.0})
    with pytest.raises(ValueError, match='unknown parameter'):
        twin.plant_params({'wing_colour': 1.0})


def test_imu_lever_arm_adds_the_rigid_body_terms():
    """An IMU r behind the origin feels -(w_y^2 + w_z^2) r_x more forward specific force on average
    (the centripetal term of the wingbeat pitch swing)."""
    means = {}
    for rx in (0.0, -0.02):
        plant = Plant(PlantParams(imu_offset=(rx, 0.0, 0.0)))
        plant.reset(pitch=math.radians(-30.0))
        fwd, w2 = [], []
        for k in range(3000):
            y = -math.radians(45.0) * math.sin(2 * math.pi * 3.25 * k * plant.p.dt)
            plant.set_wing_targets(y, y)
            plant.step()
            fwd.append(plant.specific_force[0])
            w2.append(plant.omega[1] ** 2 + plant.omega[2] ** 2)
        means[rx] = (np.mean(fwd[500:]), np.mean(w2[500:]))
    shift = means[-0.02][0] - means[0.0][0]
    assert shift == pytest.approx(0.02 * means[0.0][1], rel=0.25)
    assert shift > 0.5                                            # m/s^2: a real lever


def _example_reference():
    from airpulse_bringup.flight.replay import reference_from_log

    return reference_from_log(FLIGHT_LOG)


@pytest.mark.slow   # among the slowest of tests/tools: make test runs it, make test-fast not
def test_twin_flies_the_replayed_reference_of_the_example_log():
    """Measured: the in-process twin and the ROS graph (`airpulse sim --reference-from`, the board's
    PID) agree on this replay to about 1.5 % fit and 0.02 g (docs/twin.md: twin 26.4 %, |a| 1.65 +-
    0.76 g, forward +0.01 g; graph 25.0 %, 1.65 +- 0.76 g, +0.01 g). Here the file-name PID."""
    r = _example_reference()
    times, levels = np.array(r.step_times), np.radians(r.step_pitch_deg)
    f = twin.fly(lambda t: levels[np.searchsorted(times, t, 'right') - 1], r.duration_s,
                 gains=(0.6, 0.55, 0.05), initial_pitch_deg=r.initial_pitch_deg)
    assert len(f.t) == int(round(r.duration_s / 0.01)) and np.all(np.isfinite(f.pitch_slow))
    late = (f.t > 10.5)
    assert np.degrees(np.sqrt(np.mean((f.pitch_slow[late] - f.pitch_ref[late]) ** 2))) < 6.0   # tracking
    mag = np.linalg.norm(f.accel, axis=1) / 9.80665
    assert 1.5 < mag.mean() < 2.5 and 4.0 < f.power.mean() < 8.0
    assert 20.0 < np.degrees(np.std(f.pitch)) < 35.0               # the wingbeat pitch swing


@pytest.mark.slow
def test_calibration_recovers_a_known_parameter():
    """A 'real' flight flown by the twin with cg_offset_x = 15 mm: calibrating that parameter from
    the default finds it again (held-out part included) and improves the fit."""
    r = _example_reference()
    truth = {'cg_offset_x': 0.015}
    dur = 9.0
    times, levels = np.array(r.step_times), np.radians(r.step_pitch_deg)
    f = twin.fly(lambda t: levels[np.searchsorted(times, t, 'right') - 1], dur, gains=(0.6, 0.55, 0.05),
                 values=truth, initial_pitch_deg=r.initial_pitch_deg)
    trial = cal.Trial('synthetic', times, levels, dur, r.initial_pitch_deg, f.t, np.degrees(f.pitch_slow),
                      f.t, f.accel, f.t, f.power)
    res = cal.calibrate([trial], ('cg_offset_x',), split=0.6, gains=(0.6, 0.55, 0.05), max_evals=18)
    assert res['values']['cg_offset_x'] == pytest.approx(0.015, abs=0.002)
    before, after = res['before']['trials'][0], res['after']['trials'][0]
    assert after['held_out']['pitch_fit_pct'] > max(95.0, before['held_out']['pitch_fit_pct'])
    assert res['after']['cost'] < res['before']['cost']


def test_calibrate_command_refuses_bad_options(capsys):
    assert cal.main([str(FLIGHT_LOG), '--params', 'wing_colour']) == 2
    assert 'wing_colour' in capsys.readouterr().err
    assert cal.main([str(FLIGHT_LOG), '--split', '0.99']) == 2
    assert '--split' in capsys.readouterr().err
    assert cal.main([str(FLIGHT_LOG), '--terms', 'pitch,beauty']) == 2
    assert '--terms' in capsys.readouterr().err


def test_objective_keeps_only_the_named_terms():
    part = {'pitch_fit_pct': 50.0, 'accel_mean_g': [1.1, 1.0], 'accel_std_g': [1.0, 1.0],
            'forward_mean_g': [0.0, 0.1], 'power_w': [1.0, 1.0]}
    assert cal.cost_of(part) == pytest.approx(3.0 * 0.5 + (1.0 + 4.0) / 4.0)
    assert cal.cost_of(part, ('accel_mean', 'power')) == pytest.approx(0.25)
    assert cal.cost_of(part, ('pitch',)) == pytest.approx(1.5)
    assert cal.cost_of({**part, 'waveform_fit_pct': 80.0}, ('waveform',)) == pytest.approx(3.0 * 0.2)
    assert cal.cost_of(part, ('waveform',)) == pytest.approx(3.0 * 2.0)      # no waveforms: the worst


def test_wingbeat_waveforms_identify_a_servo_delay():
    """The phase-averaged pitch, forward and up specific force over the wingbeat (Fig. 5B-C) of a
    flight with an 80 ms servo delay: the same plant with that delay reproduces them (seed noise
    only), the undelayed one does not: the term that identifies servo_delay_s (docs/twin.md)."""
    ref = _example_reference()
    times, levels = np.array(ref.step_times), np.radians(ref.step_pitch_deg)

    def flight(delay, seed):
        return twin.fly(lambda t: levels[np.searchsorted(times, t, 'right') - 1], 6.0, seed=seed,
                        gains=(0.6, 0.45, 0.05), values={'servo_delay_s': delay},
                        initial_pitch_deg=ref.initial_pitch_deg)

    def waves(f):
        return cal.wingbeat_waveforms(f.t, f.servo_left, f.t, f.pitch, f.t, f.accel, 1.0, 6.0)

    real = waves(flight(0.08, 1))
    assert set(real) == {'pitch', 'forward', 'up'} and all(len(w) == 50 for w in real.values())
    same = cal.waveform_fit(waves(flight(0.08, 0)), real)
    undelayed = cal.waveform_fit(waves(flight(0.0, 0)), real)
    assert same > 80.0 and undelayed < same - 40.0
    assert math.isnan(cal.waveform_fit(None, real))


def test_onboard_pid_fit_recovers_a_known_clamped_controller():
    """A command made by a PID with a clamped integral term (derivative on the error) from a
    step-and-noise error: the fit finds gains, bound and bias again."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 16.0, 0.01)
    noise = np.convolve(rng.normal(0, 1.5, len(t)), np.ones(20) / 20, 'same')
    e = np.where((t % 6.0) < 3.0, -4.0, 5.0) + noise
    truth = (0.61, 0.45, 0.04, 1.35, -0.2)
    u = cal._onboard_command(truth, e, 0.01, 15.0)
    pid = cal.fit_onboard_pid(e, u, 0.01)
    assert (pid.kp, pid.ki, pid.kd) == pytest.approx(truth[:3], rel=0.05)
    assert pid.integral_limit_deg == pytest.approx(1.35, rel=0.05)
    assert pid.bias_deg == pytest.approx(-0.2, abs=0.05)
    assert pid.rms_deg < 0.01 and pid.named['rms_deg'] > 0.1      # the named gains 0.6/0.55/0.05 do not


@pytest.mark.slow   # among the slowest of tests/tools: make test runs it, make test-fast not
def test_the_example_trial_board_clamps_its_integral_term():
    """Measured on the shipped trial: Kp/Ki/Kd 0.61/0.45/0.038 (the paper's appendix 0.6/0.45/0.05,
    not the file name's Ki 0.55), |Ki int e| <= 1.35 deg, residual 1.09 of a 4.70 deg command;
    0.62 deg of stroke offset reach the servos per degree of command (9.7 us, not 15.6)."""
    pid = cal.identify_onboard_pid(FLIGHT_LOG)
    assert pid.stroke_per_command == pytest.approx(0.62, abs=0.05)
    stack = pid.stack_controller()
    assert stack['pitch_kp'] == pytest.approx(pid.stroke_per_command * pid.kp, abs=1e-3)
    assert stack['delta_s_max_deg'] == pytest.approx(pid.stroke_per_command * 15.0, abs=0.05)
    assert pid.kp == pytest.approx(0.6, abs=0.05) and pid.ki == pytest.approx(0.45, abs=0.08)
    assert 0.02 < pid.kd < 0.06 and 1.0 < pid.integral_limit_deg < 1.8
    assert pid.rms_deg < 0.3 * pid.command_std_deg and pid.rms_deg < pid.named['rms_deg']


def _synthetic_trial(duration: float) -> cal.Trial:
    """The example log's reference flown ``duration`` s by the twin (seed 7), as a trial to fit."""
    r = _example_reference()
    times, levels = np.array(r.step_times), np.radians(r.step_pitch_deg)
    f = twin.fly(lambda t: levels[np.searchsorted(times, t, 'right') - 1], duration, gains=(0.6, 0.45, 0.05),
                 initial_pitch_deg=r.initial_pitch_deg, seed=7)
    return cal.Trial('synthetic', times, levels, duration, r.initial_pitch_deg, f.t, np.degrees(f.pitch_slow),
                     f.t, f.accel, f.t, f.power)


def test_evaluation_over_seeds_averages_and_reports_the_spread():
    """Three sensor-noise seeds: the fit is their mean, with a spread; one seed has none."""
    trial = _synthetic_trial(4.0)
    one = cal.evaluate([trial], {}, 0.6, 'offset', (0.6, 0.45, 0.05), seeds=1)['trials'][0]['whole']
    three = cal.evaluate([trial], {}, 0.6, 'offset', (0.6, 0.45, 0.05), seeds=3)['trials'][0]['whole']
    assert 'pitch_fit_pct_spread' not in one and three['pitch_fit_pct_spread'] > 0.0
    assert three['pitch_fit_pct'] < 100.0 and np.isfinite(three['pitch_fit_pct'])


def test_hold_out_first_swaps_the_parts():
    """``--hold-out first``: the held-out part is the flight's first 1 - split, the fit part the rest,
    each part's numbers those of its own interval."""
    trial = _synthetic_trial(5.0)
    last = cal.evaluate([trial], {}, 0.6, 'offset', (0.6, 0.45, 0.05))['trials'][0]
    first = cal.evaluate([trial], {}, 0.6, 'offset', (0.6, 0.45, 0.05), hold_out='first')['trials'][0]
    assert last['fit_part']['interval_s'] == pytest.approx([0.0, 3.0])
    assert last['held_out']['interval_s'] == pytest.approx([3.0, 5.0], abs=1e-6)
    assert first['held_out']['interval_s'] == pytest.approx([0.0, 2.0])
    assert first['fit_part']['interval_s'] == pytest.approx([2.0, 5.0], abs=1e-6)
    assert first['fit_part']['accel_mean_g'] != last['fit_part']['accel_mean_g']
