"""``board_bridge``: the host side of the board link (docs/protocol.md) as a ROS 2 node.

Thin layer over the ROS-free cores :mod:`airpulse_bridge.link.protocol` (codec),
:mod:`airpulse_bridge.link.transport` (self-healing port thread on pyserial's
``serial_for_url``), :mod:`airpulse_bridge.link.board_clock` (board µs clock ->
host time), :mod:`airpulse_bridge.link.supervision` (connected, IMU missing, the
host's arm request, link rates), :mod:`airpulse_bridge.link.servo_limits` (the
calibrated pulse limits), :mod:`airpulse_bridge.link.latency` (IMU-in ->
SERVO_CMD-out matching) and :mod:`airpulse_bridge.link.board_text`. The board
is the paper's flight board (Methods, "Fabrication of robot components"):
ICM-42688-P IMU, BMM350 magnetometer, BMP390L barometer, INA219 per-servo
current, two PWM wing servos, ELRS override; or ``sim_board``.

Frames are read and decoded in the link thread (the executor never blocks on
the port); sensor messages are published from there at once.

Topics
- out ``imu/data_raw`` (sensor_msgs/Imu, SENSOR_QOS): accel [m/s^2], gyro
  [rad/s], body FLU; ``orientation_covariance[0] = -1`` (no orientation).
  ``header.stamp``: the board sample time mapped onto the node clock
  (:class:`~airpulse_bridge.link.board_clock.BoardClock`); with ``use_sim_time``
  (a simulated board publishing ``/clock``) the board time is the sim time
  itself (:class:`~airpulse_bridge.link.board_clock.SimBoardClock`).
- out ``imu/mag`` (sensor_msgs/MagneticField, SENSOR_QOS) [T].
- out ``baro/pressure`` (sensor_msgs/FluidPressure, SENSOR_QOS) [Pa].
- out ``board/power`` (airpulse_msgs/PowerStatus, STATE_QOS).
- out ``board/rc`` (airpulse_msgs/RcStatus, STATE_QOS).
- out ``board/link`` (airpulse_msgs/LinkStatus, STATE_QOS latched): every
  ``status_period`` and at once when ``connected`` changes.
- out ``diagnostics`` (diagnostic_msgs/DiagnosticArray): link counters, clock
  estimate, IMU-in -> SERVO_CMD-out latency p50/p99.
- in  ``servo/command`` (airpulse_msgs/ServoCommand, COMMAND_QOS): only from the
  graph's ``star_cpg`` (``cpg_node``; the publisher GID of each message against that
  node's endpoint, :mod:`airpulse_ros.identity`; any other publisher is reported once
  by name, counted and ignored), pulses clamped to the calibrated servo limits
  (``servo_left/right.min_us/max_us``, counted), forwarded as SERVO_CMD at once; its
  ``armed`` flag (while commands keep coming, within
  ``connection_timeout``) is the host's arm request in the host HEARTBEAT.
- board TEXT -> this node's logger at the board's level, sanitised (control
  characters and escape sequences escaped: one board line is one log line) and
  rate-limited per severity (``text_rate`` lines/s, bursts of ``text_burst``);
  the lines dropped are counted (``text_suppressed`` in ``board/link``) and
  summarised once per ``diagnostics_period``
  (:mod:`airpulse_bridge.link.board_text`).

Board input is untrusted: the codec drops (and counts in ``invalid_values``)
frames with NaN/inf, values beyond the sensor ranges of docs/protocol.md
(section 2) and flag bytes out of range; nothing of those is published.

``connected`` = the port is open and a board HEARTBEAT arrived within
``connection_timeout``. ``imu_missing`` = connected, but no valid IMU frame for
``imu_timeout`` (counted from the later of the connection and the last IMU
frame): the flight director refuses to arm on it. When the port vanishes the
link keeps retrying every ``retry_period`` and reconnects when it returns;
``board/link`` reports the closed port at once. Timeouts are judged on the node clock under
``use_sim_time`` (the simulated board's time: a board waiting in lockstep is
not a lost board), else on the monotonic clock. A change of the arm request
sends a host HEARTBEAT at once, ahead of its SERVO_CMD, so the board arms on
that command, not up to ``heartbeat_period`` later.

Latency instrumentation: the monotonic arrival time of each IMU frame is kept
under the stamp published for it; a ServoCommand whose ``source_stamp`` equals
such a stamp records ``imu_stamp_ns,arrival_ns,sent_ns,armed`` (the first command
per IMU sample), appended as CSV to ``latency_log`` when set. IMU frames that
arrived before the matched one and never got a command of their own are lost
(overtaken): counted in ``latency.superseded`` and logged with ``sent_ns`` = -1.
"""

