"""star_cpg node: modulation step at the servo output, stale fallback, parking, bad input.

Real rclpy/DDS on isolated domains. The in-process tests spin the node and a probe node in one
executor; the probe publishes ``control/modulation`` at ~100 Hz (as the controller, one per
estimate) and records ``servo/command`` and ``cpg/state``. The stale-fallback log and the start-up
refusal start the node as its own process, as ``ros2 run`` would.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from airpulse_cpg.cpg_node import StarCpgNode
from airpulse_cpg.servo import LEFT_DEFAULT, RIGHT_DEFAULT
from airpulse_msgs.msg import CpgState, Modulation, ServoCommand
from airpulse_ros import COMMAND_QOS, ns_to_stamp, stamp_to_ns

ZETA = math.radians(45.0)
# The probe records every message: reliable as COMMAND_QOS, but a deep history. With COMMAND_QOS's
# depth 10 the probe's reader dropped the oldest samples whenever the (shared, single-threaded)
# executor fell more than 10 messages behind on a loaded machine.
RECORD_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
F = 3.25


# Tests that are not about the stale fallback give the node a modulation_timeout well above any stall
# of this (single) test process on a loaded machine: a stall > 0.2 s is a real timeout for the node
# and would send it to the nominal rhythm mid-test.
NO_STALE = {'modulation_timeout': 2.0}


class Rig:
    def __init__(self, ctx, **params):
        self.ctx = ctx
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.node = ctx.add_node(StarCpgNode(context=ctx.context, parameter_overrides=overrides))
        # the graph's controller by name: star_cpg follows no other node's modulation
        self.probe = ctx.create_node('attitude_controller')
        self.pub = self.probe.create_publisher(Modulation, 'control/modulation', COMMAND_QOS)
        self.cmds: list[ServoCommand] = []
        self.states: list[CpgState] = []
        self.probe.create_subscription(ServoCommand, 'servo/command', self.cmds.append, RECORD_QOS)
        self.probe.create_subscription(CpgState, 'cpg/state', self.states.append, RECORD_QOS)
        self.sent = 0
        self.last_sent_ns = 0
        assert ctx.spin_until(lambda: self.pub.get_subscription_count() >= 1
                              and self.node.servo_pub.get_subscription_count() >= 1
                              and self.node.state_pub.get_subscription_count() >= 1, 10.0), 'discovery'

    def modulation(self, armed=True, delta_left=0.0, delta_right=0.0, a_left=0.0, a_right=0.0,
                   amplitude=ZETA, frequency=F) -> int:
        m = Modulation()
        now = self.probe.get_clock().now().nanoseconds
        m.header.stamp = ns_to_stamp(now)
        m.source_stamp = ns_to_stamp(1_000_000 + self.sent)     # a recognisable per-message stamp
        m.armed = armed
        m.delta_left, m.delta_right, m.a_left, m.a_right = delta_left, delta_right, a_left, a_right
        m.amplitude, m.frequency = amplitude, frequency
        self.pub.publish(m)
        self.sent += 1
        self.last_sent_ns = now
        return stamp_to_ns(m.source_stamp)

    def pump(self, count, period=0.01, until=None, timeout=None, **mod) -> tuple[int, int]:
        """Publish ``count`` modulation messages (or fewer: until ``until()`` is true), one every
        ``period`` s or later, while spinning; then wait until the node's command and state for the
        last one have arrived (an event, not a sleep).

        Returns the ``source_stamp`` of the first and of the last message sent.
        """
        deadline = time.monotonic() + (timeout if timeout is not None else 10.0 + 5.0 * count * period)
        first = last = None
        next_pub = 0.0
        for _ in range(count):
            while time.monotonic() < next_pub:
                self.ctx.executor.spin_once(timeout_sec=max(0.0, min(0.002, next_pub - time.monotonic())))
            assert time.monotonic() < deadline, f'pump: {count} messages not sent in time'
            if until is not None and first is not None and until():
                break
            last = self.modulation(**mod)
            first = last if first is None else first
            next_pub = time.monotonic() + period
            self.ctx.executor.spin_once(timeout_sec=0.0)
        self.drain(last, max(1.0, deadline - time.monotonic()))
        return first, last

    def drain(self, source_stamp_ns, timeout=10.0):
        """Spin until the command reflecting ``source_stamp_ns`` and the state of its step arrived."""
        def arrived():
            return (self.cmds and self.states and stamp_to_ns(self.cmds[-1].source_stamp) == source_stamp_ns
                    and stamp_to_ns(self.states[-1].header.stamp) == stamp_to_ns(self.cmds[-1].header.stamp))
        assert self.ctx.spin_until(arrived, timeout), 'the command for the last modulation never arrived'


H = 0.01                                  # servo period of the default servo_rate_hz = 100 Hz


def stroke_extremes(tau, ang):
    """Times of the stroke reversals (tops, bottoms) of the sampled servo angle ``ang`` over rhythm
    time ``tau``: each sampled extreme refined by the quartic through it and two samples either side
    (unequal step sizes allowed)."""
    i = np.arange(2, len(ang) - 2)
    out = []
    top = (ang[i] > ang[i - 1]) & (ang[i] >= ang[i + 1])
    bottom = (ang[i] < ang[i - 1]) & (ang[i] <= ang[i + 1])
    for sel in (top, bottom):
        times = []
        for k in i[sel]:
            c = np.polyfit(tau[k - 2:k + 3] - tau[k], ang[k - 2:k + 3], 4)
            r = np.roots(np.polyder(c))
            r = r[np.isreal(r)].real
            times.append(tau[k] + r[np.argmin(np.abs(r))])
        out.append(np.array(times))
    return out

def test_modulation_step_gives_per_wing_delta_and_a_at_the_servo_output(ros_context):
    rig = Rig(ros_context, **NO_STALE)
    rig.pump(100)                                                    # armed, zero modulation: ramp-up
    step = {'delta_left': 0.10, 'delta_right': -0.05, 'a_left': 0.25, 'a_right': -0.15}
    # settle through the rate limits and the IIR on A (2 Hz: ~1 s of rhythm time, more steps if the
    # node's steps came closer than a period)
    rig.pump(1000, until=lambda: abs(rig.states[-1].a_left - 0.25) < 1e-7
             and abs(rig.states[-1].a_right + 0.15) < 1e-7, **step)
    first = len(rig.cmds)
    src_first, src_last = rig.pump(310, **step)
    cmds = rig.cmds[first:]
    assert len(cmds) >= 310
    assert all(c.armed for c in cmds)
    assert rig.node.stale_count == 0
    # the applied per-wing values
    s = rig.states[-1]
    assert (s.delta_left, s.delta_right) == pytest.approx((0.10, -0.05), abs=1e-9)
    assert (s.a_left, s.a_right) == pytest.approx((0.25, -0.15), abs=1e-6)
    assert s.amplitude == pytest.approx(ZETA) and s.frequency == pytest.approx(F)
    assert not s.modulation_stale and not s.a_clamped
    # ... and what the servos get. Pair each command with the state of the same step (same stamp):
    # angle + zeta sin(omega) = delta exactly (y = delta - zeta sin(omega)); the STAR timing from
    # the same samples: each step advances the rhythm by the node-clock time since the previous step
    # (its stamp), so per step the invariant 0.5 omega - A sin(omega) advances by exactly pi f dt
    # (paper appendix Eq. cos_integrated; extended law); and the time the wing spends moving down,
    # from the servo angle alone over that rhythm time.
    by_stamp = {stamp_to_ns(st.header.stamp): st for st in rig.states}
    pairs = [(c, by_stamp[stamp_to_ns(c.header.stamp)]) for c in cmds
             if stamp_to_ns(c.header.stamp) in by_stamp]
    assert len(pairs) == len(cmds)                                   # a state for every command
    seq = np.array([c.sequence for c, _ in pairs])
    assert np.all(np.diff(seq) == 1)
    stamps = np.array([stamp_to_ns(c.header.stamp) for c, _ in pairs], dtype=np.int64)
    dt = np.minimum(np.diff(stamps) * 1e-9, max(4 * H, 0.02))       # the node's clamp of a stall
    tau = np.concatenate([[0.0], np.cumsum(dt)])
    f = np.array([st.frequency for _, st in pairs])
    for wing, (delta, a) in enumerate(((0.10, 0.25), (-0.05, -0.15))):
        ang = np.array([c.angle[wing] for c, _ in pairs])
        w = np.array([(st.phase_left, st.phase_right)[wing] for _, st in pairs])
        a_applied = np.array([(st.a_left, st.a_right)[wing] for _, st in pairs])
        assert np.allclose(ang + ZETA * np.sin(w), delta, atol=1e-9)
        assert np.allclose(a_applied, a, atol=1e-7)                  # settled
        invariant = 0.5 * w - a_applied * np.sin(w)
        assert np.allclose(np.diff(invariant), math.pi * f[1:] * dt, rtol=1e-9, atol=1e-9)
        # half-stroke durations (paper Methods (ii)): T_down / T = 0.5 - 2A/pi. Reversals located to
        # well under a step (quartic through 5 samples), whole cycles top to top.
        tops, bottoms = stroke_extremes(tau, ang)
        assert len(tops) >= 8
        bottoms = bottoms[(bottoms > tops[0]) & (bottoms < tops[-1])]
        assert len(bottoms) == len(tops) - 1                         # alternating reversals
        down = np.sum(bottoms - tops[:-1]) / (tops[-1] - tops[0])
        assert down == pytest.approx(0.5 - 2.0 * a / math.pi, abs=0.01)
        assert (tops[-1] - tops[0]) / (len(tops) - 1) == pytest.approx(1.0 / F, rel=0.01)   # period 1/f
        assert 2.0 * ZETA * 0.95 <= np.ptp(ang) <= 2.0 * ZETA + 1e-9
    # pulses follow the calibration, angle positive = wing up on both (mirror) servos
    for c in cmds[-20:]:
        assert c.pulse_us[0] == round(LEFT_DEFAULT.neutral_us + LEFT_DEFAULT.us_per_rad * c.angle[0])
        assert c.pulse_us[1] == round(RIGHT_DEFAULT.neutral_us - RIGHT_DEFAULT.us_per_rad * c.angle[1])
    # slaved: a command per modulation, carrying that message's source_stamp: every message of the
    # window reflected, in order (a backup step, when this process stalled > 2.5 periods, repeats
    # the latest one)
    seq = [c.sequence for c in cmds]
    assert np.all(np.diff(seq) == 1)
    src = np.array([stamp_to_ns(c.source_stamp) for c in cmds])
    assert np.all(np.diff(src) >= 0)
    assert sorted(set(src.tolist())) == list(range(src_first, src_last + 1))


def test_stale_modulation_falls_back_to_nominal_within_timeout(ros_context):
    rig = Rig(ros_context, modulation_timeout=0.2)
    _, last_src = rig.pump(150, delta_left=0.2, delta_right=0.2, a_left=0.3, a_right=0.3)
    assert not rig.states[-1].modulation_stale
    stale_before = rig.node.stale_count        # (a > 0.2 s stall of this process is a real timeout)
    # slaved: the step of the last message is stamped with its receive time (node clock)
    last_rx = next(stamp_to_ns(c.header.stamp) for c in reversed(rig.cmds)
                   if stamp_to_ns(c.source_stamp) == last_src)
    n0 = len(rig.states)
    assert ros_context.spin_until(lambda: any(s.modulation_stale for s in rig.states[n0:]), 5.0)
    # node clock: fresh up to the timeout, stale on the first step after it (the backup timer keeps
    # stepping meanwhile, the wings do not freeze)
    after = [((stamp_to_ns(s.header.stamp) - last_rx) * 1e-9, s.modulation_stale) for s in rig.states[n0:]]
    first_stale = next(i for i, (_, stale) in enumerate(after) if stale)
    assert after[first_stale][0] > 0.2
    assert all(age <= 0.2 for age, _ in after[:first_stale])
    assert all(stale for _, stale in after[first_stale:])
    assert rig.node.stale_count == stale_before + 1
    # the rhythm continues (wings not frozen), armed, going to zero modulation at the nominal rhythm
    assert ros_context.spin_until(lambda: abs(rig.states[-1].delta_left) < 1e-9
                                  and abs(rig.states[-1].a_left) < 1e-6, 5.0)
    s = rig.states[-1]
    assert s.armed and s.modulation_stale
    assert (s.amplitude, s.frequency) == pytest.approx((ZETA, F))
    assert stamp_to_ns(rig.cmds[-1].source_stamp) == 0           # reflects no modulation
    tail = np.array([c.angle[0] for c in rig.cmds[-60:]])       # >= 60 x 25 ms of rhythm: > 1 cycle
    assert np.ptp(tail) > ZETA                                    # still flapping
    # a fresh message ends the fallback
    rig.pump(1)
    assert not rig.states[-1].modulation_stale


def test_stale_fallback_is_logged(ros_graph):
    g = ros_graph
    proc = g.start('star_cpg', '-p', 'modulation_timeout:=0.1', '-p', 'mode:=timer')
    assert g.wait_for_subscribers('control/modulation', timeout=20.0)
    pub = g.create_node('attitude_controller').create_publisher(Modulation, 'control/modulation', COMMAND_QOS)
    states = g.collect('cpg/state', CpgState, COMMAND_QOS)
    assert g.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0)
    m = Modulation(armed=True, amplitude=ZETA, frequency=F)
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        pub.publish(m)
        g.spin_until(lambda: False, 0.01)
    assert g.spin_until(lambda: any(s.modulation_stale and s.armed for s in states[-5:]), 5.0)
    g.stop(proc)
    out = g.output(proc)
    assert 'modulation stale' in out and 'nominal rhythm' in out


def test_disarmed_parks_the_wings_and_arming_ramps_up(ros_context):
    rig = Rig(ros_context, park_angle_deg=0.0, **NO_STALE)
    # before any modulation: parked (backup timer), reported stale
    assert ros_context.spin_until(lambda: len(rig.cmds) >= 3, 5.0)
    c = rig.cmds[-1]
    assert not c.armed and list(c.pulse_us) == [1400, 1600] and list(c.angle) == [0.0, 0.0]
    assert rig.states[-1].modulation_stale and not rig.states[-1].armed
    rig.pump(60, delta_left=0.1)
    assert rig.cmds[-1].armed
    flapping = np.array([c.angle[0] for c in rig.cmds[-40:]])
    assert np.ptp(flapping) > ZETA
    # amplitude ramped up from zero after arming (rate limit 180 deg/s), not a jump: pi rad/s times
    # the node-clock time of each step
    k = next(i for i, s in enumerate(rig.states) if s.armed)
    assert k > 0
    ramp = np.array([s.amplitude for s in rig.states[k - 1:k + 6]])
    t = np.array([stamp_to_ns(s.header.stamp) for s in rig.states[k - 1:k + 6]]) * 1e-9
    assert ramp[0] == 0.0 and 0.0 < ramp[1] < 0.2 * ZETA
    assert np.allclose(np.diff(ramp), math.pi * np.minimum(np.diff(t), 0.04), rtol=1e-3)
    disarm_src, _ = rig.pump(30, armed=False)
    # from the step of the first disarming message on (backup steps included): parked
    k = next(i for i, c in enumerate(rig.cmds) if stamp_to_ns(c.source_stamp) >= disarm_src)
    parked = rig.cmds[k:]
    assert len(parked) >= 30
    assert all(not c.armed and list(c.pulse_us) == [1400, 1600] for c in parked)
    parked_stamps = {stamp_to_ns(c.header.stamp) for c in parked}
    parked_states = [s for s in rig.states if stamp_to_ns(s.header.stamp) in parked_stamps]
    assert len(parked_states) == len(parked)
    assert all(not s.armed and s.stroke_left == 0.0 for s in parked_states)


def test_a_clamp_reported_and_bad_messages_skipped(ros_context):
    rig = Rig(ros_context, **NO_STALE)
    rig.pump(60, a_left=0.49, a_right=-0.2)
    s = rig.states[-1]
    assert s.a_clamped and s.a_left <= 0.45 + 1e-12
    n0 = len(rig.cmds)
    rig.modulation(a_left=math.nan)
    rig.modulation(frequency=0.0)
    rig.modulation(amplitude=math.inf)
    assert ros_context.spin_until(lambda: rig.node.bad_messages == 3, 5.0)
    rig.pump(20)
    for c in rig.cmds[n0:]:
        assert all(math.isfinite(a) for a in c.angle)
    for s in rig.states[n0:]:
        assert math.isfinite(s.phase_left) and math.isfinite(s.a_left)


def test_timer_mode_steps_on_its_own_at_servo_rate(ros_context):
    # Driven by a simulated /clock (use_sim_time), so the timer's rate is exact and independent of
    # how busy the machine is: the clock advances 1 ms at a time, modulation comes every 10 ms.
    rig = Rig(ros_context, mode='timer', servo_rate_hz=200.0, use_sim_time=True)
    clock = rig.probe.create_publisher(Clock, '/clock', 10)
    assert ros_context.spin_until(lambda: clock.get_subscription_count() >= 1, 10.0), 'discovery /clock'

    def set_clock(t_ns):
        for _ in range(5):                       # /clock is best effort: re-send if one was lost
            clock.publish(Clock(clock=ns_to_stamp(t_ns)))
            if ros_context.spin_until(lambda: rig.node.get_clock().now().nanoseconds == t_ns, 2.0):
                return
        raise AssertionError(f'the node clock never reached {t_ns} ns')

    t0 = 1000 * 10**9
    t = t0
    set_clock(t)
    sent = []
    for k in range(1, 401):
        t += 1_000_000
        set_clock(t)
        if k % 10 == 0:
            sent.append(rig.modulation())
        if k % 5 == 0:                           # a tick is due: wait for its command (an event)
            ticked = ros_context.spin_until(
                lambda due=t: rig.cmds and stamp_to_ns(rig.cmds[-1].header.stamp) >= due, 5.0)
            assert ticked, f'no tick at {t} ns'
    assert ros_context.spin_until(lambda: len(rig.states) == len(rig.cmds), 5.0)
    cmds = [c for c in rig.cmds if stamp_to_ns(c.header.stamp) > t0 + 20_000_000]
    stamps = np.array([stamp_to_ns(c.header.stamp) for c in cmds], dtype=np.int64)
    # the timer's own rate, not the 100 Hz modulation stream: a step every 5 ms of node time exactly,
    # two steps per modulation message (each carries the latest one's source_stamp)
    assert len(cmds) >= 70
    assert np.all(stamps % 5_000_000 == 0) and np.all(np.diff(stamps) == 5_000_000)
    assert np.all(np.diff([c.sequence for c in cmds]) == 1)
    src = [stamp_to_ns(c.source_stamp) for c in cmds]
    assert set(src) <= set(sent)
    counts = np.unique(src, return_counts=True)[1]
    assert np.all(counts[1:-1] == 2)
    # each tick advances the rhythm by the node-clock time since the last step: with A = 0 the phase
    # advances 2 pi f per second of the steps' own stamps
    states = [s for s in rig.states if stamp_to_ns(s.header.stamp) > t0 + 20_000_000]
    assert all(s.armed for s in states)
    dphase = np.diff([s.phase_left for s in states])
    assert np.allclose(dphase, 2.0 * math.pi * F * 0.005, rtol=1e-9)


def test_bad_parameter_refused_at_startup(ros_graph):
    proc = ros_graph.start('star_cpg', '-p', 'servo_rate_hz:=5000.0')
    assert proc.wait(timeout=30) == 2
    out = ros_graph.output(proc)
    assert 'servo_rate_hz' in out and '5000' in out and '1000' in out
    proc = ros_graph.start('star_cpg', '-p', 'servo_left.min_us:=1500.0', '-p', 'servo_left.max_us:=1000.0')
    assert proc.wait(timeout=30) == 2
    assert 'servo_left' in ros_graph.output(proc)


def _wingbeat_hz(states, max_step_s: float = 0.04) -> float:
    """Wingbeat frequency from the node's own steps: phase advanced over node-clock time, over the
    steps the node took in full. A step after a stall longer than ``max_step_s`` (four servo periods
    at 100 Hz: the CPG bounds one step's rhythm time there, ``StarCpgNode._measured_dt``, so a
    descheduled node never jumps the wings) advances less than its clock time by design."""
    t = np.array([stamp_to_ns(s.header.stamp) for s in states]) * 1e-9
    w = np.array([s.phase_left for s in states])
    dt, dw = np.diff(t), np.diff(w)
    full = dt <= max_step_s + 1e-9
    assert full.mean() > 0.8, f'{(~full).sum()} of {len(dt)} steps after a stall'
    return float(dw[full].sum() / (2.0 * math.pi * dt[full].sum()))


def _pump_for(rig, seconds: float, period: float, publish) -> None:
    """Call ``publish()`` every ``period`` s of this process's clock while spinning, for ``seconds``."""
    end = time.monotonic() + seconds
    next_pub = 0.0
    while time.monotonic() < end:
        if time.monotonic() >= next_pub:
            publish()
            next_pub = time.monotonic() + period
        rig.ctx.executor.spin_once(timeout_sec=0.002)


