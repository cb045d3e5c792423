"""Simulator core: the §3.5 plant integrated with RK4, scenarios of §10, and sensor models.

Pure (no rclpy), deterministic: the same scenario, seed and command sequence give bit-identical
trajectories. The torque is held over the control period (ZOH) and integrated in RK4 substeps of at
most ``max_substep_s`` (docs/model.md §3.8); the friction and grip schedules are evaluated at the RK4
stage times; the Gaussian torque disturbance is held for ``disturbance_hold_s`` independently of
the integrator step (§3.4).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import NamedTuple, Tuple

import numpy as np

from wmr_common.parameters import FLOAT, Param, check_fields
from wmr_control.geometry import PoseTwist, wrap_angle
from wmr_control.model import RobotParams, make_body_acceleration, make_body_dynamics


FrictionMultipliers = Tuple[float, float, float]
"""(k_B, k_C, k_g): viscous, Coulomb and grip (μ and C_α) multipliers of docs/model.md §3.4."""

NOMINAL_FRICTION: FrictionMultipliers = (1.0, 1.0, 1.0)
_TWO_PI = 2 * math.pi


def friction_variation(t: float) -> FrictionMultipliers:
    """The time-varying friction and grip of the `friction` scenario (docs/controllers.md §10)."""
    return (1.5 + 0.75 * math.sin(_TWO_PI * t / 8),
            1.5 + 0.75 * math.sin(_TWO_PI * t / 5 + 1),
            0.85 + 0.15 * math.cos(_TWO_PI * t / 12))


def constant_friction(t: float) -> FrictionMultipliers:  # same signature as friction_variation
    """Nominal friction and grip at every time."""
    return NOMINAL_FRICTION


@dataclass(frozen=True)
class Scenario:
    """How the simulated plant differs from the controller's nominal model (docs/controllers.md §10)."""

    name: str
    torque_noise_std_nm: float = 0.0     # σ of the Gaussian wheel-torque disturbance, per wheel
    disturbance_hold_s: float = 0.01     # ZOH of the disturbance (100 Hz)
    friction_varies: bool = False        # friction_variation() instead of nominal friction
    mass_scale: float = 1.0              # plant m = scale × nominal (mismatch)
    inertia_scale: float = 1.0           # plant J = scale × nominal (mismatch)
    grip_scale: float = 1.0              # plant μ and C_α = scale × the schedule's grip (other tyres)
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x [m], y [m], yaw [rad] of A

    def __post_init__(self) -> None:
        if not (self.torque_noise_std_nm >= 0 and self.disturbance_hold_s > 0
                and self.mass_scale > 0 and self.inertia_scale > 0 and self.grip_scale > 0):
            raise ValueError(f'scenario {self.name}: noise must be >= 0, hold time and scales > 0')
        if len(self.initial_pose) != 3 or not all(math.isfinite(v) for v in self.initial_pose):
            raise ValueError(f'scenario {self.name}: initial_pose must be 3 finite numbers [x, y, yaw]')

    def friction_schedule(self):
        """t -> FrictionMultipliers for this scenario."""
        schedule = friction_variation if self.friction_varies else constant_friction
        if self.grip_scale == 1.0:
            return schedule
        grip = self.grip_scale

        def scaled(t: float) -> FrictionMultipliers:
            k_b, k_c, k_g = schedule(t)
            return k_b, k_c, k_g * grip
        return scaled


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario('nominal'),
    Scenario('noise_lo', torque_noise_std_nm=0.1),
    Scenario('noise_hi', torque_noise_std_nm=0.5),
    Scenario('friction', friction_varies=True),
    Scenario('mismatch', mass_scale=1.25, inertia_scale=1.25),
)}


