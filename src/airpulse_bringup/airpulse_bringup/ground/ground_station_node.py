"""The ``ground_station`` node: a live view of the flight graph.

The paper's board "telemeters every state to a ground station for logging and
monitoring" (Methods, "Fabrication of robot components": the ESP32 supports
"wireless communication with a custom ground control station"). Ours is:

1. a Foxglove WebSocket server (protocol v1, both subprotocol names
   ``foxglove.websocket.v1`` and ``foxglove.sdk.v1``: :mod:`.live_server`, on
   ``foxglove-websocket``) bound to ``host:port`` (127.0.0.1:8765 by default;
   a taken port falls back to any free one, and the log says which) that
   relays every topic of the graph as a channel with message encoding ``cdr``
   and schema encoding ``ros2msg`` (the full concatenated definition from
   :mod:`airpulse_bringup.recording.msgdefs`), exactly as ``foxglove_bridge``
   does on a ROS machine. Messages come from raw subscriptions (the CDR bytes
   are forwarded, never decoded and re-encoded); topics that appear later are
   picked up by a periodic graph scan. Every topic is advertised, but a
   topic is subscribed in ROS only while a client subscribes to its channel
   (or the status line shows it), as ``foxglove_bridge`` does: an unwatched
   live view costs the graph nothing. The QoS of each subscription adapts to
   the publishers (reliable only if every publisher is reliable;
   transient-local only if every publisher is), as rosbag2 does, so latched
   state such as ``board/link`` arrives late too. Time is the graph's: the
   node clock (simulated time when ``use_sim_time``, read from the newest
   ``/clock``: :mod:`airpulse_bringup.sampled_clock`) stamps every message and
   is broadcast to clients every ``time_period`` (the ``time`` capability);
   ServerInfo metadata carries ``ROS_DISTRO``.
2. a one-line terminal status (``rich``) for people without Foxglove: link
   frame rate and error counters (``board/link``), attitude (``attitude``),
   pitch reference and RLS slow pitch (``control/status``), the modulation
   command (``control/modulation``) and servo power (``board/power``).

The status topics are decoded only when the line is redrawn (at
``status_period``), from the last CDR bytes received, so the relay path stays
a byte copy.
"""

from __future__ import annotations

import importlib
import logging
import math
import os
import re
import sys
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rich.console import Console
from rich.text import Text

from airpulse_bringup.ground.live_server import DEFAULT_PORT, LiveServer
from airpulse_bringup.sampled_clock import SampledSimClock
from airpulse_ros import run_node
from airpulse_ros.params import Param, ParameterRangeError, declare_parameters, regex_problem

PARAMS = [
    Param('host', '127.0.0.1', 'address the Foxglove WebSocket server binds (loopback by default)',
          read_only=True),
    Param('port', DEFAULT_PORT, 'TCP port of the Foxglove WebSocket server (0: any free port)', low=0,
          high=65535, read_only=True),
    Param('port_fallback', True, 'if the port is taken (another graph\'s live view), take any free port',
          read_only=True),
    Param('time_period', 0.1, 'period of the time broadcast to clients (steady clock) [s]',
          low=0.01, high=10.0, read_only=True),
    Param('include_regex', '.*', 'relay only topics whose full name matches this regex (re.search)',
          validate=regex_problem, read_only=True),
    Param('exclude_regex', '', 'never relay topics whose full name matches this regex ("" = none)',
          validate=regex_problem, read_only=True),
    Param('discovery_period', 1.0, 'period of the graph scan that picks up new topics [s]',
          low=0.05, high=60.0, read_only=True),
    Param('status_line', True, 'print the one-line terminal status (rich)'),
    Param('status_period', 0.5, 'status line refresh period [s]', low=0.05, high=60.0, read_only=True),
    Param('stale_timeout', 2.0, 'a status field older than this is shown as stale [s]', low=0.1, high=600.0),
]

# How often the ROS subscriptions follow the clients' (a client's first messages come this late) [s]
SYNC_PERIOD = 0.05

# Topics (relative names) the status line reads, with their message types.
STATUS_TOPICS = {
    'link': ('board/link', 'airpulse_msgs/msg/LinkStatus'),
    'attitude': ('attitude', 'airpulse_msgs/msg/AttitudeEstimate'),
    'control': ('control/status', 'airpulse_msgs/msg/ControllerStatus'),
    'modulation': ('control/modulation', 'airpulse_msgs/msg/Modulation'),
    'power': ('board/power', 'airpulse_msgs/msg/PowerStatus'),
}


