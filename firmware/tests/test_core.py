"""Firmware behaviours on a fake clock (docs/protocol.md 4): arming rule, servo watchdog,
host timeout, ELRS override, pulse limits, heartbeat, TEXT, garbage and split feeds."""

from airpulse_fw import core
from airpulse_fw import protocol as p

NEUTRAL = (1400.0, 1600.0)


class Clock:
    def __init__(self):
        self.t = 0

    def __call__(self):
        return self.t

    def advance(self, us):
        self.t += us


class Host:
    """The host side of a scenario: sends, decodes what the board sent."""

    def __init__(self, fw, clock):
        self.fw = fw
        self.clock = clock
        self.enc = p.Encoder()
        self.dec = p.Decoder()
        self.seq = 0
        self.msgs = []

    def heartbeat(self, armed=True):
        self.fw.receive(self.enc.heartbeat(armed, False, False, 0, '', sender=p.SENDER_HOST))

    def servo(self, armed=True, pulses=(1700, 1300)):
        self.seq += 1
        self.fw.receive(self.enc.servo_cmd(self.seq, armed, pulses))

    def run(self, ms, step_us=1000, servo=None):
        """The board loop for ``ms`` ms: tick, an IMU sample, housekeeping (optionally a SERVO_CMD per 10 ms)."""
        for i in range(ms * 1000 // step_us):
            if servo is not None and (self.clock.t // 1000) % 10 == 0:
                self.servo(*servo)
            if self.clock.t % 200000 == 0 and servo is not None:
                self.heartbeat(servo[0])
            self.fw.tick()
            self.fw.send_imu(self.clock.t, (0.0, 0.0, 9.8), (0.0, 0.0, 0.0), 25.0)
            self.fw.housekeeping()
            self.collect()
            self.clock.advance(step_us)

    def collect(self):
        for msg_id, _seq, body in self.dec.feed(self.fw.drain()):
            self.msgs.append((msg_id, p.fields(msg_id, body)))

    def of(self, msg_id):
        return [f for m, f in self.msgs if m == msg_id]


def make(**kw):
    clock = Clock()
    fw = core.Firmware(clock, neutral_us=NEUTRAL, keep_log=True, **kw)
    return fw, Host(fw, clock), clock


def test_boot_text_and_heartbeat_rate():
    fw, host, clock = make()
    host.run(1000)
    texts = host.of(p.TEXT)
    assert texts[0]['text'].startswith(fw.firmware_version + ' up') and texts[0]['level'] == 20
    hbs = host.of(p.HEARTBEAT)
    assert len(hbs) == 5 and all(h['sender'] == 1 and not h['armed'] for h in hbs)
    assert [h['uptime_ms'] for h in hbs] == [0, 200, 400, 600, 800]
    assert len(host.of(p.RC)) == 20 and len(host.of(p.IMU)) == 1000
    assert host.dec.rejected == 0 and host.dec.dropped_sequence == 0


def test_arming_needs_request_and_command():
    fw, host, clock = make()
    assert not fw.armed and fw.pulses == NEUTRAL
    host.servo(True)                         # command armed, no host arm request
    assert not fw.armed and fw.pulses == NEUTRAL
    host.heartbeat(False)                    # request cleared
    host.servo(True)
    assert not fw.armed
    host.heartbeat(True)                     # both set and fresh: armed
    assert fw.armed and fw.pulses == (1700, 1300)
    host.servo(False)                        # command disarms: parked at neutral
    assert not fw.armed and fw.pulses == NEUTRAL
    host.servo(True)
    assert fw.armed
    host.heartbeat(False)                    # the host withdraws its request
    assert not fw.armed and fw.pulses == NEUTRAL
    assert [t for _, t in fw.log].count('armed') == 2


def test_watchdog_trip_at_100ms_and_recovery():
    fw, host, clock = make()
    host.run(300, servo=(True, (1700, 1300)))
    assert fw.armed
    last = fw.last_servo_cmd
    while fw.pulses != NEUTRAL:              # the host goes silent
        host.run(1)
        assert clock.t - last <= 100000 + 1000
    assert fw.watchdog_tripped and not fw.armed and fw.watchdog_trips == 1
    assert fw.tripped_at - last == 100000   # parked at exactly 100 ms
    host.collect()
    trip, disarm = host.of(p.TEXT)[-2:]
    assert trip['level'] == 30 and 'no SERVO_CMD for 100 ms' in trip['text'] and disarm['level'] == 20
    host.run(300)
    assert host.of(p.HEARTBEAT)[-1]['watchdog_tripped'] and not host.of(p.HEARTBEAT)[-1]['armed']
    host.servo(False)                        # an unarmed command does not clear the trip
    assert fw.watchdog_tripped
    host.heartbeat(True)
    host.servo(True)                         # the stream resumes: cleared and re-armed
    assert fw.armed and not fw.watchdog_tripped and fw.pulses == (1700, 1300)
    host.run(300, servo=(True, (1700, 1300)))
    assert not host.of(p.HEARTBEAT)[-1]['watchdog_tripped'] and host.of(p.HEARTBEAT)[-1]['armed']


def test_host_timeout_trips_with_commands_flowing():
    fw, host, clock = make()
    host.heartbeat(True)
    host.servo(True)
    assert fw.armed
    for _ in range(60):                      # SERVO_CMDs keep coming, no host HEARTBEAT
        host.servo(True)
        host.run(10)
    assert fw.watchdog_tripped and not fw.armed and fw.pulses == NEUTRAL
    assert 'no host HEARTBEAT for 500 ms' in [t for _, t in fw.log if 'servo watchdog:' in t][0]
    assert fw.tripped_at == 500000


def test_pulse_limits():
    fw, host, clock = make()
    host.heartbeat(True)
    host.servo(True, (100, 3000))
    assert fw.armed and fw.pulses == (500, 2500)
    host.servo(True, (65535, 0))
    assert fw.pulses == (2500, 500)


def test_elrs_override_ignores_commands_and_flies_rhythm():
    fw, host, clock = make()
    host.heartbeat(True)
    host.servo(True)
    assert fw.armed
    ch = [1500, 1500, 1000, 1500, 2000, 1000, 1000, 1000]
    fw.rc_input(ch, True)                    # switch high, link up
    assert fw.rc_override and not fw.armed
    before = fw.servo_cmds
    left = []
    for _ in range(400):                     # 400 ms: the pilot's 3.25 Hz rhythm
        host.servo(True, (2000, 1000))
        fw.tick()
        left.append(fw.pulses[0])
        clock.advance(1000)
    assert fw.servo_cmds == before and fw.ignored_servo_cmds == 400
    amp = 0.7853981633974483 * 896.0
    assert max(left) > NEUTRAL[0] + 0.99 * amp and min(left) < NEUTRAL[0] - 0.99 * amp
    assert abs(fw.manual_pulses(0)[0] - NEUTRAL[0]) < 1e-6
    host.run(200)
    hb = host.of(p.HEARTBEAT)[-1]
    rc = host.of(p.RC)[-1]
    assert hb['rc_override'] and not hb['armed'] and rc['override_active'] and rc['channels'] == ch
    fw.rc_input(ch, False)                   # link lost: no override
    assert not fw.rc_override
    fw.rc_input(ch, True)
    ch2 = list(ch)
    ch2[4] = 1000
    fw.rc_input(ch2, True)                   # switch low: handed back
    assert not fw.rc_override
    host.heartbeat(True)
    host.servo(True, (2000, 1000))
    assert fw.armed and fw.pulses == (2000, 1000)
    texts = [t for _, t in fw.log]
    assert texts.count('ELRS override: pilot has control, SERVO_CMD ignored') == 2
    assert texts.count('ELRS override released') == 2


def test_override_sticks_offset_strokes():
    fw, host, clock = make()
    fw.rc_input([2000, 1500, 1000, 1500, 2000], True)    # full right roll
    left, right = fw.manual_pulses(0)
    off = 0.2617993877991494 * 896.0
    assert abs(left - (NEUTRAL[0] + off)) < 1e-6 and abs(right - (NEUTRAL[1] + off)) < 1e-6   # mirrored


def test_garbage_and_split_feeds_do_not_disturb():
    fw, host, clock = make()
    host.heartbeat(True)
    host.servo(True, (1700, 1300))
    fw.receive(b'\x00\x13\x37garbage\xff\x00' + bytes(range(1, 255)) * 2 + b'\x00')
    assert fw.armed and fw.pulses == (1700, 1300) and fw.decoder.rejected >= 2
    frame = host.enc.servo_cmd(99, True, (500, 2500))
    for b in frame:                          # byte by byte
        fw.receive(bytes([b]))
    assert fw.armed and fw.pulses == (500, 2500) and fw.cmd_sequence == 99


def test_sin():
    import math
    for i in range(-700, 700):
        x = i * 0.0123
        assert abs(core.sin(x) - math.sin(x)) < 1e-9, x


def test_loop_timer_report():
    lt = core.LoopTimer(10000)
    for i in range(10):
        lt.start(i * 10000 + 50, i * 10000)
        lt.end(i * 10000 + 50 + (12000 if i == 3 else 1000))
    s = lt.report()
    assert 'busy mean 2100 us, max 12000 us (120% of the cycle)' in s and 'overruns 1 of 10' in s, s
    assert lt.cycles == 0


def test_samples_saturated_at_sensor_ranges_and_nan_not_sent():
    fw, host, clock = make()
    fw.drain()
    inf = float('inf')
    fw.send_imu(5, (200.0, -inf, 1.0), (40.0, -40.0, 0.1), 99.0)
    fw.send_mag(5, (3e-3, -3e-3, 1e-5))
    fw.send_baro(5, 200000.0, -50.0)
    fw.send_power(5, 30.0, (5.0, -5.0))
    fw.send_imu(5, (float('nan'), 0.0, 0.0), (0.0, 0.0, 0.0), 20.0)
    fw.send_power(5, 8.0, (0.1, float('nan')))
    host.collect()
    assert host.dec.rejected == 0 and fw.invalid_samples == 2
    imu, = host.of(p.IMU)
    assert imu['accel'][0] == p.ACCEL_RANGE and imu['accel'][1] == -p.ACCEL_RANGE and imu['accel'][2] == 1.0
    assert imu['gyro'][0] == p.GYRO_RANGE and imu['temperature'] == 85.0
    assert host.of(p.MAG)[0]['magnetic_field'][0] == p.MAG_RANGE
    assert host.of(p.BARO)[0]['pressure'] == 125000.0 and host.of(p.BARO)[0]['temperature'] == -40.0
    assert host.of(p.POWER)[0]['bus_voltage'] == 26.0 and host.of(p.POWER)[0]['servo_current'][1] == -p.CURRENT_RANGE
