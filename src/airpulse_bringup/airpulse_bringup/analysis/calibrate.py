"""``airpulse calibrate LOG...``: fit the plant's uncertain parameters to real flights.

Closed-loop replay (paper Methods "Closed-loop system identification" for the Fit; Results
"Demonstration of undulatory free flight" for the body-motion numbers): each log's pitch
reference (:mod:`airpulse_bringup.flight.replay`) is flown by the in-process twin
(:mod:`airpulse_bringup.analysis.twin`: plant, IMU, estimator, control law and CPG, no ROS),
released at the log's hand-held pitch, on the trial's channel (option) and the board's own pitch
controller identified from the log's command (:func:`identify_onboard_pid`; or options). The named
parameters of :data:`~airpulse_bringup.analysis.twin.PARAMETERS` are fitted within their
physical bounds (``scipy.optimize.minimize``, bounded Powell in normalised coordinates) to

``J = 3 (1 - fit/100) + ((|a|_mean ratio - 1)/0.1)^2/4 + ((|a|_std ratio - 1)/0.1)^2/4
+ ((forward_mean_sim - forward_mean_real)/0.05 g)^2/4 + ((power ratio - 1)/0.05)^2/4``

on the FIT part of every log (the flight's first ``--split`` fraction; ``--hold-out first``: its
last, the held-out part then the flight's first 1 - split, a hold-then-step trial's hold): fit =
the twin fit of the slow pitch (RLS slow pitch; legacy ``LRS_pitch``), the paper's Fit definition; the body
terms are normalised by the issue's tolerances (10 %, 10 %, 0.05 g, 5 %); ``--terms`` keeps some
of them. On request (``--terms ...,waveform``) ``+ 3 (1 - waveform fit/100)``: the mean twin fit of
the phase-averaged pitch, forward and up specific force over the wingbeat (Fig. 5B-C, about their
own means), the part of the flight that a hold does identify: the wingbeat's phase and shape
(:func:`wingbeat_waveforms`; it pins ``servo_delay_s``, docs/twin.md). Each evaluation flies
``--seeds`` sensor-noise seeds and averages. The rest of each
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

__all__ = ['OnboardPid', 'Trial', 'calibrate', 'evaluate', 'fit_onboard_pid', 'identify_onboard_pid', 'main']

# the plant's parameters (PlantParams: what the simulated board flies); the sensor's mounting
# and bias (imu_mount_pitch_deg, accel_bias_x) are fitted on request (--params), the twin only
DEFAULT_PARAMS = ('eff_pitch_offset', 'rot_damping_pitch', 'servo_tau', 'servo_rate_max', 'cg_offset_x',
                  'hinge_aero_coeff', 'imu_offset_x', 'imu_offset_z')
PITCH_WEIGHT = 3.0     # the slow-pitch fit against the four body-motion terms
WAVEFORM_WEIGHT = 3.0  # the wingbeat waveforms' fit (term 'waveform', on request)


@dataclass
class OnboardPid:
    """The board's pitch PID as its logged command shows it (:func:`identify_onboard_pid`)."""

    kp: float
    ki: float
    kd: float
    integral_limit_deg: float     # |Ki int e| bound [deg of stroke offset]
    bias_deg: float               # constant command offset [deg]
    rms_deg: float                # residual of the logged command [deg]
    command_std_deg: float        # spread of the logged command [deg]
    named: dict                   # the same fit with the trial's named gains (file name): limit, rms
    command_limit_deg: float = 15.0   # |command| bound (the largest logged)
    stroke_per_command: float = 1.0   # stroke offset reaching the servos per degree of command

    @property
    def gains(self) -> tuple[float, float, float]:
        return (self.kp, self.ki, self.kd)

    def stack_controller(self) -> dict:
        """The same controller in our stack's terms, where nu reaches the stroke offset 1:1: gains,
        integral bound and output bound scaled by :attr:`stroke_per_command` (the loop is
        linear); ``pitch_*`` as the attitude_controller's parameters."""
        s = self.stroke_per_command
        return {'pitch_kp': round(s * self.kp, 4), 'pitch_ki': round(s * self.ki, 4),
                'pitch_kd': round(s * self.kd, 4),
                'pitch_integral_limit_deg': round(s * self.integral_limit_deg, 3),
                'delta_s_max_deg': round(s * self.command_limit_deg, 3)}


