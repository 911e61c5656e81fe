"""PID core (airpulse_controller.pid): paper Eq. pid_virtual_modulation plus
anti-windup, derivative on the measurement, yaw wrap and bumpless changes."""

import math

import pytest

from airpulse_controller.pid import Pid, PidGains, wrap_pi

DEG = math.pi / 180.0
OFFSET_PITCH = PidGains(0.6, 0.45, 0.05)   # paper appendix, stroke-offset channel
DT = 0.01                                 # 100 Hz, as on the board


def simulate(pid, ref_of_t, t_end, gain=1.0, tau=0.5, limits=(-math.inf, math.inf), x0=0.0,
             aw_limits=None, disturbance=lambda t: 0.0):
    """First-order plant tau x' = -x + gain*(u + d(t)) with u = sat(nu); returns (t, x, u) lists.

    ``aw_limits`` are the limits the PID is told about (default: the real ones);
    passing infinite ones disables its anti-windup while the actuator still saturates.
    """
    x, ts, xs, us = x0, [], [], []
    n = int(round(t_end / DT))
    for k in range(n):
        t = k * DT
        out = pid.update(ref_of_t(t), x, DT, limits if aw_limits is None else aw_limits)
        u = min(max(out.nu, limits[0]), limits[1])
        x += DT * (-x + gain * (u + disturbance(t))) / tau
        ts.append(t)
        xs.append(x)
        us.append(u)
    return ts, xs, us


@pytest.mark.parametrize('angle, expected', [
    (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi), (-3 * math.pi, math.pi),
    (0.1, 0.1), (2 * math.pi - 0.1, -0.1), (-2 * math.pi + 0.1, 0.1), (7.0, 7.0 - 2 * math.pi),
])
def test_wrap_pi_interval(angle, expected):
    w = wrap_pi(angle)
    assert -math.pi < w <= math.pi
    assert w == pytest.approx(expected, abs=1e-12)


def test_step_response_first_order_plant_settles():
    pid = Pid(OFFSET_PITCH)
    ref = 10 * DEG
    ts, xs, _ = simulate(pid, lambda t: ref, 30.0)
    # settles: within 2 % of the step for the last 10 s, no steady-state error (integral action)
    tail = [x for t, x in zip(ts, xs, strict=True) if t >= 20.0]
    assert max(abs(x - ref) for x in tail) < 0.02 * ref
    assert abs(xs[-1] - ref) < 0.005 * ref
    # the integrator carries the steady-state command u = x/gain = ref (P alone would leave an offset)
    assert pid.i_term == pytest.approx(ref, rel=0.02)


def test_without_integral_a_steady_state_error_remains():
    pid = Pid(PidGains(0.6, 0.0, 0.05))
    ref = 10 * DEG
    _, xs, _ = simulate(pid, lambda t: ref, 20.0)
    assert xs[-1] == pytest.approx(ref * 0.6 / 1.6, rel=0.01)     # x = Kp/(1+Kp) ref


def _overshoot_after_long_saturation(anti_windup: bool) -> tuple[float, float]:
    """The robot is held (a -20 deg disturbance) for 10 s so the command saturates at +15 deg,
    then released; returns (overshoot above the 10 deg setpoint, final error)."""
    limits = (-15 * DEG, 15 * DEG)
    pid = Pid(PidGains(0.6, 0.45, 0.05))
    ts, xs, _ = simulate(pid, lambda t: 10 * DEG, 40.0, gain=2.0, limits=limits,
                         aw_limits=None if anti_windup else (-math.inf, math.inf),
                         disturbance=lambda t: -20 * DEG if t < 10.0 else 0.0)
    assert xs[int(9.9 / DT)] < 0.0                   # really held below the setpoint, saturated
    after = [x for t, x in zip(ts, xs, strict=True) if t >= 10.0]
    return max(0.0, max(after) - 10 * DEG), abs(xs[-1] - 10 * DEG)


