"""State estimation from the robot's own sensors: an EKF relative to wheel odometry (docs/estimation.md).

Pure (no rclpy). The filter estimates what the controllers need (x, y, θ, v, ω, η̇) from encoder
odometry that cannot see slip, a biased and tilted IMU and optional late pose fixes.

State (docs/estimation.md §2), n = 10:

    s = [D_x, D_y, δθ, v, ω, ξ, b_g, b_ax, b_ay, k]

* D = p − p_o, δθ = θ − θ_o: the true pose minus the encoder pose (x_o, y_o, θ_o) of `odom`. The
  encoder pose is exact but for lateral slip (model.md §3.1: no longitudinal slip, θ = r(φ_r − φ_l)/2L),
  so the odometry increments drive the prediction and the filter only has to estimate the drift
  the slip adds. Its quantisation never accumulates (the counts are absolute).
* v, ω: forward speed and yaw rate; ξ = η̇ + a ω: the lateral speed of the centre of gravity, whose
  dynamics (model.md §3.5) need no ω̇: ξ̇ = k Q_η(v, ω, η̇)/m − ω v, with the nominal lateral tyre and
  friction force Q_η of §3.4 scaled by k (cornering stiffness over mass, unknown: a random walk).
* b_g: gyro z bias; b_ax, b_ay: accelerometer bias after gravity removal, in base_link axes.

Measurements: wheel v and ω (odometry twist), gyro z, the accelerometer (x drives v's prediction,
y measures k Q_η/m + (d_x − a) ω̇ − d_y ω² + b_ay), zero-velocity at rest (standstill calibration) and
pose fixes, applied at their stamps by replaying a short history (exact), Mahalanobis-gated.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from wmr_common.parameters import FLOAT, FLOAT_LIST, Param, check_fields
from wmr_control.geometry import wrap_angle
from wmr_control.model import RobotParams

N_STATES = 10
DX, DY, DTH, V, W, XI, BG, BAX, BAY, K = range(N_STATES)
STATE_NAMES = ('drift_x_m', 'drift_y_m', 'drift_yaw_rad', 'v_m_s', 'omega_rad_s', 'cg_lateral_speed_m_s',
               'gyro_bias_rad_s', 'accel_bias_x_m_s2', 'accel_bias_y_m_s2', 'lateral_force_scale')
CHI2_3_999 = 16.266   # 99.9 % quantile of χ²(3): the fix gate
K_RANGE = (0.2, 5.0)  # physically sensible band of the lateral-force scale


ESTIMATOR_PARAMETERS = tuple(p.prefixed('estimator.') for p in (
    Param('drift_position_m2_per_s', FLOAT, 1e-7, 'process noise: longitudinal wheel slip / radius error on D', 'm²/s', gt=0, le=1e6),
    Param('drift_yaw_rad2_per_s', FLOAT, 1e-9, 'process noise: encoder heading drift on δθ', 'rad²/s', gt=0, le=1e6),
    Param('speed_accel_m2_s3', FLOAT, 4.0, 'process noise: v random walk without an accelerometer input', 'm²/s³', gt=0, le=1e6),
    Param('speed_with_imu_m2_s3', FLOAT, 1e-3, 'process noise: v random walk on top of the accelerometer input', 'm²/s³', gt=0, le=1e6),
    Param('yaw_accel_rad2_s3', FLOAT, 25.0, 'process noise: ω random walk', 'rad²/s³', gt=0, le=1e6),
    Param('lateral_accel_m2_s3', FLOAT, 1e-5, 'process noise: ξ, unmodelled lateral force / m', 'm²/s³', gt=0, le=1e6),
    Param('gyro_bias_rad2_s3', FLOAT, 1e-9, 'process noise: gyro bias random walk', 'rad²/s³', gt=0, le=1e6),
    Param('accel_bias_m2_s5', FLOAT, 1e-5, 'process noise: accelerometer bias random walk', 'm²/s⁵', gt=0, le=1e6),
    Param('force_scale_per_s', FLOAT, 1e-5, 'process noise: k random walk', '1/s', gt=0, le=1e6),
    Param('accel_noise_m_s2', FLOAT, 0.03, 'accelerometer σ where imu/data carries no covariance', 'm/s²', gt=0, le=1e6),
    Param('wheel_speed_model_m_s', FLOAT, 1e-3, 'model error added to the odometry v variance (wheel radius, rate filtering)', 'm/s', gt=0, le=1e6),
    Param('wheel_yaw_rate_model_rad_s', FLOAT, 1e-3, 'model error added to the odometry ω variance', 'rad/s', gt=0, le=1e6),
    Param('gyro_model_rad_s', FLOAT, 2e-4, 'model error added to the gyro variance (scale factor, cross-axis)', 'rad/s', gt=0, le=1e6),
    Param('accel_model_m_s2', FLOAT, 0.1, 'lateral force model error (docs/estimation.md §3.2)', 'm/s²', gt=0, le=1e6),
    Param('attitude_noise_rad', FLOAT, 8.7e-4, 'IMU roll/pitch noise: adds g·σ to the gravity-free force', 'rad', gt=0, le=1e6),
    Param('yaw_rate_derivative_noise_rad_s2', FLOAT, 0.5, 'σ of the ω̇ used in the lateral force', 'rad/s²', gt=0, le=1e6),
    Param('zero_velocity_m_s', FLOAT, 1e-4, 'σ of the standstill pseudo-measurement', 'm/s', gt=0, le=1e6),
    Param('initial_pose_std', FLOAT_LIST, (1e-3, 1e-3, 1e-3), 'initial σ of [x m, y m, yaw rad]', length=3, gt=0, le=1e3),
    Param('initial_gyro_bias_rad_s', FLOAT, 0.01, 'initial σ of the gyro bias', 'rad/s', gt=0, le=1e6),
    Param('initial_accel_bias_m_s2', FLOAT, 0.1, 'initial σ of the accelerometer bias', 'm/s²', gt=0, le=1e6),
    Param('initial_force_scale_std', FLOAT, 0.25, 'initial σ of the lateral-force scale k', gt=0, le=1e6),
    Param('rest_speed_m_s', FLOAT, 0.01, 'standstill: odometry speed below this', 'm/s', gt=0, le=1e6),
    Param('rest_yaw_rate_rad_s', FLOAT, 0.03, 'standstill: odometry yaw rate below this', 'rad/s', gt=0, le=1e6),
    Param('rest_time_s', FLOAT, 0.1, 'standstill: for this long (then the biases are calibrated)', 's', gt=0, le=1e6),
    Param('fix_gate_chi2', FLOAT, CHI2_3_999, 'a fix whose χ²(3) distance is larger is refused (99.9 % quantile)', gt=0, le=1e6),
    Param('fix_hold_s', FLOAT, 0.0, 'a fix is applied at the first step >= its stamp + this (deterministic in lockstep)', 's', ge=0, le=10.0),
    Param('history_s', FLOAT, 1.0, 'steps kept to apply a late fix at its stamp (>= fix_hold_s)', 's', gt=0, le=60.0),
    Param('max_dt_s', FLOAT, 0.5, 'a longer gap between steps resets the filter', 's', gt=0, le=10.0),
))
"""The filter's noise model and behaviour (docs/estimation.md §4: every value and why), checked by EstimatorConfig."""
_DEFAULTS = {p.name[len('estimator.'):]: p.default for p in ESTIMATOR_PARAMETERS}


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise model and behaviour of the filter; the defaults and limits are ESTIMATOR_PARAMETERS'."""

    drift_position_m2_per_s: float = _DEFAULTS['drift_position_m2_per_s']
    drift_yaw_rad2_per_s: float = _DEFAULTS['drift_yaw_rad2_per_s']
    speed_accel_m2_s3: float = _DEFAULTS['speed_accel_m2_s3']
    speed_with_imu_m2_s3: float = _DEFAULTS['speed_with_imu_m2_s3']
    yaw_accel_rad2_s3: float = _DEFAULTS['yaw_accel_rad2_s3']
    lateral_accel_m2_s3: float = _DEFAULTS['lateral_accel_m2_s3']
    gyro_bias_rad2_s3: float = _DEFAULTS['gyro_bias_rad2_s3']
    accel_bias_m2_s5: float = _DEFAULTS['accel_bias_m2_s5']
    force_scale_per_s: float = _DEFAULTS['force_scale_per_s']
    accel_noise_m_s2: float = _DEFAULTS['accel_noise_m_s2']
    wheel_speed_model_m_s: float = _DEFAULTS['wheel_speed_model_m_s']
    wheel_yaw_rate_model_rad_s: float = _DEFAULTS['wheel_yaw_rate_model_rad_s']
    gyro_model_rad_s: float = _DEFAULTS['gyro_model_rad_s']
    accel_model_m_s2: float = _DEFAULTS['accel_model_m_s2']
    attitude_noise_rad: float = _DEFAULTS['attitude_noise_rad']
    yaw_rate_derivative_noise_rad_s2: float = _DEFAULTS['yaw_rate_derivative_noise_rad_s2']
    zero_velocity_m_s: float = _DEFAULTS['zero_velocity_m_s']
    initial_pose_std: tuple[float, float, float] = _DEFAULTS['initial_pose_std']
    initial_gyro_bias_rad_s: float = _DEFAULTS['initial_gyro_bias_rad_s']
    initial_accel_bias_m_s2: float = _DEFAULTS['initial_accel_bias_m_s2']
    initial_force_scale_std: float = _DEFAULTS['initial_force_scale_std']
    rest_speed_m_s: float = _DEFAULTS['rest_speed_m_s']
    rest_yaw_rate_rad_s: float = _DEFAULTS['rest_yaw_rate_rad_s']
    rest_time_s: float = _DEFAULTS['rest_time_s']
    fix_gate_chi2: float = _DEFAULTS['fix_gate_chi2']
    fix_hold_s: float = _DEFAULTS['fix_hold_s']
    history_s: float = _DEFAULTS['history_s']
    max_dt_s: float = _DEFAULTS['max_dt_s']

    def __post_init__(self) -> None:
        check_fields(self, ESTIMATOR_PARAMETERS, 'estimator.')
        if self.history_s < self.fix_hold_s:
            raise ValueError('estimator history_s must be at least fix_hold_s')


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
    return all(math.isfinite(v) for v in values)


