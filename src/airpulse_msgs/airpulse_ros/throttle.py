"""A log line at most once per period, decided before the logger is called.

rclpy's ``throttle_duration_sec`` filter runs after the logger has located its call site
(``inspect`` frames and a ``realpath`` of the file, tens of microseconds) on every call,
logged or not: too dear for a message callback that runs at the IMU rate while a condition
lasts (a clamped stroke angle, a clamped pulse). :class:`LogThrottle` answers first; the
logger is called only when a line is due. Same behaviour: the first line at once, then at
most one per ``period`` (monotonic clock rather than rclpy's system clock).
"""

from __future__ import annotations

import time


class LogThrottle:
    """``due()``: True at most once per ``period`` seconds (the first call: True)."""

    __slots__ = ('period', '_last')

    def __init__(self, period: float = 1.0):
        self.period = period
        self._last = -float('inf')

    def due(self) -> bool:
        now = time.monotonic()
        if now - self._last < self.period:
            return False
        self._last = now
        return True
