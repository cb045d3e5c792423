"""DSC / AFDSC / AFNNDSC controller: contract (faults, reset, dt, guards, layout) and closed-loop figures.

The closed-loop runs use the pure simulator at 200 Hz (RK4 at 1 ms, ZOH torque) with perfect state
feedback and the `robust` gains, and compare with docs/controllers.md §12.1 (robust) and §15. The heavy runs
happen once per module (module-scoped fixtures).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from wmr_control.gains import gain_set
from wmr_control.geometry import PoseTwist, wrap_angle
from wmr_control.model import load_robot_params
from wmr_control.rbf import RbfConfig
from wmr_control.tracking import (ALGORITHMS, SIGNAL_NAMES, ControllerConfig, Fault, ReferenceSample,
                                  TrackingController)
from wmr_sim_stub.plant import SCENARIOS, Simulator

ROBOT = load_robot_params()
PERIOD_S = 0.005

# --- the three references of docs/controllers.md §10 ----------------------------------------------------------

CIRCLE_RATE = math.pi / 15
LINE_ANGLE = math.atan2(5, 3)


def circle(t: float) -> ReferenceSample:
    return ReferenceSample(5 * math.cos(CIRCLE_RATE * t), 5 * math.sin(CIRCLE_RATE * t),
                           wrap_angle(CIRCLE_RATE * t + math.pi / 2), math.pi / 3, CIRCLE_RATE)


def line(t: float) -> ReferenceSample:
    return ReferenceSample(t * math.cos(LINE_ANGLE), 1 + t * math.sin(LINE_ANGLE), LINE_ANGLE, 1.0, 0.0)


def lemniscate(t: float) -> ReferenceSample:
    a, b = math.pi / 10, math.pi / 5
    dx, dy = 4 * a * math.cos(a * t), 2 * b * math.cos(b * t)
    ddx, ddy = -4 * a * a * math.sin(a * t), -2 * b * b * math.sin(b * t)
    speed = math.hypot(dx, dy)
    return ReferenceSample(4 * math.sin(a * t), 2 * math.sin(b * t), math.atan2(dy, dx), speed,
                           (dx * ddy - dy * ddx) / (speed * speed))


# name: (reference, duration s, steady window start s, start pose, noise seed)
TRAJECTORIES = {
    'circle': (circle, 60.0, 30.0, (0.0, 0.0, 0.0), 11),
    'line': (line, 30.0, 15.0, (0.0, 0.0, 0.0), 22),
    'lemniscate': (lemniscate, 40.0, 20.0, (0.0, -0.5, 0.0), 33),
}


@dataclass
class RunMetrics:
    """docs/controllers.md §11 figures over the steady window (max |·| of world errors, e_χ, cross-track e_n)."""

    t_1cm: float
    e_x: float
    e_y: float
    e_theta: float
    e_chi: float
    e_n: float
    peak_torque_nm: float

    @property
    def position(self) -> float:
        return max(self.e_x, self.e_y)


def run_closed_loop(algorithm: str, trajectory: str, scenario: str = 'nominal', gains: str = 'robust',
                    **config) -> RunMetrics:
    reference, duration, window, pose, seed = TRAJECTORIES[trajectory]
    sim = Simulator(ROBOT, scenario=SCENARIOS[scenario], seed=seed, control_period_s=PERIOD_S, initial_pose=pose)
    controller = TrackingController(ROBOT, ControllerConfig(algorithm=algorithm, gains=gain_set(gains),
                                                            control_period_s=PERIOD_S, **config))
    last_far = 0.0
    e_x = e_y = e_theta = e_chi = e_n = peak = 0.0
    for k in range(round(duration / PERIOD_S) + 1):
        t, state, ref = k * PERIOD_S, sim.ground_truth(), reference(k * PERIOD_S)
        out = controller.step(state, ref, PERIOD_S)
        assert out.signals.fault == Fault.NONE
        dx, dy = state.x - ref.x, state.y - ref.y
        if math.hypot(dx, dy) >= 0.01:
            last_far = t
        if t >= window:
            e_x, e_y = max(e_x, abs(dx)), max(e_y, abs(dy))
            e_theta = max(e_theta, abs(wrap_angle(state.yaw - ref.yaw)))
            e_chi = max(e_chi, abs(wrap_angle(state.yaw + math.atan2(state.lateral_speed, state.v) - ref.yaw)))
            e_n = max(e_n, abs(out.signals.e_n_m))
        peak = max(peak, abs(out.torque_left_nm), abs(out.torque_right_nm))
        sim.step(out.torque_left_nm, out.torque_right_nm)
    return RunMetrics(last_far, e_x, e_y, e_theta, e_chi, e_n, peak)


# docs/controllers.md §12.1 "main / robust", nominal case (prototype at 1 kHz; §15: 200 Hz gives the same):
# t_1cm [s] and max(|e_x|, |e_y|) [m] over the steady window. The line's and the lemniscate's t_1cm, and the
# line's AFNNDSC round-off error, are this loop's at 200 Hz with the §4.3 wheel-speed bound (it shortens
# their approach by 0.4-1.6 s; the circle moved by ≤ 0.06 s and no steady-window error changed).
NOMINAL_ROBUST = {
    ('circle', 'dsc'): (7.02, 1.7e-4), ('circle', 'afdsc'): (6.81, 1.4e-4), ('circle', 'afnndsc'): (6.83, 1.8e-5),
    ('line', 'dsc'): (3.58, 1.3e-13), ('line', 'afdsc'): (3.46, 1.7e-13), ('line', 'afnndsc'): (3.46, 1.8e-7),
    ('lemniscate', 'dsc'): (4.12, 2.48e-3), ('lemniscate', 'afdsc'): (4.02, 3.28e-3),
    ('lemniscate', 'afnndsc'): (4.05, 3.45e-3),
}
# §12.3 / §15: circle with friction variation, robust gains, 200 Hz, max error after 30 s: (e_x, e_y).
FRICTION_ROBUST = {'dsc': (1.46e-3, 1.39e-3), 'afdsc': (1.12e-3, 1.08e-3), 'afnndsc': (6.8e-5, 1.0e-4)}


@pytest.fixture(scope='module')
def nominal_runs():
    return {key: run_closed_loop(key[1], key[0]) for key in NOMINAL_ROBUST}


@pytest.fixture(scope='module')
def friction_runs():
    return {algorithm: run_closed_loop(algorithm, 'circle', 'friction') for algorithm in ALGORITHMS}


@pytest.mark.slow
@pytest.mark.parametrize('trajectory, algorithm', list(NOMINAL_ROBUST))
def test_converges_on_each_trajectory_like_the_prototype(nominal_runs, trajectory, algorithm):
    m = nominal_runs[trajectory, algorithm]
    t_1cm, position = NOMINAL_ROBUST[trajectory, algorithm]
    assert m.t_1cm == pytest.approx(t_1cm, abs=0.5)
    assert m.position <= 1.5 * position + 1e-9       # + 1e-9: the line's errors are round-off
    assert m.peak_torque_nm == pytest.approx(ROBOT.torque_limit_nm)   # the approach saturates (§14 finding 6)


def test_heading_settles_at_the_slip_angle_while_the_course_is_exact(nominal_runs):
    """§3.7: on the circle e_θ → −β ≈ 0.0064 rad (it cannot vanish while the wheels slip); e_χ → 0."""
    for algorithm in ALGORITHMS:
        m = nominal_runs['circle', algorithm]
        assert m.e_theta == pytest.approx(0.00637, abs=2e-4)
        assert m.e_chi < 1e-5


@pytest.mark.slow
def test_friction_variation_ranking_and_figures_at_200_hz(friction_runs):
    dsc, afdsc, afnndsc = (friction_runs[a] for a in ALGORITHMS)
    assert dsc.e_x > afdsc.e_x > afnndsc.e_x and dsc.e_y > afdsc.e_y > afnndsc.e_y
    for algorithm, (e_x, e_y) in FRICTION_ROBUST.items():
        m = friction_runs[algorithm]
        assert m.e_x <= 1.5 * e_x and m.e_y <= 1.5 * e_y, algorithm
    assert afnndsc.e_x > e_x / 3 and afnndsc.e_y > e_y / 3   # same physics, not a lucky run


@pytest.mark.slow
@pytest.mark.parametrize('rbf', [RbfConfig(kernel_count=9), RbfConfig(kernel_count=49),
                                 RbfConfig(centres='grid'), RbfConfig(mode='full')],
                         ids=['n9', 'n49', 'grid25', 'full'])
def test_network_variants_match_the_prototype_on_the_friction_circle(rbf):
    """§12.2 nrbf / grid / full: all within 6.7e-5 .. 6.8e-5 (e_x) and 9.5e-5 .. 1.0e-4 m (e_y)."""
    m = run_closed_loop('afnndsc', 'circle', 'friction', rbf=rbf)
    assert m.e_x <= 1.5 * 6.8e-5 and m.e_y <= 1.5 * 1.0e-4


@pytest.mark.slow
def test_without_slip_compensation_the_cross_track_error_is_the_lookahead_times_the_slip_angle(nominal_runs):
    """§12.2 noslip: χ = θ, so z = 0 needs ψ_r = β, i.e. e_n = Δ tan β ≈ 0.3 m × 0.0064 rad."""
    m = run_closed_loop('dsc', 'circle', slip_compensation=False)
    assert m.e_n == pytest.approx(gain_set('robust').min_lookahead_m * math.tan(0.00637), rel=0.15)
    assert m.position > 5 * nominal_runs['circle', 'dsc'].position


# --- contract ---------------------------------------------------------------------------------------

START = PoseTwist(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def controller(algorithm='afnndsc', **config) -> TrackingController:
    return TrackingController(ROBOT, ControllerConfig(algorithm=algorithm, **config))


def near_path_inputs(k: int) -> tuple[PoseTwist, ReferenceSample]:
    """A measured state just off the circle reference (unsaturated commands), varying with k."""
    ref = circle(k * PERIOD_S)
    return PoseTwist(ref.x + 0.002, ref.y - 0.001, ref.yaw + 0.003, ref.v + 0.01, ref.omega, -0.006), ref


def test_signal_layout_is_flat_named_and_complete():
    out = controller().step(START, circle(0.0), PERIOD_S)
    assert len(set(SIGNAL_NAMES)) == len(SIGNAL_NAMES) == len(out.signals)
    assert all(isinstance(v, float) for v in out.signals)
    for name in ('e_s_m', 'e_n_m', 'psi_rad', 'z_rad', 'e_x_m', 'e_y_m', 'e_theta_rad', 's_v_m_s', 'alpha_v_m_s',
                 'alpha_f_v_m_s', 'c1_x', 'c2_v', 'c3_omega', 'phi_hat_v_m_s2', 'saturated', 'fault'):
        assert name in SIGNAL_NAMES
    assert out.signals.e_x_m == -5.0 and out.signals.e_y_m == 0.0   # actual − reference


def test_first_step_initialises_the_filter_and_torques_are_clipped():
    for algorithm in ALGORITHMS:
        out = controller(algorithm).step(START, circle(0.0), PERIOD_S)
        s = out.signals
        assert (s.alpha_f_v_m_s, s.alpha_f_omega_rad_s) == (s.alpha_v_m_s, s.alpha_omega_rad_s)
        assert s.saturated == 1.0 and max(abs(s.torque_cmd_left_nm), abs(s.torque_cmd_right_nm)) > ROBOT.torque_limit_nm
        assert max(abs(out.torque_left_nm), abs(out.torque_right_nm)) == ROBOT.torque_limit_nm
        assert out.torque_left_nm == max(-2.5, min(2.5, s.torque_cmd_left_nm))


def test_wheel_torques_are_named_correctly():
    """Left of the path (e_n > 0) the robot must turn right: right wheel torque below the left one."""
    ref = circle(10.0)
    state = PoseTwist(ref.x - 0.05 * math.sin(ref.yaw), ref.y + 0.05 * math.cos(ref.yaw), ref.yaw, ref.v,
                          ref.omega, 0.0)
    out = controller('dsc').step(state, ref, PERIOD_S)
    assert out.signals.e_n_m == pytest.approx(0.05)
    assert out.torque_right_nm < out.torque_left_nm


@pytest.mark.parametrize('bad, fault', [
    (dict(measured=PoseTwist(math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)), Fault.MEASUREMENT_NOT_FINITE),
    (dict(measured=PoseTwist(0.0, 0.0, 0.0, 0.0, math.inf, 0.0)), Fault.MEASUREMENT_NOT_FINITE),
    (dict(reference=ReferenceSample(0.0, 0.0, 0.0, -math.inf, 0.0)), Fault.REFERENCE_NOT_FINITE),
    (dict(dt_s=0.0), Fault.INTERVAL_INVALID), (dict(dt_s=-0.005), Fault.INTERVAL_INVALID),
    (dict(dt_s=math.nan), Fault.INTERVAL_INVALID),
])
def test_bad_inputs_give_zero_torque_a_fault_and_no_state_update(bad, fault):
    faulted, clean = controller(), controller()
    for k in range(400):
        measured, reference = near_path_inputs(k)
        if k == 200:
            args = dict(measured=measured, reference=reference, dt_s=PERIOD_S) | bad
            out = faulted.step(args['measured'], args['reference'], args['dt_s'])
            assert (out.torque_left_nm, out.torque_right_nm) == (0.0, 0.0)
            assert out.signals.fault == fault and out.fault_reason
            assert all(math.isnan(v) for v in out.signals[:-2])
            continue
        # a faulted call is no step: the next interval is the time since the last good step
        dt = 2 * PERIOD_S if k == 201 else PERIOD_S
        a, b = faulted.step(measured, reference, dt), clean.step(measured, reference, dt)
        assert a == b, k
    assert np.array_equal(faulted.weights, clean.weights)


def test_zero_interval_is_accepted_on_the_first_step_only():
    c = controller()
    assert c.step(START, circle(0.0), 0.0).signals.fault == Fault.NONE
    assert c.step(START, circle(0.0), 0.0).signals.fault == Fault.INTERVAL_INVALID


def test_reset_clears_filters_and_weights():
    used, fresh = controller(), controller()
    for k in range(300):
        used.step(*near_path_inputs(k), PERIOD_S)
    assert np.abs(used.weights).max() > 0
    used.reset()
    assert not used.weights.any()
    for k in range(300, 320):
        assert used.step(*near_path_inputs(k), PERIOD_S) == fresh.step(*near_path_inputs(k), PERIOD_S)


def test_adaptation_is_frozen_while_the_torque_saturates():
    c = controller()
    sim = Simulator(ROBOT, SCENARIOS['nominal'], control_period_s=PERIOD_S)
    saturated_steps = 0
    for k in range(400):
        out = c.step(sim.ground_truth(), circle(k * PERIOD_S), PERIOD_S)
        if out.signals.saturated:
            saturated_steps += 1
            weights_before = c.weights
        elif saturated_steps:
            break
        sim.step(out.torque_left_nm, out.torque_right_nm)
    assert saturated_steps > 10 and not weights_before.any()     # nothing learned during the approach
    c.step(sim.ground_truth(), circle((k + 1) * PERIOD_S), PERIOD_S)
    assert c.weights.any()                                        # learning starts after the first free step


def test_a_late_step_follows_the_actual_interval_without_a_torque_jump():
    """50 ms without a step on the lemniscate: the step after the gap, given the actual dt, commands what a
    controller that ran every period commands; given the nominal dt (constant-period formulas) it does not."""
    reference, _, _, pose, _ = TRAJECTORIES['lemniscate']
    sim = Simulator(ROBOT, SCENARIOS['friction'], control_period_s=PERIOD_S, initial_pose=pose)
    every, late, constant = controller(), controller(), controller()
    gap_start, gap = 4000, 10
    for k in range(gap_start + gap + 1):
        state, ref = sim.ground_truth(), reference(k * PERIOD_S)
        out = every.step(state, ref, PERIOD_S)
        if k <= gap_start:
            late.step(state, ref, PERIOD_S)
            constant.step(state, ref, PERIOD_S)
        sim.step(out.torque_left_nm, out.torque_right_nm)

    def jump(o):
        return max(abs(o.torque_left_nm - out.torque_left_nm), abs(o.torque_right_nm - out.torque_right_nm))

    after_gap_actual = late.step(state, ref, gap * PERIOD_S)
    after_gap_nominal = constant.step(state, ref, PERIOD_S)
    assert jump(after_gap_actual) < 0.05                        # N m; torques here are about 0.3-0.6 N m
    assert jump(after_gap_nominal) > 2 * jump(after_gap_actual)


# --- guards -----------------------------------------------------------------------------------------

@pytest.mark.parametrize('algorithm', ALGORITHMS)
def test_paper_gains_are_refused_at_200_hz_and_robust_accepted(algorithm):
    with pytest.raises(ValueError, match=r'c3 \+ c2/φ .* 0.5/T_c = 100 1/s'):
        ControllerConfig(algorithm=algorithm, gains=gain_set('paper'), control_period_s=0.005)
    ControllerConfig(algorithm=algorithm, gains=gain_set('robust'), control_period_s=0.005)


def test_loop_gain_rule_at_1_and_2_khz():
    """DSC paper: 15 + 15/0.05 = 315 1/s < 500; AFDSC/AFNNDSC paper: 40 + 40/0.05 = 840 1/s needs ≥ 1.68 kHz."""
    ControllerConfig(algorithm='dsc', gains=gain_set('paper'), control_period_s=0.001)
    for algorithm in ('afdsc', 'afnndsc'):
        with pytest.raises(ValueError, match='840 1/s'):
            ControllerConfig(algorithm=algorithm, gains=gain_set('paper'), control_period_s=0.001)
        ControllerConfig(algorithm=algorithm, gains=gain_set('paper'), control_period_s=0.0005)
    # robust AFDSC: 40 + 40/1 = 80 1/s, refused at 100 Hz (§15: AFNNDSC degrades there), DSC (30 1/s) accepted
    with pytest.raises(ValueError, match='80 1/s'):
        ControllerConfig(algorithm='afnndsc', control_period_s=0.01)
    ControllerConfig(algorithm='dsc', control_period_s=0.01)


@pytest.mark.parametrize('kwargs, message', [
    (dict(algorithm='pid'), 'unknown algorithm'), (dict(control_period_s=0.0), 'control_period_s'),
    (dict(gains='robust'), 'GainSet'), (dict(slip_compensation=1), 'bool'),
])
def test_config_rejects_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ControllerConfig(**kwargs)


def test_gain_sets_overrides_and_validation():
    robust = gain_set('robust', c2=(10, 12))
    assert robust.c2 == (10.0, 12.0) and robust.boundary_layer == (1.0, 1.0) and robust.filter_time_constant_s == 0.05
    assert gain_set('paper').boundary_layer == (0.05, 0.05) and gain_set('paper').surface_gain == (10.0, 10.0)
    for kwargs, message in [(dict(c1=(1, 2)), '3 finite numbers'), (dict(boundary_layer=(0.0, 1.0)), '> 0'),
                            (dict(cos_min=1.2), 'cos_min'), (dict(bogus=1), 'unknown gain override')]:
        with pytest.raises(ValueError, match=message):
            gain_set('robust', **kwargs)
    with pytest.raises(ValueError, match='unknown gain set'):
        gain_set('fast')
    with pytest.raises(ValueError, match='CG offset'):
        TrackingController(ROBOT, ControllerConfig(gains=gain_set('robust', min_lookahead_m=0.04)))
