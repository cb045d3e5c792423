"""A node that watches a run live and assembles it for wmr_bringup.metrics (the in-process metrics).

It keeps, per control step stamp t_k, the measured pose and twist (`ground_truth/odom` when a
simulator provides it, otherwise `odom`) and the command (`cmd_wheel_effort`); the references
received (`trajectory`) and the controller's `controller/reference` samples, which it publishes at
`debug_rate_hz` and on the first step of each reference. `reference` rebuilds the reference of every
step from those (metrics.rebuilt_reference), the state estimator's `odometry/filtered` is kept when
one runs, and `run()` joins them on equal stamps, exactly as `wmr analyze` does with a bag.
"""
from __future__ import annotations

import math
import time

from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.task import Future
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_bringup.metrics import Run, join_on_stamps, rebuilt_reference, stamped_odometry_row
from wmr_common.cdr_messages import joint_state_from_cdr
from wmr_common.wheel_command import wheel_torques_from_command
from wmr_control.trajectory_msgs_codec import points_from_cdr

REBUILD_PERIOD_S = 0.25


def _keep_row(rows: dict[int, tuple], serialized: bytes, pose_only: bool = False) -> None:
    """rows[stamp] = metrics.pose_twist_row of a serialized Odometry (its pose alone if pose_only);
    a malformed message is dropped, as every consumer of the run drops it."""
    try:
        stamp_ns, row = stamped_odometry_row(serialized, pose_only)
    except ValueError:
        return
    rows[stamp_ns] = row


class RunMonitor(Node):
    """Collects a run's measurement, command and reference by stamp."""

    def __init__(self, measured_topic: str = 'ground_truth/odom', **node_kwargs) -> None:
        super().__init__('run_monitor', **node_kwargs)
        self.measured: dict[int, tuple] = {}
        self.command: dict[int, tuple] = {}
        self.markers: dict[int, tuple] = {}          # controller/reference samples by stamp
        self.trajectories: list[tuple[int | None, object]] = []   # (start stamp ns or None, DensePoints)
        self.unexplained_markers = 0
        self._cache_key, self._reference, self._rebuilt_at = None, {}, -math.inf
        self.estimate: dict[int, tuple] = {}
        self.end = Future()    # completed once the run's last step is seen (watch_for_end)
        self._end_ns, self._end_any_later = None, False
        qos = QoSProfile(depth=1000)
        # raw, decoded field by field (wmr_common/cdr_messages.py): one message per step on each topic
        self.create_subscription(Odometry, 'odometry/filtered', self._on_estimate, qos, raw=True)
        self.create_subscription(Odometry, measured_topic, self._on_measured, qos, raw=True)
        self.create_subscription(JointState, 'cmd_wheel_effort', self._on_command, qos, raw=True)
        self.create_subscription(Odometry, 'controller/reference', self._on_marker, qos, raw=True)
        self.create_subscription(MultiDOFJointTrajectory, 'trajectory', self._on_trajectory,
                                 QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL), raw=True)

    def watch_for_end(self, end_ns: int, any_later: bool = False) -> None:
        """Complete `end` once the measurement and the command of step end_ns are in (any_later: once
        any measurement at or after end_ns is: an observer in another process may lose messages)."""
        self._end_ns, self._end_any_later = end_ns, any_later
        self._check_end()

    def at_end(self) -> bool:
        end_ns = self._end_ns
        if end_ns is None:
            return False
        if self._end_any_later:
            return max(self.measured, default=-1) >= end_ns
        return end_ns in self.command and end_ns in self.measured

    def _check_end(self) -> None:
        if not self.end.done() and self.at_end():
            self.end.set_result(True)

    def _on_measured(self, serialized: bytes) -> None:
        _keep_row(self.measured, serialized)
        if self._end_ns is not None:
            self._check_end()

    def _on_estimate(self, serialized: bytes) -> None:
        _keep_row(self.estimate, serialized)

    def _on_command(self, serialized: bytes) -> None:
        try:
            msg = joint_state_from_cdr(serialized)
            self.command[msg.stamp_ns] = wheel_torques_from_command(msg)
        except ValueError:
            return   # not a wheel command: sim_stub and the bridge refuse it too
        if self._end_ns is not None:
            self._check_end()

    def _on_marker(self, serialized: bytes) -> None:
        _keep_row(self.markers, serialized, pose_only=True)

    def _on_trajectory(self, serialized: bytes) -> None:
        try:   # decoded as the controller decodes it
            start_ns, points = points_from_cdr(serialized)
            self.trajectories.append((start_ns or None, points))
        except ValueError:
            pass   # the controller refuses it too

    def rebuild(self) -> dict[int, tuple]:
        """The reference at each commanded stamp, rebuilt now."""
        self._reference, self.unexplained_markers = rebuilt_reference(self.trajectories, self.markers, self.command)
        self._cache_key, self._rebuilt_at = (len(self.command), len(self.markers), len(self.trajectories)), time.monotonic()
        return self._reference

    @property
    def reference(self) -> dict[int, tuple]:
        """The reference at each commanded stamp, for polling while the run goes on: rebuilt when new
        steps came in, at most every REBUILD_PERIOD_S (a rebuild goes over the whole run)."""
        key = (len(self.command), len(self.markers), len(self.trajectories))
        if key != self._cache_key and time.monotonic() - self._rebuilt_at >= REBUILD_PERIOD_S:
            self.rebuild()
        return self._reference

    def run(self, start_ns: int | None = None) -> Run:
        return join_on_stamps(self.measured, self.rebuild(), self.command, start_ns)
