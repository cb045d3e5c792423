"""§15 IMU slip observer against the simulator's true lateral slip speed on the paper's circle."""
from __future__ import annotations

import dataclasses
import math
import statistics

import pytest

from wmr_control.gains import gain_set
from wmr_control.geometry import wrap_angle
from wmr_control.model import load_robot_params, steady_turn_slip_speed
from wmr_control.slip_observer import SlipObserver, SlipObserverConfig
from wmr_control.tracking import ControllerConfig, ReferenceSample, TrackingController
from wmr_sim_stub.plant import SCENARIOS, Simulator

ROBOT = load_robot_params()
PERIOD_S = 0.005
RATE = math.pi / 15
HARD_CAPTURE = gain_set('robust', max_wheel_speed_m_s=5.0)
"""The robust gains without the §4.3 wheel-speed bound in the way: the approach at up to 2.5 m/s is the
harder slip transient (true slip RMS 47 mm/s against 22 mm/s with the 1.6 m/s bound) to test the observer on."""


def circle(t: float) -> ReferenceSample:
    return ReferenceSample(5 * math.cos(RATE * t), 5 * math.sin(RATE * t), wrap_angle(RATE * t + math.pi / 2),
                           math.pi / 3, RATE)


def rms(values) -> float:
    return math.sqrt(statistics.fmean(v * v for v in values))


def observe_circle(robot, scenario='nominal', duration_s=40.0):
    """AFNNDSC on the circle fed with the observer's η̂; returns per-phase errors and the tracking error."""
    sim = Simulator(robot, SCENARIOS[scenario], control_period_s=PERIOD_S)
    controller = TrackingController(robot, ControllerConfig(gains=HARD_CAPTURE))
    observer = SlipObserver(robot)
    phases = {'approach': ([], [], []), 'steady': ([], [], [])}     # observer error, model error, truth
    max_position_error = 0.0
    for k in range(round(duration_s / PERIOD_S)):
        t = k * PERIOD_S
        truth, imu = sim.ground_truth(), sim.imu()
        estimate = observer.update(truth.v, imu.gyro_z, imu.accel_y, PERIOD_S)
        model = steady_turn_slip_speed(robot, truth.v, imu.gyro_z)
        observer_errors, model_errors, true_values = phases['approach' if t < 15 else 'steady']
        observer_errors.append(estimate - truth.lateral_speed)
        model_errors.append(model - truth.lateral_speed)
        true_values.append(truth.lateral_speed)
        reference = circle(t)
        if t >= 30:
            max_position_error = max(max_position_error, math.hypot(truth.x - reference.x, truth.y - reference.y))
        out = controller.step(truth._replace(lateral_speed=estimate), reference, PERIOD_S)
        sim.step(out.torque_left_nm, out.torque_right_nm)
    return phases, max_position_error


@pytest.fixture(scope='module')
def nominal_circle():
    return observe_circle(ROBOT)


def test_steady_estimate_is_the_tyre_model_within_its_own_error(nominal_circle):
    """In steady cornering η̈ = 0, so η̂ = η̇_ss; the linear tyre ignores lateral friction (≈ 11 % high here)."""
    (observer_errors, model_errors, truth) = nominal_circle[0]['steady']
    assert statistics.fmean(truth) == pytest.approx(-0.0067, abs=3e-4)     # §3.7: η̇ ≈ −6.7 mm/s
    assert observer_errors == pytest.approx(model_errors, abs=1e-6)
    assert rms(observer_errors) < 0.15 * rms(truth)


def test_integrated_acceleration_tracks_the_transient_better_than_the_tyre_model(nominal_circle):
    observer_errors, model_errors, truth = nominal_circle[0]['approach']
    assert rms(observer_errors) < 0.4 * rms(model_errors)
    assert rms(observer_errors) < 0.15 * rms(truth)


def test_controller_with_estimated_slip_beats_no_slip_compensation(nominal_circle):
    """No compensation leaves e_n = Δ tan β ≈ 1.9 mm (robust Δ_min = 0.3 m); the estimate removes most of it."""
    assert nominal_circle[1] < 0.5e-3


def test_imu_offset_is_compensated():
    offset_robot = dataclasses.replace(ROBOT, imu_offset_m=(0.2, 0.05, 0.1))
    phases, _ = observe_circle(offset_robot, duration_s=16.0)
    observer_errors, _, truth = phases['approach']
    assert rms(observer_errors) < 0.15 * rms(truth)


def test_accelerometer_bias_gives_a_bounded_error_bias_times_blend_time():
    observer = SlipObserver(ROBOT, SlipObserverConfig(blend_time_constant_s=0.5))
    v, omega, bias = 1.0, 0.2, 0.01
    for _ in range(2000):   # 10 s of steady cornering, η̈ = 0
        estimate = observer.update(v, omega, v * omega + bias, PERIOD_S)
    assert estimate == pytest.approx(steady_turn_slip_speed(ROBOT, v, omega) + bias * 0.5, rel=1e-6)


def test_integrates_a_lateral_acceleration_pulse_with_any_sampling():
    """A short η̈ pulse moves η̂ by its integral (then it decays with T_b), whatever the step sizes."""
    def run(dt):
        observer = SlipObserver(ROBOT, SlipObserverConfig(blend_time_constant_s=100.0))
        observer.update(0.0, 0.0, 0.0, dt)
        t = 0.0
        while t < 0.1 - 1e-12:
            t += dt
            observer.update(0.0, 0.0, 0.5 if t <= 0.05 + 1e-12 else 0.0, dt)
        return observer.lateral_speed

    for dt in (0.001, 0.005, 0.01):
        assert run(dt) == pytest.approx(0.5 * 0.05, rel=2e-3)


def test_bad_samples_are_refused_and_reset_restarts():
    observer = SlipObserver(ROBOT)
    first = observer.update(1.0, 0.3, 0.0, 0.0)             # the first update needs no interval
    assert first == pytest.approx(steady_turn_slip_speed(ROBOT, 1.0, 0.3))
    for args in ((math.nan, 0.3, 0.0, PERIOD_S), (1.0, 0.3, math.inf, PERIOD_S), (1.0, 0.3, 0.0, 0.0)):
        with pytest.raises(ValueError):
            observer.update(*args)
    assert observer.lateral_speed == first
    observer.update(1.0, 0.3, 1.0, PERIOD_S)
    observer.reset()
    assert observer.lateral_speed == 0.0
    assert observer.update(0.5, 0.1, 0.0, 0.0) == pytest.approx(steady_turn_slip_speed(ROBOT, 0.5, 0.1))
    with pytest.raises(ValueError):
        SlipObserverConfig(blend_time_constant_s=0.0)
