"""Wingbeat-harmonic RLS (paper Methods "Online pitch estimation using recursive least squares")."""

import math

import numpy as np
import pytest

from airpulse_bringup.analysis.legacy_log import read_legacy_csv
from airpulse_estimator.rls import HarmonicRLS
from tests.conftest import FLIGHT_LOG

TRIAL = FLIGHT_LOG


def test_reproduces_the_boards_rls_on_the_real_flight():
    """Acceptance: fed the log's body pitch (roll_6), c matches LRS_pitch, RMSE <= 2.5 deg after 1 s."""
    log = read_legacy_csv(TRIAL)
    t, pitch = log.body_pitch_rad()
    t_ref, ref = log.rls_pitch_rad()
    rls = HarmonicRLS(frequency_hz=3.25, forgetting=0.97)   # the node's defaults
    c = np.array([rls.update(tk, yk)[0] for tk, yk in zip(t.tolist(), pitch.tolist(), strict=True)])
    # LRS_pitch is logged on (almost) the same rows; compare at its own stamps
    keep = t_ref - t[0] > 1.0
    err = np.degrees(np.interp(t_ref[keep], t, c) - ref[keep])
    rmse = float(np.sqrt(np.mean(err ** 2)))
    assert rmse <= 2.5, rmse
    # and the slow part is genuinely slow: its spread is that of LRS_pitch, far below the raw pitch's
    assert np.degrees(np.std(c[t - t[0] > 1.0])) == pytest.approx(9.8, abs=1.5)
    assert np.degrees(np.std(pitch)) > 20.0


def test_pair_matches_two_single_fits_and_recovers_synthetic_harmonic():
    f = 3.25
    t = np.arange(0.0, 10.0, 0.01)
    w = 2 * math.pi * f
    y0 = 0.3 * np.sin(w * t) - 0.2 * np.cos(w * t) - 0.4
    y1 = -0.1 * np.sin(w * t) + 0.05 * np.cos(w * t) + 0.2
    one, two, pair = HarmonicRLS(f, 0.97), HarmonicRLS(f, 0.97), HarmonicRLS(f, 0.97)
    for tk, a, b in zip(t.tolist(), y0.tolist(), y1.tolist(), strict=True):
        r0 = one.update(tk, a)
        r1 = two.update(tk, b)
        rp = pair.update_pair(tk, a, b)
        np.testing.assert_allclose(rp, r0 + r1, rtol=1e-9, atol=1e-12)
    c, a, b = one.estimate
    assert (c, a, b) == pytest.approx((-0.4, 0.3, -0.2), abs=1e-6)
    amp, ph = HarmonicRLS.harmonic(a, b)
    assert amp == pytest.approx(math.hypot(0.3, 0.2), abs=1e-6)
    assert ph == pytest.approx(math.atan2(-0.2, 0.3), abs=1e-5)
    assert pair.estimate1 == pytest.approx((0.2, -0.1, 0.05), abs=1e-6)


def test_adaptive_regressor_tracks_the_mean_under_a_varying_wingbeat():
    """Under STAR-like modulation the wingbeat is not a fixed sinusoid: with the CPG phase the
    mean is recovered; a fixed-frequency regressor leaks the harmonic into c."""
    dt = 0.01
    t = np.arange(0.0, 20.0, dt)
    rate = 2 * math.pi * 3.25 * (1.0 + 0.25 * np.sin(2 * math.pi * 0.5 * t))  # frequency wanders +-25 %
    phase = np.cumsum(rate) * dt
    mean = np.radians(np.where(t < 10.0, -30.0, -10.0))
    y = mean + np.radians(30.0) * np.sin(phase + 0.7)
    fixed, adaptive = HarmonicRLS(3.25, 0.97), HarmonicRLS(3.25, 0.97)
    c_fixed = np.array([fixed.update(tk, yk)[0] for tk, yk in zip(t.tolist(), y.tolist(), strict=True)])
    c_adapt = np.array([adaptive.update(tk, yk, phase=pk)[0]
                        for tk, yk, pk in zip(t.tolist(), y.tolist(), phase.tolist(), strict=True)])
    settled = ((t > 2.0) & (t < 10.0)) | (t > 12.0)
    err_adapt = np.degrees(np.abs(c_adapt - mean)[settled]).max()
    err_fixed = np.degrees(np.abs(c_fixed - mean)[settled]).max()
    assert err_adapt < 0.5, (err_adapt, err_fixed)
    assert err_fixed > 3.0 * err_adapt


def test_covariance_stays_bounded_and_symmetric_without_excitation():
    """Wings parked for minutes (constant phase): unexcited directions would grow as lambda^-n."""
    rls = HarmonicRLS(3.25, 0.97, p0=100.0, p_max=1e4)
    for k in range(30_000):
        rls.update(k * 0.01, 0.1, phase=0.0)         # regressor frozen: [0, 1, 1]
        if k % 1000 == 0:
            P = np.array(rls.covariance)
            assert np.linalg.eigvalsh(P).max() <= 1e4 * (1 + 1e-9)
    P = np.array(rls.covariance)
    assert np.all(np.isfinite(P))
    np.testing.assert_array_equal(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > -1e-9)
    assert rls.covariance_clamps > 0
    # and the estimate is still usable once excitation returns
    for k in range(300):
        t = 300.0 + k * 0.01
        rls.update(t, 0.5 + 0.2 * math.sin(2 * math.pi * 3.25 * t), phase=2 * math.pi * 3.25 * t)
    assert rls.c == pytest.approx(0.5, abs=1e-3)


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_are_skipped_and_counted(bad):
    rls = HarmonicRLS(3.25, 0.97)
    for k in range(200):
        rls.update(k * 0.01, 0.3)
    before = rls.estimate
    cov = rls.covariance
    assert rls.update(2.0, bad) == before
    assert rls.update(bad, 0.3) == before
    assert rls.update(2.0, 0.3, phase=bad) == before
    assert rls.update_pair(2.0, 0.3, bad) == before + rls.estimate1
    assert rls.skipped == 4
    assert rls.covariance == cov
    assert all(math.isfinite(v) for v in rls.estimate)


def test_frequency_change_keeps_phase_continuous():
    rls = HarmonicRLS(3.0, 0.97)
    for k in range(100):
        rls.update(k * 0.01, 0.0)
    phi_before = rls._phi
    rls.set_frequency(4.0)
    rls.update(1.0, 0.0)
    assert rls._phi == pytest.approx((phi_before + 2 * math.pi * 4.0 * 0.01) % (2 * math.pi))


@pytest.mark.parametrize('kwargs', [{'frequency_hz': 0.0}, {'frequency_hz': math.nan}, {'forgetting': 0.0},
                                    {'forgetting': 1.5}, {'p0': -1.0}, {'p_max': 1.0}])
def test_bad_construction_is_refused(kwargs):
    args = {'frequency_hz': 3.25, 'forgetting': 0.97} | kwargs
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        HarmonicRLS(**args)
