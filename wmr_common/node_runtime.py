"""How every executable of the package runs a node: init, spin, clean shutdown.

The PyPI rclpy wheel's MultiThreadedExecutor is unusable (docs/interfaces.md, "Executors and middleware here"), so nodes spin on the
EventsExecutor through a `spin_once(timeout_sec=...)` loop (its `spin()` delivers nothing there),
or on the SingleThreadedExecutor when WMR_EXECUTOR=single.
"""
from __future__ import annotations

import os
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node


def make_executor(context=None):
    """The executor the package spins on (EventsExecutor unless WMR_EXECUTOR=single)."""
    if os.environ.get('WMR_EXECUTOR', 'events') == 'single':
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def spin(executor, until: Callable[[], bool] = lambda: False, slice_s: float = 0.1) -> None:
    """Spin in slices until shutdown or `until()` holds.

    A SIGINT/SIGTERM shuts the context down while a callback may be running; what that callback or
    the executor raises then (a publisher of an invalid context, the EventsExecutor's conversion error)
    is the shutdown itself, not a failure, and ends the loop quietly.
    """
    context = executor.context
    while context.ok() and not until():
        try:
            executor.spin_once(timeout_sec=slice_s)
        except Exception:
            if context.ok():
                raise
            return


def run_nodes(make_nodes: Callable[[], Sequence[Node]], args: Sequence[str] | None = None) -> int:
    """Init rclpy with `args` (--ros-args ...), build the nodes, spin until SIGINT/SIGTERM.

    A ValueError while building (an invalid parameter) is printed as `error: <reason>` and gives
    exit code 2 instead of a traceback.
    """
    rclpy.init(args=args)
    try:
        nodes = list(make_nodes())
    except ValueError as error:
        print(f'error: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except KeyboardInterrupt:   # Ctrl-C while the nodes were still being built
        rclpy.try_shutdown()
        return 0
    executor = make_executor()
    for node in nodes:
        executor.add_node(node)
    try:
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    return 0
