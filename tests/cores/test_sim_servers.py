"""The simulated board's link servers without ROS: ``listen`` URLs, the loopback TCP server (one host,
a new one replaces it, a host that leaves), the pty pair (airpulse_bridge.sim.servers)."""

from __future__ import annotations

import os
import socket
import time

import pytest

from airpulse_bridge.sim.servers import PtyServer, TcpServer, parse_listen


@pytest.mark.parametrize('url,expected', [
    ('pty', ('pty', ())), ('pty://', ('pty', ())),
    ('tcp://127.0.0.1:5760', ('tcp', ('127.0.0.1', 5760))),
    (' tcp://localhost:0 ', ('tcp', ('127.0.0.1', 0))),
])
def test_listen_urls(url, expected):
    assert parse_listen(url) == expected


@pytest.mark.parametrize('url,words', [
    ('serial:///dev/ttyUSB0', 'expected tcp://'), ('tcp://0.0.0.0:5760', 'loopback only'),
    ('tcp://127.0.0.1:99999', 'bad port'), ('tcp://127.0.0.1', 'a port is required'),
])
def test_bad_listen_urls_name_what_is_wrong(url, words):
    with pytest.raises(ValueError, match=words):
        parse_listen(url)


def _poll_until(server, want: bytes, timeout: float = 5.0) -> bytes:
    got = b''
    deadline = time.monotonic() + timeout
    while len(got) < len(want) and time.monotonic() < deadline:
        server.wait_readable(0.05)
        got += server.poll()
    return got


def test_tcp_server_serves_one_host_and_a_new_one_replaces_it():
    log: list[str] = []
    server = TcpServer('127.0.0.1', 0, log.append)
    port = int(server.description.rsplit(':', 1)[1])
    try:
        first = socket.create_connection(('127.0.0.1', port), timeout=5)
        first.sendall(b'hello')
        assert _poll_until(server, b'hello') == b'hello'
        server.send(b'board')
        assert first.recv(16) == b'board'
        second = socket.create_connection(('127.0.0.1', port), timeout=5)
        second.sendall(b'again')
        assert _poll_until(server, b'again') == b'again'
        assert any('replaces the previous one' in line for line in log)
        assert first.recv(16) == b''                 # the first host was dropped
        second.close()
        deadline = time.monotonic() + 5.0
        while server.client is not None and time.monotonic() < deadline:
            server.wait_readable(0.05)
            server.poll()
        assert server.client is None and log[-1] == 'host disconnected'
        server.send(b'nobody')                        # no host: dropped, no error
        first.close()
    finally:
        server.close()


def test_pty_server_round_trip_and_link(tmp_path):
    link, path_file = tmp_path / 'board', tmp_path / 'path'
    server = PtyServer(lambda _: None, str(link), str(path_file))
    try:
        assert os.path.realpath(link) == os.path.realpath(server.path)
        assert path_file.read_text().strip() == server.path
        host = os.open(str(link), os.O_RDWR | os.O_NOCTTY)
        try:
            os.write(host, b'\x00frame\x00')
            assert _poll_until(server, b'\x00frame\x00') == b'\x00frame\x00'
            server.send(b'reply')
            assert os.read(host, 16) == b'reply'
        finally:
            os.close(host)
    finally:
        server.close()
    assert not link.exists() and not link.is_symlink()
