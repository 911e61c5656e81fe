"""STAR rhythm generator: the paper's analytic claims as tests (ROS-free core).

Paper: Results "STAR" (Eq. S3M), "Mapping forces and torques" (Eq. STAR), Methods "Analytical
properties of STAR" and "Discrete-time implementation of STAR", appendix "Selection of the
modulation function and phase-drift compensation" (Eqs. cos_integrated, delta_cos,
extended_s3m_phase).
"""

import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from airpulse_cpg.star import (
    StarCpg,
    StarOscillator,
    exogenous_phase,
    filter_alpha,
    half_stroke_durations,
    modulation_p,
    paper_discrete_phase,
    phase_invariant,
    phase_rate_bounds,
    reciprocal_coefficients,
    solve_phase_step,
    stroke_asymmetry,
    stroke_velocity_bound,
    wing_inputs,
)

F = 3.25                     # nominal flapping frequency [Hz] (paper Methods, compliant wings)
ZETA = math.radians(45.0)    # nominal amplitude: Phi = 90 deg peak-to-peak
A_VALUES = [-0.45, -0.3, -0.1, 0.0, 0.15, 0.3, 0.45]


def run(osc, n):
    """n steps: arrays of stroke y and unwrapped phase omega, index 0 = the initial state."""
    y, w = np.empty(n + 1), np.empty(n + 1)
    y[0], w[0] = osc.stroke, osc.phase
    for k in range(n):
        y[k + 1] = osc.step()
        w[k + 1] = osc.phase
    return y, w


# -- property (i): period 1/f ------------------------------------------------------------------

@pytest.mark.parametrize('a', A_VALUES)
def test_period_of_continuous_law_is_exactly_one_over_f(a):
    # T = int_0^{2 pi} p / (pi f) d omega (Methods (i)) ...
    t_quad, _ = quad(lambda w: modulation_p(w, a) / (math.pi * F), 0.0, 2.0 * math.pi, epsabs=1e-14)
    assert t_quad == pytest.approx(1.0 / F, rel=1e-12)

    # ... and the ODE omega_dot = pi f / p itself, integrated to omega = 2 pi.
    def crossing(t, w):
        return w[0] - 2.0 * math.pi
    crossing.terminal = True
    sol = solve_ivp(lambda t, w: [math.pi * F / modulation_p(w[0], a)], (0.0, 2.0 / F), [0.0],
                    events=crossing, rtol=1e-12, atol=1e-12, method='DOP853')
    assert sol.t_events[0][0] == pytest.approx(1.0 / F, rel=1e-9)


@pytest.mark.parametrize('a', A_VALUES)
def test_discrete_period_within_one_step_per_cycle_no_drift_over_1000_cycles(a):
    fs = 100.0
    osc = StarOscillator(fs, F, ZETA, a=a)
    cycles = 1000
    n = int(cycles * fs / F) + 3
    y, w = run(osc, n)
    # Cycle boundaries from the strokes: omega = 2 pi k is mid-downstroke, y falling through delta = 0.
    falling = np.nonzero((y[:-1] > 0.0) & (y[1:] <= 0.0))[0] + 1     # first sample after the crossing
    assert len(falling) >= cycles
    k = np.arange(1, len(falling) + 1)
    ideal = k * fs / F                                               # crossing time in steps
    # every crossing (hence every cycle boundary) within one servo step of k/f: no accumulated drift
    assert np.all(falling - ideal >= -1e-9)
    assert np.all(falling - ideal < 1.0 + 1e-9)
    periods = np.diff(falling)
    assert np.all(np.abs(periods - fs / F) <= 1.0)
    # and exactly: the invariant 0.5 w - A sin w advances by pi f t (appendix Eq. cos_integrated)
    t = np.arange(n + 1) / fs
    drift = phase_invariant(w, a) - math.pi * F * t
    assert np.max(np.abs(drift - drift[0])) < 1e-8


def test_euler_discretisation_would_drift():
    """Why the oscillator integrates exactly: the Methods' forward-Euler update loses period."""
    a, fs = 0.45, 100.0
    n = int(100 * fs / F)
    w = paper_discrete_phase(np.full(n, a), F, fs, cutoff_hz=None)
    mean_freq = w[-1] / (2.0 * math.pi) / (n / fs)
    assert abs(mean_freq / F - 1.0) > 0.03           # ~6.6 % at |A| = 0.45, 100 Hz


