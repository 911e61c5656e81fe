"""Starting the AirPulse graph: one process per node, or composed in one process.

The two process models of docs/architecture.md ("Process models"):

- :class:`ProcessGraph` starts each node as its own process, exactly the
  console script ``ros2 run <pkg> <exe>`` would start, with
  ``--ros-args --params-file`` for the node defaults and a generated
  overrides file for what this run changes (ports, bag, channel, profile);
- :class:`ComposedGraph` instantiates every node class in this process on
  rclpy's ``EventsExecutor`` (lowest latency), loading the same params files.

Both set ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID``
of the graph's own (``ros2-from-pypi.md``: discovery must stay on loopback).
"""

from __future__ import annotations

import importlib
import inspect
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

REPO_CONFIG = Path(__file__).resolve().parents[2] / 'config'

# executable -> (package, node module). The node class is the rclpy Node
# subclass defined in the module (one per module, as in ros2/demos).
NODES: dict[str, tuple[str, str]] = {
    'sim_board': ('airpulse_bridge', 'airpulse_bridge.sim.sim_board_node'),
    'board_bridge': ('airpulse_bridge', 'airpulse_bridge.link.bridge_node'),
    'estimator': ('airpulse_estimator', 'airpulse_estimator.estimator_node'),
    'attitude_controller': ('airpulse_controller', 'airpulse_controller.controller_node'),
    'star_cpg': ('airpulse_cpg', 'airpulse_cpg.cpg_node'),
    'recorder': ('airpulse_bringup', 'airpulse_bringup.recording.recorder_node'),
    'ground_station': ('airpulse_bringup', 'airpulse_bringup.ground.ground_station_node'),
}


def config_file(name: str) -> Path:
    """``config/<name>.yaml`` of the installed bringup package (or the repo)."""
    candidates = [REPO_CONFIG / f'{name}.yaml']
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory('airpulse_bringup')) / 'config' / f'{name}.yaml')
    except (ImportError, LookupError, ValueError, OSError):  # not installed with colcon: the repo's file
        pass
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(f'no params file {name}.yaml in ' + ', '.join(str(c.parent) for c in candidates))


# Fast DDS's default port mapping stays valid up to domain 232; AIRPULSE_TEST_DOMAINS=LOW-HIGH confines
# the graphs of one user (a test run, or `airpulse sim` without --domain-id) to a range of their own,
# so several users of one machine never meet (docs/architecture.md, "Process models").
DOMAINS_VARIABLE = 'AIRPULSE_TEST_DOMAINS'
DEFAULT_DOMAINS = (1, 101)


def domain_range(environ: dict | None = None) -> tuple[int, int]:
    """(low, high) of the ROS_DOMAIN_IDs graphs may use: ``AIRPULSE_TEST_DOMAINS=LOW-HIGH``, else 1-101."""
    text = (os.environ if environ is None else environ).get(DOMAINS_VARIABLE)
    if not text:
        return DEFAULT_DOMAINS
    try:
        low, high = (int(x) for x in text.split('-'))
    except ValueError:
        raise ValueError(f'{DOMAINS_VARIABLE}={text!r}: expected LOW-HIGH, e.g. 21-40') from None
    if not 0 <= low < high <= 232:
        raise ValueError(f'{DOMAINS_VARIABLE}={text!r}: expected 0 <= LOW < HIGH <= 232')
    return low, high


#: node names of an AirPulse graph (its nodes and the flight director's)
AIRPULSE_NODE_NAMES = frozenset(NODES) | {'flight_director', 'flight_director_probe'}
# a new participant learns a node's name within 0.1-0.2 s, or else at the next periodic participant
# announcement, about 3 s on (measured on loopback: 0.12-0.83 s in 8 of 12 probes, 2.0-3.0 s in 4)
DOMAIN_PROBE_S = 3.5
#: seconds the probe listens instead (README "Running"); 0 skips it, for a domain the caller owns
PROBE_VARIABLE = 'AIRPULSE_DOMAIN_PROBE_S'


def domain_probe_seconds(environ: dict | None = None) -> float:
    """How long :func:`airpulse_nodes_on` listens: ``AIRPULSE_DOMAIN_PROBE_S`` (0 to 30 s; 0: no probe,
    the caller owns the domain, as a test harness handing each graph its own does), else
    :data:`DOMAIN_PROBE_S`. ValueError naming the variable on anything else."""
    text = (os.environ if environ is None else environ).get(PROBE_VARIABLE)
    if not text:
        return DOMAIN_PROBE_S
    try:
        seconds = float(text)
    except ValueError:
        seconds = float('nan')
    if not 0.0 <= seconds <= 30.0:
        raise ValueError(f'{PROBE_VARIABLE}={text!r}: expected seconds in [0, 30] (0: no probe)')
    return seconds


