"""The loop's latency against its torque chatter: AFNNDSC (robust gains, 200 Hz) on the friction circle,
ideal sensors, each command applied `delay` control periods after the state it was computed from.

The real-time mock-hardware graph chatters by 0.6-0.7 N m step to step (offline 0.03-0.05,
docs/estimation.md §6.1, §8), its estimate reaching the timer-stepped controller 7-12 ms old. This
prints the step-to-step RMS of the left torque and the true max position error over 15-30 s per delay
and scenario, without and with the state handed to the controller predicted over the torques still in
flight, to the moment its command acts (a Smith predictor): by the plant itself (a perfect model, the
upper bound) and by the robot model's nominal body dynamics (docs/model.md §3.5, no disturbance, the
nominal mass): the controller's own predictor, `command_latency_s` set to the delay
(wmr_control/latency_compensation.py, docs/controllers.md §16).

    .venv/bin/python bench/bench_command_delay.py [--delays 0 1 2 3 4 6] [--scenarios friction mismatch]
"""
from __future__ import annotations

import argparse
import collections
import copy
import math

import numpy as np

from wmr_control.model import load_robot_params
from wmr_control.supervisor import ControlSupervisor, ImuSample, SupervisorConfig
from wmr_control.tracking import ControllerConfig, TrackingController
from wmr_control.trajectories import discretise, interpolate, make_trajectory
from wmr_sim_stub.plant import SensorNoise, Simulator, scenario_by_name

PERIOD_S = 0.005
START_S, WINDOW_S, END_S = 1.0, 16.0, 31.0   # rest, then the reference; scored over its 15-30 s


def run(delay_steps: int, prediction: str, scenario: str) -> tuple[float, float]:
    """(torque step-to-step RMS [N m], true max position error [m]) over the window; prediction one of
    'none', 'plant', 'nominal'."""
    robot = load_robot_params()
    sim = Simulator(robot, scenario_by_name(scenario), seed=11, control_period_s=PERIOD_S,
                    initial_pose=(5.0, 0.0, math.pi / 2), sensor_noise=SensorNoise())
    latency_s = delay_steps * PERIOD_S if prediction == 'nominal' else 0.0
    guard = ControlSupervisor(TrackingController(robot, ControllerConfig()), SupervisorConfig(command_latency_s=latency_s))
    points = discretise(make_trajectory('circle', duration_s=END_S - START_S), 100)
    guard.set_trajectory(points, START_S)
    in_flight = collections.deque([(0.0, 0.0)] * delay_steps)
    torques, errors = [], []
    for _ in range(round(END_S / PERIOD_S)):
        acts_s = sim.t + delay_steps * PERIOD_S     # when this step's command will act
        if prediction == 'plant':                   # the state then: the plant over the torques in flight
            seen = copy.deepcopy(sim)
            for torque in in_flight:
                seen.step(*torque)
            state, gyro_z = seen.odometry(), seen.imu().gyro_z
        else:                                       # 'nominal': the supervisor predicts it (command_latency_s)
            state, gyro_z, acts_s = sim.odometry(), sim.imu().gyro_z, sim.t
        imu = sim.imu()
        guard.set_imu(acts_s, ImuSample(gyro_z, imu.accel_x, imu.accel_y))
        guard.set_odometry(acts_s, state)
        result = guard.step(acts_s)
        in_flight.append((result.torque_left_nm, result.torque_right_nm))
        left, right = in_flight.popleft()
        if sim.t >= WINDOW_S:
            truth, reference = sim.ground_truth(), interpolate(points, sim.t - START_S)
            torques.append(left)
            errors.append(math.hypot(truth.x - reference.x, truth.y - reference.y))
        sim.step(left, right)
    steps = np.diff(torques)
    return float(np.sqrt(np.mean(steps * steps))), max(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--delays', type=int, nargs='+', default=[0, 1, 2, 3, 4, 6], help='in control periods')
    parser.add_argument('--scenarios', nargs='+', default=['friction', 'mismatch'])
    args = parser.parse_args()
    print('AFNNDSC robust, 200 Hz, circle seed 11, ideal sensors, 15-30 s: torque step-to-step RMS [N m] / '
          'true max position error [mm]')
    print('scenario   delay   no prediction     predicted: plant   nominal model')
    for scenario in args.scenarios:
        for delay in args.delays:
            cells = [run(delay, prediction, scenario) for prediction in ('none', 'plant', 'nominal')]
            print(f'{scenario:9s} {delay * PERIOD_S * 1000:4.0f} ms  '
                  + '   '.join(f'{rms:.3f} / {1000 * error:5.1f}' for rms, error in cells), flush=True)


if __name__ == '__main__':
    main()
