"""Wheel odometry: exact arcs, REP-103 signs, int32 wrap, agreement with fine-step integration."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wmr_control.model import load_robot_params
from wmr_hw_bridge.wheel_odometry import INT32_MAX, INT32_MIN, ImplausibleStep, WheelOdometry, wrapping_delta

PARAMS = load_robot_params()
R, TRACK, TICKS = PARAMS.wheel_radius_m, PARAMS.track_width_m, PARAMS.encoder_ticks_per_rev


def odometry(start=(0, 0)) -> WheelOdometry:
    odom = WheelOdometry.from_robot_params(PARAMS)
    odom.update(*start, 0.01)  # baseline
    return odom


def drive(odom: WheelOdometry, left_ticks_per_step: int, right_ticks_per_step: int, steps: int,
          start=(0, 0), dt_s: float = 0.005):
    left, right = start
    for _ in range(steps):
        left = wrap_int32(left + left_ticks_per_step)
        right = wrap_int32(right + right_ticks_per_step)
        estimate = odom.update(left, right, dt_s)
    return estimate


def wrap_int32(value: int) -> int:
    return (value - INT32_MIN) % (1 << 32) + INT32_MIN


def test_first_sample_is_only_a_baseline():
    odom = WheelOdometry.from_robot_params(PARAMS)
    estimate = odom.update(123456, -98765, 0.01)
    assert (estimate.x_m, estimate.y_m, estimate.yaw_rad, estimate.linear_m_s) == (0, 0, 0, 0)


@pytest.mark.parametrize('revolutions', [1, 3, 10])
def test_n_revolutions_straight_is_n_circumferences(revolutions):
    estimate = drive(odometry(), 12, 12, revolutions * TICKS // 12)
    assert estimate.x_m == pytest.approx(revolutions * 2 * math.pi * R, rel=1e-12)
    assert estimate.y_m == 0 and estimate.yaw_rad == 0
    assert estimate.linear_m_s == pytest.approx(12 / TICKS * 2 * math.pi * R / 0.005, rel=1e-12)
    assert estimate.left_wheel_rad == pytest.approx(revolutions * 2 * math.pi, rel=1e-12)


def test_reverse_is_negative_x():
    estimate = drive(odometry(), -10, -10, 120)
    assert estimate.x_m == pytest.approx(-2 * math.pi * R, rel=1e-12) and estimate.linear_m_s < 0


def test_spin_in_place_turns_by_arc_over_half_track_and_stays_put():
    # right wheel forward, left back: counter-clockwise, positive yaw (REP-103)
    estimate = drive(odometry(), -5, 5, 60)
    wheel_arc = 300 / TICKS * 2 * math.pi * R
    assert estimate.yaw_rad == pytest.approx(2 * wheel_arc / TRACK, rel=1e-12)
    assert abs(estimate.x_m) < 1e-15 and abs(estimate.y_m) < 1e-15
    assert estimate.linear_m_s == 0 and estimate.angular_rad_s > 0


def test_a_full_circle_returns_to_the_start():
    # outer/inner wheel distances 3:1 make a circle of radius TRACK (centre at (0, TRACK), to the left)
    odom = WheelOdometry(R, TRACK, TICKS)
    odom.update(0, 0, 0.01)
    turn_per_step = (3 - 1) * 2 * math.pi * R / TICKS / TRACK
    steps = 2 * math.pi / turn_per_step
    assert steps == pytest.approx(round(steps), abs=1e-9)
    halfway = drive(odom, 1, 3, round(steps) // 2)
    assert (halfway.x_m, halfway.y_m) == pytest.approx((0, 2 * TRACK), abs=1e-12)
    assert abs(halfway.yaw_rad) == pytest.approx(math.pi, abs=1e-12)
    estimate = drive(odom, 1, 3, round(steps) // 2, start=(round(steps) // 2, 3 * (round(steps) // 2)))
    assert (estimate.x_m, estimate.y_m, estimate.yaw_rad) == pytest.approx((0, 0, 0), abs=1e-12)


def test_counts_wrapping_at_the_int32_limits_are_small_steps():
    assert wrapping_delta(INT32_MIN + 5, INT32_MAX - 4) == 10
    assert wrapping_delta(INT32_MAX - 4, INT32_MIN + 5) == -10
    assert wrapping_delta(3, 2**32 - 2) == 5  # the same arithmetic unwraps a u32 timestamp
    near_limit = (INT32_MAX - 50, INT32_MAX - 50)
    estimate = drive(odometry(near_limit), 12, 12, 100, start=near_limit)
    assert estimate.x_m == pytest.approx(2 * math.pi * R, rel=1e-12)
    backwards = (INT32_MIN + 50, INT32_MIN + 50)
    assert drive(odometry(backwards), -12, -12, 100, start=backwards).x_m == pytest.approx(-2 * math.pi * R)


def test_one_interval_equals_its_split_into_equal_parts():
    whole = odometry()
    whole.update(400, 1000, 0.1)
    split = odometry()
    estimate = drive(split, 40, 100, 10, dt_s=0.01)
    assert (estimate.x_m, estimate.y_m, estimate.yaw_rad) == pytest.approx(
        (whole.estimate.x_m, whole.estimate.y_m, whole.estimate.yaw_rad), abs=1e-14)
    assert (estimate.linear_m_s, estimate.angular_rad_s) == pytest.approx(
        (whole.estimate.linear_m_s, whole.estimate.angular_rad_s), rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.integers(-3000, 3000), st.integers(-3000, 3000), st.floats(-math.pi, math.pi))
def test_matches_fine_step_integration_of_the_kinematics(delta_left, delta_right, yaw0):
    """docs/model.md §3.1 with η̇ = 0 integrated in 20,000 midpoint steps agrees with the closed form."""
    odom = odometry()
    odom.reset_pose(0.3, -0.2, yaw0)
    estimate = odom.update(delta_left, delta_right, 1.0)
    d_left = delta_left * 2 * math.pi * R / TICKS
    d_right = delta_right * 2 * math.pi * R / TICKS
    v, omega = (d_right + d_left) / 2, (d_right - d_left) / TRACK
    x, y, yaw, steps = 0.3, -0.2, yaw0, 20_000
    h = 1.0 / steps
    for _ in range(steps):
        mid = yaw + omega * h / 2
        x += v * math.cos(mid) * h
        y += v * math.sin(mid) * h
        yaw += omega * h
    assert (estimate.x_m, estimate.y_m) == pytest.approx((x, y), abs=1e-8)
    assert math.remainder(estimate.yaw_rad - yaw, 2 * math.pi) == pytest.approx(0, abs=1e-9)
    assert -math.pi < estimate.yaw_rad <= math.pi


def test_straight_line_limit_has_no_blow_up():
    """Δθ/2 = 9e-5, just inside the series branch of sinc: its h²/6 term (1.4e-9) must be there."""
    metres_per_tick = 2 * math.pi * R / TICKS
    track = metres_per_tick / (2 * 9e-5)
    odom = WheelOdometry(R, track, TICKS)
    odom.update(0, 0, 1.0)
    estimate = odom.update(1_000_000, 1_000_001, 1.0)
    distance = 1_000_000.5 * metres_per_tick
    dtheta = metres_per_tick / track
    assert estimate.x_m == pytest.approx(distance * math.sin(dtheta) / dtheta, rel=1e-14)
    assert estimate.y_m == pytest.approx(distance * 2 * math.sin(dtheta / 2) ** 2 / dtheta, rel=1e-12)
    assert estimate.yaw_rad == pytest.approx(dtheta, rel=1e-12)
    assert odom.update(2_000_000, 2_000_001, 1.0).yaw_rad == estimate.yaw_rad  # Δθ = 0 exactly


def test_twist_from_wheel_rates_uses_the_same_kinematics():
    odom = WheelOdometry.from_robot_params(PARAMS)
    v, omega = odom.twist_from_wheel_rates(10.0, 12.0)
    assert v == pytest.approx(11.0 * R) and omega == pytest.approx(2.0 * R / TRACK)


def test_rebaseline_ignores_a_count_reset_and_reset_pose_keeps_the_baseline():
    odom = odometry()
    drive(odom, 12, 12, 100)
    x_before = odom.estimate.x_m
    odom.rebaseline()
    assert odom.update(0, 0, 0.005).x_m == x_before  # board rebooted: counts back to 0, no jump
    odom.reset_pose(1.0, 2.0, 4.0)
    estimate = odom.update(0, 0, 0.005)
    assert (estimate.x_m, estimate.y_m) == (1.0, 2.0)
    assert estimate.yaw_rad == pytest.approx(4.0 - 2 * math.pi)


@pytest.mark.parametrize('args', [(2**31, 0, 0.01), (0, INT32_MIN - 1, 0.01), (0, 0, 0.0), (0, 0, math.nan),
                                  (0.5, 0, 0.01)])
def test_invalid_samples_are_refused(args):
    odom = odometry()
    with pytest.raises(ValueError):
        odom.update(*args)


@pytest.mark.parametrize('args', [(0.0, 0.6, 1200), (0.08, -0.6, 1200), (0.08, 0.6, 0), (0.08, 0.6, 1200.5),
                                  (math.inf, 0.6, 1200)])
def test_invalid_geometry_is_refused(args):
    with pytest.raises(ValueError):
        WheelOdometry(*args)


def test_an_encoder_step_faster_than_the_wheel_can_turn_is_refused_and_the_pose_kept():
    odometry = WheelOdometry(0.08, 0.6, 1200, max_wheel_rate_rad_s=40.0)
    odometry.update(0, 0, 0.002)
    good = odometry.update(10, 10, 0.002)           # 10 ticks in 2 ms = 26 rad/s: plausible
    with pytest.raises(ImplausibleStep, match='faster than 40 rad/s'):
        odometry.update(10 + 10**9, 10, 0.002)      # a one-sample jump of 1e9 ticks
    assert odometry.estimate.x_m == good.x_m and odometry.refused_steps == 1
    after = odometry.update(30, 30, 0.002)          # the glitch passed: 20 ticks over the 4 ms since
    assert after.x_m == pytest.approx(30 * 2 * math.pi / 1200 * 0.08, rel=1e-12)
    assert after.linear_m_s == pytest.approx(20 * 2 * math.pi / 1200 * 0.08 / 0.004, rel=1e-12)


def test_a_run_of_implausible_steps_rebaselines_without_moving_the_pose():
    odometry = WheelOdometry(0.08, 0.6, 1200, max_wheel_rate_rad_s=40.0, rebaseline_after=3)
    odometry.update(0, 0, 0.002)
    for k in range(3):                              # the counters jumped for good (reset unseen)
        with pytest.raises(ImplausibleStep):
            odometry.update(500_000 + k, 500_000 + k, 0.002)
    assert odometry.forced_rebaselines == 1 and odometry.estimate.x_m == 0.0
    moved = odometry.update(500_002 + 12, 500_002 + 12, 0.002)   # 12 ticks from the new baseline
    assert moved.x_m == pytest.approx(12 * 2 * math.pi / 1200 * 0.08, rel=1e-12)


def test_the_quantisation_slack_keeps_a_real_fast_step():
    odometry = WheelOdometry(0.08, 0.6, 1200, max_wheel_rate_rad_s=40.0)
    odometry.update(0, 0, 0.001)
    limit_ticks = 40.0 * 0.001 / (2 * math.pi / 1200)   # 7.6 ticks in 1 ms
    odometry.update(int(limit_ticks) + 2, 0, 0.001)     # rounding at both ends: still accepted
    assert odometry.refused_steps == 0
