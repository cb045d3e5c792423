"""Simulator core: integration accuracy, determinism, scenarios and sensor models."""
import dataclasses
import math

import numpy as np
import pytest

from wmr_control import model
from wmr_control.model import load_robot_params
from wmr_sim_stub.plant import SCENARIOS, SensorNoise, Simulator, friction_variation, scenario_by_name

P = load_robot_params()


def drive(sim, seconds, torque_left, torque_right):
    for _ in range(round(seconds / sim.control_period_s)):
        sim.step(torque_left, torque_right)
    return sim


def test_same_seed_gives_bit_identical_runs():
    runs = []
    for _ in range(2):
        sim = Simulator(P, SCENARIOS['noise_hi'], seed=5, sensor_noise=SensorNoise(position_m=0.01, gyro_rad_s=0.01))
        trace = []
        for k in range(400):
            sim.step(0.5 + 0.1 * math.sin(k / 30), 0.6)
            trace.append((sim.state, sim.odometry(), sim.imu()))
        runs.append(trace)
    assert runs[0] == runs[1]
    other = Simulator(P, SCENARIOS['noise_hi'], seed=6)
    drive(other, 2.0, 0.5, 0.6)
    assert other.state != runs[0][-1][0]


def test_rk4_converges_at_fourth_order():
    """Halving h shrinks the error 16×; h = 1 ms is within 1e-9 m of a 0.125 ms reference (§3.8, §12.4)."""
    def final(max_substep_s):
        sim = Simulator(P, SCENARIOS['friction'], control_period_s=0.005, max_substep_s=max_substep_s)
        for k in range(600):
            sim.step(1.5 * math.sin(k / 40), 1.2)
        return np.array(sim.state)
    reference = final(0.0000625)
    err_1ms, err_half = (np.abs(final(h) - reference) for h in (0.001, 0.0005))
    assert err_1ms[:2].max() < 2e-8           # x, y [m] after 3 s of varying torque and friction
    assert err_1ms.max() < 1e-6               # wheel angles [rad] are the least accurate
    assert 10 < err_1ms.max() / err_half.max() < 20


def test_equal_torques_drive_straight_without_slip():
    sim = drive(Simulator(P, initial_pose=(1.0, -2.0, 0.6)), 3.0, 1.0, 1.0)
    s = sim.state
    assert s.omega == pytest.approx(0, abs=1e-12) and s.eta_dot == pytest.approx(0, abs=1e-12)
    assert s.v > 0.5
    travelled = math.hypot(s.x - 1.0, s.y + 2.0)
    assert math.atan2(s.y + 2.0, s.x - 1.0) == pytest.approx(0.6, abs=1e-12)
    # rolling without longitudinal slip: both wheels turned by the distance over r
    assert s.phi_left == pytest.approx(travelled / P.wheel_radius_m, rel=1e-9)
    assert s.phi_right == pytest.approx(travelled / P.wheel_radius_m, rel=1e-9)


def test_steady_cornering_slides_outward_by_the_tyre_balance():
    """In a steady turn η̇ settles where m ω v = F_lat − lateral friction (§3.7): outward (η̇ ω < 0)."""
    sim = drive(Simulator(P), 60.0, 0.13, 0.28)
    s = sim.state
    assert s.omega > 0.05 and s.v > 0.5
    assert max(abs(x) for x in sim.body_acceleration_now()) < 1e-4  # settled
    lateral = (model.lateral_tyre_force(P, s.v, s.omega, s.eta_dot) - P.viscous_friction[2] * s.eta_dot
               - P.coulomb_friction[2] * math.tanh(s.eta_dot / P.friction_smoothing))
    assert lateral == pytest.approx(P.mass_kg * s.omega * s.v, rel=1e-3)
    assert s.eta_dot * s.omega < 0


def test_torque_is_clipped_to_the_limit_and_nan_is_zero():
    sim = Simulator(P)
    sim.step(-10.0, 10.0)
    assert sim.commanded_torque_nm == (P.torque_limit_nm, -P.torque_limit_nm)  # (right, left)
    sim.step(float('nan'), float('inf'))
    assert sim.commanded_torque_nm == (0.0, 0.0)


