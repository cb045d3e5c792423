"""The §4 kinematic layer: path errors and their rates, LOS course, virtual control, the §4.4 Lyapunov decrease."""
from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from wmr_control.gains import gain_set
from wmr_control.geometry import wrap_angle
from wmr_control.los import KinematicLayer, measured_slip_angle
from wmr_control.model import load_robot_params

GAINS = gain_set('robust')
HALF_TRACK_M = load_robot_params().half_track_m
LAYER = KinematicLayer(GAINS, HALF_TRACK_M)
UNBOUNDED = KinematicLayer(GAINS, HALF_TRACK_M)
UNBOUNDED.max_wheel_speed = math.inf   # §4.2-§4.4 without the §4.3 wheel-speed bound (the schema's 5 m/s still binds)
BASE = LAYER.base_lookahead(11.0)       # Δ₀ of the paper's c1y = 11 (Δ_min binds)


def test_errors_are_actual_minus_reference_in_the_path_frame():
    # reference at the origin heading +y; robot 1 m ahead along the path and 0.2 m to its left (−x)
    e = LAYER.path_errors(-0.2, 1.0, math.pi / 2, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2, 1.0, 0.0)
    assert (e.e_s, e.e_n, e.psi) == pytest.approx((1.0, 0.2, 0.0), abs=1e-12)
    assert e.e_s_dot == pytest.approx(0.0, abs=1e-12) and e.e_n_dot == pytest.approx(0.0, abs=1e-12)


def test_slip_angle_measurement():
    assert measured_slip_angle(0.0, 0.05, 0.1) == 0.0
    assert measured_slip_angle(2.0, -0.02, 0.1) == pytest.approx(math.atan(-0.02 / 2.0), rel=3e-3)


def moving_pair(t, slip):
    """Robot on a kinematic arc with lateral slip, reference on a circle; both exact, for finite differences."""
    v, omega, eta_dot = 1.1, 0.35, slip
    theta = 0.3 + omega * t
    # ṗ = R(θ)[v, η̇] integrated in closed form for constant body velocities
    x = 0.4 + (v * (math.sin(theta) - math.sin(0.3)) + eta_dot * (math.cos(theta) - math.cos(0.3))) / omega
    y = -0.2 + (-v * (math.cos(theta) - math.cos(0.3)) + eta_dot * (math.sin(theta) - math.sin(0.3))) / omega
    rate = 0.2
    ref = (3 * math.cos(rate * t), 3 * math.sin(rate * t), rate * t + math.pi / 2, 3 * rate, rate)
    return (x, y, theta, v, omega, eta_dot), ref


@pytest.mark.parametrize('slip', [0.0, -0.03])
def test_error_rates_are_the_time_derivatives_of_the_errors(slip):
    beta = math.atan(slip / 1.1)   # β̄ equal to the true, constant slip angle (β̄̇ = 0)
    h = 1e-5
    for t in (0.0, 1.3, 4.0):
        def errors(time):
            robot, ref = moving_pair(time, slip)
            return LAYER.path_errors(*robot, beta, 0.0, *ref)

        now, ahead, behind = errors(t), errors(t + h), errors(t - h)
        assert now.e_s_dot == pytest.approx((ahead.e_s - behind.e_s) / (2 * h), abs=1e-6)
        assert now.e_n_dot == pytest.approx((ahead.e_n - behind.e_n) / (2 * h), abs=1e-6)
        assert now.psi_dot == pytest.approx(wrap_angle(ahead.psi - behind.psi) / (2 * h), abs=1e-6)
        assert now.s_perp == pytest.approx(0.0, abs=1e-12)   # β̄ = β: no speed across the course


def test_los_rates_are_the_time_derivatives_of_psi_r_and_z():
    """With |s_∥| constant (Δ's speed dependence is frozen in ψ̇_r) ψ̇_r and ż are exact, capture term included."""
    h = 1e-6
    for t in (0.5, 2.0, 6.0):
        def course(time):
            robot, ref = moving_pair(time, 0.0)
            errors = LAYER.path_errors(*robot, 0.0, 0.0, *ref)
            return errors, LAYER.los_course(errors, BASE)

        (e, now), (_, ahead), (_, behind) = course(t), course(t + h), course(t - h)
        assert abs(e.e_n) > 0.01   # inside the capture region, where ∂Δ/∂e_n matters
        assert now.psi_r_dot == pytest.approx((ahead.psi_r - behind.psi_r) / (2 * h), rel=1e-5, abs=1e-7)
        assert now.z_dot == pytest.approx(wrap_angle(ahead.z - behind.z) / (2 * h), rel=1e-5, abs=1e-7)


