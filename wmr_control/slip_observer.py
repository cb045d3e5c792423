"""Lateral slip speed η̇ from the IMU and wheel odometry (docs/controllers.md §15, §14 risk 1).

An accelerometer at body (d_x, d_y) from the axle midpoint A reads, in the body y axis,
a_y = η̈ + v ω + d_x ω̇ − d_y ω², so η̈ = a_y − v ω − d_x ω̇ + d_y ω² (gyro ω, v from the wheel
odometry). Integrating it alone drifts with any accelerometer bias, so the integrator leaks towards
the linear-tyre steady state η̇_ss = −m v² ω / (2 C_α) (§3.7):

    dη̂/dt = a_y − v ω − d_x ω̇ + d_y ω² + (η̇_ss − η̂) / T_b

a complementary filter: η̂ follows the integrated acceleration above ~1/(2π T_b) and the tyre model
below. The d_x ω̇ term is integrated exactly instead of differentiating the gyro: the state is
ξ = η̂ + d_x ω, whose rate needs no ω̇ (docs/control_notes.md, "slip observer"). A bias b of the
accelerometer gives a steady error b T_b; the tyre model's own error (real C_α, lateral friction)
passes below the crossover. Each update is exact for samples held over the actual interval dt.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from wmr_control.dsc import lowpass_step
from wmr_control.model import RobotParams, steady_turn_slip_speed


@dataclass(frozen=True)
class SlipObserverConfig:
    """Blend time constant T_b: leak of the η̈ integrator towards the tyre model."""

    blend_time_constant_s: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.blend_time_constant_s) and self.blend_time_constant_s > 0):
            raise ValueError(f'slip observer blend_time_constant_s must be finite and > 0, '
                             f'got {self.blend_time_constant_s!r}')


class SlipObserver:
    """η̇ estimate from (v, gyro ω, a_y) samples; `update()` returns the estimate at the sample time."""

    def __init__(self, robot: RobotParams, config: SlipObserverConfig | None = None) -> None:
        self.robot = robot
        self.config = config if config is not None else SlipObserverConfig()
        self._offset_x, self._offset_y = robot.imu_offset_m[0], robot.imu_offset_m[1]
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next update starts from the tyre-model steady state."""
        self._initialised = False
        self._shifted_state = 0.0     # ξ = η̂ + d_x ω
        self._lateral_speed = 0.0

    @property
    def lateral_speed(self) -> float:
        """The current estimate η̂ [m/s] (0 before the first update)."""
        return self._lateral_speed

    def update(self, v: float, gyro_z: float, accel_y: float, dt_s: float) -> float:
        """Advance by dt (time since the previous update) with new samples; returns η̂ [m/s].

        Raises ValueError for non-finite samples, or dt ≤ 0 after the first update (the state is kept).
        """
        if not (math.isfinite(v) and math.isfinite(gyro_z) and math.isfinite(accel_y)):
            raise ValueError(f'slip observer: samples must be finite, got v={v!r}, gyro_z={gyro_z!r}, '
                             f'accel_y={accel_y!r}')
        if self._initialised and not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f'slip observer: time since the last update must be finite and > 0, got {dt_s!r}')
        steady_state = steady_turn_slip_speed(self.robot, v, gyro_z)
        lever = self._offset_x * gyro_z
        if self._initialised:
            tau = self.config.blend_time_constant_s
            # dξ/dt = a_y − v ω + d_y ω² + (η̇_ss + d_x ω − ξ)/T_b, a first-order lag towards its target
            target = steady_state + lever + tau * (accel_y - v * gyro_z + self._offset_y * gyro_z * gyro_z)
            self._shifted_state = lowpass_step(self._shifted_state, target, dt_s, tau)
        else:
            self._shifted_state, self._initialised = steady_state + lever, True
        self._lateral_speed = self._shifted_state - lever
        return self._lateral_speed
