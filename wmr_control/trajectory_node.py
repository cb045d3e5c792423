"""`trajectory_publisher`: publishes the time-parameterised reference (interfaces.md, docs/trajectories.md).

A thin adapter over `wmr_control.trajectories`: the parameters select and shape a trajectory, which is
sampled at `rate_hz` and published once on `trajectory` (MultiDOFJointTrajectory) and `planned_path`
(nav_msgs/Path), both reliable + transient_local + depth 1, so a subscriber that joins later still gets
the reference. Every parameter change is validated as a whole (a refused change keeps the old value and
the old reference and returns the reason) and an accepted one republishes.

A planner's path on `plan` (nav_msgs/Path in `frame_id`) replaces the reference: `path_smoothing`
smooths and times it from the robot's state (`odometry/filtered`, else `odom`), or splices it into the
reference being tracked at now + `plan.lead_time_s` (docs/trajectories.md "Planned paths"). A bad plan
is refused with the reason (log and diagnostics) and the previous reference stays.
"""
from __future__ import annotations

import array
import inspect
import sys
from typing import Any

import numpy as np

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_common import diagnostics
from wmr_common.node_runtime import run_nodes
from wmr_common.ros_params import on_parameter_change
from wmr_common.ros_time import NS_PER_S, ns_from_stamp
from wmr_control.geometry import quaternion_to_yaw
from wmr_control.path_smoothing import PlanLimits, Reference, StartState, active_at, plan_time, plan_trajectory, splice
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
from wmr_control.trajectory_msgs_codec import plan_to_xy, stamp_to_seconds, trajectory_to_msg, trajectory_to_path

NODE_NAME = 'trajectory_publisher'
REFERENCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
MIN_RATE_HZ = 50.0  # interfaces.md: at least 50 points per second
MAX_POINTS = 100_000  # about 18 MB of message: a longer reference is surely a mistake
PLANS_ONLY = 'none'   # `trajectory: none`: publish nothing until a plan arrives
PLAN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)   # matches Nav2's planner_server `plan` publisher
ODOMETRY_TOPICS = ('odometry/filtered', 'odom')   # the robot's state: the first one fresh enough
ODOMETRY_TIMEOUT_S = 0.5

# Shape parameters, declared as `<group>.<keyword>` with the library's defaults: group `circle`,
# `line`, `lemniscate` for the analytic shapes, `path` for the waypoint paths (room, corridor, a file).
SHAPE_GROUPS: dict[str, type] = {**ANALYTIC_TRAJECTORIES, 'path': WaypointPath}
SHARED_KEYWORDS = ('duration_s', 'waypoints')  # top-level parameters, not per group
PLAN_KEYWORDS = ('max_yaw_rate_step_rad_s',)    # of WaypointPath, set for planned paths only (`plan.*`)

DESCRIPTIONS = {
    'trajectory': f'one of {", ".join(TRAJECTORY_NAMES)}, the path of a waypoint .yaml file, or '
                  f'{PLANS_ONLY} (only plans received on `plan`)',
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
    'lead_time_s': 's, a new plan is spliced into the reference being tracked this long after it arrives',
    'simplify_tolerance_m': 'm, a plan is simplified to a polyline this close to its poses',
    'corner_deviation_m': 'm, a planned corner is rounded at most this far from its vertex',
    'min_corner_radius_m': 'm, the smallest corner radius of a planned path (its curvature bound)',
    'turn_rate_rad_s': 'rad/s, peak yaw rate of the turn on the spot that starts a plan from rest',
    'max_yaw_rate_step_rad_s': 'rad/s, largest step of the yaw rate where a planned path\'s curvature steps',
}
PLAN_PARAMETERS = {'plan.lead_time_s': 0.5, 'plan.simplify_tolerance_m': PlanLimits.simplify_tolerance_m,
                   'plan.corner_deviation_m': PlanLimits.corner_deviation_m,
                   'plan.min_corner_radius_m': PlanLimits.min_corner_radius_m,
                   'plan.turn_rate_rad_s': PlanLimits.turn_rate_rad_s,
                   'plan.max_yaw_rate_step_rad_s': PlanLimits.max_yaw_rate_step_rad_s}


