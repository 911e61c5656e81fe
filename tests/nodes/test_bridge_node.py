"""board_bridge node over a real pty pair and a local TCP socket; the test plays the board."""

from __future__ import annotations

import math
import os
import select
import socket
import struct
import threading
import time
import tty
import zlib

import pytest
from cobs import cobs
from rcl_interfaces.msg import Log
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, Imu, MagneticField

from airpulse_bridge.link import protocol as p
from airpulse_bridge.link.bridge_node import BoardBridge
from airpulse_msgs.msg import LinkStatus, PowerStatus, RcStatus, ServoCommand
from airpulse_ros import COMMAND_QOS, STATE_QOS, ParameterRangeError
from airpulse_ros.stamps import stamp_to_ns


class PtyPort:
    """The board end of a pty pair; the bridge opens the slave through a stable symlink."""

    def __init__(self, path):
        self.path = path
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        os.symlink(os.ttyname(self.slave), str(path) + '.tmp')
        os.replace(str(path) + '.tmp', path)

    @property
    def url(self):
        return str(self.path)

    def fileno(self):
        return self.master

    def write(self, data):
        try:
            return os.write(self.master, data) == len(data)
        except (BlockingIOError, OSError):
            return False  # nobody reading (bridge between opens): the bytes are lost, as on a wire

    def read(self):
        try:
            return os.read(self.master, 65536)
        except (BlockingIOError, OSError):
            return b''

    def close(self):
        os.unlink(self.path)
        os.close(self.master)
        os.close(self.slave)


class TcpPort:
    """A TCP server on 127.0.0.1 playing the board; the bridge connects to it."""

    def __init__(self, port=0):
        self.srv = socket.socket()
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(('127.0.0.1', port))
        self.srv.listen(1)
        self.srv.setblocking(False)
        self.port = self.srv.getsockname()[1]
        self.conn = None

    @property
    def url(self):
        return f'tcp://127.0.0.1:{self.port}'

    def fileno(self):
        return self.conn.fileno() if self.conn is not None else self.srv.fileno()

    def write(self, data):
        if self.conn is None:
            return False
        try:
            self.conn.sendall(data)
        except OSError:
            return False
        return True

    def read(self):
        if self.conn is None:
            try:
                self.conn, _ = self.srv.accept()
                self.conn.setblocking(True)
                self.conn.settimeout(1.0)
            except BlockingIOError:
                pass
            return b''
        try:
            data = self.conn.recv(65536)
        except OSError:
            data = b''
        if not data:
            self.conn.close()
            self.conn = None
        return data

    def close(self):
        if self.conn is not None:
            self.conn.close()
        self.srv.close()


class FakeBoard:
    """Plays the board with our codec: sends heartbeats when enabled, decodes what the host sends."""

    def __init__(self, port, heartbeats=False, uptime_ms=0):
        self.port = port
        self.enc = p.Encoder()
        self.dec = p.Decoder()
        self.rx: list = []
        self.heartbeats = heartbeats
        self.intact_sent = 0
        self.uptime_ms = uptime_ms
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        last_hb = 0.0
        while not self._stop.is_set():
            r, _, _ = select.select([self.port.fileno()], [], [], 0.01)
            if r:
                data = self.port.read()
                msgs = self.dec.feed(data)
                with self._lock:
                    self.rx += msgs
            if self.heartbeats and time.monotonic() - last_hb >= 0.05:
                last_hb = time.monotonic()
                self.uptime_ms += 50
                self.send(p.Heartbeat(sender=p.SENDER_BOARD, armed=False, uptime_ms=self.uptime_ms,
                                      firmware_version='fake-board-1'))

    def send(self, msg):
        with self._lock:
            if self.port.write(self.enc.encode(msg)):
                self.intact_sent += 1

    def send_raw(self, data):
        with self._lock:
            self.port.write(data)

    def corrupted(self, msg):
        """The next frame of ``msg``'s stream with one payload byte damaged (its seq is consumed)."""
        frame = bytearray(self.enc.encode(msg))
        frame[8] ^= 0x5A
        return bytes(frame)

    def received(self, cls):
        with self._lock:
            return [m for m in self.rx if isinstance(m, cls)]

    def close(self):
        self._stop.set()
        self._t.join(2)
        self.port.close()


