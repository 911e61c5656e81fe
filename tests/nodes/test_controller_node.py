"""attitude_controller node: arming, failsafe (stale, dead estimator, non-finite),
profile time from arming, run-time parameter checks, start-up refusal.

Real rclpy/DDS on an isolated domain. The in-process tests spin the node and a
probe node in one executor; the probe publishes ``attitude`` at ~100 Hz stamped
with the clock (as the estimator stamps with the IMU time) and records
``control/modulation`` and ``control/status``. The start-up refusal starts the
node as its own process, as ``ros2 run`` would.
"""

from __future__ import annotations

import math
import subprocess
import time

import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_srvs.srv import SetBool

from airpulse_controller.controller_node import AttitudeControllerNode
from airpulse_msgs.msg import ArmReply, ArmRequest, AttitudeEstimate, ControllerStatus, Modulation
from airpulse_ros import COMMAND_QOS, ns_to_stamp, stamp_to_ns

RECORD_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

DEG = math.pi / 180.0


class Rig:
    """The controller and a probe publishing estimates, in one executor."""

    def __init__(self, ctx, director: bool = True, **params):
        self.ctx = ctx
        # a shared 2-core machine can pause the probe for > 50 ms: tests not about the
        # timeout use a generous one so that no spurious failsafe interferes
        params.setdefault('estimate_timeout', 0.5)
        params.setdefault('arm_fresh_estimates', 3)
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.node = ctx.add_node(AttitudeControllerNode(context=ctx.context, parameter_overrides=overrides))
        # the graph's estimator by name: the controller takes attitude from no other node
        self.probe = ctx.create_node('estimator')
        self.pub = self.probe.create_publisher(AttitudeEstimate, 'attitude', COMMAND_QOS)
        self.mods: list[Modulation] = []
        self.status: list[ControllerStatus] = []
        # record every output: reliable as COMMAND_QOS but a deep history (with depth 10 the probe's
        # reader drops the oldest samples when the shared executor falls behind on a loaded machine)
        self.probe.create_subscription(Modulation, 'control/modulation', self.mods.append, RECORD_QOS)
        self.probe.create_subscription(ControllerStatus, 'control/status', self.status.append, RECORD_QOS)
        # the graph's flight director by name: the controller arms on no other node's request
        self.director = ctx.create_node('flight_director' if director else 'not_the_director')
        self.arm_pub = self.director.create_publisher(ArmRequest, 'control/arm', COMMAND_QOS)
        self.replies: list[ArmReply] = []
        self.director.create_subscription(ArmReply, 'control/arm_reply', self.replies.append, RECORD_QOS)
        self.sent: list[int] = []
        assert ctx.spin_until(lambda: self.pub.get_subscription_count() >= 1
                              and self.node.mod_pub.get_subscription_count() >= 1
                              and self.node.status_pub.get_subscription_count() >= 1
                              and self.arm_pub.get_subscription_count() >= 1
                              and self.node.arm_reply_pub.get_subscription_count() >= 1, 10.0), 'discovery'

    def estimate(self, pitch_slow=0.0, yaw=0.0, age=0.0) -> int:
        m = AttitudeEstimate()
        stamp = self.probe.get_clock().now().nanoseconds - int(age * 1e9)
        m.header.stamp = ns_to_stamp(stamp)
        m.header.frame_id = 'base_link'
        m.pitch = pitch_slow + 0.3     # raw pitch differs: the loop must use pitch_slow
        m.pitch_slow = pitch_slow
        m.yaw = yaw
        self.pub.publish(m)
        self.sent.append(stamp)
        return stamp

    def pump(self, predicate, timeout=5.0, period=0.01, **estimate):
        """Publish estimates every ``period`` while spinning until ``predicate()``."""
        deadline = time.monotonic() + timeout
        next_pub = 0.0
        while time.monotonic() < deadline:
            if predicate():
                return True
            now = time.monotonic()
            if now >= next_pub:
                self.estimate(**estimate)
                next_pub = now + period
            self.ctx.executor.spin_once(timeout_sec=0.002)
        return bool(predicate())

    def call_arm(self, data: bool, publisher=None) -> ArmReply:
        """An arm request on control/arm (the director's, or ``publisher``'s); the controller's reply."""
        rid = self._request_id = getattr(self, '_request_id', 0) + 1
        (publisher or self.arm_pub).publish(ArmRequest(arm=data, request_id=rid))
        assert self.ctx.spin_until(lambda: any(r.request_id == rid for r in self.replies), 5.0), 'no reply'
        return next(r for r in self.replies if r.request_id == rid)

    def mod_for(self, stamp_ns: int) -> Modulation | None:
        for m in self.mods:
            if stamp_to_ns(m.header.stamp) == stamp_ns:
                return m
        return None

    def status_for(self, stamp_ns: int) -> ControllerStatus | None:
        for s in reversed(self.status):
            if stamp_to_ns(s.header.stamp) == stamp_ns:
                return s
        return None

    def outputs_for(self, stamp_ns: int) -> tuple[Modulation, ControllerStatus]:
        """Spin until the modulation and the status computed from estimate ``stamp_ns`` arrived."""
        assert self.ctx.spin_until(lambda: self.mod_for(stamp_ns) is not None
                                   and self.status_for(stamp_ns) is not None, 5.0)
        return self.mod_for(stamp_ns), self.status_for(stamp_ns)


