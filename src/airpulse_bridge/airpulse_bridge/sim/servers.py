"""The simulated board's end of the link: a loopback TCP server or a pty pair (ROS-free).

``sim_board`` serves the board link protocol (docs/protocol.md) over one of these, as the ESP32
does over its USB serial port or WiFi: ``listen`` = ``tcp://127.0.0.1:PORT`` (:class:`TcpServer`,
loopback only, one host at a time, a new connection replaces the old one) or ``pty``
(:class:`PtyServer`, the host opens the slave device as a serial port). Both are non-blocking:
:meth:`poll` returns what the host sent, :meth:`send` drops what a host that does not read cannot
take, :meth:`wait_readable` blocks up to a timeout for host data.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import time
import tty
from pathlib import Path
from urllib.parse import urlparse

DEFAULT_LISTEN = 'tcp://127.0.0.1:5760'
LOOPBACK = ('127.0.0.1', 'localhost')


def parse_listen(url: str) -> tuple[str, tuple]:
    """``('tcp', (host, port))`` or ``('pty', ())``; ValueError naming what is wrong."""
    url = str(url).strip()
    if url == 'pty' or url == 'pty://':
        return 'pty', ()
    u = urlparse(url)
    if u.scheme != 'tcp':
        raise ValueError(f'listen {url!r}: expected tcp://127.0.0.1:PORT or pty')
    if u.hostname not in LOOPBACK:
        raise ValueError(f'listen {url!r}: the simulated board binds loopback only (127.0.0.1)')
    try:
        port = u.port
    except ValueError as exc:
        raise ValueError(f'listen {url!r}: bad port') from exc
    if port is None:
        raise ValueError(f'listen {url!r}: a port is required, e.g. tcp://127.0.0.1:5760')
    return 'tcp', ('127.0.0.1', port)


class TcpServer:
    """Loopback TCP server, one client at a time, non-blocking."""

    def __init__(self, host: str, port: int, log):
        self.log = log
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(1)
        self.sock.setblocking(False)
        self.client: socket.socket | None = None
        self.description = f'tcp://{host}:{self.sock.getsockname()[1]}'

    def poll(self) -> bytes:
        try:
            conn, addr = self.sock.accept()
        except (BlockingIOError, InterruptedError):
            pass
        else:
            if self.client is not None:
                self.log(f'new host {addr[0]}:{addr[1]} replaces the previous one')
                self._drop()
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.client = conn
            self.log(f'host connected from {addr[0]}:{addr[1]}')
        if self.client is None:
            return b''
        chunks = []
        while True:
            try:
                data = self.client.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop()
                break
            if not data:
                self.log('host disconnected')
                self._drop()
                break
            chunks.append(data)
        return b''.join(chunks)

    def wait_readable(self, timeout: float) -> None:
        """Block up to ``timeout`` [s] for host data (or a new connection)."""
        socks = [self.sock] + ([self.client] if self.client is not None else [])
        try:
            select.select(socks, [], [], timeout)
        except (OSError, ValueError):
            time.sleep(timeout)

    def send(self, data: bytes) -> None:
        if self.client is None or not data:
            return
        try:
            self._send_nb(self.client, data)
        except OSError:
            self.log('host link lost')
            self._drop()

    @staticmethod
    def _send_nb(client: socket.socket, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + 0.05
        while view:
            try:
                n = client.send(view)
                view = view[n:]
            except (BlockingIOError, InterruptedError):
                if time.monotonic() > deadline:   # the host does not read: drop the rest
                    return
                select.select([], [client], [], 0.005)

    def _drop(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except OSError:
                pass
        self.client = None

    def close(self) -> None:
        self._drop()
        self.sock.close()


class PtyServer:
    """A raw pty pair; the board side is the master, the host opens the slave."""

    def __init__(self, log, link: str = '', path_file: str = ''):
        self.log = log
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.link = link
        self.description = self.path
        if link:
            lp = Path(link)
            if lp.is_symlink() or lp.exists():
                lp.unlink()
            lp.symlink_to(self.path)
            self.description = f'{link} -> {self.path}'
        if path_file:
            Path(path_file).write_text(self.path + '\n')

    def poll(self) -> bytes:
        chunks = []
        while True:
            try:
                data = os.read(self.master, 65536)
            except BlockingIOError:
                break
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EAGAIN):
                    break
                raise
            if not data:
                break
            chunks.append(data)
        return b''.join(chunks)

    def wait_readable(self, timeout: float) -> None:
        """Block up to ``timeout`` [s] for host data."""
        try:
            select.select([self.master], [], [], timeout)
        except (OSError, ValueError):
            time.sleep(timeout)

    def send(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
                view = view[n:]
            except BlockingIOError:
                return          # nobody reads the slave: the rest is dropped
            except OSError:
                return

    def close(self) -> None:
        if self.link:
            try:
                if Path(self.link).is_symlink():
                    Path(self.link).unlink()
            except OSError:
                pass
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
