"""BMM350 magnetometer on I2C (Bosch Sensortec datasheet BST-BMM350-DS001).

Normal mode at the configured ODR; field in tesla (docs/protocol.md MAG),
rotated into the body FLU frame by the mounting rotation.

Datasheet sections cited:
- 5.2 I2C: every read returns two dummy bytes before the register data.
- 6 register map: CHIP_ID 0x00 = 0x33; PMU_CMD_AGGR_SET 0x04 (ODR bits 3:0:
  0x02 = 400 Hz, 0x03 = 200, 0x04 = 100, 0x05 = 50, 0x06 = 25; averaging
  bits 5:4); PMU_CMD 0x06 (0x00 suspend, 0x01 normal, 0x02 update the ODR /
  averaging); PMU_CMD_STATUS_0 0x07; MAG_X_XLSB 0x31 .. TEMP_MSB 0x3C (X, Y,
  Z, temperature: 24-bit two's complement, XLSB first); OTP_CMD 0x50;
  CMD 0x7E (0xB6 soft reset).
- Scale (as the Bosch BMM350 SensorAPI, bmm350.c ``update_default_coefiecents``):
  X, Y [uT/LSB] = (1e6 / 2^20) / (14.55 * 19.46 * (1/1.5) * 0.7146);
  Z = (1e6 / 2^20) / (9.0 * 31.0 * (1/1.5) * 0.7146); temperature [deg C/LSB] =
  1 / (0.00204 * (1/1.5) * 0.7146 * 2^20), minus the 25.49 deg C offset.
  The per-part OTP compensation (offset, sensitivity, TCO/TCS, cross-axis)
  of the SensorAPI is not applied: the host's hard/soft-iron calibration of
  the installed magnetometer absorbs it.
"""

CHIP_ID = 0x00
CHIP_ID_VALUE = 0x33
PMU_CMD_AGGR_SET = 0x04
PMU_CMD = 0x06
MAG_X_XLSB = 0x31
CMD = 0x7E
ODR_CODES = ((400, 0x02), (200, 0x03), (100, 0x04), (50, 0x05), (25, 0x06))
_POWER = 1000000.0 / 1048576.0
_ADC_GAIN = 1.0 / 1.5
_LUT_GAIN = 0.714607238769531
UT_PER_LSB_XY = _POWER / (14.55 * 19.46 * _ADC_GAIN * _LUT_GAIN)
UT_PER_LSB_Z = _POWER / (9.0 * 31.0 * _ADC_GAIN * _LUT_GAIN)
DEGC_PER_LSB = 1.0 / (0.00204 * _ADC_GAIN * _LUT_GAIN * 1048576.0)
TEMP_OFFSET = 25.49


class BmmError(Exception):
    pass


def _s24(b, o):
    v = b[o] | (b[o + 1] << 8) | (b[o + 2] << 16)
    return v - 0x1000000 if v & 0x800000 else v


class BMM350:
    def __init__(self, i2c, addr=0x14, rate_hz=50, rotation=((1, 0, 0), (0, 1, 0), (0, 0, 1)),
                 sleep_us=None):
        self.i2c = i2c
        self.addr = addr
        self.rotation = rotation
        sleep = sleep_us or (lambda us: None)
        cid = self._read(CHIP_ID, 1)[0]
        if cid != CHIP_ID_VALUE:
            raise BmmError('BMM350: CHIP_ID 0x%02x at 0x%02x, expected 0x33' % (cid, addr))
        self._write(CMD, 0xB6)
        sleep(24000)
        code = 0x05
        for hz, c in ODR_CODES:
            if rate_hz <= hz:
                code = c
        self.odr_code = code
        self._write(PMU_CMD_AGGR_SET, (1 << 4) | code)    # averaging 2, ODR
        self._write(PMU_CMD, 0x02)                        # apply ODR / averaging
        sleep(1000)
        self._write(PMU_CMD, 0x01)                        # normal mode
        sleep(38000)

    def _read(self, reg, n):
        return self.i2c.readfrom_mem(self.addr, reg, n + 2)[2:]     # two dummy bytes (5.2)

    def _write(self, reg, value):
        self.i2c.writeto_mem(self.addr, reg, bytes((value,)))

    def read(self):
        """``((x, y, z) tesla, temperature deg C)``, body frame."""
        d = self._read(MAG_X_XLSB, 12)
        x = _s24(d, 0) * UT_PER_LSB_XY * 1e-6
        y = _s24(d, 3) * UT_PER_LSB_XY * 1e-6
        z = _s24(d, 6) * UT_PER_LSB_Z * 1e-6
        t = _s24(d, 9) * DEGC_PER_LSB
        t = t - TEMP_OFFSET if t > 0 else t + TEMP_OFFSET
        r = self.rotation
        return ((r[0][0] * x + r[0][1] * y + r[0][2] * z, r[1][0] * x + r[1][1] * y + r[1][2] * z,
                 r[2][0] * x + r[2][1] * y + r[2][2] * z), t)