def test_anti_windup_bounds_overshoot_after_long_saturation():
    with_aw, err_aw = _overshoot_after_long_saturation(True)
    without_aw, _ = _overshoot_after_long_saturation(False)
    assert without_aw > 10 * DEG                 # the wound-up integrator drives far past the setpoint
    assert with_aw < 0.3 * without_aw            # conditional integration bounds it
    assert err_aw < 0.05 * 10 * DEG


def test_integration_stops_only_in_the_saturated_direction():
    pid = Pid(PidGains(1.0, 1.0, 0.0))
    limits = (-0.1, 0.1)
    out = pid.update(1.0, 0.0, DT, limits)            # e = +1, nu = 1 > 0.1: saturated high
    assert out.saturated == 1 and not out.integrating and pid.i_term == 0.0
    out = pid.update(-1.0, 0.0, DT, limits)           # saturated low with e < 0: holds
    assert out.saturated == -1 and not out.integrating and pid.i_term == 0.0
    pid.set_i_term(0.5)                               # a wound-up integral term ...
    out = pid.update(0.0, 0.05, DT, limits)           # ... is kept within the bounds; e < 0 unwinds it
    assert out.integrating
    assert pid.i_term == pytest.approx(0.1)
    out = pid.update(0.0, 0.05, DT, limits)
    assert pid.i_term == pytest.approx(0.1 - 0.05 * DT)


def test_freeze_holds_the_integrator():
    pid = Pid(OFFSET_PITCH)
    pid.update(0.1, 0.0, DT)
    before = pid.i_term
    out = pid.update(0.1, 0.0, DT, freeze=True)
    assert pid.i_term == before and not out.integrating


def test_derivative_on_measurement_no_kick_on_reference_step():
    pid = Pid(OFFSET_PITCH)
    for _ in range(10):
        pid.update(0.0, 0.0, DT)
    out = pid.update(0.5, 0.0, DT)                   # reference step, measurement constant
    assert out.d_term == 0.0
    assert out.p_term == pytest.approx(0.6 * 0.5)


def test_derivative_is_low_pass_filtered_measurement_rate():
    pid = Pid(PidGains(0.0, 0.0, 1.0), derivative_cutoff_hz=2.0)
    rate = 0.3                                       # rad/s ramp of the measurement
    outs = [pid.update(0.0, rate * k * DT, DT) for k in range(300)]
    assert outs[0].d_term == 0.0                     # first sample: no previous measurement
    assert outs[-1].d_term == pytest.approx(-rate, rel=1e-3)   # converged to -Kd x_dot
    # first-order: after one time constant 1/(2 pi fc) it reached ~63 %
    k_tau = int(round(1.0 / (2 * math.pi * 2.0) / DT))
    assert -outs[k_tau + 1].d_term / rate == pytest.approx(1 - math.exp(-1), abs=0.06)
    # a wingbeat-rate (3.25 Hz) measurement ripple is attenuated
    pid2 = Pid(PidGains(0.0, 0.0, 1.0), derivative_cutoff_hz=2.0)
    amp, w = 0.01, 2 * math.pi * 3.25
    ds = [pid2.update(0.0, amp * math.sin(w * k * DT), DT).d_term for k in range(400)]
    assert max(abs(d) for d in ds[200:]) < 0.6 * amp * w


def test_yaw_error_wraps_across_pi():
    pid = Pid(PidGains(0.15, 0.0, 0.0), wrap=True)
    out = pid.update(179 * DEG, -179 * DEG, DT)
    assert out.error == pytest.approx(-2 * DEG)
    assert out.nu == pytest.approx(0.15 * -2 * DEG)
    out = pid.update(-179 * DEG, 179 * DEG, DT)
    assert out.error == pytest.approx(2 * DEG)
    # exactly opposite heading: error +pi (interval (-pi, pi])
    assert pid.update(0.0, math.pi, DT).error == pytest.approx(math.pi)
    assert pid.update(math.pi, 0.0, DT).error == pytest.approx(math.pi)


