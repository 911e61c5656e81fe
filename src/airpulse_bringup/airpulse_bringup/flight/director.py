"""The flight director: one flight of the graph, whichever process model (one process per node
or composed): start the nodes, wait for the graph to form, start the sim clock, arm, fly with the
graph watched, disarm and stop every node. Its ROS node is :mod:`airpulse_bringup.flight.director_node`,
the command lines that start it :mod:`airpulse_bringup.flight.commands`.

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

import math
import signal
import sys
import time

from airpulse_bringup.flight.director_node import director_class, spin_director
from airpulse_bringup.flight.graph import ComposedGraph, ProcessGraph
from airpulse_bringup.flight.progress import Progress

EXIT_NODE_DIED = 3
EXIT_LINK_LOST = 4
EXIT_NO_BOARD = 5
EXIT_DISARMED_ELSEWHERE = 6
EXIT_DOMAIN_BUSY = 7
EXIT_INTERRUPTED = 130
IMU_WAIT_S = 2.0       # after the board heartbeat, for its IMU frames (the bridge's imu_timeout is 0.5 s)
RECORDER_WAIT_S = 10.0  # for the recorder's subscriptions to every flight topic before arming
SIM_CLOCK_STALL_S = 10.0  # wall seconds the sim clock may stand still mid-flight before the flight stops


class FlightError(RuntimeError):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def _wait(predicate, timeout: float, period: float = 0.05) -> bool:
    """Poll a condition updated by the director's executor thread (bounded)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return bool(predicate())


def _raise_interrupt(signum, frame):
    """SIGTERM and SIGHUP (the terminal closed) end a flight like Ctrl-C: every node stopped, the
    bag finalised."""
    raise KeyboardInterrupt


class Flight:
    """One flight: start the graph, arm, fly, stop, whichever process model."""

    def __init__(self, args, order, params_files, run_dir, domain_id, simulated, port):
        self.args = args
        self.discovery = getattr(args, 'discovery_range', 'LOCALHOST')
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
                self.board_graph = ProcessGraph(self.run_dir, self.domain_id, self.params_files,
                                                self.discovery)
                node = self.board_graph.start('sim_board')
                print(f'  started sim_board (pid {node.proc.pid})', flush=True)
            self.graph = ComposedGraph(self.domain_id, self.params_files, self.discovery,
                                       relay_floor=getattr(self.args, 'relay_floor', False))
            for exe in self.order:
                if exe != 'sim_board':
                    self.graph.start(exe)
            self.director = director_class()(sim_time=self.simulated, context=self.graph.context)
            self.graph.add_node(self.director)
            self.graph.spin_in_background()
        else:
            self.graph = ProcessGraph(self.run_dir, self.domain_id, self.params_files, self.discovery,
                                      relay_floor=getattr(self.args, 'relay_floor', False))
            for exe in self.order:
                node = self.graph.start(exe)
                print(f'  started {exe} (pid {node.proc.pid})', flush=True)
            self.context = rclpy.Context()
            rclpy.init(context=self.context, domain_id=self.domain_id)
            (self.director, self.director_executor, self.director_thread,
             self.director_stop) = spin_director(self.context, sim_time=self.simulated)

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
            ok, message = self.director.set_armed(True, timeout=2.0)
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
        next_look = 0.0
        last_t, last_advance = -1.0, wall_start
        try:
            while (t := clock() - start) < self.args.duration:
                self._check_alive()
                if t > last_t:
                    last_t, last_advance = t, time.monotonic()
                elif time.monotonic() - last_advance > SIM_CLOCK_STALL_S:
                    # the board's lockstep releases itself when the host is silent, so a clock that
                    # stands still is a board that stopped: without this the flight would never end
                    self.director.set_armed(False, timeout=1.0)
                    raise FlightError(f'the sim clock stood still at {t:.3f} s of the flight for '
                                      f'{SIM_CLOCK_STALL_S:g} s of wall time; controller disarmed, '
                                      'flight stopped', 1)
                if self.director.link_lost:
                    self.director.set_armed(False, timeout=1.0)
                    raise FlightError('board link lost (no heartbeat); controller disarmed, flight stopped',
                                      EXIT_LINK_LOST)
                # the controller's status and the progress line 10 times a (wall) second; the sim
                # clock, faster than real time, more often so the flight ends close to its duration
                if time.monotonic() >= next_look:
                    next_look = time.monotonic() + 0.1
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
                  'servo/command': 1 + rec, 'cpg/state': 1 + rec}
        # the nodes whose clocks must follow /clock from the first sample: each flight node's (one
        # for them all when composed: ComposedGraph.share_sim_clock) and the recorder's; named, as
        # the observers' helpers subscribe too (sampled_clock.py) and would make up a count
        clocks = ({'board_bridge'} if self.args.composed
                  else {'board_bridge', 'estimator', 'attitude_controller', 'star_cpg'})
        clocks |= {'_recorder_clock'} if rec else set()

        def missing() -> list[str]:
            return self.director.subscriber_shortfall(needed) + [
                f'/clock ({n})' for n in self.director.clock_shortfall(clocks)]

        if not _wait(lambda: not missing() or bool(self._dead()), 30):
            raise FlightError('the control loop did not form within 30 s; missing subscriptions: '
                              + ', '.join(missing()), 1)
        self._check_alive()
        if 'recorder' in self.order:   # every topic in the bag from the first sample on
            flight_nodes = [n for n in self.order if n not in ('recorder', 'ground_station')]
            _wait(lambda: not self.director.unrecorded_topics(flight_nodes) or bool(self._dead()),
                  RECORDER_WAIT_S)
        pause_at = self.director.board_pause_at()
        # and until sim_board itself sees those /clock subscriptions (matched to its publisher): the
        # director's discovery of them is no proof, and a bridge whose clock stood at 0 through the
        # first second of physics judged the board lost on the first /clock it got
        if not self.director.set_board_parameter('start_clock_nodes', ','.join(sorted(clocks))):
            print('airpulse: warning: sim_board has no start_clock_nodes parameter: starting without '
                  'waiting for its /clock to reach every node', file=sys.stderr, flush=True)
        deadline = time.monotonic() + 15.0
        while True:   # refused until the bridge has connected to the board and /clock reaches them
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
        raise FlightError(f'the controller was disarmed {who} (arm service clients and control/arm senders '
                          'other than the flight director); flight stopped', EXIT_DISARMED_ELSEWHERE)

    def _shutdown(self):
        if self.graph is None:
            return
        if self.args.composed:
            # the simulated board first, as in the per-process model where every node is signalled
            # at once: a host side closing while the board still waits for its answer would let the
            # board's lockstep time out (a release in its log; docs/simulation.md, Determinism)
            if self.board_graph is not None:
                self.board_graph.stop_all()
            self.graph.stop_all()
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
