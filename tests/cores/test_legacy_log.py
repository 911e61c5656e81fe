"""Legacy ground-station CSV reader: format, mounting, malformed files."""


import numpy as np
import pytest

from airpulse_bringup.analysis.errors import AnalysisError
from airpulse_bringup.analysis.legacy_log import MOUNTING_NOTE, read_legacy_csv
from tests.conftest import FLIGHT_LOG

TRIAL = FLIGHT_LOG
IMU_COLS = ['ax', 'ay', 'az', 'wx', 'wy', 'wz']


def _write(tmp_path, header, rows, name='log.csv'):
    path = tmp_path / name
    lines = [','.join(header)] + [','.join(r) for r in rows]
    path.write_text('\n'.join(lines) + '\n')
    return path


def _header(names):
    return [f'{n}_{s}' for n in names for s in 'xy']


def _row(t_ms, values):
    out = []
    for v in values:
        out += ['', ''] if v is None else [repr(float(t_ms)), repr(float(v))]
    return out


def test_pairs_blanks_first_row_and_units(tmp_path):
    names = IMU_COLS + ['roll_6', 'pitch_6', 'LRS_pitch', 'LRS_roll']
    rows = [
        _row(1000.0, [9, 9, 9, 9, 9, 9, 9, 9, 9, 9]),  # start-up artefact, dropped
        _row(1010.0, [0.1, -0.5, 1.0, 10.0, -20.0, 30.0, -10.0, 5.0, -8.0, 4.0]),
        _row(1020.0, [None, None, None, None, None, None, -11.0, 6.0, -8.5, 4.5]),
        _row(1030.0, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, None, None, None, None]),
    ]
    log = read_legacy_csv(_write(tmp_path, _header(names), rows))
    assert log.names == names
    t, y = log.signals['roll_6']
    np.testing.assert_allclose(t, [1.010, 1.020])
    np.testing.assert_allclose(y, [-10.0, -11.0])
    assert log.rows == 2
    t, acc = log.body_accel_mps2()
    np.testing.assert_allclose(t, [1.010, 1.030])
    np.testing.assert_allclose(acc[0], np.array([0.5, 0.1, 1.0]) * 9.80665)
    _, gyro = log.body_gyro_rad_s()
    np.testing.assert_allclose(gyro[0], np.radians([20.0, 10.0, 30.0]))
    np.testing.assert_allclose(log.body_pitch_rad()[1], np.radians([-10.0, -11.0]))
    np.testing.assert_allclose(log.body_roll_rad()[1], np.radians([-5.0, -6.0]))
    np.testing.assert_allclose(log.rls_pitch_rad()[1], np.radians([-8.0, -8.5]))
    np.testing.assert_allclose(log.rls_roll_rad()[1], np.radians([-4.0, -4.5]))
    assert 'forward = -ay' in MOUNTING_NOTE and '-pitch_6' in MOUNTING_NOTE


@pytest.mark.parametrize(('mutate', 'line', 'what'), [
    (lambda h, r: (h[:-1], r), 1, 'pairs'),
    (lambda h, r: (h[:2] + ['foo_x', 'bar_y'] + h[4:], r), 1, 'pair'),
    (lambda h, r: (h, r[:2] + [r[2][:-1]] + r[3:]), 4, 'fields'),
    (lambda h, r: (h, r[:2] + [r[2][:1] + ['abc'] + r[2][2:]] + r[3:]), 4, 'not a number'),
    (lambda h, r: (h, r[:1] + [r[1][:1] + [''] + r[1][2:]] + r[2:]), 3, 'blank but not its pair'),
])
def test_malformed_file_names_the_line(tmp_path, mutate, line, what):
    header = _header(['ax', 'ay'])
    rows = [_row(1000.0 + 10 * i, [0.1 * i, 0.2]) for i in range(4)]
    header, rows = mutate(header, rows)
    path = _write(tmp_path, header, rows)
    with pytest.raises(AnalysisError, match=rf'log\.csv:{line}: .*{what}'):
        read_legacy_csv(path)


def test_empty_and_missing_file(tmp_path):
    empty = tmp_path / 'empty.csv'
    empty.write_text('')
    with pytest.raises(AnalysisError, match='empty.csv:1: empty'):
        read_legacy_csv(empty)
    with pytest.raises(AnalysisError, match='cannot open'):
        read_legacy_csv(tmp_path / 'nope.csv')


def test_real_flight_log_matches_documented_facts():
    log = read_legacy_csv(TRIAL)
    assert log.rows == 1983
    t, pitch = log.body_pitch_rad()
    assert np.all(np.diff(t) > 0)
    assert abs(np.degrees(pitch).std() - 24.4) < 0.5
    assert abs(np.degrees(log.rls_pitch_rad()[1]).std() - 9.8) < 0.5
    target = log.signals['Target_pitch'][1]
    assert target.min() == pytest.approx(-34.0) and target.max() == pytest.approx(-6.0)
    # Mounting check at rest (first 0.3 s, before flapping): accelerometer tilt
    # in body FLU agrees with the onboard pitch and with roll = -pitch_6.
    ta, acc = log.body_accel_mps2()
    n = 30
    acc_pitch = np.degrees(np.arctan2(-acc[:n, 0], acc[:n, 2])).mean()
    acc_roll = np.degrees(np.arctan2(acc[:n, 1], acc[:n, 2])).mean()
    assert acc_pitch == pytest.approx(np.degrees(np.interp(ta[:n], t, pitch)).mean(), abs=1.5)
    tr, roll = log.body_roll_rad()
    assert acc_roll == pytest.approx(np.degrees(np.interp(ta[:n], tr, roll)).mean(), abs=1.5)


def test_real_log_gyro_wraps_and_unwrap_restores_pitch_rate():
    log = read_legacy_csv(TRIAL)
    t, raw = log.body_gyro_rad_s()
    _, fixed = log.body_gyro_rad_s(unwrap=True)
    tp, pitch = log.body_pitch_rad()
    rate = np.gradient(np.interp(t, tp, pitch), t)
    assert np.corrcoef(rate, raw[:, 1])[0, 1] < 0.3        # as logged: wrapped, useless
    assert np.corrcoef(rate, fixed[:, 1])[0, 1] > 0.95     # unwrapped: follows d(pitch)/dt
    step = np.radians(655.36)
    k = (fixed - raw) / step
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)  # only whole wrap periods added
    assert np.count_nonzero(np.round(k[:, 1])) > 200


def test_flapping_interval_is_where_either_servo_leaves_its_parked_pulse(tmp_path):
    rows = [_row(1000.0, [1400, 1600]),           # start-up row, dropped
            _row(1010.0, [1400, 1600]),
            _row(1020.0, [1449, 1600]),            # within 50 us of parked: not flapping
            _row(1030.0, [1400, 1700]),            # right servo driven
            _row(1040.0, [1300, 1600]),
            _row(1050.0, [1400, 1550])]            # 50 us exactly: parked
    log = read_legacy_csv(_write(tmp_path, _header(['pwm1', 'pwm2']), rows))
    assert log.flapping_interval() == pytest.approx((1.03, 1.04))
    parked = read_legacy_csv(_write(tmp_path, _header(['pwm1', 'pwm2']), rows[:3], name='parked.csv'))
    with pytest.raises(AnalysisError, match='never leave their parked pulses: no flight'):
        parked.flapping_interval()
