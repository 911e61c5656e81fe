"""``airpulse calibrate LOG...``: fit the plant's uncertain parameters to real flights.

Closed-loop replay (paper Methods "Closed-loop system identification" for the Fit; Results
"Demonstration of undulatory free flight" for the body-motion numbers): each log's pitch
reference (:mod:`airpulse_bringup.flight.replay`) is flown by the in-process twin
(:mod:`airpulse_bringup.analysis.twin`: plant, IMU, estimator, control law and CPG, no ROS),
released at the log's hand-held pitch, on the trial's channel and gains (options). The named
parameters of :data:`~airpulse_bringup.analysis.twin.PARAMETERS` are fitted within their
physical bounds (``scipy.optimize.minimize``, bounded Powell in normalised coordinates) to

``J = 3 (1 - fit/100) + ((|a|_mean ratio - 1)/0.1)^2/4 + ((|a|_std ratio - 1)/0.1)^2/4
+ ((forward_mean_sim - forward_mean_real)/0.05 g)^2/4 + ((power ratio - 1)/0.05)^2/4``

on the FIT part of every log (the flight's first ``--split`` fraction): fit = the twin fit of
the slow pitch (RLS slow pitch; legacy ``LRS_pitch``), the paper's Fit definition; the body
terms are normalised by the issue's tolerances (10 %, 10 %, 0.05 g, 5 %). The rest of each
flight is HELD OUT and reported apart, before and after. The result is a params file (YAML):
each parameter's value, default, bounds and meaning, the logs, the fit before/after.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from airpulse_bringup.analysis.compare import G0, load_trace, twin_fit
from airpulse_bringup.analysis.errors import AnalysisError
from airpulse_bringup.analysis.twin import BY_NAME, fly
from airpulse_bringup.flight.replay import reference_from_log

__all__ = ['Trial', 'evaluate', 'calibrate', 'main']

# the plant's parameters (PlantParams: what the simulated board flies); the sensor's mounting
# and bias (imu_mount_pitch_deg, accel_bias_x) are fitted on request (--params), the twin only
DEFAULT_PARAMS = ('eff_pitch_offset', 'rot_damping_pitch', 'servo_tau', 'servo_rate_max', 'cg_offset_x',
                  'hinge_aero_coeff', 'imu_offset_x', 'imu_offset_z')
PITCH_WEIGHT = 3.0     # the slow-pitch fit against the four body-motion terms


@dataclass
class Trial:
    """One real flight to replay: its reference and the real signals on the twin's grid."""

    source: str
    times: np.ndarray
    levels: np.ndarray
    duration_s: float
    initial_pitch_deg: float
    t: np.ndarray
    slow_real_deg: np.ndarray
    acc_t: np.ndarray
    acc_real: np.ndarray
    power_t: np.ndarray
    power_real: np.ndarray

    @classmethod
    def load(cls, path) -> Trial:
        r = reference_from_log(path)
        real = load_trace(path)
        t = np.arange(0.0, r.duration_s, 0.01)
        return cls(str(path), np.asarray(r.step_times), np.radians(r.step_pitch_deg), r.duration_s,
                   r.initial_pitch_deg, t, np.degrees(np.interp(t, real.t_att, real.pitch_slow)),
                   real.t_acc, real.accel, real.t_power, real.power)

    def reference(self, t: float) -> float:
        return float(self.levels[int(np.searchsorted(self.times, t, 'right')) - 1])


def _part_stats(trial: Trial, flight, lo: float, hi: float) -> dict:
    m = (trial.t >= lo) & (trial.t < hi)
    n = min(len(trial.t), len(flight.t))
    m = m[:n]
    sim_slow = np.degrees(flight.pitch_slow[:n])[m]
    real_slow = trial.slow_real_deg[:n][m]
    ra = (trial.acc_t >= lo) & (trial.acc_t < hi)
    rp = (trial.power_t >= lo) & (trial.power_t < hi)
    sa = np.linalg.norm(flight.accel[:n][m], axis=1) / G0
    real_mag = np.linalg.norm(trial.acc_real[ra], axis=1) / G0
    return {
        'interval_s': [float(lo), float(hi)],
        'pitch_fit_pct': twin_fit(sim_slow, real_slow),
        'pitch_rmse_deg': float(np.sqrt(np.mean((sim_slow - real_slow) ** 2))),
        'accel_mean_g': [float(sa.mean()), float(real_mag.mean())],
        'accel_std_g': [float(sa.std()), float(real_mag.std())],
        'forward_mean_g': [float(flight.accel[:n][m][:, 0].mean() / G0),
                           float(trial.acc_real[ra][:, 0].mean() / G0)],
        'power_w': [float(flight.power[:n][m].mean()), float(trial.power_real[rp].mean())],
    }