def airpulse_nodes_on(domain_id: int, seconds: float | None = None) -> list[str]:
    """AirPulse node names already on ``domain_id`` (loopback discovery), from a probe of ``seconds``
    (default :func:`domain_probe_seconds`; none at 0)."""
    if seconds is None:
        seconds = domain_probe_seconds()
    if seconds <= 0.0:
        return []
    import rclpy

    previous = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node('airpulse_domain_probe', context=context)
        deadline = time.monotonic() + seconds
        while True:
            found = sorted({n for n in node.get_node_names() if n in AIRPULSE_NODE_NAMES})
            if found or time.monotonic() >= deadline:
                node.destroy_node()
                return found
            time.sleep(0.05)
    finally:
        rclpy.try_shutdown(context=context)
        if previous is None:
            os.environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
        else:
            os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = previous


def pick_domain_id(index: int | None = None, tries: int = 8) -> int:
    """A ROS_DOMAIN_ID for a new graph in :func:`domain_range`.

    ``index`` given (tests): the ``index``-th of this process, distinct per index within the range,
    spread by process id across processes, no probe. Otherwise random candidates, each checked free
    of AirPulse nodes by :func:`airpulse_nodes_on`; RuntimeError if ``tries`` are all taken."""
    low, high = domain_range()
    if index is not None:
        return low + (os.getpid() * 7 + index) % (high - low)
    candidates = random.sample(range(low, high + 1), min(tries, high - low + 1))
    for domain_id in candidates:
        if not airpulse_nodes_on(domain_id):
            return domain_id
    raise RuntimeError(f'no free ROS_DOMAIN_ID: {len(candidates)} tried in {low}-{high}, each has AirPulse '
                       'nodes; pass --domain-id')


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


DISCOVERY_RANGES = ('LOCALHOST', 'SUBNET')


def graph_environment(domain_id: int, base: dict | None = None, discovery: str = 'LOCALHOST') -> dict:
    """The environment of a graph's processes: its domain, discovery on loopback only (or, a graph
    split across hosts, ``SUBNET``: README "Two hosts"), unbuffered output."""
    if discovery not in DISCOVERY_RANGES:
        raise ValueError(f'discovery range {discovery!r}: one of {DISCOVERY_RANGES}')
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['PYTHONUNBUFFERED'] = '1'
    return env


def executable_path(exe: str) -> Path:
    """The console script of node ``exe``: beside this interpreter (pip path),
    else where ``ros2 run`` looks (``<prefix>/lib/<pkg>/<exe>``)."""
    here = Path(sys.executable).parent / exe
    if here.is_file():
        return here
    pkg = NODES[exe][0]
    try:
        from ament_index_python.packages import get_package_prefix

        path = Path(get_package_prefix(pkg)) / 'lib' / pkg / exe
        if path.is_file():
            return path
    except (ImportError, LookupError, ValueError, OSError):  # not installed with colcon: look on PATH
        pass
    found = shutil.which(exe)
    if found:
        return Path(found)
    raise FileNotFoundError(f'executable {exe!r} of package {pkg!r} not found')


def node_class(exe: str):
    """The Node subclass implementing executable ``exe``."""
    from rclpy.node import Node

    module = importlib.import_module(NODES[exe][1])
    classes = [c for _, c in inspect.getmembers(module, inspect.isclass)
               if issubclass(c, Node) and c is not Node and c.__module__ == module.__name__]
    if len(classes) != 1:
        raise RuntimeError(f'{module.__name__}: expected one Node subclass, found {classes}')
    return classes[0]


# the relay floor (airpulse sim --relay-floor): these flight nodes replaced by relays that do no work
RELAY_MODULE = 'airpulse_bringup.benches.relay_floor'
RELAY_NODES = ('board_bridge', 'estimator', 'attitude_controller', 'star_cpg')


def relay_class(exe: str):
    """The relay node class standing for flight node ``exe`` (:mod:`airpulse_bringup.benches.relay_floor`)."""
    return importlib.import_module(RELAY_MODULE).RELAYS[exe]


def write_overrides(path: Path, overrides: dict[str, dict]) -> Path:
    """A params file with ``overrides[node_name] = {param: value}``."""
    data = {name: {'ros__parameters': params} for name, params in overrides.items() if params}
    path.write_text(yaml.safe_dump(data, sort_keys=True) if data else '{}\n')
    return path


@dataclass
class NodeProcess:
    name: str
    proc: subprocess.Popen
    log_path: Path
    expected_exit: bool = False


