"""AFNNDSC RBF compensator: Gaussian network Φ̂ = μ̂ᵀγ(z) with projected, e-modified adaptation (docs/controllers.md §7).

Inputs (§7.2): z = clip([x/R_w, y/R_w, cosθ, sinθ, ẋ/V_s, ẏ/V_s, ω/Ω_s, η̇/W_s], −2, 2) with (ẋ, ẏ)
the world velocity of A. Kernels γ_i = exp(−‖z − d_i‖²/ψ_w²) at Halton or "diagonal grid" centres.
Adaptation (§7.3): μ̂̇ = r_a(γSᵀ − σ_e‖S‖μ̂), projected onto |μ̂_ij| ≤ μ_max, frozen while the torque
command saturates (anti-windup; the caller decides). numpy is used only for the n×8 kernel evaluation
and the n×2 weights; ‖z − d‖² = ‖z‖² − 2dᵀz + ‖d‖² turns the kernels into one mat-vec.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wmr_common.parameters import FLOAT, INT, STR, Param, check_fields

INPUT_DIMENSION = 8
INPUT_CLIP = 2.0
HALTON_BASES = (2, 3, 5, 7, 11, 13, 17, 19)
CENTRE_LAYOUTS = ('halton', 'grid')
MODES = ('residual', 'full')

RBF_PARAMETERS = tuple(p.prefixed('rbf.') for p in (
    Param('kernel_count', INT, 25, 'n, AFNNDSC kernels (grid: n = k², k >= 2)', ge=1, le=10_000),
    Param('centres', STR, 'halton', 'kernel centre layout', choices=CENTRE_LAYOUTS),
    Param('mode', STR, 'residual', 'residual: Φ = f − f̂₀ + Gτ_d; full: f̂₀ ≡ 0 (the paper\'s eq 45)', choices=MODES),
    Param('width', FLOAT, 1.5, 'ψ_w, kernel width', gt=0),
    Param('adaptation_gain', FLOAT, 5000.0, 'r_a (R = r_a I_n)', gt=0),
    Param('e_modification', FLOAT, 0.1, 'σ_e', gt=0),
    Param('weight_bound', FLOAT, 5.0, 'μ_max', gt=0),
    Param('position_scale_m', FLOAT, 5.0, 'R_w, input scale of the position errors', 'm', gt=0),
    Param('speed_scale_m_s', FLOAT, 1.5, 'V_s, input scale of the speeds', 'm/s', gt=0),
    Param('yaw_rate_scale_rad_s', FLOAT, 1.0, 'Ω_s, input scale of the yaw rate', 'rad/s', gt=0),
    Param('lateral_speed_scale_m_s', FLOAT, 0.05, 'W_s, input scale of the lateral slip speed', 'm/s', gt=0),
))
"""The network's settings (docs/controllers.md §7, §9), checked by RbfConfig and declared by the controller node."""


@dataclass(frozen=True)
class RbfConfig:
    """Network size, centres, mode and adaptation constants (docs/controllers.md §7, §9; defaults as there)."""

    kernel_count: int = 25                      # n
    centres: str = 'halton'                     # 'halton' | 'grid' (grid needs n = k², k ≥ 2)
    mode: str = 'residual'                      # 'residual': Φ = f − f̂₀ + Gτ_d; 'full': f̂₀ ≡ 0
    width: float = 1.5                          # ψ_w
    adaptation_gain: float = 5000.0             # r_a (R = r_a I_n)
    e_modification: float = 0.1                 # σ_e
    weight_bound: float = 5.0                   # μ_max
    position_scale_m: float = 5.0               # R_w
    speed_scale_m_s: float = 1.5                # V_s
    yaw_rate_scale_rad_s: float = 1.0           # Ω_s
    lateral_speed_scale_m_s: float = 0.05       # W_s

    def __post_init__(self) -> None:
        check_fields(self, RBF_PARAMETERS, 'rbf.')
        if self.centres == 'grid':
            side = math.isqrt(self.kernel_count)
            if side * side != self.kernel_count or side < 2:
                raise ValueError(f'rbf.centres = grid needs kernel_count = k² with k >= 2 (9, 25, 49, ...), '
                                 f'got {self.kernel_count}')


def radical_inverse(index: int, base: int) -> float:
    """Van der Corput radical inverse of a non-negative integer (one Halton coordinate, in [0, 1))."""
    result, scale = 0.0, 1.0 / base
    while index:
        index, digit = divmod(index, base)
        result += digit * scale
        scale /= base
    return result


def halton_centres(count: int) -> np.ndarray:
    """Halton points 1..count (index 0, the origin of [0, 1]⁸, is skipped) in bases 2..19, mapped to [−1, 1]⁸."""
    return np.array([[2.0 * radical_inverse(i, b) - 1.0 for b in HALTON_BASES] for i in range(1, count + 1)])


def grid_centres(count: int) -> np.ndarray:
    """k×k "diagonal" centres: position block at level i, velocity block at level j, levels linspace(−1, 1, k)."""
    side = math.isqrt(count)
    levels = np.linspace(-1.0, 1.0, side)
    half = INPUT_DIMENSION // 2
    return np.array([[p] * half + [q] * half for p in levels for q in levels])


