"""The rosbag2-compatible MCAP bag writer (:class:`BagWriter`).

A bag is a directory in rosbag2's layout (docs/architecture.md, "Recording")::

    <bag>/metadata.yaml        rosbag2_bagfile_information, version 9, storage mcap
    <bag>/<bag>_0.mcap         profile ros2, schemas ros2msg, messages cdr
    <bag>/<bag>_1.mcap ...     further files when split by size or duration

Each MCAP file has one ``ros2msg`` schema per type (the full concatenated
definition of :mod:`airpulse_bringup.recording.msgdefs`), one channel per topic with
``offered_qos_profiles`` (and ``topic_type_hash``) metadata, chunks
(uncompressed by default, as rosbag2_storage_mcap writes them; zstd or lz4 on
request), a data-section CRC and a summary section. As rosbag2 does, a topic's
``offered_qos_profiles`` are those of the publishers present when the topic
was added, and the very same list goes to the MCAP channel and to
``metadata.yaml`` (rosbags pairs the two on it; publishers that join later do
not change it). Each file ends with the metadata record ``rosbag2`` exactly as
rosbag2_storage_mcap writes it: ``{serialized_metadata: <YAML of the bare
bag-information map, version first>}``. Chunks are closed by size (``chunk_size``) and
by age (``chunk_duration_s``, measured both in log time and on the wall clock),
so a killed writer loses at most the open chunk, about one second at default
settings; :func:`airpulse_bringup.recording.repair.repair` rewrites such a file with a summary and rebuilds
``metadata.yaml``. Such a bag opens in Foxglove, ``ros2 bag`` and ``rosbags``.

The module needs no ROS: messages are written as CDR bytes. Only
:meth:`BagWriter.write_message` takes an rclpy message (serialized with zero
padding, :mod:`airpulse_bringup.recording.cdr`).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import yaml
from mcap.writer import CompressionType, Writer

from airpulse_bringup.recording import cdr, msgdefs
from airpulse_bringup.recording.errors import BagError

__all__ = [
    'BagWriter', 'DEFAULT_CHUNK_DURATION_S', 'DEFAULT_CHUNK_SIZE', 'METADATA_VERSION', 'PROFILE',
    'ROS_DISTRO', 'metadata_dict', 'rosbag2_metadata_record', 'topic_name', 'write_metadata_file',
]

METADATA_VERSION = 9
ROS_DISTRO = 'kilted'
PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
# rosbag2's MCAP default chunk size is 768 KiB; the age limit keeps crash loss to about a second
DEFAULT_CHUNK_SIZE = 768 * 1024
DEFAULT_CHUNK_DURATION_S = 1.0
_MESSAGE_RECORD_OVERHEAD = 31  # opcode + length + channel id, sequence, log time, publish time
_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4, 'none': CompressionType.NONE,
                '': CompressionType.NONE}


def _library() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        mcap_version = version('mcap')
    except PackageNotFoundError:  # pragma: no cover - mcap imported from a source tree
        mcap_version = 'unknown'
    return (f'airpulse_bringup.recording.writer (rosbag2 layout, ros_distro {ROS_DISTRO}); '
            f'python mcap {mcap_version}')


def topic_name(name: str) -> str:
    """The absolute topic name a bag stores ('imu/data_raw' -> '/imu/data_raw'), as rosbag2 records it."""
    name = name.strip()
    if not name or name == '/':
        raise ValueError(f'empty topic name {name!r}')
    return name if name.startswith('/') else '/' + name


def _full_type(type_name: str) -> str:
    pkg, name = msgdefs.normalize_type(type_name)
    return f'{pkg}/msg/{name}'


@dataclass
class _Topic:
    name: str
    type_name: str
    offered_qos_profiles: str
    definition: str
    type_hash: str
    count: int = 0


@dataclass
class _FileInfo:
    path: str
    start_ns: int | None = None
    end_ns: int | None = None
    count: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def add(self, t: int) -> None:
        self.count += 1
        self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
        self.end_ns = t if self.end_ns is None else max(self.end_ns, t)


class BagWriter:
    """Write a rosbag2 bag directory of MCAP files.

    ``path``: the bag directory (created; refused if it exists and is not empty).
    ``compression``: MCAP chunk compression, 'none' (rosbag2_storage_mcap's default), 'zstd' (as its
    ``zstd_fast``/``zstd_small`` presets) or 'lz4'.
    ``chunk_size``: bytes of uncompressed messages after which a chunk is written.
    ``chunk_duration_s``: a chunk is also written once it holds this much log time or has been
    open this long on the wall clock (0: size only). This bounds what a SIGKILL loses.
    ``split_size_bytes`` / ``split_duration_s``: start ``<bag>_<n+1>.mcap`` when the current file
    reaches this size or log-time span (0: never).
    ``custom_data``: string map stored as ``custom_data`` in metadata.yaml.

    Thread-safe. Use as a context manager or call :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = 'none',
                 chunk_size: int = DEFAULT_CHUNK_SIZE, chunk_duration_s: float = DEFAULT_CHUNK_DURATION_S,
                 split_size_bytes: int = 0, split_duration_s: float = 0.0,
                 custom_data: dict[str, str] | None = None):
        if compression not in _COMPRESSION:
            raise ValueError(f'compression {compression!r} not one of zstd, lz4, none')
        if chunk_size <= 0:
            raise ValueError(f'chunk_size {chunk_size!r} must be > 0 bytes')
        if chunk_duration_s < 0 or split_duration_s < 0 or split_size_bytes < 0:
            raise ValueError('chunk_duration_s, split_size_bytes and split_duration_s must be >= 0')
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise FileExistsError(f'bag {self.path} already exists and is not an empty directory')
        self.path.mkdir(parents=True, exist_ok=True)
        self.name = self.path.name
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.chunk_duration_ns = int(chunk_duration_s * 1e9)
        self.split_size_bytes = int(split_size_bytes)
        self.split_duration_ns = int(split_duration_s * 1e9)
        self.custom_data = dict(custom_data or {})
        self._lock = threading.RLock()
        # fsync each finished file: durable against a power loss; off when the process must end at
        # once (its parent died): the page cache still writes everything out
        self.sync = True
        self._topics: dict[str, _Topic] = {}
        self._files: list[_FileInfo] = []
        self._closed = False
        self._stream: BinaryIO | None = None
        self._writer: Writer | None = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._open_file()

    # ---- files -------------------------------------------------------------------------------

    def _open_file(self) -> None:
        index = len(self._files)
        rel = f'{self.name}_{index}.mcap'
        stream = self._stream = open(self.path / rel, 'wb')  # noqa: SIM115 - closed in _close_file
        self._writer = Writer(stream, chunk_size=self.chunk_size,
                              compression=_COMPRESSION[self.compression], enable_data_crcs=True)
        self._writer.start(profile=PROFILE, library=_library())
        self._files.append(_FileInfo(rel))
        self._schema_ids = {}
        self._channel_ids = {}
        for topic in self._topics.values():
            self._register(topic)
        self._reset_chunk()

    def _close_file(self) -> None:
        assert self._writer is not None and self._stream is not None
        self._writer.add_metadata('rosbag2', rosbag2_metadata_record(self._metadata()))
        self._writer.finish()
        self._stream.flush()
        if self.sync:
            os.fsync(self._stream.fileno())
        self._stream.close()
        self._writer = None
        self._stream = None

    def _register(self, topic: _Topic) -> None:
        assert self._writer is not None
        if topic.type_name not in self._schema_ids:
            self._schema_ids[topic.type_name] = self._writer.register_schema(
                name=topic.type_name, encoding=SCHEMA_ENCODING, data=topic.definition.encode('utf-8'))
        self._channel_ids[topic.name] = self._writer.register_channel(
            topic=topic.name, message_encoding=MESSAGE_ENCODING, schema_id=self._schema_ids[topic.type_name],
            metadata={'offered_qos_profiles': topic.offered_qos_profiles, 'topic_type_hash': topic.type_hash})

    def _reset_chunk(self) -> None:
        self._chunk_bytes = 0
        self._chunk_first_log: int | None = None
        self._chunk_opened_wall = time.monotonic()

    def _split(self) -> None:
        self._close_file()
        self._write_metadata()
        self._open_file()

    # ---- API ---------------------------------------------------------------------------------

    def add_topic(self, name: str, type_name: str, offered_qos_profiles: str | Iterable[Any] = '',
                  definition: str | None = None) -> None:
        """Register topic ``name`` of ``type_name`` ('pkg/msg/Type' or 'pkg/Type').

        ``offered_qos_profiles``: the rosbag2 YAML text (see :func:`msgdefs.qos_profiles_yaml`)
        or a list of QoS profiles / dicts to convert. ``definition``: the ros2msg text; looked
        up with :func:`msgdefs.definition_text` when None (empty, with a warning, if not found).
        Adding a topic again with the same type is a no-op; with another type, ValueError.
        Topic names are stored absolute (see :func:`topic_name`).
        """
        name = topic_name(name)
        full = _full_type(type_name)
        if not isinstance(offered_qos_profiles, str):
            offered_qos_profiles = msgdefs.qos_profiles_yaml(offered_qos_profiles)
        with self._lock:
            self._check_open()
            known = self._topics.get(name)
            if known is not None:
                if known.type_name != full:
                    raise ValueError(f'topic {name!r} already recorded as {known.type_name}, not {full}')
                return
            if definition is None:
                try:
                    definition = msgdefs.definition_text(full)
                except msgdefs.DefinitionNotFoundError as exc:
                    print(f'[WARN] bag: {exc}; recording {name} without a schema text', file=sys.stderr)
                    definition = ''
            topic = _Topic(name, full, offered_qos_profiles, definition, msgdefs.type_description_hash(full))
            self._topics[name] = topic
            self._register(topic)

    def has_topic(self, name: str) -> bool:
        with self._lock:
            return topic_name(name) in self._topics

    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> type name of every registered topic."""
        with self._lock:
            return {t.name: t.type_name for t in self._topics.values()}

    @property
    def message_count(self) -> int:
        with self._lock:
            return sum(t.count for t in self._topics.values())

    def topic_counts(self) -> dict[str, int]:
        with self._lock:
            return {t.name: t.count for t in self._topics.values()}

    def write(self, topic: str, cdr: bytes, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        """Append one CDR-serialized message of a registered ``topic`` (times in ns since the epoch)."""
        log_time_ns = int(log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        with self._lock:
            self._check_open()
            t = self._topics.get(topic)
            if t is None:
                topic = topic_name(topic)
                t = self._topics.get(topic)
            if t is None:
                raise KeyError(f'topic {topic!r} was not added to the bag (add_topic first)')
            current = self._files[-1]
            assert self._stream is not None
            size = self._stream.tell() + self._chunk_bytes
            if current.count and current.start_ns is not None and (
                    (self.split_duration_ns and log_time_ns - current.start_ns >= self.split_duration_ns)
                    or (self.split_size_bytes and size >= self.split_size_bytes)):
                self._split()
                current = self._files[-1]
            assert self._writer is not None
            # close the open chunk first if this message would make it span chunk_duration_s
            if (self._chunk_first_log is not None and self.chunk_duration_ns
                    and abs(log_time_ns - self._chunk_first_log) >= self.chunk_duration_ns):
                self._flush()
            else:
                self.flush_if_due()
            self._writer.add_message(self._channel_ids[topic], log_time=log_time_ns, data=cdr,
                                     publish_time=publish_time_ns, sequence=int(sequence) & 0xFFFFFFFF)
            t.count += 1
            current.add(log_time_ns)
            self._chunk_bytes += len(cdr) + _MESSAGE_RECORD_OVERHEAD
            if self._chunk_bytes > self.chunk_size:  # the mcap writer has just closed the chunk
                self._reset_chunk()
            elif self._chunk_first_log is None:
                self._chunk_first_log = log_time_ns

    def write_message(self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None,
                      offered_qos_profiles: str | Iterable[Any] = '') -> None:
        """Serialize an rclpy message (zero CDR padding) and :meth:`write` it, adding the topic on
        first use."""
        type_name = cdr.type_name_of(msg)
        if not self.has_topic(topic):
            self.add_topic(topic, type_name, offered_qos_profiles)
        self.write(topic, cdr.serialize(msg, type_name), log_time_ns, publish_time_ns)

    def flush_if_due(self) -> bool:
        """Write the open chunk if it has been open ``chunk_duration_s`` on the wall clock."""
        with self._lock:
            if (self._writer is not None and self.chunk_duration_ns and self._chunk_bytes
                    and (time.monotonic() - self._chunk_opened_wall) * 1e9 >= self.chunk_duration_ns):
                self._flush()
                return True
            return False

    def flush(self) -> None:
        """Write the open chunk (if any) and flush the file to the operating system."""
        with self._lock:
            if self._writer is not None:
                self._flush()

    def _flush(self) -> None:
        assert self._writer is not None
        self._writer.flush()
        self._reset_chunk()

    def close(self) -> dict[str, Any]:
        """Finish the current file (summary section) and write metadata.yaml; returns its content."""
        with self._lock:
            if not self._closed:
                self._close_file()
                self._closed = True
                self._write_metadata()
            return self._metadata()

    def abandon(self) -> None:
        """Close the current file as it is, without a summary (after a write failed, e.g. a full
        disk: the file holds every chunk written before and ``airpulse bag repair`` restores it)."""
        with self._lock:
            self._closed = True
            stream, self._stream, self._writer = self._stream, None, None
            if stream is not None:
                try:
                    stream.close()
                except OSError:
                    pass  # the buffered tail could not be written either: repair drops it

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'bag {self.path} is closed')

    # ---- metadata ----------------------------------------------------------------------------

    def _metadata(self) -> dict[str, Any]:
        topics = [(t.name, t.type_name, t.offered_qos_profiles, t.type_hash, t.count)
                  for t in self._topics.values()]
        files = [(f.path, f.start_ns, f.end_ns, f.count) for f in self._files]
        return metadata_dict(topics, files, self.custom_data)

    def _write_metadata(self) -> None:
        write_metadata_file(self.path, self._metadata())


def metadata_dict(topics: list[tuple[str, str, str, str, int]],
                   files: list[tuple[str, int | None, int | None, int]],
                   custom_data: dict[str, str] | None) -> dict[str, Any]:
    """The rosbag2 metadata.yaml content (version 9) for ``topics`` and ``files``."""
    starts = [s for _, s, _, c in files if s is not None and c]
    ends = [e for _, _, e, c in files if e is not None and c]
    start = min(starts) if starts else 0
    duration = (max(ends) - start) if ends else 0
    info = {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': int(duration)},
        'starting_time': {'nanoseconds_since_epoch': int(start)},
        'message_count': int(sum(c for *_, c in files)),
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': name,
                    'type': type_name,
                    'serialization_format': MESSAGE_ENCODING,
                    'offered_qos_profiles': (yaml.safe_load(qos) or []) if qos else [],
                    'type_description_hash': type_hash,
                },
                'message_count': int(count),
            }
            for name, type_name, qos, type_hash, count in topics
        ],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [p for p, *_ in files],
        'files': [
            {
                'path': p,
                'starting_time': {'nanoseconds_since_epoch': int(s or 0)},
                'duration': {'nanoseconds': int((e - s) if (s is not None and e is not None) else 0)},
                'message_count': int(c),
            }
            for p, s, e, c in files
        ],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ROS_DISTRO,
    }
    return {'rosbag2_bagfile_information': info}


def rosbag2_metadata_record(metadata: dict[str, Any]) -> dict[str, str]:
    """The MCAP metadata record ``rosbag2`` for ``metadata`` (the metadata.yaml content), as
    rosbag2_storage_mcap's ``update_metadata`` writes it: one key ``serialized_metadata``, the YAML
    of the bare bag-information map (``version`` at the top, no ``rosbag2_bagfile_information``
    wrapper), which its ``read_metadata`` decodes with ``node["version"]``."""
    info = metadata.get('rosbag2_bagfile_information', metadata)
    return {'serialized_metadata': yaml.safe_dump(info, sort_keys=False, default_flow_style=False)}


def write_metadata_file(path: Path, metadata: dict[str, Any]) -> None:
    tmp = path / 'metadata.yaml.tmp'
    try:
        tmp.write_text(yaml.safe_dump(metadata, sort_keys=False, default_flow_style=False), encoding='utf-8')
        os.replace(tmp, path / 'metadata.yaml')
    except BaseException:
        tmp.unlink(missing_ok=True)  # no debris (e.g. a full disk)
        raise
