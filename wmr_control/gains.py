"""Controller gain sets `paper` and `robust` (docs/controllers.md §9) and their validation (docs/controllers.md §4.7, §5.3, §15).

A GainSet holds every tuning constant of the kinematic layer (§4), the DSC loop (§5) and the fuzzy
normalisation (§6); the RBF network has its own settings (rbf.RbfConfig). `gain_set(name, **overrides)`
returns a preset with individual fields replaced; every value is checked, bad ones raise ValueError
with the reason.

The discrete loop-gain guard (docs/control_notes.md, "loop-gain guard"): inside the boundary layer
the sliding variable obeys Ṡ = −k S with k = c3 + c2/φ per channel, and with the torque held over
the period T_c the sampled loop is S[k+1] = (1 − k T_c) S[k]; with the one-period actuation delay
of a real node it is S[k+1] = S[k] − k T_c S[k−1], stable for k T_c < 1 and well damped (|z| ≤ 0.71)
for k T_c ≤ 0.5. The guard therefore requires k_max T_c < 0.5, k_max over both channels and over
every gain the algorithm can reach (fuzzy scheduling: c2 = c3 up to 40).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from wmr_common.parameters import FLOAT, FLOAT_LIST, Param, check_fields, require_number
from wmr_control.fuzzy import C23_MAX
from wmr_control.model import RobotParams

LOOP_GAIN_PERIOD_LIMIT = 0.5
"""Largest allowed (c3 + c2/φ)·T_c (docs/controllers.md §15 "below about 0.5/T_c")."""

GAIN_PARAMETERS = tuple(p.prefixed('gains.') for p in (
    Param('c1', FLOAT_LIST, (11.0, 11.0, 11.0), '(c1x, c1y, c1θ) kinematic gains', '1/s', length=3, gt=0),
    Param('c2', FLOAT_LIST, (15.0, 15.0), 'switching gains (v, ω)', length=2, gt=0),
    Param('c3', FLOAT_LIST, (15.0, 15.0), 'proportional reaching gains (v, ω)', '1/s', length=2, gt=0),
    Param('surface_gain', FLOAT_LIST, (10.0, 10.0), 'λ = (λ_x, λ_θ)', '1/s', length=2, gt=0),
    Param('filter_time_constant_s', FLOAT, 0.01, 'T_f of the DSC filter', 's', gt=0),
    Param('boundary_layer', FLOAT_LIST, (0.05, 0.05), 'φ (m/s, rad/s)', length=2, gt=0),
    Param('surface_bound', FLOAT_LIST, (0.5, 1.0), 'Z (m/s, rad/s)', length=2, gt=0),
    Param('catch_up_speed_m_s', FLOAT, 1.5, 'V_fb (at most max_speed_m_s)', 'm/s', gt=0, le=5.0),
    Param('max_speed_m_s', FLOAT, 2.5, 'v_max', 'm/s', gt=0, le=5.0),
    Param('max_wheel_speed_m_s', FLOAT, 1.6, "V_w: bound of each wheel's rim speed |v_c ± L ω_c| in the virtual "
          "control (§4.3; below the speed up to which the drive has its full torque)", 'm/s', gt=0, le=5.0),
    Param('wheel_speed_headroom_m_s', FLOAT, 0.1, 'δ_w: how far beyond a reference faster than V_w the feedback '
          'may ask a wheel (§4.3)', 'm/s', ge=0, le=1.0),
    Param('course_rate_bound_rad_s', FLOAT, 3.0, 'Ω_fb', 'rad/s', gt=0, le=20.0),
    Param('speed_scale_m_s', FLOAT, 1.0, 'v̄ in Δ₀ = v̄ / c1y', 'm/s', gt=0),
    Param('min_lookahead_m', FLOAT, 0.15, 'Δ_min (above the CG offset a)', 'm', gt=0),
    Param('capture_lateral_accel_m_s2', FLOAT, 2.0, 'a_lat', 'm/s²', gt=0),
    Param('lookahead_blend_m', FLOAT, 0.1, 'e_Δ', 'm', gt=0),
    Param('cos_min', FLOAT, 0.3, 'speed fade-out threshold on cos ψ', gt=0, lt=1),
    Param('slip_angle_speed_m_s', FLOAT, 0.1, 'v_β', 'm/s', gt=0),
    Param('slip_angle_time_constant_s', FLOAT, 0.2, 'T_β', 's', gt=0),
    Param('fuzzy_error_scale', FLOAT_LIST, (0.5, 0.5, 0.5), 'E (m, m, rad)', length=3, gt=0),
    Param('fuzzy_rate_scale', FLOAT_LIST, (1.0, 1.0, 1.0), 'Ė (m/s, m/s, rad/s)', length=3, gt=0),
))
"""Every GainSet field, its unit and its range (docs/controllers.md §9); the defaults are the `paper` set's."""


