"""builtin_interfaces/Time <-> integer nanoseconds (exact; stamps are compared for equality in lockstep)."""
from __future__ import annotations

from builtin_interfaces.msg import Time

NS_PER_S = 1_000_000_000


def stamp_from_ns(ns: int) -> Time:
    sec, nanosec = divmod(int(ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_stamp(stamp: Time) -> int:
    return stamp.sec * NS_PER_S + stamp.nanosec


class ClockOffset:
    """The offset node clock − steady clock, for stamping steady-clock sample times on the node clock.

    Reading the two clocks one after the other is not atomic: a preemption between the reads shifts the
    offset by the time lost, and a per-sample offset makes successive stamps jitter, even backwards
    (docs/hw_bridge.md "Stamps"). So a reading counts only when the two steady reads around the node read
    lie within `clean_read_ns`; the offset then follows slowly (1/`follow` of each difference, for NTP's
    slew), and jumps at once when a clean reading differs by more than `jump_ns` (the node clock was set,
    or a new simulation started). Stamps of monotonic sample times thus stay monotonic between jumps."""

    def __init__(self, clean_read_ns: int = 100_000, jump_ns: int = 10_000_000, follow: int = 64):
        self.clean_read_ns, self.jump_ns, self.follow = clean_read_ns, jump_ns, follow
        self.offset_ns: int | None = None

    def update(self, steady_before_ns: int, node_ns: int, steady_after_ns: int) -> int:
        """Take one reading (steady, node, steady, in this order); the offset to use [ns]."""
        reading = node_ns - (steady_before_ns + steady_after_ns) // 2
        if self.offset_ns is None:
            self.offset_ns = reading
        elif steady_after_ns - steady_before_ns <= self.clean_read_ns:
            difference = reading - self.offset_ns
            self.offset_ns = reading if abs(difference) > self.jump_ns else self.offset_ns + int(difference / self.follow)
        return self.offset_ns
