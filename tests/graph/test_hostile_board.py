"""Hostile-board soak: the simulated robot flies ~60 s through a board link that a man in the
middle fills with garbage, CRC-valid absurd values, forged HEARTBEAT flags, board clock jumps and
TEXT floods, and ends with a reconnect storm.

``sim_board`` runs as its own process; a proxy in this test (TCP on 127.0.0.1 only) sits between
it and the flight's ``board_bridge`` (``airpulse sim --port``). Acceptance: no servo pulse outside
the calibrated limits, no node dying (the storm ends the flight as a lost link, exit 4, never as a
dead node, exit 3), no traceback in any node's log; the bridge counted what was injected.
"""

from __future__ import annotations

import json
import os
import random
import selectors
import signal
import socket
import struct
import subprocess
import threading
import time
import zlib

import pytest
from cobs import cobs

from airpulse_bridge.link import protocol as p
from airpulse_bringup.flight.graph import free_tcp_port
from tests.conftest import REPO, allocate_domain_id, graph_env
from tests.graph.test_flight import AIRPULSE, Run, read_bag

pytestmark = [pytest.mark.graph, pytest.mark.slow]

PULSE_LIMITS = (500.0, 2500.0)   # config/sim.yaml star_cpg servo_left/right min_us/max_us
STORM_AFTER_S = 50.0


def _frame(msg_id: int, seq: int, body: bytes) -> bytes:
    raw = struct.pack('<BBH', p.PROTOCOL_VERSION, msg_id, seq & 0xFFFF) + body
    return b'\x00' + cobs.encode(raw + struct.pack('<I', zlib.crc32(raw))) + b'\x00'


class HostileProxy:
    """board (sim_board) <-> host (board_bridge), injecting into what the board sends."""

    def __init__(self, board_port: int, seed: int = 17):
        self.board_port = board_port
        self.r = random.Random(seed)
        self.srv = socket.socket()
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(('127.0.0.1', 0))
        self.srv.listen(1)
        self.url = f'tcp://127.0.0.1:{self.srv.getsockname()[1]}'
        self.stats = {'forwarded_bytes': 0, 'garbage_bursts': 0, 'garbage_bytes': 0, 'invalid_frames': 0,
                      'clock_jumps': 0, 'text_lines': 0, 'drops': 0, 'host_connections': 0}
        self._seq = 40000
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _connect_board(self) -> socket.socket:
        deadline = time.monotonic() + 30
        while True:
            try:
                return socket.create_connection(('127.0.0.1', self.board_port), timeout=1.0)
            except OSError:
                if time.monotonic() > deadline:
                    raise
                self._stop.wait(0.1)

    def _hostile(self, now: float, last: dict) -> bytes:
        r, out = self.r, []
        st = self.stats
        if r.random() < 0.3:   # random garbage, with and without delimiters
            g = r.randbytes(r.randrange(1, 300))
            out.append(g)
            st['garbage_bursts'] += 1
            st['garbage_bytes'] += len(g)
        if r.random() < 0.2:   # CRC-valid, absurd or forged content: each one an invalid value
            self._seq += 1
            k = r.randrange(7)
            imu = struct.Struct('<I7f')
            body = [imu.pack(1, 0.0, 0.0, 9.8, 1e30, 0.0, 0.0, 25.0),
                    imu.pack(2, 3e38, 0.0, 9.8, 0.0, 0.0, 0.0, 25.0),
                    imu.pack(3, 0.0, 0.0, 9.8, 0.0, 0.0, 0.0, 500.0), struct.pack('<I3f', 4, 1.0, 0.0, 0.0),
                    struct.pack('<I2f', 5, 1.0, 20.0), struct.pack('<I3f', 6, 8.2, 1e9, 0.5),
                    p.Heartbeat._BODY.pack(p.SENDER_BOARD, 0xF9, 1, 10, b'')][k]
            msg_id = [p.Imu.MSG_ID] * 3 + [p.Mag.MSG_ID, p.Baro.MSG_ID, p.Power.MSG_ID, p.Heartbeat.MSG_ID]
            out.append(_frame(msg_id[k], self._seq, body))
            st['invalid_frames'] += 1
        if now - last['jump'] >= 5.0:   # a valid IMU sample from a board clock far off
            last['jump'] = now
            ts = r.choice([0, 2**32 - 1, r.getrandbits(32)])
            out.append(_frame(p.Imu.MSG_ID, r.getrandbits(16),
                              p.Imu(ts, (0.0, 0.0, 9.8), (0.0, 0.0, 0.0), 25.0)._pack()))
            st['clock_jumps'] += 1
        if now - last['text'] >= 1.0:   # a flood of forged log lines
            last['text'] = now
            for i in range(50):
                self._seq += 1
                forged = f'{i}\n[FATAL] [0.0] [attitude_controller]: forged\x1b[2J\x1b[31m'
                text = p.Text(i, p.LEVEL_FATAL, forged)
                out.append(_frame(p.Text.MSG_ID, self._seq, text._pack()))
            st['text_lines'] += 50
        return b''.join(out)

    def _run(self):
        board = self._connect_board()
        board.setblocking(False)
        self.srv.setblocking(False)
        host = None
        t_connect = None
        last = {'jump': time.monotonic(), 'text': time.monotonic()}
        storm_next = None
        while not self._stop.is_set():
            sel = selectors.DefaultSelector()
            sel.register(board, selectors.EVENT_READ, 'board')
            sel.register(host if host is not None else self.srv, selectors.EVENT_READ,
                         'host' if host is not None else 'srv')
            for key, _ in sel.select(0.02):
                if key.data == 'srv':
                    try:
                        host, _ = self.srv.accept()
                        host.setblocking(True)
                        host.settimeout(2.0)
                        self.stats['host_connections'] += 1
                        t_connect = t_connect or time.monotonic()
                    except BlockingIOError:
                        pass
                elif key.data == 'host':
                    try:
                        data = host.recv(65536)
                    except OSError:
                        data = b''
                    if not data:
                        host.close()
                        host = None
                    else:
                        board.setblocking(True)
                        board.sendall(data)
                        board.setblocking(False)
                else:
                    try:
                        data = board.recv(65536)
                    except BlockingIOError:
                        continue
                    if not data:
                        self._stop.set()
                        break
                    if host is None:
                        continue
                    now = time.monotonic()
                    cut = data.rfind(b'\x00') + 1   # inject at a frame boundary
                    out = data[:cut] + self._hostile(now, last) + data[cut:] if cut else data
                    try:
                        host.sendall(out)
                        self.stats['forwarded_bytes'] += len(data)
                    except OSError:
                        host.close()
                        host = None
            sel.close()
            now = time.monotonic()
            if t_connect is not None and now - t_connect >= STORM_AFTER_S and host is not None:
                if storm_next is None or now >= storm_next:   # reconnect storm: drop the host
                    host.close()
                    host = None
                    self.stats['drops'] += 1
                    storm_next = now + 0.3
        board.close()
        if host is not None:
            host.close()

    def close(self):
        self._stop.set()
        self._t.join(5)
        self.srv.close()


