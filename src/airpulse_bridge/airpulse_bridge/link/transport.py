"""Board link transport: a reader thread on pyserial's ``serial_for_url`` (ROS-free).

The port is a URL, as MAVROS users write it (docs/architecture.md, "The graph"):

- a bare device path: ``/dev/ttyUSB0`` (at ``default_baudrate``, 921600);
- ``serial:///dev/ttyUSB0:921600`` (device path and baud rate);
- ``tcp://127.0.0.1:5760`` (mapped onto pyserial's ``socket://``; the host connects);
- ``loop://`` and the other pyserial URL handlers (``socket://``, ``rfc2217://``, ``spy://``).

:class:`Link` opens the port, reads in its own thread, decodes frames with
:class:`airpulse_bridge.link.protocol.Decoder` and hands the decoded messages with
their host arrival time (``time.monotonic_ns()`` right after the read) to a
callback. :meth:`Link.send` writes frames from any thread. When the port fails
or vanishes (USB unplugged, pty closed, TCP peer gone) the thread closes it and
keeps retrying every ``retry_period`` until it returns: no restart needed.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from airpulse_bridge.link import protocol

DEFAULT_BAUDRATE = 921600
PYSERIAL_SCHEMES = ('socket', 'loop', 'rfc2217', 'spy', 'hwgrep', 'alt', 'cp2110')

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PortSpec:
    """What :func:`parse_port_url` made of a port URL."""

    url: str          # as given
    target: str       # the pyserial URL or device path passed to serial_for_url
    baudrate: int
    kind: str         # 'serial', 'tcp', or the pyserial scheme


def parse_port_url(url: str, default_baudrate: int = DEFAULT_BAUDRATE) -> PortSpec:
    """Parse a port URL; raises ValueError naming what is wrong (checked at node start-up)."""
    if not isinstance(url, str) or not url.strip():
        raise ValueError('port URL is empty')
    url = url.strip()
    if '://' not in url:
        if not url.startswith('/') and not url.upper().startswith('COM'):
            raise ValueError(f'port {url!r}: expected a device path (/dev/...), serial://, tcp:// or loop://')
        return PortSpec(url, url, default_baudrate, 'serial')
    scheme, rest = url.split('://', 1)
    scheme = scheme.lower()
    if scheme == 'serial':
        path, baud = rest, default_baudrate
        head, sep, tail = rest.rpartition(':')
        if sep and tail.isdigit():
            path, baud = head, int(tail)
        elif sep and not tail.startswith('/'):
            raise ValueError(f'port {url!r}: baud rate {tail!r} is not a number')
        if not path:
            raise ValueError(f'port {url!r}: no device path')
        if not 50 <= baud <= 20_000_000:
            raise ValueError(f'port {url!r}: baud rate {baud} outside [50, 20000000]')
        return PortSpec(url, path, baud, 'serial')
    if scheme == 'tcp':
        host, sep, port = rest.rstrip('/').rpartition(':')
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f'port {url!r}: expected tcp://HOST:PORT with PORT in 1..65535')
        return PortSpec(url, f'socket://{host}:{port}', default_baudrate, 'tcp')
    if scheme in PYSERIAL_SCHEMES:
        return PortSpec(url, url, default_baudrate, scheme)
    raise ValueError(f'port {url!r}: unknown scheme {scheme!r}; use a device path, serial://, tcp:// '
                     f'or one of pyserial\'s {", ".join(s + "://" for s in PYSERIAL_SCHEMES)}')


MessagesCallback = Callable[[list[tuple[int, protocol.Message]], int], None]


class Link:
    """A self-healing link: reader thread + decoder + frame writer.

    ``on_messages(pairs, arrival_ns)`` is called in the link thread with the
    ``(seq, message)`` pairs decoded from one read and the monotonic arrival
    time of that read. ``on_open()`` / ``on_close(reason)`` report the port
    state. Callbacks must not block for long (they delay reading). ``thread_setup()`` runs
    first in the reader thread (the bridge gives it its real-time priority there).
    """

    def __init__(self, url: str, on_messages: MessagesCallback | None = None,
                 on_open: Callable[[], None] | None = None,
                 on_close: Callable[[str], None] | None = None,
                 default_baudrate: int = DEFAULT_BAUDRATE, retry_period: float = 0.2,
                 write_timeout: float = 0.1, read_chunk: int = 65536,
                 thread_setup: Callable[[], None] | None = None) -> None:
        self.spec = parse_port_url(url, default_baudrate)
        self.decoder = protocol.Decoder()
        self.encoder = protocol.Encoder()
        self._on_messages = on_messages
        self._on_open = on_open
        self._on_close = on_close
        self._thread_setup = thread_setup
        self._retry_period = retry_period
        self._write_timeout = write_timeout
        self._read_chunk = read_chunk
        self._lock = threading.Lock()
        self._encode_lock = threading.Lock()  # sequence numbers leave in the order they were given
        self._port: serial.SerialBase | None = None
        self._stop = threading.Event()
        self._broken = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._thread: threading.Thread | None = None
        # counters (cumulative; ints written by one thread, read by any)
        self.opens = 0           # successful opens (the first one included)
        self.bytes_rx = 0
        self.bytes_tx = 0
        self.frames_tx = 0
        self.tx_errors = 0       # frames not written: port closed, write failed or timed out
        self.last_error = ''

    # ------------------------------------------------------------------ public
    @property
    def is_open(self) -> bool:
        return self._port is not None

    @property
    def reconnects(self) -> int:
        """Times the port was re-opened after a loss."""
        return max(0, self.opens - 1)

    def start(self) -> Link:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f'link {self.spec.url}', daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread and close the port (idempotent)."""
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self._close('stopped')
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_r = self._wake_w = -1

    def send(self, frame: bytes) -> bool:
        """Write one encoded frame; False (counted in ``tx_errors``) when it could not be written."""
        with self._lock:
            port = self._port
            if port is None:
                self.tx_errors += 1
                return False
            try:
                n = port.write(frame)
            except serial.SerialTimeoutException:
                self.tx_errors += 1
                return False
            except (serial.SerialException, OSError, ValueError) as exc:
                self.tx_errors += 1
                self.last_error = f'write failed: {exc}'
                self._broken.set()
                self._wake()
                return False
        self.bytes_tx += n if n is not None else len(frame)
        self.frames_tx += 1
        return True

    def send_message(self, msg: protocol.Message) -> bool:
        """Encode ``msg`` with this link's per-stream sequence counters and send it (any thread)."""
        with self._encode_lock:
            frame = self.encoder.encode(msg)
            return self.send(frame)

    # ------------------------------------------------------------------ thread
    def _notify(self, callback, *args) -> None:
        if callback is None:
            return
        try:
            callback(*args)
        except Exception:  # a consumer bug must not kill the link
            _log.exception('link %s: callback %r failed', self.spec.url, callback)

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b'x')
        except OSError:
            pass

    def _open(self) -> tuple[serial.SerialBase, int | None] | None:
        spec = self.spec
        try:
            port = serial.serial_for_url(spec.target, baudrate=spec.baudrate, timeout=0,
                                         write_timeout=self._write_timeout)
        except (serial.SerialException, OSError, ValueError) as exc:
            msg = f'open {spec.url} failed: {exc}'
            if msg != self.last_error:
                _log.debug(msg)
            self.last_error = msg
            return None
        try:
            fileno = port.fileno()
        except (AttributeError, NotImplementedError, serial.SerialException, OSError):
            fileno = None
        if fileno is None:  # loop:// and friends: blocking reads with a short timeout
            port.timeout = 0.05
        return port, fileno

    def _close(self, reason: str) -> None:
        with self._lock:
            port, self._port = self._port, None
        if port is None:
            return
        try:
            port.close()
        except OSError as exc:  # a dead port or socket (SerialException is an OSError)
            _log.debug('link %s: close: %s', self.spec.url, exc)
        self._notify(self._on_close, reason)

    def _run(self) -> None:
        self._notify(self._thread_setup)
        while not self._stop.is_set():
            opened = self._open()
            if opened is None:
                self._stop.wait(self._retry_period)
                continue
            port, fileno = opened
            self.decoder.reset()  # no partial frame or sequence history across a reconnect
            self._broken.clear()
            with self._lock:
                self._port = port
            self.opens += 1
            self.last_error = ''
            self._notify(self._on_open)
            reason = 'stopped'
            try:
                self._read_loop(port, fileno)
            except (serial.SerialException, OSError, ValueError, TypeError) as exc:
                reason = f'read failed: {exc}'
                self.last_error = reason
            if self._broken.is_set() and reason == 'stopped':
                reason = self.last_error or 'write failed'
            self._close(reason)
            if not self._stop.is_set():
                self._stop.wait(min(self._retry_period, 0.05))

    def _read_loop(self, port, fileno: int | None) -> None:
        chunk = self._read_chunk
        while not self._stop.is_set() and not self._broken.is_set():
            if fileno is not None:
                ready, _, _ = select.select([fileno, self._wake_r], [], [], 0.5)
                if self._wake_r in ready:
                    try:
                        os.read(self._wake_r, 4096)
                    except OSError:
                        pass
                if fileno not in ready:
                    continue
                data = port.read(chunk)
                if not data:
                    # readable but nothing read: on Linux a vanished device (pyserial raises for
                    # ttys; be explicit for any other handler)
                    raise serial.SerialException('port readable but returned no data (disconnected)')
            else:
                data = port.read(port.in_waiting or 1)
                if not data:
                    continue
            arrival = time.monotonic_ns()
            self.bytes_rx += len(data)
            pairs = self.decoder.feed_with_seq(data)
            if pairs and self._on_messages is not None:
                try:
                    self._on_messages(pairs, arrival)
                except Exception:  # a consumer bug must not kill the link
                    _log.exception('link %s: message callback failed', self.spec.url)
