"""The simulator's lockstep gate: answer, ignore, time out, resend."""
import pytest

from wmr_sim_stub.lockstep import LockstepGate


def test_only_the_awaited_stamp_answers_a_step():
    gate = LockstepGate(timeout_s=1.0)
    assert not gate.command(0)                 # nothing awaited yet
    gate.published(5_000_000, wall_s=10.0)
    assert not gate.command(0) and not gate.command(10_000_000)
    assert gate.command(5_000_000)
    assert not gate.command(5_000_000)         # a duplicate answer is ignored
    c = gate.counters
    assert (c.answered, c.ignored, c.missed) == (1, 4, 0)


def test_timeout_counts_a_missed_step_once():
    gate = LockstepGate(timeout_s=0.5)
    gate.published(0, wall_s=1.0)
    assert not gate.timed_out(1.49)
    assert gate.timed_out(1.5)
    assert not gate.timed_out(9.0)             # nothing awaited any more
    assert gate.counters.missed == 1
    assert not gate.command(0)                 # too late: ignored


def test_resends_while_waiting():
    gate = LockstepGate(timeout_s=1.0)
    assert gate.resend_period_s == 0.25
    gate.published(0, wall_s=0.0)
    assert [gate.should_resend(t) for t in (0.1, 0.25, 0.3, 0.5)] == [False, True, False, True]
    gate.command(0)
    assert not gate.should_resend(2.0)
    assert gate.counters.resent == 2


def test_timeout_must_be_positive():
    with pytest.raises(ValueError, match='timeout must be > 0'):
        LockstepGate(timeout_s=0.0)


def test_the_first_step_can_wait_longer_than_the_timeout():
    gate = LockstepGate(timeout_s=0.5)
    gate.published(0, wall_s=1.0, patience_until_s=11.0)
    assert not gate.timed_out(5.0)
    assert gate.should_resend(5.0)
    assert gate.timed_out(11.0)
    gate.published(5_000_000, wall_s=11.0)
    assert gate.timed_out(11.5)
