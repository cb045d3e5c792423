"""Planar geometry shared by every module: the pose-and-twist record, angle wrapping, yaw <-> quaternion (REP-103)."""
from __future__ import annotations

import math
from typing import NamedTuple


def wrap_angle(angle: float) -> float:
    """Map an angle to (−π, π] (the `wrap(·)` of docs/model.md §2)."""
    wrapped = math.remainder(angle, 2 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by `yaw` about z."""
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


QUATERNION_NORM_TOLERANCE = 1e-2
"""|x² + y² + z² + w² − 1| beyond this is not an orientation: tf2's bound (QUATERNION_NORMALIZATION_TOLERANCE)."""


def check_unit_quaternion(x: float, y: float, z: float, w: float) -> None:
    """ValueError for a quaternion that is not a rotation (docs/interfaces.md, "Orientations"): the yaw and
    roll/pitch formulas hold for unit quaternions only, so a zero quaternion read as yaw 0 and a scaled one
    as a wrong yaw. Non-finite components pass, for the consumer's own non-finite check."""
    norm2 = x * x + y * y + z * z + w * w
    if abs(norm2 - 1) > QUATERNION_NORM_TOLERANCE:
        raise ValueError(f'orientation (x, y, z, w) = ({x:g}, {y:g}, {z:g}, {w:g}) is not a unit quaternion '
                         f'(squared norm {norm2:g})')


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z) of a unit quaternion, in (−π, π]; exact for planar rotations; ValueError for
    one that is not a rotation (check_unit_quaternion)."""
    check_unit_quaternion(x, y, z, w)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class PoseTwist(NamedTuple):
    """Pose of the axle midpoint A in `odom` and its body twist in `base_link`: what odometry or ground
    truth report and what the controllers consume (docs/model.md §2: x, y, θ, v, ω, η̇)."""

    x: float              # [m]
    y: float              # [m]
    yaw: float            # θ [rad]
    v: float              # forward speed [m/s]
    omega: float          # yaw rate [rad/s]
    lateral_speed: float  # η̇, lateral slip speed of A [m/s]
