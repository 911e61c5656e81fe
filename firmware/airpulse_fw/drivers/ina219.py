"""INA219 current/power monitor on I2C (Texas Instruments datasheet SBOS448G).

One per wing servo: servo current [A] through the shunt and the servo rail
(bus) voltage [V], docs/protocol.md POWER.

Datasheet sections cited:
- 8.6 register map (16-bit, big-endian): configuration 0x00, shunt voltage
  0x01 (LSB 10 uV, two's complement), bus voltage 0x02 (bits 15:3, LSB 4 mV;
  bit 1 CNVR, bit 0 OVF), power 0x03, current 0x04, calibration 0x05.
- 8.6.2.1 configuration: RST bit 15, BRNG bit 13 (1 = 32 V), PG bits 12:11
  (11 = /8, +-320 mV), BADC bits 10:7 and SADC bits 6:3 (0011 = 12-bit,
  532 us), MODE bits 2:0 (111 = shunt and bus, continuous): 0x399F.
- 8.5.1 programming: Current_LSB = max expected current / 2^15; Cal =
  trunc(0.04096 / (Current_LSB * R_shunt)) (eq. 1); Current = shunt
  voltage register * Cal / 4096 (eq. 4), in Current_LSB units.
"""

import struct

CONFIG = 0x00
SHUNT = 0x01
BUS = 0x02
CURRENT = 0x04
CALIBRATION = 0x05
CONFIG_32V_320MV_12BIT = 0x399F


class InaError(Exception):
    pass


class INA219:
    def __init__(self, i2c, addr=0x40, shunt_ohm=0.1, max_current_a=3.2):
        self.i2c = i2c
        self.addr = addr
        self.current_lsb = max_current_a / 32768.0
        self.cal = int(0.04096 / (self.current_lsb * shunt_ohm))
        if not 0 < self.cal <= 0xFFFE:
            raise InaError('INA219 0x%02x: calibration %d out of range (shunt %r ohm, max %r A)'
                           % (addr, self.cal, shunt_ohm, max_current_a))
        try:
            self._write(CONFIG, 0x8000)                      # reset
            self._write(CONFIG, CONFIG_32V_320MV_12BIT)
            self._write(CALIBRATION, self.cal & 0xFFFE)      # bit 0 is not used
        except OSError as exc:
            raise InaError('INA219: no answer at I2C 0x%02x (%s)' % (addr, exc))
        if self._read(CONFIG) != CONFIG_32V_320MV_12BIT:
            raise InaError('INA219 0x%02x: configuration did not stick' % addr)

    def _read(self, reg):
        return struct.unpack('>H', self.i2c.readfrom_mem(self.addr, reg, 2))[0]

    def _write(self, reg, value):
        self.i2c.writeto_mem(self.addr, reg, struct.pack('>H', value))

    def bus_voltage(self):
        """Bus voltage [V] (register 0x02 bits 15:3 x 4 mV)."""
        return (self._read(BUS) >> 3) * 0.004

    def shunt_voltage(self):
        v = self._read(SHUNT)
        return (v - 0x10000 if v & 0x8000 else v) * 1e-5

    def current(self):
        """Current [A] (register 0x04 x Current_LSB)."""
        v = self._read(CURRENT)
        return (v - 0x10000 if v & 0x8000 else v) * self.current_lsb
