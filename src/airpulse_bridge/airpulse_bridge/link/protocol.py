"""AirPulse board link wire protocol: ROS-free codec (docs/protocol.md).

The board of the paper (Methods, "Fabrication of robot components": ESP32-S3,
ICM-42688-P IMU +-16 g / +-2000 deg/s, BMM350 magnetometer, BMP390L barometer,
INA219 per-servo current, two PWM wing servos, ELRS receiver as safety override)
talks to the host over a byte stream. Each frame on the wire is::

    0x00  COBS( header | body | crc32 )  0x00

- header (4 bytes, little-endian): ``u8 version, u8 msg_id, u16 seq``;
- body: the fixed little-endian layout of ``msg_id`` (TEXT: fixed part + utf-8);
- crc32: CRC-32/ISO-HDLC (zlib.crc32) of header|body, u32 little-endian;
- COBS (Cheshire & Baker) removes every 0x00 so 0x00 delimits frames; the
  leading 0x00 lets a receiver resynchronise on the very next frame after any
  garbage. Receivers ignore empty frames (0x00 0x00).

``seq`` counts frames per (direction, msg_id) stream modulo 2^16; gaps are
reported as dropped sequence numbers.

Public API: the message dataclasses (:class:`Heartbeat`, :class:`Imu`,
:class:`Mag`, :class:`Baro`, :class:`Power`, :class:`Rc`, :class:`ServoCmd`,
:class:`Text`), :func:`encode` (one complete frame), :class:`Encoder` (keeps
the per-stream sequence counters), :class:`Decoder` (streaming, never raises)
and :func:`make_vectors` (the shared test vectors of docs/protocol-vectors.json).
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

# The protocol's numbers have one definition for both ends: the board's portable core
# (firmware/airpulse_fw, installed with this package) defines them and the host imports them
# (and re-exports them). PROTOCOL_VERSION: header byte 0 (a receiver drops frames of any other
# version, counted); MAX_TEXT_BYTES: the longest TEXT payload in utf-8 bytes (the encoder
# truncates longer text); LEVEL_*: the TEXT levels (the numeric levels of Python logging, also
# used by rclpy); HB_*: the HEARTBEAT flag bits.
from airpulse_fw.protocol import (
    FIRMWARE_VERSION_BYTES,
    HB_ARMED,
    HB_RC_OVERRIDE,
    HB_WATCHDOG_TRIPPED,
    LEVEL_DEBUG,
    LEVEL_ERROR,
    LEVEL_FATAL,  # noqa: F401 - re-exported: board_bridge logs board TEXT by level
    LEVEL_INFO,
    LEVEL_WARN,  # noqa: F401 - re-exported: board_bridge logs board TEXT by level
    MAX_TEXT_BYTES,
    PROTOCOL_VERSION,
    RC_MAX_CHANNELS,
    SENDER_BOARD,
    SENDER_HOST,
    SEQ_MODULO,
)
from cobs import cobs

HEADER = struct.Struct('<BBH')
CRC = struct.Struct('<I')
HEADER_SIZE = HEADER.size  # 4
CRC_SIZE = CRC.size  # 4
HB_FLAGS = HB_ARMED | HB_WATCHDOG_TRIPPED | HB_RC_OVERRIDE
"""Every defined flag bit; a HEARTBEAT with any other bit set is dropped (invalid value)."""

N_SERVOS = 2


class ProtocolError(ValueError):
    """A message that cannot be encoded (a field out of its wire range)."""


def _f32(x: float) -> float:
    return struct.unpack('<f', struct.pack('<f', x))[0]


# --------------------------------------------------------------------------- sensor ranges
# What each sensor of the paper's board can report at all (docs/protocol.md, section 4):
# a decoded value outside its range (or NaN/inf) is dropped and counted as an invalid value.
# Limits are float32, as the values on the wire, and inclusive, so a saturated reading passes.
STANDARD_GRAVITY = 9.80665
ACCEL_RANGE = _f32(16.0 * STANDARD_GRAVITY)
"""ICM-42688-P accelerometer full scale, per axis: 16 g = 156.9 m/s^2."""
GYRO_RANGE = _f32(math.radians(2000.0))
"""ICM-42688-P gyroscope full scale, per axis: 2000 deg/s = 34.91 rad/s."""
MAG_RANGE = _f32(2000e-6)
"""BMM350 magnetometer full scale, per axis: 2000 uT = 2e-3 T."""
PRESSURE_RANGE = (_f32(30_000.0), _f32(125_000.0))
"""BMP390L pressure range: 300..1250 hPa [Pa]."""
TEMPERATURE_RANGE = (_f32(-40.0), _f32(85.0))
"""Operating range of the ICM-42688-P and the BMP390L [deg C]."""
BUS_VOLTAGE_RANGE = (0.0, _f32(26.0))
"""INA219 bus voltage range [V]."""
CURRENT_RANGE = _f32(3.2)
"""INA219 current full scale, per servo: +-320 mV over the board's 0.1 ohm shunt = +-3.2 A."""


