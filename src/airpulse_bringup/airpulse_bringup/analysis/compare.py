"""``airpulse compare SIM REAL``: how well a simulated flight predicts a real one (the twin fit).

Both flights are read by :mod:`~airpulse_bringup.analysis.flightlog` (a bag of ours, or a legacy
ground-station CSV) into one :class:`FlightTrace` and aligned at their flight START: the first
armed ``control/status`` of a bag (the controller's profile time 0), the first servo pulse away
from the parked 1400/1600 us of a legacy log (the authors' controller started its reference
with the flapping). A replayed flight (``airpulse sim --reference-from REAL``) starts its copy
of the reference there, so the two references coincide after alignment.

Reported, over the common interval on a 100 Hz grid (paper Results "Demonstration of undulatory
free flight", Fig. 5; Methods "Closed-loop system identification"):

- **twin fit** of the slow pitch (the controller's feedback: RLS slow pitch; legacy
  ``LRS_pitch``) and of the heading change from the start, the paper's Fit definition
  ``100 (1 - ||y_sim - y_real|| / ||y_real - mean(y_real)||)`` [%], and their RMSE [deg];
- **body motion**: phase-averaged waveforms of the raw body pitch and the body forward/up
  specific force over the wingbeat (Fig. 5B-C; cycles from the left servo command crossing its
  running mean downward, :func:`~airpulse_bringup.analysis.phase_average.cycle_starts_from_servo`),
  with mean and std of the acceleration magnitude and of the forward specific force [g];
- **power**: mean servo power [W] (legacy: (adc + vol)/1000 * 8.2 V);
- **closed-loop models**: ``airpulse identify`` (reference -> slow pitch, same interval and
  candidate orders) of both flights, side by side with the paper's Table
  "Closed-loop OE identification" row of the channel.

The heading of a bag is the twist of the attitude about the world vertical
(:mod:`airpulse_estimator.heading`); of a legacy log the same function of the board's 6-axis
Euler angles under the mounting of :mod:`~airpulse_bringup.analysis.legacy_log` (roll =
-``pitch_6``, pitch = ``roll_6``, yaw = ``yaw_6``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from airpulse_bringup.analysis.errors import AnalysisError
from airpulse_bringup.analysis.flightlog import FlightLog, open_log, stamp_s, times_s
from airpulse_bringup.analysis.legacy_log import PARKED_US, LegacyLog
from airpulse_estimator.heading import heading_from_euler

__all__ = ['PAPER_TABLE', 'FlightTrace', 'compare', 'load_trace', 'main', 'twin_fit']

G0 = 9.80665
RAIL_V = 8.2
GRID_DT = 0.01
US_PER_RAD = 896.0

#: The paper's Table "Closed-loop OE identification" (pitch rows; reference -> estimated attitude).
PAPER_TABLE = {
    'offset': {'order': '3 poles / 2 zeros', 'fit_pct': 55.77, 'rmse_deg': 3.398,
               'zeros': [-3.605, -0.0861], 'poles': [-30.00, -2.244, -0.0768]},
    'star': {'order': '3 poles / 2 zeros', 'fit_pct': 65.58, 'rmse_deg': 1.974,
             'zeros': [-2.556, 14.75], 'poles': [-1.78, [-0.2153, 6.529], [-0.2153, -6.529]]},
}


def twin_fit(y_sim, y_real) -> float:
    """``100 (1 - ||y_sim - y_real|| / ||y_real - mean(y_real)||)`` [%] (the paper's Fit)."""
    y_sim, y_real = np.asarray(y_sim, float), np.asarray(y_real, float)
    den = float(np.linalg.norm(y_real - y_real.mean()))
    if den == 0.0:
        return float('nan')
    return 100.0 * (1.0 - float(np.linalg.norm(y_sim - y_real)) / den)


@dataclass
class FlightTrace:
    """One flight's signals, times in seconds from its flight start."""

    source: str
    kind: str                              # 'bag' | 'legacy'
    duration_s: float
    t_att: np.ndarray
    pitch: np.ndarray                      # raw body pitch [rad]
    pitch_slow: np.ndarray                 # RLS slow pitch [rad]
    heading: np.ndarray                    # unwrapped, relative to its value at the start [rad]
    t_ref: np.ndarray
    pitch_ref: np.ndarray                  # [rad]
    t_acc: np.ndarray
    accel: np.ndarray                      # body FLU specific force [m/s^2] (N, 3)
    t_servo: np.ndarray
    servo_left: np.ndarray                 # left stroke command [rad], up positive
    t_power: np.ndarray
    power: np.ndarray                      # [W]
    channel: str | None = None
    notes: list[str] = field(default_factory=list)


def _relative_heading(t, heading):
    h = np.unwrap(heading)
    i = int(np.searchsorted(t, 0.0))
    return h - h[min(i, len(h) - 1)]


def _legacy_trace(log: LegacyLog) -> FlightTrace:
    t0, t_end = log.flapping_interval()
    t1, p1 = log.signal('pwm1')
    tp, pitch = log.body_pitch_rad()
    tr, roll = log.body_roll_rad()
    ty, yaw = log.signal('yaw_6')
    ts, slow = log.rls_pitch_rad()
    heading = heading_from_euler(np.interp(tp, tr, roll), pitch, np.interp(tp, ty, np.radians(yaw)))
    tref, ref = log.signal('Target_pitch')
    ta, acc = log.body_accel_mps2()
    ti, i_left = log.signal('adc')
    tv, i_right = log.signal('vol')
    power = (i_left + np.interp(ti, tv, i_right)) / 1000.0 * RAIL_V
    slow_t = np.interp(tp, ts, slow)
    return FlightTrace(str(log.path), 'legacy', t_end - t0, tp - t0, pitch, slow_t,
                       _relative_heading(tp - t0, heading), tref - t0, np.radians(ref), ta - t0, acc,
                       t1 - t0, (p1 - PARKED_US[0]) / US_PER_RAD, ti - t0, power, 'offset',
                       ['legacy log: flight = flapping interval; pitch roll_6, slow LRS_pitch, '
                        'heading of (-pitch_6, roll_6, yaw_6), power (adc + vol) * 8.2 V'])


def _bag_trace(log: FlightLog) -> FlightTrace:
    _, status = log.pick('status')
    armed = [(stamp_s(m.header.stamp), m) for _, m in status if m.armed]
    if not armed:
        raise AnalysisError(f'{log.path}: no armed control/status: no flight to compare')
    t0, t_end = armed[0][0], armed[-1][0]
    _, att = log.pick('attitude')
    if not att:
        raise AnalysisError(f'{log.path}: no attitude estimate')
    ta = times_s(att) - t0
    pitch = np.array([m.pitch for _, m in att])
    roll = np.array([m.roll for _, m in att])
    yaw = np.array([m.yaw for _, m in att])
    slow = np.array([m.pitch_slow for _, m in att])
    heading = _relative_heading(ta, heading_from_euler(roll, pitch, yaw))
    tref = np.array([a for a, _ in armed]) - t0
    ref = np.array([m.pitch_reference for _, m in armed])
    _, imu = log.pick('imu')
    t_acc = times_s(imu) - t0 if imu else np.zeros(0)
    acc = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z]
                    for _, m in imu]) if imu else np.zeros((0, 3))
    _, servo = log.pick('servo')
    t_servo = times_s(servo) - t0 if servo else np.zeros(0)
    left = np.array([float(m.angle[0]) if len(m.angle) else math.nan for _, m in servo]) if servo \
        else np.zeros(0)
    _, pw = log.pick('power')
    t_pw = times_s(pw) - t0 if pw else np.zeros(0)
    power = np.array([m.power for _, m in pw]) if pw else np.zeros(0)
    _, mod = log.pick('modulation')
    channel = None
    if mod:
        channel = 'star' if np.mean([m.channel for _, m in mod]) > 0.5 else 'offset'
    return FlightTrace(str(log.path), 'bag', t_end - t0, ta, pitch, slow, heading, tref, ref, t_acc, acc,
                       t_servo, left, t_pw, power, channel,
                       ['bag: flight = armed control/status; heading = twist about the world vertical'])


