"""Closed-loop continuous-time output-error (OE) identification (paper Methods
"Closed-loop system identification and stability analysis"; Table
"Closed-loop OE identification").

For an input ``v`` (attitude reference ``r_x`` -> tracking model ``T_x``, or the
modulation command ``u_x`` -> command-response model ``G_u``) and the estimated
attitude ``y`` the controller used, candidate models (Eq. oe_transfer_function)

    M(s) = (b0 s^m + ... + bm) / (s^n + a1 s^(n-1) + ... + an),  n in {2, 3}, m in {1, 2}, m < n

are simulated in the time domain with zero-order-held input samples, an integer
input delay ``d >= 0`` (samples), an initial state ``x0`` and raw operating-point
offsets (Eq. raw_offset_oe_prediction)

    y_hat(t_k) = y0 + S[M, v(t_k) - v0, d, x0],

and fitted by minimising the soft-L1 loss rho(e) = 2 (sqrt(1 + e^2) - 1) of the
output error in degrees (Eq. oe_identification_objective; ``scipy.optimize.
least_squares(loss='soft_l1')``). Orders and delays are pre-screened with
discrete-time ARX models (linear least squares on lagged data); the OE
candidates are ranked by the Bayesian information criterion. Accuracy is
reported as RMSE and Fit % (normalised root-mean-square error), and the local
model is asymptotically stable when every pole has a negative real part.

Implementation notes (numerical robustness):

- Time is scaled by ``omega_s`` (rad/s, the geometric mean of the seed's pole
  magnitudes) so the polynomial coefficients being fitted are O(1).
- The state-space realisation is the observable canonical form of the scaled
  model (``y = x[0]``, so ``x0[0]`` is in output units); it is discretised
  exactly for a zero-order-held input (``expm`` of the augmented matrix, as
  ``scipy.signal.cont2discrete(method='zoh')``) and simulated with
  ``scipy.signal.lfilter``, whose initial filter state reproduces the free
  response ``C Ad^k x0``.
- Seeds: the ARX model of the candidate's order and delay converted to
  continuous time (``d2c``: poles ``s = ln(z) / dt``) and a few generic pole
  sets; for each seed the numerator, ``y0`` and ``x0`` (which enter linearly)
  are solved by linear least squares first; the best seeds are refined.
- ``v0`` and ``y0`` are identifiable only in the combination
  ``y0 - M(0) v0`` (a constant input offset is indistinguishable from an
  output offset plus initial state). Both are fitted, with a weak prior that
  pins ``v0`` to the first input sample to fix that gauge; the BIC counts them
  as one parameter.

Units: the command reports degrees (the paper's table); bag topics hold
radians and are converted. The library functions are unit-agnostic.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import linalg, optimize, signal

from airpulse_bringup.analysis.legacy_log import is_legacy_csv

__all__ = [
    'IOData', 'OEModel', 'Candidate', 'Identification', 'simulate_oe', 'fit_percent', 'rmse',
    'arx_prescreen', 'fit_oe', 'identify', 'load_io', 'main', 'DEFAULT_ORDERS',
]

DEFAULT_ORDERS: tuple[tuple[int, int], ...] = ((2, 1), (3, 1), (3, 2))
"""(poles n, zeros m) candidates of the paper: n in {2, 3}, m in {1, 2}, m < n."""

_V0_PRIOR_WEIGHT = 1e-3


# ----------------------------------------------------------------------------- model
def _obs_realisation(num: np.ndarray, den: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observable canonical form (A, B, C) of num/den (den monic, len(num) <= n)."""
    n = len(den) - 1
    a = np.asarray(den[1:], float)
    A = np.zeros((n, n))
    A[:, 0] = -a
    A[:-1, 1:] = np.eye(n - 1)
    b = np.zeros(n)
    b[n - len(num):] = num
    C = np.zeros(n)
    C[0] = 1.0
    return A, b, C


