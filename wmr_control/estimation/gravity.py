"""Gravity and tilt: level an IMU sample with a roll/pitch, or take the tilt from the specific force at
rest (docs/estimation.md §3.3)."""
from __future__ import annotations

import math


def level(tilt: tuple[float, float], accel, gyro) -> tuple[float, float, float]:
    """The specific force's level x, y and the gyro's level z under R = Ry(pitch)·Rx(roll), tilt =
    (roll, pitch): imu_link → the level frame, yaw dropped (docs/estimation.md §3.3)."""
    roll, pitch = tilt
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    return (cp * accel[0] + sp * (sr * accel[1] + cr * accel[2]), cr * accel[1] - sr * accel[2],
            -sp * gyro[0] + cp * (sr * gyro[1] + cr * gyro[2]))


def tilt_from_specific_force(f: tuple[float, float, float]) -> tuple[float, float]:
    """(roll, pitch) that level a specific force measured at rest (gravity only)."""
    roll = math.atan2(f[1], f[2])
    pitch = math.atan2(-f[0], math.hypot(f[1], f[2]))
    return roll, pitch