def test_yaw_derivative_across_the_wrap_is_small():
    pid = Pid(PidGains(0.0, 0.0, 1.0), wrap=True, derivative_cutoff_hz=50.0)
    pid.update(0.0, 179.5 * DEG, DT)
    out = pid.update(0.0, -179.5 * DEG, DT)          # measurement moved +1 deg across +-pi
    assert out.d_term < 0.0
    assert abs(out.d_term) < 1 * DEG / DT
    unwrapped = Pid(PidGains(0.0, 0.0, 1.0), wrap=False, derivative_cutoff_hz=50.0)
    unwrapped.update(0.0, 179.5 * DEG, DT)
    assert abs(unwrapped.update(0.0, -179.5 * DEG, DT).d_term) > 100 * DEG / DT * 0.5


def test_reset_clears_integrator_and_derivative():
    pid = Pid(OFFSET_PITCH)
    for k in range(50):
        pid.update(0.2, 0.01 * k, DT)
    assert pid.i_term != 0.0 and pid.measurement_rate != 0.0
    pid.reset()
    assert pid.i_term == 0.0 and pid.integral == 0.0 and pid.measurement_rate == 0.0


def test_bumpless_gain_change():
    pid = Pid(OFFSET_PITCH)
    for k in range(100):
        last = pid.update(0.2, 0.001 * k, DT)
    nu_before = last.nu
    pid.set_gains(PidGains(0.9, 0.7, 0.07))          # the STAR gains, mid-flight
    # same error and measurement as the last step: output continues without a jump
    out = pid.update(0.2, 0.001 * 100, DT)
    assert abs(out.nu - nu_before) < 0.01 * abs(nu_before) + 0.7 * 0.2 * DT * 2
    # a naive gain switch would have jumped by dKp * e
    assert abs(0.3 * last.error) > 10 * abs(out.nu - nu_before)


def test_integral_reported_in_rad_s():
    pid = Pid(PidGains(0.0, 0.5, 0.0))
    for _ in range(100):
        out = pid.update(0.1, 0.0, DT)
    assert out.integral == pytest.approx(0.1 * 1.0, rel=1e-9)     # 1 s at e = 0.1 rad


def test_gap_in_samples_is_not_integrated():
    pid = Pid(OFFSET_PITCH, max_dt=0.2)
    pid.update(0.1, 0.0, DT)
    before = pid.i_term
    out = pid.update(0.1, 0.0, 5.0)                  # 5 s gap: no integration, derivative restarted
    assert pid.i_term == before and out.d_term == 0.0


@pytest.mark.parametrize('bad', [
    dict(reference=math.nan, measurement=0.0, dt=DT),
    dict(reference=0.0, measurement=math.inf, dt=DT),
    dict(reference=0.0, measurement=0.0, dt=math.nan),
])
def test_non_finite_inputs_rejected(bad):
    with pytest.raises(ValueError, match='non-finite'):
        Pid(OFFSET_PITCH).update(**bad)


def test_invalid_gains_rejected():
    with pytest.raises(ValueError, match='kp'):
        PidGains(-1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match='ki'):
        PidGains(0.0, math.nan, 0.0)


def test_integral_limit_bounds_the_integral_term_and_leaves_an_error():
    """The real trial's board clamps its integral term (docs/twin.md): with a bound below the
    command the plant needs, a steady error remains and the term sits at the bound."""
    need = 10 * DEG                                   # steady command the disturbance asks for
    free = Pid(OFFSET_PITCH)
    simulate(free, lambda t: 0.0, 30.0, disturbance=lambda t: -need)
    assert free.i_term == pytest.approx(need, rel=0.02)
    bounded = Pid(OFFSET_PITCH, integral_limit=1.35 * DEG)
    _, xs, _ = simulate(bounded, lambda t: 0.0, 30.0, disturbance=lambda t: -need)
    assert bounded.i_term == pytest.approx(1.35 * DEG)
    # x = gain (u - need), u = Kp (-x) + i  =>  x = (i - need) / (1 + Kp)
    assert xs[-1] == pytest.approx((1.35 * DEG - need) / 1.6, rel=0.02)
    with pytest.raises(ValueError, match='integral_limit'):
        Pid(OFFSET_PITCH, integral_limit=0.0)
