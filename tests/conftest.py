"""Shared fixtures: ROS graphs on isolated domains, always torn down.

Every graph started here sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a
``ROS_DOMAIN_ID`` of its own (see ``docs/ros2-from-pypi.md``):
discovery stays on loopback, and parallel or leftover graphs never cross-talk.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from airpulse_bringup.flight.graph import graph_environment, pick_domain_id

REPO = Path(__file__).resolve().parents[1]
#: The real flight log shipped with the repo (examples/flight_logs/README.md).
FLIGHT_LOG = REPO / 'examples' / 'flight_logs' / 'pitch_offset_trial2.csv.gz'
VENV_BIN = Path(sys.executable).parent

# The repository is the whole product: nothing in a test may read the reference folder that
# happens to sit beside the checkout on developer machines and in CI (users do not have it).
_OUTSIDE = str(REPO.parent / 'shared') + os.sep


def _no_reads_outside_the_repo(event: str, args: tuple) -> None:
    if event == 'open' and isinstance(args[0], (str, bytes, os.PathLike)):
        path = os.path.abspath(os.fsdecode(args[0]))
        if path.startswith(_OUTSIDE):
            raise PermissionError(f'a test read {path}, outside the repository')


sys.addaudithook(_no_reads_outside_the_repo)

# The test process itself must never discover beyond loopback either.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)

_domain_counter = [0]


def allocate_domain_id() -> int:
    """A ROS_DOMAIN_ID for one graph: distinct per graph within a run, in AIRPULSE_TEST_DOMAINS
    (:func:`airpulse_bringup.flight.graph.pick_domain_id`)."""
    _domain_counter[0] += 1
    return pick_domain_id(_domain_counter[0])


def graph_env(domain_id: int, extra: dict | None = None) -> dict:
    """:func:`airpulse_bringup.flight.graph.graph_environment`, uncoloured logs, plus ``extra``."""
    env = graph_environment(domain_id)
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    # each graph's domain is its own (allocate_domain_id): the 3.5 s busy-domain probe at every
    # flight's start is skipped (tests/graph/test_domains.py runs it)
    env.setdefault('AIRPULSE_DOMAIN_PROBE_S', '0')
    if extra:
        env.update(extra)
    return env


class RosContext:
    """An isolated rclpy context (own domain) with a single-threaded executor."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.domain_id = domain_id
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._nodes = []

    def create_node(self, name: str, **kwargs):
        import rclpy

        node = rclpy.create_node(name, context=self.context, **kwargs)
        self.add_node(node)
        return node

    def add_node(self, node):
        self._nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, predicate, timeout: float = 10.0, step: float = 0.02) -> bool:
        """Spin until ``predicate()`` is true; False if ``timeout`` passes first."""
        deadline = time.monotonic() + timeout
        while True:
            if predicate():
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return bool(predicate())
            self.executor.spin_once(timeout_sec=min(step, remaining))

    def spin_for(self, duration: float) -> None:
        """Spin for a fixed time (for collecting data, not for synchronisation)."""
        end = time.monotonic() + duration
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.02, end - time.monotonic()))

    def close(self):
        import rclpy

        for node in self._nodes:
            try:
                self.executor.remove_node(node)
                node.destroy_node()
            except RuntimeError:  # rclpy's InvalidHandle: destroyed with its context already
                pass
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


