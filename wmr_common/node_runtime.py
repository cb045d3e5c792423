"""How every executable of the package runs a node: init, spin, clean shutdown.

The PyPI rclpy wheel's MultiThreadedExecutor is unusable (docs/interfaces.md, "Executors and middleware here"), so nodes spin on the
EventsExecutor through a `spin_once(timeout_sec=...)` or `spin_until_future_complete(..., timeout_sec=...)`
loop (its `spin()` delivers nothing there), or on the SingleThreadedExecutor when WMR_EXECUTOR=single.

Signals (docs/robot.md, "Stopping"): rclpy's own handlers shut the context down from inside the
signal, under whatever callback is running, and raise KeyboardInterrupt into C++ frames; a second
SIGINT (a terminal's Ctrl-C reaches every process of the group, then `ros2 launch` sends its own)
then aborts the process. `run_nodes` installs handlers that only record the request instead: the
spin loop ends between two callbacks, and the shutdown that follows runs once, whatever number of
SIGINT/SIGTERM arrives meanwhile. That shutdown is bounded (SHUTDOWN_DEADLINE_S per stage, run_nodes),
by watchdogs that need no GIL: faulthandler's, and a POSIX timer's exit (wmr_common/exit_timer.py).
"""
from __future__ import annotations

import faulthandler
import gc
import os
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.time import Time
from rclpy.time_source import CLOCK_TOPIC, TimeSource
from rosgraph_msgs.msg import Clock as ClockMsg

from wmr_common.cdr_messages import clock_from_cdr
from wmr_common.exit_timer import ExitTimer
from wmr_common.stop_signals import StopRequest, stop_request

SHUTDOWN_DEADLINE_S = 8.0
"""How long the teardown after the spin loop may take: ros2 launch sends SIGKILL 10 s after its SIGINT
(docs/robot.md, "Stopping"); the recorder closes a bag well within it."""
MIDDLEWARE_EXIT_AFTER_STACKS_S = 0.5   # time for faulthandler to print the stacks before the exit


def make_executor(context=None):
    """The executor the package spins on (EventsExecutor unless WMR_EXECUTOR=single)."""
    if os.environ.get('WMR_EXECUTOR', 'events') == 'single':
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def clock_reader(clock: Clock) -> Callable[[], int]:
    """A function that reads `clock` in integer nanoseconds: `clock.now().nanoseconds` without the Time object.

    `Clock.now()` builds an rclpy Time (its checks, its clock type) around the rcl reading only for the
    caller to take its nanoseconds back out: 7.3 µs a read against 2.2 µs for the same reading taken
    from the clock's handle under the same guard (docs/robot.md §6, "Per-step CPU"). The handle is the
    clock's own, so a sim-time override (TimeSource, SimClockFeed) is seen exactly as `now()` sees it.
    """
    handle = clock.handle   # rclpy keeps the rcl clock there; a node's clock object lives as long as the node

    def now_ns() -> int:
        with handle:   # the destruction guard Clock.now() takes
            return handle.get_now().nanoseconds

    return now_ns


class CallbackSlices:
    """Lets the executor run callbacks by itself (`spin_until_future_complete`) in slices of `slice_s`.

    A `spin_once` per callback costs some 20 µs of Python around each (docs/simulator.md, "Speed").
    The EventsExecutor's own timeout ends a slice only when it is idle, never while callbacks keep
    coming (a lockstep graph), so a steady timer on `node` ends each slice; `end_slice()` ends the
    current one at once (after the callbacks already ready), e.g. from a callback that makes the
    caller's condition hold.
    """

    def __init__(self, node: Node, slice_s: float) -> None:
        self.slice_s = slice_s
        self._slice = Future()
        node.create_timer(slice_s, self.end_slice, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def end_slice(self) -> None:
        if not self._slice.done():
            self._slice.set_result(True)

    def run(self, executor) -> None:
        self._slice = Future()
        executor.spin_until_future_complete(self._slice, timeout_sec=self.slice_s)


class SimClockFeed:
    """One `/clock` subscription for every use_sim_time node of a process (docs/simulator.md, "Speed").

    rclpy gives each node its own TimeSource, and each one with use_sim_time takes its own `/clock`
    subscription: in one process a lockstep step's clock message is taken, converted to a message object
    and to a Time once per such node. `adopt(node)` ends the node's own subscription and sets its clock
    from here instead: one raw subscription (created on the first node adopted, with TimeSource's QoS),
    one Time per message, set on every adopted clock. The clocks change at the same point of the step as
    before: the clock message goes out before the step's other messages, so the per-node clock callbacks
    ran back to back ahead of them. The node's TimeSource still follows its use_sim_time parameter (it
    turns ROS time on and off on the clock); only its subscription is gone. The first node adopted must
    be the last destroyed (InProcessGraph destroys its nodes in reverse order).
    """

    def __init__(self) -> None:
        self._clocks = []
        self._subscription = None
        self._time: Time | None = None

    def adopt(self, node: Node) -> bool:
        """Feed the node's clock from here if the node uses sim time; True if it does."""
        source = getattr(node, '_time_source', None)   # rclpy's Node keeps it private; nothing public gives it
        if not isinstance(source, TimeSource) or not source.ros_time_is_active:
            return False
        source.detach_node()   # destroys its /clock subscription
        if self._subscription is None:
            self._subscription = node.create_subscription(
                ClockMsg, CLOCK_TOPIC, self._on_clock, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT),
                raw=True)
            self._logger = node.get_logger()
        clock = node.get_clock()
        if self._time is not None:   # as TimeSource.attach_clock does: the latest time at once
            clock.set_ros_time_override(self._time)
        self._clocks.append(clock)
        return True

    def _on_clock(self, serialized: bytes) -> None:
        try:
            ns = clock_from_cdr(serialized)
        except ValueError as error:   # the clocks keep their time (like every raw subscriber, wmr_common/cdr_messages.py)
            self._logger.warning(f'/clock message refused: {error}', throttle_duration_sec=5.0)
            return
        self._time = time = Time(nanoseconds=ns, clock_type=ClockType.ROS_TIME)
        for clock in self._clocks:
            clock.set_ros_time_override(time)


