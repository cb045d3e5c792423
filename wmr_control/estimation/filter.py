"""The filter: an EKF relative to wheel odometry, with late fixes replayed from a short history
(docs/estimation.md §3)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from operator import add
from typing import NamedTuple

import numpy as np

from wmr_control.estimation.config import EstimatorConfig
from wmr_control.estimation.gravity import level, tilt_from_specific_force
from wmr_control.estimation.imu_check import ImuAgreement
from wmr_control.estimation.inputs import Estimate, ImuInput, OdometryInput, PoseFix, check_fix, check_imu, check_odometry
from wmr_control.estimation.lateral_model import LateralModel
from wmr_control.estimation.state import BAX, BAY, BG, DTH, DX, DY, K, K_RANGE, LAM, N_STATES, RHO, SCALE_RANGE, V, W, XI
from wmr_control.geometry import wrap_angle
from wmr_control.model import RobotParams


ACCEL_GATE_CHI2 = 10.828   # 99.9 % quantile of χ²(1): the lateral accelerometer's gate
MAX_PENDING_FIXES = 1000   # fixes queued for their step (or the replay budget) at most
REPLAY_BURST_S = 0.1       # the replay budget saves credit for this much stamp time at most (§3.4)
POSE_CONSIDERED = (DX, DY, DTH)   # the accelerometer's consider states besides k with accel_updates_pose false (§3.17)
IMU_STALE_SCALE = 0.03     # a stale gyro is also farther than a 3 % scale error (gyro scale, wheel track) of ω (§3.14)
IMU_LAGGING_SHARE = 0.1    # a share of stale samples above this: the IMU lags, its accelerometer is not used (§3.14)
ACCEL_STUCK_SAMPLES = 20   # an accelerometer whose x or y repeats for this many samples while moving has failed (§3.16)

_new_tuple = tuple.__new__   # a NamedTuple from a tuple without its keyword-parsing __new__ (the per-step output)


@dataclass(slots=True)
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
    omega_dot: float = 0.0          # ω̇ from the wheel yaw rates of this step and the one before (exogenous)
    state: np.ndarray | None = None
    cov: np.ndarray | None = None
    fix_result: str = ''
    counted: bool = False
    gated_run: int = 0              # fixes gated in a row up to this event (§3.7)
    gated_since: float = 0.0        # the stamp of the first of them (§3.7)
    repeated_fix: tuple | None = None   # (x, y, yaw) of the last fix and the encoder pose where it first came (§3.18)
    fix_mean: tuple = (0.0, 0.0, 0.0)   # exponentially weighted mean of the accepted fixes' innovations (§3.9)
    log_k_noise_scale: float = 0.0  # ln of the factor on k's process noise after this event (§3.9)
    fix_distance_mean: float = 3.0  # exponentially weighted mean of the fixes' capped χ²(3) distances (§3.13)
    log_fix_noise_scale: float = 0.0   # ln of the factor on the fixes' covariance after this event (§3.13)
    scales_released: bool = False   # odometry_scales auto: ρ, λ estimated from this event on (§3.15)
    scale_sensitivity: tuple | None = None   # auto, while testing: Ψ = ∂(x, y, θ)/∂(ρ, λ), row-major 3 × 2 (§3.15)
    scale_test: tuple | None = None   # auto: the score test's _ScaleTest after this event (§3.15)


class _ScaleTest(NamedTuple):
    """The score (Lagrange multiplier) test of the odometry scales at ρ = λ = 1 (docs/estimation.md §3.15),
    sums over the accepted fixes with exponential weights w; 2 × 2 symmetric matrices as (00, 01, 11)."""

    score: tuple = (0.0, 0.0)             # Σ w Ψᵀ S⁻¹ ν
    variance: tuple = (0.0, 0.0, 0.0)     # the score's covariance at ρ = λ = 1: Σ w² Ψᵀ S⁻¹ Ψ
    information: tuple = (0.0, 0.0, 0.0)  # Σ w Ψᵀ S⁻¹ Ψ (the scales' estimate at the release, §3.15)
    statistic: float = 0.0                # scoreᵀ variance⁻¹ score: χ²(scales tested) when calibrated


class Counters:
    """What the diagnostics report."""

    def __init__(self) -> None:
        self.steps = 0
        self.refused_odometry = 0
        self.refused_imu = 0
        self.fixes_accepted = 0
        self.fixes_gated = 0
        self.fix_recoveries = 0  # runs of fix_recovery_count gated fixes that inflated the pose covariance
        self.fixes_frozen = 0    # fixes repeating the last one to the bit while the robot moved: a frozen localiser (§3.18)
        self.accel_gated = 0     # lateral accelerometer samples refused by the gate
        self.imu_disagreed = 0   # IMU samples not used: the IMU refused, its gyro contradicting the wheels' yaw rate (§3.12)
        self.imu_outside_band = 0   # single IMU samples not used, the gyro outside the wheels' band, the IMU not refused (§3.12)
        self.imu_stale = 0          # single IMU samples not used, the gyro 5 σ off the wheels' ω of its step (§3.14)
        self.accel_lagging = 0      # IMU samples whose accelerometer is not used: the IMU lags (stale share > 0.1, §3.14)
        self.accel_failed = 0       # IMU samples whose accelerometer is not used: it has failed (stuck, zeros, clipped; §3.16)
        self.imu_disagreement_peak = 0.0   # the largest ImuAgreement.share seen (IMU_CHECK_REFUSE refuses): the margin
        self.fixes_refused = 0
        self.fixes_late = 0
        self.scale_releases = 0           # odometry_scales auto: runs in which the score test released ρ, λ (§3.15)
        self.scale_statistic_peak = 0.0   # the largest score statistic seen before a release (§3.15)
        self.resets = 0
        self.replays = 0
        self.replayed_steps = 0  # events (steps and fixes) recomputed by the replays of fixes (§3.4)
        self.fixes_deferred = 0  # fixes that waited for the replay budget (counted when released, §3.4)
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
        self._F = np.eye(N_STATES)            # the prediction's Jacobian, its sparse entries rewritten per step
        self._F_T = self._F.T                 # a view: follows F
        self._F_view = memoryview(self._F)    # F's entries written and read as floats: half an ndarray subscript's cost
        self._wheel_rows, self._gyro_rows, self._rest_rows = self._measurement_rows(robot.cg_offset_m)
        self._H_accel = np.zeros((N_STATES, 1))   # the accelerometer's gradient (a column), rewritten per step
        self._H_accel_view = memoryview(self._H_accel).cast('B').cast('d')   # its entries as floats (a 1-D view)
        self._H_accel[BAY, 0] = 1.0
        self._accel_scale = np.zeros(())      # 1/√S of the accelerometer: an array-array product costs half an
        self._accel_scale_view = memoryview(self._accel_scale)    # array-float one (numpy's scalar conversion)
        self._whitened = {n: (Wt, white, memoryview(Wt), memoryview(white))      # per batch size: Wᵀ (its lower
                          for n, Wt, white in ((n, np.zeros((n, n)), np.zeros(n)) for n in (2, 3))}   # triangle 0), W ν
        self._gyro_names = ('wheel_v', 'wheel_omega', 'gyro')
        self._live = True
        # encoder quantisation (whole ticks, uniform): in the encoder pose, never accumulated (§3.4)
        tick_m = robot.wheel_radius_m * 2 * math.pi / robot.encoder_ticks_per_rev
        self.quantisation_variance = np.diag([tick_m ** 2 / 24, tick_m ** 2 / 24, tick_m ** 2 / (6 * robot.track_width_m ** 2)])
        self._output_offset = np.zeros((3, 3, 3))     # added to the output covariance map's result
        self._output_offset[0] = self.quantisation_variance
        self._output_map = self._output_covariance_map(robot.cg_offset_m)
        cfg = self.config
        self._attitude_var_accel = (self.gravity * cfg.attitude_noise_rad) ** 2   # g σ_att on the levelled force
        self._model_var = (cfg.wheel_speed_model_m_s ** 2, cfg.wheel_yaw_rate_model_rad_s ** 2, cfg.gyro_model_rad_s ** 2)
        lever = robot.imu_offset_m[0] - robot.cg_offset_m     # the ω̇ of the lateral force acts at d_x − a
        self._accel_model_var = cfg.accel_model_m_s2 ** 2 + (lever * cfg.yaw_rate_derivative_noise_rad_s2) ** 2
        on = cfg.odometry_scales == 'on'
        self._scales_from_start = on
        # auto (§3.15): which scales the score test covers and is to release (0/1), their walks once released
        auto = cfg.odometry_scales == 'auto' and bool(cfg.distance_scale_std or cfg.turn_scale_std)
        self._scale_mask = (float(cfg.distance_scale_std > 0), float(cfg.turn_scale_std > 0))
        self._scale_walk = (cfg.distance_scale_per_s * self._scale_mask[0], cfg.turn_scale_per_s * self._scale_mask[1])
        self._scale_test_start = (_ScaleTest(), (0.0,) * 6) if auto else (None, None)
        rates = [cfg.drift_position_m2_per_s, cfg.drift_position_m2_per_s, cfg.drift_yaw_rad2_per_s,
                 cfg.speed_accel_m2_s3, cfg.yaw_accel_rad2_s3, cfg.lateral_accel_m2_s3,
                 cfg.gyro_bias_rad2_s3, cfg.accel_bias_m2_s5, cfg.accel_bias_m2_s5, cfg.force_scale_per_s,
                 cfg.distance_scale_per_s if on and cfg.distance_scale_std else 0.0,   # a scale not estimated stays 1
                 cfg.turn_scale_per_s if on and cfg.turn_scale_std else 0.0]
        # process noise per second, without and with the accelerometer driving v (§3.1)
        self._k_noise_rate = cfg.force_scale_per_s
        self._slip_drift = cfg.slip_drift_s
        self._k_prior_var = cfg.initial_force_scale_std ** 2
        self._log_k_noise_max = math.log(cfg.force_scale_adapt_max)
        self._log_fix_noise_max = math.log(cfg.fix_noise_adapt_max)
        self._imu_stale_chi2 = cfg.imu_stale_sigmas ** 2
        self._accel_consider_pose = not cfg.accel_updates_pose
        self._inv_imu_check_time = 1.0 / cfg.imu_check_time_s
        self._Q_per_s = {False: np.diag(rates), True: np.diag(rates[:V] + [cfg.speed_with_imu_m2_s3] + rates[V + 1:])}
        self._Q_dt: dict[tuple[bool, float], np.ndarray] = {}   # Q_per_s[with accelerometer] · dt by (with, dt)
        self.reset()

    @staticmethod
    def _measurement_rows(a: float) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """(Hᵀ, H) (Hᵀ: n × rows) of the linear batches of docs/estimation.md §3.2: wheels
        (v, ω); wheels and gyro (v, ω, ω + b_g); at rest (v, ω, ξ − a ω)."""
        wheels, gyro, rest = ({V: 1.0}, {W: 1.0}), ({W: 1.0, BG: 1.0},), ({V: 1.0}, {W: 1.0}, {XI: 1.0, W: -a})
        batches = []
        for batch in (wheels, wheels + gyro, rest):
            Ht = np.zeros((N_STATES, len(batch)))
            for r, entries in enumerate(batch):
                for i, value in entries.items():
                    Ht[i, r] = value
            batches.append((Ht, Ht.T.copy()))     # H contiguous: a transposed view costs a third more in dot
        return tuple(batches)

    @staticmethod
    def _output_covariance_map(a: float) -> np.ndarray:
        """The output covariances as one linear map of P, (27, n²) applied to P flattened (row-major), its
        result read as (3, 3, 3) (a 2-D map's dot is the cheaper call):
        [0] the pose covariance over (x, y, θ) (the encoder quantisation is added to its diagonal), [1]
        the twist's over (v, η̇, ω) with η̇ = ξ − a ω, [2][0][0] the sum of all of P (non-finite when any
        entry is)."""
        pose = np.zeros((3, N_STATES))
        pose[0, DX] = pose[1, DY] = pose[2, DTH] = 1.0
        twist = np.zeros((3, N_STATES))
        twist[0, V] = twist[2, W] = 1.0
        twist[1, XI], twist[1, W] = 1.0, -a
        total = np.zeros((9, N_STATES * N_STATES))
        total[0] = 1.0
        return np.vstack([np.kron(pose, pose), np.kron(twist, twist), total])   # vec(T P Tᵀ) = (T ⊗ T) vec(P)

    # --- lifecycle ----------------------------------------------------------------------------

    def reset(self, keep_calibration: bool = False) -> None:
        """Forget everything (a new run): the next step initialises the filter on its odometry.
        keep_calibration (a gap in the same run): the tilt and the calibration state stay."""
        self._restart_from: tuple | None = None       # (state, covariance, gap s) carried over a gap
        self._restart_scales: tuple = (False, *self._scale_test_start)   # (released, test, Ψ) carried over a gap
        self._history: list[_Record] = []
        self._pending_fixes: list[tuple[float, PoseFix]] = []
        self._next_fix_due = math.inf                    # the earliest t_f + fix_hold_s of the pending fixes
        self._replay_credit = 0.0                        # the replay budget's credit (events) as of _credit_t,
        self._credit_t = -math.inf                       # full at a start (§3.4)
        self._deferred_at: float | None = None           # the last release the budget deferred
        self._last_step: _Record | None = None
        self._rest_since: float | None = None
        self._last_counts_pose: tuple | None = None
        self._tilt_sum = [0.0, 0.0, 0.0]
        self._tilt_n = 0
        self.imu_check = ImuAgreement(self.config, self.imu_check.rest_offset if keep_calibration else 0.0)
        self.imu_stale_share = 0.0     # the stale samples' share, averaged over imu_check_time_s (§3.14)
        self._accel_last = (math.nan, math.nan)   # the accelerometer's last reading, and for how many samples
        self._accel_repeats = 0                    # in a row (moving) its x or y has repeated
        self.accel_failure = ''        # why the accelerometer is not used for the rest of the run ('' while it is: §3.16)
        if not keep_calibration:
            self.tilt: tuple[float, float] | None = None     # (roll, pitch) of imu_link from the last rest
            self.calibration = 'waiting for rest'
            self.scales_released_at: float | None = None     # the time of the step that released ρ, λ (§3.15)
        self.last_estimate: Estimate | None = None

    # --- inputs -------------------------------------------------------------------------------

    def step(self, t: float, odom: OdometryInput, imu: ImuInput | None = None) -> Estimate | str:
        """Process the sensors of time t; returns the estimate of t, or the reason the sample was refused."""
        reason = check_odometry(odom)
        if reason:
            self.counters.refused_odometry += 1
            self.counters.last_refusal = reason
            return reason
        odom = _new_tuple(OdometryInput, map(float, odom))   # plain floats: a numpy scalar (a caller's twist)
        #                            would make the state's every later operation numpy scalar arithmetic (§3.6)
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
            elif t - last_t > self.config.max_dt_s:     # a gap in the same run: restart the motion (§3.5)
                self.counters.resets += 1
                last = history[-1]
                self.reset(keep_calibration=True)
                self._restart_from = (last.state, last.cov, t - last_t)
                self._restart_scales = (last.scales_released, last.scale_test, last.scale_sensitivity)
                history = self._history
        at_rest = self._update_rest(t, odom)
        accel_base, gyro_z, var_gyro, var_accel = self._imu_in_base(imu, at_rest) if imu else (None, None, 0.0, 0.0)
        if imu is not None:
            accel, last = imu.accel, self._accel_last
            self._accel_last = accel
            if accel[0] != last[0] and accel[1] != last[1]:     # the common case: both axes moved on
                self._accel_repeats = 0
            elif not self.accel_failure:
                self._accel_has_failed(accel, last, odom)
            if self.accel_failure:
                self.counters.accel_failed += 1
                accel_base, var_accel = None, 0.0
        imu_agrees = self.imu_check.update(t, odom.omega_rad_s, gyro_z, at_rest, self._rest_since == t)
        self.counters.imu_disagreement_peak = max(self.counters.imu_disagreement_peak, self.imu_check.share)
        if not imu_agrees:
            if self.imu_check.disagrees:
                self.counters.imu_disagreed += 1
                self.counters.last_refusal = self.imu_check.reason
            else:
                self.counters.imu_outside_band += 1
            accel_base, gyro_z, var_gyro, var_accel = None, None, 0.0, 0.0
        elif gyro_z is not None and history:
            stale = self._imu_is_stale(history[-1], odom, gyro_z, var_gyro)
            if stale or self.imu_stale_share:      # (a prompt IMU's share stays exactly 0)
                weight = min(1.0, (t - history[-1].t) * self._inv_imu_check_time)
                self.imu_stale_share += weight * (stale - self.imu_stale_share)
            if stale:
                self.counters.imu_stale += 1
                accel_base, gyro_z, var_gyro, var_accel = None, None, 0.0, 0.0
            elif accel_base is not None and self.imu_stale_share > IMU_LAGGING_SHARE:
                self.counters.accel_lagging += 1    # its gyro passed, but v̇ and the lateral force lag on their own
                accel_base, var_accel = None, 0.0
        last = self._last_step
        omega_dot = (odom.omega_rad_s - last.odom.omega_rad_s) / (t - last.t) if history and last is not None else 0.0
        record = _Record(t, 0, (odom.x_m, odom.y_m, odom.yaw_rad), odom, accel_base, gyro_z, var_gyro, var_accel,
                         at_rest, None, omega_dot)
        self._last_step = record
        if not history:
            record.state, record.cov = self._initial(odom)
            record.scales_released, record.scale_test, record.scale_sensitivity = self._restart_scales
            if self._restart_from is not None:
                self._carry_over(record.state, record.cov, *self._restart_from)
                self._restart_from = None
            history.append(record)
        else:
            history.append(record)
            self._process(len(history) - 1)
        self.counters.steps += 1
        self._release_fixes(t)
        self._trim(t)
        newest = history[-1]
        if newest.scale_sensitivity is not None:
            self.counters.scale_statistic_peak = max(self.counters.scale_statistic_peak, newest.scale_test.statistic)
        elif newest.scales_released and self.scales_released_at is None:
            self.scales_released_at = t
            self.counters.scale_releases += 1
        estimate = self._estimate(history[-1])
        if estimate is None:
            self.counters.resets += 1
            self.counters.last_refusal = 'the filter diverged (non-finite state): reset'
            self.reset()
            return self.counters.last_refusal
        self.last_estimate = estimate
        return estimate

    def _accel_has_failed(self, accel, last, odom: OdometryInput) -> None:
        """A sample whose x or y equals the last one's: count it while the robot moves; ACCEL_STUCK_SAMPLES
        in a row and the accelerometer has failed (docs/estimation.md §3.16). A working MEMS accelerometer's
        noise spans many of its steps (the HWT901B: σ 0.1 m/s², steps of 4.8 mm/s²), so that is a stuck
        sensor, one reading zeros, or an axis clipped at its full scale; it stays refused for the run
        (`accel_failure` says why)."""
        cfg = self.config
        if abs(odom.v_m_s) < cfg.rest_speed_m_s and abs(odom.omega_rad_s) < cfg.rest_yaw_rate_rad_s:
            self._accel_repeats = 0       # at rest a noise-free (simulated) accelerometer repeats: not judged
            return
        self._accel_repeats += 1
        if self._accel_repeats < ACCEL_STUCK_SAMPLES - 1:
            return
        axis = 0 if accel[0] == last[0] else 1
        self.accel_failure = (f'accelerometer {"xy"[axis]} read {accel[axis]:.4f} m/s² for {ACCEL_STUCK_SAMPLES} samples '
                              'in a row while moving (stuck, zeros or clipped): not used for the rest of the run')
        self.counters.last_refusal = self.accel_failure

    def _imu_is_stale(self, prior: _Record, odom: OdometryInput, gyro_z: float, var_gyro: float) -> bool:
        """Whether the IMU sample of this step is older than its stamp says (docs/estimation.md §3.14): its
        gyro, bias removed, more than imu_stale_sigmas σ from the wheels' yaw rate of the same step (σ: both sensors'
        noise and model error and the bias estimate's). The wheels measure ω without slip (§1), so in a
        turn that changes fast a lagging IMU is seen at once; its accelerometer is from the same moment."""
        _, wheel_yaw_rate_model, gyro_model = self._model_var
        error = gyro_z - prior.state[BG] - odom.omega_rad_s
        variance = var_gyro + gyro_model + odom.var_omega + wheel_yaw_rate_model + prior.cov.item(BG, BG)   # a float
        scale = IMU_STALE_SCALE * odom.omega_rad_s
        return error * error > self._imu_stale_chi2 * variance + scale * scale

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
        ahead = t_f - self._history[-1].t if self._history else 0.0
        if ahead > self.config.history_s or len(self._pending_fixes) >= MAX_PENDING_FIXES:
            # another clock than the odometry's (it would wait for good): refused, so nothing piles up
            self.counters.fixes_refused += 1
            self.counters.last_refusal = (f'fix stamped {ahead:.3f} s after the last odometry (another clock?)'
                                          if ahead > self.config.history_s else
                                          f'too many fixes waiting ({MAX_PENDING_FIXES}) for odometry or the replay budget')
            return self.counters.last_refusal
        self._pending_fixes.append((t_f, fix))
        self._next_fix_due = min(self._next_fix_due, t_f + self.config.fix_hold_s)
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

    def rest_duration_s(self, t: float) -> float:
        """How long the robot has stood still at the step of time t (0 when it moves): the standstill
        calibration's time so far."""
        return 0.0 if self._rest_since is None else max(t - self._rest_since, 0.0)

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
        if imu.roll_pitch is not None:
            f_x, f_y, gyro_z = level(imu.roll_pitch, imu.accel, imu.gyro)
            return (f_x, f_y), gyro_z, imu.var_gyro, imu.var_accel + self._attitude_var_accel
        if self.tilt is None:      # not levelled yet: the gyro as mounted, no accelerometer
            return None, imu.gyro[2], imu.var_gyro, imu.var_accel
        f_x, f_y, gyro_z = level(self.tilt, imu.accel, imu.gyro)
        return (f_x, f_y), gyro_z, imu.var_gyro, imu.var_accel

    # --- the filter ---------------------------------------------------------------------------

    def _initial(self, odom: OdometryInput):
        cfg = self.config
        x = [0.0] * N_STATES
        x[V], x[W], x[K], x[RHO], x[LAM] = odom.v_m_s, odom.omega_rad_s, 1.0, 1.0, 1.0
        x[XI] = self.lateral.a * odom.omega_rad_s
        sx, sy, sth = cfg.initial_pose_std
        P = np.diag([sx ** 2, sy ** 2, sth ** 2, odom.var_v, odom.var_omega, 0.01 ** 2,
                     cfg.initial_gyro_bias_rad_s ** 2, cfg.initial_accel_bias_m_s2 ** 2,
                     cfg.initial_accel_bias_m_s2 ** 2, cfg.initial_force_scale_std ** 2,
                     cfg.distance_scale_std ** 2 if self._scales_from_start else 0.0,
                     cfg.turn_scale_std ** 2 if self._scales_from_start else 0.0])
        return x, P

    _CARRIED = [DX, DY, DTH, BG, BAX, BAY, K, RHO, LAM]     # what a gap in the odometry does not change (§3.5)

    def _carry_over(self, x: list, P: np.ndarray, last_x: list, last_P: np.ndarray, gap_s: float) -> None:
        """After a gap longer than max_dt_s: x, P (initialised on the odometry after it) take the pose
        offset, the biases and k from before the gap, their covariance grown by the process noise over
        the gap and the pose offset's by the last lateral slip over it (the encoder counts are absolute,
        so the offset is still the true pose minus the encoder pose but for the slip in the gap)."""
        carried = self._CARRIED
        for i in carried:
            x[i] = last_x[i]
        block = np.ix_(carried, carried)
        P[block] = last_P[block] + np.diag(self._Q_per_s[False].diagonal()[carried]) * gap_s
        slip = (last_x[XI] - self.lateral.a * last_x[W]) * gap_s
        P[DX, DX] += slip ** 2
        P[DY, DY] += slip ** 2

    def _process(self, i: int) -> None:
        """Recompute record i from record i − 1 (prediction to its time, then its measurements)."""
        history = self._history
        prev, rec = history[i - 1], history[i]
        step = rec if rec.kind == 0 else self._next_step(i)
        dt = rec.t - prev.t
        if dt > 0:       # the prediction makes a fresh P: the updates below work on it in place
            accel_x = step.accel_base[0] if step is not None and step.accel_base is not None else None
            x, P = self.predict(prev.state, prev.cov, dt, prev.odom_pose, rec.odom_pose, accel_x,
                                step.var_accel if accel_x is not None else 0.0)
            if prev.log_k_noise_scale:
                P[K, K] += self._k_noise_rate * math.expm1(prev.log_k_noise_scale) * dt
            if prev.scales_released:      # auto: the scales' walks once the score test released them (§3.15)
                P[RHO, RHO] += self._scale_walk[0] * dt
                P[LAM, LAM] += self._scale_walk[1] * dt
            psi = prev.scale_sensitivity
            rec.scale_sensitivity = None if psi is None else self._propagate_scale_sensitivity(psi)
        else:            # a record's state and covariance are never changed once stored
            x, P = prev.state, prev.cov.copy()
            rec.scale_sensitivity = prev.scale_sensitivity
        rec.scales_released, rec.scale_test = prev.scales_released, prev.scale_test
        if rec.kind == 0:
            odom = rec.odom
            accel_y = rec.accel_base[1] if rec.accel_base is not None else None
            x = self.update_measurements(x, P, odom.v_m_s, odom.var_v, odom.omega_rad_s, odom.var_omega, rec.gyro_z,
                                         rec.var_gyro, rec.at_rest, accel_y, rec.var_accel, rec.omega_dot)
            rec.gated_run, rec.gated_since, rec.repeated_fix = prev.gated_run, prev.gated_since, prev.repeated_fix
            rec.fix_mean, rec.log_k_noise_scale = prev.fix_mean, prev.log_k_noise_scale
            rec.fix_distance_mean, rec.log_fix_noise_scale = prev.fix_distance_mean, prev.log_fix_noise_scale
        elif self._fix_is_frozen(rec, prev):    # §3.18: not used, neither accepted nor gated
            rec.gated_run, rec.gated_since = prev.gated_run, prev.gated_since
            rec.fix_mean, rec.log_k_noise_scale = prev.fix_mean, prev.log_k_noise_scale
            rec.fix_distance_mean, rec.log_fix_noise_scale = prev.fix_distance_mean, prev.log_fix_noise_scale
            rec.fix_result = 'frozen: the same pose as the last fix while the robot moved (a frozen localiser)'
        else:
            x, P, rec.fix_result = self._update_fix(np.array(x), P, rec, prev)
            P = 0.5 * (P + P.T)        # round-off asymmetry of the updates, removed at each fix
            rec.gated_run = 0 if rec.fix_result.startswith('ok') else prev.gated_run + 1
            rec.gated_since = rec.t if rec.gated_run == 1 else prev.gated_since
            cfg = self.config     # §3.7: the run counted in fixes and in stamp time (1 ns: the stamps' resolution)
            if rec.gated_run >= cfg.fix_recovery_count and rec.t - rec.gated_since >= cfg.fix_recovery_min_s - 1e-9:
                self._inflate_pose(x, P, rec)
            x = x.tolist()
        if not K_RANGE[0] <= x[K] <= K_RANGE[1]:
            x = list(x)                # (a fresh list: the one it came from may be a stored record's)
            x[K] = min(max(x[K], K_RANGE[0]), K_RANGE[1])
        low, high = SCALE_RANGE
        if not (low <= x[RHO] <= high and low <= x[LAM] <= high):
            x = list(x)
            x[RHO], x[LAM] = min(max(x[RHO], low), high), min(max(x[LAM], low), high)
        rec.state, rec.cov = x, P

    def _next_step(self, i: int) -> _Record | None:
        """The first step after record i (no slice: a copy of the history per fix made a replay quadratic)."""
        history = self._history
        for j in range(i + 1, len(history)):
            if history[j].kind == 0:
                return history[j]
        return None

    def predict(self, x: list, P: np.ndarray, dt: float, pose0: tuple, pose1: tuple,
                accel_x: float | None, var_accel_x: float = 0.0) -> tuple[list, np.ndarray]:
        """Propagate the state (a list of floats, as the records keep it) and P over dt with the encoder
        pose going from pose0 to pose1 (docs/estimation.md §3.1); accel_x drives v, with var_accel_x its
        sample's variance. Returns a new list and a new P; F is the preallocated Jacobian, whose sparse
        entries `_transition` rewrites."""
        F = self._F
        x_new = self._transition(x, dt, pose0, pose1, accel_x, self._F_view)
        P_new = F.dot(P).dot(self._F_T)   # ndarray.dot: a third of matmul's per-call cost on 12×12
        key = (accel_x is not None, dt)
        Q_dt = self._Q_dt.get(key)
        if Q_dt is None:     # Q dt, computed once per period: the steps' dt repeat (lockstep, a steady clock)
            if len(self._Q_dt) >= 64:
                self._Q_dt.clear()
            Q_dt = self._Q_dt[key] = self._Q_per_s[key[0]] * dt
        P_new += Q_dt
        entries = memoryview(P_new)     # its entries as floats: a third of an ndarray subscript's cost
        if accel_x is not None:
            entries[V, V] += var_accel_x * (dt * dt)    # the sample's own noise, integrated into v (§3.1)
        if self._slip_drift:      # the slip model's error as a lateral random walk of D (§3.10): q n̂ n̂ᵀ, n̂ = (−s, c)
            c, s, eta_dot = self._slip_axis
            a, item = self.lateral.a, P.item
            var_eta = item(XI, XI) - 2.0 * a * item(XI, W) + a * a * item(W, W)     # the filter's own η̇ variance
            model = self.lateral.stiffness_sensitivity_sq(x[V], eta_dot) * eta_dot * eta_dot
            q = self._slip_drift * min(model, var_eta * self._k_prior_var / item(K, K)) * dt
            cross = -q * s * c
            entries[DX, DX] += q * s * s
            entries[DY, DY] += q * c * c
            entries[DX, DY] += cross
            entries[DY, DX] += cross
        return x_new, P_new

    def transition(self, x: np.ndarray, dt: float, pose0: tuple, pose1: tuple, accel_x: float | None,
                   jacobian: bool = False):
        """The discrete state transition (exponential Euler on ξ, whose tyre mode is stiff at low speed);
        with `jacobian`, also ∂transition/∂x with the exponential-Euler factor φ held."""
        F = self._identity.copy() if jacobian else None
        out = np.array(self._transition(x.tolist(), dt, pose0, pose1, accel_x, F))
        return (out, F) if jacobian else out

    def _transition(self, x: list, dt: float, pose0: tuple, pose1: tuple, accel_x: float | None, F) -> list:
        """`transition` on plain floats; writes every entry of F (an array or a memoryview of one) that
        can differ from the identity."""
        lat = self.lateral
        dx, dy, dth, v, w, xi, bg, bax, bay, k, rho, lam = x     # state.py's layout: one unpacking, no subscripts
        x0, y0, th0 = pose0
        x1, y1, th1 = pose1
        dth_o = wrap_angle(th1 - th0)
        th_o_mid = th0 + 0.5 * dth_o
        dpx, dpy = x1 - x0, y1 - y0
        cos_o, sin_o = math.cos(th_o_mid), math.sin(th_o_mid)
        ds_o = dpx * cos_o + dpy * sin_o          # the encoder's forward travel
        ds = rho * ds_o                           # the true one (distance scale, §3.1)
        th_m = th_o_mid + dth
        c, s = math.cos(th_m), math.sin(th_m)
        a, inv_m = lat.a, lat.inv_m
        eta_dot = xi - a * w
        lateral = eta_dot * dt
        self._slip_axis = (c, s, eta_dot)       # the body's lateral axis (−s, c) and η̇, for the slip drift noise
        dx_m = self.imu_offset[0]
        v_new = v if accel_x is None else v + dt * (accel_x - bax + w * eta_dot + dx_m * w * w)
        q, dq_v, dq_w, dq_e = lat.force(v, w, eta_dot)
        j = k * dq_e * inv_m
        z = j * dt             # φ = (e^{j dt} − 1)/j, the exponential-Euler factor (dt at j = 0)
        phi = dt * (1.0 + 0.5 * z) if abs(z) < 1e-6 else math.expm1(z) / j
        if F is not None:
            F[DX, DTH] = -ds * s - lateral * c
            F[DY, DTH] = ds * c - lateral * s
            F[DX, RHO], F[DY, RHO] = ds_o * c, ds_o * s
            F[DTH, LAM] = dth_o
            F[DX, XI], F[DY, XI] = -dt * s, dt * c
            F[DX, W], F[DY, W] = a * dt * s, -a * dt * c
            if accel_x is not None:
                F[V, W] = dt * (eta_dot - a * w + 2 * dx_m * w)
                F[V, XI] = dt * w
                F[V, BAX] = -dt
            else:
                F[V, W] = F[V, XI] = F[V, BAX] = 0.0
            F[XI, V] = phi * (k * dq_v * inv_m - w)
            F[XI, W] = phi * (k * (dq_w - a * dq_e) * inv_m - v)
            F[XI, XI] = 1.0 + phi * j
            F[XI, K] = phi * q * inv_m
        return [dx + ds * c - lateral * s - dpx, dy + ds * s + lateral * c - dpy,
                dth + (lam - 1.0) * dth_o,      # the true turn is λ times the encoder's (§3.1)
                v_new, w, xi + phi * (k * q * inv_m - w * v), bg, bax, bay, k, rho, lam]

    def accel_y_model(self, x: np.ndarray, omega_dot: float) -> tuple[float, np.ndarray]:
        """h(x) of the lateral accelerometer and its gradient (docs/estimation.md §3.2)."""
        H = np.zeros(N_STATES)
        H[BAY] = 1.0
        return self._accel_y_model(x.tolist(), omega_dot, H)[0], H

    def _accel_y_model(self, x: list, omega_dot: float, H: np.ndarray) -> float:
        """`accel_y_model` on plain floats, writing the gradient's state-dependent entries into H (its
        b_ay entry is 1, written once). Returns h and those entries (∂v, ∂ω, ∂ξ, ∂k)."""
        lat = self.lateral
        a, inv_m = lat.a, lat.inv_m
        dx_m, dy_m, _ = self.imu_offset
        v, w, xi, k = x[V], x[W], x[XI], x[K]
        q, dq_v, dq_w, dq_e = lat.force(v, w, xi - a * w)
        gradient = (k * dq_v * inv_m, k * (dq_w - a * dq_e) * inv_m - 2 * dy_m * w, k * dq_e * inv_m, q * inv_m)
        H[V], H[W], H[XI], H[K] = gradient
        return k * q * inv_m + (dx_m - a) * omega_dot - dy_m * w * w + x[BAY], gradient

    def update_measurements(self, x: list, P: np.ndarray, wheel_v: float, var_v: float, wheel_omega: float,
                            var_omega: float, gyro_z: float | None, var_gyro: float, at_rest: bool,
                            accel_y: float | None, var_accel: float, omega_dot: float) -> list:
        """The measurements of one step: returns the updated state, P is updated in place
        (docs/estimation.md §3.2, §3.6).

        The linear ones (wheel v, ω, gyro; at rest the standstill v, ω, η̇) are one batch update. The
        accelerometer is nonlinear and follows as a scalar update linearised at the state they updated
        (at low speed its model is steep in v, which the wheels measure: linearised at the prior
        instead, the no-fix error of the mismatch circle grew by ~5 mm, docs/estimation.md §3.6)."""
        m = self._model_var
        innovations = [wheel_v - x[V], wheel_omega - x[W]]
        variances = [var_v + m[0], var_omega + m[1]]
        names: tuple = ('wheel_v', 'wheel_omega')
        rows = self._wheel_rows
        if gyro_z is not None:
            innovations.append(gyro_z - x[W] - x[BG])
            variances.append(var_gyro + m[2])
            names, rows = self._gyro_names, self._gyro_rows
        x = self._batch_update(x, P, rows, innovations, variances, names)
        if at_rest:
            zv = self.config.zero_velocity_m_s ** 2
            x = self._batch_update(x, P, self._rest_rows, [-x[V], -x[W], -(x[XI] - self.lateral.a * x[W])],
                                   (zv, zv, zv), ())
        if accel_y is not None:
            x = self._accel_update(x, P, accel_y, var_accel, omega_dot)
        return x

    def _batch_update(self, x: list, P: np.ndarray, rows: tuple, innovations: list, variances,
                      names: tuple) -> list:
        """Batch update of 2-3 linear measurements with independent noises, `rows` = (Hᵀ, H), of the state
        x (returned as a new list) and P (in place): equal to their scalar updates in sequence. With
        S = H P Hᵀ + R = L D Lᵀ (in plain floats) and W = D^(-1/2) L⁻¹, the columns of P Hᵀ Wᵀ are the
        scalar updates' P_(r−1) h_r / √d_r, so x += (P Hᵀ Wᵀ)(W ν) and P −= (P Hᵀ Wᵀ)(P Hᵀ Wᵀ)ᵀ: the
        sequence's own arithmetic, without S⁻¹ (an explicit inverse loses digits here). The pivots d_r
        and L⁻¹ν are the innovations and variances of that sequence, for the statistics."""
        Ht, H = rows
        PHt = P.dot(Ht)
        Wt, white, Wt_view, white_view = self._whitened[len(innovations)]
        sequential = _whitening(H.dot(PHt).tolist(), variances, innovations, Wt_view, white_view)
        if sequential is None:
            return x
        PHw = PHt.dot(Wt)
        P -= PHw.dot(PHw.T)
        if self._live:
            self._add_statistics(names, sequential)
        return list(map(add, PHw.dot(white).tolist(), x))

    def _accel_update(self, x: list, P: np.ndarray, accel_y: float, var_accel: float, omega_dot: float) -> list:
        """The lateral accelerometer's scalar update linearised at x (docs/estimation.md §3.2): returns the
        new state, P is updated in place; gated on its χ²(1), k a consider parameter."""
        H = self._H_accel
        value, (h_v, h_w, h_xi, h_k) = self._accel_y_model(x, omega_dot, self._H_accel_view)
        innovation = accel_y - value
        PH = P.dot(H)                                    # a column (n × 1): the rank-1 update is a dot
        Ph = PH.T.tolist()[0]
        S_a = h_v * Ph[V] + h_w * Ph[W] + h_xi * Ph[XI] + h_k * Ph[K] + Ph[BAY] + var_accel + self._accel_model_var
        if not S_a > 0:
            return x
        if innovation * innovation > ACCEL_GATE_CHI2 * S_a:
            # a lateral force the nominal tyre model cannot explain (beyond its saturation, or an IMU
            # sample misaligned with the odometry): refused, so it cannot drag η̇ away (issue 11); counted
            # once per sample (a replay decides again, silently)
            self.counters.accel_gated += self._live
            return x
        self._accel_scale_view[()] = 1.0 / math.sqrt(S_a)
        PH *= self._accel_scale                          # P h / √S: the whitened column
        P -= PH.dot(PH.T)
        # k is a consider parameter here: the accelerometer sees the product k·Q(η̇), whose EKF update
        # drives k towards 0 under noise (docs/estimation.md §3.2); fixes estimate k. The Joseph form for
        # the gain with its k entry zeroed is the standard update with k left as it was and k's own
        # variance reduction undone.
        P[K, K] += Ph[K] * Ph[K] / S_a
        gain = innovation / S_a
        x_new = [a + b * gain for a, b in zip(x, Ph)]
        x_new[K] = x[K]
        if self._accel_consider_pose:     # D and δθ consider states too (§3.17): their gain rows zeroed likewise
            for i in POSE_CONSIDERED:
                x_new[i] = x[i]
                for j in (*POSE_CONSIDERED, K):
                    P[i, j] += Ph[i] * Ph[j] / S_a
                    if j == K:
                        P[K, i] += Ph[K] * Ph[i] / S_a
        if self._live:
            self.innovations['accel_y'].add(innovation, S_a)
        return x_new

    def _add_statistics(self, names: tuple, sequential) -> None:
        innovations = self.innovations
        for name, (e, var) in zip(names, sequential):
            innovations[name].add(e, var)

    @staticmethod
    def _fix_is_frozen(rec: _Record, prev: _Record) -> bool:
        """docs/estimation.md §3.18: a fix whose pose equals the last fix's to the bit, after the encoders
        have moved more than the fix's own σ (position or yaw) since that pose first came, is a frozen
        localiser's (the same pose re-sent with new stamps); a measured pose never repeats to the bit while
        the robot moves. Sets rec.repeated_fix (the pose and the encoder pose where it first came)."""
        fix, pose = rec.fix, rec.odom_pose
        value = (fix.x_m, fix.y_m, fix.yaw_rad)
        last = prev.repeated_fix
        if last is None or last[0] != value:
            rec.repeated_fix = (value, pose)
            return False
        rec.repeated_fix = last
        first, cov = last[1], fix.covariance
        return ((pose[0] - first[0]) ** 2 + (pose[1] - first[1]) ** 2 > max(cov[0], cov[4])
                or wrap_angle(pose[2] - first[2]) ** 2 > cov[8])

    @staticmethod
    def _fix_innovation(x, rec: _Record) -> np.ndarray:
        fix, pose = rec.fix, rec.odom_pose
        return np.array([fix.x_m - (pose[0] + x[DX]), fix.y_m - (pose[1] + x[DY]),
                         wrap_angle(fix.yaw_rad - (pose[2] + x[DTH]))])

    def _inflate_pose(self, x, P, rec: _Record) -> None:
        """The safety net of an overconfident filter (docs/estimation.md §3.7), in place on P: after
        fix_recovery_count fixes gated in a row whose stamps span fix_recovery_min_s, each pose variance
        grows by the square of the last gated fix's innovation on that axis, so that a fix agreeing with it
        passes with Mahalanobis² <= 3."""
        innovation = self._fix_innovation(x, rec)
        for i in range(3):
            P[i, i] += innovation[i] * innovation[i]
        rec.gated_run = 0
        rec.fix_result += '; recovery: pose covariance inflated'

    def _update_fix(self, x, P, rec: _Record, prev: _Record):
        rec.fix_mean, rec.log_k_noise_scale = prev.fix_mean, prev.log_k_noise_scale
        rec.log_fix_noise_scale = prev.log_fix_noise_scale
        innovation = self._fix_innovation(x, rec)
        R = np.array(rec.fix.covariance, dtype=float).reshape(3, 3)
        if prev.log_fix_noise_scale:
            R *= math.exp(prev.log_fix_noise_scale)
        S = P[:3, :3] + (R + self.quantisation_variance)
        try:
            S_inv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            return x, P, 'singular'
        d2 = float(innovation @ S_inv @ innovation)
        scatter = innovation - prev.fix_mean
        self._adapt_fix_noise(rec, prev, float(scatter @ S_inv @ scatter))
        if d2 > self.config.fix_gate_chi2:
            return x, P, f'gated (Mahalanobis² {d2:.1f})'
        self._adapt_k_noise(rec, innovation, S_inv)
        if rec.scale_sensitivity is not None:
            self._score_scales(rec, innovation, S_inv, P[:3, :3])
        K = P[:, :3] @ S_inv
        x = x + K @ innovation
        P = P - K @ P[:3, :]
        if rec.scales_released and not prev.scales_released:
            self._release_scales(x, P, rec)
        return x, P, f'ok {d2:.4f}'

    def _propagate_scale_sensitivity(self, psi: tuple) -> tuple:
        """The score test's Ψ = ∂(pose)/∂(ρ, λ) over the prediction just made (docs/estimation.md §3.15):
        Ψ ← F_pp Ψ + F_p,scales, from the pose rows of the prediction's Jacobian (self._F, just written)."""
        F = self._F_view
        f_x, f_y = F[DX, DTH], F[DY, DTH]
        mask_rho, mask_lam = self._scale_mask
        x_rho, x_lam, y_rho, y_lam, th_rho, th_lam = psi
        return (x_rho + f_x * th_rho + mask_rho * F[DX, RHO], x_lam + f_x * th_lam,
                y_rho + f_y * th_rho + mask_rho * F[DY, RHO], y_lam + f_y * th_lam,
                th_rho, th_lam + mask_lam * F[DTH, LAM])

    def _score_scales(self, rec: _Record, innovation: np.ndarray, S_inv: np.ndarray, P_pose: np.ndarray) -> None:
        """One accepted fix in the score test of ρ = λ = 1 (docs/estimation.md §3.15), on rec: the score
        Ψᵀ S⁻¹ ν and its information Ψᵀ S⁻¹ Ψ join the exponentially weighted sums (window
        scale_test_fixes), Ψ takes the fix's update (I − P_pp S⁻¹) Ψ, and a statistic scoreᵀ Var⁻¹ score
        above scale_release_chi2 releases the scales for the rest of the run."""
        test = rec.scale_test
        psi = np.array(rec.scale_sensitivity).reshape(3, 2)
        weighted = S_inv @ psi
        g0, g1 = (innovation @ weighted).tolist()
        (j00, j01), (_, j11) = (psi.T @ weighted).tolist()
        keep = 1.0 - 1.0 / self.config.scale_test_fixes
        u0, u1 = keep * test.score[0] + g0, keep * test.score[1] + g1
        v00, v01, v11 = (keep * keep * v + j for v, j in zip(test.variance, (j00, j01, j11)))
        information = tuple(keep * i + j for i, j in zip(test.information, (j00, j01, j11)))
        det = v00 * v11 - v01 * v01
        if det > 1e-6 * v00 * v11 > 0:
            statistic = (v11 * u0 * u0 - 2.0 * v01 * u0 * u1 + v00 * u1 * u1) / det
        elif v00 >= v11:      # one scale tested, or the two not told apart yet: the better observed one
            statistic = u0 * u0 / v00 if v00 > 0 else 0.0
        else:
            statistic = u1 * u1 / v11
        rec.scale_test = _ScaleTest((u0, u1), (v00, v01, v11), information, statistic)
        rec.scale_sensitivity = tuple((psi - P_pose @ weighted).ravel().tolist())
        rec.scales_released = statistic > self.config.scale_release_chi2

    def _release_scales(self, x: np.ndarray, P: np.ndarray, rec: _Record) -> None:
        """Release ρ, λ at the fix that made the score test fire (docs/estimation.md §3.15), in place on the
        updated x and P: the scales take their estimate from the test's sums and the prior σ (linearised
        least squares over the fixes so far, β = (Σ₀⁻¹ + Σ w Ψᵀ S⁻¹ Ψ)⁻¹ Σ w Ψᵀ S⁻¹ ν, P_β its inverse
        information), the pose what that β would have made of it (Ψ β, covariance Ψ P_β Ψᵀ, cross Ψ P_β):
        the two-stage (bias-separated) filter's recombination, so the evidence gathered before the release
        is not lost. Ψ stops there."""
        test, psi = rec.scale_test, np.array(rec.scale_sensitivity).reshape(3, 2)
        rec.scale_sensitivity = None
        i00, i01, i11 = test.information
        cfg = self.config
        active = [i for i, std in enumerate((cfg.distance_scale_std, cfg.turn_scale_std)) if std > 0]
        information = np.array([[i00, i01], [i01, i11]])[np.ix_(active, active)]
        information += np.diag([1.0 / (cfg.distance_scale_std, cfg.turn_scale_std)[i] ** 2 for i in active])
        P_beta = np.linalg.inv(information)
        beta = P_beta @ np.array(test.score)[active]
        psi = psi[:, active]
        scales = [(RHO, LAM)[i] for i in active]
        x[scales] += beta
        x[:3] += psi @ beta
        cross = psi @ P_beta
        P[:3, :3] += cross @ psi.T
        P[np.ix_([0, 1, 2], scales)] = cross
        P[np.ix_(scales, [0, 1, 2])] = cross.T
        P[np.ix_(scales, scales)] = P_beta

    def _adapt_k_noise(self, rec: _Record, innovation: np.ndarray, S_inv: np.ndarray) -> None:
        """Covariance matching on k's process noise (docs/estimation.md §3.9), on rec: the accepted fixes'
        innovations are averaged (exponential window of N fixes, weight β = 1/N); for a consistent filter
        the mean m is zero-mean with covariance ≈ S β/(2 − β), so z = (2 − β)/β · mᵀ S⁻¹ m is χ²(3), mean
        3. Each fix moves ln(scale) by gain · (z / target − 1), bounded to [0, ln max]: a persistent
        innovation (k lagging a changing grip) raises k's random walk, a consistent filter lowers it."""
        cfg = self.config
        beta = 1.0 / cfg.force_scale_adapt_fixes
        mean = (1.0 - beta) * np.array(rec.fix_mean) + beta * innovation
        rec.fix_mean = tuple(mean.tolist())
        if not cfg.force_scale_adapt_gain:
            return
        z = (2.0 - beta) / beta * float(mean @ S_inv @ mean)
        step = cfg.force_scale_adapt_gain * (z / cfg.force_scale_adapt_target - 1.0)
        rec.log_k_noise_scale = min(max(rec.log_k_noise_scale + step, 0.0), self._log_k_noise_max)

    def _adapt_fix_noise(self, rec: _Record, prev: _Record, d2: float) -> None:
        """Covariance matching on the fixes' own covariance (docs/estimation.md §3.13), on rec: d2, the
        χ²(3) distance of a fix's innovation from the accepted fixes' mean innovation (§3.9: the scatter,
        which a filter drifting from a model error does not raise, its innovations' mean does), of every
        fix, gated or not, capped at the gate (an outlier counts as one gated fix, not as its size), is
        averaged over an exponential window of N fixes; consistent fixes keep the mean near 3 (at most
        ~4.9 over 20 fixes, 99.9 %). Above the target the fixes' covariance is scaled up (ln scale +=
        gain · (mean / target − 1)); below 3 it is scaled back down, never below the fixes' own claim: a
        localiser that under-states its noise is believed only as far as it earns."""
        cfg = self.config
        beta = 1.0 / cfg.force_scale_adapt_fixes
        mean = (1.0 - beta) * prev.fix_distance_mean + beta * min(d2, cfg.fix_gate_chi2)
        rec.fix_distance_mean = mean
        if not cfg.fix_noise_adapt_gain:
            return
        if mean > cfg.fix_noise_adapt_target:
            step = cfg.fix_noise_adapt_gain * (mean / cfg.fix_noise_adapt_target - 1.0)
        elif mean < 3.0 and prev.log_fix_noise_scale:
            step = cfg.fix_noise_adapt_gain * (mean / 3.0 - 1.0)
        else:
            return
        rec.log_fix_noise_scale = min(max(prev.log_fix_noise_scale + step, 0.0), self._log_fix_noise_max)

    @property
    def scale_statistic(self) -> float | None:
        """odometry_scales auto: the score statistic of ρ = λ = 1 now (§3.15); None when not testing."""
        test = self._history[-1].scale_test if self._history else None
        return test.statistic if test is not None and not self._history[-1].scales_released else None

    @property
    def fix_noise_scale(self) -> float:
        """The factor on the fixes' covariance now (§3.13): 1 while they are consistent with their claim."""
        return math.exp(self._history[-1].log_fix_noise_scale) if self._history else 1.0

    @property
    def k_noise_scale(self) -> float:
        """The factor on `force_scale_per_s` now (§3.9): 1 when the fixes are consistent."""
        return math.exp(self._history[-1].log_k_noise_scale) if self._history else 1.0

    # --- fixes: history and replay ------------------------------------------------------------

    def _release_fixes(self, t_now: float) -> None:
        """Insert the fixes due by t_now (t_f + fix_hold_s <= t_now) and replay the history from the earliest,
        within the replay budget (docs/estimation.md §3.4): a credit of max_replay_steps_per_s events per
        second of stamp time, saved for REPLAY_BURST_S at most, pays for every event a replay recomputes.
        While it is spent (<= 0) due fixes wait, to be released together, each at its own stamp, once it has
        grown back; the replay that spends it may overdraw it, so a due fix always gets its turn."""
        if self._next_fix_due > t_now + 1e-9:      # the common case: nothing due, one comparison
            return
        cfg = self.config
        rate = cfg.max_replay_steps_per_s
        credit = min(rate * REPLAY_BURST_S, self._replay_credit + rate * (t_now - self._credit_t))
        self._replay_credit, self._credit_t = credit, t_now
        if credit <= 0.0:
            self._deferred_at = t_now
            return
        hold = cfg.fix_hold_s
        ready, waiting = [], []
        for pending in self._pending_fixes:
            (ready if pending[0] + hold <= t_now + 1e-9 else waiting).append(pending)
        self._pending_fixes = waiting
        self._next_fix_due = min((t_f + hold for t_f, _ in waiting), default=math.inf)
        if self._deferred_at is not None:
            deferred_by = self._deferred_at + 1e-9
            self.counters.fixes_deferred += sum(t_f + hold <= deferred_by for t_f, _ in ready)
            self._deferred_at = None
        earliest = None
        for t_f, fix in sorted(ready, key=lambda p: p[0]):
            index = self._insert_fix(t_f, fix)
            if index is not None:
                earliest = index if earliest is None else min(earliest, index)
        if earliest is not None:
            self.counters.replays += 1
            replayed = len(self._history) - earliest
            self.counters.replayed_steps += replayed
            self._replay_credit -= replayed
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
        index = len(history)           # bisect_right on (t, kind) from the end, where late fixes land
        while index > 1 and (history[index - 1].t, history[index - 1].kind) > (t_f, 1):
            index -= 1
        before = history[index - 1]
        if before.t == t_f:
            pose = before.odom_pose
        else:
            before_index = index - 1            # (indices, not slices: a copy of the history per fix was quadratic)
            while before_index >= 0 and history[before_index].kind != 0:
                before_index -= 1
            if before_index < 0:    # the history starts with a fix and t_f is before its first step: too old
                self.counters.fixes_late += 1   # (raised StopIteration until 2026-12-18)
                return None
            prev_step, after = history[before_index], self._next_step(index - 1)
            if after is None:      # stamped within the release's 1 ns after the newest step: at that step
                pose = prev_step.odom_pose
            else:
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
            if rec.fix_result.startswith('frozen'):
                self.counters.fixes_frozen += 1
                self.counters.last_refusal = f'fix {rec.fix_result}'
            elif rec.fix_result.startswith('ok'):
                self.counters.fixes_accepted += 1
                nis = float(rec.fix_result.split()[1])
                self.recent_fix_nis = (self.recent_fix_nis + [nis])[-50:]
                self.innovations['fix'].add(math.sqrt(nis), 1.0)
            else:
                self.counters.fixes_gated += 1
                if rec.fix_result.endswith('inflated'):
                    self.counters.fix_recoveries += 1
                    cfg = self.config
                    self.counters.last_refusal = (f'{cfg.fix_recovery_count} fixes gated in a row over '
                                                  f'{cfg.fix_recovery_min_s:g} s: pose covariance inflated '
                                                  f'(recovery {self.counters.fix_recoveries})')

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
        xl = rec.state
        mapped = self._output_map.dot(rec.cov.ravel()).reshape(3, 3, 3)
        if not math.isfinite(sum(xl) + mapped.item(2, 0, 0)):   # any NaN or inf in x or P makes its sum non-finite
            return None
        mapped += self._output_offset        # the encoder quantisation on the pose covariance's diagonal
        pose = rec.odom_pose
        return _new_tuple(Estimate, (rec.t, pose[0] + xl[DX], pose[1] + xl[DY], wrap_angle(pose[2] + xl[DTH]), xl[V],
                                     xl[W], xl[XI] - self.lateral.a * xl[W], mapped[0], mapped[1]))

    @property
    def state(self) -> np.ndarray | None:
        return np.array(self._history[-1].state) if self._history else None

    @property
    def covariance(self) -> np.ndarray | None:
        return self._history[-1].cov if self._history else None

    def mean_recent_fix_nis(self) -> float:
        return float(np.mean(self.recent_fix_nis)) if self.recent_fix_nis else math.nan


