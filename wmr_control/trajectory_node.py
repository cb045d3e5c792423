"""`trajectory_publisher`: publishes the time-parameterised reference (interfaces.md, docs/trajectories.md).

A thin adapter over `wmr_control.trajectories`: the parameters select and shape a trajectory, which is
sampled at `rate_hz` and published once on `trajectory` (MultiDOFJointTrajectory) and `planned_path`
(nav_msgs/Path), both reliable + transient_local + depth 1, so a subscriber that joins later still gets
the reference. Every parameter change is validated as a whole (a refused change keeps the old value and
the old reference and returns the reason) and an accepted one republishes.

A planner's path on `plan` (nav_msgs/Path in `frame_id`) replaces the reference: `path_smoothing`
smooths and times it from the robot's state (`odometry/filtered`, else `odom`), or splices it into the
reference being tracked at now + `plan.lead_time_s`, published stamped with the splice time
(docs/trajectories.md "Planned paths"). A bad plan
is refused with the reason (log and diagnostics) and the previous reference stays.
"""
from __future__ import annotations

import sys
from typing import Any

import numpy as np

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_common import diagnostics
from wmr_common.cdr_messages import odometry_from_cdr
from wmr_common.node_runtime import run_nodes
from wmr_common.parameters import BOOL, FLOAT, FLOAT_LIST, STR, Param, Schema, group_values
from wmr_common.ros_params import NodeParameters
from wmr_common.ros_time import NS_PER_S
from wmr_control.geometry import quaternion_to_yaw
from wmr_control.path_smoothing import PLAN_PARAMETERS, PlanLimits, Reference, StartState, active_at, plan_time, plan_trajectory, splice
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
from wmr_control.trajectory_msgs_codec import path_to_cdr, plan_from_cdr, plan_pose_count, points_to_cdr

NODE_NAME = 'trajectory_publisher'
REFERENCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
MIN_RATE_HZ = 50.0  # interfaces.md: at least 50 points per second
MAX_RATE_HZ = 10_000.0
MAX_POINTS = 100_000  # about 18 MB of message: a longer reference is surely a mistake
PLANS_ONLY = 'none'   # `trajectory: none`: publish nothing until a plan arrives
PLAN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)   # matches Nav2's planner_server `plan` publisher
ODOMETRY_TOPICS = ('odometry/filtered', 'odom')   # the robot's state: the first one fresh enough
ODOMETRY_TIMEOUT_S = 0.5

# Shape parameters, declared as `<group>.<keyword>` from the classes' tables: group `circle`, `line`,
# `lemniscate` for the analytic shapes, `path` for the waypoint paths (room, corridor, a file).
SHAPE_GROUPS: dict[str, type] = {**ANALYTIC_TRAJECTORIES, 'path': WaypointPath}


def trajectory_from_parameters(values: dict[str, Any]) -> Trajectory | None:
    """The trajectory the node's (validated) parameter values describe (None for `none`: plans only);
    ValueError with the reason."""
    name, duration_s = values['trajectory'], values['duration_s']
    if name == PLANS_ONLY:
        return None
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


def plan_limits(values: dict[str, Any]) -> PlanLimits:
    """The limits of planned trajectories: the waypoint paths' speed limits and the `plan.*` tolerances."""
    plan = group_values(values, 'plan.')
    del plan['lead_time_s']
    return PlanLimits(**{name: values[f'path.{name}'] for name in
                         ('max_speed_m_s', 'max_accel_m_s2', 'max_lateral_accel_m_s2')}, **plan)


def check_parameters(values: dict[str, Any]) -> Trajectory | None:
    """The trajectory the values describe (None: plans only), refused when it would have too many points."""
    plan_limits(values)
    trajectory = trajectory_from_parameters(values)
    points = 0 if trajectory is None else trajectory.duration_s * values['rate_hz'] + 1
    if points > MAX_POINTS:
        raise ValueError(f'{trajectory.duration_s:g} s at {values["rate_hz"]:g} Hz makes {points:.0f} points, '
                         f'more than {MAX_POINTS}')
    return trajectory


PARAMETERS = Schema(NODE_NAME, (
    Param('trajectory', STR, 'circle', f'one of {", ".join(TRAJECTORY_NAMES)}, the path of a waypoint .yaml file, or '
          f'{PLANS_ONLY} (only plans received on `plan`)', non_empty=True, dynamic=True),
    Param('duration_s', FLOAT, 0.0, "0: the trajectory's own (circle 60, line 30, lemniscate 40); must be 0 for a "
          'waypoint path, whose speed profile fixes it', 's', ge=0, dynamic=True),
    Param('start_time_s', FLOAT, 0.0, 'header.stamp of the reference; 0: start when received', 's', ge=0,
          le=2 ** 31 - 1, dynamic=True),   # builtin_interfaces/Time sec is an int32
    Param('rate_hz', FLOAT, 100.0, f'points per second of the published reference; at most {MAX_POINTS:,} points '
          'per reference', 'Hz', ge=MIN_RATE_HZ, le=MAX_RATE_HZ, dynamic=True),
    Param('frame_id', STR, 'odom', 'world frame of the reference (and of the plans it takes)', non_empty=True,
          dynamic=True),
    Param('waypoints', FLOAT_LIST, (), "[x0, y0, x1, y1, ...] replacing the waypoint file; empty: the file's", 'm',
          dynamic=True),
    *(p.prefixed(f'{group}.') for group, cls in SHAPE_GROUPS.items() for p in cls.PARAMETERS),
    Param('plans', BOOL, True, 'take plans on `plan` (and follow `odometry/filtered` and `odom` for them); false: '
          'neither subscription (a lockstep `wmr run`, which no planner can join: docs/simulator.md "Speed")'),
    Param('plan.lead_time_s', FLOAT, 0.5, 'a new plan is spliced into the reference being tracked this long after it '
          'arrives', 's', ge=0, le=10.0, dynamic=True),
    *PLAN_PARAMETERS,
), checks=(check_parameters,))
"""The trajectory_publisher's parameters (docs/trajectories.md)."""


