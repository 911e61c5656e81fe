"""Board TEXT before it reaches a log: sanitised and rate-limited per severity (ROS-free).

docs/protocol.md, section 4 (0x30 TEXT) and section 7: the host logs board TEXT
through its logger at the board's level. The text is the board's, so it is
untrusted input: a faulty or hostile board must neither forge log lines
(embedded newlines, carriage returns, ANSI escape sequences that recolour or
erase the terminal) nor flood the log (hundreds of FATAL lines per second).

- :func:`sanitize` escapes every non-printable character (control characters
  C0 and C1 including ESC and CSI, DEL, line and paragraph separators, format
  characters such as bidi overrides) as a Python-style escape (``\\n``,
  ``\\x1b``, ``\\u202e``): the line stays one line and shows what was sent.
- :class:`TextThrottle` admits at most ``rate`` lines per second per severity
  (token bucket, bursts up to ``burst``); a flood at one level never silences
  another. The lines it drops are counted per severity for a summary line.
"""

from __future__ import annotations

SEVERITIES = ('debug', 'info', 'warn', 'error', 'fatal')
"""Severity classes of TEXT levels, lowest first (Python/rclpy logging levels 10..50)."""

_NAMED_ESCAPES = {'\n': '\\n', '\r': '\\r', '\t': '\\t'}


def severity(level: int) -> str:
    """The severity class of a TEXT ``level`` (10 debug .. 50 fatal; in between rounds down)."""
    if level >= 50:
        return 'fatal'
    if level >= 40:
        return 'error'
    if level >= 30:
        return 'warn'
    if level >= 20:
        return 'info'
    return 'debug'


def _escape(c: str) -> str:
    if c in _NAMED_ESCAPES:
        return _NAMED_ESCAPES[c]
    n = ord(c)
    return f'\\x{n:02x}' if n < 0x100 else (f'\\u{n:04x}' if n < 0x10000 else f'\\U{n:08x}')


def sanitize(text: str) -> str:
    """``text`` with every non-printable character escaped (see the module docstring); one line."""
    if text.isprintable():
        return text
    return ''.join(c if c.isprintable() else _escape(c) for c in text)


class TextThrottle:
    """Token bucket per severity: ``rate`` lines/s sustained, ``burst`` at once."""

    def __init__(self, rate: float = 10.0, burst: int = 20):
        if not rate > 0.0 or burst < 1:
            raise ValueError(f'TextThrottle: rate must be > 0 and burst >= 1, got {rate!r}, {burst!r}')
        self.rate = float(rate)
        self.burst = float(burst)
        self._tokens = dict.fromkeys(SEVERITIES, self.burst)
        self._last: dict[str, float | None] = dict.fromkeys(SEVERITIES)
        self.suppressed = dict.fromkeys(SEVERITIES, 0)
        """Lines dropped per severity since the last :meth:`take_suppressed`."""
        self.suppressed_total = 0
        self.admitted_total = 0

    def admit(self, level: int, now: float) -> bool:
        """Whether a line at ``level`` arriving at ``now`` (monotonic seconds) may be logged."""
        sev = severity(level)
        last = self._last[sev]
        tokens = self._tokens[sev]
        if last is not None and now > last:
            tokens = min(self.burst, tokens + (now - last) * self.rate)
        self._last[sev] = now if last is None or now > last else last
        if tokens >= 1.0:
            self._tokens[sev] = tokens - 1.0
            self.admitted_total += 1
            return True
        self._tokens[sev] = tokens
        self.suppressed[sev] += 1
        self.suppressed_total += 1
        return False

    def take_suppressed(self) -> dict[str, int]:
        """Lines dropped per severity since the previous call (only the non-zero ones); resets them."""
        out = {s: n for s, n in self.suppressed.items() if n}
        for s in out:
            self.suppressed[s] = 0
        return out
