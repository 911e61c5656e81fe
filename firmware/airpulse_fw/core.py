"""Firmware behaviours of the AirPulse board, on an injected clock (portable core).

The same code runs on the ESP32-S3 (:mod:`airpulse_fw.board` feeds it the
drivers' samples) and in the simulator (``airpulse_bridge.sim.firmware``
feeds it the plant's simulated sensors). It imports only the protocol
module; time comes from the two callables given to :class:`Firmware`:

- ``clock()``: the firmware's timer time [us, int, monotonic, unbounded]:
  servo watchdog, host freshness, the override rhythm;
- ``stamp()``: the board clock [us] of HEARTBEAT uptime, TEXT stamps and the
  HEARTBEAT/RC cadence (default: ``clock``; the simulator holds its physics
  while its board clock runs on, so it passes both).

Behaviours (docs/protocol.md section 4, HEARTBEAT and SERVO_CMD):

- Heartbeat: HEARTBEAT at ``heartbeat_rate_hz`` (5 Hz) with the flags armed /
  watchdog_tripped / rc_override, uptime and firmware version; a TEXT at boot.
- Arming rule: the wings are driven only while the host's arm request (host
  HEARTBEAT ``armed``, fresher than ``host_timeout_us``, 0.5 s) AND the newest
  SERVO_CMD's ``armed`` (fresher than ``servo_timeout_us``) are set, no
  watchdog trip is pending and the ELRS pilot has not taken over. Disarmed,
  the wings are parked at the neutral pulses (stroke angle 0).
- Servo watchdog: armed, no valid SERVO_CMD for ``servo_timeout_us``
  (100 ms) or no host HEARTBEAT for ``host_timeout_us`` -> wings to neutral,
  ``armed`` cleared, ``watchdog_tripped`` set in every HEARTBEAT, a TEXT
  warning. Cleared (and reported) by the next SERVO_CMD with ``armed``
  while the host heartbeat is fresh; the board then re-arms by the rule.
- ELRS override: the board ignores SERVO_CMD, reports ``rc_override`` and RC
  ``override_active``, and flies the pilot's manual rhythm (the nominal
  wingbeat of the paper, 3.25 Hz, zeta 45 deg, about neutral; the roll and
  pitch sticks offset the strokes). From the receiver (:meth:`rc_input`):
  override while the link is up and the switch channel is high.
- Pulse limits: SERVO_CMD pulses are clamped to ``pulse_limits_us``
  (500..2500 us) and applied at once (no queue).
- TEXT: every state change is a TEXT line (kept in :attr:`log` when
  ``keep_log``; ``on_text`` is called with each).
"""

from airpulse_fw import VERSION
from airpulse_fw import protocol as proto

NOMINAL_FREQUENCY_HZ = 3.25            # paper: the STAR flights' wingbeat frequency
NOMINAL_AMPLITUDE_RAD = 0.7853981633974483   # zeta = 45 deg (Phi = 90 deg peak to peak)
PI = 3.141592653589793
STICK_OFFSET_RAD = 0.2617993877991494  # full stick: 15 deg stroke offset (override only)


def sin(x):
    """sin(x) to ~1e-9 (range reduction to [-pi/2, pi/2], odd Taylor series): no ``math`` needed."""
    twopi = 2.0 * PI
    x = x - twopi * int(x / twopi)
    if x > PI:
        x -= twopi
    elif x < -PI:
        x += twopi
    if x > PI / 2:
        x = PI - x
    elif x < -PI / 2:
        x = -PI - x
    x2 = x * x
    # Horner form of x - x^3/3! + ... - x^15/15!
    return x * (1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0 * (1.0 - x2 / 72.0 * (
        1.0 - x2 / 110.0 * (1.0 - x2 / 156.0 * (1.0 - x2 / 210.0)))))))


