"""Board link codec (airpulse_bridge.link.protocol, docs/protocol.md): round trips, vectors, errors."""

import json
import math
import struct
import zlib
from pathlib import Path

import pytest
from cobs import cobs

from airpulse_bridge.link import protocol as p

VECTORS = Path(__file__).resolve().parents[2] / 'docs' / 'protocol-vectors.json'


def _raw(frame: bytes) -> bytes:
    assert frame[0] == 0 and frame[-1] == 0 and 0 not in frame[1:-1]
    return cobs.decode(frame[1:-1])


@pytest.mark.parametrize('name,seq,msg', p.vector_messages(), ids=[v[0] for v in p.vector_messages()])
def test_round_trip_every_vector_message(name, seq, msg):
    frame = p.encode(msg, seq)
    d = p.Decoder()
    got = d.feed_with_seq(frame)
    assert got == [(seq, msg)]
    assert d.stats.frames == 1 and d.stats.rejected == 0


def test_every_message_type_is_covered_by_vectors():
    assert {type(m) for _, _, m in p.vector_messages()} == set(p.MESSAGE_TYPES)


def test_round_trip_generic_values_within_float32():
    msgs = [
        p.Heartbeat(sender=p.SENDER_BOARD, armed=True, rc_override=True, uptime_ms=99, firmware_version='x'),
        p.Imu(17, (1.5, -2.25, 9.75), (0.125, -34.90658473968506, 34.90658473968506), 40.0),
        p.Mag(18, (2.0e-3, -2.0e-3, 0.0)),
        p.Baro(19, 95000.0, -10.5),
        p.Power(20, 8.25, (1.5, 0.0)),
        p.Rc(21, False, tuple(range(1000, 1016))),
        p.ServoCmd(2**32 - 1, True, (0, 65535)),
        p.Text(22, p.LEVEL_WARN, 'a' * p.MAX_TEXT_BYTES),
    ]
    enc = p.Encoder()
    stream = b''.join(enc.encode(m) for m in msgs)
    d = p.Decoder()
    out = d.feed(stream)
    for a, b in zip(out, msgs, strict=True):
        assert type(a) is type(b)
        for k, v in p.message_fields(b).items():
            got = p.message_fields(a)[k]
            if isinstance(v, float):
                assert got == pytest.approx(v, rel=1e-6, abs=1e-12), k
            elif isinstance(v, list) and v and isinstance(v[0], float):
                assert got == pytest.approx(v, rel=1e-6, abs=1e-12), k
            else:
                assert got == v, k


def test_gyro_is_not_clipped_at_327_deg_per_s():
    w = math.radians(1999.0)
    out = p.Decoder().feed(p.encode(p.Imu(0, (0.0, 0.0, 0.0), (w, -w, 0.0), 0.0), 0))
    assert out[0].gyro[0] == pytest.approx(w, rel=1e-6)
    assert out[0].gyro[1] == pytest.approx(-w, rel=1e-6)


def test_frame_layout_matches_the_document():
    frame = p.encode(p.ServoCmd(0x01020304, True, (1100, 1900)), 0x0A0B)
    raw = _raw(frame)
    assert raw[:4] == bytes([p.PROTOCOL_VERSION, 0x20, 0x0B, 0x0A])
    assert raw[4:-4] == struct.pack('<IBBHH', 0x01020304, 1, 0, 1100, 1900)
    assert raw[-4:] == struct.pack('<I', zlib.crc32(raw[:-4]))
    assert len(p.encode(p.Imu(), 0)) == 4 + 32 + 4 + 1 + 2  # raw + COBS overhead + two delimiters


def test_text_is_truncated_on_a_code_point_boundary():
    msg = p.Text(0, p.LEVEL_INFO, '\u00e9' * 150)  # 300 utf-8 bytes
    out = p.Decoder().feed(p.encode(msg, 0))
    assert out[0].text == '\u00e9' * 100


def test_streaming_byte_by_byte_and_split_frames():
    enc = p.Encoder()
    msgs = [p.Imu(i, (float(i), 0.0, 0.0), (0.0, 0.0, 0.0), 0.0) for i in range(50)]
    stream = b''.join(enc.encode(m) for m in msgs)
    d = p.Decoder()
    out = []
    for i in range(len(stream)):
        out += d.feed(stream[i:i + 1])
    assert out == msgs
    assert d.stats.dropped_sequence == 0 and d.stats.bytes == len(stream)


