"""The simulated AirPulse board: the board's own firmware core on the physics plant (ROS-free).

:class:`SimFirmware` runs the portable core of the real firmware,
:class:`airpulse_fw.core.Firmware` (``firmware/airpulse_fw``, the code that
flies on the ESP32-S3; docs/protocol.md names it the reference board
implementation), the way PX4/ArduPilot SITL runs theirs: the physics plant
(:mod:`airpulse_bridge.sim.plant`) and the simulated sensors
(:mod:`airpulse_bridge.sim.sensors`) stand where the board's drivers stand.
The core decodes the host's frames (HEARTBEAT, SERVO_CMD), owns the
behaviours (heartbeat, arming rule, 100 ms servo watchdog, host timeout, ELRS
override, pulse limits, TEXT; see :mod:`airpulse_fw.core`) and encodes the
board's frames (IMU, MAG, BARO, POWER, RC, HEARTBEAT, TEXT), returned as
bytes for whatever transport carries them (pty, TCP, a test). The core's
clock is the physics time (its timers: watchdog, host freshness, the
pilot's rhythm); its stamps are the board clock (below).

This module adds only what a real board has not:

- the ELRS pilot is a parameter (``rc_override``, settable at run time), and
  the RC channels are ``rc_channels`` with the override switch (channel 5)
  following it;
- hand launch (``hold_until_armed``, default on): the paper's flights are
  hand-launched, so the simulated robot is held "in the hand" at its initial
  pose (body fixed, the IMU sees gravity only) until the board has been armed
  and flapping for ``launch_delay`` (0.5 s: the CPG amplitude ramp), then
  released. Without it, the several seconds a graph takes to start would drop
  the parked robot from ``initial_altitude`` onto the ground.
- board clock vs physics (:meth:`SimFirmware.pause`): the board clock
  (timestamps, HEARTBEAT and RC cadence) is the physics time plus
  ``paused``, the board-clock time during which the physics was held; the
  firmware's timers (servo watchdog, host freshness, launch delay) run on
  the physics time, the robot's own time. The node holds the physics
  (keeping the clock on the wall) when the host is
  late (``lockstep``, :meth:`SimFirmware.lockstep_hold`: one IMU period of
  physics per SERVO_CMD while armed) and when its own thread
  was descheduled. The sensors sample on the physics time, so consecutive IMU samples
  are always exactly one sample period of physics apart (an estimator with
  ``constant_dt`` = the IMU period integrates them exactly), while their
  timestamps stay on the wall clock that the host's board-clock filter and
  freshness checks expect.
- simulated time (``sim_clock``, a ``use_sim_time`` graph; docs/simulation.md,
  "Time"): the board clock IS the physics time (never paused; ``timestamp_us``
  = physics time since boot, which the node publishes as ``/clock``), and the
  lockstep holds armed or not once engaged (:meth:`SimFirmware.engage_lockstep`,
  or two SERVO_CMDs at most 1.5 IMU periods of physics apart: a host answering
  every sample): strictly one IMU period of physics per SERVO_CMD, the host
  answering the previous sample (depth ``lockstep_max_credit``, 1 in
  config/sim.yaml). :meth:`SimFirmware.release_lockstep` (a host gone silent)
  lets the physics run free again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from airpulse_fw import core as fw_core
from airpulse_fw import protocol as fw_proto

from airpulse_bridge.sim.plant import Plant, PlantParams
from airpulse_bridge.sim.sensors import Barometer, Imu, Magnetometer, PowerModel

FIRMWARE_VERSION = 'airpulse-sim-1'


@dataclass
class FirmwareConfig:
    """Rates [Hz], timeouts [s] and limits of the simulated board."""

    imu_rate_hz: float = 100.0
    mag_rate_hz: float = 50.0
    baro_rate_hz: float = 50.0
    power_rate_hz: float = 20.0
    rc_rate_hz: float = 20.0
    heartbeat_rate_hz: float = 5.0
    servo_timeout: float = 0.1
    host_timeout: float = 0.5
    rc_override: bool = False
    rc_channels: tuple[int, ...] = (1500, 1500, 1000, 1500, 1000, 1000, 1500, 1500)
    pulse_limits_us: tuple[float, float] = (500.0, 2500.0)
    seed: int = 0
    firmware_version: str = FIRMWARE_VERSION
    hold_until_armed: bool = True
    launch_delay: float = 0.5
    lockstep: bool = False
    lockstep_max_credit: int = 1
    sim_clock: bool = False

    def __post_init__(self):
        if not (100.0 <= self.imu_rate_hz <= 1000.0):
            raise ValueError(f'imu_rate_hz = {self.imu_rate_hz!r} out of range [100, 1000]')
        for name in ('mag_rate_hz', 'baro_rate_hz', 'power_rate_hz', 'rc_rate_hz', 'heartbeat_rate_hz',
                     'servo_timeout', 'host_timeout'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f'{name} = {v!r} must be a finite number > 0')
        if not (isinstance(self.launch_delay, (int, float)) and 0.0 <= self.launch_delay <= 10.0):
            raise ValueError(f'launch_delay = {self.launch_delay!r} out of range [0, 10]')


class FirmwareStats:
    """Counters of the simulated board: the core's, plus every TEXT line sent (``events``)."""

    def __init__(self, core: fw_core.Firmware):
        self._core = core
        self.events: list[str] = []

    frames_rx = property(lambda self: self._core.frames_rx)
    frames_tx = property(lambda self: self._core.frames_tx)
    servo_cmds = property(lambda self: self._core.servo_cmds)
    host_heartbeats = property(lambda self: self._core.host_heartbeats)
    watchdog_trips = property(lambda self: self._core.watchdog_trips)
    ignored_servo_cmds = property(lambda self: self._core.ignored_servo_cmds)   # while the override is on


