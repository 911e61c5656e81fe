"""``star_cpg``: the STAR rhythm generator as a ROS 2 node (thin layer over :mod:`airpulse_cpg.star`).

Paper Results "STAR" and "Mapping forces and torques" (Eq. STAR, per wing
``y = zeta sin(omega) + delta``, written up-positive as ``y = delta - zeta sin(omega)``; see
:mod:`airpulse_cpg.star`), Methods "Discrete-time implementation of STAR", appendix "Selection of
the modulation function and phase-drift compensation" (extended law, the default).

Topics
- in  ``control/modulation`` (airpulse_msgs/Modulation, COMMAND_QOS): per-wing ``delta_left/right``
  [rad], ``a_left/right``, ``amplitude`` zeta [rad], ``frequency`` [Hz], ``armed``. A message with a
  non-finite field (or, armed, ``frequency <= 0`` / ``amplitude`` outside [0, pi/2]) is counted,
  logged and skipped (it does not refresh the modulation). ``|A| > a_max`` is clamped and reported
  (``CpgState.a_clamped``).
- out ``servo/command`` (airpulse_msgs/ServoCommand, COMMAND_QOS): one per servo step; ``angle`` =
  stroke angles after the mechanical limits, ``pulse_us`` after the per-servo calibration
  (:mod:`airpulse_cpg.servo`), ``sequence`` +1 per command, ``source_stamp`` = the
  ``source_stamp`` of the modulation message this step reflects (zero when none: parked before any
  modulation or on the stale fallback).
- out ``cpg/state`` (airpulse_msgs/CpgState, COMMAND_QOS): one per servo step.

Modes (``mode``, read-only)
- ``slaved`` (default): one servo step per received modulation message, computed and published in
  its callback: the lowest modulation-to-servo latency, and the board's single 100 Hz loop
  (estimator, controller, CPG in one tick). While no modulation came for 2.5 servo periods (a
  stale or slow stream: the controller's failsafe publishes neutral modulation at 20 Hz; or
  disarmed), a backup timer at ``min(servo_rate_hz, 200)`` Hz steps instead, so the wings never
  freeze mid-stroke, and runs the stale fallback.
- ``timer``: own timer at ``servo_rate_hz``, one step per tick using the latest modulation (adds up
  to one servo period of latency).

Rhythm time (docs/architecture.md, "Time"): every step, whatever triggered it, advances the rhythm
by the node-clock time since the previous step, clamped to [0, max(4 servo periods, 20 ms)]: the
wingbeat runs at the commanded frequency whatever the modulation rate (one message per IMU sample,
20 Hz in the controller's failsafe, extra publishers), never at the count of messages; late or
missed ticks (a loaded machine) do not slow it, and the exact phase integration of
:class:`airpulse_cpg.star.StarOscillator` makes the step size free. Under ``use_sim_time`` the node
clock is the simulator's (lockstep: exactly the simulated time per IMU sample).

Publisher identity: only the graph's ``attitude_controller`` (parameter ``controller_node``) is
followed on ``control/modulation`` (the publisher GID of each message against that node's endpoint,
:mod:`airpulse_ros.identity`); any other publisher is reported once by name, counted
(``foreign_messages``) and ignored.

Fallbacks
- Stale: no valid modulation for ``modulation_timeout`` (0.2 s; node clock against the receive
  time) -> the nominal rhythm (``nominal_frequency``, ``nominal_amplitude_deg``,
  ``nominal_delta_deg``, ``nominal_a``) with zero modulation, reached through the rate limits;
  logged and ``CpgState.modulation_stale`` true; the armed state of the last message is kept. The
  first valid message ends it (logged).
- Disarmed (``Modulation.armed`` false, and before the first modulation): the wings are parked at
  ``park_angle_deg`` (the calibrated neutral pulses for 0), the oscillators reset to mid-downstroke;
  on arming the amplitude and offset ramp up from zero through the rate limits.
"""

from __future__ import annotations

import math
import sys

from rclpy.node import Node

