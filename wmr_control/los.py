"""Kinematic (outer) layer shared by DSC, AFDSC and AFNNDSC: course frame, path errors, LOS law (docs/controllers.md §4).

The lateral error cannot be commanded (no input acts sideways), so it is removed through the course
angle χ = θ + β̄, the actual direction of travel: a line-of-sight course offset ψ_r = −atan(e_n/Δ)
steers χ onto the path, and an along-track speed law closes e_s. The output is the virtual control
α = [v_c, ω_c] for the two actuated channels. Errors are actual − reference (the paper's e1 = x1 − x1d).
"""
from __future__ import annotations

import math
from typing import NamedTuple

from wmr_control.geometry import wrap_angle
from wmr_control.gains import GainSet

MIN_REFERENCE_SPEED_M_S = 1e-3
"""v_d' floor of σ(e_s) when ahead of the reference (§4.3)."""


def measured_slip_angle(v: float, eta_dot: float, regularisation_speed_m_s: float) -> float:
    """β_m = atan(η̇ v / (v² + v_β²)) (§4.1): ≈ atan(η̇/v) when moving, → 0 at standstill."""
    return math.atan(eta_dot * v / (v * v + regularisation_speed_m_s * regularisation_speed_m_s))


class PathErrors(NamedTuple):
    """Path-frame errors of §4.2 and the course-frame speeds of §4.1 they were computed from."""

    e_s: float          # along-track error [m]
    e_n: float          # cross-track error [m]
    psi: float          # course error wrap(χ − θ_d) [rad]
    e_s_dot: float
    e_n_dot: float
    psi_dot: float
    s_par: float        # speed along χ [m/s]
    s_perp: float       # speed across χ [m/s]


class LosCourse(NamedTuple):
    """LOS look-ahead and course error of §4.3."""

    lookahead: float    # Δ [m]
    psi_r: float        # LOS course offset [rad]
    psi_r_dot: float
    z: float            # LOS course error wrap(ψ − ψ_r) [rad]
    z_dot: float


