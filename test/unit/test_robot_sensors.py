"""The robot sensor model's error sources beyond the defaults (wmr_sim_stub/sensors.py) and the offline
loop's IMU delivery (wmr_bringup/offline.py), as bench/bench_estimator_inputs.py uses them."""
import math

import pytest

from wmr_bringup.offline import ImuDelivery, _ImuFeed
from wmr_control.model import load_robot_params
from wmr_sim_stub.plant import Simulator, scenario_by_name
from wmr_sim_stub.sensors import RobotSensorConfig, RobotSensors

ROBOT = load_robot_params()
EXACT_IMU = dict(gyro_noise_rad_s=0.0, gyro_bias_std_rad_s=0.0, gyro_bias_walk_rad_s_per_sqrt_s=0.0, quantise=False)


def _turn(config: RobotSensorConfig, steps: int = 400):
    """A turning run (nominal plant); per step the truth and the sensors' readings."""
    sim = Simulator(ROBOT, scenario_by_name('nominal'), seed=1, control_period_s=0.005)
    model = RobotSensors(ROBOT, config, 1, (0.0, 0.0, 0.0))
    rows = []
    for _ in range(steps):
        rows.append((sim.t, sim.ground_truth(), sim.state.theta, *model.read(sim)))
        sim.step(0.3, 0.5)
    return rows


@pytest.mark.parametrize('radius_error, track_error', [(0.02, 0.0), (0.0, -0.02), (0.01, 0.015)])
def test_an_uncalibrated_radius_or_track_scales_the_odometry_distance_and_turn(radius_error, track_error):
    """robot.yaml's radius (1 + e_r) × the real one: the encoders read (1 + e_r) × the distance; its track
    (1 + e_L) × the real one: the turn reads (1 + e_r)/(1 + e_L) × the true one (θ = r(φ_r − φ_l)/2L)."""
    exact = _turn(RobotSensorConfig(wheel_rate_noise_rad_s=0.0))
    off = _turn(RobotSensorConfig(wheel_rate_noise_rad_s=0.0, radius_error=radius_error, track_error=track_error))
    for (_, _, theta, odom, _, _), (_, _, _, wrong, _, _) in zip(exact[100:], off[100:]):
        assert wrong.v_m_s == pytest.approx(odom.v_m_s * (1 + radius_error), rel=1e-9)
        assert wrong.omega_rad_s == pytest.approx(odom.omega_rad_s * (1 + radius_error) / (1 + track_error), rel=1e-9)
    turned, read = exact[-1][3].yaw_rad, off[-1][3].yaw_rad
    assert abs(turned) > 0.3 and read == pytest.approx(turned * (1 + radius_error) / (1 + track_error), rel=1e-3)
    path = [math.hypot(o.x_m, o.y_m) for *_, o, _, _ in (exact[-1], off[-1])]
    assert path[1] == pytest.approx(path[0] * (1 + radius_error), rel=0.02)   # a chord of an arc scaled


def test_a_gyro_scale_error_scales_the_yaw_rate():
    config = RobotSensorConfig(mount_roll_rad=0.0, mount_pitch_rad=0.0, **EXACT_IMU)
    exact, scaled = _turn(config), _turn(RobotSensorConfig(**{**vars(config), 'gyro_scale_error': 0.02}))
    for (*_, imu, _), (*_, wrong, _) in zip(exact[50:], scaled[50:]):
        assert abs(imu.gyro[2]) > 0 and wrong.gyro[2] == pytest.approx(1.02 * imu.gyro[2], rel=1e-12)


def test_fixes_publish_the_scaled_covariance_and_stop_at_their_stop_time():
    rows = _turn(RobotSensorConfig(fix_rate_hz=20.0, fix_latency_s=0.0, fix_position_std_m=0.06, fix_yaw_std_rad=0.03,
                                   fix_covariance_scale=1 / 9, fix_stop_s=1.0))
    fixes = [fix for *_, fixes in rows for fix in fixes]
    assert len(fixes) == 20 and max(f.stamp_s for f in fixes) < 1.0
    assert all(f.var_position == pytest.approx(0.02 ** 2) and f.var_yaw == pytest.approx(0.01 ** 2) for f in fixes)
    errors = [math.hypot(f.x_m - truth.x, f.y_m - truth.y) for t, truth, _, _, _, fs in rows for f in fs]
    assert sum(e * e for e in errors) / len(errors) > 2 * (2 * 0.02 ** 2)   # the real noise is larger than claimed



def test_fixes_are_offset_over_their_window_and_a_frozen_localiser_resends_its_last_pose():
    """A localiser jump: the fixes measured within [offset_start_s, + offset_duration_s) are shifted by
    (offset_x_m, offset_y_m), the others are not. A frozen localiser: from freeze_start_s for
    freeze_duration_s each fix repeats the last pose before it, with its own new stamp."""
    base = dict(fix_rate_hz=20.0, fix_latency_s=0.0, fix_outlier_rate=0.0, fix_position_std_m=0.001)
    rows = _turn(RobotSensorConfig(**base, fix_offset_x_m=0.08, fix_offset_y_m=-0.05, fix_offset_start_s=0.5,
                                   fix_offset_duration_s=0.5))
    for _, truth, _, _, _, fixes in rows:
        for f in fixes:
            shift = (0.08, -0.05) if 0.5 <= f.stamp_s < 1.0 else (0.0, 0.0)
            assert abs(f.x_m - truth.x - shift[0]) < 0.005 and abs(f.y_m - truth.y - shift[1]) < 0.005, f
    rows = _turn(RobotSensorConfig(**base, fix_freeze_start_s=0.5, fix_freeze_duration_s=0.5))
    fixes = [f for *_, fs in rows for f in fs]
    assert len(fixes) == 40 and [f.stamp_s for f in fixes] == sorted({f.stamp_s for f in fixes})
    last_before = max((f for f in fixes if f.stamp_s < 0.5), key=lambda f: f.stamp_s)
    frozen = [f for f in fixes if 0.5 <= f.stamp_s < 1.0]
    assert len(frozen) == 10 and all(f[1:] == last_before[1:] for f in frozen)
    after = [f for f in fixes if f.stamp_s >= 1.0]
    assert after and all(f[1:3] != last_before[1:3] for f in after)

@pytest.mark.parametrize('value', [-0.3, 0.3, math.nan, 'x'])
def test_calibration_errors_out_of_range_or_of_another_type_are_refused(value):
    with pytest.raises(ValueError):
        RobotSensorConfig(radius_error=value)


def test_the_imu_feed_delivers_at_its_rate_with_its_lag_and_without_attitude():
    rows = _turn(RobotSensorConfig(), 40)
    stamps = [t for t, *_ in rows]
    readings = [imu for *_, imu, _ in rows]
    half = _ImuFeed(ImuDelivery(rate_hz=100.0))
    assert [half.sample(t, r) is not None for t, r in zip(stamps, readings)] == [k % 2 == 0 for k in range(40)]
    lagging = _ImuFeed(ImuDelivery(lag_s=0.02))
    samples = [lagging.sample(t, r) for t, r in zip(stamps, readings)]
    assert samples[:4] == [None] * 4 and samples[4:] == [r.estimator_input() for r in readings[:-4]]
    level = _ImuFeed(ImuDelivery(attitude=False)).sample(stamps[0], readings[0])
    assert level.roll_pitch is None and level.gyro == readings[0].gyro
    assert readings[0].roll_rad != 0.0     # the reading had an attitude; the feed withheld it
    with pytest.raises(ValueError):
        ImuDelivery(lag_s=-0.01)
