"""The live view's Foxglove WebSocket server, ROS-free (the ground station node only translates).

The server is ``foxglove-websocket`` (Foxglove's Python implementation of the
Foxglove WebSocket protocol v1, MIT), run on an asyncio loop of its own thread
so the ROS executor never waits on a client. Why this library and not
``foxglove-sdk``: every ``foxglove-sdk`` release so far (0.5 to 0.30.3) answers
HTTP 400 to a client that offers only ``foxglove.websocket.v1`` and accepts only
``foxglove.sdk.v1``; ``foxglove-websocket`` speaks the same protocol and lets the
server pick the subprotocol name (websockets' ``select_subprotocol``), so one
port serves both names: ``foxglove.websocket.v1`` (Foxglove Studio,
``@foxglove/ws-protocol``'s client, Lichtblick before its late-2025 releases)
and ``foxglove.sdk.v1`` (the Foxglove app, ``foxglove_bridge`` 3.x clients,
newer Lichtblick). The two names are one protocol (docs/live-view.md).

What this module adds to the library, nothing of the protocol itself:

- the listening socket is bound here, on loopback by default; a taken port
  falls back to any free port (two graphs on one machine), and :attr:`port`
  says which one was taken;
- a client offering neither subprotocol name is refused (HTTP 400), as the
  SDK refuses a wrong one;
- :meth:`send` is callable from any thread (the ROS executor's): messages are
  queued and sent by one drain task on the server's loop; a client too slow
  for the graph drops the oldest queued messages (counted in :attr:`dropped`),
  it never blocks the relay;
- a latched channel (transient-local topic) replays its last message to every
  new subscriber, as DDS hands it to a late subscriber.
"""

from __future__ import annotations

import asyncio
import collections
import errno
import logging
import socket
import threading
from collections.abc import Callable

SUBPROTOCOLS = ('foxglove.websocket.v1', 'foxglove.sdk.v1')
DEFAULT_PORT = 8765


def bind_listening_socket(host: str, port: int, fallback: bool = True) -> socket.socket:
    """A TCP socket bound to ``host:port``; if the port is taken and ``fallback``, to any free port.

    ``SO_REUSEADDR`` lets a restarted server take its port back from TIME_WAIT;
    on Linux it never lets two servers listen on one port.
    """
    family = socket.AF_INET6 if ':' in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        try:
            sock.bind((host, port))
        except OSError as exc:
            if not (fallback and port != 0 and exc.errno == errno.EADDRINUSE):
                raise
            sock.bind((host, 0))
        sock.listen(16)
    except BaseException:
        sock.close()
        raise
    sock.setblocking(False)
    return sock


def port_for_new_server(host: str = '127.0.0.1', preferred: int = DEFAULT_PORT) -> int:
    """``preferred`` if nothing listens on it now, else a free port (for a launcher that must print
    the URL before the server starts; the server itself falls back again if it lost the race)."""
    sock = bind_listening_socket(host, preferred, fallback=True)
    try:
        return sock.getsockname()[1]
    finally:
        sock.close()


def _select_subprotocol(client_subprotocols, server_subprotocols):
    """The client's first offered name among ours; none of ours: refuse the handshake (400)."""
    from websockets.exceptions import NegotiationError

    for name in client_subprotocols:
        if name in SUBPROTOCOLS:
            return name
    raise NegotiationError('offer one of the subprotocols ' + ', '.join(SUBPROTOCOLS))


