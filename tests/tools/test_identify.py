"""identify: closed-loop continuous-time OE identification (paper Methods
"Closed-loop system identification"), on synthetic data of a known model and on
the paper's own flight log."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import signal

from airpulse_bringup.analysis import identify as ident
from airpulse_bringup.analysis import oe
from airpulse_bringup.flight.cli import main as airpulse
from tests.conftest import FLIGHT_LOG
from tests.tools.test_reader import stamp, write_test_bag

LOG = FLIGHT_LOG

DT = 0.01
TRUE_POLES = np.array([-8.0, -1.0 + 3.0j, -1.0 - 3.0j])
TRUE_ZEROS = np.array([-2.0, -5.0])
TRUE_DELAY = 7


def _true_model():
    den = np.real(np.poly(TRUE_POLES))
    num = 0.9 * np.poly(TRUE_ZEROS) * den[-1] / np.prod(TRUE_ZEROS)
    return num, den


def _reference(n=2000, seed=1):
    """Piecewise-constant pitch reference between -34 and -6 deg (like the legacy flights)."""
    rng = np.random.default_rng(seed)
    levels = rng.uniform(-34, -6, size=n // 150 + 1)
    return np.repeat(levels, 150)[:n]


def _synthetic(noise=0.5, seed=1):
    num, den = _true_model()
    v = _reference(seed=seed)
    y = oe.simulate_oe(num, den, v, DT, delay=TRUE_DELAY, v0=-20.0, y0=-18.0, x0=[2.0, 0.0, 0.0])
    return v, y + np.random.default_rng(seed + 10).normal(scale=noise, size=len(y))


def test_simulation_is_zoh_state_space_with_delay_and_offsets():
    num, den = _true_model()
    v = _reference(400)
    y = oe.simulate_oe(num, den, v, DT, delay=5, v0=-20.0, y0=3.0)
    # independent reference: scipy's ZOH discretisation of tf2ss, simulated by dlsim
    sysd = signal.cont2discrete(signal.tf2ss(num, den), DT, method='zoh')
    u = np.r_[np.full(5, v[0]), v[:-5]] + 20.0
    _, yref, _ = signal.dlsim(sysd[:4] + (DT,), u)
    assert np.allclose(y, 3.0 + yref[:, 0], atol=1e-9)
    # a free response from x0 (observable canonical: y = x[0]) decays at the poles' rate
    yf = oe.simulate_oe(num, den, np.zeros(400), DT, x0=[1.0, 0.0, 0.0])
    assert yf[0] == pytest.approx(1.0) and abs(yf[-1]) < 0.05


def test_fit_percent_and_rmse():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert oe.fit_percent(y, y) == pytest.approx(100.0)
    assert oe.fit_percent(y, np.full(4, 2.5)) == pytest.approx(0.0)
    assert oe.rmse(y, y + 2.0) == pytest.approx(2.0)


def test_arx_prescreen_finds_the_delay():
    v, y = _synthetic()
    arx = oe.arx_prescreen(v, y, DT, orders=(2, 3), delays=range(0, 21))
    assert arx['delays'][0]['delay'] in (TRUE_DELAY - 1, TRUE_DELAY, TRUE_DELAY + 1)


def test_identify_recovers_poles_and_delay():
    """Acceptance: known 3-pole/2-zero model with delay, offsets, noise -> poles within 5 %,
    delay exact, ranked first by BIC against a 2-pole/1-zero candidate."""
    v, y = _synthetic()
    res = ident.identify(v, y, DT, orders=((2, 1), (3, 2)), max_delay=15, delays_per_order=2)
    best = res.best
    assert (best.model.n, best.model.m) == (3, 2)
    assert best.model.delay == TRUE_DELAY
    got = best.model.poles
    for p in TRUE_POLES:
        assert np.min(np.abs(got - p)) / abs(p) < 0.05, (p, got)
    assert best.model.stable
    assert best.fit_pct > 90.0
    assert best.rmse < 0.6                      # the injected noise is 0.5
    # the steady-state map y0 + M(0)(v - v0) reproduces the true operating point
    m = best.model
    assert m.y0 + m.dc_gain * (-6.0 - m.v0) == pytest.approx(-18.0 + 0.9 * (-6.0 + 20.0), abs=0.5)
    bics = [c.bic for c in res.candidates]
    assert bics == sorted(bics) and len(res.candidates) >= 4


def test_identify_rejects_bad_data():
    with pytest.raises(ValueError, match='constant'):
        ident.identify(np.ones(500), np.random.default_rng(0).normal(size=500), DT)
    with pytest.raises(ValueError, match='finite'):
        ident.identify(np.r_[np.nan, np.zeros(499)], np.zeros(500), DT)
    with pytest.raises(ValueError, match='m < n'):
        oe.fit_oe(np.arange(100.0), np.arange(100.0), DT, 2, 2, 0)


def _bag(tmp_path):
    num, den = _true_model()
    v = _reference(1500, seed=3)
    y = oe.simulate_oe(num, den, v, DT, delay=TRUE_DELAY, v0=-20.0, y0=-18.0)
    y = y + np.random.default_rng(4).normal(scale=0.1, size=len(y))
    t0 = 1_760_000_000_000_000_000
    ts = [t0 + k * 10_000_000 for k in range(len(v))]
    sp = [(t, {'header': {'stamp': stamp(t)}, 'pitch': float(np.radians(x)), 'yaw': 0.0, 'track_yaw': False})
          for t, x in zip(ts, v, strict=True)]
    att = [(t + 1000, {'header': {'stamp': stamp(t)}, 'pitch_slow': float(np.radians(x))})
           for t, x in zip(ts, y, strict=True)]
    return write_test_bag(tmp_path / 'flight', {
        'attitude/setpoint': ('airpulse_msgs/msg/AttitudeSetpoint', sp),
        'attitude': ('airpulse_msgs/msg/AttitudeEstimate', att)})


@pytest.mark.slow   # among the slowest of tests/tools: make test runs it, make test-fast not
def test_command_on_a_bag_writes_json_and_plot(tmp_path, capsys):
    bag = _bag(tmp_path)
    data = ident.load_io(bag, 'pitch', 'reference')
    assert data.dt == pytest.approx(DT) and data.input_name == 'attitude/setpoint.pitch'
    assert -34.5 < data.v.min() and data.v.max() < -5.5                 # radians in the bag -> degrees
    out, png = tmp_path / 'id.json', tmp_path / 'id.png'
    rc = ident.main([str(bag), '--axis', 'pitch', '--orders', '3/2', '--max-delay', '0.15',
                     '--delays-per-order', '1', '--json', str(out), '--plot', str(png)])
    assert rc == 0
    doc = json.loads(out.read_text())
    ch = doc['chosen']
    assert ch['delay_samples'] == TRUE_DELAY and ch['stable'] and ch['fit_pct'] > 90
    assert doc['units']['output'] == 'deg' and doc['runners_up']
    assert png.stat().st_size > 10_000
    text = capsys.readouterr().out
    assert 'chosen T_pitch(s)' in text and 'asymptotically stable' in text
    # a bag without the command topics: a clear error, exit 2
    assert airpulse(['identify', str(bag), '--input', 'command']) == 2
    assert 'control/status' in capsys.readouterr().err


# The flapping interval of the example log (servo pulses away from the parked 1400/1600 us):
# 4.90..18.31 s after the first sample; before it the robot is not flying, after it the
# log records the fall (pitch to +8 deg under a -15 deg reference).
FLAPPING = (4.9, 18.3)


@pytest.mark.slow
def test_paper_flight_log_pitch_offset_trial2():
    """Acceptance: Target_pitch -> LRS_pitch of the paper's trial over its flapping interval
    gives a stable model whose fit is comparable with the paper's table (55.77 %, RMSE
    3.398 deg); measured here: 3 poles / 2 zeros, 53.9 %, 3.56 deg."""
    data = ident.load_io(LOG, 'pitch', 'reference', *FLAPPING)
    assert data.input_name == 'Target_pitch' and data.output_name == 'LRS_pitch'
    assert len(data.t) == 1341 and data.dt == pytest.approx(0.01)
    res = ident.identify(data.v, data.y, data.dt, max_delay=30)
    best = res.best
    assert best.model.stable
    assert (best.model.n, best.model.m) == (3, 2)
    assert 50.0 < best.fit_pct < 62.0
    assert 3.0 < best.rmse < 4.2
    # over [8, 18] s (tracking only) the dominant closed-loop pole and lead zero are like the
    # paper's -2.244 and -3.605
    data = ident.load_io(LOG, 'pitch', 'reference', 8.0, 18.0)
    best = ident.identify(data.v, data.y, data.dt, max_delay=30).best
    assert best.model.stable and 50.0 < best.fit_pct < 62.0
    slow_p = [p for p in best.model.poles if abs(p) < 10]
    slow_z = [z for z in best.model.zeros if abs(z) < 10]
    assert any(-3.0 < p.real < -1.2 and abs(p.imag) < 1e-6 for p in slow_p), best.model.poles
    assert any(-4.5 < z.real < -2.0 and abs(z.imag) < 1e-6 for z in slow_z), best.model.zeros


def test_imported_legacy_bag_gives_the_csv_result(tmp_path, capsys):
    """Works on imported legacy logs: `airpulse import-csv` then `airpulse identify` on the bag
    (attitude/setpoint -> legacy/attitude.pitch_slow; legacy/modulation.delta_s for G_u)."""
    import_csv = pytest.importorskip('airpulse_bringup.analysis.import_csv')
    bag = tmp_path / 'trial2'
    assert import_csv.main([str(LOG), str(bag)]) == 0
    capsys.readouterr()
    data = ident.load_io(bag, 'pitch', 'reference', *FLAPPING)
    assert data.output_name == 'legacy/attitude.pitch_slow'
    csv_data = ident.load_io(LOG, 'pitch', 'reference', *FLAPPING)
    # the importer stamps legacy/attitude with the Euler packet's receive time (LRS_pitch held
    # from the controller packet), a few ms from the CSV's LRS_pitch_x: nearly the same series
    assert np.allclose(data.v, csv_data.v, atol=1e-3)
    assert np.sqrt(np.mean((data.y - csv_data.y) ** 2)) < 0.2
    out = tmp_path / 'gu.json'
    assert ident.main([str(bag), '--input', 'command', '--start', '4.9', '--end', '18.3',
                       '--orders', '3/1', '--json', str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc['model'] == 'G_u' and doc['input_signal'] == 'legacy/modulation.delta_s'
    ch = doc['chosen']
    # stroke offset up -> nose-down pitch (paper Fig. 4F): positive static gain, deg/deg
    assert ch['stable'] and ch['dc_gain'] > 0 and ch['fit_pct'] > 50


def test_command_input_star_channel_is_dimensionless(tmp_path):
    """G_u from control/modulation: on the STAR channel the command is A_s (no degrees)."""
    num, den = _true_model()
    a = np.repeat(np.random.default_rng(7).uniform(-0.3, 0.3, size=10), 100)
    y = oe.simulate_oe(num, den, a, DT, delay=3, y0=-20.0) + 0.05 * np.random.default_rng(8).normal(
        size=len(a))
    t0 = 1_760_000_000_000_000_000
    ts = [t0 + k * 10_000_000 for k in range(len(a))]
    mod = [(t, {'header': {'stamp': stamp(t)}, 'channel': 1, 'armed': True, 'a_s': float(x), 'delta_s': 0.0})
           for t, x in zip(ts, a, strict=True)]
    att = [(t, {'header': {'stamp': stamp(t)}, 'pitch_slow': float(np.radians(x))})
           for t, x in zip(ts, y, strict=True)]
    bag = write_test_bag(tmp_path / 'star', {'control/modulation': ('airpulse_msgs/msg/Modulation', mod),
                                             'attitude': ('airpulse_msgs/msg/AttitudeEstimate', att)})
    data = ident.load_io(bag, 'pitch', 'command')
    assert data.input_name == 'control/modulation.a_s' and data.units_in == '-'
    assert np.allclose(data.v, a) and np.allclose(data.y, y, atol=1e-9)
    assert any('STAR' in n for n in data.notes)


# -- model selection the paper would accept ---------------------------------------------------

def _candidate(poles, bic):
    den = np.real(np.poly(poles))
    model = oe.OEModel(num=np.array([den[-1]]), den=den, delay=0, dt=DT, v0=0.0, y0=0.0,
                       x0=np.zeros(len(poles)))
    return oe.Candidate(model=model, fit_pct=80.0, rmse=1.0, bic=bic, cost=1.0, n_params=4, success=True)


def test_stable_candidates_rank_first_best_unstable_apart():
    """The paper's Table holds only stable models: a stable candidate is chosen over an unstable
    one of lower BIC; the best unstable one is reported apart."""
    unstable_best = _candidate([0.05 + 2.7j, 0.05 - 2.7j], -500.0)
    unstable = _candidate([0.2, -1.0], -400.0)
    stable_a = _candidate([-0.8, -0.02 + 2.7j, -0.02 - 2.7j], -300.0)
    stable_b = _candidate([-1.0, -2.0], -350.0)
    ranked = ident.rank_candidates([unstable, stable_a, unstable_best, stable_b])
    res = ident.Identification(candidates=ranked)
    assert [c.bic for c in res.candidates] == [-350.0, -300.0, -500.0, -400.0]
    assert res.best is stable_b and res.best.model.stable
    assert res.best_unstable is unstable_best
    only_unstable = ident.Identification(candidates=ident.rank_candidates([unstable, unstable_best]))
    assert only_unstable.best is unstable_best
    assert ident.Identification(candidates=[stable_a]).best_unstable is None


# the paper's STAR yaw closed loop (Table closed_loop_identification): 3 poles / 1 zero
YAW_STAR_POLES = np.array([-0.7071, -0.3423 + 1.723j, -0.3423 - 1.723j])
YAW_STAR_ZERO = -2.081


def _yaw_star_model():
    den = np.real(np.poly(YAW_STAR_POLES))
    num = np.array([1.0, -YAW_STAR_ZERO]) * den[-1] / -YAW_STAR_ZERO     # unit static gain
    return num, den


def test_default_orders_include_3_1_and_recover_a_known_3_1_loop():
    assert (3, 1) in ident.DEFAULT_ORDERS
    num, den = _yaw_star_model()
    rng = np.random.default_rng(5)
    v = np.repeat(rng.uniform(-60.0, 60.0, size=12), 250)                 # 30 s of heading steps
    y = oe.simulate_oe(num, den, v, DT, delay=5, v0=0.0, y0=0.0) + rng.normal(scale=0.5, size=len(v))
    res = ident.identify(v, y, DT, max_delay=10, delays_per_order=1)
    assert res.best.model.n == 3 and res.best.model.stable and res.best.fit_pct > 90.0
    c31 = next(c for c in res.candidates if (c.model.n, c.model.m) == (3, 1))
    for model in (res.best.model, c31.model):
        for p in YAW_STAR_POLES:
            assert np.min(np.abs(model.poles - p)) / abs(p) < 0.05, (p, model.poles)
    assert c31.model.zeros[0] == pytest.approx(YAW_STAR_ZERO, rel=0.1)


def test_yaw_crossing_180_is_unwrapped_before_fitting(tmp_path, capsys):
    """A turn across +-180 deg (the bag holds wrapped radians): the data come out continuous, on
    the reference's turn, and the fit recovers the loop with offsets near the flown headings."""
    num, den = _yaw_star_model()
    rng = np.random.default_rng(6)
    v = 180.0 + np.repeat(rng.uniform(-50.0, 50.0, size=10), 250)         # headings 130..230 deg
    y = oe.simulate_oe(num, den, v, DT, delay=5, v0=v[0], y0=v[0]) + rng.normal(scale=0.3, size=len(v))
    wrap = lambda deg: float(np.angle(np.exp(1j * np.radians(deg))))     # noqa: E731
    t0 = 1_760_000_000_000_000_000
    ts = [t0 + k * 10_000_000 for k in range(len(v))]
    sp = [(t, {'header': {'stamp': stamp(t)}, 'pitch': -0.3, 'yaw': wrap(x), 'track_yaw': True})
          for t, x in zip(ts, v, strict=True)]
    att = [(t + 1000, {'header': {'stamp': stamp(t)}, 'yaw': wrap(x), 'pitch': -0.6, 'roll': 0.0})
           for t, x in zip(ts, y, strict=True)]
    bag = write_test_bag(tmp_path / 'turn', {
        'attitude/setpoint': ('airpulse_msgs/msg/AttitudeSetpoint', sp),
        'attitude': ('airpulse_msgs/msg/AttitudeEstimate', att)})
    data = ident.load_io(bag, 'yaw', 'reference')
    assert np.max(np.abs(np.diff(data.y))) < 10.0 and np.max(np.abs(np.diff(data.v))) <= 100.0
    assert data.v[0] == pytest.approx(v[0] if v[0] <= 180.0 else v[0] - 360.0, abs=1e-6)
    assert np.sqrt(np.mean((data.y - data.v) ** 2)) < 30.0              # output on the reference's turn
    out = tmp_path / 'yaw.json'
    assert ident.main([str(bag), '--axis', 'yaw', '--orders', '3/1', '--max-delay', '0.1',
                       '--delays-per-order', '1', '--json', str(out)]) == 0
    ch = json.loads(out.read_text())['chosen']
    assert ch['stable'] and ch['fit_pct'] > 90.0
    assert abs(ch['v0'] - data.v[0]) < 5.0 or abs(ch['y0'] - data.y[0]) < 5.0
    poles = np.array([complex(*q) if isinstance(q, list) else complex(q) for q in ch['poles']])
    for p in YAW_STAR_POLES:
        assert np.min(np.abs(poles - p)) / abs(p) < 0.1, (p, poles)
    assert 'yaw unwrapped' in ' '.join(json.loads(out.read_text())['notes'])
