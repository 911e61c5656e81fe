"""phase-average: wingbeat segmentation by CPG phase or servo command, middle-cycle
pointwise averaging at normalised phase, temporal mean and std over phase
(paper Methods "Characterization of compliant wings")."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from airpulse_bringup.analysis import phase_average as pa
from airpulse_bringup.flight.cli import main as airpulse
from tests.tools.test_reader import stamp, write_test_bag

F0 = 3.25          # Hz, the paper's flapping frequency
FS = 100.0         # Hz, the stack's rate
N_CYCLES = 80      # the paper records 80 wingbeats and keeps the middle 40
NOISE = 0.05


def profile(tau):
    """The injected periodic profile (think pitch response to the wingbeat) [rad]."""
    tau = np.asarray(tau)
    return -0.3 + 0.4 * np.sin(2 * np.pi * tau) + 0.15 * np.cos(4 * np.pi * tau + 0.5)


def _flight(seed=0, wobble=0.08):
    """Unwrapped CPG phase with a slowly varying frequency (omega = 0 at t = 0.2 s)
    and a signal that is the profile of the normalised phase plus noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, (N_CYCLES + 5) / F0 / (1 - wobble), 1.0 / FS)
    f = F0 * (1.0 + wobble * np.sin(2 * np.pi * 0.05 * t))
    phase = 2 * np.pi * np.cumsum(f) / FS
    phase -= np.interp(0.2, t, phase)
    keep = phase < 2 * np.pi * (N_CYCLES + 0.5)          # exactly N_CYCLES complete wingbeats
    t, phase = t[keep], phase[keep]
    tau = np.mod(phase, 2 * np.pi) / (2 * np.pi)
    x = profile(tau) + rng.normal(scale=NOISE, size=len(t))
    return t, phase, x


def test_cycle_starts_from_phase_are_omega_zero_crossings():
    t, phase, _ = _flight()
    starts = pa.cycle_starts_from_phase(t, phase)
    assert len(starts) == N_CYCLES + 1
    assert starts[0] == pytest.approx(0.2, abs=1e-3)
    assert np.allclose(np.interp(starts, t, phase) / (2 * np.pi), np.arange(len(starts)), atol=1e-6)
    # wrapped phase works the same
    assert np.allclose(pa.cycle_starts_from_phase(t, np.angle(np.exp(1j * phase))), starts, atol=1e-6)


def test_phase_average_reproduces_profile_within_noise():
    t, phase, x = _flight()
    starts = pa.cycle_starts_from_phase(t, phase)
    res = pa.phase_average(t, x, starts, cycles=40)
    assert res.n_total == N_CYCLES and res.n_used == 40
    assert list(res.used) == list(range(20, 60))                       # the middle 40 of 80
    err = res.waveform - profile(res.tau)
    # noise of the mean of 40 cycles: NOISE / sqrt(40) ~ 0.008; interpolation adds a little
    assert np.max(np.abs(err)) < 6 * NOISE / math.sqrt(40)
    assert res.temporal_mean == pytest.approx(-0.3, abs=0.01)
    true_std = math.sqrt(0.4 ** 2 / 2 + 0.15 ** 2 / 2)
    assert res.phase_std == pytest.approx(true_std, abs=0.01)
    assert np.mean(res.cycle_std) == pytest.approx(NOISE, rel=0.35)    # per-phase spread across cycles
    assert res.frequency == pytest.approx(F0, rel=0.05)
    # 'first' picks others; all cycles
    assert list(pa.phase_average(t, x, starts, cycles=10, select='first').used) == list(range(10))
    assert pa.phase_average(t, x, starts, cycles=None).n_used == N_CYCLES


def test_lowpass_removes_out_of_band_noise_before_averaging():
    t, phase, x = _flight()
    rng = np.random.default_rng(5)
    buzz = 0.5 * np.sin(2 * np.pi * 37.0 * t + rng.uniform(0, 6)) + rng.normal(scale=0.2, size=len(t))
    starts = pa.cycle_starts_from_phase(t, phase)
    raw = pa.phase_average(t, x + buzz, starts, cycles=40)
    filt = pa.phase_average(t, x + buzz, starts, cycles=40, lowpass_hz=10.0)  # profile is < 7 Hz
    e_raw = np.max(np.abs(raw.waveform - profile(raw.tau)))
    e_filt = np.max(np.abs(filt.waveform - profile(filt.tau)))
    assert e_filt < 0.05 < 0.1 < e_raw
    assert np.mean(filt.cycle_std) < 0.5 * np.mean(raw.cycle_std)
    with pytest.raises(ValueError, match='Nyquist'):
        pa.lowpass(t, x, 60.0)


def test_servo_command_segmentation_matches_cpg():
    t, phase, x = _flight()
    zeta, delta = math.radians(45), math.radians(10)
    servo = delta - zeta * np.sin(phase)                   # up-positive, as airpulse_cpg writes it
    s_servo = pa.cycle_starts_from_servo(t, servo)
    s_cpg = pa.cycle_starts_from_phase(t, phase)
    assert len(s_servo) == len(s_cpg)
    assert np.max(np.abs(s_servo - s_cpg)) < 0.01                     # within a sample
    res = pa.phase_average(t, x, s_servo, cycles=40)
    assert np.max(np.abs(res.waveform - profile(res.tau))) < 0.05
    # a command written zeta sin(omega) + delta: upward crossings
    s_up = pa.cycle_starts_from_servo(t, zeta * np.sin(phase) + delta, direction='up')
    assert np.max(np.abs(s_up - s_cpg)) < 0.01


