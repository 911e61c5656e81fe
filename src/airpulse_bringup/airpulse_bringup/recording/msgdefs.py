"""Message definitions and QoS text for recording, as rosbag2 writes them.

docs/architecture.md, "Recording": every MCAP schema is ``ros2msg``: the ``.msg``
file of the type followed, for each dependency (recursively, each once), by a
line of 80 ``=``, a line ``MSG: pkg/Type`` and that type's ``.msg`` file. This
is what rosbag2's ``LocalMessageDefinitionSource`` produces (the same field
type regex, the same sorted order of dependencies, the same primitive set),
so Foxglove, ``rosbags`` and ``mcap_ros2`` parse it.

The ``.msg`` files are found in the packages' share directories through the
ament index, falling back to ``sys.prefix/share/<pkg>/msg/`` (on the pip
install ``AMENT_PREFIX_PATH`` may be unset; the ROS wheels and our
``airpulse_msgs`` install into the venv prefix).

No ROS import at module level: this is plain file reading, usable by the
offline tools (import-csv, the offline estimator) without a ROS graph.
"""

from __future__ import annotations

import functools
import json
import os
import re
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from airpulse_bringup.recording.errors import BagError

__all__ = [
    'DefinitionNotFoundError', 'definition_text', 'msg_path', 'normalize_type', 'qos_profiles_yaml',
    'qos_to_dict', 'type_description_hash',
]

SEPARATOR = '=' * 80

# rosbag2_cpp/message_definitions/local_message_definition_source.cpp
_PACKAGE_TYPENAME = re.compile(r'^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$')
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring', 'time', 'duration',
})
_MAX_DEPTH = 50


class DefinitionNotFoundError(BagError, LookupError):
    """No ``.msg`` file for a message type in any share directory searched (a
    :class:`~airpulse_bringup.recording.errors.BagError`, the subpackage's error class)."""


def normalize_type(type_name: str) -> tuple[str, str]:
    """``(package, Type)`` of ``'pkg/msg/Type'`` or ``'pkg/Type'``; ValueError otherwise."""
    m = _PACKAGE_TYPENAME.match(type_name.strip())
    if m is None:
        raise ValueError(f'not a message type name (expected pkg/msg/Type or pkg/Type): {type_name!r}')
    return m.group(1), m.group(2)


def _share_dirs(package: str) -> list[Path]:
    dirs: list[Path] = []
    if os.environ.get('AMENT_PREFIX_PATH'):
        try:
            from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
            try:
                dirs.append(Path(get_package_share_directory(package)))
            except PackageNotFoundError:
                pass
        except ImportError:  # pragma: no cover - ament_index_python is in every ROS install
            pass
    dirs.append(Path(sys.prefix) / 'share' / package)
    return dirs


@functools.cache
def msg_path(type_name: str) -> Path:
    """Path of the ``.msg`` file of ``type_name``; DefinitionNotFoundError if none."""
    package, name = normalize_type(type_name)
    tried = []
    for share in _share_dirs(package):
        path = share / 'msg' / f'{name}.msg'
        if path.is_file():
            return path
        tried.append(str(path))
    raise DefinitionNotFoundError(
        f'no message definition for {package}/msg/{name}; looked in: {", ".join(tried)}')