def _onboard_command(x, e, dt, limit_out):
    """Offset command [deg] of a PID on the error e [deg] (derivative on e), integral term clamped."""
    kp, ki, kd, lim, bias = x
    i_term = 0.0
    out = np.empty(len(e))
    prev = e[0]
    for k, ek in enumerate(e):
        i_term = min(lim, max(-lim, i_term + ki * ek * dt))
        out[k] = kp * ek + kd * (ek - prev) / dt + i_term + bias
        prev = ek
    return np.clip(out, -limit_out, limit_out)


def identify_onboard_pid(path, named_gains=(0.6, 0.55, 0.05), lead_s: float = 3.0) -> OnboardPid | None:
    """The real board's pitch controller from a legacy log's command (docs/twin.md).

    The authors' board logs its stroke-offset command (``Pitch_offset``) beside its reference
    (``Target_pitch``) and feedback (``LRS_pitch``), all in degrees, from before the flight
    (the controller runs while the robot is in the hand). The paper's PID (Eq.
    ``pid_virtual_modulation``) with the derivative on the error and the integral term clamped
    to +-L, ``u = clip(Kp e + Kd de/dt + clamp(Ki int e, L) + b, +-15 deg)``, is fitted to the
    command by least squares (``scipy.optimize.least_squares``) over the flight and the
    ``lead_s`` before it. None for a bag (our own controller's parameters are in the bag) or a
    log without the command.
    """
    from airpulse_bringup.analysis.flightlog import open_log
    from airpulse_bringup.analysis.legacy_log import LegacyLog

    log = open_log(path, ('status',))
    if not isinstance(log, LegacyLog) or 'Pitch_offset' not in log.names:
        return None
    return onboard_pid_of(log, reference_from_log(path), named_gains, lead_s)


def onboard_pid_of(log, ref, named_gains=(0.6, 0.55, 0.05), lead_s: float = 3.0) -> OnboardPid:
    """:func:`identify_onboard_pid` of an open legacy log and its replay reference."""
    tc, u = log.signal('Pitch_offset')
    tr, r = log.signal('Target_pitch')
    ts, y = log.signal('LRS_pitch')
    t = np.arange(ref.flight_start_s - lead_s, ref.flight_start_s + ref.duration_s, 0.01)
    pid = fit_onboard_pid(np.interp(t, tr, r) - np.interp(t, ts, y), np.interp(t, tc, u), 0.01, named_gains)
    pid.stroke_per_command = stroke_per_command(log, ref)
    return pid


def stroke_per_command(log, ref) -> float:
    """Degrees of symmetric stroke offset at the servos per degree of the logged ``Pitch_offset``.

    Per wingbeat (left pulse crossing its neutral downward, 0.2..0.45 s long) the mean stroke of
    both servos (the CPG's default calibration: neutral 1400/1600 us, 896 us/rad, mirrored) is
    regressed on the mean command. On the shipped trial: 0.62 (9.7 us per degree, not 15.6): the
    board scales its command before its rhythm generator, a loop gain our replay must copy.
    """
    from airpulse_cpg.servo import LEFT_DEFAULT, RIGHT_DEFAULT

    t1, p1 = log.signal('pwm1')
    t2, p2 = log.signal('pwm2')
    tc, u = log.signal('Pitch_offset')
    lo, hi = ref.flight_start_s + 0.5, ref.flight_start_s + ref.duration_s - 0.5
    left = np.array([LEFT_DEFAULT.pulse_to_angle(float(v)) for v in p1])
    right = np.interp(t1, t2, [RIGHT_DEFAULT.pulse_to_angle(float(v)) for v in p2])
    y = p1 - LEFT_DEFAULT.neutral_us
    k = np.flatnonzero((y[:-1] > 0) & (y[1:] <= 0) & (t1[:-1] > lo) & (t1[:-1] < hi))
    rows = [(np.degrees(0.5 * (left[a:b].mean() + right[a:b].mean())), np.interp(t1[a:b], tc, u).mean())
            for a, b in zip(k[:-1], k[1:], strict=True) if 0.2 < t1[b] - t1[a] < 0.45]
    if len(rows) < 5:
        return 1.0
    r = np.array(rows)
    if np.std(r[:, 1]) < 0.5:                        # a command too steady to show its scale
        return 1.0
    return float(np.polyfit(r[:, 1], r[:, 0], 1)[0])


