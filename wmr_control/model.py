"""Robot parameters and the reduced dynamics of the slipping differential-drive robot.

Implements docs/model.md §2 (parameters) and §3 (plant): the generalised-coordinate matrices used to
derive the model (§3.1-§3.3), the reduced matrices M̄, C̄, B̄, the generalised forces (§3.4), the
explicit state equation (§3.5) and the actuated-channel form G, G⁻¹, f, f̂₀ (§3.6) that the
controllers invert. Pure: no rclpy. Scalar hot-path functions use ``math`` (they run thousands of
times per simulated second); the matrix forms use numpy and exist to state and check the model.

Conventions: body frame at the axle midpoint A (x forward, y left); the right wheel is at body
y = -L and the left at +L; ν = [v, ω, η̇] (forward speed, yaw rate, lateral slip speed of A).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Tuple

import numpy as np

from wmr_common.config import config_file, ros_parameters
from wmr_common.parameters import FLOAT, FLOAT_LIST, INT, Param, check_fields


ROBOT_PARAMETERS = tuple(p.prefixed('robot.') for p in (
    Param('mass_kg', FLOAT, 13.0, 'm, total mass including the wheels', 'kg', gt=0, le=1e4),
    Param('yaw_inertia_kgm2', FLOAT, 0.56, 'J, yaw inertia about the CG, without wheel spin', 'kg·m²', gt=0, le=1e4),
    Param('wheel_radius_m', FLOAT, 0.08, 'r, driven wheel radius', 'm', ge=1e-3, le=10.0),
    Param('track_width_m', FLOAT, 0.6, '2L, distance between the driven wheels', 'm', ge=1e-2, le=100.0),
    Param('cg_offset_m', FLOAT, 0.05, 'a, CG ahead of the axle midpoint (below castor_offset_m)', 'm', ge=0, le=100.0),
    Param('wheel_mass_kg', FLOAT, 0.8, 'm_w, part of mass_kg; wheel spin inertia m_w r²/2', 'kg', gt=0, le=1e4),
    Param('castor_offset_m', FLOAT, 0.35, 'd_c, castor ahead of the axle midpoint', 'm', gt=0, le=100.0),
    Param('viscous_friction', FLOAT_LIST, (2.0, 0.3, 1.0), 'B_x [N·s/m], B_θ [N·m·s], B_y [N·s/m] on (v, ω, lateral)',
          length=3, ge=0, le=1e6),
    Param('coulomb_friction', FLOAT_LIST, (3.0, 0.5, 0.5), 'C_x [N], C_θ [N·m], C_y [N]', length=3, ge=0, le=1e6),
    Param('friction_smoothing', FLOAT, 0.01, 'v_s: sgn(u) is smoothed as tanh(u / v_s)', 'm/s', ge=1e-6, le=10.0),
    Param('tyre_friction_coefficient', FLOAT, 0.6, 'μ, tyre/floor', gt=0, le=10.0),
    Param('cornering_stiffness_n_per_rad', FLOAT, 200.0, 'C_α, per driven wheel', 'N/rad', gt=0, le=1e7),
    Param('slip_regularisation_speed_m_s', FLOAT, 0.05, 'v_0 in the tyre slip angle', 'm/s', ge=1e-6, le=100.0),
    Param('torque_limit_nm', FLOAT, 2.5, 'τ_max per wheel (about the traction limit)', 'N·m', gt=0, le=10.0),
    Param('gravity_m_s2', FLOAT, 9.81, 'g', 'm/s²', gt=0, le=100.0),
    Param('encoder_ticks_per_rev', INT, 1200, 'encoder counts per wheel revolution', ge=1, le=1_000_000_000),
    Param('imu_offset_m', FLOAT_LIST, (0.0, 0.0, 0.1), 'IMU (imu_link) position in base_link [x, y, z]', 'm', length=3,
          ge=-100.0, le=100.0),
))
"""The robot's constants (docs/model.md §2); config/robot.yaml holds the same values (a test checks)."""