def test_lookahead_respects_the_minimum_and_grows_with_the_error():
    def lookahead(e_n, c1y):
        errors = LAYER.path_errors(0.0, e_n, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
        return LAYER.los_course(errors, LAYER.base_lookahead(c1y)).lookahead

    assert lookahead(0.0, 11.0) == pytest.approx(GAINS.min_lookahead_m)        # v̄/c1y = 0.09 < Δ_min
    assert lookahead(0.0, 1.5) == pytest.approx(1.0 / 1.5)                      # fuzzy VS: Δ₀ = v̄/c1y
    assert lookahead(5.0, 11.0) == pytest.approx(GAINS.min_lookahead_m + 1.0 / GAINS.capture_lateral_accel_m_s2)


def virtual_control(e_s=0.0, e_n=0.0, psi=0.0, v=1.0, v_d=1.0, omega_d=0.0, eta_dot=0.0, beta=0.0, beta_dot=0.0,
                    layer=LAYER):
    """α for a robot placed at path errors (e_s, e_n, ψ) from a reference at the origin heading +x."""
    errors = layer.path_errors(e_s, e_n, psi - beta, v, 0.2, eta_dot, beta, beta_dot, 0.0, 0.0, 0.0, v_d, omega_d)
    course = layer.los_course(errors, BASE)
    return layer.virtual_control(errors, course, 11.0, 11.0, v_d, omega_d, eta_dot, beta, beta_dot), errors, course


def test_on_the_path_the_virtual_control_is_the_reference_with_slip_compensated():
    beta, eta_dot, v = -0.01, -0.0104, 1.04
    (v_c, omega_c), errors, course = virtual_control(v=v, v_d=1.0, omega_d=0.2, eta_dot=eta_dot, beta=beta,
                                                     beta_dot=0.05)
    s_par = v_c * math.cos(beta) + eta_dot * math.sin(beta)
    assert s_par == pytest.approx(1.0)                       # realises s_∥ = s_c = v_d
    assert omega_c == pytest.approx(0.2 + course.psi_r_dot - 0.05)  # χ̇_c − β̄̇ with z = 0


def test_speed_law_is_bounded_and_never_reverses():
    for e_s in (-50.0, -1.0, -0.01):
        v_c = virtual_control(e_s=e_s)[0][0]
        assert 1.0 < v_c <= 1.0 + GAINS.catch_up_speed_m_s
    for e_s in (0.01, 1.0, 50.0):
        v_c = virtual_control(e_s=e_s)[0][0]
        assert 0.0 <= v_c < 1.0
    assert virtual_control(e_s=0.0, psi=2.0)[0][0] == 0.0            # pointing away: stop, turn first
    assert virtual_control(e_s=-50.0, psi=0.2, v_d=2.4)[0][0] <= GAINS.max_speed_m_s


def test_speed_fade_out_is_continuous_at_cos_min():
    psi = math.acos(GAINS.cos_min)
    below, above = (virtual_control(psi=psi - 1e-9, v_d=0.5, layer=UNBOUNDED)[0][0],
                    virtual_control(psi=psi + 1e-9, v_d=0.5, layer=UNBOUNDED)[0][0])
    assert below == pytest.approx(0.5 / GAINS.cos_min, rel=1e-6) and above == pytest.approx(below, rel=1e-6)


def on_los_manifold(layer, e_s, e_n, v_d, omega_d):
    """The fixed point ψ = ψ_r(Δ(s_∥)), s_∥ = s_c(ψ) (Δ depends on the speed): errors, α, or None if not found."""
    speed, psi = 1.0, 0.0
    for _ in range(100):
        errors = layer.path_errors(e_s, e_n, psi, speed, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, v_d, omega_d)
        course = layer.los_course(errors, BASE)
        alpha = layer.virtual_control(errors, course, 11.0, 11.0, v_d, omega_d, 0.0, 0.0, 0.0)
        if abs(alpha[0] - speed) < 1e-13 and abs(course.psi_r - psi) < 1e-13:
            break
        speed, psi = alpha[0], course.psi_r
    errors = layer.path_errors(e_s, e_n, psi, speed, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, v_d, omega_d)
    if abs(layer.los_course(errors, BASE).z) < 1e-12 and math.cos(psi) >= GAINS.cos_min:
        return errors, alpha
    return None


@settings(max_examples=300)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.1, 2.0), st.floats(-1.0, 1.0))
def test_position_lyapunov_function_decreases_on_the_los_manifold(e_s, e_n, v_d, omega_d):
    """§4.4: with z = 0, s_∥ = s_c and s_⊥ = 0, V̇_p = e_s ė_s + e_n ė_n ≤ 0 where cos ψ ≥ cos_min."""
    found = on_los_manifold(UNBOUNDED, e_s, e_n, v_d, omega_d)
    assume(found is not None)
    errors = found[0]
    assert e_s * errors.e_s_dot + e_n * errors.e_n_dot <= 1e-12


