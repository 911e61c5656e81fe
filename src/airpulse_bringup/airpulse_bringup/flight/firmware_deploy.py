"""``airpulse firmware deploy --port PORT``: copy the board firmware onto the ESP32-S3 with mpremote.

The board must run MicroPython already (flashed once with esptool,
firmware/README.md). This stages the firmware (the ``airpulse_fw`` package
with its drivers, and ``main.py``) in a temporary folder, optionally
compiles it to .mpy with mpy-cross (``--mpy``: less RAM and a faster boot
on the board), and runs one chained mpremote command::

    mpremote connect PORT fs cp -r STAGE/airpulse_fw : + fs cp STAGE/main.py :main.py + reset

``mpremote`` (PyPI, pinned in requirements.txt) is looked up on PATH and
beside this Python (``$AIRPULSE_MPREMOTE`` names another one). Exit codes:
0 deployed, 1 mpremote failed (its last error line is printed), 2 bad
input (mpremote or the port missing, no firmware found).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

MAIN_PY = 'from airpulse_fw.board import main\n\nmain()\n'
KEEP_SOURCE = ('__init__.py', 'config.py')   # --mpy: the pin map stays editable on the board


class DeployError(Exception):
    """One line naming what is wrong (exit code 2)."""


def firmware_package() -> Path:
    """The ``airpulse_fw`` package folder: firmware/airpulse_fw of a checkout, or the installed copy."""
    try:
        import airpulse_fw
    except ImportError as exc:
        raise DeployError('the firmware package airpulse_fw is not installed (scripts/setup.sh)') from exc
    pkg = Path(airpulse_fw.__file__).resolve().parent
    if not (pkg / 'board.py').is_file() or not (pkg / 'drivers').is_dir():
        raise DeployError(f'{pkg} lacks board.py or drivers/: not a whole firmware')
    return pkg


def find_mpremote() -> str:
    name = os.environ.get('AIRPULSE_MPREMOTE', 'mpremote')
    found = shutil.which(name) or shutil.which(name, path=str(Path(sys.executable).parent))
    if found is None:
        raise DeployError(f'{name} not found: install it from PyPI (pip install mpremote==1.27.0; '
                          'scripts/setup.sh does)')
    return found


def check_port(port: str) -> None:
    """A device path must exist; mpremote's own names (a0, u0, COM3, rfc2217://...) pass as they are."""
    if port.startswith('/') and not os.path.exists(port):
        raise DeployError(f'port {port} does not exist (board not plugged in? `mpremote devs` lists ports)')


def stage(pkg: Path, dest: Path, mpy: bool) -> list[Path]:
    """Copy (or compile) the firmware into ``dest``; returns the staged files."""
    out = dest / 'airpulse_fw'
    files = []
    for src in sorted(pkg.rglob('*.py')):
        rel = src.relative_to(pkg)
        target = out / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if mpy and src.name not in KEEP_SOURCE:
            target = target.with_suffix('.mpy')
            cross = shutil.which('mpy-cross', path=str(Path(sys.executable).parent))
            cross = cross or shutil.which('mpy-cross')
            if cross is None:
                raise DeployError('mpy-cross not found (pip install mpy-cross==1.27.0.post2)')
            r = subprocess.run([cross, '-march=xtensawin', '-o', str(target), str(src)], capture_output=True,
                               text=True)
            if r.returncode != 0:
                raise DeployError(f'mpy-cross {rel}: {r.stderr.strip().splitlines()[-1]}')
        else:
            shutil.copyfile(src, target)
        files.append(target)
    main_src = pkg.parent / 'main.py'
    (dest / 'main.py').write_text(main_src.read_text() if main_src.is_file() else MAIN_PY)
    files.append(dest / 'main.py')
    return files


def command(mpremote: str, port: str, dest: Path, reset: bool) -> list[str]:
    cmd = [mpremote, 'connect', port, 'fs', 'cp', '-r', str(dest / 'airpulse_fw'), ':',
           '+', 'fs', 'cp', str(dest / 'main.py'), ':main.py']
    if reset:
        cmd += ['+', 'reset']
    return cmd


def deploy(port: str, mpy: bool = False, reset: bool = True, dry_run: bool = False) -> int:
    mpremote = find_mpremote()
    check_port(port)
    pkg = firmware_package()
    with tempfile.TemporaryDirectory(prefix='airpulse-fw-') as tmp:
        dest = Path(tmp)
        files = stage(pkg, dest, mpy)
        cmd = command(mpremote, port, dest, reset)
        print(f'firmware: {len(files)} files from {pkg}' + (' (compiled to .mpy)' if mpy else ''))
        print('running: ' + ' '.join(cmd))
        if dry_run:
            for f in files:
                print(f'  {f.relative_to(dest)}')
            return 0
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            lines = (r.stderr or r.stdout).strip().splitlines()
            print(f'airpulse firmware deploy: mpremote failed on {port}: '
                  f'{lines[-1] if lines else f"exit code {r.returncode}"}', file=sys.stderr)
            return 1
    print(f'deployed to {port}' + ('; the board restarts' if reset else ''))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='airpulse firmware',
                                 description='the board firmware (firmware/README.md)')
    sub = ap.add_subparsers(dest='action', required=True)
    d = sub.add_parser('deploy', help='copy the firmware onto a board running MicroPython (mpremote)')
    d.add_argument('--port', required=True, help='serial port of the board, e.g. /dev/ttyACM0 (or a0, u0)')
    d.add_argument('--mpy', action='store_true', help='deploy .mpy files compiled by mpy-cross (xtensawin)')
    d.add_argument('--no-reset', action='store_true', help='do not reset the board afterwards')
    d.add_argument('--dry-run', action='store_true',
                   help='stage the files and print the mpremote command only')
    args = ap.parse_args(argv)
    try:
        return deploy(args.port, mpy=args.mpy, reset=not args.no_reset, dry_run=args.dry_run)
    except DeployError as exc:
        print(f'airpulse firmware deploy: {exc}', file=sys.stderr)
        return 2