def spin(executor, until: Callable[[], bool] = lambda: False, slice_s: float = 0.1,
         slices: CallbackSlices | None = None) -> None:
    """Spin until shutdown or `until()` holds.

    Without `slices`, one callback per `spin_once` (at most `slice_s` of waiting) and `until()` checked
    after each: exact. With `slices`, `until()` is checked between slices (see CallbackSlices).

    When something else shuts the context down while a callback runs (rclpy's default signal
    handler, in a process that kept it), what that callback or the executor raises then (a publisher
    of an invalid context, the EventsExecutor's conversion error) is the shutdown itself, not a
    failure, and ends the loop quietly.
    """
    context = executor.context
    while context.ok() and not until():
        try:
            if slices is None:
                executor.spin_once(timeout_sec=slice_s)
            else:
                slices.run(executor)
        except Exception:
            if context.ok():
                raise
            return


def _bound_middleware_teardown(deadline_s: float, exit_code: int) -> None:
    """From here to the process's end at most `deadline_s`: then the stacks, then `_exit(exit_code)`
    (wmr_common/exit_timer.py: no GIL needed, as the middleware may hold it while it hangs). Without a
    POSIX timer, faulthandler ends the process with code 1 instead."""
    for stream in (sys.stdout, sys.stderr):   # _exit writes no buffer out
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):   # closed, a broken pipe, or None
            pass
    try:
        ExitTimer().arm(deadline_s + MIDDLEWARE_EXIT_AFTER_STACKS_S, exit_code)
    except OSError:
        faulthandler.dump_traceback_later(deadline_s, exit=True)
        return
    faulthandler.dump_traceback_later(deadline_s, exit=False)


def _refuse_arguments(stop: StopRequest, reason: str) -> int:
    """rcl refused the command line: `error: <reason>` and exit code 2, as for a refused parameter."""
    print(f'error: {reason}', file=sys.stderr)
    stop.ignore_from_now_on()
    return 2


def run_nodes(make_nodes: Callable[[], Sequence[Node]], args: Sequence[str] | None = None,
              shutdown_deadline_s: float = SHUTDOWN_DEADLINE_S) -> int:
    """Init rclpy with `args` (--ros-args ...), build the nodes, spin until SIGINT/SIGTERM, exit 0.

    A ValueError while building (an invalid parameter) or an OSError (e.g. an output folder that
    cannot be created) is printed as `error: <reason>` and gives exit code 2 instead of a traceback;
    so is rclpy's own refusal of a parameter it declares itself (`-p use_sim_time:=abc`, a `/**`
    params file with `use_sim_time: 1`: rclpy's TimeSource declares it as a bool in Node.__init__);
    so does a command line rcl refuses (an unknown ROS argument, a params file missing or not YAML).
    A node ends the process by setting its `finished` attribute (sim_stub at the end of a run).
    Once the nodes are built, the objects so far are frozen out of the cyclic GC (gc.freeze).
    A stop requested while the nodes are being built takes effect once they are built. Once the
    nodes are destroyed, SIGINT/SIGTERM are ignored: the caller is expected to exit with the result.
    The teardown is bounded (docs/robot.md, "Stopping"): the nodes' own (destroy_node: a bag closed, a
    link released) may take `shutdown_deadline_s`, then every thread's stack is printed and the process
    ends with code 1; the middleware's that follows (the executor's handles released, the last one
    destroying the DDS participant, then rclpy's shutdown and the interpreter's) may take as long, then
    the stacks are printed and the process ends with the run's own exit code, its work being done.
    """
    stop = stop_request()   # (installed at the process's start in a node executable)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.UnknownROSArgsError as error:   # `--ros-args --foo`
        return _refuse_arguments(stop, f'unknown ROS arguments {error}')
    except _rclpy.RCLError as error:   # a params file that is missing or not YAML, `-p` without name:=value, ...
        return _refuse_arguments(stop, f'invalid ROS arguments: {error}')
    nodes: list[Node] = []
    executor = None
    result = 1   # an exception propagates
    try:
        try:
            nodes = list(make_nodes())
        except (ValueError, OSError, InvalidParameterTypeException, InvalidParameterValueException) as error:
            print(f'error: {error}', file=sys.stderr)
            result = 2
            return result
        executor = make_executor()
        clock_feed = SimClockFeed()
        for node in nodes:
            clock_feed.adopt(node)
            executor.add_node(node)
        # The start-up's objects (rclpy, numpy, message types, the nodes: some 40,000) are kept for
        # good: frozen, no later cyclic-GC collection traverses them (a full one costs 11-30 ms of CPU
        # per node otherwise, k times that under a 1/k CPU quota; docs/robot.md §6).
        gc.freeze()
        try:
            # a stop request or a finished node is seen within a slice (0.1 s)
            spin(executor, until=lambda: bool(stop) or any(getattr(node, 'finished', False) for node in nodes),
                 slices=CallbackSlices(nodes[0], 0.1) if nodes else None)
        except ExternalShutdownException:
            pass
        result = 0
        return result
    finally:
        faulthandler.dump_traceback_later(shutdown_deadline_s, exit=True)
        for node in nodes:
            node.destroy_node()
        _bound_middleware_teardown(shutdown_deadline_s, result)
        if executor is not None:
            executor.shutdown()
        rclpy.try_shutdown()
        stop.ignore_from_now_on()