def _dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a ``.msg`` text, as rosbag2 finds them, sorted."""
    deps: set[str] = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        field_type = m.group(1)
        if field_type in _PRIMITIVE_TYPES:
            continue
        deps.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(deps)


@functools.cache
def definition_text(type_name: str) -> str:
    """The full ``ros2msg`` schema text of ``type_name`` ('pkg/msg/Type' or 'pkg/Type').

    The type's own ``.msg`` text, then for every dependency not seen yet (depth
    first, each type once, in rosbag2's sorted order) ``"\\n" + 80*'=' + "\\n"
    + "MSG: pkg/Type\\n"`` and the dependency's text. Raises
    DefinitionNotFoundError naming the type and the directories searched.
    """
    seen: set[tuple[str, str]] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise DefinitionNotFoundError(f'message definition of {type_name} nests too deeply at {name}')
        package, _ = normalize_type(name)
        text = msg_path(name).read_text(encoding='utf-8')
        result = text
        for dep in _dependencies(text, package):
            key = normalize_type(dep)
            if key in seen:
                continue
            seen.add(key)
            result += f'\n{SEPARATOR}\nMSG: {dep}\n' + append(dep, depth - 1)
        return result

    return append(type_name, _MAX_DEPTH)


@functools.cache
def type_description_hash(type_name: str) -> str:
    """The REP 2011 type hash ``RIHS01_<sha256>`` of ``type_name``, '' if unknown.

    Read from the ``.json`` type description rosidl installs beside the ``.msg``
    file (the hash rosbag2 writes as ``type_description_hash``).
    """
    package, name = normalize_type(type_name)
    try:
        path = msg_path(type_name).with_suffix('.json')
        data = json.loads(path.read_text(encoding='utf-8'))
    except (DefinitionNotFoundError, OSError, ValueError):
        return ''
    full = f'{package}/msg/{name}'
    for item in data.get('type_hashes', []):
        if item.get('type_name') == full:
            return str(item.get('hash_string', ''))
    return ''


# ---- QoS -----------------------------------------------------------------------------------------

# rmw's infinite duration, as rosbag2 writes it
_INFINITE_SEC = 9223372036
_INFINITE_NSEC = 854775807
_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown', 4: 'best_available'}
_DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown', 4: 'best_available'}
_LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
               4: 'unknown', 5: 'best_available'}


def _policy(value: Any, names: Mapping[int, str]) -> str:
    if isinstance(value, str):
        return value.lower()
    return names.get(int(value), 'unknown')


def _duration(value: Any) -> dict[str, int]:
    if value is None:
        ns = 0
    elif isinstance(value, Mapping):
        return {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
    elif hasattr(value, 'nanoseconds'):
        ns = int(value.nanoseconds)
    else:
        ns = int(value)
    if ns == 0 or ns >= 2**63 - 1 or ns < 0:
        # rclpy reports "infinite"/"unspecified" as 0 (or the max int64); rosbag2 writes the rmw infinity
        return {'sec': _INFINITE_SEC, 'nsec': _INFINITE_NSEC}
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_to_dict(qos: Any) -> dict[str, Any]:
    """One offered-QoS entry in the rosbag2 metadata version 9 form.

    ``qos`` is an ``rclpy.qos.QoSProfile`` (e.g. ``TopicEndpointInfo.qos_profile``)
    or a mapping with the same keys (already in this form or with integer policies).
    """
    if isinstance(qos, Mapping):
        get = qos.get
    else:
        def get(key, default=None):
            return getattr(qos, key, default)
    return {
        'history': _policy(get('history', 1), _HISTORY),
        'depth': int(get('depth', 0) or 0),
        'reliability': _policy(get('reliability', 1), _RELIABILITY),
        'durability': _policy(get('durability', 2), _DURABILITY),
        'deadline': _duration(get('deadline')),
        'lifespan': _duration(get('lifespan')),
        'liveliness': _policy(get('liveliness', 1), _LIVELINESS),
        'liveliness_lease_duration': _duration(get('liveliness_lease_duration')),
        'avoid_ros_namespace_conventions': bool(get('avoid_ros_namespace_conventions', False)),
    }


def qos_profiles_yaml(qos_list: Iterable[Any]) -> str:
    """``offered_qos_profiles`` text (a YAML list, rosbag2 version 9 form); '' for no publishers.

    This is the string rosbag2 stores in the MCAP channel metadata
    ``offered_qos_profiles``; the same list (parsed) goes in ``metadata.yaml``.
    """
    import yaml

    items = [qos_to_dict(q) for q in qos_list]
    if not items:
        return ''
    return yaml.safe_dump(items, default_flow_style=False, sort_keys=False).strip()
