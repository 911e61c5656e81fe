"""``sim_board``: the simulated AirPulse board as a ROS 2 node.

A thin layer over :class:`airpulse_bridge.sim.firmware.SimFirmware` (the
board firmware's own portable core, firmware/airpulse_fw, on the physics
plant of :mod:`airpulse_bridge.sim.plant` and the sensors of
:mod:`airpulse_bridge.sim.sensors`). It serves the board link protocol
(docs/protocol.md) exactly as the ESP32 does, so the host's
``board_bridge`` connects to it with its ``port`` URL and nothing downstream
knows the difference (docs/architecture.md, "The graph").

Transport (``listen``, read-only; :mod:`airpulse_bridge.sim.servers`)
- ``tcp://127.0.0.1:5760`` (default): a TCP server bound to loopback only
  (``127.0.0.1`` / ``localhost``; any other host is refused); one host at a
  time, a new connection replaces the old one. The bridge uses
  ``port: tcp://127.0.0.1:5760``.
- ``pty``: a pseudo-terminal pair (``os.openpty``, raw mode); the slave
  device path is logged, written to ``pty_path_file`` if set, and linked
  from ``pty_link`` if set (e.g. ``/tmp/airpulse_board``); the bridge opens
  that path as a serial port.
With no host connected the board keeps flying and its frames are dropped.

Time
- The simulation runs in its own thread in chunks of ``chunk_ms`` simulated
  milliseconds, paced at ``real_time_factor`` x real time (1.0 default: real
  time; > 1 faster, for tests using sim time). Board timestamps are the
  simulated time since boot.
- The board clock (timestamps, watchdog) follows the wall clock; the
  physics is held rather than raced to catch up when the thread was not
  scheduled for more than ``stall_threshold_ms`` (a loaded machine), and,
  armed with ``lockstep``, when the host has not yet answered: each
  SERVO_CMD lets the physics run one IMU period (the board's single 100 Hz
  loop), so a late host makes the physics wait, at most until the servo
  watchdog trips, instead of flying on stale pulses.
  Sensors sample on the physics time, so IMU samples are exactly one period
  of physics apart while their stamps stay on the wall clock (see
  :mod:`airpulse_bridge.sim.firmware`, "Simulation-only behaviours"; the
  estimator should use ``constant_dt`` = the IMU period). ``lockstep`` false
  gives a free-running real-time board.
- Hand launch (``hold_until_armed``): held at the initial pose until armed
  and flapping for ``launch_delay_s``.
- ``publish_clock`` true (config/sim.yaml): the simulator owns the clock, as
  Gazebo and PX4 SITL lockstep do (docs/simulation.md, "Time"). The board
  clock is the physics time (``timestamp_us`` = physics time since boot, never
  paused or stretched), published as ``/clock`` (rosgraph_msgs/Clock) once per
  IMU period, before that period's frames go out, so every node of the graph
  runs with ``use_sim_time`` on it; ``sim/ground_truth`` is stamped with it.
  The physics advances in IMU periods; ``lockstep`` is strict whether armed or
  not: one IMU period per SERVO_CMD answering the previous sample (depth
  ``lockstep_depth`` = 1). A host that stays silent for ``lockstep_timeout_ms``
  of wall time (dead or not started) releases the lockstep: the physics then
  runs free (at ``real_time_factor``, real time for ``max``) so the servo
  watchdog still trips 100 ms of physics after the last SERVO_CMD, until the
  host answers every sample again. ``real_time_factor`` paces the simulated
  time (0: as fast as the graph answers). ``start_paused``: the physics waits
  at time 0 for the ``sim/unpause`` service (std_srvs/Trigger; refused while
  no host is connected), so the graph is complete before the first sample;
  ``pause_at_s`` pauses it again at that physics time (the flight director
  arms during that pause: a deterministic arming sample).

Topics
- out ``sim/ground_truth`` (airpulse_msgs/SimGroundTruth, SENSOR_QOS) at
  ``ground_truth_rate_hz``: true attitude, body rates, CG position and
  velocity, the wing angles after the servo dynamics, the external pitch
  moment about the CG.
- out ``/clock`` (rosgraph_msgs/Clock) when ``publish_clock``.

Parameters: see :data:`PARAMS` (rates, watchdog timeouts, ELRS override,
servo calibration = the inverse of the CPG's, initial state, seed).
``rc_override`` can be changed at run time (``ros2 param set``) to simulate
the ELRS pilot taking over.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time

from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from airpulse_bridge.link import protocol as proto
from airpulse_bridge.sim.firmware import FirmwareConfig, SimFirmware
from airpulse_bridge.sim.plant import PlantParams, ServoPair
from airpulse_bridge.sim.servers import DEFAULT_LISTEN, PtyServer, TcpServer, parse_listen
from airpulse_bridge.sim.tables import TableError
from airpulse_cpg.servo import LEFT_DEFAULT, RIGHT_DEFAULT, ServoCalibration
from airpulse_msgs.msg import SimGroundTruth
from airpulse_ros import SENSOR_QOS, ns_to_stamp, run_node
from airpulse_ros.params import Param, ParameterRangeError, declare_parameters

DEG = math.pi / 180.0


def _listen_problem(value) -> str | None:
    try:
        parse_listen(value)
    except ValueError as exc:
        return f'tcp://127.0.0.1:PORT or pty ({exc})'
    return None


_LEFT = LEFT_DEFAULT.neutral_us, LEFT_DEFAULT.us_per_rad, LEFT_DEFAULT.direction
_RIGHT = RIGHT_DEFAULT.neutral_us, RIGHT_DEFAULT.us_per_rad, RIGHT_DEFAULT.direction


def _servo_params(side: str, neutral: float, us_per_rad: float, direction: int) -> list[Param]:
    return [
        Param(f'servo_{side}.neutral_us', neutral, f'{side} servo: pulse at stroke angle 0 [us] '
              '(the inverse of the CPG calibration)', low=500.0, high=2500.0, read_only=True),
        Param(f'servo_{side}.us_per_rad', us_per_rad, f'{side} servo: pulse change per rad of stroke [us]',
              low=100.0, high=5000.0, read_only=True),
        Param(f'servo_{side}.direction', direction, f'{side} servo: +1 if a longer pulse moves the wing up',
              choices=(1, -1), read_only=True),
    ]


PARAMS = [
    Param('listen', DEFAULT_LISTEN, 'link to serve: tcp://127.0.0.1:PORT (loopback only) or pty',
          read_only=True, validate=_listen_problem),
    Param('pty_link', '', 'listen=pty: create this symlink to the pty slave device (empty: none)',
          read_only=True),
    Param('pty_path_file', '', 'listen=pty: write the pty slave device path into this file (empty: none)',
          read_only=True),
    Param('imu_rate_hz', 100.0, 'IMU sample rate [Hz]', low=100.0, high=1000.0, read_only=True),
    Param('mag_rate_hz', 50.0, 'magnetometer rate [Hz]', low=10.0, high=400.0, read_only=True),
    Param('baro_rate_hz', 50.0, 'barometer rate [Hz]', low=10.0, high=200.0, read_only=True),
    Param('power_rate_hz', 20.0, 'servo power (INA219) rate [Hz]', low=10.0, high=100.0, read_only=True),
    Param('rc_rate_hz', 20.0, 'ELRS RC frame rate [Hz]', low=10.0, high=50.0, read_only=True),
    Param('heartbeat_rate_hz', 5.0, 'board HEARTBEAT rate [Hz]', low=2.0, high=10.0, read_only=True),
    Param('servo_timeout', 0.1, 'servo watchdog: armed, no SERVO_CMD for this long -> wings neutral [s]',
          low=0.02, high=1.0, read_only=True),
    Param('host_timeout', 0.5, 'servo watchdog: armed, no host HEARTBEAT for this long -> wings neutral [s]',
          low=0.1, high=5.0, read_only=True),
    Param('rc_override', False, 'simulate the ELRS pilot taking over (SERVO_CMD ignored); settable live'),
    Param('real_time_factor', 1.0, 'simulated seconds per wall-clock second (publish_clock: 0 = as fast '
          'as the graph answers)', low=0.0, high=1000.0, read_only=True),
    Param('publish_clock', False, 'the board clock is the physics time, published as /clock (for '
          'use_sim_time graphs); strict lockstep armed or not', read_only=True),
    Param('start_paused', False, 'publish_clock: the physics waits at time 0 for the sim/unpause service',
          read_only=True),
    Param('start_clock_nodes', '', 'start_paused: the first sim/unpause is refused until each of these nodes '
          '(comma-separated names) has a /clock subscription this node sees, so its clock gets the first '
          '/clock (the flight director sets it; docs/simulation.md, "Time")'),
    Param('pause_at_s', -1.0, 'publish_clock: pause the physics at this time [s] until sim/unpause '
          '(negative: never)', low=-1.0, high=1.0e6),
    Param('chunk_ms', 2.0, 'simulation chunk between link I/O [simulated ms]', low=1.0, high=20.0,
          read_only=True),
    Param('ground_truth_rate_hz', 100.0, 'sim/ground_truth rate [Hz]', low=1.0, high=1000.0, read_only=True),
    Param('plant_dt', 0.002, 'plant integration step [s] (capped at the IMU period)', low=0.0002,
          high=0.005, read_only=True),
    Param('initial_altitude', 2.0, 'start altitude of the CG above the ground [m]', low=0.0, high=1000.0,
          read_only=True),
    Param('initial_pitch_deg', -20.0, 'start pitch [deg], REP 103 (negative = nose up)', low=-80.0,
          high=80.0, read_only=True),
    Param('initial_yaw_deg', 0.0, 'start heading [deg], ENU', low=-180.0, high=180.0, read_only=True),
    Param('seed', 0, 'random seed of the sensor noise and biases', low=0, high=2**31 - 1, read_only=True),
    Param('hold_until_armed', True, 'hand launch: hold the robot at its initial pose (IMU: gravity only) '
          'until armed and flapping for launch_delay_s, then release it', read_only=True),
    Param('launch_delay_s', 0.5, 'hand launch: flapping time before the release [s]', low=0.0, high=10.0,
          read_only=True),
    Param('lockstep', True, 'armed: one IMU period of physics per SERVO_CMD; without one the physics '
          'waits (the board clock runs on) until the next or the servo watchdog. false: free-running '
          'real time', read_only=True),
    Param('lockstep_depth', 2, 'lockstep: IMU samples the host may have in flight (credit cap; 1 = strict '
          'one-sample loop, more pipelines a slow host at that many samples of extra latency)', low=1,
          high=10, read_only=True),
    Param('lockstep_timeout_ms', 80.0, 'lockstep: after this long [ms, wall] without an answer the physics '
          'runs one IMU period anyway (a message lost in the host loop); keep below servo_timeout',
          low=5.0, high=1000.0, read_only=True),
    Param('stall_threshold_ms', 20.0, 'a simulation thread this far behind the wall clock was not '
          'scheduled: the physics is held over the gap instead of catching up [ms]', low=2.0, high=1000.0,
          read_only=True),
    *_servo_params('left', *_LEFT),
    *_servo_params('right', *_RIGHT),
]


class SimBoardNode(Node):
    """The simulated board node: firmware + plant in a thread, link server, ground truth."""

    def __init__(self, **kwargs):
        super().__init__('sim_board', **kwargs)
        p = declare_parameters(self, PARAMS)
        self.params = p
        kind, addr = parse_listen(p['listen'])
        cal = ServoPair(*(ServoCalibration(neutral_us=float(p[f'servo_{side}.neutral_us']),
                                           us_per_rad=float(p[f'servo_{side}.us_per_rad']),
                                           direction=int(p[f'servo_{side}.direction']))
                          for side in ('left', 'right')))
        if float(p['real_time_factor']) < 0.1 and not p['publish_clock']:
            raise ParameterRangeError(self.get_name(), 'real_time_factor', p['real_time_factor'],
                                      '[0.1, 1000] (0, as fast as possible, needs publish_clock)')
        if abs(float(p['servo_left.us_per_rad']) - float(p['servo_right.us_per_rad'])) > 1e-9:
            raise ParameterRangeError(self.get_name(), 'servo_right.us_per_rad', p['servo_right.us_per_rad'],
                                      f"equal to servo_left.us_per_rad ({p['servo_left.us_per_rad']})")
        config = FirmwareConfig(
            imu_rate_hz=p['imu_rate_hz'], mag_rate_hz=p['mag_rate_hz'], baro_rate_hz=p['baro_rate_hz'],
            power_rate_hz=p['power_rate_hz'], rc_rate_hz=p['rc_rate_hz'],
            heartbeat_rate_hz=p['heartbeat_rate_hz'], servo_timeout=p['servo_timeout'],
            host_timeout=p['host_timeout'], rc_override=bool(p['rc_override']), seed=int(p['seed']),
            hold_until_armed=bool(p['hold_until_armed']), launch_delay=float(p['launch_delay_s']),
            lockstep=bool(p['lockstep']), lockstep_max_credit=int(p['lockstep_depth']),
            sim_clock=bool(p['publish_clock']))
        plant_params = PlantParams(dt=float(p['plant_dt']), servo_calibration=cal)
        self.fw = SimFirmware(config=config, plant_params=plant_params)
        self.fw.plant.reset(pitch=p['initial_pitch_deg'] * DEG, yaw=p['initial_yaw_deg'] * DEG,
                            position=(0.0, 0.0, float(p['initial_altitude'])))
        self.fw.t0 = self.fw.plant.t
        self.fw.plant.set_servo_pulses(*self.fw.pulses)
        if self.fw.held:
            self.fw.plant.hold()
        self._rc_override = bool(p['rc_override'])
        self._pause_at = float(p['pause_at_s'])
        self._lock = threading.Lock()
        self.paused = bool(p['start_paused']) and bool(p['publish_clock'])
        self._unpause = threading.Event()
        self.lockstep_releases = 0      # sim clock: host silences that let the physics run free
        self.start_grants = 0           # sim clock: periods granted before the host's first answer

        if kind == 'tcp':
            try:
                self.link = TcpServer(addr[0], addr[1], self._log_info)
            except OSError as exc:
                raise ParameterRangeError(self.get_name(), 'listen', p['listen'],
                                          f'a free loopback port ({exc.strerror})') from exc
        else:
            self.link = PtyServer(self._log_info, p['pty_link'], p['pty_path_file'])

        self.pub_truth = self.create_publisher(SimGroundTruth, 'sim/ground_truth', SENSOR_QOS)
        self.pub_clock = self.create_publisher(Clock, '/clock', 10) if p['publish_clock'] else None
        self._clock_msg = Clock()
        if self.pub_clock is not None:
            self.create_service(Trigger, 'sim/unpause', self._on_unpause)
        self.add_post_set_parameters_callback(self._on_params)
        self.get_logger().info(
            f'simulated board serving {self.link.description} (protocol v1), IMU {p["imu_rate_hz"]:g} Hz, '
            f'real-time factor {p["real_time_factor"]:g}, plant step {self.fw.plant.p.dt * 1e3:g} ms'
            + (', publishing /clock' if self.pub_clock else '')
            + (', paused until sim/unpause' if self.paused else ''))
        if kind == 'pty':
            self.get_logger().info(f'pty slave device: {self.link.path}')
        self.stats_held = 0.0       # board-clock seconds the physics waited for the host (lockstep)
        self.grants = 0
        self.stats_stalled = 0.0    # ... was held because this thread was not scheduled
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='sim_board', daemon=True)
        self._thread.start()

    def _log_info(self, text: str) -> None:
        self.get_logger().info(text)

    def _on_params(self, params) -> None:
        for prm in params:
            if prm.name == 'rc_override':
                with self._lock:
                    self._rc_override = bool(prm.value)
            elif prm.name == 'pause_at_s':
                with self._lock:
                    self._pause_at = float(prm.value)

    def _on_unpause(self, request, response):
        if getattr(self.link, 'client', True) is None:
            response.success, response.message = False, 'no host connected'
            return response
        if self.fw.physics_time == 0.0:
            # a node whose /clock subscription another node (the director) has discovered may not be
            # matched to this publisher yet: its clock would stand at 0 through the first samples
            wanted = {n.strip() for n in str(self.get_parameter('start_clock_nodes').value).split(',')}
            have = {i.node_name for i in self.get_subscriptions_info_by_topic('/clock')}
            waiting = sorted(wanted - have - {''})
            if waiting:
                response.success = False
                response.message = 'waiting for the /clock subscriptions of ' + ', '.join(waiting)
                return response
        with self._lock:
            was = self.paused
            self._unpause.set()
        response.success = True
        response.message = f'running from {self.fw.physics_time:.3f} s' if was else 'running'
        return response

    # -- simulation thread -------------------------------------------------------

    def _run(self) -> None:
        if self.pub_clock is not None:
            return self._run_sim_clock()
        p = self.params
        fw = self.fw
        chunk = float(p['chunk_ms']) * 1e-3
        rtf = float(p['real_time_factor'])
        stall = float(p['stall_threshold_ms']) * 1e-3
        gt_period = 1.0 / float(p['ground_truth_rate_hz'])
        next_gt = 0.0
        wall0 = time.monotonic()
        sim0 = fw.time
        next_report = wall0 + 5.0
        lockstep_timeout = float(p['lockstep_timeout_ms']) * 1e-3
        hold_since = None
        try:
            while not self._stop.is_set():
                data = self.link.poll()
                if data:
                    fw.receive(data)
                with self._lock:
                    rc = self._rc_override
                if rc != fw.rc_override:
                    fw.set_rc_override(rc)
                wall = time.monotonic()
                # board clock on the wall clock (x rtf); physics held rather than raced to catch up
                behind = sim0 + (wall - wall0) * rtf - fw.time
                stalled = behind > stall        # this thread was not scheduled
                hold = fw.lockstep_hold()
                if behind > 0.0 and (hold or behind > stall):
                    fw.pause(behind)
                    if stalled:
                        self.stats_stalled += behind
                    else:
                        self.stats_held += behind
                if wall >= next_report:
                    next_report = wall + (1.0 if os.environ.get('AIRPULSE_SIM_DEBUG') else 5.0)
                    if os.environ.get('AIRPULSE_SIM_DEBUG'):
                        self.get_logger().info(
                            f'debug: armed {fw.armed} held {fw.held} credit {fw._credit:.4f} '
                            f'cmds {fw.stats.servo_cmds} hb {fw.stats.host_heartbeats} hold {hold} '
                            f'grants {self.grants}')
                    self.get_logger().info(
                        f'board clock {fw.time:.1f} s: physics {fw.physics_time:.1f} s, held for the host '
                        f'(lockstep) {self.stats_held:.2f} s, simulator not scheduled '
                        f'{self.stats_stalled:.2f} s')
                if hold and fw.lockstep_hold():
                    if hold_since is None:
                        hold_since = wall
                    elif wall - hold_since > lockstep_timeout:
                        fw.grant()
                        self.grants += 1
                        hold_since = None
                    self.link.send(fw.drain())
                    if fw.lockstep_hold():
                        self.link.wait_readable(0.001)
                        continue
                hold_since = None
                out = fw.advance(chunk)
                self.link.send(out)
                next_gt = self._after_advance(next_gt, gt_period)
                # pacing: the board clock runs at rtf x wall time
                lag = (fw.time - sim0) / rtf - (time.monotonic() - wall0)
                if lag > 0:
                    self._stop.wait(lag)
        except Exception as exc:  # report, never hang silently
            self.get_logger().error(f'simulation thread stopped: {exc!r}')
            raise

    def _run_sim_clock(self) -> None:
        """The simulator owns the clock: physics in IMU periods, /clock, strict lockstep (module doc)."""
        p = self.params
        fw = self.fw
        period = 1.0 / float(p['imu_rate_hz'])
        rtf = float(p['real_time_factor'])
        free_rtf = rtf if rtf > 0.0 else 1.0     # a silent host: no point racing ahead of it
        gt_period = 1.0 / float(p['ground_truth_rate_hz'])
        lockstep_timeout = float(p['lockstep_timeout_ms']) * 1e-3
        next_gt = 0.0
        wall0, sim0 = time.monotonic(), fw.physics_time
        next_report = wall0 + 5.0
        hold_since = None
        last_clock_wall = 0.0
        cmds_at_start: int | None = None    # SERVO_CMDs counted when the physics first ran
        self._publish_clock()
        try:
            while not self._stop.is_set():
                data = self.link.poll()
                if data:
                    fw.receive(data)
                with self._lock:
                    rc, pause_at = self._rc_override, self._pause_at
                    unpause = self._unpause.is_set()
                    # a resume asked for just before the pause it ends (the director arms at the pause
                    # and unpauses as soon as it sees it, maybe before this loop has paused) stays
                    # pending until that pause: consumed, it would leave the board paused for ever
                    if self.paused or not 0.0 <= pause_at:
                        self._unpause.clear()
                if rc != fw.rc_override:
                    fw.set_rc_override(rc)
                if fw.log:
                    self._log_firmware()
                wall = time.monotonic()
                if unpause and self.paused:
                    self.paused = False
                    if pause_at >= 0.0 and fw.physics_time >= pause_at - 1e-9:
                        with self._lock:
                            self._pause_at = pause_at = -1.0
                    if not fw.lockstep_engaged:
                        fw.engage_lockstep(1)   # the graph is complete: lockstep from this sample on
                    if cmds_at_start is None:
                        cmds_at_start = fw.stats.servo_cmds
                    hold_since = None
                    wall0, sim0 = wall, fw.physics_time
                    self.get_logger().info(f'running from {fw.physics_time:.3f} s')
                if not self.paused and 0.0 <= pause_at <= fw.physics_time + 1e-9:
                    self.paused = True
                    self.get_logger().info(f'paused at {fw.physics_time:.3f} s until sim/unpause')
                if self.paused:
                    self.link.send(fw.drain())
                    if wall - last_clock_wall > 0.1:    # late joiners learn the time
                        last_clock_wall = wall
                        self._publish_clock()
                    self.link.wait_readable(0.01)
                    continue
                if wall >= next_report:
                    next_report = wall + 5.0
                    self.get_logger().info(
                        f'sim time {fw.physics_time:.1f} s, lockstep {"on" if fw.lockstep_engaged else "off"}'
                        f', released {self.lockstep_releases} times')
                if fw.lockstep_hold():
                    if hold_since is None:
                        hold_since = wall
                    elif wall - hold_since > lockstep_timeout and fw.stats.servo_cmds == cmds_at_start:
                        # a host yet to answer its first sample is starting, not gone (on a loaded
                        # machine its first pass through every node took over 250 ms), or lost that
                        # answer while the graph formed: one period on, the lockstep kept, so the
                        # physics never races a starting host and the nodes' sim-time fallbacks fire
                        fw.grant()
                        hold_since = None
                        self.start_grants += 1
                        if self.start_grants == 1:
                            self.get_logger().warning(
                                f'no answer to the first sample within {lockstep_timeout * 1e3:g} ms '
                                '(wall): one IMU period granted per timeout until the host answers')
                    elif wall - hold_since > lockstep_timeout:
                        fw.release_lockstep()
                        self.lockstep_releases += 1
                        self.get_logger().warning(
                            f'lockstep released at {fw.physics_time:.3f} s: no SERVO_CMD for '
                            f'{lockstep_timeout * 1e3:g} ms (wall); the physics runs free until the host '
                            'answers every sample again')
                        wall0, sim0 = wall, fw.physics_time
                    self.link.send(fw.drain())
                    if fw.lockstep_hold():
                        # until the host's answer (select returns at once) or 20 ms: the release
                        # check above needs no finer grain, and each needless wake-up costs CPU
                        self.link.wait_readable(0.02)
                        continue
                hold_since = None
                # one IMU period (the lockstep stops it at the credit), then /clock before the frames
                out = fw.advance(period)
                self._publish_clock()
                self.link.send(out)
                next_gt = self._after_advance(next_gt, gt_period)
                pace = rtf if fw.lockstep_engaged else free_rtf
                if pace > 0.0:
                    lag = (fw.physics_time - sim0) / pace - (time.monotonic() - wall0)
                    if lag > 0:
                        self._stop.wait(lag)
                    elif lag < -0.05:      # the graph was slower: no racing to catch up
                        wall0, sim0 = time.monotonic(), fw.physics_time
        except Exception as exc:  # report, never hang silently
            self.get_logger().error(f'simulation thread stopped: {exc!r}')
            raise

    def _publish_clock(self) -> None:
        msg = self._clock_msg       # one message reused (publish serialises at once; this thread only)
        msg.clock.sec, msg.clock.nanosec = divmod(int(round(self.fw.physics_time * 1e9)), 1_000_000_000)
        self.pub_clock.publish(msg)

    def _after_advance(self, next_gt: float, gt_period: float) -> float:
        """After a physics advance (either clock): the firmware's log lines, and the ground truth
        when its period is due. Returns the next ground-truth time."""
        fw = self.fw
        if fw.log:
            self._log_firmware()
        pt = fw.physics_time
        if pt >= next_gt - 1e-9:
            next_gt = pt + gt_period if pt - next_gt > gt_period else next_gt + gt_period
            self._publish_truth()
        return next_gt

    def _log_firmware(self) -> None:
        """The board's TEXT lines also in this node's log (the host may be gone: a watchdog trip)."""
        log = self.get_logger()
        for level, text in self.fw.log:
            # one call site per severity (rclpy refuses to change a call site's severity)
            if level >= proto.LEVEL_WARN:
                log.warning(f'firmware: {text}')
            else:
                log.info(f'firmware: {text}')
        self.fw.log.clear()

    def _publish_truth(self) -> None:
        s = self.fw.plant.state()
        m = SimGroundTruth()
        if self.pub_clock is not None:
            m.header.stamp = ns_to_stamp(int(round(self.fw.physics_time * 1e9)))
        else:
            m.header.stamp = self.get_clock().now().to_msg()
        m.header.frame_id = 'world'
        w, x, y, z = s.quaternion
        m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z = w, x, y, z
        m.roll, m.pitch, m.yaw = s.euler
        m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = s.omega
        m.position.x, m.position.y, m.position.z = s.position
        m.velocity.x, m.velocity.y, m.velocity.z = s.velocity
        m.wing_angle = [float(s.wing_angle[0]), float(s.wing_angle[1])]
        m.pitch_moment = float(s.pitch_moment)
        values = (w, x, y, z, *s.euler, *s.omega, *s.position, *s.velocity, *s.wing_angle, s.pitch_moment)
        if all(math.isfinite(v) for v in values):
            self.pub_truth.publish(m)

    def close(self) -> None:
        """Stop the simulation thread and the link (run_node calls this on shutdown)."""
        stop = getattr(self, '_stop', None)
        if stop is not None:
            stop.set()
            self._thread.join(timeout=2.0)
            if self.pub_clock is not None:
                self.get_logger().info(f'sim time {self.fw.physics_time:.3f} s; lockstep released '
                                       f'{self.lockstep_releases} times, {self.start_grants} periods '
                                       'granted before the first answer')
        link = getattr(self, 'link', None)
        if link is not None:
            link.close()


def main(args=None):
    return run_node(SimBoardNode, args, startup_errors=(TableError,))


if __name__ == '__main__':
    sys.exit(main())