def _within(limit: float, *values: float) -> bool:
    """Every value in [-limit, limit] (False for NaN and +-inf)."""
    return all(-limit <= v <= limit for v in values)


def _between(bounds: tuple[float, float], *values: float) -> bool:
    lo, hi = bounds
    return all(lo <= v <= hi for v in values)


def _vec(v, n: int, name: str) -> tuple[float, ...]:
    t = tuple(float(x) for x in v)
    if len(t) != n:
        raise ProtocolError(f'{name} needs {n} values, got {len(t)}')
    return t


# --------------------------------------------------------------------------- messages
# Each message class: MSG_ID, _BODY (struct for the fixed part), _pack() -> bytes,
# classmethod _unpack(body) -> message or None (None: an invalid value: a float that is
# non-finite or outside its sensor range, a flag byte out of range).


@dataclass(frozen=True)
class Heartbeat:
    """HEARTBEAT (0x01), both directions, >= 2 Hz.

    ``armed``: from the board, the board's own armed state; from the host, the
    host's arm request. ``watchdog_tripped`` and ``rc_override`` are board
    flags (the servo watchdog parked the wings; the ELRS pilot has taken
    over); the host sends them as False. ``uptime_ms`` is the sender's uptime.
    """

    MSG_ID: ClassVar[int] = 0x01
    _BODY: ClassVar[struct.Struct] = struct.Struct('<BBHI16s')

    sender: int = SENDER_HOST
    armed: bool = False
    watchdog_tripped: bool = False
    rc_override: bool = False
    uptime_ms: int = 0
    protocol_version: int = PROTOCOL_VERSION
    firmware_version: str = ''

    def _pack(self) -> bytes:
        flags = ((HB_ARMED if self.armed else 0) | (HB_WATCHDOG_TRIPPED if self.watchdog_tripped else 0)
                 | (HB_RC_OVERRIDE if self.rc_override else 0))
        fw = self.firmware_version.encode('utf-8')
        if len(fw) > FIRMWARE_VERSION_BYTES:
            raise ProtocolError(f'firmware_version longer than {FIRMWARE_VERSION_BYTES} utf-8 bytes')
        return self._BODY.pack(self.sender, flags, self.protocol_version, self.uptime_ms, fw)

    @classmethod
    def _unpack(cls, body: bytes) -> Heartbeat | None:
        sender, flags, pv, up, fw = cls._BODY.unpack(body)
        if sender > SENDER_BOARD or flags & ~HB_FLAGS:
            return None
        return cls(sender=sender, armed=bool(flags & HB_ARMED),
                   watchdog_tripped=bool(flags & HB_WATCHDOG_TRIPPED),
                   rc_override=bool(flags & HB_RC_OVERRIDE), uptime_ms=up, protocol_version=pv,
                   firmware_version=fw.rstrip(b'\x00').decode('utf-8', errors='replace'))


@dataclass(frozen=True)
class Imu:
    """IMU (0x10), board -> host, 100-1000 Hz: ICM-42688-P sample, body FLU frame.

    ``accel`` [m/s^2] and ``gyro`` [rad/s] are float32 over the full sensor
    range (+-16 g, +-2000 deg/s = +-34.9 rad/s): never clipped on the wire;
    beyond it (the sensor cannot report that) the frame is invalid.
    ``temperature`` [deg C], -40..85. ``timestamp_us``: board clock at sampling, u32 us
    (wraps every 71.6 min; see board_clock).
    """

    MSG_ID: ClassVar[int] = 0x10
    _BODY: ClassVar[struct.Struct] = struct.Struct('<I7f')

    timestamp_us: int = 0
    accel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)
    temperature: float = 0.0

    def _pack(self) -> bytes:
        return self._BODY.pack(self.timestamp_us, *_vec(self.accel, 3, 'accel'),
                               *_vec(self.gyro, 3, 'gyro'), self.temperature)

    @classmethod
    def _unpack(cls, body: bytes) -> Imu | None:
        t, ax, ay, az, gx, gy, gz, temp = cls._BODY.unpack(body)
        if not (_within(ACCEL_RANGE, ax, ay, az) and _within(GYRO_RANGE, gx, gy, gz)
                and TEMPERATURE_RANGE[0] <= temp <= TEMPERATURE_RANGE[1]):
            return None
        return cls(t, (ax, ay, az), (gx, gy, gz), temp)


