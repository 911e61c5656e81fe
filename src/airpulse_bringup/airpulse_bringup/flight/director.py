"""``airpulse sim``, ``airpulse fly`` and ``airpulse run``: the main job.

``airpulse sim`` starts ``sim_board``, ``board_bridge`` (pointed at the
simulated board), ``estimator``, ``attitude_controller``, ``star_cpg``,
``recorder`` and ``ground_station`` (the live view: a Foxglove WebSocket server
on 127.0.0.1, port 8765 or, if another graph has it, a free one; the URL is
printed at start; ``--no-live`` skips it), waits for the graph to form, arms, flies the reference profile
(default: the pitch steps of the paper's Fig. 5F), disarms, stops every node,
finalises the bag, prints the summary and writes the report.

``airpulse fly --port URL`` is the same graph against a real board: no
``sim_board``, ``config/esp32.yaml``, and it refuses to arm without a board
heartbeat. ``airpulse run NODE`` starts one node as ``ros2 run`` would.

Safety: if a node dies mid-flight the flight is stopped (the controller is
disarmed if it is alive, the remaining nodes are stopped so the board's servo
watchdog parks the wings), the user is told which node died, and the bag is
kept. Ctrl-C stops every node and finalises the bag; nothing is left running.

Simulated time (docs/simulation.md, "Time"): a simulated graph runs on the
``/clock`` of ``sim_board`` (every node and this director with
``use_sim_time``). The board starts paused; once every subscription of the
control loop (and the recorder's) is matched, the director unpauses it; the
board pauses again at ``pause_at_s`` (1 s), the director arms during that
pause (so the first armed sample is always the same one), unpauses, flies
``--duration`` seconds of sim time at ``--speed`` (``max``: as fast as the
graph answers) and prints the achieved speed. The real board stays on the
wall clock.
"""

from __future__ import annotations

import argparse
import math
import os
import secrets
import signal
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

from airpulse_bringup.flight.graph import (
    NODES,
    ComposedGraph,
    ProcessGraph,
    airpulse_nodes_on,
    config_file,
    executable_path,
    free_tcp_port,
    graph_environment,
    pick_domain_id,
    write_overrides,
)

ARM_SERVICE = 'arm'
UNPAUSE_SERVICE = 'sim/unpause'
EXIT_NODE_DIED = 3
EXIT_LINK_LOST = 4
EXIT_NO_BOARD = 5
EXIT_DISARMED_ELSEWHERE = 6
EXIT_DOMAIN_BUSY = 7
EXIT_INTERRUPTED = 130
IMU_WAIT_S = 2.0       # after the board heartbeat, for its IMU frames (the bridge's imu_timeout is 0.5 s)
RECORDER_WAIT_S = 10.0  # for the recorder's subscriptions to every flight topic before arming


