"""STAR: the Stroke Timing Asymmetry Rhythm phase-domain rhythm generator (ROS-free core).

Paper equations implemented (``airpulse-paper.tex``):

- Results "STAR", Eq. (S3M): ``omega_dot = pi f / p(omega)``, ``p(omega) = 0.5 - A cos(omega)``,
  ``|A| < 0.5``; phase origin ``omega = 0`` at mid-downstroke.
- Results "Mapping forces and torques", Eq. (STAR): ``y = zeta sin(omega) + delta`` per wing, with
  independent ``f``, ``zeta``, ``delta`` and ``A``; per-wing inputs ``delta_{L,R} = delta_0 + delta_s -/+
  delta_d`` and ``A_{L,R} = A_0 + A_s -/+ A_d``.
- Methods "Analytical properties of STAR": (i) period ``1/f`` for constant A, (ii)
  ``(T_up - T_down)/(T_up + T_down) = 4A/pi``, (iii) ``pi f/(0.5+|A|) <= omega_dot <= pi f/(0.5-|A|)``.
- Methods "Discrete-time implementation of STAR": first-order IIR on ``r = 1/p`` with
  ``alpha = 1 - exp(-2 pi f_c / f_servo)``.
- Appendix "Selection of the modulation function and phase-drift compensation": the integrated
  form ``0.5 omega - A sin(omega) = pi f t - int A_dot sin(omega) dt + C`` (Eq. cos_integrated),
  the left-right phase difference Delta(t) (Eq. delta_cos) and the extended law
  ``omega_dot = (pi f + A_dot sin(omega)) / p`` (Eq. extended_s3m_phase).

Sign convention of this stack
-----------------------------
The stack's stroke angle is positive = wing UP (architecture note, ``Modulation.msg``). The paper
puts the downstroke at ``omega in [-pi/2, pi/2]`` where ``zeta sin(omega)`` rises, i.e. the paper's
``y`` is positive along the downstroke. So that ``A > 0`` still means "faster downstroke" and
``delta > 0`` means "offset up", the law is written here in up-positive angles as::

    y = delta - zeta sin(omega)

(the paper's Eq. STAR with ``y`` and ``delta`` negated). Everything in the phase domain (p, the
phase laws, the period and asymmetry properties, Delta(t)) is exactly the paper's.

Discrete-time integration
-------------------------
Between two servo steps the modulation is held (zero-order hold) and the phase flow is integrated
exactly, not by the forward-Euler update of the Methods (at ``|A| = 0.45`` and 100 Hz Euler
advances up to 2 rad per step and loses about 6 % of the period). For a held ``p = 0.5 - A cos``
the flow has the closed form of the appendix, ``0.5 omega - A sin(omega) = pi f t + C`` (a Kepler
equation), solved by safeguarded Newton; hence the period is exactly ``1/f`` with no accumulated
drift over any number of cycles. While the IIR on ``r = 1/p`` has not converged, ``r`` is not of
that form and the flow ``omega_dot = pi f r_s(omega)`` is integrated with RK4 sub-steps.

Smoothing of modulation updates (paper Methods: IIR with ``alpha = 1 - exp(-2 pi f_c/f_servo)``)
-------------------------------------------------------------------------------------------------
``smoothing='r'``: the IIR on ``r = 1/p`` is applied to the *function* ``r(.) = 1/p(.)``: the filter
state is the Fourier series of ``r_s(omega)`` (exact for ``1/(0.5 - A cos)``: coefficients
``c_0 (1, 2b, 2b^2, ...)``, ``c_0 = 1/sqrt(0.25 - A^2)``, ``b = A/(0.5 + sqrt(0.25 - A^2))``), each
coefficient filtered with ``alpha``, evaluated at the current phase. Constant A is reproduced
exactly (properties (i)-(iii) hold) and ``r_s`` stays inside the bounds of property (iii). The
paper's literal ``r_s[n] = alpha r(omega[n]) + (1 - alpha) r_s[n-1]`` (:func:`paper_discrete_phase`)
also low-passes the intra-cycle variation of ``r`` and, with ``f_c`` below the flapping frequency,
changes the period by tens of percent even for constant A.
``smoothing='p'``: the same IIR on ``p(.)``; ``p`` being linear in A this is a first-order IIR on A.
``smoothing='auto'`` (default): 'p' under the extended law, 'r' under the standard law.

Which filter, in which mode, and why
------------------------------------
The node (``cpg_node``, parameter ``smoothing``, default ``auto``) filters **p** (a first-order
IIR on A) under the **extended** law, the node's default, and **r = 1/p** (the paper's choice)
under the **standard** law.

- Extended law: the phase is an algebraic function of time and A,
  ``0.5 omega - A sin(omega) = pi f t + C``, so the smoothing must act on A for that invariant
  (zero drift) to hold.
- Standard law: the paper's filter on ``1/p``. Its advantage is real when ``p`` is an
  *exogenous* time signal, the setting of the paper's Fig. 3H-L (``p(t) = 0.5 + 0.2 sin(2 pi 2 t)
  + 0.1 noise`` clipped to [0.3, 0.7], 100 Hz, 3.75 Hz, alpha = 0.18,
  :func:`exogenous_phase`): the phase is the integral of ``pi f r``, a linear filter on ``r``
  keeps that integral (only delayed), while filtering ``p`` lowers the mean of ``1/p`` (Jensen)
  and the rhythm falls behind; measured over 2 s (six seeds), the mean ``|cos omega - cos
  omega_filtered|`` is about 0.16 filtering 1/p against about 0.64 filtering p, at a comparable
  smoothness (std of the angular acceleration about 110 against 100 rad/s^2, unfiltered
  about 640 rad/s^2).
- It does NOT hold when ``p`` is the phase-dependent STAR function ``p(omega) = 0.5 - A cos(omega)``
  filtered below the wingbeat (the modulation the node actually runs): ``r_s``, a convex mixture
  of ``1/p`` functions, shortens the period while A varies (Jensen: ``1/r_s <= p`` of the mixed
  A), so filtering 1/p advances the rhythm, with this exact-integration filter and with the
  paper's literal discrete scheme alike; filtering p (a filter on A) stays within a few radians.

``tests/cores/test_star.py`` measures both settings; ``docs/cpg.md`` summarises the choice.

Extended law: on each modulation update the phase is moved so that the invariant
``0.5 omega - A sin(omega)`` is unchanged (the integral of the extended law's ``A_dot sin(omega)/p``
term across the update), then flows as above. With A smoothing ('p') this is exact: the invariant
advances by exactly ``pi f dt`` per step whatever ``A(t)`` is. Monotonic phase with the extended law
needs ``|A_dot| < pi f``; the applied A is rate-limited to ``min(a_rate_max, pi f/2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

A_ADMISSIBLE = 0.5          # |A| < 0.5 (paper Eq. S3M)
A_MAX_DEFAULT = 0.45        # configured margin inside the admissible domain
LAWS = ('extended', 'standard')
SMOOTHINGS = ('auto', 'r', 'p')
_TWO_PI = 2.0 * math.pi
_RK4_MAX_DPHASE = 0.05      # rad of phase per RK4 sub-step
_CONVERGED_REL = 1e-13      # IIR on r: snap to the target below this relative difference


# ----------------------------------------------------------------------------------------------
# Closed-form properties (paper Methods "Analytical properties of STAR")
# ----------------------------------------------------------------------------------------------

def modulation_p(omega, a):
    """Modulation function ``p(omega) = 0.5 - A cos(omega)`` (paper Eq. S3M)."""
    return 0.5 - a * np.cos(omega)


def phase_invariant(omega, a):
    """``0.5 omega - A sin(omega)``: the left side of paper appendix Eq. cos_integrated.

    Under the extended law it advances as ``pi f t`` exactly; under the standard law it lags by
    ``int A_dot sin(omega) dt``.
    """
    return 0.5 * omega - a * np.sin(omega)


def half_stroke_durations(a: float, frequency_hz: float) -> tuple[float, float]:
    """``(T_down, T_up) = (1/(2f) - 2A/(pi f), 1/(2f) + 2A/(pi f))`` (paper Methods (ii))."""
    _check_a(a, A_ADMISSIBLE)
    half = 0.5 / frequency_hz
    skew = 2.0 * a / (math.pi * frequency_hz)
    return half - skew, half + skew


def stroke_asymmetry(a: float) -> float:
    """``(T_up - T_down)/(T_up + T_down) = 4A/pi`` (paper Methods (ii))."""
    _check_a(a, A_ADMISSIBLE)
    return 4.0 * a / math.pi


def phase_rate_bounds(a: float, frequency_hz: float) -> tuple[float, float]:
    """``pi f/(0.5+|A|) <= omega_dot <= pi f/(0.5-|A|)`` [rad/s] (paper Methods (iii))."""
    _check_a(a, A_ADMISSIBLE)
    return math.pi * frequency_hz / (0.5 + abs(a)), math.pi * frequency_hz / (0.5 - abs(a))


def stroke_velocity_bound(a: float, frequency_hz: float, amplitude_rad: float) -> float:
    """Largest stroke velocity ``zeta pi f/(0.5-|A|)`` [rad/s] for constant A (Methods (iii))."""
    return abs(amplitude_rad) * phase_rate_bounds(a, frequency_hz)[1]


def filter_alpha(cutoff_hz: float | None, rate_hz: float) -> float:
    """IIR coefficient ``alpha = 1 - exp(-2 pi f_c / f_servo)`` (paper Methods, discrete STAR).

    ``cutoff_hz`` None or infinite means no filtering (alpha = 1).
    """
    if cutoff_hz is None or math.isinf(cutoff_hz):
        return 1.0
    if not (cutoff_hz > 0.0) or not (rate_hz > 0.0):
        raise ValueError(f'filter cutoff {cutoff_hz!r} Hz and rate {rate_hz!r} Hz must be > 0')
    return 1.0 - math.exp(-_TWO_PI * cutoff_hz / rate_hz)


def solve_phase_step(omega0: float, a: float, increment: float) -> float:
    """The phase ``omega1`` with ``[0.5 w - A sin w]_{omega0}^{omega1} = increment``.

    This is the exact flow of the phase law with A held (paper appendix Eq. cos_integrated with
    A_dot = 0): ``increment = pi f dt``. The left side is strictly increasing in omega1 (its
    derivative is ``p > 0`` for ``|A| < 0.5``), so the root is unique; safeguarded Newton on the
    bracket given by ``0.5 - |A| <= p <= 0.5 + |A|``.
    """
    if increment == 0.0:
        return omega0
    lo_slope, hi_slope = 0.5 - abs(a), 0.5 + abs(a)
    d1, d2 = increment / lo_slope, increment / hi_slope
    lo, hi = omega0 + min(d1, d2), omega0 + max(d1, d2)
    s0 = math.sin(omega0)
    w = omega0 + increment / (0.5 - a * math.cos(omega0))
    if not lo <= w <= hi:
        w = 0.5 * (lo + hi)
    tol = 1e-15 * max(1.0, abs(omega0))
    for _ in range(60):
        g = 0.5 * (w - omega0) - a * (math.sin(w) - s0) - increment
        if g > 0.0:
            hi = w
        else:
            lo = w
        dw = g / (0.5 - a * math.cos(w))
        w_new = w - dw
        if not lo < w_new < hi:
            w_new = 0.5 * (lo + hi)
        if abs(w_new - w) <= tol or hi - lo <= tol:
            return w_new
        w = w_new
    return w


def paper_discrete_phase(a, frequency_hz: float, rate_hz: float, cutoff_hz: float | None,
                         variable: str = 'r', omega0: float = 0.0) -> np.ndarray:
    """The paper's Methods discrete STAR verbatim (forward Euler, IIR on the sampled r or p).

    ``r_target[n] = 1/(0.5 - A[n] cos omega[n])``, ``r_s[n] = alpha r_target[n] + (1-alpha) r_s[n-1]``,
    ``omega[n+1] = omega[n] + pi f/f_servo r_s[n]`` (``variable='p'``: the same on ``p``, then ``1/p_s``).
    ``a`` is a sequence of A per step; returns ``omega[1..N]``. For comparison only: it is not what
    :class:`StarOscillator` runs (see the module docstring).
    """
    if variable not in ('r', 'p'):
        raise ValueError(f"variable {variable!r} must be 'r' or 'p'")
    alpha = filter_alpha(cutoff_hz, rate_hz)
    k = math.pi * frequency_hz / rate_hz
    omega, smooth = float(omega0), None
    out = np.empty(len(a))
    for n, a_n in enumerate(a):
        p = 0.5 - a_n * math.cos(omega)
        x = 1.0 / p if variable == 'r' else p
        smooth = x if smooth is None else smooth + alpha * (x - smooth)
        omega += k * (smooth if variable == 'r' else 1.0 / smooth)
        out[n] = omega
    return out


def exogenous_phase(p, frequency_hz: float, rate_hz: float, alpha: float | None = None,
                    variable: str = 'r', omega0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Phase under an exogenous modulation signal ``p[n]`` (the setting of the paper's Fig. 3H-L).

    ``omega[n+1] = omega[n] + pi f/f_servo x_s[n]`` with ``x_s`` the first-order IIR
    ``x_s[n] = alpha x[n] + (1 - alpha) x_s[n-1]`` (Methods, discrete STAR) of ``x = 1/p``
    (``variable='r'``) or of ``p`` then inverted (``variable='p'``); ``alpha`` None: unfiltered.
    Returns ``(omega[1..N], omega_dot[0..N-1])`` [rad, rad/s].
    """
    if variable not in ('r', 'p'):
        raise ValueError(f"variable {variable!r} must be 'r' or 'p'")
    p = np.asarray(p, dtype=float)
    if p.ndim != 1 or not np.all(p > 0.0):
        raise ValueError('p must be a 1-D sequence of positive values')
    x = 1.0 / p if variable == 'r' else p
    if alpha is not None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f'alpha {alpha!r} must lie in (0, 1]')
        smooth = np.empty_like(x)
        acc = x[0]
        for n, value in enumerate(x):
            acc += alpha * (value - acc)
            smooth[n] = acc
        x = smooth
    rate = math.pi * frequency_hz * (x if variable == 'r' else 1.0 / x)
    return omega0 + np.cumsum(rate) / rate_hz, rate


