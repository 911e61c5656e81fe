"""`airpulse firmware deploy --port PORT`: stages the firmware and wraps mpremote; one clear line and
a non-zero exit when mpremote or the port is missing or mpremote fails. (No board here: a stand-in
``mpremote`` records what the real one would be asked to do.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO, VENV_BIN

FAKE_MPREMOTE = '''#!{python}
import json, os, sys
from pathlib import Path
args = sys.argv[1:]
stage = Path(args[args.index('-r') + 1]).parent
files = sorted(str(p.relative_to(stage)) for p in stage.rglob('*') if p.is_file())
main_py = (stage / 'main.py').read_text()
heads = {{f: (stage / f).read_bytes()[:4].hex() for f in files if f.endswith('.mpy')}}
Path(os.environ['FAKE_LOG']).write_text(json.dumps({{'args': args, 'files': files, 'main': main_py,
                                                     'heads': heads}}))
if os.environ.get('FAKE_FAIL'):
    print('mpremote: failed to access ' + args[1] + ' (it may be in use by another program)',
          file=sys.stderr)
    sys.exit(1)
'''


@pytest.fixture
def port():
    master, slave = os.openpty()
    yield os.ttyname(slave)
    os.close(master)
    os.close(slave)


def _run(args, env_extra=None):
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([str(VENV_BIN / 'airpulse'), 'firmware', *args], capture_output=True, text=True,
                          env=env, timeout=120)


def _fake(tmp_path):
    exe = tmp_path / 'mpremote-stand-in'
    exe.write_text(FAKE_MPREMOTE.format(python=sys.executable))
    exe.chmod(0o755)
    return {'AIRPULSE_MPREMOTE': str(exe), 'FAKE_LOG': str(tmp_path / 'log.json')}


def test_missing_port_is_one_line(tmp_path):
    r = _run(['deploy', '--port', str(tmp_path / 'ttyACM9')])
    assert r.returncode == 2 and 'Traceback' not in r.stderr
    assert r.stderr.strip().splitlines() == [
        f'airpulse firmware deploy: port {tmp_path / "ttyACM9"} does not exist '
        '(board not plugged in? `mpremote devs` lists ports)']


def test_missing_mpremote_is_one_line(port):
    r = _run(['deploy', '--port', port], {'AIRPULSE_MPREMOTE': 'no-such-mpremote'})
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert 'no-such-mpremote not found' in r.stderr and 'pip install mpremote' in r.stderr


def test_the_pinned_mpremote_is_installed():
    r = subprocess.run([str(VENV_BIN / 'mpremote'), 'version'], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and '1.27.0' in r.stdout + r.stderr


def test_deploy_stages_the_firmware_and_chains_mpremote(tmp_path, port):
    env = _fake(tmp_path)
    r = _run(['deploy', '--port', port], env)
    assert r.returncode == 0, r.stderr
    log = json.loads((tmp_path / 'log.json').read_text())
    args = log['args']
    stage = args[args.index('-r') + 1]
    assert args == ['connect', port, 'fs', 'cp', '-r', stage, ':', '+', 'fs', 'cp',
                    str(Path(stage).parent / 'main.py'), ':main.py', '+', 'reset']
    fw = REPO / 'firmware'
    expected = sorted(str(p.relative_to(fw)) for p in (fw / 'airpulse_fw').rglob('*.py'))
    assert log['files'] == sorted(expected + ['main.py'])
    assert log['main'] == (REPO / 'firmware' / 'main.py').read_text()
    assert f'deployed to {port}' in r.stdout


def test_deploy_mpy_compiles_for_xtensawin_keeps_config_source(tmp_path, port):
    env = _fake(tmp_path)
    r = _run(['deploy', '--port', port, '--mpy', '--no-reset'], env)
    assert r.returncode == 0, r.stderr
    log = json.loads((tmp_path / 'log.json').read_text())
    assert 'reset' not in log['args']
    assert 'airpulse_fw/core.mpy' in log['files'] and 'airpulse_fw/drivers/icm42688.mpy' in log['files']
    assert 'airpulse_fw/config.py' in log['files'] and 'airpulse_fw/core.py' not in log['files']
    assert all(h.startswith('4d06') for h in log['heads'].values())   # 'M', mpy version 6


def test_mpremote_failure_is_one_line_and_exit_1(tmp_path, port):
    env = dict(_fake(tmp_path), FAKE_FAIL='1')
    r = _run(['deploy', '--port', port], env)
    assert r.returncode == 1 and 'Traceback' not in r.stderr
    assert r.stderr.strip().splitlines() == [
        f'airpulse firmware deploy: mpremote failed on {port}: mpremote: failed to access {port} '
        '(it may be in use by another program)']