class ProcessGraph:
    """Each node its own process, as ``ros2 run`` starts it."""

    def __init__(self, run_dir: Path, domain_id: int, params_files: list[Path], discovery: str = 'LOCALHOST',
                 relay_floor: bool = False):
        self.run_dir = run_dir
        self.relay_floor = relay_floor   # the flight nodes' relays (airpulse_bringup.benches.relay_floor)
        self.domain_id = domain_id
        self.params_files = params_files
        self.env = graph_environment(domain_id, discovery=discovery)
        self.nodes: dict[str, NodeProcess] = {}

    def start(self, exe: str, extra_ros_args: tuple[str, ...] = ()) -> NodeProcess:
        if self.relay_floor and exe in RELAY_NODES:
            cmd = [sys.executable, '-m', RELAY_MODULE, exe, '--ros-args']
        else:
            cmd = [str(executable_path(exe)), '--ros-args']
        for f in self.params_files:
            cmd += ['--params-file', str(f)]
        cmd += list(extra_ros_args)
        log_path = self.run_dir / f'{exe}.log'
        from airpulse_ros.lifetime import SUPERVISOR_ENV, preexec_die_with_parent  # (imports rclpy)

        env = {**self.env, SUPERVISOR_ENV: str(os.getpid())}
        with open(log_path, 'wb') as log:
            # own session (a terminal's Ctrl-C reaches the director first, which disarms, then stops
            # the nodes), but never outliving this process: parent-death signal (airpulse_ros.lifetime)
            proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                    start_new_session=True, preexec_fn=preexec_die_with_parent)
        node = NodeProcess(exe, proc, log_path)
        self.nodes[exe] = node
        return node

    def dead(self) -> list[NodeProcess]:
        """Nodes that exited without being asked to."""
        return [n for n in self.nodes.values() if not n.expected_exit and n.proc.poll() is not None]

    def stop(self, exe: str, sig=signal.SIGINT, timeout: float = 10.0) -> int | None:
        node = self.nodes.get(exe)
        if node is None:
            return None
        node.expected_exit = True
        if node.proc.poll() is None:
            signal_group(node.proc, sig)
            try:
                node.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                signal_group(node.proc, signal.SIGKILL)
                node.proc.wait(timeout=5)
        return node.proc.returncode

    def stop_all(self, order: list[str] | None = None, timeout: float = 10.0) -> dict[str, int | None]:
        names = [n for n in (order or reversed(list(self.nodes))) if n in self.nodes]
        names += [n for n in self.nodes if n not in names]
        for name in names:   # signal all first, then wait: shutdown in parallel
            node = self.nodes[name]
            node.expected_exit = True
            if node.proc.poll() is None:
                signal_group(node.proc, signal.SIGINT)
        deadline = time.monotonic() + timeout
        codes = {}
        for name in names:
            node = self.nodes[name]
            try:
                node.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                signal_group(node.proc, signal.SIGKILL)
                node.proc.wait(timeout=5)
            codes[name] = node.proc.returncode
        return codes

    def tail(self, exe: str, lines: int = 15) -> str:
        node = self.nodes.get(exe)
        if node is None or not node.log_path.exists():
            return ''
        return '\n'.join(node.log_path.read_text(errors='replace').splitlines()[-lines:])


def signal_group(proc: subprocess.Popen, sig) -> None:
    """Signal a node process and its process group (started with start_new_session)."""
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        try:
            proc.send_signal(sig)
        except ProcessLookupError:
            pass


# Nodes that take raw (serialized) subscriptions: rclpy 9.1.2's EventsExecutor
# fails on them ("SystemError: null argument to internal routine"), so in the
# composed model they spin on their own SingleThreadedExecutor thread of the
# same process, off the latency-critical flight path.
RAW_SUBSCRIBERS = {'recorder', 'ground_station'}