def check_odometry(sample: OdometryInput) -> str:
    """'' when usable, else the reason it is refused."""
    if not _finite(*sample):
        return 'odometry has a non-finite value'
    if not (sample.var_v > 0 and sample.var_omega > 0):
        return 'odometry twist covariance is missing or not positive (v, ω variances must be > 0)'
    return ''


def check_imu(sample: ImuInput) -> str:
    values = (*sample.gyro, *sample.accel, *(sample.roll_pitch or ()), sample.var_gyro, sample.var_accel)
    if len(sample.gyro) != 3 or len(sample.accel) != 3 or not _finite(*values):
        return 'IMU sample has a non-finite value'
    if not (sample.var_gyro > 0 and sample.var_accel > 0):
        return 'IMU covariance is missing or not positive'
    if sample.roll_pitch is not None and max(abs(a) for a in sample.roll_pitch) > 0.5:
        return 'IMU roll/pitch above 0.5 rad: not a robot on its wheels'
    return ''


def check_fix(fix: PoseFix) -> str:
    if len(fix.covariance) != 9 or not _finite(fix.x_m, fix.y_m, fix.yaw_rad, *fix.covariance):
        return 'fix has a non-finite value or no 3×3 covariance'
    c = np.array(fix.covariance, dtype=float).reshape(3, 3)
    if not np.allclose(c, c.T, rtol=1e-6, atol=1e-15):
        return 'fix covariance is not symmetric'
    try:
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        return 'fix covariance is not positive definite'
    return ''


