"""The flight director's ROS node: what a flight watches of the graph and the calls it makes.

It takes ``board/link`` (from the graph's bridge only) and ``board/power``, samples the newest
``control/status`` and ``control/modulation`` on demand (:class:`FlightProbe`), asks the graph who is
on it, who records what and who else holds an ``arm`` client or sends on ``control/arm``, arms and
disarms the controller on ``control/arm`` (:class:`airpulse_controller.arm_service.ArmClient`: the
controller arms on no other node's request) and calls ``sim_board``'s ``sim/unpause`` service.
The flight sequence that uses it is :mod:`airpulse_bringup.flight.director`. rclpy is imported
only when a director is made (``airpulse --help`` stays fast).
"""

from __future__ import annotations

import math
import sys
import threading

from airpulse_controller.arm_service import ArmClient, arm_request_senders, arm_service_clients

UNPAUSE_SERVICE = 'sim/unpause'


def director_class():
    """The flight director node (imports rclpy lazily: ``airpulse --help`` stays fast)."""
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_srvs.srv import Trigger

    from airpulse_bringup.sampled_clock import SampledSimClock
    from airpulse_msgs.msg import ControllerStatus, LinkStatus, Modulation, PowerStatus
    from airpulse_ros import STATE_QOS

    # the progress display samples the high-rate topics: the newest message only, no retransmission
    SAMPLED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.BEST_EFFORT)

    class FlightProbe(Node):
        """The flight's view of the control loop's topics (``control/status``, ``control/modulation``,
        100-1000 Hz), taken only when :meth:`sample` is called (the progress display, 10 Hz): its
        subscriptions keep the newest message in DDS and are spun by their own executor on demand,
        so watching a flight costs a few callbacks per second, not one per control step."""

        def __init__(self, **kwargs):
            super().__init__('flight_director_probe', **kwargs)
            self.status: ControllerStatus | None = None
            self.modulation: Modulation | None = None
            self.create_subscription(ControllerStatus, 'control/status', self._on_status, SAMPLED_QOS)
            self.create_subscription(Modulation, 'control/modulation', self._on_mod, SAMPLED_QOS)
            self._executor = SingleThreadedExecutor(context=self.context)
            self._executor.add_node(self)

        def _on_status(self, msg):
            self.status = msg

        def _on_mod(self, msg):
            self.modulation = msg

        def sample(self) -> None:
            for _ in range(4):  # at most one pending message per subscription (depth 1)
                self._executor.spin_once(timeout_sec=0.0)

        def destroy_node(self):
            self._executor.shutdown(timeout_sec=1.0)
            return super().destroy_node()

    class FlightDirector(Node):
        """Watches the graph during a flight and arms/disarms the controller."""

        def __init__(self, sim_time: bool = False, **kwargs):
            super().__init__('flight_director', parameter_overrides=[
                Parameter('use_sim_time', Parameter.Type.BOOL, bool(sim_time))], **kwargs)
            self.sim_time = bool(sim_time)
            self.link: LinkStatus | None = None
            self.power: PowerStatus | None = None
            self.link_was_up = False
            self.link_lost = False
            self.probe = FlightProbe(**kwargs)
            from airpulse_ros.identity import PublisherGate, create_identified_subscription

            self.link_gate = PublisherGate(self, 'board/link', 'board_bridge')
            create_identified_subscription(self, LinkStatus, 'board/link', self._on_link, STATE_QOS)
            self.create_subscription(PowerStatus, 'board/power', self._on_power, 10)
            self.arming = ArmClient(self)
            self.unpause_client = self.create_client(Trigger, UNPAUSE_SERVICE)
            self.board_params_client = self.create_client(GetParameters, '/sim_board/get_parameters')
            self.board_set_params_client = self.create_client(SetParameters, '/sim_board/set_parameters')
            # the sim clock read from the newest /clock when the flight looks at it, not set by a
            # callback per /clock (one per IMU period)
            self.sim_clock = SampledSimClock(self)

        def now(self) -> float:
            """This node's clock [s]: the sim time under use_sim_time (the newest /clock)."""
            return self.sim_clock.now_ns() * 1e-9

        def _call(self, client, request, timeout: float):
            if not client.wait_for_service(timeout_sec=timeout):
                return None
            done = threading.Event()
            future = client.call_async(request)
            future.add_done_callback(lambda _: done.set())
            return future.result() if done.wait(timeout) else None

        def set_board_parameter(self, name: str, value: str, timeout: float = 5.0) -> bool:
            """Set ``sim_board``'s string parameter ``name``; False if not done."""
            request = SetParameters.Request(
                parameters=[Parameter(name, Parameter.Type.STRING, value).to_parameter_msg()])
            result = self._call(self.board_set_params_client, request, timeout)
            return result is not None and all(r.successful for r in result.results)

        def unpause(self, timeout: float = 5.0) -> tuple[bool, str]:
            result = self._call(self.unpause_client, Trigger.Request(), timeout)
            if result is None:
                return False, f'service {self.unpause_client.srv_name} not available'
            return bool(result.success), result.message

        def board_pause_at(self, timeout: float = 5.0) -> float:
            """``sim_board``'s ``pause_at_s`` (negative: it does not pause)."""
            result = self._call(self.board_params_client, GetParameters.Request(names=['pause_at_s']),
                                timeout)
            if result is None or not result.values:
                return -1.0
            return float(result.values[0].double_value)

        def subscriber_shortfall(self, needed: dict[str, int]) -> list[str]:
            """Topics with fewer subscriptions than ``needed`` (the loop is not complete yet)."""
            return [f'{topic} ({self.count_subscribers(topic)}/{n})' for topic, n in needed.items()
                    if self.count_subscribers(topic) < n]

        def clock_shortfall(self, nodes: set[str]) -> list[str]:
            """Of ``nodes``, those without a ``/clock`` subscription yet."""
            have = {i.node_name for i in self.get_subscriptions_info_by_topic('/clock')}
            return sorted(nodes - have)

        @property
        def status(self) -> ControllerStatus | None:
            return self.probe.status

        @property
        def modulation(self) -> Modulation | None:
            return self.probe.modulation

        def sample(self) -> None:
            """Take the newest ``control/status`` and ``control/modulation`` (call from one thread)."""
            self.probe.sample()

        def destroy_node(self):
            self.probe.destroy_node()
            self.sim_clock.destroy()
            return super().destroy_node()

        def _on_link(self, msg, gid=None):
            if not self.link_gate.check(gid)[0]:     # only the graph's bridge speaks for the board
                return
            self.link = msg
            if msg.connected:
                self.link_was_up = True
            elif self.link_was_up:
                self.link_lost = True

        def _on_power(self, msg):
            self.power = msg

        def set_armed(self, armed: bool, timeout: float = 5.0) -> tuple[bool, str]:
            """Arm or disarm on ``control/arm``; (success, the controller's answer)."""
            return self.arming.request(armed, timeout)

        def arm_clients(self) -> list[str]:
            """Nodes other than this one with a client of the controller's ``arm`` service or
            sending on ``control/arm``."""
            return sorted(set(arm_service_clients(self)) | set(arm_request_senders(self)))

        def missing_nodes(self, names: list[str]) -> list[str]:
            present = set(self.get_node_names())
            return [n for n in names if n not in present]

        def imu_flowing(self) -> bool:
            """The board is connected and its IMU frames arrive (``board/link``: not ``imu_missing``)."""
            link = self.link
            return (link is not None and link.connected and not link.imu_missing
                    and math.isfinite(link.imu_age))

        def unrecorded_topics(self, graph_nodes: list[str], recorder: str = 'recorder') -> list[str]:
            """Topics published by ``graph_nodes`` that ``recorder`` has no subscription on (yet)."""
            out = []
            for topic, _types in self.get_topic_names_and_types():
                if not any(i.node_name in graph_nodes for i in self.get_publishers_info_by_topic(topic)):
                    continue
                if not any(i.node_name == recorder for i in self.get_subscriptions_info_by_topic(topic)):
                    out.append(topic)
            return out

    return FlightDirector


def spin_director(context, sim_time: bool = False):
    """Create the director in ``context`` and spin it on a background thread with the nodes' own
    loop (:func:`airpulse_ros.runner.spin`); returns (director, executor, thread, stop). An error
    that ends the spin is printed and kept in ``director.spin_error`` (the flight checks it)."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from airpulse_ros.runner import spin

    director = director_class()(sim_time=sim_time, context=context)
    director.spin_error = None
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(director)
    stop = threading.Event()

    def run():
        try:
            spin(executor, context=context, stop=stop)
        except ExternalShutdownException:  # the context was shut down under it: the flight is over
            pass
        except BaseException as exc:
            director.spin_error = exc
            print(f'airpulse: the flight director stopped spinning: {exc!r}', file=sys.stderr, flush=True)
            raise

    thread = threading.Thread(target=run, name='director', daemon=True)
    thread.start()
    return director, executor, thread, stop
