"""DSC dynamic (inner) loop pieces: first-order filter, sliding variable, reaching law (docs/controllers.md §5).

Scalar functions, one channel at a time (v or ω): the controllers call them twice per step, and
plain `math` on floats is several times faster than numpy on 2-vectors (§13).
"""
from __future__ import annotations

import math


def lowpass_step(previous: float, held_input: float, dt_s: float, time_constant_s: float) -> float:
    """Exact step of T ẏ + y = u over dt with u held (§5.1: α_f[k+1] = α[k] + (α_f[k] − α[k]) e^(−dt/T_f)).

    Exact for any dt, so a late step lets the state move further towards the input instead of lagging
    behind it (a constant-period update would leave α_f far from α and α̇_f = (α − α_f)/T_f would spike).
    """
    return held_input + (previous - held_input) * math.exp(-dt_s / time_constant_s)


def along_course_error(e_s: float, e_n: float, psi: float, e_s_dot: float, e_n_dot: float,
                       psi_dot: float) -> tuple[float, float]:
    """ζ_x = e_s cosψ + e_n sinψ and its rate ζ̇_x (§5.2): the position error along the direction of travel."""
    c, s = math.cos(psi), math.sin(psi)
    return (e_s * c + e_n * s,
            e_s_dot * c + e_n_dot * s + psi_dot * (e_n * c - e_s * s))


def surface_position_term(zeta: float, zeta_dot: float, surface_gain: float, bound: float) -> tuple[float, float]:
    """σ_λ = Z tanh(λζ/Z) and σ̇_λ = λ(1 − tanh²(λζ/Z)) ζ̇ (§5.2); S = e2 + σ_λ, bounded by Z."""
    t = math.tanh(surface_gain * zeta / bound)
    return bound * t, surface_gain * (1.0 - t * t) * zeta_dot


def reaching_acceleration(s: float, c2: float, c3: float, boundary_layer: float) -> float:
    """c2 sat(S/φ) + c3 S (§5.3): the boundary-layer replacement of the paper's c2 sgn(S) + c3 S."""
    ratio = s / boundary_layer
    return c2 * (-1.0 if ratio < -1.0 else (1.0 if ratio > 1.0 else ratio)) + c3 * s
