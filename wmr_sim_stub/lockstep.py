"""The simulator's side of the lockstep handshake (interfaces.md, "Lockstep simulation").

After publishing the sensors of step k (stamped t_k) the simulator waits for a command stamped
exactly t_k. A command with another stamp is ignored and counted; if none arrives within
``timeout_s`` of wall time the step runs with zero torque and is counted as missed, so a dead
controller never hangs the simulator. Pure: times are passed in (nanoseconds of sim time, seconds
of a monotonic wall clock).
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class LockstepCounters:
    """What diagnostics report about the handshake."""

    steps: int = 0             # control periods integrated
    answered: int = 0          # steps driven by a matching command
    missed: int = 0            # steps run with zero torque after a timeout
    ignored: int = 0           # commands whose stamp was not the awaited t_k
    resent: int = 0            # sensor messages republished while waiting


class LockstepGate:
    """Decides, per step, whether the awaited command has arrived or the wait has timed out."""

    def __init__(self, timeout_s: float, resend_period_s: float | None = None) -> None:
        if not timeout_s > 0:
            raise ValueError(f'lockstep timeout must be > 0 s, got {timeout_s!r}')
        self.timeout_s = timeout_s
        # Republishing the sensors of t_k recovers a message lost by a best-effort subscriber.
        self.resend_period_s = resend_period_s if resend_period_s is not None else timeout_s / 4
        self.counters = LockstepCounters()
        self.awaited_stamp_ns: int | None = None
        self._resent_at = 0.0
        self._deadline = math.inf

    def published(self, stamp_ns: int, wall_s: float, patience_until_s: float | None = None) -> None:
        """The sensors of step t_k = stamp_ns went out at wall time wall_s; wait for its command.

        `patience_until_s` extends the wait beyond the timeout (the simulator's first step waits for
        the controller to be ready, e.g. to have its reference, so that a run starts identically).
        """
        self.awaited_stamp_ns = stamp_ns
        self._resent_at = wall_s
        self._deadline = max(wall_s + self.timeout_s, patience_until_s or -math.inf)

    def command(self, stamp_ns: int) -> bool:
        """A command arrived; True if it answers the awaited step (then stop waiting)."""
        if self.awaited_stamp_ns is None or stamp_ns != self.awaited_stamp_ns:
            self.counters.ignored += 1
            return False
        self.awaited_stamp_ns = None
        self.counters.answered += 1
        return True

    def timed_out(self, wall_s: float) -> bool:
        """True once the awaited command is overdue (the step then runs with zero torque)."""
        if self.awaited_stamp_ns is None or wall_s < self._deadline:
            return False
        self.awaited_stamp_ns = None
        self.counters.missed += 1
        return True

    def should_resend(self, wall_s: float) -> bool:
        """True when the sensors of the awaited step should be published again."""
        if self.awaited_stamp_ns is None or wall_s - self._resent_at < self.resend_period_s:
            return False
        self._resent_at = wall_s
        self.counters.resent += 1
        return True
