"""airpulse import-csv: the example legacy log becomes a bag that rosbags reads.

Checks against the CSV itself (read here with the csv module, independently of
the importer's parser): the number of ``imu/data_raw`` messages equals the
log's complete IMU rows (all of ax..wz present, the start-up row dropped), the
mounting and unit conversions, and that a malformed file is refused with an
error naming its line (exit 2, no bag left behind).
"""

from __future__ import annotations

import csv
import gzip
import math
from pathlib import Path

import pytest
import yaml
from rosbags.highlevel import AnyReader

from airpulse_bringup.analysis import import_csv
from airpulse_bringup.flight.cli import main as airpulse

G0 = 9.80665
IMU = ('ax', 'ay', 'az', 'wx', 'wy', 'wz')


@pytest.fixture(scope='module')
def log_path(flight_log, tmp_path_factory) -> Path:
    """The example log as the plain CSV the ground station wrote (the tests edit its text)."""
    path = tmp_path_factory.mktemp('log') / 'pitch_offset_trial2.csv'
    with gzip.open(flight_log, 'rb') as src:
        path.write_bytes(src.read())
    return path


@pytest.mark.slow   # among the slowest of tests/tools: make test runs it, make test-fast not
def test_reads_the_compressed_log_as_it_is(flight_log, log_path, tmp_path):
    assert flight_log.suffix == '.gz'
    assert import_csv.main([str(flight_log), str(tmp_path / 'gz')]) == 0
    assert import_csv.main([str(log_path), str(tmp_path / 'plain')]) == 0
    gz, plain = ((tmp_path / b / 'metadata.yaml').read_text() for b in ('gz', 'plain'))
    count = [line for line in gz.splitlines() if 'message_count' in line]
    assert count and count == [line for line in plain.splitlines() if 'message_count' in line]


@pytest.fixture(scope='module')
def csv_rows(log_path):
    with open(log_path, newline='') as fh:
        rows = list(csv.DictReader(fh))
    return rows[1:]   # the first data row is the start-up artefact (data README)


@pytest.fixture(scope='module')
def imported(log_path, tmp_path_factory):
    bag = tmp_path_factory.mktemp('import') / 'trial2'
    assert import_csv.main([str(log_path), str(bag)]) == 0
    return bag


def complete_imu_rows(rows):
    return [r for r in rows if all(r[f'{n}_x'].strip() and r[f'{n}_y'].strip() for n in IMU)]


def read_all(bag: Path) -> dict[str, list]:
    """Every message of every topic, decoded by rosbags with the bag's own schemas."""
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for con, t, raw in reader.messages():
            out.setdefault(con.topic, []).append((t, reader.deserialize(raw, con.msgtype)))
    return out