def fit_onboard_pid(e, u, dt: float, named_gains=(0.6, 0.55, 0.05)) -> OnboardPid:
    """Least-squares fit of :func:`identify_onboard_pid`'s controller to the error ``e`` and
    command ``u`` [deg] on a grid of ``dt``; also the integral bound and bias with ``named_gains``."""
    from scipy.optimize import least_squares

    e, u = np.asarray(e, float), np.asarray(u, float)
    limit_out = float(np.max(np.abs(u)))

    def fit(x0, lo, hi, fixed=()):
        def res(x):
            return _onboard_command(list(fixed) + list(x), e, dt, limit_out) - u
        r = least_squares(res, x0, bounds=(lo, hi))
        return r.x, float(np.sqrt(np.mean(r.fun ** 2)))

    x, rms = fit([0.6, 0.45, 0.05, 2.0, 0.0], [0, 0, 0, 0.01, -10], [3, 3, 0.5, 15, 10])
    xn, rms_n = fit([2.0, 0.0], [0.01, -10], [15, 10], fixed=named_gains)
    return OnboardPid(*(float(v) for v in x), rms, float(np.std(u)),
                      {'gains': list(named_gains), 'integral_limit_deg': float(xn[0]),
                       'bias_deg': float(xn[1]), 'rms_deg': rms_n}, limit_out)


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
    servo_t: np.ndarray | None = None          # the real left stroke command [rad] (wingbeat clock)
    servo_real: np.ndarray | None = None
    pitch_t: np.ndarray | None = None          # the real Madgwick pitch [rad]
    pitch_real: np.ndarray | None = None

    @classmethod
    def load(cls, path) -> Trial:
        r = reference_from_log(path)
        real = load_trace(path)
        t = np.arange(0.0, r.duration_s, 0.01)
        return cls(str(path), np.asarray(r.step_times), np.radians(r.step_pitch_deg), r.duration_s,
                   r.initial_pitch_deg, t, np.degrees(np.interp(t, real.t_att, real.pitch_slow)),
                   real.t_acc, real.accel, real.t_power, real.power, real.t_servo, real.servo_left,
                   real.t_att, real.pitch)

    def reference(self, t: float) -> float:
        return float(self.levels[int(np.searchsorted(self.times, t, 'right')) - 1])


WAVEFORMS = ('pitch', 'forward', 'up')


def wingbeat_waveforms(t_servo, servo, t_att, pitch, t_acc, acc, lo: float, hi: float) -> dict | None:
    """Phase-averaged pitch [deg], forward and up specific force [g] over the wingbeats in
    [lo, hi) (Fig. 5B-C; the cycle from the left stroke command's downward crossings), 50 points
    each, or None when fewer than three wingbeats."""
    from airpulse_bringup.analysis.phase_average import cycle_starts_from_servo, phase_average

    s = (t_servo >= lo) & (t_servo < hi) & np.isfinite(servo)
    if s.sum() < 50:
        return None
    starts = cycle_starts_from_servo(t_servo[s], servo[s])
    if len(starts) < 4:
        return None
    a = (t_att >= lo) & (t_att < hi)
    b = (t_acc >= lo) & (t_acc < hi)
    out = {}
    for name, t, x in (('pitch', t_att[a], np.degrees(pitch[a])), ('forward', t_acc[b], acc[b, 0] / G0),
                       ('up', t_acc[b], acc[b, 2] / G0)):
        try:
            out[name] = phase_average(t, x, starts, cycles=None, n_points=50).waveform
        except AnalysisError:
            return None
    return out