@dataclass(frozen=True)
class Mag:
    """MAG (0x11), board -> host, BMM350 field in the body FLU frame [T] (tesla, SI), +-2000 uT per axis."""

    MSG_ID: ClassVar[int] = 0x11
    _BODY: ClassVar[struct.Struct] = struct.Struct('<I3f')

    timestamp_us: int = 0
    magnetic_field: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def _pack(self) -> bytes:
        return self._BODY.pack(self.timestamp_us, *_vec(self.magnetic_field, 3, 'magnetic_field'))

    @classmethod
    def _unpack(cls, body: bytes) -> Mag | None:
        t, x, y, z = cls._BODY.unpack(body)
        if not _within(MAG_RANGE, x, y, z):
            return None
        return cls(t, (x, y, z))


@dataclass(frozen=True)
class Baro:
    """BARO (0x12), board -> host, BMP390L: ``pressure`` [Pa] (300..1250 hPa), ``temperature`` [deg C]."""

    MSG_ID: ClassVar[int] = 0x12
    _BODY: ClassVar[struct.Struct] = struct.Struct('<I2f')

    timestamp_us: int = 0
    pressure: float = 0.0
    temperature: float = 0.0

    def _pack(self) -> bytes:
        return self._BODY.pack(self.timestamp_us, self.pressure, self.temperature)

    @classmethod
    def _unpack(cls, body: bytes) -> Baro | None:
        t, p, temp = cls._BODY.unpack(body)
        if not (_between(PRESSURE_RANGE, p) and _between(TEMPERATURE_RANGE, temp)):
            return None
        return cls(t, p, temp)


@dataclass(frozen=True)
class Power:
    """POWER (0x13), board -> host, INA219s: servo rail ``bus_voltage`` [V], ``servo_current`` [A].

    Index 0 = left wing servo, 1 = right. Ranges: 0..26 V, +-3.2 A per servo.
    """

    MSG_ID: ClassVar[int] = 0x13
    _BODY: ClassVar[struct.Struct] = struct.Struct('<I3f')

    timestamp_us: int = 0
    bus_voltage: float = 0.0
    servo_current: tuple[float, float] = (0.0, 0.0)

    def _pack(self) -> bytes:
        return self._BODY.pack(self.timestamp_us, self.bus_voltage,
                               *_vec(self.servo_current, N_SERVOS, 'servo_current'))

    @classmethod
    def _unpack(cls, body: bytes) -> Power | None:
        t, v, c0, c1 = cls._BODY.unpack(body)
        if not (_between(BUS_VOLTAGE_RANGE, v) and _within(CURRENT_RANGE, c0, c1)):
            return None
        return cls(t, v, (c0, c1))


@dataclass(frozen=True)
class Rc:
    """RC (0x14), board -> host, ELRS receiver: ``override_active`` and channels [us].

    Wire: u32 timestamp_us, u8 override_active, u8 n_channels (<= 16), 16 x u16
    channels (entries past n_channels are 0 and ignored).
    """

    MSG_ID: ClassVar[int] = 0x14
    _BODY: ClassVar[struct.Struct] = struct.Struct('<IBB16H')

    timestamp_us: int = 0
    override_active: bool = False
    channels: tuple[int, ...] = ()

    def _pack(self) -> bytes:
        ch = tuple(int(c) for c in self.channels)
        if len(ch) > RC_MAX_CHANNELS:
            raise ProtocolError(f'RC carries at most {RC_MAX_CHANNELS} channels, got {len(ch)}')
        return self._BODY.pack(self.timestamp_us, 1 if self.override_active else 0, len(ch),
                               *ch, *([0] * (RC_MAX_CHANNELS - len(ch))))

    @classmethod
    def _unpack(cls, body: bytes) -> Rc | None:
        t, ov, n, *ch = cls._BODY.unpack(body)
        if n > RC_MAX_CHANNELS or ov > 1:
            return None
        return cls(t, bool(ov), tuple(ch[:n]))


