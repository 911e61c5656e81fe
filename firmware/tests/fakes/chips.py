"""Register-level fakes of the board's chips, written from their datasheets (cited in each class).

Each holds a register file with the reset values, decodes the bus
transactions (SPI address byte with the read bit and auto-increment; I2C
register writes/reads), converts a physical state set by the test into raw
register contents at the configured full scale, and fills the FIFO with
packets of the documented layout.
"""

import struct

G = 9.80665
DEG = 0.017453292519943295


def _clip16(x):
    x = int(round(x))
    return -32767 if x < -32767 else (32767 if x > 32767 else x)


class ICM42688Fake:
    """ICM-42688-P (DS-000347): bank-0 registers, WHO_AM_I 0x47, FS_SEL/ODR, LN mode, data registers
    (big-endian), INT_STATUS data ready, FIFO packet 3 (16 bytes) with FIFO_COUNT in bytes."""

    # sensitivity per FS_SEL code (datasheet tables 1 and 2): LSB/g, LSB/(deg/s)
    ACCEL_LSB_PER_G = (2048.0, 4096.0, 8192.0, 16384.0)
    GYRO_LSB_PER_DPS = (16.4, 32.8, 65.5, 131.0, 262.0, 524.3, 1048.6, 2097.2)

    def __init__(self):
        self.reg = bytearray(128)
        self._reset()
        self.selected = False
        self._addr = None
        self._read = False
        self.fifo = bytearray()
        self.writes = []
        self.accel = (0.0, 0.0, G)       # sensor frame, m/s^2
        self.gyro = (0.0, 0.0, 0.0)      # rad/s
        self.temp = 25.0
        self.resets = 0

    def _reset(self):
        self.reg[:] = bytes(128)
        self.reg[0x75] = 0x47
        self.reg[0x4F] = 0x06            # GYRO_CONFIG0 reset: +-2000 dps, 1 kHz
        self.reg[0x50] = 0x06            # ACCEL_CONFIG0 reset: +-16 g, 1 kHz
        self.reg[0x4C] = 0x30            # INTF_CONFIG0: big-endian data and count
        self.reg[0x16] = 0x00            # FIFO bypass

    # physics -> raw
    def ln_mode(self):
        return self.reg[0x4E] & 0x0F == 0x0F

    def raw(self):
        sa = self.ACCEL_LSB_PER_G[self.reg[0x50] >> 5]
        sg = self.GYRO_LSB_PER_DPS[self.reg[0x4F] >> 5]
        a = [_clip16(v / G * sa) for v in self.accel]
        g = [_clip16(v / DEG * sg) for v in self.gyro]
        return a, g

    def push_fifo(self, n=1, timestamp=0):
        """n samples of the current state into the FIFO as packet 3 (FIFO_CONFIG1 temp|gyro|accel)."""
        if self.reg[0x16] >> 6 == 0 or self.reg[0x5F] & 0x07 != 0x07 or not self.ln_mode():
            return
        a, g = self.raw()
        t8 = int(round((self.temp - 25.0) * 2.07))
        for _ in range(n):
            self.fifo += struct.pack('>B6hbH', 0x68, a[0], a[1], a[2], g[0], g[1], g[2], t8, timestamp & 0xFFFF)
        self.reg[0x2D] |= 0x08

    # bus
    def select(self, on):
        self.selected = on
        if on:
            self._addr = None

    def spi_write(self, data):
        if not self.selected:
            raise OSError('ICM42688: written while CS high')
        i = 0
        if self._addr is None:
            self._read = bool(data[0] & 0x80)
            self._addr = data[0] & 0x7F
            i = 1
        for b in data[i:]:
            self._write_reg(self._addr, b)
            self._addr += 1

    def _write_reg(self, addr, value):
        self.writes.append((addr, value))
        if addr == 0x11 and value & 0x01:
            self.resets += 1
            self._reset()
            self.fifo = bytearray()
            return
        if addr == 0x4B and value & 0x02:
            self.fifo = bytearray()
            return
        self.reg[addr] = value

    def spi_read(self, n):
        if not self.selected or not self._read:
            raise OSError('ICM42688: read without a read address')
        out = bytearray()
        for _ in range(n):
            out.append(self._read_reg(self._addr))
            if self._addr != 0x30:          # FIFO_DATA does not auto-increment
                self._addr += 1
        return bytes(out)

    def _read_reg(self, addr):
        if 0x1D <= addr <= 0x2A:
            if addr == 0x1D:                 # a burst read latches one sample
                a, g = self.raw() if self.ln_mode() else ([-32768] * 3, [-32768] * 3)
                t = _clip16((self.temp - 25.0) * 132.48)
                self._latched = struct.pack('>7h', t, a[0], a[1], a[2], g[0], g[1], g[2])
            return self._latched[addr - 0x1D]
        if addr == 0x2D:
            v = self.reg[0x2D]
            self.reg[0x2D] = 0                # cleared on read
            return v
        if addr == 0x2E:
            return (len(self.fifo) >> 8) & 0xFF
        if addr == 0x2F:
            return len(self.fifo) & 0xFF
        if addr == 0x30:
            if not self.fifo:
                return 0x80
            b = self.fifo[0]
            self.fifo = self.fifo[1:]
            return b
        return self.reg[addr]


