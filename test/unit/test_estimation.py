"""The state estimator's core (wmr_control/estimation/, docs/estimation.md)."""
import math

import numpy as np
import pytest

from wmr_bringup.metrics import compute_metrics
from wmr_bringup.offline import TRACE_FIELDS, ImuDelivery, simulate_closed_loop
from wmr_control.estimation.config import EstimatorConfig
from wmr_control.estimation.filter import ACCEL_GATE_CHI2, REPLAY_BURST_S, StateEstimator
from wmr_control.estimation.inputs import ImuInput, OdometryInput, PoseFix
from wmr_control.estimation.lateral_model import LateralModel
from wmr_control.estimation.state import BAY, BG, DTH, DX, DY, K, LAM, N_STATES, RHO, V, W, XI
from wmr_control.geometry import wrap_angle
from wmr_control.model import load_robot_params
from wmr_control.tracking import ControllerConfig
from wmr_control.trajectories import discretise, make_trajectory
from wmr_sim_stub.plant import Simulator, scenario_by_name
from wmr_sim_stub.sensors import RobotSensorConfig, RobotSensors, mount_rotation

ROBOT = load_robot_params()
PERIOD = 0.005


def drive(steps, seed=0, sensors=None, scenario='nominal', fixes_late_by=0, config=None, torque=None):
    """The open-loop plant sensed like the robot, fed to a fresh estimator: 1 s at rest, then a turn.
    Returns the estimator, the sensor model and (truth, estimate) per step."""
    sim = Simulator(ROBOT, scenario_by_name(scenario), seed=seed, control_period_s=PERIOD)
    model = RobotSensors(ROBOT, sensors or RobotSensorConfig(), seed, (0.0, 0.0, 0.0))
    est = StateEstimator(ROBOT, config or EstimatorConfig())
    late, rows = [], []
    for k in range(steps):
        odom, imu, fixes = model.read(sim)
        late.extend((k + fixes_late_by, f) for f in fixes)
        for fix in [f for due, f in late if due <= k]:
            est.add_fix(fix.stamp_s, fix.estimator_input())
        late = [(due, f) for due, f in late if due > k]
        estimate = est.step(sim.t, odom, imu.estimator_input())
        rows.append((sim.ground_truth(), estimate))
        tau = torque(sim.t) if torque else ((0.0, 0.0) if sim.t < 1.0 else (0.3 + 0.05 * math.sin(sim.t), 0.45))
        sim.step(*tau)
    for _, fix in late:    # what is still on its way arrives now
        est.add_fix(fix.stamp_s, fix.estimator_input())
    return est, model, rows


def test_lateral_force_partials_match_finite_differences():
    lat = LateralModel(ROBOT)
    for v, w, e in ((1.0, 0.2, -0.007), (0.02, 0.5, 0.01), (-0.8, -1.0, 0.05)):
        _, dv, dw, de = lat.force(v, w, e)
        h = 1e-7
        numeric = [(lat.force(v + h, w, e)[0] - lat.force(v - h, w, e)[0]) / (2 * h),
                   (lat.force(v, w + h, e)[0] - lat.force(v, w - h, e)[0]) / (2 * h),
                   (lat.force(v, w, e + h)[0] - lat.force(v, w, e - h)[0]) / (2 * h)]
        assert np.allclose([dv, dw, de], numeric, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize('accel_x', [None, 0.3])
def test_transition_jacobian_matches_finite_differences(accel_x):
    est = StateEstimator(ROBOT)
    x = np.array([0.01, -0.02, 0.003, 1.05, 0.21, -0.007 + 0.05 * 0.21, 0.001, 0.02, -0.03, 0.9, 1.02, 0.97])
    pose0, pose1 = (1.0, 2.0, 0.5), (1.0 + 0.005 * math.cos(0.5005), 2.0 + 0.005 * math.sin(0.5005), 0.501)
    _, F = est.transition(x, PERIOD, pose0, pose1, accel_x, jacobian=True)
    numeric = np.empty_like(F)
    for j in range(N_STATES):
        step = np.zeros(N_STATES)
        step[j] = 1e-6
        numeric[:, j] = (est.transition(x + step, PERIOD, pose0, pose1, accel_x)
                         - est.transition(x - step, PERIOD, pose0, pose1, accel_x)) / 2e-6
    # exact but for the ξ row's exponential-Euler factor, which the Jacobian holds (docs/estimation.md §3.1)
    assert np.allclose(np.delete(F, XI, 0), np.delete(numeric, XI, 0), atol=1e-8)
    assert np.allclose(F[XI], numeric[XI], atol=1e-4)


def test_accelerometer_model_gradient_matches_finite_differences():
    est = StateEstimator(ROBOT)
    x = np.array([0.0, 0.0, 0.0, 1.05, 0.21, -0.007 + 0.05 * 0.21, 0.0, 0.0, -0.03, 0.9, 1.02, 0.97])
    _, H = est.accel_y_model(x, 0.4)
    numeric = [(est.accel_y_model(x + d, 0.4)[0] - est.accel_y_model(x - d, 0.4)[0]) / 2e-7
               for d in np.eye(N_STATES) * 1e-7]
    assert np.allclose(H, numeric, rtol=1e-6, atol=1e-7)
    assert H[BAY] == 1.0 and H[K] != 0.0 and H[XI] < 0


def test_a_late_fix_replayed_at_its_stamp_equals_in_order_processing():
    on_time, _, _ = drive(700)
    late, _, _ = drive(700, fixes_late_by=16)
    assert on_time.counters.fixes_accepted == late.counters.fixes_accepted >= 5
    assert np.array_equal(on_time.state, late.state) and np.array_equal(on_time.covariance, late.covariance)


def test_a_fix_between_two_steps_is_applied_at_its_own_stamp():
    est, _, rows = drive(400, sensors=RobotSensorConfig(fix_rate_hz=0.0))
    truth, estimate = rows[-1]
    before = est.state.copy()
    t_fix = estimate.t_s - 0.0125                      # between two steps
    cov = (1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4)
    assert est.add_fix(t_fix, PoseFix(truth.x + 0.01, truth.y, truth.yaw, cov)) == ''
    assert est.counters.fixes_accepted == 1 and not np.array_equal(before, est.state)
    assert any(r.kind == 1 and r.t == t_fix for r in est._history)


def test_an_outlier_fix_is_gated_and_counted():
    est, _, rows = drive(400, sensors=RobotSensorConfig(fix_rate_hz=0.0))
    truth, estimate = rows[-1]
    before = est.state.copy()
    cov = (4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-4)
    est.add_fix(estimate.t_s, PoseFix(truth.x + 0.4, truth.y, truth.yaw, cov))
    assert est.counters.fixes_gated == 1 and est.counters.fixes_accepted == 0
    assert np.array_equal(before, est.state)


def test_simulated_outliers_are_refused_and_the_estimate_stays_good():
    est, _, rows = drive(2400, sensors=RobotSensorConfig(fix_outlier_rate=0.2))
    assert est.counters.fixes_gated >= 12
    assert est.counters.fixes_accepted >= 80
    errors = [math.hypot(e.x_m - g.x, e.y_m - g.y) for g, e in rows[-600:]]
    assert max(errors) < 0.015


@pytest.mark.parametrize('with_attitude', [True, False])
def test_standstill_calibration_recovers_the_gyro_bias_and_the_tilt(with_attitude):
    sensors = RobotSensorConfig(mount_roll_rad=0.03, mount_pitch_rad=-0.02, gyro_bias_std_rad_s=0.01,
                                gyro_bias_walk_rad_s_per_sqrt_s=0.0, accel_bias_std_m_s2=0.0, fix_rate_hz=0.0)
    sim = Simulator(ROBOT, scenario_by_name('nominal'), control_period_s=PERIOD)
    model = RobotSensors(ROBOT, sensors, 3, (0.0, 0.0, 0.0))
    est = StateEstimator(ROBOT)
    for _ in range(400):   # 2 s at rest
        odom, imu, _ = model.read(sim)
        sample = imu.estimator_input()
        if not with_attitude:
            sample = sample._replace(roll_pitch=None)
        est.step(sim.t, odom, sample)
        sim.step(0.0, 0.0)
    assert est.calibration == 'calibrating'
    tol = 2e-3 if with_attitude else 5e-3     # the mean of 400 samples of 0.05° attitude or 0.01 g accelerometer noise
    assert est.tilt == pytest.approx((0.03, -0.02), abs=tol)
    true_bias_z = (mount_rotation(0.03, -0.02) @ model.gyro_bias)[2]
    sigma = math.sqrt(est.covariance[6, 6])
    assert abs(est.state[6] - true_bias_z) < max(4 * sigma, 2e-4)
    assert sigma < 2e-4


def test_bad_input_is_refused_with_the_reason_and_never_gives_nan():
    est = StateEstimator(ROBOT)
    good = OdometryInput(0.0, 0.0, 0.0, 0.0, 0.0, 1e-6, 1e-6)
    imu = ImuInput((0.0, 0.0, 0.0), (0.0, 0.0, 9.81), (0.0, 0.0), 1e-6, 1e-3)
    assert 'non-finite' in est.step(2.0, good._replace(v_m_s=math.nan), imu)
    assert 'covariance' in est.step(2.0, good._replace(var_v=0.0), imu)
    assert est.counters.refused_odometry == 2
    estimate = est.step(2.0, good, imu._replace(accel=(math.inf, 0.0, 9.81)))
    assert est.counters.refused_imu == 1 and math.isfinite(estimate.x_m)
    assert 'positive definite' in est.add_fix(0.0, PoseFix(0.0, 0.0, 0.0, (1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0)))
    assert 'non-finite' in est.add_fix(0.0, PoseFix(math.nan, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)))
    assert est.step(2.0, good, imu) is estimate              # the same stamp again: the same answer
    est.step(2.005, good, imu)
    assert 'older' in est.step(2.004, good, imu)             # out of order within the history: refused
    assert est.counters.resets == 0
    est.step(2.005 + 0.6, good, None)                        # silence longer than max_dt_s: a fresh start
    assert est.counters.resets == 1
    est.step(0.1, good, None)                                # the clock jumped back: a new run
    assert est.counters.resets == 2 and len(est._history) == 1


