"""A fake ``machine`` module for the firmware tests: buses route to register-level chip fakes.

``SPI`` transactions go to the chip attached to the chip-select ``Pin``
(:func:`attach_spi`); ``I2C`` memory reads/writes to the chip at an address
(:func:`attach_i2c`); ``PWM`` records duty; ``UART`` returns queued bytes.
"""

SPI_DEVICES = {}      # CS pin number -> chip
I2C_DEVICES = {}      # address -> chip
PWMS = {}             # pin number -> PWM
UARTS = {}            # id -> UART


def reset():
    SPI_DEVICES.clear()
    I2C_DEVICES.clear()
    PWMS.clear()
    UARTS.clear()


def attach_spi(cs_pin, chip):
    SPI_DEVICES[cs_pin] = chip


def attach_i2c(addr, chip):
    I2C_DEVICES[addr] = chip


class Pin:
    OUT = 1
    IN = 0
    _levels = {}

    def __init__(self, id, mode=None, value=None):
        self.id = id
        if value is not None:
            Pin._levels[id] = value

    def __call__(self, value=None):
        if value is None:
            return Pin._levels.get(self.id, 0)
        Pin._levels[self.id] = value
        chip = SPI_DEVICES.get(self.id)
        if chip is not None:
            chip.select(value == 0)

    def value(self, v=None):
        return self(v)


class SPI:
    def __init__(self, id, baudrate=1000000, polarity=0, phase=0, sck=None, mosi=None, miso=None):
        self.id = id
        self.baudrate = baudrate
        self.mode = (polarity, phase)

    def _chip(self):
        for cs, chip in SPI_DEVICES.items():
            if Pin._levels.get(cs, 1) == 0:
                return chip
        raise OSError('SPI: no chip selected')

    def write(self, data):
        self._chip().spi_write(bytes(data))

    def read(self, n, write=0):
        return self._chip().spi_read(n)


class I2C:
    def __init__(self, id, scl=None, sda=None, freq=400000):
        self.id = id
        self.freq = freq

    def _chip(self, addr):
        chip = I2C_DEVICES.get(addr)
        if chip is None:
            raise OSError(19)        # ENODEV: no ACK, as machine.I2C raises
        return chip

    def readfrom_mem(self, addr, reg, n):
        return self._chip(addr).i2c_read(reg, n)

    def writeto_mem(self, addr, reg, data):
        self._chip(addr).i2c_write(reg, bytes(data))

    def scan(self):
        return sorted(I2C_DEVICES)


class PWM:
    def __init__(self, pin, freq=50, duty_ns=0):
        self.pin = pin
        self.freq_hz = freq
        self.ns = duty_ns
        self.writes = 0
        PWMS[pin.id] = self

    def freq(self, f=None):
        if f is None:
            return self.freq_hz
        self.freq_hz = f

    def duty_ns(self, ns=None):
        if ns is None:
            return self.ns
        self.ns = ns
        self.writes += 1


class UART:
    def __init__(self, id, baudrate=115200, tx=None, rx=None):
        self.id = id
        self.baudrate = baudrate
        self.rx = bytearray()
        UARTS[id] = self

    def inject(self, data):
        self.rx += data

    def any(self):
        return len(self.rx)

    def read(self, n=None):
        if not self.rx:
            return None
        data = bytes(self.rx)
        self.rx = bytearray()
        return data