class KinematicLayer:
    """§4.2-§4.3 for one gain set; c1 is passed per call because AFDSC schedules it."""

    def __init__(self, gains: GainSet, half_track_m: float) -> None:
        self.half_track = half_track_m
        self.max_wheel_speed = gains.max_wheel_speed_m_s
        self.wheel_speed_headroom = gains.wheel_speed_headroom_m_s
        self.speed_scale = gains.speed_scale_m_s
        self.min_lookahead = gains.min_lookahead_m
        self.inv_capture_accel = 1.0 / gains.capture_lateral_accel_m_s2
        self.inv_blend = 1.0 / gains.lookahead_blend_m
        self.catch_up_speed = gains.catch_up_speed_m_s
        self.max_speed = gains.max_speed_m_s
        self.course_rate_bound = gains.course_rate_bound_rad_s
        self.cos_min = gains.cos_min
        self.inv_cos_min_sq = 1.0 / (gains.cos_min * gains.cos_min)

    @staticmethod
    def path_errors(x: float, y: float, theta: float, v: float, omega: float, eta_dot: float,
                    beta_bar: float, beta_bar_dot: float,
                    x_d: float, y_d: float, theta_d: float, v_d: float, omega_d: float) -> PathErrors:
        """Course frame (§4.1, with the low-passed slip angle β̄) and path-frame errors (§4.2)."""
        cb, sb = math.cos(beta_bar), math.sin(beta_bar)
        s_par = v * cb + eta_dot * sb
        s_perp = eta_dot * cb - v * sb
        ct, st = math.cos(theta_d), math.sin(theta_d)
        dx, dy = x - x_d, y - y_d
        e_s = ct * dx + st * dy
        e_n = ct * dy - st * dx
        psi = wrap_angle(theta + beta_bar - theta_d)
        cp, sp = math.cos(psi), math.sin(psi)
        return PathErrors(e_s, e_n, psi,
                          omega_d * e_n + s_par * cp - s_perp * sp - v_d,
                          -omega_d * e_s + s_par * sp + s_perp * cp,
                          omega + beta_bar_dot - omega_d,
                          s_par, s_perp)

    def base_lookahead(self, c1y: float) -> float:
        """Δ₀ = max(v̄/c1y, Δ_min) (§4.3)."""
        return max(self.speed_scale / c1y, self.min_lookahead)

    def los_course(self, errors: PathErrors, base: float) -> LosCourse:
        """Δ = Δ₀ + capture term, ψ_r, z and their rates (§4.3); Δ's speed dependence is frozen in ψ̇_r."""
        e_n, s_par = errors.e_n, errors.s_par
        capture = s_par * s_par * self.inv_capture_accel
        t = math.tanh(abs(e_n) * self.inv_blend)
        lookahead = base + capture * t
        # e_n ∂Δ/∂e_n = capture (1 − t²) |e_n| / e_Δ  (≥ 0)
        en_dlookahead = capture * (1.0 - t * t) * abs(e_n) * self.inv_blend
        psi_r = -math.atan(e_n / lookahead)
        psi_r_dot = -(lookahead - en_dlookahead) * errors.e_n_dot / (lookahead * lookahead + e_n * e_n)
        return LosCourse(lookahead, psi_r, psi_r_dot, wrap_angle(errors.psi - psi_r), errors.psi_dot - psi_r_dot)

    def virtual_control(self, errors: PathErrors, course: LosCourse, c1x: float, c1theta: float, v_d: float,
                        omega_d: float, eta_dot: float, beta_bar: float, beta_bar_dot: float) -> tuple[float, float]:
        """α = [v_c, ω_c] (§4.3): bounded along-track speed law times the fade-out κ(ψ), LOS course rate,
        within the drive's wheel speed (`bound_wheel_speeds`)."""
        e_s = errors.e_s
        if e_s <= 0.0:   # behind the reference: speed up, at most by V_fb
            feedback = self.catch_up_speed * math.tanh(c1x * e_s / self.catch_up_speed)
        else:            # ahead: slow down, never reverse
            v_floor = max(v_d, MIN_REFERENCE_SPEED_M_S)
            feedback = v_floor * math.tanh(c1x * e_s / v_floor)
        cos_psi = math.cos(errors.psi)
        if cos_psi >= self.cos_min:
            speed_gain = 1.0 / cos_psi
        elif cos_psi > 0.0:
            speed_gain = cos_psi * self.inv_cos_min_sq
        else:
            speed_gain = 0.0
        course_speed = min(max(v_d - feedback, 0.0) * speed_gain, self.max_speed)
        course_rate = omega_d + course.psi_r_dot - self.course_rate_bound * math.tanh(
            c1theta * course.z / self.course_rate_bound)
        return self.bound_wheel_speeds((course_speed - eta_dot * math.sin(beta_bar)) / math.cos(beta_bar),
                                       course_rate - beta_bar_dot, abs(v_d) + self.half_track * abs(omega_d))

    def bound_wheel_speeds(self, v_c: float, omega_c: float, reference_wheel_speed: float = 0.0) -> tuple[float, float]:
        """(v_c, ω_c) with both wheels' rim speeds |v_c ± L ω_c| within V_w, or within the reference's own
        |v_d| + L|ω_d| plus the headroom δ_w where that is larger (the feedback is bounded, never the
        reference; §4.3 "Wheel-speed bound"): the turn keeps priority and the speed gives way, so a hard
        turn slows the robot down instead of asking the outer wheel for a speed the drive cannot reach
        (where it has no torque left to turn)."""
        bound = max(self.max_wheel_speed, reference_wheel_speed + self.wheel_speed_headroom)
        turn_limit = bound / self.half_track
        omega_c = min(max(omega_c, -turn_limit), turn_limit)
        speed_limit = max(bound - self.half_track * abs(omega_c), 0.0)   # ≥ 0 despite round-off
        return min(max(v_c, -speed_limit), speed_limit), omega_c
