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

from airpulse_cpg.cpg_node import StarCpgNode
from airpulse_cpg.servo import LEFT_DEFAULT, RIGHT_DEFAULT
from airpulse_msgs.msg import CpgState, Modulation, ServoCommand
from airpulse_ros import COMMAND_QOS, ns_to_stamp, stamp_to_ns

ZETA = math.radians(45.0)
F = 3.25


class Rig:
    def __init__(self, ctx, **params):
        self.ctx = ctx
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.node = ctx.add_node(StarCpgNode(context=ctx.context, parameter_overrides=overrides))
        self.probe = ctx.create_node('probe')
        self.pub = self.probe.create_publisher(Modulation, 'control/modulation', COMMAND_QOS)
        self.cmds: list[ServoCommand] = []
        self.states: list[CpgState] = []
        self.probe.create_subscription(ServoCommand, 'servo/command', self.cmds.append, COMMAND_QOS)
        self.probe.create_subscription(CpgState, 'cpg/state', self.states.append, COMMAND_QOS)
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

    def pump(self, duration, period=0.01, **mod):
        """Publish modulation every ``period`` for ``duration`` seconds while spinning."""
        end = time.monotonic() + duration
        next_pub = 0.0
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_pub:
                self.modulation(**mod)
                next_pub = now + period
            self.ctx.executor.spin_once(timeout_sec=0.002)


def test_modulation_step_gives_per_wing_delta_and_a_at_the_servo_output(ros_context):
    rig = Rig(ros_context)
    rig.pump(1.0)                                                    # armed, zero modulation: ramp-up
    step = {'delta_left': 0.10, 'delta_right': -0.05, 'a_left': 0.25, 'a_right': -0.15}
    rig.pump(1.0, **step)                                            # settle through rate limits / IIR
    first = len(rig.cmds)
    rig.pump(3.1, **step)
    cmds = rig.cmds[first:]
    states = rig.states[first:]
    assert len(cmds) > 200
    assert all(c.armed for c in cmds)
    # the applied per-wing values
    s = states[-1]
    assert (s.delta_left, s.delta_right) == pytest.approx((0.10, -0.05), abs=1e-9)
    assert (s.a_left, s.a_right) == pytest.approx((0.25, -0.15), abs=1e-6)
    assert s.amplitude == pytest.approx(ZETA) and s.frequency == pytest.approx(F)
    assert not s.modulation_stale and not s.a_clamped
    # ... and what the servos get. Pair each command with the state of the same step (same stamp):
    # angle + zeta sin(omega) = delta exactly (y = delta - zeta sin(omega)); the STAR timing from
    # the same samples: between steps 0.5 d(omega) - pi f dt = A d(sin omega) (the invariant of
    # paper appendix Eq. cos_integrated, A constant); and the time the wing spends moving down.
    by_stamp = {stamp_to_ns(st.header.stamp): st for st in states}
    pairs = [(c, by_stamp[stamp_to_ns(c.header.stamp)]) for c in cmds
             if stamp_to_ns(c.header.stamp) in by_stamp]
    assert len(pairs) > 200
    t = np.array([stamp_to_ns(c.header.stamp) for c, _ in pairs]) * 1e-9
    for wing, (delta, a) in enumerate(((0.10, 0.25), (-0.05, -0.15))):
        ang = np.array([c.angle[wing] for c, _ in pairs])
        w = np.array([(st.phase_left, st.phase_right)[wing] for _, st in pairs])
        assert np.allclose(ang + ZETA * np.sin(w), delta, atol=1e-9)
        dt = np.diff(t)
        ok = (dt < 4.0 * 0.01) & (dt > 0.25 * 0.01)             # steps the node did not clamp
        lhs = 0.5 * np.diff(w)[ok] - math.pi * F * dt[ok]
        a_fit = np.dot(np.diff(np.sin(w))[ok], lhs) / np.dot(np.diff(np.sin(w))[ok], np.diff(np.sin(w))[ok])
        assert a_fit == pytest.approx(a, abs=1e-3)
        down = np.sum(dt[np.diff(ang) < 0.0]) / np.sum(dt)
        assert down == pytest.approx(0.5 - 2.0 * a / math.pi, abs=0.05)
        assert np.ptp(ang) == pytest.approx(2.0 * ZETA, rel=0.05)
    # pulses follow the calibration, angle positive = wing up on both (mirror) servos
    for c in cmds[-20:]:
        assert c.pulse_us[0] == round(LEFT_DEFAULT.neutral_us + LEFT_DEFAULT.us_per_rad * c.angle[0])
        assert c.pulse_us[1] == round(RIGHT_DEFAULT.neutral_us - RIGHT_DEFAULT.us_per_rad * c.angle[1])
    # slaved: one command per modulation, each carrying that message's source_stamp
    seq = [c.sequence for c in cmds]
    assert np.all(np.diff(seq) == 1)
    src = [stamp_to_ns(c.source_stamp) for c in cmds]
    assert all(1_000_000 <= v < 1_000_000 + rig.sent for v in src)
    assert len(set(src)) >= 0.9 * len(src)