def waveform_fit(sim: dict | None, real: dict | None) -> float:
    """Mean over pitch, forward and up of the twin fit of the phase-averaged waveforms about their
    own means (the shape and phase over the wingbeat; the means are separate terms) [%]."""
    if not sim or not real:
        return float('nan')
    return float(np.mean([twin_fit(sim[k] - sim[k].mean(), real[k] - real[k].mean()) for k in WAVEFORMS]))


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
        'waveform_fit_pct': _waveform_fit_of(trial, flight, lo, hi),
    }


def _waveform_fit_of(trial: Trial, flight, lo: float, hi: float) -> float:
    if trial.servo_t is None or trial.pitch_t is None:
        return float('nan')
    real = wingbeat_waveforms(trial.servo_t, trial.servo_real, trial.pitch_t, trial.pitch_real, trial.acc_t,
                              trial.acc_real, lo, hi)
    t = flight.t
    sim = wingbeat_waveforms(t, flight.servo_left, t, flight.pitch, t, flight.accel, lo, hi)
    return waveform_fit(sim, real)


TERMS = ('pitch', 'accel_mean', 'accel_std', 'forward', 'power', 'waveform')
DEFAULT_TERMS = TERMS[:5]


def cost_of(s: dict, terms=DEFAULT_TERMS) -> float:
    """The objective J of one part (module docstring), over the named ``terms`` only."""
    fit = s['pitch_fit_pct'] if math.isfinite(s['pitch_fit_pct']) else -100.0
    wf = s.get('waveform_fit_pct', math.nan)
    wf = wf if math.isfinite(wf) else -100.0
    am, asd, fw, pw = s['accel_mean_g'], s['accel_std_g'], s['forward_mean_g'], s['power_w']
    body = {'accel_mean': ((am[0] / am[1] - 1.0) / 0.1) ** 2,
            'accel_std': ((asd[0] / asd[1] - 1.0) / 0.1) ** 2,
            'forward': ((fw[0] - fw[1]) / 0.05) ** 2, 'power': ((pw[0] / pw[1] - 1.0) / 0.05) ** 2}
    j = PITCH_WEIGHT * (1.0 - fit / 100.0) if 'pitch' in terms else 0.0
    j += WAVEFORM_WEIGHT * (1.0 - wf / 100.0) if 'waveform' in terms else 0.0
    return j + sum(v for k, v in body.items() if k in terms) / 4.0


def _mean_stats(parts: list[dict]) -> dict:
    """The per-seed part statistics averaged (lists element-wise); ``*_spread``: their std."""
    out = dict(parts[0])
    for k in ('pitch_fit_pct', 'pitch_rmse_deg', 'waveform_fit_pct'):
        v = [p[k] for p in parts]
        out[k] = float(np.mean(v))
        if len(parts) > 1:
            out[f'{k}_spread'] = float(np.std(v))
    for k in ('accel_mean_g', 'accel_std_g', 'forward_mean_g', 'power_w'):
        out[k] = [float(np.mean([p[k][i] for p in parts])) for i in range(2)]
    return out


