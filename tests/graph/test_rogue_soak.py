"""Rogue-publisher soak: `airpulse sim` flies while a foreign node floods every input topic of the
graph (NaN, inf, 1e9, stamps an hour ahead and behind) at up to 2 kHz. The flight must finish
(no node dies, nobody disarms it), star_cpg's pulses stay inside the calibrated limits, the
wingbeat stays at the nominal 3.25 Hz, and the bridge, the CPG and the estimator report the rogue (once
per topic) instead of using it."""

from __future__ import annotations

import itertools
import math
import threading
import time

import numpy as np
import pytest

from tests.graph.test_flight import FLYING, Run

pytestmark = [pytest.mark.slow, pytest.mark.graph]

SOAK_S = 25.0
RATE_HZ = 2000.0
PULSE_LIMITS = (500, 2500)      # config/sim.yaml: the calibrated servo limits
HOUR_NS = 3600 * 10**9
BAD = (math.nan, math.inf, -math.inf, 1e9, -1e9)


def _messages(node):
    """(publisher, factory) per input topic of the graph; factory(k) a hostile message."""
    from geometry_msgs.msg import Vector3
    from sensor_msgs.msg import Imu, MagneticField

    from airpulse_msgs.msg import (
        AttitudeEstimate,
        AttitudeSetpoint,
        CpgState,
        LinkStatus,
        Modulation,
        ServoCommand,
    )
    from airpulse_ros import COMMAND_QOS, SENSOR_QOS, STATE_QOS, ns_to_stamp

    def stamp(k):
        now = node.get_clock().now().nanoseconds
        return ns_to_stamp(max(0, now + (HOUR_NS, -HOUR_NS, 200_000_000, 0)[k % 4]))

    def bad(k):
        return BAD[k % len(BAD)]

    def attitude(k):
        m = AttitudeEstimate()
        m.header.stamp = stamp(k)
        m.pitch = m.pitch_slow = m.roll = m.yaw = bad(k)
        return m

    def setpoint(k):
        m = AttitudeSetpoint(pitch=bad(k), yaw=bad(k + 1), track_yaw=True)
        m.header.stamp = stamp(k)
        return m

    def modulation(k):
        m = Modulation(armed=True, delta_left=bad(k), delta_right=0.3, a_left=0.49, a_right=-0.49,
                       amplitude=1.5, frequency=(30.0, bad(k))[k % 2])
        m.header.stamp = m.source_stamp = stamp(k)
        return m

    def servo(k):
        m = ServoCommand(sequence=k & 0xFFFFFFFF, armed=True, pulse_us=[65535, 0])
        m.angle = [bad(k), bad(k + 1)]
        m.header.stamp = stamp(k)
        return m

    def cpg(k):
        m = CpgState(phase_left=bad(k), phase_right=bad(k + 1), phase_rate_left=bad(k + 2), armed=True)
        m.header.stamp = stamp(k)
        return m

    def imu(k):
        m = Imu()
        m.header.stamp = stamp(k)
        m.header.frame_id = 'imu_link'
        m.angular_velocity = Vector3(x=bad(k), y=1e9, z=-1e9)
        m.linear_acceleration = Vector3(x=bad(k + 1), y=3e38, z=9.81)
        return m

    def mag(k):
        m = MagneticField()
        m.header.stamp = stamp(k)
        m.magnetic_field = Vector3(x=bad(k), y=1e9, z=0.0)
        return m

    def link(k):
        m = LinkStatus(connected=bool(k % 2), port='tcp://127.0.0.1:1', heartbeat_age=bad(k))
        m.header.stamp = stamp(k)
        return m

    topics = [
        (AttitudeEstimate, 'attitude', COMMAND_QOS, attitude),
        (AttitudeSetpoint, 'attitude/setpoint', COMMAND_QOS, setpoint),
        (Modulation, 'control/modulation', COMMAND_QOS, modulation),
        (ServoCommand, 'servo/command', COMMAND_QOS, servo),
        (CpgState, 'cpg/state', COMMAND_QOS, cpg),
        (Imu, 'imu/data_raw', SENSOR_QOS, imu),
        (MagneticField, 'imu/mag', SENSOR_QOS, mag),
        (LinkStatus, 'board/link', STATE_QOS, link),
    ]
    return [(node.create_publisher(t, name, qos), name, make) for t, name, qos, make in topics]