class FlightError(RuntimeError):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def _director_class():
    """The flight director node (imports rclpy lazily: ``airpulse --help`` stays fast)."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_srvs.srv import SetBool, Trigger

    from airpulse_msgs.msg import ControllerStatus, LinkStatus, Modulation, PowerStatus
    from airpulse_ros import STATE_QOS

    # the progress display samples the high-rate topics: the newest message only, no retransmission
    SAMPLED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.BEST_EFFORT)

    class FlightProbe(Node):
        """The flight's view of the control loop's topics (``control/status``, ``control/modulation``,
        100-1000 Hz), taken only when :meth:`sample` is called (the progress display, 10 Hz): its
        subscriptions keep the newest message in DDS and are spun by their own executor on demand,
        so watching a flight costs a few callbacks per second, not one per control step."""

        def __init__(self, **kwargs):
            super().__init__('flight_director_probe', **kwargs)
            self.status: ControllerStatus | None = None
            self.modulation: Modulation | None = None
            self.create_subscription(ControllerStatus, 'control/status', self._on_status, SAMPLED_QOS)
            self.create_subscription(Modulation, 'control/modulation', self._on_mod, SAMPLED_QOS)
            self._executor = SingleThreadedExecutor(context=self.context)
            self._executor.add_node(self)

        def _on_status(self, msg):
            self.status = msg

        def _on_mod(self, msg):
            self.modulation = msg

        def sample(self) -> None:
            for _ in range(4):  # at most one pending message per subscription (depth 1)
                self._executor.spin_once(timeout_sec=0.0)

        def destroy_node(self):
            self._executor.shutdown(timeout_sec=1.0)
            return super().destroy_node()

    class FlightDirector(Node):
        """Watches the graph during a flight and arms/disarms the controller."""

        def __init__(self, sim_time: bool = False, **kwargs):
            super().__init__('flight_director', parameter_overrides=[
                Parameter('use_sim_time', Parameter.Type.BOOL, bool(sim_time))], **kwargs)
            self.sim_time = bool(sim_time)
            self.link: LinkStatus | None = None
            self.power: PowerStatus | None = None
            self.link_was_up = False
            self.link_lost = False
            self.probe = FlightProbe(**kwargs)
            from airpulse_ros.identity import PublisherGate, create_identified_subscription

            self.link_gate = PublisherGate(self, 'board/link', 'board_bridge')
            create_identified_subscription(self, LinkStatus, 'board/link', self._on_link, STATE_QOS)
            self.create_subscription(PowerStatus, 'board/power', self._on_power, 10)
            self.arm_client = self.create_client(SetBool, ARM_SERVICE)
            self.unpause_client = self.create_client(Trigger, UNPAUSE_SERVICE)
            self.board_params_client = self.create_client(GetParameters, '/sim_board/get_parameters')

        def now(self) -> float:
            """This node's clock [s]: the sim time under use_sim_time."""
            return self.get_clock().now().nanoseconds * 1e-9

        def _call(self, client, request, timeout: float):
            if not client.wait_for_service(timeout_sec=timeout):
                return None
            done = threading.Event()
            future = client.call_async(request)
            future.add_done_callback(lambda _: done.set())
            return future.result() if done.wait(timeout) else None

        def unpause(self, timeout: float = 5.0) -> tuple[bool, str]:
            result = self._call(self.unpause_client, Trigger.Request(), timeout)
            if result is None:
                return False, f'service {self.unpause_client.srv_name} not available'
            return bool(result.success), result.message

        def board_pause_at(self, timeout: float = 5.0) -> float:
            """``sim_board``'s ``pause_at_s`` (negative: it does not pause)."""
            result = self._call(self.board_params_client, GetParameters.Request(names=['pause_at_s']),
                                timeout)
            if result is None or not result.values:
                return -1.0
            return float(result.values[0].double_value)

        def subscriber_shortfall(self, needed: dict[str, int]) -> list[str]:
            """Topics with fewer subscriptions than ``needed`` (the loop is not complete yet)."""
            return [f'{topic} ({self.count_subscribers(topic)}/{n})' for topic, n in needed.items()
                    if self.count_subscribers(topic) < n]

        @property
        def status(self) -> ControllerStatus | None:
            return self.probe.status

        @property
        def modulation(self) -> Modulation | None:
            return self.probe.modulation

        def sample(self) -> None:
            """Take the newest ``control/status`` and ``control/modulation`` (call from one thread)."""
            self.probe.sample()

        def destroy_node(self):
            self.probe.destroy_node()
            return super().destroy_node()

        def _on_link(self, msg, gid=None):
            if not self.link_gate.check(gid)[0]:     # only the graph's bridge speaks for the board
                return
            self.link = msg
            if msg.connected:
                self.link_was_up = True
            elif self.link_was_up:
                self.link_lost = True

        def _on_power(self, msg):
            self.power = msg

        def set_armed(self, armed: bool, timeout: float = 5.0) -> tuple[bool, str]:
            if not self.arm_client.wait_for_service(timeout_sec=timeout):
                return False, f'service {self.arm_client.srv_name} not available'
            done = threading.Event()
            future = self.arm_client.call_async(SetBool.Request(data=armed))
            future.add_done_callback(lambda _: done.set())
            if not done.wait(timeout):
                return False, 'no answer from the arm service'
            result = future.result()
            return bool(result.success), result.message

        def arm_clients(self) -> list[str]:
            """Nodes other than this one with a client of the controller's ``arm`` service."""
            service = self.resolve_service_name(ARM_SERVICE)
            found = []
            for name, ns in self.get_node_names_and_namespaces():
                if name == self.get_name() and ns == self.get_namespace():
                    continue
                try:
                    clients = self.get_client_names_and_types_by_node(name, ns)
                except Exception:  # noqa: BLE001 - the node left the graph meanwhile
                    continue
                if any(c == service for c, _ in clients):
                    found.append(ns.rstrip('/') + '/' + name)
            return found

        def missing_nodes(self, names: list[str]) -> list[str]:
            present = set(self.get_node_names())
            return [n for n in names if n not in present]

        def imu_flowing(self) -> bool:
            """The board is connected and its IMU frames arrive (``board/link``: not ``imu_missing``)."""
            link = self.link
            return (link is not None and link.connected and not link.imu_missing
                    and math.isfinite(link.imu_age))

        def unrecorded_topics(self, graph_nodes: list[str], recorder: str = 'recorder') -> list[str]:
            """Topics published by ``graph_nodes`` that ``recorder`` has no subscription on (yet)."""
            out = []
            for topic, _types in self.get_topic_names_and_types():
                if not any(i.node_name in graph_nodes for i in self.get_publishers_info_by_topic(topic)):
                    continue
                if not any(i.node_name == recorder for i in self.get_subscriptions_info_by_topic(topic)):
                    out.append(topic)
            return out

    return FlightDirector


