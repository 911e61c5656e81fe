"""IMU-in -> SERVO_CMD-out matching without ROS: the first command per sample is recorded, the samples
it overtook are counted and logged with -1, percentiles (airpulse_bridge.link.latency)."""

from __future__ import annotations

import math

from airpulse_bridge.link.latency import LatencyTracker


def test_first_command_per_sample_is_recorded_and_overtaken_samples_are_counted(tmp_path):
    log = tmp_path / 'latency.csv'
    lat = LatencyTracker(str(log))
    for k in range(6):
        lat.imu_in(stamp_ns=1000 + k, arrival_ns=10_000 + 100 * k)
    assert lat.command_sent(1003, sent_ns=10_350) is True
    assert list(lat.records) == [(1003, 10_300, 10_350)]
    assert lat.superseded == 3
    assert not any(lat.waiting(s) for s in (1000, 1001, 1002, 1003)) and lat.waiting(1004)
    assert lat.command_sent(1003, sent_ns=10_400) is False     # a second command for the sample
    assert lat.command_sent(999, sent_ns=10_400) is False      # a sample never seen
    assert lat.percentiles() == (50e-9, 50e-9, 1)
    lat.close()
    lat.close()                                                 # idempotent
    assert log.read_text().splitlines() == ['1000,10000,-1,1', '1001,10100,-1,1', '1002,10200,-1,1',
                                            '1003,10300,10350,1']


def test_the_log_says_whether_the_command_was_armed(tmp_path):
    log = tmp_path / 'latency.csv'
    lat = LatencyTracker(str(log))
    for k in range(3):
        lat.imu_in(stamp_ns=k, arrival_ns=100 + k)
    assert lat.command_sent(1, sent_ns=150, armed=False) is True
    assert lat.command_sent(2, sent_ns=160, armed=True) is True
    lat.close()
    assert log.read_text().splitlines() == ['0,100,-1,0', '1,101,150,0', '2,102,160,1']


def test_only_the_newest_samples_are_kept():
    lat = LatencyTracker(kept=4)
    for k in range(10):
        lat.imu_in(k, k)
    assert [lat.waiting(k) for k in range(10)] == [False] * 6 + [True] * 4
    assert lat.command_sent(2, 5) is False


def test_no_samples_no_percentiles():
    p50, p99, n = LatencyTracker().percentiles()
    assert math.isnan(p50) and math.isnan(p99) and n == 0