# -- property (ii): (T_up - T_down)/(T_up + T_down) = 4 A / pi ----------------------------------

@pytest.mark.parametrize('a', [-0.45, -0.3, -0.1, 0.1, 0.3, 0.45])
def test_stroke_asymmetry_measured_from_strokes_is_4a_over_pi(a):
    fs = 2000.0
    osc = StarOscillator(fs, F, ZETA, a=a)
    y, _ = run(osc, int(6 * fs / F))
    # extrema of the stroke, refined by a parabola through the three samples around each
    top = (y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:])
    bottom = (y[1:-1] < y[:-2]) & (y[1:-1] <= y[2:])
    i = np.nonzero(top | bottom)[0] + 1
    num = y[i + 1] - y[i - 1]
    den = y[i + 1] - 2.0 * y[i] + y[i - 1]
    t_ext = (i - 0.5 * num / den) / fs
    is_top = y[i] > 0.0
    t_up = [t_ext[j + 1] - t_ext[j] for j in range(len(i) - 1) if not is_top[j] and is_top[j + 1]]
    t_down = [t_ext[j + 1] - t_ext[j] for j in range(len(i) - 1) if is_top[j] and not is_top[j + 1]]
    assert len(t_up) >= 4 and len(t_down) >= 4
    t_up, t_down = np.mean(t_up), np.mean(t_down)
    ratio = (t_up - t_down) / (t_up + t_down)
    assert ratio == pytest.approx(4.0 * a / math.pi, abs=2e-4)
    # positive A: faster downstroke (wing moving down, y falling), Methods (ii)
    assert (t_down < t_up) == (a > 0)
    assert (t_down, t_up) == pytest.approx(half_stroke_durations(a, F), abs=1e-5)


@pytest.mark.parametrize('a', [-0.45, 0.2, 0.45])
def test_half_stroke_durations_match_their_integrals(a):
    t_down = quad(lambda w: modulation_p(w, a), -math.pi / 2, math.pi / 2)[0] / (math.pi * F)
    t_up = quad(lambda w: modulation_p(w, a), math.pi / 2, 3 * math.pi / 2)[0] / (math.pi * F)
    assert half_stroke_durations(a, F) == pytest.approx((t_down, t_up), rel=1e-12)
    assert stroke_asymmetry(a) == pytest.approx((t_up - t_down) / (t_up + t_down), rel=1e-12)


# -- property (iii): continuity and bounds -----------------------------------------------------

@pytest.mark.parametrize('fs', [100.0, 1000.0])
@pytest.mark.parametrize('a', [-0.45, 0.0, 0.3, 0.45])
def test_stroke_velocity_bounded_by_analytic_bound(fs, a):
    osc = StarOscillator(fs, F, ZETA, a=a)
    y, w = run(osc, int(5 * fs / F))
    h = 1.0 / fs
    bound = stroke_velocity_bound(a, F, ZETA)                  # zeta pi f / (0.5 - |A|)
    assert bound == pytest.approx(ZETA * math.pi * F / (0.5 - abs(a)))
    dy = np.abs(np.diff(y))
    assert dy.max() <= bound * h * (1.0 + 1e-9)
    lo, hi = phase_rate_bounds(a, F)
    dw = np.diff(w) / h
    assert dw.min() >= lo * (1.0 - 1e-9) and dw.max() <= hi * (1.0 + 1e-9)
    if fs == 1000.0:
        assert dy.max() >= 0.95 * bound * h                     # the bound is tight
        # velocity continuous: its step-to-step change bounded by |y''|max * step
        v = np.diff(y) / h
        p_min = 0.5 - abs(a)
        acc_bound = ZETA * (math.pi * F) ** 2 * (1.0 / p_min ** 2 + abs(a) / p_min ** 3)
        assert np.max(np.abs(np.diff(v))) <= acc_bound * h * 1.01


