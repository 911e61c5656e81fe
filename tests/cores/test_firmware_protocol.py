"""The firmware's board-side codec (firmware/airpulse_fw/protocol.py) against the host's reference
(airpulse_bridge.link.protocol): the same streams of intact, corrupted and out-of-range frames give
the same accepted frames and the same counters; the host decodes what the firmware encodes."""

from __future__ import annotations

import random
import struct

from airpulse_fw import protocol as fw

from airpulse_bridge.link import protocol as host
from tests.cores.test_protocol_fuzz import _random_message

COUNTERS = ('frames', 'crc_errors', 'cobs_errors', 'length_errors', 'oversize_errors', 'unknown_id',
            'bad_version', 'invalid_values', 'dropped_sequence')


def _corrupt(r: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    k = r.randrange(6)
    if k == 0:
        i = r.randrange(1, len(b) - 1)
        b[i] ^= 1 << r.randrange(8)
    elif k == 1:
        b = b[:r.randrange(1, len(b))]
    elif k == 2:
        b.insert(r.randrange(1, len(b)), r.randrange(256))
    elif k == 3:            # a valid frame around an out-of-range or bad-flag body
        raw = bytearray(fw.cobs_decode(bytes(b[1:-1])))
        raw[r.randrange(4, len(raw) - 4)] = r.choice((0x7F, 0xFF, 0x02, 0x08))
        raw = bytes(raw[:-4])
        b = bytearray(b'\x00' + fw.cobs_encode(raw + struct.pack('<I', fw.crc32(raw))) + b'\x00')
    elif k == 4:
        b = bytearray(r.randbytes(r.randrange(1, 400)))
    return bytes(b)


def test_same_frames_and_counters_as_the_host_decoder():
    r = random.Random(16)
    enc = host.Encoder()
    stream = bytearray()
    for _ in range(20000):
        frame = enc.encode(_random_message(r))
        stream += frame if r.random() < 0.6 else _corrupt(r, frame)
    h, f = host.Decoder(), fw.Decoder()
    got_h, got_f = [], []
    i = 0
    while i < len(stream):
        n = r.randrange(1, 300)
        chunk = bytes(stream[i:i + n])
        got_h += [(type(m).MSG_ID, s) for s, m in h.feed_with_seq(chunk)]
        got_f += [(mid, s) for mid, s, _ in f.feed(chunk)]
        i += n
    assert got_f == got_h and len(got_h) > 10000
    for c in COUNTERS:
        assert getattr(f, c) == getattr(h.stats, c), c
    assert f.rejected == h.stats.rejected > 5000


def test_host_decodes_what_the_firmware_encodes():
    e = fw.Encoder()
    frames = (e.imu(7, (1.0, -2.0, 9.5), (0.1, 0.2, -0.3), 30.0) + e.mag(8, (2e-5, 0.0, -4e-5))
              + e.baro(9, 101325.0, 24.5) + e.power(10, 8.2, (0.45, 0.5))
              + e.rc(11, True, [1500, 988, 2012]) + e.heartbeat(True, True, False, 123456, 'airpulse-fw-1.0')
              + e.text(12, fw.LEVEL_WARN, 'servo watchdog: no SERVO_CMD for 100 ms'))
    d = host.Decoder()
    msgs = d.feed(frames)
    assert d.stats.rejected == 0 and [type(m).__name__ for m in msgs] == [
        'Imu', 'Mag', 'Baro', 'Power', 'Rc', 'Heartbeat', 'Text']
    assert msgs[0].accel == (1.0, -2.0, 9.5) and msgs[4].channels == (1500, 988, 2012)
    assert msgs[5].watchdog_tripped and msgs[5].sender == host.SENDER_BOARD and msgs[5].uptime_ms == 123456
    assert msgs[6].level == 30
