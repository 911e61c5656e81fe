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
    assert d.feed(bad + bad + bad + p.encode(p.Baro(2, 1.0, 2.0), 1)) == [p.Baro(2, 1.0, 2.0)]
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
