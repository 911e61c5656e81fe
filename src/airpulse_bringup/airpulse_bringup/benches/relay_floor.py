"""The relay floor: the flight graph with every flight node's work taken out.

``airpulse sim --relay-floor`` (and the ``relay floor`` rows of ``airpulse bench sim-speed`` and
``airpulse bench latency``) runs the same processes, topics, message types, QoS, executors, timers
and ``/clock`` as the flight, with ``board_bridge``, ``estimator``, ``attitude_controller`` and
``star_cpg`` replaced by these relays: subclasses of the real nodes whose data callbacks publish a
pre-built message on each of the node's outputs as soon as their input arrives, the input's stamp
carried over, nothing computed. The lockstep chain stays intact (sim_board -> bridge ->
estimator -> controller -> CPG -> bridge -> sim_board, one SERVO_CMD per IMU sample); the board
link (COBS frames over TCP), the publisher-identity checks, the parameters, the timers (their
callbacks emptied), arming by the flight director and the link supervision are the real ones, so
the flight director flies the graph as it flies the real one. The simulated board, the recorder
and the live view are the real nodes. What the relay graph costs per frame is what the topology
costs on rclpy and the middleware: the floor under any speed or latency the real graph can reach
on the machine (docs/simulation.md, "Start, arming, speed").

The wings are never driven by a relay graph: its SERVO_CMDs carry the neutral pulses.
"""

from __future__ import annotations

import sys
import time

from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import Imu

from airpulse_bridge.link import protocol as proto
from airpulse_bridge.link.bridge_node import BoardBridge
from airpulse_controller.controller_node import AttitudeControllerNode
from airpulse_cpg.cpg_node import StarCpgNode
from airpulse_estimator.estimator_node import EstimatorNode
from airpulse_msgs.msg import AttitudeEstimate, ControllerStatus, CpgState, Modulation, ServoCommand
from airpulse_ros.runner import run_node

NEUTRAL_US = (1400, 1600)    # config/sim.yaml servo neutrals


class RelayBridge(BoardBridge):
    """``board_bridge``: an IMU frame in, a pre-built ``imu/data_raw`` out (stamped as the real
    bridge stamps it: the board clock mapping); a ``servo/command`` in, a neutral SERVO_CMD out."""

    def __init__(self, **kwargs):
        self._relay_imu = Imu()
        self._relay_imu.header.frame_id = 'imu_link'
        self._relay_imu.linear_acceleration.z = 9.81
        super().__init__(**kwargs)

    def _publish_imu(self, m, arrival: int, arrival_mono: int) -> None:
        stamp = self.clock_map.stamp(m.timestamp_us, arrival, proto.Imu.MSG_ID)
        if self.clock_gate is not None:
            self.clock_gate.wait(stamp)
        msg = self._relay_imu
        t = msg.header.stamp
        t.sec, t.nanosec = divmod(stamp, 1_000_000_000)
        with self._lock:   # the link supervision: the director arms on IMU frames flowing
            self.supervisor.imu_in(self._now_ns() if self._sim_time else arrival_mono)
        self.latency.imu_in(stamp, arrival_mono)
        self.imu_pub.publish(msg)

    def _on_servo(self, msg, gid=None) -> None:
        armed = bool(msg.armed)
        with self._lock:
            changed = self.supervisor.servo_command_in(armed, self._now_ns())
        if changed:
            self._send_heartbeat()
        cmd = proto.ServoCmd(sequence=msg.sequence, armed=armed, pulse_us=NEUTRAL_US)
        if self.link.send_message(cmd):
            st = msg.source_stamp
            self.latency.command_sent(st.sec * 1_000_000_000 + st.nanosec, time.monotonic_ns(), armed)


class RelayEstimator(EstimatorNode):
    """``estimator``: ``imu/data_raw`` in, a pre-built ``attitude`` (and ``imu/data`` when it has a
    reader) out with the sample's stamp; ``baro/pressure`` in, a pre-built ``altitude`` out."""

    def __init__(self, **kwargs):
        self._relay_att = AttitudeEstimate()
        self._relay_att.header.frame_id = 'base_link'
        self._relay_imu = Imu()
        self._relay_imu.header.frame_id = 'base_link'
        self._relay_imu.orientation.w = 1.0
        self._relay_alt = PointStamped()
        super().__init__(**kwargs)

    def on_imu(self, msg) -> None:
        att = self._relay_att
        att.header.stamp = msg.header.stamp
        self.pub_att.publish(att)
        if self.pub_imu.get_subscription_count():
            out = self._relay_imu
            out.header.stamp = msg.header.stamp
            self.pub_imu.publish(out)

    def on_cpg(self, msg) -> None:
        pass

    def on_mag(self, msg) -> None:
        pass

    def on_baro(self, msg) -> None:
        self._relay_alt.header = msg.header
        self.pub_alt.publish(self._relay_alt)


