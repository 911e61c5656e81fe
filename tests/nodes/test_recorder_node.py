"""recorder node: a real graph recorded to a rosbag2 MCAP bag, read back by rosbags and mcap_ros2.

Issue 8 acceptance: a graph recorded for 10 s (our custom types and sensor_msgs/Imu published
by another process at 100 Hz, one topic appearing mid-flight, one latched) is read completely
by rosbags (AnyReader, the bag's own schemas) and mcap_ros2; counts equal metadata.yaml and
what the publishers sent; values equal what was published. A SIGKILLed recorder leaves a bag
readable up to its last second, and `airpulse bag repair` restores metadata.yaml.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from airpulse_bringup.recording import cli as bag_cli
from airpulse_bringup.recording import reader, repair
from tests.conftest import REPO

# Topics live under a namespace of this test run, so a graph of another test that happens to share
# the ROS domain cannot add messages to them.
NS = f'rectest{os.getpid()}'

def _start_publishers(g, rate=100.0, duration=10.0, late_s=2.0, subs=1):
    args = [str(rate), str(duration), str(late_s), str(subs), NS]
    return g.start_command([sys.executable, '-m', 'tests.helpers.recorder_publishers', *args],
                           name='publishers', cwd=REPO)


def _sent(g, proc) -> dict:
    out = g.output(proc)
    line = next(ln for ln in out.splitlines() if ln.startswith('SENT '))
    assert line.endswith(' ACKED'), out
    return json.loads(line[5:].rsplit(' ', 1)[0])


def _meta(path):
    return yaml.safe_load((Path(path) / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def _rosbags(path):
    out: dict[str, list] = {}
    with AnyReader([Path(path)]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def _mcap_ros2(path):
    out: dict[str, list] = {}
    for f in reader.bag_files(path):
        with open(f, 'rb') as stream:
            for _schema, channel, message, msg in make_reader(
                    stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                out.setdefault(channel.topic, []).append((message, msg))
    return out


def _wait_exit(g, proc, timeout):
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f'{proc.args[0]} did not finish:\n{g.output(proc)}')


def test_records_a_graph_for_10_s_readable_by_rosbags_and_mcap_ros2(ros_graph, tmp_path):
    g = ros_graph
    path = tmp_path / 'flight'
    rec = g.start('recorder', '-p', f'bag:={path}', '-p', f'include_regex:=^/{NS}/',
                  '-p', 'discovery_period_s:=0.2')
    assert g.wait_for_node('recorder'), g.output(rec)
    pubs = _start_publishers(g, duration=10.0, late_s=2.0)
    _wait_exit(g, pubs, 40)
    sent = _sent(g, pubs)
    assert sent['imu/data_raw'] >= 950 and sent['attitude'] >= 600  # 100 Hz for 10 s; late topic ~8 s
    assert g.stop(rec, signal.SIGTERM) == 0, g.output(rec)   # SIGTERM finalises (drain, summary)

    meta = _meta(path)
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    assert counts == {f'/{NS}/{k}': v for k, v in sent.items()}, g.output(rec)
    assert meta['message_count'] == sum(sent.values())
    types = {t['topic_metadata']['name']: t['topic_metadata']['type']
             for t in meta['topics_with_message_count']}
    assert types[f'/{NS}/imu/data_raw'] == 'sensor_msgs/msg/Imu'
    assert types[f'/{NS}/attitude'] == 'airpulse_msgs/msg/AttitudeEstimate'
    qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
           for t in meta['topics_with_message_count']}
    assert qos[f'/{NS}/imu/data_raw'][0]['reliability'] == 'reliable'
    assert qos[f'/{NS}/board/link'][0]['durability'] == 'transient_local'
    assert 9.0e9 < meta['duration']['nanoseconds'] < 12e9

    for got in (_rosbags(path), _mcap_ros2(path)):
        assert {k: len(v) for k, v in got.items()} == counts
    rb = _rosbags(path)
    for k, (t, m) in enumerate(rb[f'/{NS}/imu/data_raw']):
        assert math.isclose(m.angular_velocity.x, k * 1e-3) and m.header.frame_id == 'imu_link'
        assert m.orientation_covariance[0] == -1.0 and m.linear_acceleration.z == 9.81
        stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        assert 0 <= t - stamp < 2e9   # log time = reception, after the publisher's stamp
    for k, (_, m) in enumerate(rb[f'/{NS}/control/modulation']):
        assert m.channel == 1 and m.armed == (k % 2 == 0) and math.isclose(m.a_s, k * 1e-4)
        assert math.isclose(m.delta_d, -k * 1e-5)
    for k, (_, m) in enumerate(rb[f'/{NS}/attitude']):
        assert math.isclose(m.pitch, -k * 1e-3) and m.rls_adaptive == (k % 3 == 0) and m.pitch_slow == 0.5
    for k, (_, m) in enumerate(rb[f'/{NS}/cpg/state']):
        assert math.isclose(m.phase_left, k * 0.1) and m.frequency == 8.0 and m.a_clamped == (k % 5 == 0)
    (_, link), = rb[f'/{NS}/board/link']
    assert link.connected and link.port == 'sim://test' and link.frames_rx == 42

    mr = _mcap_ros2(path)
    for k, (message, m) in enumerate(mr[f'/{NS}/attitude']):
        assert math.isclose(m.pitch, -k * 1e-3)
        assert message.publish_time <= message.log_time   # publish time: the publisher's source stamp
    assert all(math.isclose(m.a_s, k * 1e-4) for k, (_, m) in enumerate(mr[f'/{NS}/control/modulation']))
    with open(path / 'flight_0.mcap', 'rb') as f:
        summary = make_reader(f).get_summary()
    chans = {c.topic: c for c in summary.channels.values()}
    assert 'offered_qos_profiles' in chans[f'/{NS}/cpg/state'].metadata
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert all(ci.compression == '' for ci in summary.chunk_indexes)   # rosbag2's default: none


def test_sigkill_leaves_all_but_the_last_second_and_repair_restores_metadata(ros_graph, tmp_path):
    from sensor_msgs.msg import Imu

    g = ros_graph
    path = tmp_path / 'killed'
    rec = g.start('recorder', '-p', f'bag:={path}', '-p', 'discovery_period_s:=0.2')
    assert g.wait_for_node('recorder'), g.output(rec)
    pubs = _start_publishers(g, duration=8.0, late_s=100.0, subs=1)
    # the recorder subscribes imu/data_raw (so the publisher starts there); then 2.5 s of flight
    assert g.wait_for_subscribers(f'{NS}/imu/data_raw', 1, timeout=20), g.output(rec)
    seen = g.collect(f'{NS}/imu/data_raw', Imu)
    assert g.spin_until(lambda: len(seen) >= 250, timeout=20), g.output(pubs)
    killed_ns = time.time_ns()
    rec.kill()
    rec.wait(timeout=5)
    assert rec.returncode == -signal.SIGKILL
    assert not (path / 'metadata.yaml').exists()

    lines = []
    meta = repair.repair(path, log=lines.append)
    assert 'recovered' in lines[0]
    assert _meta(path) == meta
    got = _rosbags(path)
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    assert {k: len(v) for k, v in got.items() if v} == {k: v for k, v in counts.items() if v}
    assert '/rosout' in counts and f'/{NS}/control/modulation' in counts   # rosbag2 -a also records /rosout
    imu = got[f'/{NS}/imu/data_raw']
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in imu]
    # a gap-free prefix of what was sent, up to about one second before the kill
    assert [m.angular_velocity.x for _, m in imu] == pytest.approx([k * 1e-3 for k in range(len(imu))])
    assert killed_ns - stamps[-1] < 1.6e9, (killed_ns - stamps[-1]) / 1e9
    assert len(imu) >= 100
    assert sum(len(v) for v in _mcap_ros2(path).values()) == meta['message_count']
    assert bag_cli.main(['info', str(path)]) == 0


def test_sigint_with_a_listed_topic_only(ros_graph, tmp_path):
    g = ros_graph
    path = tmp_path / 'listed'
    rec = g.start('recorder', '-p', f'bag:={path}', '-p', f'topics:=[{NS}/cpg/state]',
                  '-p', 'discovery_period_s:=0.2')
    assert g.wait_for_node('recorder'), g.output(rec)
    pubs = _start_publishers(g, duration=1.0, late_s=100.0, subs=1)
    _wait_exit(g, pubs, 30)
    sent = _sent(g, pubs)
    assert g.stop(rec, signal.SIGINT) == 0, g.output(rec)
    meta = _meta(path)
    assert [(t['topic_metadata']['name'], t['message_count']) for t in meta['topics_with_message_count']] == [
        (f'/{NS}/cpg/state', sent['cpg/state'])]
    assert sent['cpg/state'] >= 90 and sent['imu/data_raw'] == 0


def test_filters_and_bad_parameters(ros_context, tmp_path):
    from rclpy.parameter import Parameter

    from airpulse_bringup.recording.recorder_node import RecorderNode, adapted_qos, is_hidden
    from airpulse_ros import ParameterRangeError

    def make(**params):
        overrides = [Parameter('bag', value=str(tmp_path / f'b{len(list(tmp_path.iterdir()))}'))]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        node = RecorderNode(context=ros_context.context, parameter_overrides=overrides)
        node.close()
        node.destroy_node()
        return node

    node = make()
    assert node.wanted('/imu/data_raw') and node.wanted('/rosout') and not node.wanted('/a/_action/status')
    node = make(exclude_regex='^/rosout$', include_hidden=True)
    assert not node.wanted('/rosout') and node.wanted('/rosout_agg') and node.wanted('/a/_action/status')
    node = make(topics=['imu/data_raw'], include_regex='^/board/')
    assert node.wanted('/imu/data_raw') and node.wanted('/board/link') and not node.wanted('/attitude')
    assert is_hidden('/_x') and not is_hidden('/x_y')

    with pytest.raises(ParameterRangeError, match='include_regex'):
        make(include_regex='([unclosed')
    with pytest.raises(ParameterRangeError, match="'compression' = 'gzip'"):
        make(compression='gzip')
    with pytest.raises(ParameterRangeError, match='chunk_duration_s'):
        make(chunk_duration_s=0.0)
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    with pytest.raises(ParameterRangeError, match="'bag'"):
        RecorderNode(context=ros_context.context,
                     parameter_overrides=[Parameter('bag', value=str(tmp_path / 'full'))])

    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    rel = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    assert adapted_qos([rel], 100).reliability == ReliabilityPolicy.RELIABLE
    assert adapted_qos([rel], 100).durability == DurabilityPolicy.TRANSIENT_LOCAL
    mixed = adapted_qos([rel, qos_profile_sensor_data], 100)
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT
    assert mixed.durability == DurabilityPolicy.VOLATILE
    assert mixed.depth == 100


def test_best_effort_publisher_joining_downgrades_the_subscription(ros_context, tmp_path):
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Imu

    from airpulse_bringup.recording.recorder_node import RecorderNode

    ctx = ros_context
    rec = RecorderNode(context=ctx.context, parameter_overrides=[
        Parameter('bag', value=str(tmp_path / 'qos')), Parameter('topics', value=[f'{NS}/imu/data_raw']),
        Parameter('discovery_period_s', value=0.1)])
    ctx.add_node(rec)
    pub_node = ctx.create_node('qos_publishers')
    reliable = pub_node.create_publisher(Imu, f'{NS}/imu/data_raw', QoSProfile(depth=10,
                                         reliability=ReliabilityPolicy.RELIABLE))
    assert ctx.spin_until(lambda: reliable.get_subscription_count() == 1, timeout=10)
    assert rec.subscription_qos(f'/{NS}/imu/data_raw').reliability == ReliabilityPolicy.RELIABLE
    best_effort = pub_node.create_publisher(Imu, f'{NS}/imu/data_raw', qos_profile_sensor_data)

    def matched():   # the recorder resubscribed best effort: both publishers reach it
        return (rec.subscription_qos(f'/{NS}/imu/data_raw').reliability == ReliabilityPolicy.BEST_EFFORT
                and best_effort.get_subscription_count() == 1 and reliable.get_subscription_count() == 1)
    assert ctx.spin_until(matched, timeout=10)
    m = Imu()
    m.angular_velocity.z = 0.5
    topic = f'/{NS}/imu/data_raw'
    assert ctx.spin_until(lambda: (best_effort.publish(m), rec.received[topic] >= 3)[1], timeout=10)
    rec.close()
    meta = _meta(tmp_path / 'qos')
    (topic,) = meta['topics_with_message_count']
    assert topic['message_count'] == rec.received[f'/{NS}/imu/data_raw']
    # as rosbag2: the offered QoS of the publishers present when the topic was first recorded, the
    # same list in metadata.yaml and in the MCAP channel (rosbags pairs them on it)
    offered = topic['topic_metadata']['offered_qos_profiles']
    assert [q['reliability'] for q in offered] == ['reliable']
    with open(tmp_path / 'qos' / 'qos_0.mcap', 'rb') as f:
        (channel,) = make_reader(f).get_summary().channels.values()
    assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == offered


@pytest.fixture
def small_disk(tmp_path):
    """A real 384 KiB tmpfs (needs root or CAP_SYS_ADMIN; skipped, with the reason, elsewhere)."""
    mnt = tmp_path / 'disk'
    mnt.mkdir()
    res = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=384k', 'tmpfs', str(mnt)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        why = res.stderr.strip() or f'mount exited {res.returncode}'
        pytest.skip(f'cannot mount a small tmpfs for the full-disk test: {why}')
    try:
        yield mnt
    finally:
        subprocess.run(['umount', '-l', str(mnt)], capture_output=True)


def test_full_disk_stops_the_recording_not_the_recorder(ros_graph, small_disk, capsys):
    """The bag on a disk that fills up mid-recording (a real tmpfs, ENOSPC): the recorder says so
    once, keeps running and taking messages, exits cleanly on SIGINT; the bag is repairable; repair
    in place on the still-full disk fails in one line and leaves nothing beside the bag, and succeeds
    once there is room."""
    from sensor_msgs.msg import Imu

    g = ros_graph
    path = small_disk / 'bag'
    rec = g.start('recorder', '-p', f'bag:={path}', '-p', f'include_regex:=^/{NS}/',
                  '-p', 'compression:=none', '-p', 'chunk_duration_s:=0.1', '-p', 'discovery_period_s:=0.2')
    assert g.wait_for_node('recorder'), g.output(rec)
    pubs = _start_publishers(g, rate=500.0, duration=4.0, late_s=100.0, subs=1)
    assert g.wait_for_subscribers(f'{NS}/imu/data_raw', 1, timeout=20), g.output(rec)
    seen = g.collect(f'{NS}/imu/data_raw', Imu)
    stopped = 'recording stopped: cannot write'
    assert g.spin_until(lambda: stopped in g.output(rec), timeout=30), g.output(rec)
    n_at_failure = len(seen)
    # the publishers go on for their 4 s and every message is still taken (acknowledged)
    _wait_exit(g, pubs, 60)
    assert _sent(g, pubs)['imu/data_raw'] > n_at_failure
    assert rec.poll() is None, g.output(rec)
    assert g.stop(rec, signal.SIGINT) == 0, g.output(rec)
    out = g.output(rec)
    assert out.count(stopped) == 1 and 'No space left on device' in out
    assert 'Traceback' not in out and 'recording stopped early' in out
    assert not (path / 'metadata.yaml').exists()
    before = {p.name: p.read_bytes() for p in path.iterdir()}

    # repair in place on the full disk: one line, exit 2, nothing left beside the bag, bag untouched
    from airpulse_bringup.flight.cli import main as airpulse

    assert airpulse(['bag', 'repair', str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert '\n' not in err and 'No space left on device' in err, err
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before

    # room again: repaired in place, read by rosbags, no debris
    subprocess.run(['mount', '-o', 'remount,size=16m', str(small_disk)], check=True)
    assert airpulse(['bag', 'repair', str(path)]) == 0
    assert sorted(p.name for p in path.iterdir()) == ['bag_0.mcap', 'metadata.yaml']
    imu = _rosbags(path)[f'/{NS}/imu/data_raw']
    assert len(imu) >= 50
    assert [m.angular_velocity.x for _, m in imu] == pytest.approx([k * 1e-3 for k in range(len(imu))])
