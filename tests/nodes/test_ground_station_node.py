"""ground_station: a Foxglove WebSocket client on 127.0.0.1 sees the graph's topics.

Real rclpy/DDS: the node runs as its own process (as ``ros2 run`` would) on an
isolated domain; the test process publishes on the same domain and talks the
Foxglove WebSocket protocol v1 with the ``websockets`` package, once under each
subprotocol name (``foxglove.websocket.v1``: Foxglove Studio, ``@foxglove/ws-protocol``,
older Lichtblick; ``foxglove.sdk.v1``: the Foxglove app, newer Lichtblick): it must
receive ServerInfo (time capability, ROS_DISTRO), channel advertisements (encoding
cdr, schema encoding ros2msg, the full definition) for the graph's topics, time
messages, and the published messages (CDR bytes, decoded back here) after
subscribing.
"""

from __future__ import annotations

import json
import math
import socket
import struct
import subprocess
import time

import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu
from websockets.sync.client import connect

from airpulse_msgs.msg import AttitudeEstimate, ControllerStatus, LinkStatus, Modulation, PowerStatus
from airpulse_ros import SENSOR_QOS, STATE_QOS

# The Foxglove WebSocket protocol v1 (ws-protocol spec) under its two subprotocol names.
SUBPROTOCOLS = ['foxglove.websocket.v1', 'foxglove.sdk.v1']


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def wait_listening(port: int, proc, timeout: float = 20.0) -> None:
    """Block until the server accepts TCP on 127.0.0.1:port (bounded; fails fast if the node died)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f'ground_station exited with {proc.returncode}')
        with socket.socket() as s:
            s.settimeout(0.5)
            try:
                s.connect(('127.0.0.1', port))
                return
            except OSError:
                pass
        try:   # back-off between attempts that also notices the node dying
            proc.wait(timeout=min(0.1, max(0.01, deadline - time.monotonic())))
        except subprocess.TimeoutExpired:
            pass
    pytest.fail(f'no WebSocket server on 127.0.0.1:{port} after {timeout} s')


class Pump:
    """Interleave WebSocket receives with spinning the probe node and publishing."""

    def __init__(self, g, ws, publish):
        self.g, self.ws, self.publish = g, ws, publish
        self.channels: dict[str, dict] = {}
        self.binary: list[bytes] = []
        self.times: list[int] = []
        self.server_info = None
        self.other: list[dict] = []
        self._next_pub = 0.0

    def step(self):
        now = time.monotonic()
        if now >= self._next_pub:
            self.publish()
            self._next_pub = now + 0.05
        self.g.executor.spin_once(timeout_sec=0.0)
        try:
            frame = self.ws.recv(timeout=0.02)
        except TimeoutError:
            return
        if isinstance(frame, bytes):
            if frame[0] == 0x02:   # Time: opcode, u64 ns
                self.times.append(struct.unpack_from('<Q', frame, 1)[0])
            else:
                self.binary.append(frame)
            return
        msg = json.loads(frame)
        if msg.get('op') == 'serverInfo':
            self.server_info = msg
        elif msg.get('op') == 'advertise':
            for ch in msg['channels']:
                self.channels[ch['topic']] = ch
        else:
            self.other.append(msg)
        if msg.get('op') == 'unadvertise':
            for cid in msg['channelIds']:
                for topic in [t for t, c in self.channels.items() if c['id'] == cid]:
                    del self.channels[topic]

    def until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.step()
        return bool(predicate())


@pytest.mark.parametrize('subprotocol', SUBPROTOCOLS)
def test_advertises_graph_topics_and_relays_messages(ros_graph, subprotocol):
    g = ros_graph
    port = free_port()
    proc = g.start('ground_station', '-p', f'port:={port}', '-p', 'discovery_period:=0.2',
                   '-p', 'status_period:=0.2')

    imu_pub = g.node.create_publisher(Imu, 'imu/data_raw', SENSOR_QOS)
    link_pub = g.node.create_publisher(LinkStatus, 'board/link', STATE_QOS)
    power_pub = g.node.create_publisher(PowerStatus, 'board/power', 10)
    att_pub = g.node.create_publisher(AttitudeEstimate, 'attitude', 10)
    ctl_pub = g.node.create_publisher(ControllerStatus, 'control/status', 10)
    mod_pub = g.node.create_publisher(Modulation, 'control/modulation', 10)
    seq = [0]

    def publish():
        seq[0] += 1
        imu = Imu()
        imu.header.frame_id = 'base_link'
        imu.header.stamp.sec = seq[0]
        imu.linear_acceleration.z = 9.80665
        imu.angular_velocity.y = 0.25
        imu_pub.publish(imu)
        power = PowerStatus(bus_voltage=8.2, servo_current=[0.36, 0.35], power=8.2 * 0.71)
        power_pub.publish(power)
        att_pub.publish(AttitudeEstimate(roll=0.0, pitch=math.radians(-20.0), yaw=math.radians(90.0)))
        ctl_pub.publish(ControllerStatus(armed=True, pitch_reference=math.radians(-34.0),
                                         pitch_feedback=math.radians(-30.0)))
        mod_pub.publish(Modulation(channel=Modulation.CHANNEL_OFFSET, delta_s=math.radians(3.0)))

    link = LinkStatus(connected=True, port='pty:///dev/pts/9', frames_rx=1234, crc_errors=3,
                      rx_frame_rate=321.0)
    link_pub.publish(link)   # latched: published once, before the relay subscribes

    wait_listening(port, proc)
    with connect(f'ws://127.0.0.1:{port}', subprotocols=[subprotocol], open_timeout=5.0) as ws:
        assert ws.subprotocol == subprotocol
        pump = Pump(g, ws, publish)
        wanted = {'/imu/data_raw', '/board/link', '/board/power'}
        assert pump.until(lambda: wanted <= set(pump.channels), 20.0), (
            f'advertised {sorted(pump.channels)}\n{g.output(proc)}')
        assert pump.server_info is not None and pump.server_info['name']
        assert 'time' in pump.server_info['capabilities']
        assert pump.server_info['metadata']['ROS_DISTRO'] == 'kilted'
        # time messages: the node clock (wall time here: no use_sim_time), advancing
        assert pump.until(lambda: len(pump.times) >= 3, 10.0), pump.times
        assert pump.times == sorted(pump.times) and pump.times[-1] > pump.times[0]
        assert abs(pump.times[-1] - time.time_ns()) < 5 * 10**9

        types = {'/imu/data_raw': 'sensor_msgs/msg/Imu', '/board/link': 'airpulse_msgs/msg/LinkStatus',
                 '/board/power': 'airpulse_msgs/msg/PowerStatus'}
        for topic, type_name in types.items():
            ch = pump.channels[topic]
            assert ch['encoding'] == 'cdr'
            assert ch['schemaEncoding'] == 'ros2msg'
            assert ch['schemaName'] == type_name
        # the full concatenated definition: the type's fields and its dependencies
        imu_schema = pump.channels['/imu/data_raw']['schema']
        assert 'geometry_msgs/Vector3 angular_velocity' in imu_schema
        assert 'MSG: std_msgs/Header' in imu_schema and '=' * 80 in imu_schema
        assert 'float64 rx_frame_rate' in pump.channels['/board/link']['schema']

        # subscribe: binary MessageData frames (opcode 1, subscription id, u64 log time, CDR payload)
        sub_ids = {1: '/imu/data_raw', 2: '/board/link', 3: '/board/power'}

        def subscribe(ids):
            ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                {'id': sid, 'channelId': pump.channels[sub_ids[sid]]['id']} for sid in ids]}))

        # the latched board/link message reached the relay before this client subscribes: the
        # server must replay it to the new subscriber (as DDS does for a late ROS subscriber)
        assert pump.until(lambda: 'link up' in g.output(proc), 10.0), g.output(proc)[-2000:]
        subscribe(sub_ids)
        got: dict[str, list] = {t: [] for t in sub_ids.values()}
        classes = {'/imu/data_raw': Imu, '/board/link': LinkStatus, '/board/power': PowerStatus}

        def decode_new():
            assert not [m for m in pump.other if m.get('op') == 'status'], pump.other
            while pump.binary:
                frame = pump.binary.pop(0)
                assert frame[0] == 0x01
                sid, log_time = struct.unpack_from('<IQ', frame, 1)
                topic = sub_ids[sid]
                assert log_time > 1_600_000_000 * 10**9   # wall-clock ns
                got[topic].append(deserialize_message(frame[13:], classes[topic]))
            return all(len(v) >= 3 for t, v in got.items() if t != '/board/link') and got['/board/link']

        assert pump.until(decode_new, 20.0), ({t: len(v) for t, v in got.items()}, g.output(proc)[-3000:])
        imu = got['/imu/data_raw'][-1]
        assert imu.header.frame_id == 'base_link'
        assert imu.linear_acceleration.z == pytest.approx(9.80665)
        assert imu.angular_velocity.y == pytest.approx(0.25)
        stamps = [m.header.stamp.sec for m in got['/imu/data_raw']]
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
        latched = got['/board/link'][0]
        assert (latched.port, latched.frames_rx, latched.crc_errors) == ('pty:///dev/pts/9', 1234, 3)
        assert list(got['/board/power'][-1].servo_current) == pytest.approx([0.36, 0.35])

        # a topic that appears later is picked up by the periodic graph scan
        late_pub = g.node.create_publisher(PowerStatus, 'late/topic', 10)
        assert pump.until(lambda: '/late/topic' in pump.channels, 10.0), sorted(pump.channels)
        g.node.destroy_publisher(late_pub)

    # the terminal status line (not a terminal here: plain printed lines) shows link rate and errors
    def status_shown():
        out = g.output(proc)
        return all(text in out for text in (
            'link up   321 fr/s err 3 (crc 3', 'att r/p/y   +0.0  -20.0  +90.0 deg',
            'pitch ref/slow  -34.0  -30.0 deg', 'mod offset d_s   +3.0',
            'power  5.82 W (8.2 V, L 0.36 R 0.35 A)'))

    assert g.spin_until(status_shown, 10.0), g.output(proc)[-2000:]
    assert g.stop(proc) == 0, g.output(proc)[-2000:]


def test_bad_port_is_refused_at_start(ros_graph):
    proc = ros_graph.start('ground_station', '-p', 'port:=70000')
    assert proc.wait(timeout=20) == 2
    out = ros_graph.output(proc)
    assert "'port'" in out and '70000' in out and '65535' in out, out


def test_in_process_on_any_free_port(ros_context):
    """Composed use (as `airpulse sim --composed` builds it): context= and parameter overrides;
    port 0 takes any free port, and the status line shows every field, empty before data."""
    from rclpy.parameter import Parameter

    from airpulse_bringup.ground.ground_station_node import GroundStationNode

    node = GroundStationNode(context=ros_context.context,
                             parameter_overrides=[Parameter('port', value=0),
                                                  Parameter('status_line', value=False)])
    try:
        assert 0 < node.port < 65536
        with socket.socket() as s:   # the server listens on loopback at that port
            s.settimeout(2.0)
            s.connect(('127.0.0.1', node.port))
        text = node.status_text().plain
        labels = ('link --', 'att r/p/y --', 'pitch ref/slow --', 'mod --', 'power --', f'ws :{node.port}')
        for label in labels:
            assert label in text, text
    finally:
        node.close()
        node.destroy_node()


def test_taken_port_falls_back_to_a_free_one(ros_context):
    """Two live views on one machine: the second finds its port taken, serves on a free one, says so."""
    from rclpy.parameter import Parameter

    from airpulse_bringup.ground.ground_station_node import GroundStationNode

    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen(1)
        busy = taken.getsockname()[1]
        node = GroundStationNode(context=ros_context.context,
                                 parameter_overrides=[Parameter('port', value=busy),
                                                      Parameter('status_line', value=False)])
        try:
            assert node.port != busy and 0 < node.port < 65536
            assert node.url == f'ws://127.0.0.1:{node.port}'
            with connect(node.url, subprotocols=['foxglove.sdk.v1'], open_timeout=5.0) as ws:
                assert json.loads(ws.recv(timeout=5.0))['op'] == 'serverInfo'
        finally:
            node.close()
            node.destroy_node()


def test_subscribes_in_ros_only_while_a_client_watches(ros_graph):
    """An unwatched live view costs the graph nothing: a topic is advertised to clients, but
    subscribed in ROS only from a client's subscribe to its unsubscribe (as foxglove_bridge does)."""
    g = ros_graph
    port = free_port()
    proc = g.start('ground_station', '-p', f'port:={port}', '-p', 'discovery_period:=0.2',
                   '-p', 'status_line:=false')
    imu_pub = g.node.create_publisher(Imu, 'imu/data_raw', SENSOR_QOS)
    wait_listening(port, proc)
    with connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'], open_timeout=5.0) as ws:
        pump = Pump(g, ws, lambda: imu_pub.publish(Imu()))
        assert pump.until(lambda: '/imu/data_raw' in pump.channels, 20.0), g.output(proc)
        assert g.node.count_subscribers('imu/data_raw') == 0
        cid = pump.channels['/imu/data_raw']['id']
        ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [{'id': 5, 'channelId': cid}]}))
        assert pump.until(lambda: len(pump.binary) >= 3, 10.0), g.output(proc)[-2000:]
        assert g.node.count_subscribers('imu/data_raw') == 1
        ws.send(json.dumps({'op': 'unsubscribe', 'subscriptionIds': [5]}))
        assert pump.until(lambda: g.node.count_subscribers('imu/data_raw') == 0, 10.0)
    assert g.stop(proc) == 0, g.output(proc)[-2000:]