class Firmware:
    """The board's state machine: host frames in, servo pulses and board frames out.

    Call :meth:`receive` with the host's bytes, :meth:`tick` every loop (or
    plant step) before the servos are written, the ``send_*`` methods with
    each sensor sample, :meth:`housekeeping` after them; :meth:`drain`
    returns the frames to send. :attr:`pulses` are the servo pulses [us].
    """

    def __init__(self, clock, stamp=None, heartbeat_rate_hz=5.0, rc_rate_hz=20.0,
                 servo_timeout_us=100000, host_timeout_us=500000, pulse_limits_us=(500, 2500),
                 neutral_us=(1500.0, 1500.0), us_per_rad=896.0, direction=(1, -1), rc_override=False,
                 override_channel=4, override_threshold_us=1700, firmware_version=VERSION,
                 keep_log=False, boot_text=None, on_text=None):
        self.clock = clock
        self.stamp = stamp if stamp is not None else clock
        self.heartbeat_period_us = int(1e6 / heartbeat_rate_hz)
        self.rc_period_us = int(1e6 / rc_rate_hz)
        self.servo_timeout_us = int(servo_timeout_us)
        self.host_timeout_us = int(host_timeout_us)
        self.pulse_min, self.pulse_max = pulse_limits_us
        self.neutral_us = (neutral_us[0], neutral_us[1])
        self.us_per_rad = us_per_rad
        self.direction = (direction[0], direction[1])
        self.override_channel = override_channel
        self.override_threshold_us = override_threshold_us
        self.firmware_version = firmware_version
        self.encoder = proto.Encoder()
        self.decoder = proto.Decoder()
        self.log = [] if keep_log else None
        self.on_text = on_text          # hook called with (level, text) of every TEXT (the simulator's log)
        self.on_servo_cmd = None        # hook called after each applied SERVO_CMD (the simulator's lockstep)
        # counters
        self.frames_rx = 0
        self.frames_tx = 0
        self.servo_cmds = 0
        self.host_heartbeats = 0
        self.watchdog_trips = 0
        self.ignored_servo_cmds = 0
        self.invalid_samples = 0        # sensor samples with a NaN: not sent
        # state
        self.armed = False
        self.watchdog_tripped = False
        self.rc_override = bool(rc_override)
        self.host_arm_request = False
        self.last_host_heartbeat = None    # clock() of the newest host HEARTBEAT [us]
        self.last_servo_cmd = None         # clock() of the newest SERVO_CMD [us]
        self.tripped_at = None
        self.cmd_armed = False
        self.cmd_sequence = None
        self.cmd_pulses = self.neutral_us
        self.pulses = self.neutral_us
        self.rc_channels = []
        self.stick = (0.0, 0.0)            # override: roll, pitch stick in [-1, 1]
        self._next_hb = self.stamp()
        self._next_rc = self._next_hb
        self._out = []
        self.text(proto.LEVEL_INFO, boot_text if boot_text is not None
                  else firmware_version + ' up: servo watchdog %d ms' % (self.servo_timeout_us // 1000))
        self._apply()

    # -- host input ------------------------------------------------------------

    def receive(self, data):
        """Bytes from the host: every accepted frame is handled at the current clock."""
        for msg_id, _seq, body in self.decoder.feed(data):
            self.frames_rx += 1
            self.handle(msg_id, body)

    def handle(self, msg_id, body):
        now = self.clock()
        self.check_watchdog(now)        # staleness is judged before the new message counts
        if msg_id == proto.HEARTBEAT:
            sender, armed, _wd, _rc, _pv, _up = proto.unpack_heartbeat(body)
            if sender != proto.SENDER_HOST:
                return
            self.host_heartbeats += 1
            self.last_host_heartbeat = now
            self.host_arm_request = armed
            self._apply()
        elif msg_id == proto.SERVO_CMD:
            if self.rc_override:
                self.ignored_servo_cmds += 1
                return
            seq, armed, p0, p1 = proto.unpack_servo_cmd(body)
            self.servo_cmds += 1
            self.last_servo_cmd = now
            self.cmd_sequence = seq
            self.cmd_armed = armed
            self.cmd_pulses = (self.clamp(p0), self.clamp(p1))
            if self.watchdog_tripped and armed and self._host_fresh(now):
                self.watchdog_tripped = False
                self.text(proto.LEVEL_INFO, 'servo watchdog cleared: SERVO_CMD stream resumed')
            self._apply()
            if self.on_servo_cmd is not None:
                self.on_servo_cmd()
        # other known messages from the host are accepted and ignored

    def clamp(self, pulse):
        """A pulse limited to the board's hard limits ``pulse_limits_us``."""
        if pulse < self.pulse_min:
            return self.pulse_min
        if pulse > self.pulse_max:
            return self.pulse_max
        return pulse

    # -- ELRS ------------------------------------------------------------------

    def set_rc_override(self, active):
        """The ELRS pilot takes over (True) or hands back (False)."""
        active = bool(active)
        if active != self.rc_override:
            self.rc_override = active
            if active:
                self.text(proto.LEVEL_WARN, 'ELRS override: pilot has control, SERVO_CMD ignored')
            else:
                self.text(proto.LEVEL_INFO, 'ELRS override released')
            self._apply()

    def rc_input(self, channels, link_up):
        """Channels [us] from the ELRS receiver (CRSF); the switch channel decides the override.

        Link down (no CRSF frame within the receiver's failsafe time): no
        override. Roll (ch1) and pitch (ch2) sticks offset the manual strokes.
        """
        self.rc_channels = channels
        ch = self.override_channel
        self.set_rc_override(link_up and len(channels) > ch and channels[ch] >= self.override_threshold_us)
        if len(channels) >= 2:
            self.stick = (_stick(channels[0]), _stick(channels[1]))

    def manual_pulses(self, now):
        """The pilot's rhythm: -zeta sin(2 pi f t) about neutral plus the sticks' offsets [us]."""
        y = -NOMINAL_AMPLITUDE_RAD * sin(2.0 * PI * NOMINAL_FREQUENCY_HZ * now * 1e-6)
        roll, pitch = self.stick
        left = y + STICK_OFFSET_RAD * (pitch + roll)
        right = y + STICK_OFFSET_RAD * (pitch - roll)
        return (self.clamp(self.neutral_us[0] + self.direction[0] * self.us_per_rad * left),
                self.clamp(self.neutral_us[1] + self.direction[1] * self.us_per_rad * right))

    # -- state machine ---------------------------------------------------------

    def _host_fresh(self, now):
        last = self.last_host_heartbeat
        return last is not None and now - last < self.host_timeout_us

    def _cmd_fresh(self, now):
        # stale once a full servo_timeout has passed: the wings park at exactly 100 ms
        last = self.last_servo_cmd
        return last is not None and now - last < self.servo_timeout_us

    def check_watchdog(self, now=None):
        """Armed and a stream stale -> wings parked, ``watchdog_tripped`` (docs/protocol.md 4)."""
        if not self.armed:
            return
        if now is None:
            now = self.clock()
        reason = None
        if not self._cmd_fresh(now):
            reason = 'no SERVO_CMD for %d ms' % ((now - self.last_servo_cmd) // 1000)
        elif not self._host_fresh(now):
            reason = 'no host HEARTBEAT for %d ms' % (self.host_timeout_us // 1000)
        if reason is not None:
            self.watchdog_tripped = True
            self.tripped_at = now
            self.watchdog_trips += 1
            self.text(proto.LEVEL_WARN, 'servo watchdog: ' + reason + '; wings parked at neutral')
            self._apply()

    def _apply(self):
        """Arming rule and the pulses it implies (docs/protocol.md, HEARTBEAT)."""
        now = self.clock()
        was = self.armed
        self.armed = (not self.rc_override and not self.watchdog_tripped and self.host_arm_request
                      and self._host_fresh(now) and self.cmd_armed and self._cmd_fresh(now))
        if self.rc_override:
            self.pulses = self.manual_pulses(now)
        elif self.armed:
            self.pulses = self.cmd_pulses
        else:
            self.pulses = self.neutral_us
        if self.armed != was:
            self.text(proto.LEVEL_INFO, 'armed' if self.armed else 'disarmed: wings parked')

    def tick(self, now=None):
        """Once per loop before the servos are written: watchdog, override rhythm. Returns the pulses."""
        if now is None:
            now = self.clock()
        self.check_watchdog(now)
        if self.rc_override:
            self.pulses = self.manual_pulses(now)
        return self.pulses

    def housekeeping(self, t=None):
        """RC and HEARTBEAT when due on the board clock ``stamp()``."""
        if t is None:
            t = self.stamp()
        if t >= self._next_rc:
            self._next_rc = max(self._next_rc + self.rc_period_us, t)
            self.send_rc(t)
        if t >= self._next_hb:
            self._next_hb = max(self._next_hb + self.heartbeat_period_us, t)
            self._send(self.encoder.heartbeat(self.armed, self.watchdog_tripped, self.rc_override,
                                              (t // 1000) & 0xFFFFFFFF, self.firmware_version))

    # -- output ----------------------------------------------------------------

    def _send(self, frame):
        self._out.append(frame)
        self.frames_tx += 1

    # Sensor samples: saturated at the sensor ranges of docs/protocol.md 2 (a rotated axis can
    # exceed them), a NaN sample is not sent (counted in ``invalid_samples``).

    def send_imu(self, t_us, accel, gyro, temperature):
        a = proto.ACCEL_RANGE
        g = proto.GYRO_RANGE
        vals = (_sat(accel[0], -a, a), _sat(accel[1], -a, a), _sat(accel[2], -a, a),
                _sat(gyro[0], -g, g), _sat(gyro[1], -g, g), _sat(gyro[2], -g, g),
                _sat(temperature, proto.TEMPERATURE_RANGE[0], proto.TEMPERATURE_RANGE[1]))
        if None in vals:
            self.invalid_samples += 1
            return
        self._send(self.encoder.imu(t_us, vals[0:3], vals[3:6], vals[6]))

    def send_mag(self, t_us, field):
        m = proto.MAG_RANGE
        vals = (_sat(field[0], -m, m), _sat(field[1], -m, m), _sat(field[2], -m, m))
        if None in vals:
            self.invalid_samples += 1
            return
        self._send(self.encoder.mag(t_us, vals))

    def send_baro(self, t_us, pressure, temperature):
        p = _sat(pressure, proto.PRESSURE_RANGE[0], proto.PRESSURE_RANGE[1])
        t = _sat(temperature, proto.TEMPERATURE_RANGE[0], proto.TEMPERATURE_RANGE[1])
        if p is None or t is None:
            self.invalid_samples += 1
            return
        self._send(self.encoder.baro(t_us, p, t))

    def send_power(self, t_us, bus_voltage, servo_current):
        c = proto.CURRENT_RANGE
        v = _sat(bus_voltage, proto.BUS_VOLTAGE_RANGE[0], proto.BUS_VOLTAGE_RANGE[1])
        c0 = _sat(servo_current[0], -c, c)
        c1 = _sat(servo_current[1], -c, c)
        if v is None or c0 is None or c1 is None:
            self.invalid_samples += 1
            return
        self._send(self.encoder.power(t_us, v, (c0, c1)))

    def send_rc(self, t_us=None):
        self._send(self.encoder.rc(self.stamp() if t_us is None else t_us, self.rc_override,
                                   self.rc_channels))

    def text(self, level, text):
        """A TEXT line (and into :attr:`log` when kept)."""
        if self.log is not None:
            self.log.append((level, text))
        if self.on_text is not None:
            self.on_text(level, text)
        self._send(self.encoder.text(self.stamp(), level, text))

    def drain(self):
        """Every frame produced since the last call, as one bytes object."""
        if not self._out:
            return b''
        out = b''.join(self._out)
        self._out = []
        return out


def _sat(x, lo, hi):
    """``x`` saturated to [lo, hi]; None for NaN."""
    if x != x:
        return None
    return lo if x < lo else (hi if x > hi else x)


def _stick(us):
    """A stick channel [us] (988..2012 ELRS, 1500 centre) as [-1, 1]."""
    x = (us - 1500) / 500.0
    return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)


class LoopTimer:
    """The main loop's own timing: period, busy time per cycle, overruns; reported as TEXT.

    ``start(t_us)`` at the top of each cycle, ``end(t_us)`` after its work;
    :meth:`report` formats and resets the window (docs/protocol.md TEXT).
    """

    def __init__(self, period_us):
        self.period_us = period_us
        self.reset()

    def reset(self):
        self.cycles = 0
        self.busy_sum = 0
        self.busy_max = 0
        self.late_max = 0
        self.overruns = 0
        self._start = None

    def start(self, t_us, due_us):
        self._start = t_us
        late = t_us - due_us
        if late > self.late_max:
            self.late_max = late

    def end(self, t_us):
        if self._start is None:
            return
        busy = t_us - self._start
        self.cycles += 1
        self.busy_sum += busy
        if busy > self.busy_max:
            self.busy_max = busy
        if busy > self.period_us:
            self.overruns += 1
        self._start = None

    def report(self):
        n = self.cycles or 1
        s = ('loop %d us period: busy mean %d us, max %d us (%d%% of the cycle), late max %d us, '
             'overruns %d of %d') % (self.period_us, self.busy_sum // n, self.busy_max,
                                     100 * self.busy_max // self.period_us, self.late_max,
                                     self.overruns, self.cycles)
        self.reset()
        return s