def test_stroke_stays_continuous_through_modulation_steps():
    fs = 100.0
    osc = StarOscillator(fs, F, ZETA)
    a_max, a_rate = osc.a_max, osc.a_rate_max
    rng = np.random.default_rng(7)
    y, states = [], []
    for k in range(3000):
        if k % 20 == 0:
            osc.set(a=float(rng.uniform(-0.6, 0.6)), offset_rad=float(rng.uniform(-0.3, 0.3)))
        y.append(osc.step())
        states.append(osc.state)
    h = 1.0 / fs
    bound = ZETA * (math.pi * F + a_rate) / (0.5 - a_max) + osc.offset_rate_max
    assert np.max(np.abs(np.diff(y))) <= bound * h
    assert max(abs(s.a) for s in states) <= a_max
    w = [s.phase for s in states]
    assert np.all(np.diff(w) > 0.0)                               # monotonic phase
    assert min(s.phase_rate for s in states) > 0.0                # extended law: (pi f + A_dot sin w)/p


def test_a_beyond_margin_is_clamped_and_reported():
    osc = StarOscillator(100.0, F, ZETA)
    assert osc.set(a=0.49) is True
    assert osc.a_clamped and osc.clamp_count == 1
    for _ in range(300):
        osc.step()
    assert osc.state.a == pytest.approx(0.45)
    assert osc.state.a_command == 0.45 and osc.state.a_clamped
    assert osc.set(a=-0.7) is True and osc.clamp_count == 2
    assert osc.set(a=0.2) is False and not osc.a_clamped
    with pytest.raises(ValueError, match='a_max'):
        StarOscillator(100.0, F, ZETA, a_max=0.5)


@pytest.mark.parametrize('kwargs, word', [
    ({'a': math.nan}, 'a'), ({'offset_rad': math.inf}, 'offset_rad'),
    ({'amplitude_rad': -0.1}, 'amplitude_rad'), ({'frequency_hz': 0.0}, 'frequency_hz'),
])
def test_bad_commands_rejected_with_their_name(kwargs, word):
    osc = StarOscillator(100.0, F, ZETA)
    with pytest.raises(ValueError, match=word):
        osc.set(**kwargs)
    assert math.isfinite(osc.step())


def test_offset_amplitude_frequency_rate_limited():
    fs = 100.0
    osc = StarOscillator(fs, F, ZETA, offset_rate_max=2.0, amplitude_rate_max=1.0, frequency_rate_max=4.0)
    osc.set(offset_rad=0.3, amplitude_rad=ZETA + 0.2, frequency_hz=F + 1.0)
    d, z, f = [], [], []
    for _ in range(100):
        osc.step()
        d.append(osc.state.delta)
        z.append(osc.state.amplitude)
        f.append(osc.state.frequency)
    assert np.max(np.diff([0.0] + d)) == pytest.approx(2.0 / fs)
    assert np.max(np.diff([ZETA] + z)) == pytest.approx(1.0 / fs)
    assert np.max(np.diff([F] + f)) == pytest.approx(4.0 / fs)
    assert (d[-1], z[-1], f[-1]) == pytest.approx((0.3, ZETA + 0.2, F + 1.0))


def test_phase_is_unwrapped():
    osc = StarOscillator(100.0, F, ZETA, a=0.3)
    _, w = run(osc, int(200 * 100.0 / F))
    assert w[-1] == pytest.approx(2.0 * math.pi * 200, abs=0.5)
    assert np.all(np.diff(w) > 0.0)


# -- time-varying A: filtering r = 1/p vs p ----------------------------------------------------

def _standard(smoothing, cutoff_hz, a_seq, fs=100.0):
    osc = StarOscillator(fs, F, ZETA, law='standard', smoothing=smoothing, cutoff_hz=cutoff_hz,
                         a_rate_max=math.inf)
    w = np.empty(len(a_seq))
    for k, a in enumerate(a_seq):
        osc.set(a=float(a))
        osc.step()
        w[k] = osc.phase
    return w


