"""The ``main()`` idiom of ``ros2/demos`` shared by every AirPulse node."""

import sys

import rclpy
from rclpy.executors import ExternalShutdownException

from airpulse_ros.params import ParameterRangeError


def run_node(node_factory, args=None) -> int:
    """Init rclpy, build the node, spin it, and always tear down cleanly.

    ``node_factory`` is the Node subclass (or any callable returning a node).
    Ctrl-C (KeyboardInterrupt) and ``ExternalShutdownException`` end the spin
    normally. A :class:`ParameterRangeError` raised while the node starts is
    printed as one line naming the parameter, its value and its allowed range,
    and the process exits with status 2. Returns the exit status.
    """
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = node_factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterRangeError as exc:
        print(f'[FATAL] {exc}', file=sys.stderr, flush=True)
        status = 2
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return status
