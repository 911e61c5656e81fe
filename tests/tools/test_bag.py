"""bag: rosbag2-layout MCAP writer, read back by rosbags and mcap_ros2; repair and info."""

from __future__ import annotations

import math
import shutil
import zlib
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import qos_profile_sensor_data
from rosbags.highlevel import AnyReader

from airpulse_bringup.flight.cli import main as airpulse
from airpulse_bringup.recording import cli as bag_cli
from airpulse_bringup.recording import msgdefs, reader, repair, writer

T0 = 1_700_000_000_000_000_000


def _imu(i):
    from sensor_msgs.msg import Imu
    m = Imu()
    m.header.stamp.sec = 1000 + i
    m.header.frame_id = 'imu_link'
    m.angular_velocity.x = 0.01 * i
    m.linear_acceleration.z = 9.81
    m.orientation_covariance[0] = -1.0
    return m


def _modulation(i):
    from airpulse_msgs.msg import Modulation
    return Modulation(channel=Modulation.CHANNEL_STAR, armed=bool(i % 2), a_s=0.001 * i, delta_d=-0.002 * i)


def _write_sample(path, n=300, period_ns=10_000_000, **kw):
    with writer.BagWriter(path, **kw) as w:
        w.add_topic('imu/data_raw', 'sensor_msgs/msg/Imu', [qos_profile_sensor_data])
        for i in range(n):
            t = T0 + i * period_ns
            w.write_message('imu/data_raw', _imu(i), t, publish_time_ns=t - 1000)
            if i % 3 == 0:
                w.write_message('control/modulation', _modulation(i), t + 1)
    return n, len(range(0, n, 3))


def read_ros2_messages(file):
    """Decoded messages of one MCAP file with mcap_ros2's decoder (the file's own schemas)."""
    with open(file, 'rb') as f:
        yield from make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()