def test_failsafe_rate_modulation_keeps_the_nominal_wingbeat(ros_context):
    """Fault: the controller in failsafe publishes neutral modulation at 20 Hz. The CPG used to advance
    one servo period per message: the wings beat at a fifth of the nominal 3.25 Hz."""
    rig = Rig(ros_context, **NO_STALE)
    rig.pump(50)                                           # armed at 100 Hz: amplitude ramped up
    n0 = len(rig.states)
    _pump_for(rig, 2.5, 0.05, rig.modulation)              # 20 Hz
    states = [s for s in rig.states[n0:] if s.armed]
    assert _wingbeat_hz(states) == pytest.approx(F, rel=0.01)
    assert len(states) > 60                                # backup steps fill the 50 ms gaps
    assert not states[-1].modulation_stale


def test_other_publishers_on_modulation_are_ignored(ros_context):
    """Attack: a foreign node publishes control/modulation at ~300 Hz (A = 0.4, 8 Hz) beside the
    controller's 100 Hz. It used to be followed, and to add one servo period per message."""
    rig = Rig(ros_context, **NO_STALE)
    rig.pump(50)
    rogue = ros_context.create_node('rogue')
    pub = rogue.create_publisher(Modulation, 'control/modulation', COMMAND_QOS)
    assert ros_context.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0)
    bad = Modulation(armed=True, a_left=0.4, a_right=-0.4, delta_left=0.3, amplitude=ZETA, frequency=8.0)
    n0 = len(rig.states)
    ticks = [0]

    def both():
        ticks[0] += 1
        for _ in range(3):
            pub.publish(bad)
        rig.modulation()
    _pump_for(rig, 2.0, 0.01, both)
    states = [s for s in rig.states[n0:] if s.armed]
    assert _wingbeat_hz(states) == pytest.approx(F, rel=0.01)
    assert rig.node.foreign_messages >= 100
    assert all(s.frequency == pytest.approx(F) and abs(s.a_left) < 1e-12 and abs(s.delta_left) < 1e-12
               for s in states)
    assert len(states) <= 1.3 * ticks[0]                   # a step per controller message (+ backups)
    assert '/rogue' in rig.node.controller_gate.reported
