"""airpulse_msgs across processes and through rclpy.serialization."""

import subprocess
import sys

import pytest
from rclpy.serialization import deserialize_message, serialize_message

from tests.conftest import REPO
from tests.helpers.msg_samples import MSG_TYPES, fields_equal, msg_class, sample


@pytest.mark.parametrize('name', MSG_TYPES)
def test_serialization_round_trip(name):
    msg = sample(name, seq=3)
    data = serialize_message(msg)
    back = deserialize_message(data, msg_class(name))
    assert fields_equal(msg, back)
    assert not fields_equal(msg, sample(name, seq=4))  # the comparison can fail


def test_every_type_crosses_processes(ros_graph):
    received = {name: ros_graph.collect(f'samples/{name}', msg_class(name)) for name in MSG_TYPES}
    ros_graph.start_command([sys.executable, str(REPO / 'tests/helpers/publish_samples.py')],
                            name='sample_publisher', cwd=REPO)
    for name in MSG_TYPES:
        assert ros_graph.wait_for_publishers(f'samples/{name}'), f'no publisher for {name}'
    assert ros_graph.spin_until(lambda: all(received.values()), timeout=20), \
        f'missing: {[n for n, r in received.items() if not r]}'
    for name in MSG_TYPES:
        assert fields_equal(received[name][0], sample(name, seq=7)), name


def test_messages_import_without_environment(tmp_path):
    """After setup, the venv's python imports our messages with no ROS variables set."""
    code = ('from airpulse_msgs.msg import Modulation; import rclpy; '
            'from rclpy.serialization import serialize_message; '
            'print(len(serialize_message(Modulation())))')
    out = subprocess.run([sys.executable, '-c', code], env={'PATH': '/usr/bin:/bin'},
                         cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.strip().splitlines()[-1]) > 0