# ----------------------------------------------------------------------------------------------
# The IIR on r = 1/p (paper Methods, discrete STAR), as a filter on the function r(.)
# ----------------------------------------------------------------------------------------------

def reciprocal_coefficients(a: float, harmonics: int) -> np.ndarray:
    """Fourier cosine coefficients of ``r(omega) = 1/(0.5 - A cos omega)``, orders 0..harmonics."""
    root = math.sqrt(0.25 - a * a)
    c0 = 1.0 / root
    b = a / (0.5 + root)
    c = c0 * 2.0 * b ** np.arange(harmonics + 1, dtype=float)
    c[0] = c0
    return c


def _harmonics_for(a_max: float) -> int:
    b = a_max / (0.5 + math.sqrt(0.25 - a_max * a_max))
    if b == 0.0:
        return 1
    return max(1, math.ceil(math.log(1e-16) / math.log(b)))


# ----------------------------------------------------------------------------------------------
# One wing
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class WingState:
    """What one servo step applied (the fields of ``CpgState`` for one wing)."""

    phase: float            # unwrapped omega [rad]
    phase_rate: float       # d omega/dt at the end of the step [rad/s]
    stroke: float           # y [rad], positive = wing up
    stroke_rate: float      # dy/dt [rad/s]
    a: float                # STAR parameter applied (after clamp, rate limit, smoothing) [-]
    a_command: float        # commanded A after the clamp [-]
    a_clamped: bool         # the last command |A| exceeded a_max and was clamped
    delta: float            # stroke offset applied (after rate limit) [rad]
    amplitude: float        # amplitude zeta applied [rad]
    frequency: float        # frequency f applied [Hz]