def _spin_director(context, sim_time: bool = False):
    """Create the director in ``context`` and spin it on a background thread with the nodes' own
    loop (:func:`airpulse_ros.runner.spin`); returns (director, executor, thread, stop). An error
    that ends the spin is printed and kept in ``director.spin_error`` (the flight checks it)."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from airpulse_ros.runner import spin

    director = _director_class()(sim_time=sim_time, context=context)
    director.spin_error = None
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(director)
    stop = threading.Event()

    def run():
        try:
            spin(executor, context=context, stop=stop)
        except ExternalShutdownException:  # the context was shut down under it: the flight is over
            pass
        except BaseException as exc:
            director.spin_error = exc
            print(f'airpulse: the flight director stopped spinning: {exc!r}', file=sys.stderr, flush=True)
            raise

    thread = threading.Thread(target=run, name='director', daemon=True)
    thread.start()
    return director, executor, thread, stop


def _wait(predicate, timeout: float, period: float = 0.05) -> bool:
    """Poll a condition updated by the director's executor thread (bounded)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return bool(predicate())


class Progress:
    """A live progress line while the robot flies (rich on a terminal, plain lines otherwise)."""

    def __init__(self, duration: float):
        from rich.console import Console

        self.duration = duration
        self.console = Console()
        self.live = None
        self._last_plain = 0.0
        if self.console.is_terminal:
            from rich.live import Live

            self.live = Live(console=self.console, refresh_per_second=5, transient=False)
            self.live.start()

    def update(self, t: float, director) -> None:
        import math

        def deg(x):
            return f'{math.degrees(x):6.1f}' if x is not None and math.isfinite(x) else '   n/a'

        director.sample()
        st, link, pw, mod = director.status, director.link, director.power, director.modulation
        text = (f't {t:5.1f}/{self.duration:.0f} s | pitch ref {deg(st.pitch_reference if st else None)}'
                f' slow {deg(st.pitch_feedback if st else None)} deg'
                f' | yaw ref {deg(st.yaw_reference if st else None)}'
                f' yaw {deg(st.yaw_feedback if st else None)}'
                f' | delta_s {deg(mod.delta_s if mod else None)} A_s {mod.a_s if mod else 0:+.2f}'
                f' | link {link.rx_frame_rate if link else 0:5.0f} fr/s crc {link.crc_errors if link else 0}'
                f' | {pw.power if pw else 0:4.1f} W'
                + (' | FAILSAFE ' + st.failsafe_reason if st and st.failsafe else ''))
        if self.live is not None:
            self.live.update(text)
        elif t - self._last_plain >= 2.0:
            self._last_plain = t
            print(text, flush=True)

    def close(self):
        if self.live is not None:
            self.live.stop()


# the flight nodes with a ``realtime`` section (airpulse_ros.realtime)
REALTIME_NODES = ('board_bridge', 'estimator', 'attitude_controller', 'star_cpg')


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument('--duration', type=float, default=20.0, help='flight time after arming [s] (20)')
    p.add_argument('--channel', choices=('offset', 'star'), default='offset',
                   help='modulation channel: stroke offset or STAR (offset)')
    p.add_argument('--profile', default=None,
                   help='reference profile of the controller (default: its config, the Fig. 5F pitch steps)')
    p.add_argument('--bag', type=Path, default=None, help='bag directory (default bags/<kind>-<time>)')
    p.add_argument('--no-record', action='store_true', help='do not start the recorder')
    p.add_argument('--no-live', action='store_true',
                   help='do not start the live view (ground_station, a Foxglove WebSocket server)')
    p.add_argument('--live-port', type=int, default=8765,
                   help='port of the live view on 127.0.0.1 (8765; taken: any free port, printed)')
    p.add_argument('--no-report', action='store_true', help='do not write the report')
    p.add_argument('--report-dir', type=Path, default=None, help='report directory (default <bag>/report)')
    p.add_argument('--composed', action='store_true',
                   help='all nodes in one process on the EventsExecutor (default: one process per node)')
    p.add_argument('--no-realtime', action='store_true',
                   help='normal scheduling for the flight nodes (default: SCHED_FIFO, locked memory, '
                        'frozen GC where permitted; README "Real-time scheduling")')
    p.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID (default: a random free one)')
    p.add_argument('--params-file', type=Path, action='append', default=[],
                   help='extra params file(s), applied after the defaults')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='override one parameter, e.g. --set star_cpg.servo_rate_hz=200')


