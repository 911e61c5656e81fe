"""Crash repair of a bag: ``repair(path)`` (``airpulse bag repair``).

A recorder killed mid-flight leaves its last ``.mcap`` file without a summary
section (docs/architecture.md, "Recording"); :func:`repair` rewrites such a file
with every complete chunk and a summary and rebuilds ``metadata.yaml``.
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
from airpulse_bringup.recording.writer import PROFILE, write_metadata_file

__all__ = ['repair']


def _recover_file(path: Path) -> tuple[int, bool]:
    """Rewrite a truncated MCAP file with every complete chunk and a summary.

    Returns (messages kept, whether the file was truncated mid-record).
    """
    tmp = path.with_name(path.name + '.repair')
    kept = 0
    truncated = False
    with open(path, 'rb') as src, open(tmp, 'wb') as dst:
        writer = Writer(dst, compression=CompressionType.ZSTD)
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
                    schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel):
                start()
                if record.id not in channel_ids:
                    if record.schema_id and record.schema_id not in schema_ids:
                        pending_channels[record.id] = record
                        return
                    channel_ids[record.id] = writer.register_channel(
                        record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0),
                        dict(record.metadata))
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
        writer.finish()
        dst.flush()
        os.fsync(dst.fileno())
    os.replace(tmp, path)
    return kept, truncated


def repair(path: str | os.PathLike, *, log=print) -> dict[str, Any]:
    """Make a bag readable after its writer was killed; returns the new metadata.

    Every MCAP file without a summary section (the one being written when the
    recorder died) is rewritten with all its complete chunks and a summary (the
    open chunk, at most ``chunk_duration_s`` of data, is lost); ``metadata.yaml``
    is then rebuilt from the files' summaries, like ``ros2 bag reindex``.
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
        else:
            log(f'{f.name}: complete')
    meta = scan(path)
    old = path / 'metadata.yaml'
    if old.is_file():
        try:
            old_meta = yaml.safe_load(old.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
            meta['rosbag2_bagfile_information']['custom_data'] = old_meta.get('custom_data')
        except (yaml.YAMLError, OSError, KeyError, TypeError, AttributeError) as exc:
            log(f'metadata.yaml: old custom_data unreadable ({exc}); rebuilt without it')
    write_metadata_file(path, meta)
    log(f'metadata.yaml: {meta["rosbag2_bagfile_information"]["message_count"]} messages in '
        f'{len(files)} file(s)')
    return meta['rosbag2_bagfile_information']
