"""The ESP32-S3 board: drivers from :mod:`airpulse_fw.config`, the host link, the main loop.

Imports ``machine`` (and ``network``/``socket`` for the WiFi link), so it
runs on the board only (the tests inject a fake ``machine``). The loop:

- one cycle every IMU period at 100 Hz (10 ms); above 200 Hz the IMU runs
  from its FIFO at ``IMU_RATE_HZ`` (up to 1 kHz) and each 5 ms cycle sends
  every sample in it, stamped back from the read time one ODR period apart;
- each cycle: host bytes -> core; CRSF bytes -> override/channels; watchdog
  tick and servo pulses; IMU; MAG/BARO/POWER when due on their rates;
  HEARTBEAT/RC; the frames out; its own busy time and lateness
  (:class:`airpulse_fw.core.LoopTimer`), reported as TEXT every
  ``LOOP_REPORT_S`` s.
"""

import time

import machine

from airpulse_fw import VERSION, config, core, crsf
from airpulse_fw import protocol as proto
from airpulse_fw.drivers.bmm350 import BMM350
from airpulse_fw.drivers.bmp390 import BMP390
from airpulse_fw.drivers.icm42688 import ICM42688
from airpulse_fw.drivers.ina219 import INA219
from airpulse_fw.drivers.servo import Servo

FIFO_ABOVE_HZ = 200
MIN_CYCLE_US = 5000


class Clock:
    """Microseconds since boot, unbounded, from ``time.ticks_us`` (wraps at 2^30 on the ESP32)."""

    def __init__(self, ticks_us=None, ticks_diff=None):
        self._ticks = ticks_us or time.ticks_us
        self._diff = ticks_diff or time.ticks_diff
        self._last = self._ticks()
        self.us = 0

    def __call__(self):
        t = self._ticks()
        self.us += self._diff(t, self._last)
        self._last = t
        return self.us


class UsbLink:
    """USB-CDC serial (the S3's native USB, the REPL's port): binary, Ctrl-C disabled."""

    def __init__(self):
        import select
        import sys

        import micropython
        micropython.kbd_intr(-1)          # 0x03 in a frame must not interrupt the firmware
        self._in = sys.stdin.buffer
        self._out = sys.stdout.buffer
        self._poll = select.poll()
        self._poll.register(sys.stdin, select.POLLIN)
        self.description = 'usb-cdc'

    def read(self):
        data = b''
        while self._poll.poll(0):
            chunk = self._in.read(1)
            if not chunk:
                break
            data += chunk
            if len(data) >= 256:
                break
        return data

    def write(self, data):
        if data:
            self._out.write(data)


class TcpLink:
    """WiFi station + TCP server on ``port`` (board_bridge --port tcp://ROBOT:5760); one host at a time."""

    def __init__(self, ssid, password, port, timeout_s=20):
        import network
        import socket
        wlan = network.WLAN(network.STA_IF)
        wlan.active(True)
        if not wlan.isconnected():
            wlan.connect(ssid, password)
            t0 = time.ticks_ms()
            while not wlan.isconnected():
                if time.ticks_diff(time.ticks_ms(), t0) > timeout_s * 1000:
                    raise OSError('WiFi %r: not connected after %d s' % (ssid, timeout_s))
                time.sleep_ms(100)
        self.ip = wlan.ifconfig()[0]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(('0.0.0.0', port))
        self.sock.listen(1)
        self.sock.setblocking(False)
        self.client = None
        self.description = 'tcp://%s:%d' % (self.ip, port)

    def read(self):
        try:
            conn, _addr = self.sock.accept()
        except OSError:
            pass
        else:
            if self.client is not None:
                self.client.close()
            conn.setblocking(False)
            self.client = conn
        if self.client is None:
            return b''
        try:
            data = self.client.recv(512)
        except OSError:
            return b''
        if data == b'':                 # closed by the host
            self.client.close()
            self.client = None
        return data or b''

    def write(self, data):
        if self.client is None or not data:
            return
        try:
            self.client.write(data)
        except OSError:
            self.client.close()
            self.client = None