class BMP390Fake:
    """BMP390 (BST-BMP390-DS002): CHIP_ID 0x60, calibration NVM at 0x31..0x45, 24-bit raw data
    registers; the raw values for a set pressure and temperature are found by inverting the
    datasheet's compensation (9.2, 9.3) by bisection, in this fake's own double precision."""

    # an illustrative set of NVM calibration words (the datasheet's types and value ranges)
    NVM = (27531, 19108, -7, -1813, -2697, 35, 0, 25552, 31184, 3, -6, 16218, 8, -12)

    def __init__(self):
        self.reg = bytearray(256)
        self.reg[0x00] = 0x60
        self.reg[0x31:0x46] = struct.pack('<HHbhhbbHHbbhbb', *self.NVM)
        self.resets = 0
        self.set(101325.0, 24.0)

    def _par(self):
        t1, t2, t3, p1, p2, p3, p4, p5, p6, p7, p8, p9, p10, p11 = self.NVM
        return (t1 * 2.0 ** 8, t2 / 2.0 ** 30, t3 / 2.0 ** 48, (p1 - 2 ** 14) / 2.0 ** 20,
                (p2 - 2 ** 14) / 2.0 ** 29, p3 / 2.0 ** 32, p4 / 2.0 ** 37, p5 * 2.0 ** 3, p6 / 2.0 ** 6,
                p7 / 2.0 ** 8, p8 / 2.0 ** 15, p9 / 2.0 ** 48, p10 / 2.0 ** 48, p11 / 2.0 ** 65)

    def _temp(self, ut):
        par = self._par()
        d = ut - par[0]
        return d * par[1] + d * d * par[2]

    def _press(self, up, t):
        par = self._par()
        out1 = par[7] + par[8] * t + par[9] * t ** 2 + par[10] * t ** 3
        out2 = up * (par[3] + par[4] * t + par[5] * t ** 2 + par[6] * t ** 3)
        return out1 + out2 + up * up * (par[11] + par[12] * t) + up ** 3 * par[13]

    @staticmethod
    def _bisect(f, target):
        lo, hi = 0, (1 << 24) - 1
        increasing = f(hi) > f(lo)
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if (f(mid) < target) == increasing:
                lo = mid
            else:
                hi = mid
        return lo if abs(f(lo) - target) <= abs(f(hi) - target) else hi

    def set(self, pressure_pa, temp_c):
        ut = self._bisect(self._temp, temp_c)
        t = self._temp(ut)
        up = self._bisect(lambda u: self._press(u, t), pressure_pa)
        self.ut, self.up = ut, up
        self.expected = (self._press(up, t), t)      # what the raw words really mean
        self.reg[0x04:0x07] = bytes((up & 0xFF, (up >> 8) & 0xFF, up >> 16))
        self.reg[0x07:0x0A] = bytes((ut & 0xFF, (ut >> 8) & 0xFF, ut >> 16))

    def i2c_read(self, reg, n):
        if self.reg[0x1B] & 0x30 != 0x30 and 0x04 <= reg <= 0x09:
            return bytes(n)                  # not measuring: no data
        return bytes(self.reg[reg:reg + n])

    def i2c_write(self, reg, data):
        for i, b in enumerate(data):
            if reg + i == 0x7E and b == 0xB6:
                self.resets += 1
                self.reg[0x1B:0x20] = bytes(5)
                continue
            self.reg[reg + i] = b


def _s24(v):
    v = int(round(v))
    return bytes(((v & 0xFF), (v >> 8) & 0xFF, (v >> 16) & 0xFF))


class BMM350Fake:
    """BMM350 (BST-BMM350-DS001): CHIP_ID 0x33, two dummy bytes on every I2C read, PMU_CMD modes,
    24-bit two's-complement X/Y/Z/temperature at 0x31..0x3C."""

    POWER = 1000000.0 / 1048576.0
    XY = POWER / (14.55 * 19.46 * (1 / 1.5) * 0.714607238769531)
    Z = POWER / (9.0 * 31.0 * (1 / 1.5) * 0.714607238769531)
    T = 1.0 / (0.00204 * (1 / 1.5) * 0.714607238769531 * 1048576.0)

    def __init__(self):
        self.reg = bytearray(128)
        self.reg[0x00] = 0x33
        self.mode = 0
        self.field = (20e-6, -2e-6, -40e-6)
        self.temp = 24.0

    def i2c_read(self, reg, n):
        data = bytearray(self.reg)
        if self.mode == 1:
            x, y, z = (v * 1e6 for v in self.field)
            raw_t = (self.temp + 25.49) / self.T
            data[0x31:0x3D] = _s24(x / self.XY) + _s24(y / self.XY) + _s24(z / self.Z) + _s24(raw_t)
        return b'\x00\x00' + bytes(data[reg:reg + n - 2])

    def i2c_write(self, reg, data):
        v = data[0]
        if reg == 0x06:
            if v in (0, 1):
                self.mode = v
        elif reg == 0x7E and v == 0xB6:
            self.mode = 0
            self.reg[0x04] = 0
        else:
            self.reg[reg] = v


class INA219Fake:
    """INA219 (SBOS448G): 16-bit big-endian registers, reset 0x399F, shunt LSB 10 uV, bus LSB 4 mV
    in bits 15:3 with CNVR, current = shunt * calibration / 4096 (eq. 4)."""

    def __init__(self, shunt_ohm=0.1):
        self.shunt_ohm = shunt_ohm
        self.regs = {0: 0x399F, 5: 0}
        self.bus_v = 8.2
        self.current_a = 0.0

    def i2c_read(self, reg, n):
        shunt = int(round(self.current_a * self.shunt_ohm / 1e-5))
        if reg == 1:
            v = shunt & 0xFFFF
        elif reg == 2:
            v = (int(round(self.bus_v / 0.004)) << 3) | 0x02
        elif reg == 4:
            v = int(shunt * self.regs[5] / 4096) & 0xFFFF
        else:
            v = self.regs.get(reg, 0)
        return struct.pack('>H', v)[:n]

    def i2c_write(self, reg, data):
        v = struct.unpack('>H', data)[0]
        if reg == 0 and v & 0x8000:
            self.regs = {0: 0x399F, 5: 0}
            return
        self.regs[reg] = v
