"""CRSF frames from the ELRS receiver (portable: the board feeds it UART bytes).

Crossfire protocol as ExpressLRS and TBS document it (TBS "CRSF protocol"
spec; ExpressLRS src/lib/CrsfProtocol/crsf_protocol.h):

- frame: ``sync | len | type | payload | crc8``; sync 0xC8 (flight controller
  address; 0xEE/0xEA are also seen); ``len`` counts type + payload + crc (2..62);
- CRC-8/DVB-S2 (polynomial 0xD5, init 0, no reflection, no final XOR) over
  type and payload; check value of ``123456789`` 0xBC;
- 0x16 RC_CHANNELS_PACKED: 22 bytes, 16 channels x 11 bits, little-endian,
  LSB first; ticks 172..1811 = 988..2012 us, 992 = 1500 us (us = 1500 +
  (ticks - 992) * 5 / 8);
- 0x14 LINK_STATISTICS: 10 bytes: uplink RSSI ant. 1 / ant. 2 (-dBm), uplink
  link quality [%], uplink SNR [dB, int8], active antenna, RF mode, uplink TX
  power (index), downlink RSSI (-dBm), downlink LQ [%], downlink SNR [dB].
"""

SYNC_BYTES = (0xC8, 0xEE, 0xEA)
TYPE_LINK_STATISTICS = 0x14
TYPE_RC_CHANNELS = 0x16
MAX_FRAME = 64

_T = None


def crc8_dvb_s2(data, crc=0):
    global _T
    if _T is None:
        t = bytearray(256)
        for i in range(256):
            c = i
            for _ in range(8):
                c = ((c << 1) ^ 0xD5) & 0xFF if c & 0x80 else (c << 1) & 0xFF
            t[i] = c
        _T = t
    for b in data:
        crc = _T[crc ^ b]
    return crc


def ticks_to_us(ticks):
    """CRSF ticks to us as ExpressLRS (C integer division, toward zero): 172 -> 988, 1811 -> 2011."""
    d = (ticks - 992) * 5
    return 1500 + (d // 8 if d >= 0 else -((-d) // 8))


def us_to_ticks(us):
    return 992 + ((us - 1500) * 8) // 5


def unpack_channels(payload):
    """16 x 11-bit channels (ticks) from the 22-byte RC_CHANNELS_PACKED payload."""
    out = []
    acc = 0
    bits = 0
    for b in payload:
        acc |= b << bits
        bits += 8
        while bits >= 11 and len(out) < 16:
            out.append(acc & 0x7FF)
            acc >>= 11
            bits -= 11
    return out


def pack_channels(ticks):
    """Inverse of :func:`unpack_channels` (tests, simulators)."""
    acc = 0
    for i in range(16):
        acc |= (ticks[i] & 0x7FF) << (11 * i)
    return bytes((acc >> (8 * i)) & 0xFF for i in range(22))


def frame(ftype, payload, sync=0xC8):
    body = bytes((ftype,)) + bytes(payload)
    return bytes((sync, len(body) + 1)) + body + bytes((crc8_dvb_s2(body),))


class LinkStats:
    def __init__(self, p):
        self.uplink_rssi_dbm = (-p[0], -p[1])
        self.uplink_lq = p[2]
        self.uplink_snr = p[3] - 256 if p[3] > 127 else p[3]
        self.antenna = p[4]
        self.rf_mode = p[5]
        self.tx_power = p[6]
        self.downlink_rssi_dbm = -p[7]
        self.downlink_lq = p[8]
        self.downlink_snr = p[9] - 256 if p[9] > 127 else p[9]


class Parser:
    """Streaming CRSF parser: ``feed(bytes)``; channels [us] in :attr:`channels_us`.

    Bad frames (CRC, length) are counted and skipped; the parser resynchronises
    on the next sync byte. ``last_rc`` is the ``clock()`` of the newest
    RC_CHANNELS frame (None: none yet).
    """

    def __init__(self, clock=None):
        self.clock = clock
        self.buf = bytearray()
        self.channels_us = []
        self.link = None
        self.frames = 0
        self.crc_errors = 0
        self.length_errors = 0
        self.last_rc = None
        self.other = 0

    def feed(self, data):
        buf = self.buf
        buf += data
        i = 0
        n = len(buf)
        while i < n:
            if buf[i] not in SYNC_BYTES:
                i += 1
                continue
            if i + 2 > n:
                break
            ln = buf[i + 1]
            if ln < 2 or ln > MAX_FRAME - 2:
                self.length_errors += 1
                i += 1
                continue
            end = i + 2 + ln
            if end > n:
                break
            body = bytes(buf[i + 2:end - 1])
            if crc8_dvb_s2(body) != buf[end - 1]:
                self.crc_errors += 1
                i += 1
                continue
            self._handle(body[0], body[1:])
            i = end
        self.buf = buf[i:]

    def _handle(self, ftype, payload):
        self.frames += 1
        if ftype == TYPE_RC_CHANNELS and len(payload) == 22:
            self.channels_us = [ticks_to_us(t) for t in unpack_channels(payload)]
            self.last_rc = self.clock() if self.clock is not None else 0
        elif ftype == TYPE_LINK_STATISTICS and len(payload) == 10:
            self.link = LinkStats(payload)
        else:
            self.other += 1

    def link_up(self, now, failsafe_us):
        return self.last_rc is not None and now - self.last_rc < failsafe_us