class ComposedGraph:
    """All nodes in this process: the flight path on one ``EventsExecutor`` thread,
    the raw-subscription tools (recorder, ground station) on a second executor."""

    def __init__(self, domain_id: int, params_files: list[Path], discovery: str = 'LOCALHOST',
                 relay_floor: bool = False):
        import rclpy
        from rclpy.experimental import EventsExecutor

        self.relay_floor = relay_floor   # the flight nodes' relays (airpulse_bringup.benches.relay_floor)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = graph_environment(domain_id, discovery=discovery)[
            'ROS_AUTOMATIC_DISCOVERY_RANGE']
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        self.domain_id = domain_id
        self.context = rclpy.Context()
        args = ['airpulse', '--ros-args']
        for f in params_files:
            args += ['--params-file', str(f)]
        rclpy.init(args=args, context=self.context, domain_id=domain_id)
        from rclpy.executors import SingleThreadedExecutor

        self.executor = EventsExecutor(context=self.context)
        self.tools_executor = SingleThreadedExecutor(context=self.context)
        self.nodes: dict[str, object] = {}
        self._threads: list[threading.Thread] = []
        self.error: BaseException | None = None

    def start(self, exe: str) -> object:
        # Every AirPulse Node subclass forwards **kwargs to rclpy's Node.
        cls = relay_class(exe) if self.relay_floor and exe in RELAY_NODES else node_class(exe)
        node = cls(context=self.context)
        self.nodes[exe] = node
        (self.tools_executor if exe in RAW_SUBSCRIBERS else self.executor).add_node(node)
        return node

    def add_node(self, node) -> None:
        self.executor.add_node(node)

    def share_sim_clock(self) -> int:
        """Under ``use_sim_time``, one ``/clock`` subscription for the flight nodes of this process.

        Each node's rclpy ``TimeSource`` would subscribe to ``/clock`` on its own: one callback per
        node per IMU period on the one flight executor thread, and the nodes' clocks set one after
        the other, with callbacks between. Here the first flight node's ``TimeSource`` sets every
        flight node's clock in one callback (the others drop their subscription), so every callback
        of the flight executor sees one time for all nodes (docs/simulation.md, "Time"). The
        recorder and the live view read theirs from ``/clock`` when they need it
        (:mod:`airpulse_bringup.sampled_clock`). Returns the number of clocks shared."""
        flight = [n for exe, n in self.nodes.items()
                  if exe not in RAW_SUBSCRIBERS and n.get_parameter('use_sim_time').value]
        if len(flight) < 2:
            return 0
        # rclpy's Node has no public handle on its TimeSource (detach_node() drops its subscription)
        owner = flight[0]._time_source
        for node in flight[1:]:
            node._time_source.detach_node()
            owner.attach_clock(node.get_clock())
        # the bridge's samples reach the other nodes in this process directly, not behind the /clock
        # that covers them as between processes: it holds each until its (their) clock covers it
        gate = getattr(self.nodes.get('board_bridge'), 'gate_samples_on_clock', None)
        if gate is not None:
            gate()
        return len(flight)

    def spin_in_background(self) -> None:
        # rclpy 9.1.2's EventsExecutor.spin() never fires timers when it runs on a
        # thread other than the main one; a spin_once loop does, at the same latency.
        from airpulse_ros.runner import spin

        self.share_sim_clock()
        self._stop = threading.Event()
        realtime = self._realtime()

        def _spin(executor):
            if executor is self.executor and realtime is not None:
                realtime.apply_thread(process_wide=True, label='the flight executor thread')
            # the nodes' own loop (airpulse_ros.runner.spin): a failed take is not the end
            try:
                spin(executor, context=self.context, stop=self._stop)
            except BaseException as exc:  # reported by the flight director (dead())
                if not self._stop.is_set():
                    self.error = exc

        for name, executor in (('events_executor', self.executor), ('tools_executor', self.tools_executor)):
            thread = threading.Thread(target=_spin, args=(executor,), name=name, daemon=True)
            thread.start()
            self._threads.append(thread)

    def _realtime(self):
        """The flight nodes' ``realtime`` sections, merged for the one executor thread they share
        (airpulse_ros.realtime.composed_settings); None when none is enabled."""
        from airpulse_ros.realtime import Realtime, composed_settings

        flight = [n for n in self.nodes.values() if getattr(n, 'realtime', None) is not None]
        settings = composed_settings(n.realtime.settings for n in flight)
        if settings is None:
            return None
        logger = flight[0].get_logger()
        return Realtime(settings, logger.info, logger.warning)

    def dead(self) -> list[str]:
        return [t.name for t in self._threads if not t.is_alive()] if self.error is not None else []

    def stop_all(self) -> None:
        import rclpy

        if getattr(self, '_stop', None) is not None:
            self._stop.set()
        for node in reversed(list(self.nodes.values())):
            close = getattr(node, 'close', None)
            if close is not None:
                try:
                    close()
                except (RuntimeError, OSError) as exc:  # the other nodes still stop
                    print(f'airpulse: closing {node.get_name()} failed: {exc}', file=sys.stderr, flush=True)
        self.executor.shutdown(timeout_sec=5)
        self.tools_executor.shutdown(timeout_sec=5)
        for node in self.nodes.values():
            try:
                node.destroy_node()
            except RuntimeError as exc:  # rclpy's InvalidHandle: destroyed with its context already
                print(f'airpulse: destroying {node.get_name()} failed: {exc}', file=sys.stderr, flush=True)
        rclpy.try_shutdown(context=self.context)
        for thread in self._threads:
            thread.join(timeout=5)