from airpulse_cpg.servo import LEFT_DEFAULT, RIGHT_DEFAULT, ServoCalibration
from airpulse_cpg.star import A_MAX_DEFAULT, StarCpg
from airpulse_msgs.msg import CpgState, Modulation, ServoCommand
from airpulse_ros import COMMAND_QOS, ns_to_stamp, run_node, stamp_to_ns
from airpulse_ros.identity import PublisherGate, create_identified_subscription
from airpulse_ros.params import Param, ParameterRangeError, declare_parameters
from airpulse_ros.realtime import declare_realtime, timer_callback
from airpulse_ros.stamps import clock_ns
from airpulse_ros.throttle import LogThrottle

DEG = math.pi / 180.0
MODES = ('slaved', 'timer')
_U32 = 1 << 32


def _servo_params(side: str, cal: ServoCalibration) -> list[Param]:
    return [
        Param(f'servo_{side}.neutral_us', cal.neutral_us, f'{side} servo: pulse at stroke angle 0 [us]',
              low=500.0, high=2500.0, read_only=True),
        Param(f'servo_{side}.us_per_rad', cal.us_per_rad,
              f'{side} servo: pulse change per rad of stroke [us]', low=100.0, high=5000.0, read_only=True),
        Param(f'servo_{side}.direction', cal.direction, f'{side} servo: +1 if a longer pulse moves the wing '
              'up, -1 otherwise', choices=(1, -1), read_only=True),
        Param(f'servo_{side}.min_us', cal.min_us, f'{side} servo: shortest pulse (mechanical limit) [us]',
              low=400.0, high=2600.0, read_only=True),
        Param(f'servo_{side}.max_us', cal.max_us, f'{side} servo: longest pulse (mechanical limit) [us]',
              low=400.0, high=2600.0, read_only=True),
    ]


def parameter_table() -> list[Param]:
    return [
        Param('mode', 'slaved', 'slaved: one servo step per modulation message (lowest latency, the '
              "board's single loop); timer: own timer at servo_rate_hz", choices=MODES, read_only=True),
        Param('servo_rate_hz', 100.0, 'servo update rate f_servo [Hz] (slaved: the expected modulation rate)',
              low=50.0, high=1000.0, read_only=True),
        Param('law', 'extended', 'phase law: extended (paper appendix, drift-compensated) or standard',
              choices=('extended', 'standard'), read_only=True),
        Param('smoothing', 'auto', 'IIR variable: r (=1/p, paper Methods), p (=A), auto (extended: p, '
              'standard: r)', choices=('auto', 'r', 'p'), read_only=True),
        Param('filter_cutoff_hz', 2.0, 'IIR cutoff f_c, alpha = 1 - exp(-2 pi f_c / f_servo) [Hz]',
              low=0.1, high=25.0, read_only=True),
        Param('a_max', A_MAX_DEFAULT, 'clamp |A| to this margin inside the admissible |A| < 0.5 [-]',
              low=0.05, high=0.49, read_only=True),
        Param('a_rate_max', 5.0, 'rate limit of A [1/s] (extended law also caps it at pi f / 2)',
              low=0.1, high=1000.0, read_only=True),
        Param('offset_rate_max_deg_s', 180.0, 'rate limit of the stroke offset delta [deg/s]',
              low=1.0, high=10000.0, read_only=True),
        Param('amplitude_rate_max_deg_s', 180.0, 'rate limit of the amplitude zeta [deg/s]',
              low=1.0, high=10000.0, read_only=True),
        Param('frequency_rate_max', 5.0, 'rate limit of the frequency f [Hz/s]', low=0.1, high=1000.0,
              read_only=True),
        Param('modulation_timeout', 0.2, 'no valid modulation for this long -> nominal rhythm [s]',
              low=0.01, high=5.0),
        Param('nominal_frequency', 3.25, 'nominal flapping frequency f [Hz] (fallback, start-up)',
              low=0.5, high=10.0),
        Param('nominal_amplitude_deg', 45.0, 'nominal amplitude zeta [deg] (Phi = 90 deg peak-to-peak)',
              low=0.0, high=80.0),
        Param('nominal_delta_deg', 0.0, 'nominal stroke offset delta_0 [deg]', low=-30.0, high=30.0),
        Param('nominal_a', 0.0, 'nominal STAR parameter A_0 [-]', low=-0.45, high=0.45),
        Param('controller_node', 'attitude_controller', 'the only node whose control/modulation is '
              'followed (publisher identity)', read_only=True),
        Param('park_angle_deg', 0.0, 'stroke angle of both wings when parked (disarmed) [deg]',
              low=-60.0, high=60.0, read_only=True),
        *_servo_params('left', LEFT_DEFAULT),
        *_servo_params('right', RIGHT_DEFAULT),
    ]