def _zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation (as ``cont2discrete(method='zoh')``):
    ``Ad = e^(A h)``, ``Bd = int_0^h e^(A s) ds B``.

    Diagonalisable A (the usual case) uses its eigen-decomposition, whose cost does
    not grow with ``|A| h`` (``expm``'s scaling-and-squaring does, which matters when
    an optimiser pushes a pole far beyond the sampling rate); otherwise ``expm`` of the
    augmented matrix."""
    n = len(A)
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) < 1e6:
        x = lam * h
        ex = np.exp(np.clip(x.real, -700.0, 700.0)) * np.exp(1j * x.imag)
        small = np.abs(x) < 1e-8
        phi = np.where(small, h * (1 + x / 2), (ex - 1) / np.where(small, 1.0, lam))
        Vi = np.linalg.inv(V)
        Ad = ((V * ex) @ Vi).real
        Bd = ((V * phi) @ (Vi @ B)).real
        return Ad, Bd
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * h
    M[:n, n] = B * h
    E = linalg.expm(M)
    return E[:n, :n], E[:n, n]


_BLAS_SETTERS: list | None = None


def _blas_thread_setters() -> list:
    """(get, set) thread-count functions of the OpenBLAS builds loaded by numpy and scipy."""
    global _BLAS_SETTERS
    if _BLAS_SETTERS is None:
        _BLAS_SETTERS = []
        try:
            import ctypes

            with open('/proc/self/maps') as fh:
                libs = sorted({ln.split()[-1] for ln in fh if 'openblas' in ln.lower() and '/' in ln})
            for path in libs:
                lib = ctypes.CDLL(path)
                for get, put in (('scipy_openblas_get_num_threads64_', 'scipy_openblas_set_num_threads64_'),
                                 ('scipy_openblas_get_num_threads', 'scipy_openblas_set_num_threads'),
                                 ('openblas_get_num_threads', 'openblas_set_num_threads')):
                    if hasattr(lib, get) and hasattr(lib, put):
                        _BLAS_SETTERS.append((getattr(lib, get), getattr(lib, put)))
                        break
        except Exception:  # not Linux, or an unusual BLAS: leave threading alone
            pass
    return _BLAS_SETTERS


class _SingleThreadBlas:
    """Run BLAS single-threaded: the problems here are tiny (N x 12 Jacobians), and
    multi-threaded OpenBLAS on a busy machine makes each SVD ~20x slower."""

    def __enter__(self):
        self.saved = []
        for get, put in _blas_thread_setters():
            self.saved.append((put, get()))
            put(1)
        return self

    def __exit__(self, *exc):
        for put, n in self.saved:
            put(n)


def _discrete_filter(num, den, h, x0):
    """(bd, ad, zi): lfilter coefficients of the ZOH-discretised model and the
    initial filter state that reproduces the free response from state ``x0``."""
    A, B, C = _obs_realisation(num, den)
    Ad, Bd = _zoh(A, B, h)
    n = len(A)
    ad = np.poly(Ad).real
    # Numerator via the Faddeev-style identity used by scipy.signal.ss2tf.
    bd = np.poly(Ad - np.outer(Bd, C)).real - ad
    # bd[0] == 0 (strictly proper after ZOH)
    yf = np.empty(n)
    x = np.asarray(x0, float)
    for k in range(n):
        yf[k] = C @ x
        x = Ad @ x
    zi = np.array([np.dot(ad[: k + 1], yf[k::-1]) for k in range(n)])
    return bd, ad, zi


def _delayed(v: np.ndarray, d: int) -> np.ndarray:
    """Input delayed by d samples, pre-history held at the first sample."""
    if d <= 0:
        return v
    return np.concatenate((np.full(d, v[0]), v[:-d]))


def simulate_oe(num, den, v, dt, delay=0, v0=0.0, y0=0.0, x0=None) -> np.ndarray:
    """Eq. raw_offset_oe_prediction: ``y0 + S[num/den, v - v0, delay, x0]``.

    ``num``/``den`` continuous-time coefficients (highest power first, ``den``
    monic after normalisation), ``v`` input samples at step ``dt`` held between
    samples (ZOH), ``delay`` whole samples, ``x0`` the initial state of the
    observable canonical realisation (``y = x[0]``; zeros by default).
    """
    num = np.atleast_1d(np.asarray(num, float))
    den = np.atleast_1d(np.asarray(den, float))
    num, den = num / den[0], den / den[0]
    n = len(den) - 1
    if x0 is None:
        x0 = np.zeros(n)
    bd, ad, zi = _discrete_filter(num, den, dt, x0)
    u = _delayed(np.asarray(v, float) - v0, int(delay))
    y, _ = signal.lfilter(bd, ad, u, zi=zi)
    return y0 + y


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> float:
    """Fit % = 100 (1 - ||y - yhat|| / ||y - mean(y)||) (paper Methods)."""
    den = np.linalg.norm(y - np.mean(y))
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / den)) if den > 0 else float('nan')


def rmse(y: np.ndarray, yhat: np.ndarray) -> float:
    return float(np.sqrt(np.mean((y - yhat) ** 2)))


@dataclass
class OEModel:
    """A continuous-time OE model M(s) = num/den with delay, offsets and initial state."""

    num: np.ndarray
    den: np.ndarray
    delay: int
    dt: float
    v0: float
    y0: float
    x0: np.ndarray

    @property
    def n(self) -> int:
        return len(self.den) - 1

    @property
    def m(self) -> int:
        return len(self.num) - 1

    @property
    def poles(self) -> np.ndarray:
        return _sorted_roots(self.den)

    @property
    def zeros(self) -> np.ndarray:
        return _sorted_roots(self.num)

    @property
    def stable(self) -> bool:
        """Asymptotically stable: all poles in the open left half plane."""
        return bool(np.all(self.poles.real < 0))

    @property
    def dc_gain(self) -> float:
        return float(self.num[-1] / self.den[-1]) if self.den[-1] != 0 else float('inf')

    @property
    def delay_s(self) -> float:
        return self.delay * self.dt

    def diagnostics(self) -> list[str]:
        """Warnings a reader of the model should see: poles beyond the sampling band
        (|p| > pi/dt: a static gain as far as the data can tell) and near pole-zero
        cancellations (|p - z| < 10 % |p|: a mode the input hardly excites, so the fit
        leans on the initial state)."""
        out = []
        nyq = math.pi / self.dt
        fast = [p for p in self.poles if abs(p) > nyq]
        if fast:
            out.append(f'{len(fast)} pole(s) beyond the sampling band |p| > pi/dt = {nyq:.0f} rad/s '
                       f'({_fmt_roots(np.array(fast))}): unresolved, acts as a direct gain')
        for p in self.poles:
            for z in self.zeros:
                if abs(p) <= nyq and abs(p - z) < 0.1 * abs(p):
                    if p.imag >= 0:
                        out.append(f'near pole-zero cancellation p = {p:.4g}, z = {z:.4g}'
                                   + (' (UNSTABLE mode: the fit relies on its free response)'
                                      if p.real >= 0 else ''))
                    break
        return out

    def simulate(self, v: np.ndarray) -> np.ndarray:
        return simulate_oe(self.num, self.den, v, self.dt, self.delay, self.v0, self.y0, self.x0)

    def tf_string(self, var: str = 's') -> str:
        return f'({_poly_str(self.num, var)}) / ({_poly_str(self.den, var)})'


def _sorted_roots(p: np.ndarray) -> np.ndarray:
    p = np.trim_zeros(np.asarray(p, float), 'f')
    if len(p) < 2:
        return np.zeros(0, complex)
    r = np.roots(p)
    return r[np.lexsort((r.imag, -np.abs(r)))]


def _poly_str(c: np.ndarray, var: str) -> str:
    n = len(c) - 1
    terms = []
    for i, a in enumerate(c):
        p = n - i
        s = f'{a:.4g}'
        terms.append(s if p == 0 else f'{s} {var}' if p == 1 else f'{s} {var}^{p}')
    return ' + '.join(terms).replace('+ -', '- ')


def _complex_list(z: np.ndarray) -> list:
    return [float(x.real) if abs(x.imag) < 1e-12 * max(1.0, abs(x)) else [float(x.real), float(x.imag)]
            for x in z]


def _fmt_roots(z: np.ndarray) -> str:
    out, skip = [], False
    for i, x in enumerate(z):
        if skip:
            skip = False
            continue
        if abs(x.imag) > 1e-9 * max(1.0, abs(x)):
            out.append(f'{x.real:.4g}±{abs(x.imag):.4g}i')
            skip = i + 1 < len(z) and abs(z[i + 1] - np.conj(x)) < 1e-6 * max(1.0, abs(x))
        else:
            out.append(f'{x.real:.4g}')
    return ', '.join(out) if out else '-'


@dataclass
class Candidate:
    """One fitted OE candidate with its accuracy and information criterion."""

    model: OEModel
    fit_pct: float
    rmse: float
    bic: float
    cost: float
    n_params: int
    success: bool
    message: str = ''

    def to_dict(self, units: str = 'deg') -> dict:
        m = self.model
        return {
            'order': f'{m.n} poles / {m.m} zeros', 'n_poles': m.n, 'n_zeros': m.m,
            'transfer_function': m.tf_string(), 'num': m.num.tolist(), 'den': m.den.tolist(),
            'zeros': _complex_list(m.zeros), 'poles': _complex_list(m.poles),
            'delay_samples': m.delay, 'delay_s': m.delay_s, 'stable': m.stable,
            'dc_gain': m.dc_gain, 'v0': m.v0, 'y0': m.y0, 'x0_observable_canonical': m.x0.tolist(),
            'fit_pct': self.fit_pct, f'rmse_{units}': self.rmse, 'bic': self.bic,
            'soft_l1_cost': self.cost, 'n_params': self.n_params, 'converged': self.success,
            'diagnostics': m.diagnostics(),
        }


@dataclass
class Identification:
    """All candidates ranked by BIC (``candidates[0]`` is the chosen model)."""

    candidates: list[Candidate]
    arx: dict = field(default_factory=dict)
    dt: float = 0.0
    n_samples: int = 0

    @property
    def best(self) -> Candidate:
        return self.candidates[0]


# ----------------------------------------------------------------------------- ARX
def _arx_regressors(v, y, n, nb, d):
    k0 = max(n, d + nb)
    N = len(y)
    rows = N - k0
    cols = [-y[k0 - i: N - i] for i in range(1, n + 1)]
    cols += [v[k0 - d - j: N - d - j] for j in range(1, nb + 1)]
    cols.append(np.ones(rows))
    return np.column_stack(cols), y[k0:]


def arx_prescreen(v, y, dt, orders=(2, 3), delays=range(0, 31), screen_order=10) -> dict:
    """ARX pre-screening of delays and orders by linear least squares on lagged data.

    Delays: ARX(na = nb = ``screen_order``) ``y[k] + sum a_i y[k-i] = sum b_j v[k-d-j] + c``
    for each delay d (samples), ranked by residual sum of squares (the same number
    of parameters for every d, so the same ranking as BIC). A rich ARX is used
    because low-order ARX at a fast sample rate is biased by output noise (its
    delay estimate drifts to the scan limit). Orders: ARX(n, n) at each retained
    delay for n in ``orders``, with BIC; the ZOH-sampled strictly proper model of
    n poles with input delay d has exactly this structure. Returns
    ``{'delays': [{'delay', 'rss', 'poles_d2c'}...] best first, 'orders': [{'n', 'delay',
    'bic', 'a', 'b', 'poles_d2c'}...] best first}``.
    """
    v = np.asarray(v, float)
    y = np.asarray(y, float)
    delays = list(delays)
    k0 = max(screen_order, max(delays) + screen_order) if delays else screen_order
    drows = []
    for d in delays:
        X, target = _arx_regressors(v, y, screen_order, screen_order, d)
        cut = k0 - max(screen_order, d + screen_order)      # the same rows for every delay
        X, target = X[cut:], target[cut:]
        if len(target) <= X.shape[1] + 5:
            continue
        theta, *_ = np.linalg.lstsq(X, target, rcond=None)
        rss = float(np.sum((target - X @ theta) ** 2))
        drows.append({'delay': int(d), 'rss': rss, 'a': np.r_[1.0, theta[:screen_order]]})
    drows.sort(key=lambda r: r['rss'])
    orows = []
    for n in orders:
        for r in drows[:5]:
            d = r['delay']
            X, target = _arx_regressors(v, y, n, n, d)
            theta, *_ = np.linalg.lstsq(X, target, rcond=None)
            rss = float(np.sum((target - X @ theta) ** 2))
            N = len(target)
            bic = N * math.log(max(rss, 1e-300) / N) + X.shape[1] * math.log(N)
            orows.append({'n': n, 'delay': d, 'rss': rss, 'bic': bic,
                          'a': np.r_[1.0, theta[:n]], 'b': theta[n:2 * n]})
    orows.sort(key=lambda r: r['bic'])
    for r in drows:
        r['poles_d2c'] = _d2c_poles(r['a'], dt)
    for r in orows:
        r['poles_d2c'] = _d2c_poles(r['a'], dt)
    return {'delays': drows, 'orders': orows}


def _d2c_poles(a_discrete: np.ndarray, dt: float) -> np.ndarray:
    """Continuous poles s = ln(z)/dt of a discrete denominator (ZOH d2c of the poles);
    non-physical negative-real z keep their decay rate only, unstable ones are reflected."""
    z = np.roots(a_discrete)
    s = []
    for zi in z:
        r = abs(zi)
        if r < 1e-9:
            r = 1e-9
        ang = np.angle(zi)
        if abs(abs(ang) - math.pi) < 1e-6 or abs(zi.imag) < 1e-12 and zi.real < 0:
            ang = 0.0
        si = complex(math.log(r), ang) / dt
        if si.real >= 0:
            si = complex(-abs(si.real) - 0.05, si.imag)
        s.append(si)
    return np.array(s)


def _poly_from_poles(p: np.ndarray) -> np.ndarray:
    return np.real(np.poly(p))


# ----------------------------------------------------------------------------- OE fit
class _Problem:
    """The scaled OE least-squares problem for one (n, m, d)."""

    def __init__(self, v, y, dt, n, m, d, omega_s):
        self.v = np.asarray(v, float)
        self.y = np.asarray(y, float)
        self.dt, self.n, self.m, self.d = dt, n, m, d
        self.w = float(omega_s)
        self.h = dt * self.w
        self.v_ref = float(self.v[0])
        self.v_span = float(np.ptp(self.v)) or 1.0
        self.y_span = float(np.ptp(self.y)) or 1.0

    # theta = [alpha (n), beta (m+1), v0, y0, x0 (n)] in scaled time
    def split(self, th):
        n, m = self.n, self.m
        alpha = th[:n]
        beta = th[n: n + m + 1]
        v0, y0 = th[n + m + 1], th[n + m + 2]
        x0 = th[n + m + 3:]
        return alpha, beta, v0, y0, x0

    def predict(self, th):
        alpha, beta, v0, y0, x0 = self.split(th)
        bd, ad, zi = _discrete_filter(beta, np.r_[1.0, alpha], self.h, x0)
        u = _delayed(self.v - v0, self.d)
        yy, _ = signal.lfilter(bd, ad, u, zi=zi)
        return y0 + yy

    def residuals(self, th):
        with np.errstate(all='ignore'):   # a diverging trial point is caught below
            yhat = self.predict(th)
        r = self.y - yhat
        if not np.all(np.isfinite(r)) or np.max(np.abs(r)) > 1e6 * self.y_span:
            r = np.full_like(self.y, 1e3 * self.y_span)
        prior = _V0_PRIOR_WEIGHT * math.sqrt(len(self.y)) * (th[self.n + self.m + 1] - self.v_ref) \
            / self.v_span * self.y_span
        return np.r_[r, prior]

    def linear_seed(self, alpha):
        """For fixed poles (alpha) and v0 = v[0]: solve beta, y0, x0 by linear least squares."""
        n, m = self.n, self.m
        den = np.r_[1.0, alpha]
        cols = []
        for j in range(m + 1):
            e = np.zeros(m + 1)
            e[j] = 1.0
            bd, ad, _ = _discrete_filter(e, den, self.h, np.zeros(n))
            cols.append(signal.lfilter(bd, ad, _delayed(self.v - self.v_ref, self.d)))
        cols.append(np.ones_like(self.y))
        for i in range(n):
            x0 = np.zeros(n)
            x0[i] = 1.0
            bd, ad, zi = _discrete_filter(np.zeros(1), den, self.h, x0)
            cols.append(signal.lfilter(bd, ad, np.zeros_like(self.y), zi=zi)[0])
        with np.errstate(all='ignore'):
            X = np.column_stack(cols)
        if not np.all(np.isfinite(X)):
            return None
        sol, *_ = np.linalg.lstsq(X, self.y, rcond=None)
        beta = sol[: m + 1]
        y0 = sol[m + 1]
        x0 = sol[m + 2:]
        return np.r_[alpha, beta, self.v_ref, y0, x0]

    def to_model(self, th) -> OEModel:
        alpha, beta, v0, y0, x0 = self.split(th)
        n, m, w = self.n, self.m, self.w
        den = np.r_[1.0, [alpha[i - 1] * w ** i for i in range(1, n + 1)]]
        num = np.array([beta[j] * w ** (n - m + j) for j in range(m + 1)])
        # observable-canonical state of the unscaled realisation: the scaled time
        # derivative chain maps as x_t[i] = w^i x_tau[i] (y = x[0] unchanged)
        x0_t = np.array([x0[i] * w ** i for i in range(n)])
        return OEModel(num=num, den=den, delay=self.d, dt=self.dt, v0=float(v0), y0=float(y0), x0=x0_t)


def _scaled_alpha(poles: np.ndarray, w: float) -> np.ndarray:
    c = _poly_from_poles(np.asarray(poles) / w)
    return c[1:]


def _generic_pole_sets(n: int) -> list[np.ndarray]:
    """Generic seeds (rad/s) spanning the closed-loop time scales of a flapping flier."""
    if n == 2:
        return [np.array([-0.5, -5.0]), np.array([-1 + 2j, -1 - 2j]), np.array([-0.1, -2.0])]
    return [np.array([-0.1, -2.0, -30.0]), np.array([-1.0, -0.3 + 3j, -0.3 - 3j]),
            np.array([-0.5, -5.0, -10.0])]


def _blas_single_thread(func):
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with _SingleThreadBlas():
            return func(*args, **kwargs)

    return wrapper


@_blas_single_thread
def fit_oe(v, y, dt, n, m, d, seed_poles=(), n_refine=2, f_scale=1.0, max_nfev=None,
           generic_seeds=True, tol=1e-7) -> Candidate:
    """Fit one OE candidate (n poles, m zeros, delay d samples) by soft-L1 least squares.

    ``seed_poles``: iterable of continuous pole arrays (rad/s) to start from (e.g. the
    ARX d2c poles); generic sets are added (``generic_seeds``). Each seed gets a linear least-squares
    solution of the numerator, ``y0`` and ``x0``; the ``n_refine`` best are refined
    with ``least_squares(loss='soft_l1', f_scale=f_scale)`` and the lowest cost kept.
    """
    if not 1 <= m < n:
        raise ValueError(f'need 1 <= m < n, got n={n}, m={m}')
    v = np.asarray(v, float)
    y = np.asarray(y, float)
    seeds = [np.asarray(p, complex) for p in seed_poles if p is not None and len(p) == n]
    if generic_seeds or not seeds:
        seeds += _generic_pole_sets(n)
    starts = []
    for p in seeds:
        w = float(np.exp(np.mean(np.log(np.clip(np.abs(p), 1e-3, 1e3)))))
        prob = _Problem(v, y, dt, n, m, d, w)
        th = prob.linear_seed(_scaled_alpha(p, w))
        if th is None:
            continue
        cost = float(np.sum(np.sqrt(1 + (prob.residuals(th) / f_scale) ** 2) - 1))
        if np.isfinite(cost):
            starts.append((cost, prob, th))
    if not starts:
        raise RuntimeError(f'no usable seed for n={n}, m={m}, d={d}')
    starts.sort(key=lambda s: s[0])
    best = None
    for _, prob, th in starts[: max(1, n_refine)]:
        res = optimize.least_squares(prob.residuals, th, loss='soft_l1', f_scale=f_scale, x_scale='jac',
                                     method='trf', max_nfev=max_nfev or 40 * len(th),
                                     ftol=tol, xtol=tol, gtol=tol)
        if best is None or res.cost < best[0].cost:
            best = (res, prob)
    res, prob = best
    model = prob.to_model(res.x)
    yhat = model.simulate(v)
    N = len(y)
    k = n + (m + 1) + 1 + n + 1       # den, num, offset (v0/y0 gauge), x0, delay
    rss = float(np.sum((y - yhat) ** 2))
    bic = N * math.log(max(rss, 1e-300) / N) + k * math.log(N)
    return Candidate(model=model, fit_pct=fit_percent(y, yhat), rmse=rmse(y, yhat), bic=bic,
                     cost=float(res.cost), n_params=k, success=bool(res.success), message=str(res.message))


def _dominant(poles: np.ndarray, n: int) -> np.ndarray | None:
    """The n slowest poles (conjugate pairs kept together) of a high-order d2c model."""
    p = sorted(poles, key=lambda z: abs(z))
    out: list[complex] = []
    for z in p:
        if len(out) >= n:
            break
        if abs(z.imag) > 1e-9:
            if z.imag > 0 and len(out) + 2 <= n:
                out += [z, np.conj(z)]
        else:
            out.append(complex(z.real, 0.0))
    return np.array(out) if len(out) == n else None


def _linear_delay_scan(v, y, dt, model: OEModel, delays) -> list[tuple[float, int]]:
    """With the poles of ``model`` fixed, the linear least-squares cost (numerator, y0,
    x0 free) of every delay; sorted best first."""
    n, m = model.n, model.m
    w = float(np.exp(np.mean(np.log(np.clip(np.abs(model.poles), 1e-3, 1e3)))))
    out = []
    for d in delays:
        prob = _Problem(v, y, dt, n, m, int(d), w)
        th = prob.linear_seed(_scaled_alpha(model.poles, w))
        if th is None:
            continue
        r = prob.residuals(th)[:-1]
        out.append((float(np.sum(r ** 2)), int(d)))
    out.sort()
    return out


@_blas_single_thread
def identify(v, y, dt, orders=DEFAULT_ORDERS, max_delay=30, delays_per_order=2, n_refine=2,
             f_scale=1.0, delays=None, progress=None) -> Identification:
    """Paper Methods "Closed-loop system identification": ARX pre-screening of
    orders and delays, soft-L1 OE fits of every (n, m) candidate, ranked by BIC
    (best first).

    Per candidate order: an OE fit at the best ARX delay (seeds: the ARX(n, n)
    d2c poles, the dominant d2c poles of the rich screening ARX, generic sets);
    then, with that model's poles fixed, every delay in ``0..max_delay`` samples is
    re-scanned by linear least squares (numerator, offset, initial state free) and
    the ``delays_per_order`` best further delays are fitted, warm-started. ``delays``
    (an iterable) fixes the delays to fit instead.
    """
    v = np.asarray(v, float)
    y = np.asarray(y, float)
    if v.shape != y.shape or v.ndim != 1:
        raise ValueError('v and y must be 1-D arrays of the same length')
    if len(y) < 50:
        raise ValueError(f'too few samples for identification ({len(y)} < 50)')
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(y))):
        raise ValueError('v and y must be finite (NaN or inf in the data)')
    if np.ptp(v) == 0:
        raise ValueError('the input is constant over the interval: nothing to identify')
    ns = sorted({n for n, _ in orders})
    scan = list(range(0, int(max_delay) + 1)) if delays is None else sorted({int(d) for d in delays})
    arx = arx_prescreen(v, y, dt, orders=ns, delays=scan)
    ranked = [r['delay'] for r in arx['delays']] or [0]
    hi_poles = arx['delays'][0]['poles_d2c'] if arx['delays'] else np.zeros(0)
    by_nd = {(r['n'], r['delay']): r['poles_d2c'] for r in arx['orders']}
    cands: list[Candidate] = []

    def run(n, m, d, seeds, generic, refine):
        cand = fit_oe(v, y, dt, n, m, d, seed_poles=seeds, n_refine=refine, f_scale=f_scale,
                      generic_seeds=generic)
        cands.append(cand)
        if progress:
            progress(cand)
        return cand

    for n, m in orders:
        first = scan if delays is not None else [ranked[0]]
        done = []
        for d in first:
            seeds = [by_nd.get((n, d)), by_nd.get((n, ranked[0])), _dominant(hi_poles, n)]
            done.append(run(n, m, d, seeds, True, n_refine))
        if delays is None:
            c0 = done[0]
            lin = _linear_delay_scan(v, y, dt, c0.model, scan)
            extra = [d for _, d in lin if d != c0.model.delay][:delays_per_order]
            for d in extra:
                run(n, m, d, [c0.model.poles], False, 1)
    cands.sort(key=lambda c: c.bic)
    summary = {
        'delay_screen': [{'delay': r['delay'], 'rss': r['rss']} for r in arx['delays'][:10]],
        'order_screen': [{'n': r['n'], 'delay': r['delay'], 'bic': r['bic'],
                          'poles_d2c': _complex_list(r['poles_d2c'])} for r in arx['orders'][:10]],
    }
    return Identification(candidates=cands, arx=summary, dt=dt, n_samples=len(y))


# ----------------------------------------------------------------------------- data
@dataclass
class IOData:
    """Uniformly sampled identification data (input v, output y) with labels."""

    t: np.ndarray
    v: np.ndarray
    y: np.ndarray
    dt: float
    input_name: str
    output_name: str
    source: str
    units_in: str = 'deg'
    units_out: str = 'deg'
    t_origin: float = 0.0
    notes: list[str] = field(default_factory=list)


def _resample(tv, v, ty, y, start, end, dt=None):
    """Uniform grid on the output's time span; output linear, input zero-order held."""
    tv, v, ty, y = (np.asarray(a, float) for a in (tv, v, ty, y))
    ok_v, ok_y = np.isfinite(tv) & np.isfinite(v), np.isfinite(ty) & np.isfinite(y)
    tv, v, ty, y = tv[ok_v], v[ok_v], ty[ok_y], y[ok_y]
    ov, oy = np.argsort(tv, kind='stable'), np.argsort(ty, kind='stable')
    tv, v, ty, y = tv[ov], v[ov], ty[oy], y[oy]
    if len(ty) < 2 or len(tv) < 1:
        raise ValueError('not enough input/output samples')
    t_origin = float(ty[0])
    tv, ty = tv - t_origin, ty - t_origin          # relative seconds: no epoch round-off
    if dt is None:
        dt = float(np.median(np.diff(ty)))
        dt = round(dt, 4) if dt > 1e-3 else dt
    lo = max(0.0, tv[0]) if start is None else float(start)
    hi = ty[-1] if end is None else min(ty[-1], float(end))
    if hi - lo < 20 * dt:
        raise ValueError(f'interval too short: [{lo:.3f}, {hi:.3f}] s')
    t = lo + dt * np.arange(int(np.floor((hi - lo) / dt + 1e-6)) + 1)
    yy = np.interp(t, ty, y)
    idx = np.searchsorted(tv, t + 1e-3 * dt, side='right') - 1   # the input sample held at t
    vv = v[np.clip(idx, 0, len(v) - 1)]
    return t, vv, yy, dt, t_origin


