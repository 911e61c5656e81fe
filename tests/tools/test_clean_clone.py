"""A clone alone is the whole product: the README's commands work in a copy of the
repository made by ``git archive`` with no ``shared/`` folder anywhere above it.

The copy gets its own ``.venv`` from nothing (``make setup``), flies one 10 s
``airpulse sim`` flight with its report, and passes the fast tier of the tests
(cores and tools: everything that reads data files). The rest of the suite runs
in the checkout itself, where ``conftest.py`` makes any read of ``../shared`` an
error, so the whole suite proves the same thing without running twice.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from tests.conftest import REPO, allocate_domain_id, graph_env

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1500)]


def _run(cmd: list[str], cwd: Path, env: dict, timeout: float) -> subprocess.CompletedProcess:
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, (f'{" ".join(cmd)} -> {out.returncode}\n'
                                 f'{out.stdout[-4000:]}\n{out.stderr[-4000:]}')
    return out


@pytest.fixture(scope='module')
def clone(tmp_path_factory) -> Path:
    if subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=REPO, capture_output=True).returncode:
        pytest.skip('not a git checkout: nothing to archive')
    root = tmp_path_factory.mktemp('clone') / 'airpulse'
    root.mkdir()
    assert not [p for p in root.parents if (p / 'shared').exists()], 'a shared/ folder above the copy'
    archive = subprocess.run(['git', 'archive', '--format=tar', 'HEAD'], cwd=REPO, capture_output=True,
                             check=True).stdout
    subprocess.run(['tar', '-x', '-C', str(root)], input=archive, check=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith(('VIRTUAL_ENV', 'PYTHONPATH'))}
    env['PATH'] = os.pathsep.join(p for p in env.get('PATH', '').split(os.pathsep)
                                  if not p.startswith(str(REPO)))
    _run(['make', 'setup'], root, env, timeout=900)
    return root


def test_clone_flies_a_simulated_flight_with_its_report(clone):
    bag = clone / 'bags' / 'first'
    env = graph_env(allocate_domain_id())
    env.pop('PYTHONPATH', None)
    out = _run([str(clone / '.venv' / 'bin' / 'airpulse'), 'sim', '--duration', '10', '--bag', str(bag)],
               clone, env, timeout=300)
    assert 'Traceback' not in out.stdout + out.stderr
    summary = json.loads((bag / 'report' / 'summary.json').read_text())
    assert summary, 'empty report summary'
    assert (bag / 'metadata.yaml').is_file()


def test_clone_passes_the_fast_tests(clone):
    env = graph_env(allocate_domain_id())
    env.pop('PYTHONPATH', None)
    _run([str(clone / '.venv' / 'bin' / 'python'), '-m', 'pytest', '-q', '-p', 'no:cacheprovider',
          '-m', 'not slow', 'tests/cores', 'tests/tools'], clone, env, timeout=900)
