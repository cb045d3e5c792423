"""`trajectory_publisher`: publishes the time-parameterised reference (interfaces.md, docs/trajectories.md).

A thin adapter over `wmr_control.trajectories`: the parameters select and shape a trajectory, which is
sampled at `rate_hz` and published once on `trajectory` (MultiDOFJointTrajectory) and `planned_path`
(nav_msgs/Path), both reliable + transient_local + depth 1, so a subscriber that joins later still gets
the reference. Every parameter change is validated as a whole (a refused change keeps the old value and
the old reference and returns the reason) and an accepted one republishes.
"""
from __future__ import annotations

import array
import inspect
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Path
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_common import diagnostics
from wmr_common.node_runtime import run_nodes
from wmr_common.ros_params import on_parameter_change
from wmr_control.trajectories import (
    ANALYTIC_TRAJECTORIES,
    TRAJECTORY_NAMES,
    Trajectory,
    WaypointPath,
    discretise,
    make_trajectory,
    require_number,
    trajectory_class,
    waypoints_from_flat,
)
from wmr_control.trajectory_msgs_codec import trajectory_to_msg, trajectory_to_path

NODE_NAME = 'trajectory_publisher'
REFERENCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
MIN_RATE_HZ = 50.0  # interfaces.md: at least 50 points per second
MAX_POINTS = 100_000  # about 18 MB of message: a longer reference is surely a mistake

# Shape parameters, declared as `<group>.<keyword>` with the library's defaults: group `circle`,
# `line`, `lemniscate` for the analytic shapes, `path` for the waypoint paths (room, corridor, a file).
SHAPE_GROUPS: dict[str, type] = {**ANALYTIC_TRAJECTORIES, 'path': WaypointPath}
SHARED_KEYWORDS = ('duration_s', 'waypoints')  # top-level parameters, not per group

DESCRIPTIONS = {
    'trajectory': f'one of {", ".join(TRAJECTORY_NAMES)}, or the path of a waypoint .yaml file',
    'duration_s': 's; 0: the trajectory\'s own (circle 60, line 30, lemniscate 40); must be 0 for a '
                  'waypoint path, whose speed profile fixes it',
    'start_time_s': 's, header.stamp of the reference; 0: start when received',
    'rate_hz': f'points per second of the published reference, >= {MIN_RATE_HZ:g}',
    'frame_id': 'world frame of the reference',
    'waypoints': 'm, [x0, y0, x1, y1, ...] replacing the waypoint file; empty: the file\'s',
    'radius_m': 'm, circle radius', 'period_s': 's, time of one lap',
    'centre_x_m': 'm, centre x', 'centre_y_m': 'm, centre y',
    'start_x_m': 'm, start x', 'start_y_m': 'm, start y', 'heading_rad': 'rad, direction of travel',
    'speed_m_s': 'm/s, constant speed',
    'amplitude_x_m': 'm, half-width in x', 'amplitude_y_m': 'm, half-height in y',
    'corner_radius_m': 'm, radius of the arc fillet at each waypoint',
    'max_speed_m_s': 'm/s, speed limit', 'max_accel_m_s2': 'm/s^2, longitudinal acceleration limit',
    'max_lateral_accel_m_s2': 'm/s^2, limit of v^2 * curvature',
    'start_speed_m_s': 'm/s, speed at the first waypoint', 'end_speed_m_s': 'm/s, speed at the last waypoint',
}


def _shape_defaults(cls: type) -> dict[str, Any]:
    return {name: p.default for name, p in inspect.signature(cls).parameters.items()
            if name not in SHARED_KEYWORDS}


PARAMETER_DEFAULTS: dict[str, Any] = {
    'trajectory': 'circle', 'duration_s': 0.0, 'start_time_s': 0.0, 'rate_hz': 100.0, 'frame_id': 'odom',
    'waypoints': [],
    **{f'{group}.{name}': float(value) for group, cls in SHAPE_GROUPS.items()
       for name, value in _shape_defaults(cls).items()},
}