_LEGACY = {
    ('pitch', 'reference'): ('Target_pitch', 'LRS_pitch'),
    ('pitch', 'command'): ('Pitch_offset', 'LRS_pitch'),
    ('yaw', 'reference'): ('Target_roll', 'yaw_6'),
    ('yaw', 'command'): ('Roll_offset', 'yaw_6'),
}


def _load_csv(path, axis, input_kind, start, end):
    from airpulse_bringup.analysis.legacy_log import read_legacy_csv

    log = read_legacy_csv(path)
    vin, yout = _LEGACY[(axis, input_kind)]
    tv, v = log.signal(vin)
    ty, y = log.signal(yout)
    notes = [f'legacy CSV: input {vin}, output {yout} (degrees, as logged)']
    if axis == 'yaw':
        y = np.degrees(np.unwrap(np.radians(y)))
        notes.append('yaw output unwrapped')
    t, vv, yy, dt, t0 = _resample(tv, v, ty, y, start, end)
    return IOData(t=t, v=vv, y=yy, dt=dt, input_name=vin, output_name=yout, source=str(path),
                  t_origin=t0, notes=notes)


def _first_series(path, options):
    from airpulse_bringup.recording import reader as bag_reader

    names = {n.lstrip('/') for n in bag_reader.topic_names(path)}
    for topic, fld in options:
        if topic in names:
            try:
                t, x = bag_reader.series(path, topic, fld, time='header')
            except bag_reader.BagError:
                continue
            if len(t) and np.any(np.abs(t) > 0):
                return topic, fld, t, x
            t, x = bag_reader.series(path, topic, fld)
            return topic, fld, t, x
    raise ValueError(f'{path}: none of the topics/fields {options} in the bag (has: {sorted(names)})')


