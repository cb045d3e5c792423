"""SIGINT/SIGTERM/SIGHUP as a stop request: the handler records it and nothing else (docs/robot.md, "Stopping").

A terminal's Ctrl-C reaches every process of the foreground group and `ros2 launch` then sends each
of its processes its own SIGINT (SIGTERM and SIGKILL later if they linger), so a process must take
any number of these, at any moment, including while it is already stopping. A terminal that closes
(an ssh session that drops) sends SIGHUP, whose default action ended a process at once (exit 129, the
recorder's bag left without its footer); a process started with SIGHUP ignored (nohup) keeps it ignored.

A node executable takes the request from its first moment, not only from run_nodes on: its package's
`__init__` calls stop_requests_from_start() before the module's own imports (rclpy, numpy: 1-2 s under
load), during which a Ctrl-C raised KeyboardInterrupt with a traceback (exit -2). run_nodes and
mock_board then take that request, with any signal it recorded meanwhile (stop_request()). Pure: no rclpy.
"""
from __future__ import annotations

import os
import signal
import sys
from typing import Sequence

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


NODE_EXECUTABLES = {   # console script -> module, as setup.py (test_stop_signals checks); not the `wmr` CLI,
    'sim_stub': 'wmr_sim_stub.sim_node',                         # whose Ctrl-C is KeyboardInterrupt
    'trajectory_publisher': 'wmr_control.trajectory_node',
    'controller': 'wmr_control.controller_node',
    'recorder': 'wmr_bringup.recorder_node',
    'hw_bridge': 'wmr_hw_bridge.bridge_node',
    'mock_board': 'wmr_sim_stub.mock_board',
    'imu_driver': 'wmr_hw_bridge.imu_node',
    'state_estimator': 'wmr_control.estimator_node',
    'estimator_controller': 'wmr_control.estimator_controller',
}
_from_start: StopRequest | None = None


def started_as_node_executable(argv0: str, orig_argv: Sequence[str]) -> bool:
    """Whether the process runs one of NODE_EXECUTABLES: `python [options] -m <module>` or the console script."""
    arguments = iter(orig_argv[1:])
    for argument in arguments:
        if argument == '-m':
            return next(arguments, None) in NODE_EXECUTABLES.values()
        if argument in ('-X', '-W', '--check-hash-based-pycs'):
            next(arguments, None)   # the option's value
        elif not argument.startswith('-'):
            break   # a script: its own arguments follow
    return os.path.basename(argv0) in NODE_EXECUTABLES


def stop_requests_from_start() -> None:
    """In a node executable, install the process's StopRequest now (the packages' __init__ call this)."""
    global _from_start
    if _from_start is None and started_as_node_executable(sys.argv[0], getattr(sys, 'orig_argv', ())):
        _from_start = StopRequest()
        _from_start.install()


def stop_request() -> StopRequest:
    """A StopRequest installed now: the one installed at the process's start, with the signal it recorded
    since (taken once), else a new one."""
    global _from_start
    request, _from_start = _from_start, None
    request = request if request is not None else StopRequest()
    request.install()
    return request
