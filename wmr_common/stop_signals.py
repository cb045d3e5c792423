"""SIGINT/SIGTERM/SIGHUP as a stop request: the handler records it and nothing else (docs/robot.md, "Stopping").

A terminal's Ctrl-C reaches every process of the foreground group and `ros2 launch` then sends each
of its processes its own SIGINT (SIGTERM and SIGKILL later if they linger), so a process must take
any number of these, at any moment, including while it is already stopping. A terminal that closes
(an ssh session that drops) sends SIGHUP, whose default action ended a process at once (exit 129, the
recorder's bag left without its footer); a process started with SIGHUP ignored (nohup) keeps it ignored.
Pure: no rclpy.
"""
from __future__ import annotations

import signal

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopRequest:
    """Set by the first SIGINT/SIGTERM/SIGHUP after install(); later ones change nothing."""

    def __init__(self) -> None:
        self.signal: int | None = None

    def __bool__(self) -> bool:
        return self.signal is not None

    def handle(self, signum, _frame=None) -> None:
        if self.signal is None:
            self.signal = signum

    def install(self) -> None:
        for signum in STOP_SIGNALS:
            if signum == signal.SIGHUP and signal.getsignal(signum) is signal.SIG_IGN:
                continue   # nohup: the caller wants the process to outlive its terminal
            signal.signal(signum, self.handle)

    @staticmethod
    def ignore_from_now_on() -> None:
        """The process is ending: a late signal must not kill it during interpreter exit (Python puts
        the default action back for signals it handled, not for ignored ones)."""
        for signum in STOP_SIGNALS:
            signal.signal(signum, signal.SIG_IGN)