def _whitening(S: list, variances, innovations: list, Wt, white):
    """For S + diag(variances), symmetric 2×2 or 3×3 (lists of floats; only its lower triangle is read),
    = L D Lᵀ: writes Wᵀ with W = D^(-1/2) L⁻¹ (so S⁻¹ = Wᵀ W) into Wt (a 2-D memoryview whose lower
    triangle stays 0) and the whitened innovations W ν into white (1-D), and returns the (innovation,
    variance) pairs (L⁻¹ν, D) that scalar updates over the same measurements in sequence would see.
    None unless S is positive definite (no update then). Written out: it runs every step."""
    row0, row1 = S[0], S[1]
    d0 = row0[0] + variances[0]
    s10 = row1[0]
    l10 = s10 / d0
    d1 = row1[1] + variances[1] - l10 * s10
    if not (d0 > 0 and d1 > 0):
        return None
    e0 = innovations[0]
    e1 = innovations[1] - l10 * e0
    i0, i1 = 1.0 / math.sqrt(d0), 1.0 / math.sqrt(d1)
    m10 = -l10                          # L⁻¹ below the diagonal
    if len(S) == 2:
        Wt[0, 0], Wt[0, 1], Wt[1, 1] = i0, m10 * i1, i1
        white[0], white[1] = e0 * i0, e1 * i1
        return (e0, d0), (e1, d1)
    s20, s21, s22 = S[2]
    l20 = s20 / d0
    l21 = (s21 - l20 * s10) / d1
    d2 = s22 + variances[2] - l20 * s20 - l21 * l21 * d1
    if not d2 > 0:
        return None
    e2 = innovations[2] - l20 * e0 - l21 * e1
    i2 = 1.0 / math.sqrt(d2)
    m20 = l21 * l10 - l20
    Wt[0, 0], Wt[0, 1], Wt[0, 2], Wt[1, 1], Wt[1, 2], Wt[2, 2] = i0, m10 * i1, m20 * i2, i1, -l21 * i2, i2
    white[0], white[1], white[2] = e0 * i0, e1 * i1, e2 * i2
    return (e0, d0), (e1, d1), (e2, d2)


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