def _shape_defaults(cls: type) -> dict[str, Any]:
    return {name: p.default for name, p in inspect.signature(cls).parameters.items()
            if name not in SHARED_KEYWORDS + PLAN_KEYWORDS}


PARAMETER_DEFAULTS: dict[str, Any] = {
    'trajectory': 'circle', 'duration_s': 0.0, 'start_time_s': 0.0, 'rate_hz': 100.0, 'frame_id': 'odom',
    'waypoints': [],
    **{f'{group}.{name}': float(value) for group, cls in SHAPE_GROUPS.items()
       for name, value in _shape_defaults(cls).items()},
    **PLAN_PARAMETERS,
}


def _flat_waypoints(value: Any) -> list[float]:
    if value is None:  # `waypoints: []` in a parameter file arrives untyped, as "not set"
        return []
    if not isinstance(value, (list, tuple, array.array)) or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise ValueError(f'waypoints must be a list of numbers [x0, y0, x1, y1, ...], got {value!r}')
    return list(value)


def trajectory_from_parameters(values: dict[str, Any]) -> Trajectory | None:
    """The trajectory the node's parameter values describe (None for `none`: plans only); ValueError
    with the reason if invalid."""
    name = values['trajectory']
    if not isinstance(name, str) or not name:
        raise ValueError(f'trajectory must be a non-empty string, got {name!r}')
    if name == PLANS_ONLY:
        return None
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


def plan_limits(values: dict[str, Any]) -> PlanLimits:
    """The limits of planned trajectories: the waypoint paths' speed limits and the `plan.*` tolerances."""
    return PlanLimits(**{name: values[f'path.{name}'] for name in
                         ('max_speed_m_s', 'max_accel_m_s2', 'max_lateral_accel_m_s2')},
                      **{name: values[f'plan.{name}'] for name in
                         ('simplify_tolerance_m', 'corner_deviation_m', 'min_corner_radius_m', 'turn_rate_rad_s',
                          'max_yaw_rate_step_rad_s')})