def _finite(m: Modulation) -> bool:
    return all(math.isfinite(getattr(m, f)) for f in (
        'delta_s', 'delta_d', 'a_s', 'a_d', 'delta_left', 'delta_right', 'a_left', 'a_right',
        'amplitude', 'frequency'))


def test_arming_neutral_when_disarmed_then_tracks(ros_context):
    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0)
    # no estimate yet: arming refused
    r = rig.call_arm(True)
    assert not r.success and 'no estimate' in r.message
    # disarmed: neutral modulation, one per estimate, stamped with the estimate's stamp
    assert rig.pump(lambda: len([m for m in rig.mods if stamp_to_ns(m.header.stamp) in rig.sent]) >= 5)
    m = rig.mods[-1]
    assert not m.armed and m.delta_s == 0.0 and m.delta_d == 0.0 and m.a_s == 0.0
    assert m.amplitude == pytest.approx(45 * DEG) and m.frequency == pytest.approx(3.25)
    assert m.channel == Modulation.CHANNEL_OFFSET
    r = rig.call_arm(True)
    assert r.success, r.message
    n0 = len(rig.mods)
    assert rig.pump(lambda: any(m.armed for m in rig.mods[n0:]) and any(s.armed for s in rig.status))
    armed = [m for m in rig.mods[n0:] if m.armed]
    m = armed[-1]
    # e = -20 deg - 0 -> nu = 0.6 e (first step, no integral yet) -> delta_s = +1 * nu (nose-up: negative)
    assert m.delta_s < 0.0
    assert stamp_to_ns(m.source_stamp) == stamp_to_ns(m.header.stamp)
    assert stamp_to_ns(m.header.stamp) in rig.sent           # the IMU/estimate stamp passes through
    first = armed[0]
    assert first.delta_s == pytest.approx(0.6 * -20 * DEG, rel=1e-6)
    assert (first.delta_left, first.delta_right) == pytest.approx((first.delta_s, first.delta_s))
    st = [s for s in rig.status if s.armed][-1]
    assert st.pitch_reference == pytest.approx(-20 * DEG)
    assert st.pitch_feedback == pytest.approx(0.0)           # pitch_slow, not the raw pitch (0.3)
    assert st.pitch_error == pytest.approx(-20 * DEG)
    assert not st.failsafe and st.failsafe_reason == ''
    # one modulation per estimate while fresh
    stamps = [stamp_to_ns(m.header.stamp) for m in rig.mods if stamp_to_ns(m.header.stamp) in rig.sent]
    assert len(stamps) == len(set(stamps))
    # disarm: neutral, armed = false
    assert rig.call_arm(False).success
    n1 = len(rig.mods)
    assert rig.pump(lambda: len(rig.mods) > n1 + 2)
    assert all(not m.armed and m.delta_s == 0.0 for m in rig.mods[n1:])


def test_auto_arm_and_profile_time_starts_at_arming(ros_context):
    rig = Rig(ros_context, auto_arm=True, profile='step', step_times=[0.0, 0.3],
              step_pitch_deg=[-10.0, 10.0])
    assert rig.pump(lambda: any(s.armed for s in rig.status))
    t0 = stamp_to_ns(next(s for s in rig.status if s.armed).header.stamp)
    assert rig.pump(lambda: any(s.armed and s.pitch_reference > 0 for s in rig.status), timeout=5.0)
    armed = [s for s in rig.status if s.armed]
    for s in armed:
        if s.failsafe:
            continue
        t = (stamp_to_ns(s.header.stamp) - t0) * 1e-9
        assert s.pitch_reference == pytest.approx(-10 * DEG if t < 0.3 else 10 * DEG), t


