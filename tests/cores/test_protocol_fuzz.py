"""Fuzz of the streaming decoder (docs/protocol.md): >= 10^6 random and corrupted frames.

The stream interleaves intact frames with corrupted ones (bit flips, truncation
at either end, byte insertion) and random garbage (with and without 0x00, short
and over-long runs). It is fed in random-sized chunks. The decoder must not
raise, must accept no corrupted frame and must return every intact frame, in
order: the decoded list equals the list of intact messages exactly.

``AIRPULSE_FUZZ_FRAMES`` overrides the number of frames (default 10^6).
"""

import math
import os
import random
import time

import pytest

from airpulse_bridge.link import protocol as p

N_FRAMES = int(os.environ.get('AIRPULSE_FUZZ_FRAMES', '1000000'))
POOL = 4096


def _f32(x):
    return p._f32(x)


def _random_message(r: random.Random):
    k = r.randrange(8)
    ts = r.getrandbits(32)

    def v(n, scale):
        return tuple(_f32(r.uniform(-scale, scale)) for _ in range(n))

    if k == 0:
        return p.Heartbeat(sender=r.randrange(2), armed=r.random() < 0.5, watchdog_tripped=r.random() < 0.5,
                           rc_override=r.random() < 0.5, uptime_ms=r.getrandbits(32),
                           firmware_version=r.choice(['', 'fw', 'airpulse-1.2.3', '\u00e9' * 8]))
    if k == 1:
        return p.Imu(ts, v(3, 156.0), v(3, 34.9), _f32(r.uniform(-40, 85)))
    if k == 2:
        return p.Mag(ts, v(3, 2e-3))
    if k == 3:
        return p.Baro(ts, _f32(r.uniform(3e4, 1.1e5)), _f32(r.uniform(-40, 85)))
    if k == 4:
        return p.Power(ts, _f32(r.uniform(0, 9)), v(2, 3.0))
    if k == 5:
        return p.Rc(ts, r.random() < 0.5, tuple(r.randrange(65536) for _ in range(r.randrange(17))))
    if k == 6:
        return p.ServoCmd(r.getrandbits(32), r.random() < 0.5, (r.randrange(65536), r.randrange(65536)))
    n = r.randrange(0, 60)
    return p.Text(ts, r.choice([10, 20, 30, 40, 50]), ''.join(chr(r.randrange(32, 0x2FF)) for _ in range(n)))


def _corrupt(frame: bytes, r: random.Random) -> bytes:
    """A damaged copy of ``frame`` that no longer carries a valid frame."""
    n = len(frame)
    op = r.randrange(5)
    if op == 0:  # 1..8 distinct bit flips anywhere, delimiters included
        b = bytearray(frame)
        for bit in r.sample(range(8 * n), r.randint(1, 8)):
            b[bit >> 3] ^= 1 << (bit & 7)
        return bytes(b)
    if op == 1:  # truncated tail: at least one payload byte lost (not just the delimiter)
        return frame[:r.randint(1, n - 2)]
    if op == 2:  # truncated head (at least one payload byte lost) after a delimiter
        # The delimiter is kept: a tail-truncated frame followed by the head-truncated remainder of
        # another frame of the same type would otherwise re-assemble, byte for byte, an intact frame.
        return b'\x00' + frame[r.randint(2, n - 1):]
    if op == 3:  # bytes (possibly 0x00) inserted strictly inside the COBS payload
        i = r.randint(2, n - 2)
        return frame[:i] + r.randbytes(r.randint(1, 8)) + frame[i:]
    # a single byte replaced by a different value inside the payload
    i = r.randint(1, n - 2)
    return frame[:i] + bytes([(frame[i] + r.randint(1, 255)) % 256]) + frame[i + 1:]


def _garbage(r: random.Random) -> bytes:
    k = r.randrange(4)
    if k == 0:
        return r.randbytes(r.randint(1, 40))  # may contain 0x00
    if k == 1:
        return bytes(r.randint(1, 255) for _ in range(r.randint(1, 30)))  # no delimiter at all
    if k == 2:
        return b'\x01' * r.randint(p.MAX_ENCODED - 5, 3 * p.MAX_ENCODED)  # over-long run
    return b'\x00' * r.randint(1, 4)  # stray delimiters


def _well_formed_invalid(r: random.Random) -> bytes:
    """A frame with a valid CRC whose content must still be refused (version, id, length, NaN,
    a value outside its sensor range, a HEARTBEAT flag byte out of range)."""
    body = p.Baro(1, 2.0e4, 3.0)._pack()
    k = r.randrange(5)
    if k == 0:
        header = bytes([p.PROTOCOL_VERSION, r.choice([0x00, 0x02, 0x15, 0x21, 0x31, 0xFF]), 0, 0])
    elif k == 1:
        header = bytes([r.choice([0, 2, 255]), p.Baro.MSG_ID, 0, 0])
    elif k == 2:
        header = bytes([p.PROTOCOL_VERSION, p.Baro.MSG_ID, 0, 0])
        body = body + r.randbytes(r.randint(1, 4)) if r.random() < 0.5 else body[:r.randint(0, 11)]
    elif k == 3:  # one IMU value non-finite or beyond the sensor's full scale, the rest plausible
        header = bytes([p.PROTOCOL_VERSION, p.Imu.MSG_ID, 0, 0])
        values = [1.0, 0.0, 9.8, 0.1, -0.2, 0.3, 25.0]
        i = r.randrange(7)
        beyond = (157.0, -157.0) if i < 3 else ((35.0, -35.0) if i < 6 else (86.0, -41.0))
        values[i] = r.choice([math.nan, math.inf, -math.inf, 1e30, -3e38, *beyond])
        body = p.struct.pack('<I7f', 0, *values)
    else:  # HEARTBEAT with an undefined flag bit or sender
        header = bytes([p.PROTOCOL_VERSION, p.Heartbeat.MSG_ID, 0, 0])
        if r.random() < 0.5:
            sender, flags = p.SENDER_BOARD, r.randrange(8, 256)
        else:
            sender, flags = r.randrange(2, 256), 0
        body = p.Heartbeat._BODY.pack(sender, flags, 1, 0, b'')
    raw = header + body
    return b'\x00' + p.cobs.encode(raw + p.CRC.pack(p.zlib.crc32(raw))) + b'\x00'


