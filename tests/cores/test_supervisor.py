"""Controller supervisor core (airpulse_controller.supervisor): arming, disarming, failsafe and
estimate freshness, driven with plain node-clock times (ns) instead of a ROS graph."""

from __future__ import annotations

import math

import pytest

from airpulse_controller.control_law import AttitudeControlLaw
from airpulse_controller.pid import PidGains
from airpulse_controller.references import FixedReference
from airpulse_controller.supervisor import (
    CLOCK_JUMP,
    FUTURE_STAMP,
    NO_ESTIMATE,
    NON_FINITE,
    STALE,
    FreshnessConfig,
    Supervisor,
)

DEG = math.pi / 180.0
MS = 1_000_000
T0 = 1_000_000 * MS          # an arbitrary node-clock origin [ns]


def make(timeout=0.05, tolerance=0.02, n_arm=5, **kw) -> Supervisor:
    law = AttitudeControlLaw(PidGains(0.6, 0.45, 0.05), PidGains(0.15, 0.0, 0.0))
    ref = FixedReference(-20 * DEG, 0.0, False)
    return Supervisor(law, FreshnessConfig.from_seconds(timeout, tolerance, n_arm),
                      lambda t, yaw0: ref.at(t), **kw)


def feed(sv: Supervisor, start: int, n: int, period=10 * MS, latency=1 * MS, pitch=0.0):
    """``n`` fresh estimates stamped ``start + k period`` received ``latency`` later; last receipt time."""
    out = None
    for k in range(n):
        stamp = start + k * period
        out = sv.on_estimate(stamp, stamp + latency, pitch, 0.0)
    return start + (n - 1) * period + latency, out


def test_no_estimate_then_fresh_clears_and_arms_after_n_consecutive():
    sv = make(n_arm=5)
    assert sv.failsafe_reason == NO_ESTIMATE
    out = sv.tick(T0)
    assert out is not None and not out.armed and out.command.delta_s == 0.0
    assert not sv.arm(T0)[0]
    now, out = feed(sv, T0, 4)
    assert sv.failsafe_reason == '' and out.stamp_ns == T0 + 30 * MS
    ok, message = sv.arm(now)
    assert not ok and '4 of 5 consecutive fresh estimates' in message
    now, _ = feed(sv, T0 + 40 * MS, 1)
    assert sv.arm(now) == (True, 'armed')
    _, out = feed(sv, T0 + 50 * MS, 1)
    assert out.armed and out.command.delta_s == pytest.approx(0.6 * -20 * DEG)


def test_a_rejected_estimate_restarts_the_count_for_arming():
    sv = make(n_arm=5)
    now, _ = feed(sv, T0, 4)
    sv.on_estimate(now + 5 * 1000 * MS, now + 1 * MS, 0.0, 0.0)        # 5 s in the future
    assert sv.consecutive_fresh == 0 and sv.estimates_rejected == 1
    now, _ = feed(sv, T0 + 50 * MS, 4)
    assert not sv.arm(now)[0]
    now, _ = feed(sv, T0 + 90 * MS, 1)
    assert sv.arm(now)[0]


def test_one_future_stamp_does_not_keep_a_dead_estimator_fresh():
    sv = make(timeout=0.05)
    now, _ = feed(sv, T0, 10)
    sv.arm(now)
    # one estimate stamped an hour ahead, then the estimator dies
    out = sv.on_estimate(now + 3600 * 1000 * MS, now + 5 * MS, 0.0, 0.0)
    assert out is not None and out.command.delta_s == 0.0 and out.stamp_ns == now + 5 * MS
    assert sv.failsafe_reason == FUTURE_STAMP and sv.estimates_rejected == 1
    # the real estimator's next sample clears it; then silence: stale after the timeout of receipt time
    now, _ = feed(sv, now + 9 * MS, 1)
    assert sv.failsafe_reason == ''
    assert sv.tick(now + 50 * MS) is None
    out = sv.tick(now + 51 * MS)
    assert out is not None and out.armed and out.command.delta_s == 0.0
    assert sv.failsafe_reason == STALE and sv.failsafe_count == 2


def test_a_stamp_within_the_tolerance_ahead_is_accepted():
    sv = make(tolerance=0.02)
    assert sv.on_estimate(T0 + 20 * MS, T0, 0.0, 0.0) is not None
    assert sv.failsafe_reason == '' and sv.estimates_rejected == 0