def load_trace(path: str | Path) -> FlightTrace:
    """A flight's :class:`FlightTrace` from a bag or a legacy CSV."""
    log = open_log(path, ('attitude', 'status', 'modulation', 'servo', 'power', 'imu'))
    try:
        return _legacy_trace(log) if isinstance(log, LegacyLog) else _bag_trace(log)
    except KeyError as exc:
        raise AnalysisError(str(exc.args[0]) if exc.args else str(exc)) from None


def _in(t, lo, hi):
    return (t >= lo) & (t <= hi)


def body_motion(tr: FlightTrace, lo: float, hi: float) -> dict:
    """Acceleration and forward specific force statistics [g], power [W], phase-averaged waveforms."""
    from airpulse_bringup.analysis.phase_average import cycle_starts_from_servo, phase_average

    out: dict = {}
    m = _in(tr.t_acc, lo, hi)
    if m.any():
        a = tr.accel[m] / G0
        mag = np.linalg.norm(a, axis=1)
        out.update({'accel_mean_g': float(mag.mean()), 'accel_std_g': float(mag.std()),
                    'forward_mean_g': float(a[:, 0].mean()), 'forward_std_g': float(a[:, 0].std()),
                    'up_mean_g': float(a[:, 2].mean()), 'up_std_g': float(a[:, 2].std())})
    p = _in(tr.t_power, lo, hi)
    out['power_w'] = float(np.mean(tr.power[p])) if p.any() else None
    s = _in(tr.t_servo, lo, hi) & np.isfinite(tr.servo_left)
    waves = {}
    if s.sum() > 20:
        starts = cycle_starts_from_servo(tr.t_servo[s], tr.servo_left[s])
        for name, t, x in (('pitch_deg', tr.t_att, np.degrees(tr.pitch)),
                           ('forward_g', tr.t_acc, tr.accel[:, 0] / G0 if len(tr.accel) else np.zeros(0)),
                           ('up_g', tr.t_acc, tr.accel[:, 2] / G0 if len(tr.accel) else np.zeros(0))):
            k = _in(t, lo, hi)
            try:
                pa = phase_average(t[k], x[k], starts, cycles=None, n_points=50)
            except ValueError:
                continue
            waves[name] = {'tau': pa.tau.tolist(), 'waveform': pa.waveform.tolist(),
                           'temporal_mean': pa.temporal_mean, 'phase_std': pa.phase_std,
                           'cycles': int(len(pa.used))}
        if len(starts) > 2:
            out['wingbeat_hz'] = float(1.0 / np.median(np.diff(starts)))
    out['waveforms'] = waves
    return out


