"""Per-process CPU time from /proc (Linux), shared by the node benchmarks of bench/."""
from __future__ import annotations

import os

TICKS_PER_S = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far [s] (its threads included)."""
    with open(f'/proc/{pid}/stat') as handle:
        fields = handle.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_PER_S


class CpuMeter:
    """CPU share of some processes over a window: start(), then share() in % of one core."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.pids = pids
        self._start: dict[str, float] = {}
        self._t0 = 0.0

    def start(self, now_s: float) -> None:
        self._t0 = now_s
        self._start = {name: cpu_seconds(pid) for name, pid in self.pids.items()}

    def used(self) -> dict[str, float]:
        """CPU seconds since start() per process."""
        return {name: cpu_seconds(pid) - self._start[name] for name, pid in self.pids.items()}

    def share(self, now_s: float) -> dict[str, float]:
        """% of one core since start() per process."""
        wall = now_s - self._t0
        return {name: 100.0 * used / wall for name, used in self.used().items()}