class LiveServer:
    """A Foxglove WebSocket server on its own thread; every public method is thread-safe.

    ``metadata`` goes into ServerInfo; capabilities are ``time`` (the graph's
    clock, :meth:`broadcast_time`) only.
    """

    def __init__(self, name: str, host: str = '127.0.0.1', port: int = DEFAULT_PORT, *,
                 metadata: dict[str, str] | None = None, fallback: bool = True,
                 queue_limit: int = 20000, logger: logging.Logger | None = None):
        self.name = name
        self.host = host
        self.requested_port = port
        self.dropped = 0
        self._logger = logger or logging.getLogger('airpulse.live')
        self._queue: collections.deque = collections.deque()
        self._queue_limit = queue_limit
        self._lock = threading.Lock()
        self._draining = False
        self._subscribed: set[int] = set()
        self._latched: dict[int, Callable[[], tuple[int, bytes] | None]] = {}
        self._sock = bind_listening_socket(host, port, fallback)
        self.port = self._sock.getsockname()[1]
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name='live_server', daemon=True)
        self._thread.start()
        try:
            self._server = self._call(self._start(metadata or {}), timeout=10.0)
        except BaseException:
            self._stop_loop()
            raise

    @property
    def url(self) -> str:
        host = f'[{self.host}]' if ':' in self.host else self.host
        return f'ws://{host}:{self.port}'

    # -- called from any thread ---------------------------------------------------------------

    def add_channel(self, topic: str, encoding: str, schema_name: str, schema: str,
                    schema_encoding: str) -> int:
        """Advertise a channel to every client (now and later); returns its id."""
        return self._call(self._server.add_channel({
            'topic': topic, 'encoding': encoding, 'schemaName': schema_name,
            'schema': schema, 'schemaEncoding': schema_encoding}))

    def set_latched(self, channel_id: int, last: Callable[[], tuple[int, bytes] | None]) -> None:
        """Replay ``last()`` (log time ns, payload) to each new subscriber of ``channel_id``."""
        self._latched[channel_id] = last

    def subscribed(self, channel_id: int) -> bool:
        """Whether any client is subscribed to the channel (cheap: the relay asks per message)."""
        return channel_id in self._subscribed

    def subscribed_channels(self) -> int:
        return len(self._subscribed)

    def send(self, channel_id: int, log_time_ns: int, payload: bytes) -> None:
        """Queue one message for the channel's subscribers (never blocks)."""
        with self._lock:
            if len(self._queue) >= self._queue_limit:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append((channel_id, log_time_ns, payload))
            if self._draining:
                return
            self._draining = True
        self._loop.call_soon_threadsafe(self._start_drain)

    def broadcast_time(self, time_ns: int) -> None:
        """Send the graph's current time to every client (Time capability)."""
        if self._loop.is_running():
            asyncio.run_coroutine_threadsafe(self._server.broadcast_time(time_ns), self._loop)

    def close(self) -> None:
        """Close every connection and the listening socket; stop the thread (bounded)."""
        if not self._thread.is_alive():
            return
        try:
            self._call(self._stop(), timeout=5.0)
        except Exception:
            pass
        self._stop_loop()

    # -- on the server's loop -----------------------------------------------------------------

    def _call(self, coro, timeout: float = 5.0):
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout)

    async def _start(self, metadata: dict[str, str]):
        from foxglove_websocket.server import FoxgloveServer, FoxgloveServerListener

        live = self

        class Server(FoxgloveServer):
            async def _handle_client_text_message(self, client, message):
                await super()._handle_client_text_message(client, message)
                if message.get('op') == 'subscribe':
                    await live._replay_latched(self, client, message)

        class Listener(FoxgloveServerListener):
            def on_subscribe(self, server, channel_id):   # first subscriber of the channel
                live._subscribed.add(channel_id)

            def on_unsubscribe(self, server, channel_id):   # its last subscriber left
                live._subscribed.discard(channel_id)

        server = Server(
            None, None, self.name, capabilities=['time'], metadata=metadata, logger=self._logger,
            server_kwargs={'compression': None, 'sock': self._sock,
                           'select_subprotocol': _select_subprotocol})
        server.set_listener(Listener())
        server.start()
        opened = asyncio.ensure_future(server.wait_opened())
        done, _ = await asyncio.wait({opened, server._task}, return_when=asyncio.FIRST_COMPLETED)
        if opened not in done:   # serve() failed: its error is the task's
            opened.cancel()
            server._task.result()
            raise RuntimeError('the Foxglove WebSocket server stopped while starting')
        return server

    async def _replay_latched(self, server, client, message) -> None:
        for sub in message.get('subscriptions', ()):
            last = self._latched.get(sub.get('channelId'))
            if last is None or client.subscriptions.get(sub.get('id')) != sub.get('channelId'):
                continue
            item = last()
            if item is not None:
                await server._send_message_data(client.connection, subscription=sub['id'],
                                                timestamp=item[0], payload=item[1])

    def _start_drain(self) -> None:
        self._loop.create_task(self._drain())

    async def _drain(self) -> None:
        while True:
            with self._lock:
                if not self._queue:
                    self._draining = False
                    return
                batch = list(self._queue)
                self._queue.clear()
            for channel_id, log_time, payload in batch:
                if channel_id in self._subscribed:
                    await self._server.send_message(channel_id, log_time, payload)

    async def _stop(self) -> None:
        self._server.close()
        await self._server.wait_closed()

    def _stop_loop(self) -> None:
        if self._loop.is_running():
            self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5.0)
        if not self._loop.is_running():
            self._loop.close()
        self._sock.close()
