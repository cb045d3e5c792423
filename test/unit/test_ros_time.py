"""wmr_common.ros_time: exact stamp conversion and the node-minus-steady clock offset (docs/hw_bridge.md
"Timestamps")."""
from hypothesis import given
from hypothesis import strategies as st

from wmr_common.ros_time import ClockOffset, ns_from_stamp, stamp_from_ns

OFFSET_NS = 1_700_000_000_000_000_000   # the node clock (system time) minus the steady clock


@given(st.integers(min_value=0, max_value=2**62))
def test_stamps_convert_exactly(ns):
    assert ns_from_stamp(stamp_from_ns(ns)) == ns


def test_a_preempted_read_does_not_move_the_stamps_back():
    """The old per-sample offset: a 5 ms preemption between the steady and the node read moves that sample's
    stamp 5 ms forward and the next one back; the tracked offset ignores the preempted read."""
    offset = ClockOffset()
    stamps = []
    for k in range(200):
        steady = 1_000_000_000 + k * 2_000_000   # a sample every 2 ms
        preempted = 5_000_000 if k == 100 else 0
        node = steady + preempted + OFFSET_NS
        stamps.append(steady + offset.update(steady, node, steady + preempted + 2_000))
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert abs(stamps[-1] - (1_000_000_000 + 199 * 2_000_000 + OFFSET_NS)) <= 1_000


def test_the_offset_follows_a_slew_and_jumps_with_a_clock_step():
    offset = ClockOffset()
    assert offset.update(0, OFFSET_NS + 1_000, 0) == OFFSET_NS + 1_000
    for _ in range(1000):   # the node clock slewed by 0.5 ms: followed, a little at a time
        value = offset.update(0, OFFSET_NS + 501_000, 0)
    assert abs(value - (OFFSET_NS + 501_000)) < 1_000
    assert offset.update(0, OFFSET_NS + 3_000_000_000, 0) == OFFSET_NS + 3_000_000_000   # set: at once
    assert offset.update(0, OFFSET_NS, 10_000_000) == OFFSET_NS + 3_000_000_000   # a preempted read: ignored
