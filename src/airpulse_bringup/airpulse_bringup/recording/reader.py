"""Read AirPulse bags for offline analysis (no rclpy needed).

A bag is either a rosbag2-layout directory (``metadata.yaml`` plus one or more
``*.mcap`` split files, see ``../shared/notes/architecture.md`` "Recording") or
a single ``.mcap`` file. Messages are decoded with ``mcap_ros2``'s CDR decoder
from the schemas stored in the bag itself (profile ``ros2``, schema encoding
``ros2msg``), so a bag written by an older version of the message definitions
still decodes as it was recorded.

API:

- :func:`read_messages` ``(path, topics=None)`` -> iterator of
  ``(topic, msg, log_time_ns)`` in log-time order across all split files.
- :func:`load_topics` ``(path, topics)`` -> ``{topic: [(log_time_ns, msg), ...]}``.
- :func:`series` ``(path, topic, *fields)`` -> ``(t_s, values_field1, ...)``
  numpy arrays, with dotted field paths (``'header.stamp'``, ``'pitch_slow'``,
  ``'angle[0]'``); a ``builtin_interfaces/Time`` value becomes seconds.
- :func:`topic_names` ``(path)`` -> ``{topic: type_name}``.

Topic names are matched with or without the leading ``/`` (a recorder stores
``/attitude``; our code names it ``attitude``); results are keyed by the name
the caller asked for. A split file whose tail is truncated (recorder killed) is
read up to the last complete record rather than failing.
"""

from __future__ import annotations

import heapq
import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory

__all__ = ['BagReadError', 'bag_files', 'read_messages', 'load_topics', 'series', 'topic_names',
           'get_field', 'to_float']


class BagReadError(RuntimeError):
    """The path is not a readable bag, or a requested topic/field is missing."""


def bag_files(path: str | Path) -> list[Path]:
    """The ``.mcap`` files of a bag: the file itself, or every ``*.mcap`` in a
    rosbag2 directory (split files, in name order; ``metadata.yaml``'s
    ``relative_file_paths`` order when present)."""
    p = Path(path)
    if p.is_file():
        if p.suffix != '.mcap':
            raise BagReadError(f'{p}: not an .mcap file')
        return [p]
    if not p.is_dir():
        raise BagReadError(f'{p}: no such bag (neither a directory nor an .mcap file)')
    files = sorted(p.glob('*.mcap'))
    meta = p / 'metadata.yaml'
    if meta.is_file():
        try:
            import yaml

            info = yaml.safe_load(meta.read_text()) or {}
            rel = (info.get('rosbag2_bagfile_information') or {}).get('relative_file_paths') or []
            listed = [p / r for r in rel if (p / r).is_file()]
            files = listed + [f for f in files if f not in listed]
        except Exception:  # a broken metadata.yaml must not hide the data files
            pass
    if not files:
        raise BagReadError(f'{p}: bag directory holds no .mcap files')
    return files


def _norm(topic: str) -> str:
    return topic.lstrip('/')


def _iter_file(file: Path, wanted: set[str] | None) -> Iterator[tuple[int, str, Any]]:
    """(log_time_ns, channel topic, decoded msg) of one .mcap file, in log-time order."""
    factory = DecoderFactory()
    decoders: dict[int, Any] = {}

    def decode(schema, channel, message):
        dec = decoders.get(channel.id)
        if dec is None:
            if schema is None:
                raise BagReadError(f'{file}: topic {channel.topic!r} has no schema; cannot decode')
            dec = factory.decoder_for(channel.message_encoding, schema)
            if dec is None:
                raise BagReadError(f'{file}: no decoder for topic {channel.topic!r} '
                                   f'(encoding {channel.message_encoding!r}, schema {schema.encoding!r})')
            decoders[channel.id] = dec
        return dec(message.data)

    with open(file, 'rb') as fh:
        reader = make_reader(fh)
        try:
            summary = reader.get_summary()
        except Exception:  # truncated file: no usable summary section
            summary = None
        if summary is not None and summary.chunk_indexes:
            topics = None
            if wanted is not None:
                topics = [c.topic for c in summary.channels.values() if _norm(c.topic) in wanted]
                if not topics:
                    return
            for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                yield message.log_time, channel.topic, decode(schema, channel, message)
            return
        # No index (unfinished/truncated recording): stream records up to the damage.
        fh.seek(0)
        rows = []
        try:
            for schema, channel, message in NonSeekingReader(fh).iter_messages(log_time_order=False):
                if wanted is None or _norm(channel.topic) in wanted:
                    rows.append((message.log_time, channel.topic, schema, channel, message))
        except (McapError, EOFError, ValueError, OSError):
            pass  # keep what was complete before the truncation
        rows.sort(key=lambda r: r[0])
        for t, topic, schema, channel, message in rows:
            yield t, topic, decode(schema, channel, message)


