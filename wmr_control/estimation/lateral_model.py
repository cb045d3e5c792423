"""The nominal lateral tyre and friction force that predicts the slip (docs/estimation.md §3.1,
docs/model.md §3.4)."""
from __future__ import annotations

import math

from wmr_control.model import RobotParams


class LateralModel:
    """ξ̇ = k Q_η(v, ω, ξ − a ω)/m − ω v and its partial derivatives (model.md §3.4-§3.5, nominal friction)."""

    def __init__(self, robot: RobotParams) -> None:
        self.a = robot.cg_offset_m
        self.L = robot.half_track_m
        self.inv_m = 1.0 / robot.mass_kg
        self.limit = robot.tyre_friction_coefficient * robot.wheel_normal_load_n
        self.c_over_limit = robot.cornering_stiffness_n_per_rad / self.limit
        self.v0_sq = robot.slip_regularisation_speed_m_s ** 2
        self.b_y = robot.viscous_friction[2]
        self.c_y = robot.coulomb_friction[2]
        self.inv_vs = 1.0 / robot.friction_smoothing
        self._constants = (self.L, self.limit, self.c_over_limit, self.v0_sq, self.b_y, self.c_y, self.inv_vs)

    def stiffness_sensitivity_sq(self, v: float, eta_dot: float) -> float:
        """(u sech²u)², u = C_α η̇ / (μ N √(v² + v₀²)) the normalised slip of the tyre model at the axle
        midpoint: the square of ∂(F/μN)/∂ln C_α, how much of the tyre force hangs on the cornering
        stiffness (u² at small slip, zero at rest and in full saturation; docs/estimation.md §3.10)."""
        u = self.c_over_limit * eta_dot / math.sqrt(v * v + self.v0_sq)
        t = math.tanh(u)
        g = u * (1.0 - t * t)
        return g * g

    def force(self, v: float, omega: float, eta_dot: float):
        """Q_η and its partials (∂v, ∂ω, ∂η̇), all per the nominal model (both wheels written out:
        this runs twice per filter step)."""
        L, lim, c, v0_sq, b_y, c_y, inv_vs = self._constants
        v_r, v_l = v + L * omega, v - L * omega
        s_sq_r, s_sq_l = v_r * v_r + v0_sq, v_l * v_l + v0_sq
        s_r, s_l = math.sqrt(s_sq_r), math.sqrt(s_sq_l)
        u_r, u_l = c * eta_dot / s_r, c * eta_dot / s_l
        t_r, t_l = math.tanh(u_r), math.tanh(u_l)
        g_r, g_l = lim * (1.0 - t_r * t_r), lim * (1.0 - t_l * t_l)     # lim·sech²(u)
        du_r, du_l = -u_r * v_r / s_sq_r, -u_l * v_l / s_sq_l          # ∂u/∂v_i
        tc = math.tanh(eta_dot * inv_vs)
        q = -lim * (t_r + t_l) - b_y * eta_dot - c_y * tc
        dq_v = -(g_r * du_r + g_l * du_l)
        dq_w = -L * (g_r * du_r - g_l * du_l)
        dq_e = -c * (g_r / s_r + g_l / s_l) - b_y - c_y * inv_vs * (1.0 - tc * tc)
        return q, dq_v, dq_w, dq_e
