"""Board link transport (airpulse_bridge.link.transport): URLs, loop://, pty and TCP with reconnect."""

import os
import select
import socket
import threading
import time
import tty

import pytest

from airpulse_bridge.link import protocol as p
from airpulse_bridge.link.transport import Link, parse_port_url


@pytest.mark.parametrize('url,target,baud,kind', [
    ('/dev/ttyUSB0', '/dev/ttyUSB0', 921600, 'serial'),
    ('serial:///dev/ttyUSB0:921600', '/dev/ttyUSB0', 921600, 'serial'),
    ('serial:///dev/ttyACM1:115200', '/dev/ttyACM1', 115200, 'serial'),
    ('serial:///dev/serial/by-id/usb-Espressif_XYZ-if00', '/dev/serial/by-id/usb-Espressif_XYZ-if00',
     921600, 'serial'),
    ('tcp://127.0.0.1:5760', 'socket://127.0.0.1:5760', 921600, 'tcp'),
    ('loop://', 'loop://', 921600, 'loop'),
    ('socket://localhost:9', 'socket://localhost:9', 921600, 'socket'),
])
def test_parse_port_url(url, target, baud, kind):
    spec = parse_port_url(url)
    assert (spec.target, spec.baudrate, spec.kind) == (target, baud, kind)


@pytest.mark.parametrize('url,match', [
    ('', 'empty'),
    ('ttyUSB0', 'device path'),
    ('serial://', 'no device path'),
    ('serial:///dev/ttyUSB0:fast', 'not a number'),
    ('serial:///dev/ttyUSB0:10', 'outside'),
    ('tcp://127.0.0.1', 'HOST:PORT'),
    ('tcp://127.0.0.1:99999', 'HOST:PORT'),
    ('udp://127.0.0.1:14550', 'unknown scheme'),
])
def test_parse_port_url_errors(url, match):
    with pytest.raises(ValueError, match=match):
        parse_port_url(url)


def poll_until(predicate, timeout: float, period: float = 0.01) -> bool:
    """Await ``predicate()`` (state of another thread with no event to wait on), bounded."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(period)
    return True


class Collector:
    def __init__(self):
        self.msgs = []
        self.cond = threading.Condition()
        self.opened = 0
        self.closed = []

    def on_messages(self, pairs, arrival_ns):
        assert isinstance(arrival_ns, int)
        with self.cond:
            self.msgs += [m for _, m in pairs]
            self.cond.notify_all()

    def on_open(self):
        with self.cond:
            self.opened += 1
            self.cond.notify_all()

    def on_close(self, reason):
        with self.cond:
            self.closed.append(reason)
            self.cond.notify_all()

    def wait(self, pred, timeout=3.0):
        with self.cond:
            return self.cond.wait_for(pred, timeout)

    def link(self, url, **kw):
        return Link(url, self.on_messages, self.on_open, self.on_close, **kw)


def test_loop_url_echoes_frames():
    c = Collector()
    link = c.link('loop://').start()
    try:
        assert c.wait(lambda: c.opened == 1)
        msgs = [p.Imu(i, (0.0, 0.0, 9.75), (0.125, 0.25, 0.5), 25.0) for i in range(20)]
        for m in msgs:
            assert link.send_message(m)
        assert c.wait(lambda: len(c.msgs) == 20)
        assert c.msgs == msgs
        assert link.bytes_rx == link.bytes_tx == 20 * len(p.encode(msgs[0], 0))
        assert link.frames_tx == 20 and link.decoder.stats.frames == 20
    finally:
        link.stop()
    assert c.closed == ['stopped'] and not link.is_open


def test_absent_port_is_retried_without_raising(tmp_path):
    c = Collector()
    link = c.link(str(tmp_path / 'nothing'), retry_period=0.05).start()
    try:
        assert poll_until(lambda: 'nothing' in link.last_error, 3.0)   # an open attempt has failed
        assert c.opened == 0 and not link.is_open
        assert link.send(b'\x00\x01\x00') is False and link.tx_errors == 1
    finally:
        link.stop()


class Pty:
    """A pty pair whose slave is reachable through a stable symlink (like socat's link=)."""

    def __init__(self, link_path):
        self.link_path = link_path
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        tmp = str(link_path) + '.tmp'
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, link_path)

    def write(self, data):
        os.write(self.master, data)

    def read_until(self, pred, timeout=3.0):
        buf = b''
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not pred(buf):
            r, _, _ = select.select([self.master], [], [], 0.05)
            if r:
                buf += os.read(self.master, 65536)
        return buf

    def close(self):
        os.unlink(self.link_path)
        os.close(self.master)
        os.close(self.slave)