class RbfNetwork:
    """Φ̂ = μ̂ᵀγ(z) ∈ R² (v, ω channels) and its adaptation law.

    Per-call numpy overhead, not arithmetic, is the cost here (§13), so the step uses few numpy calls:
    the kernel exponent −‖z − d_i‖²/ψ_w² is one mat-vec of the augmented input [z, 1, ‖z‖²]; μ̂ is
    stored transposed (2×n) and as scale · stored, so the e-modification decay is a float product; the
    ±μ_max projection runs only when a running upper bound of max|μ̂| says a weight may be outside it
    (the result is the same as clipping after every update).
    """

    RESCALE_BELOW = 1e-100

    def __init__(self, config: RbfConfig) -> None:
        self.config = config
        n = config.kernel_count
        self.centres = halton_centres(n) if config.centres == 'halton' else grid_centres(n)
        inv_width_sq = 1.0 / (config.width * config.width)
        self._exponent_matrix = np.hstack([2.0 * inv_width_sq * self.centres,
                                           -inv_width_sq * np.sum(self.centres ** 2, axis=1, keepdims=True),
                                           np.full((n, 1), -inv_width_sq)])
        self._inv_scales = (1.0 / config.position_scale_m, 1.0 / config.speed_scale_m_s,
                            1.0 / config.yaw_rate_scale_rad_s, 1.0 / config.lateral_speed_scale_m_s)
        self._stored = np.zeros((2, n))    # μ̂ᵀ = scale · stored
        self._increment = np.zeros((2, 1))
        self.reset()

    @property
    def weights(self) -> np.ndarray:
        """μ̂ (n×2: columns v, ω channel), a copy."""
        return (self._scale * self._stored).T

    def reset(self) -> None:
        """Forget everything learned (μ̂ = 0)."""
        self._stored.fill(0.0)
        self._scale = 1.0
        self._max_abs_bound = 0.0    # ≥ max|μ̂|

    def features(self, x: float, y: float, theta: float, v: float, omega: float, eta_dot: float) -> np.ndarray:
        """γ(z) for the measured state (§7.2)."""
        inv_r, inv_v, inv_w, inv_e = self._inv_scales
        c, s = math.cos(theta), math.sin(theta)
        z = [x * inv_r, y * inv_r, (v * c - eta_dot * s) * inv_v, (v * s + eta_dot * c) * inv_v,
             omega * inv_w, eta_dot * inv_e]           # cos θ, sin θ need no clipping
        norm_sq = 1.0                                  # cos² θ + sin² θ
        for i in range(6):
            value = z[i]
            if value > INPUT_CLIP:
                z[i] = value = INPUT_CLIP
            elif value < -INPUT_CLIP:
                z[i] = value = -INPUT_CLIP
            norm_sq += value * value
        exponent = self._exponent_matrix.dot([z[0], z[1], c, s, z[2], z[3], z[4], z[5], 1.0, norm_sq])
        return np.exp(exponent, out=exponent)

    def output(self, gamma: np.ndarray) -> tuple[float, float]:
        """Φ̂ = μ̂ᵀγ as (v-channel, ω-channel) accelerations."""
        phi_v, phi_w = self._stored.dot(gamma).tolist()
        return self._scale * phi_v, self._scale * phi_w

    def adapt(self, gamma: np.ndarray, s_v: float, s_w: float, dt_s: float) -> None:
        """Integrate μ̂̇ = r_a(γSᵀ − σ_e‖S‖μ̂) over dt with γ, S held, then project onto ±μ_max (§7.3).

        The held-input solution is used instead of the spec's Euler step: μ̂ e^(−x) + r_a dt φ(x) γSᵀ with
        x = r_a σ_e ‖S‖ dt and φ(x) = (1 − e^(−x))/x. It equals Euler to first order (the spec's
        behaviour at 1 kHz) but cannot overshoot through zero when r_a σ_e ‖S‖ dt > 1 (large S, late step).
        """
        cfg = self.config
        rate = cfg.adaptation_gain * dt_s
        x = rate * cfg.e_modification * math.hypot(s_v, s_w)
        if x > 0.0:
            decay = math.exp(-x)
            rate *= -math.expm1(-x) / x
            self._scale *= decay
            self._max_abs_bound *= decay
        scale, stored, increment = self._scale, self._stored, self._increment
        if scale < self.RESCALE_BELOW:
            stored *= scale
            self._scale = scale = 1.0
        increment[0, 0], increment[1, 0] = rate * s_v / scale, rate * s_w / scale
        stored += increment * gamma
        self._max_abs_bound += rate * max(abs(s_v), abs(s_w))     # γ_i ≤ 1
        bound = cfg.weight_bound
        if self._max_abs_bound > bound:
            limit = bound / scale
            np.minimum(stored, limit, out=stored)
            np.maximum(stored, -limit, out=stored)
            self._max_abs_bound = scale * float(np.abs(stored).max())
