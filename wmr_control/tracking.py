"""One control step of DSC, AFDSC or AFNNDSC: measured state + reference sample → wheel torques (docs/controllers.md §8).

`TrackingController.step(measured, reference, dt_s)` runs §8 with the actual time since the previous
call: the filter states (β̄, α_f) and the RBF weights are first advanced over dt with the inputs they
held since the previous step (exact for the filters), then the new step is computed. For a constant
period this is exactly §8's order (steps 10-11 of step k happen at the start of step k+1); for a late
step it keeps α_f consistent with α, so nothing spikes.

Non-finite inputs, or dt ≤ 0 after the first step, give zero torque and a fault code, and leave the
state untouched: a faulted call is not a step, so `dt_s` is the time since the last step that returned
no fault. The first step after construction or `reset()` sets α_f = α and β̄ = β_m (dt unused, 0 is
accepted).

Errors are actual − reference (§4.2, §11). Torques are per wheel: left and right, never an unnamed pair.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

from wmr_control import fuzzy
from wmr_control.dsc import along_course_error, lowpass_step, reaching_acceleration, surface_position_term
from wmr_control.gains import PRESETS, GainSet, check_discrete_loop_gain, check_for_robot
from wmr_control.geometry import wrap_angle
from wmr_control.los import KinematicLayer, measured_slip_angle
from wmr_control.model import RobotParams, input_gain_inverse, nominal_drift
from wmr_control.rbf import RbfConfig, RbfNetwork

class Algorithm(NamedTuple):
    """One tracking controller of the registry: what the CLI, launch files, reports and tests offer."""

    name: str
    label: str               # as tables and plots print it
    fuzzy_scheduled: bool    # §6: c1 and c2 = c3 from the fuzzy schedule (else the gain set's fixed values)
    uses_network: bool       # §7: the RBF compensator
    description: str


MAX_CONTROL_RATE_HZ = 5000.0
"""The highest control rate: the controller's `rate_hz` bound, and `wmr run` / `sweep`'s `--rate`."""

ALGORITHMS: dict[str, Algorithm] = {a.name: a for a in (
    Algorithm('dsc', 'DSC', False, False, 'dynamic surface control with fixed gains (§4, §5)'),
    Algorithm('afdsc', 'AFDSC', True, False, 'DSC with fuzzy-scheduled gains (§6)'),
    Algorithm('afnndsc', 'AFNNDSC', True, True, 'AFDSC with the adaptive RBF compensator (§7)'),
)}
"""The registry of controllers (docs/extending.md): iterating it gives the names."""


class ReferenceSample(NamedTuple):
    """The reference at the step time: position, tangent heading, speed and yaw rate (§2)."""

    x: float              # x_d [m]
    y: float              # y_d [m]
    yaw: float            # θ_d [rad]
    v: float              # v_d [m/s], > 0 for this design (§4.3)
    omega: float          # ω_d [rad/s]


class Fault(IntEnum):
    """Why a step commanded zero torque (0: it did not)."""

    NONE = 0
    MEASUREMENT_NOT_FINITE = 1
    REFERENCE_NOT_FINITE = 2
    INTERVAL_INVALID = 3


class TrackingSignals(NamedTuple):
    """Internal signals of one step, in the fixed order of the controller/state Float64MultiArray.

    `SIGNAL_NAMES` are the labels, `tuple(signals)` the values. On a faulted step every entry is NaN
    except `saturated` (0) and `fault` (the Fault code).
    """

    e_s_m: float                  # along-track error
    e_n_m: float                  # cross-track error
    psi_rad: float                # course error χ − θ_d
    z_rad: float                  # LOS course error ψ − ψ_r
    e_x_m: float                  # x − x_d
    e_y_m: float                  # y − y_d
    e_theta_rad: float            # wrap(θ − θ_d); settles at minus the slip angle (§3.7)
    e_chi_rad: float              # wrap(θ + atan2(η̇, v) − θ_d): velocity-direction error (§11)
    beta_bar_rad: float           # low-passed slip angle
    lookahead_m: float            # LOS look-ahead Δ
    s_v_m_s: float                # sliding variable, v channel
    s_omega_rad_s: float          # sliding variable, ω channel
    alpha_v_m_s: float            # virtual control v_c
    alpha_omega_rad_s: float      # virtual control ω_c
    alpha_f_v_m_s: float          # filtered virtual control
    alpha_f_omega_rad_s: float
    c1_x: float                   # kinematic gains (scheduled for AFDSC / AFNNDSC)
    c1_y: float
    c1_theta: float
    c2_v: float                   # switching gains
    c2_omega: float
    c3_v: float                   # proportional reaching gains
    c3_omega: float
    phi_hat_v_m_s2: float         # RBF compensation Φ̂ (0 without the network)
    phi_hat_omega_rad_s2: float
    torque_cmd_left_nm: float     # command before clipping to the torque limit
    torque_cmd_right_nm: float
    saturated: float              # 1 if a command exceeded the limit (RBF adaptation frozen), else 0
    fault: float                  # Fault code


SIGNAL_NAMES: tuple[str, ...] = TrackingSignals._fields


def _faulted_signals(fault: Fault) -> TrackingSignals:
    nan = math.nan
    return TrackingSignals(*([nan] * (len(SIGNAL_NAMES) - 2)), 0.0, float(fault))


class ControlOutput(NamedTuple):
    """Wheel torques to hold until the next step, the signals to publish, and a fault reason ('' if none)."""

    torque_left_nm: float
    torque_right_nm: float
    signals: TrackingSignals
    fault_reason: str


@dataclass(frozen=True)
class ControllerConfig:
    """Which controller, with which gains, at which nominal rate (the rate only feeds the §15 guard)."""

    algorithm: str = 'afnndsc'
    gains: GainSet = field(default_factory=lambda: PRESETS['robust'])
    rbf: RbfConfig = field(default_factory=RbfConfig)
    slip_compensation: bool = True
    control_period_s: float = 0.005

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f'unknown algorithm {self.algorithm!r}; known: {", ".join(ALGORITHMS)}')
        if not isinstance(self.gains, GainSet):
            raise ValueError(f'gains must be a GainSet, got {type(self.gains).__name__}')
        if not isinstance(self.rbf, RbfConfig):
            raise ValueError(f'rbf must be an RbfConfig, got {type(self.rbf).__name__}')
        if not isinstance(self.slip_compensation, bool):
            raise ValueError(f'slip_compensation must be a bool, got {self.slip_compensation!r}')
        check_discrete_loop_gain(self.gains, self.fuzzy_scheduled, self.control_period_s)

    @property
    def fuzzy_scheduled(self) -> bool:
        """AFDSC and AFNNDSC schedule c1 and c2 = c3 with the §6 fuzzy system."""
        return ALGORITHMS[self.algorithm].fuzzy_scheduled

    @property
    def uses_network(self) -> bool:
        """AFNNDSC adds the §7 RBF compensator."""
        return ALGORITHMS[self.algorithm].uses_network


class TrackingController:
    """DSC / AFDSC / AFNNDSC (docs/controllers.md §4-§8) for one robot; holds the filter and adaptive state."""

    def __init__(self, robot: RobotParams, config: ControllerConfig | None = None) -> None:
        config = config if config is not None else ControllerConfig()
        check_for_robot(config.gains, robot)
        self.robot = robot
        self.config = config
        g = config.gains
        self._layer = KinematicLayer(g, robot.half_track_m)
        self._nominal_base_lookahead = self._layer.base_lookahead(g.c1[1])
        self._network = RbfNetwork(config.rbf) if config.uses_network else None
        self._fuzzy_scheduled = config.fuzzy_scheduled
        self._use_nominal_drift = not (config.uses_network and config.rbf.mode == 'full')
        (self._g_rv, self._g_rw), (self._g_lv, self._g_lw) = input_gain_inverse(robot).tolist()
        self._torque_limit = robot.torque_limit_nm
        self._inv_filter_tc = 1.0 / g.filter_time_constant_s
        self._inv_slip_tc = 1.0 / g.slip_angle_time_constant_s
        self._inv_error_scale = tuple(1.0 / s for s in g.fuzzy_error_scale)
        self._inv_rate_scale = tuple(1.0 / s for s in g.fuzzy_rate_scale)
        self.reset()

    def reset(self) -> None:
        """Clear the filters and the adaptive weights; the next step re-initialises α_f = α, β̄ = β_m."""
        self._initialised = False
        self._beta_bar = 0.0
        self._beta_measured = 0.0
        self._alpha_f = (0.0, 0.0)
        self._alpha = (0.0, 0.0)
        self._pending_adaptation = None   # (γ, S_v, S_ω) of the last unsaturated step, integrated next step
        if self._network is not None:
            self._network.reset()

    @property
    def weights(self):
        """The RBF weights μ̂ (n×2 array, a copy), or None without the network."""
        return None if self._network is None else self._network.weights.copy()

    @staticmethod
    def _fault(fault: Fault, reason: str) -> ControlOutput:
        return ControlOutput(0.0, 0.0, _faulted_signals(fault), reason)

    def step(self, measured, reference, dt_s: float) -> ControlOutput:
        """One §8 step: PoseTwist-like `measured`, ReferenceSample-like `reference`, dt_s since the last step."""
        x, y, theta = measured.x, measured.y, measured.yaw
        v, omega, eta_dot = measured.v, measured.omega, measured.lateral_speed
        x_d, y_d, theta_d, v_d, omega_d = reference.x, reference.y, reference.yaw, reference.v, reference.omega
        isfinite = math.isfinite
        # A sum is finite iff every term is (overflow of the sum of finite values also counts as a fault).
        if not isfinite(x + y + theta + v + omega + eta_dot):
            return self._fault(Fault.MEASUREMENT_NOT_FINITE, f'measured state not finite: {tuple(measured)!r}')
        if not isfinite(x_d + y_d + theta_d + v_d + omega_d):
            return self._fault(Fault.REFERENCE_NOT_FINITE, f'reference not finite: {tuple(reference)!r}')
        if not (isfinite(dt_s) and (dt_s > 0 or (dt_s == 0 and not self._initialised))):
            return self._fault(Fault.INTERVAL_INVALID, f'time since the last step must be finite and > 0, '
                                                       f'got {dt_s!r}')
        config, gains, network = self.config, self.config.gains, self._network

        # §8 steps 10-11 of the previous step, over the actual interval.
        if self._initialised:
            beta_bar = lowpass_step(self._beta_bar, self._beta_measured, dt_s, gains.slip_angle_time_constant_s)
            tf = gains.filter_time_constant_s
            alpha_f_v = lowpass_step(self._alpha_f[0], self._alpha[0], dt_s, tf)
            alpha_f_w = lowpass_step(self._alpha_f[1], self._alpha[1], dt_s, tf)
            if self._pending_adaptation is not None:
                network.adapt(*self._pending_adaptation, dt_s)

        # 1-3: slip angle, course frame, path errors (§4.1-§4.2).
        beta_measured = (measured_slip_angle(v, eta_dot, gains.slip_angle_speed_m_s)
                         if config.slip_compensation else 0.0)
        if not self._initialised:
            beta_bar = beta_measured
        beta_bar_dot = (beta_measured - beta_bar) * self._inv_slip_tc
        layer = self._layer
        errors = layer.path_errors(x, y, theta, v, omega, eta_dot, beta_bar, beta_bar_dot,
                                   x_d, y_d, theta_d, v_d, omega_d)

        # 4: gains (§6).
        if self._fuzzy_scheduled:
            inv_e, inv_r = self._inv_error_scale, self._inv_rate_scale
            c1x, c2v = fuzzy.schedule(errors.e_s * inv_e[0], errors.e_s_dot * inv_r[0])
            c1y = fuzzy.schedule(errors.e_n * inv_e[1], errors.e_n_dot * inv_r[1])[0]
            nominal_course = layer.los_course(errors, self._nominal_base_lookahead)  # z₀: no circular dependence
            c1t, c2w = fuzzy.schedule(nominal_course.z * inv_e[2], errors.psi_dot * inv_r[2])
            c3v, c3w = c2v, c2w
            base = layer.base_lookahead(c1y)
            course = (nominal_course if base == self._nominal_base_lookahead  # Δ_min binds for both
                      else layer.los_course(errors, base))
        else:
            c1x, c1y, c1t = gains.c1
            c2v, c2w = gains.c2
            c3v, c3w = gains.c3
            course = layer.los_course(errors, self._nominal_base_lookahead)

        # 5: virtual control (§4.3).
        alpha_v, alpha_w = layer.virtual_control(errors, course, c1x, c1t, v_d, omega_d, eta_dot,
                                                 beta_bar, beta_bar_dot)

        # 6: DSC filter derivative (§5.1).
        if not self._initialised:
            alpha_f_v, alpha_f_w = alpha_v, alpha_w
        alpha_f_dot_v = (alpha_v - alpha_f_v) * self._inv_filter_tc
        alpha_f_dot_w = (alpha_w - alpha_f_w) * self._inv_filter_tc

        # 7: sliding variable (§5.2).
        zeta_x, zeta_x_dot = along_course_error(errors.e_s, errors.e_n, errors.psi, errors.e_s_dot,
                                                errors.e_n_dot, errors.psi_dot)
        (lam_x, lam_t), (bound_v, bound_w) = gains.surface_gain, gains.surface_bound
        sigma_v, sigma_v_dot = surface_position_term(zeta_x, zeta_x_dot, lam_x, bound_v)
        sigma_w, sigma_w_dot = surface_position_term(course.z, course.z_dot, lam_t, bound_w)
        s_v = v - alpha_f_v + sigma_v
        s_w = omega - alpha_f_w + sigma_w

        # 8: model and network compensation (§3.6, §7).
        drift_v, drift_w = nominal_drift(self.robot, v, omega, eta_dot) if self._use_nominal_drift else (0.0, 0.0)
        if network is not None:
            gamma = network.features(x, y, theta, v, omega, eta_dot)
            phi_v, phi_w = network.output(gamma)
        else:
            phi_v = phi_w = 0.0

        # 9: torque (§5.3, §7.3).
        phi_v_layer, phi_w_layer = gains.boundary_layer
        accel_v = alpha_f_dot_v - sigma_v_dot - drift_v - phi_v - reaching_acceleration(s_v, c2v, c3v, phi_v_layer)
        accel_w = alpha_f_dot_w - sigma_w_dot - drift_w - phi_w - reaching_acceleration(s_w, c2w, c3w, phi_w_layer)
        torque_right = self._g_rv * accel_v + self._g_rw * accel_w
        torque_left = self._g_lv * accel_v + self._g_lw * accel_w
        limit = self._torque_limit
        saturated = abs(torque_right) > limit or abs(torque_left) > limit

        # State for steps 10-11 (applied at the start of the next step).
        self._beta_bar, self._beta_measured = beta_bar, beta_measured
        self._alpha_f, self._alpha = (alpha_f_v, alpha_f_w), (alpha_v, alpha_w)
        if network is not None:
            self._pending_adaptation = None if saturated else (gamma, s_v, s_w)
        self._initialised = True

        signals = TrackingSignals(
            errors.e_s, errors.e_n, errors.psi, course.z, x - x_d, y - y_d, wrap_angle(theta - theta_d),
            wrap_angle(theta + math.atan2(eta_dot, v) - theta_d), beta_bar, course.lookahead,
            s_v, s_w, alpha_v, alpha_w, alpha_f_v, alpha_f_w, c1x, c1y, c1t, c2v, c2w, c3v, c3w,
            phi_v, phi_w, torque_left, torque_right, float(saturated), 0.0)
        return ControlOutput(min(max(torque_left, -limit), limit), min(max(torque_right, -limit), limit),
                             signals, '')
