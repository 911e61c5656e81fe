"""Heading as the twist about the world vertical (airpulse_estimator.heading), ROS-free."""

import math

import numpy as np
import pytest

from airpulse_estimator.heading import heading_from_euler, heading_from_quaternion
from airpulse_estimator.madgwick import euler_to_quat, quat_multiply, quat_to_euler

DEG = math.pi / 180.0


def _about_z(angle):
    return (math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle))


def _wrapped_diff(a, b):
    return math.remainder(a - b, 2.0 * math.pi)


@pytest.mark.parametrize('yaw_deg', [-179.0, -90.0, 0.0, 45.0, 170.0])
def test_heading_is_euler_yaw_without_roll_or_without_pitch(yaw_deg):
    for roll, pitch in ((0.0, -34.0), (0.0, -89.0), (25.0, 0.0), (0.0, 60.0)):
        h = heading_from_euler(roll * DEG, pitch * DEG, yaw_deg * DEG)
        assert _wrapped_diff(h, yaw_deg * DEG) == pytest.approx(0.0, abs=1e-12)


def test_heading_turns_with_a_rotation_about_the_world_vertical():
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        turn = rng.uniform(-math.pi, math.pi)
        q2 = quat_multiply(_about_z(turn), tuple(q))
        assert _wrapped_diff(heading_from_quaternion(*q2), heading_from_quaternion(*q)) == \
            pytest.approx(turn, abs=1e-9)
        # the Euler triple is the same rotation: the heading survives the round trip
        assert _wrapped_diff(heading_from_euler(*quat_to_euler(*q)), heading_from_quaternion(*q)) == \
            pytest.approx(0.0, abs=1e-9)


def test_heading_continuous_where_euler_yaw_jumps_near_minus_90_pitch():
    """A wingbeat swing of pitch -34 +- 70 deg (through -90) with 3 deg roll, heading 30 deg."""
    t = np.linspace(0.0, 1.0, 401)
    pitch = (-34.0 - 70.0 * np.sin(2.0 * math.pi * t)) * DEG
    roll = (math.cos(1.5 * DEG), math.sin(1.5 * DEG), 0.0, 0.0)
    q_body = [quat_multiply(quat_multiply(_about_z(30.0 * DEG),
                                          (math.cos(0.5 * p), 0.0, math.sin(0.5 * p), 0.0)),
                            roll) for p in pitch]
    euler = np.array([quat_to_euler(*q) for q in q_body])
    yaw_jump = np.max(np.abs(np.angle(np.exp(1j * np.diff(euler[:, 2])))))
    assert yaw_jump > 170.0 * DEG                                   # the Euler yaw flips ...
    h = heading_from_euler(euler[:, 0], euler[:, 1], euler[:, 2])
    assert isinstance(h, np.ndarray) and h.shape == t.shape
    assert np.max(np.abs(np.diff(h))) < 0.5 * DEG                   # ... the heading does not
    assert np.max(np.abs(h - 30.0 * DEG)) < 5.0 * DEG
    scalar = [heading_from_euler(*map(float, e)) for e in euler]
    assert np.allclose(scalar, h, atol=1e-12)


def test_heading_range_and_round_trip_through_euler_to_quat():
    for yaw in (-math.pi, -3.0, 0.5, math.pi):
        q = euler_to_quat(0.1, -0.6, yaw)
        h = heading_from_quaternion(*q)
        assert -math.pi <= h <= math.pi
        assert h == pytest.approx(heading_from_euler(0.1, -0.6, yaw), abs=1e-12)


def test_non_finite_angles_give_nan():
    assert math.isnan(heading_from_euler(0.0, math.nan, 0.0))
    assert math.isnan(heading_from_euler(0.0, 0.0, math.inf))
    assert math.isnan(heading_from_quaternion(math.nan, 0.0, 0.0, 0.0))