@dataclass(frozen=True)
class RobotParams:
    """Physical constants of the robot (config/robot.yaml, docs/model.md §2)."""

    mass_kg: float
    yaw_inertia_kgm2: float
    wheel_radius_m: float
    track_width_m: float
    cg_offset_m: float
    wheel_mass_kg: float
    castor_offset_m: float
    viscous_friction: tuple[float, float, float]
    coulomb_friction: tuple[float, float, float]
    friction_smoothing: float
    tyre_friction_coefficient: float
    cornering_stiffness_n_per_rad: float
    slip_regularisation_speed_m_s: float
    torque_limit_nm: float
    gravity_m_s2: float
    encoder_ticks_per_rev: int
    imu_offset_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        check_fields(self, ROBOT_PARAMETERS, 'robot.')
        if not self.cg_offset_m < self.castor_offset_m:
            raise ValueError('robot.cg_offset_m must lie in [0, castor_offset_m): the CG has to sit between '
                             'the axle and the castor for both driven wheels to carry load')
        if self.wheel_mass_kg >= self.mass_kg / 2:
            raise ValueError('robot.wheel_mass_kg must be below half of mass_kg (it is part of it)')

    # Derived quantities (docs/model.md §2, "derived").
    @cached_property
    def half_track_m(self) -> float:
        """L, half of the track width."""
        return self.track_width_m / 2

    @cached_property
    def wheel_spin_inertia_kgm2(self) -> float:
        """I_w = ½ m_w r²."""
        return 0.5 * self.wheel_mass_kg * self.wheel_radius_m ** 2

    @cached_property
    def effective_mass_kg(self) -> float:
        """m' = m + 2 I_w / r², the longitudinal effective mass."""
        return self.mass_kg + 2 * self.wheel_spin_inertia_kgm2 / self.wheel_radius_m ** 2

    @cached_property
    def yaw_inertia_total_kgm2(self) -> float:
        """I'' = J + 2 I_w L² / r², yaw inertia about the CG including wheel spin."""
        return self.yaw_inertia_kgm2 + 2 * self.wheel_spin_inertia_kgm2 * self.half_track_m ** 2 / self.wheel_radius_m ** 2

    @cached_property
    def yaw_inertia_axle_kgm2(self) -> float:
        """I' = I'' + m a², yaw inertia about the axle midpoint A."""
        return self.yaw_inertia_total_kgm2 + self.mass_kg * self.cg_offset_m ** 2

    @cached_property
    def wheel_normal_load_n(self) -> float:
        """N_w = m g (1 - a/d_c) / 2, normal load on each driven wheel (the castor takes the rest)."""
        return self.mass_kg * self.gravity_m_s2 * (1 - self.cg_offset_m / self.castor_offset_m) / 2

    def with_mass_and_inertia_scaled(self, mass_scale: float, inertia_scale: float) -> RobotParams:
        """The same robot with m and J multiplied (the `mismatch` plant of docs/controllers.md §10)."""
        return dataclasses.replace(self, mass_kg=self.mass_kg * mass_scale,
                                   yaw_inertia_kgm2=self.yaw_inertia_kgm2 * inertia_scale)


ROBOT_PARAM_NAMES = tuple(f.name for f in dataclasses.fields(RobotParams))


def robot_params_from_mapping(values: Mapping[str, Any]) -> RobotParams:
    """Build RobotParams from the `robot:` mapping of robot.yaml; unknown or missing keys are errors."""
    unknown = sorted(set(values) - set(ROBOT_PARAM_NAMES))
    missing = sorted(set(ROBOT_PARAM_NAMES) - set(values))
    if unknown or missing:
        raise ValueError(f'robot parameters: unknown {unknown}, missing {missing}')
    return RobotParams(**{name: values[name] for name in ROBOT_PARAM_NAMES})


def load_robot_params(path: Path | str | None = None) -> RobotParams:
    """Read the robot's constants from robot.yaml (default: the package's config/robot.yaml)."""
    path = Path(path) if path is not None else config_file('robot.yaml')
    params = ros_parameters(path)
    if 'robot' not in params:
        raise ValueError(f'{path}: no "robot" parameters')
    return robot_params_from_mapping(params['robot'])


# --- §3.1-§3.3: generalised coordinates q = [x, y, θ, η, φ_r, φ_l] and the reduction --------------

def constraint_matrix(p: RobotParams, theta: float) -> np.ndarray:
    """A(q) of §3.1: rolling without longitudinal slip of both wheels; η is the free lateral slip."""
    c, s, L, r = math.cos(theta), math.sin(theta), p.half_track_m, p.wheel_radius_m
    return np.array([[c, s, L, 0, -r, 0],
                     [c, s, -L, 0, 0, -r],
                     [-s, c, 0, -1, 0, 0]])


def velocity_basis(p: RobotParams, theta: float) -> np.ndarray:
    """S(q) of §3.1, q̇ = S ν, spanning the null space of A."""
    c, s, L, r = math.cos(theta), math.sin(theta), p.half_track_m, p.wheel_radius_m
    return np.array([[c, 0, -s], [s, 0, c], [0, 1, 0], [0, 0, 1], [1 / r, L / r, 0], [1 / r, -L / r, 0]])


