"""`airpulse bench sim-speed` flies the real graph and its relay floor and prints both rows with the
CPU per frame of each (no speed asserted: speed is the benchmark's to report, not a test's)."""

from __future__ import annotations

import re
import subprocess

import pytest

from tests.conftest import VENV_BIN, allocate_domain_id, graph_env

pytestmark = [pytest.mark.graph, pytest.mark.slow]


def test_bench_sim_speed_prints_the_relay_floor_beside_the_graph(tmp_path):
    domain = allocate_domain_id()
    cmd = [str(VENV_BIN / 'airpulse'), 'bench', 'sim-speed', '--duration', '1', '--models', 'per-process',
           '--no-observers', '--domain-id', str(domain)]
    run = subprocess.run(cmd, env=graph_env(domain), capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    out = run.stdout
    speeds = dict(re.findall(r'^airpulse sim --speed max, ([a-z, -]+?)\s+[0-9.]+\s+([0-9.]+)\s', out, re.M))
    assert set(speeds) == {'per-process', 'per-process, relay floor'}, out
    assert all(float(v) > 0 for v in speeds.values()), out
    assert 'no recorder, no live view' in out
    # the CPU table has a column per run and a main-thread / whole-process cell per flight node
    header = next(line for line in out.splitlines() if line.startswith('process '))
    assert 'relay floor' in header, out
    for node in ('board_bridge', 'estimator', 'attitude_controller', 'star_cpg'):
        row = next(line for line in out.splitlines() if line.startswith(node))
        cells = re.findall(r'([0-9.]+) / ([0-9.]+)', row)
        assert len(cells) == 2, row
        assert all(0 < float(main) <= float(whole) for main, whole in cells), row
    assert 'recorder' not in out.split('CPU per IMU frame')[1]
