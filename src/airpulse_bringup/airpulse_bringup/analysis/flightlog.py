"""One flight-log loader for every analysis tool: bags (ours, or made by ``airpulse import-csv``)
and legacy ground-station CSVs.

:data:`ROLES` is the one topic-fallback list: each role (``attitude``, ``modulation``,
``imu`` ...) names the topics that carry it, in order of preference; a bag imported
from a legacy log has ``legacy/attitude`` and ``legacy/modulation`` where a flight of
ours has ``attitude`` and ``control/modulation`` (docs/architecture.md, "Recording").

- :func:`open_log` ``(path, roles, topics)`` -> a :class:`FlightLog` for a bag (every
  topic of ``roles`` and ``topics`` read in one pass) or a
  :class:`~airpulse_bringup.analysis.legacy_log.LegacyLog` for a ``*.csv`` / ``*.csv.gz``.
- :meth:`FlightLog.pick` ``(role)`` -> ``(topic, [(log_time_ns, msg), ...])`` of the first
  topic of the role that has messages.
- :meth:`FlightLog.series` ``(role_or_topic, field)`` -> ``(topic, t_s, values)``: the
  header stamps when every message carries one, else the log times.

Every failure is an :class:`~airpulse_bringup.analysis.errors.AnalysisError`.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from airpulse_bringup.analysis.errors import AnalysisError
from airpulse_bringup.analysis.legacy_log import LegacyLog, is_legacy_csv, read_legacy_csv
from airpulse_bringup.recording import reader
from airpulse_bringup.recording.errors import BagError

__all__ = ['ROLES', 'FlightLog', 'open_log', 'stamp_s', 'times_s']

ROLES: dict[str, tuple[str, ...]] = {
    'attitude': ('attitude', 'legacy/attitude'),
    'setpoint': ('attitude/setpoint',),
    'status': ('control/status',),
    'modulation': ('control/modulation', 'legacy/modulation'),
    'servo': ('servo/command',),
    'power': ('board/power',),
    'imu': ('imu/data_raw',),
    'mag': ('imu/mag',),
    'cpg': ('cpg/state',),
    'baro': ('baro/pressure',),
    'link': ('board/link',),
}


def stamp_s(stamp: Any) -> float:
    """A ``builtin_interfaces/Time`` in seconds."""
    return reader.to_float(stamp)


class FlightLog:
    """The messages of one bag: the topics of the requested roles (and any extra topics),
    read once, in the bag's log-time order (:attr:`messages`) and per topic (:meth:`rows`)."""

    def __init__(self, path: str | Path, roles: Iterable[str] = tuple(ROLES), topics: Iterable[str] = ()):
        self.path = Path(path)
        try:
            self.present = {t.lstrip('/') for t in reader.topic_names(self.path)}
        except BagError as exc:
            raise AnalysisError(str(exc)) from None
        wanted: list[str] = []
        for name in [t for r in roles for t in ROLES[r]] + [t.lstrip('/') for t in topics]:
            if name in self.present and name not in wanted:
                wanted.append(name)
        self.messages: list[tuple[str, Any, int]] = []
        self._rows: dict[str, list[tuple[int, Any]]] = {t: [] for t in wanted}
        if wanted:
            try:
                for topic, msg, t in reader.read_messages(self.path, wanted):
                    self.messages.append((topic, msg, t))
                    self._rows[topic].append((t, msg))
            except BagError as exc:
                raise AnalysisError(str(exc)) from None

    @property
    def counts(self) -> dict[str, int]:
        """Messages read per topic."""
        return {t: len(v) for t, v in self._rows.items()}

    def describe_topics(self) -> str:
        return ', '.join(sorted(self.present)) or 'none'

    def rows(self, topic: str) -> list[tuple[int, Any]]:
        return self._rows.get(topic.lstrip('/'), [])

    def pick(self, role: str) -> tuple[str | None, list[tuple[int, Any]]]:
        """The first topic of ``role`` (a role of :data:`ROLES`, or a topic name) with messages."""
        for name in ROLES.get(role, (role,)):
            rows = self.rows(name)
            if rows:
                return name, rows
        return None, []

    def series(self, role: str, field: str) -> tuple[str, np.ndarray, np.ndarray]:
        """``(topic, t_s, values)`` of ``field`` on the first topic of ``role`` with messages."""
        topic, rows = self.pick(role)
        if topic is None:
            raise AnalysisError(f'{self.path}: no messages on {" or ".join(ROLES.get(role, (role,)))} '
                                f'(topics in the bag: {self.describe_topics()})')
        try:
            values = np.array([reader.to_float(reader.get_field(m, field)) for _, m in rows], dtype=float)
        except BagError as exc:
            raise AnalysisError(f'{self.path}: {topic}: {exc}') from None
        return topic, times_s(rows), values


def times_s(rows: list[tuple[int, Any]]) -> np.ndarray:
    """The header stamps [s] of ``rows`` when every message carries a nonzero one, else their log times."""
    try:
        stamps = np.array([stamp_s(m.header.stamp) for _, m in rows], dtype=float)
    except AttributeError:
        stamps = np.zeros(0)
    if len(stamps) == len(rows) and np.all(stamps > 0):
        return stamps
    return np.array([t for t, _ in rows], dtype=np.int64) * 1e-9


def open_log(path: str | Path, roles: Iterable[str] = tuple(ROLES), topics: Iterable[str] = ()
             ) -> FlightLog | LegacyLog:
    """A bag as a :class:`FlightLog`, a ``*.csv`` (or ``*.csv.gz``) as a :class:`LegacyLog`."""
    p = Path(path)
    if not p.exists():
        raise AnalysisError(f'{p}: no such file or bag directory')
    if p.is_file() and is_legacy_csv(p):
        return read_legacy_csv(p)
    return FlightLog(p, roles, topics)
