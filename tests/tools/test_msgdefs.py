"""msgdefs: ros2msg schema text as rosbag2 writes it, parsed by rosbags and mcap_ros2."""

from __future__ import annotations

import math

import pytest
from mcap_ros2._dynamic import generate_dynamic
from rclpy.serialization import serialize_message
from rosbags.typesys import get_types_from_msg

from airpulse_bringup.recording import msgdefs

AIRPULSE_TYPES = [
    'ArmReply', 'ArmRequest', 'AttitudeEstimate', 'AttitudeSetpoint', 'ControllerStatus', 'CpgState',
    'LinkStatus', 'Modulation', 'PowerStatus', 'RcStatus', 'ServoCommand', 'SimGroundTruth',
]
SEP = '=' * 80


def _sections(text: str) -> list[str]:
    """Names following each separator line."""
    lines = text.split('\n')
    return [lines[i + 1] for i, line in enumerate(lines) if line == SEP]


def test_imu_definition_layout_matches_rosbag2():
    text = msgdefs.definition_text('sensor_msgs/msg/Imu')
    assert text.startswith(msgdefs.msg_path('sensor_msgs/Imu').read_text())
    # rosbag2 order: the root's dependencies sorted, each followed depth-first by its own
    assert _sections(text) == [
        'MSG: geometry_msgs/Quaternion', 'MSG: geometry_msgs/Vector3', 'MSG: std_msgs/Header',
        'MSG: builtin_interfaces/Time',
    ]
    assert f'\n\n{SEP}\nMSG: geometry_msgs/Quaternion\n' in text
    assert msgdefs.definition_text('sensor_msgs/Imu') == text


def test_each_dependency_once():
    text = msgdefs.definition_text('airpulse_msgs/msg/Modulation')
    names = _sections(text)
    assert len(names) == len(set(names))
    assert 'MSG: std_msgs/Header' in names and 'MSG: builtin_interfaces/Time' in names


@pytest.mark.parametrize('name', AIRPULSE_TYPES + ['sensor_msgs/Imu', 'sensor_msgs/MagneticField',
                                                   'sensor_msgs/FluidPressure', 'rcl_interfaces/Log',
                                                   'rcl_interfaces/ParameterEvent'])
def test_rosbags_and_mcap_ros2_parse_every_type(name):
    full = name if '/' in name else f'airpulse_msgs/msg/{name}'
    pkg, typ = msgdefs.normalize_type(full)
    text = msgdefs.definition_text(full)
    types = get_types_from_msg(text, f'{pkg}/msg/{typ}')
    assert f'{pkg}/msg/{typ}' in types
    decoders = generate_dynamic(f'{pkg}/msg/{typ}', text)
    assert f'{pkg}/msg/{typ}' in decoders or f'{pkg}/{typ}' in decoders
    assert msgdefs.type_description_hash(full).startswith('RIHS01_')


def test_mcap_ros2_decodes_rclpy_cdr_with_the_schema():
    from airpulse_msgs.msg import Modulation

    msg = Modulation(channel=Modulation.CHANNEL_STAR, armed=True, delta_s=0.125, a_d=-0.25, amplitude=1.0)
    msg.header.frame_id = 'base_link'
    msg.header.stamp.sec = 12
    msg.source_stamp.nanosec = 345
    text = msgdefs.definition_text('airpulse_msgs/msg/Modulation')
    decoders = generate_dynamic('airpulse_msgs/msg/Modulation', text)
    decode = decoders.get('airpulse_msgs/msg/Modulation') or decoders['airpulse_msgs/Modulation']
    out = decode(serialize_message(msg))
    assert out.channel == 1 and out.armed is True
    assert math.isclose(out.delta_s, 0.125) and math.isclose(out.a_d, -0.25)
    assert out.header.frame_id == 'base_link' and out.header.stamp.sec == 12
    assert out.source_stamp.nanosec == 345


def test_unknown_type_names_the_type_and_paths():
    with pytest.raises(msgdefs.DefinitionNotFoundError, match='airpulse_msgs/msg/NoSuchType'):
        msgdefs.definition_text('airpulse_msgs/msg/NoSuchType')
    with pytest.raises(ValueError, match='pkg/msg/Type'):
        msgdefs.definition_text('not a type')
    assert msgdefs.type_description_hash('airpulse_msgs/NoSuchType') == ''


def test_fallback_without_ament_prefix_path(monkeypatch):
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    msgdefs.msg_path.cache_clear()
    try:
        assert msgdefs.msg_path('std_msgs/Header').is_file()
    finally:
        msgdefs.msg_path.cache_clear()


def test_qos_profiles_yaml_rosbag2_v9_form():
    import yaml
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    reliable = QoSProfile(depth=7, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL, deadline=Duration(seconds=1.5))
    items = yaml.safe_load(msgdefs.qos_profiles_yaml([qos_profile_sensor_data, reliable]))
    assert items[0]['reliability'] == 'best_effort' and items[0]['history'] == 'keep_last'
    assert items[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert items[1] == {
        'history': 'keep_last', 'depth': 7, 'reliability': 'reliable', 'durability': 'transient_local',
        'deadline': {'sec': 1, 'nsec': 500_000_000},
        'lifespan': {'sec': 9223372036, 'nsec': 854775807},
        'liveliness': 'system_default',
        'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
        'avoid_ros_namespace_conventions': False,
    }
    assert list(items[1]) == list(msgdefs.qos_to_dict(reliable))
    assert msgdefs.qos_profiles_yaml([]) == ''
    # and rosbags parses it
    from rosbags.rosbag2.metadata import parse_qos
    parsed = parse_qos(msgdefs.qos_profiles_yaml([reliable]))
    assert parsed[0].depth == 7 and parsed[0].reliability.name == 'RELIABLE'