class StarOscillator:
    """One wing's STAR oscillator: ``y = delta - zeta sin(omega)`` (paper Eq. STAR, up-positive).

    ``step()`` advances one servo period ``1/rate_hz`` (or ``dt``) and returns the stroke angle.
    Commands given with :meth:`set` are applied through: the clamp ``|A| <= a_max`` (reported in
    :attr:`a_clamped` and :attr:`clamp_count`), rate limits on ``delta``, ``zeta``, ``f`` (and A,
    see the module docstring), the first-order IIR (``smoothing`` 'r': on ``1/p``, the paper's
    choice; 'p': on ``p``) with cutoff ``cutoff_hz`` (None: none), then the phase law (``law``
    'extended', the default, or 'standard').
    """

    def __init__(self, rate_hz: float, frequency_hz: float, amplitude_rad: float,
                 offset_rad: float = 0.0, a: float = 0.0, *, law: str = 'extended',
                 smoothing: str = 'auto', cutoff_hz: float | None = 2.0, a_max: float = A_MAX_DEFAULT,
                 offset_rate_max: float = 3.0, amplitude_rate_max: float = 3.0,
                 frequency_rate_max: float = 5.0, a_rate_max: float = 5.0, phase: float = 0.0):
        _check_positive('rate_hz', rate_hz)
        if law not in LAWS:
            raise ValueError(f'law {law!r} must be one of {LAWS}')
        if smoothing not in SMOOTHINGS:
            raise ValueError(f'smoothing {smoothing!r} must be one of {SMOOTHINGS}')
        if not (0.0 < a_max < A_ADMISSIBLE):
            raise ValueError(f'a_max {a_max!r} must lie in (0, {A_ADMISSIBLE}) (paper Eq. S3M: |A| < 0.5)')
        for name, value in (('offset_rate_max', offset_rate_max), ('amplitude_rate_max', amplitude_rate_max),
                            ('frequency_rate_max', frequency_rate_max), ('a_rate_max', a_rate_max)):
            if not value > 0.0:   # inf allowed: no rate limit
                raise ValueError(f'{name} {value!r} must be > 0 (inf: unlimited)')
        self.rate_hz = float(rate_hz)
        self.law = law
        if smoothing == 'auto':
            smoothing = 'p' if law == 'extended' else 'r'
        self.smoothing = smoothing
        self.cutoff_hz = cutoff_hz
        self.a_max = float(a_max)
        self.offset_rate_max = float(offset_rate_max)
        self.amplitude_rate_max = float(amplitude_rate_max)
        self.frequency_rate_max = float(frequency_rate_max)
        self.a_rate_max = float(a_rate_max)
        self._alpha_nominal = filter_alpha(cutoff_hz, self.rate_hz)
        self._harmonics = _harmonics_for(self.a_max)
        self._orders = np.arange(self._harmonics + 1, dtype=float)
        self.clamp_count = 0
        self.a_clamped = False
        _check_finite('frequency_hz', frequency_hz)
        _check_positive('frequency_hz', frequency_hz)
        self._target = {'f': float(frequency_hz), 'zeta': 0.0, 'delta': 0.0, 'a': 0.0}
        self.reset(phase=phase, frequency_hz=frequency_hz, amplitude_rad=amplitude_rad,
                   offset_rad=offset_rad, a=a)

    # -- commands -------------------------------------------------------------------------------

    def set(self, *, frequency_hz: float | None = None, amplitude_rad: float | None = None,
            offset_rad: float | None = None, a: float | None = None) -> bool:
        """Set new targets (None keeps a value). Returns True when A was clamped to ``a_max``.

        Raises ValueError, naming the input, for a non-finite value, ``f <= 0`` or ``zeta < 0``.
        """
        if frequency_hz is not None:
            _check_finite('frequency_hz', frequency_hz)
            _check_positive('frequency_hz', frequency_hz)
            self._target['f'] = float(frequency_hz)
        if amplitude_rad is not None:
            _check_finite('amplitude_rad', amplitude_rad)
            if amplitude_rad < 0.0:
                raise ValueError(f'amplitude_rad {amplitude_rad!r} must be >= 0')
            self._target['zeta'] = float(amplitude_rad)
        if offset_rad is not None:
            _check_finite('offset_rad', offset_rad)
            self._target['delta'] = float(offset_rad)
        if a is not None:
            _check_finite('a', a)
            clamped = min(max(float(a), -self.a_max), self.a_max)
            self.a_clamped = clamped != a
            if self.a_clamped:
                self.clamp_count += 1
            self._target['a'] = clamped
        return self.a_clamped

    def reset(self, *, phase: float = 0.0, frequency_hz: float | None = None, amplitude_rad: float = 0.0,
              offset_rad: float = 0.0, a: float = 0.0) -> None:
        """Jump (no rate limits, converged filter) to the given state and targets (e.g. parking)."""
        _check_finite('phase', phase)
        self.set(frequency_hz=frequency_hz, amplitude_rad=amplitude_rad, offset_rad=offset_rad, a=a)
        t = self._target
        self._f, self._zeta, self._delta = t['f'], t['zeta'], t['delta']
        self._a_limited = t['a']          # after the rate limit
        self._a_s = t['a']                # after the IIR on A ('p', and the extended-law update)
        self._coef = reciprocal_coefficients(t['a'], self._harmonics) if self.smoothing == 'r' else None
        self._coef_a = t['a']
        self._converged = True
        self._a_dot = 0.0
        self._omega = float(phase)
        self._state = self._make_state()

    # -- stepping -------------------------------------------------------------------------------

    def step(self, dt: float | None = None) -> float:
        """Advance one servo step (``dt`` default ``1/rate_hz``); return the stroke angle y [rad]."""
        if dt is None:
            dt = 1.0 / self.rate_hz
            alpha = self._alpha_nominal
        else:
            _check_finite('dt', dt)
            _check_positive('dt', dt)
            alpha = filter_alpha(self.cutoff_hz, 1.0 / dt)
        t = self._target
        self._f = _toward(self._f, t['f'], self.frequency_rate_max * dt)
        self._zeta = _toward(self._zeta, t['zeta'], self.amplitude_rate_max * dt)
        self._delta = _toward(self._delta, t['delta'], self.offset_rate_max * dt)
        a_rate = self.a_rate_max
        if self.law == 'extended':
            a_rate = min(a_rate, 0.5 * math.pi * self._f)
        self._a_limited = _toward(self._a_limited, t['a'], a_rate * dt)
        a_prev = self._a_s
        self._a_s = self._a_limited if alpha >= 1.0 else a_prev + alpha * (self._a_limited - a_prev)
        if abs(self._a_s - self._a_limited) <= _CONVERGED_REL:
            self._a_s = self._a_limited

        omega = self._omega
        self._a_dot = (self._a_s - a_prev) / dt if self.law == 'extended' else 0.0
        if self.law == 'extended' and self._a_s != a_prev:
            # Invariant-preserving update (integral of the A_dot sin(omega)/p term of the extended law).
            omega = solve_phase_step(omega, self._a_s, (self._a_s - a_prev) * math.sin(omega))

        increment = math.pi * self._f * dt
        if self.smoothing == 'r':
            self._update_reciprocal(alpha)
        if self.smoothing == 'p' or self._converged:
            omega = solve_phase_step(omega, self._a_s, increment)
        else:
            omega = self._rk4_flow(omega, dt)
        self._omega = omega
        self._state = self._make_state()
        return self._state.stroke

    def _update_reciprocal(self, alpha: float) -> None:
        """One IIR step on the Fourier coefficients of ``r(.) = 1/p(.)`` toward the applied A."""
        if self._converged and self._coef_a == self._a_limited:
            return
        target = reciprocal_coefficients(self._a_limited, self._harmonics)
        self._coef_a = self._a_limited
        self._coef = target if alpha >= 1.0 else self._coef + alpha * (target - self._coef)
        self._converged = bool(np.max(np.abs(self._coef - target)) <= _CONVERGED_REL * target[0])
        if self._converged:
            self._coef = target
            self._a_s = self._a_limited

    def _r_smooth(self, omega: float) -> float:
        return float(np.cos(self._orders * omega) @ self._coef)

    def _rk4_flow(self, omega: float, dt: float) -> float:
        """Integrate ``omega_dot = pi f r_s(omega)`` over ``dt`` (r_s held) with RK4 sub-steps."""
        k = math.pi * self._f
        r_bound = float(np.sum(np.abs(self._coef)))
        n = max(1, math.ceil(k * r_bound * dt / _RK4_MAX_DPHASE))
        h = dt / n
        for _ in range(n):
            k1 = k * self._r_smooth(omega)
            k2 = k * self._r_smooth(omega + 0.5 * h * k1)
            k3 = k * self._r_smooth(omega + 0.5 * h * k2)
            k4 = k * self._r_smooth(omega + h * k3)
            omega += h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
        return omega

    def _phase_rate(self) -> float:
        """``(pi f + A_dot sin(omega)) r`` (extended law; ``A_dot = 0`` for the standard law)."""
        k = math.pi * self._f + self._a_dot * math.sin(self._omega)
        if self.smoothing == 'r' and not self._converged:
            return k * self._r_smooth(self._omega)
        return k / (0.5 - self._a_s * math.cos(self._omega))

    def _make_state(self) -> WingState:
        rate = self._phase_rate()
        s, c = math.sin(self._omega), math.cos(self._omega)
        return WingState(
            phase=self._omega, phase_rate=rate,
            stroke=self._delta - self._zeta * s, stroke_rate=-self._zeta * c * rate,
            a=self._a_s, a_command=self._target['a'], a_clamped=self.a_clamped,
            delta=self._delta, amplitude=self._zeta, frequency=self._f)

    # -- read-out -------------------------------------------------------------------------------

    @property
    def phase(self) -> float:
        """Unwrapped phase omega [rad]."""
        return self._omega

    @property
    def state(self) -> WingState:
        """What the last step applied."""
        return self._state

    @property
    def stroke(self) -> float:
        return self._state.stroke


