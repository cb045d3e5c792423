"""A node that watches a run live and assembles it for wmr_bringup.metrics (the in-process metrics).

It keeps, per control step stamp t_k, the measured pose and twist (`ground_truth/odom` when a
simulator provides it, otherwise `odom`), the reference (`controller/reference`) and the command
(`cmd_wheel_effort`); `run()` joins them on equal stamps, exactly as `wmr analyze` does with a bag.
"""
from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from wmr_bringup.metrics import Run
from wmr_bringup.ros_time import NS_PER_S, ns_from_stamp
from wmr_control.geometry import quaternion_to_yaw


def pose_twist_row(msg: Odometry) -> tuple[float, float, float, float, float]:
    """(x, y, yaw, v, lateral speed) of an Odometry message."""
    p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    return p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w), t.linear.x, t.linear.y


def join_on_stamps(measured: dict, reference: dict, command: dict, start_ns: int | None = None) -> Run:
    """A Run from {stamp_ns: row} maps: measured (x, y, yaw, v, η̇), reference (x_d, y_d, yaw_d), command (τ_l, τ_r).

    Only stamps present in all three are kept; t counts from start_ns (default: the first kept stamp).
    """
    stamps = sorted(set(measured) & set(reference) & set(command))
    if len(stamps) < 2:
        raise ValueError(f'fewer than 2 control steps with measurement, reference and command '
                         f'({len(measured)} measured, {len(reference)} reference, {len(command)} commands)')
    origin = stamps[0] if start_ns is None else start_ns
    m = np.array([measured[s] for s in stamps], dtype=float)
    r = np.array([reference[s] for s in stamps], dtype=float)
    c = np.array([command[s] for s in stamps], dtype=float)
    t = (np.array(stamps, dtype=np.int64) - origin) / NS_PER_S
    return Run(t, m[:, 0], m[:, 1], m[:, 2], m[:, 3], m[:, 4], r[:, 0], r[:, 1], r[:, 2], c[:, 0], c[:, 1])


class RunMonitor(Node):
    """Collects a run's measurement, reference and command by stamp."""

    def __init__(self, measured_topic: str = 'ground_truth/odom', **node_kwargs) -> None:
        super().__init__('run_monitor', **node_kwargs)
        self.measured: dict[int, tuple] = {}
        self.reference: dict[int, tuple] = {}
        self.command: dict[int, tuple] = {}
        qos = QoSProfile(depth=1000)
        self.create_subscription(Odometry, measured_topic, self._on_measured, qos)
        self.create_subscription(Odometry, 'controller/reference', self._on_reference, qos)
        self.create_subscription(JointState, 'cmd_wheel_effort', self._on_command, qos)

    def _on_measured(self, msg: Odometry) -> None:
        self.measured[ns_from_stamp(msg.header.stamp)] = pose_twist_row(msg)

    def _on_reference(self, msg: Odometry) -> None:
        self.reference[ns_from_stamp(msg.header.stamp)] = pose_twist_row(msg)[:3]

    def _on_command(self, msg: JointState) -> None:
        if len(msg.effort) >= 2:
            self.command[ns_from_stamp(msg.header.stamp)] = (msg.effort[0], msg.effort[1])

    def run(self, start_ns: int | None = None) -> Run:
        return join_on_stamps(self.measured, self.reference, self.command, start_ns)
