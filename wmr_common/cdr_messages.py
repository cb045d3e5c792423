"""Serialized nav_msgs/Odometry, sensor_msgs/Imu, JointState and PoseWithCovarianceStamped: decoders for raw subscriptions, encoders for raw publishing.

rclpy turns every message it takes into Python objects: an Odometry is 13 nested message objects and
two 36-element numpy arrays, built twice over (defaults, then the received values), about 50 µs on an
idle x86 core and 150 µs on a loaded one (docs/simulator.md, "Speed"), several times the cost of the
step that reads five of its numbers (a JointState costs 10-30 µs). A node that only reads these
fields subscribes with `raw=True` and decodes the bytes here: a few `struct` reads, the covariances as
plain tuples. Publishing costs the same again (rclpy converts the message object to C, then
serializes it): a node that publishes one kind of message every step keeps an encoder here, the
serialized message built once with its fixed strings, and rewrites only the stamp and the numbers in
place (`struct.pack_into`) before `publisher.publish(bytes)`, which is rclpy's publish_raw.

The layout is XCDR1 little-endian as rmw_fastrtps writes it (the 4-byte encapsulation header, then
the members in order, each aligned to its size counted from the end of that header; the encoders
write zero padding where rclpy leaves whatever its buffer held). Anything else, a truncated buffer,
a malformed string or a negative nanosecond count, is a ValueError with the reason, never a crash;
so is a value an encoder cannot write. Pure: no rclpy; tested byte for byte against rclpy's
serialize_message.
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
_COVARIANCE_36 = struct.Struct('<36d')
_COVARIANCE_9 = struct.Struct('<9d')
COVARIANCE_36_BYTES = _COVARIANCE_36.size
COVARIANCE_9_BYTES = _COVARIANCE_9.size


class OdometryFields(NamedTuple):
    """nav_msgs/Odometry; the covariances row-major, 36 values each."""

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
    pose_covariance: tuple[float, ...]
    twist_covariance: tuple[float, ...]


class PoseWithCovarianceFields(NamedTuple):
    """geometry_msgs/PoseWithCovarianceStamped; the covariance row-major, 36 values."""

    stamp_ns: int
    frame_id: str
    x: float
    y: float
    z: float
    qx: float
    qy: float
    qz: float
    qw: float
    covariance: tuple[float, ...]


class ImuFields(NamedTuple):
    """sensor_msgs/Imu; the covariances row-major, 9 values each."""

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
    orientation_covariance: tuple[float, ...]
    angular_velocity_covariance: tuple[float, ...]
    linear_acceleration_covariance: tuple[float, ...]


def header_stamp_from_cdr(data: bytes, what: str = 'stamped') -> int:
    """The header stamp (ns) of a serialized message that starts with a std_msgs/Header."""
    if len(data) < HEADER_BYTES + 12 or data[:2] != CDR_LITTLE_ENDIAN:
        raise ValueError(f'{what} message is not little-endian CDR (or is truncated)')
    sec, nanosec = _STAMP.unpack_from(data, HEADER_BYTES)
    if nanosec >= NS_PER_S:
        raise ValueError(f'{what} stamp has nanosec {nanosec} >= 1e9')
    return sec * NS_PER_S + nanosec


def _header(data: bytes, what: str) -> tuple[int, str, int]:
    """(stamp ns, frame_id, offset after it) of a std_msgs/Header at the start of the payload."""
    stamp_ns = header_stamp_from_cdr(data, what)
    frame_id, offset = _string(data, HEADER_BYTES + 8, what)
    return stamp_ns, frame_id, offset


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
                          *_TWIST.unpack_from(data, twist), _COVARIANCE_36.unpack_from(data, pose + _POSE.size),
                          _COVARIANCE_36.unpack_from(data, twist + _TWIST.size))


def pose_with_covariance_from_cdr(data: bytes) -> PoseWithCovarianceFields:
    """The fields of a serialized geometry_msgs/PoseWithCovarianceStamped; ValueError if malformed."""
    stamp_ns, frame_id, offset = _header(data, 'pose')
    pose = _align8(offset)
    if pose + _POSE.size + COVARIANCE_36_BYTES > len(data):
        raise ValueError('pose message is truncated')
    return PoseWithCovarianceFields(stamp_ns, frame_id, *_POSE.unpack_from(data, pose),
                                    _COVARIANCE_36.unpack_from(data, pose + _POSE.size))


def imu_from_cdr(data: bytes) -> ImuFields:
    """The fields of a serialized sensor_msgs/Imu (a raw subscription's bytes); ValueError if malformed."""
    stamp_ns, frame_id, offset = _header(data, 'IMU')
    orientation = _align8(offset)
    gyro = orientation + _QUATERNION.size + COVARIANCE_9_BYTES
    accel = gyro + _VECTOR.size + COVARIANCE_9_BYTES
    if accel + _VECTOR.size + COVARIANCE_9_BYTES > len(data):
        raise ValueError('IMU message is truncated')
    return ImuFields(stamp_ns, frame_id, *_QUATERNION.unpack_from(data, orientation),
                     *_VECTOR.unpack_from(data, gyro), *_VECTOR.unpack_from(data, accel),
                     _COVARIANCE_9.unpack_from(data, orientation + _QUATERNION.size),
                     _COVARIANCE_9.unpack_from(data, gyro + _VECTOR.size),
                     _COVARIANCE_9.unpack_from(data, accel + _VECTOR.size))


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


# --- encoders -------------------------------------------------------------------------------------


class _Template:
    """Builds a serialized message member by member, recording where the per-message numbers go."""

    def __init__(self) -> None:
        self.buffer = bytearray(CDR_LITTLE_ENDIAN + b'\x00\x00')

    def align(self, size: int) -> None:
        self.buffer += bytes(-(len(self.buffer) - HEADER_BYTES) % size)

    def stamp(self) -> int:
        """A std_msgs/Header's stamp (zero until written): its offset."""
        self.align(4)
        offset = len(self.buffer)
        self.buffer += bytes(_STAMP.size)
        return offset

    def string(self, text: str) -> None:
        encoded = text.encode('utf-8')
        if b'\x00' in encoded:
            raise ValueError(f'{text!r} has a NUL character: not a CDR string')
        self.align(4)
        self.buffer += _LENGTH.pack(len(encoded) + 1) + encoded + b'\x00'

    def count(self, count: int) -> None:
        self.align(4)
        self.buffer += _LENGTH.pack(count)

    def doubles(self, count: int) -> int:
        """count float64 (zero until written): their offset."""
        if count:
            self.align(8)
        offset = len(self.buffer)
        self.buffer += bytes(8 * count)
        return offset


def _pack_stamp(buffer: bytearray, offset: int, stamp_ns: int) -> None:
    try:
        _STAMP.pack_into(buffer, offset, *divmod(int(stamp_ns), NS_PER_S))
    except (struct.error, TypeError, ValueError, OverflowError):
        raise ValueError(f'stamp {stamp_ns!r} ns is not a time builtin_interfaces/Time holds (int32 seconds)') from None


def _packed(layout: struct.Struct, values, what: str) -> bytes:
    """values packed (all of them or nothing: a covariance is replaced whole or kept)."""
    try:
        return layout.pack(*values)
    except (struct.error, TypeError) as error:   # a wrong count, a value that is not a number
        raise ValueError(f'{what}: {error}') from None


class OdometryEncoder:
    """nav_msgs/Odometry between two fixed frames, serialized in place: encode() per message."""

    def __init__(self, frame_id: str, child_frame_id: str, pose_covariance=(0.0,) * 36,
                 twist_covariance=(0.0,) * 36) -> None:
        template = _Template()
        self._stamp = template.stamp()
        template.string(frame_id)
        template.string(child_frame_id)
        self._pose = template.doubles(7)
        self._pose_covariance = template.doubles(36)
        self._twist = template.doubles(6)
        self._twist_covariance = template.doubles(36)
        self._buffer = template.buffer
        self.set_covariances(pose_covariance, twist_covariance)

    def set_covariances(self, pose_covariance, twist_covariance) -> None:
        """The 6×6 row-major covariances (36 values each) of the messages encoded from now on."""
        pose = _packed(_COVARIANCE_36, pose_covariance, 'odometry pose covariance')
        twist = _packed(_COVARIANCE_36, twist_covariance, 'odometry twist covariance')
        self._buffer[self._pose_covariance:self._pose_covariance + len(pose)] = pose
        self._buffer[self._twist_covariance:self._twist_covariance + len(twist)] = twist

    def encode(self, stamp_ns: int, x: float, y: float, z: float, qx: float, qy: float, qz: float, qw: float,
               linear_x: float, linear_y: float, linear_z: float,
               angular_x: float, angular_y: float, angular_z: float) -> bytes:
        """The serialized message: pose (position, orientation quaternion) and twist, stamped stamp_ns."""
        buffer = self._buffer
        _pack_stamp(buffer, self._stamp, stamp_ns)
        try:
            _POSE.pack_into(buffer, self._pose, x, y, z, qx, qy, qz, qw)
            _TWIST.pack_into(buffer, self._twist, linear_x, linear_y, linear_z, angular_x, angular_y, angular_z)
        except struct.error as error:
            raise ValueError(f'odometry: {error}') from None
        return bytes(buffer)


class ImuEncoder:
    """sensor_msgs/Imu in a fixed frame, serialized in place: encode() per message."""

    def __init__(self, frame_id: str, orientation_covariance=(0.0,) * 9, angular_velocity_covariance=(0.0,) * 9,
                 linear_acceleration_covariance=(0.0,) * 9) -> None:
        template = _Template()
        self._stamp = template.stamp()
        template.string(frame_id)
        self._orientation = template.doubles(4)
        self._orientation_covariance = template.doubles(9)
        self._gyro = template.doubles(3)
        self._gyro_covariance = template.doubles(9)
        self._accel = template.doubles(3)
        self._accel_covariance = template.doubles(9)
        self._buffer = template.buffer
        self.set_covariances(orientation_covariance, angular_velocity_covariance, linear_acceleration_covariance)

    def set_covariances(self, orientation_covariance, angular_velocity_covariance,
                        linear_acceleration_covariance) -> None:
        """The 3×3 row-major covariances (9 values each) of the messages encoded from now on."""
        blocks = ((self._orientation_covariance, _packed(_COVARIANCE_9, orientation_covariance, 'IMU orientation covariance')),
                  (self._gyro_covariance, _packed(_COVARIANCE_9, angular_velocity_covariance, 'IMU angular velocity covariance')),
                  (self._accel_covariance, _packed(_COVARIANCE_9, linear_acceleration_covariance,
                                                   'IMU linear acceleration covariance')))
        for offset, block in blocks:
            self._buffer[offset:offset + len(block)] = block

    def encode(self, stamp_ns: int, qx: float, qy: float, qz: float, qw: float,
               gyro_x: float, gyro_y: float, gyro_z: float, accel_x: float, accel_y: float, accel_z: float) -> bytes:
        """The serialized message: orientation quaternion, angular velocity, linear acceleration."""
        buffer = self._buffer
        _pack_stamp(buffer, self._stamp, stamp_ns)
        try:
            _QUATERNION.pack_into(buffer, self._orientation, qx, qy, qz, qw)
            _VECTOR.pack_into(buffer, self._gyro, gyro_x, gyro_y, gyro_z)
            _VECTOR.pack_into(buffer, self._accel, accel_x, accel_y, accel_z)
        except struct.error as error:
            raise ValueError(f'IMU: {error}') from None
        return bytes(buffer)


JOINT_ARRAYS = ('position', 'velocity', 'effort')


class JointStateEncoder:
    """sensor_msgs/JointState with fixed names, serialized in place: encode() per message.

    `arrays` are those of JOINT_ARRAYS that carry one value per name; the others are empty (a
    cmd_wheel_effort command has only efforts, interfaces.md)."""

    def __init__(self, names, arrays=JOINT_ARRAYS, frame_id: str = '') -> None:
        arrays = tuple(arrays)
        if not set(arrays) <= set(JOINT_ARRAYS):
            raise ValueError(f'joint state arrays {arrays} are not among {JOINT_ARRAYS}')
        names = tuple(names)
        if len(names) > MAX_JOINTS:
            raise ValueError(f'{len(names)} joint names, more than {MAX_JOINTS}')
        template = _Template()
        self._stamp = template.stamp()
        template.string(frame_id)
        template.count(len(names))
        for name in names:
            template.string(name)
        self._offsets = []
        for array in JOINT_ARRAYS:
            count = len(names) if array in arrays else 0
            template.count(count)
            offset = template.doubles(count)
            if array in arrays:
                self._offsets.append(offset)
        self._values = struct.Struct(f'<{len(names)}d')
        self._buffer = template.buffer

    def encode(self, stamp_ns: int, *arrays) -> bytes:
        """The serialized message: one sequence of values per array given at construction, in JOINT_ARRAYS order."""
        buffer = self._buffer
        if len(arrays) != len(self._offsets):
            raise ValueError(f'joint state: {len(arrays)} arrays given, {len(self._offsets)} expected')
        packed = [_packed(self._values, values, 'joint state') for values in arrays]
        _pack_stamp(buffer, self._stamp, stamp_ns)
        for offset, values in zip(self._offsets, packed):
            buffer[offset:offset + len(values)] = values
        return bytes(buffer)


_CLOCK_BYTES = HEADER_BYTES + _STAMP.size


def clock_to_cdr(stamp_ns: int) -> bytes:
    """A serialized rosgraph_msgs/Clock (its one member, a builtin_interfaces/Time): what sim_stub publishes raw
    on /clock every step."""
    buffer = bytearray(_CLOCK_BYTES)
    buffer[:2] = CDR_LITTLE_ENDIAN
    _pack_stamp(buffer, HEADER_BYTES, stamp_ns)
    return bytes(buffer)


def clock_from_cdr(data: bytes) -> int:
    """The time of a serialized rosgraph_msgs/Clock in ns (what a /clock subscriber reads every step); a
    negative time (rclpy's Time refuses one), a nanosecond count >= 1e9 or a short buffer is a ValueError."""
    if len(data) < _CLOCK_BYTES or data[:2] != CDR_LITTLE_ENDIAN:
        raise ValueError('clock message is not little-endian CDR (or is truncated)')
    sec, nanosec = _STAMP.unpack_from(data, HEADER_BYTES)
    if nanosec >= NS_PER_S or sec < 0:
        raise ValueError(f'clock time {sec} s {nanosec} ns is not a valid time')
    return sec * NS_PER_S + nanosec
