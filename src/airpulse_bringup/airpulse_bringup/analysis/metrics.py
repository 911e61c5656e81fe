"""Flight metrics of a bag: the summary numbers of ``airpulse report`` (no plotting).

Summary numbers (printed by ``airpulse report``, and written as ``summary.json``):

- the **flight** is the interval from the first to the last armed
  ``control/status`` (else ``servo/command``; else the whole bag); every
  number below is taken over it (a legacy log's flapping interval, e.g.
  4.9..18.3 s of the example log);
- **tracking RMSE** of the slow pitch (the controller's feedback, RLS mean c)
  against the reference, over the SETTLED samples: from ``settle_s`` (2 s)
  after the flight starts to its end, excluding the ``step_exclusion_s``
  (2 s) after every change of the reference (a ramp of small steps is thus
  excluded until 2 s after its end; 2 s is about four time constants of the
  slowest real pole the paper identified in a closed pitch loop that settles,
  -1.78 1/s for STAR, Table closed_loop_identification), and only while the controller is armed
  and not in failsafe nor within ``step_exclusion_s`` after a failsafe ended
  (when ``control/status`` exists).
  The raw-pitch RMSE and the mean error over the same samples are given too;
  yaw likewise (wrapped error, and its largest magnitude) when the yaw reference is tracked;
  "yaw" is the HEADING, the twist of the attitude about the world vertical
  (``airpulse_estimator.heading``), not the message's Z-Y-X Euler yaw, which
  jumps by up to 180 deg where the wingbeat swings the pitch near -90 deg;
- **oscillation**: the dominant frequency of the raw pitch (peak of the
  Hann-windowed, zero-padded spectrum of the detrended, uniformly resampled
  pitch, 1..15 Hz) and the wingbeat amplitude sqrt(2) * RMS(pitch - pitch_slow)
  (the amplitude of a sinusoid of that RMS) [deg]; std of raw and slow pitch;
- **power**: mean total servo power [W] and mean current per servo [A];
- **accelerations** [g]: mean +- std per body axis, magnitude mean +- std and peak
  (the paper quotes forward 0.32 +- 1.03 g, vertical 0.74 +- 1.20 g, magnitude
  1.59 +- 0.82 g, peak 5.48 g for its flight);
- **link errors**: CRC + framing + unknown-message + dropped-sequence counts of
  the last ``board/link`` status (None for a legacy log, which has no link status).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from airpulse_bringup.analysis.errors import AnalysisError
from airpulse_bringup.analysis.flightlog import FlightLog
from airpulse_estimator.heading import heading_from_euler

__all__ = ['FlightSeries', 'G0', 'OSC_BAND_HZ', 'SETTLE_S', 'STEP_EXCLUSION_S', 'dominant_frequency',
           'format_summary', 'settled_mask', 'summarize', 'summary_of', 'within_after']

G0 = 9.80665
SETTLE_S = 2.0
STEP_EXCLUSION_S = 2.0
REFERENCE_CHANGE_RAD = 1e-4
OSC_BAND_HZ = (1.0, 15.0)

_ROLES = ('attitude', 'setpoint', 'status', 'modulation', 'servo', 'power', 'imu', 'link')


class FlightSeries:
    """Arrays of one flight, read once from the bag (our topics, else the legacy ones; the
    fallbacks are :data:`airpulse_bringup.analysis.flightlog.ROLES`)."""

    # present when the bag has the topic, else None (numpy arrays, or the value named)
    ref_source: str | None
    t_ref: Any
    pitch_ref: Any
    yaw_ref: Any
    armed: Any
    failsafe_count: int | None
    pitch_saturated: float | None
    channel: str | None
    t_mod: Any
    t_servo: Any
    t_power: Any
    t_imu: Any

    def __init__(self, bag: str | Path):
        self.bag = Path(bag)
        log = FlightLog(bag, _ROLES)
        self.topics = log.counts
        self.attitude_topic, att = log.pick('attitude')
        self.modulation_topic, mod = log.pick('modulation')
        _, status = log.pick('status')
        _, setpoint = log.pick('setpoint')
        _, servo = log.pick('servo')
        _, power = log.pick('power')
        _, imu = log.pick('imu')
        _, link = log.pick('link')
        if not att:
            raise AnalysisError(
                f'{bag}: no attitude estimate (attitude or legacy/attitude) to report on; topics: '
                f'{log.describe_topics()}')

        def times(rows):
            # the header stamps (the sample times; sim time in a simulated bag) when every message
            # has one, else the log times (receive times: later by the recorder's scheduling)
            try:
                stamps = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                                   for _, m in rows], dtype=np.int64)
            except AttributeError:
                stamps = np.zeros(0, dtype=np.int64)
            if len(stamps) == len(rows) and len(stamps) and np.all(stamps > 0):
                return stamps
            return np.array([r[0] for r in rows], dtype=np.int64)

        self.t_zero_ns = int(times(att)[0])

        def t_s(rows):
            return (times(rows) - self.t_zero_ns) * 1e-9

        def col(rows, fn):
            return np.array([fn(m) for _, m in rows], dtype=float)

        self.t_att = t_s(att)
        self.pitch = col(att, lambda m: m.pitch)
        self.pitch_slow = col(att, lambda m: m.pitch_slow)
        self.roll = col(att, lambda m: m.roll)
        # yaw = the heading, twist about the world vertical (defined near -90 deg pitch, where the
        # Euler yaw of the message jumps); the Euler yaw is kept apart
        self.yaw_euler = col(att, lambda m: m.yaw)
        self.yaw = heading_from_euler(self.roll, self.pitch, self.yaw_euler)

        # references: what the controller used (control/status), else the setpoint topic
        self.ref_source = None
        self.t_ref = self.pitch_ref = self.yaw_ref = None
        self.track_yaw = False
        if status:
            self.ref_source = 'control/status'
            self.t_ref = t_s(status)
            self.pitch_ref = col(status, lambda m: m.pitch_reference)
            self.yaw_ref = col(status, lambda m: m.yaw_reference)
            self.armed = col(status, lambda m: float(m.armed and not m.failsafe)) > 0.5
            # the loop closes again after a failsafe: it re-settles like after a reference step
            self.reengaged = self.t_ref[1:][self.armed[1:] & ~self.armed[:-1]]
            self.failsafe_count = int(status[-1][1].failsafe_count)
            self.pitch_saturated = float(np.mean(col(status, lambda m: float(m.pitch_saturated))))
        else:
            self.armed = None
            self.reengaged = np.zeros(0)
            self.failsafe_count = None
            self.pitch_saturated = None
        if setpoint:
            self.track_yaw = any(m.track_yaw for _, m in setpoint)
            if self.ref_source is None:
                self.ref_source = 'attitude/setpoint'
                self.t_ref = t_s(setpoint)
                self.pitch_ref = col(setpoint, lambda m: m.pitch)
                self.yaw_ref = col(setpoint, lambda m: m.yaw)
        elif status:
            self.track_yaw = bool(np.any(np.abs(self.yaw_ref) > 0))

        # the flight: while the controller is armed, else while the servos are armed, else everything
        self.t_start, self.t_end = float(self.t_att[0]), float(self.t_att[-1])
        status_armed = np.array([m.armed for _, m in status], dtype=bool) if status else np.zeros(0, bool)
        servo_armed = np.array([m.armed for _, m in servo], dtype=bool) if servo else np.zeros(0, bool)
        if status_armed.any():
            self.flight_source = 'control/status armed'
            armed_t = self.t_ref[status_armed]
        elif servo_armed.any():
            self.flight_source = 'servo/command armed'
            armed_t = t_s(servo)[servo_armed]
        else:
            self.flight_source = 'whole bag'
            armed_t = None
        if armed_t is not None:
            self.t_start, self.t_end = float(armed_t[0]), float(armed_t[-1])

        self.t_mod = t_s(mod) if mod else None
        if mod:
            channels = [m.channel for _, m in mod]
            self.channel = 'star' if np.mean(channels) > 0.5 else 'offset'
            self.u_pitch = col(mod, (lambda m: m.a_s) if self.channel == 'star' else (lambda m: m.delta_s))
            self.u_yaw = col(mod, (lambda m: m.a_d) if self.channel == 'star' else (lambda m: m.delta_d))
        else:
            self.channel = None
        self.t_servo = t_s(servo) if servo else None
        if servo:
            self.pulses = np.array([[float(p) for p in m.pulse_us] for _, m in servo])
        self.t_power = t_s(power) if power else None
        if power:
            self.currents = np.array([[float(c) for c in m.servo_current] for _, m in power])
            self.power = col(power, lambda m: m.power)
        self.t_imu = t_s(imu) if imu else None
        if imu:
            self.accel = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z]
                                   for _, m in imu], dtype=float)
        self.link = link[-1][1] if link else None
        self.duration_s = float(max(self.t_att[-1], *(t[-1] for t in (self.t_ref, self.t_mod, self.t_servo,
                                                                    self.t_power, self.t_imu)
                                                     if t is not None and len(t))))


    def in_flight(self, t: np.ndarray) -> np.ndarray:
        return (t >= self.t_start) & (t <= self.t_end)


def _hold(t_src, y_src, t):
    idx = np.searchsorted(t_src, t, side='right') - 1
    return np.asarray(y_src)[np.clip(idx, 0, len(t_src) - 1)]


def within_after(t: np.ndarray, events: np.ndarray, window_s: float) -> np.ndarray:
    """True for samples at ``t`` less than ``window_s`` after any of the (sorted) ``events``."""
    if not len(events):
        return np.zeros(len(t), bool)
    last = _hold(events, events, t)   # the latest event at or before each t
    return (t >= events[0]) & (t - last < window_s)


def settled_mask(t: np.ndarray, t_ref: np.ndarray, ref: np.ndarray, t_start: float,
                 settle_s: float = SETTLE_S, step_exclusion_s: float = STEP_EXCLUSION_S) -> np.ndarray:
    """True for samples at ``t`` counted in the tracking RMSE: ``t >= t_start + settle_s`` and
    not within ``step_exclusion_s`` after any change of the reference ``ref(t_ref)``."""
    mask = t >= t_start + settle_s
    if len(t_ref) > 1:
        changes = t_ref[1:][np.abs(np.diff(ref)) > REFERENCE_CHANGE_RAD]
        mask &= ~within_after(t, changes, step_exclusion_s)
    return mask


def dominant_frequency(t: np.ndarray, y: np.ndarray, band=OSC_BAND_HZ) -> float | None:
    """Peak frequency [Hz] of ``y(t)`` within ``band``: uniform resampling at the median
    interval, linear detrend, Hann window, 8x zero padding, parabolic peak interpolation."""
    if len(t) < 16:
        return None
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        return None
    grid = np.arange(t[0], t[-1], dt)
    u = np.interp(grid, t, y)
    u = u - np.polyval(np.polyfit(grid, u, 1), grid)
    n = 8 * len(u)
    spec = np.abs(np.fft.rfft(u * np.hanning(len(u)), n))
    freq = np.fft.rfftfreq(n, dt)
    inband = np.nonzero((freq >= band[0]) & (freq <= band[1]))[0]
    if not len(inband):
        return None
    k = int(inband[np.argmax(spec[inband])])
    if 0 < k < len(spec) - 1:
        a, b, c = spec[k - 1], spec[k], spec[k + 1]
        denom = a - 2 * b + c
        shift = 0.5 * (a - c) / denom if denom != 0 else 0.0
        return float(freq[k] + shift * (freq[1] - freq[0]))
    return float(freq[k])


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None


def _deg(x):
    return None if x is None else math.degrees(x)


def _clean(value):
    """JSON-safe: NaN/inf -> None, numpy scalars -> float, recursively."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def summary_of(f: FlightSeries, settle_s: float, step_exclusion_s: float) -> dict[str, Any]:
    s: dict[str, Any] = {
        'bag': str(f.bag),
        'duration_s': f.duration_s,
        'attitude_topic': f.attitude_topic,
        'reference_topic': f.ref_source,
        'modulation_topic': f.modulation_topic,
        'channel': f.channel,
        'flight_start_s': f.t_start,
        'flight_end_s': f.t_end,
        'flight_from': f.flight_source,
        'settling': (f'samples from {settle_s:g} s after the flight start to its end, excluding '
                     f'{step_exclusion_s:g} s after every reference change'
                     + (', armed and not in failsafe nor within that time after a failsafe ended'
                        if f.armed is not None else '')),
    }
    # pitch tracking
    pitch: dict[str, Any] = {'samples': int(len(f.t_att))}
    if f.t_ref is not None and len(f.t_ref):
        ref = _hold(f.t_ref, f.pitch_ref, f.t_att)
        mask = settled_mask(f.t_att, f.t_ref, f.pitch_ref, f.t_start, settle_s, step_exclusion_s)
        if f.armed is not None:
            mask &= _hold(f.t_ref, f.armed, f.t_att) & ~within_after(f.t_att, f.reengaged, step_exclusion_s)
        mask &= (f.t_att >= f.t_ref[0]) & f.in_flight(f.t_att)
        err = (f.pitch_slow - ref)[mask]
        pitch.update({
            'settled_samples': int(mask.sum()),
            'settled_fraction': float(mask.mean()),
            'rmse_deg': _deg(_rms(err)),
            'mean_error_deg': _deg(float(np.mean(err))) if len(err) else None,
            'raw_rmse_deg': _deg(_rms((f.pitch - ref)[mask])),
            'reference_min_deg': _deg(float(np.min(f.pitch_ref))),
            'reference_max_deg': _deg(float(np.max(f.pitch_ref))),
            'reference_changes': int(np.count_nonzero(np.abs(np.diff(f.pitch_ref)) > REFERENCE_CHANGE_RAD)),
        })
        if f.track_yaw:
            yref = _hold(f.t_ref, f.yaw_ref, f.t_att)
            ymask = settled_mask(f.t_att, f.t_ref, f.yaw_ref, f.t_start, settle_s, step_exclusion_s)
            ymask &= (f.t_att >= f.t_ref[0]) & f.in_flight(f.t_att)
            if f.armed is not None:
                ymask &= _hold(f.t_ref, f.armed, f.t_att)
                ymask &= ~within_after(f.t_att, f.reengaged, step_exclusion_s)
            yerr = np.angle(np.exp(1j * (f.yaw - yref)))[ymask]
            s['yaw'] = {'settled_samples': int(ymask.sum()), 'rmse_deg': _deg(_rms(yerr)),
                        'max_abs_error_deg': _deg(float(np.max(np.abs(yerr)))) if len(yerr) else None}
    flying = f.in_flight(f.t_att)
    residual = (f.pitch - f.pitch_slow)[flying]
    pitch.update({
        'std_deg': _deg(float(np.std(f.pitch[flying]))) if flying.any() else None,
        'slow_std_deg': _deg(float(np.std(f.pitch_slow[flying]))) if flying.any() else None,
        'oscillation_frequency_hz': dominant_frequency(f.t_att[flying], f.pitch[flying]),
        'oscillation_amplitude_deg': _deg(math.sqrt(2.0) * float(np.sqrt(np.mean(np.square(residual)))))
        if len(residual) else None,
    })
    s['pitch'] = pitch
    # power
    if f.t_power is not None:
        on = f.in_flight(f.t_power)
        s['power'] = {
            'mean_w': float(np.mean(f.power[on])) if on.any() else None,
            'max_w': float(np.max(f.power[on])) if on.any() else None,
            'mean_current_a': [float(v) for v in np.mean(f.currents[on], axis=0)] if on.any() else None,
        }
    # accelerations
    if f.t_imu is not None:
        on = f.in_flight(f.t_imu)
        a = f.accel[on] / G0
        if len(a):
            mag = np.linalg.norm(a, axis=1)
            s['accel_g'] = {
                'mean': [float(v) for v in a.mean(axis=0)],
                'std': [float(v) for v in a.std(axis=0)],
                'magnitude_mean': float(mag.mean()),
                'magnitude_std': float(mag.std()),
                'magnitude_peak': float(mag.max()),
            }
    if f.t_servo is not None:
        s['servo_pulse_us'] = {'min': [float(v) for v in f.pulses.min(axis=0)],
                               'max': [float(v) for v in f.pulses.max(axis=0)]}
    # link
    if f.link is not None:
        m = f.link
        s['link'] = {
            'connected': bool(m.connected), 'frames_rx': int(m.frames_rx), 'crc_errors': int(m.crc_errors),
            'framing_errors': int(m.framing_errors), 'unknown_messages': int(m.unknown_messages),
            'dropped_sequence': int(m.dropped_sequence), 'reconnects': int(m.reconnects),
            'rx_frame_rate': float(m.rx_frame_rate),
        }
        errors = m.crc_errors + m.framing_errors + m.unknown_messages + m.dropped_sequence
    else:
        errors = None
    if f.failsafe_count is not None:
        s['controller'] = {'failsafe_count': f.failsafe_count, 'pitch_saturated_fraction': f.pitch_saturated}
    s['topics'] = f.topics
    # flat headline numbers (what `airpulse sim` prints)
    s.update({
        'pitch_rmse_deg': pitch.get('rmse_deg'),
        'pitch_raw_rmse_deg': pitch.get('raw_rmse_deg'),
        'oscillation_frequency_hz': pitch['oscillation_frequency_hz'],
        'oscillation_amplitude_deg': pitch['oscillation_amplitude_deg'],
        'mean_power_w': s.get('power', {}).get('mean_w'),
        'link_errors': None if errors is None else int(errors),
    })
    return _clean(s)


