"""SampledSimClock: an observer node's sim clock read from the newest /clock, no callback per /clock."""

from __future__ import annotations

from builtin_interfaces.msg import Time
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from airpulse_bringup.sampled_clock import SampledSimClock


def _sim_node(ros_context, name: str, sim_time: bool = True):
    return ros_context.create_node(name, parameter_overrides=[
        Parameter('use_sim_time', Parameter.Type.BOOL, sim_time)])


def test_the_clock_reads_the_newest_clock_message_when_updated_and_wakes_no_executor(ros_context):
    node = _sim_node(ros_context, 'observer')
    sampled = SampledSimClock(node)
    board = ros_context.create_node('board')
    pub = board.create_publisher(Clock, '/clock', 10)
    assert ros_context.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0)
    # the node itself has no /clock subscription left (its executor is never woken by one); the
    # hidden helper's is the only one
    subs = node.get_subscriptions_info_by_topic('/clock')
    assert [s.node_name for s in subs] == ['_observer_clock']
    assert subs[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert node.get_clock().now().nanoseconds == 0          # no /clock yet: sim time 0, not the wall

    for k in range(1, 6):
        pub.publish(Clock(clock=Time(sec=k)))
    # delivered to the helper's history (depth 1: the newest only); the clock moves on update only
    assert ros_context.spin_until(lambda: sampled.now_ns() == 5_000_000_000, 10.0), sampled.now_ns()
    assert node.get_clock().now().nanoseconds == 5_000_000_000
    assert sampled.now_ns() == 5_000_000_000                 # nothing newer: it stays
    sampled.destroy()
    assert not [s for s in node.get_subscriptions_info_by_topic('/clock') if s.node_name == '_observer_clock']


def test_without_sim_time_it_leaves_the_clock_alone(ros_context):
    node = _sim_node(ros_context, 'wall_observer', sim_time=False)
    sampled = SampledSimClock(node)
    assert not sampled.active
    assert not node.get_subscriptions_info_by_topic('/clock')
    assert sampled.now_ns() > 1_600_000_000 * 10**9         # the system clock
    sampled.destroy()



def test_composed_flight_nodes_share_one_clock_subscription(tmp_path):
    """The composed model: one /clock subscription sets every flight node's clock in one callback."""
    import time

    from airpulse_bringup.flight.graph import ComposedGraph, config_file
    from tests.conftest import allocate_domain_id

    graph = ComposedGraph(allocate_domain_id(), [config_file('sim')])
    try:
        nodes = [graph.start(exe) for exe in ('estimator', 'attitude_controller', 'star_cpg')]
        assert graph.share_sim_clock() == 3
        probe = nodes[0]
        subs = probe.get_subscriptions_info_by_topic('/clock')
        assert [s.node_name for s in subs] == ['estimator']
        pub = probe.create_publisher(Clock, '/clock', 10)
        graph.spin_in_background()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and any(n.get_clock().now().nanoseconds != 7_250_000_000
                                                  for n in nodes):
            pub.publish(Clock(clock=Time(sec=7, nanosec=250_000_000)))
            time.sleep(0.05)
        assert [n.get_clock().now().nanoseconds for n in nodes] == [7_250_000_000] * 3
    finally:
        graph.stop_all()
