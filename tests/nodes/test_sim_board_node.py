"""``sim_board`` as its own process, spoken to through the protocol codec like the host.

Real rclpy and DDS on an isolated domain (conftest ``ros_graph``); the board
link over loopback TCP and over a pty.
"""

from __future__ import annotations

import math
import os
import re
import socket
import time
import tty

import numpy as np
import pytest

from airpulse_bridge.link import protocol as proto
from airpulse_msgs.msg import SimGroundTruth
from airpulse_ros import SENSOR_QOS, stamp_to_ns

NEUTRAL = (1400, 1600)     # the default calibration (inverse of the CPG's)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


class HostLink:
    """The host side in the test: heartbeats at 5 Hz, SERVO_CMD at 100 Hz, decoding the board."""

    def __init__(self, send, recv):
        self._send, self._recv = send, recv
        self.enc = proto.Encoder()
        self.dec = proto.Decoder()
        self.msgs: list = []
        self.servo_on = True
        self.armed = True
        self.seq = 0
        self._next_hb = 0.0
        self._next_cmd = 0.0
        self.last_cmd_wall = None
        self.board_time_at_last_cmd = None      # newest IMU stamp when the last command left

    def pump(self) -> None:
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 0.2
            self._send(self.enc.encode(proto.Heartbeat(sender=proto.SENDER_HOST, armed=self.armed)))
        if self.servo_on and now >= self._next_cmd:
            self._next_cmd = now + 0.01
            y = -0.785 * math.sin(2 * math.pi * 3.25 * now)
            self.seq += 1
            pulses = (int(NEUTRAL[0] + 896 * y), int(NEUTRAL[1] - 896 * y))
            self._send(self.enc.encode(proto.ServoCmd(sequence=self.seq, armed=self.armed, pulse_us=pulses)))
            self.last_cmd_wall = now
            imu = self.of(proto.Imu)
            self.board_time_at_last_cmd = imu[-1].timestamp_us if imu else None
        data = self._recv()
        if data:
            self.msgs += self.dec.feed(data)

    def of(self, cls):
        return [m for m in self.msgs if isinstance(m, cls)]


def _tcp_host(port: int, deadline: float) -> tuple[HostLink, socket.socket]:
    while True:
        try:
            sock = socket.create_connection(('127.0.0.1', port), timeout=1.0)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)      # the process is still starting: poll its listening socket
    sock.setblocking(False)

    def recv():
        try:
            return sock.recv(65536)
        except BlockingIOError:
            return b''
    return HostLink(sock.sendall, recv), sock


def _rate(msgs, window_us=1_000_000):
    """Sample rate [Hz] from the mean stamp spacing over the last ``window_us`` of board time.

    (The board clock runs on while the simulator thread is held on a loaded machine, so a count per
    board-second would dip; the spacing between consecutive samples is the sensor's own.)
    """
    stamps = [m.timestamp_us for m in msgs]
    end = stamps[-1]
    recent = np.array([s for s in stamps if end - window_us < s <= end], dtype=float)
    d = np.diff(recent)
    d = d[d < 1.6 * np.median(d)]           # the held stretches are gaps, not sample spacing
    return 1e6 * len(d) / float(np.sum(d))


