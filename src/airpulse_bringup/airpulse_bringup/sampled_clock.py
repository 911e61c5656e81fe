"""The sim clock of a node that only reads its clock now and then: taken from ``/clock`` when read.

Under ``use_sim_time`` rclpy's ``TimeSource`` subscribes the node to ``/clock``
and every message wakes the node's executor for one callback that sets the
clock. The simulated board publishes ``/clock`` once per IMU period
(docs/simulation.md, "Time"), so that is one executor wake-up per sample in
every node of the graph, all at the start of the sample, competing with the
control loop for the CPU. The flight nodes need it (their timers run on the
sim clock); the observers do not: the recorder reads its clock once per take,
the live view per relayed message, the flight director when it checks the
flight's progress. For them :class:`SampledSimClock` replaces the
``TimeSource``'s subscription by one of the same QoS (depth 1, best effort: the
newest ``/clock`` only) on a hidden helper node that no executor spins; the
node's clock is set from the newest ``/clock`` when :meth:`SampledSimClock.update`
(or :meth:`SampledSimClock.now`) is called. The node keeps ``use_sim_time``
true and its ROS clock (``node.get_clock()``) reads the sim time as before,
as of the last update. Without ``use_sim_time`` it does nothing.
"""

from __future__ import annotations

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

CLOCK_TOPIC = '/clock'
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)   # = rclpy's TimeSource


class SampledSimClock:
    """``node``'s sim clock, set from the newest ``/clock`` on :meth:`update` (module doc)."""

    def __init__(self, node: Node):
        self.node = node
        self.active = bool(node.get_parameter('use_sim_time').value)
        self._helper: Node | None = None
        self._sub = None
        if not self.active:
            return
        # rclpy's Node has no public handle on its TimeSource: detach_node() drops only its /clock
        # subscription; the node's clock stays attached to it, on ROS time
        self._time_source = node._time_source
        self._time_source.detach_node()
        self._helper = Node(f'_{node.get_name()}_clock', namespace=node.get_namespace(), context=node.context,
                            enable_rosout=False, start_parameter_services=False, use_global_arguments=False,
                            parameter_overrides=[Parameter('use_sim_time', Parameter.Type.BOOL, False)])
        self._sub = self._helper.create_subscription(Clock, CLOCK_TOPIC, lambda _msg: None, CLOCK_QOS)

    def update(self) -> None:
        """Set the node's clock from the newest ``/clock`` received (if any since the last update)."""
        if self._sub is None:
            return
        newest = None
        with self._sub.handle:
            while (taken := self._sub.handle.take_message(Clock, False)) is not None:
                newest = taken[0]
        if newest is not None:
            self._time_source.clock_callback(newest)

    def now_ns(self) -> int:
        """The node's clock [ns] after an :meth:`update`."""
        self.update()
        return self.node.get_clock().now().nanoseconds

    def destroy(self) -> None:
        if self._helper is not None:
            self._helper.destroy_node()
            self._helper = None
            self._sub = None