def test_rogue_publishers_on_every_input_topic(tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from airpulse_msgs.msg import CpgState, ServoCommand
    from airpulse_ros import COMMAND_QOS, stamp_to_ns
    from airpulse_ros.identity import PublisherGate, create_identified_subscription

    bag = tmp_path / 'rogue-soak'
    run = Run(['sim', '--duration', str(SOAK_S + 8.0), '--bag', str(bag), '--no-report'], tmp_path)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=run.domain_id)
    stop = threading.Event()
    spinner = None
    try:
        rogue = rclpy.create_node('rogue', context=context)
        watch = rclpy.create_node('soak_watch', context=context)
        pulses: list[tuple[int, int]] = []
        states: list[tuple[int, float]] = []
        cpg_servo = PublisherGate(watch, 'servo/command', 'star_cpg')
        cpg_state = PublisherGate(watch, 'cpg/state', 'star_cpg')

        def on_servo(m, gid):
            if cpg_servo.check(gid)[0]:
                pulses.append((int(m.pulse_us[0]), int(m.pulse_us[1])))

        def on_state(m, gid):
            if cpg_state.check(gid)[0] and m.armed:
                states.append((stamp_to_ns(m.header.stamp), m.phase_left))
        create_identified_subscription(watch, ServoCommand, 'servo/command', on_servo, COMMAND_QOS)
        create_identified_subscription(watch, CpgState, 'cpg/state', on_state, COMMAND_QOS)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(watch)
        spinner = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05)
                                                   for _ in iter(lambda: stop.is_set(), True)], daemon=True)
        spinner.start()

        run.wait_for_line(FLYING, 120)
        pubs = _messages(rogue)
        sent = 0
        start = time.monotonic()
        n_states = len(states)
        for k in itertools.count():
            t = time.monotonic() - start
            if t >= SOAK_S:
                break
            pub, _, make = pubs[k % len(pubs)]
            pub.publish(make(k // len(pubs)))
            sent += 1
            ahead = sent / RATE_HZ - (time.monotonic() - start)
            if ahead > 0:
                time.sleep(ahead)
        soak_s = time.monotonic() - start
        soak_states = states[n_states:]
        code = run.wait(90)
    finally:
        stop.set()
        if spinner is not None:
            spinner.join(timeout=5)   # before the context goes: its last spin_once must not see it shut
        rclpy.try_shutdown(context=context)
    out = run.output
    assert code == 0, out[-4000:]
    assert 'died' not in out and 'disarmed by' not in out
    arr = np.array(pulses)
    w = np.array([p for _, p in soak_states])
    t = np.array([s for s, _ in soak_states]) * 1e-9
    wingbeat = (w[-1] - w[0]) / (2 * math.pi * (t[-1] - t[0]))
    print(f'rogue soak: {sent} messages in {soak_s:.1f} s ({sent / soak_s:.0f}/s) on {len(pubs)} topics; '
          f'star_cpg pulses {len(arr)}, min {arr.min()} max {arr.max()} us, out of range '
          f'{int(np.sum((arr < PULSE_LIMITS[0]) | (arr > PULSE_LIMITS[1])))}; wingbeat {wingbeat:.3f} Hz')
    assert len(arr) > 1000
    assert arr.min() >= PULSE_LIMITS[0] and arr.max() <= PULSE_LIMITS[1]
    assert wingbeat == pytest.approx(3.25, rel=0.02)
    bridge_log = (tmp_path / 'rogue-soak.logs' / 'board_bridge.log').read_text(errors='replace')
    assert 'servo/command from /rogue ignored' in bridge_log
    cpg_log = (tmp_path / 'rogue-soak.logs' / 'star_cpg.log').read_text(errors='replace')
    assert 'control/modulation from /rogue ignored' in cpg_log
    est_log = (tmp_path / 'rogue-soak.logs' / 'estimator.log').read_text(errors='replace')
    for topic in ('imu/data_raw', 'cpg/state'):   # the estimator's inputs: the graph's bridge and CPG only
        assert est_log.count(f'{topic} from /rogue ignored') == 1, topic
