"""The reduced model of docs/model.md §3: derivation identities, energy balance, steady slip."""
import math

import numpy as np
import pytest
import yaml

from wmr_common.config import config_file
from wmr_control import model
from wmr_control.model import RobotParams, load_robot_params

P = load_robot_params()
RNG = np.random.default_rng(7)
STATES = [tuple(RNG.uniform([-2, -2, -0.5], [2, 2, 0.5])) for _ in range(20)]


def test_robot_yaml_gives_the_papers_robot():
    assert (P.mass_kg, P.yaw_inertia_kgm2, P.wheel_radius_m, P.track_width_m) == (13.0, 0.56, 0.08, 0.6)
    assert P.effective_mass_kg == pytest.approx(13.8)
    assert P.yaw_inertia_total_kgm2 == pytest.approx(0.632)
    assert P.yaw_inertia_axle_kgm2 == pytest.approx(0.6645)
    assert P.wheel_normal_load_n == pytest.approx(54.65, abs=0.01)


@pytest.mark.parametrize('theta', [0.0, 0.7, -2.5, math.pi])
def test_velocity_basis_spans_the_constraint_null_space(theta):
    np.testing.assert_allclose(model.constraint_matrix(P, theta) @ model.velocity_basis(P, theta), 0, atol=1e-15)


@pytest.mark.parametrize('theta', [0.0, 0.7, -2.5])
def test_reduced_mass_matrix_is_the_projection_of_M(theta):
    S = model.velocity_basis(P, theta)
    np.testing.assert_allclose(S.T @ model.generalised_mass_matrix(P, theta) @ S, model.reduced_mass_matrix(P),
                               atol=1e-12)


@pytest.mark.parametrize('theta', [0.0, 1.1, -2.0])
@pytest.mark.parametrize('nu', STATES[:4])
def test_reduced_coriolis_is_the_projection_of_the_velocity_terms(theta, nu):
    S, nu = model.velocity_basis(P, theta), np.array(nu)
    q_dot = S @ nu
    projected = S.T @ (model.generalised_mass_matrix(P, theta) @ model.velocity_basis_rate(P, theta, nu[1]) @ nu
                       + model.generalised_coriolis_vector(P, theta, q_dot[2]))
    np.testing.assert_allclose(projected, model.reduced_coriolis_matrix(P, nu[1]) @ nu, atol=1e-12)


def test_input_matrix_is_the_projection_of_B():
    B = np.zeros((6, 2))
    B[4, 0] = B[5, 1] = 1
    np.testing.assert_allclose(model.velocity_basis(P, 0.3).T @ B, model.reduced_input_matrix(P), atol=1e-15)


@pytest.mark.parametrize('omega', [-1.3, 0.0, 0.4])
def test_reduced_coriolis_matrix_is_skew_symmetric(omega):
    C = model.reduced_coriolis_matrix(P, omega)
    np.testing.assert_allclose(C + C.T, 0, atol=1e-15)


