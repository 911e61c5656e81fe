"""`colcon build` of src/, run exactly as the README says, gives the layout `ros2 run` and
`ros2 launch` expect, and the installed nodes run from the install tree alone."""

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from airpulse_bridge.link import protocol as proto
from tests.conftest import REPO, allocate_domain_id, graph_env

EXECUTABLES = {
    'airpulse_bridge': ['board_bridge', 'sim_board'],
    'airpulse_estimator': ['estimator'],
    'airpulse_controller': ['attitude_controller'],
    'airpulse_cpg': ['star_cpg'],
    'airpulse_bringup': ['recorder', 'ground_station', 'airpulse'],
}

# The module fixture runs a whole `colcon build` (cmake + rosidl for airpulse_msgs): 85 s on an idle
# 2-core machine, several minutes on a loaded one. pytest-timeout counts fixture setup against the
# first test, so the suite-wide 300 s would cut the build off; allow the build's own 600 s bound.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]   # a colcon build


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    base = tmp_path_factory.mktemp('colcon')
    venv = Path(sys.prefix)
    env = dict(os.environ, AMENT_PREFIX_PATH=str(venv), CMAKE_PREFIX_PATH=str(venv))
    colcon = Path(sys.executable).parent / 'colcon'
    out = subprocess.run(
        [str(colcon), '--log-base', str(base / 'log'), 'build', '--base-paths', str(REPO / 'src'),
         '--build-base', str(base / 'build'), '--install-base', str(base / 'install'),
         '--event-handlers', 'console_direct-'],
        cwd=base, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return base / 'install'


def test_every_node_is_where_ros2_run_looks(colcon_install):
    for pkg, exes in EXECUTABLES.items():
        for exe in exes:
            path = colcon_install / pkg / 'lib' / pkg / exe
            assert path.is_file(), f'missing {path}'
            assert os.access(path, os.X_OK), f'not executable: {path}'
        marker = colcon_install / pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg
        assert marker.is_file(), f'missing ament index marker {marker}'
        assert (colcon_install / pkg / 'share' / pkg / 'package.xml').is_file()


def test_launch_files_and_configs_installed(colcon_install):
    share = colcon_install / 'airpulse_bringup' / 'share' / 'airpulse_bringup'
    launch = share / 'launch' / 'flight.launch.py'
    assert launch.is_file()
    compile(launch.read_text(), str(launch), 'exec')  # its graph: tests/tools/test_launch_file.py
    for name in ('sim.yaml', 'esp32.yaml'):
        assert (share / 'config' / name).is_file(), name


def test_interfaces_installed_with_the_workspace(colcon_install):
    msgs = colcon_install / 'airpulse_msgs'
    assert (msgs / 'share' / 'airpulse_msgs' / 'msg' / 'Modulation.msg').is_file()
    site = msgs / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / 'site-packages'
    assert (site / 'airpulse_msgs' / 'msg' / '__init__.py').is_file()
    assert (site / 'airpulse_ros' / '__init__.py').is_file()


def test_installed_command_runs_from_sourced_workspace(colcon_install):
    exe = colcon_install / 'airpulse_bringup' / 'lib' / 'airpulse_bringup' / 'airpulse'
    script = f'source {colcon_install}/setup.bash && {exe} --help'
    out = subprocess.run(['bash', '-c', script], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, AMENT_PREFIX_PATH=sys.prefix))
    assert out.returncode == 0, out.stderr
    assert 'usage: airpulse' in out.stdout


def test_firmware_core_installed_with_the_bridge(colcon_install):
    """sim_board runs the board firmware's portable core: it installs with airpulse_bridge."""
    site = list((colcon_install / 'airpulse_bridge' / 'lib').glob('python3*/site-packages'))
    assert len(site) == 1
    for name in ('__init__.py', 'protocol.py', 'core.py', 'crsf.py'):
        installed = site[0] / 'airpulse_fw' / name
        assert installed.read_bytes() == (REPO / 'firmware' / 'airpulse_fw' / name).read_bytes(), name


def test_installed_sim_board_finds_its_tables_and_streams_imu(colcon_install, tmp_path):
    """The installed sim_board runs from the install tree (not the source checkout: its data
    tables are package data of the installed airpulse_bridge) and streams IMU frames."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    exe = colcon_install / 'airpulse_bridge' / 'lib' / 'airpulse_bridge' / 'sim_board'
    env = graph_env(allocate_domain_id(), {'AMENT_PREFIX_PATH': sys.prefix})
    env.pop('AIRPULSE_DATA', None)
    script = f'source {colcon_install}/setup.bash && exec {exe} --ros-args -p listen:=tcp://127.0.0.1:{port}'
    proc = subprocess.Popen(['bash', '-c', script], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    decoder, imu = proto.Decoder(), []
    try:
        deadline = time.monotonic() + 60
        sock = None
        while sock is None:
            assert proc.poll() is None, proc.stdout.read()
            try:
                sock = socket.create_connection(('127.0.0.1', port), timeout=1.0)
            except OSError:
                assert time.monotonic() < deadline, 'installed sim_board never listened'
                time.sleep(0.1)      # the process is still starting: poll its listening socket
        with sock:
            sock.settimeout(1.0)
            while len(imu) < 20 and time.monotonic() < deadline:
                try:
                    data = sock.recv(65536)
                except TimeoutError:
                    continue
                imu += [m for m in decoder.feed(data) if isinstance(m, proto.Imu)]
    finally:
        proc.terminate()
        try:
            out = proc.communicate(timeout=20)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            out = proc.communicate()[0]
    assert len(imu) >= 20, out
    assert decoder.stats.crc_errors == 0 and decoder.stats.framing_errors == 0
    python = f'python{sys.version_info.major}.{sys.version_info.minor}'
    site = colcon_install / 'airpulse_bridge' / 'lib' / python
    assert list(site.glob('site-packages/airpulse_bridge/sim/data/inertia_vs_flap_angle.csv'))
    assert (colcon_install / 'airpulse_bridge' / 'share' / 'airpulse_bridge' / 'data' / 'README.md').is_file()