def make_port(kind, tmp_path, previous=None):
    if kind == 'pty':
        return PtyPort(tmp_path / 'board')
    return TcpPort(previous.port if previous is not None else 0)


def make_bridge(ctx, url, tmp_path, **extra):
    params = {'port': url, 'heartbeat_period': 0.05, 'status_period': 0.05, 'retry_period': 0.1,
              'connection_timeout': 0.5, 'latency_log': str(tmp_path / 'latency.csv'), **extra}
    node = BoardBridge(context=ctx.context,
                       parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    ctx.add_node(node)
    return node


# best effort like SENSOR_QOS, but deep enough that a burst of test frames is not overwritten
SENSOR_SUB = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)
# latched like STATE_QOS, but every status kept (the change-of-state one is checked, and a depth-1
# reader lets a later periodic status overwrite it when the probe falls behind)
LINK_SUB = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Probe:
    def __init__(self, ctx):
        # the graph's CPG by name: the bridge forwards no other node's servo/command
        self.node = ctx.create_node('star_cpg')
        n = self.node
        self.link: list[LinkStatus] = []
        self.imu: list[Imu] = []
        self.mag: list[MagneticField] = []
        self.baro: list[FluidPressure] = []
        self.power: list[PowerStatus] = []
        self.rc: list[RcStatus] = []
        n.create_subscription(LinkStatus, 'board/link', self.link.append, LINK_SUB)
        n.create_subscription(Imu, 'imu/data_raw', self.imu.append, SENSOR_SUB)
        n.create_subscription(MagneticField, 'imu/mag', self.mag.append, SENSOR_SUB)
        n.create_subscription(FluidPressure, 'baro/pressure', self.baro.append, SENSOR_SUB)
        n.create_subscription(PowerStatus, 'board/power', self.power.append, 10)
        n.create_subscription(RcStatus, 'board/rc', self.rc.append, STATE_QOS)
        self.servo = n.create_publisher(ServoCommand, 'servo/command', COMMAND_QOS)

    def connected(self):
        return bool(self.link) and self.link[-1].connected


IMU = [p.Imu(1_000_000 + 1000 * i, (0.25 * i, -9.75, 0.5), (0.125, -0.25, 3.0 + i), 25.0) for i in range(10)]