def _calibration(node_name: str, p: dict, side: str) -> ServoCalibration:
    k = f'servo_{side}.'
    try:
        return ServoCalibration(neutral_us=float(p[k + 'neutral_us']), us_per_rad=float(p[k + 'us_per_rad']),
                                direction=int(p[k + 'direction']), min_us=float(p[k + 'min_us']),
                                max_us=float(p[k + 'max_us']))
    except ValueError as exc:
        raise ParameterRangeError(node_name, k + 'min_us/max_us/neutral_us',
                                  (p[k + 'min_us'], p[k + 'neutral_us'], p[k + 'max_us']),
                                  f'min_us < max_us and min_us <= neutral_us <= max_us ({exc})') from exc


class StarCpgNode(Node):
    """Node ``star_cpg`` (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('star_cpg', **kwargs)
        self.p = p = declare_parameters(self, parameter_table())
        self.realtime = declare_realtime(self, priority=45)   # applied by run_node / the composed graph
        self.mode = p['mode']
        self.rate_hz = float(p['servo_rate_hz'])
        if p['filter_cutoff_hz'] >= self.rate_hz / 2.0:
            raise ParameterRangeError(self.get_name(), 'filter_cutoff_hz', p['filter_cutoff_hz'],
                                      f'< servo_rate_hz / 2 = {self.rate_hz / 2.0}')
        self.servos = (_calibration(self.get_name(), p, 'left'), _calibration(self.get_name(), p, 'right'))
        self.cpg = StarCpg(
            self.rate_hz, p['nominal_frequency'], 0.0, law=p['law'], smoothing=p['smoothing'],
            cutoff_hz=p['filter_cutoff_hz'], a_max=p['a_max'], a_rate_max=p['a_rate_max'],
            offset_rate_max=p['offset_rate_max_deg_s'] * DEG,
            amplitude_rate_max=p['amplitude_rate_max_deg_s'] * DEG,
            frequency_rate_max=p['frequency_rate_max'])
        self.add_post_set_parameters_callback(self._on_params)

        self.armed = False
        self.stale = True                 # no valid modulation yet
        self.sequence = 0
        self.bad_messages = 0
        self.modulations_received = 0
        self.stale_count = 0
        self.servo_limited_count = 0
        self._modulation: Modulation | None = None
        self._source_stamp = ns_to_stamp(0)
        self._last_rx_ns: int | None = None
        self._last_step_ns: int | None = None
        self._h = 1.0 / self.rate_hz
        self._clock_ns = clock_ns(self.get_clock())   # the node clock, read once per message
        self._limited_log = LogThrottle(1.0)   # a line per second at most (airpulse_ros.throttle)
        self._bad_log = LogThrottle(1.0)

        # the two outputs are pre-built (check_fields off: every value set is a finite float or a
        # bounded int) and refilled per step; publish() serialises at once, so reuse is safe
        self._cmd = ServoCommand(check_fields=False)
        self._cmd.header.frame_id = 'base_link'
        self._state = CpgState(check_fields=False)
        self._state.header.frame_id = 'base_link'
        self.servo_pub = self.create_publisher(ServoCommand, 'servo/command', COMMAND_QOS)
        self.state_pub = self.create_publisher(CpgState, 'cpg/state', COMMAND_QOS)
        self.foreign_messages = 0
        self.controller_gate = PublisherGate(self, 'control/modulation', p['controller_node'])
        create_identified_subscription(self, Modulation, 'control/modulation', self._on_modulation,
                                       COMMAND_QOS)
        timer_hz = self.rate_hz if self.mode == 'timer' else min(self.rate_hz, 200.0)
        self.timer = self.create_timer(1.0 / timer_hz, timer_callback(self._on_timer))
        self.get_logger().info(
            f'mode {self.mode} at {self.rate_hz:g} Hz, {p["law"]} law, smoothing {self.cpg.left.smoothing} '
            f'(f_c {p["filter_cutoff_hz"]:g} Hz), |A| <= {p["a_max"]:g}, timeout '
            f'{p["modulation_timeout"]:g} s; parked until an armed modulation arrives')

    # -- parameters ---------------------------------------------------------------------------------
    def _on_params(self, changes) -> None:
        for c in changes:
            if c.name in self.p:
                self.p[c.name] = c.value
        if self.stale and self.armed:
            self._apply_nominal()

    # -- input --------------------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self._clock_ns()

    def _valid(self, m: Modulation) -> str | None:
        if m.armed and m.frequency > 0.0 and 0.0 <= m.amplitude <= math.pi / 2.0 and math.isfinite(
                m.delta_left + m.delta_right + m.a_left + m.a_right + m.frequency):
            return None   # the common case at once: a sum is finite only if every term is
        values = {'delta_left': m.delta_left, 'delta_right': m.delta_right, 'a_left': m.a_left,
                  'a_right': m.a_right, 'amplitude': m.amplitude, 'frequency': m.frequency}
        for name, v in values.items():
            if not math.isfinite(v):
                return f'{name} = {v!r} is not finite'
        if m.armed:
            if not m.frequency > 0.0:
                return f'frequency = {m.frequency!r} Hz must be > 0'
            if not 0.0 <= m.amplitude <= math.pi / 2.0:
                return f'amplitude = {m.amplitude!r} rad outside [0, pi/2]'
        return None

    def _on_modulation(self, msg: Modulation, gid: bytes | None = None) -> None:
        trusted, who = self.controller_gate.check(gid)
        if not trusted:
            self.foreign_messages += 1
            if self.controller_gate.first_report(who):
                self.get_logger().error(f'control/modulation from {who} ignored: not the graph\'s '
                                        f'{self.p["controller_node"]}')
            return
        problem = self._valid(msg)
        if problem is not None:
            self.bad_messages += 1
            if self._bad_log.due():
                self.get_logger().warning(
                    f'control/modulation skipped ({self.bad_messages} so far): {problem}')
            return
        # never before the sample it reflects (under use_sim_time the /clock may trail the stream)
        now = max(self._now_ns(), stamp_to_ns(msg.source_stamp))
        self.modulations_received += 1
        self._last_rx_ns = now
        self._modulation = msg
        self._source_stamp = msg.source_stamp
        if self.stale:
            self.stale = False
            if self.modulations_received > 1 or self.stale_count:
                self.get_logger().warning('modulation fresh again: following control/modulation')
        self._set_armed(bool(msg.armed))
        if self.armed:
            self.cpg.set(delta_left=msg.delta_left, delta_right=msg.delta_right, a_left=msg.a_left,
                         a_right=msg.a_right, amplitude_rad=msg.amplitude, frequency_hz=msg.frequency)
        if self.mode == 'slaved':
            # one servo step per modulation (the board's single loop); the rhythm advances by the
            # clock, not by the message count
            self._step(now, self._measured_dt(now))

    def _set_armed(self, armed: bool) -> None:
        if armed and not self.armed:
            self.cpg.reset(frequency_hz=self._nominal_frequency())
            self.get_logger().info('armed: flapping (amplitude ramps up from zero)')
        elif not armed and self.armed:
            self.get_logger().info('disarmed: wings parked')
        self.armed = armed
        if not armed:
            self.cpg.reset(frequency_hz=self._nominal_frequency())

    def _nominal_frequency(self) -> float:
        return float(self.p['nominal_frequency'])

    def _apply_nominal(self) -> None:
        d = self.p['nominal_delta_deg'] * DEG
        a = float(self.p['nominal_a'])
        self.cpg.set(delta_left=d, delta_right=d, a_left=a, a_right=a,
                     amplitude_rad=self.p['nominal_amplitude_deg'] * DEG,
                     frequency_hz=self._nominal_frequency())

    # -- timing -------------------------------------------------------------------------------------
    def _measured_dt(self, now: int) -> float:
        if self._last_step_ns is None:
            return self._h
        dt = (now - self._last_step_ns) * 1e-9
        if not math.isfinite(dt) or dt <= 0.0:
            return 0.0        # two steps at one clock reading (or the clock went back): no rhythm time
        return min(dt, max(4.0 * self._h, 0.02))

    def _on_timer(self) -> None:
        now = self._now_ns()
        timeout_ns = int(self.p['modulation_timeout'] * 1e9)
        if not self.stale and self._last_rx_ns is not None and now - self._last_rx_ns > timeout_ns:
            self.stale = True
            self.stale_count += 1
            self._source_stamp = ns_to_stamp(0)
            self.get_logger().error(
                f'modulation stale (none for {(now - self._last_rx_ns) * 1e-9:.3f} s > '
                f'{self.p["modulation_timeout"]:g} s): nominal rhythm, zero modulation'
                + (' (still armed)' if self.armed else ' (parked)'))
            if self.armed:
                self._apply_nominal()
        if self.mode == 'timer':
            self._step(now, self._measured_dt(now))
        elif self._last_step_ns is None:
            self._last_step_ns = now    # the stream may be starting: 2.5 periods' grace first
        elif now - self._last_step_ns > 2.5 * self._h * 1e9:
            # no modulation for 2.5 periods (stale, slow or disarmed): keep the rhythm (or the parked
            # wings) going
            self._step(now, self._measured_dt(now))

    # -- output -------------------------------------------------------------------------------------
    def _step(self, now: int, dt: float) -> None:
        self._last_step_ns = now
        if self.armed:
            # dt 0: a second step at one clock reading (a modulation at the arming, sim time standing
            # still): the wings hold their angles, the rhythm does not advance
            y = self.cpg.step(dt) if dt > 0.0 else (self.cpg.left.stroke, self.cpg.right.stroke)
        else:
            park = self.p['park_angle_deg'] * DEG
            y = (park, park)
        left_servo, right_servo = self.servos
        angle_l, pulse_l, limited_l = left_servo.command(y[0])
        angle_r, pulse_r, limited_r = right_servo.command(y[1])
        if limited_l or limited_r:
            self.servo_limited_count += 1
            if self._limited_log.due():
                self.get_logger().warning(f'stroke angle beyond the servo limits, clamped '
                                          f'({self.servo_limited_count} steps so far)')
        sec, nanosec = divmod(max(now, 0), 1_000_000_000)
        cmd = self._cmd
        stamp = cmd.header.stamp
        stamp.sec, stamp.nanosec = sec, nanosec
        cmd.source_stamp = self._source_stamp
        cmd.sequence = self.sequence
        self.sequence = (self.sequence + 1) % _U32
        angle = cmd.angle
        angle[0], angle[1] = angle_l, angle_r
        pulse_us = cmd.pulse_us
        pulse_us[0], pulse_us[1] = pulse_l, pulse_r
        cmd.armed = self.armed

        left, right = self.cpg.left.state, self.cpg.right.state
        s = self._state
        stamp = s.header.stamp
        stamp.sec, stamp.nanosec = sec, nanosec
        s.phase_left, s.phase_right = left.phase, right.phase
        s.phase_rate_left, s.phase_rate_right = left.phase_rate, right.phase_rate
        s.stroke_left, s.stroke_right = float(y[0]), float(y[1])
        s.a_left, s.a_right = left.a, right.a
        s.delta_left, s.delta_right = left.delta, right.delta
        s.amplitude, s.frequency = left.amplitude, left.frequency
        s.a_clamped = self.cpg.a_clamped
        s.modulation_stale = self.stale
        s.armed = self.armed
        # the state first: it is the estimator's phase source for the next IMU sample, which the
        # board (in lockstep) only samples after this command (a deterministic order, sim time)
        self.state_pub.publish(s)
        self.servo_pub.publish(cmd)

    @property
    def last_source_stamp_ns(self) -> int:
        return stamp_to_ns(self._source_stamp)


def main(args=None):
    return run_node(StarCpgNode, args)


if __name__ == '__main__':
    sys.exit(main())