from __future__ import annotations

import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, Imu, MagneticField

from airpulse_bridge.link import protocol as proto
from airpulse_bridge.link.board_clock import BoardClock, SimBoardClock, SimClockGate
from airpulse_bridge.link.board_text import TextThrottle, sanitize
from airpulse_bridge.link.latency import LatencyTracker
from airpulse_bridge.link.servo_limits import ServoLimits
from airpulse_bridge.link.supervision import LinkRates, LinkSupervisor
from airpulse_bridge.link.transport import DEFAULT_BAUDRATE, Link, parse_port_url
from airpulse_msgs.msg import LinkStatus, PowerStatus, RcStatus, ServoCommand
from airpulse_ros import COMMAND_QOS, SENSOR_QOS, STATE_QOS, run_node
from airpulse_ros.identity import PublisherGate, create_identified_subscription
from airpulse_ros.params import Param, ParameterRangeError, declare_parameters
from airpulse_ros.realtime import declare_realtime, timer_callback
from airpulse_ros.stamps import clock_ns, ns_to_stamp, stamp_to_ns
from airpulse_ros.throttle import LogThrottle

HOST_FIRMWARE = 'airpulse-host'
DIAGNOSTIC_LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
                     'error': DiagnosticStatus.ERROR}


def _check_port(value) -> str | None:
    try:
        parse_port_url(value)
    except ValueError as exc:
        return f'a device path, serial://PATH:BAUD, tcp://HOST:PORT or loop:// ({exc})'
    return None


PARAMS = [
    Param('port', 'tcp://127.0.0.1:5760',
          'board link URL: /dev/ttyUSB0, serial:///dev/ttyUSB0:921600, tcp://127.0.0.1:5760, loop://',
          read_only=True, validate=_check_port),
    Param('baudrate', DEFAULT_BAUDRATE, 'baud rate for a bare device path (serial:// URLs carry their own)',
          low=50, high=20_000_000, read_only=True),
    Param('heartbeat_period', 0.2, 'host HEARTBEAT period [s]', low=0.01, high=5.0),
    Param('connection_timeout', 0.5, 'board declared lost after this long without its HEARTBEAT [s]',
          low=0.05, high=30.0),
    Param('retry_period', 0.2, 'period of re-open attempts while the port is missing [s]',
          low=0.01, high=10.0, read_only=True),
    Param('imu_timeout', 0.5, 'a connected board without a valid IMU frame this long is reported '
          '(imu_missing; arming refused) [s]', low=0.01, high=30.0),
    Param('text_rate', 10.0, 'board TEXT lines logged per second and severity (more are counted, not logged)',
          low=0.1, high=10_000.0, read_only=True),
    Param('text_burst', 20, 'board TEXT lines logged at once per severity before text_rate applies',
          low=1, high=100_000, read_only=True),
    Param('status_period', 0.2, 'board/link publication period; rates are over it [s]', low=0.02, high=10.0),
    Param('diagnostics_period', 1.0, 'diagnostics publication period [s]', low=0.1, high=60.0),
    Param('imu_frame_id', 'imu_link', 'frame_id of imu/data_raw (IMU aligned with body FLU)'),
    Param('mag_frame_id', 'imu_link', 'frame_id of imu/mag'),
    Param('baro_frame_id', 'imu_link', 'frame_id of baro/pressure'),
    Param('board_frame_id', 'base_link', 'frame_id of board/power, board/rc, board/link'),
    Param('linear_acceleration_stddev', 0.0, 'accel noise stddev [m/s^2] for the covariance (0: unknown)',
          low=0.0, high=100.0),
    Param('angular_velocity_stddev', 0.0, 'gyro noise stddev [rad/s] for the covariance (0: unknown)',
          low=0.0, high=100.0),
    Param('magnetic_field_stddev', 0.0, 'magnetometer noise stddev [T] for the covariance (0: unknown)',
          low=0.0, high=1.0),
    Param('pressure_stddev', 0.0, 'barometer noise stddev [Pa] for the variance (0: unknown)',
          low=0.0, high=1e4),
    Param('cpg_node', 'star_cpg', 'the only node whose servo/command is forwarded (publisher identity)',
          read_only=True),
    # the calibrated servo limits of star_cpg (config files): a pulse outside never leaves the host
    Param('servo_left.min_us', 500.0, 'left servo: shortest pulse forwarded [us]', low=400.0, high=2600.0,
          read_only=True),
    Param('servo_left.max_us', 2500.0, 'left servo: longest pulse forwarded [us]', low=400.0, high=2600.0,
          read_only=True),
    Param('servo_right.min_us', 500.0, 'right servo: shortest pulse forwarded [us]', low=400.0, high=2600.0,
          read_only=True),
    Param('servo_right.max_us', 2500.0, 'right servo: longest pulse forwarded [us]', low=400.0, high=2600.0,
          read_only=True),
    Param('latency_log', '', 'CSV path appended with imu_stamp_ns,arrival_ns,sent_ns,armed (empty: off)',
          read_only=True),
]