@pytest.mark.parametrize('nu', STATES)
def test_state_equation_solves_the_lagrange_form(nu):
    """M̄ν̇ + C̄ν = Q with Q from the separately written §3.4 forces: checks make_body_acceleration."""
    v, w, e = nu
    tau_r, tau_l, k = 0.7, -1.1, (1.7, 0.9, 0.8)
    nu_dot = np.array(model.body_acceleration(P, v, w, e, tau_r, tau_l, *k))
    Q = np.array(model.generalised_forces(P, v, w, e, tau_r, tau_l, *k))
    lhs = model.reduced_mass_matrix(P) @ nu_dot + model.reduced_coriolis_matrix(P, w) @ np.array(nu)
    np.testing.assert_allclose(lhs, Q, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('nu', STATES)
def test_energy_balance(nu):
    """d/dt(½νᵀM̄ν) = νᵀQ: the Coriolis terms do no work (docs/model.md §3.3)."""
    nu = np.array(nu)
    Q = np.array(model.generalised_forces(P, *nu, 0.4, 0.9))
    nu_dot = np.array(model.body_acceleration(P, *nu, 0.4, 0.9))
    assert nu @ model.reduced_mass_matrix(P) @ nu_dot == pytest.approx(nu @ Q, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize('nu', STATES[:5])
def test_actuated_channel_form(nu):
    """ẋ2a = f(ν) + G τ (§3.6), and G⁻¹ inverts G."""
    tau = np.array([0.8, -0.3])
    G = model.input_gain(P)
    np.testing.assert_allclose(G, np.linalg.inv(model.reduced_mass_matrix(P))[:2] @ model.reduced_input_matrix(P),
                               rtol=1e-12)
    np.testing.assert_allclose(G, [[0.906, 0.906], [5.93, -5.93]], atol=5e-3)
    np.testing.assert_allclose(model.input_gain_inverse(P) @ G, np.eye(2), atol=1e-12)
    x2a_dot = model.body_acceleration(P, *nu, *tau)[:2]
    np.testing.assert_allclose(x2a_dot, np.array(model.actuated_drift(P, *nu)) + G @ tau, rtol=1e-12, atol=1e-12)


def test_wheel_acceleration_per_torque_is_the_plants_at_rest():
    """The motor board's observer input (docs/firmware.md "Drive"): at rest (no friction, no tyre force)
    1 N·m on the right wheel accelerates it by `own` and the left wheel by `other`, as the plant says."""
    own, other = model.wheel_acceleration_per_torque(P)
    v_dot, omega_dot, _ = model.body_acceleration(P, 0.0, 0.0, 0.0, 1.0, 0.0)
    r, L = P.wheel_radius_m, P.half_track_m
    assert (v_dot + L * omega_dot) / r == pytest.approx(own, rel=1e-12)
    assert (v_dot - L * omega_dot) / r == pytest.approx(other, rel=1e-12)
    assert own == pytest.approx(33.57, abs=0.01) and other == pytest.approx(-10.93, abs=0.01)


def test_nominal_drift_is_the_drift_without_tyre_force():
    """f̂₀ = f with nominal friction and F_lat = 0: equal when there is no slip-producing speed."""
    v, w = 0.8, 0.0  # ω = 0 and η̇ = 0: no lateral force
    np.testing.assert_allclose(model.nominal_drift(P, v, w, 0.0), model.actuated_drift(P, v, w, 0.0), rtol=1e-12)
    # with slip the true drift has the tyre moment −a F_lat / I''
    v, w, e = 1.0, 0.2, -0.01
    moment = -P.cg_offset_m * model.lateral_tyre_force(P, v, w, e) / P.yaw_inertia_total_kgm2
    assert model.actuated_drift(P, v, w, e)[1] - model.nominal_drift(P, v, w, e)[1] == pytest.approx(moment)


def test_tyre_force_is_linear_for_small_slip_and_saturates():
    v, e = 1.0, 1e-4
    # ≈ −C_α · slip angle per wheel
    assert model.lateral_tyre_force(P, v, 0.0, e) == pytest.approx(-2 * P.cornering_stiffness_n_per_rad * e / math.hypot(v, 0.05), rel=1e-6)
    limit = 2 * P.tyre_friction_coefficient * P.wheel_normal_load_n
    assert model.lateral_tyre_force(P, 0.1, 0.0, 5.0) == pytest.approx(-limit, rel=1e-6)


def test_steady_slip_on_the_papers_circle():
    """§3.7: slip angle ≈ −0.0064 rad, η̇ ≈ −6.7 mm/s on the circle (v = π/3, ω = π/15)."""
    v, w = math.pi / 3, math.pi / 15
    # the linear-tyre, frictionless estimate is 12 % high (−7.5 mm/s): lateral friction takes a share
    assert model.steady_turn_slip_speed(P, v, w) == pytest.approx(-7.46e-3, abs=0.01e-3)
    # the full nonlinear lateral balance m ω v = F_lat − friction, solved by bisection on η̇
    lo, hi = -0.05, 0.0

    def lateral_residual(e):
        return (model.lateral_tyre_force(P, v, w, e) - P.viscous_friction[2] * e
                - P.coulomb_friction[2] * math.tanh(e / P.friction_smoothing) - P.mass_kg * w * v)
    for _ in range(80):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if lateral_residual(mid) > 0 else (lo, mid)
    assert math.atan2(lo, v) == pytest.approx(-0.0064, abs=0.0003)
    assert lo == pytest.approx(-6.7e-3, abs=0.3e-3)


def test_load_rejects_bad_files(tmp_path):
    good = yaml.safe_load(config_file('robot.yaml').read_text())

    def write(robot):
        path = tmp_path / 'robot.yaml'
        path.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'robot': robot}}}))
        return path
    robot = dict(good['/**']['ros__parameters']['robot'])
    with pytest.raises(ValueError, match='wheel_radius_m must be >= 0.001 and <= 10'):
        load_robot_params(write({**robot, 'wheel_radius_m': 0.0}))
    with pytest.raises(ValueError, match='finite'):
        load_robot_params(write({**robot, 'mass_kg': float('nan')}))
    with pytest.raises(ValueError, match="unknown \\['wheel_radius'\\]"):
        load_robot_params(write({**robot, 'wheel_radius': 0.08}))
    with pytest.raises(ValueError, match='missing'):
        load_robot_params(write({k: v for k, v in robot.items() if k != 'mass_kg'}))
    with pytest.raises(ValueError, match='3 finite numbers'):
        load_robot_params(write({**robot, 'viscous_friction': [1.0, 2.0]}))
    (tmp_path / 'bare.yaml').write_text('robot: {}\n')
    with pytest.raises(ValueError, match='ros__parameters'):
        load_robot_params(tmp_path / 'bare.yaml')


def test_mismatch_scaling():
    heavy = P.with_mass_and_inertia_scaled(1.25, 1.25)
    assert (heavy.mass_kg, heavy.yaw_inertia_kgm2) == pytest.approx((16.25, 0.70))
    assert isinstance(heavy, RobotParams) and heavy.wheel_radius_m == P.wheel_radius_m
