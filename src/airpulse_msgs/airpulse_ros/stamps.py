"""Conversion between ``builtin_interfaces/Time`` and integer nanoseconds; a cheap clock read."""

from collections.abc import Callable

from builtin_interfaces.msg import Time


def stamp_to_ns(stamp: Time) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> Time:
    """A ``builtin_interfaces/Time`` for ``ns`` nanoseconds (ns >= 0)."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def set_stamp(stamp: Time, ns: int) -> None:
    """Fill ``stamp`` in place with ``ns`` nanoseconds (ns >= 0): no Time built per message."""
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)


def clock_ns(clock) -> Callable[[], int]:
    """``clock.now().nanoseconds`` as a function, without the :class:`rclpy.time.Time` built
    per call: the same rcl clock (ROS time, so ``use_sim_time`` is honoured), read under its
    handle as ``Clock.now`` does. For the message callbacks, which read the node clock once
    per message (docs/architecture.md, "Time")."""
    handle = clock.handle

    def now_ns() -> int:
        with handle:
            return handle.get_now().nanoseconds

    return now_ns
