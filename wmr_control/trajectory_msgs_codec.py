"""The reference as ROS messages: DensePoints ⇄ trajectory_msgs/MultiDOFJointTrajectory, and nav_msgs/Path.

Message layout (interfaces.md "The trajectory message", docs/trajectories.md): header.frame_id = odom,
header.stamp = start time (zero: start when received), joint_names = ["base_link"]; per point one
transform (x, y, yaw as a quaternion about z), one velocity (linear.x = ẋ, linear.y = ẏ,
angular.z = θ̇, world frame) and one acceleration (linear.x = ẍ, linear.y = ÿ), and time_from_start.
The trajectory publisher publishes the serialized bytes of `points_to_cdr` and `path_to_cdr` (the same
bytes rclpy makes of `trajectory_to_msg` / `trajectory_to_path`, built with numpy); the controller takes the message as its
serialized bytes (a raw subscription: rclpy's own deserialization builds a Python object per point,
62 s for 300,001 points) and decodes them with `points_from_cdr`, numpy views of the CDR buffer
(docs/trajectories.md gives the figures), then samples it with `trajectories.interpolate`. A planner's
nav_msgs/Path (`plan`) is taken as its serialized bytes too and decoded by `plan_from_cdr` for
path_smoothing, its pose count checked before any pose is read (rclpy's deserialization of a
10^6-pose Path took 28 s of CPU before the node could refuse it). Imports message types only, no
rclpy, so it is unit-tested directly.
"""
from __future__ import annotations

import math
import struct

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Transform, Twist, Vector3
from nav_msgs.msg import Path
from std_msgs.msg import Header
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from wmr_common.cdr_messages import CDR_LITTLE_ENDIAN
from wmr_control.geometry import QUATERNION_NORM_TOLERANCE, yaw_to_quaternion
from wmr_control.path_smoothing import MAX_PLAN_POSES
from wmr_control.trajectories import DensePoints

JOINT_NAME = 'base_link'
NANOSECONDS = 1_000_000_000
# One point with one transform, one velocity, one acceleration, starting 8-byte aligned (every point
# after the first: each ends on an 8-byte boundary): each sequence length (u32) is padded to 8 before
# its float64 members.
POINT_DTYPE = np.dtype([
    ('transforms', '<u4'), ('_pad0', '<u4'), ('translation', '<f8', 3), ('rotation', '<f8', 4),
    ('velocities', '<u4'), ('_pad1', '<u4'), ('linear_velocity', '<f8', 3), ('angular_velocity', '<f8', 3),
    ('accelerations', '<u4'), ('_pad2', '<u4'), ('linear_acceleration', '<f8', 3), ('angular_acceleration', '<f8', 3),
    ('sec', '<i4'), ('nanosec', '<u4')])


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


def _cdr_string(offset: int, text: str) -> bytes:
    """A CDR string at data offset `offset` (4-aligned): length with the NUL, the bytes, the NUL."""
    data = text.encode() + b'\x00'
    return struct.pack('<I', len(data)) + data + b'\x00' * (-(offset + 4 + len(data)) % 4)


def points_to_cdr(points: DensePoints, frame_id: str = 'odom', start_time_s: float = 0.0) -> bytes:
    """The serialized MultiDOFJointTrajectory of trajectory_to_msg, built with numpy (the message
    classes take about a minute for 300,000 points); the bytes rclpy publishes as they are."""
    sec, nanosec = _split_seconds(start_time_s)
    head = struct.pack('<iI', sec, nanosec)
    head += _cdr_string(len(head), frame_id)
    head += struct.pack('<I', 1)
    head += _cdr_string(len(head), JOINT_NAME)
    head += struct.pack('<I', len(points.t))
    table = np.zeros(len(points.t), POINT_DTYPE)
    table['transforms'] = table['velocities'] = table['accelerations'] = 1
    table['translation'][:, 0], table['translation'][:, 1] = points.x, points.y
    table['rotation'][:, 2], table['rotation'][:, 3] = np.sin(points.yaw / 2), np.cos(points.yaw / 2)
    table['linear_velocity'][:, 0], table['linear_velocity'][:, 1] = points.vx, points.vy
    table['angular_velocity'][:, 2] = points.yaw_rate
    table['linear_acceleration'][:, 0], table['linear_acceleration'][:, 1] = points.ax, points.ay
    if not (np.all(np.isfinite(points.t)) and np.all(points.t >= 0)):
        raise ValueError('trajectory times must be finite and >= 0 s')
    table['sec'], table['nanosec'] = np.divmod(np.round(points.t * NANOSECONDS).astype(np.int64), NANOSECONDS)
    body = table.tobytes()
    if len(head) % 8:   # the first point starts 4 bytes off: its first float64 needs no padding
        first = body[:POINT_DTYPE.itemsize]
        body = first[0:4] + first[8:] + body[POINT_DTYPE.itemsize:]
    return CDR_LITTLE_ENDIAN + b'\x00\x00' + head + body


