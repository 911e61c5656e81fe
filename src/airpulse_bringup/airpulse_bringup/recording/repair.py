"""Crash repair of a bag: ``repair(path)`` (``airpulse bag repair``).

A recorder killed mid-flight leaves its last ``.mcap`` file without a summary
section (docs/architecture.md, "Recording"); :func:`repair` rewrites such a file
with every complete chunk and a summary and rebuilds ``metadata.yaml``. Bags of
the earlier form (a channel's ``offered_qos_profiles`` not the list in
metadata.yaml, so rosbags dropped the topic; the ``rosbag2`` metadata record
wrapped in ``rosbag2_bagfile_information``, which rosbag2 cannot decode; no
data-section CRC) are rewritten into the current form, with their messages
unchanged.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from airpulse_bringup.recording.errors import BagError
from airpulse_bringup.recording.reader import DAMAGED, bag_files, scan, summary_of
from airpulse_bringup.recording.writer import PROFILE, rosbag2_metadata_record, write_metadata_file

__all__ = ['repair']


_COMPRESSIONS = {'': CompressionType.NONE, 'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}


def _chunk_compression(path: Path) -> CompressionType:
    """The compression of the file's first chunk (none if it has no chunk)."""
    try:
        with open(path, 'rb') as src:
            for record in StreamReader(src, emit_chunks=True, record_size_limit=2**31).records:
                if isinstance(record, Chunk):
                    return _COMPRESSIONS.get(record.compression, CompressionType.ZSTD)
    except DAMAGED:
        pass
    return CompressionType.NONE


def _recover_file(path: Path, metadata: dict[str, Any] | None = None) -> tuple[int, bool]:
    """Rewrite an MCAP file with every complete chunk, a data-section CRC and a summary.

    With ``metadata`` (the metadata.yaml content), every channel's ``offered_qos_profiles``
    becomes that of its topic in ``metadata`` and the ``rosbag2`` metadata record is written
    from it. Chunks keep their compression. Returns (messages kept, whether the file was
    truncated mid-record).
    """
    tmp = path.with_name(path.name + '.repair')
    kept = 0
    truncated = False
    qos = {}
    if metadata is not None:
        for t in metadata['rosbag2_bagfile_information']['topics_with_message_count']:
            md = t['topic_metadata']
            qos[md['name']] = _qos_text(md.get('offered_qos_profiles') or [])
    try:
        with open(path, 'rb') as src, open(tmp, 'wb') as dst:
            writer = Writer(dst, compression=_chunk_compression(path), enable_data_crcs=True)
            started = False
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            pending_channels: dict[int, Channel] = {}

            def start(profile: str = PROFILE, library: str = '') -> None:
                nonlocal started
                if not started:
                    library = (library + '; repaired by airpulse bag repair').lstrip('; ')
                    writer.start(profile=profile, library=library)
                    started = True

            def handle(record) -> None:
                nonlocal kept
                if isinstance(record, Header):
                    start(record.profile, record.library)
                elif isinstance(record, Schema):
                    start()
                    if record.id not in schema_ids:
                        schema_ids[record.id] = writer.register_schema(record.name, record.encoding,
                                                                       record.data)
                elif isinstance(record, Channel):
                    start()
                    if record.id not in channel_ids:
                        if record.schema_id and record.schema_id not in schema_ids:
                            pending_channels[record.id] = record
                            return
                        channel_metadata = dict(record.metadata)
                        if record.topic in qos:
                            channel_metadata['offered_qos_profiles'] = qos[record.topic]
                        channel_ids[record.id] = writer.register_channel(
                            record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0),
                            channel_metadata)
                elif isinstance(record, Message):
                    start()
                    if record.channel_id not in channel_ids and record.channel_id in pending_channels:
                        handle(pending_channels.pop(record.channel_id))
                    if record.channel_id in channel_ids:
                        writer.add_message(channel_ids[record.channel_id], record.log_time, record.data,
                                           record.publish_time, record.sequence)
                        kept += 1
                elif isinstance(record, Metadata):
                    start()
                    if record.name != 'rosbag2':
                        writer.add_metadata(record.name, dict(record.metadata))

            try:
                for record in StreamReader(src, emit_chunks=True, record_size_limit=2**31).records:
                    if isinstance(record, Chunk):
                        try:
                            inner = breakup_chunk(record, validate_crc=True)
                        except DAMAGED:  # a corrupt chunk (bad CRC, cut short): drop it, keep going
                            truncated = True
                            continue
                        for r in inner:
                            handle(r)
                    else:
                        handle(record)
            except DAMAGED:  # the truncated tail (EndOfFile, struct errors, bad magic)
                truncated = True
            start()
            if metadata is not None:
                writer.add_metadata('rosbag2', rosbag2_metadata_record(metadata))
            writer.finish()
            dst.flush()
            os.fsync(dst.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # no debris beside the bag (e.g. a full disk), the original untouched
        raise
    return kept, truncated


def _qos_text(profiles: list) -> str:
    """A channel's ``offered_qos_profiles`` text for the parsed metadata.yaml list."""
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).strip() if profiles else ''


