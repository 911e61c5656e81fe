"""The graph split across two hosts (README "Two hosts"): the ground side (recorder, ground
station) in one Linux network namespace, the flight side (`airpulse sim`: sim_board, bridge,
estimator, controller, CPG, the flight director) in another, joined by a veth pair and nothing
else, so no traffic leaves them. DDS discovers across the pair with
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (`--discovery-range SUBNET`). The link goes down for 2 s
mid-flight: the flight must not notice (no failsafe, exit 0) and the recorder resumes and says
how long the gap was. Needs root (CI runs as root); skipped with the reason where network
namespaces cannot be made."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import allocate_domain_id, graph_env
from tests.graph.test_flight import Run, read_bag

pytestmark = [pytest.mark.graph, pytest.mark.slow]

LINK_DOWN_S = 2.0   # the fault: how long the link is down (wall time; the flight runs at --speed 1)
BIN = Path(sys.executable).parent


def _ip(*args: str) -> None:
    subprocess.run(['ip', *args], check=True, capture_output=True, text=True, timeout=10)


@pytest.fixture
def two_hosts():
    """(ground namespace, flight namespace, flight-side veth): 10.231.N.1/24 and .2/24, lo up."""
    tag = f'{os.getpid() % 10000}'
    ground, flight, vg, vf = f'apg{tag}', f'apf{tag}', f'apvg{tag}', f'apvf{tag}'
    try:
        _ip('netns', 'add', ground)
    except (OSError, subprocess.CalledProcessError) as exc:
        detail = getattr(exc, 'stderr', '') or exc
        pytest.skip(f'network namespaces not permitted here (ip netns add: {str(detail).strip()})')
    net = f'10.231.{os.getpid() % 250}'
    try:
        _ip('netns', 'add', flight)
        _ip('link', 'add', vg, 'type', 'veth', 'peer', 'name', vf)
        _ip('link', 'set', vg, 'netns', ground)
        _ip('link', 'set', vf, 'netns', flight)
        for ns, dev, host in ((ground, vg, 1), (flight, vf, 2)):
            _ip('-n', ns, 'addr', 'add', f'{net}.{host}/24', 'dev', dev)
            _ip('-n', ns, 'link', 'set', dev, 'up')
            _ip('-n', ns, 'link', 'set', 'lo', 'up')
        yield ground, flight, vf
    finally:
        for ns in (ground, flight):
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True, timeout=10)


def test_link_down_for_2s_does_not_disturb_the_flight_and_the_recorder_reports_the_gap(tmp_path, two_hosts):
    ground, flight, flight_veth = two_hosts
    domain = allocate_domain_id()
    env = graph_env(domain, {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})
    bag = tmp_path / 'ground-bag'
    in_ground = ['ip', 'netns', 'exec', ground]
    rec_log = open(tmp_path / 'recorder.log', 'wb')
    gs_log = open(tmp_path / 'ground_station.log', 'wb')
    recorder = subprocess.Popen([*in_ground, str(BIN / 'recorder'), '--ros-args', '-p', f'bag:={bag}'],
                                env=env, stdout=rec_log, stderr=subprocess.STDOUT, start_new_session=True)
    station = subprocess.Popen([*in_ground, str(BIN / 'ground_station'), '--ros-args', '-p', 'port:=0'],
                               env=env, stdout=gs_log, stderr=subprocess.STDOUT, start_new_session=True)
    run = None
    try:
        run = Run(['sim', '--duration', '14', '--speed', '1', '--no-record', '--no-live', '--no-report',
                   '--discovery-range', 'SUBNET', '--bag', str(tmp_path / 'flight')], tmp_path,
                  domain_id=domain, prefix=('ip', 'netns', 'exec', flight))
        run.wait_for_line(r't\s+([4-9]|\d\d)\.\d/\d+ s', 90)       # 4 s into the armed flight
        _ip('-n', flight, 'link', 'set', flight_veth, 'down')
        down_at = time.monotonic()
        time.sleep(LINK_DOWN_S)                                      # the fault itself, not a wait
        _ip('-n', flight, 'link', 'set', flight_veth, 'up')
        print(f'link down for {time.monotonic() - down_at:.2f} s')
        code = run.wait(90)
    finally:
        for proc in (recorder, station):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        for proc in (recorder, station):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        rec_log.close()
        gs_log.close()
        if run is not None and run.proc.poll() is None:
            os.killpg(run.proc.pid, signal.SIGKILL)
    out = run.output
    assert code == 0, out[-3000:]
    assert 'disarmed by' not in out and 'died' not in out
    log = (tmp_path / 'recorder.log').read_text(errors='replace')
    gaps = [float(g) for g in re.findall(r'recording resumed after a gap of ([\d.]+) s', log)]
    print('recorder gaps [s]:', gaps)
    assert len(gaps) == 1 and LINK_DOWN_S - 0.5 <= gaps[0] <= LINK_DOWN_S + 3.0, log[-3000:]
    # the ground bag has the flight from both sides of the gap, and no failsafe anywhere in it
    topics = read_bag(bag)
    status = [m for _, m in topics['/control/status']]
    armed = [s for s in status if s.armed]
    assert len(armed) > 500, len(armed)
    assert not any(s.failsafe for s in armed), [s.failsafe_reason for s in armed if s.failsafe][:5]
    assert armed[-1].failsafe_count == armed[0].failsafe_count
    stamps = sorted(s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 for s in armed)
    holes = [b - a for a, b in zip(stamps, stamps[1:], strict=False) if b - a > 0.5]
    assert len(holes) == 1 and holes[0] >= LINK_DOWN_S - 0.5, holes   # the gap, and data after it