def _flat_waypoints(value: Any) -> list[float]:
    if value is None:  # `waypoints: []` in a parameter file arrives untyped, as "not set"
        return []
    if not isinstance(value, (list, tuple, array.array)) or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise ValueError(f'waypoints must be a list of numbers [x0, y0, x1, y1, ...], got {value!r}')
    return list(value)


def trajectory_from_parameters(values: dict[str, Any]) -> Trajectory:
    """The trajectory the node's parameter values describe; ValueError with the reason if invalid."""
    name = values['trajectory']
    if not isinstance(name, str) or not name:
        raise ValueError(f'trajectory must be a non-empty string, got {name!r}')
    duration_s = require_number('duration_s', values['duration_s'])
    if duration_s < 0:
        raise ValueError(f'duration_s must be >= 0 (0: the trajectory\'s own), got {duration_s}')
    waypoints = waypoints_from_flat(_flat_waypoints(values['waypoints']))
    cls = trajectory_class(name)
    group = 'path' if cls is WaypointPath else name
    kwargs = {key: values[f'{group}.{key}'] for key in _shape_defaults(cls)}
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
    """Validate all parameter values together; returns the trajectory they describe."""
    frame_id = values['frame_id']
    if not isinstance(frame_id, str) or not frame_id:
        raise ValueError(f'frame_id must be a non-empty string, got {frame_id!r}')
    if require_number('start_time_s', values['start_time_s']) < 0:
        raise ValueError(f'start_time_s must be >= 0, got {values["start_time_s"]}')
    rate_hz = require_number('rate_hz', values['rate_hz'])
    if rate_hz < MIN_RATE_HZ:
        raise ValueError(f'rate_hz must be >= {MIN_RATE_HZ:g} (the contract\'s minimum point density), '
                         f'got {rate_hz}')
    trajectory = trajectory_from_parameters(values)
    points = trajectory.duration_s * rate_hz + 1
    if points > MAX_POINTS:
        raise ValueError(f'{trajectory.duration_s:g} s at {rate_hz:g} Hz makes {points:.0f} points, '
                         f'more than {MAX_POINTS}')
    return trajectory


HARDWARE_ID = 'wmr_trajectory_publisher'


class TrajectoryPublisher(Node):
    """Publishes the reference on `trajectory` and `planned_path` (latched) and on every accepted change."""

    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        for name, default in PARAMETER_DEFAULTS.items():
            dynamic = not isinstance(default, str)  # numbers: accept 5 as well as 5.0
            self.declare_parameter(name, default, ParameterDescriptor(
                description=DESCRIPTIONS[name.rpartition('.')[2]], dynamic_typing=dynamic))
        try:
            check_parameters(self._values())
        except ValueError as error:
            self.destroy_node()
            raise ValueError(f'{NODE_NAME}: invalid parameters: {error}') from None
        self._trajectory_pub = self.create_publisher(MultiDOFJointTrajectory, 'trajectory', REFERENCE_QOS)
        self._path_pub = self.create_publisher(Path, 'planned_path', REFERENCE_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', QoSProfile(depth=10))
        self._status = diagnostics.status(DiagnosticStatus.WARN, NODE_NAME, 'starting', HARDWARE_ID, {})
        self.create_timer(1.0, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        on_parameter_change(self, lambda changes: check_parameters({**self._values(), **changes}))
        self.add_post_set_parameters_callback(self._republish_on_change)
        self.publish_reference()

    def _values(self) -> dict[str, Any]:
        return {name: self.get_parameter(name).value for name in PARAMETER_DEFAULTS}

    def _republish_on_change(self, changes: list) -> None:
        if any(p.name in PARAMETER_DEFAULTS for p in changes):
            self.publish_reference()

    def publish_reference(self) -> None:
        """Sample the current trajectory and publish it on both topics."""
        values = self._values()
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