def test_configuration_values_of_any_type_are_refused_with_the_reason():
    for bad in ('fast', None, math.nan, -1.0, True, [1.0]):
        with pytest.raises(ValueError, match='accel_noise_m_s2'):
            EstimatorConfig(accel_noise_m_s2=bad)
    with pytest.raises(ValueError, match='initial_pose_std'):
        EstimatorConfig(initial_pose_std=(1.0, 1.0))


@pytest.mark.parametrize('scales', ['off', 'auto', 'on'])
def test_estimates_are_consistent_over_20_seeds(scales):
    """The closed loop on the friction circle with 10 Hz fixes (started on the circle, 1 s at rest first):
    the average NEES of (x, y, θ) over 20 seeds lies within the two-sided 95 % bounds of χ²(3·20)/20;
    also with the odometry scales estimated from the start or released by their score test (§3.15)."""
    robot, reference = ROBOT, discretise(make_trajectory('circle', duration_s=6.0), 100)
    config = EstimatorConfig(odometry_scales=scales)
    per_seed = []
    for seed in range(20):
        trace = []
        simulate_closed_loop(robot, ControllerConfig(), reference, scenario_by_name('friction'), 6.0, seed=seed,
                             initial_pose=(5.0, 0.0, math.pi / 2), sensors='robot', start_delay_s=1.0, trace=trace,
                             estimator=config)
        rows = np.array(trace)[600::20]                 # from 3 s after the start (past P0), every 0.1 s
        c = {name: i for i, name in enumerate(TRACE_FIELDS)}
        d_yaw = np.remainder(rows[:, c['est_yaw']] - rows[:, c['yaw']] + np.pi, 2 * np.pi) - np.pi
        nees = ((rows[:, c['est_x']] - rows[:, c['x']]) ** 2 / rows[:, c['var_x']]
                + (rows[:, c['est_y']] - rows[:, c['y']]) ** 2 / rows[:, c['var_y']] + d_yaw ** 2 / rows[:, c['var_yaw']])
        per_seed.append(float(np.mean(nees)))
    low, high = 40.482 / 20, 83.298 / 20      # χ²(60) quantiles 0.025 and 0.975, over 20
    print(f"average NEES over 20 seeds {np.mean(per_seed):.2f} (bounds {low:.2f}-{high:.2f})")
    assert low < np.mean(per_seed) < high, (np.mean(per_seed), low, high)


def _reference_step(est, x, P, dt, pose0, pose1, accel, wheel, gyro, at_rest, omega_dot):
    """The filter step written the textbook way (docs/estimation.md §3.1-§3.2): dense F and H, one scalar
    update per measurement in sequence, the Joseph form with the consider state's gain zeroed for the
    accelerometer. Returns x, P and the (innovation, variance) of each named scalar update."""
    cfg, m = est.config, est._model_var
    x_prior = x
    x, F = est.transition(x, dt, pose0, pose1, None if accel is None else accel[0], jacobian=True)
    q = np.array([cfg.drift_position_m2_per_s, cfg.drift_position_m2_per_s, cfg.drift_yaw_rad2_per_s,
                  cfg.speed_accel_m2_s3, cfg.yaw_accel_rad2_s3, cfg.lateral_accel_m2_s3, cfg.gyro_bias_rad2_s3,
                  cfg.accel_bias_m2_s5, cfg.accel_bias_m2_s5, cfg.force_scale_per_s, cfg.distance_scale_per_s,
                  cfg.turn_scale_per_s]) * dt
    if accel is not None:
        q[V] = cfg.speed_with_imu_m2_s3 * dt + accel[2] * dt ** 2   # the sample's own variance
    Q = np.diag(q)
    # the slip drift (§3.10): (u η̇)² · slip_drift_s along the body's lateral axis at the mid-step heading
    eta_dot = x_prior[XI] - est.lateral.a * x_prior[W]
    heading = pose0[2] + 0.5 * wrap_angle(pose1[2] - pose0[2]) + x_prior[DTH]
    lateral_axis = np.zeros(N_STATES)
    lateral_axis[[DX, DY]] = -math.sin(heading), math.cos(heading)
    u = (ROBOT.cornering_stiffness_n_per_rad / (ROBOT.tyre_friction_coefficient * ROBOT.wheel_normal_load_n)
         * eta_dot / math.hypot(x_prior[V], ROBOT.slip_regularisation_speed_m_s))
    sensitivity = u / math.cosh(u) ** 2          # ∂(F/μN)/∂ln C_α of F = μN tanh(u)
    to_eta = np.zeros(N_STATES)
    to_eta[[XI, W]] = 1.0, -est.lateral.a
    cap = to_eta @ P @ to_eta * cfg.initial_force_scale_std ** 2 / P[K, K]     # η̇'s variance × k's prior / its own
    Q += cfg.slip_drift_s * min(sensitivity ** 2 * eta_dot ** 2, cap) * dt * np.outer(lateral_axis, lateral_axis)
    P = F @ P @ F.T + Q
    rows = []

    def row(**entries):
        h = np.zeros(N_STATES)
        for name, value in entries.items():
            h[{'v': V, 'w': W, 'bg': BG, 'xi': XI}[name]] = value
        return h
    (v, var_v), (w, var_w) = wheel
    measurements = [(row(v=1.0), v, var_v + m[0], 'wheel_v'), (row(w=1.0), w, var_w + m[1], 'wheel_omega')]
    if gyro is not None:
        measurements.append((row(w=1.0, bg=1.0), gyro[0], gyro[1] + m[2], 'gyro'))
    if at_rest:
        zv = cfg.zero_velocity_m_s ** 2
        a = est.lateral.a
        measurements += [(row(v=1.0), 0.0, zv, None), (row(w=1.0), 0.0, zv, None), (row(xi=1.0, w=-a), 0.0, zv, None)]
    for h, z, r, name in measurements:
        s = h @ P @ h + r
        gain = P @ h / s
        innovation = z - h @ x
        x = x + gain * innovation
        P = (np.eye(N_STATES) - np.outer(gain, h)) @ P
        if name:
            rows.append((name, innovation, s))
    if accel is not None:
        h_value, H = est.accel_y_model(x, omega_dot)
        lever = est.imu_offset[0] - est.lateral.a
        r = accel[2] + cfg.accel_model_m_s2 ** 2 + (lever * cfg.yaw_rate_derivative_noise_rad_s2) ** 2
        s = H @ P @ H + r
        if (accel[1] - h_value) ** 2 > ACCEL_GATE_CHI2 * s:   # gated: no update
            return x, P, rows
        gain = P @ H / s
        gain[K] = 0.0
        x = x + gain * (accel[1] - h_value)
        A = np.eye(N_STATES) - np.outer(gain, H)
        P = A @ P @ A.T + r * np.outer(gain, gain)
        rows.append(('accel_y', accel[1] - h_value, s))
    return x, P, rows


