"""``attitude_controller``: the paper's PID pitch and yaw loops as a ROS 2 node.

Thin layer over the ROS-free core (:mod:`airpulse_controller.pid`,
:mod:`airpulse_controller.allocation`, :mod:`airpulse_controller.references`):
paper Results "Demonstration of undulatory free flight with attitude
tracking" (Eqs. pid_virtual_modulation and pid_control_allocation) and
appendix "State estimation and PID tuning".

Topics
- in  ``attitude`` (airpulse_msgs/AttitudeEstimate, COMMAND_QOS): pitch feedback
  ``pitch_slow`` (the RLS slow pitch, as the paper) or ``pitch``; yaw feedback
  the heading of the Madgwick attitude, its twist about the world vertical
  (``airpulse_estimator.heading``: defined near -90 deg pitch, where the Euler
  ``yaw`` jumps).
- in  ``attitude/setpoint`` (airpulse_msgs/AttitudeSetpoint): used when
  ``reference`` = "topic"; non-finite refused, pitch clamped to +-90 deg.
- out ``control/modulation`` (airpulse_msgs/Modulation, COMMAND_QOS): one per
  attitude estimate, computed in its callback; header.stamp and source_stamp
  are the estimate's header.stamp (the IMU sample's stamp).
- out ``control/status`` (airpulse_msgs/ControllerStatus, COMMAND_QOS): one per
  estimate (errors, integrators, saturation, failsafe).
- in  ``control/arm`` (airpulse_msgs/ArmRequest, COMMAND_QOS): arm = true arms
  (integrators reset, profile time restarts at the next estimate, heading
  origin = yaw then), only from the graph's ``director_node`` (flight_director;
  publisher identity) and not in failsafe; from anyone else it is refused,
  counted and reported once by name. arm = false disarms, from anyone (the
  safe side), naming a sender other than the director.
- out ``control/arm_reply`` (airpulse_msgs/ArmReply, COMMAND_QOS): one answer per
  request (its request_id, success, armed, message).
- service ``arm`` (std_srvs/SetBool): false disarms: neutral modulation with
  armed = false. true is refused and reported (rclpy gives a service no caller
  identity: docs/architecture.md, "Who may arm"); ``auto_arm`` arms at the
  first fresh estimates without any request.

Supervision (arming, disarming, failsafe, freshness) is the ROS-free
:class:`airpulse_controller.supervisor.Supervisor`; this node hands it every
input with the node-clock time (ROS time; sim time when ``use_sim_time`` is
set) and publishes what it returns. ``attitude`` is taken only from the graph's
own ``estimator`` (publisher identity, :mod:`airpulse_ros.identity`); a stamp
more than ``stamp_future_tolerance`` ahead of the clock or ``estimate_timeout``
behind it is rejected and counted; staleness runs on the receipt time of the
last fresh estimate; arming needs ``arm_fresh_estimates`` consecutive fresh
estimates. A disarm is always accepted; the log names the sender (``control/arm``) or the other
clients of the ``arm`` service when someone else than the flight director may have asked.

Units: the paper's gains act on degree errors; the same numbers act here on
radians with the identical loop gain (the loop is linear). The STAR parameter
is ``A = g * star_a_per_deg * nu_deg`` (default 0.02 per degree; see
:mod:`airpulse_controller.allocation`).
"""

from __future__ import annotations

import math
import sys
import time

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from std_srvs.srv import SetBool

