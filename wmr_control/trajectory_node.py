"""`trajectory_publisher`: publishes the time-parameterised reference (interfaces.md, docs/trajectories.md).

A thin adapter over `wmr_control.trajectories`: the parameters select and shape a trajectory, which is
sampled at `rate_hz` and published once on `trajectory` (MultiDOFJointTrajectory) and `planned_path`
(nav_msgs/Path), both reliable + transient_local + depth 1, so a subscriber that joins later still gets
the reference. Every parameter change is validated as a whole (a refused change keeps the old value and
the old reference and returns the reason) and an accepted one republishes.
"""
from __future__ import annotations

import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_common import diagnostics
from wmr_common.node_runtime import run_nodes
from wmr_common.parameters import FLOAT, FLOAT_LIST, STR, Param, Schema, group_values
from wmr_common.ros_params import NodeParameters
from wmr_control.trajectories import (
    ANALYTIC_TRAJECTORIES,
    TRAJECTORY_NAMES,
    Trajectory,
    WaypointPath,
    discretise,
    make_trajectory,
    trajectory_class,
    waypoints_from_flat,
)
from wmr_control.trajectory_msgs_codec import trajectory_to_msg, trajectory_to_path

NODE_NAME = 'trajectory_publisher'
REFERENCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
MIN_RATE_HZ = 50.0  # interfaces.md: at least 50 points per second
MAX_RATE_HZ = 10_000.0
MAX_POINTS = 100_000  # about 18 MB of message: a longer reference is surely a mistake

# Shape parameters, declared as `<group>.<keyword>` from the classes' tables: group `circle`, `line`,
# `lemniscate` for the analytic shapes, `path` for the waypoint paths (room, corridor, a file).
SHAPE_GROUPS: dict[str, type] = {**ANALYTIC_TRAJECTORIES, 'path': WaypointPath}


def trajectory_from_parameters(values: dict[str, Any]) -> Trajectory:
    """The trajectory the node's (validated) parameter values describe; ValueError with the reason."""
    name, duration_s = values['trajectory'], values['duration_s']
    waypoints = waypoints_from_flat(values['waypoints'])
    cls = trajectory_class(name)
    group = 'path' if cls is WaypointPath else name
    kwargs = group_values(values, f'{group}.')
    if cls is WaypointPath:
        if duration_s != 0:
            raise ValueError(f'duration_s must be 0 for the waypoint path {name!r}: its speed profile '
                             f'sets the duration, got {duration_s}')
        if waypoints:
            kwargs['waypoints'] = waypoints
    elif duration_s > 0:
        kwargs['duration_s'] = duration_s
    try:
        return make_trajectory(name, **kwargs)
    except ValueError as error:
        raise ValueError(f'{name}: {error}') from None


def check_parameters(values: dict[str, Any]) -> Trajectory:
    """The trajectory the values describe, refused when it would have too many points."""
    trajectory = trajectory_from_parameters(values)
    points = trajectory.duration_s * values['rate_hz'] + 1
    if points > MAX_POINTS:
        raise ValueError(f'{trajectory.duration_s:g} s at {values["rate_hz"]:g} Hz makes {points:.0f} points, '
                         f'more than {MAX_POINTS}')
    return trajectory


PARAMETERS = Schema(NODE_NAME, (
    Param('trajectory', STR, 'circle', f'one of {", ".join(TRAJECTORY_NAMES)}, or the path of a waypoint .yaml file',
          non_empty=True, dynamic=True),
    Param('duration_s', FLOAT, 0.0, "0: the trajectory's own (circle 60, line 30, lemniscate 40); must be 0 for a "
          'waypoint path, whose speed profile fixes it', 's', ge=0, dynamic=True),
    Param('start_time_s', FLOAT, 0.0, 'header.stamp of the reference; 0: start when received', 's', ge=0,
          dynamic=True),
    Param('rate_hz', FLOAT, 100.0, f'points per second of the published reference; at most {MAX_POINTS:,} points '
          'per reference', 'Hz', ge=MIN_RATE_HZ,
          le=MAX_RATE_HZ, dynamic=True),
    Param('frame_id', STR, 'odom', 'world frame of the reference', non_empty=True, dynamic=True),
    Param('waypoints', FLOAT_LIST, (), "[x0, y0, x1, y1, ...] replacing the waypoint file; empty: the file's", 'm',
          dynamic=True),
    *(p.prefixed(f'{group}.') for group, cls in SHAPE_GROUPS.items() for p in cls.PARAMETERS),
), checks=(check_parameters,))
"""The trajectory_publisher's parameters (docs/trajectories.md)."""


HARDWARE_ID = 'wmr_trajectory_publisher'


class TrajectoryPublisher(Node):
    """Publishes the reference on `trajectory` and `planned_path` (latched) and on every accepted change."""

    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        self.parameters = NodeParameters(self, PARAMETERS, apply=lambda values, changed: self.publish_reference())
        self._trajectory_pub = self.create_publisher(MultiDOFJointTrajectory, 'trajectory', REFERENCE_QOS)
        self._path_pub = self.create_publisher(Path, 'planned_path', REFERENCE_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', QoSProfile(depth=10))
        self._status = diagnostics.status(DiagnosticStatus.WARN, NODE_NAME, 'starting', HARDWARE_ID, {})
        self.create_timer(1.0, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.publish_reference()

    def publish_reference(self) -> None:
        """Sample the current trajectory and publish it on both topics."""
        values = self.parameters.values
        trajectory = check_parameters(values)
        points = discretise(trajectory, values['rate_hz'])
        frame_id, start_time_s = values['frame_id'], float(values['start_time_s'])
        self._trajectory_pub.publish(trajectory_to_msg(points, frame_id, start_time_s))
        self._path_pub.publish(trajectory_to_path(points, frame_id, start_time_s))
        summary = (f'published {values["trajectory"]}: {len(points.t)} points over '
                   f'{trajectory.duration_s:.3f} s, start {start_time_s:g} s, frame {frame_id}')
        self.get_logger().info(summary)
        self._status = diagnostics.status(DiagnosticStatus.OK, NODE_NAME, summary, HARDWARE_ID, {
            'trajectory': values['trajectory'], 'points': len(points.t), 'duration_s': f'{trajectory.duration_s:.3f}'})
        self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        diagnostics.publish(self._diagnostics_pub, self.get_clock().now().to_msg(), self._status)


def main(args: list[str] | None = None) -> int:
    """Console entry point `trajectory_publisher`; accepts standard --ros-args."""
    return run_nodes(lambda: [TrajectoryPublisher()], args)


if __name__ == '__main__':
    sys.exit(main())