HARDWARE_ID = 'wmr_trajectory_publisher'


class TrajectoryPublisher(Node):
    """Publishes the reference on `trajectory` and `planned_path` (latched) and on every accepted change."""

    def __init__(self, **node_options: Any) -> None:
        super().__init__(NODE_NAME, **node_options)
        self.parameters = NodeParameters(self, PARAMETERS, apply=self._republish_on_change)
        self._trajectory_pub = self.create_publisher(MultiDOFJointTrajectory, 'trajectory', REFERENCE_QOS)
        self._path_pub = self.create_publisher(Path, 'planned_path', REFERENCE_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', QoSProfile(depth=10))
        self._current: Reference | None = None   # what the controller follows, for splicing a plan into it
        self._last_plan = None                   # positions of the last accepted plan
        self._odometry: dict[str, bytes] = {}   # the latest serialized Odometry per topic, decoded only for a plan
        self.plans_accepted = self.plans_refused = 0
        if self.parameters['plans']:
            # raw: the pose count is checked before a pose is read (rclpy's deserialization of 10^6 poses took 28 s)
            self.create_subscription(Path, 'plan', self._on_plan, PLAN_QOS, raw=True)
            for topic in ODOMETRY_TOPICS:
                self.create_subscription(Odometry, topic, lambda msg, topic=topic: self._odometry.__setitem__(topic, msg),
                                         qos_profile_sensor_data, raw=True)
        self._status = diagnostics.status(DiagnosticStatus.WARN, NODE_NAME, 'starting', HARDWARE_ID, {})
        self.create_timer(1.0, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.publish_reference()

    def _republish_on_change(self, values: dict, changed: set) -> None:
        if any(not name.startswith('plan.') for name in changed):
            self.publish_reference()

    def publish_reference(self) -> None:
        """Sample the configured trajectory and publish it on both topics (nothing for `none`)."""
        values = self.parameters.values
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

    def _publish(self, reference: Reference, what: str, detail: str = '', followed: Reference | None = None) -> None:
        """Publish `reference`; `followed` (default: the same) is what the controller follows from now on."""
        points, start_s, frame_id = reference.points, reference.start_s, self.parameters['frame_id']
        # serialized with numpy: the message classes took ~1-3 s for the circle's 6,001 points
        self._trajectory_pub.publish(points_to_cdr(points, frame_id, start_s))
        self._path_pub.publish(path_to_cdr(points, frame_id, start_s))
        self._current = reference if followed is None else followed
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
        frame_id = self.parameters['frame_id']
        for topic in ODOMETRY_TOPICS:
            serialized = self._odometry.get(topic)
            try:
                msg = None if serialized is None else odometry_from_cdr(serialized)
                if msg is None or msg.frame_id != frame_id or now_s - msg.stamp_ns / NS_PER_S > ODOMETRY_TIMEOUT_S:
                    continue
                return StartState(msg.x, msg.y, quaternion_to_yaw(msg.qx, msg.qy, msg.qz, msg.qw), max(msg.linear_x, 0.0))
            except ValueError:
                continue   # malformed (bytes, or an orientation that is no rotation): as if none had come
        return None

    def _on_plan(self, serialized: bytes) -> None:
        values = self.parameters.values
        try:
            stamp_s, xy = plan_from_cdr(serialized, values['frame_id'])
            if self._last_plan is not None and np.array_equal(xy, self._last_plan):
                return   # the same plan again (a planner republishing it): the reference stays as it is
            now_s = self.get_clock().now().nanoseconds / NS_PER_S
            lead_time_s = float(values['plan.lead_time_s'])
            made_s = plan_time(stamp_s, now_s, lead_time_s)
            limits = plan_limits(values)
            spliced = active_at(self._current, made_s)
            followed, reference = splice(self._current, made_s, lead_time_s, float(values['rate_hz']),
                                         lambda start: plan_trajectory(xy, start, limits), self._robot_state(now_s))
            if len(followed.points.t) > MAX_POINTS:
                raise ValueError(f'the trajectory would have {len(followed.points.t)} points, more than {MAX_POINTS}')
        except (ValueError, ArithmeticError) as error:   # arithmetic: a plan no check foresaw, refused all the same
            self.plans_refused += 1
            count = plan_pose_count(serialized)
            reason = f'plan refused ({"?" if count is None else count} poses): {error}; the previous reference stays'
            self.get_logger().error(reason)
            self._status = diagnostics.status(DiagnosticStatus.WARN, NODE_NAME, reason, HARDWARE_ID, {
                'plans_accepted': self.plans_accepted, 'plans_refused': self.plans_refused})
            self._publish_diagnostics()
            return
        self.plans_accepted += 1
        self._last_plan = xy
        self._publish(reference, 'plan', f' ({len(xy)} poses, {"spliced at now + lead time" if spliced else "from the robot"})',
                      followed)

    def _publish_diagnostics(self) -> None:
        diagnostics.publish(self._diagnostics_pub, self.get_clock().now().to_msg(), self._status)


def main(args: list[str] | None = None) -> int:
    """Console entry point `trajectory_publisher`; accepts standard --ros-args."""
    return run_nodes(lambda: [TrajectoryPublisher()], args)


if __name__ == '__main__':
    sys.exit(main())
