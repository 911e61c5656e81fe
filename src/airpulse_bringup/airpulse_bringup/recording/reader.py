"""Read AirPulse bags (no rclpy needed): the one place that lists, scans and decodes them.

A bag is either a rosbag2-layout directory (``metadata.yaml`` plus one or more
``<bag>_<n>.mcap`` split files, see docs/architecture.md "Recording") or a
single ``.mcap`` file. Messages are decoded with ``mcap_ros2``'s CDR decoder
from the schemas stored in the bag itself (profile ``ros2``, schema encoding
``ros2msg``), so a bag written by an older version of the message definitions
still decodes as it was recorded.

API:

- :func:`bag_files` ``(path)`` -> the bag's ``.mcap`` files in split order.
- :func:`read_messages` ``(path, topics=None)`` -> iterator of
  ``(topic, msg, log_time_ns)`` in log-time order across all split files.
- :func:`read_cdr_messages` ``(path, topics=None)`` -> the same, undecoded
  ``(topic, type_name, cdr, log_time_ns, publish_time_ns)``, file by file.
- :func:`load_topics` ``(path, topics)`` -> ``{topic: [(log_time_ns, msg), ...]}``.
- :func:`series` ``(path, topic, *fields)`` -> ``(t_s, values_field1, ...)``
  numpy arrays, with dotted field paths (``'header.stamp'``, ``'pitch_slow'``,
  ``'angle[0]'``); a ``builtin_interfaces/Time`` value becomes seconds.
- :func:`topic_names` ``(path)`` -> ``{topic: type_name}``.
- :func:`info` ``(path)`` -> the bag's ``rosbag2_bagfile_information``.

Topic names are matched with or without the leading ``/`` (a recorder stores
``/attitude``; our code names it ``attitude``); results are keyed by the name
the caller asked for. A split file whose tail is truncated (recorder killed) is
read up to the last complete record rather than failing. Every failure is a
:class:`~airpulse_bringup.recording.errors.BagError`.
"""

from __future__ import annotations

import heapq
import re
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from airpulse_bringup.recording import msgdefs, writer
from airpulse_bringup.recording.errors import BagError
from airpulse_bringup.recording.writer import topic_name

__all__ = ['BagError', 'bag_files', 'get_field', 'info', 'load_topics', 'read_cdr_messages', 'read_messages',
           'scan', 'series', 'summary_of', 'to_float', 'topic_names']

# What reading a damaged (truncated, killed-writer) MCAP file raises inside the mcap library.
DAMAGED = (McapError, OSError, ValueError, EOFError, AssertionError, IndexError, struct.error)

_INDEX = re.compile(r'_(\d+)\.mcap$')


def bag_files(path: str | Path) -> list[Path]:
    """The ``.mcap`` files of a bag: the file itself, or every ``*.mcap`` of a rosbag2
    directory in split order (the ``_<n>`` index rosbag2 and :class:`BagWriter` give
    them, numerically; files without one first, by name)."""
    p = Path(path)
    if p.is_file():
        if p.suffix != '.mcap':
            raise BagError(f'{p}: not an .mcap file')
        return [p]
    if not p.is_dir():
        raise BagError(f'{p}: no such bag (neither a directory nor an .mcap file)')

    def key(f: Path) -> tuple[int, str]:
        m = _INDEX.search(f.name)
        return (int(m.group(1)) if m else -1, f.name)
    files = sorted(p.glob('*.mcap'), key=key)
    if not files:
        raise BagError(f'{p}: bag directory holds no .mcap files')
    return files


def read_cdr_messages(path: str | Path, topics: Iterable[str] | None = None
                  ) -> Iterator[tuple[str, str, bytes, int, int]]:
    """Yield ``(topic, type_name, cdr, log_time_ns, publish_time_ns)`` of every message, file by file.

    Each file is read in log-time order, the files in :func:`bag_files` order; no decoding
    (:func:`read_messages` decodes).
    """
    wanted = None if topics is None else {topic_name(t) for t in topics}
    for f in bag_files(path):
        with open(f, 'rb') as stream:
            reader = make_reader(stream)
            for schema, channel, message in reader.iter_messages(topics=wanted, log_time_order=True):
                yield (channel.topic, schema.name if schema else '', message.data, message.log_time,
                       message.publish_time)


def summary_of(path: Path):
    """The MCAP summary of a finished file, or None if the file has none (truncated)."""
    try:
        with open(path, 'rb') as stream:
            summary = make_reader(stream).get_summary()
    except DAMAGED:
        return None
    if summary is None or summary.statistics is None:
        return None
    return summary