def _load_bag(path, axis, input_kind, start, end):
    if axis == 'pitch':
        outs = [('attitude', 'pitch_slow'), ('legacy/attitude', 'pitch_slow')]
        refs = [('attitude/setpoint', 'pitch'), ('control/status', 'pitch_reference')]
        cmds = [('control/status', 'pitch_command'), ('control/modulation', 'delta_s'),
                ('legacy/modulation', 'delta_s')]
    else:
        outs = [('attitude', 'yaw'), ('legacy/attitude', 'yaw')]
        refs = [('attitude/setpoint', 'yaw'), ('control/status', 'yaw_reference')]
        cmds = [('control/status', 'yaw_command'), ('control/modulation', 'delta_d'),
                ('legacy/modulation', 'delta_d')]
    otopic, ofield, ty, y = _first_series(path, outs)
    itopic, ifield, tv, v = _first_series(path, refs if input_kind == 'reference' else cmds)
    notes = []
    units_in = 'deg'
    star = False
    if input_kind == 'command':
        from airpulse_bringup.recording import reader as bag_reader

        _, ch = bag_reader.series(path, itopic, 'channel')
        star = bool(len(ch) and np.median(ch) == 1)       # Modulation.CHANNEL_STAR
        if star and itopic != 'control/status':
            ifield = 'a_s' if axis == 'pitch' else 'a_d'
            tv, v = bag_reader.series(path, itopic, ifield, time='header')
    if star:
        units_in = '-'
        notes.append(f'STAR channel: command {ifield} (A) is dimensionless, not converted')
    else:
        v = np.degrees(v)
    y = np.degrees(np.unwrap(y) if axis == 'yaw' else y)
    if axis == 'yaw':
        v = np.degrees(np.unwrap(np.radians(v))) if units_in == 'deg' and input_kind == 'reference' else v
    t, vv, yy, dt, t0 = _resample(tv, v, ty, y, start, end)
    return IOData(t=t, v=vv, y=yy, dt=dt, input_name=f'{itopic}.{ifield}', output_name=f'{otopic}.{ofield}',
                  source=str(path), units_in=units_in, t_origin=t0, notes=notes)


