"""The calibrated servo limits without ROS: pulses clamped inside, counted, limits rounded inwards,
empty limits named (airpulse_bridge.link.servo_limits)."""

from __future__ import annotations

import pytest

from airpulse_bridge.link.servo_limits import ServoLimits


def test_pulses_inside_pass_and_pulses_outside_are_clamped_and_counted():
    lim = ServoLimits((1000.0, 2000.0), (1100.0, 1900.0))
    assert lim.clamp([1500, 1500]) == ((1500, 1500), False)
    assert lim.clamp([999, 1950]) == ((1000, 1900), True)
    assert lim.clamp([65535, 0]) == ((2000, 1100), True)
    assert lim.clamped == 2


def test_limits_are_rounded_inwards_and_an_empty_range_is_named():
    lim = ServoLimits((1000.2, 1999.8), (1500.4, 1500.6))
    assert lim.limits == ((1001, 1999), (1501, 1500))
    assert lim.inverted() == [('right', (1501, 1500))]
    assert ServoLimits((500.0, 2500.0), (500.0, 2500.0)).inverted() == []


def test_a_pulse_pair_of_the_wrong_length_is_refused():
    lim = ServoLimits((500.0, 2500.0), (500.0, 2500.0))
    with pytest.raises(ValueError):
        lim.clamp([1500])
