"""The §7 RBF compensator: centres, kernels, adaptation towards a known Φ, projection, reset."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wmr_control.rbf import RbfConfig, RbfNetwork, grid_centres, halton_centres, radical_inverse


def test_radical_inverse_known_values():
    assert [radical_inverse(i, 2) for i in range(1, 8)] == [0.5, 0.25, 0.75, 0.125, 0.625, 0.375, 0.875]
    assert radical_inverse(5, 3) == pytest.approx(2 / 3 + 1 / 9)


def test_halton_centres_skip_the_origin_and_fill_the_cube():
    centres = halton_centres(49)
    assert centres.shape == (49, 8)
    # index 1 in bases 2, 3, 5, ... is 1/b, mapped to 2/b - 1
    assert centres[0] == pytest.approx([2 / b - 1 for b in (2, 3, 5, 7, 11, 13, 17, 19)])
    assert np.all(np.abs(centres) < 1) and len({tuple(c) for c in centres}) == 49
    assert np.array_equal(halton_centres(9), centres[:9])


def test_grid_centres_are_block_diagonal_levels():
    centres = grid_centres(9)
    assert centres.shape == (9, 8)
    levels = {(c[0], c[4]) for c in centres}
    assert levels == {(p, q) for p in (-1.0, 0.0, 1.0) for q in (-1.0, 0.0, 1.0)}
    assert np.all(centres[:, :4] == centres[:, :1]) and np.all(centres[:, 4:] == centres[:, 4:5])


@pytest.mark.parametrize('kwargs, message', [
    (dict(kernel_count=0), 'kernel_count'), (dict(kernel_count=2.5), 'kernel_count'),
    (dict(centres='grid', kernel_count=10), 'k²'), (dict(centres='sobol'), 'centres'),
    (dict(mode='partial'), 'mode'), (dict(width=0.0), 'width'), (dict(adaptation_gain=math.nan), 'adaptation_gain'),
])
def test_config_rejects_bad_values_with_the_reason(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RbfConfig(**kwargs)


def network_input(x, y, theta, v, omega, eta_dot, cfg: RbfConfig) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    z = np.array([x / cfg.position_scale_m, y / cfg.position_scale_m, c, s,
                  (v * c - eta_dot * s) / cfg.speed_scale_m_s, (v * s + eta_dot * c) / cfg.speed_scale_m_s,
                  omega / cfg.yaw_rate_scale_rad_s, eta_dot / cfg.lateral_speed_scale_m_s])
    return np.clip(z, -2, 2)


states = st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-4, 4), st.floats(-3, 3), st.floats(-3, 3),
                   st.floats(-0.3, 0.3))


@settings(max_examples=50)
@given(states, st.sampled_from(['halton', 'grid']))
def test_features_are_the_gaussian_kernels_of_the_clipped_input(state, centres):
    cfg = RbfConfig(centres=centres)
    net = RbfNetwork(cfg)
    z = network_input(*state, cfg)
    expected = np.exp(-np.sum((z - net.centres) ** 2, axis=1) / cfg.width ** 2)
    assert net.features(*state) == pytest.approx(expected, rel=1e-9, abs=1e-300)


def simulate_sliding_dynamics(net: RbfNetwork, phi_true, states, k=60.0, dt=0.005):
    """Ṡ = Φ(t) − Φ̂ − kS, Euler at 200 Hz, adaptation each step (deferred by one step as in the controller).

    k = 60 1/s is AFNNDSC's steady reaching gain c3 + c2/φ with the robust set (30 + 30/1). The
    sampled loop needs r_a‖γ‖² dt < k (docs/control_notes.md); here r_a‖γ‖² dt ≈ 24.
    """
    s = [0.0, 0.0]
    history = []
    for i, state in enumerate(states):
        gamma = net.features(*state)
        phi_hat = net.output(gamma)
        phi = phi_true(i * dt)
        history.append((phi, phi_hat))
        net.adapt(gamma, s[0], s[1], dt)
        s = [s[c] + dt * (phi[c] - phi_hat[c] - k * s[c]) for c in (0, 1)]
    return history


def test_adaptation_learns_a_constant_uncertainty():
    net = RbfNetwork(RbfConfig())
    state = (4.0, 1.0, 1.8, 1.0, 0.2, -0.006)
    history = simulate_sliding_dynamics(net, lambda t: (0.3, -0.5), [state] * 4000)
    phi, phi_hat = history[-1]
    assert phi_hat == pytest.approx(phi, rel=0.02)
    assert history[0][1] == (0.0, 0.0)


def test_adaptation_follows_a_slowly_varying_uncertainty_along_a_periodic_path():
    """Φ depends on where the robot is on a circle (the position-indexed memory of §14 risk 7)."""
    dt, rate = 0.005, math.pi / 15
    n = round(60 / dt)
    states = [(5 * math.cos(rate * i * dt), 5 * math.sin(rate * i * dt), rate * i * dt + math.pi / 2,
               math.pi / 3, rate, -0.0067) for i in range(n)]

    def phi_true(t):
        return 0.4 + 0.2 * math.sin(rate * t), -0.3 * math.cos(rate * t)

    history = simulate_sliding_dynamics(RbfNetwork(RbfConfig()), phi_true, states, dt=dt)
    second_lap = history[n // 2:]
    errors = [max(abs(p[0] - h[0]), abs(p[1] - h[1])) for p, h in second_lap]
    amplitude = max(max(abs(p[0]), abs(p[1])) for p, _ in second_lap)
    assert max(errors) < 0.02 * amplitude
    correlation = np.corrcoef([p[1] for p, _ in second_lap], [h[1] for _, h in second_lap])[0, 1]
    assert correlation > 0.999


def reference_adapt(weights, gamma, s_v, s_w, dt, cfg: RbfConfig):
    """§7.3 with the held-input (exponential) solution, clipping after every update: the plain version."""
    s = np.array([s_v, s_w])
    x = cfg.adaptation_gain * cfg.e_modification * np.linalg.norm(s) * dt
    factor = cfg.adaptation_gain * dt * (-math.expm1(-x) / x if x > 0 else 1.0)
    return np.clip(weights * math.exp(-x) + factor * np.outer(gamma, s), -cfg.weight_bound, cfg.weight_bound)


def test_projection_and_scaled_storage_equal_clipping_after_every_update():
    cfg = RbfConfig(kernel_count=9, e_modification=0.02)   # equilibrium γSᵀ/(σ_e‖S‖) beyond the bound
    net = RbfNetwork(cfg)
    rng = np.random.default_rng(4)
    weights = np.zeros((9, 2))
    largest = 0.0
    for i in range(3000):
        burst = i % 500 < 100       # a held state and S that drive weights into the bound, then small random S
        state = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0) if burst else tuple(rng.uniform(-2, 2, 6))
        gamma = net.features(*state)
        s_v, s_w = (3.0, -2.0) if burst else rng.normal(0, 1e-3, 2)
        dt = rng.uniform(0.001, 0.05)
        net.adapt(gamma, s_v, s_w, dt)
        weights = reference_adapt(weights, gamma, s_v, s_w, dt, cfg)
        assert net.weights == pytest.approx(weights, abs=1e-9)
        largest = max(largest, float(np.max(np.abs(net.weights))))
    assert largest == pytest.approx(cfg.weight_bound)   # the projection was active


def test_matches_the_euler_update_for_small_steps():
    cfg = RbfConfig()
    net = RbfNetwork(cfg)
    gamma = net.features(1.0, 2.0, 0.5, 1.0, 0.1, 0.0)
    dt, s = 1e-5, (0.01, -0.02)   # x = r_a σ_e ‖S‖ dt ≈ 1e-4: the two differ by O(x) relative
    net.adapt(gamma, *s, dt)
    net.adapt(gamma, *s, dt)
    euler = np.zeros((cfg.kernel_count, 2))
    for _ in range(2):
        euler += dt * cfg.adaptation_gain * (np.outer(gamma, s) - cfg.e_modification * np.linalg.norm(s) * euler)
    assert net.weights == pytest.approx(euler, rel=1e-4)


@settings(max_examples=50)
@given(st.floats(0.01, 100), st.floats(0.001, 1.0))
def test_e_modification_never_flips_the_sign_of_a_weight(s_size, dt):
    """Euler would: μ̂(1 − r_a σ_e ‖S‖ dt) changes sign once r_a σ_e ‖S‖ dt > 1 (here up to 5e4)."""
    net = RbfNetwork(RbfConfig(kernel_count=9))
    gamma = net.features(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    net.adapt(gamma, 1e-3, 1e-3, 0.01)
    before = net.weights
    net.adapt(np.zeros_like(gamma), s_size, -s_size, dt)     # pure decay
    after = net.weights
    assert np.all(after * before >= 0) and np.all(np.abs(after) <= np.abs(before))


def test_reset_forgets_the_weights():
    net = RbfNetwork(RbfConfig())
    gamma = net.features(1.0, 1.0, 1.0, 1.0, 0.1, 0.0)
    for _ in range(100):
        net.adapt(gamma, 0.5, -0.5, 0.005)
    assert np.abs(net.output(gamma)).max() > 0.1
    net.reset()
    assert net.output(gamma) == (0.0, 0.0) and not net.weights.any()
