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


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z) of a quaternion, in (−π, π]; exact for planar rotations."""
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
