"""Shared rclpy plumbing for the AirPulse nodes.

Installed by ``airpulse_msgs`` beside the generated message modules so every
node package can use it without a dependency cycle. Nothing here is an
algorithm of the paper: it is parameter declaration with ranges, the QoS
conventions of docs/architecture.md, stamp conversion and the
``main()`` idiom of ``ros2/demos``.
"""

from airpulse_ros.params import ParameterRangeError, declare_parameters
from airpulse_ros.qos import COMMAND_QOS, SENSOR_QOS, STATE_QOS
from airpulse_ros.runner import run_node
from airpulse_ros.stamps import ns_to_stamp, stamp_to_ns

__all__ = [
    'COMMAND_QOS', 'SENSOR_QOS', 'STATE_QOS', 'ParameterRangeError',
    'declare_parameters', 'ns_to_stamp', 'run_node', 'stamp_to_ns',
]