SCALE = np.array([5e-3, 5e-3, 2e-3, 3e-3, 3e-3, 5e-3, 1e-3, 3e-2, 3e-2, 0.1, 0.02, 0.02])   # σ of the random states


@pytest.mark.parametrize('case', ['moving', 'no imu', 'at rest', 'no accelerometer'])
def test_the_fast_step_equals_the_textbook_formulation_on_random_states(case):
    """predict + update_measurements (batched, whitened, sparse) against `_reference_step`, to 1e-9."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        est = StateEstimator(ROBOT, EstimatorConfig(odometry_scales='on'))   # the scales estimated
        scale = SCALE.copy()
        x = (np.array([0.01, -0.02, 0.003, 1.0, 0.2, 0.0, 0.001, 0.02, -0.03, 1.0, 1.01, 0.99])
             + rng.normal(0, 1, N_STATES) * scale)
        if case == 'at rest':      # standing still for a while, as the standstill detector says
            x[[V, W, XI]] = rng.normal(0, 1e-4, 3)
            scale[[V, W, XI]] = 1e-4
        A = rng.normal(size=(N_STATES, N_STATES)) * scale
        P = A @ A.T + np.diag(scale ** 2) * 0.1
        theta = rng.uniform(-math.pi, math.pi)
        pose0 = (rng.normal(), rng.normal(), theta)
        pose1 = (pose0[0] + 0.005 * math.cos(theta), pose0[1] + 0.005 * math.sin(theta), theta + 0.001)
        wheel = ((x[V] + rng.normal(0, 1e-3), 1e-6), (x[W] + rng.normal(0, 1e-3), 4e-6))
        gyro = None if case == 'no imu' else (x[W] + x[6] + rng.normal(0, 1e-3), 1e-6)
        accel = None if case in ('no imu', 'no accelerometer') else (rng.normal(0, 0.3), rng.normal(0, 0.3), 1e-3)
        at_rest = case == 'at rest'
        omega_dot = rng.normal(0, 0.5)
        x_ref, P_ref, rows = _reference_step(est, x, P, 0.005, pose0, pose1, accel, wheel, gyro, at_rest, omega_dot)
        x_fast, P_fast = est.predict(x.tolist(), P, 0.005, pose0, pose1, *((None, 0.0) if accel is None else (accel[0], accel[2])))
        x_fast = est.update_measurements(x_fast, P_fast, wheel[0][0], wheel[0][1], wheel[1][0], wheel[1][1],
                                None if gyro is None else gyro[0], 0.0 if gyro is None else gyro[1], at_rest,
                                None if accel is None else accel[1], 0.0 if accel is None else accel[2], omega_dot)
        assert np.allclose(x_fast, x_ref, rtol=1e-9, atol=1e-12)
        assert np.allclose(P_fast, P_ref, rtol=1e-9, atol=1e-9 * np.abs(P_ref).max())
        for name, innovation, s in rows:      # the statistics see the innovations of the sequence
            stats = est.innovations[name]
            assert stats.n == 1
            assert stats.sum == pytest.approx(innovation, rel=1e-9, abs=1e-15)
            assert stats.sum_nis == pytest.approx(innovation ** 2 / s, rel=1e-9, abs=1e-15)


def test_a_lateral_force_the_tyre_model_cannot_explain_is_gated_and_eta_dot_stays_bounded():
    """Issue 11 (the mock-hardware graph, replayed offline): IMU samples misaligned with the odometry
    reported lateral forces beyond the nominal tyres' saturation, and the filter ran η̇ away to
    0.4-0.56 m/s while the truth stayed within ±0.02 m/s. Here the plant turns steadily and the
    accelerometer reports 3 m/s² more lateral force for 0.5 s: those samples are gated (counted), the
    η̇ estimate stays within 5 mm/s of the truth (0.3 mm/s; without the gate 15 mm/s), and after them
    the filter uses the accelerometer again."""
    sim = Simulator(ROBOT, scenario_by_name('nominal'), seed=0, control_period_s=PERIOD)
    model = RobotSensors(ROBOT, RobotSensorConfig(fix_rate_hz=0.0), 0, (0.0, 0.0, 0.0))
    est = StateEstimator(ROBOT, EstimatorConfig())
    worst, gated_during = 0.0, 0
    for k in range(1600):
        odom, imu, _ = model.read(sim)
        sample = imu.estimator_input()
        corrupted = 4.0 <= sim.t < 4.5
        if corrupted:
            sample = sample._replace(accel=(sample.accel[0], sample.accel[1] + 3.0, sample.accel[2]))
        estimate = est.step(sim.t, odom, sample)
        if sim.t >= 2.0:
            worst = max(worst, abs(estimate.lateral_speed_m_s - sim.ground_truth().lateral_speed))
        if corrupted:
            gated_during = est.counters.accel_gated
        sim.step(*((0.0, 0.0) if sim.t < 1.0 else (0.3, 0.45)))
    assert worst < 0.005, worst
    assert gated_during >= 0.9 * 0.5 / PERIOD           # (almost) every corrupted sample refused
    assert est.counters.accel_gated - gated_during < 20  # the good ones after them are used again


@pytest.mark.parametrize('recovery_count', [5, 1000])
def test_a_lost_filter_recovers_after_fixes_keep_being_gated(recovery_count):
    """docs/estimation.md §3.7: the robot is carried 0.3 m aside (the filter is lost, far more confident
    than its error): the first fix_recovery_count fixes are gated, then the pose covariance is inflated
    (counted, reported), the next consistent fix is accepted and the estimate follows the fixes. Without
    the safety net (a count no run reaches) every fix stays gated. The odometry is taken as calibrated
    (the scales' priors σ 1e-3): with the default 3 % the pose σ grows to decimetres over the metres
    driven, and a 0.3 m offset is no longer a lost filter but a plausible scale error."""
    sim = Simulator(ROBOT, scenario_by_name('nominal'), seed=0, control_period_s=PERIOD)
    model = RobotSensors(ROBOT, RobotSensorConfig(fix_rate_hz=0.0), 0, (0.0, 0.0, 0.0))
    est = StateEstimator(ROBOT, EstimatorConfig(fix_recovery_count=recovery_count, odometry_scales='on',
                                                distance_scale_std=1e-3, turn_scale_std=1e-3))
    cov = (4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-4)
    for k in range(1000):
        odom, imu, _ = model.read(sim)
        estimate = est.step(sim.t, odom, imu.estimator_input())
        truth = sim.ground_truth()
        if sim.t >= 2.0 and k % 20 == 0:           # 10 Hz fixes of where the robot really is now
            est.add_fix(sim.t, PoseFix(truth.x + 0.3, truth.y, truth.yaw, cov))
        sim.step(*((0.0, 0.0) if sim.t < 1.0 else (0.3, 0.45)))
    error = math.hypot(estimate.x_m - (truth.x + 0.3), estimate.y_m - truth.y)
    if recovery_count == 5:
        assert est.counters.fix_recoveries == 1 and est.counters.fixes_gated == 5
        assert est.counters.fixes_accepted == 30 - 5
        assert 'pose covariance inflated' in est.counters.last_refusal
        assert error < 0.02, error
    else:
        assert est.counters.fix_recoveries == 0 and est.counters.fixes_accepted == 0
        assert error > 0.25


def test_a_frozen_localiser_is_not_fused_and_repeats_at_rest_are():
    """docs/estimation.md §3.18: from 3 s the localiser re-sends its last pose with new stamps for 3 s
    while the robot drives (10 Hz, σ 2 cm). Its repeats are refused as frozen once the encoders have moved
    more than the fix's σ (neither accepted nor gated: the lost-filter net of §3.7 never fires), the
    estimate dead-reckons through the freeze and takes the fixes again after it. Before this check the
    gated repeats fired the net, which pulled the estimate back to the frozen pose (3 m off here).
    At rest the same repeated pose is a measurement like any other and is accepted."""
    frozen = RobotSensorConfig(fix_freeze_start_s=3.0, fix_freeze_duration_s=3.0)
    est, _, rows = drive(1600, seed=2, sensors=frozen)
    errors = [math.hypot(e.x_m - t.x, e.y_m - t.y) for t, e in rows]
    assert max(errors) < 0.02, max(errors)
    c = est.counters
    assert 25 <= c.fixes_frozen <= 30 and c.fix_recoveries == 0, vars(c)
    assert c.fixes_accepted + c.fixes_gated + c.fixes_frozen == 80
    assert 'frozen localiser' in c.last_refusal
    resting = StateEstimator(ROBOT)
    odom = OdometryInput(0.0, 0.0, 0.0, 0.0, 0.0, 1e-4, 1e-4)
    fix = PoseFix(0.01, -0.01, 0.0, (4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-4))
    for k in range(400):
        resting.step(k * PERIOD, odom)
        if k % 20 == 0:
            resting.add_fix(k * PERIOD, fix)
    assert resting.counters.fixes_accepted == 20 and resting.counters.fixes_frozen == 0


def test_a_fix_stamped_within_a_nanosecond_after_the_newest_step_is_applied_at_that_step():
    """A fix is released when stamp + fix_hold_s <= the newest step + 1 ns (the stamps' resolution); one
    stamped in that nanosecond after the newest step has no later step to interpolate its encoder pose
    between: it is applied at that step (it raised StopIteration, which stops the node)."""
    est = StateEstimator(ROBOT)
    odom = OdometryInput(0.0, 0.0, 0.0, 0.0, 0.0, 1e-4, 1e-4)
    for k in range(10):
        est.step(k * PERIOD, odom)
    fix = PoseFix(0.001, 0.0, 0.0, (4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-4))
    assert est.add_fix(9 * PERIOD + 5e-10, fix) == ''
    assert est.counters.fixes_accepted == 1
    assert est.step(10 * PERIOD, odom).x_m > 0.0


def test_a_fix_before_the_oldest_step_kept_is_late_when_the_history_starts_with_a_fix():
    """The trim can leave a fix record first in the history; a fix stamped between it and the first step
    kept has no step before it to interpolate from: it is counted late (it raised StopIteration)."""
    est = StateEstimator(ROBOT)
    odom = OdometryInput(0.0, 0.0, 0.0, 0.0, 0.0, 1e-4, 1e-4)
    fix = PoseFix(0.0, 0.0, 0.0, (4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-4))
    for k in range(201):
        est.step(k * PERIOD, odom)
        if k == 1:
            est.add_fix(0.5 * PERIOD, fix)
    est.step(1.0 + 0.8 * PERIOD, odom)        # the horizon between that fix and the step after it
    assert (est._history[0].kind, est._history[0].t) == (1, 0.5 * PERIOD)
    est.add_fix(0.6 * PERIOD, fix)
    assert est.counters.fixes_late == 1 and est.counters.fixes_accepted == 1


def _fast_late_fixes(budget, rate_hz=200.0, late_steps=60, fixes_until_s=2.5, steps=800):
    """The turning plant with its fixes at rate_hz stamped until fixes_until_s, each delivered late_steps
    after its stamp, the estimator's replay budget max_replay_steps_per_s = budget. Returns the
    estimator and its replayed-event count after every step."""
    sim = Simulator(ROBOT, scenario_by_name('nominal'), seed=4, control_period_s=PERIOD)
    model = RobotSensors(ROBOT, RobotSensorConfig(fix_rate_hz=rate_hz, fix_latency_s=0.0), 4, (0.0, 0.0, 0.0))
    est = StateEstimator(ROBOT, EstimatorConfig(max_replay_steps_per_s=budget))
    queued, replayed = [], []
    for k in range(steps):
        odom, imu, fixes = model.read(sim)
        queued += [(k + late_steps, f) for f in fixes if f.stamp_s < fixes_until_s]
        for _, fix in [q for q in queued if q[0] <= k]:
            est.add_fix(fix.stamp_s, fix.estimator_input())
        queued = [q for q in queued if q[0] > k]
        est.step(sim.t, odom, imu.estimator_input())
        replayed.append(est.counters.replayed_steps)
        sim.step(*((0.0, 0.0) if sim.t < 1.0 else (0.3 + 0.05 * math.sin(sim.t), 0.45)))
    return est, replayed


def test_the_replay_budget_defers_fast_late_fixes_and_still_applies_them_at_their_stamps():
    """docs/estimation.md §3.4: 200 Hz fixes 0.3 s late cost ~12,000 replayed events per second of stamp
    time; with a budget of 2000 the due fixes wait and are released together, each at its own stamp, so
    once all are released the estimate equals the unlimited budget's (to round-off), none is lost, and
    the replayed events of any second stay within the budget (plus the credit saved, REPLAY_BURST_S, and
    the one replay that may overdraw it, at most the history's 201 steps and the fixes waiting)."""
    budget = 2000.0
    limited, replayed = _fast_late_fixes(budget)
    unlimited, _ = _fast_late_fixes(1e9)
    c, u = limited.counters, unlimited.counters
    assert u.replayed_steps > 4 * budget * 2.5 and u.fixes_deferred == 0
    assert c.fixes_deferred > 300 and c.fixes_late == u.fixes_late == 0
    assert (c.fixes_accepted, c.fixes_gated) == (u.fixes_accepted, u.fixes_gated) and c.fixes_accepted > 400
    assert np.allclose(limited.state, unlimited.state, rtol=0.0, atol=1e-12)
    assert np.allclose(limited.covariance, unlimited.covariance, rtol=1e-9, atol=1e-15)
    per_second = round(1.0 / PERIOD)
    worst = max(b - a for a, b in zip(replayed, replayed[per_second:]))
    largest_replay = max(b - a for a, b in zip(replayed, replayed[1:]))
    assert largest_replay < 201 + 60
    assert worst <= budget * (1.0 + REPLAY_BURST_S) + largest_replay, worst


def test_below_the_replay_budget_late_fixes_are_bit_equal_to_an_unlimited_budget():
    """10 Hz fixes 0.9 s late (1,800 replayed events per second) stay under the default budget: nothing is
    deferred, and states and covariances are bit-identical to an unlimited budget's."""
    default, _ = _fast_late_fixes(EstimatorConfig().max_replay_steps_per_s, rate_hz=10.0, late_steps=180)
    unlimited, _ = _fast_late_fixes(1e9, rate_hz=10.0, late_steps=180)
    assert default.counters.fixes_deferred == 0 and default.counters.fixes_accepted >= 20
    assert default.counters.replayed_steps == unlimited.counters.replayed_steps
    assert np.array_equal(default.state, unlimited.state) and np.array_equal(default.covariance, unlimited.covariance)


@pytest.mark.parametrize('min_s', [0.4, 0.0])
def test_a_burst_of_wrong_fixes_does_not_trip_the_lost_filter_net(min_s):
    """docs/estimation.md §3.7: 50 consistent but wrong fixes (1 m off, σ 2 cm) at 10 kHz, within 5 ms,
    amid 10 Hz fixes of the truth: the gated run spans 5 ms, short of fix_recovery_min_s, so the pose
    covariance is not inflated and the estimate stays on the truth. With the net counted in fixes only
    (min_s 0, as before) the fifth of them inflated it and the next pulled the estimate 1 m over."""
    sim = Simulator(ROBOT, scenario_by_name('nominal'), seed=0, control_period_s=PERIOD)
    model = RobotSensors(ROBOT, RobotSensorConfig(fix_rate_hz=0.0), 0, (0.0, 0.0, 0.0))
    est = StateEstimator(ROBOT, EstimatorConfig(fix_recovery_min_s=min_s))
    rng = np.random.default_rng(7)
    cov = (4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-4)
    after_burst = []
    for k in range(1000):
        odom, imu, _ = model.read(sim)
        truth = sim.ground_truth()
        if k == 600:             # 3 s: the burst, stamped over the 5 ms before this step, arriving now
            for i in range(50):
                est.add_fix(sim.t - PERIOD + 1e-4 * i, PoseFix(truth.x + 1.0 + rng.normal(0.0, 1e-3), truth.y,
                                                               truth.yaw, cov))
        estimate = est.step(sim.t, odom, imu.estimator_input())
        if k >= 600:
            after_burst.append(math.hypot(estimate.x_m - truth.x, estimate.y_m - truth.y))
        if sim.t >= 2.0 and k % 20 == 0:
            noise = rng.normal(0.0, 0.02, 2)
            est.add_fix(sim.t, PoseFix(truth.x + noise[0], truth.y + noise[1], truth.yaw, cov))
        sim.step(*((0.0, 0.0) if sim.t < 1.0 else (0.3, 0.45)))
    c = est.counters
    if min_s:
        assert c.fix_recoveries == 0 and c.fixes_gated >= 50, vars(c)
        assert max(after_burst) < 0.02, max(after_burst)
    else:
        assert c.fix_recoveries >= 1 and max(after_burst) > 0.9


def test_simulated_one_percent_outliers_never_trigger_the_recovery():
    """1 % outliers of 0.4 m (the simulator's default) are gated one at a time: five in a row has a
    probability of 1e-10 per fix, so the safety net (§3.7) stays unused over a whole run."""
    est, _, _ = drive(12000, seed=3)
    assert est.counters.fixes_gated >= 3 and est.counters.fix_recoveries == 0


def _drift_then_consistent_fixes(late_by_steps, steps=10000):
    """The turning plant with 10 Hz fixes (σ 2 cm, 1 cm yaw) that, for 2-10 s, wander ±3 cm about the truth
    with a 3 s period (what a k lagging a changing grip makes the filter see), then are only the truth plus
    their white noise. Each fix reaches the filter late_by_steps after its stamp. Returns the filter and
    its k noise scale at 10 s and at the end."""
    sim = Simulator(ROBOT, scenario_by_name('nominal'), seed=0, control_period_s=PERIOD)
    model = RobotSensors(ROBOT, RobotSensorConfig(fix_rate_hz=0.0), 0, (0.0, 0.0, 0.0))
    est = StateEstimator(ROBOT)
    rng = np.random.default_rng(5)
    cov = (4e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-4)
    queued, scale_at_10_s = [], None
    for k in range(steps):
        odom, imu, _ = model.read(sim)
        est.step(sim.t, odom, imu.estimator_input())
        truth = sim.ground_truth()
        if sim.t >= 2.0 and k % 20 == 0:
            wander = 0.03 * math.sin(2 * math.pi * sim.t / 3.0) if sim.t < 10.0 else 0.0
            noise = rng.normal(0.0, (0.02, 0.02, 0.01))
            queued.append((k + late_by_steps, sim.t, PoseFix(truth.x + wander + noise[0], truth.y - wander + noise[1],
                                                            truth.yaw + noise[2], cov)))
        for _, t_f, fix in [q for q in queued if q[0] <= k]:
            est.add_fix(t_f, fix)
        queued = [q for q in queued if q[0] > k]
        if scale_at_10_s is None and sim.t >= 10.0:
            scale_at_10_s = est.k_noise_scale
        sim.step(*((0.0, 0.0) if sim.t < 1.0 else (0.3, 0.45)))
    return est, scale_at_10_s, est.k_noise_scale


def test_k_process_noise_rises_under_persistent_fix_innovations_and_falls_back_when_consistent():
    """docs/estimation.md §3.9: fixes that keep disagreeing the same way for seconds (their windowed mean
    innovation is far from a consistent filter's χ²(3)) raise k's process noise by orders of magnitude;
    consistent fixes bring it back to its configured value. The adaptation lives in the history records:
    fixes delivered 16 steps late (replayed) give bit-identical states, covariances and scales."""
    on_time, rising, final = _drift_then_consistent_fixes(0)
    assert rising > 30.0, rising
    assert final < 1.5, final                # from >30: back to (about) the configured noise
    assert on_time.counters.fixes_gated < 10 < on_time.counters.fixes_accepted   # 480 fixes
    late, _, final_late = _drift_then_consistent_fixes(16)    # (at 10 s its last fixes are still on their way)
    assert final_late == final
    assert np.array_equal(on_time.state, late.state) and np.array_equal(on_time.covariance, late.covariance)


def test_k_process_noise_stays_put_with_consistent_fixes():
    """The simulator's own fixes of the turning plant (consistent with the filter) leave the scale at 1
    nearly all the time: the adaptation costs a consistent filter nothing."""
    est, _, _ = drive(6000, seed=2)
    assert est.counters.fixes_accepted > 200
    assert est.k_noise_scale < 2.0, est.k_noise_scale


def test_a_gap_restarts_the_motion_but_keeps_the_pose_offset_biases_and_calibration():
    """A silence longer than max_dt_s in the same run (a USB hiccup, a stalled process): the encoder counts
    are absolute, so the pose offset learnt from the fixes, the biases, k and the standstill tilt stay;
    only v, ω and ξ start again from the odometry (docs/estimation.md §3.5). Before, the filter forgot it
    all: the estimate jumped back to the encoder pose and the tilt waited for the next standstill."""
    est = StateEstimator(ROBOT, EstimatorConfig(initial_pose_std=(0.05, 0.05, 0.05)))   # the fixes set the offset
    tilt = (0.03, -0.02)
    gravity = (-9.81 * math.sin(tilt[1]), 9.81 * math.sin(tilt[0]) * math.cos(tilt[1]), 9.81 * math.cos(tilt[0]) * math.cos(tilt[1]))
    imu = ImuInput((0.0, 0.0, 0.001), gravity, None, 1e-6, 1e-3)    # no attitude: levelled with the standstill tilt
    fix_cov = (1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4)
    t, x = 0.0, 0.0
    for k in range(400):                       # 1 s at rest, then 1 s at 0.1 m/s; a fix 2 cm / -1 cm off every 0.1 s
        t = round(0.005 * (k + 1), 6)
        v = 0.1 if k >= 200 else 0.0
        x += v * 0.005
        est.step(t, OdometryInput(x, 0.0, 0.0, v, 0.0, 1e-6, 1e-6), imu)
        if k % 20 == 19:
            assert est.add_fix(t, PoseFix(x + 0.02, -0.01, 0.0, fix_cov)) == ''
    before = est.step(t, OdometryInput(x, 0.0, 0.0, 0.1, 0.0, 1e-6, 1e-6), imu)
    state_before, tilt_before, var_x_before = est.state, est.tilt, est.covariance[0, 0]
    assert est.calibration == 'calibrated' and tilt_before == pytest.approx(tilt, abs=1e-6)
    assert before.x_m - x == pytest.approx(0.02, abs=0.003) and before.y_m == pytest.approx(-0.01, abs=0.003)
    x += 0.1 * 0.6
    after = est.step(t + 0.6, OdometryInput(x, 0.0, 0.0, 0.1, 0.0, 1e-6, 1e-6), imu)
    assert est.counters.resets == 1 and len(est._history) == 1
    assert after.x_m - x == pytest.approx(state_before[0], abs=1e-12)     # the offset carried over
    assert after.y_m == pytest.approx(state_before[1], abs=1e-12)
    assert est.state[[BG, K]] == pytest.approx(state_before[[BG, K]], abs=1e-12)
    assert est.calibration == 'calibrated' and est.tilt == tilt_before
    assert est.covariance[0, 0] > var_x_before                                     # grown by the gap
    est.step(0.1, OdometryInput(0.0, 0.0, 0.0, 0.0, 0.0, 1e-6, 1e-6), imu)        # the clock jumped back: a new run
    assert est.counters.resets == 2 and est.calibration == 'waiting for rest' and est.tilt is None


def test_the_odometry_scales_learn_an_uncalibrated_robot_yaml_from_the_fixes_and_survive_rest_and_gaps():
    """§3.15: robot.yaml's radius 1 % and track −1 % off (the encoders' travel 1.01×, their turn 0.98×
    the truth), 10 Hz fixes, 40 s turning. With the scales estimated they reach ρ = 1/1.01 and
    λ = 0.99/1.01 within 1e-4 and the estimate stays within 1.5 cm of the truth over the second half;
    without them it drifts 11 cm. A standstill leaves them (§3.3 calibrates the biases only); a gap
    carries them over; a new run starts them at 1 again."""
    uncalibrated = RobotSensorConfig(radius_error=0.01, track_error=-0.01)
    truth = (1 / 1.01, 0.99 / 1.01)
    errors = {}
    for name, config in (('fixed', EstimatorConfig(odometry_scales='off')), ('estimated', EstimatorConfig(odometry_scales='on'))):
        est, _, rows = drive(8000, seed=1, sensors=uncalibrated, config=config)
        errors[name] = max(math.hypot(e.x_m - t.x, e.y_m - t.y) for t, e in rows[4000:])
        if name == 'fixed':
            assert est.state[[RHO, LAM]] == pytest.approx([1.0, 1.0], abs=0)      # not estimated: stay 1
    assert errors['estimated'] < 0.015 and errors['fixed'] > 0.08, errors
    learnt = est.state[[RHO, LAM]]
    assert learnt == pytest.approx(truth, abs=1e-4)
    last = est._history[-1]
    at_rest = last.odom._replace(v_m_s=0.0, omega_rad_s=0.0)
    for k in range(1, 101):                                                     # 0.5 s standing still
        est.step(last.t + 0.005 * k, at_rest)
    assert est.rest_duration_s(est._history[-1].t) > 0.4
    assert est.state[[RHO, LAM]] == pytest.approx(learnt, abs=1e-6)
    est.step(est._history[-1].t + 0.6, at_rest)                                 # a gap in the same run
    assert est.counters.resets == 1 and est.state[[RHO, LAM]] == pytest.approx(learnt, abs=1e-6)
    est.step(0.1, at_rest)                                                      # the clock jumped back: a new run
    assert est.counters.resets == 2 and est.state[[RHO, LAM]] == pytest.approx([1.0, 1.0], abs=0)


def _same_estimates(rows_a, rows_b) -> bool:
    return len(rows_a) == len(rows_b) and all(all(np.array_equal(u, v) for u, v in zip(a[1], b[1]))
                                              for a, b in zip(rows_a, rows_b))


def test_the_odometry_scales_auto_stay_1_on_a_calibrated_robot_and_release_on_a_radius_error():
    """§3.15, odometry_scales auto: on a calibrated robot (10 Hz fixes, 40 s turning) the score test stays
    quiet (its statistic active but under the threshold, no release) and every estimate is bit-equal to
    the scales-off filter's; with robot.yaml's wheel radius 1 % off it releases the scales within 10 s,
    counted once, ρ and λ reach 1/1.01 and the estimate stays within 1.5 cm where the scales-off filter
    drifts past 5 cm. A replay of 16-step-late fixes decides and releases exactly as in order."""
    off, _, rows_off = drive(8000, seed=1, config=EstimatorConfig(odometry_scales='off'))
    auto, _, rows_auto = drive(8000, seed=1, config=EstimatorConfig(odometry_scales='auto'))
    assert _same_estimates(rows_off, rows_auto) and np.array_equal(off.covariance, auto.covariance)
    assert auto.counters.scale_releases == 0 and auto.scales_released_at is None
    assert 0.0 < auto.counters.scale_statistic_peak < auto.config.scale_release_chi2
    assert auto.scale_statistic is not None and auto.state[[RHO, LAM]] == pytest.approx([1.0, 1.0], abs=0)
    assert off.scale_statistic is None and off.counters.scale_statistic_peak == 0.0

    uncalibrated = RobotSensorConfig(radius_error=0.01)
    errors = {}
    for mode in ('off', 'auto'):
        est, _, rows = drive(8000, seed=1, sensors=uncalibrated, config=EstimatorConfig(odometry_scales=mode))
        errors[mode] = max(math.hypot(e.x_m - t.x, e.y_m - t.y) for t, e in rows[4000:])
    assert errors['auto'] < 0.015 and errors['off'] > 0.05, errors
    assert est.counters.scale_releases == 1 and est.scales_released_at < 1.0 + 10.0 and est.scale_statistic is None
    assert est.state[[RHO, LAM]] == pytest.approx([1 / 1.01, 1 / 1.01], abs=5e-4)   # the radius scales the turn too
    late, _, _ = drive(3000, seed=1, sensors=uncalibrated, fixes_late_by=16)
    on_time, _, _ = drive(3000, seed=1, sensors=uncalibrated)
    assert on_time.counters.scale_releases == late.counters.scale_releases == 1
    assert np.array_equal(on_time.state, late.state) and np.array_equal(on_time.covariance, late.covariance)


def test_the_slip_drift_grows_d_along_the_lateral_axis_by_the_tyres_stiffness_sensitivity():
    """§3.10: the prediction adds slip_drift_s (u sech²u η̇)² dt along the body's lateral axis only;
    nothing at rest or in full saturation, ≈ u² η̇² at small slip."""
    lateral = LateralModel(ROBOT)
    v = 1.0
    u_per_eta = lateral.c_over_limit / math.hypot(v, ROBOT.slip_regularisation_speed_m_s)
    assert lateral.stiffness_sensitivity_sq(v, 0.0) == 0.0
    assert lateral.stiffness_sensitivity_sq(v, 1e-3) == pytest.approx((u_per_eta * 1e-3) ** 2, rel=1e-4)
    assert lateral.stiffness_sensitivity_sq(v, 20.0 / u_per_eta) < 1e-30          # saturated at u = 20
    peak = max(np.linspace(0.1, 2.0, 191), key=lambda u: lateral.stiffness_sensitivity_sq(v, u / u_per_eta))
    assert peak == pytest.approx(0.77, abs=0.01)
    x = [0.0, 0.0, 0.0, v, 0.1, 0.03, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0]   # η̇ = 0.03 − a·0.1 = 25 mm/s, u ≈ 0.15
    P = np.eye(N_STATES) * 1e-4
    theta = 0.6
    pose0, pose1 = (0.0, 0.0, theta), (0.005 * math.cos(theta), 0.005 * math.sin(theta), theta)
    _, P_off = StateEstimator(ROBOT, EstimatorConfig(slip_drift_s=0.0)).predict(x, P, 0.005, pose0, pose1, None)
    _, P_on = StateEstimator(ROBOT, EstimatorConfig(slip_drift_s=2.0)).predict(x, P, 0.005, pose0, pose1, None)
    added = P_on - P_off
    eta_dot = 0.03 - ROBOT.cg_offset_m * 0.1
    n = np.array([-math.sin(theta), math.cos(theta)])
    expected = 2.0 * lateral.stiffness_sensitivity_sq(v, eta_dot) * eta_dot ** 2 * 0.005
    assert expected > 1e-9
    assert np.allclose(added[:2, :2], expected * np.outer(n, n), rtol=1e-6, atol=1e-18)
    assert np.count_nonzero(added[2:]) == 0 and np.count_nonzero(added[:, 2:]) == 0


def test_the_slip_drift_is_at_most_the_filters_own_slip_variance_scaled_by_what_k_has_learnt():
    """§3.10: the drift's slip error is capped at var(η̇) · σ_k0² / P_kk. In the full-torque start (η̇
    0.25 m/s, u ≈ 0.8, k still at its prior) the model term (u sech²u η̇)² is 300× the filter's own η̇
    variance, and the drift made D's σ 40-60 mm while the prediction stayed within 3 mm: the cap makes it
    var(η̇) there; once k is learnt (σ_k 0.25 → 0.01) the cap is 625 × var(η̇) and the model term holds."""
    cfg = EstimatorConfig()
    est = StateEstimator(ROBOT, cfg)
    v, omega, eta_dot = 1.8, 1.5, -0.25
    x = [0.0, 0.0, 0.0, v, omega, eta_dot + ROBOT.cg_offset_m * omega, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0]
    theta = 0.3
    pose0, pose1 = (0.0, 0.0, theta), (0.009 * math.cos(theta), 0.009 * math.sin(theta), theta)
    n = np.array([-math.sin(theta), math.cos(theta)])
    model = cfg.slip_drift_s * est.lateral.stiffness_sensitivity_sq(v, eta_dot) * eta_dot ** 2 * PERIOD
    var_xi, var_omega = 6e-3 ** 2, 1e-4      # the filter's η̇ σ in the start transient: ≈ 6 mm/s
    var_eta = var_xi + ROBOT.cg_offset_m ** 2 * var_omega      # η̇ = ξ − a ω
    for sigma_k, expected in ((cfg.initial_force_scale_std, cfg.slip_drift_s * var_eta * PERIOD), (0.01, model)):
        P = np.diag([1e-6, 1e-6, 1e-6, 1e-4, var_omega, var_xi, 1e-8, 1e-4, 1e-4, sigma_k ** 2, 0.0, 0.0])
        _, P_on = est.predict(x, P, PERIOD, pose0, pose1, None)
        _, P_off = StateEstimator(ROBOT, EstimatorConfig(slip_drift_s=0.0)).predict(x, P, PERIOD, pose0, pose1, None)
        assert np.allclose((P_on - P_off)[:2, :2], expected * np.outer(n, n), rtol=1e-6, atol=1e-18), sigma_k
    assert model > 300 * cfg.slip_drift_s * var_eta * PERIOD


def test_in_the_start_transient_the_estimate_with_fixes_is_no_worse_than_without():
    """§3.10, the offline closed loop (AFNNDSC, friction, 1 s at rest, then full torque from the rest
    pose): over the first 4 s the estimator's position RMS with 10 Hz fixes (σ 2 cm) against the same run
    without them, mean over the circle (seeds 11-13) and the lemniscate (33-35). With the drift uncapped
    its σ of 40-60 mm made the filter follow the fixes' noise: 7.0 mm with fixes against 4.6 without."""
    rms = {True: [], False: []}
    for trajectory, start, seeds in (('circle', (0.0, 0.0, 0.0), (11, 12, 13)), ('lemniscate', (0.0, -0.5, 0.0), (33, 34, 35))):
        reference = discretise(make_trajectory(trajectory, duration_s=4.0), 200)
        for seed in seeds:
            for fixes in (True, False):
                sensors = RobotSensorConfig(fix_rate_hz=10.0 if fixes else 0.0)
                trace = []
                simulate_closed_loop(ROBOT, ControllerConfig(algorithm='afnndsc'), reference, scenario_by_name('friction'),
                                     4.0, seed=seed, initial_pose=start, sensors='robot', robot_sensors=sensors,
                                     estimator=EstimatorConfig(fix_hold_s=sensors.fix_latency_s + PERIOD),
                                     start_delay_s=1.0, trace=trace)
                rows = np.array(trace)
                c = {name: i for i, name in enumerate(TRACE_FIELDS)}
                error = np.hypot(rows[:, c['est_x']] - rows[:, c['x']], rows[:, c['est_y']] - rows[:, c['y']])
                rms[fixes].append(float(np.sqrt(np.mean(error ** 2))))
    print('0-4 s estimator RMS [mm], with fixes', np.round(np.array(rms[True]) * 1e3, 1), 'without', np.round(np.array(rms[False]) * 1e3, 1))
    assert np.mean(rms[True]) <= np.mean(rms[False]), rms


def test_a_fix_stamped_far_after_the_odometry_is_refused_not_queued_for_good():
    """A fix on another clock (wall time beside sim time) would wait for its step for ever and pile up:
    refused with the reason; a fix shortly ahead (real time: odometry at 50 Hz) is queued as before."""
    est = StateEstimator(ROBOT)
    good = OdometryInput(0.0, 0.0, 0.0, 0.0, 0.0, 1e-6, 1e-6)
    cov = (1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4)
    est.step(2.0, good)
    assert 'after the last odometry' in est.add_fix(1.7e9, PoseFix(0.0, 0.0, 0.0, cov))
    assert est.counters.fixes_refused == 1 and not est._pending_fixes
    assert est.add_fix(2.02, PoseFix(0.0, 0.0, 0.0, cov)) == '' and len(est._pending_fixes) == 1
    est.step(2.025, good)
    assert est.counters.fixes_accepted == 1 and not est._pending_fixes
    fresh = StateEstimator(ROBOT)                  # fixes before any odometry: bounded
    for i in range(1005):
        fresh.add_fix(float(i), PoseFix(0.0, 0.0, 0.0, cov))
    assert len(fresh._pending_fixes) == 1000 and fresh.counters.fixes_refused == 5


def _drive_with_imu(steps, imu_fault='', imu_lag_steps=0, config=None, torque=None, seed=0):
    """The open-loop plant (1 s at rest, then `torque`) fed to an estimator whose IMU has `imu_fault`
    (wmr_sim_stub.sensors.IMU_FAULTS) or lags the odometry by imu_lag_steps, and to a wheels-only one.
    Returns both estimators and, per step, (t, wheel ω, estimate, wheels-only estimate)."""
    sim = Simulator(ROBOT, scenario_by_name('nominal'), seed=seed, control_period_s=PERIOD)
    model = RobotSensors(ROBOT, RobotSensorConfig(fix_rate_hz=0.0), seed, (0.0, 0.0, 0.0), imu_fault)
    est, wheels_only = StateEstimator(ROBOT, config or EstimatorConfig()), StateEstimator(ROBOT)
    queue, rows = [], []
    for _ in range(steps):
        odom, imu, _ = model.read(sim)
        queue.append(imu.estimator_input())
        sample = queue.pop(0) if len(queue) > imu_lag_steps else None
        rows.append((sim.t, odom.omega_rad_s, est.step(sim.t, odom, sample), wheels_only.step(sim.t, odom)))
        sim.step(*((0.0, 0.0) if sim.t < 1.0 else (torque or (lambda t: (0.3, 0.45)))(sim.t)))
    return est, wheels_only, rows


@pytest.mark.parametrize('fault', ['frozen', 'upside_down'])
def test_an_imu_that_contradicts_the_wheels_is_not_used_and_the_estimate_stays_the_wheels(fault):
    """§3.12: a frozen IMU (its first reading, at rest, repeated) or one with its y and z axes flipped
    contradicts the wheels once the robot turns. Used, it dragged ω, v and η̇ away (the closed loop lost
    the circle by metres); here it is refused within 1.2 s of the wheels' yaw rate passing 0.2 rad/s,
    counted, with the reason; the filter's ω follows the wheels and its η̇ stays near a wheels-only filter's."""
    est, _, rows = _drive_with_imu(1200, fault, torque=lambda t: (0.1, 0.9))
    turning = next(t for t, omega, _, _ in rows if abs(omega) > 0.2)
    refused_from = rows[len(rows) - est.counters.imu_disagreed][0]       # refused ever since (it stays so)
    assert est.imu_check.disagrees and refused_from < turning + 1.2, (turning, refused_from)
    assert est.counters.imu_disagreed == sum(1 for t, *_ in rows if t >= refused_from)
    assert 'IMU disagrees with the wheels' in est.counters.last_refusal
    assert est.counters.imu_outside_band > 0      # while the share of disagreeing samples grew
    late = [(omega, e, w) for t, omega, e, w in rows if t >= refused_from + 1.0]
    assert max(abs(e.omega_rad_s - omega) for omega, e, _ in late) < 0.01
    # η̇ (up to 0.25 m/s in this hard turn) within 5 % of the wheels-only filter's: before the IMU was refused,
    # its samples outside the wheels' band were not used either (counted), those inside it moved k a little
    assert max(abs(e.lateral_speed_m_s - w.lateral_speed_m_s) - 0.05 * abs(w.lateral_speed_m_s) for _, e, w in late) < 0.002


def test_a_healthy_imu_lagging_the_wheels_in_a_full_torque_start_is_used_throughout():
    """§3.12: the real-time graph's IMU lags the wheel odometry (unsynchronised, 100 Hz); leaving rest at
    full torque, the yaw rate changes by ~rad/s within a tenth of a second. A gyro lagging 0.1 s stays
    agrees with the wheels' ω of 0.1 s before and is never refused nor skipped as outside the band, while
    a window of one step (the instantaneous comparison that refused the real-time graph's healthy IMU)
    refuses it. Its samples are not used while stale (§3.14: 0.1 s behind a yaw rate that keeps
    changing, nearly all of this spin's), without the IMU being refused; a prompt IMU's never are."""
    limit = ROBOT.torque_limit_nm
    spin = lambda t: (-limit, limit) if t < 1.6 else (limit, -limit) if t < 2.2 else (0.2, 0.4)   # noqa: E731
    est, _, rows = _drive_with_imu(700, imu_lag_steps=20, torque=spin)
    assert max(abs(omega) for _, omega, _, _ in rows) > 1.0          # a fast transient indeed
    assert est.counters.imu_disagreed == est.counters.imu_outside_band == 0 and est.counters.imu_disagreement_peak < 0.2
    assert est.counters.imu_stale > 0
    narrow, _, _ = _drive_with_imu(700, imu_lag_steps=20, torque=spin, config=EstimatorConfig(imu_check_window_s=PERIOD / 2))
    assert narrow.counters.imu_disagreed > 0
    prompt, _, _ = _drive_with_imu(700, torque=spin)
    assert prompt.counters.imu_disagreed == prompt.counters.imu_outside_band == 0 and prompt.counters.imu_disagreement_peak == 0
    assert prompt.counters.imu_stale == 0


@pytest.mark.parametrize('fault', ['frozen', 'upside_down', 'frozen, not checked'])
def test_the_closed_loop_keeps_the_circle_with_a_broken_imu(fault):
    """§3.12, the offline closed loop (AFNNDSC, friction circle from its centre, encoders + IMU, no fixes):
    with a frozen IMU fused, the true max error was 0.45 m over the second half; refused, it is the
    wheels-only filter's (~25 mm, §7). 'not checked': the check's tolerance at its maximum and the stale
    gate of §3.14 (which alone also stops a frozen gyro in the turns) off, so this test can fail."""
    broken, _, checked = fault.partition(',')
    config = EstimatorConfig(imu_check_rad_s=100.0, imu_stale_sigmas=1e6) if checked else EstimatorConfig()
    reference = make_trajectory('circle')
    run = simulate_closed_loop(ROBOT, ControllerConfig(algorithm='afnndsc'), discretise(reference, 200),
                               scenario_by_name('friction'), reference.duration_s, seed=11, sensors='robot',
                               robot_sensors=RobotSensorConfig(fix_rate_hz=0.0), estimator=config, start_delay_s=1.0,
                               imu_fault=broken)
    metrics = compute_metrics(run, (reference.duration_s / 2, reference.duration_s))
    error = max(metrics.max_e_x_m, metrics.max_e_y_m)
    print(f'{fault}: true max |e_x| {metrics.max_e_x_m * 1e3:.1f} mm, |e_y| {metrics.max_e_y_m * 1e3:.1f} mm')
    assert error > 0.2 if checked else error < 0.05, error


@pytest.mark.parametrize('gain', [0.0, 0.1])
def test_fixes_that_under_state_their_noise_threefold_get_their_covariance_scaled_and_the_loop_tracks(gain):
    """§3.13, the offline closed loop (AFNNDSC, friction circle, 30 s): fixes of σ 6 cm that claim 2 cm.
    Believed (gain 0: the adaptation off), two of three are gated, the recovery of §3.7 fires again and
    again and the loop lost the path (87 mm); with the fixes' covariance matched to their distances the
    scale settles near the 9 of the truth and the loop tracks within 1 cm. Consistent fixes (the
    defaults) never move the scale off 1."""
    reference = make_trajectory('circle', duration_s=30.0)
    wrong = RobotSensorConfig(fix_position_std_m=0.06, fix_covariance_scale=1 / 9)

    def run(sensors):
        counters = []
        result = simulate_closed_loop(ROBOT, ControllerConfig(), discretise(reference, 100), scenario_by_name('friction'),
                                      30.0, seed=11, sensors='robot', robot_sensors=sensors, start_delay_s=1.0,
                                      estimator=EstimatorConfig(fix_hold_s=sensors.fix_latency_s + PERIOD, fix_noise_adapt_gain=gain),
                                      counters=counters)
        metrics = compute_metrics(result, (15.0, 30.0))
        return max(metrics.max_e_x_m, metrics.max_e_y_m), counters[-1][1]

    error, counters = run(wrong)
    if gain:
        assert error < 0.01 and counters['fix_recoveries'] <= 2, (error, counters)
    else:
        assert error > 0.05 and counters['fixes_gated'] > counters['fixes_accepted'] / 2, (error, counters)


def test_consistent_fixes_leave_the_fix_covariance_scale_at_one():
    est, _, _ = drive(3000, seed=4)
    assert est.counters.fixes_accepted > 140 and est.fix_noise_scale == 1.0


@pytest.mark.parametrize('lag_s', [0.0, 0.02, 0.04])
def test_an_imu_lagging_the_odometry_is_not_used_where_it_is_stale_and_the_loop_tracks(lag_s):
    """§3.14, the offline closed loop (AFNNDSC, friction circle, 10 Hz fixes, 30 s): an IMU whose samples
    are 20-40 ms older than their stamps (a driver stamping on receipt). Used as if current, its gyro
    and accelerometer in the full-torque start drove k to its bound and η̇ 0.1 m/s off: the loop lost the
    path (75 and 370 mm). The samples whose gyro is 5 σ off the wheels' yaw rate are not used; a prompt
    IMU never is."""
    reference = make_trajectory('circle', duration_s=30.0)
    counters = []
    run = simulate_closed_loop(ROBOT, ControllerConfig(), discretise(reference, 100), scenario_by_name('friction'), 30.0,
                               seed=11, sensors='robot', start_delay_s=1.0, imu_delivery=ImuDelivery(lag_s=lag_s),
                               counters=counters)
    metrics = compute_metrics(run, (15.0, 30.0))
    stale = counters[-1][1]['imu_stale']
    assert max(metrics.max_e_x_m, metrics.max_e_y_m) < 0.012, metrics
    assert (stale == 0) if lag_s == 0 else (stale > 1000), stale
    assert (counters[-1][1]['accel_lagging'] == 0) if lag_s == 0 else (counters[-1][1]['accel_lagging'] > 1000), counters[-1]


@pytest.mark.parametrize('fault', ['accel_stuck', 'accel_zero', 'accel_clipped', ''])
def test_a_failed_accelerometer_beside_a_working_gyro_is_refused_with_the_reason_and_the_loop_tracks(fault):
    """§3.16, the offline closed loop (friction circle, 30 s, no fixes): an accelerometer stuck at its
    first reading, reading zeros, or with x and y clipped at ±0.5 m/s², its gyro working. Fused, each lost
    the path (0.8-8 m); refused once an axis repeats one value for ACCEL_STUCK_SAMPLES samples while
    moving, the loop runs on the wheels and the gyro. A working accelerometer is never refused."""
    reference = make_trajectory('circle', duration_s=30.0)
    counters = []
    run = simulate_closed_loop(ROBOT, ControllerConfig(), discretise(reference, 100), scenario_by_name('friction'), 30.0,
                               seed=11, sensors='robot', robot_sensors=RobotSensorConfig(fix_rate_hz=0.0), start_delay_s=1.0,
                               imu_fault=fault, counters=counters)
    metrics = compute_metrics(run, (15.0, 30.0))
    end = counters[-1][1]
    assert max(metrics.max_e_x_m, metrics.max_e_y_m) < 0.03, metrics
    if fault:
        assert end['accel_failed'] > 5000 and 'for the rest of the run' in end['last_refusal'], end   # from its first 0.1 s of motion
        assert end['imu_disagreed'] == 0      # the gyro is used throughout
    else:
        assert end['accel_failed'] == 0, end


def test_an_imu_lagging_40_ms_without_fixes_has_its_accelerometer_set_aside_and_the_loop_tracks():
    """§3.14, the same loop without fixes: the gyro's stale test passes the samples taken where ω
    happens to be steady, but their accelerometer lags v̇ and the lateral force all the same; fused, it
    drove k to its bound 0.2 within 6 s and the loop lost the path (84 / 152 mm). While the stale share
    is above IMU_LAGGING_SHARE the accelerometer is not used (the gyro still is, sample by sample)."""
    reference = make_trajectory('circle', duration_s=30.0)
    counters = []
    run = simulate_closed_loop(ROBOT, ControllerConfig(), discretise(reference, 100), scenario_by_name('friction'), 30.0,
                               seed=11, sensors='robot', robot_sensors=RobotSensorConfig(fix_rate_hz=0.0), start_delay_s=1.0,
                               imu_delivery=ImuDelivery(lag_s=0.04), counters=counters)
    metrics = compute_metrics(run, (15.0, 30.0))
    assert max(metrics.max_e_x_m, metrics.max_e_y_m) < 0.03, metrics
    assert counters[-1][1]['accel_lagging'] > 1000, counters[-1]


def test_without_accel_pose_updates_the_accelerometer_leaves_the_pose_offset_and_its_covariance_as_they_were():
    """§3.17: with accel_updates_pose false the lateral accelerometer's update is a Schmidt (consider) update
    for D, δθ and k: their values and their block of P stay as they were, every other state and covariance
    entry is the standard update's. By default the update moves D through its correlation with ξ (in the
    mock-hardware graph's capture by 3-5 mm per sample, by the ms of the IMU's timing: §6.1)."""
    est, _, _ = drive(600)                      # 1 s at rest, 2 s of a turn: D correlated with ξ
    considering = StateEstimator(ROBOT, EstimatorConfig(accel_updates_pose=False))
    record = est._history[-1]
    x, P = list(record.state), record.cov
    value, _ = est.accel_y_model(np.array(x), 0.0)
    results = {}
    for name, f in (('default', est), ('considered', considering)):
        cov = P.copy()
        results[name] = (np.array(f._accel_update(list(x), cov, value + 0.3, 0.01, 0.0)), cov)
    (x_d, P_d), (x_c, P_c) = results['default'], results['considered']
    kept, others = [DX, DY, DTH, K], [i for i in range(N_STATES) if i not in (DX, DY, DTH, K)]
    assert np.abs(x_d[[DX, DY]] - np.array(x)[[DX, DY]]).max() > 1e-7          # by default D moves
    assert np.array_equal(x_c[kept], np.array(x)[kept])
    assert np.allclose(x_c[others], x_d[others], rtol=0, atol=1e-15)
    assert np.array_equal(P_c[np.ix_(kept, kept)], P[np.ix_(kept, kept)]) or \
        np.allclose(P_c[np.ix_(kept, kept)], P[np.ix_(kept, kept)], rtol=1e-12, atol=1e-18)
    assert np.allclose(P_c[np.ix_(others, others)], P_d[np.ix_(others, others)], rtol=1e-12, atol=1e-18)
    assert np.allclose(P_c[np.ix_(kept, others)], P_d[np.ix_(kept, others)], rtol=1e-12, atol=1e-18)
    assert np.allclose(P_c, P_c.T, rtol=0, atol=1e-18)
