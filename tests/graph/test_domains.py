"""Two flights never meet: run folders unique per flight, a domain with AirPulse nodes is refused,
``pick_domain_id`` picks a domain free of them (real DDS discovery on loopback)."""

from __future__ import annotations

import re

from airpulse_bringup.flight import graph
from airpulse_bringup.flight.commands import run_name
from airpulse_bringup.flight.director import EXIT_DOMAIN_BUSY
from tests.graph.test_flight import Run


def test_run_folders_are_unique_within_one_second():
    """Two flights started in the same second without --bag used to share a run folder (and the
    overrides file naming each one's board port)."""
    names = {run_name('sim', 'offset') for _ in range(200)}
    assert len(names) == 200
    assert all(re.fullmatch(r'sim-offset-\d{8}-\d{6}-\d+-[0-9a-f]{6}', n) for n in names)


def test_flight_refused_on_a_domain_that_has_airpulse_nodes(ros_graph, tmp_path):
    ros_graph.start('estimator')
    assert ros_graph.wait_for_node('estimator')
    run = Run(['sim', '--duration', '5', '--no-record'], tmp_path, domain_id=ros_graph.domain_id,
              env={graph.PROBE_VARIABLE: str(graph.DOMAIN_PROBE_S)})   # graph_env skips the probe
    code = run.wait(60)
    assert code == EXIT_DOMAIN_BUSY, run.output[-2000:]
    assert f'ROS_DOMAIN_ID {ros_graph.domain_id} already has AirPulse nodes (estimator)' in run.output
    assert 'started' not in run.output and 'Traceback' not in run.output


def test_pick_domain_id_skips_a_domain_with_airpulse_nodes(ros_graph, monkeypatch):
    busy = ros_graph.domain_id
    ros_graph.start('estimator')
    assert ros_graph.wait_for_node('estimator')
    # the next test's domain (conftest hands them out in turn, below the range's top): the previous
    # one may still list the nodes of the graph that just ended there until their discovery lease ends
    free = busy + 1
    assert free <= graph.domain_range()[1]
    monkeypatch.setenv(graph.DOMAINS_VARIABLE, f'{min(busy, free)}-{max(busy, free)}')
    assert graph.airpulse_nodes_on(busy) == ['estimator']
    assert [graph.pick_domain_id() for _ in range(4)] == [free] * 4