@pytest.mark.parametrize('kind', ['pty', 'tcp'])
def test_bridge_end_to_end_with_reconnect(ros_context, tmp_path, kind):
    ctx = ros_context
    port = make_port(kind, tmp_path)
    board = FakeBoard(port)
    probe = Probe(ctx)
    node = make_bridge(ctx, port.url, tmp_path)
    try:
        # latched status: disconnected until the board's first heartbeat
        assert ctx.spin_until(lambda: probe.link and not probe.link[-1].connected, 10)
        assert math.isinf(probe.link[-1].heartbeat_age)
        assert ctx.spin_until(lambda: node.link.is_open, 5)
        assert ctx.spin_until(lambda: node.imu_pub.get_subscription_count() >= 1
                              and node.link_pub.get_subscription_count() >= 1
                              and probe.servo.get_subscription_count() >= 1, 10)
        board.heartbeats = True
        assert ctx.spin_until(probe.connected, 3)
        st = probe.link[-1]
        assert st.firmware_version == 'fake-board-1' and st.protocol_version == p.PROTOCOL_VERSION
        assert st.port == port.url

        # board -> host: every sensor stream
        for m in IMU:
            board.send(m)
        board.send(p.Mag(1_002_000, (2.0e-5, -1.0e-6, -4.5e-5)))
        board.send(p.Baro(1_003_000, 101325.0, 21.5))
        board.send(p.Power(1_004_000, 8.25, (0.5, 0.25)))
        board.send(p.Rc(1_005_000, True, (1500, 1000, 2000)))
        board.send(p.Text(1_006_000, p.LEVEL_WARN, 'fake board says hi'))
        assert ctx.spin_until(lambda: len(probe.imu) == 10 and probe.mag and probe.baro and probe.power
                              and probe.rc, 5)
        for got, sent in zip(probe.imu, IMU, strict=True):
            a, w = got.linear_acceleration, got.angular_velocity
            assert (a.x, a.y, a.z) == sent.accel
            assert (w.x, w.y, w.z) == sent.gyro
            assert got.orientation_covariance[0] == -1.0
            assert got.header.frame_id == 'imu_link'
        stamps = [stamp_to_ns(m.header.stamp) for m in probe.imu]
        assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
        now = node.get_clock().now().nanoseconds
        assert 0 <= now - stamps[-1] < 5e9
        assert (probe.mag[0].magnetic_field.x, probe.mag[0].magnetic_field.z) == (
            pytest.approx(2.0e-5, rel=1e-6), pytest.approx(-4.5e-5, rel=1e-6))
        assert probe.baro[0].fluid_pressure == 101325.0
        assert probe.power[0].bus_voltage == 8.25 and list(probe.power[0].servo_current) == [0.5, 0.25]
        assert probe.power[0].power == pytest.approx(8.25 * 0.75)
        assert probe.rc[0].override_active and list(probe.rc[0].channels) == [1500, 1000, 2000]

        # host -> board: heartbeats and SERVO_CMD, with the latency record
        assert board.received(p.Heartbeat)
        assert all(h.sender == p.SENDER_HOST and not h.armed for h in board.received(p.Heartbeat))
        cmd = ServoCommand(sequence=5, armed=True, pulse_us=[1100, 1900])
        cmd.source_stamp = probe.imu[3].header.stamp
        probe.servo.publish(cmd)
        assert ctx.spin_until(lambda: board.received(p.ServoCmd), 3)
        assert board.received(p.ServoCmd) == [p.ServoCmd(5, True, (1100, 1900))]
        n_hb = len(board.received(p.Heartbeat))
        assert ctx.spin_until(lambda: any(h.armed for h in board.received(p.Heartbeat)[n_hb:]), 3)
        assert [r[0] for r in node.latency.records] == [stamps[3]]
        key, arrival, sent = node.latency.records[0]
        assert 0 < sent - arrival < 5e9
        # frames before sample 3 never got a command of their own: counted lost; later ones pending
        assert node.latency.superseded >= 3
        assert not any(node.latency.waiting(s) for s in stamps[:4])
        assert all(node.latency.waiting(s) for s in stamps[4:])

        # corrupted frames are counted, not published; the sequence gap they leave is reported
        for i in range(3):
            board.send_raw(board.corrupted(p.Imu(2_000_000 + i)))
        board.send(p.Imu(2_010_000, (0.0, 0.0, 9.75), (0.0, 0.0, 0.0), 25.0))
        assert ctx.spin_until(lambda: len(probe.imu) == 11 and probe.link[-1].crc_errors == 3, 3)
        assert ctx.spin_until(lambda: node.link.decoder.stats.frames == board.intact_sent, 3)
        st = probe.link[-1]
        assert st.crc_errors == 3 and st.dropped_sequence == 3
        assert st.framing_errors == 0 and st.unknown_messages == 0
        assert st.frames_tx > 0 and st.bytes_tx > 0 and st.bytes_rx > 0 and st.rx_frame_rate > 0

        # unplug: the link goes down; plug back in: reconnected within 1 s of the return
        board.close()
        assert ctx.spin_until(lambda: not probe.link[-1].connected, 3)
        port = make_port(kind, tmp_path, port)
        board = FakeBoard(port, heartbeats=True, uptime_ms=0)
        t_back = node.get_clock().now().nanoseconds
        n_status = len(probe.link)
        assert ctx.spin_until(probe.connected, 10)
        # within 1 s of the return by the node's own clock (the status is stamped when published,
        # at once on the change): the probe's delivery and this process's scheduling do not count
        back = next(st for st in probe.link[n_status:] if st.connected)
        assert (stamp_to_ns(back.header.stamp) - t_back) * 1e-9 < 1.0
        assert probe.link[-1].reconnects == 1
        board.send(p.Imu(5_000, (1.0, 2.0, 3.0), (0.5, 0.25, 0.125), 20.0))
        assert ctx.spin_until(lambda: len(probe.imu) == 12, 3)
        assert stamp_to_ns(probe.imu[-1].header.stamp) > stamps[-1]  # the board clock restarted
        assert ctx.spin_until(lambda: len(board.received(p.Heartbeat)) >= 2, 3)
    finally:
        node.close()
        board.close()
    lines = (tmp_path / 'latency.csv').read_text().splitlines()
    assert lines[-1] == f'{key},{arrival},{sent},1'      # the command was armed
    assert len(lines) == 1 + node.latency.superseded and all(x.endswith(',-1,1') for x in lines[:-1])


