"""How the IMU is mounted (docs/imu.md): the sensor's axes into `imu_link` (REP-103) and its
orientation into one of `imu_link` in ENU; quaternion helpers. Pure.
"""
from __future__ import annotations

import math
from typing import Sequence

# --- mounting and orientation ---------------------------------------------------------------------

Vector = tuple[float, float, float]
QuaternionXYZW = tuple[float, float, float, float]
_AXES = {'x': 0, 'y': 1, 'z': 2}


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> QuaternionXYZW:
    """(x, y, z, w) of R = Rz(yaw)·Ry(pitch)·Rx(roll) (the device's angle convention)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def quaternion_multiply(a: QuaternionXYZW, b: QuaternionXYZW) -> QuaternionXYZW:
    """Hamilton product a ⊗ b of (x, y, z, w) quaternions (b applied first)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def rotation_angle_between(a: QuaternionXYZW, b: QuaternionXYZW) -> float:
    """Angle [rad] of the rotation taking unit quaternion a to b (0 ... π)."""
    dot = abs(sum(p * q for p, q in zip(a, b)))
    return 2 * math.acos(min(1.0, dot))


def normalised_quaternion(q: Sequence[float]) -> QuaternionXYZW:
    norm = math.sqrt(sum(c * c for c in q))
    if not norm > 0:
        raise ValueError('zero quaternion')
    return tuple(c / norm for c in q)


def _quaternion_from_matrix(m: Sequence[Sequence[float]]) -> QuaternionXYZW:
    """(x, y, z, w) of a rotation matrix (rows), by the largest of the four diagonal combinations."""
    trace = m[0][0] + m[1][1] + m[2][2]
    if trace > 0:
        s = 2 * math.sqrt(1 + trace)
        return ((m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, s / 4)
    i = max(range(3), key=lambda k: m[k][k])
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2 * math.sqrt(1 + m[i][i] - m[j][j] - m[k][k])
    q = [0.0, 0.0, 0.0, (m[k][j] - m[j][k]) / s]
    q[i], q[j], q[k] = s / 4, (m[j][i] + m[i][j]) / s, (m[k][i] + m[i][k]) / s
    return tuple(q)


class Mounting:
    """How the sensor sits in `imu_link` (x forward, y left, z up: REP-103) and where its yaw zero is.

    ``axes[i]`` names the sensor axis along `imu_link` axis i, with a sign: the default
    ('+x', '+y', '+z') is the sensor flat, its X arrow forward; ('+x', '-y', '-z') is it upside down;
    ('-y', '+x', '+z') is its X arrow pointing left. Only proper rotations are accepted. The device's
    orientation is its own frame in its own world frame (z up, yaw zero at its reference heading);
    ``yaw_offset_rad`` is that reference heading measured in ENU (counter-clockwise from east), so the
    published orientation is `imu_link` in ENU: q = Rz(yaw_offset) ⊗ q_device ⊗ q(sensor ← imu_link).
    """

    def __init__(self, axes: Sequence[str] = ('+x', '+y', '+z'), yaw_offset_rad: float = 0.0) -> None:
        axes = list(axes)
        rows = []
        for name in axes:
            if not isinstance(name, str) or not 1 <= len(name) <= 2 or name[-1] not in _AXES or \
                    (len(name) == 2 and name[0] not in '+-'):
                raise ValueError(f'mounting axes must be three of +x -x +y -y +z -z, got {axes!r}')
            rows.append((_AXES[name[-1]], -1.0 if name[0] == '-' else 1.0))
        if len(rows) != 3 or sorted(index for index, _ in rows) != [0, 1, 2]:
            raise ValueError(f'mounting axes must name x, y and z once each, got {axes!r}')
        matrix = [[sign if column == index else 0.0 for column in range(3)] for index, sign in rows]
        if _determinant(matrix) < 0:
            raise ValueError(f'mounting axes {axes!r} are a mirror image, not a rotation: flip one sign')
        if not math.isfinite(yaw_offset_rad):
            raise ValueError(f'yaw_offset_rad must be finite, got {yaw_offset_rad!r}')
        self.axes = tuple(axes)
        self.yaw_offset_rad = float(yaw_offset_rad)
        self._rows = tuple(rows)
        sensor_from_imu = [[matrix[column][row] for column in range(3)] for row in range(3)]   # the transpose
        self._sensor_from_imu = _quaternion_from_matrix(sensor_from_imu)
        self._yaw_offset = (0.0, 0.0, math.sin(yaw_offset_rad / 2), math.cos(yaw_offset_rad / 2))

    def vector(self, x: float, y: float, z: float) -> Vector:
        """A sensor-axes vector in `imu_link` (exact: a signed permutation)."""
        sensor = (x, y, z)
        return tuple(sign * sensor[index] for index, sign in self._rows)

    def orientation(self, device: QuaternionXYZW) -> QuaternionXYZW:
        """`imu_link` in ENU from the device's orientation (sensor in the device's world), normalised."""
        return normalised_quaternion(quaternion_multiply(quaternion_multiply(self._yaw_offset, normalised_quaternion(device)),
                                               self._sensor_from_imu))


def _determinant(m: Sequence[Sequence[float]]) -> float:
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))
