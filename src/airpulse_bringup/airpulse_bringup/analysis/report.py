"""``airpulse report BAG [-o DIR]``: flight figures and a summary, in the style of the paper's Fig. 5.

Paper Results "Demonstration of undulatory free flight with attitude
tracking" and Fig. 5 ("Free-flight dynamics and closed-loop control"): the
tri-axial accelerations (A), pitch tracking with the raw pitch, the RLS
low-frequency mean used for feedback and the reference (F, H), yaw tracking
(J, L) and the measured mean power of each manoeuvre (G, I, K, M). This
module makes those pictures from a bag, PNG via matplotlib's Agg backend
(no display needed):

- ``pitch.png``: raw pitch, RLS slow pitch, reference [deg]; below it the
  pitch modulation command (delta_s [deg] on the offset channel, A_s on STAR);
  samples outside the settled window (see below) shaded;
- ``yaw.png``: heading (twist about the world vertical) and its reference [deg] and the
  differential command;
- ``servo.png``: the two servo pulse widths [us], whole flight and a 2 s zoom;
- ``power.png``: per-servo current [A] and total servo power [W] with its mean;
- ``accel.png``: body forward/left/up acceleration [g] and the magnitude.

The same figures come from our bags (topics ``attitude``, ``attitude/setpoint``,
``control/status``, ``control/modulation``, ``servo/command``, ``board/power``,
``imu/data_raw``, ``board/link``) and from bags made by ``airpulse import-csv``
(the board's ``legacy/attitude`` and ``legacy/modulation`` stand in for ours).
The time axis is the bag's log time in seconds from the first attitude sample.

The summary numbers come from :mod:`airpulse_bringup.analysis.metrics` (printed, and
written as ``summary.json``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from airpulse_bringup.analysis.metrics import (
    G0,
    SETTLE_S,
    STEP_EXCLUSION_S,
    FlightSeries,
    format_summary,
    settled_mask,
    summary_of,
)

__all__ = ['main', 'write_report']


# ---- figures -----------------------------------------------------------------------------------

def _figure(rows: int, height: float = 2.6):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 0.6 + height * rows), dpi=110, layout='constrained')
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('time [s]')
    return fig, axes


def _mark_flight(f: FlightSeries, *axes) -> None:
    """Dotted lines at the flight's start and end (the interval every summary number uses)."""
    for ax in axes:
        for t in (f.t_start, f.t_end):
            ax.axvline(t, color='0.4', ls=':', lw=1.0)


def _shade_unsettled(ax, f: FlightSeries, ref, settle_s, step_exclusion_s):
    t = np.linspace(0.0, f.duration_s, 2000)
    mask = settled_mask(t, f.t_ref, ref, f.t_start, settle_s, step_exclusion_s) & f.in_flight(t)
    ax.fill_between(t, 0, 1, where=~mask, transform=ax.get_xaxis_transform(), color='0.85', alpha=0.5,
                    lw=0, label='not settled (excluded from RMSE)')


def _plot_pitch(f: FlightSeries, summary, out: Path, settle_s, step_exclusion_s) -> Path:
    has_mod = f.t_mod is not None
    fig, axes = _figure(2 if has_mod else 1, 3.0)
    ax = axes[0]
    if f.t_ref is not None:
        _shade_unsettled(ax, f, f.pitch_ref, settle_s, step_exclusion_s)
    ax.plot(f.t_att, np.degrees(f.pitch), color='tab:blue', lw=0.6, alpha=0.45, label='pitch (raw)')
    ax.plot(f.t_att, np.degrees(f.pitch_slow), color='tab:blue', lw=1.8, label='pitch, RLS slow mean')
    if f.t_ref is not None:
        ax.step(f.t_ref, np.degrees(f.pitch_ref), where='post', color='k', ls='--', lw=1.2, label='reference')
    p = summary['pitch']
    title = 'Pitch tracking'
    if p.get('rmse_deg') is not None:
        title += f' - RMSE (slow, settled) {p["rmse_deg"]:.2f} deg'
    if p.get('oscillation_frequency_hz'):
        title += (f'; wingbeat {p["oscillation_frequency_hz"]:.2f} Hz, '
                  f'+-{p["oscillation_amplitude_deg"]:.1f} deg')
    ax.set_title(title)
    ax.set_ylabel('pitch [deg] (+ nose down)')
    ax.legend(loc='upper right', fontsize=8, ncol=4)
    if has_mod:
        _plot_command(axes[1], f, f.u_pitch, 'tab:red', ('A_s [-]', 'delta_s [deg]'),
                      f'pitch modulation command ({f.channel} channel, {f.modulation_topic})')
    _mark_flight(f, *axes)
    path = out / 'pitch.png'
    fig.savefig(path)
    return path