def summarize(bag_path: str | Path, *, settle_s: float = SETTLE_S,
              step_exclusion_s: float = STEP_EXCLUSION_S) -> dict[str, Any]:
    """The summary numbers of a flight bag (see the module docstring); no files written."""
    return summary_of(FlightSeries(bag_path), settle_s, step_exclusion_s)


def format_summary(s: dict[str, Any]) -> str:
    """The printed summary."""
    def num(v, fmt='.2f', unit=''):
        return '-' if v is None else f'{v:{fmt}}{unit}'

    p = s['pitch']
    lines = [
        f'flight report: {s["bag"]}',
        f'  duration            {num(s["duration_s"], ".1f", " s")}  (attitude from {s["attitude_topic"]}, '
        f'reference from {s["reference_topic"] or "-"}, modulation {s["modulation_topic"] or "-"}, '
        f'channel {s["channel"] or "-"})',
        f'  pitch tracking RMSE {num(p.get("rmse_deg"), ".2f", " deg")} slow pitch, '
        f'{num(p.get("raw_rmse_deg"), ".2f", " deg")} raw, '
        f'mean error {num(p.get("mean_error_deg"), "+.2f", " deg")} '
        f'over {p.get("settled_samples", 0)} settled samples',
        f'  flight              {num(s["flight_start_s"], ".2f")}..{num(s["flight_end_s"], ".2f", " s")} '
        f'({s["flight_from"]})',
        f'    settling: {s["settling"]}',
        f'  oscillation         {num(p["oscillation_frequency_hz"], ".2f", " Hz")}, amplitude '
        f'{num(p["oscillation_amplitude_deg"], ".1f", " deg")} '
        f'(pitch std {num(p["std_deg"], ".1f", " deg")}, slow {num(p["slow_std_deg"], ".1f", " deg")})',
    ]
    if 'yaw' in s:
        lines.append(f'  yaw tracking RMSE   {num(s["yaw"]["rmse_deg"], ".2f", " deg")} '
                     f'(max |error| {num(s["yaw"].get("max_abs_error_deg"), ".1f", " deg")}; heading)')
    if 'power' in s:
        cur = s['power']['mean_current_a'] or [None, None]
        lines.append(f'  mean power          {num(s["power"]["mean_w"], ".2f", " W")} (servo current L '
                     f'{num(cur[0], ".3f", " A")}, R {num(cur[1], ".3f", " A")})')
    if 'accel_g' in s:
        a = s['accel_g']
        axes = zip(('fwd', 'left', 'up'), a['mean'], a['std'], strict=True)
        lines.append('  acceleration [g]    ' + ', '.join(f'{n} {m:+.2f} +- {d:.2f}' for n, m, d in axes)
                     + f'; |a| {a["magnitude_mean"]:.2f} +- {a["magnitude_std"]:.2f}, '
                     f'peak {a["magnitude_peak"]:.2f}')
    if 'link' in s:
        k = s['link']
        lines.append(f'  link errors         {s["link_errors"]} (crc {k["crc_errors"]}, framing '
                     f'{k["framing_errors"]}, unknown {k["unknown_messages"]}, '
                     f'dropped {k["dropped_sequence"]}; {k["frames_rx"]} frames, '
                     f'{k["reconnects"]} reconnects)')
    else:
        lines.append('  link errors         - (no board/link in this bag)')
    if 'controller' in s:
        c = s['controller']
        lines.append(f'  controller          {c["failsafe_count"]} failsafes, pitch command saturated '
                     f'{100 * (c["pitch_saturated_fraction"] or 0):.1f} % of the time')
    for name, why in s.get('skipped', {}).items():
        lines.append(f'  (no {name}.png: {why})')
    return '\n'.join(lines)