def test_failsafe_on_stale_estimate_and_dead_estimator(ros_context):
    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0, auto_arm=True,
              estimate_timeout=0.15)
    assert rig.pump(lambda: sum(1 for s in rig.status if s.armed) >= 20)
    _, st = rig.outputs_for(rig.sent[-1])           # everything sent so far is processed
    fs, integral = st.failsafe_count, st.pitch_integral
    assert integral < 0.0
    # a stale estimate (1 s old): neutral, reported, integrator frozen
    m, st = rig.outputs_for(rig.estimate(pitch_slow=0.0, age=1.0))
    assert m.delta_s == 0.0 and m.armed                    # neutral modulation, still armed
    assert st.failsafe and st.failsafe_reason == 'stale' and st.failsafe_count == fs + 1
    assert st.pitch_integral == pytest.approx(integral)
    # fresh estimates clear it
    assert rig.pump(lambda: not rig.status[-1].failsafe and rig.status[-1].armed)
    # the estimator dies: the timer trips the failsafe and keeps the modulation neutral
    fs = rig.status[-1].failsafe_count
    n = len(rig.status)
    last = rig.sent[-1]
    assert ros_context.spin_until(lambda: any(s.failsafe for s in rig.status[n:]), 2.0)
    st = next(s for s in rig.status[n:] if s.failsafe)
    assert st.failsafe_reason == 'stale' and st.failsafe_count == fs + 1
    assert (stamp_to_ns(st.header.stamp) - last) * 1e-9 > 0.15 - 1e-3
    frozen = st.pitch_integral
    ros_context.spin_for(0.2)
    assert all(s.failsafe and s.pitch_integral == pytest.approx(frozen) for s in rig.status[n:] if s.failsafe)
    assert rig.mods[-1].delta_s == 0.0
    # arming is refused while in failsafe
    assert rig.call_arm(False).success
    r = rig.call_arm(True)
    assert not r.success and 'stale' in r.message


def test_failsafe_on_non_finite_estimate(ros_context):
    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0, auto_arm=True)
    assert rig.pump(lambda: sum(1 for s in rig.status if s.armed) >= 10)
    for bad in (dict(pitch_slow=math.nan), dict(yaw=math.inf)):
        m, st = rig.outputs_for(rig.estimate(**bad))
        assert _finite(m) and m.delta_s == 0.0 and m.delta_d == 0.0
        assert st.failsafe and st.failsafe_reason == 'non-finite'
        assert all(math.isfinite(v) for v in (st.pitch_feedback, st.yaw_feedback, st.pitch_integral))
        assert rig.pump(lambda: not rig.status[-1].failsafe)
    assert all(_finite(m) for m in rig.mods)


def test_runtime_parameters_validated_and_applied(ros_context):
    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0, auto_arm=True)
    assert rig.pump(lambda: any(s.armed for s in rig.status))
    node = rig.node
    bad = node.set_parameters([Parameter('pitch_kp', value=9.0)])[0]
    assert not bad.successful and '5.0' in bad.reason
    assert not node.set_parameters([Parameter('channel', value='star')])[0].successful    # read-only
    assert not node.set_parameters([Parameter('step_pitch_deg', value=[1.0])])[0].successful
    assert node.set_parameters([Parameter('pitch_setpoint_deg', value=-10.0),
                                Parameter('pitch_ki', value=0.0), Parameter('pitch_kd', value=0.0),
                                Parameter('delta_s_max_deg', value=5.0)])
    n = len(rig.status)
    assert rig.pump(lambda: len(rig.status) > n + 3)
    st = rig.status[-1]
    assert st.pitch_reference == pytest.approx(-10 * DEG)
    assert rig.mods[-1].delta_s == pytest.approx(-5 * DEG)             # 0.6 * -10 deg = -6 -> bound 5
    assert st.pitch_saturated


def test_bad_parameter_refused_at_startup(ros_graph):
    proc = ros_graph.start('attitude_controller', '-p', 'pitch_kp:=9.0')
    try:
        code = proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail('attitude_controller did not exit on an out-of-range parameter')
    out = ros_graph.output(proc)
    assert code == 2, out
    assert "'pitch_kp'" in out and '9.0' in out and '[0.0, 5.0]' in out, out
    proc = ros_graph.start('attitude_controller', '-p', 'channel:=elevator')
    assert proc.wait(timeout=30) == 2
    out = ros_graph.output(proc)
    assert "'channel'" in out and 'elevator' in out and "'offset', 'star'" in out, out


