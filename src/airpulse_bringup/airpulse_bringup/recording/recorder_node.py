"""The ``recorder`` node: every topic of the graph into a rosbag2-compatible MCAP bag.

docs/architecture.md, "Recording". The node is a thin layer over
:class:`airpulse_bringup.recording.writer.BagWriter` (which imports no ROS) and behaves like
``ros2 bag record -a -s mcap``:

- topics: all topics with at least one publisher (as rosbag2 ``-a``, which
  includes ``/rosout`` and ``/parameter_events``; hidden topics, a name part
  starting with ``_``, only with ``include_hidden``), or the ``topics`` list
  and/or the ``include_regex`` matches, minus the ``exclude_regex`` matches
  (``re.search``, like rosbag2's ``--regex`` / ``--exclude-regex``);
- the graph is polled every ``discovery_period_s``, so topics that appear
  mid-flight are picked up;
- RAW subscriptions: the CDR bytes are written as they come (no decode and
  re-encode); log time = reception (system clock, or ROS time with
  ``use_sim_time``: the newest ``/clock`` at the take,
  :mod:`airpulse_bringup.sampled_clock`), publish time = the publisher's
  source timestamp;
- messages are taken in batches: after each wake-up everything pending on
  every topic is taken, then the recorder lets ``take_batch_ms`` (10 ms) of
  messages gather in the subscriptions' histories; rclpy's executor rebuilds
  its wait set for every dispatch, which at ~1000 messages/s cost most of the
  recorder's CPU (log times are up to ``take_batch_ms`` late);
- the subscription QoS adapts to the publishers as rosbag2 does (reliable only
  if every publisher is, transient-local only if every publisher is), with a
  deep ``queue_depth``; the offered QoS of the publishers present when a
  topic is first recorded are stored in the bag, the same list in the MCAP
  channel and in metadata.yaml, as rosbag2 does (publishers joining later
  change the subscription, not the stored list);
- the bag's chunks are closed at most ``chunk_duration_s`` apart, so a SIGKILL
  loses about a second; ``airpulse bag repair`` restores the rest;
- on SIGINT or SIGTERM the recorder keeps taking messages until the topics are
  quiet (``drain_s`` at most), then writes the summary and ``metadata.yaml``; on
  SIGHUP (its starter died, airpulse_ros.lifetime) it writes them at once, without
  fsync, and ends within ``airpulse_ros.lifetime.DEATH_GRACE_S`` in any case;
- a stream that resumes after ``gap_report_s`` of silence (and three of its
  longest intervals before; the link to the graph was down) is reported once
  per outage: "recording resumed after a gap of N s";
- a write that fails (a full disk, ENOSPC, or any other OSError) stops the
  recording, not the node: it is logged once, the file is closed as it is
  (every chunk written before stays, ``airpulse bag repair`` restores the
  summary and ``metadata.yaml``), later messages are taken and counted in
  ``dropped_after_failure``, and the flight goes on.
"""

from __future__ import annotations

import importlib
import re
import signal
import sys
import time
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from airpulse_bringup.recording import msgdefs
from airpulse_bringup.recording.writer import BagWriter
from airpulse_bringup.sampled_clock import SampledSimClock
from airpulse_ros import run_node
from airpulse_ros.params import Param, ParameterRangeError, declare_parameters, regex_problem

COMPRESSIONS = ('zstd', 'lz4', 'none')
EVENT_TOPICS = frozenset({'/rosout', '/parameter_events'})   # no steady rate: silence says nothing



PARAMS = [
    Param('bag', '', 'output bag directory; empty: bags/rosbag2_<UTC date-time> in the working directory',
          read_only=True),
    Param('include_regex', '', 'record topics whose name matches (re.search); with `topics`: either',
          read_only=True, validate=regex_problem),
    Param('exclude_regex', '', 'never record topics whose name matches (re.search), e.g. "^/rosout$"',
          read_only=True, validate=regex_problem),
    Param('include_hidden', False, 'also record hidden topics (a name part starting with "_")',
          read_only=True),
    Param('split_size_mb', 0.0, 'start a new .mcap file at this size [MB]; 0: never', low=0.0, high=1e6,
          read_only=True),
    Param('split_duration_s', 0.0, 'start a new .mcap file after this much log time [s]; 0: never',
          low=0.0, high=1e7, read_only=True),
    Param('compression', 'none', 'MCAP chunk compression (none: rosbag2_storage_mcap\'s default)',
          choices=COMPRESSIONS, read_only=True),
    Param('chunk_duration_s', 1.0, 'close a chunk at least this often [s]: the data a SIGKILL can lose',
          low=0.01, high=60.0, read_only=True),
    Param('chunk_size_kb', 768, 'close a chunk at this uncompressed size [KiB]', low=1, high=1_048_576,
          read_only=True),
    Param('queue_depth', 1000, 'subscription history depth per topic (keep last)', low=1, high=1_000_000,
          read_only=True),
    Param('discovery_period_s', 0.5, 'graph poll period for topics that appear mid-flight [s]',
          low=0.05, high=60.0, read_only=True),
    Param('take_batch_ms', 10.0, 'after taking what is pending, let messages gather this long [ms] before '
          'the next wait (log times are then up to this late); 0: take each message on arrival',
          low=0.0, high=100.0, read_only=True),
    Param('gap_report_s', 1.0, 'a stream silent this long [s] (and 3 of its longest intervals) that '
          'resumes is reported: "recording resumed after a gap of N s" (a link to the graph was down)',
          low=0.1, high=3600.0, read_only=True),
    Param('drain_s', 0.5, 'on SIGINT/SIGTERM keep taking messages at most this long [s]', low=0.0, high=10.0,
          read_only=True),
]