def evaluate(trials: list[Trial], values: dict, split: float, channel: str, gains,
             integral_limit_deg: float = 0.0, seeds: int = 1, delta_s_max_deg: float = 15.0,
             terms=DEFAULT_TERMS, hold_out: str = 'last') -> dict:
    """Fly every trial with ``values``; the fit part's and held-out part's numbers per trial.

    With ``seeds`` > 1 each trial is flown that many times (IMU and power-sensor noise seeds
    0..seeds-1) and the numbers are averaged: the twin's slow pitch is sensitive to the sensor
    noise (held-out fit 26.5..35.8 % over six seeds on the shipped trial, docs/twin.md).
    """
    out = []
    for tr in trials:
        cut = split * tr.duration_s if hold_out == 'last' else (1.0 - split) * tr.duration_s
        parts: dict[str, list] = {'fit_part': [], 'held_out': [], 'whole': []}
        flights = []
        for seed in range(max(1, int(seeds))):
            f = fly(tr.reference, tr.duration_s, channel=channel, gains=gains, values=values, seed=seed,
                    initial_pitch_deg=tr.initial_pitch_deg, integral_limit_deg=integral_limit_deg,
                    delta_s_max_deg=delta_s_max_deg)
            flights.append(f)
            # the real flight's samples up to its last flapping pulse (not the parked wings after)
            end = tr.duration_s + 1e-9
            early, late = (0.0, cut), (cut, end)
            fit_iv, held_iv = (early, late) if hold_out == 'last' else (late, early)
            for key, (lo, hi) in (('fit_part', fit_iv), ('held_out', held_iv), ('whole', (0.0, end))):
                parts[key].append(_part_stats(tr, f, lo, hi))
        out.append({'log': tr.source, **{k: _mean_stats(v) for k, v in parts.items()}, 'seeds': len(flights),
                    '_flight': flights[0]})
    return {'trials': out, 'cost': float(sum(cost_of(t['fit_part'], terms) for t in out))}


def calibrate(trials: list[Trial], names=DEFAULT_PARAMS, split: float = 0.6, channel: str = 'offset',
              gains=(0.6, 0.45, 0.05), max_evals: int = 150, progress=None,
              integral_limit_deg: float = 0.0, seeds: int = 1, delta_s_max_deg: float = 15.0,
              terms=DEFAULT_TERMS, hold_out: str = 'last') -> dict:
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
        j = evaluate(trials, values_of(x), split, channel, gains, integral_limit_deg, seeds,
                     delta_s_max_deg, terms, hold_out)['cost']
        if j < best[0]:
            best[0], best[1] = j, np.array(x)
        if progress:
            progress(evals[0], j, best[0])
        return j

    before = evaluate(trials, {}, split, channel, gains, integral_limit_deg, seeds, delta_s_max_deg, terms,
                      hold_out)
    minimize(objective, x0, method='Powell', bounds=[(0.0, 1.0)] * len(specs),
             options={'maxfev': int(max_evals), 'xtol': 1e-3, 'ftol': 1e-4})
    values = values_of(best[1])
    after = evaluate(trials, values, split, channel, gains, integral_limit_deg, seeds, delta_s_max_deg, terms,
                     hold_out)
    return {'values': values, 'before': before, 'after': after, 'evaluations': evals[0]}


def closed_loop_models(trial: Trial, flight, orders=((3, 2),)) -> dict:
    """``airpulse identify`` (reference -> slow pitch, same grid, interval and orders) of the twin's
    flight and of the real one, with the ratio of their dominant (slowest stable) poles."""
    from airpulse_bringup.analysis import identify as ident

    n = min(len(trial.t), len(flight.t))
    ref = np.degrees([trial.reference(t) for t in trial.t[:n]])
    out: dict = {}
    for who, y in (('sim', np.degrees(flight.pitch_slow[:n])), ('real', trial.slow_real_deg[:n])):
        b = ident.identify(ref, y, 0.01, orders=orders, max_delay=30, delays_per_order=1).best
        poles = [complex(p) for p in b.model.poles]
        slow = [p.real for p in poles if p.real < 0]
        out[who] = {'fit_pct': float(b.fit_pct), 'stable': bool(b.model.stable),
                    'poles': [[round(p.real, 4), round(p.imag, 4)] for p in poles],
                    'dominant_pole': float(max(slow)) if slow else None}
    ds, dr = out['sim']['dominant_pole'], out['real']['dominant_pole']
    out['dominant_pole_ratio'] = float(ds / dr) if ds and dr else None
    return out