def test_cycles_with_signal_gaps_or_pauses_are_excluded():
    t, phase, x = _flight()
    starts = pa.cycle_starts_from_phase(t, phase)
    # drop 10 consecutive samples (100 ms, > a quarter of the ~0.3 s wingbeat) inside cycle 30
    k = np.searchsorted(t, starts[30] + 0.05)
    keep = np.ones(len(t), bool)
    keep[k:k + 10] = False
    res = pa.phase_average(t[keep], x[keep], starts, cycles=None)
    assert res.n_total == N_CYCLES - 1 and 30 not in res.used
    assert res.info['cycles_excluded_gap'] == 1
    # a pause of the rhythm (a boundary missing: a double-length cycle) is excluded too
    res = pa.phase_average(t, x, np.delete(starts, 41), cycles=None)
    assert res.info['cycles_excluded_long'] == 1 and res.n_total == N_CYCLES - 2


def test_errors_are_clear():
    t, phase, x = _flight()
    with pytest.raises(ValueError, match='complete wingbeat'):
        pa.phase_average(t, x, [1.0], cycles=40)
    with pytest.raises(ValueError, match="select must be"):
        pa.phase_average(t, x, pa.cycle_starts_from_phase(t, phase), cycles=4, select='random')
    with pytest.raises(ValueError, match='decreases'):
        pa.cycle_starts_from_phase(t, -phase)


def _bag(tmp_path, with_cpg=True):
    t, phase, x = _flight(seed=2)
    t0 = 1_760_000_000_000_000_000
    ns = [t0 + int(round(ti * 1e9)) for ti in t]
    topics = {'attitude': ('airpulse_msgs/msg/AttitudeEstimate',
                           [(n, {'header': {'stamp': stamp(n)}, 'pitch': float(xi)})
                            for n, xi in zip(ns, x, strict=True)])}
    if with_cpg:
        topics['cpg/state'] = ('airpulse_msgs/msg/CpgState',
                               [(n, {'header': {'stamp': stamp(n)}, 'phase_left': float(p),
                                     'phase_right': float(p), 'frequency': F0})
                                for n, p in zip(ns, phase, strict=True)])
    else:
        topics['servo/command'] = ('airpulse_msgs/msg/ServoCommand',
                                   [(n, {'header': {'stamp': stamp(n)},
                                         'angle': [0.1 - 0.7 * math.sin(p), 0.1 - 0.7 * math.sin(p)],
                                         'pulse_us': [1500, 1500]})
                                    for n, p in zip(ns, phase, strict=True)])
    return write_test_bag(tmp_path / ('cpg' if with_cpg else 'servo'), topics, splits=2)


@pytest.mark.parametrize('with_cpg', [True, False])
def test_command_on_a_flight_bag(tmp_path, capsys, with_cpg):
    bag = _bag(tmp_path, with_cpg)
    out_csv, out_json, png = tmp_path / 'w.csv', tmp_path / 'w.json', tmp_path / 'w.png'
    rc = pa.main([str(bag), '--topic', 'attitude', '--field', 'pitch', '--cycles', '40',
                  '--csv', str(out_csv), '--json', str(out_json), '--plot', str(png)]
                 + (['--polar'] if with_cpg else []))
    assert rc == 0
    text = capsys.readouterr().out
    assert ('cpg/state.phase_left' if with_cpg else 'servo/command.angle[0]') in text
    assert '40 of 80 complete cycles' in text
    doc = json.loads(out_json.read_text())
    w = np.array(doc['waveform'])
    tau = np.array(doc['tau'])
    assert np.max(np.abs(w - profile(tau))) < 0.05
    assert doc['summary']['temporal_mean'] == pytest.approx(-0.3, abs=0.01)
    assert doc['summary']['cycles_used'] == 40 and doc['summary']['first_cycle'] == 20
    rows = list(csv.DictReader(out_csv.open()))
    assert len(rows) == 200 and float(rows[50]['tau']) == pytest.approx(0.25)
    assert float(rows[50]['waveform']) == pytest.approx(float(profile(0.25)), abs=0.05)
    assert png.stat().st_size > 10_000


def test_command_errors(tmp_path, capsys):
    bag = _bag(tmp_path)
    assert airpulse(['phase-average', str(bag), '--topic', 'attitude', '--field', 'no_such']) == 2
    assert 'no field' in capsys.readouterr().err
    assert airpulse(['phase-average', str(bag), '--topic', 'attitude', '--field', 'pitch',
                     '--phase-source', 'servo']) == 2
    assert 'servo/command' in capsys.readouterr().err
    assert airpulse(['phase-average', str(tmp_path / 'nope'), '--topic', 'attitude', '--field', 'pitch']) == 2
