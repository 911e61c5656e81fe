"""Drivers against register-level fakes of the chips (tests/fakes/chips.py) on a fake ``machine``."""

import chips
import machine

from airpulse_fw.drivers import bmm350, bmp390, icm42688, ina219, servo

G = 9.80665
DEG = 0.017453292519943295


def _imu(odr=100, fifo=False, rotation=((1, 0, 0), (0, 1, 0), (0, 0, 1))):
    machine.reset()
    chip = chips.ICM42688Fake()
    machine.attach_spi(10, chip)
    spi = machine.SPI(2, baudrate=10000000, polarity=1, phase=1)
    cs = machine.Pin(10, machine.Pin.OUT, value=1)
    return chip, icm42688.ICM42688(spi, cs, odr_hz=odr, rotation=rotation, fifo=fifo)


def _close(a, b, tol):
    return all(abs(x - y) <= tol for x, y in zip(a, b))


def test_icm42688_setup_registers():
    chip, imu = _imu(odr=1000, fifo=True)
    assert chip.resets == 1
    assert chip.reg[0x4F] == 0x06 and chip.reg[0x50] == 0x06      # +-2000 dps / +-16 g at 1 kHz
    assert chip.reg[0x4E] == 0x0F and chip.reg[0x16] == 0x40 and chip.reg[0x5F] == 0x07
    chip2, imu2 = _imu(odr=100)
    assert chip2.reg[0x4F] == 0x08 and chip2.reg[0x50] == 0x08 and chip2.reg[0x16] == 0x00


def test_icm42688_wrong_who_am_i_is_one_clear_error():
    machine.reset()
    chip = chips.ICM42688Fake()
    chip.reg[0x75] = 0x00
    chip._reset = lambda: None
    machine.attach_spi(10, chip)
    try:
        icm42688.ICM42688(machine.SPI(2), machine.Pin(10, machine.Pin.OUT, value=1))
    except icm42688.IcmError as exc:
        assert 'WHO_AM_I 0x00, expected 0x47' in str(exc)
    else:
        raise AssertionError('no error')
    try:
        icm42688.ICM42688(machine.SPI(2), machine.Pin(10), odr_hz=333)
    except icm42688.IcmError as exc:
        assert '333' in str(exc)
    else:
        raise AssertionError('no error')


def test_icm42688_data_registers_scaled_to_si_full_range():
    chip, imu = _imu()
    chip.accel = (15.9 * G, -15.9 * G, 1.0 * G)
    chip.gyro = (1995.0 * DEG, -1995.0 * DEG, 100.0 * DEG)
    chip.temp = 31.5
    a, g, t = imu.read_sample()
    assert _close(a, chip.accel, 16 * G / 32768 * 0.51) and _close(g, chip.gyro, 2000 * DEG / 32768 * 0.51)
    assert abs(t - 31.5) < 0.01
    assert a[0] > 155.0 and g[0] > 34.8           # never clipped below the full range          # never clipped below the full range


def test_icm42688_mounting_rotation_into_flu():
    rot = ((0, -1, 0), (1, 0, 0), (0, 0, 1))      # chip mounted yawed 90 deg
    chip, imu = _imu(rotation=rot)
    chip.accel = (1.0, 2.0, 9.0)
    chip.gyro = (0.1, 0.2, 0.3)
    a, g, _t = imu.read_sample()
    assert _close(a, (-2.0, 1.0, 9.0), 0.01) and _close(g, (-0.2, 0.1, 0.3), 0.001)


def test_icm42688_fifo_packets():
    chip, imu = _imu(odr=1000, fifo=True)
    chip.accel = (0.0, 0.0, G)
    chip.gyro = (1.0, -1.0, 0.5)
    chip.temp = 30.0
    chip.push_fifo(7)
    assert imu.fifo_count() == 7 * 16
    samples = imu.read_fifo()
    assert len(samples) == 7 and imu.fifo_count() == 0
    a, g, t = samples[-1]
    assert _close(a, (0.0, 0.0, G), 0.01) and _close(g, (1.0, -1.0, 0.5), 0.002) and abs(t - 30.0) < 0.5
    assert imu.read_fifo() == []
    chip.push_fifo(40)
    assert len(imu.read_fifo(max_packets=32)) == 32 and imu.fifo_overflows == 8


def _i2c():
    machine.reset()
    return machine.I2C(0)