def _parse_sets(items: list[str]) -> dict[str, dict]:
    import yaml

    out: dict[str, dict] = {}
    for item in items:
        key, sep, value = item.partition('=')
        node, dot, param = key.partition('.')
        if not sep or not dot or node not in NODES:
            raise SystemExit(f'airpulse: --set {item!r}: expected NODE.PARAM=VALUE with NODE one of '
                             + ', '.join(NODES))
        out.setdefault(node, {})[param] = yaml.safe_load(value)
    return out


def _speed(text: str) -> float:
    """``--speed``: a factor in [0.1, 1000] or ``max`` (0.0: as fast as the graph answers)."""
    if text.strip().lower() == 'max':
        return 0.0
    try:
        value = float(text)
    except ValueError:
        value = float('nan')
    if not 0.1 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f'{text!r}: a factor in [0.1, 1000] or max')
    return value


def sim_parser() -> argparse.ArgumentParser:
    """The options of ``airpulse sim`` (also what the latency bench flies with)."""
    p = argparse.ArgumentParser(prog='airpulse sim', description='Fly the simulated AirPulse closed-loop.')
    p.add_argument('--port', default=None,
                   help='use a separately started sim_board at this URL instead of starting one '
                        '(the swap a real board makes: only the port changes)')
    p.add_argument('--speed', type=_speed, default=1.0,
                   help='simulated seconds per wall second, or max: as fast as the graph answers (1)')
    p.add_argument('--reference-from', type=Path, default=None, metavar='LOG',
                   help="fly the pitch reference of a real flight (legacy CSV or bag), released at the "
                        "log's initial attitude; channel and gains by --channel/--set (flight/replay.py)")
    _add_common(p)
    return p


def sim_main(argv: list[str]) -> int:
    p = sim_parser()
    args = p.parse_args(argv)
    return fly_graph(args, simulated=True, port=args.port)


def fly_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog='airpulse fly', description='Fly the real AirPulse board.')
    p.add_argument('--port', required=True,
                   help='board link URL: /dev/ttyUSB0, serial:///dev/ttyUSB0:921600, tcp://127.0.0.1:5760')
    p.add_argument('--connect-timeout', type=float, default=10.0,
                   help='seconds to wait for the board heartbeat before refusing to arm (10)')
    _add_common(p)
    args = p.parse_args(argv)
    return fly_graph(args, simulated=False, port=args.port)


