"""The reference of a real flight, for ``airpulse sim --reference-from LOG`` (ROS-free).

A real flight's pitch reference (a legacy ground-station CSV's ``Target_pitch``, or a bag's
``control/status.pitch_reference``, else ``attitude/setpoint.pitch``) over its flight (a legacy
log: the flapping interval, servo pulses away from the parked 1400/1600 us; a bag: while the
controller is armed) becomes the controller's step profile (``step_times`` from the flight's
start, ``step_pitch_deg``), and the simulated robot is released at the log's initial attitude
(``sim_board.initial_pitch_deg``: the median body pitch of the 0.3 s before the flight starts,
the robot in the hand). The channel is the log trial's, given by options (the authors' file
names carry it: ``pitch_offset_trial2`` = offset channel). The pitch PID is the board's own
when the log holds its command (a legacy ``Pitch_offset``): gains and integral-term bound
identified from it (:func:`~airpulse_bringup.analysis.calibrate.identify_onboard_pid`; the
shipped trial: 0.61/0.45/0.038, |Ki int e| <= 1.35 deg, not the file name's 0.6/0.55/0.05), and
scaled by the stroke offset that reaches the servos per degree of command (0.62 on the shipped
trial) since our nu reaches them 1:1; ``--set`` still overrides them.

Only the pitch reference is replayed: the controller's profiles have no yaw steps (a yaw trial's
``Target_roll`` heading reference would need one); ``yaw_reference`` is reported when present.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from airpulse_bringup.analysis.errors import AnalysisError
from airpulse_bringup.analysis.flightlog import FlightLog, open_log
from airpulse_bringup.analysis.legacy_log import LegacyLog

HAND_WINDOW_S = 0.3              # initial attitude: median body pitch over this before the start
MAX_STEPS = 400                  # step profile entries kept (the controller's list parameters)


@dataclass
class ReplayReference:
    """A flight's pitch reference as a step profile, with its release attitude."""

    source: str
    step_times: list[float]                  # [s] from the flight start, first 0
    step_pitch_deg: list[float]
    initial_pitch_deg: float
    duration_s: float
    flight_start_s: float                    # in the log's own time [s]
    notes: list[str] = field(default_factory=list)
    controller: dict = field(default_factory=dict)   # attitude_controller params of the board's PID

    def overrides(self) -> dict[str, dict]:
        """Node parameters that fly this reference (``attitude_controller``, ``sim_board``)."""
        return {'attitude_controller': {'reference': 'profile', 'profile': 'step',
                                        'step_times': self.step_times, 'step_pitch_deg': self.step_pitch_deg,
                                        **self.controller},
                'sim_board': {'initial_pitch_deg': self.initial_pitch_deg}}


def _steps(t: np.ndarray, ref_deg: np.ndarray, t0: float, t1: float) -> tuple[list[float], list[float]]:
    inside = (t >= t0) & (t <= t1)
    before = np.flatnonzero(t < t0)
    first = float(ref_deg[before[-1]]) if len(before) else float(ref_deg[inside][0])
    times, levels = [0.0], [round(first, 3)]
    for ti, v in zip(t[inside], ref_deg[inside], strict=True):
        v = round(float(v), 3)
        if np.isfinite(v) and v != levels[-1]:
            dt = round(float(ti - t0), 3)
            if dt <= times[-1]:
                levels[-1] = v
            else:
                times.append(dt)
                levels.append(v)
    if len(times) > MAX_STEPS:
        raise AnalysisError(f'the reference changes {len(times)} times; the step profile holds {MAX_STEPS}')
    return times, levels


def _from_legacy(log: LegacyLog) -> ReplayReference:
    start, end = log.flapping_interval()
    tr, ref = log.signal('Target_pitch')
    times, levels = _steps(tr, ref, start, end)
    tp, pitch = log.signal('roll_6')                     # body pitch (mounting: legacy_log)
    hand = (tp >= start - HAND_WINDOW_S) & (tp < start)
    initial = float(np.median(pitch[hand])) if hand.any() else levels[0]
    return ReplayReference(str(log.path), times, levels, round(initial, 2), end - start, start,
                           ['legacy CSV: Target_pitch over the flapping interval; initial attitude roll_6'])


def _from_bag(log: FlightLog) -> ReplayReference:
    from airpulse_bringup.analysis.flightlog import stamp_s

    _, status = log.pick('status')
    if status:
        armed = [(stamp_s(m.header.stamp), m) for _, m in status if m.armed]
        if not armed:
            raise AnalysisError(f'{log.path}: the controller is never armed: no flight to replay')
        t = np.array([a for a, _ in armed])
        ref = np.degrees([m.pitch_reference for _, m in armed])
    else:
        _, t, ref = log.series('setpoint', 'pitch')
        ref = np.degrees(ref)
    start, end = float(t[0]), float(t[-1])
    times, levels = _steps(t, ref, start, end)
    _, ta, pitch = log.series('attitude', 'pitch')
    hand = (ta >= start - HAND_WINDOW_S) & (ta < start)
    initial = float(np.degrees(np.median(pitch[hand]))) if hand.any() else levels[0]
    return ReplayReference(str(log.path), times, levels, round(initial, 2), end - start, start,
                           ['bag: the armed pitch reference; initial attitude: attitude.pitch'])


def reference_from_log(path: str | Path) -> ReplayReference:
    """The pitch reference of the flight in ``path`` (legacy CSV or bag)."""
    log = open_log(path, ('attitude', 'setpoint', 'status'))
    try:
        ref = _from_legacy(log) if isinstance(log, LegacyLog) else _from_bag(log)
    except KeyError as exc:
        raise AnalysisError(str(exc.args[0]) if exc.args else str(exc)) from None
    if isinstance(log, LegacyLog) and 'Pitch_offset' in log.names:
        from airpulse_bringup.analysis.calibrate import onboard_pid_of

        pid = onboard_pid_of(log, ref)
        ref.controller = pid.stack_controller()
        ref.notes.append(f'pitch PID of the board, from its logged Pitch_offset: Kp/Ki/Kd {pid.kp:.3f}/'
                         f'{pid.ki:.3f}/{pid.kd:.3f}, |Ki int e| <= {pid.integral_limit_deg:.2f} deg, '
                         f'{pid.stroke_per_command:.2f} deg of stroke per degree of command')
    return ref