def _strip(ev: dict) -> dict:
    return {'cost': ev['cost'], 'trials': [{k: v for k, v in t.items() if not k.startswith('_')}
                                           for t in ev['trials']]}


def params_document(result: dict, logs, channel, gains, split, integral_limit_deg: float = 0.0,
                    onboard: dict | None = None) -> dict:
    doc = {'source_logs': [str(p) for p in logs], 'channel': channel, 'gains': [float(g) for g in gains],
           'integral_limit_deg': float(integral_limit_deg), 'split': split,
           'evaluations': result['evaluations'], 'parameters': {}}
    if onboard:
        doc['onboard_controller'] = onboard
    for name, v in result['values'].items():
        s = BY_NAME[name]
        doc['parameters'][name] = {'value': v, 'default': s.default(None), 'bounds': [s.low, s.high],
                                   'meaning': s.meaning}
    doc['before'], doc['after'] = _strip(result['before']), _strip(result['after'])
    return doc


def _line(tag: str, s: dict) -> str:
    am, asd, fw, pw = s['accel_mean_g'], s['accel_std_g'], s['forward_mean_g'], s['power_w']
    spread = f' (+-{s["pitch_fit_pct_spread"]:.1f})' if 'pitch_fit_pct_spread' in s else ''
    return (f'    {tag:<9} fit {s["pitch_fit_pct"]:7.2f} %{spread}  RMSE {s["pitch_rmse_deg"]:5.2f} deg  '
            f'|a| {am[0]:.2f}+-{asd[0]:.2f} g (real {am[1]:.2f}+-{asd[1]:.2f})  '
            f'fwd {fw[0]:+.2f} g (real {fw[1]:+.2f})  power {pw[0]:.2f} W (real {pw[1]:.2f})  '
            f'wingbeat waveforms fit {s.get("waveform_fit_pct", math.nan):.1f} %')


def _num(v, f='.2f') -> str:
    return '-' if v is None else format(v, f)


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
            m = t.get('identified')
            if m:
                lines.append(f'    identify (3 poles / 2 zeros, whole flight): dominant pole sim '
                             f'{_num(m["sim"]["dominant_pole"], ".3f")} (stable {m["sim"]["stable"]}), real '
                             f'{_num(m["real"]["dominant_pole"], ".3f")}: '
                             f'ratio {_num(m["dominant_pole_ratio"])}')
    return '\n'.join(lines)


