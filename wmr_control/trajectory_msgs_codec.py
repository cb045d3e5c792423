"""The reference as ROS messages: DensePoints ⇄ trajectory_msgs/MultiDOFJointTrajectory, and nav_msgs/Path.

Message layout (interfaces.md "The trajectory message", docs/trajectories.md): header.frame_id = odom,
header.stamp = start time (zero: start when received), joint_names = ["base_link"]; per point one
transform (x, y, yaw as a quaternion about z), one velocity (linear.x = ẋ, linear.y = ẏ,
angular.z = θ̇, world frame) and one acceleration (linear.x = ẍ, linear.y = ÿ), and time_from_start.
The trajectory publisher encodes with `trajectory_to_msg`; the controller decodes a received message
with `msg_to_points` and samples it with `trajectories.interpolate`. A planner's nav_msgs/Path (`plan`)
is decoded by `plan_to_xy` for path_smoothing. Imports message types only, no
rclpy, so it is unit-tested directly.
"""
from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Transform, Twist, Vector3
from nav_msgs.msg import Path
from std_msgs.msg import Header
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from wmr_control.geometry import quaternion_to_yaw, yaw_to_quaternion
from wmr_control.path_smoothing import MAX_PLAN_POSES
from wmr_control.trajectories import DensePoints

JOINT_NAME = 'base_link'
NANOSECONDS = 1_000_000_000


def _split_seconds(seconds: float) -> tuple[int, int]:
    if not (math.isfinite(seconds) and seconds >= 0):
        raise ValueError(f'a time must be finite and >= 0 s, got {seconds}')
    return divmod(round(seconds * NANOSECONDS), NANOSECONDS)


def seconds_to_time(seconds: float) -> Time:
    """builtin_interfaces/Time of a non-negative time in seconds, rounded to the nanosecond."""
    sec, nanosec = _split_seconds(seconds)
    return Time(sec=sec, nanosec=nanosec)


def stamp_to_seconds(stamp: Time | Duration) -> float:
    """Seconds of a builtin_interfaces Time or Duration."""
    return stamp.sec + stamp.nanosec / NANOSECONDS


def _yaw_quaternion(yaw: float) -> Quaternion:
    x, y, z, w = yaw_to_quaternion(yaw)
    return Quaternion(x=x, y=y, z=z, w=w)

def trajectory_to_msg(points: DensePoints, frame_id: str = 'odom', start_time_s: float = 0.0
                      ) -> MultiDOFJointTrajectory:
    """Encode dense points; start_time_s = 0 leaves header.stamp zero (start when received)."""
    msg = MultiDOFJointTrajectory(header=Header(frame_id=frame_id, stamp=seconds_to_time(start_time_s)),
                                  joint_names=[JOINT_NAME])
    columns = zip(points.t.tolist(), points.x.tolist(), points.y.tolist(), points.yaw.tolist(),
                  points.vx.tolist(), points.vy.tolist(), points.yaw_rate.tolist(),
                  points.ax.tolist(), points.ay.tolist())
    for t, x, y, yaw, vx, vy, yaw_rate, ax, ay in columns:
        sec, nanosec = _split_seconds(t)
        msg.points.append(MultiDOFJointTrajectoryPoint(
            transforms=[Transform(translation=Vector3(x=x, y=y, z=0.0), rotation=_yaw_quaternion(yaw))],
            velocities=[Twist(linear=Vector3(x=vx, y=vy, z=0.0), angular=Vector3(x=0.0, y=0.0, z=yaw_rate))],
            accelerations=[Twist(linear=Vector3(x=ax, y=ay, z=0.0))],
            time_from_start=Duration(sec=sec, nanosec=nanosec)))
    return msg