def test_pty_both_ways_and_reconnect(tmp_path):
    path = tmp_path / 'board'
    board = Pty(path)
    c = Collector()
    link = c.link(str(path), retry_period=0.1).start()
    enc = p.Encoder()
    try:
        assert c.wait(lambda: c.opened == 1)
        board.write(b''.join(enc.encode(p.Baro(i, 101325.0, 20.0)) for i in range(5)))
        assert c.wait(lambda: len(c.msgs) == 5)
        assert link.send_message(p.ServoCmd(7, True, (1200, 1800)))
        got = board.read_until(lambda b: len(p.Decoder().feed(b)) == 1)
        assert p.Decoder().feed(got) == [p.ServoCmd(7, True, (1200, 1800))]

        board.close()  # unplug
        assert c.wait(lambda: len(c.closed) == 1)
        assert not link.is_open
        board = Pty(path)  # plug back in (a new pty, same path): reopened within the bounded wait
        assert c.wait(lambda: c.opened == 2, timeout=5.0)
        assert link.reconnects == 1
        board.write(enc.encode(p.Baro(99, 1.0e5, 2.0)))
        assert c.wait(lambda: len(c.msgs) == 6)
        assert c.msgs[-1] == p.Baro(99, 1.0e5, 2.0)
        assert link.decoder.stats.dropped_sequence == 0  # history reset on reconnect
    finally:
        link.stop()
        board.close()


class TcpBoard:
    """A TCP server on 127.0.0.1 playing the board (the host connects to it)."""

    def __init__(self, port=0):
        self.srv = socket.socket()
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(('127.0.0.1', port))
        self.srv.listen(1)
        self.port = self.srv.getsockname()[1]
        self.conn = None

    def accept(self, timeout=3.0):
        self.srv.settimeout(timeout)
        self.conn, _ = self.srv.accept()
        self.conn.settimeout(timeout)

    def close(self):
        if self.conn is not None:
            self.conn.close()
        self.srv.close()


def test_tcp_both_ways_and_reconnect():
    board = TcpBoard()
    c = Collector()
    link = c.link(f'tcp://127.0.0.1:{board.port}', retry_period=0.1).start()
    enc = p.Encoder()
    try:
        board.accept()
        assert c.wait(lambda: c.opened == 1)
        board.conn.sendall(enc.encode(p.Text(0, p.LEVEL_INFO, 'hello')) + enc.encode(p.Mag(1, (1e-5, 0, 0))))
        assert c.wait(lambda: len(c.msgs) == 2)
        assert c.msgs[0] == p.Text(0, p.LEVEL_INFO, 'hello')
        assert link.send_message(p.Heartbeat(sender=p.SENDER_HOST, armed=True))
        d = p.Decoder()
        got = []
        while not got:
            got = d.feed(board.conn.recv(4096))
        assert got == [p.Heartbeat(sender=p.SENDER_HOST, armed=True)]

        port = board.port
        board.close()  # the peer goes away
        assert c.wait(lambda: len(c.closed) == 1)
        assert 'disconnected' in c.closed[0] or 'failed' in c.closed[0]
        board = TcpBoard(port)  # and comes back on the same port: reconnected within the bounded wait
        board.accept()
        assert c.wait(lambda: c.opened == 2, timeout=5.0)
        board.conn.sendall(enc.encode(p.Power(5, 8.25, (0.25, 0.5))))
        assert c.wait(lambda: len(c.msgs) == 3)
        assert c.msgs[-1] == p.Power(5, 8.25, (0.25, 0.5))
    finally:
        link.stop()
        board.close()


def test_corrupted_frames_are_counted_by_the_link_decoder():
    c = Collector()
    link = c.link('loop://').start()
    try:
        assert c.wait(lambda: c.opened == 1)
        good = p.encode(p.Rc(1, True, (1500, 1600)), 0)
        bad = bytearray(good)
        bad[6] ^= 0x40
        for _ in range(3):
            link.send(bytes(bad))
        link.send(p.encode(p.Rc(2, False, ()), 4))
        assert c.wait(lambda: len(c.msgs) == 1)
        assert link.decoder.stats.crc_errors == 3
    finally:
        link.stop()
