"""`airpulse bench latency` runs end to end and writes its table as JSON (no latency asserted:
speed is the benchmark's to report, not a test's)."""

from __future__ import annotations

import json
import subprocess

import pytest

from tests.conftest import VENV_BIN, allocate_domain_id, graph_env

pytestmark = [pytest.mark.graph, pytest.mark.slow]

KEYS = {'model', 'imu_rate_hz', 'realtime', 'p50_ms', 'p99_ms', 'max_ms', 'loss_pct'}


def test_bench_latency_json_has_the_floor_rows_and_each_case(tmp_path):
    out = tmp_path / 'latency.json'
    domain = allocate_domain_id()
    cmd = [str(VENV_BIN / 'airpulse'), 'bench', 'latency', '--cases', '0', '--realtime', 'off',
           '--duration', '1', '--floor-seconds', '0.5', '--domain-id', str(domain), '--json', str(out)]
    run = subprocess.run(cmd, env=graph_env(domain), capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    rows = json.loads(out.read_text())
    assert all(KEYS <= set(r) for r in rows), rows
    floors = [r for r in rows if r['model'].startswith('floor')]
    assert {r['realtime'] for r in floors} == {False, True}   # normal and SCHED_FIFO floors
    cases = [r for r in rows if not r['model'].startswith('floor')]
    assert [(r['model'], r['imu_rate_hz'], r['realtime']) for r in cases] == [('process', 100, False)]
    case = cases[0]
    assert 'error' not in case, case
    assert case['frames'] > 0 and 0.0 <= case['loss_pct'] <= 100.0
    assert case['p50_ms'] <= case['p99_ms'] <= case['max_ms']
    # the armed flight is part of the whole run (disarmed start-up and end included)
    whole = case['whole_run']
    assert whole['frames'] >= case['frames'] and whole['seconds'] >= case['armed_seconds'] > 0
    assert set(case['cpu_ms_per_frame']) >= {'board_bridge', 'estimator', 'attitude_controller', 'star_cpg'}
    assert 'CPU per IMU frame' in run.stdout and 'floor' in run.stdout


def test_bench_latency_relay_floor_rows_beside_each_case(tmp_path):
    out = tmp_path / 'latency.json'
    domain = allocate_domain_id()
    cmd = [str(VENV_BIN / 'airpulse'), 'bench', 'latency', '--cases', '1', '--realtime', 'off',
           '--relay-floor', '--duration', '1', '--floor-seconds', '0.2', '--domain-id', str(domain),
           '--json', str(out)]
    run = subprocess.run(cmd, env=graph_env(domain), capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    cases = [r for r in json.loads(out.read_text()) if not r['model'].startswith('floor')]
    assert [(r['model'], r['imu_rate_hz'], r['relay_floor']) for r in cases] == [
        ('composed', 100, False), ('composed', 100, True)]
    for case in cases:
        assert 'error' not in case, case
        assert case['frames'] > 0 and case['p50_ms'] <= case['p99_ms'] <= case['max_ms']
        assert 'composed host' in case['cpu_ms_per_frame']
    assert 'relay floor' in run.stdout