from airpulse_controller.allocation import (
    AllocationConfig,
    Bounds,
    Channel,
    ChannelSigns,
    Nominal,
)
from airpulse_controller.arm_service import arm_service_clients
from airpulse_controller.control_law import AttitudeControlLaw
from airpulse_controller.pid import PidGains
from airpulse_controller.references import (
    DEFAULT_STEP_PITCH_DEG,
    DEFAULT_STEP_TIMES,
    PROFILES,
    FixedReference,
    Reference,
    RelativeYaw,
    TopicReference,
    make_profile,
)
from airpulse_controller.supervisor import FreshnessConfig, Output, Supervisor
from airpulse_estimator.heading import heading_from_euler
from airpulse_msgs.msg import (
    ArmReply,
    ArmRequest,
    AttitudeEstimate,
    AttitudeSetpoint,
    ControllerStatus,
    LinkStatus,
    Modulation,
)
from airpulse_ros import COMMAND_QOS, STATE_QOS, run_node, stamp_to_ns
from airpulse_ros.identity import PublisherGate, create_identified_subscription
from airpulse_ros.params import Param, ParameterRangeError, declare_parameters
from airpulse_ros.realtime import declare_realtime, timer_callback
from airpulse_ros.stamps import clock_ns

DEG = math.pi / 180.0

# Paper appendix "State estimation and PID tuning": (Kp, Ki, Kd) per channel.
PAPER_GAINS = {
    'offset': {'pitch': (0.6, 0.45, 0.05), 'yaw': (0.15, 0.0, 0.0)},
    'star': {'pitch': (0.6, 0.7, 0.07), 'yaw': (0.17, 0.0, 0.0)},
}

GAIN_NAMES = tuple(f'{axis}_{k}' for axis in ('pitch', 'yaw') for k in ('kp', 'ki', 'kd'))
ALLOCATION_NAMES = ('delta_s_max_deg', 'delta_d_max_deg', 'a_s_max', 'a_d_max', 'delta_wing_max_deg',
                    'a_wing_max', 'star_a_per_deg', 'delta0_deg', 'a0', 'amplitude_deg', 'frequency')
REFERENCE_NAMES = (
    'reference', 'pitch_setpoint_deg', 'yaw_setpoint_deg', 'track_yaw', 'profile', 'profile_track_yaw',
    'step_times', 'step_pitch_deg', 'square_low_deg', 'square_high_deg', 'square_period', 'square_start',
    'ramp_start', 'ramp_duration', 'ramp_from_deg', 'ramp_to_deg', 'climb_cruise_pitch_deg',
    'climb_pitch_deg', 'climb_start', 'climb_ramp', 'climb_hold', 'turn_pitch_deg', 'turn_start',
    'turn_rate_deg_s', 'turn_duration')


def _float_list(name: str, low: float, high: float):
    def check(value):
        try:
            values = [float(v) for v in value]
        except (TypeError, ValueError):
            return f'a list of numbers in [{low}, {high}]'
        if not values or any(not (math.isfinite(v) and low <= v <= high) for v in values):
            return f'a non-empty list of numbers in [{low}, {high}]'
        return None
    return check


def _ascending_from_zero(value):
    problem = _float_list('step_times', 0.0, 3600.0)(value)
    if problem is not None:
        return problem
    v = [float(x) for x in value]
    if v[0] != 0.0 or any(b <= a for a, b in zip(v, v[1:], strict=False)):
        return 'a list of times [s] starting at 0.0 and strictly increasing'
    return None


def combination_problem(p: dict) -> tuple[str, object, str] | None:
    """(parameter, value, allowed) if parameters contradict each other, else None."""
    if len(p['step_pitch_deg']) != len(p['step_times']):
        return ('step_pitch_deg', list(p['step_pitch_deg']),
                f'{len(p["step_times"])} levels, one per step_times entry')
    return None


def _integral_limit(p: dict) -> float:
    """The pitch integral-term bound [rad] of ``pitch_integral_limit_deg`` (0: unlimited)."""
    v = float(p['pitch_integral_limit_deg'])
    return math.radians(v) if v > 0.0 else math.inf


def _sign_param(name: str, default: int, what: str) -> Param:
    return Param(name, default, f'sign g of {what} (+1/-1, paper Eq. pid_control_allocation)',
                 choices=(1, -1), read_only=True)