def _pose_stamped_dtype(frame_field: bytes, start_mod8: int) -> np.dtype:
    """One geometry_msgs/PoseStamped of a nav_msgs/Path starting `start_mod8` (0 or 4) bytes past an
    8-byte boundary: stamp, frame_id (the CDR string `frame_field`), padding to 8, position, orientation."""
    before = 8 + len(frame_field)
    pad = -(start_mod8 + before) % 8
    return np.dtype([('sec', '<i4'), ('nanosec', '<u4'), ('frame', f'S{len(frame_field)}'), ('_pad', f'V{pad}'),
                     ('position', '<f8', 3), ('orientation', '<f8', 4)])


def path_to_cdr(points: DensePoints, frame_id: str = 'odom', start_time_s: float = 0.0) -> bytes:
    """The serialized nav_msgs/Path of trajectory_to_path, built with numpy like points_to_cdr (the
    message classes and rclpy's serialization take about a second for the 6,001 points of the circle)."""
    sec, nanosec = _split_seconds(start_time_s)
    head = struct.pack('<iI', sec, nanosec)
    head += _cdr_string(len(head), frame_id)
    head += struct.pack('<I', len(points.t))
    frame = frame_id.encode() + b'\x00'
    frame_field = struct.pack('<I', len(frame)) + frame   # every pose's header starts 4-aligned: no pad before it
    if not (np.all(np.isfinite(points.t)) and np.all(points.t >= 0)):
        raise ValueError('trajectory times must be finite and >= 0 s')
    stamps = np.round((start_time_s + points.t) * NANOSECONDS).astype(np.int64)
    # the first pose starts where the header ends (4 or 0 past 8); each pose ends 8-aligned, so the rest start at 0
    parts = []
    for index, start_mod8 in ((slice(0, 1), len(head) % 8), (slice(1, None), 0)):
        table = np.zeros(len(points.t[index]), _pose_stamped_dtype(frame_field, start_mod8))
        table['sec'], table['nanosec'] = np.divmod(stamps[index], NANOSECONDS)
        table['frame'] = frame_field
        table['position'][:, 0], table['position'][:, 1] = points.x[index], points.y[index]
        table['orientation'][:, 2] = np.sin(points.yaw[index] / 2)
        table['orientation'][:, 3] = np.cos(points.yaw[index] / 2)
        parts.append(table.tobytes())
    return CDR_LITTLE_ENDIAN + b'\x00\x00' + head + b''.join(parts)


class _CdrReader:
    """Sequential reads of the header fields of a little-endian CDR buffer (offsets from the data start);
    `what` names the message in the errors."""

    def __init__(self, data: memoryview, what: str = 'trajectory') -> None:
        self.data, self.offset, self.what = data, 0, what

    def align(self, size: int) -> None:
        self.offset += -self.offset % size

    def unpack(self, fmt: str, size: int) -> tuple:
        self.align(size)
        end = self.offset + struct.calcsize(fmt)
        if end > len(self.data):
            raise ValueError(f'{self.what} message is truncated')
        values = struct.unpack_from(fmt, self.data, self.offset)
        self.offset = end
        return values

    def string(self) -> str:
        (length,) = self.unpack('<I', 4)
        end = self.offset + length
        if length == 0 or end > len(self.data) or self.data[end - 1] != 0:
            raise ValueError(f'{self.what} message has a malformed string')
        text = bytes(self.data[self.offset:end - 1]).decode('utf-8', errors='replace')
        self.offset = end
        return text