def load_io(path, axis='pitch', input_kind='reference', start=None, end=None) -> IOData:
    """Identification data from a bag (directory or .mcap) or a legacy CSV, in degrees.

    Pitch: reference ``attitude/setpoint.pitch`` (or ``control/status.pitch_reference``),
    command ``control/status.pitch_command`` (or ``control/modulation.delta_s``,
    ``legacy/modulation.delta_s``), output ``attitude.pitch_slow`` (or
    ``legacy/attitude.pitch_slow``). Yaw likewise with ``yaw``/``delta_d``. Legacy
    CSV: ``Target_pitch``/``Pitch_offset`` -> ``LRS_pitch``. ``start``/``end`` in
    seconds from the first output sample.
    """
    if axis not in ('pitch', 'yaw'):
        raise ValueError(f"axis must be 'pitch' or 'yaw', not {axis!r}")
    if input_kind not in ('reference', 'command'):
        raise ValueError(f"input must be 'reference' or 'command', not {input_kind!r}")
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f'{p}: no such bag or CSV')
    if is_legacy_csv(p):
        return _load_csv(p, axis, input_kind, start, end)
    return _load_bag(p, axis, input_kind, start, end)


# ----------------------------------------------------------------------------- command
def _plot(data: IOData, result: Identification, out: str, n_show: int = 3) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, height_ratios=(3, 1))
    ax1.plot(data.t, data.y, 'k', lw=1.2, label=f'measured {data.output_name}')
    for i, c in enumerate(result.candidates[:n_show]):
        m = c.model
        ax1.plot(data.t, m.simulate(data.v), lw=1.4 if i == 0 else 0.8, ls='-' if i == 0 else '--',
                 label=f'{m.n}p/{m.m}z d={m.delay}: fit {c.fit_pct:.1f} %, RMSE {c.rmse:.3g}')
    ax1.set_ylabel(f'output [{data.units_out}]')
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.step(data.t, data.v, where='post', color='C3', lw=1)
    ax2.set_ylabel(f'{data.input_name} [{data.units_in}]', fontsize=8)
    ax2.set_xlabel('time [s]')
    ax2.grid(alpha=0.3)
    fig.suptitle('closed-loop OE identification (measured vs simulated)')
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _parse_orders(text: str) -> tuple[tuple[int, int], ...]:
    out = []
    for part in text.split(','):
        n, _, m = part.strip().partition('/')
        n, m = int(n), int(m)
        if n not in (2, 3) or m not in (1, 2) or m >= n:
            raise argparse.ArgumentTypeError(f'order {part!r}: need n in {{2,3}}, m in {{1,2}}, m < n')
        out.append((n, m))
    return tuple(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog='airpulse identify',
        description='Closed-loop continuous-time OE identification (paper Methods "Closed-loop system '
                    'identification"): reference (T_x) or modulation command (G_u) -> estimated attitude.')
    ap.add_argument('bag', help='bag directory, .mcap file, or legacy ground-station CSV')
    ap.add_argument('--axis', choices=('pitch', 'yaw'), default='pitch')
    ap.add_argument('--input', choices=('reference', 'command'), default='reference',
                    help='reference: tracking model T_x; command: command-response model G_u')
    ap.add_argument('--start', type=float, default=None, help='interval start [s from first sample]')
    ap.add_argument('--end', type=float, default=None, help='interval end [s from first sample]')
    ap.add_argument('--orders', type=_parse_orders, default=DEFAULT_ORDERS,
                    help='candidates n/m, comma separated (default 2/1,3/1,3/2)')
    ap.add_argument('--max-delay', type=float, default=0.3, help='largest input delay screened [s]')
    ap.add_argument('--delays-per-order', type=int, default=2,
                    help='further delays fitted per order after the linear delay re-scan')
    ap.add_argument('--starts', type=int, default=2, help='seeds refined per candidate')
    ap.add_argument('--f-scale', type=float, default=1.0, help='soft-L1 scale [output units] (paper: 1)')
    ap.add_argument('--json', default=None, help='write the result as JSON')
    ap.add_argument('--plot', default=None, help='write measured vs simulated output (PNG)')
    ap.add_argument('--runners-up', type=int, default=4, help='runners-up to print')
    args = ap.parse_args(argv)
    try:
        data = load_io(args.bag, args.axis, args.input, args.start, args.end)
    except (OSError, ValueError, KeyError) as exc:
        print(f'airpulse identify: {exc}', file=sys.stderr)
        return 2
    max_delay = int(round(args.max_delay / data.dt))
    print(f'{data.source}: {data.input_name} -> {data.output_name}, {len(data.t)} samples at '
          f'{1 / data.dt:.1f} Hz, interval [{data.t[0]:.2f}, {data.t[-1]:.2f}] s')
    for note in data.notes:
        print(f'  note: {note}')
    try:
        result = identify(data.v, data.y, data.dt, orders=args.orders, max_delay=max_delay,
                          delays_per_order=args.delays_per_order, n_refine=args.starts,
                          f_scale=args.f_scale)
    except (ValueError, RuntimeError) as exc:
        print(f'airpulse identify: {exc}', file=sys.stderr)
        return 2
    u = data.units_out
    model_name = 'T' if args.input == 'reference' else 'G_u'
    print(f'\n{"rank":<5}{"order":<16}{"delay":>10}{"fit %":>8}{"RMSE " + u:>11}{"BIC":>10}  '
          f'{"zeros":<26}{"poles":<34}stable')
    for i, c in enumerate(result.candidates[: 1 + args.runners_up]):
        m = c.model
        print(f'{i + 1:<5}{f"{m.n} poles/{m.m} zeros":<16}{f"{m.delay} ({m.delay_s:.2f}s)":>10}'
              f'{c.fit_pct:>8.2f}{c.rmse:>11.3f}{c.bic:>10.1f}  {_fmt_roots(m.zeros):<26}'
              f'{_fmt_roots(m.poles):<34}{"yes" if m.stable else "NO"}')
    b = result.best
    print(f'\nchosen {model_name}_{args.axis}(s) = {b.model.tf_string()} · e^(-{b.model.delay_s:.3f} s)')
    print(f'  Fit {b.fit_pct:.2f} %, RMSE {b.rmse:.3f} {u}, '
          f'{"asymptotically stable (all poles Re < 0)" if b.model.stable else "NOT stable"}; '
          f'v0 {b.model.v0:.3g}, y0 {b.model.y0:.3g}')
    for note in b.model.diagnostics():
        print(f'  note: {note}')
    if args.json:
        doc = {
            'source': data.source, 'axis': args.axis, 'input': args.input, 'model': model_name,
            'input_signal': data.input_name, 'output_signal': data.output_name,
            'units': {'input': data.units_in, 'output': u, 'time': 's'},
            'interval_s': [float(data.t[0]), float(data.t[-1])], 'dt': data.dt, 'n_samples': len(data.t),
            'notes': data.notes, 'chosen': b.to_dict(u),
            'runners_up': [c.to_dict(u) for c in result.candidates[1:]], 'arx_prescreen': result.arx,
        }
        Path(args.json).write_text(json.dumps(doc, indent=2))
        print(f'wrote {args.json}')
    if args.plot:
        _plot(data, result, args.plot)
        print(f'wrote {args.plot}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