@dataclass(frozen=True)
class ServoCmd:
    """SERVO_CMD (0x20), host -> board: PWM pulse per wing servo [us].

    ``sequence``: the command's own u32 counter (airpulse_msgs/ServoCommand.sequence);
    ``armed`` False parks the wings. Index 0 = left, 1 = right.
    """

    MSG_ID: ClassVar[int] = 0x20
    _BODY: ClassVar[struct.Struct] = struct.Struct('<IBB2H')

    sequence: int = 0
    armed: bool = False
    pulse_us: tuple[int, int] = (1500, 1500)

    def _pack(self) -> bytes:
        p = tuple(int(x) for x in self.pulse_us)
        if len(p) != N_SERVOS:
            raise ProtocolError(f'pulse_us needs {N_SERVOS} values, got {len(p)}')
        return self._BODY.pack(self.sequence, 1 if self.armed else 0, 0, *p)

    @classmethod
    def _unpack(cls, body: bytes) -> ServoCmd | None:
        s, armed, _reserved, p0, p1 = cls._BODY.unpack(body)
        if armed > 1:
            return None
        return cls(s, bool(armed), (p0, p1))


@dataclass(frozen=True)
class Text:
    """TEXT (0x30), either direction (normally board -> host): a log line.

    Wire: u32 timestamp_us, u8 level (10 debug, 20 info, 30 warn, 40 error,
    50 fatal), then 0..200 bytes of utf-8 text (the rest of the body).
    """

    MSG_ID: ClassVar[int] = 0x30
    _BODY: ClassVar[struct.Struct] = struct.Struct('<IB')

    timestamp_us: int = 0
    level: int = LEVEL_INFO
    text: str = ''

    def _pack(self) -> bytes:
        raw = self.text.encode('utf-8')[:MAX_TEXT_BYTES]
        raw = raw.decode('utf-8', errors='ignore').encode('utf-8')  # never cut a code point
        return self._BODY.pack(self.timestamp_us, self.level) + raw

    @classmethod
    def _unpack(cls, body: bytes) -> Text:
        t, level = cls._BODY.unpack_from(body)
        return cls(t, level, body[cls._BODY.size:].decode('utf-8', errors='replace'))


Message = Heartbeat | Imu | Mag | Baro | Power | Rc | ServoCmd | Text
MESSAGE_TYPES: tuple[Any, ...] = (Heartbeat, Imu, Mag, Baro, Power, Rc, ServoCmd, Text)
BY_ID: dict[int, Any] = {t.MSG_ID: t for t in MESSAGE_TYPES}
MSG_NAMES: dict[int, str] = {Heartbeat.MSG_ID: 'HEARTBEAT', Imu.MSG_ID: 'IMU', Mag.MSG_ID: 'MAG',
                             Baro.MSG_ID: 'BARO', Power.MSG_ID: 'POWER', Rc.MSG_ID: 'RC',
                             ServoCmd.MSG_ID: 'SERVO_CMD', Text.MSG_ID: 'TEXT'}
# (min, max) body length per id; all fixed except TEXT.
BODY_LEN: dict[int, tuple[int, int]] = {t.MSG_ID: (t._BODY.size, t._BODY.size) for t in MESSAGE_TYPES}
BODY_LEN[Text.MSG_ID] = (Text._BODY.size, Text._BODY.size + MAX_TEXT_BYTES)
MAX_RAW = HEADER_SIZE + max(hi for _, hi in BODY_LEN.values()) + CRC_SIZE
MAX_ENCODED = MAX_RAW + MAX_RAW // 254 + 1
"""Longest COBS-encoded frame (without delimiters); longer runs are discarded."""


# --------------------------------------------------------------------------- encoding


def encode(msg: Message, seq: int) -> bytes:
    """One complete frame for ``msg``: ``0x00 COBS(header|body|crc32) 0x00``.

    ``seq`` is taken modulo 2^16. Raises :class:`ProtocolError` when a field
    does not fit its wire type (e.g. a pulse outside u16, a float beyond float32).
    """
    try:
        body = msg._pack()
    except (struct.error, OverflowError, TypeError) as exc:
        raise ProtocolError(f'cannot encode {type(msg).__name__}: {exc}') from exc
    raw = HEADER.pack(PROTOCOL_VERSION, msg.MSG_ID, int(seq) % SEQ_MODULO) + body
    raw += CRC.pack(zlib.crc32(raw))
    return b'\x00' + cobs.encode(raw) + b'\x00'