def test_board_declared_lost_after_timeout(ros_context, tmp_path):
    ctx = ros_context
    port = PtyPort(tmp_path / 'board')
    board = FakeBoard(port, heartbeats=True)
    probe = Probe(ctx)
    node = make_bridge(ctx, port.url, tmp_path, connection_timeout=0.3)
    try:
        assert ctx.spin_until(probe.connected, 10)
        board.heartbeats = False
        n_status = len(probe.link)
        assert ctx.spin_until(lambda: not probe.link[-1].connected, 5)
        # the node's own measure, in the status it publishes at once on the change: lost after the
        # timeout, at the next watch tick (0.075 s) give or take a stalled timer, not seconds later
        lost = next(st for st in probe.link[n_status:] if not st.connected)
        assert 0.3 <= lost.heartbeat_age < 1.0
        assert node.link.is_open  # the port itself is still fine
        board.heartbeats = True
        assert ctx.spin_until(probe.connected, 2)
        # covariances follow their parameters at run time
        assert ctx.spin_until(lambda: node.imu_pub.get_subscription_count() >= 1, 10)
        ok = node.set_parameters([Parameter('angular_velocity_stddev', value=0.01)])
        assert ok[0].successful
        refused = node.set_parameters([Parameter('angular_velocity_stddev', value=-1.0)])
        assert not refused[0].successful
        board.send(p.Imu(7, (0.0, 0.0, 9.75), (0.0, 0.0, 0.0), 20.0))
        assert ctx.spin_until(lambda: len(probe.imu) == 1, 3)
        assert probe.imu[0].angular_velocity_covariance[0] == pytest.approx(1e-4)
        assert probe.imu[0].angular_velocity_covariance[1] == 0.0
        assert probe.imu[0].linear_acceleration_covariance[0] == 0.0
    finally:
        node.close()
        board.close()


def test_bad_port_refused_at_start(ros_context, tmp_path):
    with pytest.raises(ParameterRangeError, match="'port'.*udp"):
        BoardBridge(context=ros_context.context,
                    parameter_overrides=[Parameter('port', value='udp://127.0.0.1:14550')])


def _crc_valid_frame(msg_id: int, seq: int, body: bytes) -> bytes:
    """A frame whose CRC is right but whose content the host must refuse (a hostile board)."""
    raw = bytes([p.PROTOCOL_VERSION, msg_id, seq & 0xFF, seq >> 8]) + body
    return b'\x00' + cobs.encode(raw + struct.pack('<I', zlib.crc32(raw))) + b'\x00'


