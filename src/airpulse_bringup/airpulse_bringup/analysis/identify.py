"""``airpulse identify``: closed-loop OE identification of a flight (paper Methods
"Closed-loop system identification and stability analysis"; Table "Closed-loop
OE identification"): model selection over the candidate orders and delays, the
identification data of a bag or legacy CSV (:func:`load_io`) and the command.

The estimation math (simulation, ARX pre-screening, soft-L1 OE fits) is in
:mod:`airpulse_bringup.analysis.oe`; the flight log is read by
:mod:`airpulse_bringup.analysis.flightlog`.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from airpulse_bringup.analysis.errors import AnalysisError
from airpulse_bringup.analysis.flightlog import ROLES, FlightLog, open_log
from airpulse_bringup.analysis.legacy_log import LegacyLog
from airpulse_bringup.analysis.oe import (
    Candidate,
    arx_prescreen,
    blas_single_thread,
    complex_list,
    dominant_poles,
    fit_oe,
    format_roots,
    linear_delay_scan,
)
from airpulse_estimator.heading import heading_from_euler

__all__ = ['DEFAULT_ORDERS', 'IOData', 'Identification', 'identify', 'load_io', 'main']

DEFAULT_ORDERS: tuple[tuple[int, int], ...] = ((2, 1), (3, 1), (3, 2))
"""(poles n, zeros m) candidates of the paper: n in {2, 3}, m in {1, 2}, m < n."""


def rank_candidates(cands: list[Candidate]) -> list[Candidate]:
    """Stable candidates first, each group by BIC: the paper's Table holds only asymptotically
    stable models (Results, "All identified poles lie in the open left-half plane"), so an
    unstable model is chosen only when no candidate is stable."""
    return sorted(cands, key=lambda c: (not c.model.stable, c.bic))


@dataclass
class Identification:
    """All candidates ranked stable first, then by BIC (``candidates[0]`` is the chosen model)."""

    candidates: list[Candidate]
    arx: dict = field(default_factory=dict)
    dt: float = 0.0
    n_samples: int = 0

    @property
    def best(self) -> Candidate:
        return self.candidates[0]

    @property
    def best_unstable(self) -> Candidate | None:
        """The unstable candidate of lowest BIC (reported apart), None if every candidate is stable."""
        return next((c for c in self.candidates if not c.model.stable), None)




@blas_single_thread
def identify(v, y, dt, orders=DEFAULT_ORDERS, max_delay=30, delays_per_order=2, n_refine=2,
             f_scale=1.0, delays=None, progress=None) -> Identification:
    """Paper Methods "Closed-loop system identification": ARX pre-screening of
    orders and delays, soft-L1 OE fits of every (n, m) candidate, ranked stable first,
    then by BIC (:func:`rank_candidates`).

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
        raise AnalysisError('v and y must be 1-D arrays of the same length')
    if len(y) < 50:
        raise AnalysisError(f'too few samples for identification ({len(y)} < 50)')
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(y))):
        raise AnalysisError('v and y must be finite (NaN or inf in the data)')
    if np.ptp(v) == 0:
        raise AnalysisError('the input is constant over the interval: nothing to identify')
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
            seeds = [by_nd.get((n, d)), by_nd.get((n, ranked[0])), dominant_poles(hi_poles, n)]
            done.append(run(n, m, d, seeds, True, n_refine))
        if delays is None:
            c0 = done[0]
            lin = linear_delay_scan(v, y, dt, c0.model, scan)
            extra = [d for _, d in lin if d != c0.model.delay][:delays_per_order]
            for d in extra:
                run(n, m, d, [c0.model.poles], False, 1)
    cands = rank_candidates(cands)
    summary = {
        'delay_screen': [{'delay': r['delay'], 'rss': r['rss']} for r in arx['delays'][:10]],
        'order_screen': [{'n': r['n'], 'delay': r['delay'], 'bic': r['bic'],
                          'poles_d2c': complex_list(r['poles_d2c'])} for r in arx['orders'][:10]],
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
        raise AnalysisError('not enough input/output samples')
    t_origin = float(ty[0])
    tv, ty = tv - t_origin, ty - t_origin          # relative seconds: no epoch round-off
    if dt is None:
        dt = float(np.median(np.diff(ty)))
        dt = round(dt, 4) if dt > 1e-3 else dt
    lo = max(0.0, tv[0]) if start is None else float(start)
    hi = ty[-1] if end is None else min(ty[-1], float(end))
    if hi - lo < 20 * dt:
        raise AnalysisError(f'interval too short: [{lo:.3f}, {hi:.3f}] s')
    t = lo + dt * np.arange(int(np.floor((hi - lo) / dt + 1e-6)) + 1)
    yy = np.interp(t, ty, y)
    idx = np.searchsorted(tv, t + 1e-3 * dt, side='right') - 1   # the input sample held at t
    vv = v[np.clip(idx, 0, len(v) - 1)]
    return t, vv, yy, dt, t_origin


def unwrap_heading_deg(v, y, unwrap_input: bool = True):
    """Yaw identification data without the +-180 deg cut [deg].

    The output (and, for a reference input, the input) is unwrapped, then the output is moved by
    a whole number of turns so that it starts within 180 deg of the input: a heading that starts
    near +-180 deg would otherwise give offsets ``v0``, ``y0`` a turn apart.
    """
    y = np.degrees(np.unwrap(np.radians(np.asarray(y, float))))
    v = np.asarray(v, float)
    if unwrap_input:
        v = np.degrees(np.unwrap(np.radians(v)))
        if np.isfinite(v).any() and np.isfinite(y).any():
            y_start, v_start = y[np.isfinite(y)][0], v[np.isfinite(v)][0]
            y = y - 360.0 * np.round((y_start - v_start) / 360.0)
    return v, y


_LEGACY = {
    ('pitch', 'reference'): ('Target_pitch', 'LRS_pitch'),
    ('pitch', 'command'): ('Pitch_offset', 'LRS_pitch'),
    ('yaw', 'reference'): ('Target_roll', 'yaw_6'),
    ('yaw', 'command'): ('Roll_offset', 'yaw_6'),
}


def _unwrap_on_times(tv, v, ty, y, unwrap_input):
    """:func:`unwrap_heading_deg` for input and output on their own time bases (finite samples)."""
    tv, v, ty, y = (np.asarray(a, float).copy() for a in (tv, v, ty, y))
    ok_v, ok_y = np.isfinite(v) & np.isfinite(tv), np.isfinite(y) & np.isfinite(ty)
    ov, oy = np.argsort(tv[ok_v], kind='stable'), np.argsort(ty[ok_y], kind='stable')
    vv, yy = v[ok_v][ov], y[ok_y][oy]
    if len(vv) == 0 or len(yy) == 0:
        return v, y
    vv, yy = unwrap_heading_deg(vv, yy, unwrap_input)
    v_idx, y_idx = np.nonzero(ok_v)[0][ov], np.nonzero(ok_y)[0][oy]
    v[v_idx], y[y_idx] = vv, yy
    return v, y


def _load_csv(log: LegacyLog, axis, input_kind, start, end):
    vin, yout = _LEGACY[(axis, input_kind)]
    tv, v = log.signal(vin)
    ty, y = log.signal(yout)
    notes = [f'legacy CSV: input {vin}, output {yout} (degrees, as logged)']
    if axis == 'yaw':
        v, y = _unwrap_on_times(tv, v, ty, y, input_kind == 'reference')
        same_turn = ' with the reference, on the same turn' if input_kind == 'reference' else ''
        notes.append('yaw output unwrapped' + same_turn)
    t, vv, yy, dt, t0 = _resample(tv, v, ty, y, start, end)
    return IOData(t=t, v=vv, y=yy, dt=dt, input_name=vin, output_name=yout, source=str(log.path),
                  t_origin=t0, notes=notes)


def _first_series(log: FlightLog, options):
    """(topic, field, t, x) of the first (role, field) of ``options`` whose topic has messages."""
    for role, fld in options:
        topic, rows = log.pick(role)
        if topic is None:
            continue
        try:
            _, t, x = log.series(topic, fld)
        except AnalysisError:
            continue
        return topic, fld, t, x
    wanted = ', '.join(f'{topic}.{fld}' for role, fld in options for topic in ROLES[role])
    raise AnalysisError(f'{log.path}: none of the topics/fields {wanted} in the bag '
                        f'(has: {log.describe_topics()})')


# (role, field) options per axis, in order of preference; roles -> topics: flightlog.ROLES
_BAG_SIGNALS = {
    'pitch': {'output': [('attitude', 'pitch_slow')],
              'reference': [('setpoint', 'pitch'), ('status', 'pitch_reference')],
              'command': [('status', 'pitch_command'), ('modulation', 'delta_s')]},
    'yaw': {'output': [('attitude', 'yaw')],
            'reference': [('setpoint', 'yaw'), ('status', 'yaw_reference')],
            'command': [('status', 'yaw_command'), ('modulation', 'delta_d')]},
}


def _load_bag(log: FlightLog, axis, input_kind, start, end):
    signals = _BAG_SIGNALS[axis]
    otopic, ofield, ty, y = _first_series(log, signals['output'])
    itopic, ifield, tv, v = _first_series(log, signals[input_kind])
    notes = []
    units_in = 'deg'
    star = False
    if input_kind == 'command':
        _, _, ch = log.series(itopic, 'channel')
        star = bool(len(ch) and np.median(ch) == 1)       # Modulation.CHANNEL_STAR
        if star and itopic != 'control/status':
            ifield = 'a_s' if axis == 'pitch' else 'a_d'
            _, tv, v = log.series(itopic, ifield)
    if star:
        units_in = '-'
        notes.append(f'STAR channel: command {ifield} (A) is dimensionless, not converted')
    else:
        v = np.degrees(v)
    if axis == 'yaw':
        if otopic in ROLES['attitude']:
            # the heading (twist about the world vertical), not the Euler yaw: docs in
            # airpulse_estimator.heading
            try:
                _, _, roll = log.series(otopic, 'roll')
                _, _, pitch = log.series(otopic, 'pitch')
                y = heading_from_euler(roll, pitch, y)
                ofield = 'heading'
                notes.append(f'yaw output: the heading of {otopic} (twist about the world vertical)')
            except AnalysisError:
                pass
        v, y = _unwrap_on_times(tv, v, ty, np.degrees(y),
                                units_in == 'deg' and input_kind == 'reference')
        notes.append('yaw unwrapped')
    else:
        y = np.degrees(y)
    t, vv, yy, dt, t0 = _resample(tv, v, ty, y, start, end)
    return IOData(t=t, v=vv, y=yy, dt=dt, input_name=f'{itopic}.{ifield}', output_name=f'{otopic}.{ofield}',
                  source=str(log.path), units_in=units_in, t_origin=t0, notes=notes)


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
        raise AnalysisError(f"axis must be 'pitch' or 'yaw', not {axis!r}")
    if input_kind not in ('reference', 'command'):
        raise AnalysisError(f"input must be 'reference' or 'command', not {input_kind!r}")
    log = open_log(path, ('attitude', 'setpoint', 'status', 'modulation'))
    if isinstance(log, LegacyLog):
        return _load_csv(log, axis, input_kind, start, end)
    return _load_bag(log, axis, input_kind, start, end)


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
    # bad input (AnalysisError, OSError) ends in one line at the `airpulse` dispatcher (flight/cli.py)
    try:
        data = load_io(args.bag, args.axis, args.input, args.start, args.end)
    except KeyError as exc:  # a legacy log without the signal (legacy_log names it)
        raise AnalysisError(str(exc).strip('"')) from None
    max_delay = int(round(args.max_delay / data.dt))
    print(f'{data.source}: {data.input_name} -> {data.output_name}, {len(data.t)} samples at '
          f'{1 / data.dt:.1f} Hz, interval [{data.t[0]:.2f}, {data.t[-1]:.2f}] s')
    for note in data.notes:
        print(f'  note: {note}')
    try:
        result = identify(data.v, data.y, data.dt, orders=args.orders, max_delay=max_delay,
                          delays_per_order=args.delays_per_order, n_refine=args.starts, f_scale=args.f_scale)
    except AnalysisError as exc:  # the data's problem: name the file it came from
        raise AnalysisError(f'{args.bag}: {exc}') from None
    u = data.units_out
    model_name = 'T' if args.input == 'reference' else 'G_u'
    print(f'\n{"rank":<5}{"order":<16}{"delay":>10}{"fit %":>8}{"RMSE " + u:>11}{"BIC":>10}  '
          f'{"zeros":<26}{"poles":<34}stable')
    for i, c in enumerate(result.candidates[: 1 + args.runners_up]):
        m = c.model
        print(f'{i + 1:<5}{f"{m.n} poles/{m.m} zeros":<16}{f"{m.delay} ({m.delay_s:.2f}s)":>10}'
              f'{c.fit_pct:>8.2f}{c.rmse:>11.3f}{c.bic:>10.1f}  {format_roots(m.zeros):<26}'
              f'{format_roots(m.poles):<34}{"yes" if m.stable else "NO"}')
    b = result.best
    print(f'\nchosen {model_name}_{args.axis}(s) = {b.model.tf_string()} · e^(-{b.model.delay_s:.3f} s)')
    print(f'  Fit {b.fit_pct:.2f} %, RMSE {b.rmse:.3f} {u}, '
          f'{"asymptotically stable (all poles Re < 0)" if b.model.stable else "NOT stable"}; '
          f'v0 {b.model.v0:.3g}, y0 {b.model.y0:.3g}')
    for note in b.model.diagnostics():
        print(f'  note: {note}')
    bu = result.best_unstable
    if bu is not None and bu is not b:
        print(f'  best unstable candidate (not chosen: the paper keeps stable models): '
              f'{bu.model.n} poles/{bu.model.m} zeros, delay {bu.model.delay_s:.2f} s, '
              f'fit {bu.fit_pct:.2f} %, BIC {bu.bic:.1f}, poles {format_roots(bu.model.poles)}')
    elif bu is b:
        print('  note: no stable candidate; the chosen model is unstable')
    if args.json:
        doc = {
            'source': data.source, 'axis': args.axis, 'input': args.input, 'model': model_name,
            'input_signal': data.input_name, 'output_signal': data.output_name,
            'units': {'input': data.units_in, 'output': u, 'time': 's'},
            'interval_s': [float(data.t[0]), float(data.t[-1])], 'dt': data.dt, 'n_samples': len(data.t),
            'notes': data.notes, 'chosen': b.to_dict(u),
            'runners_up': [c.to_dict(u) for c in result.candidates[1:]], 'arx_prescreen': result.arx,
            'best_unstable': None if result.best_unstable is None else result.best_unstable.to_dict(u),
        }
        Path(args.json).write_text(json.dumps(doc, indent=2))
        print(f'wrote {args.json}')
    if args.plot:
        _plot(data, result, args.plot)
        print(f'wrote {args.plot}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