def parameter_table(channel: str) -> list[Param]:
    """Every parameter but ``channel``; the gain defaults are the paper's for ``channel``."""
    g = PAPER_GAINS[channel]
    gains = []
    for axis in ('pitch', 'yaw'):
        for k, v, hi in zip(('kp', 'ki', 'kd'), g[axis], (5.0, 5.0, 1.0), strict=True):
            gains.append(Param(f'{axis}_{k}', float(v),
                               f'{axis} PID {k} (paper gain on degree errors = same gain on radians)',
                               low=0.0, high=hi))
    return gains + [
        Param('derivative_cutoff_hz', 2.0, 'low-pass cutoff of the measured rate in the D term [Hz]',
              low=0.1, high=50.0),
        Param('pitch_integral_limit_deg', 0.0, '|pitch integral term| bound [deg of nu] (0: only the '
              'allocation bounds; the real trial\'s board, in stroke offset: 0.84, docs/twin.md)',
              low=0.0, high=30.0),
        Param('pitch_feedback', 'pitch_slow', 'pitch feedback field of AttitudeEstimate',
              choices=('pitch_slow', 'pitch'), read_only=True),
        # bounds u_min/u_max (symmetric) and per-wing limits
        Param('delta_s_max_deg', 15.0, '|delta_s| bound [deg] (board saturation in the paper flight)',
              low=0.0, high=30.0),
        Param('delta_d_max_deg', 15.0, '|delta_d| bound [deg]', low=0.0, high=30.0),
        Param('a_s_max', 0.3, '|A_s| bound [-]', low=0.0, high=0.45),
        Param('a_d_max', 0.3, '|A_d| bound [-]', low=0.0, high=0.45),
        Param('delta_wing_max_deg', 20.0, 'per-wing |delta_L,R| limit [deg] (pitch has priority)',
              low=0.0, high=40.0),
        Param('a_wing_max', 0.3, 'per-wing |A_L,R| limit [-] (admissible |A| < 0.5)', low=0.0, high=0.45),
        Param('star_a_per_deg', 0.02, 'STAR scale: A per degree of virtual command nu', low=0.001, high=0.1),
        _sign_param('pitch_sign_offset', 1, 'pitch on delta_s (offset up = nose-down)'),
        _sign_param('pitch_sign_star', -1, 'pitch on A_s (A_s > 0 = nose-up)'),
        _sign_param('yaw_sign_offset', -1, 'yaw on delta_d (inferred, check in sim)'),
        _sign_param('yaw_sign_star', 1, 'yaw on A_d (inferred, check in sim)'),
        # nominal rhythm
        Param('delta0_deg', 0.0, 'nominal stroke offset delta_0 [deg]', low=-20.0, high=20.0),
        Param('a0', 0.0, 'nominal STAR parameter A_0 [-]', low=-0.3, high=0.3),
        Param('amplitude_deg', 45.0, 'stroke amplitude zeta (half peak-to-peak) [deg]', low=0.0, high=80.0),
        Param('frequency', 3.25, 'nominal flapping frequency f [Hz]', low=0.5, high=8.0),
        # safety
        Param('estimate_timeout', 0.05, 'failsafe when the attitude estimate is older than this [s]',
              low=0.005, high=1.0, read_only=True),
        Param('stamp_future_tolerance', 0.05, 'an estimate stamped further ahead of the node clock is '
              'rejected and counted [s]', low=0.0, high=1.0, read_only=True),
        Param('arm_fresh_estimates', 10, 'arming needs this many consecutive fresh estimates from the '
              'estimator', low=1, high=1000, read_only=True),
        Param('estimator_node', 'estimator', 'the only node whose attitude is used (publisher identity)',
              read_only=True),
        Param('director_node', 'flight_director', 'the only node whose control/arm requests arm the '
              'controller (publisher identity)', read_only=True),
        Param('auto_arm', False, 'arm at the first fresh estimates (default: wait for the flight director\'s '
              'control/arm request)'),
        # reference
        Param('reference', 'profile', 'reference source', choices=('profile', 'topic', 'fixed')),
        Param('pitch_setpoint_deg', -34.0, 'fixed pitch setpoint [deg] (REP 103: nose-up < 0); also the '
              'topic fallback', low=-90.0, high=90.0),
        Param('yaw_setpoint_deg', 0.0, 'fixed yaw setpoint [deg] (absolute)', low=-180.0, high=180.0),
        Param('track_yaw', False, 'fixed setpoint: run the yaw loop'),
        Param('profile', 'step', 'built-in profile (time from arming)', choices=PROFILES),
        Param('profile_track_yaw', False, 'pitch profiles: hold the heading at arming with the yaw loop'),
        Param('step_times', [float(v) for v in DEFAULT_STEP_TIMES],
              'step: times of the levels from arming [s], ascending, first 0',
              validate=_ascending_from_zero),
        Param('step_pitch_deg', [float(v) for v in DEFAULT_STEP_PITCH_DEG], 'step: pitch levels [deg]',
              validate=_float_list('step_pitch_deg', -90.0, 90.0)),
        Param('square_low_deg', -34.0, 'square: low level [deg]', low=-90.0, high=90.0),
        Param('square_high_deg', -6.0, 'square: high level [deg]', low=-90.0, high=90.0),
        Param('square_period', 8.0, 'square: period [s]', low=0.1, high=600.0),
        Param('square_start', 4.0, 'square: time of the first high level [s]', low=0.0, high=600.0),
        Param('ramp_start', 5.0, 'ramp: start [s]', low=0.0, high=600.0),
        Param('ramp_duration', 2.0, 'ramp: duration [s]', low=0.01, high=600.0),
        Param('ramp_from_deg', -34.0, 'ramp: initial pitch [deg]', low=-90.0, high=90.0),
        Param('ramp_to_deg', -6.0, 'ramp: final pitch [deg]', low=-90.0, high=90.0),
        Param('climb_cruise_pitch_deg', -15.0, 'climb: cruise pitch [deg]', low=-90.0, high=90.0),
        Param('climb_pitch_deg', -34.0, 'climb: climb pitch [deg] (more nose-up)', low=-90.0, high=90.0),
        Param('climb_start', 5.0, 'climb: start of the ramp in [s]', low=0.0, high=600.0),
        Param('climb_ramp', 1.0, 'climb: ramp time [s]', low=0.01, high=600.0),
        Param('climb_hold', 8.0, 'climb: hold time [s]', low=0.0, high=600.0),
        Param('turn_pitch_deg', -34.0, 'turn: pitch [deg]', low=-90.0, high=90.0),
        Param('turn_start', 3.0, 'turn: start [s]', low=0.0, high=600.0),
        Param('turn_rate_deg_s', 20.0, 'turn: heading rate [deg/s] (> 0 counter-clockwise)',
              low=-180.0, high=180.0),
        Param('turn_duration', 4.5, 'turn: duration [s]', low=0.0, high=600.0),
    ]