class Encoder:
    """Encodes messages with a sequence counter per message id (one per stream)."""

    def __init__(self) -> None:
        self._seq: dict[int, int] = {}

    def encode(self, msg: Message) -> bytes:
        seq = self._seq.get(msg.MSG_ID, 0)
        frame = encode(msg, seq)
        self._seq[msg.MSG_ID] = (seq + 1) % SEQ_MODULO
        return frame

    def reset(self) -> None:
        self._seq.clear()


# --------------------------------------------------------------------------- decoding


@dataclass
class DecoderStats:
    """Cumulative decoder counters. ``framing_errors`` = cobs + length + oversize."""

    frames: int = 0            # valid frames returned
    bytes: int = 0             # bytes fed
    crc_errors: int = 0        # CRC-32 mismatch
    cobs_errors: int = 0       # invalid COBS code sequence
    length_errors: int = 0     # too short for header+crc, or body length wrong for its id
    oversize_errors: int = 0   # more than MAX_ENCODED bytes without a delimiter
    unknown_id: int = 0        # valid CRC, unknown message id
    bad_version: int = 0       # valid CRC, other protocol version
    invalid_values: int = 0    # valid CRC, float non-finite or outside its sensor range, flag out of range
    dropped_sequence: int = 0  # sequence numbers missing, all streams
    dropped_by_id: dict[int, int] = field(default_factory=dict)

    @property
    def framing_errors(self) -> int:
        return self.cobs_errors + self.length_errors + self.oversize_errors

    @property
    def unknown_messages(self) -> int:
        return self.unknown_id + self.bad_version

    @property
    def rejected(self) -> int:
        """Every frame dropped for any reason."""
        return (self.crc_errors + self.framing_errors + self.unknown_messages + self.invalid_values)


class Decoder:
    """Streaming frame decoder: ``feed(bytes) -> [messages]``; never raises on bad input.

    Bad frames are counted in :attr:`stats` and skipped; the decoder
    resynchronises at the next 0x00. Sequence gaps are counted per message id
    (one stream each); a backwards jump (board reboot, duplicate) restarts the
    stream without counting.
    """

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._buf = b''
        self._discarding = False  # inside an over-long run: drop until the next delimiter
        self._last_seq: dict[int, int] = {}

    def reset_sequences(self) -> None:
        """Forget the last sequence number of every stream (after a reconnect)."""
        self._last_seq.clear()

    def reset(self) -> None:
        """Drop any partial frame and the sequence history (keeps the counters)."""
        self._buf = b''
        self._discarding = False
        self._last_seq.clear()

    def feed(self, data: bytes) -> list[Message]:
        """Decode every complete frame in ``data`` (plus what was buffered)."""
        return [m for _, m in self.feed_with_seq(data)]

    def feed_with_seq(self, data: bytes) -> list[tuple[int, Message]]:
        """As :meth:`feed`, returning ``(seq, message)`` pairs."""
        out: list[tuple[int, Message]] = []
        if not data:
            return out
        data = bytes(data)
        self.stats.bytes += len(data)
        parts = (self._buf + data).split(b'\x00')
        tail = parts.pop()
        if parts and self._discarding:
            parts[0] = b''  # the rest of the over-long run (already counted)
            self._discarding = False
        for chunk in parts:
            if chunk:
                self._frame(chunk, out)
        if len(tail) > MAX_ENCODED:
            if not self._discarding:
                self.stats.oversize_errors += 1
                self._discarding = True
            tail = b''
        self._buf = tail
        return out

    def _frame(self, chunk: bytes, out: list) -> None:
        st = self.stats
        if len(chunk) > MAX_ENCODED:
            st.oversize_errors += 1
            return
        try:
            raw = cobs.decode(chunk)
        except cobs.DecodeError:
            st.cobs_errors += 1
            return
        n = len(raw)
        if n < HEADER_SIZE + CRC_SIZE:
            st.length_errors += 1
            return
        if zlib.crc32(raw[:-CRC_SIZE]) != CRC.unpack_from(raw, n - CRC_SIZE)[0]:
            st.crc_errors += 1
            return
        version, msg_id, seq = HEADER.unpack_from(raw)
        if version != PROTOCOL_VERSION:
            st.bad_version += 1
            return
        cls = BY_ID.get(msg_id)
        if cls is None:
            st.unknown_id += 1
            return
        body = raw[HEADER_SIZE:-CRC_SIZE]
        lo, hi = BODY_LEN[msg_id]
        if not lo <= len(body) <= hi:
            st.length_errors += 1
            return
        msg = cls._unpack(body)
        if msg is None:
            st.invalid_values += 1
            return
        last = self._last_seq.get(msg_id)
        if last is not None:
            gap = (seq - last - 1) % SEQ_MODULO
            if gap < SEQ_MODULO // 2:
                if gap:
                    st.dropped_sequence += gap
                    st.dropped_by_id[msg_id] = st.dropped_by_id.get(msg_id, 0) + gap
        self._last_seq[msg_id] = seq
        st.frames += 1
        out.append((seq, msg))


