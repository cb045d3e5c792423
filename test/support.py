"""Helpers shared by the rclpy integration tests."""
from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Callable, Iterator

import rclpy
from rclpy.context import Context

from wmr_common.node_runtime import make_executor


@contextmanager
def ros_executor() -> Iterator:
    """A fresh rclpy context and the package's executor (wmr_common.node_runtime.make_executor: the
    EventsExecutor, or the SingleThreadedExecutor with WMR_EXECUTOR=single); nodes added to it are
    destroyed after."""
    context = Context()
    rclpy.init(context=context)
    executor = make_executor(context)
    try:
        yield executor
    finally:
        for node in list(executor.get_nodes()):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)


def spin_until(executor, predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Spin until predicate() holds or timeout_s of wall time passes; returns the predicate's value."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.02)
    return True