def test_imu_count_equals_complete_rows_and_rosbags_reads_everything(imported, csv_rows):
    complete = complete_imu_rows(csv_rows)
    assert len(complete) == 1983   # 1990 data rows - start-up row - 6 rows without IMU
    msgs = read_all(imported)
    assert len(msgs['/imu/data_raw']) == len(complete)

    meta = yaml.safe_load((imported / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    counts = {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']}
    assert counts == {topic: len(v) for topic, v in msgs.items()}
    assert meta['message_count'] == sum(counts.values())
    for topic in ('/imu/data_raw', '/servo/command', '/board/power', '/attitude/setpoint', '/altitude',
                  '/legacy/attitude', '/legacy/modulation', '/legacy/euler9'):
        assert counts.get(topic, 0) > 1900, topic

    # mounting and units, sample by sample: body forward = -ay, left = ax, up = az; g -> m/s^2
    for (t, m), row in zip(msgs['/imu/data_raw'], complete, strict=True):
        assert t == round(float(row['ax_x']) * 1e3) * 1000   # receive time, ms -> ns (us resolution)
        assert (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) == t
        a = m.linear_acceleration
        assert (a.x, a.y, a.z) == pytest.approx(
            (-float(row['ay_y']) * G0, float(row['ax_y']) * G0, float(row['az_y']) * G0))
        assert m.orientation_covariance[0] == -1.0
        w = m.angular_velocity
        for v in (w.x, w.y, w.z):
            assert math.isfinite(v)
    # gyro: deg/s -> rad/s on the mapped axes, up to the legacy int16 wrap (655.36 deg/s, unwrapped)
    wraps = 0
    for (_, m), row in zip(msgs['/imu/data_raw'], complete, strict=True):
        w = m.angular_velocity
        for got, logged in ((w.x, -float(row['wy_y'])), (w.y, float(row['wx_y'])), (w.z, float(row['wz_y']))):
            k = (math.degrees(got) - logged) / 655.36
            assert abs(k - round(k)) < 1e-6
            wraps += round(k) != 0
    assert wraps > 100   # the example log wraps often (legacy_log: 250+ times in 20 s)

    # the setpoint, power and the board's estimate, against their rows
    ctrl = [r for r in csv_rows if r['Target_pitch_x'].strip()]
    assert len(msgs['/attitude/setpoint']) == len(ctrl)
    sp, row = msgs['/attitude/setpoint'][500][1], ctrl[500]
    assert sp.pitch == pytest.approx(math.radians(float(row['Target_pitch_y'])))
    assert sp.track_yaw is False
    pw = msgs['/board/power'][500][1]
    assert list(pw.servo_current) == pytest.approx([float(row['adc_y']) / 1e3, float(row['vol_y']) / 1e3])
    assert pw.bus_voltage == 8.2
    assert pw.power == pytest.approx(8.2 * (float(row['adc_y']) + float(row['vol_y'])) / 1e3)
    cmd = msgs['/servo/command'][500][1]
    assert list(cmd.pulse_us) == [int(float(row['pwm1_y'])), int(float(row['pwm2_y']))]
    # armed over the flapping interval only: pulses away from the disarmed 1400/1600 us pair
    armed_t = [t for t, c in msgs['/servo/command'] if c.armed]
    t0 = msgs['/servo/command'][0][0]
    assert (armed_t[0] - t0) * 1e-9 == pytest.approx(4.90, abs=0.05)
    assert (armed_t[-1] - t0) * 1e-9 == pytest.approx(18.31, abs=0.05)
    for _, c in msgs['/servo/command']:
        if not c.armed:
            assert list(c.pulse_us) == [1400, 1600]
    mod = msgs['/legacy/modulation'][500][1]
    assert mod.delta_s == pytest.approx(math.radians(float(row['Pitch_offset_y'])))
    assert mod.channel == 0   # offset channel: Left_A/Right_A are 0 throughout
    euler = [r for r in csv_rows if r['roll_6_x'].strip()]
    att = msgs['/legacy/attitude'][700][1]
    assert att.pitch == pytest.approx(math.radians(float(euler[700]['roll_6_y'])))    # roll_6 IS body pitch
    assert att.roll == pytest.approx(-math.radians(float(euler[700]['pitch_6_y'])))   # body roll = -pitch_6
    slow = [math.degrees(m.pitch_slow) for _, m in msgs['/legacy/attitude']]
    logged = [float(r['LRS_pitch_y']) for r in ctrl]
    assert min(slow) == pytest.approx(min(logged)) and max(slow) == pytest.approx(max(logged))


def test_imu_frame_and_zero_cdr_padding(imported):
    """The IMU frame of every bag (README "Frames"), and CDR bytes whose padding is zero: each stored
    message equals rosbags' own serialization of its decoded value (rosbags zero-fills padding)."""
    n = 0
    with AnyReader([imported]) as reader:
        for con, _, raw in reader.messages():
            msg = reader.deserialize(raw, con.msgtype)
            if con.topic == '/imu/data_raw':
                assert msg.header.frame_id == 'imu_link'
            assert bytes(reader.typestore.serialize_cdr(msg, con.msgtype)) == bytes(raw), con.topic
            n += 1
    assert n > 10_000


def test_prints_the_mounting_note(log_path, tmp_path, capsys):
    from airpulse_bringup.analysis.legacy_log import MOUNTING_NOTE

    assert import_csv.main([str(log_path), str(tmp_path / 'b')]) == 0
    out = capsys.readouterr().out
    assert MOUNTING_NOTE in out and '1983 complete IMU rows' in out


def test_malformed_file_names_the_line(log_path, tmp_path, capsys):
    lines = log_path.read_text().splitlines(keepends=True)
    cells = lines[99].split(',')
    cells[7] = 'abc'   # Target_pitch_y of file line 100
    lines[99] = ','.join(cells)
    bad = tmp_path / 'bad.csv'
    bad.write_text(''.join(lines))
    bag = tmp_path / 'bad_bag'
    assert airpulse(['import-csv', str(bad), str(bag)]) == 2
    err = capsys.readouterr().err
    assert 'bad.csv:100:' in err and 'Target_pitch_y' in err and "'abc'" in err, err
    assert not bag.exists()

    short = tmp_path / 'short.csv'
    short.write_text(''.join(lines[:50]) + '1,2,3\n' + ''.join(lines[51:60]))
    assert airpulse(['import-csv', str(short), str(tmp_path / 'short_bag')]) == 2
    assert 'short.csv:51:' in capsys.readouterr().err


def test_refuses_an_existing_bag(log_path, imported, capsys):
    assert airpulse(['import-csv', str(log_path), str(imported)]) == 2
    assert 'already exists' in capsys.readouterr().err
    assert read_all(imported)   # untouched and still readable


@pytest.mark.slow   # among the slowest of tests/tools: make test runs it, make test-fast not
def test_yaw_trial(log_path, tmp_path):
    """A yaw trial (Roll_offset, the differential command, non-zero): Target_roll is the yaw
    reference, tracked; Roll_offset becomes delta_d with delta_L/R = delta_s -/+ delta_d."""
    with open(log_path, newline='') as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    col = header.index('Roll_offset_y')
    for r in rows[1:]:
        if r[col].strip():
            r[col] = '5.'
    yaw_log = tmp_path / 'yaw.csv'
    with open(yaw_log, 'w', newline='') as fh:
        csv.writer(fh).writerows(rows)
    bag = tmp_path / 'yaw_bag'
    assert import_csv.main([str(yaw_log), str(bag)]) == 0
    msgs = read_all(bag)
    ref = header.index('Target_roll_y')
    ctrl = [r for r in rows[2:] if r[ref].strip()]
    sp = msgs['/attitude/setpoint'][900][1]
    assert sp.track_yaw is True
    assert sp.yaw == pytest.approx(math.radians(float(ctrl[900][ref])))
    mod = msgs['/legacy/modulation'][900][1]
    assert mod.delta_d == pytest.approx(math.radians(5.0))
    assert mod.delta_left == pytest.approx(mod.delta_s - mod.delta_d)
    assert mod.delta_right == pytest.approx(mod.delta_s + mod.delta_d)
