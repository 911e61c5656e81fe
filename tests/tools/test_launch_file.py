"""flight.launch.py describes the graph ``airpulse sim`` starts: every node it launches is one of
flight.graph.NODES (same package and executable), and every parameter it sets is declared by
that node. (The ``launch`` package is not on PyPI, so the description is read from the file's
syntax tree rather than generated; a ROS machine runs it with ``ros2 launch``.)"""

from __future__ import annotations

import ast
import importlib
import inspect

from airpulse_bringup.flight.graph import NODES
from airpulse_ros.params import Param
from tests.conftest import REPO

LAUNCH = REPO / 'src' / 'airpulse_bringup' / 'launch' / 'flight.launch.py'


def launched_nodes() -> list[tuple[str, str, set[str]]]:
    """(package, executable, parameter names set in dicts) of every ``Node(...)`` in the file."""
    out = []
    for call in ast.walk(ast.parse(LAUNCH.read_text())):
        if not (isinstance(call, ast.Call) and getattr(call.func, 'id', None) == 'Node'):
            continue
        kw = {k.arg: k.value for k in call.keywords}
        package = ast.literal_eval(kw['package'])
        executable = ast.literal_eval(kw['executable'])
        names: set[str] = set()
        for node in ast.walk(kw.get('parameters', ast.List(elts=[]))):
            if isinstance(node, ast.Dict):
                names |= {ast.literal_eval(k) for k in node.keys if k is not None}
            elif isinstance(node, ast.Name):   # a list built before the call: its dicts count too
                names |= _dict_keys_assigned_to(node.id)
        out.append((package, executable, names))
    return out


def _dict_keys_assigned_to(name: str) -> set[str]:
    keys: set[str] = set()
    for node in ast.walk(ast.parse(LAUNCH.read_text())):
        target = None
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            target, value = node.targets[0].id, node.value
        elif isinstance(node, ast.Call) and getattr(node.func, 'attr', None) == 'append' \
                and getattr(node.func.value, 'id', None) == name:
            target, value = name, node.args[0]
        if target == name:
            for d in ast.walk(value):
                if isinstance(d, ast.Dict):
                    keys |= {ast.literal_eval(k) for k in d.keys if k is not None}
    return keys


def declared_parameters(module_name: str) -> set[str]:
    module = importlib.import_module(module_name)
    names: set[str] = set()
    for value in vars(module).values():
        if isinstance(value, (list, tuple)) and value and all(isinstance(p, Param) for p in value):
            names |= {p.name for p in value}
    table = getattr(module, 'parameter_table', None)
    if table is not None:
        if inspect.signature(table).parameters:   # the controller: a table per channel, and 'channel'
            names |= {p.name for p in table('offset')} | {'channel'}
        else:
            names |= {p.name for p in table()}
    return names


def test_the_launch_file_starts_the_graph_of_airpulse_sim():
    nodes = launched_nodes()
    executables = {exe for _, exe, _ in nodes}
    assert executables == {'sim_board', 'board_bridge', 'estimator', 'attitude_controller', 'star_cpg',
                           'recorder', 'ground_station'}
    for package, exe, _ in nodes:
        assert NODES[exe][0] == package, (exe, package)


def test_every_parameter_the_launch_file_sets_is_declared_by_its_node():
    checked = 0
    for _, exe, names in launched_nodes():
        declared = declared_parameters(NODES[exe][1])
        assert declared, f'{exe}: no parameter table found in {NODES[exe][1]}'
        assert names <= declared, f'{exe}: {sorted(names - declared)} not declared'
        checked += len(names)
    assert checked >= 6   # port, channel, auto_arm, profile, bag, port (live), port_fallback