def _parse_gains(text: str):
    if text == 'log':
        return text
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
    ap.add_argument('--gains', type=_parse_gains, default='log',
                    help="the trials' pitch PID KP,KI,KD, or log (default): identified from the first "
                         "log's logged command (legacy Pitch_offset), with its integral-term bound")
    ap.add_argument('--integral-limit-deg', default='log',
                    help='|Ki int e| bound of the replayed controller [deg] (0: none), or log (default)')
    ap.add_argument('--params', default=','.join(DEFAULT_PARAMS),
                    help=f'parameters to fit, comma separated (known: {", ".join(BY_NAME)})')
    ap.add_argument('--split', type=float, default=0.6, help='fit part = this fraction of each flight (0.6)')
    ap.add_argument('--hold-out', choices=('last', 'first'), default='last',
                    help='which end of each flight is held out (last: the fit part comes first)')
    ap.add_argument('--max-evals', type=int, default=150, help='objective evaluations (150)')
    ap.add_argument('--terms', default=','.join(DEFAULT_TERMS),
                    help=f'objective terms, comma separated (default: {",".join(DEFAULT_TERMS)}; known: '
                         f'{",".join(TERMS)})')
    ap.add_argument('--seeds', type=int, default=3,
                    help='flights per evaluation, sensor-noise seeds 0..N-1, numbers averaged (3)')
    ap.add_argument('-o', '--output', default='calibrated_plant.yaml', help='params file to write (YAML)')
    ap.add_argument('--json', default=None, help='also write the result as JSON')
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.params.split(',') if n.strip()]
    unknown = [n for n in names if n not in BY_NAME]
    if unknown or not names:
        print(f'airpulse calibrate: --params: unknown {", ".join(unknown) or "(none given)"}; '
              f'known: {", ".join(BY_NAME)}', file=sys.stderr)
        return 2
    terms = tuple(t.strip() for t in args.terms.split(',') if t.strip())
    if not terms or set(terms) - set(TERMS):
        print(f'airpulse calibrate: --terms {args.terms!r}: known terms {", ".join(TERMS)}', file=sys.stderr)
        return 2
    if not 0.2 <= args.split <= 0.9:
        print(f'airpulse calibrate: --split {args.split}: must lie in [0.2, 0.9]', file=sys.stderr)
        return 2
    try:
        trials = [Trial.load(p) for p in args.logs]
    except AnalysisError as exc:
        print(f'airpulse calibrate: {exc}', file=sys.stderr)
        return 2
    gains, limit, onboard, out_limit = args.gains, args.integral_limit_deg, None, 15.0
    if 'log' in (gains, limit):
        pid = identify_onboard_pid(args.logs[0])
        if pid is None:
            print(f'airpulse calibrate: {args.logs[0]} has no logged pitch command to identify the board\'s '
                  'controller from: give --gains KP,KI,KD and --integral-limit-deg', file=sys.stderr)
            return 2
        stack = pid.stack_controller()
        onboard = {'gains': [round(v, 4) for v in pid.gains],
                   'stroke_per_command': round(pid.stroke_per_command, 4),
                   'replayed_as': stack,
                   'integral_limit_deg': round(pid.integral_limit_deg, 3),
                   'bias_deg': round(pid.bias_deg, 3), 'rms_deg': round(pid.rms_deg, 3),
                   'command_std_deg': round(pid.command_std_deg, 3), 'named_gains_fit': pid.named}
        print(f'onboard pitch controller of {args.logs[0]} (from its logged command): Kp/Ki/Kd '
              f'{pid.kp:.3f}/{pid.ki:.3f}/{pid.kd:.3f}, |Ki int e| <= {pid.integral_limit_deg:.2f} deg, '
              f'bias {pid.bias_deg:+.2f} deg; residual {pid.rms_deg:.2f} deg of a '
              f'{pid.command_std_deg:.2f} deg command (gains '
              f'{"/".join(f"{g:g}" for g in pid.named["gains"])}: {pid.named["rms_deg"]:.2f} deg); '
              f'{pid.stroke_per_command:.2f} deg of stroke offset per degree of command: replayed as '
              + ', '.join(f'{k} {v:g}' for k, v in stack.items()))
        if gains == 'log':
            gains = (stack['pitch_kp'], stack['pitch_ki'], stack['pitch_kd'])
            out_limit = stack['delta_s_max_deg']
        limit = stack['pitch_integral_limit_deg'] if limit == 'log' else limit
    try:
        limit = float(limit)
        if not (math.isfinite(limit) and limit >= 0.0):
            raise ValueError
    except ValueError:
        print(f'airpulse calibrate: --integral-limit-deg {args.integral_limit_deg!r}: expected a number >= 0 '
              'or log', file=sys.stderr)
        return 2
    t0 = time.monotonic()

    def progress(k, j, best):
        if k % 10 == 0:
            elapsed = time.monotonic() - t0
            print(f'  {k} evaluations, J {j:.3f} (best {best:.3f}), {elapsed:.0f} s', flush=True)

    result = calibrate(trials, names, args.split, args.channel, gains, args.max_evals, progress, limit,
                       max(1, args.seeds), out_limit, terms, args.hold_out)
    doc = params_document(result, args.logs, args.channel, gains, args.split, limit, onboard)
    doc['delta_s_max_deg'] = out_limit
    doc['terms'] = list(terms)
    doc['hold_out'] = args.hold_out
    for stage in ('before', 'after'):
        for t, tr in zip(doc[stage]['trials'], trials, strict=True):
            t['identified'] = closed_loop_models(tr, result[stage]['trials'][trials.index(tr)]['_flight'])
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