def check_parameters(values: dict[str, Any]) -> Trajectory | None:
    """Validate all parameter values together; returns the trajectory they describe (None: plans only)."""
    plan_limits(values)
    if require_number('plan.lead_time_s', values['plan.lead_time_s']) < 0:
        raise ValueError(f'plan.lead_time_s must be >= 0, got {values["plan.lead_time_s"]}')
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
    points = 0 if trajectory is None else trajectory.duration_s * rate_hz + 1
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
        self._current: Reference | None = None   # what was last published, for splicing a plan into it
        self._last_plan = None                   # positions of the last accepted plan
        self._odometry: dict[str, Odometry] = {}
        self.plans_accepted = self.plans_refused = 0
        self.create_subscription(Path, 'plan', self._on_plan, PLAN_QOS)
        for topic in ODOMETRY_TOPICS:
            self.create_subscription(Odometry, topic, lambda msg, topic=topic: self._odometry.__setitem__(topic, msg),
                                     qos_profile_sensor_data)
        self._status = diagnostics.status(DiagnosticStatus.WARN, NODE_NAME, 'starting', HARDWARE_ID, {})
        self.create_timer(1.0, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        on_parameter_change(self, lambda changes: check_parameters({**self._values(), **changes}))
        self.add_post_set_parameters_callback(self._republish_on_change)
        self.publish_reference()

    def _values(self) -> dict[str, Any]:
        return {name: self.get_parameter(name).value for name in PARAMETER_DEFAULTS}

    def _republish_on_change(self, changes: list) -> None:
        if any(p.name in PARAMETER_DEFAULTS and p.name not in PLAN_PARAMETERS for p in changes):
            self.publish_reference()

    def publish_reference(self) -> None:
        """Sample the configured trajectory and publish it on both topics (nothing for `none`)."""
        values = self._values()
        trajectory = check_parameters(values)
        if trajectory is None:
            self._status = diagnostics.status(DiagnosticStatus.OK, NODE_NAME, 'waiting for a plan', HARDWARE_ID, {
                'plans_accepted': self.plans_accepted, 'plans_refused': self.plans_refused})
            self._publish_diagnostics()
            return
        points = discretise(trajectory, values['rate_hz'])
        start_time_s = float(values['start_time_s'])
        self._last_plan = None   # the shape replaces any plan: the same plan again is a new one
        self._publish(Reference(points, start_time_s), values['trajectory'])

    def _publish(self, reference: Reference, what: str, detail: str = '') -> None:
        points, start_s, frame_id = reference.points, reference.start_s, self.get_parameter('frame_id').value
        self._trajectory_pub.publish(trajectory_to_msg(points, frame_id, start_s))
        self._path_pub.publish(trajectory_to_path(points, frame_id, start_s))
        self._current = reference
        duration_s = float(points.t[-1])
        summary = (f'published {what}: {len(points.t)} points over {duration_s:.3f} s, start {start_s:g} s, '
                   f'frame {frame_id}{detail}')
        self.get_logger().info(summary)
        self._status = diagnostics.status(DiagnosticStatus.OK, NODE_NAME, summary, HARDWARE_ID, {
            'trajectory': what, 'points': len(points.t), 'duration_s': f'{duration_s:.3f}',
            'plans_accepted': self.plans_accepted, 'plans_refused': self.plans_refused})
        self._publish_diagnostics()

    def _robot_state(self, now_s: float) -> StartState | None:
        """The robot's pose and forward speed from the freshest odometry (`odometry/filtered` first)."""
        frame_id = self.get_parameter('frame_id').value
        for topic in ODOMETRY_TOPICS:
            msg = self._odometry.get(topic)
            if msg is None or msg.header.frame_id != frame_id or now_s - ns_from_stamp(msg.header.stamp) / NS_PER_S > ODOMETRY_TIMEOUT_S:
                continue
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            return StartState(p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w), max(msg.twist.twist.linear.x, 0.0))
        return None

    def _on_plan(self, msg: Path) -> None:
        values = self._values()
        try:
            xy = plan_to_xy(msg, values['frame_id'])
            if self._last_plan is not None and np.array_equal(xy, self._last_plan):
                return   # the same plan again (a planner republishing it): the reference stays as it is
            now_s = self.get_clock().now().nanoseconds / NS_PER_S
            lead_time_s = float(values['plan.lead_time_s'])
            made_s = plan_time(stamp_to_seconds(msg.header.stamp), now_s, lead_time_s)
            limits = plan_limits(values)
            spliced = active_at(self._current, made_s)
            reference = splice(self._current, made_s, lead_time_s, float(values['rate_hz']),
                               lambda start: plan_trajectory(xy, start, limits), self._robot_state(now_s))
            if len(reference.points.t) > MAX_POINTS:
                raise ValueError(f'the trajectory would have {len(reference.points.t)} points, more than {MAX_POINTS}')
        except (ValueError, ArithmeticError) as error:   # arithmetic: a plan no check foresaw, refused all the same
            self.plans_refused += 1
            reason = f'plan refused ({len(msg.poses)} poses): {error}; the previous reference stays'
            self.get_logger().error(reason)
            self._status = diagnostics.status(DiagnosticStatus.WARN, NODE_NAME, reason, HARDWARE_ID, {
                'plans_accepted': self.plans_accepted, 'plans_refused': self.plans_refused})
            self._publish_diagnostics()
            return
        self.plans_accepted += 1
        self._last_plan = xy
        self._publish(reference, 'plan', f' ({len(xy)} poses, {"spliced at now + lead time" if spliced else "from the robot"})')

    def _publish_diagnostics(self) -> None:
        diagnostics.publish(self._diagnostics_pub, self.get_clock().now().to_msg(), self._status)


def main(args: list[str] | None = None) -> int:
    """Console entry point `trajectory_publisher`; accepts standard --ros-args."""
    return run_nodes(lambda: [TrajectoryPublisher()], args)


if __name__ == '__main__':
    sys.exit(main())