def test_board_link_loss_disarms(ros_context):
    from airpulse_msgs.msg import LinkStatus
    from airpulse_ros import STATE_QOS

    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0)
    # the graph's bridge by name: the controller takes board/link from no other node
    link_pub = ros_context.create_node('board_bridge').create_publisher(LinkStatus, 'board/link', STATE_QOS)
    assert ros_context.spin_until(lambda: link_pub.get_subscription_count() >= 1, 10.0)
    link_pub.publish(LinkStatus(connected=True, port='tcp://127.0.0.1:5760'))
    assert rig.pump(lambda: rig.node.link_connected is True)
    assert rig.pump(lambda: rig.node.supervisor.consecutive_fresh >= 3)   # arm_fresh_estimates
    assert rig.call_arm(True).success
    assert rig.pump(lambda: any(m.armed for m in rig.mods))
    link_pub.publish(LinkStatus(connected=False, port='tcp://127.0.0.1:5760', heartbeat_age=0.6))
    assert rig.pump(lambda: not rig.node.armed)
    n = len(rig.mods)
    assert rig.pump(lambda: any(not m.armed for m in rig.mods[n:]))
    first_neutral = next(i for i in range(n, len(rig.mods)) if not rig.mods[i].armed)
    assert rig.pump(lambda: len(rig.mods) > first_neutral + 3)
    assert all(not m.armed and m.delta_s == 0.0 for m in rig.mods[first_neutral:])
    assert rig.pump(lambda: rig.status and not rig.status[-1].armed)


def test_one_future_stamp_does_not_keep_a_dead_estimator_fresh(ros_context):
    """Attack: one ``attitude`` stamped an hour ahead, then the estimator dies. The controller
    used to keep the max of the stamps and call that fresh for the rest of the flight."""
    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0, auto_arm=True,
              estimate_timeout=0.15)
    assert rig.pump(lambda: sum(1 for s in rig.status if s.armed and not s.failsafe) >= 10)
    rig.estimate(age=-3600.0)
    n = len(rig.status)
    assert ros_context.spin_until(lambda: any(s.failsafe for s in rig.status[n:]), 3.0), \
        'a future stamp kept the dead estimator fresh'
    assert ros_context.spin_until(lambda: rig.status[-1].failsafe_reason == 'stale', 3.0)
    assert rig.node.supervisor.estimates_rejected >= 1
    assert rig.mods[-1].delta_s == 0.0


def test_use_sim_time_staleness_runs_on_the_node_clock(ros_context):
    """With use_sim_time the checks run on /clock: wall-stamped estimates on a clock that says
    otherwise are never fresh (no arming), estimates on the sim clock are; and a dead estimator
    trips the failsafe while /clock runs on."""
    from rosgraph_msgs.msg import Clock

    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0, auto_arm=True,
              estimate_timeout=0.15, use_sim_time=True)
    clock_pub = rig.probe.create_publisher(Clock, '/clock', 10)
    assert ros_context.spin_until(lambda: clock_pub.get_subscription_count() >= 1, 10.0)
    sim = [5_000_000_000]   # sim time starts at 5 s; the probe's estimates are stamped on the wall clock

    def tick_clock():
        sim[0] += 10_000_000
        clock_pub.publish(Clock(clock=ns_to_stamp(sim[0])))
    for _ in range(30):
        tick_clock()
        rig.estimate()
        ros_context.spin_for(0.01)
    r = rig.call_arm(True)
    assert not r.success and 'future stamp' in r.message, r.message
    assert not any(s.armed for s in rig.status)

    def sim_estimate():
        m = AttitudeEstimate()
        m.header.stamp = ns_to_stamp(sim[0])
        rig.pub.publish(m)
    for _ in range(30):
        tick_clock()
        sim_estimate()
        ros_context.spin_for(0.01)
    assert ros_context.spin_until(lambda: rig.status and rig.status[-1].armed, 2.0)
    assert not rig.status[-1].failsafe
    n = len(rig.status)
    for _ in range(40):          # the estimator dies, /clock goes on
        tick_clock()
        ros_context.spin_for(0.01)
    assert any(s.failsafe and s.failsafe_reason == 'stale' for s in rig.status[n:])