class RosGraph(RosContext):
    """A test graph: node processes started as ``ros2 run`` would, plus an
    in-process probe node ``node`` on the same isolated domain."""

    def __init__(self, domain_id: int, tmp_path: Path):
        super().__init__(domain_id)
        self.env = graph_env(domain_id)
        self.tmp_path = tmp_path
        self.node = self.create_node('test_probe')
        self.processes: list[tuple[str, subprocess.Popen, Path]] = []

    def start(self, executable: str, *ros_args: str, name: str | None = None,
              env: dict | None = None, args: tuple[str, ...] = ()) -> subprocess.Popen:
        """Start ``.venv/bin/<executable> [args] --ros-args <ros_args>`` as its own process.

        Output goes to a log file under the test's tmp dir (shown on failure
        by :meth:`output`)."""
        cmd = [str(VENV_BIN / executable), *args]
        if ros_args:
            cmd += ['--ros-args', *ros_args]
        return self.start_command(cmd, name=name or executable, env=env)

    def start_command(self, cmd: list[str], name: str, env: dict | None = None,
                      cwd: Path | None = None) -> subprocess.Popen:
        """Start any command in the graph's environment (own process group)."""
        label = name
        log_path = self.tmp_path / f'{label}.{len(self.processes)}.log'
        log = open(log_path, 'wb')
        proc = subprocess.Popen(cmd, env={**self.env, **(env or {})}, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True, cwd=cwd)
        log.close()
        self.processes.append((label, proc, log_path))
        return proc

    def output(self, proc: subprocess.Popen) -> str:
        for _, p, path in self.processes:
            if p is proc:
                return path.read_text(errors='replace')
        return ''

    def stop(self, proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 10.0) -> int:
        """Send ``sig`` and wait; escalate to SIGKILL after ``timeout``."""
        if proc.poll() is None:
            try:
                proc.send_signal(sig)
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self._signal(proc, signal.SIGKILL)
                proc.wait(timeout=5)
        return proc.returncode

    def _count(self, fn, topic: str) -> int:
        name = topic if topic.startswith('/') else '/' + topic
        return len(fn(name))

    def wait_for_publishers(self, topic: str, count: int = 1, timeout: float = 15.0) -> bool:
        return self.spin_until(
            lambda: self._count(self.node.get_publishers_info_by_topic, topic) >= count, timeout)

    def wait_for_subscribers(self, topic: str, count: int = 1, timeout: float = 15.0) -> bool:
        return self.spin_until(
            lambda: self._count(self.node.get_subscriptions_info_by_topic, topic) >= count, timeout)

    def wait_for_node(self, name: str, timeout: float = 15.0) -> bool:
        return self.spin_until(lambda: name in self.node.get_node_names(), timeout)

    def collect(self, topic: str, msg_type, qos=None) -> list:
        """Subscribe ``topic`` on the probe node; the returned list fills as messages arrive."""
        from rclpy.qos import QoSProfile

        received: list = []
        self.node.create_subscription(msg_type, topic, received.append,
                                      qos if qos is not None else QoSProfile(depth=100))
        return received

    @staticmethod
    def _signal(proc: subprocess.Popen, sig) -> None:
        from airpulse_bringup.flight.graph import signal_group

        signal_group(proc, sig)

    def close(self):
        for _, proc, _ in self.processes:
            if proc.poll() is None:
                self._signal(proc, signal.SIGINT)
        deadline = time.monotonic() + 10
        for _, proc, _ in self.processes:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            if proc.poll() is None:
                self._signal(proc, signal.SIGKILL)
                proc.wait(timeout=5)
        super().close()


@pytest.fixture
def ros_context():
    ctx = RosContext(allocate_domain_id())
    try:
        yield ctx
    finally:
        ctx.close()


@pytest.fixture
def ros_graph(tmp_path):
    graph = RosGraph(allocate_domain_id(), tmp_path)
    try:
        yield graph
    finally:
        graph.close()


@pytest.fixture(scope='session')
def flight_log() -> Path:
    """The in-repo real flight log (never skipped: a missing file is a failure)."""
    if not FLIGHT_LOG.is_file():
        pytest.fail(f'the example flight log is missing: {FLIGHT_LOG}')
    return FLIGHT_LOG


def pytest_collection_modifyitems(config, items):
    """The ``graph`` marker (docs/architecture.md, "Contributing") on every test that starts a ROS
    graph of processes: everything in tests/graph and any test using the ``ros_graph`` fixture."""
    for item in items:
        if item.nodeid.startswith('tests/graph/') or 'ros_graph' in getattr(item, 'fixturenames', ()):
            item.add_marker(pytest.mark.graph)
