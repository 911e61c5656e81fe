"""BMP390(L) barometer on I2C (Bosch Sensortec datasheet BST-BMP390-DS002).

Normal mode with pressure oversampling x8, temperature x1, IIR coefficient 1
and the ODR closest to the configured rate; compensated pressure [Pa] and
temperature [deg C] by the datasheet's floating-point formulas.

Datasheet sections cited:
- 4.3.1 CHIP_ID 0x00 = 0x60; 4.3.4 STATUS 0x03; 4.3.5 DATA_0..5 0x04..0x09
  (pressure then temperature, 24-bit unsigned, XLSB first); 4.3.14 PWR_CTRL
  0x1B (press_en bit 0, temp_en bit 1, mode bits 5:4, 11 = normal); 4.3.15 OSR
  0x1C (osr_p bits 2:0, osr_t bits 5:3); 4.3.16 ODR 0x1D (odr_sel: 0 = 200 Hz,
  1 = 100, 2 = 50, 3 = 25, ...); 4.3.18 CONFIG 0x1F (iir_filter bits 3:1);
  4.3.20 CMD 0x7E (0xB6 soft reset).
- 3.11.1 / table 22 (memory map of the calibration data): NVM_PAR_T1 (u16,
  0x31), T2 (u16), T3 (i8), P1 (i16), P2 (i16), P3 (i8), P4 (i8), P5 (u16),
  P6 (u16), P7 (i8), P8 (i8), P9 (i16), P10 (i8), P11 (i8) up to 0x45;
  floating-point coefficients: PAR_T1 = NVM_PAR_T1 / 2^-8, PAR_T2 = / 2^30,
  PAR_T3 = / 2^48, PAR_P1 = (NVM_PAR_P1 - 2^14) / 2^20, PAR_P2 =
  (NVM_PAR_P2 - 2^14) / 2^29, PAR_P3 = / 2^32, PAR_P4 = / 2^37, PAR_P5 = / 2^-3,
  PAR_P6 = / 2^6, PAR_P7 = / 2^8, PAR_P8 = / 2^15, PAR_P9 = / 2^48, PAR_P10 =
  / 2^48, PAR_P11 = / 2^65.
- 9.2 / 9.3 (appendix, compensation in floating point): t_lin =
  (ut - PAR_T1) PAR_T2 + (ut - PAR_T1)^2 PAR_T3; pressure = out1 + out2 + pd4
  with out1 = P5 + P6 t + P7 t^2 + P8 t^3, out2 = up (P1 + P2 t + P3 t^2 +
  P4 t^3), pd4 = up^2 (P9 + P10 t) + up^3 P11.
"""

import struct

CHIP_ID = 0x00
CHIP_ID_VALUE = 0x60
STATUS = 0x03
DATA_0 = 0x04
PWR_CTRL = 0x1B
OSR = 0x1C
ODR = 0x1D
CONFIG = 0x1F
NVM_PAR_T1 = 0x31
CMD = 0x7E
ODR_SEL = ((200, 0), (100, 1), (50, 2), (25, 3), (12, 4))


class BmpError(Exception):
    pass


def coefficients(nvm):
    """The 21 NVM bytes (0x31..0x45) as the floating-point PAR_* of datasheet 9.1."""
    t1, t2, t3, p1, p2, p3, p4, p5, p6, p7, p8, p9, p10, p11 = struct.unpack('<HHbhhbbHHbbhbb', nvm)
    return (t1 * 256.0, t2 / 1073741824.0, t3 / 281474976710656.0,
            (p1 - 16384) / 1048576.0, (p2 - 16384) / 536870912.0, p3 / 4294967296.0,
            p4 / 137438953472.0, p5 * 8.0, p6 / 64.0, p7 / 256.0, p8 / 32768.0,
            p9 / 281474976710656.0, p10 / 281474976710656.0, p11 / 36893488147419103232.0)


def compensate(par, ut, up):
    """Datasheet 9.2 (temperature) and 9.3 (pressure): ``(pressure Pa, temperature deg C)``."""
    t1, t2, t3, p1, p2, p3, p4, p5, p6, p7, p8, p9, p10, p11 = par
    d = ut - t1
    t = d * t2 + d * d * t3
    t_2 = t * t
    t_3 = t_2 * t
    out1 = p5 + p6 * t + p7 * t_2 + p8 * t_3
    out2 = up * (p1 + p2 * t + p3 * t_2 + p4 * t_3)
    up2 = up * up
    pd4 = up2 * (p9 + p10 * t) + up2 * up * p11
    return out1 + out2 + pd4, t


class BMP390:
    def __init__(self, i2c, addr=0x77, rate_hz=50, sleep_us=None):
        self.i2c = i2c
        self.addr = addr
        sleep = sleep_us or (lambda us: None)
        cid = self._read(CHIP_ID, 1)[0]
        if cid != CHIP_ID_VALUE:
            raise BmpError('BMP390: CHIP_ID 0x%02x at 0x%02x, expected 0x60' % (cid, addr))
        self._write(CMD, 0xB6)                    # soft reset
        sleep(10000)
        self.par = coefficients(self._read(NVM_PAR_T1, 21))
        odr = 2
        for hz, code in ODR_SEL:
            if rate_hz <= hz:
                odr = code
        self._write(OSR, 0x03)                    # osr_p x8, osr_t x1
        self._write(ODR, odr)
        self._write(CONFIG, 0x02)                 # IIR coefficient 1
        self._write(PWR_CTRL, 0x33)               # normal mode, pressure + temperature
        self.odr_code = odr

    def _read(self, reg, n):
        return self.i2c.readfrom_mem(self.addr, reg, n)

    def _write(self, reg, value):
        self.i2c.writeto_mem(self.addr, reg, bytes((value,)))

    def read_raw(self):
        d = self._read(DATA_0, 6)
        up = d[0] | (d[1] << 8) | (d[2] << 16)
        ut = d[3] | (d[4] << 8) | (d[5] << 16)
        return ut, up

    def read(self):
        """``(pressure Pa, temperature deg C)``, compensated."""
        ut, up = self.read_raw()
        return compensate(self.par, float(ut), float(up))
