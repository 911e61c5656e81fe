"""`colcon build` of src/ gives the layout `ros2 run` and `ros2 launch` expect (issue 2)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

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
pytestmark = pytest.mark.timeout(900)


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
    compile(launch.read_text(), str(launch), 'exec')  # valid Python (launch is not installable here)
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
