"""Wingbeat phase averaging (paper Methods "Characterization of compliant wings",
Results "Mapping forces and torques from flapping kinematics", Fig. 4 and Fig. 5B/C).

The paper's procedure: record the signal over many wingbeats (80), keep the
middle 40, map each wingbeat onto the normalised phase ``tau = t / T in [0, 1]``,
average the cycles pointwise at each normalised phase to obtain the
phase-averaged waveform, and summarise it by its temporal mean (the cycle
average, "each plotted data point") and its standard deviation over phase (the
error bars: intra-wingbeat variation, not uncertainty of the mean). Force
signals were low-passed first with a 4th-order Butterworth filter (50 Hz).

Here a wingbeat is segmented by the CPG phase (``cpg/state`` ``phase_left`` or
``phase_right``, unwrapped, ``omega = 0`` mid-downstroke: a cycle starts where
``omega`` crosses a multiple of 2 pi) or, when only the servo command was
recorded, by the crossings of ``servo/command`` ``angle[i]`` through its running
mean at ``omega = 0`` (paper Eq. STAR ``y = zeta sin(omega) + delta``; our stroke
angles are up-positive, ``y = delta - zeta sin(omega)``, so mid-downstroke is the
downward crossing of ``delta``). Within a cycle ``tau = (t - t_k) / (t_{k+1} - t_k)``.

ROS-free library (:func:`phase_average`, :func:`cycle_starts_from_phase`,
:func:`cycle_starts_from_servo`, :func:`lowpass`) and the command
``airpulse phase-average`` (:func:`main`).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import signal

from airpulse_bringup.analysis.errors import AnalysisError
from airpulse_bringup.analysis.flightlog import FlightLog, open_log

__all__ = ['PhaseAverage', 'phase_average', 'cycle_starts_from_phase', 'cycle_starts_from_servo',
           'lowpass', 'load_bag_signal', 'main']

TWO_PI = 2.0 * math.pi


@dataclass
class PhaseAverage:
    """Result of :func:`phase_average`.

    ``tau`` normalised phase samples in [0, 1) (``n_points`` of them);
    ``waveform`` the pointwise mean over the used cycles; ``cycle_std`` the
    pointwise standard deviation across those cycles (cycle-to-cycle variability);
    ``temporal_mean`` the mean of ``waveform`` over phase (cycle average, as the
    paper's data points); ``phase_std`` the standard deviation of ``waveform`` over
    phase (the paper's error bars); ``cycles`` the (n_used, n_points) matrix;
    ``used`` the indices of the used cycles among ``n_total`` complete cycles;
    ``periods`` the duration of each used cycle [s].
    """

    tau: np.ndarray
    waveform: np.ndarray
    cycle_std: np.ndarray
    temporal_mean: float
    phase_std: float
    cycles: np.ndarray
    used: np.ndarray
    n_total: int
    periods: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def n_used(self) -> int:
        return len(self.used)

    @property
    def frequency(self) -> float:
        """Mean wingbeat frequency of the used cycles [Hz]."""
        return float(1.0 / np.mean(self.periods)) if len(self.periods) else float('nan')

    def summary(self) -> dict:
        return {
            'temporal_mean': self.temporal_mean, 'phase_std': self.phase_std,
            'peak_to_peak': float(np.ptp(self.waveform)),
            'min': float(np.min(self.waveform)), 'max': float(np.max(self.waveform)),
            'tau_of_max': float(self.tau[int(np.argmax(self.waveform))]),
            'tau_of_min': float(self.tau[int(np.argmin(self.waveform))]),
            'mean_cycle_std': float(np.mean(self.cycle_std)),
            'cycles_used': self.n_used, 'cycles_total': self.n_total,
            'first_cycle': int(self.used[0]) if self.n_used else None,
            'last_cycle': int(self.used[-1]) if self.n_used else None,
            'wingbeat_frequency_hz': self.frequency,
            'period_std_s': float(np.std(self.periods)) if len(self.periods) else float('nan'),
            **self.info,
        }


def _crossings(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Times where x rises through 0 (linear interpolation between samples)."""
    s = np.signbit(x)
    idx = np.nonzero(s[:-1] & ~s[1:])[0]
    x0, x1 = x[idx], x[idx + 1]
    frac = np.where(x1 != x0, -x0 / np.where(x1 != x0, x1 - x0, 1.0), 0.0)
    return t[idx] + frac * (t[idx + 1] - t[idx])


def cycle_starts_from_phase(t: np.ndarray, phase: np.ndarray, phase0: float = 0.0) -> np.ndarray:
    """Wingbeat start times: where the unwrapped CPG phase ``omega`` crosses
    ``phase0 + 2 pi k`` upwards (``omega = 0`` is mid-downstroke, CpgState.msg).

    ``phase`` may be wrapped; it is unwrapped here. Returns increasing times.
    """
    t = np.asarray(t, float)
    ph = np.unwrap(np.asarray(phase, float))
    ok = np.isfinite(t) & np.isfinite(ph)
    t, ph = t[ok], ph[ok]
    if len(t) < 2:
        return np.zeros(0)
    if np.median(np.diff(ph)) < 0:
        raise AnalysisError('the CPG phase decreases: not a forward-running rhythm')
    k_lo = math.ceil((ph[0] - phase0) / TWO_PI)
    k_hi = math.floor((ph[-1] - phase0) / TWO_PI)
    if k_hi < k_lo:
        return np.zeros(0)
    targets = phase0 + TWO_PI * np.arange(k_lo, k_hi + 1)
    # phase is monotone (non-decreasing) for a running CPG; a parked CPG holds it
    phm = np.maximum.accumulate(ph)
    times = np.interp(targets, phm, t)
    return times[np.r_[True, np.diff(times) > 0]]


def _dominant_period(t: np.ndarray, x: np.ndarray) -> float:
    dt = float(np.median(np.diff(t)))
    tu = np.arange(t[0], t[-1], dt)
    xu = np.interp(tu, t, x) - np.mean(x)
    spec = np.abs(np.fft.rfft(xu * np.hanning(len(xu))))
    freqs = np.fft.rfftfreq(len(xu), dt)
    spec[freqs < 0.2] = 0.0
    return 1.0 / float(freqs[int(np.argmax(spec))])


def cycle_starts_from_servo(t: np.ndarray, angle: np.ndarray, direction: str = 'down') -> np.ndarray:
    """Wingbeat start times from a servo stroke command: the crossings of its running
    mean (one dominant period wide) in ``direction``. ``omega = 0`` is mid-downstroke,
    and our stroke angles are up-positive (the CPG writes ``y = delta - zeta sin(omega)``,
    airpulse_cpg.star), so by default the *downward* crossings mark ``omega = 0``, the
    same cycle origin as :func:`cycle_starts_from_phase`; ``direction='up'`` for a
    command written ``zeta sin(omega) + delta``. Crossings closer than half a period
    (jitter) are merged."""
    if direction not in ('down', 'up'):
        raise AnalysisError(f"direction must be 'down' or 'up', not {direction!r}")
    t = np.asarray(t, float)
    y = np.asarray(angle, float)
    ok = np.isfinite(t) & np.isfinite(y)
    t, y = t[ok], y[ok]
    if len(t) < 8 or np.ptp(y) == 0:
        return np.zeros(0)
    period = _dominant_period(t, y)
    dt = float(np.median(np.diff(t)))
    win = max(1, int(round(period / dt)))
    kernel = np.ones(win) / win
    pad = np.pad(y, (win // 2, win - 1 - win // 2), mode='edge')
    mean = np.convolve(pad, kernel, mode='valid')
    times = _crossings(t, (y - mean) if direction == 'up' else (mean - y))
    keep = [times[0]] if len(times) else []
    for tc in times[1:]:
        if tc - keep[-1] > 0.5 * period:
            keep.append(tc)
    return np.asarray(keep)


def lowpass(t: np.ndarray, x: np.ndarray, cutoff_hz: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass (``scipy.signal.butter`` + ``filtfilt``), as the
    paper's 4th-order 50 Hz force filter. The sample rate is the median of ``diff(t)``."""
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    fs = 1.0 / float(np.median(np.diff(t)))
    if not 0 < cutoff_hz < fs / 2:
        raise AnalysisError(f'low-pass cutoff {cutoff_hz} Hz must be in (0, {fs / 2:.4g}) Hz '
                         f'(Nyquist of the {fs:.4g} Hz signal)')
    sos = signal.butter(order, cutoff_hz, btype='low', fs=fs, output='sos')
    if len(x) <= 3 * (2 * len(sos) + 1):
        raise AnalysisError(f'signal too short ({len(x)} samples) for the low-pass filter')
    return signal.sosfiltfilt(sos, x)


def phase_average(t, x, cycle_starts, cycles: int | None = 40, n_points: int = 200,
                  select: str = 'middle', lowpass_hz: float | None = None,
                  max_period_ratio: float = 1.5, max_gap_fraction: float = 0.25) -> PhaseAverage:
    """Phase-average the signal ``x(t)`` over wingbeats delimited by ``cycle_starts``.

    ``cycles``: how many complete cycles to use (None: all); ``select='middle'``
    takes the middle ones (the paper's middle 40 of 80), ``'first'``/``'last'``
    the first/last. Cycles lasting more than ``max_period_ratio`` times the median
    period (a pause of the rhythm or a data gap) are excluded. ``lowpass_hz``:
    optional 4th-order zero-phase Butterworth filter applied before averaging.
    """
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    ok = np.isfinite(t) & np.isfinite(x)
    t, x = t[ok], x[ok]
    order = np.argsort(t, kind='stable')
    t, x = t[order], x[order]
    if len(t) < 4:
        raise AnalysisError('signal has fewer than 4 finite samples')
    if lowpass_hz:
        x = lowpass(t, x, lowpass_hz)
    starts = np.asarray(cycle_starts, float)
    starts = starts[(starts >= t[0]) & (starts <= t[-1])]
    if len(starts) < 2:
        raise AnalysisError(f'fewer than one complete wingbeat within the signal '
                         f'({len(starts)} cycle boundaries in [{t[0]:.3f}, {t[-1]:.3f}] s)')
    periods_all = np.diff(starts)
    median_period = float(np.median(periods_all))
    # a cycle also needs signal samples across it (no gap longer than max_gap_fraction of it)
    dt_max = np.diff(t)
    usable, excluded = [], []
    for k in range(len(periods_all)):
        if periods_all[k] > max_period_ratio * median_period:
            excluded.append((int(k), 'long'))
            continue
        a, b = np.searchsorted(t, [starts[k], starts[k + 1]])
        lo, hi = max(a - 1, 0), min(b + 1, len(t))
        if hi - lo >= 3 and np.max(dt_max[lo:hi - 1]) <= max_gap_fraction * periods_all[k] + 1e-12:
            usable.append(k)
        else:
            excluded.append((int(k), 'gap'))
    usable = np.asarray(usable, int)
    n_total = len(usable)
    if n_total == 0:
        raise AnalysisError('no complete wingbeat with enough signal samples (signal slower than the '
                         'wingbeat, or gaps)')
    if cycles is None or cycles >= n_total:
        used = usable
    else:
        if cycles < 1:
            raise AnalysisError(f'cycles must be >= 1, got {cycles}')
        if select == 'middle':
            first = (n_total - cycles) // 2
        elif select == 'first':
            first = 0
        elif select == 'last':
            first = n_total - cycles
        else:
            raise AnalysisError(f"select must be 'middle', 'first' or 'last', not {select!r}")
        used = usable[first:first + cycles]
    tau = np.arange(n_points) / n_points
    mat = np.empty((len(used), n_points))
    for i, k in enumerate(used):
        tk, T = starts[k], periods_all[k]
        mat[i] = np.interp(tk + tau * T, t, x)
    waveform = mat.mean(axis=0)
    cycle_std = mat.std(axis=0, ddof=1) if len(used) > 1 else np.zeros(n_points)
    return PhaseAverage(tau=tau, waveform=waveform, cycle_std=cycle_std,
                        temporal_mean=float(np.mean(waveform)), phase_std=float(np.std(waveform)),
                        cycles=mat, used=used, n_total=n_total, periods=periods_all[used],
                        info={'cycles_requested': cycles, 'select': select, 'lowpass_hz': lowpass_hz,
                              'n_points': n_points, 'max_gap_fraction': max_gap_fraction,
                              'cycles_segmented': len(periods_all),
                              'cycles_excluded_long': sum(1 for _, r in excluded if r == 'long'),
                              'cycles_excluded_gap': sum(1 for _, r in excluded if r == 'gap')})


# ----------------------------------------------------------------------------- bags
def load_bag_signal(path, topic: str, fld: str, phase_source: str = 'auto', wing: str = 'left',
                    servo_crossing: str = 'down'):
    """(t, x, cycle_starts, description) from a bag: the signal ``topic.fld`` and the
    wingbeat boundaries from ``cpg/state`` (``phase_<wing>``) or, when absent (or
    ``phase_source='servo'``), ``servo/command`` ``angle[0|1]``. Times are header
    stamps when the messages carry them, else log times."""
    log = open_log(path, ('cpg', 'servo'), topics=[topic])
    if not isinstance(log, FlightLog):
        raise AnalysisError(f'{path}: a legacy CSV; import it first (airpulse import-csv)')
    names = log.present
    _, t, x = log.series(topic, fld)
    idx = 0 if wing == 'left' else 1
    if phase_source in ('auto', 'cpg') and 'cpg/state' in names:
        _, tp, ph = log.series('cpg', f'phase_{wing}')
        starts = cycle_starts_from_phase(tp, ph)
        src = f'cpg/state.phase_{wing} (omega = 0 crossings)'
    elif phase_source in ('auto', 'servo') and 'servo/command' in names:
        _, ts, ang = log.series('servo', f'angle[{idx}]')
        starts = cycle_starts_from_servo(ts, ang, servo_crossing)
        src = f'servo/command.angle[{idx}] ({servo_crossing}ward crossings of its running mean)'
    else:
        raise AnalysisError(f'{path}: no {"cpg/state" if phase_source == "cpg" else ""}'
                         f'{" or " if phase_source == "auto" else ""}'
                         f'{"servo/command" if phase_source != "cpg" else ""} topic to segment wingbeats '
                         f'(topics: {", ".join(sorted(names))})')
    return t, x, starts, src


# ----------------------------------------------------------------------------- command
def _plot(res: PhaseAverage, out: str, polar: bool, label: str) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    tau = np.r_[res.tau, 1.0]
    w = np.r_[res.waveform, res.waveform[0]]
    sd = np.r_[res.cycle_std, res.cycle_std[0]]
    if polar:
        # radius = value + offset so it stays positive (paper Fig. 2F/G)
        offset = -float(np.min(w - sd)) + 0.1 * float(np.ptp(w) or 1.0)
        fig = plt.figure(figsize=(6, 6))
        ax = fig.add_subplot(projection='polar')
        th = TWO_PI * tau
        ax.fill_between(th, w - sd + offset, w + sd + offset, alpha=0.25, label='±1 std across cycles')
        ax.plot(th, w + offset, lw=1.8, label='phase average')
        ax.plot(th, np.full_like(th, res.temporal_mean + offset), 'k--', lw=0.8, label='temporal mean')
        ax.set_theta_zero_location('N')
        ax.set_theta_direction(-1)
        ax.set_xticks(TWO_PI * np.arange(8) / 8, [f'{v:.3g}' for v in np.arange(8) / 8])
        ax.set_title(f'{label}\n(radius = value + {offset:.3g})', fontsize=9)
        ax.legend(fontsize=7, loc='lower right')
    else:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for row in res.cycles:
            ax.plot(res.tau, row, color='0.8', lw=0.5)
        ax.fill_between(tau, w - sd, w + sd, alpha=0.3, label='±1 std across cycles')
        ax.plot(tau, w, lw=1.8, label=f'phase average of {res.n_used} cycles')
        ax.axhline(res.temporal_mean, color='k', ls='--', lw=0.8,
                   label=f'temporal mean {res.temporal_mean:.4g} ± {res.phase_std:.3g} (std over phase)')
        ax.set_xlabel('normalised wingbeat phase τ')
        ax.set_ylabel(label)
        ax.set_xlim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog='airpulse phase-average',
        description='Wingbeat phase-averaged waveform of a recorded signal (paper Methods '
                    '"Characterization of compliant wings"): middle N cycles, pointwise mean at '
                    'normalised phase, temporal mean and std over phase.')
    ap.add_argument('bag', help='bag directory or .mcap file')
    ap.add_argument('--topic', required=True, help="signal topic, e.g. 'imu/data_raw' or 'attitude'")
    ap.add_argument('--field', required=True, help="field path, e.g. 'linear_acceleration.x', 'pitch'")
    ap.add_argument('--cycles', type=int, default=40, help='cycles averaged (default 40; 0 = all)')
    ap.add_argument('--select', choices=('middle', 'first', 'last'), default='middle')
    ap.add_argument('--points', type=int, default=200, help='normalised-phase samples per cycle')
    ap.add_argument('--lowpass', type=float, default=None, metavar='HZ',
                    help='4th-order Butterworth zero-phase low-pass cutoff before averaging')
    ap.add_argument('--phase-source', choices=('auto', 'cpg', 'servo'), default='auto')
    ap.add_argument('--wing', choices=('left', 'right'), default='left')
    ap.add_argument('--servo-crossing', choices=('down', 'up'), default='down',
                    help='servo segmentation: crossing of the mean that is omega = 0 (down: up-positive '
                         'stroke angles, mid-downstroke, as our CPG)')
    ap.add_argument('--max-gap', type=float, default=0.25,
                    help='exclude cycles with a signal gap longer than this fraction of the cycle')
    ap.add_argument('--scale', type=float, default=1.0, help='multiply the signal (e.g. 57.2958 for deg)')
    ap.add_argument('--start', type=float, default=None, help='ignore data before this [s from start]')
    ap.add_argument('--end', type=float, default=None, help='ignore data after this [s from start]')
    ap.add_argument('--csv', default=None, help='write tau, waveform, std across cycles')
    ap.add_argument('--json', default=None, help='write the summary and the waveform')
    ap.add_argument('--plot', default=None, help='PNG of the phase-averaged waveform')
    ap.add_argument('--polar', action='store_true',
                    help='polar plot (angle = phase, radius = value + offset)')
    args = ap.parse_args(argv)
    if args.points < 8:
        print('airpulse phase-average: --points must be >= 8', file=sys.stderr)
        return 2
    # bad input (AnalysisError, OSError) ends in one line at the `airpulse` dispatcher (flight/cli.py)
    t, x, starts, src = load_bag_signal(args.bag, args.topic, args.field, args.phase_source, args.wing,
                                        args.servo_crossing)
    x = x * args.scale
    t_first = float(t[0])
    keep = np.ones(len(t), bool)
    if args.start is not None:
        keep &= t >= t_first + args.start
    if args.end is not None:
        keep &= t <= t_first + args.end
    try:
        res = phase_average(t[keep], x[keep], starts, cycles=args.cycles or None, n_points=args.points,
                            select=args.select, lowpass_hz=args.lowpass, max_gap_fraction=args.max_gap)
    except AnalysisError as exc:  # the data's problem: name the file it came from
        raise AnalysisError(f'{args.bag}: {exc}') from None
    res.info.update({'topic': args.topic, 'field': args.field, 'segmentation': src, 'scale': args.scale})
    s = res.summary()
    label = f'{args.topic}.{args.field}' + (f' × {args.scale:g}' if args.scale != 1.0 else '')
    print(f'{args.bag}: {label}, wingbeats from {src}')
    print(f'  {res.n_used} of {res.n_total} complete cycles ({args.select}: #{s["first_cycle"]}..'
          f'#{s["last_cycle"]} of {s["cycles_segmented"]} segmented; excluded {s["cycles_excluded_long"]} '
          f'too long, {s["cycles_excluded_gap"]} with signal gaps), f = {res.frequency:.4g} Hz'
          + (f', low-pass {args.lowpass:g} Hz' if args.lowpass else ''))
    print(f'  temporal mean {res.temporal_mean:.6g}, std over phase {res.phase_std:.6g}, '
          f'peak-to-peak {s["peak_to_peak"]:.6g} (max at tau {s["tau_of_max"]:.3f}, '
          f'min at {s["tau_of_min"]:.3f}), '
          f'mean std across cycles {s["mean_cycle_std"]:.4g}')
    if args.csv:
        with open(args.csv, 'w', newline='') as fh:
            w = csv.writer(fh)
            w.writerow(['tau', 'waveform', 'std_across_cycles'])
            for row in zip(res.tau, res.waveform, res.cycle_std, strict=True):
                w.writerow([f'{v:.9g}' for v in row])
        print(f'wrote {args.csv}')
    if args.json:
        doc = {'source': str(args.bag), 'summary': s, 'tau': res.tau.tolist(),
               'waveform': res.waveform.tolist(), 'std_across_cycles': res.cycle_std.tolist(),
               'periods_s': res.periods.tolist()}
        Path(args.json).write_text(json.dumps(doc, indent=2))
        print(f'wrote {args.json}')
    if args.plot:
        _plot(res, args.plot, args.polar, label)
        print(f'wrote {args.plot}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