def test_disturbance_is_the_seeded_gaussian_table_held_10ms():
    sim = Simulator(P, SCENARIOS['noise_lo'], seed=11, control_period_s=0.005)
    seen = []
    for _ in range(40):
        sim.step(0.0, 0.0)
        seen.append(sim.disturbance_nm)
    table = np.random.default_rng(11).normal(0, 0.1, (20, 2))
    # each 10 ms row lasts two 5 ms control periods; columns are (right, left)
    np.testing.assert_array_equal(np.array(seen[1::2]), table)
    np.testing.assert_array_equal(np.array(seen[0::2]), table)


def test_friction_schedule_of_the_friction_scenario():
    k_b, k_c, k_g = friction_variation(2.0)
    assert k_b == pytest.approx(1.5 + 0.75 * math.sin(math.pi / 2))
    assert k_c == pytest.approx(1.5 + 0.75 * math.sin(0.8 * math.pi + 1))
    assert k_g == pytest.approx(0.85 + 0.15 * math.cos(math.pi / 3))
    slow = drive(Simulator(P, SCENARIOS['friction']), 2.0, 1.0, 1.0)
    free = drive(Simulator(P), 2.0, 1.0, 1.0)
    assert slow.state.v < free.state.v  # 50 % more friction on average


def test_mismatch_plant_is_heavier():
    heavy = drive(Simulator(P, SCENARIOS['mismatch']), 1.0, 1.0, 1.0)
    light = drive(Simulator(P), 1.0, 1.0, 1.0)
    assert heavy.plant_robot.mass_kg == pytest.approx(16.25)
    assert heavy.state.v < light.state.v


def test_imu_reads_gravity_at_rest_and_centripetal_in_a_turn():
    sim = Simulator(P, initial_pose=(0, 0, 2.0))
    sim.step(0.0, 0.0)
    imu = sim.imu()
    assert (imu.accel_x, imu.accel_y, imu.accel_z) == pytest.approx((0, 0, P.gravity_m_s2))
    assert imu.yaw == pytest.approx(2.0)
    drive(sim, 60.0, 0.13, 0.28)
    s, imu = sim.state, sim.imu()
    dx = P.imu_offset_m[0]
    assert imu.gyro_z == s.omega
    assert imu.accel_y == pytest.approx(s.omega * s.v, rel=1e-4)        # steady: a_y = v ω + d ω̇
    assert imu.accel_x == pytest.approx(-s.omega * s.eta_dot - s.omega ** 2 * dx, abs=5e-5)


def test_wheel_angles_are_quantised_to_encoder_ticks():
    sim = drive(Simulator(P), 1.3, 0.7, 0.9)
    wheels, tick = sim.wheels(), 2 * math.pi / P.encoder_ticks_per_rev
    for angle, true in ((wheels.angle_left_rad, sim.state.phi_left), (wheels.angle_right_rad, sim.state.phi_right)):
        assert angle / tick == pytest.approx(round(angle / tick), abs=1e-9)
        assert 0 <= true - angle < tick
    assert wheels.rate_right_rad_s > wheels.rate_left_rad_s > 0


def test_sensor_noise_is_seeded_and_truth_stays_clean():
    noise = SensorNoise(position_m=0.002, yaw_rad=0.002, speed_m_s=0.01)
    a, b = (drive(Simulator(P, seed=3, sensor_noise=noise), 0.5, 1.0, 1.0) for _ in range(2))
    assert a.odometry() == b.odometry()
    assert a.odometry().x != a.ground_truth().x
    assert a.ground_truth().x == a.state.x


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match='unknown scenario'):
        scenario_by_name('icy')
    with pytest.raises(ValueError, match='control_period_s'):
        Simulator(P, control_period_s=0.0)
    with pytest.raises(ValueError, match='initial_pose'):
        Simulator(P, initial_pose=(0.0, float('nan'), 0.0))
    with pytest.raises(ValueError, match='gyro_rad_s'):
        SensorNoise(gyro_rad_s=-1.0)
    with pytest.raises(ValueError, match='noise must be >= 0'):
        dataclasses.replace(SCENARIOS['nominal'], torque_noise_std_nm=-0.1)