def _topics_of_summary(summary) -> list[tuple[str, str, str, str, int]]:
    counts = summary.statistics.channel_message_counts
    out = []
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        type_name = schema.name if schema else ''
        type_hash = ch.metadata.get('topic_type_hash', '')
        if not type_hash and type_name:
            try:
                type_hash = msgdefs.type_description_hash(type_name)
            except ValueError:
                type_hash = ''
        out.append((ch.topic, type_name, ch.metadata.get('offered_qos_profiles', ''), type_hash,
                    int(counts.get(cid, 0))))
    return out


def scan(path: str | Path) -> dict[str, Any]:
    """metadata.yaml content computed from the files' summaries (BagError if one has none)."""
    topics: dict[str, list] = {}
    files = []
    for f in bag_files(path):
        summary = summary_of(f)
        if summary is None:
            raise BagError(f'{f} has no summary section (recorder killed?); run `airpulse bag repair {path}`')
        st = summary.statistics
        n = st.message_count
        files.append((f.name, st.message_start_time if n else None, st.message_end_time if n else None, n))
        for name, type_name, qos, type_hash, count in _topics_of_summary(summary):
            if name in topics:
                topics[name][4] += count
            else:
                topics[name] = [name, type_name, qos, type_hash, count]
    return writer.metadata_dict([tuple(t) for t in topics.values()], files, None)


def info(path: str | Path) -> dict[str, Any]:
    """The bag's ``rosbag2_bagfile_information``: metadata.yaml, or computed from the files."""
    path = Path(path)
    meta = path / 'metadata.yaml' if path.is_dir() else None
    if meta is not None and meta.is_file():
        try:
            data = yaml.safe_load(meta.read_text(encoding='utf-8'))
        except UnicodeDecodeError as exc:
            raise BagError(f'{meta}: not a rosbag2 metadata file (not utf-8 text: {exc.reason} at byte '
                           f'{exc.start})') from None
        except yaml.YAMLError as exc:
            where = getattr(exc, 'problem_mark', None)
            line = f' at line {where.line + 1}' if where is not None else ''
            raise BagError(f'{meta}: not a rosbag2 metadata file (YAML error{line}: '
                           f'{getattr(exc, "problem", None) or exc})') from None
        info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
        missing = [k for k in ('starting_time', 'duration', 'message_count', 'relative_file_paths',
                               'topics_with_message_count')
                   if not isinstance(info, dict) or k not in info]
        if missing:
            raise BagError(f'{meta}: not a rosbag2 metadata file (no rosbag2_bagfile_information'
                           + ('' if info is None else ' ' + ', '.join(missing)) + ')')
        assert isinstance(info, dict)   # nothing missing: a dict with every key
        return info
    return scan(path)['rosbag2_bagfile_information']


# ---- decoding -----------------------------------------------------------------------------------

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
                raise BagError(f'{file}: topic {channel.topic!r} has no schema; cannot decode')
            dec = factory.decoder_for(channel.message_encoding, schema)
            if dec is None:
                raise BagError(f'{file}: no decoder for topic {channel.topic!r} '
                                   f'(encoding {channel.message_encoding!r}, schema {schema.encoding!r})')
            decoders[channel.id] = dec
        return dec(message.data)

    with open(file, 'rb') as fh:
        reader = make_reader(fh)
        try:
            summary = reader.get_summary()
        except DAMAGED:  # truncated file: no usable summary section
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
        except DAMAGED:
            pass  # keep what was complete before the truncation: the damage is the end of the data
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
            except DAMAGED:  # truncated file: no usable summary section
                summary = None
            if summary is not None:
                for c in summary.channels.values():
                    s = summary.schemas.get(c.schema_id)
                    out[c.topic] = s.name if s is not None else ''
                continue
            fh.seek(0)
            try:
                schemas: dict[int, str] = {}
                for rec in StreamReader(fh, skip_magic=False).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Channel):
                        out[rec.topic] = schemas.get(rec.schema_id, '')
            except DAMAGED:
                pass  # the channels announced before the damage are all there is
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
            raise BagError(f'bad field path {field!r}')
    return parts


def get_field(msg: Any, field: str) -> Any:
    """The value at a dotted field path, e.g. ``'header.stamp'``, ``'angle[0]'``."""
    value = msg
    for part in _parse_path(field):
        try:
            value = value[part] if isinstance(part, int) else getattr(value, part)
        except (AttributeError, IndexError, TypeError) as exc:
            raise BagError(f'message {type(msg).__name__} has no field {field!r} ({exc})') from None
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
    (``time='header'``). Raises :class:`BagError` when the topic has no
    messages or a field is missing.
    """
    rows = load_topics(path, [topic])[topic]
    if not rows:
        have = ', '.join(sorted(topic_names(path))) or 'none'
        raise BagError(f'{path}: no messages on topic {topic!r} (topics in the bag: {have})')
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
