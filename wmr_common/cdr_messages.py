"""The fields a per-step consumer reads from serialized nav_msgs/Odometry, sensor_msgs/Imu and JointState (raw subscriptions).

rclpy turns every message it takes into Python objects: an Odometry is 13 nested message objects and
two 36-element numpy arrays, built twice over (defaults, then the received values), about 50 µs on an
idle x86 core and 150 µs on a loaded one (docs/simulator.md, "Speed"), several times the cost of the
step that reads five of its numbers (a JointState costs 10-30 µs). A node that only reads these
fields subscribes with `raw=True` and decodes the bytes here: a few `struct` reads, no covariance copied.

The layout is XCDR1 little-endian as rmw_fastrtps writes it (the 4-byte encapsulation header, then
the members in order, each aligned to its size counted from the end of that header). Anything else,
a truncated buffer, a malformed string or a negative nanosecond count, is a ValueError with the
reason, never a crash. Pure: no rclpy; tested byte for byte against rclpy's serialize_message.
"""
from __future__ import annotations

import struct
from typing import NamedTuple

CDR_LITTLE_ENDIAN = b'\x00\x01'   # the encapsulation header's representation id (XCDR1, little-endian)
HEADER_BYTES = 4
NS_PER_S = 1_000_000_000
_STAMP = struct.Struct('<iI')
_LENGTH = struct.Struct('<I')
_POSE = struct.Struct('<7d')            # position x y z, orientation x y z w
_TWIST = struct.Struct('<6d')           # linear x y z, angular x y z
_VECTOR = struct.Struct('<3d')
_QUATERNION = struct.Struct('<4d')
COVARIANCE_36_BYTES = 36 * 8
COVARIANCE_9_BYTES = 9 * 8


class OdometryFields(NamedTuple):
    """nav_msgs/Odometry without its covariances."""

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float
    linear_x: float
    linear_y: float
    linear_z: float
    angular_x: float
    angular_y: float
    angular_z: float


class ImuFields(NamedTuple):
    """sensor_msgs/Imu without its covariances."""

    stamp_ns: int
    frame_id: str
    qx: float
    qy: float
    qz: float
    qw: float
    gyro_x: float
    gyro_y: float
    gyro_z: float
    accel_x: float
    accel_y: float
    accel_z: float


def _header(data: bytes, what: str) -> tuple[int, str, int]:
    """(stamp ns, frame_id, offset after it) of a std_msgs/Header at the start of the payload."""
    if len(data) < HEADER_BYTES + 12 or data[:2] != CDR_LITTLE_ENDIAN:
        raise ValueError(f'{what} message is not little-endian CDR (or is truncated)')
    sec, nanosec = _STAMP.unpack_from(data, HEADER_BYTES)
    if nanosec >= NS_PER_S:
        raise ValueError(f'{what} stamp has nanosec {nanosec} >= 1e9')
    frame_id, offset = _string(data, HEADER_BYTES + 8, what)
    return sec * NS_PER_S + nanosec, frame_id, offset


def _string(data: bytes, offset: int, what: str) -> tuple[str, int]:
    """A CDR string (u32 length with its NUL, the bytes) at offset (4-aligned): (text, offset after it)."""
    offset += -(offset - HEADER_BYTES) % 4
    if offset + 4 > len(data):
        raise ValueError(f'{what} message is truncated')
    (length,) = _LENGTH.unpack_from(data, offset)
    end = offset + 4 + length
    if length == 0 or end > len(data) or data[end - 1] != 0:
        raise ValueError(f'{what} message has a malformed string')
    return data[offset + 4:end - 1].decode('utf-8', errors='replace'), end


def _align8(offset: int) -> int:
    return offset + (-(offset - HEADER_BYTES) % 8)


def odometry_from_cdr(data: bytes) -> OdometryFields:
    """The fields of a serialized nav_msgs/Odometry (a raw subscription's bytes); ValueError if malformed."""
    stamp_ns, frame_id, offset = _header(data, 'odometry')
    child_frame_id, offset = _string(data, offset, 'odometry')
    pose = _align8(offset)
    twist = pose + _POSE.size + COVARIANCE_36_BYTES
    if twist + _TWIST.size + COVARIANCE_36_BYTES > len(data):
        raise ValueError('odometry message is truncated')
    return OdometryFields(stamp_ns, frame_id, child_frame_id, *_POSE.unpack_from(data, pose),
                          *_TWIST.unpack_from(data, twist))


def imu_from_cdr(data: bytes) -> ImuFields:
    """The fields of a serialized sensor_msgs/Imu (a raw subscription's bytes); ValueError if malformed."""
    stamp_ns, frame_id, offset = _header(data, 'IMU')
    orientation = _align8(offset)
    gyro = orientation + _QUATERNION.size + COVARIANCE_9_BYTES
    accel = gyro + _VECTOR.size + COVARIANCE_9_BYTES
    if accel + _VECTOR.size + COVARIANCE_9_BYTES > len(data):
        raise ValueError('IMU message is truncated')
    return ImuFields(stamp_ns, frame_id, *_QUATERNION.unpack_from(data, orientation),
                     *_VECTOR.unpack_from(data, gyro), *_VECTOR.unpack_from(data, accel))


class JointStateFields(NamedTuple):
    """sensor_msgs/JointState; `name` and `effort` as wheel_command.wheel_torques_from_command reads them."""

    stamp_ns: int
    frame_id: str
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


MAX_JOINTS = 64   # more names or values than this is not a joint state of this robot: refused


def _count(data: bytes, offset: int, what: str) -> tuple[int, int]:
    """A sequence length (u32, 4-aligned) at offset: (count, offset after it)."""
    offset += -(offset - HEADER_BYTES) % 4
    if offset + 4 > len(data):
        raise ValueError(f'{what} message is truncated')
    (count,) = _LENGTH.unpack_from(data, offset)
    if count > MAX_JOINTS:
        raise ValueError(f'{what} message has {count} entries in a sequence, more than {MAX_JOINTS}')
    return count, offset + 4


def _doubles(data: bytes, offset: int, what: str) -> tuple[tuple[float, ...], int]:
    count, offset = _count(data, offset, what)
    if count:
        offset = _align8(offset)
    end = offset + 8 * count
    if end > len(data):
        raise ValueError(f'{what} message is truncated')
    return struct.unpack_from(f'<{count}d', data, offset), end


def joint_state_from_cdr(data: bytes) -> JointStateFields:
    """The fields of a serialized sensor_msgs/JointState (a raw subscription's bytes); ValueError if malformed."""
    what = 'joint state'
    stamp_ns, frame_id, offset = _header(data, what)
    count, offset = _count(data, offset, what)
    names = []
    for _ in range(count):
        name, offset = _string(data, offset, what)
        names.append(name)
    position, offset = _doubles(data, offset, what)
    velocity, offset = _doubles(data, offset, what)
    effort, _ = _doubles(data, offset, what)
    return JointStateFields(stamp_ns, frame_id, tuple(names), position, velocity, effort)