def is_hidden(topic: str) -> bool:
    """rosbag2's hidden topic rule: a name part starting with an underscore."""
    return any(part.startswith('_') for part in topic.split('/') if part)


def import_message(type_name: str):
    """The rclpy message class of 'pkg/msg/Type'."""
    pkg, name = msgdefs.normalize_type(type_name)
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def adapted_qos(offered, depth: int) -> QoSProfile:
    """rosbag2's subscription QoS for a topic's offered QoS: reliable only if every publisher
    is reliable, transient-local only if every publisher is; keep last ``depth``."""
    offered = list(offered)
    reliable = bool(offered) and all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def default_bag_name() -> str:
    return str(Path('bags') / time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S', time.gmtime()))


class RecorderNode(Node):
    """Record the graph's topics to a rosbag2 (MCAP) bag; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        self.declare_parameter('topics', Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description='topics to record (relative names resolved in the node namespace); '
                        'unset or empty, with no include_regex: all topics', read_only=True))
        p = declare_parameters(self, PARAMS)
        try:
            listed = self.get_parameter('topics').value or []
        except rclpy.exceptions.ParameterUninitializedException:
            listed = []
        self._listed = {self.resolve_topic_name(t) for t in listed if t}
        self._include = re.compile(p['include_regex']) if p['include_regex'] else None
        self._exclude = re.compile(p['exclude_regex']) if p['exclude_regex'] else None
        self._include_hidden = bool(p['include_hidden'])
        self._depth = int(p['queue_depth'])
        self._batch_s = float(p['take_batch_ms']) * 1e-3
        self._drain_ns = int(p['drain_s'] * 1e9)
        self._gap_ns = int(p['gap_report_s'] * 1e9)
        self._gap_reported_ns = 0
        self.gaps: list[float] = []   # the silences reported [s]
        self._use_sim_time = bool(self.get_parameter('use_sim_time').value)
        # the sim clock set at each take from the newest /clock, not by a callback per /clock
        self._sim_clock = SampledSimClock(self)

        path = p['bag'] or default_bag_name()
        try:
            self.bag = BagWriter(
                path, compression=p['compression'], chunk_size=int(p['chunk_size_kb']) * 1024,
                chunk_duration_s=p['chunk_duration_s'], split_size_bytes=int(p['split_size_mb'] * 1e6),
                split_duration_s=p['split_duration_s'],
                custom_data={'recorder': 'airpulse_bringup recorder'})
        except FileExistsError as exc:
            raise ParameterRangeError(self.get_name(), 'bag', path, 'a new or empty directory') from exc
        self.bag_path = self.bag.path

        # topic -> (subscription, type name, its QoS, number of publishers when last polled)
        self._subs: dict[str, tuple[object, str, QoSProfile, int]] = {}
        self._writers: dict[str, tuple[object, object]] = {}  # topic -> (subscription, its writer)
        self._skipped: set[str] = set()
        self.received: dict[str, int] = {}
        self._last_message_ns = 0
        self.write_error: OSError | None = None  # the write that stopped the recording
        self.dropped_after_failure = 0
        self._stop_requested_ns: int | None = None
        self.on_stopped = None  # called once recording has stopped (main(): shut rclpy down)
        self._keep_subscriptions = False   # close() without destroying them (parent death)
        self.stopped = False

        self.poll_graph()
        # housekeeping on the steady clock: under use_sim_time the sim clock may stand still
        # (a paused simulator) while topics appear and chunks wait to be flushed
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(p['discovery_period_s'], self.poll_graph, clock=steady)
        self.create_timer(min(0.1, p['chunk_duration_s'] / 4), self._tick, clock=steady)
        self.get_logger().info(
            f'recording to {self.bag_path} ({p["compression"]}, chunks <= {p["chunk_duration_s"]} s'
            + (f', {len(self._listed)} listed topics' if self._listed else '')
            + (f', include {p["include_regex"]!r}' if self._include else '')
            + (f', exclude {p["exclude_regex"]!r}' if self._exclude else '') + ')')

    # ---- topic selection ---------------------------------------------------------------------

    def wanted(self, topic: str) -> bool:
        """Whether ``topic`` (absolute name) is to be recorded by this node's filters."""
        if self._exclude is not None and self._exclude.search(topic):
            return False
        if self._listed or self._include is not None:
            return topic in self._listed or (self._include is not None and bool(self._include.search(topic)))
        return self._include_hidden or not is_hidden(topic)

    def poll_graph(self) -> None:
        """Subscribe new topics (with publishers) that pass the filters; adapt QoS to new publishers."""
        if self.stopped:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._skipped or not self.wanted(topic):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            known = self._subs.get(topic)
            if known is not None:
                if len(infos) != known[3]:
                    self._publishers_changed(topic, infos)
                continue
            type_name = types[0]
            if len(types) > 1:
                self.get_logger().warning(f'{topic} has several types {types}; recording {type_name}')
            try:
                msg_type = import_message(type_name)
            except (ImportError, AttributeError, ValueError) as exc:
                self.get_logger().warning(f'not recording {topic}: no Python type {type_name} ({exc})')
                self._skipped.add(topic)
                continue
            offered = [i.qos_profile for i in infos if i.topic_type == type_name]
            self.bag.add_topic(topic, type_name, offered)
            self._subscribe(topic, msg_type, type_name, offered, len(infos))
            self.get_logger().info(f'recording {topic} [{type_name}]')

    def _subscribe(self, topic, msg_type, type_name, offered, n_publishers) -> None:
        qos = adapted_qos(offered, self._depth)
        self.received.setdefault(topic, 0)
        bag_write = self.bag.write
        received = self.received
        use_sim_time = self._use_sim_time
        clock = self.get_clock()

        rx = [0, 0, 0]   # this topic's first and last receipt, longest interval, steady clock [ns]

        def write(data: bytes, info) -> None:
            now = clock.now().nanoseconds if use_sim_time else time.time_ns()
            n = received[topic] = received[topic] + 1
            mono = self._last_message_ns = time.monotonic_ns()
            last = rx[1]
            if last:
                interval = mono - last
                if interval >= self._gap_ns:
                    self._resumed(topic, rx, mono, n)
                if interval > rx[2]:
                    rx[2] = interval
            else:
                rx[0] = mono
            rx[1] = mono
            if self.write_error is not None:
                self.dropped_after_failure += 1
                return
            try:
                bag_write(topic, data, now, info.get('source_timestamp') or now,
                          info.get('publication_sequence_number') or 0)
            except OSError as exc:
                self._write_failed(exc)

        def on_message(data: bytes, info) -> None:
            self._sim_clock.update()
            write(data, info)
            self._drain()
            if self._batch_s > 0.0 and self._stop_requested_ns is None:
                time.sleep(self._batch_s)  # messages gather in the histories meanwhile
                self._drain()

        sub = self.create_subscription(msg_type, topic, on_message, qos, raw=True)
        self._subs[topic] = (sub, type_name, qos, n_publishers)
        self._writers[topic] = (sub, write)

    def _resumed(self, topic: str, rx: list[int], now_ns: int, n: int) -> None:
        """Messages on ``topic`` again after ``gap_report_s`` or more of silence (a link to the graph
        was down): said once per outage, by the first stream back. A stream: not an event topic, at
        least 12 messages over at least ``gap_report_s``, the silence 3 times its longest interval."""
        first_ns, last_ns, longest_ns = rx
        if (topic in EVENT_TOPICS or n < 12 or last_ns - first_ns < self._gap_ns
                or now_ns - last_ns < 3 * longest_ns or last_ns < self._gap_reported_ns):
            return
        self._gap_reported_ns = now_ns
        self.gaps.append((now_ns - last_ns) * 1e-9)
        self.get_logger().warning(f'recording resumed after a gap of {self.gaps[-1]:.1f} s (nothing '
                                  f'received meanwhile; {topic} first back)')

    def _drain(self) -> None:
        """Take every message already waiting on any recorded topic, in one go.

        rclpy's executor rebuilds its whole wait set for each message it dispatches, which
        cost the recorder ~80 % of its CPU at ~1000 messages/s; taking what else is pending
        right away (the same raw take the executor does) amortises one wait over them all.
        """
        for sub, write in list(self._writers.values()):
            try:
                with sub.handle:
                    while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                        write(*taken)
            except InvalidHandle:  # resubscribed meanwhile (QoS adaptation)
                continue

    def _write_failed(self, exc: OSError) -> None:
        """Stop recording after a failed write (say so once); the node and the flight go on."""
        if self.write_error is not None:
            return
        self.write_error = exc
        self.dropped_after_failure += 1
        self.bag.abandon()
        self.get_logger().error(
            f'recording stopped: cannot write {self.bag_path}: {exc.strerror or exc}; the bag keeps what '
            f'was written ({sum(self.received.values()) - 1} messages taken so far), repair it with '
            f'`airpulse bag repair {self.bag_path}` once there is room; the flight goes on')

    def subscription_qos(self, topic: str) -> QoSProfile | None:
        """The QoS the recorder subscribes ``topic`` (absolute name) with; None if not recorded."""
        known = self._subs.get(topic)
        return None if known is None else known[2]

    def _publishers_changed(self, topic, infos) -> None:
        sub, type_name, qos, _ = self._subs[topic]
        offered = [i.qos_profile for i in infos if i.topic_type == type_name]
        new = adapted_qos(offered, self._depth)
        weaker = ((new.reliability == ReliabilityPolicy.BEST_EFFORT and qos.reliability != new.reliability)
                  or (new.durability == DurabilityPolicy.VOLATILE and qos.durability != new.durability))
        if weaker:
            # a best-effort or volatile publisher joined: the stricter subscription would not match it
            # (never upgraded: a best-effort subscription matches every publisher)
            self.get_logger().info(
                f'{topic}: publishers changed, resubscribing {new.reliability.name.lower()}')
            self.destroy_subscription(sub)
            self._subscribe(topic, import_message(type_name), type_name, offered, len(infos))
        else:
            self._subs[topic] = (sub, type_name, qos, len(infos))

    # ---- stopping ----------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Stop recording once the topics are quiet (``drain_s`` at most), then finalise."""
        if self._stop_requested_ns is None:
            self._stop_requested_ns = time.monotonic_ns()

    def _tick(self) -> None:
        if self.stopped:
            return
        if self.write_error is None:
            try:
                self.bag.flush_if_due()
            except OSError as exc:
                self._write_failed(exc)
        if self._stop_requested_ns is not None:
            now = time.monotonic_ns()
            waited = now - self._stop_requested_ns
            quiet = (now - self._last_message_ns) >= 100_000_000
            if waited >= self._drain_ns or (quiet and waited >= 100_000_000):
                self.close()
                if self.on_stopped is not None:
                    self.on_stopped()

    def close(self) -> None:
        """Finalise the bag (summary section, metadata.yaml); idempotent."""
        if self.stopped:
            return
        self.stopped = True
        self._sim_clock.destroy()
        undestroyed = 0
        for sub, *_ in ([] if self._keep_subscriptions else self._subs.values()):
            try:
                self.destroy_subscription(sub)
            except InvalidHandle:  # the context is shut down already; the bag still closes
                undestroyed += 1
        if undestroyed:
            print(f'[recorder] {undestroyed} subscriptions were gone with the context', file=sys.stderr,
                  flush=True)
        if self.write_error is None:
            try:
                meta = self.bag.close()
            except OSError as exc:
                self.write_error = exc
                self.bag.abandon()
                print(f'[recorder] {self.bag_path}: cannot finish the bag: {exc.strerror or exc}; repair it '
                      f'with `airpulse bag repair {self.bag_path}`', file=sys.stderr, flush=True)
                return
        else:
            # the logger may be shut down already: plain stderr
            why = self.write_error.strerror or self.write_error
            print(f'[recorder] {self.bag_path}: recording stopped early ({why}); '
                  f'{self.dropped_after_failure} messages not written; repair it with '
                  f'`airpulse bag repair {self.bag_path}`',
                  file=sys.stderr, flush=True)
            return
        info = meta['rosbag2_bagfile_information']
        # the logger may be shut down already: plain stderr
        print(f'[recorder] {self.bag_path}: {info["message_count"]} messages, {len(self._subs)} topics, '
              f'{info["duration"]["nanoseconds"] / 1e9:.1f} s', file=sys.stderr, flush=True)

    def on_parent_death(self) -> None:
        """The process that started this node died (airpulse_ros.lifetime): finalise without the
        drain and without waiting for the disk (no fsync; the page cache writes the file out), nor for
        the middleware (the subscriptions stay: the executor no longer spins, the process ends)."""
        self.bag.sync = False
        self._keep_subscriptions = True

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM: drain and finalise; a second signal stops at once."""
        def handler(signum, frame):
            if self._stop_requested_ns is not None:
                raise KeyboardInterrupt
            self.request_stop()
        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

        def shutdown():
            rclpy.try_shutdown(context=self.context)
        self.on_stopped = shutdown


def _make_node() -> RecorderNode:
    node = RecorderNode()
    node.install_signal_handlers()
    return node


def main(args=None) -> int:
    return run_node(_make_node, args, executor='single')  # raw subscriptions


if __name__ == '__main__':
    sys.exit(main())
