"""A clone alone is the whole product: the README's commands work in a copy of the
repository made by ``git archive`` with no ``shared/`` folder anywhere above it.

The copy gets its own ``.venv`` from nothing (``make setup``), flies one 10 s ``airpulse sim``
flight with its report, and passes the fast tier of the tests (cores and tools: everything that
reads data files). The setup and the fast tier run in the background from the moment the session's
tests are collected (``start_setup``), on ROS domains apart from the rest of the run. The rest of
the suite runs in the checkout itself, where ``conftest.py`` makes any read of ``../shared`` an
error, so the whole suite proves the same thing without running twice.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from tests.conftest import REPO, allocate_domain_id, graph_env

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1500)]


def _run(cmd: list[str], cwd: Path, env: dict, timeout: float) -> subprocess.CompletedProcess:
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, (f'{" ".join(cmd)} -> {out.returncode}\n'
                                 f'{out.stdout[-4000:]}\n{out.stderr[-4000:]}')
    return out


# the copy, its `make setup` and its fast tests, started when the session's tests are collected
# (conftest.py) and run in the background on a domain range of their own
_SETUP: dict = {}
FAST_TESTS = ['-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-m', 'not slow', 'tests/cores', 'tests/tools']
# what the background job prints after `make setup` succeeded (its log is otherwise the setup's)
SETUP_DONE = 'clean clone: make setup done'


def _clean_env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(('VIRTUAL_ENV', 'PYTHONPATH'))}
    env['PATH'] = os.pathsep.join(p for p in env.get('PATH', '').split(os.pathsep)
                                  if not p.startswith(str(REPO)))
    return env


def start_setup(domains: str | None = None) -> None:
    """``git archive HEAD`` into a fresh folder, then in the background at low priority: ``make
    setup`` there, and the copy's fast tests (on ROS domains ``domains``, LOW-HIGH, kept apart
    from this run's). The setup from nothing and the fast tier overlap the rest of the suite
    instead of adding two minutes to it; the tests below wait for them. Once per session; a no-op
    outside git."""
    if _SETUP or subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=REPO, capture_output=True).returncode:
        return
    root = Path(tempfile.mkdtemp(prefix='airpulse-clone-')) / 'airpulse'
    root.mkdir()
    archive = subprocess.run(['git', 'archive', '--format=tar', 'HEAD'], cwd=REPO, capture_output=True,
                             check=True).stdout
    subprocess.run(['tar', '-x', '-C', str(root)], input=archive, check=True)
    env = _clean_env()     # the copy's conftest sets each graph's domain; loopback discovery as `make`
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', RCUTILS_COLORIZED_OUTPUT='0', PYTHONUNBUFFERED='1')
    if domains is not None:
        env['AIRPULSE_TEST_DOMAINS'] = domains
    fast = ' '.join(shlex.quote(a) for a in [str(root / '.venv' / 'bin' / 'python'), *FAST_TESTS])
    job = f'make setup || exit 101; echo "{SETUP_DONE}"; exec {fast}'
    log = root.parent / 'clone.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen(['nice', '-n', '10', 'sh', '-c', job], cwd=root, env=env, stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
    _SETUP.update(root=root, proc=proc, log=log)


def stop_setup() -> None:
    """At the session's end: stop the background job if still running, remove the copy."""
    if not _SETUP:
        return
    proc = _SETUP['proc']
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    shutil.rmtree(_SETUP['root'].parent, ignore_errors=True)
    _SETUP.clear()


def _job_log() -> str:
    return _SETUP['log'].read_text(errors='replace')


@pytest.fixture(scope='module')
def clone() -> Path:
    """The copy once its ``make setup`` has succeeded."""
    start_setup()
    if not _SETUP:
        pytest.skip('not a git checkout: nothing to archive')
    root = _SETUP['root']
    assert not [p for p in root.parents if (p / 'shared').exists()], 'a shared/ folder above the copy'
    deadline = time.monotonic() + 900
    while SETUP_DONE not in _job_log():
        try:
            code = _SETUP['proc'].wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            assert time.monotonic() < deadline, 'make setup in the copy: not done in 900 s\n' \
                + _job_log()[-4000:]
            continue
        assert SETUP_DONE in _job_log(), f'make setup in the copy -> {code}\n{_job_log()[-4000:]}'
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
    try:
        code = _SETUP['proc'].wait(timeout=900)
    except subprocess.TimeoutExpired:
        code = 'timeout (900 s)'
    assert code == 0, f'the fast tests in the copy -> {code}\n{_job_log()[-4000:]}'