def build_allocation(p: dict, channel: str) -> AllocationConfig:
    """AllocationConfig from parameter values (raises ValueError if inconsistent)."""
    return AllocationConfig(
        channel=Channel.parse(channel),
        signs=ChannelSigns(p['pitch_sign_offset'], p['pitch_sign_star'], p['yaw_sign_offset'],
                           p['yaw_sign_star']),
        bounds=Bounds.symmetric(p['delta_s_max_deg'] * DEG, p['delta_d_max_deg'] * DEG, p['a_s_max'],
                                p['a_d_max'], p['delta_wing_max_deg'] * DEG, p['a_wing_max']),
        nominal=Nominal(p['delta0_deg'] * DEG, p['a0'], p['amplitude_deg'] * DEG, p['frequency']),
        star_a_per_deg=p['star_a_per_deg'])


def build_profile(p: dict):
    """The selected built-in profile from parameter values (raises ValueError)."""
    name = p['profile']
    ty = p['profile_track_yaw']
    if name == 'step':
        return make_profile('step', times=list(p['step_times']),
                            levels=[v * DEG for v in p['step_pitch_deg']], track_yaw=ty)
    if name == 'square':
        return make_profile('square', low=p['square_low_deg'] * DEG, high=p['square_high_deg'] * DEG,
                            period=p['square_period'], start=p['square_start'], track_yaw=ty)
    if name == 'ramp':
        return make_profile('ramp', start_level=p['ramp_from_deg'] * DEG, end_level=p['ramp_to_deg'] * DEG,
                            start=p['ramp_start'], duration=p['ramp_duration'], track_yaw=ty)
    if name == 'climb':
        return make_profile('climb', cruise=p['climb_cruise_pitch_deg'] * DEG,
                            climb=p['climb_pitch_deg'] * DEG, start=p['climb_start'],
                            ramp=p['climb_ramp'], hold=p['climb_hold'], track_yaw=ty)
    return make_profile('turn', pitch=p['turn_pitch_deg'] * DEG, start=p['turn_start'],
                        rate=p['turn_rate_deg_s'] * DEG, duration=p['turn_duration'])


