"""What the robot's drivers publish, simulated: encoder odometry, an HWT901B IMU, late pose fixes.

`sim_stub sensor_model: robot` (interfaces.md "State estimation", docs/simulator.md "Robot sensors").
Pure (no rclpy), deterministic: each error source draws from its own stream seeded from the run's
seed, so the readings of a seed never depend on which other sensors are on.

* Odometry: the quantised encoder counts integrated by the very `WheelOdometry` hw_bridge uses (pose),
  twist from the wheel rates (the board's filtered rates: true rates plus noise), lateral speed 0;
  optionally with a wheel radius and track 1-2 % off the real ones (an uncalibrated robot.yaml).
* IMU (HWT901B data sheet): gyro with a turn-on bias, a bias random walk, noise (and optionally a
  scale-factor error); accelerometer
  with bias and noise; both quantised to the device's 16-bit words, in imu_link tilted by the mounting
  (roll, pitch) against base_link; orientation = the device's attitude with noise and a drifting yaw.
* Localisation: fixes of the true pose at `rate_hz`, Gaussian noise, a fraction of outliers, stamped
  at the measurement and handed out `latency_s` later; optionally with a published covariance other
  than the true noise's, stopping at `stop_s`, shifted by a constant offset for a while (a localiser
  that jumps or mis-registers, then comes back) or frozen (the same pose repeated with new stamps).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from wmr_common.parameters import BOOL, FLOAT, Param
from wmr_control.estimation.inputs import ImuInput, OdometryInput, PoseFix
from wmr_control.model import RobotParams
from wmr_hw_bridge.wheel_odometry import WheelOdometry

G0 = 9.80665
# HWT901B output words: ±16 g, ±2000 °/s, ±180° over int16 (docs/imu.md "Protocol")
ACCEL_RESOLUTION_M_S2 = 16 * G0 / 32768
GYRO_RESOLUTION_RAD_S = math.radians(2000) / 32768
ANGLE_RESOLUTION_RAD = math.pi / 32768
LATERAL_SPEED_UNKNOWN_VARIANCE = 1e6   # twist covariance[7]: encoders cannot see slip (as hw_bridge)
POSE_COVARIANCE_DIAGONAL = (1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2)   # hw_bridge's default
IMU_FAULTS = ('frozen', 'upside_down', 'accel_stuck', 'accel_zero', 'accel_clipped')
"""Broken IMUs the estimator must not trust (docs/estimation.md §3.12, §3.16): `frozen` repeats its first
reading (the robot at rest: gyro at its bias, a level robot's specific force); `upside_down` has its y and z
axes flipped while its reported roll/pitch stay the mount's (a wrong frame in the driver); the `accel_*`
faults break the accelerometer only, beside a working gyro: stuck at its first reading, reading zeros, or x
and y clipped at ±ACCEL_CLIP_M_S2."""
ACCEL_CLIP_M_S2 = 0.5      # the 'accel_clipped' fault's full scale on x and y


SENSOR_PARAMETERS = (
    Param('odom.wheel_rate_noise_rad_s', FLOAT, 0.02, "σ of the board's filtered wheel rate, per sample", 'rad/s',
          ge=0, le=10.0),
    Param('odom.radius_error', FLOAT, 0.0, "relative error of robot.yaml's wheel radius against the real wheels' "
          '(odometry calibration: the encoders then mis-measure distance)', ge=-0.2, le=0.2),
    Param('odom.track_error', FLOAT, 0.0, "relative error of robot.yaml's track width against the real one "
          '(odometry calibration: the encoders then mis-measure turns)', ge=-0.2, le=0.2),
    Param('imu.gyro_noise_rad_s', FLOAT, math.radians(0.05), 'σ of the gyro, per sample (data sheet "stability '
          '0.05 °/s")', 'rad/s', ge=0, le=1.0),
    Param('imu.gyro_bias_std_rad_s', FLOAT, math.radians(0.1), 'σ of the turn-on gyro bias, per axis, drawn per seed',
          'rad/s', ge=0, le=1.0),
    Param('imu.gyro_scale_error', FLOAT, 0.0, 'relative scale-factor error of the gyro', ge=-0.2, le=0.2),
    Param('imu.gyro_bias_walk_rad_s_per_sqrt_s', FLOAT, 1e-5, 'gyro bias random walk', 'rad/s/√s', ge=0, le=1.0),
    Param('imu.accel_noise_m_s2', FLOAT, 0.01 * G0, 'σ of the accelerometer, per sample (data sheet "stability '
          '0.01 g")', 'm/s²', ge=0, le=10.0),
    Param('imu.accel_bias_std_m_s2', FLOAT, 0.05, 'σ of the accelerometer bias, per axis, drawn per seed', 'm/s²',
          ge=0, le=10.0),
    Param('imu.mount_roll_rad', FLOAT, math.radians(1.0), 'mounting roll of imu_link against base_link', 'rad',
          ge=-0.5, le=0.5),
    Param('imu.mount_pitch_rad', FLOAT, math.radians(-0.5), 'mounting pitch of imu_link against base_link', 'rad',
          ge=-0.5, le=0.5),
    Param('imu.attitude_noise_rad', FLOAT, math.radians(0.05), 'σ of roll and pitch (data sheet accuracy)', 'rad',
          ge=0, le=1.0),
    Param('imu.yaw_noise_rad', FLOAT, math.radians(1.0), 'σ of the yaw (data sheet accuracy)', 'rad', ge=0, le=1.0),
    Param('imu.yaw_drift_rad_s', FLOAT, 1e-4, 'drift of the yaw', 'rad/s', ge=-1.0, le=1.0),
    Param('imu.quantise', BOOL, True, "quantise the readings to the device's 16-bit words"),
    Param('localization.rate_hz', FLOAT, 10.0, 'rate of the pose fixes (0: none)', 'Hz', ge=0, le=1000.0),
    Param('localization.position_std_m', FLOAT, 0.02, 'σ of a fix position', 'm', ge=0, le=10.0),
    Param('localization.yaw_std_rad', FLOAT, 0.01, 'σ of a fix yaw', 'rad', ge=0, le=3.2),
    Param('localization.latency_s', FLOAT, 0.08, 'a fix is handed out this long after its stamp', 's', ge=0,
          le=10.0),
    Param('localization.outlier_rate', FLOAT, 0.01, 'fraction of fixes that are outliers', ge=0, le=1.0),
    Param('localization.outlier_m', FLOAT, 0.4, 'size of an outlier', 'm', ge=0, le=100.0),
    Param('localization.covariance_scale', FLOAT, 1.0, 'published fix covariance over the true σ² (below 1: a localiser '
          'that under-states its noise)', gt=0, le=1e6),
    Param('localization.stop_s', FLOAT, 0.0, 'no fixes are measured from this sim time on (a localiser that fails); 0: never',
          's', ge=0, le=1e6),
    Param('localization.offset_x_m', FLOAT, 0.0, 'fixes measured from offset_start_s for offset_duration_s are shifted '
          'by this along the world x axis (a localiser that jumps or mis-registers, then comes back)', 'm',
          ge=-100.0, le=100.0),
    Param('localization.offset_y_m', FLOAT, 0.0, 'the same along the world y axis', 'm', ge=-100.0, le=100.0),
    Param('localization.offset_start_s', FLOAT, 0.0, 'sim time the offset starts', 's', ge=0, le=1e6),
    Param('localization.offset_duration_s', FLOAT, 0.0, 'how long the offset lasts (0: no offset)', 's', ge=0, le=1e6),
    Param('localization.freeze_start_s', FLOAT, 0.0, 'from this sim time on the localiser repeats its last fix '
          'before it, with new stamps (a frozen localiser)', 's', ge=0, le=1e6),
    Param('localization.freeze_duration_s', FLOAT, 0.0, 'how long the localiser stays frozen (0: never frozen)', 's',
          ge=0, le=1e6),
)
"""sim_stub's robot sensor model (docs/simulator.md "Robot sensors"), checked by RobotSensorConfig."""


def _field(name: str) -> str:
    """RobotSensorConfig field of a sensor parameter (`localization.rate_hz` -> `fix_rate_hz`)."""
    group, field_name = name.split('.', 1)
    return f'fix_{field_name}' if group == 'localization' else field_name


SENSOR_FIELDS = {p.name: _field(p.name) for p in SENSOR_PARAMETERS}
"""sim_stub parameter name -> RobotSensorConfig field."""
_DEFAULTS = {SENSOR_FIELDS[p.name]: p.default for p in SENSOR_PARAMETERS}


@dataclass(frozen=True)
class RobotSensorConfig:
    """Error model of the robot's sensors; the defaults and limits are SENSOR_PARAMETERS'."""

    wheel_rate_noise_rad_s: float = _DEFAULTS['wheel_rate_noise_rad_s']
    radius_error: float = _DEFAULTS['radius_error']
    track_error: float = _DEFAULTS['track_error']
    gyro_noise_rad_s: float = _DEFAULTS['gyro_noise_rad_s']
    gyro_bias_std_rad_s: float = _DEFAULTS['gyro_bias_std_rad_s']
    gyro_scale_error: float = _DEFAULTS['gyro_scale_error']
    gyro_bias_walk_rad_s_per_sqrt_s: float = _DEFAULTS['gyro_bias_walk_rad_s_per_sqrt_s']
    accel_noise_m_s2: float = _DEFAULTS['accel_noise_m_s2']
    accel_bias_std_m_s2: float = _DEFAULTS['accel_bias_std_m_s2']
    mount_roll_rad: float = _DEFAULTS['mount_roll_rad']
    mount_pitch_rad: float = _DEFAULTS['mount_pitch_rad']
    attitude_noise_rad: float = _DEFAULTS['attitude_noise_rad']
    yaw_noise_rad: float = _DEFAULTS['yaw_noise_rad']
    yaw_drift_rad_s: float = _DEFAULTS['yaw_drift_rad_s']
    quantise: bool = _DEFAULTS['quantise']
    fix_rate_hz: float = _DEFAULTS['fix_rate_hz']
    fix_position_std_m: float = _DEFAULTS['fix_position_std_m']
    fix_yaw_std_rad: float = _DEFAULTS['fix_yaw_std_rad']
    fix_latency_s: float = _DEFAULTS['fix_latency_s']
    fix_outlier_rate: float = _DEFAULTS['fix_outlier_rate']
    fix_outlier_m: float = _DEFAULTS['fix_outlier_m']
    fix_covariance_scale: float = _DEFAULTS['fix_covariance_scale']
    fix_stop_s: float = _DEFAULTS['fix_stop_s']
    fix_offset_x_m: float = _DEFAULTS['fix_offset_x_m']
    fix_offset_y_m: float = _DEFAULTS['fix_offset_y_m']
    fix_offset_start_s: float = _DEFAULTS['fix_offset_start_s']
    fix_offset_duration_s: float = _DEFAULTS['fix_offset_duration_s']
    fix_freeze_start_s: float = _DEFAULTS['fix_freeze_start_s']
    fix_freeze_duration_s: float = _DEFAULTS['fix_freeze_duration_s']

    def __post_init__(self) -> None:
        for param in SENSOR_PARAMETERS:
            name = SENSOR_FIELDS[param.name]
            object.__setattr__(self, name, param.check(getattr(self, name)))

    @classmethod
    def from_values(cls, values: dict) -> RobotSensorConfig:
        """The config from sim_stub's parameter values (named as SENSOR_PARAMETERS)."""
        return cls(**{field_name: values[name] for name, field_name in SENSOR_FIELDS.items()})


class ImuReading(NamedTuple):
    """What imu_driver publishes on `imu/data`, in imu_link: the estimator's sample and the yaw and
    attitude variances the driver reports besides (`estimator_input()` is the estimator's view)."""

    gyro: tuple[float, float, float]
    accel: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    var_gyro: float
    var_accel: float
    var_attitude: float
    var_yaw: float

    def estimator_input(self) -> ImuInput:
        """The sample as state_estimator reads it from imu/data (docs/estimation.md §3.3)."""
        return ImuInput(self.gyro, self.accel, (self.roll_rad, self.pitch_rad), self.var_gyro, self.var_accel)


class FixReading(NamedTuple):
    """A pose fix of base_link, stamped at its measurement time."""

    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    var_position: float
    var_yaw: float

    def estimator_input(self) -> PoseFix:
        """The fix as state_estimator reads it from localization/pose (to be added at `stamp_s`)."""
        vp, vy = self.var_position, self.var_yaw
        return PoseFix(self.x_m, self.y_m, self.yaw_rad, (vp, 0.0, 0.0, 0.0, vp, 0.0, 0.0, 0.0, vy))


def lockstep_fix_hold_s(config: RobotSensorConfig, control_period_s: float) -> float:
    """The estimator's `fix_hold_s` that makes a lockstep run deterministic: a fix is published at the
    first step after its latency and applied one step later, whenever its message arrived."""
    return config.fix_latency_s + control_period_s


def _quantise(value: float, step: float, enabled: bool) -> float:
    return round(value / step) * step if enabled else value


def mount_rotation(roll: float, pitch: float) -> np.ndarray:
    """Ry(pitch)·Rx(roll): imu_link → base_link (the mounting tilt, no yaw)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return ry @ rx


class RobotSensors:
    """Readings of one step from the simulator's state; call `read(sim)` once per step, in order."""

    def __init__(self, robot: RobotParams, config: RobotSensorConfig, seed: int,
                 initial_pose: tuple[float, float, float], imu_fault: str = '') -> None:
        if imu_fault and imu_fault not in IMU_FAULTS:
            raise ValueError(f'IMU fault must be one of {IMU_FAULTS}, got {imu_fault!r}')
        self.robot, self.config, self.imu_fault = robot, config, imu_fault
        self._frozen: ImuReading | None = None
        self._tick_rad = 2 * math.pi / robot.encoder_ticks_per_rev
        # robot.yaml's radius and track (1 + error) × the real ones: the odometry computes with those
        self.odometry = WheelOdometry.from_robot_params(replace(
            robot, wheel_radius_m=robot.wheel_radius_m * (1 + config.radius_error),
            track_width_m=robot.track_width_m * (1 + config.track_error)))
        self.odometry.reset_pose(*initial_pose)
        self._wheel_rng = np.random.default_rng(seed + 2000)
        self._imu_rng = np.random.default_rng(seed + 3000)
        self._fix_rng = np.random.default_rng(seed + 4000)
        c = config
        self.gyro_bias = self._imu_rng.normal(0.0, c.gyro_bias_std_rad_s, 3) if c.gyro_bias_std_rad_s else np.zeros(3)
        self.accel_bias = self._imu_rng.normal(0.0, c.accel_bias_std_m_s2, 3) if c.accel_bias_std_m_s2 else np.zeros(3)
        self._to_imu = mount_rotation(c.mount_roll_rad, c.mount_pitch_rad).T
        self._last_t: float | None = None
        self._fix_index = 0
        self._queued_fixes: list[tuple[float, FixReading]] = []
        self._last_fix: FixReading | None = None

    def read(self, sim) -> tuple[OdometryInput, ImuReading, list[FixReading]]:
        """Odometry and IMU of the simulator's present time, and the fixes that arrive now."""
        t = sim.t
        dt = t - self._last_t if self._last_t is not None else sim.control_period_s
        self._last_t = t
        return self._odometry(sim, dt), self.imu(sim, dt), self._fixes(sim)

    def _odometry(self, sim, dt: float) -> OdometryInput:
        """What hw_bridge publishes on `odom`, as state_estimator reads it: encoder pose, twist from the
        wheel rates and their variances."""
        s, c = sim.state, self.config
        left = math.floor(s.phi_left / self._tick_rad)
        right = math.floor(s.phi_right / self._tick_rad)
        estimate = self.odometry.update(left, right, dt if dt > 0 else sim.control_period_s)
        wheels = sim.wheels()
        sigma = c.wheel_rate_noise_rad_s
        noise = self._wheel_rng.normal(0.0, sigma, 2) if sigma else (0.0, 0.0)
        v, omega = self.odometry.twist_from_wheel_rates(wheels.rate_left_rad_s + noise[0],
                                                        wheels.rate_right_rad_s + noise[1])
        r, track = self.robot.wheel_radius_m, self.robot.track_width_m
        var_v = max((r * sigma) ** 2 / 2, 1e-12)
        var_omega = max(2 * (r * sigma / track) ** 2, 1e-12)
        return OdometryInput(estimate.x_m, estimate.y_m, estimate.yaw_rad, v, omega, var_v, var_omega)

    def imu(self, sim, dt: float) -> ImuReading:
        """The HWT901B's reading of the simulator's present state, its bias walked over dt."""
        c, rng, q = self.config, self._imu_rng, self.config.quantise
        true = sim.imu()     # sim_stub's own noise is off in this sensor model: the true specific force
        if c.gyro_bias_walk_rad_s_per_sqrt_s:
            self.gyro_bias = self.gyro_bias + rng.normal(0.0, c.gyro_bias_walk_rad_s_per_sqrt_s * math.sqrt(dt), 3)
        gyro = self._to_imu @ np.array([0.0, 0.0, true.gyro_z * (1 + c.gyro_scale_error)]) + self.gyro_bias + rng.normal(0.0, c.gyro_noise_rad_s, 3)
        force = self._to_imu @ np.array([true.accel_x, true.accel_y, true.accel_z]) + self.accel_bias \
            + rng.normal(0.0, c.accel_noise_m_s2, 3)
        roll = c.mount_roll_rad + rng.normal(0.0, c.attitude_noise_rad)
        pitch = c.mount_pitch_rad + rng.normal(0.0, c.attitude_noise_rad)
        yaw = sim.state.theta + c.yaw_drift_rad_s * sim.t + rng.normal(0.0, c.yaw_noise_rad)
        gyro_q = tuple(_quantise(float(g), GYRO_RESOLUTION_RAD_S, q) for g in gyro)
        force_q = tuple(_quantise(float(f), ACCEL_RESOLUTION_M_S2, q) for f in force)
        angles = [_quantise(a, ANGLE_RESOLUTION_RAD, q) for a in (roll, pitch, math.remainder(yaw, 2 * math.pi))]
        # published variances: the noise plus the quantisation's step²/12
        var_gyro = c.gyro_noise_rad_s ** 2 + (GYRO_RESOLUTION_RAD_S ** 2 / 12 if q else 0.0)
        var_accel = c.accel_noise_m_s2 ** 2 + (ACCEL_RESOLUTION_M_S2 ** 2 / 12 if q else 0.0)
        reading = ImuReading(gyro_q, force_q, angles[0], angles[1], angles[2], max(var_gyro, 1e-12),
                             max(var_accel, 1e-12), max(c.attitude_noise_rad ** 2, 1e-12), max(c.yaw_noise_rad ** 2, 1e-12))
        if self.imu_fault == 'frozen':
            self._frozen = self._frozen or reading
            return self._frozen
        if self.imu_fault == 'upside_down':
            return reading._replace(gyro=(gyro_q[0], -gyro_q[1], -gyro_q[2]), accel=(force_q[0], -force_q[1], -force_q[2]))
        # a failed accelerometer beside a working gyro (§3.16): stuck at its first reading, reading zeros,
        # or its x and y axes clipped at ±ACCEL_CLIP_M_S2
        if self.imu_fault == 'accel_stuck':
            self._frozen = self._frozen or reading
            return reading._replace(accel=self._frozen.accel)
        if self.imu_fault == 'accel_zero':
            return reading._replace(accel=(0.0, 0.0, 0.0))
        if self.imu_fault == 'accel_clipped':
            return reading._replace(accel=(*(min(max(f, -ACCEL_CLIP_M_S2), ACCEL_CLIP_M_S2) for f in force_q[:2]), force_q[2]))
        return reading

    def _fixes(self, sim) -> list[FixReading]:
        c, t = self.config, sim.t
        measuring = c.fix_rate_hz > 0 and (c.fix_stop_s == 0 or t < c.fix_stop_s)
        if measuring and t >= self._fix_index / c.fix_rate_hz - 1e-9:
            rng = self._fix_rng
            s = sim.state
            dx, dy = rng.normal(0.0, c.fix_position_std_m, 2)
            if rng.random() < c.fix_outlier_rate:
                bearing = rng.uniform(-math.pi, math.pi)
                dx, dy = dx + c.fix_outlier_m * math.cos(bearing), dy + c.fix_outlier_m * math.sin(bearing)
            if c.fix_offset_start_s <= t < c.fix_offset_start_s + c.fix_offset_duration_s:
                dx, dy = dx + c.fix_offset_x_m, dy + c.fix_offset_y_m
            fix = FixReading(t, s.x + dx, s.y + dy, math.remainder(s.theta + rng.normal(0.0, c.fix_yaw_std_rad), 2 * math.pi),
                             max(c.fix_covariance_scale * c.fix_position_std_m ** 2, 1e-12),
                             max(c.fix_covariance_scale * c.fix_yaw_std_rad ** 2, 1e-12))
            frozen = c.fix_freeze_start_s <= t < c.fix_freeze_start_s + c.fix_freeze_duration_s
            if frozen and self._last_fix is not None:
                fix = self._last_fix._replace(stamp_s=t)    # the noise drawn all the same: the streams stay aligned
            else:
                self._last_fix = fix
            self._queued_fixes.append((t + c.fix_latency_s, fix))
            self._fix_index = math.floor(t * c.fix_rate_hz + 1e-6) + 1
        due = [fix for at, fix in self._queued_fixes if at <= t + 1e-9]
        self._queued_fixes = [(at, fix) for at, fix in self._queued_fixes if at > t + 1e-9]
        return due
