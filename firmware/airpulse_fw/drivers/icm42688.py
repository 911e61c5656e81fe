"""ICM-42688-P 6-axis IMU on SPI (TDK InvenSense datasheet DS-000347, rev 1.8).

Set up for +-16 g and +-2000 deg/s (the paper's ranges, docs/protocol.md IMU)
in low-noise mode at the configured output data rate; read either the data
registers (data-ready) or the FIFO (packet 3, up to 1 kHz with a slower loop).
Samples are scaled to SI (m/s^2, rad/s, deg C) and rotated into the body FLU
frame by the mounting rotation of :mod:`airpulse_fw.config`.

Datasheet sections cited:
- 12.2 / 12.3 SPI: first byte = register address, bit 7 set for a read; burst
  reads auto-increment (FIFO_DATA does not).
- 14 register map, user bank 0: DEVICE_CONFIG 0x11 (bit 0 soft reset, 1 ms),
  FIFO_CONFIG 0x16, TEMP_DATA1 0x1D .. GYRO_DATA_Z0 0x2A (big-endian,
  INTF_CONFIG0 0x4C default), INT_STATUS 0x2D (bit 3 DATA_RDY_INT),
  FIFO_COUNTH/L 0x2E/0x2F (bytes), FIFO_DATA 0x30, SIGNAL_PATH_RESET 0x4B
  (bit 1 FIFO_FLUSH), PWR_MGMT0 0x4E (gyro and accel low-noise: 0x0F, 200 us
  before any write), GYRO_CONFIG0 0x4F / ACCEL_CONFIG0 0x50 (FS_SEL bits 7:5,
  ODR bits 3:0), FIFO_CONFIG1 0x5F, INT_CONFIG 0x14, INT_SOURCE0 0x65,
  WHO_AM_I 0x75 = 0x47, REG_BANK_SEL 0x76.
- 3.1 / 3.2 sensitivity: gyro +-2000 dps 16.4 LSB/(deg/s); accel +-16 g
  2048 LSB/g. 4.13 temperature: TEMP_DATA / 132.48 + 25 deg C (16-bit
  register), FIFO_TEMP_DATA / 2.07 + 25 (8-bit, packets 1-3).
- 6.1 FIFO packet 3 (16 bytes): header, accel X/Y/Z (16-bit), gyro X/Y/Z,
  temperature (8-bit), timestamp (16-bit); header bit 7 = FIFO empty, bit 6
  accel, bit 5 gyro, bits 3:2 timestamp. Invalid samples read -32768.
"""

import struct

WHO_AM_I = 0x75
WHO_AM_I_VALUE = 0x47
REG_BANK_SEL = 0x76
DEVICE_CONFIG = 0x11
INT_CONFIG = 0x14
FIFO_CONFIG = 0x16
TEMP_DATA1 = 0x1D
INT_STATUS = 0x2D
FIFO_COUNTH = 0x2E
FIFO_DATA = 0x30
SIGNAL_PATH_RESET = 0x4B
PWR_MGMT0 = 0x4E
GYRO_CONFIG0 = 0x4F
ACCEL_CONFIG0 = 0x50
FIFO_CONFIG1 = 0x5F
INT_SOURCE0 = 0x65

# ODR codes of GYRO_CONFIG0 / ACCEL_CONFIG0 bits 3:0 (datasheet 14.18, 14.20)
ODR_CODES = {1000: 0x06, 500: 0x0F, 200: 0x07, 100: 0x08, 50: 0x09, 2000: 0x05}
FS_16G = 0      # ACCEL_FS_SEL 000 = +-16 g
FS_2000DPS = 0  # GYRO_FS_SEL 000 = +-2000 dps
ACCEL_LSB_PER_G = 2048.0
GYRO_LSB_PER_DPS = 16.4
G = 9.80665
DEG = 0.017453292519943295
PACKET3 = 16
HEADER_EMPTY = 0x80


class IcmError(Exception):
    pass


