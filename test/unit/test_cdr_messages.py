"""wmr_common.cdr_messages against rclpy's own serialization, byte for byte, and on malformed input."""
from __future__ import annotations

import math
import random

import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu, JointState

from wmr_common.cdr_messages import imu_from_cdr, joint_state_from_cdr, odometry_from_cdr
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
        assert fields == (stamp.sec * 1_000_000_000 + stamp.nanosec, frame_id, child, *values)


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
    assert imu_from_cdr(serialize_message(msg)) == (7_999_999_999, frame_id, *values)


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