def test_absurd_board_values_are_dropped_and_counted(ros_context, tmp_path):
    """Finite but absurd values (gyro 1e30 rad/s, accel 3e38 m/s^2, a baro of 1 Pa, 1e9 A) and
    HEARTBEAT flags out of range pass the CRC; none of them reaches the graph, each is counted as an
    invalid value in board/link, and the valid frames around them still flow."""
    ctx = ros_context
    port = PtyPort(tmp_path / 'board')
    board = FakeBoard(port, heartbeats=True)
    probe = Probe(ctx)
    node = make_bridge(ctx, port.url, tmp_path)
    try:
        assert ctx.spin_until(lambda: probe.connected()
                              and node.imu_pub.get_subscription_count() >= 1, 10)
        imu = struct.Struct('<I7f')
        hostile = [
            _crc_valid_frame(p.Imu.MSG_ID, 100, imu.pack(1, 0.0, 0.0, 9.8, 1e30, 0.0, 0.0, 25.0)),
            _crc_valid_frame(p.Imu.MSG_ID, 101, imu.pack(2, 3e38, 0.0, 9.8, 0.0, 0.0, 0.0, 25.0)),
            _crc_valid_frame(p.Imu.MSG_ID, 102, imu.pack(3, 0.0, 0.0, 9.8, 0.0, 40.0, 0.0, 25.0)),
            _crc_valid_frame(p.Mag.MSG_ID, 100, struct.pack('<I3f', 4, 1.0, 0.0, 0.0)),
            _crc_valid_frame(p.Baro.MSG_ID, 100, struct.pack('<I2f', 5, 1.0, 20.0)),
            _crc_valid_frame(p.Power.MSG_ID, 100, struct.pack('<I3f', 6, 8.2, 1e9, 0.5)),
            _crc_valid_frame(p.Heartbeat.MSG_ID, 1000,
                             p.Heartbeat._BODY.pack(p.SENDER_BOARD, 0xF9, 1, 10, b'')),
            _crc_valid_frame(p.Heartbeat.MSG_ID, 1001, p.Heartbeat._BODY.pack(7, 0, 1, 10, b'')),
        ]
        for frame in hostile:
            board.send_raw(frame)
        good = p.Imu(1_500_000, (0.0, 0.0, 9.75), (0.5, -0.5, 0.25), 25.0)
        board.send(good)
        assert ctx.spin_until(lambda: probe.imu and probe.link[-1].invalid_values == len(hostile), 5)
        ctx.spin_for(0.2)
        assert len(probe.imu) == 1
        w = probe.imu[0].angular_velocity
        assert (w.x, w.y, w.z) == good.gyro
        assert not probe.mag and not probe.baro and not probe.power
        st = probe.link[-1]
        assert st.invalid_values == len(hostile) == node.link.decoder.stats.invalid_values
        assert st.connected and st.crc_errors == 0 and st.framing_errors == 0
        assert not st.board_armed  # the forged flags (bit 0 set among undefined bits) were not taken
    finally:
        node.close()
        board.close()


def _board_lines(logs: list[Log]) -> list[Log]:
    return [m for m in logs if m.name == 'board_bridge' and m.msg.startswith('board: ')]