# ----------------------------------------------------------------------------------------------
# Two wings
# ----------------------------------------------------------------------------------------------

def wing_inputs(delta_0: float = 0.0, delta_s: float = 0.0, delta_d: float = 0.0,
                a_0: float = 0.0, a_s: float = 0.0, a_d: float = 0.0) -> tuple[float, float, float, float]:
    """``(delta_L, delta_R, A_L, A_R)`` from the channels (paper Results "Mapping forces and torques").

    ``delta_{L,R} = delta_0 + delta_s -/+ delta_d``, ``A_{L,R} = A_0 + A_s -/+ A_d``.
    """
    return (delta_0 + delta_s - delta_d, delta_0 + delta_s + delta_d, a_0 + a_s - a_d, a_0 + a_s + a_d)


class StarCpg:
    """Left and right STAR oscillators with the shared f and zeta (paper Eq. STAR, both wings).

    Both start at mid-downstroke (omega = 0), the symmetric initialisation of the paper's appendix
    for which the integration constants ``C_L0 = C_R0 = 0``. ``options`` go to each
    :class:`StarOscillator`.
    """

    def __init__(self, rate_hz: float, frequency_hz: float, amplitude_rad: float, **options):
        self.left = StarOscillator(rate_hz, frequency_hz, amplitude_rad, **options)
        self.right = StarOscillator(rate_hz, frequency_hz, amplitude_rad, **options)

    def set(self, *, delta_left: float | None = None, delta_right: float | None = None,
            a_left: float | None = None, a_right: float | None = None,
            amplitude_rad: float | None = None, frequency_hz: float | None = None) -> bool:
        """Set per-wing targets; returns True when either wing's A was clamped."""
        cl = self.left.set(frequency_hz=frequency_hz, amplitude_rad=amplitude_rad, offset_rad=delta_left,
                           a=a_left)
        cr = self.right.set(frequency_hz=frequency_hz, amplitude_rad=amplitude_rad, offset_rad=delta_right,
                            a=a_right)
        return cl or cr

    def step(self, dt: float | None = None) -> tuple[float, float]:
        """One servo step of both wings: ``(y_L, y_R)`` [rad]."""
        return self.left.step(dt), self.right.step(dt)

    def reset(self, *, frequency_hz: float | None = None, amplitude_rad: float = 0.0) -> None:
        """Both wings to mid-downstroke, zero offset and A (targets too): parking and re-arming."""
        for osc in (self.left, self.right):
            osc.reset(phase=0.0, frequency_hz=frequency_hz, amplitude_rad=amplitude_rad)

    @property
    def phase_difference(self) -> float:
        """``Delta = omega_L - omega_R`` [rad] (paper appendix Eq. delta_cos)."""
        return self.left.phase - self.right.phase

    @property
    def a_clamped(self) -> bool:
        return self.left.a_clamped or self.right.a_clamped


# ----------------------------------------------------------------------------------------------

def _toward(value: float, target: float, max_change: float) -> float:
    if target > value:
        return min(target, value + max_change)
    return max(target, value - max_change)


def _check_finite(name: str, value) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f'{name} must be a finite number, got {value!r}')


def _check_positive(name: str, value) -> None:
    if not value > 0.0:
        raise ValueError(f'{name} must be > 0, got {value!r}')


def _check_a(a: float, bound: float) -> None:
    if not abs(a) < bound:
        raise ValueError(f'STAR parameter A = {a!r} outside the admissible domain |A| < {bound}')
