"""Simulated board firmware (ROS-free): rates, arming, servo watchdog, ELRS override.

Spoken through the project's codec (airpulse_bridge.link.protocol), as the host does.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from airpulse_bridge.link import protocol as proto
from airpulse_bridge.sim.firmware import FirmwareConfig, SimFirmware


class Host:
    """A minimal host: heartbeats at 5 Hz, SERVO_CMD at 100 Hz, decodes the board."""

    def __init__(self, fw: SimFirmware):
        self.fw = fw
        self.enc = proto.Encoder()
        self.dec = proto.Decoder()
        self.msgs: list = []
        self.seq = 0

    def heartbeat(self, armed=True):
        self.fw.receive(self.enc.encode(proto.Heartbeat(sender=proto.SENDER_HOST, armed=armed)))

    def servo(self, pulses=(1500, 1500), armed=True):
        self.seq += 1
        self.fw.receive(self.enc.encode(proto.ServoCmd(sequence=self.seq, armed=armed, pulse_us=pulses)))

    def run(self, duration, send_servo=True, send_hb=True, pulses=(1500, 1500), armed=True):
        for k in range(int(round(duration / 0.01))):
            if send_hb and k % 20 == 0:
                self.heartbeat(armed)
            if send_servo:
                self.servo(pulses, armed)
            self.msgs += self.dec.feed(self.fw.advance(0.01))

    def of(self, cls):
        return [m for m in self.msgs if isinstance(m, cls)]


def test_board_streams_every_sensor_at_its_rate_and_boots_with_text():
    fw = SimFirmware()
    host = Host(fw)
    host.run(1.0, send_servo=False, send_hb=False)
    counts = Counter(type(m).__name__ for m in host.msgs)
    assert abs(counts['Imu'] - 100) <= 1
    assert abs(counts['Mag'] - 50) <= 1 and abs(counts['Baro'] - 50) <= 1
    assert abs(counts['Power'] - 20) <= 1 and abs(counts['Rc'] - 20) <= 1
    assert abs(counts['Heartbeat'] - 5) <= 1
    hb = host.of(proto.Heartbeat)[-1]
    assert hb.sender == proto.SENDER_BOARD and not hb.armed and hb.firmware_version
    assert 'up' in host.of(proto.Text)[0].text
    imu = host.of(proto.Imu)
    stamps = [m.timestamp_us for m in imu]
    assert all(abs(d - 10_000) <= 1 for d in np.diff(stamps))
    assert host.dec.stats.rejected == 0


def test_imu_up_to_1_khz_and_rate_checked():
    fw = SimFirmware(config=FirmwareConfig(imu_rate_hz=1000.0))
    host = Host(fw)
    host.run(0.5, send_servo=False, send_hb=False)
    assert abs(len(host.of(proto.Imu)) - 500) <= 1
    assert fw.plant.p.dt <= 0.001
    with pytest.raises(ValueError, match='imu_rate_hz'):
        FirmwareConfig(imu_rate_hz=2000.0)


def test_arms_only_with_host_arm_request_and_armed_servo_cmd():
    fw = SimFirmware()
    host = Host(fw)
    host.run(0.2, send_hb=False, pulses=(1700, 1300))
    assert not fw.armed and fw.pulses == tuple(fw.calibration.neutral_us)
    host.run(0.2, armed=False, pulses=(1700, 1300))
    assert not fw.armed
    host.run(0.3, pulses=(1700, 1300))
    assert fw.armed and fw.pulses == (1700, 1300)
    assert host.of(proto.Heartbeat)[-1].armed


def test_servo_watchdog_parks_the_wings_within_100_ms_and_reports_it():
    fw = SimFirmware()
    host = Host(fw)
    host.run(1.0, pulses=(1800, 1200))
    assert fw.armed
    last_cmd = fw.last_servo_cmd
    step = fw.plant.p.dt
    while fw.pulses != tuple(fw.calibration.neutral_us):
        host.msgs += host.dec.feed(fw.advance(step))
        assert fw.time - last_cmd <= 0.1 + step + 1e-9
    assert fw.watchdog_tripped and not fw.armed and fw.stats.watchdog_trips == 1
    assert fw.tripped_at - last_cmd == pytest.approx(0.1, abs=1e-6)   # parked at exactly 100 ms
    assert fw.plant.target == pytest.approx([0.0, 0.0])      # servo targets at neutral
    host.run(0.3, send_servo=False)                            # the host keeps heart-beating
    hb = host.of(proto.Heartbeat)[-1]
    assert hb.watchdog_tripped and not hb.armed
    assert any('watchdog' in t.text for t in host.of(proto.Text) if t.level == proto.LEVEL_WARN)
    assert abs(fw.plant.state().wing_angle[0]) < 0.02       # the wings did reach neutral
    host.run(0.3, pulses=(1800, 1200))                          # the stream resumes: re-arm
    assert fw.armed and not fw.watchdog_tripped and not host.of(proto.Heartbeat)[-1].watchdog_tripped


def test_host_heartbeat_loss_also_trips_the_watchdog():
    fw = SimFirmware()
    host = Host(fw)
    host.run(0.5, pulses=(1800, 1200))
    assert fw.armed
    host.run(0.7, send_hb=False, pulses=(1800, 1200))
    assert fw.watchdog_tripped and not fw.armed


def test_elrs_override_ignores_servo_cmd_and_flies_the_pilot_rhythm():
    fw = SimFirmware(config=FirmwareConfig(rc_override=True))
    host = Host(fw)
    host.run(1.0, pulses=(2000, 1000))
    assert not fw.armed and fw.rc_override and fw.stats.ignored_servo_cmds >= 90
    assert host.of(proto.Heartbeat)[-1].rc_override
    assert all(m.override_active for m in host.of(proto.Rc))
    wing = fw.plant.state().wing_angle
    assert fw.plant.trackers[0].amplitude > 0.5 and abs(wing[0] - wing[1]) < 0.05   # flapping
    fw.set_rc_override(False)
    host.run(0.3, pulses=(2000, 1000))
    assert fw.armed and fw.pulses == (2000, 1000)


def test_pulses_clamped_to_hard_limits_and_garbage_survived():
    fw = SimFirmware()
    host = Host(fw)
    fw.receive(b'\x00\x13\x37garbage\xff\x00' + bytes(range(1, 255)) + b'\x00')
    host.run(0.3, pulses=(100, 3000))
    assert fw.armed and fw.pulses == (500.0, 2500.0)
    assert fw.decoder.stats.rejected >= 1


# -- simulation-only behaviours: hand launch, lockstep, board clock vs physics ---------------------------

def _flap(host, duration, armed=True):
    """Host at 100 Hz commanding the nominal-ish rhythm (sin, 45 deg)."""
    for k in range(int(round(duration / 0.01))):
        if k % 20 == 0:
            host.heartbeat(armed)
        y = -0.785 * np.sin(2 * np.pi * 3.25 * (host.seq * 0.01))
        host.servo((1400.0 + 896 * y, 1600.0 - 896 * y), armed)
        host.msgs += host.dec.feed(host.fw.advance(0.01))


def test_hand_launch_holds_the_robot_until_armed_and_flapping_then_releases_it():
    fw = SimFirmware(config=FirmwareConfig(launch_delay=0.5))
    host = Host(fw)
    z0 = fw.plant.pos[2]
    host.run(2.0, send_servo=False)                  # a graph starting up: wings parked, nobody armed
    assert fw.held and fw.plant.pos[2] == z0 and fw.plant.vel == (0.0, 0.0, 0.0)
    acc = np.array([m.accel for m in host.of(proto.Imu)[-50:]])
    # held still: the IMU feels gravity only (|f| = g within noise), tilted by the initial -20 deg pitch
    assert np.allclose(np.linalg.norm(acc, axis=1), 9.81, atol=0.3)
    assert np.mean(acc[:, 0]) == pytest.approx(-9.81 * np.sin(np.radians(-20.0)), abs=0.3)
    _flap(host, 0.4)
    assert fw.held and fw.plant.pos[2] == z0         # armed and flapping, still in the hand
    _flap(host, 0.3)
    assert not fw.held and fw.released_at == pytest.approx(2.0 + 0.5, abs=0.03)
    assert any('launched' in t.text for t in host.of(proto.Text))
    _flap(host, 1.0)
    assert fw.plant.pos != (0.0, 0.0, z0) and max(abs(w) for w in fw.plant.omega) > 0.1   # flying


def test_lockstep_one_imu_period_of_physics_per_servo_cmd():
    fw = SimFirmware(config=FirmwareConfig(lockstep=True, lockstep_max_credit=2, launch_delay=0.0))
    host = Host(fw)
    host.run(0.2)                                    # arms
    assert fw.armed
    t = fw.physics_time
    for _ in range(20):                              # the host is late: no SERVO_CMD, the physics waits
        fw.advance(0.01)
    assert fw.lockstep_hold() and fw.physics_time <= t + 0.02 + 1e-9   # at most the credit cap ran on
    held = fw.physics_time
    host.servo()
    n_imu = sum(isinstance(m, proto.Imu) for m in host.dec.feed(fw.advance(0.05)))
    assert fw.physics_time == pytest.approx(held + 0.01, abs=1e-9)    # one command: one IMU period
    assert n_imu == 1 and fw.lockstep_hold()
    # a host answering every sample: the physics runs one period per command, all samples one period apart
    t = fw.physics_time
    for _ in range(100):
        host.heartbeat()
        host.servo()
        host.msgs += host.dec.feed(fw.advance(0.01))
    assert fw.physics_time == pytest.approx(t + 1.0, abs=0.021)
    assert fw.armed and not fw.watchdog_tripped


def test_lockstep_hold_is_not_host_silence_but_a_dead_host_still_trips_the_watchdog():
    fw = SimFirmware(config=FirmwareConfig(lockstep=True, launch_delay=0.0))
    host = Host(fw)
    host.run(0.2)
    last = fw.physics_time
    for _ in range(50):                              # 0.5 s of board clock with the physics held
        fw.pause(0.01)
        host.msgs += host.dec.feed(fw.advance(0.01))
    assert fw.armed and not fw.watchdog_tripped     # the robot's own time did not pass
    assert fw.time == pytest.approx(fw.physics_time + 0.5, abs=1e-9)
    hb = [m for m in host.of(proto.Heartbeat) if m.sender == proto.SENDER_BOARD]
    assert hb[-1].uptime_ms >= int((fw.physics_time + 0.4) * 1e3)   # heartbeats go on, on the board clock
    while not fw.watchdog_tripped:                   # the host is dead: the node grants periods
        fw.grant()
        host.msgs += host.dec.feed(fw.advance(0.01))
        assert fw.physics_time < last + 0.2
    trip = [e for e in fw.stats.events if 'watchdog' in e][-1]
    assert 'no SERVO_CMD for 100 ms' in trip and not fw.armed
    assert fw.physics_time - last == pytest.approx(0.1, abs=0.011)


def test_pause_moves_the_stamps_not_the_physics_imu_samples_stay_one_period_apart():
    fw = SimFirmware()
    host = Host(fw)
    host.run(0.5)
    fw.pause(0.25)
    host.run(0.5)
    imu = host.of(proto.Imu)
    dt = np.diff([m.timestamp_us for m in imu]) * 1e-6
    assert np.sum(dt > 0.2) == 1 and dt.max() == pytest.approx(0.26, abs=0.003)   # the one jump
    assert np.allclose(dt[dt < 0.2], 0.01, atol=1e-5)
    assert len(imu) == pytest.approx(100, abs=1)     # 1 s of physics, 100 samples


# -- simulated time (sim_clock: the board clock is the physics time, docs/simulation.md "Time") -----------

def _imu_samples(host, data):
    return [m for m in host.dec.feed(data) if isinstance(m, proto.Imu)]


def test_sim_clock_lockstep_is_strict_armed_or_not_and_stamps_are_the_physics_time():
    fw = SimFirmware(config=FirmwareConfig(lockstep=True, lockstep_max_credit=1, sim_clock=True))
    host = Host(fw)
    fw.engage_lockstep(1)                             # the graph is complete: one sample granted
    samples = _imu_samples(host, fw.advance(0.05))
    assert len(samples) == 1 and fw.lockstep_hold() and not fw.armed
    assert fw.physics_time == pytest.approx(0.01, abs=1e-12)
    for _ in range(30):                               # nothing answers: the physics and clock wait
        assert not fw.advance(0.01) or True
    assert fw.physics_time == pytest.approx(0.01, abs=1e-12) and fw.time == fw.physics_time
    stamps = [samples[0].timestamp_us]
    for k in range(200):                              # disarmed, then armed: one period per command
        if k % 20 == 0:
            host.heartbeat(armed=k >= 40)
        host.servo(armed=k >= 40)
        host.servo(armed=k >= 40)                     # a second command: the credit is capped at one
        imu = _imu_samples(host, fw.advance(0.05))
        assert len(imu) == 1
        stamps.append(imu[0].timestamp_us)
    assert fw.armed
    assert np.all(np.diff(stamps) == 10_000)          # the stamps: exactly one IMU period apart
    assert stamps[-1] == int(round(fw.physics_time * 1e6))


def test_sim_clock_release_runs_free_then_engages_on_a_host_answering_every_sample():
    fw = SimFirmware(config=FirmwareConfig(lockstep=True, sim_clock=True, launch_delay=0.0))
    host = Host(fw)
    fw.engage_lockstep(1)
    host.run(0.3)                                     # arms, one command per sample
    assert fw.armed and fw.lockstep_engaged
    last = fw.physics_time
    fw.release_lockstep()                             # the node: the host went silent
    while not fw.watchdog_tripped:                    # the physics runs free: the watchdog trips
        fw.advance(0.01)
        assert fw.physics_time < last + 0.2
    assert fw.physics_time - last == pytest.approx(0.1, abs=0.011)
    host.servo(armed=False)
    fw.advance(0.01)
    assert not fw.lockstep_engaged
    host.servo(armed=False)                           # a second command one period later: engaged
    assert fw.lockstep_engaged and fw.lockstep_hold()