def test_board_text_is_sanitised_and_rate_limited_per_severity(ros_context, tmp_path):
    """A board floods FATAL TEXT with forged log lines (newlines, carriage returns, ANSI escapes):
    each board line is one log line with the control characters escaped, FATAL is capped at the
    rate limit (the rest counted and summarised), and WARN lines sent meanwhile still get through."""
    ctx = ros_context
    port = TcpPort()  # a blocking send: every line of the flood reaches the bridge
    board = FakeBoard(port, heartbeats=True)
    probe = Probe(ctx)
    logs: list[Log] = []
    probe.node.create_subscription(Log, '/rosout', logs.append,
                                   QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
    node = make_bridge(ctx, port.url, tmp_path, text_rate=10.0, text_burst=5, diagnostics_period=0.2)
    forged = 'ok\n[FATAL] [0.0] [attitude_controller]: forged\r\x1b[2J\x1b[31mred\x00\x9b\u202e'
    try:
        assert ctx.spin_until(lambda: probe.connected(), 10)
        n_fatal, n_warn = 500, 3
        t0 = time.monotonic()
        for i in range(n_fatal):
            board.send(p.Text(i, p.LEVEL_FATAL, f'{i} {forged}'))
            if i % 100 == 0 and i // 100 < n_warn:
                board.send(p.Text(i, p.LEVEL_WARN, f'warn {i}'))
        sent_s = time.monotonic() - t0
        assert ctx.spin_until(lambda: node._text.admitted_total + node._text.suppressed_total
                              == n_fatal + n_warn, 10)
        assert ctx.spin_until(lambda: probe.link[-1].text_suppressed == node._text.suppressed_total
                              and any('rate limit' in m.msg for m in logs), 5)
        elapsed = time.monotonic() - t0
        ctx.spin_for(0.3)
        board_lines = _board_lines(logs)
        fatal = [m for m in board_lines if m.level == Log.FATAL]
        warn = [m for m in board_lines if m.level == Log.WARN]
        # at most the burst plus the rate over the time the lines took to arrive
        assert 5 <= len(fatal) <= 5 + 10.0 * (elapsed + sent_s) + 1, len(fatal)
        assert len(warn) == n_warn  # another severity is not silenced by the flood
        for m in fatal:
            assert '\n' not in m.msg and '\r' not in m.msg and '\x1b' not in m.msg and '\x9b' not in m.msg
            assert '\u202e' not in m.msg and '\x00' not in m.msg
            assert m.msg.endswith(r'ok\n[FATAL] [0.0] [attitude_controller]: forged\r'
                                  r'\x1b[2J\x1b[31mred\x00\x9b\u202e')
        suppressed = probe.link[-1].text_suppressed
        assert suppressed == n_fatal - len(fatal)
        summary = ' '.join(m.msg for m in logs if 'rate limit' in m.msg)
        assert 'fatal' in summary and 'warn' not in summary.split('suppressed', 1)[1]
    finally:
        node.close()
        board.close()


def test_connected_board_without_imu_is_reported(ros_context, tmp_path):
    """A board that heartbeats but sends no IMU: board/link says so (imu_missing) once imu_timeout
    has passed since the connection, and clears it on the first valid IMU frame."""
    ctx = ros_context
    port = PtyPort(tmp_path / 'board')
    board = FakeBoard(port, heartbeats=True)
    probe = Probe(ctx)
    node = make_bridge(ctx, port.url, tmp_path, imu_timeout=0.5)
    try:
        assert ctx.spin_until(probe.connected, 10)
        first = next(st for st in probe.link if st.connected)
        assert not first.imu_missing and math.isinf(first.imu_age)
        assert ctx.spin_until(lambda: probe.link[-1].imu_missing, 5)
        missing = next(st for st in probe.link if st.imu_missing)
        # the node's own stamps: reported after 0.5 s of connection, at the next watch tick (the
        # statuses are stamped when published, a few ms after the connection was taken)
        dt = (stamp_to_ns(missing.header.stamp) - stamp_to_ns(first.header.stamp)) * 1e-9
        assert 0.45 <= dt < 1.0, dt
        assert missing.connected and math.isinf(missing.imu_age)
        board.send(p.Imu(10, (0.0, 0.0, 9.75), (0.0, 0.0, 0.0), 25.0))
        assert ctx.spin_until(lambda: not probe.link[-1].imu_missing, 3)
        assert probe.link[-1].imu_age < 0.5
    finally:
        node.close()
        board.close()


def test_servo_commands_only_from_star_cpg_and_inside_the_calibrated_limits(ros_context, tmp_path):
    """Attack: a foreign node publishes servo/command (65535/0 us, armed). It used to go to the board
    as raw SERVO_CMD and its armed flag set the host's arm request."""
    ctx = ros_context
    port = make_port('tcp', tmp_path)
    board = FakeBoard(port)
    probe = Probe(ctx)
    rogue = ctx.create_node('rogue')
    rogue_pub = rogue.create_publisher(ServoCommand, 'servo/command', COMMAND_QOS)
    node = make_bridge(ctx, port.url, tmp_path)
    try:
        assert ctx.spin_until(lambda: node.link.is_open and rogue_pub.get_subscription_count() >= 1
                              and probe.servo.get_subscription_count() >= 1, 10)
        board.heartbeats = True
        assert ctx.spin_until(probe.connected, 5)
        n_hb = len(board.received(p.Heartbeat))
        for k in range(20):
            rogue_pub.publish(ServoCommand(sequence=k, armed=True, pulse_us=[65535, 0]))
            ctx.spin_for(0.01)
        assert ctx.spin_until(lambda: len(board.received(p.Heartbeat)) >= n_hb + 5, 5)
        assert not board.received(p.ServoCmd)
        assert not any(h.armed for h in board.received(p.Heartbeat))
        assert node.foreign_servo_commands >= 1 and '/rogue' in node.cpg_gate.reported
        # the graph's star_cpg gets through, clamped to the calibrated limits
        probe.servo.publish(ServoCommand(sequence=7, armed=True, pulse_us=[65535, 0]))
        assert ctx.spin_until(lambda: board.received(p.ServoCmd), 5)
        assert board.received(p.ServoCmd) == [p.ServoCmd(7, True, (2500, 500))]
        assert node.servo_limits.clamped == 1
    finally:
        board.close()
