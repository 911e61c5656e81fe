"""QoS conventions of the AirPulse graph (docs/architecture.md, "Topics and QoS").

- sensor streams (``imu/data_raw``, ``imu/mag``, ``baro/pressure``): the
  sensor-data profile, best effort, keep last 10 (rclpy's
  ``qos_profile_sensor_data``);
- commands and estimates (``control/modulation``, ``servo/command``,
  ``attitude``, ...): reliable, keep last 10, volatile;
- state (``board/link`` and other latched status): reliable, keep last 1,
  transient local, so a late subscriber sees the last value.
"""

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

SENSOR_QOS = qos_profile_sensor_data

COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
