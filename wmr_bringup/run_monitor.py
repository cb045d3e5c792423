"""A node that watches a run live and assembles it for wmr_bringup.metrics (the in-process metrics).

It keeps, per control step stamp t_k, the measured pose and twist (`ground_truth/odom` when a
simulator provides it, otherwise `odom`), the reference (`controller/reference`) and the command
(`cmd_wheel_effort`), and the state estimator's `odometry/filtered` when one runs; `run()` joins them on equal stamps, exactly as `wmr analyze` does with a bag.
"""
from __future__ import annotations

from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from wmr_bringup.metrics import Run, join_on_stamps, pose_twist_row
from wmr_common.ros_time import ns_from_stamp
from wmr_common.wheel_command import wheel_torques_from_command


class RunMonitor(Node):
    """Collects a run's measurement, reference and command by stamp."""

    def __init__(self, measured_topic: str = 'ground_truth/odom', **node_kwargs) -> None:
        super().__init__('run_monitor', **node_kwargs)
        self.measured: dict[int, tuple] = {}
        self.reference: dict[int, tuple] = {}
        self.command: dict[int, tuple] = {}
        self.estimate: dict[int, tuple] = {}
        qos = QoSProfile(depth=1000)
        self.create_subscription(Odometry, 'odometry/filtered', self._on_estimate, qos)
        self.create_subscription(Odometry, measured_topic, self._on_measured, qos)
        self.create_subscription(Odometry, 'controller/reference', self._on_reference, qos)
        self.create_subscription(JointState, 'cmd_wheel_effort', self._on_command, qos)

    def _on_measured(self, msg: Odometry) -> None:
        self.measured[ns_from_stamp(msg.header.stamp)] = pose_twist_row(msg)

    def _on_estimate(self, msg: Odometry) -> None:
        self.estimate[ns_from_stamp(msg.header.stamp)] = pose_twist_row(msg)

    def _on_reference(self, msg: Odometry) -> None:
        self.reference[ns_from_stamp(msg.header.stamp)] = pose_twist_row(msg)[:3]

    def _on_command(self, msg: JointState) -> None:
        try:
            self.command[ns_from_stamp(msg.header.stamp)] = wheel_torques_from_command(msg)
        except ValueError:
            pass   # not a wheel command: sim_stub and the bridge refuse it too

    def run(self, start_ns: int | None = None) -> Run:
        return join_on_stamps(self.measured, self.reference, self.command, start_ns)