def fly_graph(args, simulated: bool, port: str | None) -> int:
    """Fly the graph; ``simulated`` selects config/sim.yaml, and starts a
    ``sim_board`` unless ``port`` names one already running."""
    if args.domain_id is not None:
        busy = airpulse_nodes_on(args.domain_id)
        if port is not None:
            # the board this flight swaps to may share the domain: a simulated board owns the
            # graph's clock (docs/simulation.md); any other AirPulse node means another flight
            busy = [n for n in busy if n != 'sim_board']
        if busy:
            print(f'airpulse: ROS_DOMAIN_ID {args.domain_id} already has AirPulse nodes ({", ".join(busy)}): '
                  'another flight is on it; pick another --domain-id', file=sys.stderr, flush=True)
            return EXIT_DOMAIN_BUSY
        domain_id = args.domain_id
    else:
        try:
            domain_id = pick_domain_id()
        except RuntimeError as exc:
            print(f'airpulse: {exc}', file=sys.stderr, flush=True)
            return EXIT_DOMAIN_BUSY
    os.environ.update(graph_environment(domain_id))
    kind = 'sim' if simulated else 'flight'
    bag = (args.bag or Path('bags') / run_name(kind, args.channel)).resolve()
    run_dir = Path(f'{bag}.logs')
    run_dir.mkdir(parents=True, exist_ok=True)

    overrides: dict[str, dict] = {name: {} for name in NODES}
    start_board = simulated and port is None
    if start_board:
        tcp = free_tcp_port()
        overrides['sim_board']['listen'] = f'tcp://127.0.0.1:{tcp}'
        port = f'tcp://127.0.0.1:{tcp}'
    overrides['board_bridge']['port'] = port
    speed = getattr(args, 'speed', None)
    if start_board and speed is not None:
        overrides['sim_board']['real_time_factor'] = speed
    overrides['attitude_controller']['channel'] = args.channel
    if args.profile:
        overrides['attitude_controller']['profile'] = args.profile
    overrides['recorder']['bag'] = str(bag)
    # Real-time scheduling serves a graph that keeps pace with a wall clock (the real board, a
    # simulation at x1). Faster than real time the lockstep graph runs flat out: at SCHED_FIFO it
    # would starve every other process of the machine, and the sim clock needs no deadline.
    realtime = not getattr(args, 'no_realtime', False) and not (start_board and speed not in (None, 1.0))
    if not realtime and not getattr(args, 'no_realtime', False):
        print('  real-time scheduling off: the simulation runs faster than real time (--speed)', flush=True)
    for node in REALTIME_NODES:
        overrides[node]['realtime.enabled'] = realtime
    if getattr(args, 'reference_from', None) is not None:
        from airpulse_bringup.analysis.errors import AnalysisError
        from airpulse_bringup.flight.replay import reference_from_log

        try:
            replay = reference_from_log(args.reference_from)
        except AnalysisError as exc:
            print(f'airpulse sim: --reference-from: {exc}', file=sys.stderr)
            return 2
        for node, params in replay.overrides().items():
            overrides[node].update(params)
        print(f'  reference from {replay.source}: {len(replay.step_times)} steps over '
              f'{replay.duration_s:.1f} s, released at pitch {replay.initial_pitch_deg:.1f} deg', flush=True)
    live_url = None
    if not args.no_live:
        from airpulse_bringup.ground.live_server import port_for_new_server

        try:
            live_port = port_for_new_server('127.0.0.1', args.live_port)
        except (OSError, OverflowError) as exc:
            raise SystemExit(f'airpulse: --live-port {args.live_port}: cannot listen on it ({exc})') from None
        overrides['ground_station'].update(port=live_port, status_line=False)   # the director shows progress
        live_url = f'ws://127.0.0.1:{live_port}'
    for node, params in _parse_sets(args.set).items():
        overrides[node].update(params)
    # sim time unless this run turned the board's clock off (a board of its own, the latency
    # bench's wall-clock graph): then every node runs on the wall clock, as with the real board
    sim_time = simulated and overrides['sim_board'].get('publish_clock', True) is not False
    if simulated and not sim_time:
        for node in NODES:
            overrides[node].setdefault('use_sim_time', False)
    params_files = [config_file('sim' if simulated else 'esp32'), *args.params_file,
                    write_overrides(run_dir / 'overrides.yaml', overrides)]

    order = ((['recorder'] if not args.no_record else []) + (['ground_station'] if live_url else [])
             + (['sim_board'] if start_board else []) + [
                 'board_bridge', 'estimator', 'attitude_controller', 'star_cpg'])
    print(f'airpulse {kind}: ROS_DOMAIN_ID={domain_id} (loopback discovery), '
          f'{"composed (EventsExecutor)" if args.composed else "one process per node"}, '
          f'channel {args.channel}, port {port}', flush=True)
    print(f'  bag: {bag}\n  logs: {run_dir}', flush=True)
    if live_url:
        note = '' if live_url.endswith(f':{args.live_port}') else f' (port {args.live_port} is taken)'
        print(f'  live view: {live_url}{note} (Foxglove or Lichtblick: Open connection > '
              f'Foxglove WebSocket)', flush=True)
    flight = Flight(args, order, params_files, run_dir, domain_id, sim_time, port)
    flight.live_url = live_url
    code = flight.run()
    if code in (0, EXIT_NODE_DIED, EXIT_LINK_LOST, EXIT_INTERRUPTED) and not args.no_record:
        code = _finish_bag(bag, args, code)
    return code


def run_name(kind: str, channel: str) -> str:
    """``<kind>-<channel>-<time>-<pid>-<random>``: unique per flight, even for two started in one second
    (they would share a run folder, hence the overrides file naming each one's board port)."""
    return f'{kind}-{channel}-{datetime.now().strftime("%Y%m%d-%H%M%S")}-{os.getpid()}-{secrets.token_hex(3)}'


def _finish_bag(bag: Path, args, code: int) -> int:
    if not (bag / 'metadata.yaml').is_file():
        print(f'airpulse: the recorder left no finalised bag at {bag}; try `airpulse bag repair {bag}`',
              file=sys.stderr)
        return code or 1
    print(f'bag kept: {bag}', flush=True)
    if args.no_report:
        return code
    try:
        from airpulse_bringup.analysis.report import write_report

        out = args.report_dir or bag / 'report'
        summary = write_report(bag, out)
        print(f'report: {out}')
        for key, value in summary.items():
            if not isinstance(value, (dict, list)):
                print(f'  {key}: {value}')
    except Exception as exc:  # the flight's outcome stands; say why the report failed
        print(f'airpulse: report failed: {exc}', file=sys.stderr)
        return code or 1
    return code


def _raise_interrupt(signum, frame):
    """SIGTERM and SIGHUP (the terminal closed) end a flight like Ctrl-C: every node stopped, the
    bag finalised."""
    raise KeyboardInterrupt


