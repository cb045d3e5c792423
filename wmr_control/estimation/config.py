"""The filter's parameters: one declarative table (docs/estimation.md §4) and the config it checks."""
from __future__ import annotations

from dataclasses import dataclass

from wmr_common.parameters import BOOL, FLOAT, FLOAT_LIST, INT, STR, Param, check_fields


CHI2_3_999 = 16.266   # 99.9 % quantile of χ²(3): the fix gate
MIN_SCALE_STD = 1e-6  # a smaller σ of ρ or λ (not 0) underflowed 1/σ² at the scales' release (ZeroDivisionError)

ESTIMATOR_PARAMETERS = tuple(p.prefixed('estimator.') for p in (
    Param('drift_position_m2_per_s', FLOAT, 1e-7, 'process noise: longitudinal wheel slip / radius error on D', 'm²/s', gt=0, le=1e6),
    Param('drift_yaw_rad2_per_s', FLOAT, 1e-9, 'process noise: encoder heading drift on δθ', 'rad²/s', gt=0, le=1e6),
    Param('speed_accel_m2_s3', FLOAT, 4.0, 'process noise: v random walk without an accelerometer input', 'm²/s³', gt=0, le=1e6),
    Param('speed_with_imu_m2_s3', FLOAT, 1e-5, 'process noise: v random walk on top of the accelerometer input', 'm²/s³', gt=0, le=1e6),
    Param('yaw_accel_rad2_s3', FLOAT, 25.0, 'process noise: ω random walk', 'rad²/s³', gt=0, le=1e6),
    Param('lateral_accel_m2_s3', FLOAT, 1e-5, 'process noise: ξ, unmodelled lateral force / m', 'm²/s³', gt=0, le=1e6),
    Param('gyro_bias_rad2_s3', FLOAT, 1e-9, 'process noise: gyro bias random walk', 'rad²/s³', gt=0, le=1e6),
    Param('accel_bias_m2_s5', FLOAT, 1e-9, 'process noise: accelerometer bias random walk', 'm²/s⁵', gt=0, le=1e6),
    Param('force_scale_per_s', FLOAT, 1e-5, 'process noise: k random walk', '1/s', gt=0, le=1e6),
    Param('distance_scale_per_s', FLOAT, 1e-9, 'process noise: random walk of the distance scale ρ while estimated '
          '(distance_scale_std > 0; §3.15)', '1/s', gt=0, le=1e6),
    Param('turn_scale_per_s', FLOAT, 1e-9, 'process noise: random walk of the turn scale λ while estimated '
          '(turn_scale_std > 0; §3.15)', '1/s', gt=0, le=1e6),
    Param('slip_drift_s', FLOAT, 1.0, 'process noise on D along the lateral axis: this × (u sech²u · η̇)², u the tyre slip; 0: off (§3.10)',
          's', ge=0, le=1e6),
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
    Param('initial_force_scale_std', FLOAT, 0.25, 'initial σ of the lateral-force scale k', ge=1e-3, le=10.0),
    Param('odometry_scales', STR, 'auto', 'the odometry scales ρ, λ: off (1, not estimated), on (estimated from the start) '
          'or auto (1 until the fixes\' score test finds a scale error, then estimated for the run; §3.15)',
          choices=('off', 'auto', 'on')),
    Param('distance_scale_std', FLOAT, 0.03, 'σ of the odometry distance scale ρ (wheel radius error) once estimated; 0: ρ = 1, '
          f'never estimated; otherwise at least {MIN_SCALE_STD:g} (§3.15)', ge=0, le=1.0),
    Param('turn_scale_std', FLOAT, 0.03, 'σ of the odometry turn scale λ (track / radius error) once estimated; 0: λ = 1, '
          f'never estimated; otherwise at least {MIN_SCALE_STD:g} (§3.15)', ge=0, le=1.0),
    Param('scale_release_chi2', FLOAT, 50.0, 'auto: the score statistic of the scales (χ² with one degree per estimated scale) '
          'above which they are released (§3.15)', gt=0, le=1e6),
    Param('scale_test_fixes', INT, 600, 'auto: the exponential window of the score test, in accepted fixes (§3.15)',
          ge=1, le=1000000),
    Param('rest_speed_m_s', FLOAT, 0.01, 'standstill: odometry speed below this', 'm/s', gt=0, le=1e6),
    Param('rest_yaw_rate_rad_s', FLOAT, 0.03, 'standstill: odometry yaw rate below this', 'rad/s', gt=0, le=1e6),
    Param('rest_time_s', FLOAT, 0.1, 'standstill: for this long (then the biases are calibrated)', 's', gt=0, le=1e6),
    Param('fix_gate_chi2', FLOAT, CHI2_3_999, 'a fix whose χ²(3) distance is larger is refused (99.9 % quantile)', gt=0, le=1e6),
    Param('fix_recovery_count', INT, 5, 'this many fixes gated in a row inflate the pose covariance (§3.7)',
          ge=1, le=1000),
    Param('fix_recovery_min_s', FLOAT, 0.4, 'and only once their stamps span this long (so a burst of wrong fixes '
          'cannot trip the net; 10 Hz fixes: 5 span 0.4 s; §3.7)', 's', ge=0, le=60.0),
    Param('force_scale_adapt_fixes', INT, 20, 'fixes in the window of the mean innovation that adapts k\'s process noise (§3.9)',
          ge=1, le=10000),
    Param('force_scale_adapt_target', FLOAT, 6.0, 'the window\'s χ²(3) statistic above which k\'s process noise grows (§3.9)',
          gt=0, le=1e6),
    Param('force_scale_adapt_gain', FLOAT, 0.1, 'change of ln(k noise scale) per accepted fix per unit of statistic/target − 1; 0: off (§3.9)',
          ge=0, le=10.0),
    Param('force_scale_adapt_max', FLOAT, 1000.0, 'upper bound of the k process-noise scale (§3.9)', ge=1, le=1e6),
    Param('fix_noise_adapt_target', FLOAT, 6.0, 'the mean χ²(3) distance of the fixes (window of force_scale_adapt_fixes, '
          'each capped at fix_gate_chi2) above which their covariance is scaled up (§3.13)', gt=0, le=1e6),
    Param('fix_noise_adapt_gain', FLOAT, 0.1, 'change of ln(fix covariance scale) per fix per unit of mean/target − 1; '
          '0: off (§3.13)', ge=0, le=10.0),
    Param('fix_noise_adapt_max', FLOAT, 100.0, 'upper bound of the fix covariance scale (§3.13)', ge=1, le=1e6),
    Param('fix_hold_s', FLOAT, 0.0, 'a fix is applied at the first step >= its stamp + this (deterministic in lockstep)', 's', ge=0, le=10.0),
    Param('history_s', FLOAT, 1.0, 'steps kept to apply a late fix at its stamp (>= fix_hold_s)', 's', gt=0, le=60.0),
    Param('max_replay_steps_per_s', FLOAT, 2500.0, 'replay budget: events (steps, fixes) recomputed for late fixes per second '
          'of stamp time; due fixes beyond it wait and are applied at their stamps in one later replay (§3.4)',
          '1/s', ge=1, le=1e9),
    Param('imu_check_window_s', FLOAT, 0.25, 'the largest IMU lag behind the wheel odometry the gyro check tolerates (§3.12)',
          's', gt=0, le=10.0),
    Param('imu_check_rad_s', FLOAT, 0.05, 'a gyro sample farther than this + imu_check_fraction·|ω| from the wheels\' ω '
          '(at a lag) disagrees (§3.12)', 'rad/s', gt=0, le=100.0),
    Param('imu_check_fraction', FLOAT, 0.1, 'the relative part of that tolerance (gyro scale error; §3.12)', ge=0, le=10.0),
    Param('imu_check_time_s', FLOAT, 0.5, 'time constant of the disagreeing share of the samples: the IMU is not used above '
          '0.6 (a fault persisting ~0.5 s), used again below 0.2 (§3.12)', 's', gt=0, le=60.0),
    Param('imu_stale_sigmas', FLOAT, 5.0, 'an IMU sample whose gyro is farther than this many σ (and 3 %) from the wheels\' '
          'yaw rate of its step is stale: not used (§3.14)', gt=0, le=1e6),
    Param('max_dt_s', FLOAT, 0.5, 'a longer gap between steps restarts v, ω, ξ from the odometry (pose offset, biases, k, tilt kept; §3.5)', 's', gt=0, le=10.0),
    Param('accel_updates_pose', BOOL, True, 'the lateral accelerometer also corrects the pose offset (D, δθ) through its '
          'correlation with ξ; false: they are consider states of that update (the real-time graphs, whose IMU is '
          'aligned with the odometry to a few ms only: §3.17)'),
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
    distance_scale_per_s: float = _DEFAULTS['distance_scale_per_s']
    turn_scale_per_s: float = _DEFAULTS['turn_scale_per_s']
    slip_drift_s: float = _DEFAULTS['slip_drift_s']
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
    odometry_scales: str = _DEFAULTS['odometry_scales']
    distance_scale_std: float = _DEFAULTS['distance_scale_std']
    turn_scale_std: float = _DEFAULTS['turn_scale_std']
    scale_release_chi2: float = _DEFAULTS['scale_release_chi2']
    scale_test_fixes: int = _DEFAULTS['scale_test_fixes']
    rest_speed_m_s: float = _DEFAULTS['rest_speed_m_s']
    rest_yaw_rate_rad_s: float = _DEFAULTS['rest_yaw_rate_rad_s']
    rest_time_s: float = _DEFAULTS['rest_time_s']
    fix_gate_chi2: float = _DEFAULTS['fix_gate_chi2']
    fix_recovery_count: int = _DEFAULTS['fix_recovery_count']
    fix_recovery_min_s: float = _DEFAULTS['fix_recovery_min_s']
    force_scale_adapt_fixes: int = _DEFAULTS['force_scale_adapt_fixes']
    force_scale_adapt_target: float = _DEFAULTS['force_scale_adapt_target']
    force_scale_adapt_gain: float = _DEFAULTS['force_scale_adapt_gain']
    force_scale_adapt_max: float = _DEFAULTS['force_scale_adapt_max']
    fix_noise_adapt_target: float = _DEFAULTS['fix_noise_adapt_target']
    fix_noise_adapt_gain: float = _DEFAULTS['fix_noise_adapt_gain']
    fix_noise_adapt_max: float = _DEFAULTS['fix_noise_adapt_max']
    fix_hold_s: float = _DEFAULTS['fix_hold_s']
    history_s: float = _DEFAULTS['history_s']
    max_replay_steps_per_s: float = _DEFAULTS['max_replay_steps_per_s']
    imu_check_window_s: float = _DEFAULTS['imu_check_window_s']
    imu_check_rad_s: float = _DEFAULTS['imu_check_rad_s']
    imu_check_fraction: float = _DEFAULTS['imu_check_fraction']
    imu_check_time_s: float = _DEFAULTS['imu_check_time_s']
    imu_stale_sigmas: float = _DEFAULTS['imu_stale_sigmas']
    max_dt_s: float = _DEFAULTS['max_dt_s']
    accel_updates_pose: bool = _DEFAULTS['accel_updates_pose']

    def __post_init__(self) -> None:
        check_fields(self, ESTIMATOR_PARAMETERS, 'estimator.')
        if self.history_s < self.fix_hold_s:
            raise ValueError('estimator history_s must be at least fix_hold_s')
        for name in ('distance_scale_std', 'turn_scale_std'):
            if 0 < getattr(self, name) < MIN_SCALE_STD:
                raise ValueError(f'estimator.{name} must be 0 (never estimated) or at least {MIN_SCALE_STD:g}, '
                                 f'got {getattr(self, name)!r}')
