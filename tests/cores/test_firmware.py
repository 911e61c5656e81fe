"""The board firmware (firmware/, docs/protocol.md): its own tests on the real MicroPython VM and
on CPython, and every file compiled by mpy-cross for the ESP32-S3 (xtensawin)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys

import pytest

from tests.conftest import REPO, VENV_BIN

FIRMWARE = REPO / 'firmware'
VM_MODULES = REPO / '.venv' / 'node' / 'node_modules'
MIN_TESTS = 20          # the portable test modules hold at least this many tests
MPY_ARCH_XTENSAWIN = 10  # mpy header byte 2 >> 2 (py/persistentcode.h MP_NATIVE_ARCH_XTENSAWIN)


def _summary(out: str, impl: str) -> tuple[int, int]:
    m = re.search(rf'^{impl}: (\d+) passed, (\d+) failed$', out, re.M)
    assert m, f'no {impl} summary in:\n{out[-3000:]}'
    return int(m.group(1)), int(m.group(2))


def test_firmware_tests_on_the_micropython_vm():
    node = shutil.which('node')
    assert node, 'node not on PATH (the firmware tests run on MicroPython in Node.js)'
    assert VM_MODULES.is_dir(), 'MicroPython VM missing: run scripts/setup.sh'
    r = subprocess.run([node, str(FIRMWARE / 'tests' / 'run_mp.mjs'), '--modules', str(VM_MODULES)],
                       capture_output=True, text=True, timeout=240)
    out = r.stdout + r.stderr
    passed, failed = _summary(out, 'micropython')
    assert failed == 0 and r.returncode == 0, out[-4000:]
    assert passed >= MIN_TESTS
    assert 'ok test_protocol.test_vectors_decode_to_fields' in out
    assert 'ok test_protocol.test_vectors_encode_to_exact_bytes' in out
    for scenario in ('watchdog_trip_at_100ms_and_recovery', 'arming_needs_request_and_command',
                     'elrs_override_ignores_commands_and_flies_rhythm',
                     'garbage_and_split_feeds_do_not_disturb'):
        assert f'ok test_core.test_{scenario}' in out


def test_firmware_tests_on_cpython():
    r = subprocess.run([sys.executable, str(FIRMWARE / 'tests' / 'run.py'),
                        str(REPO / 'docs' / 'protocol-vectors.json')], capture_output=True, text=True,
                       timeout=240)
    out = r.stdout + r.stderr
    passed, failed = _summary(out, 'cpython')
    assert failed == 0 and r.returncode == 0, out[-4000:]
    assert passed >= MIN_TESTS


def test_the_vm_fails_a_failing_test(tmp_path):
    """The driver above can fail: a test that raises makes the VM run exit non-zero."""
    node = shutil.which('node')
    assert node and VM_MODULES.is_dir()
    r = subprocess.run([node, str(FIRMWARE / 'tests' / 'run_mp.mjs'), '--modules', str(VM_MODULES),
                        '--exec', 'import sys\nassert sys.implementation.name == "micropython"\n'
                        'from airpulse_fw import protocol\nassert protocol.crc32(b"123456789") == 0\n'],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and 'AssertionError' in r.stderr and len(r.stderr) < 2000


FIRMWARE_FILES = sorted(p for p in FIRMWARE.rglob('*.py') if 'node_modules' not in p.parts)


@pytest.mark.parametrize('path', FIRMWARE_FILES, ids=lambda p: str(p.relative_to(FIRMWARE)))
def test_mpy_cross_compiles_for_the_esp32_s3(path, tmp_path):
    """Bytecode (what is deployed: arch-independent, header arch 0) and the xtensawin native
    emitter (header arch 10): both compile every file."""
    for emit, arch in (('bytecode', 0), ('native', MPY_ARCH_XTENSAWIN)):
        out = tmp_path / f'{path.stem}.{emit}.mpy'
        r = subprocess.run([str(VENV_BIN / 'mpy-cross'), '-march=xtensawin', '-X', f'emit={emit}',
                            '-o', str(out), str(path)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, f'{emit}: {r.stderr}'
        head = out.read_bytes()[:4]
        assert head[0:1] == b'M' and head[1] == 6 and head[2] >> 2 == arch, (emit, head)


def test_mpy_cross_rejects_what_micropython_cannot_compile(tmp_path):
    bad = tmp_path / 'bad.py'
    bad.write_text('def f():\n    return (yield from)\n')
    r = subprocess.run([str(VENV_BIN / 'mpy-cross'), '-march=xtensawin', str(bad)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode != 0 and 'SyntaxError' in r.stderr


def test_every_firmware_file_is_compiled():
    names = {str(p.relative_to(FIRMWARE)) for p in FIRMWARE_FILES}
    assert {'main.py', 'airpulse_fw/protocol.py', 'airpulse_fw/core.py'} <= names


def test_protocol_doc_names_the_firmware_as_the_board_reference():
    doc = (REPO / 'docs' / 'protocol.md').read_text()
    head = doc[:doc.index('## 1.')]
    assert 'board side: **`firmware/`**' in head and 'firmware/airpulse_fw/protocol.py' in head
