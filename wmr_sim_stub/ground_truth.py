"""The simulated robot's true state on ROS, `ground_truth/odom` (nav_msgs/Odometry, odom -> base_link).

sim_stub publishes it at every lockstep step; `mock_board --ground-truth` publishes it through
`GroundTruthPublisher`, a thin rclpy adapter beside the ROS-free board loop, so that a recorder in the
mock-hardware graph records the truth and `wmr analyze` scores against it, as it does a simulation
(docs/hw_bridge.md, "Ground truth"; docs/estimation.md §7).
"""
from __future__ import annotations

import math
from typing import Sequence

import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions

from wmr_common.cdr_messages import OdometryEncoder
from wmr_control.geometry import PoseTwist, yaw_to_quaternion

TOPIC = 'ground_truth/odom'
DEFAULT_RATE_HZ = 200.0   # the controller's rate: `wmr analyze` interpolates the truth at every control step


def odometry_to_cdr(encoder: OdometryEncoder, stamp_ns: int, reading: PoseTwist) -> bytes:
    """The serialized Odometry of a reading: stamp, pose, body twist (linear.y = the lateral slip speed η̇;
    z and the roll and pitch rates zero), for a raw publish."""
    return encoder.encode(stamp_ns, reading.x, reading.y, 0.0, *yaw_to_quaternion(reading.yaw),
                          reading.v, reading.lateral_speed, 0.0, 0.0, 0.0, reading.omega)


class GroundTruthPublisher:
    """A node `mock_board` (own rclpy context, no signal handlers: the board process keeps its own)
    with one publisher; `offer()` publishes at most once per 1/rate_hz of simulated time.

    Stamps are on the host's ROS clock (wall time, the clock hw_bridge maps the board's telemetry to):
    the state at simulated time t_sim, read when the board's clock says board_now_s, is stamped
    now − (board_now_s − t_sim), so a board loop that runs late does not shift the truth in time.
    """

    def __init__(self, namespace: str = '', rate_hz: float = DEFAULT_RATE_HZ,
                 ros_args: Sequence[str] | None = None) -> None:
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f'ground truth rate must be a positive number of Hz, got {rate_hz!r}')
        self.period_s = 1.0 / rate_hz
        self.context = Context()
        rclpy.init(args=list(ros_args or []), context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            self.node = Node('mock_board', namespace=namespace, context=self.context)
        except Exception:
            rclpy.try_shutdown(context=self.context)
            raise
        self.publisher = self.node.create_publisher(Odometry, TOPIC, QoSProfile(depth=10))
        self.encoder = OdometryEncoder('odom', 'base_link')
        self._next_s = -math.inf
        self.published = 0

    def offer(self, truth: PoseTwist, t_sim_s: float, board_now_s: float) -> bool:
        """Publish the state at simulated time t_sim_s if a period has passed since the last one."""
        if t_sim_s < self._next_s:
            return False
        late = self.period_s <= t_sim_s - self._next_s   # catching up: restart the grid here
        self._next_s = (t_sim_s if late else self._next_s) + self.period_s
        now_ns = self.node.get_clock().now().nanoseconds
        self.publisher.publish(odometry_to_cdr(self.encoder, now_ns - round((board_now_s - t_sim_s) * 1e9), truth))
        self.published += 1
        return True

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