def _us(t: float) -> int:
    return int(round(t * 1e6))


class SimFirmware:
    """The simulated board: the firmware core, the plant + sensors where the drivers stand."""

    def __init__(self, plant: Plant | None = None, config: FirmwareConfig | None = None,
                 plant_params: PlantParams | None = None):
        self.config = config or FirmwareConfig()
        c = self.config
        if plant is None:
            params = plant_params or PlantParams()
            # a 1 kHz IMU needs a plant step no longer than its period
            if params.dt > 1.0 / c.imu_rate_hz + 1e-12:
                params.dt = 1.0 / c.imu_rate_hz
            plant = Plant(params)
        self.plant = plant
        self.calibration = plant.calibration
        self.imu = Imu(c.imu_rate_hz, seed=c.seed)
        self.mag = Magnetometer(c.mag_rate_hz, seed=c.seed + 1)
        self.baro = Barometer(c.baro_rate_hz, seed=c.seed + 2)
        self.power = PowerModel(c.power_rate_hz, seed=c.seed + 3)
        self.t0 = plant.t
        self.paused = 0.0               # board-clock time with the physics held [s] (sim only)
        self.held = bool(c.hold_until_armed)   # in the launcher's hand (sim only)
        self.released_at: float | None = None
        self._armed_since: float | None = None
        self._credit = 0.0              # lockstep: physics time granted by SERVO_CMDs [s]
        self.lockstep_engaged = False   # sim_clock: the host answers every sample (lockstep on)
        self._prev_cmd_at: float | None = None
        self.parked_at: float | None = self.physics_time
        self.log: list[tuple[int, str]] = []     # (level, text) of every TEXT sent, for the node's log
        self._events: list[str] = []
        cal = self.calibration
        self.core = fw_core.Firmware(
            clock=lambda: _us(self.physics_time), stamp=lambda: _us(self.time),
            heartbeat_rate_hz=c.heartbeat_rate_hz, rc_rate_hz=c.rc_rate_hz,
            servo_timeout_us=_us(c.servo_timeout), host_timeout_us=_us(c.host_timeout),
            pulse_limits_us=tuple(c.pulse_limits_us), neutral_us=tuple(cal.neutral_us),
            us_per_rad=cal.us_per_rad, direction=tuple(cal.direction), rc_override=c.rc_override,
            firmware_version=c.firmware_version, on_text=self._on_text,
            boot_text=f'{c.firmware_version} up: imu {c.imu_rate_hz:g} Hz, '
                      f'servo watchdog {c.servo_timeout * 1e3:g} ms')
        self.stats = FirmwareStats(self.core)
        self.stats.events = self._events
        self.core.on_servo_cmd = self._on_servo_cmd
        self._set_rc_channels()
        self._sync()

    # -- the core's state, as the node and the tests read it --------------------

    armed = property(lambda self: self.core.armed)
    watchdog_tripped = property(lambda self: self.core.watchdog_tripped)
    rc_override = property(lambda self: self.core.rc_override)
    pulses = property(lambda self: tuple(self.core.pulses))
    decoder = property(lambda self: self.core.decoder)

    @property
    def last_servo_cmd(self) -> float | None:
        """Physics time of the newest SERVO_CMD [s]."""
        t = self.core.last_servo_cmd
        return None if t is None else t * 1e-6

    @property
    def tripped_at(self) -> float | None:
        """Physics time of the newest watchdog trip [s]."""
        t = self.core.tripped_at
        return None if t is None else t * 1e-6

    def _on_text(self, level: int, text: str) -> None:
        self._events.append(text)
        self.log.append((level, text))

    def _set_rc_channels(self) -> None:
        ch = list(self.config.rc_channels)
        if len(ch) > 4:   # the override switch channel follows the simulated pilot
            ch[4] = 2000 if self.core.rc_override else 1000
        self.core.rc_channels = ch

    def _sync(self) -> None:
        """The core's pulses onto the plant's servos, and the sim-only bookkeeping of its state."""
        now = self.physics_time
        armed = self.core.armed
        if not armed and not self.config.sim_clock:
            self._credit = 0.0
        if armed and self._armed_since is None:
            self._armed_since = now
        elif not armed and not self.core.watchdog_tripped:
            self._armed_since = None
        if not armed and not self.core.rc_override:
            if self.parked_at is None:
                self.parked_at = now
        else:
            self.parked_at = None
        self.plant.set_servo_pulses(*self.core.pulses)

    def _on_servo_cmd(self) -> None:
        """After the core applied a SERVO_CMD: the lockstep credit (sim only)."""
        self._sync()
        period = 1.0 / self.config.imu_rate_hz
        if self.config.sim_clock and self.config.lockstep and not self.lockstep_engaged:
            # a host answering every sample (commands one period of physics apart) engages it
            now = self.physics_time
            prev, self._prev_cmd_at = self._prev_cmd_at, now
            if prev is not None and now - prev <= 1.5 * period + 1e-9:
                self.lockstep_engaged = True
        elif self._lockstep_on():
            self._credit = min(self.config.lockstep_max_credit * period, self._credit + period)

    # -- clock -----------------------------------------------------------------

    @property
    def time(self) -> float:
        """Board clock: uptime [s] = physics time since boot + time the physics was held."""
        return self.plant.t - self.t0 + self.paused

    @property
    def physics_time(self) -> float:
        """Simulated physics time since boot [s] (what the sensors sample on)."""
        return self.plant.t - self.t0

    def pause(self, duration: float) -> None:
        """The board clock runs on by ``duration`` [s] while the physics is held (sim only).

        The firmware's timers (servo watchdog, host freshness, launch) run on
        the physics time, so a hold is not host silence; HEARTBEAT and RC,
        due on the board clock, go on.
        """
        if not (duration > 0.0 and math.isfinite(duration)):
            return
        self.paused += duration
        self.core.housekeeping()

    def lockstep_hold(self) -> bool:
        """True when the physics must wait for the host (``lockstep``, armed, no credit left).

        Lockstep (sim only): armed, every SERVO_CMD lets the physics run one
        IMU period further (the credit is capped at ``lockstep_max_credit``
        periods, so at most that many samples are ever in flight in the host's
        loop); with none left it waits, while the board clock runs on, for the
        next SERVO_CMD, a :meth:`grant` (the node's ``lockstep_timeout``: a
        message lost on the way) or the servo watchdog. The host's 100 Hz loop then
        meets the plant as the board's single loop does, however late a loaded
        host answers.
        """
        return self._lockstep_on() and self._credit < self.plant.p.dt - 1e-12

    def _lockstep_on(self) -> bool:
        c = self.config
        return c.lockstep and (self.lockstep_engaged if c.sim_clock else self.armed)

    def grant(self) -> None:
        """Lockstep: let the physics run one IMU period without a SERVO_CMD (a lost message)."""
        if self._lockstep_on():
            self._credit += 1.0 / self.config.imu_rate_hz

    def engage_lockstep(self, credit_periods: int = 1) -> None:
        """``sim_clock``: lockstep from now on, ``credit_periods`` IMU periods granted (a start)."""
        if self.config.lockstep and self.config.sim_clock:
            self.lockstep_engaged = True
            self._credit = credit_periods / self.config.imu_rate_hz

    def release_lockstep(self) -> None:
        """``sim_clock``: the host went silent; the physics runs free until it answers again."""
        self.lockstep_engaged = False
        self._credit = 0.0
        self._prev_cmd_at = None

    def drain(self) -> bytes:
        """Frames produced outside :meth:`advance` (e.g. a watchdog trip during a hold)."""
        return self.core.drain()

    def timestamp_us(self, t: float | None = None) -> int:
        return int(round((self.time if t is None else t) * 1e6)) & 0xFFFFFFFF

    # -- host input ------------------------------------------------------------

    def receive(self, data: bytes) -> None:
        """Bytes from the host: decoded and handled by the core at the current physics time."""
        self.core.receive(data)
        self._sync()

    def set_rc_override(self, active: bool) -> None:
        """The ELRS pilot takes over (True) or hands back (False)."""
        self.core.set_rc_override(active)
        self._set_rc_channels()
        self._sync()

    def _update_launch(self, now: float) -> None:
        """Hand launch: held at the initial pose until armed (or flown by the pilot) for launch_delay."""
        if not self.held:
            return
        if self.rc_override and self._armed_since is None:
            self._armed_since = now
        since = self._armed_since
        if since is not None and now - since >= self.config.launch_delay - 1e-9:
            self.held = False
            self.released_at = now
            self.plant.fixed_body = False
            self.core.text(fw_proto.LEVEL_INFO, f'launched: released from the hand after '
                                                f'{self.config.launch_delay:g} s of flapping')
        else:
            self.plant.hold()

    # -- output ----------------------------------------------------------------

    def advance(self, duration: float) -> bytes:
        """Run the board for ``duration`` seconds of simulated time; return its frames."""
        plant = self.plant
        core = self.core
        dt = plant.p.dt
        n = max(0, int(round(duration / dt)))
        for _ in range(n):
            now = self.physics_time         # the firmware's timers run on the physics time
            core.tick(_us(now))
            self._sync()
            if self._lockstep_on():
                if self._credit < dt - 1e-12:
                    break               # wait for the host's next SERVO_CMD
                self._credit -= dt
            self._update_launch(now)
            plant.step()
            ts = self.timestamp_us()       # sensors sample on the physics, stamps on the board clock
            pt = self.physics_time
            self.imu.accumulate(plant.specific_force, plant.omega)
            if self.imu.due(pt):
                s = self.imu.sample(pt)
                core.send_imu(ts, s.accel, s.gyro, s.temperature)
            if self.mag.due(pt):
                core.send_mag(ts, self.mag.sample(pt, plant.q))
            if self.baro.due(pt):
                pa, temp = self.baro.sample(pt, plant.state().imu_position[2])
                core.send_baro(ts, pa, temp)
            if self.power.due(pt):
                v, cur = self.power.sample(pt, plant.servo_work)
                core.send_power(ts, v, cur)
            core.housekeeping()
        return core.drain()