def level_rotation(roll: float, pitch: float):
    """Ry(pitch)·Rx(roll) as a function on 3-vectors: imu_link → the level frame (yaw dropped)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)

    def rotate(u):
        uy = cr * u[1] - sr * u[2]
        uz = sr * u[1] + cr * u[2]
        return (cp * u[0] + sp * uz, uy, -sp * u[0] + cp * uz)
    return rotate


def tilt_from_specific_force(f: tuple[float, float, float]) -> tuple[float, float]:
    """(roll, pitch) that level a specific force measured at rest (gravity only)."""
    roll = math.atan2(f[1], f[2])
    pitch = math.atan2(-f[0], math.hypot(f[1], f[2]))
    return roll, pitch


class LateralModel:
    """ξ̇ = k Q_η(v, ω, ξ − a ω)/m − ω v and its partial derivatives (model.md §3.4-§3.5, nominal friction)."""

    def __init__(self, robot: RobotParams) -> None:
        self.a = robot.cg_offset_m
        self.L = robot.half_track_m
        self.inv_m = 1.0 / robot.mass_kg
        self.limit = robot.tyre_friction_coefficient * robot.wheel_normal_load_n
        self.c_over_limit = robot.cornering_stiffness_n_per_rad / self.limit
        self.v0_sq = robot.slip_regularisation_speed_m_s ** 2
        self.b_y = robot.viscous_friction[2]
        self.c_y = robot.coulomb_friction[2]
        self.inv_vs = 1.0 / robot.friction_smoothing

    def force(self, v: float, omega: float, eta_dot: float):
        """Q_η and its partials (∂v, ∂ω, ∂η̇), all per the nominal model."""
        L, lim, c = self.L, self.limit, self.c_over_limit
        q = dq_v = dq_w = dq_e = 0.0
        for vi, dvi_dw in ((v + L * omega, L), (v - L * omega, -L)):
            s_sq = vi * vi + self.v0_sq
            s = math.sqrt(s_sq)
            u = c * eta_dot / s
            t = math.tanh(u)
            sech2 = 1.0 - t * t
            q -= lim * t
            dq_e -= lim * sech2 * c / s
            du_dvi = -u * vi / s_sq
            dq_v -= lim * sech2 * du_dvi
            dq_w -= lim * sech2 * du_dvi * dvi_dw
        tc = math.tanh(eta_dot * self.inv_vs)
        q -= self.b_y * eta_dot + self.c_y * tc
        dq_e -= self.b_y + self.c_y * self.inv_vs * (1.0 - tc * tc)
        return q, dq_v, dq_w, dq_e


@dataclass
class _Record:
    """One event of the history: a step (odometry + IMU of t) or a fix, and the filter after it."""

    t: float
    kind: int                       # 0 step, 1 fix (the order of events at equal stamps)
    odom_pose: tuple                # encoder pose at t (a fix: interpolated between its steps)
    odom: OdometryInput | None
    accel_base: tuple | None        # gravity-free specific force in base_link (x, y), step only
    gyro_z: float | None
    var_gyro: float
    var_accel: float
    at_rest: bool
    fix: PoseFix | None
    state: np.ndarray | None = None
    cov: np.ndarray | None = None
    fix_result: str = ''
    counted: bool = False


class Counters:
    """What the diagnostics report."""

    def __init__(self) -> None:
        self.steps = 0
        self.refused_odometry = 0
        self.refused_imu = 0
        self.fixes_accepted = 0
        self.fixes_gated = 0
        self.fixes_refused = 0
        self.fixes_late = 0
        self.resets = 0
        self.replays = 0
        self.last_refusal = ''


class StateEstimator:
    """The filter with its history; `step()` per odometry (+ IMU) sample, `add_fix()` per fix."""

    def __init__(self, robot: RobotParams, config: EstimatorConfig | None = None) -> None:
        self.robot = robot
        self.config = config if config is not None else EstimatorConfig()
        self.lateral = LateralModel(robot)
        self.imu_offset = robot.imu_offset_m
        self.gravity = robot.gravity_m_s2
        self.counters = Counters()
        self.innovations = {name: _RunningStats() for name in ('wheel_v', 'wheel_omega', 'gyro', 'accel_y', 'fix')}
        self.recent_fix_nis: list[float] = []
        self._identity = np.eye(N_STATES)
        self._live = True
        # encoder quantisation (whole ticks, uniform): in the encoder pose, never accumulated (§3.4)
        tick_m = robot.wheel_radius_m * 2 * math.pi / robot.encoder_ticks_per_rev
        self.quantisation_variance = np.diag([tick_m ** 2 / 24, tick_m ** 2 / 24, tick_m ** 2 / (6 * robot.track_width_m ** 2)])
        cfg = self.config
        self._model_var = (cfg.wheel_speed_model_m_s ** 2, cfg.wheel_yaw_rate_model_rad_s ** 2, cfg.gyro_model_rad_s ** 2,
                           cfg.accel_model_m_s2 ** 2)
        self._q_rates = np.array([cfg.drift_position_m2_per_s, cfg.drift_position_m2_per_s, cfg.drift_yaw_rad2_per_s,
                                  cfg.speed_accel_m2_s3, cfg.yaw_accel_rad2_s3, cfg.lateral_accel_m2_s3,
                                  cfg.gyro_bias_rad2_s3, cfg.accel_bias_m2_s5, cfg.accel_bias_m2_s5,
                                  cfg.force_scale_per_s])
        self.reset()

    # --- lifecycle ----------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget everything (a new run): the next step initialises the filter on its odometry."""
        self._history: list[_Record] = []
        self._pending_fixes: list[tuple[float, PoseFix]] = []
        self._rest_since: float | None = None
        self._last_counts_pose: tuple | None = None
        self._tilt_sum = [0.0, 0.0, 0.0]
        self._tilt_n = 0
        self.tilt: tuple[float, float] | None = None     # (roll, pitch) of imu_link from the last rest
        self.calibration = 'waiting for rest'
        self.last_estimate: Estimate | None = None

    # --- inputs -------------------------------------------------------------------------------

    def step(self, t: float, odom: OdometryInput, imu: ImuInput | None = None) -> Estimate | str:
        """Process the sensors of time t; returns the estimate of t, or the reason the sample was refused."""
        reason = check_odometry(odom)
        if reason:
            self.counters.refused_odometry += 1
            self.counters.last_refusal = reason
            return reason
        if imu is not None:
            imu_reason = check_imu(imu)
            if imu_reason:
                self.counters.refused_imu += 1
                self.counters.last_refusal = imu_reason
                imu = None
        history = self._history
        if history:
            last_t = history[-1].t
            if t < last_t - self.config.history_s:
                self.counters.resets += 1
                self.reset()                         # the clock jumped back: a new run
                history = self._history
            elif t < last_t:
                self.counters.refused_odometry += 1
                self.counters.last_refusal = f'odometry stamp {last_t - t:.4f} s older than the last one'
                return self.counters.last_refusal
            elif t == last_t:
                return self.last_estimate            # the same step again (a resend)
            elif t - last_t > self.config.max_dt_s:
                self.counters.resets += 1
                self.reset()
                history = self._history
        at_rest = self._update_rest(t, odom)
        accel_base, gyro_z, var_gyro, var_accel = self._imu_in_base(imu, at_rest) if imu else (None, None, 0.0, 0.0)
        record = _Record(t, 0, (odom.x_m, odom.y_m, odom.yaw_rad), odom, accel_base, gyro_z, var_gyro, var_accel,
                         at_rest, None)
        if not history:
            record.state, record.cov = self._initial(odom)
            history.append(record)
        else:
            history.append(record)
            self._process(len(history) - 1)
        self.counters.steps += 1
        self._release_fixes(t)
        self._trim(t)
        estimate = self._estimate(history[-1])
        if estimate is None:
            self.counters.resets += 1
            self.counters.last_refusal = 'the filter diverged (non-finite state): reset'
            self.reset()
            return self.counters.last_refusal
        self.last_estimate = estimate
        return estimate

    def add_fix(self, t_f: float, fix: PoseFix) -> str:
        """Queue a fix stamped t_f; it is applied at its stamp once a step at or after
        t_f + fix_hold_s has been processed. Returns '' or the reason it is refused."""
        reason = check_fix(fix)
        if reason:
            self.counters.fixes_refused += 1
            self.counters.last_refusal = reason
            return reason
        if self._history and t_f < self._history[0].t:
            self.counters.fixes_late += 1
            return f'fix is older than the history ({self._history[-1].t - t_f:.3f} s)'
        self._pending_fixes.append((t_f, fix))
        if self._history:
            self._release_fixes(self._history[-1].t)
        return ''

    # --- standstill and IMU pre-processing -------------------------------------------------------

    def _update_rest(self, t: float, odom: OdometryInput) -> bool:
        """At rest: the encoder pose has not changed for rest_time_s and the wheel rates are ~0."""
        cfg = self.config
        pose = (odom.x_m, odom.y_m, odom.yaw_rad)
        still = (pose == self._last_counts_pose and abs(odom.v_m_s) < cfg.rest_speed_m_s
                 and abs(odom.omega_rad_s) < cfg.rest_yaw_rate_rad_s)
        self._last_counts_pose = pose
        if not still:
            if self._rest_since is not None and self._tilt_n:
                self.calibration = 'calibrated'
            self._rest_since = None
            return False
        if self._rest_since is None:
            self._rest_since = t
            self._tilt_sum, self._tilt_n = [0.0, 0.0, 0.0], 0
        return t - self._rest_since >= cfg.rest_time_s

    def _imu_in_base(self, imu: ImuInput, at_rest: bool):
        """Gyro z and the gravity-free specific force at the mount, in base_link's level axes.

        Gravity is removed with the IMU's own roll/pitch when it reports them, else with the mounting
        tilt measured at the last standstill (docs/estimation.md §3.3)."""
        if at_rest:   # standstill calibration of the tilt: the mean of what the IMU sees at rest
            source = imu.roll_pitch if imu.roll_pitch is not None else tilt_from_specific_force(imu.accel)
            self._tilt_sum[0] += source[0]
            self._tilt_sum[1] += source[1]
            self._tilt_n += 1
            self.tilt = (self._tilt_sum[0] / self._tilt_n, self._tilt_sum[1] / self._tilt_n)
            self.calibration = 'calibrating'
        tilt = imu.roll_pitch if imu.roll_pitch is not None else self.tilt
        var_accel = imu.var_accel
        if tilt is None:
            return None, self._gyro_z_level(imu.gyro, (0.0, 0.0)), imu.var_gyro, var_accel
        rotate = level_rotation(*tilt)
        f = rotate(imu.accel)
        if imu.roll_pitch is not None:
            var_accel += (self.gravity * self.config.attitude_noise_rad) ** 2
        return (f[0], f[1]), rotate(imu.gyro)[2], imu.var_gyro, var_accel

    @staticmethod
    def _gyro_z_level(gyro, tilt) -> float:
        return level_rotation(*tilt)(gyro)[2]

    # --- the filter ---------------------------------------------------------------------------

    def _initial(self, odom: OdometryInput):
        cfg = self.config
        x = np.zeros(N_STATES)
        x[V], x[W], x[K] = odom.v_m_s, odom.omega_rad_s, 1.0
        x[XI] = self.lateral.a * odom.omega_rad_s
        sx, sy, sth = cfg.initial_pose_std
        P = np.diag([sx ** 2, sy ** 2, sth ** 2, odom.var_v, odom.var_omega, 0.01 ** 2,
                     cfg.initial_gyro_bias_rad_s ** 2, cfg.initial_accel_bias_m_s2 ** 2,
                     cfg.initial_accel_bias_m_s2 ** 2, cfg.initial_force_scale_std ** 2])
        return x, P

    def _process(self, i: int) -> None:
        """Recompute record i from record i − 1 (prediction to its time, then its measurements)."""
        history = self._history
        prev, rec = history[i - 1], history[i]
        step = rec if rec.kind == 0 else self._next_step(i)
        x, P = prev.state, prev.cov          # never modified in place: every update makes new arrays
        dt = rec.t - prev.t
        omega_dot = 0.0
        if dt > 0:
            pose0, pose1 = prev.odom_pose, rec.odom_pose
            accel_x = step.accel_base[0] if step is not None and step.accel_base is not None else None
            x, P = self.predict(x, P, dt, pose0, pose1, accel_x)
        if rec.kind == 0:
            omega_dot = self._yaw_accel(i)
            x, P = self._update_step(x, P, rec, omega_dot)
        else:
            x, P, rec.fix_result = self._update_fix(x, P, rec)
            P = 0.5 * (P + P.T)        # round-off asymmetry of the scalar updates, removed at each fix
        if not K_RANGE[0] <= x[K] <= K_RANGE[1]:
            x = x.copy()
            x[K] = min(max(x[K], K_RANGE[0]), K_RANGE[1])
        rec.state, rec.cov = x, P

    def _next_step(self, i: int) -> _Record | None:
        for rec in self._history[i + 1:]:
            if rec.kind == 0:
                return rec
        return None

    def _yaw_accel(self, i: int) -> float:
        """ω̇ over the last interval from the wheel yaw rates (exogenous to the filter)."""
        history = self._history
        j = i - 1
        while j >= 0 and history[j].kind != 0:
            j -= 1
        if j < 0:
            return 0.0
        dt = history[i].t - history[j].t
        return (history[i].odom.omega_rad_s - history[j].odom.omega_rad_s) / dt if dt > 0 else 0.0

    def predict(self, x: np.ndarray, P: np.ndarray, dt: float, pose0: tuple, pose1: tuple,
                accel_x: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Propagate over dt with the encoder pose going from pose0 to pose1 (docs/estimation.md §3.1)."""
        cfg = self.config
        x_new, F = self.transition(x, dt, pose0, pose1, accel_x, jacobian=True)
        q = self._q_rates * dt
        if accel_x is not None:
            q[V] = cfg.speed_with_imu_m2_s3 * dt + (cfg.accel_noise_m_s2 * dt) ** 2
        P_new = F @ P @ F.T
        P_new.flat[::N_STATES + 1] += q
        return x_new, P_new

    def transition(self, x: np.ndarray, dt: float, pose0: tuple, pose1: tuple, accel_x: float | None,
                   jacobian: bool = False):
        """The discrete state transition (exponential Euler on ξ, whose tyre mode is stiff at low speed);
        with `jacobian`, also ∂transition/∂x with the exponential-Euler factor φ held."""
        lat = self.lateral
        dth_o = wrap_angle(pose1[2] - pose0[2])
        th_o_mid = pose0[2] + 0.5 * dth_o
        dpx, dpy = pose1[0] - pose0[0], pose1[1] - pose0[1]
        ds = dpx * math.cos(th_o_mid) + dpy * math.sin(th_o_mid)   # the encoder's forward travel
        th_m = th_o_mid + x[DTH]
        c, s = math.cos(th_m), math.sin(th_m)
        v, w, xi, k = float(x[V]), float(x[W]), float(x[XI]), float(x[K])
        a = lat.a
        eta_dot = xi - a * w
        out = x.copy()
        lateral = eta_dot * dt
        out[DX] = x[DX] + ds * c - lateral * s - dpx
        out[DY] = x[DY] + ds * s + lateral * c - dpy
        dx_m = self.imu_offset[0]
        if accel_x is not None:
            out[V] = v + dt * (accel_x - x[BAX] + w * eta_dot + dx_m * w * w)
        q, dq_v, dq_w, dq_e = lat.force(v, w, eta_dot)
        j = k * dq_e * lat.inv_m
        phi = _phi(j, dt)
        out[XI] = xi + phi * (k * q * lat.inv_m - w * v)
        if not jacobian:
            return out
        F = self._identity.copy()
        F[DX, DTH] = -ds * s - lateral * c
        F[DY, DTH] = ds * c - lateral * s
        F[DX, XI], F[DY, XI] = -dt * s, dt * c
        F[DX, W], F[DY, W] = a * dt * s, -a * dt * c
        if accel_x is not None:
            F[V, W] = dt * (eta_dot - a * w + 2 * dx_m * w)
            F[V, XI] = dt * w
            F[V, BAX] = -dt
        F[XI, V] = phi * (k * dq_v * lat.inv_m - w)
        F[XI, W] = phi * (k * (dq_w - a * dq_e) * lat.inv_m - v)
        F[XI, XI] = 1.0 + phi * j
        F[XI, K] = phi * q * lat.inv_m
        return out, F

    def accel_y_model(self, x: np.ndarray, omega_dot: float) -> tuple[float, np.ndarray]:
        """h(x) of the lateral accelerometer and its gradient (docs/estimation.md §3.2)."""
        lat = self.lateral
        dx_m, dy_m, _ = self.imu_offset
        v, w, xi, k = x[V], x[W], x[XI], x[K]
        eta_dot = xi - lat.a * w
        q, dq_v, dq_w, dq_e = lat.force(v, w, eta_dot)
        h = k * q * lat.inv_m + (dx_m - lat.a) * omega_dot - dy_m * w * w + x[BAY]
        H = np.zeros(N_STATES)
        H[V] = k * dq_v * lat.inv_m
        H[W] = k * (dq_w - lat.a * dq_e) * lat.inv_m - 2 * dy_m * w
        H[XI] = k * dq_e * lat.inv_m
        H[K] = q * lat.inv_m
        H[BAY] = 1.0
        return h, H

    def _apply(self, x, P, innovation, PH, S, name=None, consider=None):
        """Scalar EKF update from PH = P Hᵀ and S = H P Hᵀ + R. States in `consider` are not corrected
        (Schmidt-Kalman: their uncertainty still counts; the covariance is the Joseph form for that gain)."""
        if not S > 0:
            return x, P
        K = PH / S
        P = P - K[:, None] * PH[None, :]
        if consider is not None:
            # the Joseph form for the gain with K[consider] = 0 reduces to the standard update with the
            # consider state's own variance reduction undone (docs/estimation.md §3.2)
            P[consider, consider] += K[consider] * PH[consider]
            K[consider] = 0.0
        if name is not None and self._live:
            self.innovations[name].add(innovation, S)
        return x + K * innovation, P

    def _scalar_update(self, x, P, innovation, H, R, name=None, consider=None):
        PH = P @ H
        return self._apply(x, P, innovation, PH, float(H @ PH) + R, name, consider)

    def _index_update(self, x, P, innovation, i, R, name=None):
        """Scalar update of a measurement of x[i]."""
        PH = P[:, i]
        return self._apply(x, P, innovation, PH, PH[i] + R, name)

    def _sum_update(self, x, P, innovation, i, j, weight_j, R, name=None):
        """Scalar update of a measurement of x[i] + weight_j·x[j]."""
        PH = P[:, i] + weight_j * P[:, j]
        return self._apply(x, P, innovation, PH, PH[i] + weight_j * PH[j] + R, name)

    def _update_step(self, x, P, rec: _Record, omega_dot: float):
        cfg, odom = self.config, rec.odom
        x, P = self._index_update(x, P, odom.v_m_s - x[V], V, odom.var_v + self._model_var[0], 'wheel_v')
        x, P = self._index_update(x, P, odom.omega_rad_s - x[W], W, odom.var_omega + self._model_var[1], 'wheel_omega')
        if rec.gyro_z is not None:
            x, P = self._sum_update(x, P, rec.gyro_z - x[W] - x[BG], W, BG, 1.0, rec.var_gyro + self._model_var[2], 'gyro')
        if rec.at_rest:
            zv = cfg.zero_velocity_m_s ** 2
            x, P = self._index_update(x, P, -x[V], V, zv)
            x, P = self._index_update(x, P, -x[W], W, zv)
            a = self.lateral.a
            x, P = self._sum_update(x, P, -(x[XI] - a * x[W]), XI, W, -a, zv)
        if rec.accel_base is not None:
            h, H = self.accel_y_model(x, omega_dot)
            lever = (self.imu_offset[0] - self.lateral.a)
            R = rec.var_accel + self._model_var[3] + (lever * cfg.yaw_rate_derivative_noise_rad_s2) ** 2
            # k is a consider parameter here: the accelerometer sees the product k·Q(η̇), whose EKF
            # update drives k towards 0 under noise (docs/estimation.md §3.2); fixes estimate k
            x, P = self._scalar_update(x, P, rec.accel_base[1] - h, H, R, 'accel_y', consider=K)
        return x, P

    def _update_fix(self, x, P, rec: _Record):
        fix, pose = rec.fix, rec.odom_pose
        innovation = np.array([fix.x_m - (pose[0] + x[DX]), fix.y_m - (pose[1] + x[DY]),
                               wrap_angle(fix.yaw_rad - (pose[2] + x[DTH]))])
        R = np.array(fix.covariance, dtype=float).reshape(3, 3) + self.quantisation_variance
        S = P[:3, :3] + R
        try:
            S_inv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            return x, P, 'singular'
        d2 = float(innovation @ S_inv @ innovation)
        if d2 > self.config.fix_gate_chi2:
            return x, P, f'gated (Mahalanobis² {d2:.1f})'
        K = P[:, :3] @ S_inv
        x = x + K @ innovation
        P = P - K @ P[:3, :]
        return x, P, f'ok {d2:.4f}'

    # --- fixes: history and replay ------------------------------------------------------------

    def _release_fixes(self, t_now: float) -> None:
        if not self._pending_fixes:
            return
        hold = self.config.fix_hold_s
        ready = [(t_f, fix) for t_f, fix in self._pending_fixes if t_f + hold <= t_now + 1e-9 and t_f <= t_now + 1e-9]
        if not ready:
            return
        self._pending_fixes = [p for p in self._pending_fixes if p not in ready]
        earliest = None
        for t_f, fix in sorted(ready, key=lambda p: p[0]):
            index = self._insert_fix(t_f, fix)
            if index is not None:
                earliest = index if earliest is None else min(earliest, index)
        if earliest is not None:
            self.counters.replays += 1
            self._live = False          # replayed steps were already counted in the statistics
            for i in range(earliest, len(self._history)):
                self._process(i)
            self._live = True
            self._count_fix_results(earliest)

    def _insert_fix(self, t_f: float, fix: PoseFix) -> int | None:
        """Insert a fix record at its stamp (after a step of the same stamp); its encoder pose is
        interpolated between the steps around it. Returns its index, None when it is too old."""
        history = self._history
        if not history or t_f < history[0].t:
            self.counters.fixes_late += 1
            return None
        index = bisect.bisect_right([(r.t, r.kind) for r in history], (t_f, 1))
        before = history[index - 1]
        if before.t == t_f:
            pose = before.odom_pose
        else:
            prev_step = next(r for r in reversed(history[:index]) if r.kind == 0)
            after = next(r for r in history[index:] if r.kind == 0)
            w = (t_f - prev_step.t) / (after.t - prev_step.t)
            p0, p1 = prev_step.odom_pose, after.odom_pose
            pose = (p0[0] + w * (p1[0] - p0[0]), p0[1] + w * (p1[1] - p0[1]),
                    wrap_angle(p0[2] + w * wrap_angle(p1[2] - p0[2])))
        history.insert(index, _Record(t_f, 1, pose, None, None, None, 0.0, 0.0, False, fix))
        return index

    def _count_fix_results(self, start: int) -> None:
        for rec in self._history[start:]:
            if rec.kind != 1 or rec.counted:
                continue
            rec.counted = True
            if rec.fix_result.startswith('ok'):
                self.counters.fixes_accepted += 1
                nis = float(rec.fix_result.split()[1])
                self.recent_fix_nis = (self.recent_fix_nis + [nis])[-50:]
                self.innovations['fix'].add(math.sqrt(nis), 1.0)
            else:
                self.counters.fixes_gated += 1

    def _trim(self, t: float) -> None:
        history = self._history
        horizon = t - self.config.history_s
        drop = 0
        while drop < len(history) - 1 and history[drop + 1].t < horizon:
            drop += 1
        if drop:
            del history[:drop]

    # --- output -------------------------------------------------------------------------------

    def _estimate(self, rec: _Record) -> Estimate | None:
        x, P = rec.state, rec.cov
        if not math.isfinite(float(x.sum()) + float(P.sum())):   # any NaN or inf makes the sum non-finite
            return None
        pose = rec.odom_pose
        a = self.lateral.a
        # (v, η̇, ω) = T s with η̇ = ξ − a ω
        pvv, pvx, pvw, pxx, pxw, pww = P[V, V], P[V, XI], P[V, W], P[XI, XI], P[XI, W], P[W, W]
        twist = np.array([[pvv, pvx - a * pvw, pvw],
                          [pvx - a * pvw, pxx - 2 * a * pxw + a * a * pww, pxw - a * pww],
                          [pvw, pxw - a * pww, pww]])
        return Estimate(rec.t, pose[0] + float(x[DX]), pose[1] + float(x[DY]), wrap_angle(pose[2] + float(x[DTH])),
                        float(x[V]), float(x[W]), float(x[XI] - a * x[W]), P[:3, :3] + self.quantisation_variance,
                        twist)

    @property
    def state(self) -> np.ndarray | None:
        return self._history[-1].state if self._history else None

    @property
    def covariance(self) -> np.ndarray | None:
        return self._history[-1].cov if self._history else None

    def mean_recent_fix_nis(self) -> float:
        return float(np.mean(self.recent_fix_nis)) if self.recent_fix_nis else math.nan


def _phi(j: float, dt: float) -> float:
    """(e^{j dt} − 1)/j: the exponential-Euler factor (dt at j = 0)."""
    z = j * dt
    if abs(z) < 1e-6:
        return dt * (1.0 + 0.5 * z)
    return math.expm1(z) / j


class _RunningStats:
    """Count, mean and mean normalised square of innovations (docs/estimation.md §5)."""

    def __init__(self) -> None:
        self.n = 0
        self.sum = 0.0
        self.sum_nis = 0.0

    def add(self, innovation: float, variance: float) -> None:
        self.n += 1
        self.sum += innovation
        self.sum_nis += innovation * innovation / variance

    def summary(self) -> str:
        if not self.n:
            return 'none'
        return f'n={self.n} mean={self.sum / self.n:.3g} nis={self.sum_nis / self.n:.3g}'
