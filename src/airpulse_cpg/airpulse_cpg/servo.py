"""Wing-servo calibration: stroke angle <-> PWM pulse width, with mechanical limits (ROS-free).

The paper's CPG "converts [the rhythm] into PWM signals driving the left and right wings"
(Supplementary "State estimation and PID tuning"); each servo needs its own calibration:

    pulse_us = neutral_us + direction * us_per_rad * angle,   clamped to [min_us, max_us]

with ``angle`` the commanded stroke angle (rad, positive = wing up for each wing, mirror
symmetric), so the servo's sense of rotation is carried by ``direction``. The mechanical limits
are the pulse limits mapped back through the calibration (:meth:`ServoCalibration.angle_limits`):
an angle outside them is clamped and reported, never sent.

Defaults inferred from the legacy flight log ``flight_logs/pitch_offset_trial2.csv``
(columns ``pwm1``/``pwm2``, left/right): disarmed the board sends 1400 / 1600 us (taken as the
neutral pulses); every flapping pulse is ``1400 + 11 k`` resp. ``1600 + 11 k`` us (11 us per servo
degree about those neutrals) and ``pwm1 + pwm2`` stays constant (3066 +/- 2 us), i.e. the two
servos turn in opposite senses (direction +1 / -1); the flapping half-range is 704 us, which at
the paper's nominal amplitude zeta = 45 deg (Methods "Characterization of compliant wings",
Phi = 90 deg peak-to-peak) is 896 us per radian of stroke. Pulses stayed within 586..2480 us; the
limits default to the usual 500..2500 us servo range. Which sense is "up" on the real robot is not
recorded in the log: check ``direction`` on the bench. The ``ang1``/``ang2`` columns are not servo
angles (about 507 and 0..15 throughout) and were not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

PULSE_RANGE_US = (400.0, 2600.0)   # sanity range for any hobby servo pulse


@dataclass(frozen=True)
class ServoCalibration:
    """One servo: neutral pulse, scale, direction and pulse limits (all in microseconds)."""

    neutral_us: float = 1500.0
    us_per_rad: float = 896.0
    direction: int = 1
    min_us: float = 500.0
    max_us: float = 2500.0

    def __post_init__(self):
        for name in ('neutral_us', 'us_per_rad', 'min_us', 'max_us'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f'servo calibration {name} must be a finite number, got {value!r}')
        if self.direction not in (1, -1):
            raise ValueError(f'servo calibration direction must be +1 or -1, got {self.direction!r}')
        if not self.us_per_rad > 0.0:
            raise ValueError(f'servo calibration us_per_rad must be > 0, got {self.us_per_rad!r}')
        lo, hi = PULSE_RANGE_US
        if not lo <= self.min_us < self.max_us <= hi:
            raise ValueError(f'servo calibration needs {lo} <= min_us < max_us <= {hi} us, '
                             f'got min_us={self.min_us!r}, max_us={self.max_us!r}')
        if not self.min_us <= self.neutral_us <= self.max_us:
            raise ValueError(f'servo calibration neutral_us={self.neutral_us!r} outside '
                             f'[min_us, max_us] = [{self.min_us}, {self.max_us}]')

    def angle_limits(self) -> tuple[float, float]:
        """``(lowest, highest)`` stroke angle [rad] the pulse limits allow (mechanical limits)."""
        a = (self.min_us - self.neutral_us) / (self.direction * self.us_per_rad)
        b = (self.max_us - self.neutral_us) / (self.direction * self.us_per_rad)
        return min(a, b), max(a, b)

    def limit_angle(self, angle: float) -> tuple[float, bool]:
        """``(angle clamped to the mechanical limits, whether it was clamped)``.

        Raises ValueError for a non-finite angle: a NaN never reaches a servo.
        """
        if not isinstance(angle, (int, float)) or not math.isfinite(angle):
            raise ValueError(f'servo angle must be a finite number, got {angle!r}')
        lo, hi = self.angle_limits()
        limited = min(max(float(angle), lo), hi)
        return limited, limited != angle

    @cached_property
    def _limits(self) -> tuple[float, float]:
        return self.angle_limits()   # computed once: the calibration is frozen

    def command(self, angle: float) -> tuple[float, int, bool]:
        """``(angle limited, its pulse [us], whether it was limited)``: :meth:`limit_angle` then
        :meth:`angle_to_pulse` of the limited angle, in one call (the CPG's per-step path).

        Raises ValueError for a non-finite angle: a NaN never reaches a servo.
        """
        if not isinstance(angle, (int, float)) or not math.isfinite(angle):
            raise ValueError(f'servo angle must be a finite number, got {angle!r}')
        lo, hi = self._limits
        limited = min(max(float(angle), lo), hi)
        pulse = self.neutral_us + self.direction * self.us_per_rad * limited
        pulse = min(max(pulse, self.min_us), self.max_us)
        return limited, int(round(pulse)), limited != angle

    def angle_to_pulse(self, angle: float) -> tuple[int, bool]:
        """``(pulse width [us] as an integer within [min_us, max_us], whether it was limited)``."""
        limited, clamped = self.limit_angle(angle)
        pulse = self.neutral_us + self.direction * self.us_per_rad * limited
        pulse = min(max(pulse, self.min_us), self.max_us)
        return int(round(pulse)), clamped

    def pulse_to_angle(self, pulse_us: float) -> float:
        """The stroke angle [rad] a pulse width commands (inverse of :meth:`angle_to_pulse`)."""
        if not isinstance(pulse_us, (int, float)) or not math.isfinite(pulse_us):
            raise ValueError(f'pulse width must be a finite number, got {pulse_us!r}')
        return (float(pulse_us) - self.neutral_us) / (self.direction * self.us_per_rad)


# Defaults for the AirPulse wing servos (see the module docstring for where they come from).
LEFT_DEFAULT = ServoCalibration(neutral_us=1400.0, us_per_rad=896.0, direction=1, min_us=500.0, max_us=2500.0)
RIGHT_DEFAULT = ServoCalibration(neutral_us=1600.0, us_per_rad=896.0, direction=-1, min_us=500.0,
                                 max_us=2500.0)
