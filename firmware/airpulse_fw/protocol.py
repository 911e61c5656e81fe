"""Board side of the AirPulse link protocol, version 1 (docs/protocol.md).

Portable: runs on MicroPython (ESP32-S3) and CPython; imports only ``struct``
and ``binascii``. The host side is airpulse_bridge/link/protocol.py; both
are checked against docs/protocol-vectors.json.

- :func:`cobs_encode` / :func:`cobs_decode`: COBS (Cheshire & Baker 1999),
  docs/protocol.md section 2, exactly as the ``cobs`` package.
- :func:`crc32`: CRC-32/ISO-HDLC (binascii.crc32; a table fallback for
  builds without it), section 2.
- :class:`Encoder`: one complete frame per board message, a ``seq`` counter
  per message id (section 3); ``imu``, ``mag``, ``baro``, ``power``, ``rc``,
  ``heartbeat``, ``text`` (section 4), plus ``servo_cmd`` for tests/hosts.
- :class:`Decoder`: the receiver rules of section 2 in their order, with the
  same counters as the host's DecoderStats; yields ``(msg_id, seq, body)``
  of accepted frames. :func:`unpack_heartbeat`, :func:`unpack_servo_cmd`
  and :func:`fields` turn a body into values.
"""

import binascii
import struct

PROTOCOL_VERSION = 1
SEQ_MODULO = 65536
MAX_TEXT_BYTES = 200

SENDER_HOST = 0
SENDER_BOARD = 1

LEVEL_DEBUG = 10
LEVEL_INFO = 20
LEVEL_WARN = 30
LEVEL_ERROR = 40
LEVEL_FATAL = 50

HB_ARMED = 0x01
HB_WATCHDOG_TRIPPED = 0x02
HB_RC_OVERRIDE = 0x04

HEARTBEAT = 0x01
IMU = 0x10
MAG = 0x11
BARO = 0x12
POWER = 0x13
RC = 0x14
SERVO_CMD = 0x20
TEXT = 0x30

NAMES = {HEARTBEAT: 'HEARTBEAT', IMU: 'IMU', MAG: 'MAG', BARO: 'BARO', POWER: 'POWER', RC: 'RC',
         SERVO_CMD: 'SERVO_CMD', TEXT: 'TEXT'}
IDS = {}
for _k in NAMES:
    IDS[NAMES[_k]] = _k

# body layouts, section 4 (little-endian; TEXT: fixed part + utf-8)
FMT = {HEARTBEAT: '<BBHI16s', IMU: '<I7f', MAG: '<I3f', BARO: '<I2f', POWER: '<I3f',
       RC: '<IBB16H', SERVO_CMD: '<IBB2H', TEXT: '<IB'}
BODY_MIN = {}
BODY_MAX = {}
for _k in FMT:
    BODY_MIN[_k] = struct.calcsize(FMT[_k])
    BODY_MAX[_k] = BODY_MIN[_k]
BODY_MAX[TEXT] = BODY_MIN[TEXT] + MAX_TEXT_BYTES
HEADER_SIZE = 4
CRC_SIZE = 4
MAX_RAW = HEADER_SIZE + BODY_MAX[TEXT] + CRC_SIZE            # 213
MAX_ENCODED = MAX_RAW + MAX_RAW // 254 + 1                   # 214
FIRMWARE_VERSION_BYTES = 16
RC_MAX_CHANNELS = 16


def f32(x):
    """``x`` rounded to float32 (the wire's float; the sensor ranges compare as float32)."""
    return struct.unpack('<f', struct.pack('<f', x))[0]


# Sensor ranges (docs/protocol.md 2, "Sensor ranges"): inclusive, per axis, as float32.
ACCEL_RANGE = f32(16.0 * 9.80665)              # ICM-42688-P +-16 g [m/s^2]
GYRO_RANGE = f32(2000.0 * 0.017453292519943295)  # +-2000 deg/s [rad/s]
MAG_RANGE = f32(2000e-6)                       # BMM350 +-2000 uT [T]
PRESSURE_RANGE = (f32(30000.0), f32(125000.0))  # BMP390L [Pa]
TEMPERATURE_RANGE = (f32(-40.0), f32(85.0))    # operating range [deg C]
BUS_VOLTAGE_RANGE = (0.0, f32(26.0))           # INA219 [V]
CURRENT_RANGE = f32(3.2)                       # INA219 over the 0.1 ohm shunt [A]