def scenario_by_name(name: str) -> Scenario:
    """The named preset; unknown names are refused with the list of known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f'unknown scenario {name!r}; known: {", ".join(SCENARIOS)}') from None


NOISE_UNITS = {'position_m': 'm', 'yaw_rad': 'rad', 'speed_m_s': 'm/s', 'yaw_rate_rad_s': 'rad/s',
               'lateral_speed_m_s': 'm/s', 'gyro_rad_s': 'rad/s', 'accel_m_s2': 'm/s²'}
NOISE_PARAMETERS = tuple(Param(f'noise.{f}', FLOAT, 0.0, f'sensor noise σ of {f}', unit,
                               ge=0, le=1e3) for f, unit in NOISE_UNITS.items())
"""The sensor noise parameters (σ of each channel; 0: perfect), checked by SensorNoise."""


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of additive Gaussian measurement noise (default: perfect sensors)."""

    position_m: float = 0.0
    yaw_rad: float = 0.0
    speed_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0
    lateral_speed_m_s: float = 0.0
    gyro_rad_s: float = 0.0
    accel_m_s2: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self, NOISE_PARAMETERS, 'noise.')

    @cached_property
    def is_zero(self) -> bool:
        return not any(getattr(self, f.name) for f in fields(self))


class PlantState(NamedTuple):
    """q = [x, y, θ, η, φ_r, φ_l] and ν = [v, ω, η̇] (docs/model.md §3.1)."""

    x: float
    y: float
    theta: float
    eta: float
    phi_right: float
    phi_left: float
    v: float
    omega: float
    eta_dot: float


class ImuReading(NamedTuple):
    """Yaw, gyro z and specific force at the IMU mount point, in imu_link (aligned with base_link)."""

    yaw: float
    gyro_z: float
    accel_x: float
    accel_y: float
    accel_z: float


class WheelReading(NamedTuple):
    """Wheel angles quantised to the encoder, true wheel rates, applied torques (left, right)."""

    angle_left_rad: float
    angle_right_rad: float
    rate_left_rad_s: float
    rate_right_rad_s: float
    torque_left_nm: float
    torque_right_nm: float


def make_rk4_step(p: RobotParams, schedule, schedule_varies: bool):
    """One classical RK4 step of the full state (§3.1 kinematics + §3.5 dynamics), torque held.

    The state is a plain 9-tuple in PlantState order (a NamedTuple per substep costs 6 %).

    ν's dynamics do not depend on the pose, so the stages are those of ν; θ, η, φ_r, φ_l are RK4
    quadratures of the stage values of ω, η̇, v ± Lω, and (x, y) of R(θ)[v, η̇] at the stage angles.
    This is exactly classical RK4 on the 9-state system, written out for speed (§3.8).

    What the stages share is computed once: the torque's forces and the scaled friction per
    (torque, stage time), the friction schedule once per distinct time (a substep's end time is the
    next one's start when the floats agree, and the torque only changes with the disturbance hold).
    """
    stage_inputs, accel = make_body_dynamics(p)
    L, inv_r = p.half_track_m, 1 / p.wheel_radius_m
    sin, cos = math.sin, math.cos
    last = [None, None, None]   # (τ_r, τ_l), end time and the stage inputs there, of the previous substep

    def inputs_at(taus: tuple, t: float):
        if taus == last[0] and (not schedule_varies or t == last[1]):
            return last[2]
        return stage_inputs(*taus, *schedule(t))

    def rk4_step(s: tuple, t: float, h: float, tau_r: float, tau_l: float) -> tuple:
        x, y, th, eta, phi_r, phi_l, v1, w1, e1 = s
        hh = 0.5 * h
        taus = (tau_r, tau_l)
        if schedule_varies:
            i_start, i_mid = inputs_at(taus, t), stage_inputs(tau_r, tau_l, *schedule(t + hh))
            t_end = t + h
            i_end = stage_inputs(tau_r, tau_l, *schedule(t_end))
        else:
            i_start = i_mid = i_end = inputs_at(taus, t)
            t_end = None
        last[0], last[1], last[2] = taus, t_end, i_end
        a1 = accel(v1, w1, e1, i_start)
        v2, w2, e2 = v1 + hh * a1[0], w1 + hh * a1[1], e1 + hh * a1[2]
        a2 = accel(v2, w2, e2, i_mid)
        v3, w3, e3 = v1 + hh * a2[0], w1 + hh * a2[1], e1 + hh * a2[2]
        a3 = accel(v3, w3, e3, i_mid)
        v4, w4, e4 = v1 + h * a3[0], w1 + h * a3[1], e1 + h * a3[2]
        a4 = accel(v4, w4, e4, i_end)
        th2, th3, th4 = th + hh * w1, th + hh * w2, th + h * w3
        c1, s1, c2, s2, c3, s3, c4, s4 = cos(th), sin(th), cos(th2), sin(th2), cos(th3), sin(th3), cos(th4), sin(th4)
        h6 = h / 6.0
        dv = h6 * (v1 + 2.0 * (v2 + v3) + v4)
        dw = h6 * (w1 + 2.0 * (w2 + w3) + w4)
        de = h6 * (e1 + 2.0 * (e2 + e3) + e4)
        return (
            x + h6 * ((v1 * c1 - e1 * s1) + 2.0 * ((v2 * c2 - e2 * s2) + (v3 * c3 - e3 * s3)) + (v4 * c4 - e4 * s4)),
            y + h6 * ((v1 * s1 + e1 * c1) + 2.0 * ((v2 * s2 + e2 * c2) + (v3 * s3 + e3 * c3)) + (v4 * s4 + e4 * c4)),
            th + dw, eta + de, phi_r + (dv + L * dw) * inv_r, phi_l + (dv - L * dw) * inv_r,
            v1 + h6 * (a1[0] + 2.0 * (a2[0] + a3[0]) + a4[0]),
            w1 + h6 * (a1[1] + 2.0 * (a2[1] + a3[1]) + a4[1]),
            e1 + h6 * (a1[2] + 2.0 * (a2[2] + a3[2]) + a4[2]))

    return rk4_step


