"""Link supervision: is the board there, does it send IMU frames, may the host ask it to arm (ROS-free).

What ``board_bridge`` reports in ``board/link`` and sends in its host HEARTBEAT (docs/protocol.md,
section 5), judged on one clock the caller passes in nanoseconds (the node clock under
``use_sim_time``, else the monotonic clock):

- ``connected``: the port is open and a board HEARTBEAT arrived within ``connection_timeout_s``;
  a new opening of the port is connected again only on a heartbeat through it.
- ``imu_missing``: connected, but no valid IMU frame for ``imu_timeout_s``, counted from the later
  of the connection and the last IMU frame (the flight director refuses to arm on it).
- the host's arm request: the ``armed`` flag of the last ``servo/command``, while commands keep
  coming (the last within ``connection_timeout_s``).
- what a board HEARTBEAT says that is news: a reboot (its uptime went back), a protocol version
  other than the host's, the servo watchdog tripping, the RC override taken or released.

:class:`LinkRates` turns the link's running counters into the rates of ``board/link``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from airpulse_bridge.link import protocol as proto


@dataclass(frozen=True)
class LinkWatch:
    """One look at the link (:meth:`LinkSupervisor.watch`): the state and what changed in it."""

    connected: bool
    connection_changed: bool
    heartbeat_age_s: float   # since the last board HEARTBEAT; inf if none on this opening
    imu_missing: bool
    imu_changed: bool
    imu_silent_s: float      # without a valid IMU frame while connected (0 when not connected)


class LinkSupervisor:
    """The board link's state from port, heartbeat, IMU and servo-command events (module docstring).

    Not thread-safe: the node calls it under its lock from the link thread and the timers.
    """

    def __init__(self, connection_timeout_s: float, imu_timeout_s: float, start_ns: int):
        self.connection_timeout_s = connection_timeout_s
        self.imu_timeout_s = imu_timeout_s
        self.start_ns = start_ns
        self.port_open = False
        self.connected = False
        self.imu_missing = False
        self.board_heartbeat: proto.Heartbeat | None = None
        self.heartbeat_ns: int | None = None   # arrival of the last board HEARTBEAT (this opening)
        self.imu_ns: int | None = None         # arrival of the last valid IMU frame (this opening)
        self.connected_ns: int | None = None   # when connected last became true
        self.board_uptime_ms: int | None = None
        self.arm_request = False
        self.last_servo_ns: int | None = None

    # ------------------------------------------------------------------ port
    def port_opened(self) -> None:
        self.port_open = True
        self.heartbeat_ns = None   # connected again only on a heartbeat through this opening
        self.imu_ns = None

    def port_closed(self) -> None:
        self.port_open = False

    def drop_connection(self) -> bool:
        """The port closed: not connected any more, at once (not on the next :meth:`watch`);
        True if it was connected."""
        was = self.connected
        self.connected = False
        return was

    # ------------------------------------------------------------------ board frames
    def board_heartbeat_in(self, m: proto.Heartbeat, now_ns: int) -> list[tuple[str, str]]:
        """A HEARTBEAT from the port: what it says that is news, as (``'warning'`` or ``'error'``,
        text). Our own heartbeat echoed (``loop://``) or a misconfigured peer is not the board."""
        if m.sender != proto.SENDER_BOARD:
            return []
        prev = self.board_heartbeat
        rebooted = self.board_uptime_ms is not None and m.uptime_ms < self.board_uptime_ms
        self.board_uptime_ms = m.uptime_ms
        self.board_heartbeat = m
        self.heartbeat_ns = now_ns
        news = []
        if rebooted:
            news.append(('warning', f'board rebooted (uptime {m.uptime_ms} ms)'))
        if m.protocol_version != proto.PROTOCOL_VERSION and (prev is None or prev.protocol_version
                                                             != m.protocol_version):
            news.append(('error', f'board speaks protocol {m.protocol_version}, this host '
                                  f'{proto.PROTOCOL_VERSION}'))
        if prev is not None and m.watchdog_tripped and not prev.watchdog_tripped:
            news.append(('warning', 'board servo watchdog tripped: wings parked'))
        if prev is not None and m.rc_override != prev.rc_override:
            news.append(('warning', 'RC override ' + ('active: the pilot has the wings'
                                                      if m.rc_override else 'released')))
        return news

    def imu_in(self, now_ns: int) -> None:
        """A valid IMU frame arrived."""
        self.imu_ns = now_ns

    def heartbeat_age(self, now_ns: int) -> float:
        """Seconds since the last board heartbeat; inf if none."""
        return math.inf if self.heartbeat_ns is None else (now_ns - self.heartbeat_ns) / 1e9

    def imu_age(self, now_ns: int) -> float:
        """Seconds since the last valid IMU frame on this opening of the port; inf if none."""
        return math.inf if self.imu_ns is None else (now_ns - self.imu_ns) / 1e9

    def watch(self, now_ns: int) -> LinkWatch:
        """Judge ``connected`` and ``imu_missing`` now (the node's watch timer)."""
        age = self.heartbeat_age(now_ns)
        connected = self.port_open and age <= self.connection_timeout_s
        connection_changed = connected != self.connected
        self.connected = connected
        if connection_changed and connected:
            self.connected_ns = now_ns
        silent = 0.0
        if connected:
            since = max(t for t in (self.connected_ns, self.imu_ns, 0) if t is not None)
            silent = (now_ns - since) / 1e9
        missing = connected and silent > self.imu_timeout_s
        imu_changed = missing != self.imu_missing
        self.imu_missing = missing
        return LinkWatch(connected, connection_changed, age, missing, imu_changed, silent)

    def state(self, last_error: str = '') -> tuple[str, str]:
        """(``'ok'``, ``'warn'`` or ``'error'``, message) of the link for the diagnostics."""
        if self.connected and self.imu_missing:
            return 'warn', 'connected, no IMU frames'
        if self.connected:
            return 'ok', 'connected'
        if self.port_open:
            return 'warn', 'port open, no board heartbeat'
        return 'error', f'port not open: {last_error}'

    # ------------------------------------------------------------------ host side
    def servo_command_in(self, armed: bool, now_ns: int) -> bool:
        """A forwarded ``servo/command``; True if its ``armed`` changed the arm request (the node
        then sends a HEARTBEAT at once, ahead of the SERVO_CMD, so the board arms on that command)."""
        changed = self.arm_request != bool(armed)
        self.arm_request = bool(armed)
        self.last_servo_ns = now_ns
        return changed

    def host_armed(self, now_ns: int) -> bool:
        """The arm request of the host HEARTBEAT: armed commands that keep coming."""
        return (self.arm_request and self.last_servo_ns is not None
                and now_ns - self.last_servo_ns <= self.connection_timeout_s * 1e9)

    def host_uptime_ms(self, now_ns: int) -> int:
        """The host HEARTBEAT's ``uptime_ms`` (uint32, wraps)."""
        return ((now_ns - self.start_ns) // 1_000_000) % (1 << 32)


class LinkRates:
    """Frame and byte rates of the link over ``board/link``'s status period, from running counters."""

    def __init__(self, now_s: float):
        self._prev = (now_s, 0, 0, 0)   # t, frames_rx, bytes_rx, bytes_tx
        self.rates = (0.0, 0.0, 0.0)    # rx frames/s, rx bytes/s, tx bytes/s

    def update(self, now_s: float, frames_rx: int, bytes_rx: int, bytes_tx: int,
               period_s: float) -> tuple[float, float, float]:
        """The rates since the last update at least half a ``period_s`` ago (else the last ones)."""
        t0, f0, r0, x0 = self._prev
        dt = now_s - t0
        if dt >= 0.5 * period_s:
            self.rates = ((frames_rx - f0) / dt, (bytes_rx - r0) / dt, (bytes_tx - x0) / dt)
            self._prev = (now_s, frames_rx, bytes_rx, bytes_tx)
        return self.rates
