"""wmr_common.cdr_messages against rclpy's own serialization, byte for byte, and on malformed input:
the decoders on rclpy's bytes, the encoders' bytes against rclpy's of the same message."""
from __future__ import annotations

import math
import random

import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from geometry_msgs.msg import PoseWithCovarianceStamped
from sensor_msgs.msg import Imu, JointState

from wmr_common.cdr_messages import (JOINT_ARRAYS, ImuEncoder, JointStateEncoder, OdometryEncoder, clock_from_cdr,
                                     header_stamp_from_cdr,
                                     clock_to_cdr, imu_from_cdr, pose_with_covariance_from_cdr,
                                     joint_state_from_cdr, odometry_from_cdr)
from wmr_common.wheel_command import wheel_torques_from_command

# every string length modulo 8 for both frames moves the float64 members to another alignment
FRAMES = ['', 'o', 'od', 'odo', 'odom', 'odom_', 'odom_x', 'odom_xy', 'odom_xyz', 'öd']


def _odometry(rng: random.Random, frame_id: str, child_frame_id: str) -> tuple[Odometry, list[float]]:
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = frame_id, child_frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = rng.randrange(-2**31, 2**31), rng.randrange(10**9)
    values = [rng.uniform(-1e3, 1e3) for _ in range(13)]
    p, t = msg.pose.pose, msg.twist.twist
    p.position.x, p.position.y, p.position.z = values[0:3]
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = values[3:7]
    t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z = values[7:13]
    msg.pose.covariance = [rng.random() for _ in range(36)]
    msg.twist.covariance = [rng.random() for _ in range(36)]
    return msg, values


@pytest.mark.parametrize('frame_id', FRAMES)
def test_odometry_fields_are_rclpys_for_every_string_alignment(frame_id):
    rng = random.Random(frame_id)
    for child in FRAMES:
        msg, values = _odometry(rng, frame_id, child)
        fields = odometry_from_cdr(serialize_message(msg))
        stamp = msg.header.stamp
        assert fields == (stamp.sec * 1_000_000_000 + stamp.nanosec, frame_id, child, *values,
                          tuple(msg.pose.covariance), tuple(msg.twist.covariance))


@pytest.mark.parametrize('frame_id', FRAMES)
def test_imu_fields_are_rclpys_for_every_string_alignment(frame_id):
    rng = random.Random(frame_id)
    msg = Imu()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = 7, 999_999_999
    values = [rng.uniform(-10, 10) for _ in range(10)]
    o, g, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    o.x, o.y, o.z, o.w = values[0:4]
    g.x, g.y, g.z = values[4:7]
    a.x, a.y, a.z = values[7:10]
    msg.orientation_covariance = [rng.random() for _ in range(9)]
    msg.angular_velocity_covariance = [rng.random() for _ in range(9)]
    msg.linear_acceleration_covariance = [rng.random() for _ in range(9)]
    assert imu_from_cdr(serialize_message(msg)) == (7_999_999_999, frame_id, *values, tuple(msg.orientation_covariance),
                                                    tuple(msg.angular_velocity_covariance),
                                                    tuple(msg.linear_acceleration_covariance))


@pytest.mark.parametrize('frame_id', FRAMES)
def test_pose_with_covariance_fields_are_rclpys_for_every_string_alignment(frame_id):
    rng = random.Random(frame_id)
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = -3, 123_456_789
    values = [rng.uniform(-10, 10) for _ in range(7)]
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = values
    msg.pose.covariance = [rng.random() for _ in range(36)]
    data = serialize_message(msg)
    assert pose_with_covariance_from_cdr(data) == (-3 * 1_000_000_000 + 123_456_789, frame_id, *values,
                                                   tuple(msg.pose.covariance))
    with pytest.raises(ValueError, match='pose message is truncated'):
        pose_with_covariance_from_cdr(data[:-1])


def test_non_finite_values_pass_through_for_the_consumer_to_refuse():
    msg, _ = _odometry(random.Random(1), 'odom', 'base_link')
    msg.pose.pose.position.x, msg.twist.twist.angular.z = math.nan, -math.inf
    fields = odometry_from_cdr(serialize_message(msg))
    assert math.isnan(fields.x) and fields.angular_z == -math.inf


