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

The flight itself (arming, monitoring, stopping) is :class:`airpulse_bringup.flight.director.Flight`;
this module turns the options into the graph's parameters and, after the flight, keeps the bag and
writes the report.
"""

from __future__ import annotations

import os
import secrets
import sys
from datetime import datetime
from pathlib import Path

from airpulse_bringup.flight.director import (
    EXIT_DOMAIN_BUSY,
    EXIT_INTERRUPTED,
    EXIT_LINK_LOST,
    EXIT_NODE_DIED,
    Flight,
)
from airpulse_bringup.flight.graph import (
    NODES,
    airpulse_nodes_on,
    config_file,
    executable_path,
    free_tcp_port,
    graph_environment,
    pick_domain_id,
    write_overrides,
)
from airpulse_bringup.flight.options import fly_parser, parse_sets, sim_parser

# the flight nodes with a ``realtime`` section (airpulse_ros.realtime)
REALTIME_NODES = ('board_bridge', 'estimator', 'attitude_controller', 'star_cpg')


def sim_main(argv: list[str]) -> int:
    p = sim_parser()
    args = p.parse_args(argv)
    return fly_graph(args, simulated=True, port=args.port)


def fly_main(argv: list[str]) -> int:
    args = fly_parser().parse_args(argv)
    return fly_graph(args, simulated=False, port=args.port)


def fly_graph(args, simulated: bool, port: str | None) -> int:
    """Fly the graph; ``simulated`` selects config/sim.yaml, and starts a
    ``sim_board`` unless ``port`` names one already running."""
    try:
        domain_id = flight_domain(args.domain_id, port)
    except ValueError as exc:     # AIRPULSE_TEST_DOMAINS or AIRPULSE_DOMAIN_PROBE_S malformed
        print(f'airpulse: {exc}', file=sys.stderr, flush=True)
        return 2
    if domain_id is None:
        return EXIT_DOMAIN_BUSY
    os.environ.update(graph_environment(domain_id, discovery=args.discovery_range))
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
    for node, params in parse_sets(args.set).items():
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


def flight_domain(requested: int | None, port: str | None) -> int | None:
    """The ROS domain of a flight: ``requested`` if no other flight is on it, else a random free one
    (:func:`~airpulse_bringup.flight.graph.pick_domain_id`); None, with the reason printed, if there is
    none. A ``port`` to a board started apart may share the domain: a simulated board owns the
    graph's clock (docs/simulation.md); any other AirPulse node there means another flight."""
    if requested is not None:
        busy = airpulse_nodes_on(requested)
        if port is not None:
            busy = [n for n in busy if n != 'sim_board']
        if busy:
            print(f'airpulse: ROS_DOMAIN_ID {requested} already has AirPulse nodes ({", ".join(busy)}): '
                  'another flight is on it; pick another --domain-id', file=sys.stderr, flush=True)
            return None
        return requested
    try:
        return pick_domain_id()
    except RuntimeError as exc:
        print(f'airpulse: {exc}', file=sys.stderr, flush=True)
        return None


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