def points_from_cdr(serialized: bytes, frame_id: str = 'odom', max_points: int | None = None
                    ) -> tuple[int, DensePoints]:
    """Decode a serialized MultiDOFJointTrajectory (a raw subscription's bytes): (header stamp in ns,
    the points), checking the layout above; ValueError says what is wrong. Refused above max_points.

    The points are numpy views of the buffer (a structured dtype of the fixed per-point layout), so the
    decode runs at memory speed (bench/bench_trajectory_decode.py: millions of points per second).
    speed = |(ẋ, ẏ)| and curvature = θ̇/speed, 0 where the reference is at rest (θ̇/v is undefined
    there; the waypoint paths stop on straight segments unless a fillet takes a whole end leg).
    """
    buffer = memoryview(serialized).cast('B')
    if len(buffer) < 4 or bytes(buffer[:2]) != CDR_LITTLE_ENDIAN:
        raise ValueError('trajectory message is not little-endian CDR')
    reader = _CdrReader(buffer[4:])
    sec, nanosec = reader.unpack('<iI', 4)
    header_frame = reader.string()
    if header_frame != frame_id:
        raise ValueError(f'trajectory frame is {header_frame!r}, expected {frame_id!r}')
    (name_count,) = reader.unpack('<I', 4)
    names = [reader.string() for _ in range(min(name_count, 2))]
    if name_count != 1 or names != [JOINT_NAME]:
        raise ValueError(f'trajectory joint_names must be [{JOINT_NAME!r}], got {names}'
                         + (' ...' if name_count > 2 else ''))
    (count,) = reader.unpack('<I', 4)
    if count < 2:
        raise ValueError(f'trajectory needs at least 2 points, got {count}')
    if max_points is not None and count > max_points:
        raise ValueError(f'trajectory has {count} points, more than max_trajectory_points {max_points}')
    reader.align(4)
    first = reader.offset
    # the first point may start 4 bytes off an 8-byte boundary (no padding before its first float64)
    shift = 0 if first % 8 == 0 else 4
    head = np.zeros(1, POINT_DTYPE)
    head_bytes = head.view(np.uint8)
    first_size = POINT_DTYPE.itemsize - shift
    if first + first_size > len(reader.data):
        raise ValueError('trajectory message is truncated')
    if shift:   # re-pack it without the pads the unaligned start does not have
        raw = np.frombuffer(reader.data, np.uint8, first_size, first)
        head_bytes[0:4] = raw[0:4]
        head_bytes[8:64] = raw[4:60]
        head_bytes[64:120] = raw[60:116]   # from the velocities' length on, the layouts agree again
        head_bytes[120:184] = raw[116:180]
    else:
        head_bytes[:] = np.frombuffer(reader.data, np.uint8, POINT_DTYPE.itemsize, first)
    rest_start = first + first_size
    fitting = min(count - 1, (len(reader.data) - rest_start) // POINT_DTYPE.itemsize)
    rest = np.frombuffer(reader.data, POINT_DTYPE, fitting, rest_start)   # a view: nothing is copied
    for index, table in ((0, head), (1, rest)):
        shape_ok = (table['transforms'] == 1) & (table['velocities'] == 1) & (table['accelerations'] == 1)
        if not shape_ok.all():   # the first point of another shape: the views after it are misaligned
            raise ValueError(f'trajectory point {index + int(np.argmin(shape_ok))} must have one transform, '
                             'one velocity and one acceleration')
    if fitting < count - 1:
        raise ValueError(f'trajectory message is truncated: {fitting + 1} of {count} points')

    def column(field: str, index: int | None = None) -> np.ndarray:
        values = np.empty(count)
        values[0] = head[field][0] if index is None else head[field][0, index]
        values[1:] = rest[field] if index is None else rest[field][:, index]
        return values

    t = column('sec') + column('nanosec') / NANOSECONDS
    qx, qy, qz, qw = (column('rotation', i) for i in range(4))
    norm2 = qx * qx + qy * qy + qz * qz + qw * qw
    off_unit = np.abs(norm2 - 1) > QUATERNION_NORM_TOLERANCE   # geometry.check_unit_quaternion (NaN: below)
    if off_unit.any():
        index = int(np.argmax(off_unit))
        raise ValueError(f'trajectory point {index}: orientation is not a unit quaternion (squared norm '
                         f'{norm2[index]:g})')
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))   # geometry.quaternion_to_yaw
    columns = [t, column('translation', 0), column('translation', 1), yaw, column('linear_velocity', 0),
               column('linear_velocity', 1), column('angular_velocity', 2), column('linear_acceleration', 0),
               column('linear_acceleration', 1)]
    if not all(np.isfinite(c).all() for c in columns):
        raise ValueError('trajectory has non-finite values')
    if np.any(np.diff(columns[0]) <= 0):
        raise ValueError('trajectory time_from_start must be strictly increasing')
    speed = np.hypot(columns[4], columns[5])
    curvature = np.divide(columns[6], speed, out=np.zeros_like(speed), where=speed > 0)
    return sec * NANOSECONDS + nanosec, DensePoints(*columns, speed, curvature)