def _identify(path: str, lo: float, hi: float, t_shift: float, orders) -> dict | None:
    """``airpulse identify`` (reference -> slow pitch) over [lo, hi] s of flight time."""
    from airpulse_bringup.analysis import identify as ident

    try:
        start, end = lo + t_shift, hi + t_shift
        data = ident.load_io(path, 'pitch', 'reference', start, end)
        res = ident.identify(data.v, data.y, data.dt, orders=orders, max_delay=30, delays_per_order=1)
    except (ValueError, AnalysisError, KeyError, OSError) as exc:
        return {'error': str(exc)}
    b = res.best
    doc = b.to_dict('deg')
    slow = [p for p in b.model.poles if p.real < 0]
    doc['dominant_pole'] = float(max(slow, key=lambda p: p.real).real) if slow else None
    return {k: doc[k] for k in ('order', 'fit_pct', 'rmse_deg', 'zeros', 'poles', 'delay_s', 'stable',
                                'dominant_pole')}


def _flight_offset(path: str, tr: FlightTrace) -> float:
    """Seconds from identify's time origin (first output sample) to the flight start."""
    return float(-tr.t_att[0])


def compare(sim_path, real_path, identify_orders=((3, 2),), with_identify: bool = True) -> dict:
    """The comparison of a simulated and a real flight (see the module docstring)."""
    sim, real = load_trace(sim_path), load_trace(real_path)
    hi = min(sim.duration_s, real.duration_s)
    if hi < 2.0:
        raise AnalysisError(f'the flights overlap only {hi:.2f} s after their starts')
    grid = np.arange(0.0, hi, GRID_DT)

    def on(tr, x):
        return np.interp(grid, tr.t_att, x)

    doc: dict = {'sim': sim.source, 'real': real.source, 'interval_s': [0.0, float(grid[-1])],
                 'alignment': 'flight start (armed controller / first flapping pulse) = 0 s',
                 'channel': sim.channel or real.channel, 'notes': sim.notes + real.notes}
    ps, pr = np.degrees(on(sim, sim.pitch_slow)), np.degrees(on(real, real.pitch_slow))
    ys, yr = np.degrees(on(sim, sim.heading)), np.degrees(on(real, real.heading))
    ref_s, ref_r = np.interp(grid, sim.t_ref, sim.pitch_ref), np.interp(grid, real.t_ref, real.pitch_ref)
    doc.update({
        'pitch_fit_pct': twin_fit(ps, pr), 'pitch_rmse_deg': float(np.sqrt(np.mean((ps - pr) ** 2))),
        'pitch_mean_deg': {'sim': float(ps.mean()), 'real': float(pr.mean())},
        'yaw_fit_pct': twin_fit(ys, yr), 'yaw_rmse_deg': float(np.sqrt(np.mean((ys - yr) ** 2))),
        'reference_rmse_deg': float(np.degrees(np.sqrt(np.mean((ref_s - ref_r) ** 2)))),
    })
    bs, br = body_motion(sim, 0.0, hi), body_motion(real, 0.0, hi)
    doc['body'] = {'sim': bs, 'real': br}
    for key in ('accel_mean_g', 'accel_std_g', 'forward_mean_g', 'power_w'):
        if bs.get(key) is not None and br.get(key) is not None:
            doc[f'{key}_sim'], doc[f'{key}_real'] = bs[key], br[key]
    if bs.get('power_w') and br.get('power_w'):
        doc['power_error_pct'] = 100.0 * (bs['power_w'] / br['power_w'] - 1.0)
    if with_identify:
        doc['identified'] = {
            'sim': _identify(sim.source, 0.0, hi, _flight_offset(sim.source, sim), identify_orders),
            'real': _identify(real.source, 0.0, hi, _flight_offset(real.source, real), identify_orders),
            'paper': PAPER_TABLE.get(doc['channel'] or 'offset'),
        }
        ds, dr = (doc['identified'][k] and doc['identified'][k].get('dominant_pole') for k in ('sim', 'real'))
        if ds and dr:
            doc['dominant_pole_ratio'] = float(ds / dr)
    doc['_series'] = {'t': grid, 'pitch_sim': ps, 'pitch_real': pr, 'yaw_sim': ys, 'yaw_real': yr,
                      'ref_real': np.degrees(np.interp(grid, real.t_ref, real.pitch_ref))}
    return doc