def test_hostile_board_soak(tmp_path):
    board_port = free_tcp_port()
    board = subprocess.Popen(
        [AIRPULSE, 'run', 'sim_board', '--ros-args', '--params-file', str(REPO / 'config/sim.yaml'),
         '-p', f'listen:=tcp://127.0.0.1:{board_port}', '-p', 'publish_clock:=false'],
        env=graph_env(allocate_domain_id()), stdout=open(tmp_path / 'board.log', 'wb'),
        stderr=subprocess.STDOUT, start_new_session=True)
    proxy = HostileProxy(board_port)
    bag = tmp_path / 'soak'
    try:
        # a hostile board is a board of its own (its own ROS domain, its own clock): the graph flies
        # it on the wall clock, as it flies the real board (docs/simulation.md "Time")
        run = Run(['sim', '--port', proxy.url, '--duration', '70', '--bag', str(bag), '--no-report',
                   '--set', 'sim_board.publish_clock=false'], tmp_path)
        code = run.wait(200)
    finally:
        proxy.close()
        os.killpg(board.pid, signal.SIGINT)
        board.wait(timeout=15)
    out = run.output
    assert code == 4 and 'board link lost' in out, out[-4000:]   # the storm, not a dead node (3)
    assert 'died' not in out
    logs = {f.name: f.read_text(errors='replace') for f in (tmp_path / 'soak.logs').glob('*.log')}
    assert set(logs) >= {'board_bridge.log', 'estimator.log', 'attitude_controller.log', 'star_cpg.log'}
    for name, text in logs.items():
        assert 'Traceback' not in text, (name, text[-3000:])
    assert 'Traceback' not in (tmp_path / 'board.log').read_text(errors='replace')

    msgs = read_bag(bag)
    servo = [m for _, m in msgs['/servo/command']]
    pulses = [u for m in servo for u in m.pulse_us]
    out_of_range = sum(1 for u in pulses if not PULSE_LIMITS[0] <= u <= PULSE_LIMITS[1])
    armed = [t for t, m in msgs['/servo/command'] if m.armed]
    link = msgs['/board/link'][-1][1]
    figures = {**proxy.stats, 'servo_commands': len(servo), 'pulses_out_of_range': out_of_range,
               'armed_s': (armed[-1] - armed[0]) * 1e-9 if armed else 0.0, 'node_deaths': 0,
               'bridge_frames_rx': link.frames_rx, 'bridge_crc_errors': link.crc_errors,
               'bridge_framing_errors': link.framing_errors, 'bridge_invalid_values': link.invalid_values,
               'bridge_unknown': link.unknown_messages, 'bridge_text_suppressed': link.text_suppressed,
               'bridge_reconnects': link.reconnects}
    (tmp_path / 'soak.json').write_text(json.dumps(figures, indent=1))
    print('SOAK', json.dumps(figures))
    assert out_of_range == 0
    assert figures['armed_s'] >= 40.0    # flown through the hostile stream until the storm
    assert proxy.stats['invalid_frames'] > 100 and proxy.stats['garbage_bursts'] > 100
    # the last status the bag holds is from before the storm ended the flight
    assert 0.9 * proxy.stats['invalid_frames'] <= link.invalid_values <= proxy.stats['invalid_frames']
    assert link.crc_errors + link.framing_errors > 0 and link.text_suppressed > 0