def _plot_command(ax, f: FlightSeries, u, color: str, labels: tuple[str, str], title: str) -> None:
    """A modulation command: amplitude A [-] on the STAR channel, offset delta [deg] otherwise."""
    star = f.channel == 'star'
    ax.plot(f.t_mod, u if star else np.degrees(u), color=color, lw=1.0)
    ax.set_ylabel(labels[0] if star else labels[1])
    ax.set_title(title, fontsize=9)


def _plot_yaw(f: FlightSeries, summary, out: Path) -> Path:
    has_mod = f.t_mod is not None
    fig, axes = _figure(2 if has_mod else 1)
    ax = axes[0]
    ax.plot(f.t_att, np.degrees(np.unwrap(f.yaw)), color='tab:green', lw=1.0, label='heading')
    if f.t_ref is not None and f.track_yaw:
        ax.step(f.t_ref, np.degrees(f.yaw_ref), where='post', color='k', ls='--', lw=1.2, label='reference')
    title = 'Yaw' + (' tracking' if f.track_yaw else ' (not tracked)')
    if summary.get('yaw', {}).get('rmse_deg') is not None:
        title += f' - RMSE (settled) {summary["yaw"]["rmse_deg"]:.2f} deg'
    ax.set_title(title)
    ax.set_ylabel('yaw [deg] (+ CCW from above)')
    ax.legend(loc='upper right', fontsize=8)
    if has_mod:
        _plot_command(axes[1], f, f.u_yaw, 'tab:purple', ('A_d [-]', 'delta_d [deg]'),
                      'differential (yaw) modulation command')
    _mark_flight(f, *axes)
    path = out / 'yaw.png'
    fig.savefig(path)
    return path


def _plot_servo(f: FlightSeries, out: Path) -> Path:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 5.8), dpi=110, layout='constrained')
    ax_all, ax_zoom = fig.subplots(2, 1)
    mid = 0.5 * (f.t_start + f.t_end) - 1.0
    zoom = (f.t_servo >= mid) & (f.t_servo <= mid + 2.0)
    for ax, sel in ((ax_all, slice(None)), (ax_zoom, zoom)):
        ax.plot(f.t_servo[sel], f.pulses[sel, 0], color='tab:blue', lw=0.8, label='left (servo 0)')
        ax.plot(f.t_servo[sel], f.pulses[sel, 1], color='tab:orange', lw=0.8, label='right (servo 1)')
        ax.set_ylabel('pulse [us]')
        ax.grid(True, alpha=0.3)
        ax.set_xlabel('time [s]')
    ax_all.set_title('Servo pulse commands (servo/command)')
    ax_all.legend(loc='upper right', fontsize=8)
    ax_zoom.set_title('2 s zoom (wingbeats)', fontsize=9)
    _mark_flight(f, ax_all)
    path = out / 'servo.png'
    fig.savefig(path)
    return path


def _plot_power(f: FlightSeries, summary, out: Path) -> Path:
    fig, axes = _figure(2)
    axes[0].plot(f.t_power, f.currents[:, 0], color='tab:blue', lw=0.7, label='left servo')
    axes[0].plot(f.t_power, f.currents[:, 1], color='tab:orange', lw=0.7, label='right servo')
    axes[0].set_ylabel('current [A]')
    axes[0].legend(loc='upper right', fontsize=8)
    axes[0].set_title('Servo current and power (board/power)')
    axes[1].plot(f.t_power, f.power, color='tab:red', lw=0.7, label='total servo power')
    mean = summary.get('power', {}).get('mean_w')
    if mean is not None:
        axes[1].axhline(mean, color='k', ls='--', lw=1.2, label=f'mean {mean:.2f} W')
    axes[1].set_ylabel('power [W]')
    axes[1].legend(loc='upper right', fontsize=8)
    _mark_flight(f, *axes)
    path = out / 'power.png'
    fig.savefig(path)
    return path


