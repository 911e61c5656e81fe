"""recording.reader: rosbag2-layout MCAP bags and single .mcap files, split files, field paths.

Also holds ``write_test_bag``, the synthetic-bag helper of the other tools tests
(written with ``mcap`` + ``mcap_ros2.writer.Writer`` directly from plain dicts, fast;
ros2msg schemas from :func:`airpulse_bringup.recording.msgdefs.definition_text`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from airpulse_bringup.recording import reader
from airpulse_bringup.recording.msgdefs import definition_text as msgdef


def write_test_bag(path: Path, topics: dict[str, tuple[str, list[tuple[int, dict]]]],
                   splits: int = 1, leading_slash: bool = True) -> Path:
    """Write a rosbag2-layout directory bag: ``topics = {name: (type, [(t_ns, msg_dict), ...])}``.

    Messages are spread over ``splits`` files by time (as a recorder splitting by size would).
    """
    from mcap_ros2.writer import Writer

    path.mkdir(parents=True, exist_ok=True)
    rows = sorted((t, name, msg) for name, (_, msgs) in topics.items() for t, msg in msgs)
    chunks = np.array_split(np.arange(len(rows)), splits)
    files = []
    for k, idx in enumerate(chunks):
        fname = f'{path.name}_{k}.mcap'
        files.append(fname)
        with open(path / fname, 'wb') as fh:
            w = Writer(fh)
            schemas = {name: w.register_msgdef(typ, msgdef(typ))
                       for name, (typ, _) in topics.items()}
            for i in idx:
                t, name, msg = rows[i]
                w.write_message(('/' if leading_slash else '') + name, schemas[name], msg, log_time=t)
            w.finish()
    (path / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n'
        '  relative_file_paths:\n' + ''.join(f'    - {f}\n' for f in files))
    return path


def stamp(t_ns: int) -> dict:
    return {'sec': t_ns // 1_000_000_000, 'nanosec': t_ns % 1_000_000_000}


def _bag(tmp_path, splits=1):
    t0 = 1_700_000_000_000_000_000
    att = [(t0 + i * 10_000_000, {'header': {'stamp': stamp(t0 + i * 10_000_000), 'frame_id': 'base_link'},
                                  'pitch': 0.01 * i, 'pitch_slow': -0.5 + 0.001 * i})
           for i in range(50)]
    servo = [(t0 + i * 20_000_000 + 1, {'header': {'stamp': stamp(t0 + i * 20_000_000)},
                                        'angle': [0.1 * i, -0.1 * i], 'pulse_us': [1500, 1500]})
             for i in range(25)]
    return write_test_bag(tmp_path / 'bag', {
        'attitude': ('airpulse_msgs/msg/AttitudeEstimate', att),
        'servo/command': ('airpulse_msgs/msg/ServoCommand', servo),
    }, splits=splits), t0


@pytest.mark.parametrize('splits', [1, 3])
def test_read_messages_in_time_order_across_splits(tmp_path, splits):
    bag, t0 = _bag(tmp_path, splits)
    assert len(list(bag.glob('*.mcap'))) == splits
    rows = list(reader.read_messages(bag))
    assert len(rows) == 75
    times = [t for _, _, t in rows]
    assert times == sorted(times)
    assert {topic for topic, _, _ in rows} == {'/attitude', '/servo/command'}
    only = list(reader.read_messages(bag, ['servo/command']))
    assert len(only) == 25 and all(topic == 'servo/command' for topic, _, _ in only)
    assert only[3][1].angle[1] == pytest.approx(-0.3)


def test_load_topics_and_series(tmp_path):
    bag, t0 = _bag(tmp_path, 2)
    d = reader.load_topics(bag, ['attitude', '/servo/command', 'missing'])
    assert len(d['attitude']) == 50 and len(d['/servo/command']) == 25 and d['missing'] == []
    t, stamp_s, slow, pitch = reader.series(bag, 'attitude', 'header.stamp', 'pitch_slow', 'pitch')
    assert t[0] == pytest.approx(t0 * 1e-9) and np.allclose(np.diff(t), 0.01, atol=1e-6)
    assert np.allclose(stamp_s - stamp_s[0], np.arange(50) * 0.01, atol=1e-6)
    assert np.allclose(slow, -0.5 + 0.001 * np.arange(50))
    ts, a0, a1 = reader.series(bag, 'servo/command', 'angle[0]', 'angle[1]', time='header')
    assert np.allclose(a0, 0.1 * np.arange(25)) and np.allclose(a1, -a0)
    assert np.allclose(np.diff(ts), 0.02, atol=1e-6)
    assert reader.topic_names(bag)['/attitude'] == 'airpulse_msgs/msg/AttitudeEstimate'


def test_single_mcap_file_and_errors(tmp_path):
    bag, _ = _bag(tmp_path, 1)
    single = next(bag.glob('*.mcap'))
    assert len(list(reader.read_messages(single, 'attitude'))) == 50
    with pytest.raises(reader.BagError, match='no field'):
        reader.series(bag, 'attitude', 'no_such_field')
    with pytest.raises(reader.BagError, match='no messages on topic'):
        reader.series(bag, 'cpg/state', 'phase_left')
    with pytest.raises(reader.BagError, match='no such bag'):
        list(reader.read_messages(tmp_path / 'nope'))
    with pytest.raises(reader.BagError, match='bad field path'):
        reader.get_field(object(), 'a..b')


def test_truncated_split_file_reads_complete_part(tmp_path):
    bag, _ = _bag(tmp_path, 1)
    f = next(bag.glob('*.mcap'))
    from mcap_ros2.writer import Writer
    # An unindexed, unfinished recording: tiny chunks, no summary, file cut mid-record.
    msgs = [(i * 1000, {'header': {'stamp': stamp(i * 1000)}, 'pitch_slow': float(i)}) for i in range(40)]
    with open(f, 'wb') as fh:
        w = Writer(fh, chunk_size=64)
        s = w.register_msgdef('airpulse_msgs/AttitudeEstimate', msgdef('airpulse_msgs/msg/AttitudeEstimate'))
        for t, m in msgs:
            w.write_message('/attitude', s, m, log_time=t)
        w.finish()
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    t, slow = reader.series(bag, 'attitude', 'pitch_slow')
    assert 5 < len(slow) < 40
    assert np.allclose(slow, np.arange(len(slow)))


def test_reads_a_bag_written_by_bag_writer(tmp_path):
    """Interoperability with the recorder's writer (rclpy messages, CDR, split files)."""
    from airpulse_bringup.recording import writer as bag_mod
    from airpulse_msgs.msg import CpgState

    path = tmp_path / 'rec'
    w = bag_mod.BagWriter(path)
    w.add_topic('cpg/state', 'airpulse_msgs/msg/CpgState')
    t0 = 1_700_000_000_000_000_000
    for i in range(30):
        m = CpgState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(t0 + i * 10_000_000, 1_000_000_000)
        m.phase_left = 0.2 * i
        w.write_message('cpg/state', m, t0 + i * 10_000_000)
    w.close()
    t, stamp_s, phase = reader.series(path, 'cpg/state', 'header.stamp', 'phase_left')
    assert np.allclose(phase, 0.2 * np.arange(30))
    assert np.allclose(stamp_s - t, 0.0, atol=1e-6)