def _diag3(stddev: float) -> list[float]:
    v = stddev * stddev
    return [v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v]


class BoardBridge(Node):
    """The ``board_bridge`` node (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('board_bridge', **kwargs)
        self.p = declare_parameters(self, PARAMS)
        # applied by run_node / the composed graph; the port reader sets its own, highest priority
        self.realtime = declare_realtime(self, priority=46, reader_priority=48)
        self.add_post_set_parameters_callback(self._on_params)  # after the range checks passed
        self._closed = False    # no more publishing (context shut down or close() called)
        self._finished = False  # close() done
        self._lock = threading.Lock()
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._clock_ns = clock_ns(self.get_clock())   # the node clock without a Time per read
        self._clamp_log = LogThrottle(1.0)            # a line per second at most (airpulse_ros.throttle)

        # board state (written by the link thread, read by timers, under self._lock)
        self.supervisor = LinkSupervisor(self.p['connection_timeout'], self.p['imu_timeout'], self._now_ns())
        self._text = TextThrottle(self.p['text_rate'], self.p['text_burst'])
        self.clock_map = SimBoardClock() if self._sim_time else BoardClock()
        self.clock_gate: SimClockGate | None = None     # gate_samples_on_clock()
        self._imu_msg: Imu | None = None
        self._imu_msg_params: tuple = ()
        self.invalid_logged = 0
        self.latency = LatencyTracker(self.p['latency_log'])

        # publishers
        self.imu_pub = self.create_publisher(Imu, 'imu/data_raw', SENSOR_QOS)
        self.mag_pub = self.create_publisher(MagneticField, 'imu/mag', SENSOR_QOS)
        self.baro_pub = self.create_publisher(FluidPressure, 'baro/pressure', SENSOR_QOS)
        self.power_pub = self.create_publisher(PowerStatus, 'board/power', STATE_QOS)
        self.rc_pub = self.create_publisher(RcStatus, 'board/rc', STATE_QOS)
        self.link_pub = self.create_publisher(LinkStatus, 'board/link', STATE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        self.cpg_gate = PublisherGate(self, 'servo/command', self.p['cpg_node'])
        self.foreign_servo_commands = 0
        self.servo_limits = ServoLimits(*((self.p[f'servo_{side}.min_us'], self.p[f'servo_{side}.max_us'])
                                          for side in ('left', 'right')))
        for side, (lo, hi) in self.servo_limits.inverted():
            raise ParameterRangeError(self.get_name(), f'servo_{side}.min_us/max_us', (lo, hi),
                                      'min_us <= max_us')
        create_identified_subscription(self, ServoCommand, 'servo/command', self._on_servo, COMMAND_QOS)

        self._rates = LinkRates(time.monotonic())
        self._last_status = 0.0
        self._make_timers()

        self.link = Link(self.p['port'], self._on_messages, self._on_open, self._on_close,
                         default_baudrate=self.p['baudrate'], retry_period=self.p['retry_period'],
                         thread_setup=self._reader_realtime)
        self._publish_status()  # latched: disconnected until the board's first heartbeat
        # Ctrl-C shuts the context down before close() runs: stop publishing from the link thread
        self.context.on_shutdown(self._on_context_shutdown)
        self.link.start()
        self.get_logger().info(f'board link {self.p["port"]}: waiting for the board '
                               f'(heartbeat {self.p["heartbeat_period"]} s, '
                               f'timeout {self.p["connection_timeout"]} s)')

    def gate_samples_on_clock(self) -> None:
        """Under sim time, publish no IMU sample before this node's clock covers its stamp
        (:class:`~airpulse_bridge.link.board_clock.SimClockGate`). For the composed model, where the
        downstream nodes' clocks are this one's (docs/simulation.md, "Determinism"); a node of its
        own needs no gate: its ``/clock`` reaches every other process before the sample does."""
        if not self._sim_time or self.clock_gate is not None:
            return
        gate = SimClockGate(lambda: self.get_clock().now().nanoseconds)
        self._clock_jump = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None, on_clock_change=False),
            post_callback=lambda _jump: gate.notify())
        self.clock_gate = gate

    def _now_ns(self) -> int:
        """The clock of this node's timeouts: sim time under use_sim_time, else monotonic."""
        return self._clock_ns() if self._sim_time else time.monotonic_ns()

    # ------------------------------------------------------------------ parameters / timers
    def _make_timers(self) -> None:
        for name in ('_hb_timer', '_watch_timer', '_diag_timer'):
            t = getattr(self, name, None)
            if t is not None:
                self.destroy_timer(t)
        self._hb_timer = self.create_timer(self.p['heartbeat_period'], timer_callback(self._send_heartbeat))
        watch = min(0.05, self.p['connection_timeout'] / 4, self.p['status_period'])
        # woken on the steady clock, judged on the node clock: under use_sim_time a board paused
        # right after its first heartbeat (the director's arming pause) stops the sim clock, and a
        # sim-time timer would never report it connected (docs/simulation.md, "Time")
        self._watch_timer = self.create_timer(watch, timer_callback(self._watch),
                                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._diag_timer = self.create_timer(self.p['diagnostics_period'],
                                             timer_callback(self._publish_diagnostics))

    def _on_params(self, changes) -> None:
        retime = False
        for c in changes:
            if c.name in self.p:
                self.p[c.name] = c.value
                retime |= c.name in ('heartbeat_period', 'connection_timeout', 'status_period',
                                     'diagnostics_period')
        with self._lock:   # (the callback is registered before the supervisor exists)
            if hasattr(self, 'supervisor'):
                self.supervisor.connection_timeout_s = self.p['connection_timeout']
                self.supervisor.imu_timeout_s = self.p['imu_timeout']
        if retime and hasattr(self, '_hb_timer'):
            self._make_timers()

    # ------------------------------------------------------------------ link thread
    def _on_open(self) -> None:
        self.clock_map.reset()
        with self._lock:
            self.supervisor.port_opened()
        self.get_logger().info(f'port {self.p["port"]} open' +
                               (f' (reconnect {self.link.reconnects})' if self.link.reconnects else ''))

    def _on_close(self, reason: str) -> None:
        with self._lock:
            self.supervisor.port_closed()
        if not self._closed:
            self.get_logger().warning(f'port {self.p["port"]} closed: {reason}; retrying every '
                                      f'{self.p["retry_period"]} s')
            # at once: a simulated board that died stops the sim clock, and with it the timers
            with self._lock:
                lost = self.supervisor.drop_connection()
            if lost:
                self.get_logger().warning('board lost: port closed')
                self._publish_status()

    def _reader_realtime(self) -> None:
        rt = self.realtime
        rt.apply_thread(rt.settings.reader_priority, label='the port reader thread')

    def _on_context_shutdown(self) -> None:
        self._closed = True  # close() still stops the thread and flushes the log

    def _on_messages(self, pairs, arrival_mono: int) -> None:
        if self._closed:
            return
        try:
            self._dispatch(pairs, arrival_mono)
        except Exception:
            if not self._closed:
                raise  # logged by the link thread
            # the context shut down while we were publishing: nothing to report

    def _dispatch(self, pairs, arrival_mono: int) -> None:
        # arrival on the node clock (ROS time), read right after the port read
        arrival = arrival_mono + (self._clock_ns() - time.monotonic_ns())
        for _seq, m in pairs:
            t = type(m)
            if t is proto.Imu:
                self._publish_imu(m, arrival, arrival_mono)
            elif t is proto.Heartbeat:
                self._on_board_heartbeat(m, self._now_ns())
            elif t is proto.Mag:
                self._publish_mag(m, arrival)
            elif t is proto.Baro:
                self._publish_baro(m, arrival)
            elif t is proto.Power:
                self._publish_power(m, arrival)
            elif t is proto.Rc:
                self._publish_rc(m, arrival)
            elif t is proto.Text:
                self._log_text(m)
            # SERVO_CMD from the board side: not ours (e.g. loop:// echo); ignored

    def _imu_template(self) -> Imu:
        """The IMU message reused for every sample (publish serialises at once; link thread only)."""
        msg = self._imu_msg
        if msg is None or self._imu_msg_params != self._imu_params():
            msg = Imu()
            msg.header.frame_id = self.p['imu_frame_id']
            msg.orientation_covariance[0] = -1.0
            msg.linear_acceleration_covariance = _diag3(self.p['linear_acceleration_stddev'])
            msg.angular_velocity_covariance = _diag3(self.p['angular_velocity_stddev'])
            self._imu_msg, self._imu_msg_params = msg, self._imu_params()
        return msg

    def _imu_params(self) -> tuple:
        p = self.p
        return (p['imu_frame_id'], p['linear_acceleration_stddev'], p['angular_velocity_stddev'])

    def _publish_imu(self, m: proto.Imu, arrival: int, arrival_mono: int) -> None:
        stamp = self.clock_map.stamp(m.timestamp_us, arrival, proto.Imu.MSG_ID)
        if self.clock_gate is not None:
            self.clock_gate.wait(stamp)
        msg = self._imu_template()
        t = msg.header.stamp
        t.sec, t.nanosec = divmod(stamp, 1_000_000_000)
        la, av = msg.linear_acceleration, msg.angular_velocity
        la.x, la.y, la.z = m.accel
        av.x, av.y, av.z = m.gyro
        with self._lock:
            self.supervisor.imu_in(self._now_ns() if self._sim_time else arrival_mono)
        self.latency.imu_in(stamp, arrival_mono)
        self.imu_pub.publish(msg)

    def _publish_mag(self, m: proto.Mag, arrival: int) -> None:
        msg = MagneticField()
        msg.header.stamp = ns_to_stamp(self.clock_map.stamp(m.timestamp_us, arrival, proto.Mag.MSG_ID))
        msg.header.frame_id = self.p['mag_frame_id']
        msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = m.magnetic_field
        msg.magnetic_field_covariance = _diag3(self.p['magnetic_field_stddev'])
        self.mag_pub.publish(msg)

    def _publish_baro(self, m: proto.Baro, arrival: int) -> None:
        msg = FluidPressure()
        msg.header.stamp = ns_to_stamp(self.clock_map.stamp(m.timestamp_us, arrival, proto.Baro.MSG_ID))
        msg.header.frame_id = self.p['baro_frame_id']
        msg.fluid_pressure = m.pressure
        msg.variance = self.p['pressure_stddev'] ** 2
        self.baro_pub.publish(msg)

    def _publish_power(self, m: proto.Power, arrival: int) -> None:
        msg = PowerStatus()
        msg.header.stamp = ns_to_stamp(self.clock_map.stamp(m.timestamp_us, arrival, proto.Power.MSG_ID))
        msg.header.frame_id = self.p['board_frame_id']
        msg.bus_voltage = m.bus_voltage
        msg.servo_current = [float(c) for c in m.servo_current]
        msg.power = m.bus_voltage * (m.servo_current[0] + m.servo_current[1])
        self.power_pub.publish(msg)

    def _publish_rc(self, m: proto.Rc, arrival: int) -> None:
        msg = RcStatus()
        msg.header.stamp = ns_to_stamp(self.clock_map.stamp(m.timestamp_us, arrival, proto.Rc.MSG_ID))
        msg.header.frame_id = self.p['board_frame_id']
        msg.override_active = m.override_active
        msg.channels = list(m.channels)
        self.rc_pub.publish(msg)

    def _on_board_heartbeat(self, m: proto.Heartbeat, arrival_mono: int) -> None:
        with self._lock:
            news = self.supervisor.board_heartbeat_in(m, arrival_mono)
        for level, text in news:
            if level == 'error':
                self.get_logger().error(text)
            else:
                self.get_logger().warning(text)

    def _log_text(self, m: proto.Text) -> None:
        if not self._text.admit(m.level, time.monotonic()):
            return  # counted; summarised by _report_text_suppressed
        # one call site per severity: rclpy refuses a severity change at one call site
        log, text = self.get_logger(), f'board: {sanitize(m.text)}'
        if m.level >= proto.LEVEL_FATAL:
            log.fatal(text)
        elif m.level >= proto.LEVEL_ERROR:
            log.error(text)
        elif m.level >= proto.LEVEL_WARN:
            log.warning(text)
        elif m.level >= proto.LEVEL_INFO:
            log.info(text)
        else:
            log.debug(text)

    # ------------------------------------------------------------------ executor side
    def _servo_from_cpg(self, gid: bytes | None) -> bool:
        """Only the graph's star_cpg reaches the board; anyone else is reported once and counted."""
        trusted, who = self.cpg_gate.check(gid)
        if not trusted:
            self.foreign_servo_commands += 1
            if self.cpg_gate.first_report(who):
                self.get_logger().error(f'servo/command from {who} ignored: only {self.p["cpg_node"]} '
                                        'reaches the board')
        return trusted

    def _clamp_pulses(self, msg: ServoCommand) -> tuple[int, int]:
        """Pulses inside the calibrated servo limits, whatever the command says (counted)."""
        out, clamped = self.servo_limits.clamp(msg.pulse_us)
        if clamped and self._clamp_log.due():
            self.get_logger().warning(f'servo/command pulses {list(msg.pulse_us)} us outside the calibrated '
                                      f'limits {list(self.servo_limits.limits)}: clamped to {list(out)} '
                                      f'({self.servo_limits.clamped} so far)')
        return out

    def _on_servo(self, msg: ServoCommand, gid: bytes | None = None) -> None:
        if not self._servo_from_cpg(gid):
            return
        try:
            pulses = self._clamp_pulses(msg)
        except (TypeError, ValueError) as exc:
            self.get_logger().error(f'servo/command refused: {exc}')
            return
        with self._lock:
            changed = self.supervisor.servo_command_in(bool(msg.armed), self._now_ns())
        if changed:
            self._send_heartbeat()
        try:
            cmd = proto.ServoCmd(sequence=int(msg.sequence) & 0xFFFFFFFF, armed=bool(msg.armed),
                                 pulse_us=pulses)
        except (IndexError, ValueError) as exc:
            self.get_logger().error(f'servo/command refused: {exc}')
            return
        if not self.link.send_message(cmd):
            return
        self.latency.command_sent(stamp_to_ns(msg.source_stamp), time.monotonic_ns(), cmd.armed)

    def _send_heartbeat(self) -> None:
        now = self._now_ns()
        with self._lock:
            arm = self.supervisor.host_armed(now)
        uptime_ms = self.supervisor.host_uptime_ms(now)
        self.link.send_message(proto.Heartbeat(sender=proto.SENDER_HOST, armed=arm, uptime_ms=uptime_ms,
                                               firmware_version=HOST_FIRMWARE))

    def heartbeat_age(self) -> float:
        """Seconds since the last board heartbeat; inf if none."""
        return self.supervisor.heartbeat_age(self._now_ns())

    def imu_age(self) -> float:
        """Seconds since the last valid IMU frame on this opening of the port; inf if none."""
        return self.supervisor.imu_age(self._now_ns())

    def _watch(self) -> None:
        with self._lock:
            w = self.supervisor.watch(self._now_ns())
            hb = self.supervisor.board_heartbeat
            port_open = self.supervisor.port_open
        if w.connection_changed:
            if w.connected:
                self.get_logger().info(f'board connected: protocol {hb.protocol_version}, '
                                       f'firmware {hb.firmware_version!r}')
            else:
                why = 'port closed' if not port_open else f'no heartbeat for {w.heartbeat_age_s:.2f} s'
                self.get_logger().warning(f'board lost: {why}')
        if w.imu_changed:
            if w.imu_missing:
                self.get_logger().warning(f'board connected but no valid IMU frame for '
                                          f'{w.imu_silent_s:.2f} s (imu_timeout {self.p["imu_timeout"]} s): '
                                          'arming refused')
            elif w.connected:
                self.get_logger().info('board IMU frames again')
        now = time.monotonic()
        if w.connection_changed or w.imu_changed or now - self._last_status >= self.p['status_period']:
            self._publish_status()

    def _publish_status(self) -> None:
        now = time.monotonic()
        st = self.link.decoder.stats if hasattr(self, 'link') else proto.DecoderStats()
        link = getattr(self, 'link', None)
        frames_rx = st.frames
        bytes_rx = link.bytes_rx if link else 0
        bytes_tx = link.bytes_tx if link else 0
        rates = self._rates.update(now, frames_rx, bytes_rx, bytes_tx, self.p['status_period'])
        self._last_status = now
        sup = self.supervisor
        msg = LinkStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.p['board_frame_id']
        msg.connected = sup.connected
        msg.port = self.p['port']
        msg.reconnects = link.reconnects if link else 0
        msg.frames_rx = frames_rx
        msg.frames_tx = link.frames_tx if link else 0
        msg.crc_errors = st.crc_errors
        msg.framing_errors = st.framing_errors
        msg.unknown_messages = st.unknown_messages
        msg.invalid_values = st.invalid_values
        msg.dropped_sequence = st.dropped_sequence
        msg.bytes_rx = bytes_rx
        msg.bytes_tx = bytes_tx
        msg.rx_frame_rate, msg.rx_byte_rate, msg.tx_byte_rate = rates
        msg.heartbeat_age = self.heartbeat_age()
        hb = sup.board_heartbeat
        if hb is not None:
            msg.protocol_version = hb.protocol_version
            msg.firmware_version = hb.firmware_version
            msg.board_armed = hb.armed
            msg.watchdog_tripped = hb.watchdog_tripped
        msg.imu_age = self.imu_age()
        msg.imu_missing = sup.imu_missing
        msg.text_suppressed = self._text.suppressed_total
        self.link_pub.publish(msg)

    def _publish_diagnostics(self) -> None:
        st = self.link.decoder.stats
        p50, p99, n = self.latency.percentiles()
        sup = self.supervisor
        s = DiagnosticStatus()
        s.name = 'board_bridge: link'
        s.hardware_id = self.p['port']
        level, s.message = sup.state(str(self.link.last_error))
        s.level = DIAGNOSTIC_LEVELS[level]
        values = {
            'connected': sup.connected, 'port_open': sup.port_open,
            'heartbeat_age_s': f'{self.heartbeat_age():.3f}', 'reconnects': self.link.reconnects,
            'imu_age_s': f'{self.imu_age():.3f}', 'imu_missing': sup.imu_missing,
            'text_suppressed': self._text.suppressed_total,
            'frames_rx': st.frames, 'frames_tx': self.link.frames_tx, 'tx_errors': self.link.tx_errors,
            'crc_errors': st.crc_errors, 'cobs_errors': st.cobs_errors, 'length_errors': st.length_errors,
            'oversize_errors': st.oversize_errors, 'unknown_id': st.unknown_id,
            'bad_version': st.bad_version, 'invalid_values': st.invalid_values,
            'dropped_sequence': st.dropped_sequence, 'bytes_rx': self.link.bytes_rx,
            'bytes_tx': self.link.bytes_tx,
            'clock_offset_s': f'{self.clock_map.offset_ns / 1e9:.6f}',
            'clock_drift_ppm': f'{self.clock_map.drift * 1e6:.2f}', 'clock_resets': self.clock_map.resets,
            'latency_samples': n, 'latency_p50_ms': f'{p50 * 1e3:.3f}', 'latency_p99_ms': f'{p99 * 1e3:.3f}',
        }
        if self.clock_gate is not None:
            values['clock_waits'] = self.clock_gate.waits
            values['clock_wait_timeouts'] = self.clock_gate.timeouts
        s.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [s]
        self.diag_pub.publish(arr)
        self.latency.flush()
        if st.invalid_values > self.invalid_logged:
            self.get_logger().warning(f'{st.invalid_values - self.invalid_logged} board frames with invalid '
                                      'values dropped (NaN/inf, beyond the sensor range, flag out of range)')
            self.invalid_logged = st.invalid_values
        suppressed = self._text.take_suppressed()
        if suppressed:
            self.get_logger().warning(
                'board TEXT rate limit (' + f'{self.p["text_rate"]:g}/s per severity): suppressed '
                + ', '.join(f'{n} {sev}' for sev, n in suppressed.items()))

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        """Stop the link thread and flush the latency log (idempotent; run_node calls it)."""
        if self._finished:
            return
        self._finished = self._closed = True
        self.link.stop()
        self.latency.close()
        p50, p99, n = self.latency.percentiles()
        if n:
            self.get_logger().info(f'IMU arrival -> SERVO_CMD sent: p50 {p50 * 1e3:.3f} ms, '
                                   f'p99 {p99 * 1e3:.3f} ms over {n} samples')

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def main(args=None):
    return run_node(BoardBridge, args)


if __name__ == '__main__':
    sys.exit(main())