def _plan_header(serialized: bytes) -> tuple[_CdrReader, int, str, int]:
    """(reader at the first pose, header stamp s, header frame, pose count) of a serialized nav_msgs/Path."""
    buffer = memoryview(serialized).cast('B')
    if len(buffer) < 4 or bytes(buffer[:2]) != CDR_LITTLE_ENDIAN:
        raise ValueError('plan message is not little-endian CDR')
    reader = _CdrReader(buffer[4:], 'plan')
    sec, nanosec = reader.unpack('<iI', 4)
    header_frame = reader.string()
    (count,) = reader.unpack('<I', 4)
    return reader, sec + nanosec / NANOSECONDS, header_frame, count   # as stamp_to_seconds


def plan_pose_count(serialized: bytes) -> int | None:
    """The pose count a serialized nav_msgs/Path declares (None: its header is malformed), for a refusal's report."""
    try:
        return _plan_header(serialized)[3]
    except ValueError:
        return None


def plan_from_cdr(serialized: bytes, frame_id: str = 'odom') -> tuple[float, np.ndarray]:
    """(header stamp s, the (n, 2) positions) of a serialized nav_msgs/Path (a raw subscription's bytes),
    checking the frame (the path's and every pose's, empty allowed for a pose) and the pose count before
    reading a pose, so decoding time and memory are bounded by MAX_PLAN_POSES whatever the message holds;
    orientations are not used (the path's tangent sets the heading) but must be finite. ValueError says
    what is wrong; the geometry is checked by path_smoothing.check_plan."""
    reader, stamp_s, header_frame, count = _plan_header(serialized)
    if header_frame != frame_id:
        raise ValueError(f'plan frame is {header_frame!r}, expected the world frame {frame_id!r}')
    if count > MAX_PLAN_POSES:
        raise ValueError(f'plan has {count} poses, more than the maximum {MAX_PLAN_POSES}')
    table = np.empty((count, 6))
    frames = set()
    for index in range(count):
        reader.unpack('<iI', 4)
        frames.add(reader.string())
        x, y, _, *orientation = reader.unpack('<7d', 8)
        table[index] = (x, y, *orientation)
    frames -= {'', frame_id}
    if frames:
        raise ValueError(f'plan poses are in frame(s) {sorted(frames)}, expected {frame_id!r}')
    bad = np.flatnonzero(~np.all(np.isfinite(table), axis=1))
    if len(bad):
        raise ValueError(f'plan pose {bad[0]} is not finite: {tuple(table[bad[0]])}')
    return stamp_s, table[:, :2].copy()