# --------------------------------------------------------------------------- CRC-32

_CRC_TABLE = None


def _crc32_table(data, crc=0):
    """CRC-32/ISO-HDLC by table (reflected 0xEDB88320), for ports without binascii.crc32."""
    global _CRC_TABLE
    if _CRC_TABLE is None:
        t = []
        for i in range(256):
            c = i
            for _ in range(8):
                c = (c >> 1) ^ 0xEDB88320 if c & 1 else c >> 1
            t.append(c)
        _CRC_TABLE = t
    t = _CRC_TABLE
    crc ^= 0xFFFFFFFF
    for b in data:
        crc = t[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


_binascii_crc32 = getattr(binascii, 'crc32', None)


def crc32(data):
    """CRC-32/ISO-HDLC of ``data`` (check value 0xCBF43926 for b'123456789'), docs/protocol.md 2."""
    if _binascii_crc32 is not None:
        return _binascii_crc32(data) & 0xFFFFFFFF
    return _crc32_table(data)

# --------------------------------------------------------------------------- COBS


def cobs_encode(data):
    """COBS-encode ``data`` (no 0x00 in the result, no trailing zero), docs/protocol.md 2."""
    out = bytearray(len(data) + len(data) // 254 + 2)
    code_at = 0
    o = 1
    code = 1
    full = False        # the last block was a full 0xFF block (then no final code byte follows)
    for b in data:
        if b == 0:
            out[code_at] = code
            code_at = o
            o += 1
            code = 1
            full = False
        else:
            out[o] = b
            o += 1
            code += 1
            full = False
            if code == 0xFF:
                out[code_at] = code
                code_at = o
                o += 1
                code = 1
                full = True
    if full:
        return bytes(out[:o - 1])
    out[code_at] = code
    return bytes(out[:o])


def cobs_decode(data):
    """Inverse of :func:`cobs_encode`; None for an invalid code sequence (as ``cobs.DecodeError``).

    Invalid: a zero byte anywhere, or a code pointing past the end.
    """
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        if code == 0:
            return None
        end = i + code
        if end > n:
            return None
        block = data[i + 1:end]
        if b'\x00' in block:
            return None
        out += block
        i = end
        if i < n and code < 0xFF:
            out.append(0)
    return bytes(out)


# --------------------------------------------------------------------------- encoding


def frame(msg_id, seq, body):
    """One complete frame ``0x00 COBS(header|body|crc32) 0x00`` (docs/protocol.md 2)."""
    raw = struct.pack('<BBH', PROTOCOL_VERSION, msg_id, seq % SEQ_MODULO) + body
    raw += struct.pack('<I', crc32(raw))
    return b'\x00' + cobs_encode(raw) + b'\x00'


def utf8_truncate(raw, limit):
    """``raw`` (utf-8 bytes) cut to at most ``limit`` bytes at a code-point boundary."""
    if len(raw) <= limit:
        return raw
    end = limit
    while end > 0 and (raw[end] & 0xC0) == 0x80:   # raw[end] is a continuation byte: back off
        end -= 1
    return raw[:end]


def pack_heartbeat(sender, armed, watchdog_tripped, rc_override, uptime_ms, firmware_version='',
                   protocol_version=PROTOCOL_VERSION):
    flags = (HB_ARMED if armed else 0) | (HB_WATCHDOG_TRIPPED if watchdog_tripped else 0) \
        | (HB_RC_OVERRIDE if rc_override else 0)
    fw = utf8_truncate(firmware_version.encode('utf-8'), FIRMWARE_VERSION_BYTES)
    fw = fw + bytes(FIRMWARE_VERSION_BYTES - len(fw))
    return struct.pack(FMT[HEARTBEAT], sender, flags, protocol_version, uptime_ms & 0xFFFFFFFF, fw)


def pack_text(timestamp_us, level, text):
    raw = text if isinstance(text, (bytes, bytearray)) else text.encode('utf-8')
    return struct.pack(FMT[TEXT], timestamp_us & 0xFFFFFFFF, level) + utf8_truncate(raw, MAX_TEXT_BYTES)


def pack_rc(timestamp_us, override_active, channels):
    n = len(channels)
    if n > RC_MAX_CHANNELS:
        n = RC_MAX_CHANNELS
    ch = [0] * RC_MAX_CHANNELS
    for i in range(n):
        c = int(channels[i])
        ch[i] = 0 if c < 0 else (65535 if c > 65535 else c)
    return struct.pack(FMT[RC], timestamp_us & 0xFFFFFFFF, 1 if override_active else 0, n, *ch)


class Encoder:
    """Board messages as frames, with one ``seq`` counter per message id (docs/protocol.md 3)."""

    def __init__(self):
        self.seq = {}

    def encode(self, msg_id, body):
        s = self.seq.get(msg_id, 0)
        self.seq[msg_id] = (s + 1) % SEQ_MODULO
        return frame(msg_id, s, body)

    def imu(self, timestamp_us, accel, gyro, temperature):
        return self.encode(IMU, struct.pack(FMT[IMU], timestamp_us & 0xFFFFFFFF, accel[0], accel[1],
                                            accel[2], gyro[0], gyro[1], gyro[2], temperature))

    def mag(self, timestamp_us, field):
        return self.encode(MAG, struct.pack(FMT[MAG], timestamp_us & 0xFFFFFFFF, field[0], field[1],
                                            field[2]))

    def baro(self, timestamp_us, pressure, temperature):
        return self.encode(BARO, struct.pack(FMT[BARO], timestamp_us & 0xFFFFFFFF, pressure, temperature))

    def power(self, timestamp_us, bus_voltage, servo_current):
        return self.encode(POWER, struct.pack(FMT[POWER], timestamp_us & 0xFFFFFFFF, bus_voltage,
                                              servo_current[0], servo_current[1]))

    def rc(self, timestamp_us, override_active, channels):
        return self.encode(RC, pack_rc(timestamp_us, override_active, channels))

    def heartbeat(self, armed, watchdog_tripped, rc_override, uptime_ms, firmware_version='',
                  sender=SENDER_BOARD):
        return self.encode(HEARTBEAT, pack_heartbeat(sender, armed, watchdog_tripped, rc_override,
                                                     uptime_ms, firmware_version))

    def text(self, timestamp_us, level, text):
        return self.encode(TEXT, pack_text(timestamp_us, level, text))

    def servo_cmd(self, sequence, armed, pulse_us):
        return self.encode(SERVO_CMD, struct.pack(FMT[SERVO_CMD], sequence & 0xFFFFFFFF, 1 if armed else 0,
                                                  0, pulse_us[0], pulse_us[1]))

# --------------------------------------------------------------------------- decoding


def _within(r, values):
    for x in values:
        if not -r <= x <= r:          # False for NaN
            return False
    return True


def _between(lo_hi, x):
    return lo_hi[0] <= x <= lo_hi[1]


def valid(msg_id, body):
    """Rule 7: floats finite and within the sensor ranges, flag bytes in range (docs/protocol.md 2)."""
    if msg_id == TEXT:
        return True
    v = struct.unpack(FMT[msg_id], body)
    if msg_id == HEARTBEAT:
        return v[0] <= SENDER_BOARD and not v[1] & ~(HB_ARMED | HB_WATCHDOG_TRIPPED | HB_RC_OVERRIDE)
    if msg_id == SERVO_CMD:
        return v[1] <= 1
    if msg_id == RC:
        return v[1] <= 1 and v[2] <= RC_MAX_CHANNELS
    if msg_id == IMU:
        return (_within(ACCEL_RANGE, v[1:4]) and _within(GYRO_RANGE, v[4:7])
                and _between(TEMPERATURE_RANGE, v[7]))
    if msg_id == MAG:
        return _within(MAG_RANGE, v[1:4])
    if msg_id == BARO:
        return _between(PRESSURE_RANGE, v[1]) and _between(TEMPERATURE_RANGE, v[2])
    if msg_id == POWER:
        return _between(BUS_VOLTAGE_RANGE, v[1]) and _within(CURRENT_RANGE, v[2:4])
    return True


def unpack_heartbeat(body):
    """HEARTBEAT body -> ``(sender, armed, watchdog_tripped, rc_override, protocol_version, uptime_ms)``."""
    sender, flags, pv, up, _fw = struct.unpack(FMT[HEARTBEAT], body)
    return (sender, bool(flags & HB_ARMED), bool(flags & HB_WATCHDOG_TRIPPED), bool(flags & HB_RC_OVERRIDE),
            pv, up)


def unpack_servo_cmd(body):
    """SERVO_CMD body -> ``(sequence, armed, left_us, right_us)``."""
    s, armed, _r, p0, p1 = struct.unpack(FMT[SERVO_CMD], body)
    return s, armed == 1, p0, p1


def _text_decode(raw):
    try:
        return raw.decode('utf-8')
    except (UnicodeError, ValueError):
        out = []
        for b in raw:     # receivers replace invalid utf-8 (per byte; enough for a log line)
            out.append(chr(b) if b < 0x80 else '\ufffd')
        return ''.join(out)


def fields(msg_id, body):
    """The decoded values of a body as the dict of docs/protocol-vectors.json ``fields``."""
    if msg_id == TEXT:
        t, level = struct.unpack_from(FMT[TEXT], body)
        return {'timestamp_us': t, 'level': level, 'text': _text_decode(bytes(body[5:]))}
    v = struct.unpack(FMT[msg_id], body)
    if msg_id == HEARTBEAT:
        fw = v[4]
        end = len(fw)
        while end > 0 and fw[end - 1] == 0:
            end -= 1
        return {'sender': v[0], 'armed': bool(v[1] & HB_ARMED),
                'watchdog_tripped': bool(v[1] & HB_WATCHDOG_TRIPPED),
                'rc_override': bool(v[1] & HB_RC_OVERRIDE), 'uptime_ms': v[3], 'protocol_version': v[2],
                'firmware_version': _text_decode(fw[:end])}
    if msg_id == IMU:
        return {'timestamp_us': v[0], 'accel': list(v[1:4]), 'gyro': list(v[4:7]), 'temperature': v[7]}
    if msg_id == MAG:
        return {'timestamp_us': v[0], 'magnetic_field': list(v[1:4])}
    if msg_id == BARO:
        return {'timestamp_us': v[0], 'pressure': v[1], 'temperature': v[2]}
    if msg_id == POWER:
        return {'timestamp_us': v[0], 'bus_voltage': v[1], 'servo_current': list(v[2:4])}
    if msg_id == RC:
        return {'timestamp_us': v[0], 'override_active': bool(v[1]), 'channels': list(v[3:3 + v[2]])}
    if msg_id == SERVO_CMD:
        return {'sequence': v[0], 'armed': bool(v[1]), 'pulse_us': [v[3], v[4]]}
    raise ValueError('unknown msg_id')


def encode_fields(msg_id, seq, f):
    """Inverse of :func:`fields`: the frame of ``f`` with ``seq`` (the vectors' encode check)."""
    if msg_id == HEARTBEAT:
        body = pack_heartbeat(f['sender'], f['armed'], f['watchdog_tripped'], f['rc_override'],
                              f['uptime_ms'], f['firmware_version'], f['protocol_version'])
    elif msg_id == IMU:
        a, g = f['accel'], f['gyro']
        body = struct.pack(FMT[IMU], f['timestamp_us'], a[0], a[1], a[2], g[0], g[1], g[2], f['temperature'])
    elif msg_id == MAG:
        m = f['magnetic_field']
        body = struct.pack(FMT[MAG], f['timestamp_us'], m[0], m[1], m[2])
    elif msg_id == BARO:
        body = struct.pack(FMT[BARO], f['timestamp_us'], f['pressure'], f['temperature'])
    elif msg_id == POWER:
        c = f['servo_current']
        body = struct.pack(FMT[POWER], f['timestamp_us'], f['bus_voltage'], c[0], c[1])
    elif msg_id == RC:
        body = pack_rc(f['timestamp_us'], f['override_active'], f['channels'])
    elif msg_id == SERVO_CMD:
        p = f['pulse_us']
        body = struct.pack(FMT[SERVO_CMD], f['sequence'], 1 if f['armed'] else 0, 0, p[0], p[1])
    elif msg_id == TEXT:
        body = pack_text(f['timestamp_us'], f['level'], f['text'])
    else:
        raise ValueError('unknown msg_id')
    return frame(msg_id, seq, body)


class Decoder:
    """Streaming receiver (docs/protocol.md 2, "Receiver rules"); never raises on bad input.

    ``feed(data)`` returns the accepted frames as ``(msg_id, seq, body)``
    (body: bytes). Counters as the host's DecoderStats: ``cobs_errors``,
    ``length_errors``, ``oversize_errors`` (framing), ``crc_errors``,
    ``bad_version``, ``unknown_id``, ``invalid_values``, ``dropped_sequence``.
    """

    def __init__(self):
        self.frames = 0
        self.bytes = 0
        self.cobs_errors = 0
        self.length_errors = 0
        self.oversize_errors = 0
        self.crc_errors = 0
        self.bad_version = 0
        self.unknown_id = 0
        self.invalid_values = 0
        self.dropped_sequence = 0
        self._buf = bytearray()
        self._discarding = False
        self._last = {}

    @property
    def stats(self):
        """The counters (this object: the host decoder's ``stats`` spelling)."""
        return self

    @property
    def framing_errors(self):
        return self.cobs_errors + self.length_errors + self.oversize_errors

    @property
    def rejected(self):
        return (self.crc_errors + self.framing_errors + self.unknown_id + self.bad_version
                + self.invalid_values)

    def reset_sequences(self):
        self._last = {}

    def feed(self, data):
        out = []
        if not data:
            return out
        self.bytes += len(data)
        buf = self._buf
        start = 0
        n = len(data)
        while start < n:
            z = data.find(b'\x00', start) if hasattr(data, 'find') else bytes(data).find(b'\x00', start)
            if z < 0:
                if not self._discarding:
                    buf += data[start:]
                    if len(buf) > MAX_ENCODED:
                        self.oversize_errors += 1
                        self._discarding = True
                        buf = bytearray()
                break
            if self._discarding:
                self._discarding = False
            else:
                buf += data[start:z]
                if buf:
                    self._frame(bytes(buf), out)
            buf = bytearray()
            start = z + 1
        self._buf = buf
        return out

    def _frame(self, chunk, out):
        if len(chunk) > MAX_ENCODED:
            self.oversize_errors += 1
            return
        raw = cobs_decode(chunk)
        if raw is None:
            self.cobs_errors += 1
            return
        n = len(raw)
        if n < HEADER_SIZE + CRC_SIZE:
            self.length_errors += 1
            return
        if crc32(raw[:n - CRC_SIZE]) != struct.unpack_from('<I', raw, n - CRC_SIZE)[0]:
            self.crc_errors += 1
            return
        version, msg_id, seq = struct.unpack_from('<BBH', raw, 0)
        if version != PROTOCOL_VERSION:
            self.bad_version += 1
            return
        if msg_id not in FMT:
            self.unknown_id += 1
            return
        body = raw[HEADER_SIZE:n - CRC_SIZE]
        if not BODY_MIN[msg_id] <= len(body) <= BODY_MAX[msg_id]:
            self.length_errors += 1
            return
        if not valid(msg_id, body):
            self.invalid_values += 1
            return
        last = self._last.get(msg_id)
        if last is not None:
            gap = (seq - last - 1) % SEQ_MODULO
            if 0 < gap < SEQ_MODULO // 2:
                self.dropped_sequence += gap
        self._last[msg_id] = seq
        self.frames += 1
        out.append((msg_id, seq, body))