class ICM42688:
    """The IMU: ``spi`` (machine.SPI, mode 0/3), ``cs`` (machine.Pin, output, idle high)."""

    def __init__(self, spi, cs, odr_hz=100, rotation=((1, 0, 0), (0, 1, 0), (0, 0, 1)), fifo=False,
                 sleep_us=None):
        if odr_hz not in ODR_CODES:
            raise IcmError('ICM-42688-P: ODR %r Hz not one of %r' % (odr_hz, sorted(ODR_CODES)))
        self.spi = spi
        self.cs = cs
        self.odr_hz = odr_hz
        self.rotation = rotation
        self.fifo = fifo
        self._sleep_us = sleep_us or (lambda us: None)
        self._buf1 = bytearray(1)
        self.a_scale = G / ACCEL_LSB_PER_G
        self.g_scale = DEG / GYRO_LSB_PER_DPS
        self.fifo_overflows = 0
        self.cs(1)
        self.init()

    # -- SPI (datasheet 12.3) --------------------------------------------------

    def read(self, reg, n):
        self.cs(0)
        try:
            self.spi.write(bytes((reg | 0x80,)))
            return self.spi.read(n)
        finally:
            self.cs(1)

    def write(self, reg, value):
        self.cs(0)
        try:
            self.spi.write(bytes((reg & 0x7F, value & 0xFF)))
        finally:
            self.cs(1)

    # -- set-up ----------------------------------------------------------------

    def init(self):
        who = self.read(WHO_AM_I, 1)[0]
        if who != WHO_AM_I_VALUE:
            raise IcmError('ICM-42688-P: WHO_AM_I 0x%02x, expected 0x%02x (SPI wiring, CS pin?)'
                           % (who, WHO_AM_I_VALUE))
        self.write(REG_BANK_SEL, 0)
        self.write(DEVICE_CONFIG, 0x01)          # soft reset (14.1), wait 1 ms
        self._sleep_us(1000)
        self.write(REG_BANK_SEL, 0)
        odr = ODR_CODES[self.odr_hz]
        self.write(GYRO_CONFIG0, (FS_2000DPS << 5) | odr)
        self.write(ACCEL_CONFIG0, (FS_16G << 5) | odr)
        self.write(INT_CONFIG, 0x03)             # INT1 push-pull, active high, pulsed
        self.write(INT_SOURCE0, 0x08)            # UI data ready -> INT1
        if self.fifo:
            self.write(FIFO_CONFIG1, 0x07)       # temp + gyro + accel: packet 3
            self.write(FIFO_CONFIG, 0x40)        # stream-to-FIFO
        self.write(PWR_MGMT0, 0x0F)              # gyro + accel low-noise mode
        self._sleep_us(200)                      # no register writes for 200 us (14.36)
        if self.fifo:
            self.flush()

    def flush(self):
        self.write(SIGNAL_PATH_RESET, 0x02)      # FIFO flush

    # -- samples ---------------------------------------------------------------

    def _body(self, ax, ay, az, gx, gy, gz):
        r = self.rotation
        a = self.a_scale
        g = self.g_scale
        ax, ay, az = ax * a, ay * a, az * a
        gx, gy, gz = gx * g, gy * g, gz * g
        return ((r[0][0] * ax + r[0][1] * ay + r[0][2] * az, r[1][0] * ax + r[1][1] * ay + r[1][2] * az,
                 r[2][0] * ax + r[2][1] * ay + r[2][2] * az),
                (r[0][0] * gx + r[0][1] * gy + r[0][2] * gz, r[1][0] * gx + r[1][1] * gy + r[1][2] * gz,
                 r[2][0] * gx + r[2][1] * gy + r[2][2] * gz))

    def data_ready(self):
        return bool(self.read(INT_STATUS, 1)[0] & 0x08)

    def read_sample(self):
        """Data registers (data-ready mode): ``(accel m/s^2, gyro rad/s, temperature deg C)``, body frame."""
        t, ax, ay, az, gx, gy, gz = struct.unpack('>7h', self.read(TEMP_DATA1, 14))
        accel, gyro = self._body(ax, ay, az, gx, gy, gz)
        return accel, gyro, t / 132.48 + 25.0

    def fifo_count(self):
        return struct.unpack('>H', self.read(FIFO_COUNTH, 2))[0]

    def read_fifo(self, max_packets=32):
        """Every complete packet 3 in the FIFO (oldest first), as in :meth:`read_sample`."""
        n = self.fifo_count() // PACKET3
        if n > max_packets:
            self.fifo_overflows += n - max_packets
            n = max_packets
        out = []
        if n == 0:
            return out
        data = self.read(FIFO_DATA, n * PACKET3)
        for i in range(n):
            o = i * PACKET3
            header = data[o]
            if header & HEADER_EMPTY or header & 0x60 != 0x60:
                break
            ax, ay, az, gx, gy, gz, temp = struct.unpack_from('>6hb', data, o + 1)
            if ax == -32768 or gx == -32768:
                continue                          # invalid sample (sensor starting up)
            accel, gyro = self._body(ax, ay, az, gx, gy, gz)
            out.append((accel, gyro, temp / 2.07 + 25.0))
        return out
