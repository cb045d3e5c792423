"""Orientations that are no rotation are refused where they come in (docs/interfaces.md, "Orientations").

The yaw formula holds for unit quaternions only: a zero quaternion (an uninitialised message) was read as
yaw 0 and a scaled one as a wrong yaw (norm 1/√2 about z: π/4 instead of π/2), by the controller's odometry,
the state estimator's odometry, IMU attitude and pose fixes, trajectory_publisher's start state and the
controller's trajectory decode alike (found 2026-12-18).
"""
import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from wmr_common.cdr_messages import ImuFields, OdometryFields, PoseWithCovarianceFields
from wmr_control.estimator_node import UnknownCovariance, imu_input, odometry_input, pose_fix
from wmr_control.geometry import quaternion_to_yaw, yaw_to_quaternion
from wmr_control.trajectories import Line, discretise
from wmr_control.trajectory_msgs_codec import points_from_cdr, trajectory_to_msg

HALF = math.sqrt(0.5)
NOT_ROTATIONS = {'zero': (0.0, 0.0, 0.0, 0.0), 'scaled': (0.0, 0.0, 0.5, 0.5), 'doubled': (0.0, 0.0, 0.0, 2.0),
                 'infinite': (0.0, 0.0, math.inf, 1.0)}
UNKNOWN = UnknownCovariance(1e-4, 1e-4, 1e-6, 1e-3, (1e-2, 1e-2, 1e-2))


@pytest.mark.parametrize('q', NOT_ROTATIONS.values(), ids=list(NOT_ROTATIONS))
def test_a_quaternion_that_is_no_rotation_has_no_yaw(q):
    with pytest.raises(ValueError, match='is not a unit quaternion'):
        quaternion_to_yaw(*q)


def test_unit_quaternions_within_tf2s_tolerance_and_non_finite_ones_pass():
    assert quaternion_to_yaw(0.0, 0.0, HALF, HALF) == pytest.approx(math.pi / 2)
    assert quaternion_to_yaw(0.0, 0.0, 0.0, 1.004) == 0.0            # |q|² = 1.008: a 16-bit sensor's rounding and more
    assert math.isnan(quaternion_to_yaw(0.0, 0.0, math.nan, 1.0))   # the consumer's non-finite check says so


def _odometry(q) -> OdometryFields:
    return OdometryFields(1, 'odom', 'base_link', 0.0, 0.0, 0.0, *q, *[0.0] * 6, (0.0,) * 36, (1e-4,) * 36)


def _imu(q) -> ImuFields:
    return ImuFields(1, 'imu_link', *q, 0.0, 0.0, 0.0, 0.0, 0.0, 9.81, (1e-3,) * 9, (1e-6,) * 9, (1e-3,) * 9)


def _fix(q) -> PoseWithCovarianceFields:
    return PoseWithCovarianceFields(1, 'map', 0.0, 0.0, 0.0, *q, tuple(np.eye(6).ravel() * 1e-2))


@pytest.mark.parametrize('q', NOT_ROTATIONS.values(), ids=list(NOT_ROTATIONS))
def test_the_estimators_inputs_refuse_an_orientation_that_is_no_rotation(q):
    with pytest.raises(ValueError, match='is not a unit quaternion'):
        odometry_input(_odometry(q), UNKNOWN)
    with pytest.raises(ValueError, match='is not a unit quaternion'):
        pose_fix(_fix(q), UNKNOWN)
    unit = yaw_to_quaternion(0.3)
    assert odometry_input(_odometry(unit), UNKNOWN)[0].yaw_rad == pytest.approx(0.3)
    assert pose_fix(_fix(unit), UNKNOWN)[0].yaw_rad == pytest.approx(0.3)
    assert imu_input(_imu(unit), UNKNOWN)[0].roll_pitch == pytest.approx((0.0, 0.0))


@pytest.mark.parametrize('q', NOT_ROTATIONS.values(), ids=list(NOT_ROTATIONS))
def test_an_imu_attitude_that_is_no_rotation_is_ignored_and_its_gyro_and_accelerometer_kept(q):
    """A driver that zeroes the orientation it does not estimate, without covariance[0] = -1: the sample is
    not lost (it was refused whole, gyro and accelerometer too), its attitude is no estimate, like -1."""
    sample, _, problem = imu_input(_imu(q), UNKNOWN)
    assert not isinstance(sample, str) and sample.roll_pitch is None
    assert sample.gyro == (0.0, 0.0, 0.0) and sample.accel == (0.0, 0.0, 9.81)
    assert 'is not a unit quaternion' in problem


def test_an_imu_without_an_attitude_estimate_is_not_judged_on_its_orientation():
    msg = _imu(NOT_ROTATIONS['zero'])._replace(orientation_covariance=(-1.0,) + (0.0,) * 8)
    sample, _, problem = imu_input(msg, UNKNOWN)
    assert not isinstance(sample, str) and sample.roll_pitch is None and problem == ''


@pytest.mark.parametrize('q', NOT_ROTATIONS.values(), ids=list(NOT_ROTATIONS))
def test_a_trajectory_point_whose_orientation_is_no_rotation_is_refused(q):
    msg = trajectory_to_msg(discretise(Line(duration_s=1.0), 50.0))
    rotation = msg.points[7].transforms[0].rotation
    rotation.x, rotation.y, rotation.z, rotation.w = q
    with pytest.raises(ValueError, match='trajectory point 7: orientation is not a unit quaternion'):
        points_from_cdr(serialize_message(msg))
