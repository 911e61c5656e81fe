"""Arming, disarming, failsafe and estimate freshness of the attitude controller (ROS-free core).

The ``attitude_controller`` node only translates: it hands every ``attitude`` message, timer
tick, ``arm`` request and ``board/link`` change to a :class:`Supervisor` with the node-clock time
and publishes what comes back. Times are integers in nanoseconds of the node clock (ROS time;
simulated time under ``use_sim_time``), so the same decisions hold on a clock that pauses or
jumps, and the tests drive them with plain numbers.

Freshness (docs/architecture.md, "Time"): an estimate is fresh when it came from the graph's own
estimator and its stamp is plausible against the node clock at receipt:

- a stamp ahead of the clock by more than ``future_tolerance`` is rejected and counted (it cannot
  be an IMU sample yet; kept, the max of the stamps would vouch for the estimator for as long as
  the stamp is ahead);
- a stamp behind the clock by more than ``timeout`` is stale: rejected, counted, failsafe;
- a stamp not after the last accepted one is out of order: rejected, counted, nothing published;
- a non-finite feedback trips the failsafe.

Staleness is then judged on the RECEIPT time of the last fresh estimate: :meth:`Supervisor.tick`
trips the failsafe when none was received for ``timeout`` of node-clock time. A clock that jumps
back by more than ``future_tolerance`` behind the last receipt ends freshness too.

Failsafe (paper Results "Demonstration of undulatory free flight", the loop needs its feedback):
neutral modulation (zero modulation at the nominal rhythm, the armed flag unchanged), integrators
frozen, derivative restarted, no integration over the gap. It clears on the next fresh finite
estimate.

Arming needs ``arm_fresh_estimates`` consecutive fresh estimates and no failsafe; a disarm is
always accepted (naming who asked when the node knows).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from airpulse_controller.allocation import WingCommand
from airpulse_controller.control_law import AttitudeControlLaw
from airpulse_controller.pid import PidOutput
from airpulse_controller.references import Reference

NO_ESTIMATE = 'no estimate'
STALE = 'stale'
NON_FINITE = 'non-finite'
FUTURE_STAMP = 'future stamp'
CLOCK_JUMP = 'clock jumped back'


@dataclass(frozen=True)
class FreshnessConfig:
    """Thresholds of the freshness rules (nanoseconds; count)."""

    timeout_ns: int
    future_tolerance_ns: int
    arm_fresh_estimates: int = 1

    def __post_init__(self):
        if self.timeout_ns <= 0 or self.future_tolerance_ns < 0 or self.arm_fresh_estimates < 1:
            raise ValueError(f'freshness config {self!r}: need timeout > 0, tolerance >= 0, count >= 1')

    @classmethod
    def from_seconds(cls, timeout: float, future_tolerance: float, arm_fresh_estimates: int = 1
                     ) -> FreshnessConfig:
        return cls(int(round(timeout * 1e9)), int(round(future_tolerance * 1e9)), int(arm_fresh_estimates))


@dataclass(frozen=True)
class Output:
    """One control/modulation (and control/status) to publish."""

    stamp_ns: int
    command: WingCommand
    armed: bool
    reference: Reference | None = None
    pitch: PidOutput | None = None
    yaw: PidOutput | None = None


@dataclass(frozen=True)
class Event:
    """A line for the node's log: ``level`` is debug/info/warning/error; ``throttle`` asks the
    node to rate-limit lines of the same ``key``."""

    level: str
    text: str
    throttle: bool = False
    key: str = ''


class Supervisor:
    """The controller's state machine; see the module docstring.

    ``reference(t, yaw_origin)`` gives the reference ``t`` seconds after arming (the heading
    origin is the yaw at the first estimate after arming).
    """

    def __init__(self, law: AttitudeControlLaw, freshness: FreshnessConfig,
                 reference: Callable[[float, float], Reference], auto_arm: bool = False,
                 disarm_on_link_loss: bool = True):
        self.law = law
        self.freshness = freshness
        self.reference = reference
        self.auto_arm = auto_arm
        self.disarm_on_link_loss = disarm_on_link_loss
        self.armed = False
        self.failsafe_reason = NO_ESTIMATE
        self.events: list[Event] = []
        # counters (reported in control/status and the log)
        self.estimates_received = 0
        self.estimates_rejected = 0       # implausible stamps: future, stale, out of order
        self.foreign_estimates = 0        # not from the graph's own estimator: ignored
        self.failsafe_count = 0
        self.consecutive_fresh = 0
        self.last_feedback = (0.0, 0.0)
        self.link_connected: bool | None = None
        self._auto_arm_used = False
        self._start_pending = False
        self._t0_ns = 0
        self._yaw_origin = 0.0
        self._prev_stamp_ns: int | None = None     # for the PID's dt (None: no integration)
        self._last_stamp_ns: int | None = None     # last accepted stamp
        self._last_rx_ns: int | None = None        # node-clock receipt time of the last fresh estimate

    # -- log -----------------------------------------------------------------------------------
    def _say(self, level: str, text: str, throttle: bool = False, key: str = '') -> None:
        self.events.append(Event(level, text, throttle, key or text))

    def drain_events(self) -> list[Event]:
        events, self.events = self.events, []
        return events

    # -- failsafe ------------------------------------------------------------------------------
    def _neutral(self, stamp_ns: int) -> Output:
        return Output(stamp_ns, self.law.allocator.neutral(), self.armed)

    def _enter_failsafe(self, reason: str) -> None:
        if not self.failsafe_reason:
            self.failsafe_count += 1
            self._say('error', f'FAILSAFE ({reason}): neutral modulation, integrators frozen'
                      + (' (still armed)' if self.armed else ''))
        elif reason != self.failsafe_reason:
            self._say('error', f'FAILSAFE reason now {reason}', throttle=True, key='failsafe reason')
        self.failsafe_reason = reason
        self.consecutive_fresh = 0
        self._prev_stamp_ns = None     # no integration across the gap
        self.law.reset_derivative()

    def _leave_failsafe(self) -> None:
        if self.failsafe_reason:
            self._say('warning', f'failsafe cleared ({self.failsafe_reason} -> fresh estimate)')
            self.failsafe_reason = ''

    def _reject(self, what: str, detail: str) -> None:
        self.estimates_rejected += 1
        self._say('warning', f'attitude rejected ({self.estimates_rejected} so far): {what}: {detail}',
                  throttle=True, key='rejected ' + what)

    # -- inputs --------------------------------------------------------------------------------
    def tick(self, now_ns: int) -> Output | None:
        """The timer: a dead estimator (nothing fresh received for ``timeout``) trips the failsafe."""
        if self._last_rx_ns is None:
            if self.failsafe_reason not in (NO_ESTIMATE, CLOCK_JUMP):
                self._enter_failsafe(NO_ESTIMATE)
            return self._neutral(now_ns)
        age = now_ns - self._last_rx_ns
        if age < -self.freshness.future_tolerance_ns:
            self._enter_failsafe(CLOCK_JUMP)
            self._last_rx_ns = None
            self._last_stamp_ns = None
            return self._neutral(now_ns)
        if age > self.freshness.timeout_ns:
            self._enter_failsafe(STALE)
            return self._neutral(now_ns)
        return None

    def on_estimate(self, stamp_ns: int, now_ns: int, pitch: float, yaw: float,
                    trusted: bool = True, source: str = '') -> Output | None:
        """One ``attitude`` message received at ``now_ns``; None: nothing to publish (ignored)."""
        self.estimates_received += 1
        if not trusted:
            self.foreign_estimates += 1
            self._say('error', f'attitude from {source or "an unknown publisher"} ignored (not the graph\'s '
                      f'estimator; {self.foreign_estimates} so far)', throttle=True, key='foreign')
            return None
        f = self.freshness
        if stamp_ns - now_ns > f.future_tolerance_ns:
            self._reject('future stamp', f'{(stamp_ns - now_ns) * 1e-9:.3f} s ahead of the clock')
            self._enter_failsafe(FUTURE_STAMP)
            return self._neutral(now_ns)
        if now_ns - stamp_ns > f.timeout_ns:
            self._reject('stale', f'{(now_ns - stamp_ns) * 1e-9:.3f} s old')
            self._enter_failsafe(STALE)
            return self._neutral(stamp_ns)
        if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
            self._reject('out of order', f'stamp {(self._last_stamp_ns - stamp_ns) * 1e-9:.3f} s before '
                         'the last accepted one')
            return None
        if not (math.isfinite(pitch) and math.isfinite(yaw)):
            self._enter_failsafe(NON_FINITE)
            return self._neutral(stamp_ns)
        self.last_feedback = (pitch, yaw)
        self._last_stamp_ns = stamp_ns
        self._last_rx_ns = now_ns
        self.consecutive_fresh += 1
        self._leave_failsafe()

        if not self.armed and self.auto_arm and not self._auto_arm_used \
                and self.consecutive_fresh >= f.arm_fresh_estimates:
            self._auto_arm_used = True
            self.arm(now_ns)
        if not self.armed:
            self._prev_stamp_ns = stamp_ns
            return self._neutral(stamp_ns)
        if self._start_pending:
            self._start_pending = False
            self._t0_ns = stamp_ns
            self._yaw_origin = yaw
            self._prev_stamp_ns = None
        dt = 0.0 if self._prev_stamp_ns is None else (stamp_ns - self._prev_stamp_ns) * 1e-9
        self._prev_stamp_ns = stamp_ns
        ref = self.reference((stamp_ns - self._t0_ns) * 1e-9, self._yaw_origin)
        step = self.law.step(ref.pitch, pitch, ref.yaw, yaw, dt, track_yaw=ref.track_yaw)
        return Output(stamp_ns, step.command, True, ref, step.pitch, step.yaw)

    def arm(self, now_ns: int) -> tuple[bool, str]:
        """Arm request: integrators reset, profile time restarts at the next estimate."""
        if self.failsafe_reason:
            return False, f'cannot arm: failsafe active ({self.failsafe_reason})'
        need = self.freshness.arm_fresh_estimates
        if self.consecutive_fresh < need:
            return False, (f'cannot arm: {self.consecutive_fresh} of {need} consecutive fresh estimates '
                           'from the estimator')
        if not self.armed:
            self.armed = True
            self._start_pending = True
            self.law.reset()
            self._say('info', 'armed')
        return True, 'armed'

    def disarm(self, now_ns: int, who: str = '') -> tuple[bool, str, Output | None]:
        """Disarm request (always accepted): neutral modulation with armed = false."""
        if not self.armed:
            return True, 'disarmed', None
        self.armed = False
        self._start_pending = False
        self.law.reset()
        message = 'disarmed' + (f' by {who}' if who else '')
        self._say('warning' if who else 'info', message)
        stamp = self._last_stamp_ns if self._last_stamp_ns is not None else now_ns
        return True, message, self._neutral(stamp)

    def on_link(self, now_ns: int, connected: bool, port: str = '', heartbeat_age: float = math.inf
                ) -> Output | None:
        """``board/link``: a lost board (no heartbeat) disarms when ``disarm_on_link_loss``."""
        was = self.link_connected
        self.link_connected = bool(connected)
        if not (was and not connected):
            return None
        lose = self.disarm_on_link_loss and self.armed
        self._say('error', f'board link lost ({port}, heartbeat age {heartbeat_age:.2f} s)'
                  + ('; disarming' if lose else ''))
        if self.disarm_on_link_loss:
            return self.disarm(now_ns)[2]
        return None