def test_tcp_streams_rates_arming_ground_truth_and_watchdog(ros_graph):
    g = ros_graph
    port = free_port()
    truth = g.collect('sim/ground_truth', SimGroundTruth, SENSOR_QOS)
    # a free-running board (this host commands at 100 Hz against a 200 Hz IMU, not one command per sample)
    proc = g.start('sim_board', '-p', f'listen:=tcp://127.0.0.1:{port}', '-p', 'imu_rate_hz:=200.0',
                   '-p', 'lockstep:=false')
    host, sock = _tcp_host(port, time.monotonic() + 20.0)
    try:
        assert g.spin_until(lambda: (host.pump(), len(host.of(proto.Imu)) > 450)[1], 15.0), g.output(proc)
        assert _rate(host.of(proto.Imu)) == pytest.approx(200, abs=3)
        assert _rate(host.of(proto.Mag)) == pytest.approx(50, abs=2)
        assert _rate(host.of(proto.Baro)) == pytest.approx(50, abs=2)
        assert _rate(host.of(proto.Power)) == pytest.approx(20, abs=2)
        hb = [m for m in host.of(proto.Heartbeat) if m.sender == proto.SENDER_BOARD]
        assert len(hb) >= 8 and hb[-1].armed and not hb[-1].watchdog_tripped
        assert host.dec.stats.rejected == 0
        assert g.spin_until(lambda: (host.pump(), len(truth) > 50)[1], 10.0)
        assert max(abs(m.wing_angle[0]) for m in truth[-30:]) > 0.4      # flapping as commanded
        # the host stops commanding the servos (heartbeats go on): the watchdog parks the wings
        host.servo_on = False
        last_board_t = host.board_time_at_last_cmd

        def tripped():
            host.pump()
            return any(t.level == proto.LEVEL_WARN and 'watchdog' in t.text for t in host.of(proto.Text))
        assert g.spin_until(tripped, 5.0)
        trip = next(t for t in host.of(proto.Text) if t.level == proto.LEVEL_WARN and 'watchdog' in t.text)
        assert 'parked' in trip.text
        # the board's own measure (its timers run on the simulated time): parked 100 ms after the last command
        age_ms = float(re.search(r'no SERVO_CMD for ([0-9.]+) ms', trip.text).group(1))
        assert 100.0 <= age_ms <= 100.0 + 2.0 + 10.0    # a plant step, the host's 10 ms command period
        # and on the board clock, which also runs while a loaded machine deschedules the simulator
        assert (trip.timestamp_us - last_board_t) * 1e-6 <= 0.1 + 0.2
        n = len(truth)
        assert g.spin_until(lambda: (host.pump(), len(truth) > n + 30)[1], 5.0)
        assert all(abs(m.wing_angle[0]) < 0.05 and abs(m.wing_angle[1]) < 0.05 for m in truth[-10:])
        assert g.spin_until(lambda: (host.pump(), host.of(proto.Heartbeat)[-1].watchdog_tripped)[1], 2.0)
        assert not host.of(proto.Heartbeat)[-1].armed
    finally:
        sock.close()
    assert g.stop(proc) in (0, -2), g.output(proc)


def test_pty_link_sim_clock_and_elrs_override(ros_graph, tmp_path):
    from rosgraph_msgs.msg import Clock

    g = ros_graph
    link = tmp_path / 'board'
    clock = g.collect('/clock', Clock)
    proc = g.start('sim_board', '-p', 'listen:=pty', '-p', f'pty_link:={link}', '-p', 'publish_clock:=true',
                   '-p', 'real_time_factor:=4.0', '-p', 'rc_override:=true')
    assert g.spin_until(link.is_symlink, 15.0), g.output(proc)
    fd = os.open(str(link), os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)

    def recv():
        try:
            return os.read(fd, 65536)
        except BlockingIOError:
            return b''
    host = HostLink(lambda b: os.write(fd, b), recv)
    try:
        assert g.spin_until(lambda: (host.pump(), len(host.of(proto.Imu)) > 300 and len(clock) > 50)[1],
                            15.0), g.output(proc)
        imu = host.of(proto.Imu)
        board_span = (imu[-1].timestamp_us - imu[0].timestamp_us) * 1e-6
        # judged in simulated time (how much faster than the wall clock is `airpulse bench plant`'s):
        # the IMU is sampled every 10 ms of board time (imu_rate_hz 100; frames the unread pty
        # buffer dropped leave longer steps), and /clock advances
        assert board_span > 2.0
        steps = np.diff([m.timestamp_us for m in imu])
        assert np.all(steps > 0) and np.median(steps) == 10_000 and np.mean(steps == 10_000) > 0.5
        ticks = [stamp_to_ns(c.clock) for c in clock]
        assert all(b >= a for a, b in zip(ticks, ticks[1:], strict=False)) and ticks[-1] > ticks[0]
        hb = [m for m in host.of(proto.Heartbeat) if m.sender == proto.SENDER_BOARD][-1]
        assert hb.rc_override and not hb.armed       # the pilot has control: SERVO_CMD ignored
        assert host.of(proto.Rc)[-1].override_active
        # the pilot hands back at run time (ros2 param set sim_board rc_override false)
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters
        cli = g.node.create_client(SetParameters, '/sim_board/set_parameters')
        assert cli.wait_for_service(timeout_sec=10.0)
        fut = cli.call_async(SetParameters.Request(parameters=[Parameter(
            name='rc_override', value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=False))]))
        assert g.spin_until(fut.done, 10.0) and fut.result().results[0].successful

        def handed_back():
            host.pump()
            hbs = [m for m in host.of(proto.Heartbeat) if m.sender == proto.SENDER_BOARD]
            return not hbs[-1].rc_override and hbs[-1].armed
        assert g.spin_until(handed_back, 5.0)
        assert not host.of(proto.Rc)[-1].override_active
    finally:
        os.close(fd)
    g.stop(proc)
    assert not link.exists()                         # the symlink is removed on shutdown