class Flight:
    """One flight: start the graph, arm, fly, stop, whichever process model."""

    def __init__(self, args, order, params_files, run_dir, domain_id, simulated, port):
        self.args = args
        self.order = order
        self.params_files = params_files
        self.run_dir = run_dir
        self.domain_id = domain_id
        self.simulated = simulated
        self.port = port
        self.graph = None
        self.board_graph: ProcessGraph | None = None

    def run(self) -> int:
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        previous_hup = signal.signal(signal.SIGHUP, _raise_interrupt)
        try:
            return self._run()
        except KeyboardInterrupt:
            print('\nairpulse: interrupted; stopping every node', flush=True)
            return EXIT_INTERRUPTED
        except FlightError as exc:
            print(f'airpulse: {exc}', file=sys.stderr, flush=True)
            return exc.code
        finally:
            # a second Ctrl-C (or a SIGINT forwarded by a wrapper) must not cut the shutdown
            # short: stopping is bounded anyway (SIGINT, then SIGKILL after a timeout)
            previous_int = signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGHUP, signal.SIG_IGN)
            try:
                self._shutdown()
            finally:
                signal.signal(signal.SIGINT, previous_int)
                signal.signal(signal.SIGTERM, previous)
                signal.signal(signal.SIGHUP, previous_hup)

    def _start_graph(self):
        import rclpy

        if self.args.composed:
            # The simulated board stays a process of its own, as the real board is a
            # separate computer: the composed model is the host side in one process.
            if 'sim_board' in self.order:
                self.board_graph = ProcessGraph(self.run_dir, self.domain_id, self.params_files)
                node = self.board_graph.start('sim_board')
                print(f'  started sim_board (pid {node.proc.pid})', flush=True)
            self.graph = ComposedGraph(self.domain_id, self.params_files)
            for exe in self.order:
                if exe != 'sim_board':
                    self.graph.start(exe)
            self.director = _director_class()(sim_time=self.simulated, context=self.graph.context)
            self.graph.add_node(self.director)
            self.graph.spin_in_background()
        else:
            self.graph = ProcessGraph(self.run_dir, self.domain_id, self.params_files)
            for exe in self.order:
                node = self.graph.start(exe)
                print(f'  started {exe} (pid {node.proc.pid})', flush=True)
            self.context = rclpy.Context()
            rclpy.init(context=self.context, domain_id=self.domain_id)
            (self.director, self.director_executor, self.director_thread,
             self.director_stop) = _spin_director(self.context, sim_time=self.simulated)

    def _dead(self) -> list[str]:
        if self.args.composed:
            board = [n.name for n in self.board_graph.dead()] if self.board_graph else []
            return self.graph.dead() + board
        return [n.name for n in self.graph.dead()]

    def _check_alive(self):
        error = getattr(self.director, 'spin_error', None)
        if error is not None:
            raise FlightError(f'the flight director stopped spinning ({error!r}); flight stopped, wings '
                              'parked by the board watchdog', EXIT_NODE_DIED)
        dead = self._dead()
        if dead == ['sim_board']:
            # the board's side went away: what the flight sees is a lost link (as with a real
            # board); the controller disarms itself on it, the director confirms
            _wait(lambda: self.director.link_lost, 2.0)
            if self.director.link_lost:
                self.director.set_armed(False, timeout=1.0)
                raise FlightError('board link lost (sim_board died); controller disarmed, flight stopped',
                                  EXIT_LINK_LOST)
        if dead:
            # leave the rest of the graph a moment to react as it would in the air (the CPG
            # falls back to the nominal rhythm, the board watchdog parks the wings) before
            # the flight is ended
            time.sleep(1.0)
            details = ''
            if self.args.composed and self.graph.error is not None:
                import traceback

                details = ''.join(traceback.format_exception(self.graph.error))
            if not self.args.composed:
                details = '\n'.join(f'--- last lines of {n} ---\n{self.graph.tail(n)}' for n in dead)
            raise FlightError(f'node {", ".join(dead)} died; flight stopped, wings parked by the board '
                              f'watchdog\n{details}', EXIT_NODE_DIED)

    live_url: str | None = None

    def _confirm_live_url(self) -> None:
        """Another graph may have taken the live view's port between the check at start and the
        ground station's bind (it then took a free one): print the URL it really serves."""
        if 'ground_station' not in self.order or not self.live_url:
            return
        if self.args.composed:
            url = getattr(self.graph.nodes.get('ground_station'), 'url', None)
        else:
            import re

            log = self.run_dir / 'ground_station.log'
            found = re.findall(r'Foxglove WebSocket server on (ws://\S+)',
                               log.read_text(errors='replace') if log.is_file() else '')
            url = found[-1] if found else None
        if url and url != self.live_url:
            print(f'  live view: {url} (moved: its port was taken meanwhile)', flush=True)
            self.live_url = url

    def _run(self) -> int:
        self._start_graph()
        names = [e for e in self.order]
        if not _wait(lambda: not self.director.missing_nodes(names) or bool(self._dead()), 30):
            raise FlightError('graph did not form within 30 s; missing nodes: '
                              + ', '.join(self.director.missing_nodes(names)), 1)
        self._check_alive()
        self._confirm_live_url()
        pause_at = self._start_sim_time() if self.simulated else -1.0
        connect_timeout = getattr(self.args, 'connect_timeout', 15.0)
        if not _wait(lambda: (self.director.link is not None and self.director.link.connected)
                     or bool(self._dead()), connect_timeout):
            self._check_alive()
            raise FlightError(f'refusing to arm: no board heartbeat on {self.port} within '
                              f'{connect_timeout:.0f} s', EXIT_NO_BOARD)
        self._check_alive()
        # a board that heartbeats but sends no IMU: the bridge says so in board/link after its
        # imu_timeout (0.5 s); wait a little longer than that for the first frames
        if not _wait(lambda: self.director.imu_flowing() or bool(self._dead()), IMU_WAIT_S):
            self._check_alive()
            link = self.director.link
            age = 'none on this connection' if link is None or not math.isfinite(link.imu_age) \
                else f'the last {link.imu_age:.1f} s ago'
            raise FlightError(f'refusing to arm: the board on {self.port} is connected but sends no IMU '
                              f'frames ({age})', EXIT_NO_BOARD)
        if 'recorder' in self.order:
            # every flight topic in the bag from the first command on: the recorder discovers topics
            # by polling the graph, so wait until it has subscribed to all the graph publishes
            flight_nodes = [n for n in self.order if n != 'recorder']
            if not _wait(lambda: not self.director.unrecorded_topics(flight_nodes) or bool(self._dead()),
                         RECORDER_WAIT_S):
                self._check_alive()
                print('airpulse: warning: the recorder has not subscribed to '
                      + ', '.join(self.director.unrecorded_topics(flight_nodes))
                      + f' within {RECORDER_WAIT_S:.0f} s (filtered out?); arming anyway', file=sys.stderr,
                      flush=True)
        if pause_at >= 0.0:
            self._wait_for_pause(pause_at)
        # the controller refuses to arm until it has a fresh estimate (failsafe 'no estimate'
        # or 'stale' right after start-up): ask again until it accepts, bounded
        deadline = time.monotonic() + 15.0
        while True:
            self._check_alive()
            ok, message = self.director.set_armed(True)
            if ok or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        if not ok:
            raise FlightError(f'arming refused: {message}', 1)
        print(f'armed ({message or "ok"}); flying for {self.args.duration:.0f} s'
              + (' of sim time' if self.simulated else ''), flush=True)
        if pause_at >= 0.0:
            ok, message = self.director.unpause()
            if not ok:
                raise FlightError(f'sim_board did not resume after arming: {message}', 1)
        progress = Progress(self.args.duration)
        clock = self.director.now if self.simulated else time.monotonic
        start, wall_start = clock(), time.monotonic()
        seen_armed = False
        try:
            while (t := clock() - start) < self.args.duration:
                self._check_alive()
                if self.director.link_lost:
                    self.director.set_armed(False, timeout=1.0)
                    raise FlightError('board link lost (no heartbeat); controller disarmed, flight stopped',
                                      EXIT_LINK_LOST)
                progress.update(t, self.director)
                st = self.director.status
                if st is not None and st.armed:
                    seen_armed = True
                elif st is not None and seen_armed:
                    self._disarmed_elsewhere()
                time.sleep(0.1 if not self.simulated else 0.02)
        finally:
            progress.close()
        ok, message = self.director.set_armed(False)
        flown, wall = clock() - start, time.monotonic() - wall_start
        print(f'disarmed after {flown:.1f} s' + ('' if ok else f' ({message})'), flush=True)
        if self.simulated:
            print(f'achieved speed {flown / max(wall, 1e-9):.2f}x real time ({flown:.2f} s of sim time in '
                  f'{wall:.2f} s of wall time)', flush=True)
        return 0

    def _start_sim_time(self) -> float:
        """Unpause ``sim_board`` once the control loop is complete; its ``pause_at_s`` (-1: none)."""
        rec = 0 if self.args.no_record else 1
        needed = {'imu/data_raw': 1 + rec, 'attitude': 1 + rec, 'control/modulation': 1 + rec,
                  'servo/command': 1 + rec, 'cpg/state': 1 + rec, '/clock': 5}
        if not _wait(lambda: not self.director.subscriber_shortfall(needed) or bool(self._dead()), 30):
            raise FlightError('the control loop did not form within 30 s; missing subscriptions: '
                              + ', '.join(self.director.subscriber_shortfall(needed)), 1)
        self._check_alive()
        if 'recorder' in self.order:   # every topic in the bag from the first sample on
            flight_nodes = [n for n in self.order if n not in ('recorder', 'ground_station')]
            _wait(lambda: not self.director.unrecorded_topics(flight_nodes) or bool(self._dead()),
                  RECORDER_WAIT_S)
        pause_at = self.director.board_pause_at()
        deadline = time.monotonic() + 15.0
        while True:   # refused until the bridge has connected to the board
            self._check_alive()
            ok, message = self.director.unpause()
            if ok or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        if not ok:
            raise FlightError(f'sim_board did not start: {message} (the simulated graph runs on the '
                              "/clock of a sim_board on this graph's ROS domain, config/sim.yaml)", 1)
        return pause_at

    def _wait_for_pause(self, pause_at: float) -> None:
        """Until the board has paused at ``pause_at`` and the controller has taken that sample."""
        def paused():
            self.director.sample()
            st = self.director.status
            stamp = st.header.stamp.sec + st.header.stamp.nanosec * 1e-9 if st is not None else -1.0
            return self.director.now() >= pause_at - 1e-6 and stamp >= pause_at - 1e-6

        if not _wait(lambda: paused() or bool(self._dead()), 30, period=0.01):
            raise FlightError(f'sim_board did not reach its pause at {pause_at:g} s of sim time', 1)
        self._check_alive()

    def _disarmed_elsewhere(self):
        """The controller reports disarmed and this director did not ask: the flight ends, naming who."""
        # a lost board disarms the controller itself: that is the link-lost exit, reported as such
        _wait(lambda: self.director.link_lost, 0.5)
        if self.director.link_lost:
            raise FlightError('board link lost (no heartbeat); controller disarmed, flight stopped',
                              EXIT_LINK_LOST)
        found: list[str] = []
        # the caller's client may reach this node's graph cache after its request did (loaded machine)
        _wait(lambda: bool(found.extend(self.director.arm_clients()) or found), 2.0, period=0.1)
        others = sorted(set(found))
        who = ('by ' + ', '.join(others)) if others else 'by a node no longer on the graph'
        raise FlightError(f'the controller was disarmed {who} (arm service clients other than the flight '
                          'director); flight stopped', EXIT_DISARMED_ELSEWHERE)

    def _shutdown(self):
        if self.graph is None:
            return
        if self.args.composed:
            self.graph.stop_all()
            if self.board_graph is not None:
                self.board_graph.stop_all()
            return
        # Flight nodes first (the CPG stops sending, the board watchdog parks the wings),
        # the recorder last so the bag holds the whole flight.
        stop_order = [n for n in reversed(self.order) if n != 'recorder']
        codes = self.graph.stop_all(stop_order + ['recorder'])
        import rclpy

        self.director_stop.set()
        self.director_thread.join(timeout=5)
        self.director_executor.shutdown(timeout_sec=2)
        try:
            self.director.destroy_node()
        except RuntimeError as exc:  # rclpy's InvalidHandle: gone with its context already
            print(f'airpulse: destroying the flight director failed: {exc}', file=sys.stderr, flush=True)
        rclpy.try_shutdown(context=self.context)
        bad = {n: c for n, c in codes.items() if c not in (0, -2, 130, None)}
        if bad:
            print('airpulse: nodes exited with errors: '
                  + ', '.join(f'{n} ({c})' for n, c in bad.items()), file=sys.stderr, flush=True)


def run_main(argv: list[str]) -> int:
    """``airpulse run [PKG] EXE [args...]``: start one node as ``ros2 run`` would."""
    if not argv or argv[0] in ('-h', '--help'):
        print('usage: airpulse run [PACKAGE] EXECUTABLE [--ros-args ...]\n\nexecutables:')
        for exe, (pkg, _) in NODES.items():
            print(f'  {pkg} {exe}')
        return 0
    args = list(argv)
    if args[0] in {pkg for pkg, _ in NODES.values()} and len(args) > 1:
        pkg = args.pop(0)
        if NODES.get(args[0], (None,))[0] != pkg:
            print(f'airpulse run: package {pkg!r} has no executable {args[0]!r}', file=sys.stderr)
            return 2
    exe = args.pop(0)
    if exe not in NODES:
        print(f'airpulse run: unknown executable {exe!r}; one of: ' + ', '.join(NODES), file=sys.stderr)
        return 2
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_DOMAIN_ID', '42')
    path = executable_path(exe)
    os.execve(str(path), [str(path), *args], env)
    return 0  # not reached
