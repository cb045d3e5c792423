"""One health scale for every node and core: the levels of diagnostic_msgs/DiagnosticStatus.

Pure (no message import), so cores report health without knowing ROS; wmr_common.diagnostics turns a
Level into a DiagnosticStatus."""
from __future__ import annotations

import enum


class Level(enum.IntEnum):
    """Diagnostics level (the values of diagnostic_msgs/DiagnosticStatus)."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3
