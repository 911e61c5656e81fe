"""Publisher identity: accept a topic's messages only from one node of the graph.

Anyone on the DDS domain can publish on any topic (see the README, "Security stance"). The
actuator path (``attitude`` -> controller, ``control/modulation`` -> CPG, ``servo/command`` ->
bridge) therefore checks who sent each message: the publisher GID of rclpy's message info is
compared with the GIDs of the expected node's endpoints on the topic, from the ROS graph
(``get_publishers_info_by_topic``). Anything else is counted, reported by node name and
ignored. Two endpoints of nodes with the expected name (a second graph, or an impostor taking
the name) trust neither: the safe side is the failsafe.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from rclpy.subscription import Subscription

GID_BYTES = 16   # the DDS GUID (prefix + entity id); rmw pads it to its own length
UNKNOWN_NAME = '_NODE_NAME_UNKNOWN_'   # rmw's node name of an endpoint whose node is not discovered yet


def _gid(data) -> bytes:
    return bytes(data)[:GID_BYTES]


def create_identified_subscription(node, msg_type, topic: str,
                                   callback: Callable[[object, bytes | None], None], qos):
    """Subscribe ``topic``; ``callback(msg, publisher_gid)`` (``None`` if the rmw gave no GID).

    Works on both executors of the stack: rclpy 9.1.2's EventsExecutor hands a message-info
    callback one ``(msg, info)`` tuple, the SingleThreadedExecutor two arguments.
    """
    def on_message(*args):
        msg, info = args[0] if len(args) == 1 else args
        gid = (info or {}).get('publisher_gid')
        callback(msg, _gid(gid['data']) if gid and gid.get('data') is not None else None)

    sub = node.create_subscription(msg_type, topic, on_message, qos)
    sub._callback_type = Subscription.CallbackType.WithMessageInfo
    return sub


def create_gated_subscription(node, msg_type, topic: str, callback: Callable[[object], None], qos,
                              expected: str) -> PublisherGate:
    """Subscribe ``topic`` and hand ``callback(msg)`` only the messages of node ``expected``.

    Any other publisher's messages are counted (``gate.foreign``), reported once by name (an error
    in ``node``'s log) and ignored. Returns the :class:`PublisherGate` (its ``reported`` names who
    was refused).
    """
    gate = PublisherGate(node, topic, expected)
    check, first_report = gate.check, gate.first_report
    log = node.get_logger()

    def on_message(msg, gid: bytes | None) -> None:
        trusted, who = check(gid)
        if trusted:
            callback(msg)
        elif first_report(who):
            log.error(f'{topic} from {who} ignored: not the graph\'s {expected}')

    gate.subscription = create_identified_subscription(node, msg_type, topic, on_message, qos)
    return gate


class PublisherGate:
    """Trust messages on ``topic`` only from node ``expected`` (in this node's namespace).

    :meth:`check` answers from a cache of the graph; an unknown GID refreshes it at most every
    ``refresh_period`` seconds (a rate limit on graph queries under a flood, not a flight timer);
    a GID the graph named as another node's is refused from the cache (a flood costs no query).
    """

    def __init__(self, node, topic: str, expected: str, refresh_period: float = 0.1):
        self.node = node
        self.topic = node.resolve_topic_name(topic)
        self.expected = expected
        self.refresh_period = refresh_period
        self.trusted: set[bytes] = set()
        self.names: dict[bytes, str] = {}
        self.ambiguous = False
        self.foreign = 0          # messages ignored
        self.reported: set[str] = set()
        self.subscription = None  # set by create_gated_subscription
        self.strangers: dict[bytes, str] = {}   # GIDs of other nodes' endpoints -> their names
        self._refreshed = -1e9

    def refresh(self) -> None:
        self._refreshed = time.monotonic()
        ns = self.node.get_namespace()
        trusted, names = set(), {}
        for info in self.node.get_publishers_info_by_topic(self.topic):
            gid = _gid(info.endpoint_gid)
            node_ns = info.node_namespace
            names[gid] = (node_ns.rstrip('/') + '/' + info.node_name) if node_ns else info.node_name
            if info.node_name == self.expected and node_ns == ns:
                trusted.add(gid)
            elif info.node_name and not info.node_name.startswith(UNKNOWN_NAME):
                # an endpoint keeps its GID for life: never trusted, no graph query again (not while
                # the rmw does not know its node's name yet: that may still be the expected node)
                self.strangers[gid] = names[gid]
        self.ambiguous = len(trusted) > 1
        self.trusted = set() if self.ambiguous else trusted
        self.names = names

    def check(self, gid: bytes | None) -> tuple[bool, str]:
        """(trusted, who): who names the publisher (node name) as far as the graph knows it."""
        if gid is not None and gid in self.trusted:
            return True, self.expected
        stranger = self.strangers.get(gid) if gid is not None else None
        if stranger is not None:
            self.foreign += 1
            return False, stranger
        if time.monotonic() - self._refreshed >= self.refresh_period:
            self.refresh()
            if gid is not None and gid in self.trusted:
                return True, self.expected
        self.foreign += 1
        if self.ambiguous:
            who = f'one of several publishers named {self.expected!r}'
        elif gid is None:
            who = 'a publisher without identity'
        else:
            who = self.names.get(gid, f'an unknown publisher (gid {gid.hex()})')
        return False, who

    def first_report(self, who: str) -> bool:
        """True the first time ``who`` is reported (the node logs it as an error once)."""
        if who in self.reported:
            return False
        self.reported.add(who)
        return True

    def others(self) -> list[str]:
        """Names of publishers on the topic other than the expected node (a fresh graph query)."""
        self.refresh()
        return sorted(n for g, n in self.names.items() if g not in self.trusted)