def test_bad_crc_is_counted_and_skipped():
    good = p.encode(p.Baro(1, 100000.0, 20.0), 0)
    raw = bytearray(_raw(good))
    raw[5] ^= 0x01
    bad = b'\x00' + cobs.encode(bytes(raw)) + b'\x00'
    d = p.Decoder()
    assert d.feed(bad + bad + bad + p.encode(p.Baro(2, 1.0e5, 2.0), 1)) == [p.Baro(2, 1.0e5, 2.0)]
    assert d.stats.crc_errors == 3 and d.stats.frames == 1


def _frame_from_raw(raw: bytes) -> bytes:
    raw = raw + struct.pack('<I', zlib.crc32(raw))
    return b'\x00' + cobs.encode(raw) + b'\x00'


def test_unknown_id_bad_version_bad_length_counted():
    d = p.Decoder()
    body = p.Baro(1, 1.0, 2.0)._pack()
    d.feed(_frame_from_raw(bytes([p.PROTOCOL_VERSION, 0x7F, 0, 0]) + body))
    d.feed(_frame_from_raw(bytes([p.PROTOCOL_VERSION + 1, p.Baro.MSG_ID, 0, 0]) + body))
    d.feed(_frame_from_raw(bytes([p.PROTOCOL_VERSION, p.Baro.MSG_ID, 0, 0]) + body + b'\x01'))
    d.feed(_frame_from_raw(bytes([p.PROTOCOL_VERSION, p.Imu.MSG_ID, 0, 0]) + body))
    d.feed(b'\x00\x03\x01\x02\x00')  # decodes to 2 bytes: too short
    assert d.stats.unknown_id == 1 and d.stats.bad_version == 1
    assert d.stats.length_errors == 3 and d.stats.frames == 0
    assert d.stats.unknown_messages == 2 and d.stats.framing_errors == 3


def test_non_finite_values_are_rejected_not_returned():
    raw = bytes([p.PROTOCOL_VERSION, p.Imu.MSG_ID, 0, 0]) + struct.pack('<I7f', 0, math.nan, 0, 0, 0, 0, 0, 0)
    d = p.Decoder()
    assert d.feed(_frame_from_raw(raw)) == []
    assert d.stats.invalid_values == 1


# the attack: CRC-valid frames with finite but absurd values (gyro 1e30 rad/s, accel 3e38)
OUT_OF_RANGE = [
    ('IMU', '<I7f', (0, 1e30, 0.0, 9.8, 0.0, 0.0, 0.0, 25.0)),
    ('IMU', '<I7f', (0, 0.0, 0.0, 3e38, 0.0, 0.0, 0.0, 25.0)),
    ('IMU', '<I7f', (0, 0.0, 0.0, 9.8, 0.0, 0.0, 1e30, 25.0)),
    ('IMU', '<I7f', (0, 157.0, 0.0, 9.8, 0.0, 0.0, 0.0, 25.0)),     # just beyond 16 g
    ('IMU', '<I7f', (0, 0.0, 0.0, 9.8, 0.0, -34.92, 0.0, 25.0)),     # just beyond 2000 deg/s
    ('IMU', '<I7f', (0, 0.0, 0.0, 9.8, 0.0, 0.0, 0.0, 500.0)),       # temperature
    ('MAG', '<I3f', (0, 2.1e-3, 0.0, 0.0)),
    ('MAG', '<I3f', (0, 0.0, 0.0, -45.0)),                            # microtesla sent as tesla
    ('BARO', '<I2f', (0, 1.0, 20.0)),
    ('BARO', '<I2f', (0, 2e5, 20.0)),
    ('BARO', '<I2f', (0, 101325.0, -100.0)),
    ('POWER', '<I3f', (0, -1.0, 0.5, 0.5)),
    ('POWER', '<I3f', (0, 30.0, 0.5, 0.5)),
    ('POWER', '<I3f', (0, 8.2, 0.5, 1e9)),
]


@pytest.mark.parametrize('name,fmt,values', OUT_OF_RANGE)
def test_values_outside_the_sensor_range_are_invalid(name, fmt, values):
    msg_id = {v: k for k, v in p.MSG_NAMES.items()}[name]
    d = p.Decoder()
    raw = bytes([p.PROTOCOL_VERSION, msg_id, 0, 0]) + struct.pack(fmt, *values)
    assert d.feed(_frame_from_raw(raw)) == []
    assert d.stats.invalid_values == 1 and d.stats.frames == 0


def test_saturated_readings_at_the_full_scale_pass():
    g, w = p.ACCEL_RANGE, p.GYRO_RANGE
    msgs = [p.Imu(1, (g, -g, g), (w, -w, w), 85.0), p.Imu(2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), -40.0),
            p.Mag(3, (p.MAG_RANGE, -p.MAG_RANGE, 0.0)), p.Baro(4, 30_000.0, 85.0),
            p.Baro(5, 125_000.0, -40.0),
            p.Power(6, 0.0, (p.CURRENT_RANGE, -p.CURRENT_RANGE)), p.Power(7, 26.0, (0.0, 0.0))]
    d = p.Decoder()
    assert d.feed(b''.join(p.encode(m, i) for i, m in enumerate(msgs))) == msgs
    assert d.stats.invalid_values == 0
    # the document's numbers
    assert p.ACCEL_RANGE == pytest.approx(16 * 9.80665, rel=1e-6)
    assert p.GYRO_RANGE == pytest.approx(math.radians(2000.0), rel=1e-6)