def _gains(p: dict, axis: str) -> PidGains:
    return PidGains(p[f'{axis}_kp'], p[f'{axis}_ki'], p[f'{axis}_kd'])


class AttitudeControllerNode(Node):
    """Node ``attitude_controller`` (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('attitude_controller', **kwargs)
        self.channel = declare_parameters(self, [Param(
            'channel', 'offset', 'modulation channel of this flight: offset (delta_s, delta_d) or star '
            '(A_s, A_d); sets the default gains', choices=('offset', 'star'), read_only=True)])['channel']
        self.p = declare_parameters(self, parameter_table(self.channel))
        problem = combination_problem(self.p)
        if problem is not None:
            raise ParameterRangeError(self.get_name(), *problem)
        allocation = build_allocation(self.p, self.channel)
        self._profile = build_profile(self.p)
        self.disarm_on_link_loss = declare_parameters(self, [Param(
            'disarm_on_link_loss', True, 'disarm when board/link reports the board lost (no heartbeat)',
            read_only=True)])['disarm_on_link_loss']
        self.add_on_set_parameters_callback(self._check_combination)
        self.add_post_set_parameters_callback(self._apply)

        self.law = AttitudeControlLaw(_gains(self.p, 'pitch'), _gains(self.p, 'yaw'), allocation,
                                      derivative_cutoff_hz=self.p['derivative_cutoff_hz'],
                                      pitch_integral_limit=_integral_limit(self.p))
        self.topic_reference = TopicReference(self._fixed().at(0.0))
        freshness = FreshnessConfig.from_seconds(
            self.p['estimate_timeout'], self.p['stamp_future_tolerance'], self.p['arm_fresh_estimates'])
        self.supervisor = Supervisor(
            self.law, freshness,
            self.reference_at, auto_arm=self.p['auto_arm'], disarm_on_link_loss=self.disarm_on_link_loss)
        self._last_ref: Reference | None = None
        self._logged: dict[str, float] = {}
        self._clock_ns = clock_ns(self.get_clock())   # the node clock, read once per message
        self._mod = Modulation(check_fields=False)
        self._mod.header.frame_id = 'base_link'
        self._status = ControllerStatus(check_fields=False)
        self._status.header.frame_id = 'base_link'

        self.mod_pub = self.create_publisher(Modulation, 'control/modulation', COMMAND_QOS)
        self.status_pub = self.create_publisher(ControllerStatus, 'control/status', COMMAND_QOS)
        self.estimator_gate = PublisherGate(self, 'attitude', self.p['estimator_node'])
        create_identified_subscription(self, AttitudeEstimate, 'attitude', self._on_attitude, COMMAND_QOS)
        self.create_subscription(AttitudeSetpoint, 'attitude/setpoint', self._on_setpoint, COMMAND_QOS)
        self.create_service(SetBool, 'arm', self._on_arm)
        self.arm_reply_pub = self.create_publisher(ArmReply, 'control/arm_reply', COMMAND_QOS)
        self.director_gate = PublisherGate(self, 'control/arm', self.p['director_node'])
        create_identified_subscription(self, ArmRequest, 'control/arm', self._on_arm_request, COMMAND_QOS)
        self.refused_arm_requests = 0   # arm requests from anyone else than the director
        self._refusals_reported: set[str] = set()
        self.realtime = declare_realtime(self, priority=44)   # applied by run_node / the composed graph
        self.link_gate = PublisherGate(self, 'board/link', 'board_bridge')
        create_identified_subscription(self, LinkStatus, 'board/link', self._on_link, STATE_QOS)
        self.create_timer(min(self.p['estimate_timeout'] / 2.0, 0.05), timer_callback(self._on_timer))
        self.get_logger().info(
            f'channel {self.channel}: pitch Kp/Ki/Kd {self.p["pitch_kp"]}/{self.p["pitch_ki"]}/'
            f'{self.p["pitch_kd"]} on {self.p["pitch_feedback"]}, yaw Kp {self.p["yaw_kp"]}; '
            f'reference {self.p["reference"]}' + (f' ({self.p["profile"]})'
                                                  if self.p['reference'] == 'profile' else '')
            + f'; disarmed{" (auto_arm)" if self.p["auto_arm"] else ""}')

    # -- parameters ----------------------------------------------------------
    def _check_combination(self, changes) -> SetParametersResult:
        """Refuse a change that makes the profile or the allocation inconsistent."""
        candidate = dict(self.p)
        for c in changes:
            if c.name in candidate:
                candidate[c.name] = c.value
        problem = combination_problem(candidate)
        if problem is not None:
            name, value, allowed = problem
            return SetParametersResult(
                successful=False, reason=f'parameter {name!r} = {value!r} out of range; allowed: {allowed}')
        try:
            build_allocation(candidate, self.channel)
            build_profile(candidate)
            PidGains(candidate['pitch_kp'], candidate['pitch_ki'], candidate['pitch_kd'])
            PidGains(candidate['yaw_kp'], candidate['yaw_ki'], candidate['yaw_kd'])
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, changes) -> None:
        names = set()
        for c in changes:
            if c.name in self.p:
                self.p[c.name] = c.value
                names.add(c.name)
        if names & set(GAIN_NAMES):
            self.law.set_gains(_gains(self.p, 'pitch'), _gains(self.p, 'yaw'))
        if 'derivative_cutoff_hz' in names:
            self.law.pitch.derivative_cutoff_hz = self.law.yaw.derivative_cutoff_hz = \
                self.p['derivative_cutoff_hz']
        if 'pitch_integral_limit_deg' in names:
            self.law.pitch.integral_limit = _integral_limit(self.p)
        if names & set(ALLOCATION_NAMES):
            self.law.allocator.config = build_allocation(self.p, self.channel)
        if names & set(REFERENCE_NAMES):
            self._profile = build_profile(self.p)
            self.topic_reference.fallback = self._fixed().at(0.0)
        self.supervisor.auto_arm = bool(self.p['auto_arm'])
        if names:
            self.get_logger().info('parameters changed: ' + ', '.join(
                f'{n}={self.p[n]!r}' for n in sorted(names)))

    def _fixed(self) -> FixedReference:
        return FixedReference(self.p['pitch_setpoint_deg'] * DEG, self.p['yaw_setpoint_deg'] * DEG,
                              self.p['track_yaw'])

    def reference_at(self, t: float, yaw_origin: float = 0.0) -> Reference:
        src = self.p['reference']
        if src == 'topic':
            return self.topic_reference.at(t)
        if src == 'fixed':
            return self._fixed().at(t)
        return RelativeYaw(self._profile, yaw_origin).at(t)

    # -- supervision (airpulse_controller.supervisor) ------------------------
    @property
    def armed(self) -> bool:
        return self.supervisor.armed

    @property
    def link_connected(self) -> bool | None:
        return self.supervisor.link_connected

    @property
    def failsafe_reason(self) -> str:
        return self.supervisor.failsafe_reason

    def _now_ns(self) -> int:
        return self._clock_ns()

    def _log_events(self) -> None:
        # throttled per event key (rclpy throttles per call site, whatever the text and severity)
        if not self.supervisor.events:
            return   # the common case: nothing to say
        for e in self.supervisor.drain_events():
            if e.throttle:
                now = time.monotonic()
                if now - self._logged.get(e.key, -1e9) < 1.0:
                    continue
                self._logged[e.key] = now
            log = self.get_logger()   # one call site per severity (rclpy refuses a change at one site)
            if e.level == 'error':
                log.error(e.text)
            elif e.level == 'warning':
                log.warning(e.text)
            else:
                log.info(e.text)

    def _emit(self, out: Output | None) -> None:
        self._log_events()
        if out is not None:
            self._publish(out)

    def arm(self) -> tuple[bool, str]:
        ok, message = self.supervisor.arm(self._now_ns())
        self._log_events()
        return ok, message

    def disarm(self, who: str = '') -> tuple[bool, str]:
        ok, message, out = self.supervisor.disarm(self._now_ns(), who)
        self._emit(out)
        return ok, message

    def arm_clients(self) -> list[str]:
        """Nodes with a client of this node's ``arm`` service (a graph query)."""
        return arm_service_clients(self)

    def _on_link(self, msg: LinkStatus, gid: bytes | None = None) -> None:
        trusted, who = self.link_gate.check(gid)
        if not trusted:   # only the graph's bridge speaks for the board
            if self.link_gate.first_report(who):
                self.get_logger().error(f'board/link from {who} ignored: not the graph\'s board_bridge')
            return
        self._emit(self.supervisor.on_link(self._now_ns(), bool(msg.connected), msg.port, msg.heartbeat_age))

    def _refuse_arm(self, who: str) -> str:
        """An arm request not from the graph's director: refused, counted, reported once per sender."""
        self.refused_arm_requests += 1
        message = (f'arm refused: requested by {who}; the controller arms only on control/arm from the '
                   f'graph\'s {self.p["director_node"]} (docs/architecture.md, "Who may arm")')
        if who not in self._refusals_reported:
            self._refusals_reported.add(who)
            self.get_logger().error(message)
        return message

    def _on_arm_request(self, msg: ArmRequest, gid: bytes | None = None) -> None:
        trusted, who = self.director_gate.check(gid)
        if msg.arm:
            ok, message = self.arm() if trusted else (False, self._refuse_arm(f'{who} on control/arm'))
        else:
            ok, message = self.disarm('' if trusted else f'{who} (control/arm)')
        reply = ArmReply(request_id=msg.request_id, success=ok, armed=self.armed, message=message)
        reply.header.stamp = self.get_clock().now().to_msg()
        self.arm_reply_pub.publish(reply)

    def _on_arm(self, request, response):
        if request.data:
            clients = self.arm_clients()
            who = ('a client of the arm service (' + ', '.join(clients) + ')') if clients else \
                'a client of the arm service'
            response.success, response.message = False, self._refuse_arm(who)
        else:
            clients = [c for c in self.arm_clients() if not c.endswith('/flight_director')]
            who = ('a client of the arm service (other clients than the flight director: '
                   + ', '.join(clients) + ')') if clients else ''
            response.success, response.message = self.disarm(who)
        return response

    def _on_timer(self) -> None:
        self._emit(self.supervisor.tick(self._now_ns()))

    # -- estimates -----------------------------------------------------------
    def _on_setpoint(self, msg: AttitudeSetpoint) -> None:
        clamped = self.topic_reference.clamped
        try:
            self.topic_reference.update(msg.pitch, msg.yaw, msg.track_yaw)
        except ValueError as exc:
            self.get_logger().warning(f'attitude/setpoint ignored: {exc}', throttle_duration_sec=1.0)
        if self.topic_reference.clamped != clamped:
            self.get_logger().warning(f'attitude/setpoint pitch {msg.pitch!r} rad clamped to +-90 deg '
                                      f'({self.topic_reference.clamped} so far)', throttle_duration_sec=1.0)

    def _on_attitude(self, msg: AttitudeEstimate, gid: bytes | None = None) -> None:
        trusted, who = self.estimator_gate.check(gid)
        heading = heading_from_euler(float(msg.roll), float(msg.pitch), float(msg.yaw))
        self._emit(self.supervisor.on_estimate(
            stamp_to_ns(msg.header.stamp), self._now_ns(), float(getattr(msg, self.p['pitch_feedback'])),
            heading, trusted=trusted, source=who))

    # -- output --------------------------------------------------------------
    def _publish(self, out: Output) -> None:
        # the two outputs are pre-built (check_fields off: every value set is a float, bool, str or
        # bounded int of the law) and refilled per output, every field each time (as a new message
        # would be: 0.0 where this output has no value); publish() serialises at once
        cmd, ref, pitch, yaw = out.command, out.reference, out.pitch, out.yaw
        sv = self.supervisor
        sec, nanosec = divmod(max(out.stamp_ns, 0), 1_000_000_000)
        armed = bool(out.armed)
        channel = int(cmd.channel)
        m = self._mod
        st = m.header.stamp
        st.sec, st.nanosec = sec, nanosec
        st = m.source_stamp
        st.sec, st.nanosec = sec, nanosec
        m.channel = channel
        m.armed = armed
        m.delta_s, m.delta_d, m.a_s, m.a_d = cmd.delta_s, cmd.delta_d, cmd.a_s, cmd.a_d
        m.delta_left, m.delta_right = cmd.delta_left, cmd.delta_right
        m.a_left, m.a_right = cmd.a_left, cmd.a_right
        m.amplitude, m.frequency = cmd.amplitude, cmd.frequency
        self.mod_pub.publish(m)

        s = self._status
        st = s.header.stamp
        st.sec, st.nanosec = sec, nanosec
        s.armed = armed
        reason = sv.failsafe_reason
        s.failsafe = bool(reason)
        s.failsafe_reason = reason
        s.channel = channel
        s.pitch_feedback, s.yaw_feedback = sv.last_feedback
        if ref is not None:
            self._last_ref = ref
        ref = ref or self._last_ref
        if ref is not None:
            s.pitch_reference, s.yaw_reference = ref.pitch, ref.yaw
        else:
            s.pitch_reference = s.yaw_reference = 0.0
        s.pitch_integral = self.law.pitch.integral
        s.yaw_integral = self.law.yaw.integral
        if pitch is not None:
            s.pitch_error, s.pitch_virtual = pitch.error, pitch.nu
        else:
            s.pitch_error = s.pitch_virtual = 0.0
        if yaw is not None:
            s.yaw_error, s.yaw_virtual = yaw.error, yaw.nu
        else:
            s.yaw_error = s.yaw_virtual = 0.0
        s.pitch_command, s.pitch_saturated = cmd.pitch_command, bool(cmd.pitch_saturated)
        s.yaw_command, s.yaw_saturated = cmd.yaw_command, bool(cmd.yaw_saturated)
        s.estimates_received = sv.estimates_received
        s.failsafe_count = sv.failsafe_count
        self.status_pub.publish(s)

def main(args=None) -> int:
    return run_node(AttitudeControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