def test_attitude_from_another_node_is_ignored_and_cannot_arm(ros_context):
    """Attack: a foreign node publishes fresh-looking estimates (the graph's estimator is not
    running). Arming used to be accepted after one of them."""
    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0)
    rogue = ros_context.create_node('rogue')
    pub = rogue.create_publisher(AttitudeEstimate, 'attitude', COMMAND_QOS)
    assert ros_context.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0)
    for _ in range(50):
        m = AttitudeEstimate()
        m.header.stamp = rogue.get_clock().now().to_msg()
        pub.publish(m)
        ros_context.spin_for(0.005)
    ros_context.spin_for(0.3)        # the last of them delivered
    r = rig.call_arm(True)
    assert not r.success and 'no estimate' in r.message, r.message
    assert rig.node.supervisor.foreign_estimates >= 40 and rig.node.supervisor.consecutive_fresh == 0


def test_arm_from_another_node_is_refused_and_reported(ros_context):
    """Attack: a foreign node arms the controller, over the arm service (arm(true) used to be
    accepted from anyone on the domain) or on control/arm. Both are refused with a message naming
    it, reported once per sender and counted; the graph's flight director still arms."""
    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0)
    assert rig.pump(lambda: rig.node.supervisor.consecutive_fresh >= 5)   # arming would be accepted
    rogue = ros_context.create_node('rogue')
    client = rogue.create_client(SetBool, 'arm')
    assert client.wait_for_service(timeout_sec=10.0)
    # the controller names the service's clients from its graph cache: wait until it knows this one
    assert ros_context.spin_until(lambda: '/rogue' in rig.node.arm_clients(), 10.0)
    for _ in range(2):
        future = client.call_async(SetBool.Request(data=True))
        assert rig.pump(future.done)
        r = future.result()
        assert not r.success and '/rogue' in r.message and 'flight_director' in r.message, r.message
        assert not rig.node.armed
    pub = rogue.create_publisher(ArmRequest, 'control/arm', COMMAND_QOS)
    assert ros_context.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0)
    r = rig.call_arm(True, publisher=pub)
    assert not r.success and not r.armed and '/rogue on control/arm' in r.message, r.message
    assert not rig.node.armed and not any(st.armed for st in rig.status)
    assert rig.node.refused_arm_requests == 3
    assert len(rig.node._refusals_reported) == 2     # one report per sender and way, not per request
    r = rig.call_arm(True)                           # the director
    assert r.success and r.armed, r.message
    assert rig.pump(lambda: any(st.armed for st in rig.status))


def test_airpulse_arm_arms_as_the_flight_director(ros_context):
    """`airpulse arm` (a person arming a `ros2 launch` graph by hand) is the director for one request;
    `airpulse arm --off` disarms."""
    import sys
    from pathlib import Path

    from tests.conftest import graph_env

    airpulse = str(Path(sys.executable).parent / 'airpulse')
    rig = Rig(ros_context, director=False, reference='fixed', pitch_setpoint_deg=-20.0)
    for args, armed in ((['arm'], True), (['arm', '--off'], False)):
        cmd = [airpulse, *args, '--domain-id', str(ros_context.domain_id), '--timeout', '20']
        proc = subprocess.Popen(cmd,
                                env=graph_env(ros_context.domain_id), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        assert rig.pump(lambda p=proc: p.poll() is not None, timeout=40.0)
        out = proc.stdout.read()
        assert proc.returncode == 0, out
        assert ('airpulse arm: armed' in out) == armed, out
        assert rig.node.armed == armed


def test_disarm_on_control_arm_from_another_node_is_accepted_and_names_it(ros_context):
    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0, auto_arm=True)
    assert rig.pump(lambda: any(s.armed for s in rig.status))
    rogue = ros_context.create_node('rogue')
    pub = rogue.create_publisher(ArmRequest, 'control/arm', COMMAND_QOS)
    assert ros_context.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0)
    r = rig.call_arm(False, publisher=pub)
    assert r.success and not r.armed and '/rogue' in r.message, r.message
    assert not rig.node.armed


def test_disarm_from_another_node_is_accepted_and_names_it(ros_context):
    rig = Rig(ros_context, reference='fixed', pitch_setpoint_deg=-20.0, auto_arm=True)
    assert rig.pump(lambda: any(s.armed for s in rig.status))
    rogue = ros_context.create_node('rogue')
    client = rogue.create_client(SetBool, 'arm')
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(SetBool.Request(data=False))
    assert ros_context.spin_until(future.done, 5.0)
    r = future.result()
    assert r.success and '/rogue' in r.message, r.message
    assert not rig.node.armed