@pytest.mark.parametrize('sender,flags', [(p.SENDER_BOARD, 0x08), (p.SENDER_BOARD, 0x80),
                                          (p.SENDER_BOARD, 0xFF), (2, 0), (255, p.HB_ARMED)])
def test_heartbeat_flags_or_sender_out_of_range_are_invalid(sender, flags):
    body = p.Heartbeat._BODY.pack(sender, flags, 1, 0, b'')
    raw = bytes([p.PROTOCOL_VERSION, p.Heartbeat.MSG_ID, 0, 0]) + body
    d = p.Decoder()
    assert d.feed(_frame_from_raw(raw)) == []
    assert d.stats.invalid_values == 1
    ok = bytes([p.PROTOCOL_VERSION, p.Heartbeat.MSG_ID, 0, 1]) + p.Heartbeat._BODY.pack(
        p.SENDER_BOARD, p.HB_FLAGS, 1, 0, b'')
    all_flags = p.Heartbeat(sender=p.SENDER_BOARD, armed=True, watchdog_tripped=True, rc_override=True)
    assert d.feed(_frame_from_raw(ok)) == [all_flags]


def test_cobs_error_and_oversize_run_then_recovery():
    d = p.Decoder()
    good = p.encode(p.Mag(5, (1e-5, 2e-5, 3e-5)), 0)
    assert d.feed(b'\x00\x09\x01\x00') == []  # COBS code points past the end
    assert d.stats.cobs_errors == 1
    junk = b'\x01' * (p.MAX_ENCODED * 3)
    out = d.feed(junk[:100]) + d.feed(junk[100:]) + d.feed(good)
    assert [type(m) for m in out] == [p.Mag]
    assert d.stats.oversize_errors == 1


def test_sequence_gaps_per_stream_and_restart():
    enc_seq = [0, 1, 2, 5, 6]  # 3, 4 missing
    d = p.Decoder()
    for s in enc_seq:
        d.feed(p.encode(p.Imu(s), s))
        d.feed(p.encode(p.Heartbeat(), s // 2))  # heartbeat stream: 0,0,1,2,3 (duplicate, no gap)
    assert d.stats.dropped_by_id == {p.Imu.MSG_ID: 2}
    d.feed(p.encode(p.Imu(9), 0))  # board reboot: sequence restarts, not counted
    d.feed(p.encode(p.Imu(10), 1))
    d.feed(p.encode(p.Imu(11), 3))
    assert d.stats.dropped_sequence == 3


def test_sequence_wraps_modulo_2_16():
    d = p.Decoder()
    for s in (65534, 65535, 65536, 65537 + 1):
        d.feed(p.encode(p.Rc(s), s))
    assert d.stats.frames == 4 and d.stats.dropped_sequence == 1


def test_encoder_refuses_values_outside_wire_range():
    with pytest.raises(p.ProtocolError, match='ServoCmd'):
        p.encode(p.ServoCmd(0, True, (70000, 1500)), 0)
    with pytest.raises(p.ProtocolError, match='3 values'):
        p.encode(p.Imu(0, (1.0, 2.0), (0.0, 0.0, 0.0)), 0)
    with pytest.raises(p.ProtocolError, match='16 channels'):
        p.encode(p.Rc(0, False, tuple(range(17))), 0)
    with pytest.raises(p.ProtocolError, match='firmware_version'):
        p.encode(p.Heartbeat(firmware_version='x' * 17), 0)


def test_shared_vectors_decode_and_match_the_generator():
    vectors = json.loads(VECTORS.read_text(encoding='utf-8'))
    assert vectors == p.make_vectors(), 'docs/protocol-vectors.json is stale: regenerate it'
    assert {v['type'] for v in vectors} == set(p.MSG_NAMES.values())
    for v in vectors:
        frame = bytes.fromhex(v['hex'])
        d = p.Decoder()
        got = d.feed_with_seq(frame)
        assert len(got) == 1, v['name']
        seq, msg = got[0]
        assert seq == v['seq']
        assert p.MSG_NAMES[msg.MSG_ID] == v['type']
        assert p.message_fields(msg) == v['fields'], v['name']
        assert msg == p.message_from_fields(v['type'], v['fields'])