def _in_current_form(path: Path, metadata: dict[str, Any]) -> bool:
    """Whether a complete file already has the data CRC, the channels' QoS of ``metadata`` and
    its ``rosbag2`` metadata record in rosbag2's form, equal to ``metadata``."""
    from mcap.records import DataEnd

    info = metadata['rosbag2_bagfile_information']
    qos = {t['topic_metadata']['name']: t['topic_metadata'].get('offered_qos_profiles') or []
           for t in info['topics_with_message_count']}
    record_ok = crc_ok = False
    try:
        with open(path, 'rb') as src:
            for record in StreamReader(src, emit_chunks=True, record_size_limit=2**31).records:
                if isinstance(record, Channel):
                    text = record.metadata.get('offered_qos_profiles', '')
                    if (yaml.safe_load(text) or []) != qos.get(record.topic, []):
                        return False
                elif isinstance(record, Metadata) and record.name == 'rosbag2':
                    data = yaml.safe_load(record.metadata.get('serialized_metadata') or '') or {}
                    record_ok = (set(record.metadata) == {'serialized_metadata'}
                                 and next(iter(data), None) == 'version' and data == info)
                elif isinstance(record, DataEnd):
                    crc_ok = record.data_section_crc != 0
    except DAMAGED:
        return False
    return record_ok and crc_ok


def repair(path: str | os.PathLike, *, log=print) -> dict[str, Any]:
    """Make a bag readable after its writer was killed, or written in an earlier form; returns
    the new metadata.

    Every MCAP file without a summary section (the one being written when the
    recorder died) is rewritten with all its complete chunks and a summary (the
    open chunk, at most ``chunk_duration_s`` of data, is lost); ``metadata.yaml``
    is then rebuilt from the files' summaries, like ``ros2 bag reindex``, and
    every file not in the current form (see the module docstring) is rewritten
    with the channels' QoS and the ``rosbag2`` record of that metadata.
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f'no bag directory at {path}')
    files = bag_files(path)
    for f in files:
        if summary_of(f) is None:
            kept, truncated = _recover_file(f)
            log(f'{f.name}: rewrote with summary, {kept} messages recovered'
                + (' (truncated tail dropped)' if truncated else ''))
    meta = scan(path)
    old = path / 'metadata.yaml'
    if old.is_file():
        try:
            old_meta = yaml.safe_load(old.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
            meta['rosbag2_bagfile_information']['custom_data'] = old_meta.get('custom_data')
        except (yaml.YAMLError, OSError, KeyError, TypeError, AttributeError) as exc:
            log(f'metadata.yaml: old custom_data unreadable ({exc}); rebuilt without it')
    for f in files:
        if _in_current_form(f, meta):
            log(f'{f.name}: complete')
        else:
            kept, _ = _recover_file(f, meta)
            log(f'{f.name}: rewrote in the current form (channel QoS as metadata.yaml, rosbag2 record, '
                f'data CRC), {kept} messages')
    write_metadata_file(path, meta)
    log(f'metadata.yaml: {meta["rosbag2_bagfile_information"]["message_count"]} messages in '
        f'{len(files)} file(s)')
    return meta['rosbag2_bagfile_information']
