"""Conversion between ``builtin_interfaces/Time`` and integer nanoseconds."""

from builtin_interfaces.msg import Time


def stamp_to_ns(stamp: Time) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> Time:
    """A ``builtin_interfaces/Time`` for ``ns`` nanoseconds (ns >= 0)."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