def test_malformed_buffers_are_value_errors_with_the_reason():
    good = serialize_message(_odometry(random.Random(2), 'odom', 'base_link')[0])
    imu = serialize_message(Imu())
    cases = [(b'', 'not little-endian'), (b'\x00\x00' + good[2:], 'not little-endian'),
             (good[:10], r'not little-endian CDR \(or is truncated\)'), (good[:-1], 'truncated'),
             (good[:60], 'truncated'), (good[:4 + 8] + b'\xff\xff\xff\x7f' + good[16:], 'malformed string'),
             (good[:4 + 8] + b'\x00\x00\x00\x00' + good[16:], 'malformed string'),
             (good[:8] + b'\x00\xca\x9a\x3b' + good[12:], 'nanosec')]
    for data, reason in cases:
        with pytest.raises(ValueError, match=reason):
            odometry_from_cdr(data)
    with pytest.raises(ValueError, match='IMU message is truncated'):
        imu_from_cdr(imu[:-8])
    rng = random.Random(3)
    for _ in range(300):   # random corruption: a ValueError or a value, never another exception
        data = bytearray(good)
        for _ in range(rng.randrange(1, 8)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        try:
            odometry_from_cdr(bytes(data[:rng.randrange(len(data) + 1)]))
        except ValueError:
            pass


@pytest.mark.parametrize('names', [[], ['left_wheel_joint', 'right_wheel_joint'], ['a'], ['ab', 'abc', 'abcd', 'é']])
def test_joint_state_fields_are_rclpys_for_any_names_and_lengths(names):
    rng = random.Random(len(names))
    for frame_id in FRAMES:
        msg = JointState(name=names)
        msg.header.frame_id = frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 5
        msg.position = [rng.random() for _ in range(rng.randrange(4))]
        msg.velocity = [rng.random() for _ in range(rng.randrange(4))]
        msg.effort = [rng.uniform(-2, 2) for _ in range(rng.randrange(4))]
        fields = joint_state_from_cdr(serialize_message(msg))
        assert fields == (3_000_000_005, frame_id, tuple(names), tuple(msg.position), tuple(msg.velocity),
                          tuple(msg.effort))


def test_a_decoded_joint_state_is_a_wheel_command_like_the_message():
    msg = JointState(name=['right_wheel_joint', 'left_wheel_joint'], effort=[0.25, -0.5])
    assert wheel_torques_from_command(joint_state_from_cdr(serialize_message(msg))) == wheel_torques_from_command(msg)
    with pytest.raises(ValueError, match='lack'):
        wheel_torques_from_command(joint_state_from_cdr(serialize_message(JointState(name=['x'], effort=[1.0]))))


def test_malformed_joint_states_are_value_errors():
    good = serialize_message(JointState(name=['left_wheel_joint', 'right_wheel_joint'], effort=[0.1, 0.2]))
    whole = joint_state_from_cdr(good)
    refused = 0
    for cut in range(len(good)):   # rclpy's buffer may end in padding: a cut there loses nothing
        try:
            assert joint_state_from_cdr(good[:cut]) == whole
        except ValueError:
            refused += 1
    assert refused >= len(good) - 8
    many = serialize_message(JointState(name=['j'] * 65))
    with pytest.raises(ValueError, match='more than 64'):
        joint_state_from_cdr(many)


# --- encoders -------------------------------------------------------------------------------------


def assert_same_serialization(ours: bytes, msg, empty_sequences: int = 0) -> None:
    """ours is rclpy's serialization of msg byte for byte, except padding: rclpy leaves there whatever
    its buffer held (ours is zero), so a differing byte must be one rclpy's deserializer ignores.
    rclpy's buffer is also up to 8 bytes longer per empty float64 sequence (its size estimate reserves the
    8-alignment an element would need; nothing is written there): ours ends where the message does."""
    theirs = serialize_message(msg)
    assert 0 <= len(theirs) - len(ours) <= 8 * empty_sequences
    assert deserialize_message(ours, type(msg)) == msg
    theirs = theirs[:len(ours)]
    assert deserialize_message(theirs, type(msg)) == msg
    for index in (i for i in range(len(ours)) if ours[i] != theirs[i]):
        assert ours[index] == 0
        flipped = bytearray(ours)
        flipped[index] = 0xA5
        assert deserialize_message(bytes(flipped), type(msg)) == msg, f'byte {index} differs and is not padding'


def _encode_odometry(encoder: OdometryEncoder, msg: Odometry) -> bytes:
    p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    stamp = msg.header.stamp
    return encoder.encode(stamp.sec * 1_000_000_000 + stamp.nanosec, p.x, p.y, p.z, q.x, q.y, q.z, q.w,
                          t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z)


@pytest.mark.parametrize('frame_id', FRAMES)
def test_odometry_encoder_writes_rclpys_bytes_for_every_string_alignment(frame_id):
    rng = random.Random(frame_id)
    for child in FRAMES:
        encoder = OdometryEncoder(frame_id, child)
        for _ in range(3):   # the template is rewritten in place: every message is whole
            msg, _ = _odometry(rng, frame_id, child)
            encoder.set_covariances(msg.pose.covariance, msg.twist.covariance)
            data = _encode_odometry(encoder, msg)
            assert_same_serialization(data, msg)
            assert odometry_from_cdr(data) == odometry_from_cdr(serialize_message(msg))


def test_odometry_encoder_keeps_its_covariances_and_writes_non_finite_values():
    pose, twist = [float(i) for i in range(36)], [-float(i) for i in range(36)]
    encoder = OdometryEncoder('odom', 'base_link', pose, twist)
    fields = odometry_from_cdr(encoder.encode(-1, math.nan, 0, 0, 0, 0, 0, 1, math.inf, 0, 0, 0, 0, 2.5))
    assert fields.stamp_ns == -1 and math.isnan(fields.x) and fields.linear_x == math.inf and fields.angular_z == 2.5
    assert fields.pose_covariance == tuple(pose) and fields.twist_covariance == tuple(twist)


@pytest.mark.parametrize('frame_id', FRAMES)
def test_imu_encoder_writes_rclpys_bytes_for_every_string_alignment(frame_id):
    rng = random.Random(frame_id)
    encoder = ImuEncoder(frame_id)
    for _ in range(3):
        msg = Imu()
        msg.header.frame_id = frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = rng.randrange(2**31), rng.randrange(10**9)
        values = [rng.uniform(-10, 10) for _ in range(10)]
        o, g, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
        o.x, o.y, o.z, o.w = values[0:4]
        g.x, g.y, g.z = values[4:7]
        a.x, a.y, a.z = values[7:10]
        covariances = [[rng.random() for _ in range(9)] for _ in range(3)]
        msg.orientation_covariance, msg.angular_velocity_covariance, msg.linear_acceleration_covariance = covariances
        encoder.set_covariances(*covariances)
        data = encoder.encode(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, *values)
        assert_same_serialization(data, msg)
        assert imu_from_cdr(data) == imu_from_cdr(serialize_message(msg))


@pytest.mark.parametrize('arrays', [JOINT_ARRAYS, ('effort',), ('position', 'effort'), ()])
@pytest.mark.parametrize('names', [['left_wheel_joint', 'right_wheel_joint'], ['a'], ['ab', 'abc', 'abcd', 'é'], []])
def test_joint_state_encoder_writes_rclpys_bytes(names, arrays):
    rng = random.Random(f'{names}{arrays}')
    for frame_id in FRAMES:
        encoder = JointStateEncoder(names, arrays, frame_id)
        values = {array: [rng.uniform(-5, 5) for _ in names] if array in arrays else [] for array in JOINT_ARRAYS}
        msg = JointState(name=names, **values)
        msg.header.frame_id = frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
        data = encoder.encode(12_000_000_345, *(values[array] for array in arrays))
        assert_same_serialization(data, msg, empty_sequences=3 - len(arrays) if names else 3)
        assert joint_state_from_cdr(data) == joint_state_from_cdr(serialize_message(msg))


def test_a_wheel_command_encoded_is_read_back_as_one():
    encoder = JointStateEncoder(['left_wheel_joint', 'right_wheel_joint'], ('effort',))
    assert wheel_torques_from_command(joint_state_from_cdr(encoder.encode(5, (0.25, -0.5)))) == (0.25, -0.5)


def test_values_an_encoder_cannot_write_are_value_errors_and_leave_it_usable():
    odometry = OdometryEncoder('odom', 'base_link', [1.0] * 36, [2.0] * 36)
    good = odometry.encode(1, *range(13))
    for stamp in (2**31 * 1_000_000_000, -2**31 * 1_000_000_000 - 1, math.nan, None, 'x'):
        with pytest.raises(ValueError, match='stamp'):
            odometry.encode(stamp, *range(13))
    with pytest.raises(ValueError, match='odometry'):
        odometry.encode(1, 'x', *range(12))
    for bad in ([0.0] * 35, [0.0] * 35 + ['x'], None):
        with pytest.raises(ValueError, match='covariance'):
            odometry.set_covariances([9.0] * 36, bad)
    assert odometry.encode(1, *range(13)) == good   # a refused covariance changed neither
    imu = ImuEncoder('imu_link')
    with pytest.raises(ValueError, match='IMU angular velocity covariance'):
        imu.set_covariances([0.0] * 9, [0.0] * 3, [0.0] * 9)
    with pytest.raises(ValueError, match='IMU'):
        imu.encode(1, *range(9), None)
    joints = JointStateEncoder(['l', 'r'], ('effort',))
    for arrays in ([(1.0, 2.0), (3.0, 4.0)], [(1.0,)], [(1.0, 'x')], []):
        with pytest.raises(ValueError, match='joint state'):
            joints.encode(1, *arrays)
    with pytest.raises(ValueError, match='NUL'):
        OdometryEncoder('od\x00om', 'base_link')
    with pytest.raises(ValueError, match='not among'):
        JointStateEncoder(['l'], ('torque',))
    with pytest.raises(ValueError, match='more than 64'):
        JointStateEncoder(['j'] * 65)


@pytest.mark.parametrize('stamp_ns', [0, 5_000_000, 60 * 1_000_000_000 + 999_999_999, (2**31 - 1) * 1_000_000_000])
def test_clock_to_cdr_writes_rclpys_bytes(stamp_ns):
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
    assert_same_serialization(clock_to_cdr(stamp_ns), msg)


def test_clock_to_cdr_refuses_a_stamp_a_time_cannot_hold():
    for stamp_ns in (2**31 * 1_000_000_000, -2**31 * 1_000_000_000 - 1, 'one'):
        with pytest.raises(ValueError, match='stamp'):
            clock_to_cdr(stamp_ns)


@pytest.mark.parametrize('stamp_ns', [0, 5_000_000, 60 * 1_000_000_000 + 999_999_999, (2**31 - 1) * 1_000_000_000])
def test_clock_from_cdr_reads_rclpys_bytes(stamp_ns):
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
    assert clock_from_cdr(serialize_message(msg)) == stamp_ns


def test_clock_from_cdr_refuses_what_is_not_a_time():
    negative, too_many_ns = Clock(), Clock()
    negative.clock.sec = -1   # rclpy's Time refuses a negative time
    too_many_ns.clock.sec = 3
    good = serialize_message(Clock())
    with pytest.raises(ValueError, match='not a valid time'):
        clock_from_cdr(serialize_message(negative))
    raw = bytearray(serialize_message(too_many_ns))
    raw[8:12] = (10**9).to_bytes(4, 'little')
    for data, reason in ((bytes(raw), 'not a valid time'), (good[:-1], 'truncated'), (b'', 'truncated'),
                         (b'\x00\x00' + good[2:], 'little-endian')):
        with pytest.raises(ValueError, match=reason):
            clock_from_cdr(data)


@pytest.mark.parametrize('message', [Odometry(), JointState(), Imu(), PoseWithCovarianceStamped()])
def test_header_stamp_from_cdr_reads_any_stamped_message(message):
    message.header.stamp.sec, message.header.stamp.nanosec = 61, 5_000_000
    data = serialize_message(message)
    assert header_stamp_from_cdr(data) == 61_005_000_000
    with pytest.raises(ValueError, match='truncated'):
        header_stamp_from_cdr(data[:15])
    with pytest.raises(ValueError, match='nanosec'):
        header_stamp_from_cdr(data[:8] + (10**9).to_bytes(4, 'little') + data[12:])
