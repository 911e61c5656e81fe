"""The live view's WebSocket server (ROS-free core of ground_station), with a real ``websockets`` client.

Both subprotocol names of the Foxglove WebSocket protocol v1 are accepted on one port, anything else
is refused with HTTP 400; ServerInfo carries the metadata and the time capability; queued messages
reach a subscriber in order (and nobody else), a latched channel replays its last message to each
new subscriber, time messages are binary opcode 2; a taken port falls back to a free one.
"""

from __future__ import annotations

import json
import socket
import struct
import time

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from airpulse_bringup.ground.live_server import SUBPROTOCOLS, LiveServer, port_for_new_server


@pytest.fixture
def server():
    s = LiveServer('test server', port=0, metadata={'ROS_DISTRO': 'kilted'})
    yield s
    s.close()


def _json(ws) -> dict:
    frame = ws.recv(timeout=5.0)
    assert isinstance(frame, str), frame
    return json.loads(frame)


def _wait(predicate, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.005)   # polling a flag set by the server thread, bounded
    return predicate()


@pytest.mark.parametrize('subprotocol', SUBPROTOCOLS)
def test_each_subprotocol_name_relays_messages_and_time(server, subprotocol):
    cid = server.add_channel('/imu/data', 'cdr', 'sensor_msgs/msg/Imu', 'std_msgs/Header header', 'ros2msg')
    other = server.add_channel('/other', 'cdr', 'std_msgs/msg/Empty', '', 'ros2msg')
    with connect(server.url, subprotocols=[subprotocol], open_timeout=5.0) as ws:
        assert ws.subprotocol == subprotocol
        info = _json(ws)
        assert info['op'] == 'serverInfo' and info['capabilities'] == ['time']
        assert info['metadata'] == {'ROS_DISTRO': 'kilted'}
        adv = _json(ws)
        assert adv['op'] == 'advertise'
        assert {c['topic']: c['id'] for c in adv['channels']} == {'/imu/data': cid, '/other': other}
        imu = next(c for c in adv['channels'] if c['id'] == cid)
        assert (imu['encoding'], imu['schemaEncoding'], imu['schemaName']) == (
            'cdr', 'ros2msg', 'sensor_msgs/msg/Imu')
        ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [{'id': 9, 'channelId': cid}]}))
        assert _wait(lambda: server.subscribed(cid)) and not server.subscribed(other)
        for i in range(500):
            server.send(other, i, b'not subscribed')
            server.send(cid, 1000 + i, struct.pack('<I', i))
        server.broadcast_time(123_456_789)
        got, times = [], []
        while len(got) < 500 or not times:
            frame = ws.recv(timeout=5.0)
            if frame[0] == 0x02:
                times.append(struct.unpack('<BQ', frame)[1])
                continue
            op, sid, log_time = struct.unpack_from('<BIQ', frame)
            assert (op, sid) == (0x01, 9)
            got.append((log_time, struct.unpack_from('<I', frame, 13)[0]))
        assert got == [(1000 + i, i) for i in range(500)]
        assert times == [123_456_789]
        assert server.dropped == 0
    assert _wait(lambda: not server.subscribed(cid))


def test_other_subprotocols_are_refused(server):
    for offered in (['foxglove.websocket.v2'], ['bogus']):
        with pytest.raises(InvalidStatus) as err:
            connect(server.url, subprotocols=offered, open_timeout=5.0)
        assert err.value.response.status_code == 400


def test_latched_channel_replays_to_each_new_subscriber(server):
    cid = server.add_channel('/board/link', 'cdr', 'airpulse_msgs/msg/LinkStatus', '', 'ros2msg')
    server.set_latched(cid, lambda: (42, b'last state'))
    for n, subprotocol in enumerate(SUBPROTOCOLS):
        with connect(server.url, subprotocols=[subprotocol], open_timeout=5.0) as ws:
            _json(ws), _json(ws)
            ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [{'id': n, 'channelId': cid}]}))
            frame = ws.recv(timeout=5.0)
            assert struct.unpack_from('<BIQ', frame) == (0x01, n, 42) and frame[13:] == b'last state'


def test_taken_port_falls_back(server):
    second = LiveServer('second', port=server.port)
    try:
        assert second.port != server.port
        with connect(second.url, subprotocols=['foxglove.websocket.v1'], open_timeout=5.0) as ws:
            assert _json(ws)['name'] == 'second'
    finally:
        second.close()
    assert port_for_new_server(preferred=server.port) != server.port
    with pytest.raises(OSError):
        LiveServer('no fallback', port=server.port, fallback=False)


def test_close_frees_the_port():
    s = LiveServer('closing', port=0)
    port = s.port
    s.close()
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind(('127.0.0.1', port))
