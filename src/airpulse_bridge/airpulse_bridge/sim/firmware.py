"""Firmware behaviours of the simulated AirPulse board (ROS-free).

:class:`SimFirmware` is what runs on the simulated ESP32: it decodes the
host's frames (HEARTBEAT, SERVO_CMD) with the project's codec
(:mod:`airpulse_bridge.link.protocol`, docs/protocol.md), drives the physics
plant (:mod:`airpulse_bridge.sim.plant`) with the servo pulses, samples the
simulated sensors (:mod:`airpulse_bridge.sim.sensors`) at their rates and
returns the board's frames (IMU, MAG, BARO, POWER, RC, HEARTBEAT, TEXT) as
bytes for whatever transport carries them (pty, TCP, a test).

Behaviours (docs/protocol.md section 4, issue 7):

- Heartbeat: the board sends HEARTBEAT at ``heartbeat_rate_hz`` (5 Hz) with
  its flags armed / watchdog_tripped / rc_override, uptime and firmware
  version; it boots with a TEXT line.
- Arming: the board drives the wings only while the host's arm request
  (host HEARTBEAT ``armed``, fresher than ``host_timeout`` 0.5 s) AND the
  newest SERVO_CMD's ``armed`` are set, no watchdog trip is pending and the
  ELRS pilot has not taken over. Disarmed, the wings are parked at the
  calibrated neutral pulses (stroke angle 0).
- Servo watchdog: armed, no valid SERVO_CMD for ``servo_timeout`` (100 ms,
  checked every plant step) or no host HEARTBEAT for ``host_timeout`` ->
  wings to neutral, ``armed`` cleared, ``watchdog_tripped`` set in every
  HEARTBEAT and a TEXT warning sent. The trip is cleared (and reported
  cleared) by the next SERVO_CMD with ``armed`` while the host heartbeat
  is fresh; the board then re-arms by the rule above.
- ELRS override (``rc_override``, settable at run time): the board ignores
  SERVO_CMD, reports ``rc_override`` and RC ``override_active``, and the
  pilot's manual control is simulated as the board's own nominal rhythm
  (3.25 Hz, zeta 45 deg, about the neutral pulses). RC frames go out at
  ``rc_rate_hz`` with ``rc_channels``.
- Pulses from SERVO_CMD are clamped to the board's hard limits
  ``pulse_limits_us`` (500..2500 us) and applied at once (no queue).

Simulation-only behaviours (a real board has neither; issue 10):

- Hand launch (``hold_until_armed``, default on): the paper's flights are
  hand-launched, so the simulated robot is held "in the hand" at its initial
  pose (body fixed, the IMU sees gravity only) until the board has been armed
  and flapping for ``launch_delay`` (0.5 s: the CPG amplitude ramp), then
  released. Without it, the several seconds a graph takes to start would drop
  the parked robot from ``initial_altitude`` onto the ground.
- Board clock vs physics (:meth:`SimFirmware.pause`): the board clock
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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from airpulse_bridge.link import protocol as proto
from airpulse_bridge.sim.plant import NOMINAL_AMPLITUDE_RAD, NOMINAL_FREQUENCY_HZ, Plant, PlantParams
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


@dataclass
class FirmwareStats:
    """Counters of the simulated board."""

    frames_rx: int = 0
    frames_tx: int = 0
    servo_cmds: int = 0
    host_heartbeats: int = 0
    watchdog_trips: int = 0
    ignored_servo_cmds: int = 0      # while the ELRS override is active
    events: list[str] = field(default_factory=list)


class SimFirmware:
    """The simulated board: protocol in, plant + sensors, protocol out."""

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
        self.encoder = proto.Encoder()
        self.decoder = proto.Decoder()
        self.stats = FirmwareStats()
        self.t0 = plant.t
        self.paused = 0.0               # board-clock time with the physics held [s] (sim only)
        self.held = bool(c.hold_until_armed)   # in the launcher's hand (sim only)
        self.released_at: float | None = None
        self._armed_since: float | None = None
        self._credit = 0.0              # lockstep: physics time granted by SERVO_CMDs [s]
        self.armed = False
        self.watchdog_tripped = False
        self.rc_override = bool(c.rc_override)
        self.host_arm_request = False
        self.last_host_heartbeat: float | None = None
        self.last_servo_cmd: float | None = None
        self.cmd_armed = False
        self.cmd_pulses = tuple(self.calibration.neutral_us)
        self.pulses = tuple(self.calibration.neutral_us)
        self.parked_at: float | None = self.physics_time
        self.tripped_at: float | None = None
        self._next_hb = 0.0
        self._next_rc = 0.0
        self._out: list[bytes] = []
        self.log: list[tuple[int, str]] = []     # (level, text) of every TEXT sent, for the node's log
        self._text(proto.LEVEL_INFO, f'{c.firmware_version} up: imu {c.imu_rate_hz:g} Hz, '
                                     f'servo watchdog {c.servo_timeout * 1e3:g} ms')
        self._apply()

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
        self._housekeeping(self.time)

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
        return self.config.lockstep and self.armed and self._credit < self.plant.p.dt - 1e-12
    def grant(self) -> None:
        """Lockstep: let the physics run one IMU period without a SERVO_CMD (a lost message)."""
        if self.config.lockstep and self.armed:
            self._credit += 1.0 / self.config.imu_rate_hz

    def drain(self) -> bytes:
        """Frames produced outside :meth:`advance` (e.g. a watchdog trip during a hold)."""
        out = b''.join(self._out)
        self._out.clear()
        return out

    def timestamp_us(self, t: float | None = None) -> int:
        return int(round((self.time if t is None else t) * 1e6)) & 0xFFFFFFFF

    # -- host input ------------------------------------------------------------

    def receive(self, data: bytes) -> None:
        """Bytes from the host: decoded and handled at the current board time."""
        for msg in self.decoder.feed(data):
            self.stats.frames_rx += 1
            self.handle(msg)

    def handle(self, msg) -> None:
        now = self.physics_time
        self._check_watchdog(now)      # staleness is judged before the new message counts
        if isinstance(msg, proto.Heartbeat):
            if msg.sender != proto.SENDER_HOST:
                return
            self.stats.host_heartbeats += 1
            self.last_host_heartbeat = now
            self.host_arm_request = bool(msg.armed)
        elif isinstance(msg, proto.ServoCmd):
            if self.rc_override:
                self.stats.ignored_servo_cmds += 1
                return
            self.stats.servo_cmds += 1
            self.last_servo_cmd = now
            self.cmd_armed = bool(msg.armed)
            lo, hi = self.config.pulse_limits_us
            self.cmd_pulses = tuple(min(hi, max(lo, float(p))) for p in msg.pulse_us)
            if self.watchdog_tripped and self.cmd_armed and self._host_fresh(now):
                self.watchdog_tripped = False
                self._text(proto.LEVEL_INFO, 'servo watchdog cleared: SERVO_CMD stream resumed')
            self._apply()
            if self.armed and self.config.lockstep:
                period = 1.0 / self.config.imu_rate_hz
                self._credit = min(self.config.lockstep_max_credit * period, self._credit + period)
            return
        self._apply()

    def set_rc_override(self, active: bool) -> None:
        """The ELRS pilot takes over (True) or hands back (False)."""
        active = bool(active)
        if active != self.rc_override:
            self.rc_override = active
            self._text(proto.LEVEL_WARN if active else proto.LEVEL_INFO,
                       'ELRS override: pilot has control, SERVO_CMD ignored' if active
                       else 'ELRS override released')
            self._apply()

    # -- state machine ---------------------------------------------------------

    def _host_fresh(self, now: float) -> bool:
        last = self.last_host_heartbeat
        return last is not None and now - last < self.config.host_timeout - 1e-9

    def _cmd_fresh(self, now: float) -> bool:
        # stale once a full servo_timeout has passed: the wings park at exactly 100 ms
        last = self.last_servo_cmd
        return last is not None and now - last < self.config.servo_timeout - 1e-9

    def _check_watchdog(self, now: float) -> None:
        if not self.armed:
            return
        reason = None
        if not self._cmd_fresh(now):
            age = now - self.last_servo_cmd if self.last_servo_cmd is not None else float('inf')
            reason = f'no SERVO_CMD for {age * 1e3:.0f} ms'
        elif not self._host_fresh(now):
            reason = f'no host HEARTBEAT for {self.config.host_timeout * 1e3:g} ms'
        if reason is not None:
            self.watchdog_tripped = True
            self.tripped_at = now
            self.stats.watchdog_trips += 1
            self._text(proto.LEVEL_WARN, f'servo watchdog: {reason}; wings parked at neutral')
            self._apply()

    def _apply(self) -> None:
        """Arming rule and the pulses it implies (docs/protocol.md, HEARTBEAT)."""
        now = self.physics_time
        was = self.armed
        self.armed = (not self.rc_override and not self.watchdog_tripped and self.host_arm_request
                      and self._host_fresh(now) and self.cmd_armed and self._cmd_fresh(now))
        if self.rc_override:
            self.pulses = self._manual_pulses(now)
        elif self.armed:
            self.pulses = self.cmd_pulses
        else:
            self.pulses = tuple(self.calibration.neutral_us)
        if self.armed != was:
            self._text(proto.LEVEL_INFO, 'armed' if self.armed else 'disarmed: wings parked')
        if not self.armed:
            self._credit = 0.0
        if self.armed and self._armed_since is None:
            self._armed_since = now
        elif not self.armed and not self.watchdog_tripped:
            self._armed_since = None
        if not self.armed and not self.rc_override:
            if self.parked_at is None:
                self.parked_at = now
        else:
            self.parked_at = None
        self.plant.set_servo_pulses(*self.pulses)

    def _housekeeping(self, now: float) -> None:
        """RC frames and HEARTBEAT, due on the board clock (they go on while the physics is held)."""
        c = self.config
        if now >= self._next_rc - 1e-9:
            self._next_rc = max(self._next_rc + 1.0 / c.rc_rate_hz, now)
            ch = list(c.rc_channels)
            if len(ch) > 4:   # the override switch channel
                ch[4] = 2000 if self.rc_override else 1000
            self._send(proto.Rc(timestamp_us=self.timestamp_us(now), override_active=self.rc_override,
                                channels=tuple(ch)))
        if now >= self._next_hb - 1e-9:
            self._next_hb = max(self._next_hb + 1.0 / c.heartbeat_rate_hz, now)
            self._send(self.heartbeat())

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
            self._text(proto.LEVEL_INFO, f'launched: released from the hand after '
                                         f'{self.config.launch_delay:g} s of flapping')
        else:
            self.plant.hold()

    def _manual_pulses(self, now: float) -> tuple[float, float]:
        """The simulated pilot's manual rhythm: nominal zeta sin(2 pi f t) about neutral."""
        y = -NOMINAL_AMPLITUDE_RAD * math.sin(2 * math.pi * NOMINAL_FREQUENCY_HZ * now)
        return self.calibration.angle_to_pulse(y, 0), self.calibration.angle_to_pulse(y, 1)

    # -- output ----------------------------------------------------------------

    def _send(self, msg) -> None:
        self._out.append(self.encoder.encode(msg))
        self.stats.frames_tx += 1

    def _text(self, level: int, text: str) -> None:
        self.stats.events.append(text)
        self.log.append((level, text))
        self._send(proto.Text(timestamp_us=self.timestamp_us(), level=level, text=text[:200]))

    def heartbeat(self) -> proto.Heartbeat:
        return proto.Heartbeat(sender=proto.SENDER_BOARD, armed=self.armed,
                               watchdog_tripped=self.watchdog_tripped, rc_override=self.rc_override,
                               uptime_ms=int(self.time * 1e3) & 0xFFFFFFFF,
                               firmware_version=self.config.firmware_version)

    def advance(self, duration: float) -> bytes:
        """Run the board for ``duration`` seconds of simulated time; return its frames."""
        plant = self.plant
        dt = plant.p.dt
        n = max(0, int(round(duration / dt)))
        c = self.config
        lockstep = c.lockstep
        for _ in range(n):
            now = self.physics_time         # the firmware's timers run on the physics time
            self._check_watchdog(now)
            if lockstep and self.armed:
                if self._credit < dt - 1e-12:
                    break               # wait for the host's next SERVO_CMD
                self._credit -= dt
            if self.rc_override:
                self.pulses = self._manual_pulses(now)
                plant.set_servo_pulses(*self.pulses)
            self._update_launch(now)
            plant.step()
            now = self.time
            pt = self.physics_time          # sensors sample on the physics, stamps on the board clock
            self.imu.accumulate(plant.specific_force, plant.omega)
            if self.imu.due(pt):
                s = self.imu.sample(pt)
                self._send(proto.Imu(timestamp_us=self.timestamp_us(now), accel=s.accel, gyro=s.gyro,
                                     temperature=s.temperature))
            if self.mag.due(pt):
                self._send(proto.Mag(timestamp_us=self.timestamp_us(now),
                                     magnetic_field=self.mag.sample(pt, plant.q)))
            if self.baro.due(pt):
                pa, temp = self.baro.sample(pt, plant.state().imu_position[2])
                self._send(proto.Baro(timestamp_us=self.timestamp_us(now), pressure=pa, temperature=temp))
            if self.power.due(pt):
                v, cur = self.power.sample(pt, plant.servo_work)
                self._send(proto.Power(timestamp_us=self.timestamp_us(now), bus_voltage=v,
                                       servo_current=cur))
            self._housekeeping(now)
        out = b''.join(self._out)
        self._out.clear()
        return out
