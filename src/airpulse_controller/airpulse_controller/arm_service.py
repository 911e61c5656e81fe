"""Arming the controller as the graph sees it: the ``control/arm`` exchange, who else may have asked.

docs/architecture.md, "Who may arm". A ROS service gives its server no caller identity in rclpy,
so ``attitude_controller`` arms only on an ``airpulse_msgs/ArmRequest`` on ``control/arm`` whose
publisher is the graph's flight director (the publisher GID of the message against that node's
endpoint, :mod:`airpulse_ros.identity`) and answers each request on ``control/arm_reply``
(``ArmReply``, the same ``request_id``); :class:`ArmClient` is that exchange for the flight
director of ``airpulse sim``/``fly`` and for ``airpulse arm`` (a person arming a ``ros2 launch``
graph by hand). The ``arm`` service (std_srvs/SetBool) only disarms.

``attitude_controller`` names the service's clients other than the flight director when it is
disarmed through the service; the flight director names them, and the other senders on
``control/arm``, when the controller reports disarmed without being asked. Graph queries of a ROS
node, so rclpy-side: the node is any ``rclpy.node.Node``.
"""

from __future__ import annotations

import random
import threading
import time

ARM_SERVICE = 'arm'
CONTROLLER = 'attitude_controller'
DIRECTOR = 'flight_director'
ARM_TOPIC = 'control/arm'
REPLY_TOPIC = 'control/arm_reply'


def arm_service_clients(node, service: str = ARM_SERVICE) -> list[str]:
    """Nodes other than ``node`` with a client of ``service`` (resolved in ``node``'s namespace),
    as ``namespace/name``."""
    resolved = node.resolve_service_name(service)
    found = []
    for name, ns in node.get_node_names_and_namespaces():
        if name == node.get_name() and ns == node.get_namespace():
            continue
        try:
            clients = node.get_client_names_and_types_by_node(name, ns)
        except Exception:  # noqa: BLE001 - the node left the graph meanwhile
            continue
        if any(c == resolved for c, _ in clients):
            found.append(ns.rstrip('/') + '/' + name)
    return found


def arm_request_senders(node, topic: str = ARM_TOPIC) -> list[str]:
    """Nodes other than ``node`` publishing on ``topic`` (``control/arm``), as ``namespace/name``."""
    found = set()
    for info in node.get_publishers_info_by_topic(node.resolve_topic_name(topic)):
        if info.node_name == node.get_name() and info.node_namespace == node.get_namespace():
            continue
        found.add(info.node_namespace.rstrip('/') + '/' + info.node_name)
    return sorted(found)


class ArmClient:
    """Send arm/disarm requests from ``node`` and await the controller's reply.

    ``node`` must be spun by an executor on another thread while :meth:`request` waits.
    """

    def __init__(self, node, controller: str = CONTROLLER):
        from airpulse_msgs.msg import ArmReply, ArmRequest
        from airpulse_ros import COMMAND_QOS
        from airpulse_ros.identity import create_gated_subscription

        self.node = node
        self._request_type = ArmRequest
        self.pub = node.create_publisher(ArmRequest, ARM_TOPIC, COMMAND_QOS)
        # only the graph's controller answers for the controller
        self.reply_gate = create_gated_subscription(node, ArmReply, REPLY_TOPIC, self._on_reply, COMMAND_QOS,
                                                    controller)
        self._replies: dict[int, object] = {}
        self._cond = threading.Condition()
        self._next_id = random.getrandbits(31)

    def _on_reply(self, msg) -> None:
        with self._cond:
            self._replies[msg.request_id] = msg
            self._cond.notify_all()

    def request(self, arm: bool, timeout: float = 2.0) -> tuple[bool, str]:
        """One request; (success, the controller's message), or (False, why there was no answer)."""
        deadline = time.monotonic() + timeout
        while self.pub.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                return False, f'nobody subscribes {self.pub.topic_name}'
            time.sleep(0.02)
        with self._cond:
            self._next_id = (self._next_id + 1) & 0xFFFFFFFF
            rid = self._next_id
        msg = self._request_type(arm=bool(arm), request_id=rid)
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)
        with self._cond:
            if not self._cond.wait_for(lambda: rid in self._replies, max(0.0, deadline - time.monotonic())):
                return False, f'no answer on {REPLY_TOPIC} within {timeout:g} s'
            reply = self._replies.pop(rid)
        return bool(reply.success), str(reply.message)