def cost_of(s: dict) -> float:
    """The objective J of one part (module docstring)."""
    fit = s['pitch_fit_pct'] if math.isfinite(s['pitch_fit_pct']) else -100.0
    am, asd, fw, pw = s['accel_mean_g'], s['accel_std_g'], s['forward_mean_g'], s['power_w']
    body = (((am[0] / am[1] - 1.0) / 0.1) ** 2 + ((asd[0] / asd[1] - 1.0) / 0.1) ** 2
            + ((fw[0] - fw[1]) / 0.05) ** 2 + ((pw[0] / pw[1] - 1.0) / 0.05) ** 2)
    return PITCH_WEIGHT * (1.0 - fit / 100.0) + body / 4.0


def evaluate(trials: list[Trial], values: dict, split: float, channel: str, gains) -> dict:
    """Fly every trial with ``values``; the fit part's and held-out part's numbers per trial."""
    out = []
    for tr in trials:
        f = fly(tr.reference, tr.duration_s, channel=channel, gains=gains, values=values,
                initial_pitch_deg=tr.initial_pitch_deg)
        cut = split * tr.duration_s
        out.append({'log': tr.source, 'fit_part': _part_stats(tr, f, 0.0, cut),
                    'held_out': _part_stats(tr, f, cut, tr.duration_s + 1.0),
                    'whole': _part_stats(tr, f, 0.0, tr.duration_s + 1.0), '_flight': f})
    return {'trials': out, 'cost': float(sum(cost_of(t['fit_part']) for t in out))}


def calibrate(trials: list[Trial], names=DEFAULT_PARAMS, split: float = 0.6, channel: str = 'offset',
              gains=(0.6, 0.45, 0.05), max_evals: int = 150, progress=None) -> dict:
    """Bounded Powell over the normalised parameters ``names``; returns values and both evaluations."""
    from scipy.optimize import minimize

    specs = [BY_NAME[n] for n in names]
    x0 = np.array([(s.default(None) - s.low) / (s.high - s.low) for s in specs])
    x0 = np.clip(x0, 0.0, 1.0)

    def values_of(x):
        return {s.name: float(s.low + np.clip(v, 0.0, 1.0) * (s.high - s.low)) for s, v in zip(specs, x,
                                                                                              strict=True)}

    evals = [0]
    best = [math.inf, x0]

    def objective(x):
        evals[0] += 1
        j = evaluate(trials, values_of(x), split, channel, gains)['cost']
        if j < best[0]:
            best[0], best[1] = j, np.array(x)
        if progress:
            progress(evals[0], j, best[0])
        return j

    before = evaluate(trials, {}, split, channel, gains)
    minimize(objective, x0, method='Powell', bounds=[(0.0, 1.0)] * len(specs),
             options={'maxfev': int(max_evals), 'xtol': 1e-3, 'ftol': 1e-4})
    values = values_of(best[1])
    after = evaluate(trials, values, split, channel, gains)
    return {'values': values, 'before': before, 'after': after, 'evaluations': evals[0]}


def _strip(ev: dict) -> dict:
    return {'cost': ev['cost'], 'trials': [{k: v for k, v in t.items() if not k.startswith('_')}
                                           for t in ev['trials']]}


def params_document(result: dict, logs, channel, gains, split) -> dict:
    doc = {'source_logs': [str(p) for p in logs], 'channel': channel, 'gains': list(gains),
           'split': split, 'evaluations': result['evaluations'], 'parameters': {}}
    for name, v in result['values'].items():
        s = BY_NAME[name]
        doc['parameters'][name] = {'value': v, 'default': s.default(None), 'bounds': [s.low, s.high],
                                   'meaning': s.meaning}
    doc['before'], doc['after'] = _strip(result['before']), _strip(result['after'])
    return doc


