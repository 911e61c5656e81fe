"""Wing-servo calibration: angle <-> pulse, mechanical limits, defaults checked against the legacy log."""

import csv
import gzip
import math

import numpy as np
import pytest

from airpulse_cpg.servo import LEFT_DEFAULT, RIGHT_DEFAULT, ServoCalibration
from tests.conftest import FLIGHT_LOG

LOG = FLIGHT_LOG


def test_angle_to_pulse_and_back():
    cal = ServoCalibration(neutral_us=1500.0, us_per_rad=1000.0, direction=1)
    assert cal.angle_to_pulse(0.0) == (1500, False)
    assert cal.angle_to_pulse(0.25) == (1750, False)
    assert cal.pulse_to_angle(1750) == pytest.approx(0.25)
    rev = ServoCalibration(neutral_us=1600.0, us_per_rad=1000.0, direction=-1)
    assert rev.angle_to_pulse(0.25) == (1350, False)
    for angle in np.linspace(-0.8, 0.8, 17):
        pulse, _ = rev.angle_to_pulse(float(angle))
        assert rev.pulse_to_angle(pulse) == pytest.approx(angle, abs=0.5 / 1000.0)


def test_mechanical_limits_after_calibration():
    cal = ServoCalibration(neutral_us=1400.0, us_per_rad=1000.0, direction=-1, min_us=900.0, max_us=2000.0)
    lo, hi = cal.angle_limits()
    assert (lo, hi) == pytest.approx((-0.6, 0.5))          # direction -1: max_us is the lowest angle
    assert cal.limit_angle(0.7) == (pytest.approx(0.5), True)
    assert cal.angle_to_pulse(0.7) == (900, True)
    assert cal.angle_to_pulse(-5.0) == (2000, True)
    assert cal.angle_to_pulse(0.1) == (1300, False)


def test_nan_never_reaches_a_pulse():
    with pytest.raises(ValueError, match='finite'):
        LEFT_DEFAULT.angle_to_pulse(math.nan)
    with pytest.raises(ValueError, match='finite'):
        LEFT_DEFAULT.pulse_to_angle(math.inf)


@pytest.mark.parametrize('kwargs, word', [
    ({'direction': 0}, 'direction'), ({'us_per_rad': -3.0}, 'us_per_rad'),
    ({'min_us': 2000.0, 'max_us': 1000.0}, 'min_us'), ({'neutral_us': 2600.0}, 'neutral_us'),
    ({'max_us': 3000.0}, 'max_us'), ({'neutral_us': math.nan}, 'neutral_us'),
])
def test_bad_calibration_rejected(kwargs, word):
    with pytest.raises(ValueError, match=word):
        ServoCalibration(**kwargs)


def _log_pulses():
    with gzip.open(LOG, 'rt', newline='') as f:
        reader = csv.reader(f)
        header = next(reader)
        i1, i2 = header.index('pwm1_y'), header.index('pwm2_y')
        rows = [r for r in reader][1:]                       # first row: start-up artefact
    p = [(float(r[i1]), float(r[i2])) for r in rows if r[i1] and r[i2]]
    return np.array(p)


def test_defaults_reproduce_the_legacy_log():
    """Default calibration vs the board's own pulses (servo.py docstring)."""
    p = _log_pulses()
    parked = (p[:, 0] == 1400) & (p[:, 1] == 1600)
    assert parked.sum() > 100                                  # disarmed: the neutral pulses
    flap = p[~parked]
    assert len(flap) > 1000
    assert (LEFT_DEFAULT.neutral_us, RIGHT_DEFAULT.neutral_us) == (1400.0, 1600.0)
    # 11 us per servo degree about those neutrals
    assert np.all((flap[:, 0] - 1400) % 11 == 0) and np.all((flap[:, 1] - 1600) % 11 == 0)
    # mirror-symmetric wings: opposite servo senses (pwm1 + pwm2 constant)
    assert np.std(flap.sum(axis=1)) < 5.0
    assert LEFT_DEFAULT.direction == -RIGHT_DEFAULT.direction
    # half-range 704 us at the nominal amplitude zeta = 45 deg
    half_range = (np.percentile(flap[:, 0], 99) - np.percentile(flap[:, 0], 1)) / 2.0
    assert LEFT_DEFAULT.us_per_rad * math.radians(45.0) == pytest.approx(half_range, rel=0.1)
    # the log's pulses lie within the default limits
    assert flap.min() >= LEFT_DEFAULT.min_us and flap.max() <= LEFT_DEFAULT.max_us