def test_stale_modulation_falls_back_to_nominal_within_timeout(ros_context):
    rig = Rig(ros_context, modulation_timeout=0.2)
    rig.pump(1.5, delta_left=0.2, delta_right=0.2, a_left=0.3, a_right=0.3)
    assert not rig.states[-1].modulation_stale
    last_sent = rig.last_sent_ns
    n0 = len(rig.states)
    assert ros_context.spin_until(lambda: any(s.modulation_stale for s in rig.states[n0:]), 3.0)
    first_stale = next(s for s in rig.states[n0:] if s.modulation_stale)
    delay = (stamp_to_ns(first_stale.header.stamp) - last_sent) * 1e-9
    assert 0.2 <= delay <= 0.2 + 0.15        # the timeout plus a backup-timer period (loaded machine slack)
    assert rig.node.stale_count == 1
    # the rhythm continues (wings not frozen), armed, going to zero modulation at the nominal rhythm
    assert ros_context.spin_until(lambda: abs(rig.states[-1].delta_left) < 1e-9
                                  and abs(rig.states[-1].a_left) < 1e-6, 3.0)
    s = rig.states[-1]
    assert s.armed and s.modulation_stale
    assert (s.amplitude, s.frequency) == pytest.approx((ZETA, F))
    assert stamp_to_ns(rig.cmds[-1].source_stamp) == 0           # reflects no modulation
    tail = np.array([c.angle[0] for c in rig.cmds[-60:]])
    assert np.ptp(tail) > ZETA                                    # still flapping
    # a fresh message ends the fallback
    rig.pump(0.2)
    assert not rig.states[-1].modulation_stale


def test_stale_fallback_is_logged(ros_graph):
    g = ros_graph
    proc = g.start('star_cpg', '-p', 'modulation_timeout:=0.1', '-p', 'mode:=timer')
    assert g.wait_for_subscribers('control/modulation', timeout=20.0)
    pub = g.node.create_publisher(Modulation, 'control/modulation', COMMAND_QOS)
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
    rig = Rig(ros_context, park_angle_deg=0.0)
    # before any modulation: parked (backup timer), reported stale
    assert ros_context.spin_until(lambda: len(rig.cmds) >= 3, 5.0)
    c = rig.cmds[-1]
    assert not c.armed and list(c.pulse_us) == [1400, 1600] and list(c.angle) == [0.0, 0.0]
    assert rig.states[-1].modulation_stale and not rig.states[-1].armed
    rig.pump(0.6, delta_left=0.1)
    assert rig.cmds[-1].armed
    flapping = np.array([c.angle[0] for c in rig.cmds[-40:]])
    assert np.ptp(flapping) > ZETA
    # amplitude ramped up from zero after arming (rate limit), not a jump
    armed = [s for s in rig.states if s.armed]
    assert armed[0].amplitude < 0.1 * ZETA
    n0 = len(rig.cmds)
    rig.pump(0.3, armed=False)
    parked = rig.cmds[n0 + 1:]
    assert parked and all(not c.armed and list(c.pulse_us) == [1400, 1600] for c in parked)
    assert all(not s.armed and s.stroke_left == 0.0 for s in rig.states[n0 + 1:])


def test_a_clamp_reported_and_bad_messages_skipped(ros_context):
    rig = Rig(ros_context)
    rig.pump(0.6, a_left=0.49, a_right=-0.2)
    s = rig.states[-1]
    assert s.a_clamped and s.a_left <= 0.45 + 1e-12
    n0 = len(rig.cmds)
    rig.modulation(a_left=math.nan)
    rig.modulation(frequency=0.0)
    rig.modulation(amplitude=math.inf)
    assert ros_context.spin_until(lambda: rig.node.bad_messages == 3, 5.0)
    rig.pump(0.2)
    for c in rig.cmds[n0:]:
        assert all(math.isfinite(a) for a in c.angle)
    for s in rig.states[n0:]:
        assert math.isfinite(s.phase_left) and math.isfinite(s.a_left)


def test_timer_mode_steps_on_its_own_at_servo_rate(ros_context):
    rig = Rig(ros_context, mode='timer', servo_rate_hz=200.0)
    rig.pump(1.0)
    cmds = rig.cmds[-100:]
    dt = np.diff([stamp_to_ns(c.header.stamp) for c in cmds]) * 1e-9
    # the timer's own rate, not the 100 Hz modulation stream (loose: a loaded 2-core machine
    # delays timer callbacks; the rhythm itself is checked exactly below)
    assert np.median(dt) == pytest.approx(1.0 / 200.0, rel=0.45)
    assert np.all(np.diff([c.sequence for c in cmds]) == 1)
    # each tick advances the rhythm by the node-clock time since the last step (clamped to
    # [1/4, 4] periods): with A = 0 the phase advances 2 pi f per second of the steps' own stamps
    states = rig.states[-100:]
    assert all(s.armed for s in states)
    t = np.array([stamp_to_ns(s.header.stamp) for s in states]) * 1e-9
    dt = np.clip(np.diff(t), 0.25 / 200.0, 4.0 / 200.0)
    dphase = states[-1].phase_left - states[0].phase_left
    assert dphase == pytest.approx(2.0 * math.pi * F * dt.sum(), rel=1e-6)


def test_bad_parameter_refused_at_startup(ros_graph):
    proc = ros_graph.start('star_cpg', '-p', 'servo_rate_hz:=5000.0')
    assert proc.wait(timeout=30) == 2
    out = ros_graph.output(proc)
    assert 'servo_rate_hz' in out and '5000' in out and '1000' in out
    proc = ros_graph.start('star_cpg', '-p', 'servo_left.min_us:=1500.0', '-p', 'servo_left.max_us:=1000.0')
    assert proc.wait(timeout=30) == 2
    assert 'servo_left' in ros_graph.output(proc)
