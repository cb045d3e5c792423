"""The same closed loop as the lockstep ROS graph, without ROS: simulator core + supervisor + reference.

Step k does what the graph does at t_k: the sensors of t_k (IMU first, odometry last, as sim_stub
publishes them) go to the ControlSupervisor, which samples the dense reference points (as the
controller samples a received `trajectory` message) and returns the torques held over
[t_k, t_k + T]. A lockstep run of the graph therefore reproduces this run to round-off (the only
difference is the yaw's round trip through a quaternion), which the integration tests check.

With `sensors='robot'` the simulator senses like the robot (wmr_sim_stub.sensors) and the state
estimator stands between the sensors and the controller, as `state_estimator` does on the graph
(docs/estimation.md): fixes are handed to it when they arrive, the controller gets its estimate.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from wmr_bringup.metrics import Run
from wmr_control.estimation.config import EstimatorConfig
from wmr_control.estimation.filter import StateEstimator
from wmr_control.geometry import PoseTwist
from wmr_control.model import RobotParams
from wmr_control.supervisor import ControlSupervisor, ImuSample, SupervisorConfig
from wmr_control.tracking import ControllerConfig, TrackingController
from wmr_control.trajectories import DensePoints
from wmr_sim_stub.plant import Scenario, SensorNoise, Simulator
from wmr_sim_stub.sensors import RobotSensorConfig, RobotSensors, lockstep_fix_hold_s

SENSOR_MODELS = ('ideal', 'robot')


@dataclass(frozen=True)
class ImuDelivery:
    """How the IMU's samples reach the estimator when the IMU is not sim_stub's (one sample per step,
    stamped with it, with its attitude): another rate, a lag, no attitude (docs/estimation.md §7.2)."""

    rate_hz: float = 0.0      # samples per second; the steps between get none, as on state_estimator (§3.5); 0: every step
    lag_s: float = 0.0        # each sample is the reading of this long before its step (a driver that stamps on receipt)
    attitude: bool = True     # False: no roll/pitch (imu/data orientation_covariance[0] = -1; levelled at standstill, §3.3)

    def __post_init__(self) -> None:
        if not (self.rate_hz >= 0 and self.lag_s >= 0 and math.isfinite(self.rate_hz + self.lag_s)):
            raise ValueError(f'IMU delivery: rate and lag must be finite and >= 0, got {self.rate_hz}, {self.lag_s}')


class _ImuFeed:
    """The estimator's IMU samples of an ImuDelivery from the sensors' reading of every step."""

    def __init__(self, delivery: ImuDelivery) -> None:
        self.delivery = delivery
        self._readings: deque = deque()
        self._index = 0

    def sample(self, t: float, reading):
        d = self.delivery
        self._readings.append((t, reading))
        ready = t - d.lag_s + 1e-9
        while len(self._readings) > 1 and self._readings[1][0] <= ready:
            self._readings.popleft()
        stamp, reading = self._readings[0]
        if stamp > ready or (d.rate_hz and t < self._index / d.rate_hz - 1e-9):
            return None
        if d.rate_hz:
            self._index = math.floor(t * d.rate_hz + 1e-6) + 1
        sample = reading.estimator_input()
        return sample if d.attitude else sample._replace(roll_pitch=None)


TRACE_FIELDS = ('t', 'x', 'y', 'yaw', 'v', 'omega', 'lateral_speed',
                'est_x', 'est_y', 'est_yaw', 'est_v', 'est_omega', 'est_lateral_speed',
                'var_x', 'var_y', 'var_yaw', 'var_lateral_speed')


def simulate_closed_loop(robot: RobotParams, controller: ControllerConfig, points: DensePoints, scenario: Scenario,
                         duration_s: float, seed: int = 0, control_period_s: float = 0.005,
                         initial_pose: tuple[float, float, float] | None = None,
                         supervisor: SupervisorConfig | None = None,
                         sensor_noise: SensorNoise | None = None, sensors: str = 'ideal',
                         robot_sensors: RobotSensorConfig | None = None,
                         estimator: EstimatorConfig | None = None, start_delay_s: float = 0.0,
                         trace: list | None = None, timings: dict | None = None,
                         estimator_imu: bool = True, imu_fault: str = '', imu_delivery: ImuDelivery | None = None,
                         counters: list | None = None) -> Run:
    """Run the loop for duration_s of sim time after the reference starts (at start_delay_s, the robot at
    rest before: the estimator's standstill calibration). Times in the Run count from the reference's
    start. `trace` (robot sensors) receives one TRACE_FIELDS row per step; `timings` gets the wall times
    [s] of each 'estimator' and 'controller' step (lists under those keys). `estimator_imu` False: the
    estimator gets the wheels only (state_estimator with use_imu false); `imu_fault` one of
    wmr_sim_stub.sensors.IMU_FAULTS: a broken IMU (docs/estimation.md §3.12); `imu_delivery`: an IMU at
    another rate, lagging or without attitude. `counters` (robot sensors) receives (t, the filter's
    Counters as a dict) once per second of sim time from the reference's start, and at the end."""
    if sensors not in SENSOR_MODELS:
        raise ValueError(f'sensors must be one of {SENSOR_MODELS}, got {sensors!r}')
    sim = Simulator(robot, scenario, seed=seed, control_period_s=control_period_s, initial_pose=initial_pose,
                    sensor_noise=sensor_noise or SensorNoise())
    guard = ControlSupervisor(TrackingController(robot, controller), supervisor or SupervisorConfig())
    guard.set_trajectory(points, start_delay_s)
    robot_model = None
    if sensors == 'robot':
        pose = sim.ground_truth()
        sensor_config = robot_sensors or RobotSensorConfig()
        robot_model = RobotSensors(robot, sensor_config, seed, (pose.x, pose.y, pose.yaw), imu_fault)
        filter_ = StateEstimator(robot, estimator or EstimatorConfig(
            fix_hold_s=lockstep_fix_hold_s(sensor_config, control_period_s)))
        feed = _ImuFeed(imu_delivery or ImuDelivery())
    steps = round((duration_s + start_delay_s) / control_period_s)
    first = round(start_delay_s / control_period_s)
    rows = []
    for k in range(steps + 1):
        t = sim.t
        truth = sim.ground_truth()
        if robot_model is None:
            imu, odometry = sim.imu(), sim.odometry()
            guard.set_imu(t, ImuSample(imu.gyro_z, imu.accel_x, imu.accel_y))
            guard.set_odometry(t, odometry)
        else:
            odom, imu, fixes = robot_model.read(sim)
            for fix in fixes:
                filter_.add_fix(fix.stamp_s, fix.estimator_input())
            started = time.perf_counter()
            estimate = filter_.step(t, odom, feed.sample(t, imu) if estimator_imu else None)
            if timings is not None:
                timings.setdefault('estimator', []).append(time.perf_counter() - started)
            if isinstance(estimate, str):
                raise RuntimeError(f'estimator refused a simulated sample at t = {t}: {estimate}')
            guard.set_odometry(t, PoseTwist(estimate.x_m, estimate.y_m, estimate.yaw_rad, estimate.v_m_s,
                                            estimate.omega_rad_s, estimate.lateral_speed_m_s))
            if trace is not None and k >= first:
                P, T = estimate.pose_covariance, estimate.twist_covariance
                trace.append((t - start_delay_s, *truth, estimate.x_m, estimate.y_m, estimate.yaw_rad,
                              estimate.v_m_s, estimate.omega_rad_s, estimate.lateral_speed_m_s,
                              P[0, 0], P[1, 1], P[2, 2], T[1, 1]))
            if counters is not None and k >= first and ((k - first) % round(1 / control_period_s) == 0 or k == steps):
                counters.append((t - start_delay_s, dict(vars(filter_.counters))))
        started = time.perf_counter()
        result = guard.step(t)
        if timings is not None:
            timings.setdefault('controller', []).append(time.perf_counter() - started)
        reference = result.reference
        if k >= first:
            rows.append((t - start_delay_s, truth.x, truth.y, truth.yaw, truth.v, truth.lateral_speed,
                         *((reference.x, reference.y, reference.yaw) if reference else (np.nan,) * 3),
                         result.torque_left_nm, result.torque_right_nm))
        sim.step(result.torque_left_nm, result.torque_right_nm)
    return Run(*np.array(rows, dtype=float).T)
