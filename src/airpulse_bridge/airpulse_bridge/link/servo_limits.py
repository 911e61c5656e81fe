"""The calibrated servo limits the host enforces on every forwarded command (ROS-free).

``board_bridge`` forwards a ``servo/command`` pulse pair as SERVO_CMD only inside the calibrated
limits of the two wing servos (``servo_left/right.min_us/max_us``, the same as ``star_cpg``'s,
docs/protocol.md section 4): a pulse outside never leaves the host, it is clamped and counted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

SIDES = ('left', 'right')


class ServoLimits:
    """Whole-microsecond pulse limits per servo: the calibrated range rounded inwards."""

    def __init__(self, left_us: tuple[float, float], right_us: tuple[float, float]):
        self.limits = tuple((int(math.ceil(lo)), int(math.floor(hi))) for lo, hi in (left_us, right_us))
        self.clamped = 0   # commands with a pulse outside the limits

    def inverted(self) -> list[tuple[str, tuple[int, int]]]:
        """The sides whose limits are empty (min above max after rounding), with those limits."""
        return [(side, lim) for side, lim in zip(SIDES, self.limits, strict=True) if lim[0] > lim[1]]

    def clamp(self, pulse_us: Sequence) -> tuple[tuple[int, int], bool]:
        """(the pulses inside the limits, whether any was outside: counted). Raises TypeError or
        ValueError for pulses that are not two integers."""
        out = [min(max(int(raw), lo), hi) for raw, (lo, hi) in zip(pulse_us, self.limits, strict=True)]
        clamped = tuple(out) != (int(pulse_us[0]), int(pulse_us[1]))
        if clamped:
            self.clamped += 1
        return (out[0], out[1]), clamped
