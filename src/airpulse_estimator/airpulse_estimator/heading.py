"""Heading that stays defined at the robot's attitude: the twist about the world vertical.

The robot flies nose-up, its pitch swinging +-35 deg about -34 deg with the wingbeat (paper Results
"Demonstration of undulatory free flight", Fig. 5F), i.e. through and past -70 deg. There the
Z-Y-X Euler yaw of ``AttitudeEstimate`` (REP 103) is ill-conditioned: near pitch -90 deg yaw and
roll trade places (gimbal lock), and each jumps by up to 180 deg while the attitude itself moves
smoothly. The yaw loop and the flight reports therefore use the **heading**

    ``psi_h = 2 atan2(q_z, q_w)``  (wrapped to (-pi, pi]),

the angle of the *twist* of the attitude quaternion ``q = q_twist (x) q_swing`` about the world
vertical (swing-twist decomposition: ``q_twist`` a rotation about world z, ``q_swing`` about a
horizontal axis). It is defined for every attitude except a swing of exactly 180 deg (upside
down, ``q_w = q_z = 0``), is continuous through pitch -90 deg, and equals the Euler yaw whenever
roll or pitch is zero (then ``q_swing`` is the roll or pitch rotation itself). With both roll
``phi`` and pitch ``theta`` non-zero it differs from the Euler yaw by about
``-2 tan(theta/2) tan(phi/2)`` (0.6 deg at theta = -34 deg, phi = 2 deg).

``AttitudeEstimate`` keeps the Euler angles; :func:`heading_from_euler` recovers the heading from
them exactly (they are the same rotation) except at exactly |pitch| = 90 deg, where the Euler
triple itself has lost one angle. Angles in radians, world ENU, body FLU, counter-clockwise from
above positive (as the Euler yaw).
"""

from __future__ import annotations

import math

import numpy as np


def _wrap(angle):
    if isinstance(angle, np.ndarray):
        return np.angle(np.exp(1j * angle))
    return math.remainder(angle, 2.0 * math.pi)


def heading_from_quaternion(w, x, y, z):
    """Twist angle of the body->world quaternion ``(w, x, y, z)`` about world z [rad], in (-pi, pi].

    ``x`` and ``y`` do not enter: they are the swing. Accepts scalars or numpy arrays.
    """
    del x, y
    if isinstance(w, np.ndarray) or isinstance(z, np.ndarray):
        return _wrap(2.0 * np.arctan2(np.asarray(z, float), np.asarray(w, float)))
    if not (math.isfinite(w) and math.isfinite(z)):
        return math.nan
    return _wrap(2.0 * math.atan2(z, w))


def heading_from_euler(roll, pitch, yaw):
    """Heading (twist about world z) [rad] of the Z-Y-X Euler angles ``(roll, pitch, yaw)`` [rad].

    The w and z components of ``q = q_z(yaw) q_y(pitch) q_x(roll)`` (``madgwick.euler_to_quat``),
    then :func:`heading_from_quaternion`. Accepts scalars or numpy arrays of equal shape; a
    non-finite angle gives NaN.
    """
    if type(roll) is float and type(pitch) is float and type(yaw) is float:
        pass   # the per-message case (a node's callback): the scalar formulas below at once
    elif any(isinstance(v, np.ndarray) for v in (roll, pitch, yaw)):
        cr, sr = np.cos(0.5 * np.asarray(roll, float)), np.sin(0.5 * np.asarray(roll, float))
        cp, sp = np.cos(0.5 * np.asarray(pitch, float)), np.sin(0.5 * np.asarray(pitch, float))
        cy, sy = np.cos(0.5 * np.asarray(yaw, float)), np.sin(0.5 * np.asarray(yaw, float))
        return _wrap(2.0 * np.arctan2(cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy))
    if not (math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw)):
        return math.nan
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return _wrap(2.0 * math.atan2(cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy))
