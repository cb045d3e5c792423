"""Helpers shared by the tests: an injected clock, condition waits, a pseudo-terminal device, and the
rclpy executor of the integration tests (rclpy is imported only by the latter)."""
from __future__ import annotations

import os
import select
import time
import tty
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from wmr_hw_bridge.framing import FrameDecoder
from wmr_hw_bridge.messages import decode_message, encode_message


class FakeClock:
    """A settable monotonic clock in seconds: pass it where code takes `clock: Callable[[], float]`."""

    def __init__(self, now: float = 100.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def wait_until(predicate: Callable[[], bool], timeout_s: float = 5.0, poll_s: float = 0.002) -> bool:
    """Poll predicate() until it holds or timeout_s of wall time passes; returns its last value. A
    timeout is a hang guard, never a timing figure: tests wait on conditions, not on sleeps."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return bool(predicate())
        time.sleep(poll_s)
    return True


class PtyBoard:
    """The board end of a pseudo-terminal, reachable through a stable symbolic link like by-id."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.plug()

    def plug(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        os.symlink(os.ttyname(self.slave), self.link)
        self.decoder = FrameDecoder()
        self.seq = 0

    def unplug(self) -> None:
        os.close(self.master)
        os.close(self.slave)
        os.unlink(self.link)

    def send(self, *messages) -> None:
        for message in messages:
            os.write(self.master, encode_message(message, self.seq))
            self.seq += 1

    def receive(self, count: int, timeout_s: float = 5.0) -> list:
        messages, deadline = [], time.monotonic() + timeout_s
        while len(messages) < count and time.monotonic() < deadline:
            if select.select([self.master], [], [], 0.05)[0]:
                messages += [decode_message(f) for f in self.decoder.feed(os.read(self.master, 65536))]
        return messages


@contextmanager
def ros_executor() -> Iterator:
    """A fresh rclpy context and the package's executor (wmr_common.node_runtime.make_executor: the
    EventsExecutor, or the SingleThreadedExecutor with WMR_EXECUTOR=single); nodes added to it are
    destroyed after.

    The teardown runs in the order rclpy's own examples use (executor, then nodes, then context): the
    executor is shut down while its nodes are still alive, so that it lets go of their entities without
    destroying any. Destroying the nodes first (the order here before) leaves every entity the
    EventsExecutor holds (`with handle:`) to be destroyed by its shutdown, under its spin lock and the
    GIL; a fresh-clone CI run hung there for 12 min. Any hang is ended by test/conftest.py's bound on
    each test phase, with every thread's stack printed."""
    import rclpy
    from rclpy.context import Context

    from wmr_common.node_runtime import make_executor

    context = Context()
    rclpy.init(context=context)
    executor = make_executor(context)
    try:
        yield executor
    finally:
        nodes = list(executor.get_nodes())
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=context)


def destroy_node_now(executor, node) -> None:
    """Remove `node` from the spinning `executor` and destroy it at once (a recorder's bag closed before
    the test reads it): the removal is spun through first, so that the executor lets go of the node's
    entities before they are destroyed, not later inside its shutdown (ros_executor)."""
    executor.remove_node(node)
    executor.spin_once(timeout_sec=0.05)
    node.destroy_node()


def spin_until(executor, predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Spin until predicate() holds or timeout_s of wall time passes; returns the predicate's value."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.02)
    return True