class RelayController(AttitudeControllerNode):
    """``attitude_controller``: ``attitude`` in, a pre-built ``control/modulation`` and
    ``control/status`` out with the estimate's stamp. Arms on the director's request once it has
    relayed ``arm_fresh_estimates`` estimates (the real one needs that many fresh ones; no other
    check), disarms on any; the timer's supervision is emptied."""

    def __init__(self, **kwargs):
        self._relay_armed = False
        self._relayed = 0
        self._relay_mod = Modulation()
        self._relay_mod.header.frame_id = 'base_link'
        self._relay_mod.amplitude = 0.785
        self._relay_mod.frequency = 3.25
        self._relay_status = ControllerStatus()
        self._relay_status.header.frame_id = 'base_link'
        super().__init__(**kwargs)

    @property
    def armed(self) -> bool:
        return self._relay_armed

    def arm(self) -> tuple[bool, str]:
        if self._relayed < self.p['arm_fresh_estimates']:
            return False, f'relay: {self._relayed} of {self.p["arm_fresh_estimates"]} estimates relayed'
        self._relay_armed = True
        return True, 'relay'

    def disarm(self, who: str = '') -> tuple[bool, str]:
        self._relay_armed = False
        self._relayed = 0
        return True, ''

    def _on_timer(self) -> None:
        pass

    def _on_attitude(self, msg, gid=None) -> None:
        self._relayed += 1
        stamp = msg.header.stamp
        m = self._relay_mod
        m.header.stamp = stamp
        m.source_stamp = stamp
        m.armed = self._relay_armed
        self.mod_pub.publish(m)
        s = self._relay_status
        s.header.stamp = stamp
        s.armed = self._relay_armed
        self.status_pub.publish(s)


class RelayCpg(StarCpgNode):
    """``star_cpg``: ``control/modulation`` in, a pre-built ``cpg/state`` and ``servo/command``
    (neutral pulses, the modulation's source stamp, the next sequence number) out: at once in the
    slaved mode, at the servo timer's next tick in the timer mode. The timer's fallback is the real
    one's: no modulation for 2.5 servo periods, the last command again (parked before the first),
    so a modulation lost before the graph has formed does not stall the board's lockstep."""

    def __init__(self, **kwargs):
        self._relay_state = CpgState()
        self._relay_state.header.frame_id = 'base_link'
        self._relay_cmd = ServoCommand()
        self._relay_cmd.header.frame_id = 'base_link'
        self._relay_cmd.pulse_us = list(NEUTRAL_US)
        self._relay_last = None
        super().__init__(**kwargs)

    def _on_modulation(self, msg, gid=None) -> None:
        self._relay_last = msg
        if self.mode == 'slaved':
            self._last_step_ns = self._now_ns()
            self._relay_publish(msg)

    def _on_timer(self) -> None:
        now = self._now_ns()
        if self.mode == 'timer':
            if self._relay_last is not None:
                self._relay_publish(self._relay_last)
        elif self._last_step_ns is None:
            self._last_step_ns = now
        elif now - self._last_step_ns > 2.5 * self._h * 1e9:
            self._last_step_ns = now
            self._relay_publish(self._relay_last)

    def _relay_publish(self, msg) -> None:
        s = self._relay_state
        cmd = self._relay_cmd
        if msg is None:   # no modulation yet: parked
            s.armed = cmd.armed = False
        else:
            s.header.stamp = cmd.header.stamp = msg.header.stamp
            cmd.source_stamp = msg.source_stamp
            s.armed = cmd.armed = bool(msg.armed)
        cmd.sequence = self.sequence
        self.sequence = (self.sequence + 1) & 0xFFFFFFFF
        self.state_pub.publish(s)
        self.servo_pub.publish(cmd)


#: executable -> relay node class (the other nodes of the graph stay the real ones)
RELAYS = {
    'board_bridge': RelayBridge,
    'estimator': RelayEstimator,
    'attitude_controller': RelayController,
    'star_cpg': RelayCpg,
}


def main(argv: list[str] | None = None) -> int:
    """``python -m airpulse_bringup.benches.relay_floor EXE --ros-args ...``: one relay process,
    started by the graph as ``ros2 run`` starts the real node."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in RELAYS:
        print('usage: python -m airpulse_bringup.benches.relay_floor {' + ','.join(RELAYS)
              + '} --ros-args ...', file=sys.stderr)
        return 2
    return run_node(RELAYS[argv[0]])   # rclpy reads the --ros-args of sys.argv


if __name__ == '__main__':
    sys.exit(main())
