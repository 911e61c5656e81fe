"""The board firmware's portable core (firmware/airpulse_fw) under CPython against board_bridge
over a pty: 10 s with the IMU at 1 kHz, zero errors on either side (docs/protocol.md)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from airpulse_bridge.link.bridge_node import BoardBridge
from airpulse_msgs.msg import LinkStatus, ServoCommand
from airpulse_ros import COMMAND_QOS
from tests.conftest import REPO

LINK_SUB = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
SECONDS = 10.0
IMU_RATE_HZ = 1000.0


def result_frames(out: str) -> int:
    return json.loads(out.strip().splitlines()[-1]).get('frames_tx', 0)


def test_core_against_board_bridge_over_a_pty_1khz(ros_context, tmp_path):
    ctx = ros_context
    link = tmp_path / 'board'
    board = subprocess.Popen([sys.executable, str(REPO / 'tests' / 'helpers' / 'firmware_pty_board.py'),
                              str(link), str(SECONDS), str(IMU_RATE_HZ)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not link.exists():
            assert board.poll() is None, board.stderr.read()
            assert time.monotonic() < deadline, 'the firmware board never made its pty'
            time.sleep(0.05)       # the board process is starting: poll for its pty link
        probe = ctx.create_node('probe')
        status: list[LinkStatus] = []
        probe.create_subscription(LinkStatus, 'board/link', status.append, LINK_SUB)
        servo = probe.create_publisher(ServoCommand, 'servo/command', COMMAND_QOS)
        seq = [0]

        def command():
            seq[0] += 1
            servo.publish(ServoCommand(sequence=seq[0], armed=True, pulse_us=[1700, 1300]))
        probe.create_timer(0.01, command)       # the controller's 100 Hz servo loop
        # the probe plays the graph's CPG: the only publisher whose servo/command the bridge forwards
        params = {'port': str(link), 'status_period': 0.2, 'retry_period': 0.1, 'cpg_node': 'probe'}
        node = BoardBridge(context=ctx.context,
                           parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        ctx.add_node(node)
        assert ctx.spin_until(lambda: board.poll() is not None, SECONDS + 60), 'board never finished'
        out, err = board.communicate(timeout=10)
        frames = result_frames(out)
        assert ctx.spin_until(lambda: status and status[-1].frames_rx >= frames, 5), (status[-1:], frames)
        node.close()
    finally:
        if board.poll() is None:
            board.kill()
            board.wait()
    result = json.loads(out.strip().splitlines()[-1])
    assert 'error' not in result, result
    st = status[-1]
    # host side: every board frame intact, none missing
    assert (st.crc_errors, st.framing_errors, st.unknown_messages, st.invalid_values,
            st.dropped_sequence) == (0, 0, 0, 0, 0), st
    assert result['unsent_bytes'] == 0
    assert st.frames_rx == result['frames_tx'] and result['imu_sent'] == SECONDS * IMU_RATE_HZ
    assert st.firmware_version == 'airpulse-fw-1.0' and st.board_armed
    # board side: every host frame intact, none missing
    assert (result['rejected'], result['dropped_sequence']) == (0, 0), result
    assert result['servo_cmds'] >= 0.9 * SECONDS * 100 and result['host_heartbeats'] >= SECONDS * 4
    assert result['armed_s'] > 0.9 * SECONDS, result