def read_messages(path: str | Path, topics: Iterable[str] | str | None = None
                  ) -> Iterator[tuple[str, Any, int]]:
    """Yield ``(topic, msg, log_time_ns)`` for every message of the bag (optionally
    only ``topics``), merged in log-time order over all split files. ``topic`` is the
    caller's spelling when ``topics`` is given, else the recorded name."""
    asked: dict[str, str] | None = None
    if topics is not None:
        if isinstance(topics, str):
            topics = [topics]
        asked = {_norm(t): t for t in topics}
    wanted = set(asked) if asked is not None else None
    streams = [_iter_file(f, wanted) for f in bag_files(path)]
    for t, topic, msg in heapq.merge(*streams, key=lambda r: r[0]):
        yield (asked[_norm(topic)] if asked is not None else topic), msg, t


def topic_names(path: str | Path) -> dict[str, str]:
    """``{recorded topic: message type}`` of every channel in the bag."""
    out: dict[str, str] = {}
    for f in bag_files(path):
        with open(f, 'rb') as fh:
            try:
                summary = make_reader(fh).get_summary()
            except Exception:
                summary = None
            if summary is not None:
                for c in summary.channels.values():
                    s = summary.schemas.get(c.schema_id)
                    out[c.topic] = s.name if s is not None else ''
                continue
            fh.seek(0)
            try:
                from mcap.records import Channel, Schema
                from mcap.stream_reader import StreamReader

                schemas: dict[int, str] = {}
                for rec in StreamReader(fh, skip_magic=False).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Channel):
                        out[rec.topic] = schemas.get(rec.schema_id, '')
            except (McapError, EOFError, ValueError, OSError):
                pass
    return out


def load_topics(path: str | Path, topics: Iterable[str] | str) -> dict[str, list[tuple[int, Any]]]:
    """``{topic: [(log_time_ns, msg), ...]}`` for the requested topics (each present
    key, even when empty)."""
    if isinstance(topics, str):
        topics = [topics]
    topics = list(topics)
    out: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
    for topic, msg, t in read_messages(path, topics):
        out[topic].append((t, msg))
    return out


_TOKEN = re.compile(r'([A-Za-z_][A-Za-z0-9_]*)|\[(-?\d+)\]')


def _parse_path(field: str) -> list[str | int]:
    parts: list[str | int] = []
    for chunk in field.split('.'):
        pos = 0
        for m in _TOKEN.finditer(chunk):
            if m.start() != pos:
                break
            parts.append(m.group(1) if m.group(1) is not None else int(m.group(2)))
            pos = m.end()
        if pos != len(chunk) or not chunk:
            raise BagReadError(f'bad field path {field!r}')
    return parts


def get_field(msg: Any, field: str) -> Any:
    """The value at a dotted field path, e.g. ``'header.stamp'``, ``'angle[0]'``."""
    value = msg
    for part in _parse_path(field):
        try:
            value = value[part] if isinstance(part, int) else getattr(value, part)
        except (AttributeError, IndexError, TypeError) as exc:
            raise BagReadError(f'message {type(msg).__name__} has no field {field!r} ({exc})') from None
    return value


def to_float(value: Any) -> float:
    """A message value as a float; ``builtin_interfaces/Time`` or ``Duration`` becomes seconds."""
    if hasattr(value, 'sec') and hasattr(value, 'nanosec'):
        return float(value.sec) + 1e-9 * float(value.nanosec)
    return float(value)


def series(path: str | Path, topic: str, *fields: str, time: str = 'log'
           ) -> tuple[np.ndarray, ...]:
    """``(t_s, values_field1, values_field2, ...)`` of one topic as float arrays.

    ``t_s`` is the log time in seconds (``time='log'``) or the ``header.stamp``
    (``time='header'``). Raises :class:`BagReadError` when the topic has no
    messages or a field is missing.
    """
    rows = load_topics(path, [topic])[topic]
    if not rows:
        have = ', '.join(sorted(topic_names(path))) or 'none'
        raise BagReadError(f'{path}: no messages on topic {topic!r} (topics in the bag: {have})')
    if time == 'log':
        t = np.array([r[0] for r in rows], dtype=np.int64) * 1e-9
    elif time == 'header':
        t = np.array([to_float(get_field(r[1], 'header.stamp')) for r in rows])
    else:
        raise ValueError(f"time must be 'log' or 'header', not {time!r}")
    out = [t]
    for f in fields:
        out.append(np.array([to_float(get_field(r[1], f)) for r in rows], dtype=float))
    return tuple(out)