def _line(tag: str, s: dict) -> str:
    am, asd, fw, pw = s['accel_mean_g'], s['accel_std_g'], s['forward_mean_g'], s['power_w']
    return (f'    {tag:<9} fit {s["pitch_fit_pct"]:7.2f} %  RMSE {s["pitch_rmse_deg"]:5.2f} deg  '
            f'|a| {am[0]:.2f}+-{asd[0]:.2f} g (real {am[1]:.2f}+-{asd[1]:.2f})  '
            f'fwd {fw[0]:+.2f} g (real {fw[1]:+.2f})  power {pw[0]:.2f} W (real {pw[1]:.2f})')


def format_result(doc: dict) -> str:
    lines = ['parameters (value; default; bounds):']
    for name, p in doc['parameters'].items():
        lo, hi = p['bounds']
        lines.append(f'  {name:<20}{p["value"]:>12.5g}  {p["default"]:>10.5g}  [{lo:g}, {hi:g}]')
    for stage in ('before', 'after'):
        lines.append(f'{stage} (J on the fit part = {doc[stage]["cost"]:.3f}):')
        for t in doc[stage]['trials']:
            lines.append(f'  {t["log"]}')
            lines.append(_line('fit part', t['fit_part']))
            lines.append(_line('held out', t['held_out']))
    return '\n'.join(lines)


def _parse_gains(text: str):
    parts = [float(v) for v in text.split(',')]
    if len(parts) != 3 or not all(math.isfinite(v) and v >= 0 for v in parts):
        raise argparse.ArgumentTypeError(f'gains {text!r}: expected KP,KI,KD (three numbers >= 0)')
    return tuple(parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='airpulse calibrate',
                                 description="Fit the plant's uncertain parameters to real flights by "
                                             'closed-loop replay (the in-process twin).')
    ap.add_argument('logs', nargs='+', help='real flights (legacy CSV or bag)')
    ap.add_argument('--channel', choices=('offset', 'star'), default='offset', help='the trials\' channel')
    ap.add_argument('--gains', type=_parse_gains, default=(0.6, 0.55, 0.05),
                    help='the trials\' pitch PID KP,KI,KD (default 0.6,0.55,0.05: pitch_offset_trial2)')
    ap.add_argument('--params', default=','.join(DEFAULT_PARAMS),
                    help=f'parameters to fit, comma separated (known: {", ".join(BY_NAME)})')
    ap.add_argument('--split', type=float, default=0.6, help='fit part = this fraction of each flight (0.6)')
    ap.add_argument('--max-evals', type=int, default=150, help='objective evaluations (150)')
    ap.add_argument('-o', '--output', default='calibrated_plant.yaml', help='params file to write (YAML)')
    ap.add_argument('--json', default=None, help='also write the result as JSON')
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.params.split(',') if n.strip()]
    unknown = [n for n in names if n not in BY_NAME]
    if unknown or not names:
        print(f'airpulse calibrate: --params: unknown {", ".join(unknown) or "(none given)"}; '
              f'known: {", ".join(BY_NAME)}', file=sys.stderr)
        return 2
    if not 0.2 <= args.split <= 0.9:
        print(f'airpulse calibrate: --split {args.split}: must lie in [0.2, 0.9]', file=sys.stderr)
        return 2
    try:
        trials = [Trial.load(p) for p in args.logs]
    except AnalysisError as exc:
        print(f'airpulse calibrate: {exc}', file=sys.stderr)
        return 2
    t0 = time.monotonic()

    def progress(k, j, best):
        if k % 10 == 0:
            elapsed = time.monotonic() - t0
            print(f'  {k} evaluations, J {j:.3f} (best {best:.3f}), {elapsed:.0f} s', flush=True)

    result = calibrate(trials, names, args.split, args.channel, args.gains, args.max_evals, progress)
    doc = params_document(result, args.logs, args.channel, args.gains, args.split)
    print(format_result(doc))
    import yaml

    Path(args.output).write_text(yaml.safe_dump(doc, sort_keys=False))
    print(f'wrote {args.output}')
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2))
        print(f'wrote {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