@dataclass(frozen=True)
class GainSet:
    """Tuning constants of docs/controllers.md §9 (GAIN_PARAMETERS: meaning, unit, range); vectors are per
    axis (x, y, θ) or per channel (v, ω)."""

    name: str
    c1: tuple[float, float, float] = (11.0, 11.0, 11.0)
    c2: tuple[float, float] = (15.0, 15.0)
    c3: tuple[float, float] = (15.0, 15.0)
    surface_gain: tuple[float, float] = (10.0, 10.0)
    filter_time_constant_s: float = 0.01
    boundary_layer: tuple[float, float] = (0.05, 0.05)
    surface_bound: tuple[float, float] = (0.5, 1.0)
    catch_up_speed_m_s: float = 1.5
    max_speed_m_s: float = 2.5
    max_wheel_speed_m_s: float = 1.6
    wheel_speed_headroom_m_s: float = 0.1
    course_rate_bound_rad_s: float = 3.0
    speed_scale_m_s: float = 1.0
    min_lookahead_m: float = 0.15
    capture_lateral_accel_m_s2: float = 2.0
    lookahead_blend_m: float = 0.1
    cos_min: float = 0.3
    slip_angle_speed_m_s: float = 0.1
    slip_angle_time_constant_s: float = 0.2
    fuzzy_error_scale: tuple[float, float, float] = (0.5, 0.5, 0.5)
    fuzzy_rate_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)


    def __post_init__(self) -> None:
        check_fields(self, GAIN_PARAMETERS, 'gains.')
        if self.catch_up_speed_m_s > self.max_speed_m_s:
            raise ValueError('gains.catch_up_speed_m_s must not exceed max_speed_m_s')


PRESETS: dict[str, GainSet] = {
    'paper': GainSet('paper'),
    # §9: the same c1, c2, c3 with a 20× wider boundary layer, slower filter, softer surface and longer
    # minimum look-ahead: loop gain 30-80 1/s, the bandwidth noise and delay allow on a real robot.
    'robust': GainSet('robust', boundary_layer=(1.0, 1.0), filter_time_constant_s=0.05,
                      surface_gain=(2.0, 2.0), min_lookahead_m=0.3),
}


def gain_set(name: str, **overrides) -> GainSet:
    """The preset `name` ('paper' | 'robust') with the given fields replaced (and validated)."""
    try:
        preset = PRESETS[name]
    except KeyError:
        raise ValueError(f'unknown gain set {name!r}; known: {", ".join(PRESETS)}') from None
    known = {f.name for f in dataclasses.fields(GainSet)} - {'name'}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f'unknown gain override(s) {unknown}; known: {sorted(known)}')
    return dataclasses.replace(preset, **overrides)


def max_loop_gain_per_s(gains: GainSet, fuzzy_scheduled: bool) -> tuple[float, float]:
    """Largest reachable c3 + c2/φ per channel (v, ω); with fuzzy scheduling c2 = c3 ≤ max singleton."""
    if fuzzy_scheduled:
        return tuple(C23_MAX + C23_MAX / phi for phi in gains.boundary_layer)
    return tuple(c3 + c2 / phi for c2, c3, phi in zip(gains.c2, gains.c3, gains.boundary_layer))


def check_discrete_loop_gain(gains: GainSet, fuzzy_scheduled: bool, control_period_s: float) -> None:
    """Refuse gains whose sampled sliding loop is too fast for the control period (module docstring)."""
    require_number('control_period_s', control_period_s, gt=0)
    limit = LOOP_GAIN_PERIOD_LIMIT / control_period_s
    for channel, k in zip(('v', 'ω'), max_loop_gain_per_s(gains, fuzzy_scheduled)):
        if k >= limit:
            source = f'fuzzy c2 = c3 up to {C23_MAX:g}' if fuzzy_scheduled else 'fixed c2, c3'
            raise ValueError(
                f'gain set {gains.name!r}: the discrete sliding-loop gain c3 + c2/φ reaches {k:.0f} 1/s on the '
                f'{channel} channel ({source}); at a control period of {control_period_s:g} s it must stay below '
                f'{LOOP_GAIN_PERIOD_LIMIT:g}/T_c = {limit:.0f} 1/s (docs/controllers.md §15): use a control rate above '
                f'{k / LOOP_GAIN_PERIOD_LIMIT:.0f} Hz, a wider boundary layer φ or the "robust" set')


def check_for_robot(gains: GainSet, robot: RobotParams) -> None:
    """§4.7: the look-ahead must exceed the CG offset a, or the CG-offset algebraic loop a/Δ ≥ 1 is unstable."""
    if gains.min_lookahead_m <= robot.cg_offset_m:
        raise ValueError(f'gains.min_lookahead_m = {gains.min_lookahead_m:g} m must exceed the CG offset '
                         f'a = {robot.cg_offset_m:g} m (docs/controllers.md §4.7; 3a is the design value)')
