"""The ``main()`` idiom of ``ros2/demos`` shared by every AirPulse node."""

import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from airpulse_ros.params import ParameterRangeError

EXECUTORS = ('events', 'single')


def make_executor(kind: str, context=None):
    """``events``: rclpy's EventsExecutor (lowest per-callback overhead: the
    architecture note measured p50 0.42 ms vs 1.7 ms per 5-hop chain);
    ``single``: the SingleThreadedExecutor, for nodes that take raw
    (serialized) subscriptions, which rclpy 9.1.2's EventsExecutor cannot."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise ValueError(f'executor {kind!r}: one of {EXECUTORS}')


def spin(executor, context=None) -> None:
    """Spin until the context shuts down. A ``spin_once`` loop rather than
    ``spin()``: rclpy 9.1.2's ``EventsExecutor.spin()`` never fires timers."""
    ok = (lambda: context.ok()) if context is not None else rclpy.ok
    failures = 0
    while ok():
        try:
            executor.spin_once(timeout_sec=0.1)
            failures = 0
        except RuntimeError as exc:
            # rclpy 9.1.2 occasionally fails to take one message whose publisher is going
            # away ("Unable to convert call argument"); one lost take must not end a flight
            # node. A persistent failure still ends it.
            failures += 1
            if failures >= 100 or not ok():
                if not ok():
                    return
                raise
            print(f'[WARN] spin: {exc}', file=sys.stderr, flush=True)


def run_node(node_factory, args=None, executor: str = 'events') -> int:
    """Init rclpy, build the node, spin it, and always tear down cleanly.

    ``node_factory`` is the Node subclass (or any callable returning a node).
    Ctrl-C (KeyboardInterrupt) and ``ExternalShutdownException`` end the spin
    normally, as does an error taking a message while the context is already
    shutting down (an rclpy race after SIGINT). A :class:`ParameterRangeError`
    raised while the node starts is printed as one line naming the parameter,
    its value and its allowed range, and the process exits with status 2.
    Returns the exit status.
    """
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = node_factory()
        ex = make_executor(executor)
        ex.add_node(node)
        spin(ex)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterRangeError as exc:
        print(f'[FATAL] {exc}', file=sys.stderr, flush=True)
        status = 2
    except RuntimeError:
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return status
