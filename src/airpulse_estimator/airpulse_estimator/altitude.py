"""Barometric altitude above the start-up level.

The paper's board carries a BMP390L barometer (paper Methods, "Fabrication of
robot components": +-3 Pa) and its ground station logged a barometric
altitude ``alt``. Here the altitude is the ISA (international standard
atmosphere, troposphere) pressure-height relation taken relative to the
start-up pressure p0::

    h = (T0 / L) * (1 - (p / p0) ** (R L / (g M)))      [m above start-up level]

with T0 = 288.15 K, L = 0.0065 K/m, exponent R L/(g M) = 0.190263; near the
ground 1 hPa is about 8.3 m. p0 is the mean of the first ``reference_samples``
valid samples; no altitude is produced before it is known. Non-finite or
non-positive pressures are counted and skipped.
"""

from __future__ import annotations

import math

T0_K = 288.15
LAPSE_K_PER_M = 0.0065
EXPONENT = 0.190263
SCALE_M = T0_K / LAPSE_K_PER_M  # 44330.8 m


def pressure_altitude(p_pa: float, p0_pa: float) -> float:
    """Height (m) of pressure ``p_pa`` above the level of pressure ``p0_pa`` (ISA)."""
    return SCALE_M * (1.0 - (p_pa / p0_pa) ** EXPONENT)


class BaroAltitude:
    """Altitude above the start-up level from a stream of static pressures (Pa)."""

    __slots__ = ('reference_samples', '_sum', '_n', 'p0', 'rejected', 'altitude')

    def __init__(self, reference_samples: int = 10):
        if int(reference_samples) < 1:
            raise ValueError(f'BaroAltitude: reference_samples must be >= 1, got {reference_samples!r}')
        self.reference_samples = int(reference_samples)
        self.rejected = 0
        self.reset()

    def reset(self) -> None:
        """Forget the start-up level: the next samples define it again."""
        self._sum = 0.0
        self._n = 0
        self.p0: float | None = None
        self.altitude: float | None = None

    def update(self, pressure_pa: float) -> float | None:
        """Feed one pressure (Pa); returns the altitude (m), or None (warming up or bad sample)."""
        p = float(pressure_pa)
        if not (math.isfinite(p) and p > 0.0):
            self.rejected += 1
            return None
        if self.p0 is None:
            self._sum += p
            self._n += 1
            if self._n < self.reference_samples:
                return None
            self.p0 = self._sum / self._n
        self.altitude = pressure_altitude(p, self.p0)
        return self.altitude