def build_stream(n_frames: int, seed: int):
    """(chunks, intact messages placed, intact messages in the stream (oracle), corrupted, garbage)."""
    r = random.Random(seed)
    pool = [_random_message(r) for _ in range(POOL)]
    frames = [p.encode(m, r.randrange(65536)) for m in pool]
    parts: list[bytes] = []
    expected = []
    corrupted = garbage = 0
    choices = r.choices(range(POOL), k=n_frames)
    # intact, corrupted, corrupted + garbage, valid CRC but invalid content
    kinds = r.choices((0, 1, 2, 3), weights=(45, 44, 10, 1), k=n_frames)
    for idx, kind in zip(choices, kinds, strict=True):
        if kind == 0:
            parts.append(frames[idx])
            expected.append(pool[idx])
        elif kind == 3:
            parts.append(_well_formed_invalid(r))
            corrupted += 1
        else:
            parts.append(_corrupt(frames[idx], r))
            corrupted += 1
            if kind == 2:
                parts.append(_garbage(r))
                garbage += 1
    stream = b''.join(parts)
    # Oracle independent of the decoder: a frame is intact iff a run between two delimiters is
    # byte-identical to the COBS payload of a pool frame. Random damage can, very rarely, rebuild
    # one (e.g. inserted bytes that happen to restore the tail and a 0x00); those count as intact.
    by_payload = {f[1:-1]: m for f, m in zip(frames, pool, strict=True)}
    oracle = [by_payload[c] for c in stream.split(b'\x00') if c in by_payload]
    chunks = []
    pos = 0
    while pos < len(stream):
        step = r.choice((1, 7, 64, 1500, 65536, 1 << 20))
        chunks.append(stream[pos:pos + step])
        pos += step
    return chunks, expected, oracle, corrupted, garbage


def _is_subsequence(short, long) -> bool:
    it = iter(long)
    return all(any(x == y for y in it) for x in short)


def run_fuzz(n_frames: int = N_FRAMES, seed: int = 6) -> dict:
    chunks, intended, expected, corrupted, garbage = build_stream(n_frames, seed)
    d = p.Decoder()
    t0 = time.perf_counter()
    out = []
    for c in chunks:
        out += d.feed(c)
    dt = time.perf_counter() - t0
    return {'out': out, 'expected': expected, 'intended': intended, 'corrupted': corrupted,
            'garbage': garbage, 'stats': d.stats, 'decode_s': dt, 'bytes': sum(len(c) for c in chunks)}


@pytest.mark.slow
def test_fuzz_million_frames_no_false_accept_full_recovery():
    res = run_fuzz()
    out, expected, st = res['out'], res['expected'], res['stats']
    intended = res['intended']
    assert len(intended) + res['corrupted'] == N_FRAMES
    assert res['corrupted'] > N_FRAMES // 3
    # the oracle holds every deliberately intact frame, plus at most a handful rebuilt by chance
    assert len(expected) - len(intended) <= 5 and _is_subsequence(intended, expected)
    assert len(out) == len(expected), (
        f'{len(out) - len(expected):+d} frames: a corrupted frame was accepted or an intact one lost')
    assert out == expected
    assert st.frames == len(expected)
    assert st.bytes == res['bytes']
    # every kind of rejection was exercised
    assert st.crc_errors > 0 and st.cobs_errors > 0 and st.length_errors > 0 and st.oversize_errors > 0
    assert st.unknown_id > 0 and st.bad_version > 0 and st.invalid_values > 0
    assert st.rejected >= res['corrupted'] // 2


def test_fuzz_pure_random_bytes_never_raise_nor_accept():
    r = random.Random(61)
    d = p.Decoder()
    blob = r.randbytes(4_000_000)
    out = []
    for i in range(0, len(blob), 100_000):
        out += d.feed(blob[i:i + 100_000])
    # The chance of one random run passing COBS, CRC-32, version, id and length is < 1e-9 here.
    assert out == []
    assert d.stats.rejected > 10_000


def test_decoded_values_are_finite():
    res = run_fuzz(20_000, seed=7)
    for m in res['out']:
        for name in ('accel', 'gyro', 'magnetic_field', 'servo_current'):
            assert all(math.isfinite(x) for x in getattr(m, name, ()))


if __name__ == '__main__':  # benchmark-like run: python tests/cores/test_protocol_fuzz.py [frames]
    import sys
    n = int(sys.argv[1]) if len(sys.argv) > 1 else N_FRAMES
    t = time.perf_counter()
    res = run_fuzz(n)
    total = time.perf_counter() - t
    ok = res['out'] == res['expected']
    rebuilt = len(res['expected']) - len(res['intended'])
    print(f'frames {n}  intact {len(res["intended"])} (+{rebuilt} rebuilt)  corrupted {res["corrupted"]}  '
          f'garbage pieces {res["garbage"]}  bytes {res["bytes"]}')
    print(f'decode {res["decode_s"]:.2f} s ({n / res["decode_s"]:.0f} frames/s)  total {total:.2f} s  '
          f'exact recovery: {ok}')
    print(res['stats'])