@settings(max_examples=300)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.1, 2.0), st.floats(-1.0, 1.0))
def test_with_the_wheel_speed_bound_the_cross_track_error_still_decreases(e_s, e_n, v_d, omega_d):
    """§4.3 "Wheel-speed bound": V̇_p = e_s (s_∥ cos ψ − v_d) + e_n s_∥ sin ψ; the cross-track part stays ≤ 0 at
    any bounded speed, and the along-track part can be > 0 only behind the reference (e_s < 0) with the
    bound holding the speed below v_d / cos ψ: the robot falls behind while it turns, and catches up later."""
    found = on_los_manifold(LAYER, e_s, e_n, v_d, omega_d)
    assume(found is not None)
    errors, (v_c, omega_c) = found
    cross_track = e_n * v_c * math.sin(errors.psi)
    along_track = e_s * (v_c * math.cos(errors.psi) - v_d)
    assert cross_track <= 1e-12
    assert e_s * errors.e_s_dot + e_n * errors.e_n_dot == pytest.approx(cross_track + along_track, abs=1e-9)
    if along_track > 1e-12:
        bound = max(GAINS.max_wheel_speed_m_s, v_d + HALF_TRACK_M * abs(omega_d) + GAINS.wheel_speed_headroom_m_s)
        assert e_s < 0 and v_c == pytest.approx(bound - HALF_TRACK_M * abs(omega_c))


@settings(max_examples=500)
@given(st.floats(-20, 20), st.floats(-20, 20))
def test_wheel_speed_bound_keeps_both_wheels_within_it_and_the_turn_first(v_c, omega_c):
    """No wheel is asked beyond V_w; α within the bound is unchanged; the turn keeps priority over the speed."""
    bound = GAINS.max_wheel_speed_m_s
    v_b, omega_b = LAYER.bound_wheel_speeds(v_c, omega_c)
    assert max(abs(v_b + HALF_TRACK_M * omega_b), abs(v_b - HALF_TRACK_M * omega_b)) <= bound + 1e-12
    if abs(v_c) + HALF_TRACK_M * abs(omega_c) <= bound:
        assert (v_b, omega_b) == (v_c, omega_c)
    else:
        assert math.copysign(1.0, v_b) == math.copysign(1.0, v_c) and abs(v_b) <= abs(v_c)
        assert omega_b == (omega_c if HALF_TRACK_M * abs(omega_c) <= bound else math.copysign(bound / HALF_TRACK_M, omega_c))


def test_wheel_speed_bound_slows_a_hard_turn_down():
    # the capture from the circle's centre: 1.75 m/s asked, turning at 3 rad/s (outer wheel 2.65 m/s)
    v_b, omega_b = LAYER.bound_wheel_speeds(1.75, 3.0)
    assert omega_b == 3.0 and v_b == pytest.approx(GAINS.max_wheel_speed_m_s - 0.9)
    assert LAYER.bound_wheel_speeds(1.0, 0.2) == (1.0, 0.2)        # the paper's circle: 1.05 m/s, 0.21 rad/s


def test_wheel_speed_bound_never_cuts_into_the_reference():
    """A reference faster than V_w (the lemniscate's 1.78 m/s rim speed) widens the bound to its own + δ_w."""
    reference = 1.7 + HALF_TRACK_M * 0.5
    assert LAYER.bound_wheel_speeds(1.75, 0.5, reference) == (1.75, 0.5)
    v_b, omega_b = LAYER.bound_wheel_speeds(2.5, 0.5, reference)
    assert omega_b == 0.5 and v_b == pytest.approx(1.7 + GAINS.wheel_speed_headroom_m_s)


def test_default_wheel_speed_bound_is_within_the_drives_full_torque_speed():
    """V_w's default (1.6 m/s) is below the rim speed up to which the 24 V drive (config/motor.yaml, mock_board's
    default bus) still makes the full torque limit, and above the paper circle's outer wheel (1.11 m/s) plus δ_w."""
    from wmr_hw_bridge.motor_model import load_motor_params, wheel_torque_nm  # noqa: PLC0415
    from wmr_sim_stub.board_firmware import DEFAULT_BUS_VOLTAGE_V  # noqa: PLC0415
    robot, motor = load_robot_params(), load_motor_params()
    gear, limit = motor.gear_ratio, robot.torque_limit_nm
    full_torque_rate = ((DEFAULT_BUS_VOLTAGE_V - limit * motor.resistance_ohm / (motor.torque_constant_nm_per_a * gear))
                        / (motor.back_emf_v_s_per_rad * gear))
    assert wheel_torque_nm(motor, DEFAULT_BUS_VOLTAGE_V, full_torque_rate) == pytest.approx(limit)
    assert GAINS.max_wheel_speed_m_s < full_torque_rate * robot.wheel_radius_m          # 1.6 < 1.67 m/s
    circle_outer_wheel = math.pi / 3 + HALF_TRACK_M * math.pi / 15
    assert circle_outer_wheel + GAINS.wheel_speed_headroom_m_s < GAINS.max_wheel_speed_m_s