def test_bmp390_compensated_pressure():
    i2c = _i2c()
    chip = chips.BMP390Fake()
    machine.attach_i2c(0x77, chip)
    b = bmp390.BMP390(i2c, 0x77, rate_hz=50)
    assert chip.resets == 1 and chip.reg[0x1B] == 0x33 and chip.reg[0x1C] == 0x03 and chip.reg[0x1D] == 0x02
    for pa, tc in ((101325.0, 24.0), (95000.0, 5.0), (100100.0, 40.0)):
        chip.set(pa, tc)
        p, t = b.read()
        assert abs(p - chip.expected[0]) < 0.05 and abs(t - chip.expected[1]) < 1e-3, (p, t, chip.expected)
        assert abs(p - pa) < 2.0 and abs(t - tc) < 0.01


def test_bmp390_missing_chip_is_one_clear_error():
    i2c = _i2c()
    chip = chips.BMP390Fake()
    chip.reg[0] = 0x50                      # a BMP388
    machine.attach_i2c(0x77, chip)
    try:
        bmp390.BMP390(i2c, 0x77)
    except bmp390.BmpError as exc:
        assert 'CHIP_ID 0x50' in str(exc)
    else:
        raise AssertionError('no error')


def test_bmm350_field_in_tesla_with_dummy_bytes():
    i2c = _i2c()
    chip = chips.BMM350Fake()
    machine.attach_i2c(0x14, chip)
    m = bmm350.BMM350(i2c, 0x14, rate_hz=100)
    assert chip.mode == 1 and chip.reg[0x04] & 0x0F == 0x04
    chip.field = (20.5e-6, -1.25e-6, -44e-6)
    chip.temp = 23.0
    f, t = m.read()
    assert _close(f, chip.field, 0.01e-6) and abs(t - 23.0) < 0.05


def test_ina219_current_and_bus_voltage():
    i2c = _i2c()
    left = chips.INA219Fake()
    machine.attach_i2c(0x40, left)
    ina = ina219.INA219(i2c, 0x40, shunt_ohm=0.1, max_current_a=3.2)
    assert ina.cal == 4194 and left.regs[5] == 4194     # trunc(0.04096 / (3.2 / 2^15 * 0.1)) and left.regs[0] == 0x399F
    left.bus_v = 8.2
    left.current_a = 0.45
    assert abs(ina.bus_voltage() - 8.2) < 0.004
    assert abs(ina.current() - 0.45) < 2 * ina.current_lsb and abs(ina.shunt_voltage() - 0.045) < 1e-5
    left.current_a = -0.2
    assert abs(ina.current() + 0.2) < 2 * ina.current_lsb
    try:
        ina219.INA219(i2c, 0x41)
    except ina219.InaError as exc:
        assert '0x41' in str(exc)
    else:
        raise AssertionError('no error')


def test_servo_pwm_pulses_clamped_and_frequency_range():
    machine.reset()
    s = servo.Servo(machine.PWM, machine.Pin(4), freq_hz=330, limits_us=(500, 2500), initial_us=1400)
    pwm = machine.PWMS[4]
    assert pwm.freq_hz == 330 and pwm.ns == 1400000
    s.write_us(1700)
    assert pwm.ns == 1700000
    s.write_us(3000)
    assert pwm.ns == 2500000
    s.write_us(100)
    assert pwm.ns == 500000
    for bad in (40, 400):
        try:
            servo.Servo(machine.PWM, machine.Pin(5), freq_hz=bad)
        except servo.ServoError as exc:
            assert '50..330' in str(exc)
        else:
            raise AssertionError('no error')


class _Link:
    description = 'test-link'

    def __init__(self):
        self.rx = b''
        self.tx = b''

    def read(self):
        d, self.rx = self.rx, b''
        return d

    def write(self, data):
        self.tx += data


class _Clock:
    def __init__(self):
        self.t = 1000000          # the drivers' set-up took a while after boot

    def __call__(self):
        return self.t


class _Cfg:
    pass


