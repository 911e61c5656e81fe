"""Board protocol against docs/protocol-vectors.json and the receiver rules (docs/protocol.md 2)."""

import json
import struct

import run
from airpulse_fw import protocol as p


def _vectors():
    with open(run.VECTORS[0]) as fh:
        return json.load(fh)


def _f32(x):
    return struct.pack('<f', x)


def _same(a, b):
    """Decoded fields equal: floats compared as the float32 on the wire (exact)."""
    if isinstance(a, dict):
        return sorted(a) == sorted(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return _f32(a) == _f32(b)
    return a == b and type(a) is type(b)


def test_vectors_decode_to_fields():
    vs = _vectors()
    assert len(vs) >= 15 and sorted(set(v['type'] for v in vs)) == sorted(p.NAMES.values())
    for v in vs:
        dec = p.Decoder()
        out = dec.feed(bytes.fromhex(v['hex']))
        assert len(out) == 1, v['name']
        msg_id, seq, body = out[0]
        assert p.NAMES[msg_id] == v['type'] and seq == v['seq'], v['name']
        got = p.fields(msg_id, body)
        assert _same(got, v['fields']), '%s: %r != %r' % (v['name'], got, v['fields'])
        assert dec.rejected == 0


def test_vectors_encode_to_exact_bytes():
    for v in _vectors():
        frame = p.encode_fields(p.IDS[v['type']], v['seq'], v['fields'])
        assert frame == bytes.fromhex(v['hex']), v['name']


def test_encoder_board_messages_match_vectors():
    by = {}
    for v in _vectors():
        by[v['name']] = v
    e = p.Encoder()
    for name in ('imu_level_at_rest', 'mag_earth_field', 'baro_sea_level', 'power_flapping',
                 'rc_override_8ch', 'heartbeat_board_idle', 'text_info', 'text_error_utf8'):
        v = by[name]
        f = v['fields']
        e.seq[p.IDS[v['type']]] = v['seq']
        if v['type'] == 'IMU':
            frame = e.imu(f['timestamp_us'], f['accel'], f['gyro'], f['temperature'])
        elif v['type'] == 'MAG':
            frame = e.mag(f['timestamp_us'], f['magnetic_field'])
        elif v['type'] == 'BARO':
            frame = e.baro(f['timestamp_us'], f['pressure'], f['temperature'])
        elif v['type'] == 'POWER':
            frame = e.power(f['timestamp_us'], f['bus_voltage'], f['servo_current'])
        elif v['type'] == 'RC':
            frame = e.rc(f['timestamp_us'], f['override_active'], f['channels'])
        elif v['type'] == 'HEARTBEAT':
            frame = e.heartbeat(f['armed'], f['watchdog_tripped'], f['rc_override'], f['uptime_ms'],
                                f['firmware_version'])
        else:
            frame = e.text(f['timestamp_us'], f['level'], f['text'])
        assert frame == bytes.fromhex(v['hex']), name
        assert e.seq[p.IDS[v['type']]] == (v['seq'] + 1) % 65536


def test_crc32_check_value_and_fallback():
    assert p.crc32(b'123456789') == 0xCBF43926
    assert p._crc32_table(b'123456789') == 0xCBF43926
    data = bytes(range(256)) * 3
    assert p._crc32_table(data) == p.crc32(data)


def test_cobs_known_cases():
    # Cheshire & Baker's examples (and the cobs package's 254-byte rule: no final code)
    assert p.cobs_encode(b'') == b'\x01'
    assert p.cobs_encode(b'\x00') == b'\x01\x01'
    assert p.cobs_encode(b'\x00\x00') == b'\x01\x01\x01'
    assert p.cobs_encode(b'\x11\x22\x00\x33') == b'\x03\x11\x22\x02\x33'
    run254 = bytes(range(1, 255))
    assert p.cobs_encode(run254) == b'\xff' + run254
    assert p.cobs_encode(run254 + b'\x01') == b'\xff' + run254 + b'\x02\x01'
    for data in (b'', b'\x00', b'abc\x00\x00def', run254, run254 + b'\x00' + run254, bytes(600)):
        enc = p.cobs_encode(data)
        assert b'\x00' not in enc and p.cobs_decode(enc) == data
    assert p.cobs_decode(b'\x05ab') is None          # code past the end
    assert p.cobs_decode(b'\x03a\x00') is None       # a zero inside


def _servo(seq, sequence=1, armed=True, pulses=(1100, 1900)):
    e = p.Encoder()
    e.seq[p.SERVO_CMD] = seq
    return e.servo_cmd(sequence, armed, pulses)


def test_receiver_rules_in_order():
    good = _servo(0)
    raw = p.cobs_decode(good[1:-1])
    d = p.Decoder()
    assert d.feed(b'\x00\x03a\x00\x00') == [] and d.cobs_errors == 1          # 1 cobs
    short = raw[:6]
    assert d.feed(b'\x00' + p.cobs_encode(short) + b'\x00') == [] and d.length_errors == 1   # 2 length
    bad_crc = bytearray(raw)
    bad_crc[5] ^= 1
    assert d.feed(b'\x00' + p.cobs_encode(bytes(bad_crc)) + b'\x00') == [] and d.crc_errors == 1   # 3 crc

    def reframe(r):
        r = bytes(r[:-4])
        return b'\x00' + p.cobs_encode(r + struct.pack('<I', p.crc32(r))) + b'\x00'
    v2 = bytearray(raw)
    v2[0] = 2
    assert d.feed(reframe(v2)) == [] and d.bad_version == 1                     # 4 version
    uid = bytearray(raw)
    uid[1] = 0x7F
    assert d.feed(reframe(uid)) == [] and d.unknown_id == 1                     # 5 unknown id
    longer = raw[:-4] + b'\x00' + raw[-4:]
    assert d.feed(reframe(longer)) == [] and d.length_errors == 2               # 6 body length
    flag = bytearray(raw)
    flag[8] = 2                                                                 # armed byte = 2
    assert d.feed(reframe(flag)) == [] and d.invalid_values == 1                # 7 invalid value
    nan = p.Encoder().imu(0, (float('nan'), 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    inf = p.Encoder().baro(0, float('inf'), 0.0)
    assert d.feed(nan + inf) == [] and d.invalid_values == 3
    assert len(d.feed(good)) == 1 and d.frames == 1                             # 8 accept
    assert d.rejected == 9


def test_garbage_then_resync_and_empty_frames():
    d = p.Decoder()
    junk = bytes(range(1, 255)) + b'\xfe\xfd'           # longer than a frame, no delimiter
    out = d.feed(junk + junk + _servo(0) + b'\x00\x00\x00' + _servo(1))
    assert [m[1] for m in out] == [0, 1]
    assert d.oversize_errors == 1 and d.rejected == 1 and d.dropped_sequence == 0


def test_split_feeds_byte_by_byte():
    stream = b''.join(_servo(s, sequence=100 + s) for s in range(20))
    d = p.Decoder()
    got = []
    for i in range(len(stream)):
        got += d.feed(stream[i:i + 1])
    assert [m[1] for m in got] == list(range(20)) and d.rejected == 0
    assert [p.unpack_servo_cmd(m[2])[0] for m in got] == list(range(100, 120))
    d2 = p.Decoder()
    got2 = []
    for i in range(0, len(stream), 7):                  # odd chunks straddling frames
        got2 += d2.feed(bytearray(stream[i:i + 7]))
    assert len(got2) == 20 and d2.rejected == 0


def test_sequence_gaps_and_restart():
    d = p.Decoder()
    d.feed(_servo(10) + _servo(11) + _servo(15))
    assert d.dropped_sequence == 3
    d.feed(_servo(2))                  # a backwards jump: the stream restarts, nothing counted
    d.feed(_servo(3))
    assert d.dropped_sequence == 3
    d.feed(_servo(65535) + _servo(0))  # wrap-around is in order
    assert d.dropped_sequence == 3


def test_text_truncated_at_code_point():
    e = p.Encoder()
    long = '\u26a0' * 100                      # 300 utf-8 bytes
    frame = e.text(5, p.LEVEL_WARN, long)
    (msg_id, _seq, body), = p.Decoder().feed(frame)
    f = p.fields(msg_id, body)
    assert len(body) - 5 == 198 and f['text'] == '\u26a0' * 66 and f['level'] == 30
    hb = e.heartbeat(True, False, False, 1, 'x' * 15 + '\u00e9')     # 17 bytes -> cut to 15
    (mid, _s, b), = p.Decoder().feed(hb)
    assert p.fields(mid, b)['firmware_version'] == 'x' * 15


def test_values_outside_the_sensor_ranges_are_invalid():
    e = p.Encoder()
    d = p.Decoder()
    g = 9.80665
    ok = e.imu(0, (16 * g, -16 * g, 0.0), (34.9065, -34.9065, 0.0), 85.0)    # saturated passes
    frames = [e.imu(0, (16.01 * g, 0.0, 0.0), (0.0, 0.0, 0.0), 20.0),
              e.imu(0, (0.0, 0.0, 0.0), (0.0, 35.0, 0.0), 20.0),
              e.imu(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 85.5),
              e.mag(0, (0.0, 2.1e-3, 0.0)), e.baro(0, 29000.0, 20.0), e.baro(0, 101325.0, -41.0),
              e.power(0, 26.5, (0.0, 0.0)), e.power(0, 8.0, (0.0, -3.3))]
    assert len(d.feed(ok)) == 1
    assert d.feed(b''.join(frames)) == [] and d.invalid_values == len(frames)
    hb = bytearray(p.cobs_decode(e.heartbeat(True, False, False, 0)[1:-1]))
    for i, v in ((4, 2), (5, 0x08)):          # sender 2; an unknown flag bit
        bad = bytearray(hb)
        bad[i] = v
        raw = bytes(bad[:-4])
        assert d.feed(b'\x00' + p.cobs_encode(raw + struct.pack('<I', p.crc32(raw))) + b'\x00') == []
    assert d.invalid_values == len(frames) + 2