def message_class(type_name: str):
    """The Python class of a ROS type name ``pkg/msg/Type`` (or ``pkg/Type``)."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'not a ROS message type name: {type_name!r}')
    pkg, sub, name = parts
    module = importlib.import_module(f'{pkg}.{sub}')
    try:
        return getattr(module, name)
    except AttributeError:
        raise ValueError(f'no message type {name!r} in {pkg}.{sub}') from None


def adapted_qos(publisher_infos) -> QoSProfile:
    """Subscription QoS compatible with every publisher (rosbag2's adaptive rule)."""
    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in publisher_infos)
    latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in publisher_infos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class _Relayed:
    """One relayed topic: its raw subscription, Foxglove channel and counters."""

    __slots__ = ('topic', 'type_name', 'cls', 'channel', 'subscription', 'count', 'last', 'last_time',
                 'last_log_time', 'status')

    def __init__(self, topic: str, type_name: str, cls, status: bool):
        self.topic = topic
        self.type_name = type_name
        self.cls = cls
        self.status = status   # shown by the status line
        self.channel: int | None = None   # Foxglove channel id (relayed topics)
        self.subscription = None
        self.count = 0
        self.last: bytes | None = None
        self.last_time = -math.inf   # monotonic, for the status line's staleness
        self.last_log_time = 0       # graph time [ns] the last message was stamped with

    def latest(self) -> tuple[int, bytes] | None:
        last = self.last
        return None if last is None else (self.last_log_time, last)


class _RosLogHandler(logging.Handler):
    """The WebSocket server's log lines (client connections, protocol errors) into the node's log."""

    def __init__(self, ros_logger):
        super().__init__(logging.INFO)
        self._ros = ros_logger

    def emit(self, record):
        text = record.getMessage()
        if record.levelno >= logging.ERROR:
            self._ros.error(text)
        elif record.levelno >= logging.WARNING:
            self._ros.warning(text)
        else:
            self._ros.info(text)


def _deg(x: float) -> str:
    return f'{math.degrees(x):+6.1f}' if math.isfinite(x) else '   nan'


