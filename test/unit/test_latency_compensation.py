"""The state predicted over the torques in flight (latency_compensation.py, supervisor `command_latency_s`)."""
import collections
import math

import numpy as np

import pytest

from wmr_control.geometry import PoseTwist
from wmr_control.latency_compensation import (MAX_COMMANDS, MAX_PREDICTION_HORIZON_S, CommandHistory, moved_on,
                                              predicted_state)
from wmr_control.model import body_acceleration, load_robot_params, make_body_dynamics
from wmr_control.supervisor import ControlSupervisor, ImuSample, SupervisorConfig
from wmr_control.tracking import ControllerConfig, TrackingController
from wmr_control.trajectories import discretise, interpolate, make_trajectory
from wmr_sim_stub.plant import SensorNoise, Simulator, scenario_by_name

ROBOT = load_robot_params()
DYNAMICS = make_body_dynamics(ROBOT)
MOVING = PoseTwist(1.0, -2.0, 0.7, 0.9, 0.4, -0.006)
CIRCLE = discretise(make_trajectory('circle', duration_s=30.0), 100)


def supervisor(**config) -> ControlSupervisor:
    return ControlSupervisor(TrackingController(ROBOT, ControllerConfig()), SupervisorConfig(**config))


def test_without_commands_the_prediction_is_the_twist_moved_on_as_before_bit_for_bit():
    x, y, yaw, v, omega, eta_dot = MOVING
    dt = 0.0087
    heading = yaw + 0.5 * omega * dt                     # the supervisor's former moved_on, written out
    expected = (x + (v * math.cos(heading) - eta_dot * math.sin(heading)) * dt,
                y + (v * math.sin(heading) + eta_dot * math.cos(heading)) * dt, yaw + omega * dt, v, omega, eta_dot)
    assert tuple(moved_on(MOVING, dt)) == expected
    assert tuple(predicted_state(MOVING, 3.0, 3.0 + dt)) == tuple(moved_on(MOVING, (3.0 + dt) - 3.0))
    assert tuple(predicted_state(MOVING, 3.0, 3.0 + dt, CommandHistory(), DYNAMICS)) == \
        tuple(moved_on(MOVING, (3.0 + dt) - 3.0))


def test_a_supervisor_without_latency_keeps_no_commands_and_steps_as_before():
    """command_latency_s 0 (the default, lockstep and offline): nothing is recorded, so a timer step's
    state is the odometry moved on by its twist alone, and the reference is that of the step's time."""
    off, reference_state = supervisor(), supervisor()
    for sup in (off, reference_state):
        sup.set_trajectory(CIRCLE, 0.0)
    for k in range(50):
        t = 0.5 + 0.005 * k
        stamp = t - 0.008
        odometry = PoseTwist(5 * math.cos(stamp / 6), 5 * math.sin(stamp / 6), stamp / 6 + math.pi / 2, 5 / 6, 1 / 6, 0.0)
        off.set_odometry(stamp, odometry)
        reference_state.set_odometry(t, moved_on(odometry, t - stamp))   # the same state, already moved on
        a, b = off.step(t), reference_state.step(t)
        assert (a.torque_left_nm, a.torque_right_nm) == (b.torque_left_nm, b.torque_right_nm)
        assert a.reference == b.reference
        assert len(off._commands) == 0


def explicit_euler(state, segments):
    """Euler of body_acceleration over [(steps, dt, (left, right))]."""
    x, y, yaw, v, omega, eta_dot = state
    for steps, dt, (left, right) in segments:
        for _ in range(steps):
            v_dot, omega_dot, eta_ddot = body_acceleration(ROBOT, v, omega, eta_dot, right, left)
            heading = yaw + 0.5 * omega * dt
            x, y = x + (v * math.cos(heading) - eta_dot * math.sin(heading)) * dt, \
                y + (v * math.sin(heading) + eta_dot * math.cos(heading)) * dt
            yaw += omega * dt
            v, omega, eta_dot = v + v_dot * dt, omega + omega_dot * dt, eta_dot + eta_ddot * dt
    return x, y, yaw, v, omega, eta_dot


def test_the_prediction_over_known_torques_is_the_euler_integration_of_the_body_dynamics():
    """Each command acts from its own time until the next: from the odometry's stamp (3 ms into the first
    one) to the moment the step's command acts, Euler steps of the nominal ν̇ under each, of at most 2 ms."""
    history = CommandHistory()
    for acts_s, torques in ((0.005, (-2.0, 2.0)), (0.010, (1.5, 0.5)), (0.015, (2.5, 2.5)), (0.020, (-1.0, 0.3))):
        history.record(acts_s, *torques)
    got = predicted_state(MOVING, 0.013, 0.023, history, DYNAMICS)
    want = explicit_euler(MOVING, [(1, 0.002, (1.5, 0.5)), (3, 0.005 / 3, (2.5, 2.5)), (2, 0.0015, (-1.0, 0.3))])
    assert got == pytest.approx(want, rel=1e-12, abs=1e-15)
    kinematic = moved_on(MOVING, 0.010)
    assert abs(got.v - kinematic.v) > 0.01 and abs(got.omega - kinematic.omega) > 1e-4   # the torques matter