def test_bad_parameters_stop_the_node_naming_them(ros_graph):
    g = ros_graph
    bad = g.start('sim_board', '-p', 'imu_rate_hz:=5000.0')
    assert bad.wait(timeout=20) == 2
    assert 'imu_rate_hz' in g.output(bad) and '1000' in g.output(bad)
    remote = g.start('sim_board', '-p', 'listen:=tcp://0.0.0.0:5760')
    assert remote.wait(timeout=20) == 2
    assert 'loopback' in g.output(remote)


def test_a_resume_asked_just_before_the_pause_ends_that_pause(ros_graph):
    """The director arms at the board's pause and unpauses as soon as it sees it; its request may
    arrive before the board's loop has paused. The board pauses there (the arming sample stays the
    same) and resumes at once, instead of waiting for ever."""
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger

    g = ros_graph
    port = free_port()
    clock = g.collect('/clock', Clock)
    proc = g.start('sim_board', '-p', f'listen:=tcp://127.0.0.1:{port}', '-p', 'publish_clock:=true',
                   '-p', 'start_paused:=true', '-p', 'pause_at_s:=0.5', '-p', 'real_time_factor:=0.25')
    host, sock = _tcp_host(port, time.monotonic() + 20.0)
    cli = g.node.create_client(Trigger, '/sim/unpause')

    def unpause() -> Trigger.Response:
        assert cli.wait_for_service(timeout_sec=10.0)
        while True:          # refused until the board has taken this host's connection
            fut = cli.call_async(Trigger.Request())
            assert g.spin_until(lambda f=fut: (host.pump(), f.done())[1], 10.0)
            if fut.result().success:
                return fut.result()
            assert 'no host' in fut.result().message

    def sim_time() -> float:
        host.pump()
        return stamp_to_ns(clock[-1].clock) * 1e-9 if clock else -1.0
    try:
        unpause()
        assert g.spin_until(lambda: sim_time() > 0.05, 10.0), g.output(proc)
        assert sim_time() < 0.45         # a quarter of real time: the pause at 0.5 s is ahead
        assert unpause().message == 'running'
        assert g.spin_until(lambda: sim_time() > 0.7, 15.0), g.output(proc)
    finally:
        sock.close()
    assert g.stop(proc) in (0, -2)
    out = g.output(proc)
    assert 'paused at 0.500 s' in out and 'running from 0.500 s' in out, out[-2000:]


