"""Attitude references for the PID loops (ROS-free core).

The paper's controller "generates modulatory commands based on either
wireless or preset references" (appendix "State estimation and PID tuning",
Fig. S-ControllerArchitecture). Here: a fixed setpoint, the last message of
the ``attitude/setpoint`` topic (:class:`TopicReference`), or a built-in
profile of time since arming, so a flight can be scripted from config:

- ``step``: piecewise-constant pitch. The default reproduces the paper's
  Fig. 5F flight (pitch_offset_trial2.csv): Target_pitch holds -34 deg, is
  raised to -6 deg around 10.9-13.0 s (the pilot's stick, ~2 s), held until
  13.5 s, dropped back to -34 deg by 13.7 s and raised to -15 deg at 18.25 s
  until the end (~20 s). As steps: times 0, 11, 13.5, 18.25 s; levels -34, -6,
  -34, -15 deg.
- ``square``: pitch alternating between two levels with a period.
- ``ramp``: pitch ramp from one level to another, then hold.
- ``climb``: cruise pitch, ramp to a steeper nose-up climb pitch, hold, ramp back.
- ``turn``: constant pitch and a yaw ramp at a constant rate for a duration
  (heading change rate x duration), yaw tracking on.

Angles in radians (REP 103: positive pitch = nose down, so nose-up flight is
at negative pitch; yaw counter-clockwise from above). Profile yaw values are
relative to a heading origin (the node uses the yaw at arming); pitch-only
profiles leave yaw tracking off unless ``track_yaw`` is set (then the heading
origin is held).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

from airpulse_controller.pid import wrap_pi

RAD_PER_DEG = math.pi / 180.0

PROFILES = ('step', 'square', 'ramp', 'climb', 'turn')

# Fig. 5F flight (pitch_offset_trial2.csv), see the module docstring.
DEFAULT_STEP_TIMES = (0.0, 11.0, 13.5, 18.25)
DEFAULT_STEP_PITCH_DEG = (-34.0, -6.0, -34.0, -15.0)


@dataclass(frozen=True)
class Reference:
    """x_ref of Eq. pid_virtual_modulation for both axes."""

    pitch: float          # theta_ref [rad]
    yaw: float            # psi_ref [rad], wrapped to (-pi, pi]
    track_yaw: bool       # False: the yaw loop holds zero differential command


def _finite(name: str, v: float) -> float:
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f'{name} = {v!r} must be finite')
    return v


def _nonneg(name: str, v: float) -> float:
    v = _finite(name, v)
    if v < 0.0:
        raise ValueError(f'{name} = {v!r} must be >= 0')
    return v


def _positive(name: str, v: float) -> float:
    v = _finite(name, v)
    if v <= 0.0:
        raise ValueError(f'{name} = {v!r} must be > 0')
    return v


class FixedReference:
    """A constant setpoint."""

    def __init__(self, pitch: float, yaw: float = 0.0, track_yaw: bool = False):
        self.reference = Reference(_finite('pitch', pitch), wrap_pi(_finite('yaw', yaw)), bool(track_yaw))

    def at(self, t: float) -> Reference:
        return self.reference


SETPOINT_PITCH_LIMIT = math.pi / 2
"""|pitch| bound of a topic setpoint [rad]: the range of ``pitch_setpoint_deg`` (-90..90 deg)."""


class TopicReference:
    """The last ``attitude/setpoint`` received; ``fallback`` until the first one.

    The setpoint comes from outside the graph: a non-finite one is refused, a pitch beyond
    +-90 deg (the documented range of ``pitch_setpoint_deg``) is clamped to it and counted in
    :attr:`clamped`; yaw is wrapped into (-pi, pi] as every heading.
    """

    def __init__(self, fallback: Reference):
        self.fallback = fallback
        self.last: Reference | None = None
        self.clamped = 0

    def update(self, pitch: float, yaw: float, track_yaw: bool) -> None:
        """Store a setpoint; raises ValueError (and keeps the previous one) if non-finite."""
        pitch = _finite('setpoint pitch', pitch)
        yaw = wrap_pi(_finite('setpoint yaw', yaw))
        if abs(pitch) > SETPOINT_PITCH_LIMIT:
            pitch = math.copysign(SETPOINT_PITCH_LIMIT, pitch)
            self.clamped += 1
        self.last = Reference(pitch, yaw, bool(track_yaw))

    def at(self, t: float) -> Reference:
        return self.last if self.last is not None else self.fallback


class _Profile:
    """A pitch(t) profile with constant relative yaw (0) unless overridden."""

    track_yaw = False

    def __init__(self, track_yaw: bool = False):
        self.track_yaw = bool(track_yaw)

    def pitch(self, t: float) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def yaw(self, t: float) -> float:
        return 0.0

    def at(self, t: float) -> Reference:
        t = max(0.0, float(t))
        return Reference(self.pitch(t), wrap_pi(self.yaw(t)), self.track_yaw)


class StepProfile(_Profile):
    """Piecewise-constant pitch: ``levels[i]`` from ``times[i]`` (times ascending, first 0)."""

    def __init__(self, times: Sequence[float] = DEFAULT_STEP_TIMES,
                 levels: Sequence[float] = tuple(v * RAD_PER_DEG for v in DEFAULT_STEP_PITCH_DEG),
                 track_yaw: bool = False):
        super().__init__(track_yaw)
        times = [_nonneg('step time', v) for v in times]
        levels = [_finite('step level', v) for v in levels]
        if not times or len(times) != len(levels):
            raise ValueError(f'step profile: {len(times)} times and {len(levels)} levels; '
                             'need the same non-zero number')
        if times[0] != 0.0 or any(b <= a for a, b in zip(times, times[1:], strict=False)):
            raise ValueError(f'step times {times!r}: must start at 0 and increase strictly')
        self.times, self.levels = times, levels

    def pitch(self, t: float) -> float:
        return self.levels[bisect.bisect_right(self.times, t) - 1]


class SquareProfile(_Profile):
    """Pitch ``low`` until ``start``, then ``high`` / ``low`` half periods alternately."""

    def __init__(self, low: float = -34.0 * RAD_PER_DEG, high: float = -6.0 * RAD_PER_DEG,
                 period: float = 8.0, start: float = 4.0, track_yaw: bool = False):
        super().__init__(track_yaw)
        self.low, self.high = _finite('square low', low), _finite('square high', high)
        self.period, self.start = _positive('square period', period), _nonneg('square start', start)

    def pitch(self, t: float) -> float:
        if t < self.start:
            return self.low
        return self.high if ((t - self.start) % self.period) < 0.5 * self.period else self.low


class RampProfile(_Profile):
    """Pitch ``start_level`` until ``start``, linear to ``end_level`` over ``duration``, then hold."""

    def __init__(self, start_level: float = -34.0 * RAD_PER_DEG, end_level: float = -6.0 * RAD_PER_DEG,
                 start: float = 5.0, duration: float = 2.0, track_yaw: bool = False):
        super().__init__(track_yaw)
        self.start_level, self.end_level = _finite('ramp from', start_level), _finite('ramp to', end_level)
        self.start, self.duration = _nonneg('ramp start', start), _positive('ramp duration', duration)

    def pitch(self, t: float) -> float:
        s = min(max((t - self.start) / self.duration, 0.0), 1.0)
        return self.start_level + s * (self.end_level - self.start_level)


class ClimbProfile(_Profile):
    """Cruise pitch; at ``start`` ramp (``ramp`` s) to the climb pitch, hold ``hold`` s, ramp back."""

    def __init__(self, cruise: float = -15.0 * RAD_PER_DEG, climb: float = -34.0 * RAD_PER_DEG,
                 start: float = 5.0, ramp: float = 1.0, hold: float = 8.0, track_yaw: bool = False):
        super().__init__(track_yaw)
        self.cruise, self.climb = _finite('climb cruise', cruise), _finite('climb pitch', climb)
        self.start, self.ramp = _nonneg('climb start', start), _positive('climb ramp', ramp)
        self.hold = _nonneg('climb hold', hold)

    def pitch(self, t: float) -> float:
        up = min(max((t - self.start) / self.ramp, 0.0), 1.0)
        down = min(max((t - self.start - self.ramp - self.hold) / self.ramp, 0.0), 1.0)
        return self.cruise + (up - down) * (self.climb - self.cruise)


class TurnProfile(_Profile):
    """Constant pitch; yaw ramps at ``rate`` [rad/s] from ``start`` for ``duration``, then holds."""

    def __init__(self, pitch: float = -34.0 * RAD_PER_DEG, start: float = 3.0,
                 rate: float = 20.0 * RAD_PER_DEG, duration: float = 4.5):
        super().__init__(track_yaw=True)
        self._pitch = _finite('turn pitch', pitch)
        self.start, self.rate = _nonneg('turn start', start), _finite('turn rate', rate)
        self.duration = _nonneg('turn duration', duration)

    def pitch(self, t: float) -> float:
        return self._pitch

    def yaw(self, t: float) -> float:
        return self.rate * min(max(t - self.start, 0.0), self.duration)


def make_profile(name: str, **kwargs) -> _Profile:
    """A profile by name (one of :data:`PROFILES`), with its keyword timing parameters."""
    classes = {'step': StepProfile, 'square': SquareProfile, 'ramp': RampProfile,
               'climb': ClimbProfile, 'turn': TurnProfile}
    try:
        cls = classes[name]
    except KeyError:
        raise ValueError(f'profile {name!r}: expected one of {", ".join(PROFILES)}') from None
    return cls(**kwargs)


class RelativeYaw:
    """Wrap a profile so its yaw is relative to a heading origin (the yaw at arming)."""

    def __init__(self, profile, origin: float = 0.0):
        self.profile = profile
        self.origin = _finite('yaw origin', origin)

    def at(self, t: float) -> Reference:
        r = self.profile.at(t)
        return Reference(r.pitch, wrap_pi(self.origin + r.yaw), r.track_yaw)
