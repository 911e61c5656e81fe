"""Every package's package.xml declares what its code imports (REP 149 / rosdep keys).

The rosdep key of each third-party import is :data:`ROSDEP_KEYS`: Debian-packaged
Python libraries under their ``python3-<name>`` keys, PyPI-only libraries under
rosdep's ``python3-<name>-pip`` convention. A ROS package is its own key. An
import this table does not know fails the test until someone says which key it
has; a declared dependency nothing imports fails it too.
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests.conftest import REPO

SRC = REPO / 'src'
PACKAGES = sorted(p.parent.name for p in SRC.glob('*/package.xml'))

#: import name -> rosdep key
ROSDEP_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'matplotlib': 'python3-matplotlib',
    'yaml': 'python3-yaml',
    'serial': 'python3-serial',
    'rich': 'python3-rich',
    'websockets': 'python3-websockets',
    'zstandard': 'python3-zstandard',
    'lz4': 'python3-lz4',
    'cobs': 'python3-cobs-pip',
    'mcap': 'python3-mcap-pip',
    'mcap_ros2': 'python3-mcap-ros2-support-pip',
    'foxglove_websocket': 'python3-foxglove-websocket-pip',
    'rosbags': 'python3-rosbags-pip',
    'ahrs': 'python3-ahrs-pip',
    'imufusion': 'python3-imufusion-pip',
    'mpremote': 'python3-mpremote-pip',
    'pyinstrument': 'python3-pyinstrument-pip',
}

#: ROS packages (their import name is the package and the key)
ROS_PACKAGES = {
    'rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'rosgraph_msgs', 'std_srvs',
    'diagnostic_msgs', 'rcl_interfaces', 'builtin_interfaces', 'launch', 'launch_ros',
    'ament_index_python', 'rosidl_runtime_py', 'rclpy_message_converter', 'type_description_interfaces',
}
#: Python packages that ship inside another ROS package
PROVIDED_BY = {'airpulse_ros': 'airpulse_msgs', 'airpulse_fw': 'airpulse_bridge'}
#: needed at run time without a static import: the recorder and the ground station import the
#: message types of the graph's topics by name (``/diagnostics``: diagnostic_msgs/DiagnosticArray)
RUN_TIME_ONLY = {'airpulse_bringup': {'diagnostic_msgs'}}
#: declared for the build or the tests, not imported by the package's own code
NOT_IMPORTED = {'ament_cmake', 'rosidl_default_generators', 'rosidl_default_runtime', 'ament_cmake_python',
                'python3-pytest'}


def python_files(pkg: str) -> list[Path]:
    root = SRC / pkg
    return sorted(f for f in root.rglob('*.py') if f.name != 'setup.py' and 'test' not in f.parts)


def imported_modules(files: list[Path]) -> dict[str, Path]:
    """Top-level names of every absolute import (module level and inside functions), and
    every string constant naming another of our packages (a node it launches by package)."""
    found: dict[str, Path] = {}
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            elif isinstance(node, ast.Constant) and node.value in PACKAGES:
                names = [node.value]
            else:
                continue
            for name in names:
                found.setdefault(name.split('.')[0], f)
    return found


def interface_dependencies(pkg: str) -> dict[str, Path]:
    """Packages whose types the package's ``msg/*.msg`` and ``srv/*.srv`` use (``pkg/Type``)."""
    found: dict[str, Path] = {}
    for f in sorted((SRC / pkg).glob('msg/*.msg')) + sorted((SRC / pkg).glob('srv/*.srv')):
        for line in f.read_text().splitlines():
            field = line.split('#')[0].split()
            if field and '/' in field[0]:
                found.setdefault(field[0].split('/')[0], f)
    return found


#: importable packages a package installs from outside its folder (setup.py package_dir)
BUNDLED = {'airpulse_bridge': {'airpulse_fw'}}


def own_modules(pkg: str) -> set[str]:
    return {p.parent.name for p in (SRC / pkg).glob('*/__init__.py')} | BUNDLED.get(pkg, set())


def required_keys(pkg: str) -> dict[str, str]:
    """rosdep key -> one importing file, for everything ``pkg``'s code imports."""
    keys: dict[str, str] = {}
    own = own_modules(pkg)
    uses = {**interface_dependencies(pkg), **imported_modules(python_files(pkg))}
    for mod, where in uses.items():
        if mod in sys.stdlib_module_names or mod in own or mod == '__future__':
            continue
        if mod in PROVIDED_BY:
            key = PROVIDED_BY[mod]
        elif mod in ROS_PACKAGES or mod in PACKAGES:
            key = mod
        elif mod in ROSDEP_KEYS:
            key = ROSDEP_KEYS[mod]
        else:
            raise AssertionError(f'{where.relative_to(REPO)} imports {mod!r}: add its rosdep key to '
                                 'ROSDEP_KEYS in tests/tools/test_package_deps.py')
        if key != pkg:
            keys.setdefault(key, str(where.relative_to(REPO)))
    return keys


def declared_keys(package_xml: Path) -> set[str]:
    root = ET.parse(package_xml).getroot()
    tags = ('depend', 'exec_depend', 'build_depend', 'buildtool_depend', 'test_depend', 'build_export_depend')
    return {e.text.strip() for tag in tags for e in root.findall(tag)}


def problems(pkg: str, declared: set[str]) -> list[str]:
    need = required_keys(pkg)
    out = [f'{pkg}/package.xml: missing <exec_depend>{key}</exec_depend> (imported by {where})'
           for key, where in sorted(need.items()) if key not in declared]
    out += [f'{pkg}/package.xml: declares {key}, which nothing in the package imports'
            for key in sorted(declared - set(need) - NOT_IMPORTED - RUN_TIME_ONLY.get(pkg, set()))]
    return out


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_xml_declares_every_import_and_nothing_else(pkg):
    assert not problems(pkg, declared_keys(SRC / pkg / 'package.xml'))


def test_a_dependency_removed_on_purpose_is_caught():
    declared = declared_keys(SRC / 'airpulse_bridge' / 'package.xml')
    assert 'python3-serial' in declared
    (found,) = problems('airpulse_bridge', declared - {'python3-serial'})
    assert found.startswith('airpulse_bridge/package.xml: missing <exec_depend>python3-serial</exec_depend>')
    assert 'link/transport.py' in found


def test_a_declared_dependency_nothing_imports_is_caught():
    declared = declared_keys(SRC / 'airpulse_cpg' / 'package.xml') | {'python3-scipy'}
    assert problems('airpulse_cpg', declared) == [
        'airpulse_cpg/package.xml: declares python3-scipy, which nothing in the package imports']