def velocity_basis_rate(p: RobotParams, theta: float, omega: float) -> np.ndarray:
    """Ṡ = ∂S/∂θ · ω."""
    c, s = math.cos(theta), math.sin(theta)
    rate = np.zeros((6, 3))
    rate[0, 0], rate[0, 2], rate[1, 0], rate[1, 2] = -s * omega, -c * omega, c * omega, -s * omega
    return rate


def generalised_mass_matrix(p: RobotParams, theta: float) -> np.ndarray:
    """M(q) of §3.2 ((x, y) is the axle midpoint A, the CG sits a ahead of it)."""
    m, a = p.mass_kg, p.cg_offset_m
    M = np.zeros((6, 6))
    M[0, 0] = M[1, 1] = m
    M[0, 2] = M[2, 0] = -m * a * math.sin(theta)
    M[1, 2] = M[2, 1] = m * a * math.cos(theta)
    M[2, 2] = p.yaw_inertia_kgm2 + m * a ** 2
    M[4, 4] = M[5, 5] = p.wheel_spin_inertia_kgm2
    return M


def generalised_coriolis_vector(p: RobotParams, theta: float, theta_dot: float) -> np.ndarray:
    """C(q, q̇) q̇ of §3.2."""
    ma = p.mass_kg * p.cg_offset_m
    return np.array([-ma * theta_dot ** 2 * math.cos(theta), -ma * theta_dot ** 2 * math.sin(theta), 0, 0, 0, 0])


def reduced_mass_matrix(p: RobotParams) -> np.ndarray:
    """M̄ = Sᵀ M S (§3.3); constant."""
    ma = p.mass_kg * p.cg_offset_m
    return np.array([[p.effective_mass_kg, 0, 0],
                     [0, p.yaw_inertia_axle_kgm2, ma],
                     [0, ma, p.mass_kg]])


def reduced_coriolis_matrix(p: RobotParams, omega: float) -> np.ndarray:
    """C̄(ν) of §3.3, skew-symmetric (energy-conserving)."""
    m, ma = p.mass_kg, p.mass_kg * p.cg_offset_m
    return np.array([[0, -ma * omega, -m * omega],
                     [ma * omega, 0, 0],
                     [m * omega, 0, 0]])


def reduced_input_matrix(p: RobotParams) -> np.ndarray:
    """B̄ = Sᵀ B (§3.3): columns are (τ_r, τ_l); the lateral row is zero (no input acts sideways)."""
    r, L = p.wheel_radius_m, p.half_track_m
    return np.array([[1, 1], [L, -L], [0, 0]]) / r


# --- §3.4: generalised forces --------------------------------------------------------------------

def friction_force(p: RobotParams, v: float, omega: float, eta_dot: float,
                   k_viscous: float = 1.0, k_coulomb: float = 1.0) -> tuple[float, float, float]:
    """F(ν) of §3.4: viscous plus smoothed Coulomb friction on (v, ω, η̇), with variation multipliers."""
    (bx, bt, by), (cx, ct, cy), vs = p.viscous_friction, p.coulomb_friction, p.friction_smoothing
    return (k_viscous * bx * v + k_coulomb * cx * math.tanh(v / vs),
            k_viscous * bt * omega + k_coulomb * ct * math.tanh(omega / vs),
            k_viscous * by * eta_dot + k_coulomb * cy * math.tanh(eta_dot / vs))


def lateral_tyre_force(p: RobotParams, v: float, omega: float, eta_dot: float, k_grip: float = 1.0) -> float:
    """F_lat of §3.4: sum of the two driven wheels' saturating lateral forces (≈ -C_α · slip angle each)."""
    limit = p.tyre_friction_coefficient * k_grip * p.wheel_normal_load_n
    stiffness = p.cornering_stiffness_n_per_rad * k_grip
    v0_sq, L = p.slip_regularisation_speed_m_s ** 2, p.half_track_m
    v_right, v_left = v + L * omega, v - L * omega
    return -limit * (math.tanh(stiffness * eta_dot / (limit * math.sqrt(v_right * v_right + v0_sq)))
                     + math.tanh(stiffness * eta_dot / (limit * math.sqrt(v_left * v_left + v0_sq))))


