"""EstimatorCore: the estimator node's input policy as plain unit tests (times passed in)."""

import math

import pytest

from airpulse_estimator.core import EstimatorCore

G = 9.80665
PARAMS = {
    'gain': 0.1, 'zeta': 0.0, 'use_mag': True, 'world_frame': 'enu', 'constant_dt': 0.0,
    'sensor_to_body_rpy_deg': [0.0, 0.0, 0.0], 'mag_bias_x': 0.0, 'mag_bias_y': 0.0, 'mag_bias_z': 0.0,
    'gyro_saturation_deg_s': 1990.0, 'max_dt': 0.1, 'time_jump_reset': 1.0, 'max_stamp_lead': 0.05,
    'rls_pitch': True, 'rls_roll': True, 'rls_frequency_hz': 3.25, 'rls_forgetting': 0.97, 'rls_p0': 100.0,
    'rls_p_max': 1.0e4, 'rls_use_cpg_phase': True, 'rls_cpg_timeout': 0.1, 'mag_timeout': 0.1,
    'baro_reference_samples': 2,
}


def core(**changes):
    return EstimatorCore.from_params({**PARAMS, **changes})


def test_the_cpg_phase_is_used_while_fresh_on_receive_time_and_armed():
    c = core()
    assert c.phase(10.0, rx=10.0) is None                      # no CPG state yet
    assert c.on_cpg(1.0, 1.2, 20.0, 20.0, stamp=10.0, armed=True, rx=10.0)
    # extrapolated to the IMU stamp with the mean rate, whatever the receive delay
    assert c.phase(10.01, rx=10.05) == pytest.approx(1.1 + 20.0 * 0.01)
    assert c.phase(10.01, rx=10.2) is None                     # received 0.2 s ago: stale
    assert c.cpg_used == 1
    c.on_cpg(1.0, 1.2, 20.0, 20.0, stamp=10.3, armed=False, rx=10.3)
    assert c.phase(10.31, rx=10.31) is None                    # disarmed: the fixed regressor
    c.set_parameter('rls_use_cpg_phase', False)
    c.on_cpg(1.0, 1.2, 20.0, 20.0, stamp=10.4, armed=True, rx=10.4)
    assert c.phase(10.41, rx=10.41) is None


def test_the_lead_of_the_extrapolation_is_bounded_by_the_timeout():
    c = core()
    c.on_cpg(0.0, 0.0, 10.0, 10.0, stamp=5.0, armed=True, rx=10.0)   # a stamp far in the past
    assert c.phase(10.0, rx=10.0) == pytest.approx(10.0 * 0.1)


def test_a_non_finite_cpg_state_is_counted_and_ignored():
    c = core()
    assert not c.on_cpg(math.nan, 0.0, 1.0, 1.0, stamp=1.0, armed=True, rx=1.0)
    assert c.cpg is None and c.counters['dropped_nonfinite_msgs'] == 1


def test_the_magnetometer_is_used_while_fresh_on_receive_time():
    c = core()
    c.on_mag((0.0, 2e-5, -4e-5), rx=1.0)
    assert c.mag(1.05) == (0.0, 2e-5, -4e-5)
    assert c.mag(1.2) is None
    assert core(use_mag=False).mag(1.0) is None
    c.on_imu(1.2, (0.0, 0.0, 0.0), (0.0, 0.0, G), rx=1.2)
    assert c.counters['mag_rejected'] == 1                     # stale: the 6-axis update, counted
    c.on_imu(1.21, (0.0, 0.0, 0.0), (0.0, 0.0, G), rx=1.21)
    assert c.counters['published'] == 2


def test_an_imu_sample_stamped_ahead_of_its_receipt_is_dropped():
    c = core()
    assert not c.on_imu(1.2, (0.0, 0.0, 0.0), (0.0, 0.0, G), rx=1.0)
    assert c.counters['stamp_ahead'] == 1


def test_altitude_after_the_reference_samples():
    c = core()
    assert c.on_baro(100_000.0) is None and c.on_baro(100_000.0) == pytest.approx(0.0)
    assert c.on_baro(math.nan) is None and c.counters['baro_rejected'] == 1
    assert c.baro_samples == 3


def test_run_time_parameters_reach_the_filter():
    c = core()
    c.set_parameter('gain', 0.3)
    c.set_parameter('mag_timeout', 0.5)
    assert c.estimator.filter.gain == 0.3 and c.mag_timeout == 0.5
