"""builtin_interfaces/Time <-> integer nanoseconds (exact; stamps are compared for equality in lockstep)."""
from __future__ import annotations

from builtin_interfaces.msg import Time

NS_PER_S = 1_000_000_000


def stamp_from_ns(ns: int) -> Time:
    sec, nanosec = divmod(int(ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_stamp(stamp: Time) -> int:
    return stamp.sec * NS_PER_S + stamp.nanosec