def _plot(doc: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    s = doc['_series']
    fig, axes = plt.subplots(2, 2, figsize=(12, 7))
    ax = axes[0, 0]
    ax.plot(s['t'], s['ref_real'], 'k--', lw=1, label='reference (real)')
    ax.plot(s['t'], s['pitch_real'], 'C0', lw=1.3, label='real slow pitch')
    ax.plot(s['t'], s['pitch_sim'], 'C3', lw=1.3, label='sim slow pitch')
    ax.set_title(f'slow pitch: twin fit {doc["pitch_fit_pct"]:.1f} %, RMSE {doc["pitch_rmse_deg"]:.2f} deg',
                 fontsize=9)
    ax.set_ylabel('deg (+ nose down)')
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    ax.plot(s['t'], s['yaw_real'], 'C0', label='real')
    ax.plot(s['t'], s['yaw_sim'], 'C3', label='sim')
    ax.set_title(f'heading change: fit {doc["yaw_fit_pct"]:.1f} %, RMSE {doc["yaw_rmse_deg"]:.2f} deg',
                 fontsize=9)
    ax.legend(fontsize=8)
    for ax, key, label in ((axes[1, 0], 'pitch_deg', 'phase-averaged body pitch [deg]'),
                           (axes[1, 1], 'forward_g', 'phase-averaged forward specific force [g]')):
        for who, color in (('real', 'C0'), ('sim', 'C3')):
            w = doc['body'][who]['waveforms'].get(key)
            if w:
                ax.plot(w['tau'], w['waveform'], color, label=f'{who} ({w["cycles"]} cycles)')
        ax.set_xlabel('wingbeat phase tau (0 = mid-downstroke)')
        ax.set_title(label, fontsize=9)
        ax.legend(fontsize=8)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    for ax in axes[0]:
        ax.set_xlabel('time from the flight start [s]')
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def _fmt(v, f='.2f'):
    return '-' if v is None else format(v, f)


def format_comparison(doc: dict) -> str:
    b = doc['body']
    lines = [f'sim  {doc["sim"]}', f'real {doc["real"]}',
             f'aligned at the flight start; common interval {doc["interval_s"][1]:.1f} s',
             f'  slow pitch   twin fit {doc["pitch_fit_pct"]:7.2f} %   '
             f'RMSE {doc["pitch_rmse_deg"]:.2f} deg   '
             f'mean sim {doc["pitch_mean_deg"]["sim"]:.1f} / real {doc["pitch_mean_deg"]["real"]:.1f} deg',
             f'  heading      twin fit {doc["yaw_fit_pct"]:7.2f} %   RMSE {doc["yaw_rmse_deg"]:.2f} deg',
             f'  {"":<24}{"sim":>10}{"real":>10}']
    for key, label in (('accel_mean_g', '|accel| mean [g]'), ('accel_std_g', '|accel| std [g]'),
                       ('forward_mean_g', 'forward mean [g]'), ('forward_std_g', 'forward std [g]'),
                       ('power_w', 'power [W]'), ('wingbeat_hz', 'wingbeat [Hz]')):
        lines.append(f'  {label:<24}{_fmt(b["sim"].get(key)):>10}{_fmt(b["real"].get(key)):>10}')
    ident = doc.get('identified')
    if ident:
        lines.append('  identified closed loop (reference -> slow pitch):')
        for who in ('sim', 'real', 'paper'):
            m = ident[who]
            if not m or 'error' in m:
                lines.append(f'    {who:<6}{(m or {}).get("error", "-")}')
                continue
            lines.append(f'    {who:<6}{m["order"]:<18} fit {m["fit_pct"]:.2f} %  poles {m["poles"]}  '
                         f'zeros {m["zeros"]}' + ('' if who == 'paper' else f'  stable {m["stable"]}'))
    return '\n'.join(lines)


def _jsonable(doc: dict) -> dict:
    return {k: v for k, v in doc.items() if not k.startswith('_')}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='airpulse compare',
                                 description='Compare a simulated flight with a real one (the twin fit).')
    ap.add_argument('sim', help='the simulated flight (bag)')
    ap.add_argument('real', help='the real flight (legacy CSV or bag)')
    ap.add_argument('--json', default=None, help='write the numbers as JSON')
    ap.add_argument('--plot', default=None, help='write the comparison figure (PNG)')
    ap.add_argument('--no-identify', action='store_true', help='skip the closed-loop identification')
    args = ap.parse_args(argv)
    try:
        doc = compare(args.sim, args.real, with_identify=not args.no_identify)
    except AnalysisError as exc:
        print(f'airpulse compare: {exc}', file=sys.stderr)
        return 2
    print(format_comparison(doc))
    if args.json:
        Path(args.json).write_text(json.dumps(_jsonable(doc), indent=2))
        print(f'wrote {args.json}')
    if args.plot:
        _plot(doc, Path(args.plot))
        print(f'wrote {args.plot}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