def test_before_the_first_known_command_the_twist_is_held():
    history = CommandHistory()
    history.record(0.020, 1.0, 1.0)
    got = predicted_state(MOVING, 0.010, 0.025, history, DYNAMICS)
    want = explicit_euler(moved_on(MOVING, 0.010), [(3, 0.005 / 3, (1.0, 1.0))])
    assert got == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_the_history_is_bounded_in_time_and_count_and_a_clock_stepping_back_restarts_it():
    history = CommandHistory()
    for k in range(1000):
        history.record(0.005 * k, 1.0, -1.0)
    assert len(history) == round(MAX_PREDICTION_HORIZON_S / 0.005) + 1   # the one acting at the horizon's start
    for k in range(3 * MAX_COMMANDS):
        history.record(10.0 + 1e-6 * k, 0.0, 0.0)
    assert len(history) == MAX_COMMANDS
    history.record(1.0, 0.5, 0.5)   # before the newest: what acted before is no longer known
    assert len(history) == 1


def test_zero_torque_is_recorded_and_a_reset_clears_the_history():
    sup = supervisor(command_latency_s=0.01)
    sup.set_trajectory(CIRCLE, 0.0)
    on_circle = PoseTwist(5.0, 0.0, math.pi / 2, 5 / 6, 1 / 6, 0.0)
    for k in range(10):
        sup.set_odometry(0.005 * k, on_circle)
        assert sup.step(0.005 * k).torque_left_nm != 0.0
    assert len(sup._commands) == 10
    sup.estop = True
    assert sup.step(0.05).torque_left_nm == 0.0
    assert list(sup._commands.segments(0.0601, 0.07)) == [(pytest.approx(0.0099), (0.0, 0.0))]   # from 0.06 on
    sup.estop = False
    sup.reset()
    assert len(sup._commands) == 0


def closed_loop(delay_steps: int, estimate_age_steps: int, command_latency_s: float):
    """AFNNDSC robust on the friction circle, ideal sensors, 200 Hz (bench/bench_command_delay.py, shorter):
    the supervisor gets the plant's state estimate_age_steps periods old, stamped with its own time, at
    the step's time, and each command acts delay_steps periods after that state. (torque step-to-step
    RMS [N m], true max position error [m]) over 1.5-3 s."""
    period = 0.005
    sim = Simulator(ROBOT, scenario_by_name('friction'), seed=11, control_period_s=period,
                    initial_pose=(5.0, 0.0, math.pi / 2), sensor_noise=SensorNoise())
    sup = supervisor(command_latency_s=command_latency_s)
    sup.set_trajectory(CIRCLE, 0.5)
    in_flight = collections.deque([(0.0, 0.0)] * (delay_steps - estimate_age_steps))
    measured = collections.deque()
    torques, errors = [], []
    while sim.t < 3.0:
        imu = sim.imu()
        measured.append((sim.t, sim.odometry(), ImuSample(imu.gyro_z, imu.accel_x, imu.accel_y)))
        if len(measured) > estimate_age_steps:
            stamp, odometry, imu_sample = measured.popleft()
            sup.set_odometry(stamp, odometry, received_s=sim.t)
            sup.set_imu(stamp, imu_sample, received_s=sim.t)
        result = sup.step(sim.t)
        in_flight.append((result.torque_left_nm, result.torque_right_nm))
        left, right = in_flight.popleft()
        if sim.t >= 1.5:
            truth, reference = sim.ground_truth(), interpolate(CIRCLE, sim.t - 0.5)
            torques.append(left)
            errors.append(math.hypot(truth.x - reference.x, truth.y - reference.y))
        sim.step(left, right)
    steps = np.diff(torques)
    return float(np.sqrt(np.mean(steps * steps))), max(errors)


@pytest.mark.parametrize('delay_steps, estimate_age_steps', [(3, 0), (4, 2)])
def test_a_delayed_loop_chatters_without_the_prediction_and_not_with_it(delay_steps, estimate_age_steps):
    """15 ms from the state to the command acting (all of it the command's latency), and 20 ms (10 ms of
    the estimate's age, known by its stamp, and 10 ms of latency): without the prediction the torques
    chatter by 0.6-0.7 N m from step to step (the real-time graph's figure, docs/estimation.md §6.1);
    predicted over the torques in flight, by less than 0.001 N m, the true error within 5 mm."""
    latency_s = (delay_steps - estimate_age_steps) * 0.005
    chatter_off, error_off = closed_loop(delay_steps, estimate_age_steps, 0.0)
    chatter_on, error_on = closed_loop(delay_steps, estimate_age_steps, latency_s)
    assert chatter_off > 0.3, chatter_off
    assert chatter_on < 0.05, chatter_on
    assert error_on < 0.005, error_on



@pytest.mark.parametrize('latency_s', [0.0, 0.01])
def test_an_infinite_rate_in_the_odometry_is_zero_torque_with_the_reason_not_a_crash(latency_s):
    """Moving a state of ω = ∞ on takes the cosine of an infinite heading (a ValueError, which took the
    step down before); now the step commands zero torque and says why."""
    sup = supervisor(command_latency_s=latency_s)
    sup.set_trajectory(CIRCLE, 0.0)
    sup.set_odometry(0.0, PoseTwist(5.0, 0.0, math.pi / 2, 0.8, 0.16, 0.0))
    assert sup.step(0.0).reason == ''
    sup.set_odometry(0.001, PoseTwist(5.0, 0.0, math.pi / 2, 0.8, math.inf, 0.0), received_s=0.005)
    result = sup.step(0.005)
    assert (result.torque_left_nm, result.torque_right_nm) == (0.0, 0.0)
    assert 'not finite' in result.reason, result.reason