class Board:
    """Every part of the board, built from the config (``cfg``: the config module or a stand-in)."""

    def __init__(self, cfg=config, link=None, clock=None):
        self.cfg = cfg
        self.clock = clock or Clock()
        sleep = getattr(time, 'sleep_us', None)
        spi = machine.SPI(cfg.IMU_SPI_ID, baudrate=cfg.IMU_SPI_BAUD, polarity=1, phase=1,
                          sck=machine.Pin(cfg.IMU_SCK), mosi=machine.Pin(cfg.IMU_MOSI),
                          miso=machine.Pin(cfg.IMU_MISO))
        cs = machine.Pin(cfg.IMU_CS, machine.Pin.OUT, value=1)
        self.fifo = cfg.IMU_RATE_HZ > FIFO_ABOVE_HZ
        self.imu = ICM42688(spi, cs, odr_hz=cfg.IMU_RATE_HZ, rotation=cfg.IMU_ROTATION, fifo=self.fifo,
                            sleep_us=sleep)
        i2c = machine.I2C(cfg.I2C_ID, scl=machine.Pin(cfg.I2C_SCL), sda=machine.Pin(cfg.I2C_SDA),
                          freq=cfg.I2C_FREQ)
        self.mag = BMM350(i2c, cfg.BMM350_ADDR, cfg.MAG_RATE_HZ, cfg.MAG_ROTATION, sleep_us=sleep)
        self.baro = BMP390(i2c, cfg.BMP390_ADDR, cfg.BARO_RATE_HZ, sleep_us=sleep)
        self.ina = (INA219(i2c, cfg.INA219_LEFT_ADDR, cfg.INA219_SHUNT_OHM, cfg.INA219_MAX_CURRENT_A),
                    INA219(i2c, cfg.INA219_RIGHT_ADDR, cfg.INA219_SHUNT_OHM, cfg.INA219_MAX_CURRENT_A))
        self.servos = (Servo(machine.PWM, machine.Pin(cfg.SERVO_LEFT), cfg.SERVO_FREQ_HZ, cfg.PULSE_LIMITS_US,
                             cfg.SERVO_NEUTRAL_US[0]),
                       Servo(machine.PWM, machine.Pin(cfg.SERVO_RIGHT), cfg.SERVO_FREQ_HZ, cfg.PULSE_LIMITS_US,
                             cfg.SERVO_NEUTRAL_US[1]))
        self.uart = machine.UART(cfg.CRSF_UART_ID, baudrate=cfg.CRSF_BAUD, tx=cfg.CRSF_TX, rx=cfg.CRSF_RX)
        self.crsf = crsf.Parser(self.clock)
        if link is None:
            link = UsbLink() if cfg.LINK == 'usb' else TcpLink(cfg.WIFI_SSID, cfg.WIFI_PASSWORD, cfg.TCP_PORT)
        self.link = link
        self.fw = core.Firmware(
            self.clock, heartbeat_rate_hz=cfg.HEARTBEAT_RATE_HZ, rc_rate_hz=cfg.RC_RATE_HZ,
            servo_timeout_us=cfg.SERVO_TIMEOUT_MS * 1000, host_timeout_us=cfg.HOST_TIMEOUT_MS * 1000,
            pulse_limits_us=cfg.PULSE_LIMITS_US, neutral_us=cfg.SERVO_NEUTRAL_US,
            us_per_rad=cfg.SERVO_US_PER_RAD, direction=cfg.SERVO_DIRECTION,
            override_channel=cfg.OVERRIDE_CHANNEL, override_threshold_us=cfg.OVERRIDE_THRESHOLD_US,
            boot_text='%s up on %s: imu %d Hz%s, servo watchdog %d ms' % (
                VERSION, link.description, cfg.IMU_RATE_HZ, ' (FIFO)' if self.fifo else '',
                cfg.SERVO_TIMEOUT_MS))
        self.imu_period_us = 1000000 // cfg.IMU_RATE_HZ
        self.cycle_us = self.imu_period_us if self.imu_period_us >= MIN_CYCLE_US else MIN_CYCLE_US
        self.timer = core.LoopTimer(self.cycle_us)
        self._due = {}
        for name, hz in (('mag', cfg.MAG_RATE_HZ), ('baro', cfg.BARO_RATE_HZ), ('power', cfg.POWER_RATE_HZ),
                         ('report', 1.0 / cfg.LOOP_REPORT_S)):
            self._due[name] = [0, int(1000000 / hz)]

    def _is_due(self, name, now):
        d = self._due[name]
        if now >= d[0]:
            d[0] = d[0] + d[1] if now - d[0] < d[1] else now + d[1]
            return True
        return False

    def cycle(self, due):
        """One loop cycle at clock ``due`` [us]."""
        fw = self.fw
        now = self.clock()
        self.timer.start(now, due)
        data = self.link.read()
        if data:
            fw.receive(data)
        rc = self.uart.read()
        if rc:
            self.crsf.feed(rc)
        if self.crsf.channels_us:
            fw.rc_input(self.crsf.channels_us, self.crsf.link_up(now, self.cfg.CRSF_FAILSAFE_MS * 1000))
        left, right = fw.tick(now)
        self.servos[0].write_us(left)
        self.servos[1].write_us(right)
        t = self.clock()
        if self.fifo:
            samples = self.imu.read_fifo()
            n = len(samples)
            for i in range(n):
                a, g, temp = samples[i]
                fw.send_imu(t - (n - 1 - i) * self.imu_period_us, a, g, temp)
        else:
            a, g, temp = self.imu.read_sample()
            fw.send_imu(t, a, g, temp)
        if self._is_due('mag', t):
            field, _temp = self.mag.read()
            fw.send_mag(self.clock(), field)
        if self._is_due('baro', t):
            pa, temp = self.baro.read()
            fw.send_baro(self.clock(), pa, temp)
        if self._is_due('power', t):
            fw.send_power(self.clock(), self.ina[0].bus_voltage(),
                          (self.ina[0].current(), self.ina[1].current()))
        if self._is_due('report', t) and self.timer.cycles:
            fw.text(proto.LEVEL_DEBUG, self.timer.report())
        fw.housekeeping()
        self.link.write(fw.drain())
        self.timer.end(self.clock())

    def run(self, cycles=None, sleep_us=None):
        """The main loop (forever, or ``cycles`` cycles for a test), paced on the clock."""
        sleep_us = sleep_us or time.sleep_us
        due = self.clock()
        k = 0
        while cycles is None or k < cycles:
            self.cycle(due)
            due += self.cycle_us
            wait = due - self.clock()
            if wait > 0:
                sleep_us(wait)
            elif wait < -self.cycle_us:
                due = self.clock()          # fell behind by more than a cycle: do not race
            k += 1


def main():
    time.sleep_ms(1000)      # a window for Ctrl-C (the REPL) before the link takes the USB port
    Board().run()