def _plot_accel(f: FlightSeries, summary, out: Path) -> Path:
    fig, axes = _figure(2)
    a = f.accel / G0
    for k, (name, color) in enumerate((('forward (x)', 'tab:blue'), ('left (y)', 'tab:green'),
                                       ('up (z)', 'tab:red'))):
        axes[0].plot(f.t_imu, a[:, k], color=color, lw=0.6, label=name)
    axes[0].set_ylabel('acceleration [g]')
    axes[0].legend(loc='upper right', fontsize=8, ncol=3)
    axes[0].set_title('Body accelerations (imu/data_raw, FLU)')
    axes[1].plot(f.t_imu, np.linalg.norm(a, axis=1), color='k', lw=0.6)
    acc = summary.get('accel_g')
    if acc:
        axes[1].set_title(f'magnitude: {acc["magnitude_mean"]:.2f} +- {acc["magnitude_std"]:.2f} g, '
                          f'peak {acc["magnitude_peak"]:.2f} g', fontsize=9)
    axes[1].set_ylabel('|a| [g]')
    _mark_flight(f, *axes)
    path = out / 'accel.png'
    fig.savefig(path)
    return path


def write_report(bag_path: str | Path, out_dir: str | Path | None = None, *, settle_s: float = SETTLE_S,
                 step_exclusion_s: float = STEP_EXCLUSION_S) -> dict[str, Any]:
    """Write the figures and ``summary.json`` of a flight bag into ``out_dir`` (default
    ``<bag>/report``, or ``<name>_report`` beside a single ``.mcap`` file); returns the summary
    with ``figures`` (paths written) and ``skipped`` (figures without data, and why)."""
    bag_path = Path(bag_path)
    if out_dir is None:
        out_dir = bag_path / 'report' if bag_path.is_dir() else bag_path.with_name(bag_path.stem + '_report')
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    f = FlightSeries(bag_path)
    summary = summary_of(f, settle_s, step_exclusion_s)
    figures, skipped = [], {}
    figures.append(_plot_pitch(f, summary, out, settle_s, step_exclusion_s))
    figures.append(_plot_yaw(f, summary, out))
    for name, ok, why, fn in (
            ('servo', f.t_servo is not None, 'no servo/command', lambda: _plot_servo(f, out)),
            ('power', f.t_power is not None, 'no board/power', lambda: _plot_power(f, summary, out)),
            ('accel', f.t_imu is not None, 'no imu/data_raw', lambda: _plot_accel(f, summary, out))):
        if ok:
            figures.append(fn())
        else:
            skipped[name] = why
    summary['figures'] = [str(p) for p in figures]
    summary['skipped'] = skipped
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary


def main(argv: list[str] | None = None) -> int:
    """``airpulse report BAG [-o DIR] [--settle S] [--step-exclusion S]``."""
    parser = argparse.ArgumentParser(
        prog='airpulse report', description='Fig. 5-style flight figures (PNG) and a summary from a bag.')
    parser.add_argument('bag', help='bag directory (or .mcap file): ours or made by airpulse import-csv')
    parser.add_argument('-o', '--out', default=None, help='output directory (default <bag>/report)')
    parser.add_argument('--settle', type=float, default=SETTLE_S,
                        help=f'seconds after the flight start excluded from the RMSE (default {SETTLE_S:g})')
    parser.add_argument('--step-exclusion', type=float, default=STEP_EXCLUSION_S,
                        help=f'seconds after each reference change excluded (default {STEP_EXCLUSION_S:g})')
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.settle < 0 or args.step_exclusion < 0:
        print('airpulse report: --settle and --step-exclusion must be >= 0', file=sys.stderr)
        return 2
    # bad input (AnalysisError, OSError) ends in one line at the `airpulse` dispatcher (flight/cli.py)
    summary = write_report(args.bag, args.out, settle_s=args.settle, step_exclusion_s=args.step_exclusion)
    print(format_summary(summary))
    print(f'  figures: {", ".join(Path(p).name for p in summary["figures"])} and summary.json in '
          f'{Path(summary["figures"][0]).parent}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
