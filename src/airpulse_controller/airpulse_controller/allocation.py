"""Channel allocation and per-wing reconstruction (ROS-free core).

Paper, Results "Demonstration of undulatory free flight with attitude
tracking", Eq. ``pid_control_allocation``::

    u_x = sat(g_x nu_x; u_x_min, u_x_max),  u_theta in {delta_s, A_s},  u_psi in {delta_d, A_d}

and Results "Mapping forces and torques from flapping kinematics": the
per-wing inputs relative to the nominal operating point (delta_0, A_0)::

    delta_{L,R} = delta_0 + delta_s -/+ delta_d,    A_{L,R} = A_0 + A_s -/+ A_d

(so delta_s = (delta_L + delta_R)/2 - delta_0 and delta_d = (delta_R - delta_L)/2).
Only one channel (stroke offset or STAR) is active per flight; the other
channel's commands are zero.

Signs g_x (REP 103 pitch: positive = nose down, e = x_ref - x_hat):

- pitch, offset: g = +1. e > 0 asks for nose-down; the paper measured that a
  symmetric upward offset delta_s > 0 gives a nose-down pitching moment
  (Fig. 4F). Confirmed on the paper's flight log pitch_offset_trial2.csv:
  Pitch_offset ~ +0.64 (Target_pitch - LRS_pitch), both in degrees
  (correlation 0.96), i.e. g = +1 and Kp = 0.6 on degrees.
- pitch, STAR: g = -1 (A_s > 0 gives nose-up authority, Fig. 4I).
- yaw, offset: g = -1 and yaw, STAR: g = +1. The paper says only that the
  differential channels produce a dominant roll moment that turns the heading
  (Fig. 4G, 4J), not the direction. Inferred: delta_d > 0 raises the right
  wing, and raising a wing reduces its force (Fig. 4F, "reduced the resultant
  force"), so the robot rolls right and turns clockwise (yaw decreases, ENU);
  A_d > 0 gives the right wing the faster downstroke, more force, a left roll
  and a counter-clockwise turn. These two signs are configurable and should be
  checked against the simulated board and the first flight.

Units: nu is in radians (the paper's gains on degree errors give the same loop
gain on radian errors, see :mod:`airpulse_controller.pid`). The offset channel
is rad -> rad (scale 1). For STAR the dimensionless A is
``A = g * star_a_per_deg * nu_deg``; the default 0.02 per degree makes the
STAR bound |A_s| <= 0.3 saturate at the same virtual command (15 deg) as the
offset bound |delta_s| <= 15 deg, and gives a pitching moment per degree of nu
of the same order as the offset channel (paper: ~15 mN m over the STAR sweep
versus ~21 mN m over the offset sweep). The legacy log of the offset trial has
no STAR data (Pitch_p, Left_A, Right_A are all 0), so this scale is an
assumption to be tuned in simulation.

Bounds (defaults, "untested wing motions excluded"): |delta_s|, |delta_d| <=
15 deg is the board's own command saturation in the paper's flight (the log's
Pitch_offset is clipped at exactly +/-15 deg); |A_s|, |A_d| <= 0.3 and per wing
|A_L,R| <= 0.3 keep p = 0.5 - A cos(omega) >= 0.2 (phase speed at most 2.5x
nominal), well inside the admissible |A| < 0.5 of Fig. 3E-G; per wing
|delta_L,R| <= 20 deg keeps the stroke within zeta + 20 deg of the mid-stroke.
Pitch has priority: the yaw channel gets the per-wing headroom the pitch
command leaves.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace

RAD_PER_DEG = math.pi / 180.0


class Channel(enum.IntEnum):
    """Modulation channel; values equal Modulation.CHANNEL_OFFSET / CHANNEL_STAR."""

    OFFSET = 0
    STAR = 1

    @classmethod
    def parse(cls, name: str | int | Channel) -> Channel:
        if isinstance(name, Channel):
            return name
        if isinstance(name, int):
            return cls(name)
        try:
            return cls[str(name).strip().upper()]
        except KeyError:
            raise ValueError(f'channel {name!r}: expected "offset" or "star"') from None


def _sign(v: int) -> int:
    if v not in (1, -1):
        raise ValueError(f'sign g = {v!r} must be +1 or -1')
    return v


@dataclass(frozen=True)
class ChannelSigns:
    """g_x of Eq. pid_control_allocation per (axis, channel); see the module docstring."""

    pitch_offset: int = 1
    pitch_star: int = -1
    yaw_offset: int = -1
    yaw_star: int = 1

    def __post_init__(self):
        for name in ('pitch_offset', 'pitch_star', 'yaw_offset', 'yaw_star'):
            _sign(getattr(self, name))


def _interval(name: str, iv: tuple[float, float]) -> tuple[float, float]:
    lo, hi = float(iv[0]), float(iv[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= 0.0 <= hi):
        raise ValueError(f'bound {name} = {iv!r}: need finite u_min <= 0 <= u_max')
    return lo, hi


@dataclass(frozen=True)
class Bounds:
    """u_min/u_max per channel (radians for delta, dimensionless for A) and per-wing limits."""

    delta_s: tuple[float, float] = (-15.0 * RAD_PER_DEG, 15.0 * RAD_PER_DEG)
    delta_d: tuple[float, float] = (-15.0 * RAD_PER_DEG, 15.0 * RAD_PER_DEG)
    a_s: tuple[float, float] = (-0.3, 0.3)
    a_d: tuple[float, float] = (-0.3, 0.3)
    delta_wing_max: float = 20.0 * RAD_PER_DEG
    a_wing_max: float = 0.3

    def __post_init__(self):
        for name in ('delta_s', 'delta_d', 'a_s', 'a_d'):
            object.__setattr__(self, name, _interval(name, getattr(self, name)))
        if not (math.isfinite(self.delta_wing_max) and self.delta_wing_max >= 0.0):
            raise ValueError(f'delta_wing_max = {self.delta_wing_max!r} must be >= 0')
        if not (math.isfinite(self.a_wing_max) and 0.0 <= self.a_wing_max < 0.5):
            raise ValueError(f'a_wing_max = {self.a_wing_max!r} must be in [0, 0.5)')

    @classmethod
    def symmetric(cls, delta_s_max: float, delta_d_max: float, a_s_max: float, a_d_max: float,
                  delta_wing_max: float, a_wing_max: float) -> Bounds:
        return cls((-delta_s_max, delta_s_max), (-delta_d_max, delta_d_max),
                   (-a_s_max, a_s_max), (-a_d_max, a_d_max), delta_wing_max, a_wing_max)


@dataclass(frozen=True)
class Nominal:
    """Nominal rhythm (delta_0, A_0, zeta, f) the modulation is relative to."""

    delta0: float = 0.0                       # [rad]
    a0: float = 0.0                           # [-]
    amplitude: float = 45.0 * RAD_PER_DEG     # zeta [rad]
    frequency: float = 3.25                   # f [Hz]

    def __post_init__(self):
        for name in ('delta0', 'a0', 'amplitude', 'frequency'):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f'nominal {name} must be finite')
        if abs(self.a0) >= 0.5:
            raise ValueError(f'a0 = {self.a0!r}: need |A_0| < 0.5')


@dataclass(frozen=True)
class AllocationConfig:
    channel: Channel = Channel.OFFSET
    signs: ChannelSigns = field(default_factory=ChannelSigns)
    bounds: Bounds = field(default_factory=Bounds)
    nominal: Nominal = field(default_factory=Nominal)
    star_a_per_deg: float = 0.02              # A per degree of nu (STAR channel)

    def __post_init__(self):
        object.__setattr__(self, 'channel', Channel.parse(self.channel))
        if not (math.isfinite(self.star_a_per_deg) and self.star_a_per_deg > 0.0):
            raise ValueError(f'star_a_per_deg = {self.star_a_per_deg!r} must be > 0')


@dataclass(frozen=True)
class WingCommand:
    """Allocated modulation (the content of airpulse_msgs/Modulation)."""

    channel: Channel
    delta_s: float
    delta_d: float
    a_s: float
    a_d: float
    delta_left: float
    delta_right: float
    a_left: float
    a_right: float
    amplitude: float
    frequency: float
    pitch_command: float       # u_theta: delta_s [rad] or A_s [-]
    yaw_command: float         # u_psi: delta_d [rad] or A_d [-]
    pitch_saturated: bool
    yaw_saturated: bool


def reconstruct(base: float, symmetric: float, differential: float) -> tuple[float, float]:
    """Per-wing values (left, right) = (base + s - d, base + s + d) (paper "Mapping forces and torques")."""
    return base + symmetric - differential, base + symmetric + differential


def decompose(left: float, right: float, base: float = 0.0) -> tuple[float, float]:
    """Inverse of :func:`reconstruct`: (symmetric, differential) = ((L+R)/2 - base, (R-L)/2)."""
    return 0.5 * (left + right) - base, 0.5 * (right - left)


def _clip(x: float, lo: float, hi: float) -> tuple[float, bool]:
    if x > hi:
        return hi, True
    if x < lo:
        return lo, True
    return x, False


class Allocator:
    """Eq. pid_control_allocation plus the per-wing reconstruction."""

    def __init__(self, config: AllocationConfig | None = None):
        self.config = config or AllocationConfig()

    @property
    def channel(self) -> Channel:
        return self.config.channel

    def reconfigure(self, **changes) -> None:
        """Replace fields of the configuration (validated by the dataclasses)."""
        self.config = replace(self.config, **changes)

    def effectiveness(self, axis: str) -> float:
        """du/dnu of the active channel for ``axis`` ('pitch' or 'yaw'): g times the unit scale."""
        c = self.config
        if axis not in ('pitch', 'yaw'):
            raise ValueError(f'axis {axis!r}: expected "pitch" or "yaw"')
        if c.channel is Channel.OFFSET:
            return float(getattr(c.signs, f'{axis}_offset'))
        return getattr(c.signs, f'{axis}_star') * c.star_a_per_deg / RAD_PER_DEG

    def pitch_limits(self) -> tuple[float, float]:
        """u_theta bounds: the channel bound intersected with the per-wing limit about the nominal."""
        c = self.config
        b, n = c.bounds, c.nominal
        if c.channel is Channel.OFFSET:
            lo, hi = b.delta_s
            w, base = b.delta_wing_max, n.delta0
        else:
            lo, hi = b.a_s
            w, base = b.a_wing_max, n.a0
        lo, hi = max(lo, -w - base), min(hi, w - base)
        if lo > hi:  # nominal already outside the per-wing limit: no authority
            lo = hi = 0.0
        return min(lo, 0.0), max(hi, 0.0)

    def yaw_limits(self, pitch_command: float) -> tuple[float, float]:
        """u_psi bounds given the pitch command (pitch has priority on the per-wing headroom)."""
        c = self.config
        b, n = c.bounds, c.nominal
        if c.channel is Channel.OFFSET:
            lo, hi = b.delta_d
            room = b.delta_wing_max - abs(n.delta0 + pitch_command)
        else:
            lo, hi = b.a_d
            room = b.a_wing_max - abs(n.a0 + pitch_command)
        room = max(room, 0.0)
        return max(lo, -room), min(hi, room)

    def nu_limits(self, axis: str, pitch_command: float = 0.0) -> tuple[float, float]:
        """The u bounds of ``axis`` mapped into nu-space (for the PID's anti-windup)."""
        lo, hi = self.pitch_limits() if axis == 'pitch' else self.yaw_limits(pitch_command)
        k = self.effectiveness(axis)
        a, b = lo / k, hi / k
        return (a, b) if a <= b else (b, a)

    def _command(self, u_pitch: float, u_yaw: float, ps: bool, ys: bool) -> WingCommand:
        c = self.config
        n = c.nominal
        if c.channel is Channel.OFFSET:
            delta_s, delta_d, a_s, a_d = u_pitch, u_yaw, 0.0, 0.0
        else:
            delta_s, delta_d, a_s, a_d = 0.0, 0.0, u_pitch, u_yaw
        dl, dr = reconstruct(n.delta0, delta_s, delta_d)
        al, ar = reconstruct(n.a0, a_s, a_d)
        return WingCommand(channel=c.channel, delta_s=delta_s, delta_d=delta_d, a_s=a_s, a_d=a_d,
                           delta_left=dl, delta_right=dr, a_left=al, a_right=ar,
                           amplitude=n.amplitude, frequency=n.frequency,
                           pitch_command=u_pitch, yaw_command=u_yaw,
                           pitch_saturated=ps, yaw_saturated=ys)

    def allocate(self, nu_pitch: float, nu_yaw: float) -> WingCommand:
        """u = sat(g nu; u_min, u_max) per axis, then the per-wing reconstruction."""
        if not (math.isfinite(nu_pitch) and math.isfinite(nu_yaw)):
            raise ValueError(f'non-finite virtual command: nu_pitch={nu_pitch!r}, nu_yaw={nu_yaw!r}')
        u_p, ps = _clip(self.effectiveness('pitch') * nu_pitch, *self.pitch_limits())
        u_y, ys = _clip(self.effectiveness('yaw') * nu_yaw, *self.yaw_limits(u_p))
        return self._command(u_p, u_y, ps, ys)

    def neutral(self) -> WingCommand:
        """Zero modulation: both wings at the nominal (delta_0, A_0)."""
        return self._command(0.0, 0.0, False, False)
