"""Wingbeat-harmonic recursive least squares: the slow pitch under flapping.

Paper Methods, "Online pitch estimation using recursive least squares": the
measured angle is modelled as

    y(t) = a sin(phi) + b cos(phi) + c + eps(t)

with regressor ``varphi_n = [sin phi_n, cos phi_n, 1]``, parameters
``theta = [a, b, c]`` and the RLS recursion with forgetting factor lambda::

    K_n     = P_{n-1} varphi_n / (lambda + varphi_n^T P_{n-1} varphi_n)
    e_n     = y_n - varphi_n^T theta_{n-1}
    theta_n = theta_{n-1} + K_n e_n
    P_n     = (P_{n-1} - K_n varphi_n^T P_{n-1}) / lambda

``c`` is the slow (low-frequency) component fed to the pitch loop. The phase
is either ``phi = 2 pi f (t - t0)`` for a fixed flapping frequency f
(accumulated sample to sample, so a change of f keeps phi continuous), or the
CPG's instantaneous phase ``phi(t) = integral omega_inst`` (the paper's
adaptive regressor, needed under STAR modulation where the wingbeat is not a
fixed sinusoid), passed per sample as ``phase``.

Covariance guard (not in the paper; a long flight must not wind it up): P is
stored as its six unique entries and updated with the symmetric form
``P - v v^T / den`` (``v = P varphi``), so it is symmetric by construction.
When excitation is lost (wings parked: the phase stops) the unexcited
directions grow as lambda^-n; so whenever the trace exceeds ``p_max`` the
eigenvalues of P are clipped to at most ``p_max`` (the excited directions
keep their value, so tracking resumes at once when the wings restart), and a
covariance that lost positive definiteness or finiteness is reset to
``p0 I``. In normal flapping the trace is ~0.1 and the guard costs one
comparison per sample.

Written with ``math`` scalars (no numpy) because it runs once per IMU sample:
numpy's per-call overhead would dominate a 3x3 update.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


class HarmonicRLS:
    """Three-parameter RLS ``y = a sin(phi) + b cos(phi) + c`` (paper Methods).

    ``update(t, y)`` fits one signal; ``update_pair(t, y0, y1)`` fits two
    signals sampled together (body pitch and roll) against the SAME regressor,
    which share the gain and covariance (these depend only on the regressor),
    at little more than the cost of one.
    """

    __slots__ = ('frequency_hz', 'forgetting', 'p0', 'p_max', 'init_from_first', '_omega', '_t_last', '_phi',
                 '_p00', '_p01', '_p02', '_p11', '_p12', '_p22',
                 '_a', '_b', '_c', '_a1', '_b1', '_c1', '_started',
                 'updates', 'skipped', 'covariance_clamps', 'covariance_resets')

    def __init__(self, frequency_hz: float = 3.25, forgetting: float = 0.97, p0: float = 100.0,
                 p_max: float = 1.0e4, init_from_first: bool = True):
        """``frequency_hz`` f of the fixed-frequency regressor (paper: ~3.25 Hz wingbeat);
        ``forgetting`` lambda in (0, 1] (the board: 0.97); ``p0`` initial covariance
        ``p0 I``; ``p_max`` the eigenvalue bound of the covariance guard; with
        ``init_from_first`` the slow mean starts at the first sample (else at 0).
        """
        if not (math.isfinite(frequency_hz) and frequency_hz > 0.0):
            raise ValueError(f'HarmonicRLS: frequency_hz must be finite and > 0, got {frequency_hz!r}')
        if not (0.0 < forgetting <= 1.0):
            raise ValueError(f'HarmonicRLS: forgetting must be in (0, 1], got {forgetting!r}')
        if not (math.isfinite(p0) and p0 > 0.0):
            raise ValueError(f'HarmonicRLS: p0 must be finite and > 0, got {p0!r}')
        if not (math.isfinite(p_max) and p_max >= p0):
            raise ValueError(f'HarmonicRLS: p_max must be finite and >= p0 = {p0!r}, got {p_max!r}')
        self.frequency_hz = float(frequency_hz)
        self.forgetting = float(forgetting)
        self.p0 = float(p0)
        self.p_max = float(p_max)
        self.init_from_first = bool(init_from_first)
        self._omega = TWO_PI * self.frequency_hz
        self.updates = 0
        self.skipped = 0
        self.covariance_clamps = 0
        self.covariance_resets = 0
        self.reset()

    def reset(self) -> None:
        """Forget everything: theta = 0, P = p0 I, phase restarts at 0 on the next sample."""
        self._t_last: float | None = None
        self._phi = 0.0
        self._reset_covariance()
        self._a = self._b = self._c = 0.0
        self._a1 = self._b1 = self._c1 = 0.0
        self._started = False

    def _reset_covariance(self) -> None:
        p0 = self.p0
        self._p00, self._p01, self._p02 = p0, 0.0, 0.0
        self._p11, self._p12, self._p22 = p0, 0.0, p0

    def set_frequency(self, frequency_hz: float) -> None:
        """Change f of the fixed-frequency regressor, keeping phase continuity."""
        if not (math.isfinite(frequency_hz) and frequency_hz > 0.0):
            raise ValueError(f'HarmonicRLS: frequency_hz must be finite and > 0, got {frequency_hz!r}')
        self.frequency_hz = float(frequency_hz)
        self._omega = TWO_PI * self.frequency_hz

    # ------------------------------------------------------------------ estimates
    @property
    def c(self) -> float:
        """Slow (low-frequency) mean c of signal 0."""
        return self._c

    @property
    def a(self) -> float:
        return self._a

    @property
    def b(self) -> float:
        return self._b

    @property
    def estimate(self) -> tuple[float, float, float]:
        """``(c, a, b)`` of signal 0."""
        return self._c, self._a, self._b

    @property
    def estimate1(self) -> tuple[float, float, float]:
        """``(c, a, b)`` of signal 1 (``update_pair``)."""
        return self._c1, self._a1, self._b1

    @property
    def covariance(self) -> tuple[tuple[float, float, float], ...]:
        """P as a symmetric 3x3 tuple of rows."""
        return ((self._p00, self._p01, self._p02),
                (self._p01, self._p11, self._p12),
                (self._p02, self._p12, self._p22))

    @staticmethod
    def harmonic(a: float, b: float) -> tuple[float, float]:
        """Wingbeat harmonic amplitude sqrt(a^2 + b^2) and phase atan2(b, a)."""
        return math.hypot(a, b), math.atan2(b, a)

    # ------------------------------------------------------------------ recursion
    def _advance_phase(self, t: float) -> float:
        """The fixed-frequency regressor phase at ``t``: accumulated from the last sample, so it
        stays continuous across a change of f (0 at the first sample)."""
        phi = 0.0 if self._t_last is None else (self._phi + self._omega * (t - self._t_last)) % TWO_PI
        self._t_last = t
        self._phi = phi
        return phi

    def _covariance_step(self, s: float, co: float) -> tuple[float, float, float]:
        """Gain vector ``K = P x / (lambda + x^T P x)`` of the regressor ``x = (sin, cos, 1)`` and the
        covariance step ``P <- (P - K x^T P) / lambda``, guarded (:meth:`_guard`); returns K."""
        p00, p01, p02 = self._p00, self._p01, self._p02
        p11, p12, p22 = self._p11, self._p12, self._p22
        v0 = p00 * s + p01 * co + p02
        v1 = p01 * s + p11 * co + p12
        v2 = p02 * s + p12 * co + p22
        lam = self.forgetting
        inv = 1.0 / (lam + s * v0 + co * v1 + v2)
        k0, k1, k2 = v0 * inv, v1 * inv, v2 * inv
        il = 1.0 / lam
        p00 = (p00 - v0 * k0) * il
        p11 = (p11 - v1 * k1) * il
        p22 = (p22 - v2 * k2) * il
        p01 = (p01 - v0 * k1) * il
        p02 = (p02 - v0 * k2) * il
        p12 = (p12 - v1 * k2) * il
        if p00 > 0.0 and p11 > 0.0 and p22 > 0.0 and p00 + p11 + p22 <= self.p_max:
            self._p00, self._p01, self._p02 = p00, p01, p02
            self._p11, self._p12, self._p22 = p11, p12, p22
        else:
            self._guard(p00, p01, p02, p11, p12, p22)
        return k0, k1, k2

    def _gain(self, t: float, phase: float | None):
        """Regressor, gain vector and covariance step; None when the sample is unusable."""
        if phase is None:
            if not math.isfinite(t):
                return None
            phi = self._advance_phase(t)
        else:
            if not math.isfinite(phase):
                return None
            phi = phase
        s = math.sin(phi)
        co = math.cos(phi)
        k0, k1, k2 = self._covariance_step(s, co)
        return s, co, k0, k1, k2

    def update(self, t: float, y: float, phase: float | None = None) -> tuple[float, float, float]:
        """One RLS step on sample ``y`` at time ``t`` (s); returns ``(c, a, b)``.

        ``phase`` (rad): the regressor phase (adaptive regressor, e.g. from the
        CPG); None uses ``2 pi f (t - t0)``. A non-finite ``y``, ``t`` (when
        needed) or ``phase`` leaves the estimate unchanged (counted in
        ``skipped``) and returns the previous ``(c, a, b)``.
        """
        if not math.isfinite(y):
            self.skipped += 1
            return self._c, self._a, self._b
        if not self._started and self.init_from_first:
            self._c = y
        g = self._gain(t, phase)
        if g is None:
            self.skipped += 1
            return self._c, self._a, self._b
        self._started = True
        s, co, k0, k1, k2 = g
        e = y - (self._a * s + self._b * co + self._c)
        self._a += k0 * e
        self._b += k1 * e
        self._c += k2 * e
        self.updates += 1
        return self._c, self._a, self._b

    def update_pair(self, t: float, y0: float, y1: float,
                    phase: float | None = None) -> tuple[float, float, float, float, float, float]:
        """One step on two signals sharing the regressor; returns ``(c0, a0, b0, c1, a1, b1)``.

        Both must be finite for the step to happen (else it is skipped and
        counted, and the previous estimates are returned). Same recursion as
        :meth:`update`; the two estimate updates are written out inline (once per IMU sample).
        """
        if phase is None:
            ok = y0 - y0 == 0.0 and y1 - y1 == 0.0 and t - t == 0.0  # all finite
            if ok:
                phi = self._advance_phase(t)
        else:
            ok = y0 - y0 == 0.0 and y1 - y1 == 0.0 and phase - phase == 0.0
            phi = phase
        if not ok:
            self.skipped += 1
            return self._c, self._a, self._b, self._c1, self._a1, self._b1
        if not self._started:
            self._started = True
            if self.init_from_first:
                self._c = y0
                self._c1 = y1
        s = math.sin(phi)
        co = math.cos(phi)
        k0, k1, k2 = self._covariance_step(s, co)
        a, b, c = self._a, self._b, self._c
        e = y0 - (a * s + b * co + c)
        self._a = a = a + k0 * e
        self._b = b = b + k1 * e
        self._c = c = c + k2 * e
        a1, b1, c1 = self._a1, self._b1, self._c1
        e = y1 - (a1 * s + b1 * co + c1)
        self._a1 = a1 = a1 + k0 * e
        self._b1 = b1 = b1 + k1 * e
        self._c1 = c1 = c1 + k2 * e
        self.updates += 1
        return c, a, b, c1, a1, b1

    def _guard(self, p00, p01, p02, p11, p12, p22) -> None:
        """Covariance guard (rare path): reset a non-finite or non-positive P; clip eigenvalues > p_max.

        Clipping only the large eigenvalues leaves the well-excited directions
        at their normal RLS value, so tracking is intact when excitation returns
        (scaling the whole P down would also starve those directions).
        """
        if not (p00 > 0.0 and p11 > 0.0 and p22 > 0.0 and p00 + p11 + p22 < math.inf):
            self._reset_covariance()
            self.covariance_resets += 1
            return
        P = np.array(((p00, p01, p02), (p01, p11, p12), (p02, p12, p22)))
        evals, evecs = np.linalg.eigh(P)
        if evals[-1] > self.p_max or evals[0] <= 0.0:
            evals = np.clip(evals, self.p_max * 1e-15, self.p_max)
            P = (evecs * evals) @ evecs.T
            self.covariance_clamps += 1
        (p00, p01, p02), (_, p11, p12), (_, _, p22) = P.tolist()
        self._p00, self._p01, self._p02 = p00, p01, p02
        self._p11, self._p12, self._p22 = p11, p12, p22