class GroundStationNode(Node):
    """Foxglove WebSocket relay of the graph's topics plus a terminal status line."""

    def __init__(self, **kwargs):
        super().__init__('ground_station', **kwargs)   # kwargs: context=, parameter_overrides= (composed)
        self.p = declare_parameters(self, PARAMS)
        self._include = re.compile(self.p['include_regex'])
        self._exclude = re.compile(self.p['exclude_regex']) if self.p['exclude_regex'] else None
        self._topics: dict[str, _Relayed] = {}
        self._skipped: set[str] = set()
        self._status_names = {key: (self.resolve_topic_name(rel), t)
                              for key, (rel, t) in STATUS_TOPICS.items()}
        self._status_topics = {name for name, _ in self._status_names.values()}
        self._classes: dict[str, type] = {}

        try:
            from airpulse_bringup.recording.msgdefs import definition_text
        except ImportError as exc:  # the schema module is required for Foxglove to decode
            raise RuntimeError(f'ground_station needs airpulse_bringup.recording.msgdefs: {exc}') from exc
        self._definition_text = definition_text

        log = logging.getLogger(f'airpulse.live.{id(self)}')
        log.setLevel(logging.INFO)
        log.propagate = False
        log.addHandler(_RosLogHandler(self.get_logger()))
        try:
            self._server = LiveServer(
                'airpulse ground_station', self.p['host'], self.p['port'],
                metadata={'ROS_DISTRO': ros_distro(), 'use_sim_time': str(self.use_sim_time()).lower()},
                fallback=self.p['port_fallback'], logger=log)
        except OSError as exc:   # a host that is not ours, a taken port without fallback
            raise ParameterRangeError(self.get_name(), 'host/port', f'{self.p["host"]}:{self.p["port"]}',
                                      f'an address this machine can listen on ({exc.strerror})') from None
        self.port = self._server.port
        self.url = self._server.url
        if self.p['port'] not in (0, self.port):
            self.get_logger().warning(f'port {self.p["port"]} is taken (another live view?); '
                                      f'serving on port {self.port}')
        self.get_logger().info(
            f'Foxglove WebSocket server on {self.url} (Foxglove or Lichtblick: "Open connection" > '
            f'Foxglove WebSocket > {self.url}; subprotocols foxglove.websocket.v1 and foxglove.sdk.v1)')
        # the sim clock set from the newest /clock when read (a relayed message, the steady timers
        # below: the node-clock timers then run at most SYNC_PERIOD late), not by a callback per /clock
        self._sim_clock = SampledSimClock(self)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._time_timer = self.create_timer(self.p['time_period'], self._broadcast_time, clock=steady)
        self._sync_timer = self.create_timer(SYNC_PERIOD, self._sync_subscriptions, clock=steady)

        self._console = Console(highlight=False, soft_wrap=True)
        self._live = None
        self._discover()
        self._discovery_timer = self.create_timer(self.p['discovery_period'], self._discover)
        self._status_timer = self.create_timer(self.p['status_period'], self._on_status_timer)
        self._rate_t = time.monotonic()
        self._rate_n = 0
        self._msg_rate = 0.0

    # -- relay ----------------------------------------------------------------------------------

    def _wanted(self, topic: str) -> bool:
        if self._exclude is not None and self._exclude.search(topic):
            return False
        return bool(self._include.search(topic))

    def _publisher_infos(self, topic: str):
        return [i for i in self.get_publishers_info_by_topic(topic)
                if i.node_name != self.get_name() or i.node_namespace != self.get_namespace()]

    def _discover(self) -> None:
        """Scan the graph and advertise every new topic that has a publisher."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._topics or topic in self._skipped:
                continue
            relay = self._wanted(topic)
            if not relay and topic not in self._status_topics:
                continue
            infos = self._publisher_infos(topic)
            if not infos:
                continue   # subscribers only so far: wait for a publisher to learn its QoS
            type_name = types[0]
            if len(types) > 1:
                self.get_logger().warning(f'{topic} has several types {types}; relaying {type_name}')
            try:
                cls = message_class(type_name)
                definition = self._definition_text(type_name) if relay else None
            except Exception as exc:  # unknown type or definition: say so once, keep the rest
                self.get_logger().warning(f'not relaying {topic} [{type_name}]: {exc}')
                self._skipped.add(topic)
                continue
            entry = _Relayed(topic, type_name, cls, topic in self._status_topics)
            self._classes[type_name] = cls
            if relay:
                entry.channel = self._server.add_channel(topic, 'cdr', type_name, definition, 'ros2msg')
                if all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos):
                    self._server.set_latched(entry.channel, entry.latest)
            self._topics[topic] = entry
            self.get_logger().info(f'{"advertising" if relay else "watching"} {topic} [{type_name}]')
        self._sync_subscriptions()

    def _sync_subscriptions(self) -> None:
        """Subscribe in ROS to what a client or the status line watches; drop what nobody does."""
        server = self._server
        if server is None:
            return
        self._sim_clock.update()
        status = bool(self.get_parameter('status_line').value)
        for entry in self._topics.values():
            watched = entry.channel is not None and server.subscribed(entry.channel)
            want = watched or (status and entry.status)
            if want and entry.subscription is None:
                infos = self._publisher_infos(entry.topic)
                if not infos:
                    continue
                qos = adapted_qos(infos)
                entry.subscription = self.create_subscription(
                    entry.cls, entry.topic, lambda data, e=entry: self._on_raw(e, data), qos, raw=True)
                self.get_logger().debug(
                    f'subscribed {entry.topic} ({qos.reliability.name.lower()}, '
                    f'{qos.durability.name.lower()})')
            elif not want and entry.subscription is not None:
                self.destroy_subscription(entry.subscription)
                entry.subscription = None

    def _on_raw(self, entry: _Relayed, data: bytes) -> None:
        server = self._server
        if server is None:   # closed, the executor not yet
            return
        entry.count += 1
        entry.last_log_time = log_time = self._sim_clock.now_ns()
        entry.last = data
        entry.last_time = time.monotonic()
        if entry.channel is not None and server.subscribed(entry.channel):
            server.send(entry.channel, log_time, data)

    def _broadcast_time(self) -> None:
        # a simulated graph before its first /clock message has no time yet
        now = self._sim_clock.now_ns()
        if now > 0 and self._server is not None:
            self._server.broadcast_time(now)

    def use_sim_time(self) -> bool:
        return bool(self.get_parameter('use_sim_time').value)

    # -- status line ----------------------------------------------------------------------------

    def _latest(self, key: str):
        """The last message of a status topic, decoded, and whether it is fresh."""
        name, type_name = self._status_names[key]
        entry = self._topics.get(name)
        if entry is None or entry.last is None:
            return None, False
        try:
            msg = deserialize_message(entry.last, self._classes[entry.type_name])
        except Exception:
            return None, False
        return msg, (time.monotonic() - entry.last_time) <= self.p['stale_timeout']

    def status_text(self) -> Text:
        """The status line (a rich Text): one field per status topic, dim when stale."""
        text = Text()

        def field(label: str, body: str | None, fresh: bool, style: str = '') -> None:
            if text:
                text.append(' | ', style='dim')
            text.append(label + ' ', style='bold')
            if body is None:
                text.append('--', style='dim')
            else:
                text.append(body, style=style if fresh else 'dim')

        link, fresh = self._latest('link')
        if link is None:
            field('link', None, False)
        else:
            errors = link.crc_errors + link.framing_errors + link.unknown_messages + link.dropped_sequence
            state = 'up' if link.connected else 'DOWN'
            field('link', f'{state} {link.rx_frame_rate:5.0f} fr/s err {errors} '
                  f'(crc {link.crc_errors} frm {link.framing_errors} drop {link.dropped_sequence})',
                  fresh, '' if link.connected and not errors else 'red')

        att, fresh = self._latest('attitude')
        field('att r/p/y', None if att is None else
              f'{_deg(att.roll)} {_deg(att.pitch)} {_deg(att.yaw)} deg', fresh)

        ctl, fresh = self._latest('control')
        if ctl is None:
            field('pitch ref/slow', None, False)
        else:
            flags = ' FAILSAFE ' + ctl.failsafe_reason if ctl.failsafe else ('' if ctl.armed else ' disarmed')
            field('pitch ref/slow', f'{_deg(ctl.pitch_reference)} {_deg(ctl.pitch_feedback)} deg{flags}',
                  fresh, 'red' if ctl.failsafe else '')

        mod, fresh = self._latest('modulation')
        if mod is None:
            field('mod', None, False)
        elif mod.channel == 1:   # Modulation.CHANNEL_STAR
            field('mod', f'STAR A_s {mod.a_s:+.3f} A_d {mod.a_d:+.3f}', fresh)
        else:
            field('mod', f'offset d_s {_deg(mod.delta_s)} d_d {_deg(mod.delta_d)} deg', fresh)

        pw, fresh = self._latest('power')
        field('power', None if pw is None else
              f'{pw.power:5.2f} W ({pw.bus_voltage:.1f} V, L {pw.servo_current[0]:.2f} '
              f'R {pw.servo_current[1]:.2f} A)', fresh)

        server = self._server
        subscribed = server.subscribed_channels() if server is not None else 0
        dropped = server.dropped if server is not None else 0
        field('ws', f':{self.port} {len(self._topics)} topics '
              f'{subscribed} subscribed {self._msg_rate:.0f} msg/s'
              + (f' dropped {dropped} (client too slow)' if dropped else ''), True, 'red' if dropped else '')
        return text

    def _on_status_timer(self) -> None:
        now = time.monotonic()
        n = sum(e.count for e in self._topics.values())
        if now > self._rate_t:
            self._msg_rate = (n - self._rate_n) / (now - self._rate_t)
        self._rate_t, self._rate_n = now, n
        if not self.get_parameter('status_line').value:
            return
        line = self.status_text()
        if self._console.is_terminal:
            if self._live is None:
                from rich.live import Live
                self._live = Live(line, console=self._console, auto_refresh=False, transient=False)
                self._live.start()
            self._live.update(line, refresh=True)
        else:
            self._console.print(line)
            sys.stdout.flush()

    def close(self) -> None:
        """Stop the status display and the WebSocket server (run_node calls this)."""
        if self._live is not None:
            self._live.stop()
            self._live = None
        server, self._server = getattr(self, '_server', None), None
        if server is not None:
            server.close()
        sim_clock = getattr(self, '_sim_clock', None)
        if sim_clock is not None:
            sim_clock.destroy()


def ros_distro() -> str:
    """``ROS_DISTRO`` of the environment (a sourced ROS), else the distribution of the pinned wheels."""
    from airpulse_bringup.recording.writer import ROS_DISTRO

    return os.environ.get('ROS_DISTRO') or ROS_DISTRO


def main(args=None) -> int:
    return run_node(GroundStationNode, args, executor='single')  # raw subscriptions


if __name__ == '__main__':
    sys.exit(main())