def _meta(path):
    return yaml.safe_load((Path(path) / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def _rosbags_read(path):
    out = {}
    with AnyReader([Path(path)]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def test_round_trip_rosbags_and_mcap_ros2(tmp_path):
    path = tmp_path / 'flight'
    n_imu, n_mod = _write_sample(path)
    meta = _meta(path)
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap' and meta['ros_distro'] == 'kilted'
    assert meta['relative_file_paths'] == ['flight_0.mcap']
    assert meta['message_count'] == n_imu + n_mod
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    assert counts == {'/imu/data_raw': n_imu, '/control/modulation': n_mod}
    imu_md = meta['topics_with_message_count'][0]['topic_metadata']
    assert imu_md['type'] == 'sensor_msgs/msg/Imu' and imu_md['serialization_format'] == 'cdr'
    assert imu_md['offered_qos_profiles'][0]['reliability'] == 'best_effort'
    assert imu_md['type_description_hash'] == msgdefs.type_description_hash('sensor_msgs/msg/Imu')
    assert meta['starting_time']['nanoseconds_since_epoch'] == T0
    assert meta['duration']['nanoseconds'] == (n_imu - 1) * 10_000_000
    assert meta['files'][0]['message_count'] == n_imu + n_mod

    got = _rosbags_read(path)
    assert len(got['/imu/data_raw']) == n_imu and len(got['/control/modulation']) == n_mod
    for i, (t, m) in enumerate(got['/imu/data_raw']):
        assert t == T0 + i * 10_000_000
        assert m.header.stamp.sec == 1000 + i and m.header.frame_id == 'imu_link'
        assert math.isclose(m.angular_velocity.x, 0.01 * i) and m.orientation_covariance[0] == -1.0
    for k, (_, m) in enumerate(got['/control/modulation']):
        i = 3 * k
        assert m.channel == 1 and m.armed == bool(i % 2)
        assert math.isclose(m.a_s, 0.001 * i) and math.isclose(m.delta_d, -0.002 * i)

    decoded = list(read_ros2_messages(str(path / 'flight_0.mcap')))
    assert len(decoded) == n_imu + n_mod
    imu = [d for d in decoded if d.channel.topic == '/imu/data_raw']
    assert imu[5].decoded_message.angular_velocity.x == pytest.approx(0.05)
    assert imu[5].message.publish_time == T0 + 5 * 10_000_000 - 1000


def test_mcap_records_as_rosbag2_writes_them(tmp_path):
    path = tmp_path / 'b'
    _write_sample(path)
    with open(path / 'b_0.mcap', 'rb') as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == 'ros2' and 'mcap' in header.library
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {'sensor_msgs/msg/Imu', 'airpulse_msgs/msg/Modulation'}
    for name, s in schemas.items():
        assert s.encoding == 'ros2msg'
        assert s.data.decode() == msgdefs.definition_text(name)
    chans = {c.topic: c for c in summary.channels.values()}
    assert all(c.message_encoding == 'cdr' for c in chans.values())
    qos = yaml.safe_load(chans['/imu/data_raw'].metadata['offered_qos_profiles'])
    assert qos[0]['history'] == 'keep_last' and qos[0]['depth'] == qos_profile_sensor_data.depth
    assert chans['/imu/data_raw'].metadata['topic_type_hash'].startswith('RIHS01_')
    # rosbag2_storage_mcap's default: uncompressed chunks
    assert summary.chunk_indexes and all(ci.compression == '' for ci in summary.chunk_indexes)
    assert summary.statistics.message_count == 400


def _rosbag2_record(file):
    """The MCAP metadata record ``rosbag2`` read as rosbag2_storage_mcap's read_metadata does: the
    value of ``serialized_metadata`` loaded as YAML and decoded as a BagMetadata map (``version``
    its first key, the fields at the top level)."""
    with open(file, 'rb') as f:
        records = [m for m in make_reader(f).iter_metadata() if m.name == 'rosbag2']
    assert len(records) == 1
    (record,) = records
    assert set(record.metadata) == {'serialized_metadata'}, record.metadata
    node = yaml.compose(record.metadata['serialized_metadata'])
    assert isinstance(node, yaml.MappingNode) and node.value[0][0].value == 'version'
    data = yaml.safe_load(record.metadata['serialized_metadata'])
    assert isinstance(data['version'], int) and 'rosbag2_bagfile_information' not in data
    return data


def _data_section_crc(file):
    """(CRC stored in DataEnd, CRC of the bytes it covers: magic and every data-section record)."""
    data = Path(file).read_bytes()
    # Footer: opcode, length, summary_start u64, summary_offset_start u64, summary_crc u32, then magic
    footer = data[-8 - 29:-8]
    summary_start = int.from_bytes(footer[9:17], 'little')
    data_end = summary_start - 13   # DataEnd: opcode, u64 length, u32 data_section_crc
    assert data[data_end] == 0x0F
    return int.from_bytes(data[data_end + 9:data_end + 13], 'little'), zlib.crc32(data[:data_end])


def test_metadata_record_and_data_crc_as_rosbag2_writes_them(tmp_path):
    path = tmp_path / 'r'
    _write_sample(path)
    assert _rosbag2_record(path / 'r_0.mcap') == _meta(path)
    stored, computed = _data_section_crc(path / 'r_0.mcap')
    assert stored == computed != 0


def test_chunks_hold_at_most_chunk_duration_of_log_time(tmp_path):
    path = tmp_path / 'c'
    _write_sample(path, n=500, period_ns=10_000_000)  # 5 s at 100 Hz
    with open(path / 'c_0.mcap', 'rb') as f:
        idx = make_reader(f).get_summary().chunk_indexes
    assert len(idx) >= 5
    assert all(ci.message_end_time - ci.message_start_time < 1_000_000_000 for ci in idx)


def test_open_chunk_flushed_after_wall_clock_age(tmp_path, monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(writer.time, 'monotonic', lambda: clock[0])
    w = writer.BagWriter(tmp_path / 'w', chunk_duration_s=1.0)
    w.write_message('imu/data_raw', _imu(0), T0)
    size_before = (tmp_path / 'w' / 'w_0.mcap').stat().st_size
    assert not w.flush_if_due()
    clock[0] += 1.01
    assert w.flush_if_due()
    assert (tmp_path / 'w' / 'w_0.mcap').stat().st_size > size_before
    w.close()


def test_split_by_size_and_by_duration(tmp_path):
    n_imu, n_mod = _write_sample(tmp_path / 's', n=600, split_duration_s=2.0)  # 6 s
    meta = _meta(tmp_path / 's')
    assert meta['relative_file_paths'] == ['s_0.mcap', 's_1.mcap', 's_2.mcap']
    assert sum(f['message_count'] for f in meta['files']) == n_imu + n_mod == meta['message_count']
    assert all(f['duration']['nanoseconds'] < 2_000_000_000 for f in meta['files'])
    got = _rosbags_read(tmp_path / 's')
    assert len(got['/imu/data_raw']) == n_imu and len(got['/control/modulation']) == n_mod
    # every split file is self-contained (schemas + channels of all topics)
    for f in meta['relative_file_paths']:
        assert sum(1 for _ in read_ros2_messages(str(tmp_path / 's' / f))) == meta['files'][
            meta['relative_file_paths'].index(f)]['message_count']

    _write_sample(tmp_path / 'z', n=2000, split_size_bytes=60_000, chunk_size=8_000)
    meta = _meta(tmp_path / 'z')
    assert len(meta['relative_file_paths']) >= 2
    assert sum(len(v) for v in _rosbags_read(tmp_path / 'z').values()) == meta['message_count']


def _crashed_copy(tmp_path, truncate_extra: int):
    """A bag whose writer 'died' without close: a byte copy of its file at that moment."""
    w = writer.BagWriter(tmp_path / 'live', chunk_duration_s=1.0)
    for i in range(250):  # 2.5 s at 100 Hz: chunks closed at 1 s and 2 s, 0.5 s open
        w.write_message('imu/data_raw', _imu(i), T0 + i * 10_000_000)
        if i % 10 == 0:
            w.write_message('control/modulation', _modulation(i), T0 + i * 10_000_000)
    dead = tmp_path / 'dead'
    dead.mkdir()
    data = (tmp_path / 'live' / 'live_0.mcap').read_bytes()
    (dead / 'dead_0.mcap').write_bytes(data + b'\x06\x40\x00\x00'[:truncate_extra])
    w.close()
    return dead


@pytest.mark.parametrize('garbage', [0, 3])
def test_repair_after_crash_recovers_all_closed_chunks(tmp_path, garbage):
    dead = _crashed_copy(tmp_path, garbage)
    assert not (dead / 'metadata.yaml').exists()
    with pytest.raises(reader.BagError, match='repair'):
        reader.info(dead)
    lines = []
    meta = repair.repair(dead, log=lines.append)
    assert 'recovered' in lines[0]
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    # everything up to the last closed chunk (log time < 2 s) survives, the open chunk is lost
    assert counts['/imu/data_raw'] == 200 and counts['/control/modulation'] == 20
    assert _meta(dead) == meta == _rosbag2_record(dead / 'dead_0.mcap')
    stored, computed = _data_section_crc(dead / 'dead_0.mcap')
    assert stored == computed != 0
    got = _rosbags_read(dead)
    assert len(got['/imu/data_raw']) == 200
    assert [t for t, _ in got['/imu/data_raw']] == [T0 + i * 10_000_000 for i in range(200)]
    assert got['/imu/data_raw'][-1][1].header.stamp.sec == 1199
    assert sum(1 for _ in read_ros2_messages(str(dead / 'dead_0.mcap'))) == 220


def test_repair_mid_chunk_truncation_and_complete_bag(tmp_path):
    path = tmp_path / 'full'
    n_imu, n_mod = _write_sample(path, n=500)
    meta_before = _meta(path)
    assert repair.repair(path, log=lambda s: None) == meta_before  # complete bag: unchanged
    # cut the file inside its third chunk
    data = (path / 'full_0.mcap').read_bytes()
    with open(path / 'full_0.mcap', 'rb') as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    with open(path / 'full_0.mcap', 'rb') as f:
        third = make_reader(f).get_summary().chunk_indexes[2]
    assert len(chunks) >= 4
    (path / 'full_0.mcap').write_bytes(data[:third.chunk_start_offset + third.chunk_length // 2])
    (path / 'metadata.yaml').unlink()
    meta = repair.repair(path, log=lambda s: None)
    assert 0 < meta['message_count'] < n_imu + n_mod
    assert meta['message_count'] == sum(len(v) for v in _rosbags_read(path).values())


def _old_form_copy(src: Path, dst: Path, topic: str) -> None:
    """A bag as the recorder wrote it before rosbag2's form: ``topic``'s channel keeps one offered
    QoS profile while metadata.yaml lists two (a publisher joined later), the ``rosbag2`` record
    wraps the map in ``rosbag2_bagfile_information`` and carries ``ros_distro``, data CRC 0."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    dst.mkdir()
    meta = yaml.safe_load((src / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    md = next(t['topic_metadata'] for t in info['topics_with_message_count']
              if t['topic_metadata']['name'] == topic)
    md['offered_qos_profiles'] = md['offered_qos_profiles'] + [dict(md['offered_qos_profiles'][0], depth=1)]
    info['relative_file_paths'] = [f'{dst.name}_0.mcap']
    info['files'][0]['path'] = f'{dst.name}_0.mcap'
    (dst / 'metadata.yaml').write_text(yaml.safe_dump(meta, sort_keys=False))
    with open(src / f'{src.name}_0.mcap', 'rb') as f, open(dst / f'{dst.name}_0.mcap', 'wb') as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start('ros2', 'old airpulse')
        for record in StreamReader(f).records:
            if isinstance(record, Schema):
                w.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel):
                w.register_channel(record.topic, record.message_encoding, record.schema_id,
                                   dict(record.metadata))
            elif isinstance(record, Message):
                w.add_message(record.channel_id, record.log_time, record.data, record.publish_time,
                              record.sequence)
            elif isinstance(record, Metadata):
                w.add_metadata('rosbag2', {'serialized_metadata': yaml.safe_dump(meta, sort_keys=False),
                                           'ros_distro': 'kilted'})
        w.finish()


def test_repair_rewrites_a_bag_of_the_old_form(tmp_path):
    n_imu, n_mod = _write_sample(tmp_path / 'new')
    old = tmp_path / 'old'
    _old_form_copy(tmp_path / 'new', old, '/imu/data_raw')
    # the loss this form caused: rosbags pairs no MCAP channel with the topic, yields none of it
    assert '/imu/data_raw' not in _rosbags_read(old)
    lines = []
    meta = repair.repair(old, log=lines.append)
    assert any('current form' in line for line in lines), lines
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    assert counts == {'/imu/data_raw': n_imu, '/control/modulation': n_mod} and _meta(old) == meta
    got = _rosbags_read(old)
    assert {t: len(v) for t, v in got.items()} == counts
    assert [m.header.stamp.sec for _, m in got['/imu/data_raw']] == [1000 + i for i in range(n_imu)]
    assert _rosbag2_record(old / 'old_0.mcap') == meta
    stored, computed = _data_section_crc(old / 'old_0.mcap')
    assert stored == computed != 0
    with open(old / 'old_0.mcap', 'rb') as f:   # the chunks keep their compression
        assert {ci.compression for ci in make_reader(f).get_summary().chunk_indexes} == {'zstd'}
    lines = []
    assert repair.repair(old, log=lines.append) == meta and 'old_0.mcap: complete' in lines


def test_info_and_command(tmp_path, capsys):
    path = tmp_path / 'i'
    _write_sample(path, n=100)
    assert bag_cli.main(['info', str(path)]) == 0
    out = capsys.readouterr().out
    assert '/imu/data_raw' in out and 'sensor_msgs/msg/Imu' in out and 'Messages:          134' in out
    assert bag_cli.main(['repair', str(path)]) == 0
    assert 'complete' in capsys.readouterr().out
    assert airpulse(['bag', 'info', str(tmp_path / 'missing')]) == 2
    assert 'no such bag' in capsys.readouterr().err
    messages = list(reader.read_cdr_messages(path, topics=['imu/data_raw']))
    assert len(messages) == 100 and messages[0][1] == 'sensor_msgs/msg/Imu' and messages[0][3] == T0


def test_bad_use_is_refused(tmp_path):
    with writer.BagWriter(tmp_path / 'e') as w:
        w.add_topic('/a', 'std_msgs/String')
        w.add_topic('a', 'std_msgs/msg/String')  # same topic, same type: no-op
        with pytest.raises(ValueError, match='already recorded as std_msgs/msg/String'):
            w.add_topic('/a', 'sensor_msgs/msg/Imu')
        with pytest.raises(KeyError, match='add_topic first'):
            w.write('/b', b'\x00\x01\x00\x00', T0)
        with pytest.raises(ValueError, match='pkg/msg/Type'):
            w.add_topic('/c', 'Imu')
    with pytest.raises(reader.BagError, match='closed'):
        w.write('/a', b'', T0)
    with pytest.raises(FileExistsError):
        writer.BagWriter(tmp_path / 'e')
    with pytest.raises(ValueError, match='compression'):
        writer.BagWriter(tmp_path / 'f', compression='gzip')
    assert airpulse(['bag', 'repair', str(tmp_path / 'nothing')]) == 2


def test_unknown_type_recorded_without_definition(tmp_path, capsys):
    with writer.BagWriter(tmp_path / 'u') as w:
        w.add_topic('/x', 'nosuch_msgs/msg/Thing')
        w.write('/x', b'\x00\x01\x00\x00\x01\x02', T0)
    assert 'nosuch_msgs/msg/Thing' in capsys.readouterr().err
    assert _meta(tmp_path / 'u')['message_count'] == 1


def test_lz4_and_uncompressed(tmp_path):
    for comp in ('lz4', 'none'):
        n_imu, n_mod = _write_sample(tmp_path / comp, n=50, compression=comp)
        assert sum(len(v) for v in _rosbags_read(tmp_path / comp).values()) == n_imu + n_mod
    shutil.rmtree(tmp_path / 'lz4')