def trajectory_to_path(points: DensePoints, frame_id: str = 'odom', start_time_s: float = 0.0) -> Path:
    """The same points as poses for RViz/Foxglove; each pose is stamped start_time_s + t."""
    path = Path(header=Header(frame_id=frame_id, stamp=seconds_to_time(start_time_s)))
    for t, x, y, yaw in zip(points.t.tolist(), points.x.tolist(), points.y.tolist(), points.yaw.tolist()):
        path.poses.append(PoseStamped(
            header=Header(frame_id=frame_id, stamp=seconds_to_time(start_time_s + t)),
            pose=Pose(position=Point(x=x, y=y, z=0.0), orientation=_yaw_quaternion(yaw))))
    return path


def msg_to_points(msg: MultiDOFJointTrajectory, frame_id: str = 'odom') -> DensePoints:
    """Decode a reference message, checking the layout above; ValueError says what is wrong.

    speed = |(ẋ, ẏ)| and curvature = θ̇/speed, 0 where the reference is at rest (θ̇/v is undefined
    there; the waypoint paths stop on straight segments unless a fillet takes a whole end leg).
    """
    if msg.header.frame_id != frame_id:
        raise ValueError(f'trajectory frame is {msg.header.frame_id!r}, expected {frame_id!r}')
    if list(msg.joint_names) != [JOINT_NAME]:
        raise ValueError(f'trajectory joint_names must be [{JOINT_NAME!r}], got {list(msg.joint_names)}')
    if len(msg.points) < 2:
        raise ValueError(f'trajectory needs at least 2 points, got {len(msg.points)}')
    rows = []
    for i, point in enumerate(msg.points):
        if not len(point.transforms) == len(point.velocities) == len(point.accelerations) == 1:
            raise ValueError(f'trajectory point {i} must have one transform, one velocity and one '
                             'acceleration')
        p, q = point.transforms[0].translation, point.transforms[0].rotation
        v, a = point.velocities[0], point.accelerations[0]
        yaw = quaternion_to_yaw(q.x, q.y, q.z, q.w)
        rows.append((stamp_to_seconds(point.time_from_start), p.x, p.y, yaw, v.linear.x, v.linear.y,
                     v.angular.z, a.linear.x, a.linear.y))
    table = np.array(rows, dtype=float)
    if not np.all(np.isfinite(table)):
        raise ValueError('trajectory has non-finite values')
    if np.any(np.diff(table[:, 0]) <= 0):
        raise ValueError('trajectory time_from_start must be strictly increasing')
    t, x, y, yaw, vx, vy, yaw_rate, ax, ay = table.T
    speed = np.hypot(vx, vy)
    curvature = np.divide(yaw_rate, speed, out=np.zeros_like(speed), where=speed > 0)
    return DensePoints(t, x, y, yaw, vx, vy, yaw_rate, ax, ay, speed, curvature)


def plan_to_xy(msg: Path, frame_id: str = 'odom') -> np.ndarray:
    """The (n, 2) positions of a planner's path, checking the frame (the path's and every pose's, empty
    allowed for a pose) and the pose count before touching the poses, so decoding time is bounded by
    MAX_PLAN_POSES; orientations are not used (the path's tangent sets the heading) but must be finite.
    ValueError says what is wrong; the geometry is checked by path_smoothing.check_plan."""
    if msg.header.frame_id != frame_id:
        raise ValueError(f'plan frame is {msg.header.frame_id!r}, expected the world frame {frame_id!r}')
    poses = msg.poses
    if len(poses) > MAX_PLAN_POSES:
        raise ValueError(f'plan has {len(poses)} poses, more than the maximum {MAX_PLAN_POSES}')
    frames = {pose.header.frame_id for pose in poses} - {'', frame_id}
    if frames:
        raise ValueError(f'plan poses are in frame(s) {sorted(frames)}, expected {frame_id!r}')
    table = np.array([(p.pose.position.x, p.pose.position.y, p.pose.orientation.x, p.pose.orientation.y,
                       p.pose.orientation.z, p.pose.orientation.w) for p in poses], dtype=float).reshape(-1, 6)
    bad = np.flatnonzero(~np.all(np.isfinite(table), axis=1))
    if len(bad):
        raise ValueError(f'plan pose {bad[0]} is not finite: {tuple(table[bad[0]])}')
    return table[:, :2].copy()
