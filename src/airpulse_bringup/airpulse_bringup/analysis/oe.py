"""The continuous-time output-error (OE) estimation math (paper Methods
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

Model selection (BIC ranking over orders and delays) and the command are in
:mod:`airpulse_bringup.analysis.identify`.

Units: ``airpulse identify`` reports degrees (the paper's table); bag topics hold
radians and are converted. The library functions are unit-agnostic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg, optimize, signal

from airpulse_bringup.analysis.errors import AnalysisError

__all__ = [
    'Candidate', 'OEModel', 'arx_prescreen', 'blas_single_thread', 'complex_list', 'dominant_poles',
    'fit_oe', 'fit_percent', 'format_roots', 'linear_delay_scan', 'rmse', 'simulate_oe',
]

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
        except OSError:  # not Linux, or a BLAS that cannot be loaded: leave threading alone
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
                       f'({format_roots(np.array(fast))}): unresolved, acts as a direct gain')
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


def complex_list(z: np.ndarray) -> list:
    return [float(x.real) if abs(x.imag) < 1e-12 * max(1.0, abs(x)) else [float(x.real), float(x.imag)]
            for x in z]


def format_roots(z: np.ndarray) -> str:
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
            'zeros': complex_list(m.zeros), 'poles': complex_list(m.poles),
            'delay_samples': m.delay, 'delay_s': m.delay_s, 'stable': m.stable,
            'dc_gain': m.dc_gain, 'v0': m.v0, 'y0': m.y0, 'x0_observable_canonical': m.x0.tolist(),
            'fit_pct': self.fit_pct, f'rmse_{units}': self.rmse, 'bic': self.bic,
            'soft_l1_cost': self.cost, 'n_params': self.n_params, 'converged': self.success,
            'diagnostics': m.diagnostics(),
        }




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


def blas_single_thread(func):
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with _SingleThreadBlas():
            return func(*args, **kwargs)

    return wrapper


@blas_single_thread
def fit_oe(v, y, dt, n, m, d, seed_poles=(), n_refine=2, f_scale=1.0, max_nfev=None,
           generic_seeds=True, tol=1e-7) -> Candidate:
    """Fit one OE candidate (n poles, m zeros, delay d samples) by soft-L1 least squares.

    ``seed_poles``: iterable of continuous pole arrays (rad/s) to start from (e.g. the
    ARX d2c poles); generic sets are added (``generic_seeds``). Each seed gets a linear least-squares
    solution of the numerator, ``y0`` and ``x0``; the ``n_refine`` best are refined
    with ``least_squares(loss='soft_l1', f_scale=f_scale)`` and the lowest cost kept.
    """
    if not 1 <= m < n:
        raise AnalysisError(f'need 1 <= m < n, got n={n}, m={m}')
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
        raise AnalysisError(f'no usable seed for n={n}, m={m}, d={d}')
    starts.sort(key=lambda s: s[0])
    best = None
    for _, prob, th in starts[: max(1, n_refine)]:
        res = optimize.least_squares(prob.residuals, th, loss='soft_l1', f_scale=f_scale, x_scale='jac',
                                     method='trf', max_nfev=max_nfev or 40 * len(th),
                                     ftol=tol, xtol=tol, gtol=tol)
        if best is None or res.cost < best[0].cost:
            best = (res, prob)
    assert best is not None   # n_refine >= 1 start is always refined
    res, prob = best
    model = prob.to_model(res.x)
    yhat = model.simulate(v)
    N = len(y)
    k = n + (m + 1) + 1 + n + 1       # den, num, offset (v0/y0 gauge), x0, delay
    rss = float(np.sum((y - yhat) ** 2))
    bic = N * math.log(max(rss, 1e-300) / N) + k * math.log(N)
    return Candidate(model=model, fit_pct=fit_percent(y, yhat), rmse=rmse(y, yhat), bic=bic,
                     cost=float(res.cost), n_params=k, success=bool(res.success), message=str(res.message))


def dominant_poles(poles: np.ndarray, n: int) -> np.ndarray | None:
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


def linear_delay_scan(v, y, dt, model: OEModel, delays) -> list[tuple[float, int]]:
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