def test_stale_stamp_rejected_counted_and_integrators_frozen():
    sv = make(timeout=0.05)
    now, _ = feed(sv, T0, 10, pitch=0.0)
    sv.arm(now)
    now, _ = feed(sv, T0 + 100 * MS, 20)
    integral = sv.law.pitch.integral
    assert integral < 0.0
    out = sv.on_estimate(now - 1000 * MS, now + 1 * MS, 0.0, 0.0)     # 1 s old
    assert out.command.delta_s == 0.0 and out.armed
    assert sv.failsafe_reason == STALE and sv.estimates_rejected == 1
    assert sv.law.pitch.integral == integral
    sv.tick(now + 2 * MS)
    assert sv.law.pitch.integral == integral


def test_out_of_order_stamp_ignored():
    sv = make()
    now, _ = feed(sv, T0, 3)
    assert sv.on_estimate(T0 + 10 * MS, now + 1 * MS, 0.0, 0.0) is None
    assert sv.estimates_rejected == 1 and sv.failsafe_reason == ''


def test_staleness_follows_the_node_clock_when_it_pauses_or_jumps():
    """Simulated time: a paused clock is not a dead estimator, a jump forward past the timeout is,
    and a jump back ends freshness (the receipt time is in the clock's future)."""
    sv = make(timeout=0.05)
    now, _ = feed(sv, T0, 5)
    for _ in range(100):                     # the clock paused: the same time, tick after tick
        assert sv.tick(now) is None
    assert sv.failsafe_reason == ''
    out = sv.tick(now + 500 * MS)            # the clock jumps 0.5 s ahead, no estimate meanwhile
    assert out is not None and sv.failsafe_reason == STALE
    sv = make(timeout=0.05)
    now, _ = feed(sv, T0, 5)
    out = sv.tick(now - 10_000 * MS)         # the clock jumps back 10 s (a sim reset)
    assert out is not None and sv.failsafe_reason == CLOCK_JUMP
    assert not sv.arm(now - 10_000 * MS)[0]
    feed(sv, T0 - 9_000 * MS, 5)             # estimates on the new timeline
    assert sv.failsafe_reason == ''


def test_foreign_estimates_are_ignored_and_never_refresh():
    sv = make(timeout=0.05, n_arm=1)
    for k in range(50):
        assert sv.on_estimate(T0 + k * MS, T0 + k * MS, 0.0, 0.0, trusted=False, source='/rogue') is None
    assert sv.foreign_estimates == 50 and sv.failsafe_reason == NO_ESTIMATE
    assert not sv.arm(T0 + 50 * MS)[0]
    assert any('/rogue' in e.text for e in sv.drain_events())


def test_non_finite_feedback_failsafe_never_reaches_the_output():
    sv = make()
    now, _ = feed(sv, T0, 10)
    sv.arm(now)
    for k, bad in enumerate(((math.nan, 0.0), (0.0, math.inf))):
        out = sv.on_estimate(now + (k + 1) * 10 * MS, now + (k + 1) * 10 * MS, *bad)
        assert sv.failsafe_reason == NON_FINITE
        assert all(math.isfinite(v) for v in (out.command.delta_s, out.command.delta_left))
    assert all(math.isfinite(v) for v in sv.last_feedback)


def test_disarm_names_who_and_link_loss_disarms():
    sv = make(n_arm=1)
    now, _ = feed(sv, T0, 3)
    sv.arm(now)
    sv.drain_events()
    ok, _, out = sv.disarm(now, who='/rogue')
    assert ok and not out.armed and not sv.armed
    assert [e.text for e in sv.drain_events()] == ['disarmed by /rogue']
    sv.arm(now)
    assert sv.on_link(now, True) is None
    out = sv.on_link(now, False, 'tcp://127.0.0.1:1', 0.6)
    assert out is not None and not out.armed and not sv.armed
    assert any('board link lost' in e.text for e in sv.drain_events())


def test_auto_arm_waits_for_n_fresh_estimates():
    sv = make(n_arm=5, auto_arm=True)
    feed(sv, T0, 4)
    assert not sv.armed
    feed(sv, T0 + 40 * MS, 1)
    assert sv.armed