# --------------------------------------------------------------------------- test vectors


def message_fields(msg: Message) -> dict:
    """The decoded values of ``msg`` as JSON-ready plain data (tuples -> lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(msg).items()}


def message_from_fields(msg_type: str, fields: dict) -> Message:
    """Inverse of :func:`message_fields` for the message named ``msg_type`` (e.g. ``'IMU'``)."""
    cls = BY_ID[{v: k for k, v in MSG_NAMES.items()}[msg_type]]
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})


def vector_messages() -> list[tuple[str, int, Message]]:
    """The messages of the shared test vectors: ``(name, seq, message)``; every type covered."""
    g = 9.80665
    dps = math.pi / 180.0
    f = _f32
    return [
        ('heartbeat_host_arm_request', 0, Heartbeat(sender=SENDER_HOST, armed=True, uptime_ms=1234)),
        ('heartbeat_board_idle', 7, Heartbeat(sender=SENDER_BOARD, armed=False, uptime_ms=60_000,
                                              firmware_version='airpulse-1.0.0')),
        ('heartbeat_board_armed_watchdog_rc', 65535, Heartbeat(
            sender=SENDER_BOARD, armed=True, watchdog_tripped=True, rc_override=True,
            uptime_ms=4_294_967_295, firmware_version='fw-16-bytes-long')),
        ('imu_level_at_rest', 1, Imu(1_000_000, (0.0, 0.0, f(g)), (0.0, 0.0, 0.0), f(31.5))),
        ('imu_full_range_2000dps_16g', 513, Imu(4_294_967_295, (f(16 * g), f(-16 * g), f(5.475 * g)),
                                                (f(2000 * dps), f(-2000 * dps), f(400 * dps)), f(-5.25))),
        ('mag_earth_field', 3, Mag(2_500_000, (f(20.5e-6), f(-1.25e-6), f(-44.0e-6)))),
        ('baro_sea_level', 4, Baro(2_600_000, f(101325.0), f(24.75))),
        ('power_flapping', 5, Power(2_700_000, f(8.2), (f(0.45), f(0.5)))),
        ('rc_override_8ch', 6, Rc(2_800_000, True, (1500, 1500, 988, 1500, 2012, 1000, 1000, 1000))),
        ('rc_no_channels', 0, Rc(0, False, ())),
        ('servo_cmd_armed', 42, ServoCmd(123456, True, (1100, 1900))),
        ('servo_cmd_parked', 43, ServoCmd(123457, False, (1500, 1500))),
        ('text_info', 8, Text(2_900_000, LEVEL_INFO, 'IMU ready: ICM-42688-P')),
        ('text_error_utf8', 9, Text(3_000_000, LEVEL_ERROR, 'servo rail 6.9 V < 7.5 V \u26a0')),
        ('text_empty', 10, Text(0, LEVEL_DEBUG, '')),
    ]


def make_vectors() -> list[dict]:
    """docs/protocol-vectors.json: ``name``, ``type``, ``seq``, ``hex`` (one whole frame), ``fields``."""
    return [{'name': name, 'type': MSG_NAMES[msg.MSG_ID], 'seq': seq,
             'hex': encode(msg, seq).hex(), 'fields': message_fields(msg)}
            for name, seq, msg in vector_messages()]


def write_vectors(path) -> None:
    """Write the test vectors to ``path`` (JSON, one object per vector)."""
    import json
    with open(path, 'w', encoding='utf-8') as fh:
        json.dump(make_vectors(), fh, indent=1, ensure_ascii=False)
        fh.write('\n')


if __name__ == '__main__':  # python -m airpulse_bridge.link.protocol docs/protocol-vectors.json
    import sys
    write_vectors(sys.argv[1] if len(sys.argv) > 1 else 'docs/protocol-vectors.json')
