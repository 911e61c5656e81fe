"""Every ROS-free core module imports with ROS unavailable (docs/architecture.md, "The graph").

The cores are the modules mypy checks (``[tool.mypy] files`` in pyproject.toml). A fresh
interpreter gets a ``sys.meta_path`` finder that refuses rclpy, the message packages and
``airpulse_ros`` (which is rclpy plumbing); each core module must still import.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib

from tests.conftest import REPO

BLOCKED = ('rclpy', 'rcl_interfaces', 'rosidl_runtime_py', 'builtin_interfaces', 'std_msgs', 'sensor_msgs',
           'geometry_msgs', 'diagnostic_msgs', 'rosgraph_msgs', 'airpulse_msgs', 'airpulse_ros', 'launch',
           'launch_ros', 'ament_index_python')

PROBE = r'''
import importlib, importlib.abc, sys
BLOCKED = set(sys.argv[1].split(','))

class NoRos(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in BLOCKED:
            raise ModuleNotFoundError(f'{name} is blocked: cores must not import ROS')
        return None

sys.meta_path.insert(0, NoRos())
failed = []
for module in sys.argv[2:]:
    try:
        importlib.import_module(module)
    except Exception as exc:
        failed.append(f'{module}: {type(exc).__name__}: {exc}')
leaked = sorted(m for m in sys.modules if m.split('.')[0] in BLOCKED)
print('\n'.join(failed + [f'leaked: {m}' for m in leaked]))
sys.exit(1 if failed or leaked else 0)
'''


def core_modules() -> list[str]:
    files = tomllib.loads((REPO / 'pyproject.toml').read_text())['tool']['mypy']['files']
    out = []
    for f in files:
        parts = f.removesuffix('.py').split('/')
        out.append('.'.join(parts[2:]))   # src/<package>/<package>/... -> <package>....
    return out


def test_the_core_list_names_real_modules():
    modules = core_modules()
    assert len(modules) >= 25
    assert 'airpulse_estimator.core' in modules and 'airpulse_bringup.recording.reader' in modules
    for f in tomllib.loads((REPO / 'pyproject.toml').read_text())['tool']['mypy']['files']:
        assert (REPO / f).is_file(), f


def test_every_core_imports_with_ros_blocked():
    proc = subprocess.run([sys.executable, '-c', PROBE, ','.join(BLOCKED), *core_modules()],
                          capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_the_block_is_real():
    """A node module, which imports rclpy, fails under the same finder."""
    proc = subprocess.run([sys.executable, '-c', PROBE, ','.join(BLOCKED),
                           'airpulse_estimator.estimator_node'], capture_output=True, text=True, timeout=120,
                          cwd=REPO)
    assert proc.returncode == 1 and 'blocked' in proc.stdout