def test_start_waits_for_the_named_clock_subscriptions(ros_graph):
    """The first sim/unpause is refused, naming them, until every node of ``start_clock_nodes`` has a
    /clock subscription that sim_board itself sees: a node the director had seen subscribe, but whose
    subscription this publisher had not matched yet, stood at time 0 through the first samples."""
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger

    g = ros_graph
    port = free_port()
    proc = g.start('sim_board', '-p', f'listen:=tcp://127.0.0.1:{port}', '-p', 'publish_clock:=true',
                   '-p', 'start_paused:=true', '-p', 'start_clock_nodes:=late_clock_node, test_probe')
    host, sock = _tcp_host(port, time.monotonic() + 20.0)
    cli = g.node.create_client(Trigger, '/sim/unpause')
    assert cli.wait_for_service(timeout_sec=10.0)

    def ask() -> Trigger.Response:
        fut = cli.call_async(Trigger.Request())
        assert g.spin_until(lambda: (host.pump(), fut.done())[1], 10.0)
        return fut.result()
    try:
        assert g.spin_until(lambda: 'no host' not in ask().message, 10.0)
        reply = ask()
        assert not reply.success and reply.message.endswith('of late_clock_node, test_probe'), reply.message
        g.node.create_subscription(Clock, '/clock', lambda _m: None, 1)
        assert g.spin_until(lambda: ask().message.endswith('of late_clock_node'), 10.0), ask().message
        late = g.create_node('late_clock_node')
        late.create_subscription(Clock, '/clock', lambda _m: None, 1)
        assert g.spin_until(lambda: ask().success, 10.0), g.output(proc)
    finally:
        sock.close()
    assert g.stop(proc) in (0, -2)


def test_a_host_yet_to_answer_its_first_sample_is_waited_for(ros_graph):
    """Lockstep kept from the start: a host that has not answered the first sample is starting, not
    gone (on a loaded machine the first pass through every node took over 250 ms, and a released
    lockstep, the physics running free, cost the flight its consecutive fresh estimates). The
    physics goes one IMU period on per lockstep timeout (an answer lost while the graph formed must
    not stall it for ever), never free. Once the host has answered, a silence releases it as before."""
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger

    g = ros_graph
    port = free_port()
    clock = g.collect('/clock', Clock)
    proc = g.start('sim_board', '-p', f'listen:=tcp://127.0.0.1:{port}', '-p', 'publish_clock:=true',
                   '-p', 'start_paused:=true', '-p', 'real_time_factor:=0.0',
                   '-p', 'lockstep_timeout_ms:=100.0')
    host, sock = _tcp_host(port, time.monotonic() + 20.0)
    host.servo_on = False
    cli = g.node.create_client(Trigger, '/sim/unpause')
    assert cli.wait_for_service(timeout_sec=10.0)

    def sim_time() -> float:
        host.pump()
        return stamp_to_ns(clock[-1].clock) * 1e-9 if clock else -1.0

    def unpaused() -> bool:
        fut = cli.call_async(Trigger.Request())
        assert g.spin_until(lambda: (host.pump(), fut.done())[1], 10.0)
        return fut.result().success
    try:
        assert g.spin_until(unpaused, 10.0)
        assert g.spin_until(lambda: sim_time() > 0.0, 10.0), g.output(proc)
        silent_from = time.monotonic()
        silent_until = silent_from + 1.0               # ten lockstep timeouts without an answer
        g.spin_until(lambda: (sim_time(), time.monotonic() > silent_until)[1], 5.0)
        held = sim_time()
        # one period per 100 ms timeout at most (running free at real time would be 1 s on)
        assert 0.01 <= held <= 0.01 * (1 + (time.monotonic() - silent_from) / 0.1) + 1e-6, held
        assert held < 0.2, held
        assert 'lockstep released' not in g.output(proc)
        host.servo_on = True
        assert g.spin_until(lambda: sim_time() > 0.3, 15.0), g.output(proc)
        host.servo_on = False                          # answered before: a silence now releases
        assert g.spin_until(lambda: (sim_time(), 'lockstep released' in g.output(proc))[1], 15.0)
    finally:
        sock.close()
    assert g.stop(proc) in (0, -2)
