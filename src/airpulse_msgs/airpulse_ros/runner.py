"""The ``main()`` idiom of ``ros2/demos`` shared by every AirPulse node."""

import os
import signal
import sys
import threading

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from airpulse_ros.lifetime import DEATH_GRACE_S, die_with_parent, parent_death_signal, supervisor_gone
from airpulse_ros.params import ParameterRangeError

EXECUTORS = ('events', 'single')


def make_executor(kind: str, context=None):
    """``events``: rclpy's EventsExecutor (lowest per-callback overhead: p50
    0.42 ms vs 1.7 ms per 5-hop chain; docs/architecture.md, "Process models");
    ``single``: the SingleThreadedExecutor, for nodes that take raw
    (serialized) subscriptions, which rclpy 9.1.2's EventsExecutor cannot."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise ValueError(f'executor {kind!r}: one of {EXECUTORS}')


def spin(executor, context=None, stop: threading.Event | None = None) -> None:
    """Spin until the context shuts down or ``stop`` is set. A ``spin_once`` loop rather than
    ``spin()``: rclpy 9.1.2's ``EventsExecutor.spin()`` never fires timers. The loop runs once per
    callback (each message of the flight chain): the names it calls are bound once."""
    ok = (context or rclpy.get_default_context()).ok
    stopped = stop.is_set if stop is not None else (lambda: False)
    spin_once = executor.spin_once
    failures = 0
    while ok() and not stopped():
        try:
            spin_once(timeout_sec=0.1)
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


def run_node(node_factory, args=None, executor: str = 'events',
             startup_errors: tuple[type[Exception], ...] = ()) -> int:
    """Init rclpy, build the node, spin it, and always tear down cleanly.

    ``node_factory`` is the Node subclass (or any callable returning a node).
    Ctrl-C (KeyboardInterrupt) and ``ExternalShutdownException`` end the spin
    normally, as does an error taking a message while the context is already
    shutting down (an rclpy race after SIGINT). SIGINT and SIGTERM end the spin
    between two callbacks (a second one interrupts at once); rclpy's own handler,
    which shuts the context down under a running callback (whose publish then
    fails), is not installed. A node may install its own handlers in its
    constructor (the recorder does, to drain). A :class:`ParameterRangeError`
    raised while the node starts is printed as one line naming the parameter,
    its value and its allowed range, and the process exits with status 2; so is
    any of ``startup_errors`` raised while the node is built (e.g. a missing data
    table: the message names the file and the problem). A node with a ``realtime``
    attribute (:class:`airpulse_ros.realtime.Realtime`) has it applied to the whole
    process once built. Returns the exit status.
    """
    if not parent_death_signal():
        die_with_parent()                # never outlive the starter (airpulse_ros.lifetime)
    if supervisor_gone():
        print('[FATAL] the process that started this node is gone; not starting', file=sys.stderr, flush=True)
        return 1
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    died = threading.Event()     # SIGHUP: the starter died (or the terminal closed)
    starter = os.getppid()

    def on_signal(signum, frame):
        if signum == signal.SIGHUP:
            # the parent-death signal comes once per exiting thread of the dead starter, the first
            # ones while getppid() still names it (airpulse_ros.lifetime): a repeat never interrupts
            # the closing of the outputs; the node ends DEATH_GRACE_S after the first in any case
            if not died.is_set():
                died.set()
                stop.set()
                _exit_after(DEATH_GRACE_S)
            return
        if stop.is_set():       # a second Ctrl-C or SIGTERM interrupts at once
            raise KeyboardInterrupt
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGHUP, on_signal)      # the terminal closed, or the starter died: like Ctrl-C
    node = None
    status = 0
    try:
        try:
            node = node_factory()
        except startup_errors as exc:
            print(f'[FATAL] {exc}', file=sys.stderr, flush=True)
            status = 2
            return status
        ex = make_executor(executor)
        ex.add_node(node)
        realtime = getattr(node, 'realtime', None)   # a flight node's section (airpulse_ros.realtime)
        if realtime is not None:
            realtime.apply_process()
        spin(ex, stop=stop)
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
            if died.is_set():
                hurry = getattr(node, 'on_parent_death', None)   # e.g. the recorder: no fsync
                if hurry is not None:
                    hurry()
            close = getattr(node, 'close', None)
            if close is not None:
                close()
        if died.is_set() or os.getppid() != starter:
            # the starter died (parent-death signal): outputs closed (the recorder's bag is
            # finalised), nobody waits for an orderly DDS goodbye; end now
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(status)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def _exit_after(seconds: float) -> None:
    """End the process ``seconds`` from now, whatever the main thread is doing then."""
    def end():
        print(f'[FATAL] the process that started this node is gone and closing took longer than '
              f'{seconds:g} s: ending now (a bag may need `airpulse bag repair`)', file=sys.stderr,
              flush=True)
        os._exit(1)
    timer = threading.Timer(seconds, end)
    timer.daemon = True
    timer.start()
