"""A raw subscription that no executor waits on: its messages are taken when the node asks for them.

A node stepping on a timer (the controller at 200 Hz, `trigger: timer`) only needs its inputs at the
step. Taken in a callback of their own, each input message is one more wake-up of the executor per
step (DDS's listener queues an event, the main thread wakes, rclpy dispatches the callback): under a
CPU quota that is CPU the step lacks (docs/robot.md §6, "Fewer wake-ups per step"). A PolledSubscription
is an rcl subscription of the node (same topic resolution and remapping, visible in the graph and in
`count_subscribers`) kept out of the node's entity list, so the executor never sees it; `take_all()`
drains what DDS has kept for it (up to its QoS depth), oldest first, each message with the time it
arrived: the middleware's reception stamp, moved to the caller's clock by the time it waited.
"""
from __future__ import annotations

import time
from typing import Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.type_support import check_is_valid_msg_type


class PolledSubscription:
    """A subscription to `topic` whose serialized messages the owner takes with take_all()."""

    def __init__(self, node: Node, msg_type, topic: str, qos: QoSProfile) -> None:
        check_is_valid_msg_type(msg_type)   # also loads its type support
        self._msg_type = msg_type
        with node.handle:
            self._handle = _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())

    @property
    def topic_name(self) -> str:
        """The fully resolved topic (namespace and remapping applied)."""
        return self._handle.get_topic_name()

    def take_all(self, now_ns: Callable[[], int]) -> list[tuple[bytes, int]]:
        """[(serialized message, its arrival in ns on the clock `now_ns` reads)] of every message waiting.

        The arrival is the clock's reading after the messages are taken, less the time each waited since
        the middleware received it (rmw's `received_timestamp`, the system clock, read just before
        `now_ns()`): on the caller's clock, sim time included, never after the caller's now and never
        before the true arrival (a stall between the two readings can only make it later, as a late
        callback would). Without a usable reception stamp (none, or after the system clock's now) the
        message counts as arriving now.
        """
        taken = []
        with self._handle:
            while (message := self._handle.take_message(self._msg_type, True)) is not None:
                taken.append(message)
        if not taken:
            return []
        system_now_ns = time.time_ns()
        now = now_ns()
        arrivals = []
        for serialized, info in taken:
            received_ns = info.get('received_timestamp') or 0
            waited_ns = system_now_ns - received_ns if 0 < received_ns <= system_now_ns else 0
            arrivals.append((serialized, now - waited_ns))
        return arrivals

    def destroy(self) -> None:
        self._handle.destroy_when_not_in_use()
