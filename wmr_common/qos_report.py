"""Publishers a subscription cannot hear: rmw's requested-incompatible-QoS event, counted and reported.

A publisher whose QoS cannot reach a subscription delivers nothing, and neither side gets an error: a
best-effort localiser (many motion-capture and some SLAM drivers) on a reliable input, a volatile
`trajectory` or `estop` publisher (a script's default QoS) on a transient_local one. rclpy's default
handler logs one line per discovery, under the node's other output; `IncompatibleQos` keeps each topic's
count and last incompatible policy for the node's diagnostics (docs/interfaces.md "QoS of the inputs").
"""
from __future__ import annotations

from rclpy.event_handler import QoSRequestedIncompatibleQoSInfo, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_policy_name_from_kind


class IncompatibleQos:
    """The incompatible publishers seen by a node's subscriptions: {topic: (publishers so far, policy)}."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self.topics: dict[str, tuple[int, str]] = {}

    def callbacks(self, topic: str, profile: QoSProfile) -> SubscriptionEventCallbacks:
        """event_callbacks for the subscription to `topic` (as the node names it) with `profile`."""
        name = self._node.resolve_topic_name(topic)
        wanted = f'{profile.reliability.name.lower()}, {profile.durability.name.lower()}'

        def on_incompatible(event: QoSRequestedIncompatibleQoSInfo) -> None:
            policy = qos_policy_name_from_kind(event.last_policy_kind)
            self.topics[name] = (event.total_count, policy)
            self._node.get_logger().error(
                f'{name}: a publisher offers QoS this subscription ({wanted}) cannot take ({policy}): none of its '
                f'messages arrive; publish {wanted} ({event.total_count} such publisher(s) so far)')
        return SubscriptionEventCallbacks(incompatible_qos=on_incompatible)

    def has(self, topic: str) -> bool:
        """Whether an incompatible publisher has been seen on `topic` (as the node names it)."""
        return self._node.resolve_topic_name(topic) in self.topics

    def summary(self) -> str:
        """'' or, per topic, how many incompatible publishers it has seen and the last policy at fault."""
        return '; '.join(f'{name}: {count} publisher(s) with incompatible {policy}'
                         for name, (count, policy) in sorted(self.topics.items()))