def generalised_forces(p: RobotParams, v: float, omega: float, eta_dot: float, torque_right_nm: float,
                       torque_left_nm: float, k_viscous: float = 1.0, k_coulomb: float = 1.0,
                       k_grip: float = 1.0) -> tuple[float, float, float]:
    """Q = B̄τ − F(ν) + [0, 0, F_lat]: the forces of §3.5 (Q_v, Q_ω, Q_η)."""
    r, L = p.wheel_radius_m, p.half_track_m
    f_v, f_w, f_y = friction_force(p, v, omega, eta_dot, k_viscous, k_coulomb)
    return ((torque_right_nm + torque_left_nm) / r - f_v,
            L * (torque_right_nm - torque_left_nm) / r - f_w,
            lateral_tyre_force(p, v, omega, eta_dot, k_grip) - f_y)


# --- §3.5: explicit state equation --------------------------------------------------------------

BodyAcceleration = Callable[[float, float, float, float, float, float, float, float], Tuple[float, float, float]]
StageInputs = Tuple[float, float, float, float, float, float, float, float, float]
"""What ν̇ needs besides ν, fixed over an RK4 substep's stage: the torques' generalised forces
(Q_v, Q_ω inputs), the viscous and Coulomb coefficients times their multipliers, and −μ k_g N_w."""


class BodyDynamics(NamedTuple):
    """ν̇ of §3.5 split for the integrator: `stage_inputs` once per (torque, multipliers), `rate` per stage."""

    stage_inputs: Callable[..., StageInputs]        # (τ_r, τ_l, k_B=1, k_C=1, k_g=1) -> StageInputs
    rate: Callable[[float, float, float, StageInputs], Tuple[float, float, float]]   # (v, ω, η̇, inputs) -> ν̇


def make_body_dynamics(p: RobotParams) -> BodyDynamics:
    """ν̇ = (v̇, ω̇, η̈) of §3.5 as fast closures over p's constants.

    τ are the applied torques (disturbance already added), k the friction/grip multipliers of §3.4.
    The simulator evaluates `rate` four times per RK4 substep with the inputs the stages share, so the
    §3.4 forces are written out here rather than composed from friction_force() and
    lateral_tyre_force(); test_model checks the two against each other and the matrix form.
    """
    m, a, r, L = p.mass_kg, p.cg_offset_m, p.wheel_radius_m, p.half_track_m
    (bx, bt, by), (cx, ct, cy) = p.viscous_friction, p.coulomb_friction
    inv_vs, inv_m, inv_r, l_over_r = 1 / p.friction_smoothing, 1 / m, 1 / r, L / r
    inv_m_eff, inv_i_eff, ma = 1 / p.effective_mass_kg, 1 / p.yaw_inertia_total_kgm2, m * a
    grip_limit_n = p.tyre_friction_coefficient * p.wheel_normal_load_n
    stiffness_over_limit = p.cornering_stiffness_n_per_rad / grip_limit_n
    v0_sq = p.slip_regularisation_speed_m_s ** 2
    tanh, sqrt = math.tanh, math.sqrt

    def stage_inputs(tau_r, tau_l, k_viscous=1.0, k_coulomb=1.0, k_grip=1.0) -> StageInputs:
        return ((tau_r + tau_l) * inv_r, (tau_r - tau_l) * l_over_r, k_viscous * bx, k_viscous * bt, k_viscous * by,
                k_coulomb * cx, k_coulomb * ct, k_coulomb * cy, -grip_limit_n * k_grip)

    def rate(v, omega, eta_dot, inputs):
        force_v, force_w, b_v, b_w, b_y, c_v, c_w, c_y, neg_grip_n = inputs
        v_right, v_left = v + L * omega, v - L * omega
        slip = stiffness_over_limit * eta_dot  # k_g scales μ and C_α alike, so it cancels inside tanh
        f_lat = neg_grip_n * (tanh(slip / sqrt(v_right * v_right + v0_sq)) + tanh(slip / sqrt(v_left * v_left + v0_sq)))
        q_v = force_v - b_v * v - c_v * tanh(v * inv_vs)
        q_w = force_w - b_w * omega - c_w * tanh(omega * inv_vs)
        q_y = f_lat - b_y * eta_dot - c_y * tanh(eta_dot * inv_vs)
        omega_dot = (q_w - a * q_y) * inv_i_eff
        return ((q_v + m * omega * eta_dot + ma * omega * omega) * inv_m_eff, omega_dot,
                q_y * inv_m - omega * v - a * omega_dot)

    return BodyDynamics(stage_inputs, rate)


