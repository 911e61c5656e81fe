"""The controller's ``arm`` service (std_srvs/SetBool) as the graph sees it: who holds a client.

``attitude_controller`` names the clients other than the flight director when it is disarmed
through the service; the flight director names them when the controller reports disarmed without
being asked (docs/architecture.md, "The graph"). A graph query of a ROS node, so rclpy-side: the
node is any ``rclpy.node.Node``.
"""

from __future__ import annotations

ARM_SERVICE = 'arm'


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