@dataclass
class Simulator:
    """The robot plant stepped one control period at a time with held wheel torques."""

    robot: RobotParams
    scenario: Scenario = field(default_factory=lambda: SCENARIOS['nominal'])
    seed: int = 0
    control_period_s: float = 0.005
    max_substep_s: float = 0.001
    sensor_noise: SensorNoise = field(default_factory=SensorNoise)
    initial_pose: tuple[float, float, float] | None = None   # overrides the scenario's

    def __post_init__(self) -> None:
        if not (math.isfinite(self.control_period_s) and self.control_period_s > 0):
            raise ValueError(f'control_period_s must be > 0, got {self.control_period_s!r}')
        if not (math.isfinite(self.max_substep_s) and self.max_substep_s > 0):
            raise ValueError(f'max_substep_s must be > 0, got {self.max_substep_s!r}')
        pose = self.initial_pose if self.initial_pose is not None else self.scenario.initial_pose
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise ValueError(f'initial_pose must be 3 finite numbers [x, y, yaw], got {pose!r}')
        self.plant_robot = self.robot.with_mass_and_inertia_scaled(self.scenario.mass_scale,
                                                                   self.scenario.inertia_scale)
        self.substeps = max(1, math.ceil(self.control_period_s / self.max_substep_s - 1e-9))
        self._schedule = self.scenario.friction_schedule()
        self._rk4_step = make_rk4_step(self.plant_robot, self._schedule, self.scenario.friction_varies)
        self._body_acceleration = make_body_acceleration(self.plant_robot)
        self.reset(pose)

    def reset(self, pose: tuple[float, float, float]) -> None:
        """Robot at rest at `pose`, time zero, random streams restarted from the seed."""
        self.t = 0.0
        self.steps = 0
        self.state = PlantState(float(pose[0]), float(pose[1]), float(pose[2]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._disturbance_rng = np.random.default_rng(self.seed)
        self._noise_rng = np.random.default_rng(self.seed + 1000)
        self._disturbance_index = -1
        self.disturbance_nm = (0.0, 0.0)   # (right, left)
        self._next_disturbance_t = 0.0 if self.scenario.torque_noise_std_nm > 0 else math.inf
        self.applied_torque_nm = (0.0, 0.0)  # (right, left): command clipped to the limit, plus disturbance
        self.commanded_torque_nm = (0.0, 0.0)  # (right, left) after clipping

    def _disturbance_at(self, t: float) -> tuple[float, float]:
        """τ_d (right, left), redrawn every disturbance_hold_s of sim time (ZOH at 100 Hz by default).

        Draw k is `default_rng(seed).normal(0, σ, 2)` in sequence, i.e. row k of the
        `normal(0, σ, (N, 2))` table of docs/controllers.md §10 (columns right, left).
        """
        if t < self._next_disturbance_t:
            return self.disturbance_nm
        sigma, hold = self.scenario.torque_noise_std_nm, self.scenario.disturbance_hold_s
        index = math.floor(t / hold + 1e-9)
        while self._disturbance_index < index:
            right, left = self._disturbance_rng.normal(0.0, sigma, 2)
            self.disturbance_nm = (float(right), float(left))
            self._disturbance_index += 1
        self._next_disturbance_t = (index + 1 - 1e-9) * hold
        return self.disturbance_nm

    def step(self, torque_left_nm: float, torque_right_nm: float) -> None:
        """Advance one control period with the wheel torques held; non-finite commands count as zero."""
        limit = self.robot.torque_limit_nm
        commands = []
        for value in (torque_right_nm, torque_left_nm):
            value = float(value)
            commands.append(min(max(value, -limit), limit) if math.isfinite(value) else 0.0)
        self.commanded_torque_nm = (commands[0], commands[1])
        h = self.control_period_s / self.substeps
        t0, state, rk4_step = self.t, self.state, self._rk4_step
        for i in range(self.substeps):
            t = t0 + i * h
            d_right, d_left = self._disturbance_at(t)
            tau_r, tau_l = commands[0] + d_right, commands[1] + d_left
            state = rk4_step(state, t, h, tau_r, tau_l)
        self.applied_torque_nm = (tau_r, tau_l)
        self.state = PlantState(*state)
        self.steps += 1
        self.t = self.steps * self.control_period_s

    def body_acceleration_now(self) -> tuple[float, float, float]:
        """ν̇ at the current state with the torque last applied (for the accelerometer)."""
        s, k = self.state, self._schedule(self.t)
        tau_r, tau_l = self.applied_torque_nm
        return self._body_acceleration(s.v, s.omega, s.eta_dot, tau_r, tau_l, *k)

    # --- sensors ------------------------------------------------------------------------------

    def ground_truth(self) -> PoseTwist:
        """True pose of A and body twist (yaw wrapped to (−π, π])."""
        s = self.state
        return PoseTwist(s.x, s.y, wrap_angle(s.theta), s.v, s.omega, s.eta_dot)

    def _noise(self, sigma: float) -> float:
        return float(self._noise_rng.normal(0.0, sigma)) if sigma else 0.0

    def odometry(self) -> PoseTwist:
        """Pose and body twist as a localisation/odometry source gives them (with sensor noise)."""
        truth, n = self.ground_truth(), self.sensor_noise
        if n.is_zero:
            return truth
        return PoseTwist(truth.x + self._noise(n.position_m), truth.y + self._noise(n.position_m),
                         wrap_angle(truth.yaw + self._noise(n.yaw_rad)), truth.v + self._noise(n.speed_m_s),
                         truth.omega + self._noise(n.yaw_rate_rad_s),
                         truth.lateral_speed + self._noise(n.lateral_speed_m_s))

    def imu(self) -> ImuReading:
        """Yaw, gyro and accelerometer at the mount point r = (d_x, d_y): a_P = a_A + ω̇ ẑ×r − ω² r."""
        s, n = self.state, self.sensor_noise
        v_dot, w_dot, e_ddot = self.body_acceleration_now()
        dx, dy, _ = self.robot.imu_offset_m
        w = s.omega
        accel_x = v_dot - w * s.eta_dot - w_dot * dy - w * w * dx
        accel_y = e_ddot + w * s.v + w_dot * dx - w * w * dy
        return ImuReading(wrap_angle(s.theta + self._noise(n.yaw_rad)), w + self._noise(n.gyro_rad_s),
                          accel_x + self._noise(n.accel_m_s2), accel_y + self._noise(n.accel_m_s2),
                          self.robot.gravity_m_s2 + self._noise(n.accel_m_s2))

    def wheels(self) -> WheelReading:
        """Encoder-quantised wheel angles (whole ticks towards −∞), true rates and applied torques."""
        s, p = self.state, self.robot
        tick_rad = 2 * math.pi / p.encoder_ticks_per_rev
        r, L = p.wheel_radius_m, p.half_track_m
        tau_r, tau_l = self.applied_torque_nm
        return WheelReading(math.floor(s.phi_left / tick_rad) * tick_rad, math.floor(s.phi_right / tick_rad) * tick_rad,
                            (s.v - L * s.omega) / r, (s.v + L * s.omega) / r, tau_l, tau_r)
