"""The same closed loop as the lockstep ROS graph, without ROS: simulator core + supervisor + reference.

Step k does what the graph does at t_k: the sensors of t_k (IMU first, odometry last, as sim_stub
publishes them) go to the ControlSupervisor, which samples the dense reference points (as the
controller samples a received `trajectory` message) and returns the torques held over
[t_k, t_k + T]. A lockstep run of the graph therefore reproduces this run to round-off (the only
difference is the yaw's round trip through a quaternion), which the integration tests check.
"""
from __future__ import annotations

import numpy as np

from wmr_bringup.metrics import Run
from wmr_control.model import RobotParams
from wmr_control.supervisor import ControlSupervisor, ImuSample, SupervisorConfig
from wmr_control.tracking import ControllerConfig, TrackingController
from wmr_control.trajectories import DensePoints
from wmr_sim_stub.plant import Scenario, SensorNoise, Simulator


def simulate_closed_loop(robot: RobotParams, controller: ControllerConfig, points: DensePoints, scenario: Scenario,
                         duration_s: float, seed: int = 0, control_period_s: float = 0.005,
                         initial_pose: tuple[float, float, float] | None = None,
                         supervisor: SupervisorConfig | None = None,
                         sensor_noise: SensorNoise | None = None) -> Run:
    """Run the loop for duration_s of sim time; the reference starts at t = 0."""
    sim = Simulator(robot, scenario, seed=seed, control_period_s=control_period_s, initial_pose=initial_pose,
                    sensor_noise=sensor_noise or SensorNoise())
    guard = ControlSupervisor(TrackingController(robot, controller), supervisor or SupervisorConfig())
    guard.set_trajectory(points, 0.0)
    steps = round(duration_s / control_period_s)
    rows = []
    for _ in range(steps + 1):
        t = sim.t
        imu, odometry, truth = sim.imu(), sim.odometry(), sim.ground_truth()
        guard.set_imu(t, ImuSample(imu.gyro_z, imu.accel_x, imu.accel_y))
        guard.set_odometry(t, odometry)
        result = guard.step(t)
        reference = result.reference
        rows.append((t, truth.x, truth.y, truth.yaw, truth.v, truth.lateral_speed,
                     *((reference.x, reference.y, reference.yaw) if reference else (np.nan,) * 3),
                     result.torque_left_nm, result.torque_right_nm))
        sim.step(result.torque_left_nm, result.torque_right_nm)
    return Run(*np.array(rows, dtype=float).T)