def test_filtering_reciprocal_vs_p_phase_error_quantified():
    """Paper Fig. 3J-L claims filtering 1/p accumulates less phase error than filtering p.

    Quantified here against the unfiltered standard law driven by the same zero-mean A command
    (30 s of random steps every 0.15 s, |A| <= 0.4, f_c = 2 Hz, 100 Hz). The claim is NOT
    reproduced: r_s, a convex mixture of 1/p functions, runs the rhythm fast while A varies
    (Jensen), in this implementation and in the paper's literal discrete scheme alike; filtering
    p (a first-order filter on A) stays within a few radians. This test pins that finding.
    """
    fs, n = 100.0, 3000
    rng = np.random.default_rng(1)
    a_seq = np.repeat(rng.uniform(-0.4, 0.4, n // 15 + 1), 15)[:n]
    a_seq -= a_seq.mean()
    ref = _standard('p', None, a_seq)
    err_r = _standard('r', 2.0, a_seq) - ref
    err_p = _standard('p', 2.0, a_seq) - ref
    assert abs(err_r[-1]) > 5.0 * abs(err_p[-1])
    assert err_r[-1] > 10.0                                  # systematically ahead (rhythm too fast)
    assert abs(err_p[-1]) < 5.0
    # the paper's literal scheme (IIR on the sampled r or p, forward Euler)
    lit_ref = paper_discrete_phase(a_seq, F, fs, None)
    lit_r = paper_discrete_phase(a_seq, F, fs, 2.0, 'r')[-1] - lit_ref[-1]
    lit_p = paper_discrete_phase(a_seq, F, fs, 2.0, 'p')[-1] - lit_ref[-1]
    assert abs(lit_r) > 2.0 * abs(lit_p)


PAPER_F, PAPER_FS, PAPER_ALPHA = 3.75, 100.0, 0.18    # paper Fig. 3H-L


def _paper_exogenous_case(seed):
    """Fig. 3H-L: 2 s of p(t) = 0.5 + 0.2 sin(2 pi 2 t) + 0.1 noise, clipped to [0.3, 0.7].

    Error = cos omega of the unfiltered law minus cos omega of the filtered law (same p(t));
    smoothness = std of the angular acceleration d(omega_dot)/dt.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(2.0 * PAPER_FS)) / PAPER_FS
    p = np.clip(0.5 + 0.2 * np.sin(2.0 * math.pi * 2.0 * t) + 0.1 * rng.standard_normal(t.size), 0.3, 0.7)
    w_raw, rate_raw = exogenous_phase(p, PAPER_F, PAPER_FS)
    out = {'raw_acc_std': np.std(np.diff(rate_raw) * PAPER_FS)}
    for var in ('r', 'p'):
        w, rate = exogenous_phase(p, PAPER_F, PAPER_FS, PAPER_ALPHA, var)
        err = np.abs(np.cos(w_raw) - np.cos(w))
        out[var] = (err.mean(), err.max(), np.std(np.diff(rate) * PAPER_FS))
    return out


@pytest.mark.parametrize('seed', range(6))
def test_paper_setting_filtering_reciprocal_beats_filtering_p(seed):
    """The paper's claim (Fig. 3J-L) holds for an exogenous p(t): filtering 1/p keeps the phase.

    A linear filter on r = 1/p only delays the integrand of the phase; filtering p lowers the mean
    of 1/p (Jensen) and the rhythm falls behind. Measured (seeds 0-5): mean |error| 0.15-0.24
    (1/p) against 0.54-0.77 (p), max 0.42-0.79 against 1.76-1.98; both filters smooth the angular
    acceleration about sixfold, filtering p slightly more (std ~100 against ~110 rad/s^2).
    """
    m = _paper_exogenous_case(seed)
    (mae_r, max_r, acc_r), (mae_p, max_p, acc_p) = m['r'], m['p']
    assert mae_r < 0.3 and mae_p > 0.5
    assert mae_r < 0.5 * mae_p
    assert max_r < max_p
    assert max(acc_r, acc_p) < 0.25 * m['raw_acc_std']        # both smooth the rhythm ...
    assert acc_p < acc_r < 1.25 * acc_p                       # ... at a comparable level


def test_exogenous_phase_unfiltered_and_constant_p():
    w, rate = exogenous_phase(np.full(100, 0.5), PAPER_F, PAPER_FS)
    assert w[-1] == pytest.approx(2.0 * math.pi * PAPER_F * 1.0)      # p = 0.5: period 1/f
    for var in ('r', 'p'):
        wf, _ = exogenous_phase(np.full(100, 0.4), PAPER_F, PAPER_FS, PAPER_ALPHA, var)
        assert wf == pytest.approx(exogenous_phase(np.full(100, 0.4), PAPER_F, PAPER_FS)[0])
    with pytest.raises(ValueError, match='alpha'):
        exogenous_phase(np.full(3, 0.5), PAPER_F, PAPER_FS, 1.5)
    with pytest.raises(ValueError, match='positive'):
        exogenous_phase(np.array([0.5, 0.0]), PAPER_F, PAPER_FS)


def test_reciprocal_filter_exact_for_constant_a_and_bounded_in_transients():
    a = 0.35
    c = reciprocal_coefficients(a, 80)
    w = np.linspace(-math.pi, math.pi, 101)
    r = np.cos(np.outer(w, np.arange(81))) @ c
    assert np.allclose(r, 1.0 / modulation_p(w, a), rtol=1e-13)
    osc = StarOscillator(100.0, F, ZETA, law='standard', smoothing='r', cutoff_hz=2.0)
    osc.set(a=0.45)
    lo, hi = phase_rate_bounds(0.45, F)
    for _ in range(300):
        osc.step()
        assert lo * (1 - 1e-9) <= osc.state.phase_rate <= hi * (1 + 1e-9)
    assert osc.state.a == 0.45           # converged: back on the exact constant-A law


def test_filter_alpha():
    assert filter_alpha(2.0, 100.0) == pytest.approx(1.0 - math.exp(-2.0 * math.pi * 2.0 / 100.0))
    assert filter_alpha(None, 100.0) == 1.0
    assert filter_alpha(0.5, 1000.0) == pytest.approx(2.0 * math.pi * 0.5 / 1000.0, rel=2e-3)


# -- antisymmetric A pulse: phase difference Delta (appendix Eq. delta_cos) ----------------------

def _pulse(law, smoothing='auto', fs=100.0, amplitude=0.3):
    cpg = StarCpg(fs, F, ZETA, law=law, smoothing=smoothing)
    delta, hist, sums = [], 0.0, []
    for k in range(int(6.0 * fs)):
        t = k / fs
        a = amplitude if 0.5 <= t < 1.2 else 0.0
        a_prev = (cpg.left.state.a, cpg.right.state.a)
        s_prev = math.sin(cpg.left.phase) + math.sin(cpg.right.phase)
        cpg.set(a_left=a, a_right=-a)
        cpg.step()
        # the discrete history integral int A_dot (sin w_L + sin w_R) dt of Eq. delta_cos
        hist += (cpg.left.state.a - a_prev[0]) * s_prev
        sums.append((cpg.left.state.a, math.sin(cpg.left.phase) + math.sin(cpg.right.phase), hist))
        delta.append(cpg.phase_difference)
    return np.array(delta), sums


def test_extended_law_returns_phase_difference_to_zero_standard_leaves_residual():
    d_ext, _ = _pulse('extended')
    d_std, _ = _pulse('standard')
    d_std_p, sums = _pulse('standard', smoothing='p')
    assert np.max(np.abs(d_ext)) > 0.05                     # the pulse did skew the wings ...
    assert abs(d_ext[-1]) < 1e-9                            # ... and the extended law removes it
    assert abs(d_std[-1]) > 0.5                             # the standard law keeps a residual
    assert abs(d_std_p[-1]) > 0.5
    # the standard law follows the paper's Delta(t) = 2{A (sin w_L + sin w_R) - int A_dot (..) dt}
    predicted = np.array([2.0 * (a * s - h) for a, s, h in sums])
    assert np.max(np.abs(d_std_p - predicted)) < 1e-9


# -- helpers -----------------------------------------------------------------------------------

def test_wing_inputs_from_channels():
    assert wing_inputs(0.1, 0.2, 0.05, 0.0, 0.1, 0.02) == pytest.approx((0.25, 0.35, 0.08, 0.12))


def test_solve_phase_step_inverts_the_invariant():
    for a in (-0.45, 0.0, 0.45):
        for w0 in (-2.0, 0.0, 0.3, 7.0):
            for inc in (1e-4, 0.1, 1.0, -0.05):
                w1 = solve_phase_step(w0, a, inc)
                assert phase_invariant(w1, a) - phase_invariant(w0, a) == pytest.approx(inc, abs=1e-12)


def test_stroke_sign_and_mid_downstroke_origin():
    """y = delta - zeta sin(omega): omega = 0 is mid-downstroke with the wing moving down."""
    osc = StarOscillator(1000.0, F, ZETA, offset_rad=0.1)
    assert osc.stroke == pytest.approx(0.1)
    assert osc.state.stroke_rate < 0.0
    y1 = osc.step()
    assert y1 < 0.1
