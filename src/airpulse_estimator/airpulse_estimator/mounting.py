"""Sensor-to-body rotation of the IMU mounting.

The paper's board frame is meant to be aligned with the body (paper Results,
"Design of a 26-gram butterfly-inspired robot": +x forward, +y left, +z up),
but the real board is mounted rotated: the authors' own analysis script maps
the accelerometer as body forward = -a_y, left = a_x, up = a_z
(``examples/flight_logs/README.md``, "Mounting"), i.e. the board is yawed +90 deg in the body.
:data:`LEGACY_BOARD_RPY_DEG` is that mounting.

A mounting is given as Z-Y-X Euler angles ``(roll, pitch, yaw)`` in degrees of
the rotation ``R_bs`` that takes sensor-frame vectors into the body frame,
``v_body = R_bs v_sensor`` (the node parameter ``sensor_to_body_rpy_deg``), or
as an axis map such as ``'-y,x,z'`` (body x = -sensor y, body y = sensor x,
body z = sensor z).
"""

from __future__ import annotations

import math

LEGACY_BOARD_RPY_DEG = (0.0, 0.0, 90.0)
"""The real board's mounting: body (x, y, z) = sensor (-y, x, z)."""

_AXES = {'x': 0, 'y': 1, 'z': 2}


def rotation_from_rpy_deg(roll_deg: float, pitch_deg: float, yaw_deg: float):
    """3x3 rotation (tuple of rows) ``R = Rz(yaw) Ry(pitch) Rx(roll)``; exact for multiples of 90 deg."""
    def cs(deg):
        deg = float(deg)
        if not math.isfinite(deg):
            raise ValueError(f'mounting angle {deg!r} is not finite')
        q, r = divmod(deg, 90.0)
        if r == 0.0:  # exact cos/sin for quarter turns, so an axis map stays an exact permutation
            return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[int(q) % 4]
        rad = math.radians(deg)
        return math.cos(rad), math.sin(rad)

    cr, sr = cs(roll_deg)
    cp, sp = cs(pitch_deg)
    cy, sy = cs(yaw_deg)
    return ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr))


def rotation_from_axes(spec: str):
    """3x3 rotation from an axis map ``'-y,x,z'`` (body axis i = signed sensor axis).

    Raises ValueError unless the map is a proper rotation (a signed
    permutation with determinant +1).
    """
    parts = [p.strip().lower() for p in spec.replace(' ', ',').split(',') if p.strip()]
    if len(parts) != 3:
        raise ValueError(f'axis map {spec!r}: need three signed axes like "-y,x,z"')
    rows = []
    for p in parts:
        sign = -1.0 if p.startswith('-') else 1.0
        axis = p.lstrip('+-')
        if axis not in _AXES:
            raise ValueError(f'axis map {spec!r}: {p!r} is not one of x, y, z with an optional sign')
        row = [0.0, 0.0, 0.0]
        row[_AXES[axis]] = sign
        rows.append(tuple(row))
    if sorted(r.index(next(v for v in r if v)) for r in rows) != [0, 1, 2]:
        raise ValueError(f'axis map {spec!r}: each sensor axis must appear exactly once')
    if abs(_det(rows) - 1.0) > 1e-12:
        raise ValueError(f'axis map {spec!r} is a reflection (determinant -1), not a rotation')
    return tuple(rows)


def _det(m) -> float:
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))


class SensorToBody:
    """Applies ``v_body = R_bs v_sensor`` to 3-vectors; a no-op for the identity."""

    __slots__ = ('matrix', 'is_identity')

    def __init__(self, rpy_deg=(0.0, 0.0, 0.0), matrix=None):
        m = rotation_from_rpy_deg(*rpy_deg) if matrix is None else tuple(tuple(float(v) for v in r)
                                                                        for r in matrix)
        if len(m) != 3 or any(len(r) != 3 for r in m):
            raise ValueError('SensorToBody: matrix must be 3x3')
        # orthonormality check (a typo in a matrix must not silently scale the sensors)
        for i in range(3):
            for j in range(3):
                dot = sum(m[i][k] * m[j][k] for k in range(3))
                if abs(dot - (1.0 if i == j else 0.0)) > 1e-9:
                    raise ValueError('SensorToBody: matrix is not orthonormal')
        if abs(_det(m) - 1.0) > 1e-9:
            raise ValueError('SensorToBody: matrix is a reflection, not a rotation')
        self.matrix = m
        self.is_identity = m == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    @classmethod
    def from_axes(cls, spec: str) -> SensorToBody:
        return cls(matrix=rotation_from_axes(spec))

    def apply(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        if self.is_identity:
            return x, y, z
        (a, b, c), (d, e, f), (g, h, i) = self.matrix
        return a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z