def make_body_acceleration(p: RobotParams) -> BodyAcceleration:
    """``f(v, ω, η̇, τ_r, τ_l, k_B, k_C, k_g) -> ν̇`` of §3.5 in one call (make_body_dynamics composed)."""
    stage_inputs, rate = make_body_dynamics(p)

    def body_acceleration(v, omega, eta_dot, tau_r, tau_l, k_viscous=1.0, k_coulomb=1.0, k_grip=1.0):
        return rate(v, omega, eta_dot, stage_inputs(tau_r, tau_l, k_viscous, k_coulomb, k_grip))

    return body_acceleration


@lru_cache(maxsize=16)
def _body_acceleration_of(p: RobotParams) -> BodyAcceleration:
    return make_body_acceleration(p)


def body_acceleration(p: RobotParams, v: float, omega: float, eta_dot: float, torque_right_nm: float,
                      torque_left_nm: float, k_viscous: float = 1.0, k_coulomb: float = 1.0,
                      k_grip: float = 1.0) -> tuple[float, float, float]:
    """ν̇ = (v̇, ω̇, η̈) of §3.5 for applied wheel torques (disturbance already added)."""
    return _body_acceleration_of(p)(v, omega, eta_dot, torque_right_nm, torque_left_nm,
                                    k_viscous, k_coulomb, k_grip)


# --- §3.6: actuated-channel form ẋ2a = f(ν) + G(τ + τ_d) on x2a = [v, ω] --------------------------

def input_gain(p: RobotParams) -> np.ndarray:
    """G = P_a M̄⁻¹ B̄ (2×2, columns τ_r, τ_l)."""
    mr = p.effective_mass_kg * p.wheel_radius_m
    ir = p.yaw_inertia_total_kgm2 * p.wheel_radius_m
    L = p.half_track_m
    return np.array([[1 / mr, 1 / mr], [L / ir, -L / ir]])


def wheel_acceleration_per_torque(p: RobotParams) -> tuple[float, float]:
    """(own, other): a wheel's angular acceleration [rad/s²] per N·m of its own and of the other wheel's
    torque, φ̈_r,l = (v̇ ± L ω̇)/r with [v̇, ω̇] = G τ (the same for both wheels by symmetry). The motor
    board's rate observer takes the drive torques in through it (docs/firmware.md "Drive")."""
    gain, r, L = input_gain(p), p.wheel_radius_m, p.half_track_m
    own = (gain[0, 0] + L * gain[1, 0]) / r     # right wheel from τ_r
    other = (gain[0, 1] + L * gain[1, 1]) / r   # right wheel from τ_l
    return float(own), float(other)


def input_gain_inverse(p: RobotParams) -> np.ndarray:
    """G⁻¹ = (r/2) [[m', I''/L], [m', −I''/L]]: desired [v̇, ω̇] → wheel torques [τ_r, τ_l]."""
    m_eff, i_eff, L = p.effective_mass_kg, p.yaw_inertia_total_kgm2, p.half_track_m
    return (p.wheel_radius_m / 2) * np.array([[m_eff, i_eff / L], [m_eff, -i_eff / L]])


def actuated_drift(p: RobotParams, v: float, omega: float, eta_dot: float, k_viscous: float = 1.0,
                   k_coulomb: float = 1.0, k_grip: float = 1.0) -> tuple[float, float]:
    """f(ν) of §3.6: the true unforced [v̇, ω̇] (includes the tyre-force moment)."""
    return body_acceleration(p, v, omega, eta_dot, 0.0, 0.0, k_viscous, k_coulomb, k_grip)[:2]


def nominal_drift(p: RobotParams, v: float, omega: float, eta_dot: float) -> tuple[float, float]:
    """f̂₀(ν) of §3.6: the controller's model of f (nominal friction, tyre force taken as 0)."""
    (bx, bt, by), (cx, ct, cy), vs = p.viscous_friction, p.coulomb_friction, p.friction_smoothing
    m, a = p.mass_kg, p.cg_offset_m
    return ((m * omega * eta_dot + m * a * omega * omega - bx * v - cx * math.tanh(v / vs)) / p.effective_mass_kg,
            (-bt * omega - ct * math.tanh(omega / vs) + a * (by * eta_dot + cy * math.tanh(eta_dot / vs)))
            / p.yaw_inertia_total_kgm2)


def steady_turn_slip_speed(p: RobotParams, v: float, omega: float) -> float:
    """Linear-tyre steady-state lateral slip speed η̇ ≈ −m ω v² / (2 C_α) of §3.7."""
    return -p.mass_kg * omega * v * v / (2 * p.cornering_stiffness_n_per_rad)
