"""The ecosystem's own tools open our bags and live view without a loss.

A real `airpulse sim` flight (publishers join after the recorder subscribed,
the live view on by default) is recorded, then:

- the bag is read whole by rosbags' ``AnyReader`` and by ``mcap_ros2``: every
  topic, every message, counts equal to metadata.yaml, ``/rosout``,
  ``/parameter_events`` and ``/diagnostics`` included; the MCAP metadata
  record ``rosbag2`` decodes as rosbag2 decodes it and equals metadata.yaml;
- during the flight a ``websockets`` client under each subprotocol name
  (``foxglove.websocket.v1``, then ``foxglove.sdk.v1``) reads the advertised
  channels, subscribes to ``imu/data`` and ``attitude``, decodes the messages
  with the advertised schema (mcap_ros2's decoder), receives time messages that
  advance with the graph, and counts the rate the recorder counts in the same
  window (within 10 %);
- a SIGKILLed recorder's bag, after ``airpulse bag repair``, reads whole too.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import time
from contextlib import ExitStack
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from websockets.sync.client import connect

from tests.graph.test_flight import AIRPULSE, FLYING, Run
from tests.tools.test_bag import _data_section_crc, _rosbag2_record

pytestmark = pytest.mark.graph
ALWAYS = ('/rosout', '/parameter_events', '/diagnostics')


def _metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def _counts(meta: dict) -> dict[str, int]:
    return {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}


def assert_read_whole(bag: Path) -> dict[str, list[int]]:
    """rosbags and mcap_ros2 decode every message of every topic metadata.yaml counts; the rosbag2
    record of each file equals metadata.yaml. Returns the log times per topic."""
    meta = _metadata(bag)
    counts = _counts(meta)
    assert set(ALWAYS) <= set(counts), sorted(counts)
    assert counts['/rosout'] > 0 and counts['/diagnostics'] > 0, counts

    by_rosbags: dict[str, int] = dict.fromkeys(counts, 0)
    with AnyReader([bag]) as reader:
        assert {c.topic for c in reader.connections} == set(counts)
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            by_rosbags[conn.topic] += 1
    assert by_rosbags == counts

    by_mcap_ros2: dict[str, int] = dict.fromkeys(counts, 0)
    log_times: dict[str, list[int]] = {t: [] for t in counts}
    for rel in meta['relative_file_paths']:
        with open(bag / rel, 'rb') as f:
            for _, channel, message, decoded in make_reader(
                    f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                assert decoded is not None
                by_mcap_ros2[channel.topic] += 1
                log_times[channel.topic].append(message.log_time)
    assert by_mcap_ros2 == counts
    last = bag / meta['relative_file_paths'][-1]
    assert _rosbag2_record(last) == meta
    stored, computed = _data_section_crc(last)
    assert stored == computed != 0
    return log_times


class LiveClient:
    """A Foxglove WebSocket client (the protocol v1 spec, with ``websockets``) on one subprotocol."""

    def __init__(self, ws):
        self.ws = ws
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}
        self.times: list[int] = []
        self.messages: dict[int, list[tuple[int, bytes]]] = {}
        self.statuses: list[dict] = []

    def pump(self, timeout: float = 0.05) -> None:
        try:
            frame = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg['op'] == 'serverInfo':
                self.server_info = msg
            elif msg['op'] == 'advertise':
                self.channels.update({c['topic']: c for c in msg['channels']})
            elif msg['op'] == 'status':
                self.statuses.append(msg)
        elif frame[0] == 0x01:   # MessageData: subscription id, log time, payload
            sid, log_time = struct.unpack_from('<IQ', frame, 1)
            self.messages.setdefault(sid, []).append((log_time, frame[13:]))
        elif frame[0] == 0x02:   # Time
            self.times.append(struct.unpack_from('<Q', frame, 1)[0])


def watch(url: str, subprotocols: list[str], topics: list[str], seconds: float) -> dict[str, dict]:
    """One client per subprotocol name, side by side: each subscribes to ``topics`` and keeps about
    ``seconds`` of messages, decoded with the advertised schemas; plus the time messages it got."""
    with ExitStack() as stack:
        clients = {}
        for name in subprotocols:
            ws = stack.enter_context(connect(url, subprotocols=[name], open_timeout=10.0, max_size=None))
            assert ws.subprotocol == name
            clients[name] = LiveClient(ws)

        def pump_all(predicate, timeout: float) -> bool:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and not predicate():
                for c in clients.values():
                    c.pump(timeout=0.01)
            return predicate()

        def advertised(c):
            return c.server_info is not None and set(topics) <= set(c.channels)

        assert pump_all(lambda: all(advertised(c) for c in clients.values()), 30.0), (
            {n: sorted(c.channels) for n, c in clients.items()})
        subs = dict(enumerate(topics, start=1))
        for c in clients.values():
            info = c.server_info
            assert 'time' in info['capabilities'] and info['metadata']['ROS_DISTRO'] == 'kilted'
            c.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                {'id': n, 'channelId': c.channels[topic]['id']} for n, topic in subs.items()]}))

        def span_s(c) -> float:   # graph time covered by the least-covered topic
            spans = [(m[-1][0] - m[0][0]) / 1e9 if m else 0.0 for m in (c.messages.get(n, []) for n in subs)]
            return min(spans)

        assert pump_all(lambda: all(span_s(c) >= seconds for c in clients.values()), 4 * seconds + 30), (
            {n: {subs[k]: len(v) for k, v in c.messages.items()} for n, c in clients.items()})
        out = {}
        for name, c in clients.items():
            assert not c.statuses, c.statuses
            decoded: dict[str, list[tuple[int, object]]] = {}
            for n, topic in subs.items():
                ch = c.channels[topic]
                assert (ch['encoding'], ch['schemaEncoding']) == ('cdr', 'ros2msg')
                decode = generate_dynamic(ch['schemaName'], ch['schema'])[ch['schemaName']]
                decoded[topic] = [(t, decode(payload)) for t, payload in c.messages[n]]
            out[name] = {'decoded': decoded, 'times': list(c.times)}
        return out


def test_flight_bag_and_live_view_open_whole(tmp_path):
    bag = tmp_path / 'flight'
    run = Run(['sim', '--duration', '20', '--bag', str(bag), '--no-report'], tmp_path)
    run.wait_for_line(r'live view: (ws://127\.0\.0\.1:\d+)', 60)
    run.wait_for_line(r'armed', 90)
    url = re.findall(r'live view: (ws://127\.0\.0\.1:\d+)', run.output)[-1]   # the last word on it
    watched = watch(url, ['foxglove.websocket.v1', 'foxglove.sdk.v1'], ['/imu/data', '/attitude'], 4.0)
    assert run.wait(90) == 0, run.output[-4000:]

    log_times = assert_read_whole(bag)
    for subprotocol, got in watched.items():
        imu = got['decoded']['/imu/data']
        att = got['decoded']['/attitude']
        assert all(m.header.frame_id == 'imu_link' for _, m in imu), subprotocol
        q = imu[-1][1].orientation
        assert math.isclose(q.w ** 2 + q.x ** 2 + q.y ** 2 + q.z ** 2, 1.0, rel_tol=1e-6)
        assert all(math.isfinite(m.pitch) and math.isfinite(m.pitch_slow) for _, m in att)
        # time messages: the graph's clock (the messages' log times), advancing
        times = got['times']
        assert len(times) >= 10 and times == sorted(times) and times[-1] > times[0], times[:5]
        assert imu[0][0] - 2 * 10**9 <= times[-1] <= imu[-1][0] + 2 * 10**9
        # the same window on the graph's clock: the live view relays what the recorder records
        for topic, messages in got['decoded'].items():
            w0, w1 = messages[0][0], messages[-1][0]
            live = len(messages)
            recorded = sum(1 for t in log_times[topic] if w0 <= t <= w1)
            print(f'{subprotocol} {topic}: live {live}, recorded {recorded} in {(w1 - w0) / 1e9:.2f} s')
            assert recorded > 100 and abs(live - recorded) <= 0.1 * recorded, (
                subprotocol, topic, live, recorded, (w1 - w0) / 1e9)


def test_repaired_sigkilled_recording_opens_whole(tmp_path):
    bag = tmp_path / 'killed'
    run = Run(['sim', '--duration', '30', '--bag', str(bag), '--no-report', '--no-live'], tmp_path)
    run.wait_for_line(r'armed', 90)
    run.wait_for_line(FLYING, 30)
    os.killpg(run.pids()['recorder'], signal.SIGKILL)
    assert run.wait(90) == 3, run.output[-3000:]
    assert re.search(r'node recorder died', run.output)
    assert not (bag / 'metadata.yaml').exists()
    out = subprocess.run([AIRPULSE, 'bag', 'repair', str(bag)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert 'recovered' in out.stdout
    log_times = assert_read_whole(bag)
    assert len(log_times['/imu/data_raw']) > 100


def test_second_graph_takes_a_free_live_port_and_prints_it(tmp_path):
    """The live view's port is taken (here by a plain listener, as by another graph's live view):
    the flight says so, serves on a free port, and that URL answers."""
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen(1)
        busy = taken.getsockname()[1]
        run = Run(['sim', '--duration', '3', '--no-record', '--no-report', '--live-port', str(busy)],
                  tmp_path)
        m = run.wait_for_line(rf'live view: ws://127\.0\.0\.1:(\d+) \(port {busy} is taken\)', 60)
        port = int(m.group(1))
        assert port != busy
        run.wait_for_line(r'armed', 90)
        url = re.findall(r'live view: (ws://127\.0\.0\.1:\d+)', run.output)[-1]
        with connect(url, subprotocols=['foxglove.sdk.v1'], open_timeout=10.0) as ws:
            assert json.loads(ws.recv(timeout=10.0))['op'] == 'serverInfo'
        assert run.wait(60) == 0, run.output[-3000:]
