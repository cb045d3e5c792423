"""What the filter takes and gives: odometry, IMU samples, pose fixes, the estimate, and the checks
that refuse a malformed input (docs/estimation.md §3.5)."""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class OdometryInput(NamedTuple):
    """Wheel odometry: encoder pose in the world frame, twist from the wheel rates, their variances."""

    x_m: float
    y_m: float
    yaw_rad: float
    v_m_s: float
    omega_rad_s: float
    var_v: float
    var_omega: float


class ImuInput(NamedTuple):
    """One IMU sample in imu_link: gyro, specific force, optional roll/pitch of the IMU's own attitude."""

    gyro: tuple[float, float, float]
    accel: tuple[float, float, float]
    roll_pitch: tuple[float, float] | None
    var_gyro: float
    var_accel: float


class PoseFix(NamedTuple):
    """An absolute fix of base_link (x, y, yaw) with its 3×3 covariance (row-major, 9 values)."""

    x_m: float
    y_m: float
    yaw_rad: float
    covariance: tuple


class Estimate(NamedTuple):
    """The filter's output at time t: pose, body twist (lateral = η̇) and covariances."""

    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    v_m_s: float
    omega_rad_s: float
    lateral_speed_m_s: float
    pose_covariance: np.ndarray    # 3×3 over (x, y, yaw)
    twist_covariance: np.ndarray   # 3×3 over (v, η̇, ω)


def _finite(*values: float) -> bool:
    """All finite: their sum is (one call on the common path); only a non-finite sum, which finite
    values can also overflow to, looks at each value."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def check_odometry(sample: OdometryInput) -> str:
    """'' when usable, else the reason it is refused."""
    if not (math.isfinite(sum(sample)) or all(map(math.isfinite, sample))):
        return 'odometry has a non-finite value'
    if not (sample.var_v > 0 and sample.var_omega > 0):
        return 'odometry twist covariance is missing or not positive (v, ω variances must be > 0)'
    return ''


def check_imu(sample: ImuInput) -> str:
    if len(sample.gyro) != 3 or len(sample.accel) != 3 or not _finite(
            *sample.gyro, *sample.accel, *(sample.roll_pitch or ()), sample.var_gyro, sample.var_accel):
        return 'IMU sample has a non-finite value'
    if not (sample.var_gyro > 0 and sample.var_accel > 0):
        return 'IMU covariance is missing or not positive'
    if sample.roll_pitch is not None and not (abs(sample.roll_pitch[0]) <= 0.5 and abs(sample.roll_pitch[1]) <= 0.5):
        return 'IMU roll/pitch above 0.5 rad: not a robot on its wheels'
    return ''


def check_fix(fix: PoseFix) -> str:
    if len(fix.covariance) != 9 or not _finite(fix.x_m, fix.y_m, fix.yaw_rad, *fix.covariance):
        return 'fix has a non-finite value or no 3×3 covariance'
    cov = fix.covariance
    for i, j in ((1, 3), (2, 6), (5, 7)):     # np.allclose(c, cᵀ, rtol=1e-6, atol=1e-15) on the three pairs
        a, b = cov[i], cov[j]
        if abs(a - b) > 1e-15 + 1e-6 * min(abs(a), abs(b)):
            return 'fix covariance is not symmetric'
    c = np.array(cov, dtype=float).reshape(3, 3)
    try:
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        return 'fix covariance is not positive definite'
    return ''