def _board(rate=100):
    from airpulse_fw import board, config
    machine.reset()
    cfg = _Cfg()
    for k in dir(config):
        if k.isupper():
            setattr(cfg, k, getattr(config, k))
    cfg.IMU_RATE_HZ = rate
    imu = chips.ICM42688Fake()
    machine.attach_spi(cfg.IMU_CS, imu)
    machine.attach_i2c(cfg.BMP390_ADDR, chips.BMP390Fake())
    machine.attach_i2c(cfg.BMM350_ADDR, chips.BMM350Fake())
    machine.attach_i2c(cfg.INA219_LEFT_ADDR, chips.INA219Fake())
    machine.attach_i2c(cfg.INA219_RIGHT_ADDR, chips.INA219Fake())
    link = _Link()
    clock = _Clock()
    b = board.Board(cfg, link=link, clock=clock)
    return b, imu, link, clock, cfg


def _run(b, imu, clock, cycles, fifo_per_cycle=0):
    def sleep(us):
        clock.t += us
    for _ in range(cycles):
        if fifo_per_cycle:
            imu.push_fifo(fifo_per_cycle)
        clock.t += 300                        # the cycle's own work
        b.run(cycles=1, sleep_us=sleep)


def test_board_loop_frames_servos_and_override():
    from airpulse_fw import crsf
    from airpulse_fw import protocol as p
    b, imu, link, clock, cfg = _board()
    _run(b, imu, clock, 100)                 # 1 s at 100 Hz
    dec = p.Decoder()
    got = {}
    for mid, _seq, body in dec.feed(link.tx):
        got.setdefault(mid, []).append(p.fields(mid, body))
    assert dec.rejected == 0 and dec.dropped_sequence == 0
    assert len(got[p.IMU]) == 100 and 50 <= len(got[p.MAG]) <= 52 and 20 <= len(got[p.POWER]) <= 21
    assert abs(got[p.IMU][-1]['accel'][2] - 9.80665) < 0.01 and abs(got[p.BARO][-1]['pressure'] - 101325) < 3
    assert abs(got[p.POWER][-1]['bus_voltage'] - 8.2) < 0.01
    assert got[p.TEXT][0]['text'].startswith('airpulse-fw-1.0 up on test-link: imu 100 Hz')
    # host arms: the servo PWM follows SERVO_CMD
    host = p.Encoder()
    link.rx = host.heartbeat(True, False, False, 0, '', sender=p.SENDER_HOST) + host.servo_cmd(1, True, (1700, 1300))
    _run(b, imu, clock, 1)
    assert b.fw.armed and machine.PWMS[cfg.SERVO_LEFT].ns == 1700000 and machine.PWMS[cfg.SERVO_RIGHT].ns == 1300000
    _run(b, imu, clock, 12)                  # 120 ms silent: the watchdog parks the wings
    assert b.fw.watchdog_tripped and machine.PWMS[cfg.SERVO_LEFT].ns == cfg.SERVO_NEUTRAL_US[0] * 1000
    # ELRS: switch high -> override
    ticks = [992] * 16
    ticks[cfg.OVERRIDE_CHANNEL] = 1811
    machine.UARTS[cfg.CRSF_UART_ID].inject(crsf.frame(crsf.TYPE_RC_CHANNELS, crsf.pack_channels(ticks)))
    _run(b, imu, clock, 1)
    assert b.fw.rc_override
    _run(b, imu, clock, 30)                  # 300 ms without CRSF: failsafe, override released
    assert not b.fw.rc_override
    # loop timing reported as TEXT
    _run(b, imu, clock, 500)
    texts = [f['text'] for mid, _s, body in p.Decoder().feed(link.tx) if mid == p.TEXT
             for f in (p.fields(mid, body),)]
    loop = [t for t in texts if t.startswith('loop 10000 us period')]
    assert loop and 'overruns 0' in loop[-1], texts[-3:]


def test_board_1khz_imu_via_fifo():
    from airpulse_fw import protocol as p
    b, imu, link, clock, cfg = _board(rate=1000)
    assert b.fifo and b.cycle_us == 5000 and imu.reg[0x4F] & 0x0F == 0x06
    _run(b, imu, clock, 200, fifo_per_cycle=5)      # 1 s: 5 samples per 5 ms cycle
    frames = [(mid, p.fields(mid, body)) for mid, _s, body in p.Decoder().feed(link.tx)]
    stamps = [f['timestamp_us'] for mid, f in frames if mid == p.IMU]
    assert len(stamps) == 1000
    steps = set(stamps[i + 1] - stamps[i] for i in range(len(stamps) - 1) if (i + 1) % 5)
    assert steps == {1000}                 # samples one ODR period apart within each FIFO read
