"""config/sim.yaml and config/esp32.yaml load into the nodes (docs/architecture.md, "Parameters").

Every node is started in-process with ``--ros-args --params-file <file>``:
no value is refused, every key of its section is a parameter the node declares
(a misspelt key would otherwise be silently ignored), and the value is applied.
"""

from __future__ import annotations

import pytest
import rclpy
import yaml

from tests.conftest import REPO, allocate_domain_id

NODES = ['sim_board', 'board_bridge', 'estimator', 'attitude_controller', 'star_cpg', 'recorder',
         'ground_station']


def flatten(prefix: str, value) -> dict:
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            out.update(flatten(f'{prefix}.{k}' if prefix else k, v))
        return out
    return {prefix: value}


@pytest.mark.parametrize('config', ['sim', 'esp32'])
def test_params_file_sections_are_declared_and_applied(config, tmp_path):
    from airpulse_bringup.flight.graph import node_class

    path = REPO / 'config' / f'{config}.yaml'
    data = yaml.safe_load(path.read_text())
    expected = set(NODES) - ({'sim_board'} if config == 'esp32' else set())
    assert set(data) == expected, f'{path}: sections {sorted(data)}'
    for name, section in data.items():
        params = flatten('', section['ros__parameters'])
        # this test must not open the real board port or a fixed TCP port
        overrides = {'sim_board': {'listen': 'tcp://127.0.0.1:0'},
                     'board_bridge': {'port': 'loop://'},
                     'ground_station': {'port': 0},
                     'recorder': {'bag': str(tmp_path / f'{config}-bag')}}.get(name, {})
        context = rclpy.Context()
        args = ['--ros-args', '--params-file', str(path)]
        for k, v in overrides.items():
            args += ['-p', f'{k}:={v}']
        rclpy.init(args=args, context=context, domain_id=allocate_domain_id())
        node = None
        try:
            node = node_class(name)(context=context)
            for key, value in params.items():
                assert node.has_parameter(key), f'{path}: {name}.{key} is not a parameter of {name}'
                if key in overrides:
                    continue
                got = node.get_parameter(key).value
                if isinstance(value, list):
                    assert list(got) == pytest.approx(value), f'{name}.{key}'
                elif isinstance(value, float):
                    assert got == pytest.approx(value), f'{name}.{key}'
                else:
                    assert got == value, f'{name}.{key}'
        finally:
            if node is not None:
                close = getattr(node, 'close', None)
                if close:
                    close()
                node.destroy_node()
            rclpy.try_shutdown(context=context)
