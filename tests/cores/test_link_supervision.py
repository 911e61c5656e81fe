"""Link supervision without ROS: connected on heartbeats through an open port, IMU missing after
``imu_timeout`` from the later of connection and last frame, the host's arm request, heartbeat news,
the link rates (airpulse_bridge.link.supervision)."""

from __future__ import annotations

import math

import pytest

from airpulse_bridge.link import protocol as proto
from airpulse_bridge.link.supervision import LinkRates, LinkSupervisor

MS = 1_000_000


def board_hb(**kw) -> proto.Heartbeat:
    kw.setdefault('sender', proto.SENDER_BOARD)
    kw.setdefault('protocol_version', proto.PROTOCOL_VERSION)
    return proto.Heartbeat(**kw)


def test_connected_only_on_a_heartbeat_through_an_open_port_and_lost_after_the_timeout():
    sup = LinkSupervisor(connection_timeout_s=0.5, imu_timeout_s=0.5, start_ns=0)
    sup.board_heartbeat_in(board_hb(uptime_ms=1), 0)
    w = sup.watch(10 * MS)
    assert not w.connected and not w.connection_changed   # port not open
    sup.port_opened()
    assert math.isinf(sup.heartbeat_age(10 * MS))          # a new opening forgets the old heartbeat
    assert not sup.watch(20 * MS).connected
    sup.board_heartbeat_in(board_hb(uptime_ms=2), 30 * MS)
    w = sup.watch(40 * MS)
    assert w.connected and w.connection_changed and w.heartbeat_age_s == pytest.approx(0.01)
    assert not sup.watch(530 * MS).connection_changed      # 0.5 s after the heartbeat: still there
    w = sup.watch(531 * MS)
    assert not w.connected and w.connection_changed


def test_a_closed_port_drops_the_connection_at_once():
    sup = LinkSupervisor(0.5, 0.5, 0)
    sup.port_opened()
    sup.board_heartbeat_in(board_hb(), 0)
    assert sup.watch(MS).connected
    sup.port_closed()
    assert sup.drop_connection() is True and not sup.connected
    assert sup.drop_connection() is False
    assert sup.state('gone') == ('error', 'port not open: gone')


def test_imu_missing_counts_from_the_later_of_connection_and_last_frame():
    sup = LinkSupervisor(connection_timeout_s=10.0, imu_timeout_s=0.5, start_ns=0)
    sup.port_opened()
    sup.board_heartbeat_in(board_hb(), 100 * MS)
    assert sup.watch(100 * MS).connected                   # connected at 0.1 s, no IMU yet
    assert not sup.watch(600 * MS).imu_missing              # 0.5 s: not beyond the timeout
    w = sup.watch(601 * MS)
    assert w.imu_missing and w.imu_changed and w.imu_silent_s == pytest.approx(0.501)
    assert sup.state() == ('warn', 'connected, no IMU frames')
    sup.imu_in(700 * MS)
    w = sup.watch(710 * MS)
    assert not w.imu_missing and w.imu_changed and sup.imu_age(710 * MS) == pytest.approx(0.01)
    assert sup.state() == ('ok', 'connected')
    assert sup.watch(1201 * MS).imu_missing                 # 0.501 s after the last frame


def test_not_connected_is_never_imu_missing():
    sup = LinkSupervisor(0.5, 0.01, 0)
    sup.port_opened()
    w = sup.watch(10_000 * MS)
    assert not w.connected and not w.imu_missing and w.imu_silent_s == 0.0
    assert sup.state() == ('warn', 'port open, no board heartbeat')


def test_heartbeat_news_reboot_protocol_watchdog_override_and_not_our_echo():
    sup = LinkSupervisor(0.5, 0.5, 0)
    assert sup.board_heartbeat_in(proto.Heartbeat(sender=proto.SENDER_HOST, uptime_ms=5), 0) == []
    assert sup.heartbeat_ns is None                         # our own echo is not the board
    assert sup.board_heartbeat_in(board_hb(uptime_ms=1000), 0) == []
    news = sup.board_heartbeat_in(board_hb(uptime_ms=10, watchdog_tripped=True, rc_override=True), 1)
    assert [level for level, _ in news] == ['warning'] * 3
    assert 'rebooted' in news[0][1] and 'watchdog' in news[1][1] and 'active' in news[2][1]
    assert sup.board_heartbeat_in(board_hb(uptime_ms=20, watchdog_tripped=True, rc_override=True), 2) == []
    news = sup.board_heartbeat_in(board_hb(uptime_ms=30, protocol_version=proto.PROTOCOL_VERSION + 1), 3)
    assert news[0][0] == 'error' and 'protocol' in news[0][1] and 'released' in news[1][1]
    same = board_hb(uptime_ms=40, protocol_version=proto.PROTOCOL_VERSION + 1)
    assert sup.board_heartbeat_in(same, 4) == []               # said once per version


def test_the_host_arm_request_holds_while_armed_commands_keep_coming():
    sup = LinkSupervisor(connection_timeout_s=0.5, imu_timeout_s=0.5, start_ns=5 * MS)
    assert not sup.host_armed(0)
    assert sup.servo_command_in(True, 100 * MS) is True     # changed: the node sends a heartbeat at once
    assert sup.servo_command_in(True, 200 * MS) is False
    assert sup.host_armed(700 * MS) and not sup.host_armed(701 * MS)
    assert sup.servo_command_in(False, 800 * MS) is True and not sup.host_armed(800 * MS)
    assert sup.host_uptime_ms(1005 * MS) == 1000
    assert sup.host_uptime_ms(5 * MS + (1 << 32) * MS) == 0  # uint32 wraps


def test_link_rates_over_at_least_half_a_period():
    rates = LinkRates(now_s=0.0)
    assert rates.update(0.05, 100, 1000, 10, period_s=0.2) == (0.0, 0.0, 0.0)   # too soon: the last ones
    assert rates.update(0.1, 100, 1000, 10, period_s=0.2) == pytest.approx((1000.0, 10_000.0, 100.0))
    assert rates.update(0.3, 300, 3000, 30, period_s=0.2) == pytest.approx((1000.0, 10_000.0, 100.0))
