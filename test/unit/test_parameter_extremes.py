"""Every robot and estimator constant at the ends of the range its table accepts builds and runs the
pure cores: no accepted value may crash a node (docs/parameters.md). The start-up fuzz of
test_parameter_fuzz.py lost such a case in CI (state_estimator); hypothesis' 2**512 ≈ 1.34e154 for
robot.slip_regularisation_speed_m_s overflowed its square in sim_stub and state_estimator, a track of
5e-324 divided by zero, σ_k = 1e6 made a fix's NIS negative (math domain error) in the estimator's first
fixes, scale σs of 5e-324 a division by zero at their release; a circle of radius 5e-324 m (the run-time fuzz) took trajectory_publisher down. The ranges now end
where the models stay finite."""
from __future__ import annotations

import math

import numpy as np
import pytest

from wmr_common.parameters import FLOAT, FLOAT_LIST, INT
from wmr_control.estimation.config import ESTIMATOR_PARAMETERS, MIN_SCALE_STD, EstimatorConfig
from wmr_control.estimation.filter import StateEstimator
from wmr_control.estimation.inputs import ImuInput, OdometryInput, PoseFix
from wmr_control.model import ROBOT_PARAMETERS, RobotParams, load_robot_params
from wmr_control.trajectories import ANALYTIC_TRAJECTORIES, discretise, make_trajectory
from wmr_sim_stub.plant import Simulator


def edges(param) -> list:
    """The smallest and largest values the parameter accepts (a list parameter: every element at it)."""
    kind = INT if param.type == INT else FLOAT
    low = param.ge if param.ge is not None else math.nextafter(param.gt, math.inf) if param.gt is not None else None
    high = param.le if param.le is not None else math.nextafter(param.lt, -math.inf) if param.lt is not None else None
    assert low is not None and high is not None, f'{param.name} accepts unbounded numbers'
    values = [int(math.ceil(low)), int(high)] if kind == INT else [float(low), float(high)]
    return [tuple([v] * param.length) if param.type == FLOAT_LIST else v for v in values]


def extreme_cases(params, prefix: str) -> list:
    return [pytest.param(p.name[len(prefix):], value, id=f'{p.name}={value}')
            for p in params if p.type in (FLOAT, FLOAT_LIST, INT) for value in edges(p)]


def run_estimator(robot: RobotParams, config: EstimatorConfig) -> None:
    """Standstill (calibration), then a turn with the IMU and a fix every 0.1 s: the first steps and fixes."""
    estimator = StateEstimator(robot, config)
    for k in range(300):
        t = k * 0.01
        v, w = (0.3, 0.2) if k > 50 else (0.0, 0.0)
        estimator.step(t, OdometryInput(v * t, 0.0, w * t, v, w, 1e-3, 1e-3),
                       ImuInput((0.0, 0.0, w), (0.0, 0.0, robot.gravity_m_s2), (0.0, 0.0), 1e-5, 1e-3))
        if k > 50 and k % 10 == 0:
            estimator.add_fix(t, PoseFix(v * t, 0.0, w * t, (2.5e-3, 0, 0, 0, 2.5e-3, 0, 0, 0, 2.5e-3)))


@pytest.mark.parametrize('name, value', extreme_cases(ROBOT_PARAMETERS, 'robot.'))
def test_a_robot_constant_at_an_end_of_its_range_builds_the_estimator_and_the_simulator(name, value):
    fields = {**load_robot_params().__dict__, name: value}
    try:
        robot = RobotParams(**{k: v for k, v in fields.items() if k in RobotParams.__dataclass_fields__})
    except ValueError:
        return   # refused by a check across the constants (cg below the castor, wheels lighter than half the robot)
    run_estimator(robot, EstimatorConfig())
    simulator = Simulator(robot)
    for _ in range(20):
        simulator.step(0.5, 0.5)


@pytest.mark.parametrize('name, value', extreme_cases(ESTIMATOR_PARAMETERS, 'estimator.'))
def test_an_estimator_constant_at_an_end_of_its_range_runs_the_filter(name, value):
    try:
        config = EstimatorConfig(**{name: value})
    except ValueError:
        return   # refused by a check across the constants (history_s below fix_hold_s)
    run_estimator(load_robot_params(), config)


@pytest.mark.parametrize('mode', ['auto', 'on'])
def test_the_odometry_scales_at_their_smallest_sigma_are_released_and_estimated(mode):
    """The new modes together (§3.15): released at the first fix (any statistic passes 5e-324), both
    scales at MIN_SCALE_STD; a smaller σ is refused with the reason."""
    run_estimator(load_robot_params(), EstimatorConfig(
        odometry_scales=mode, scale_release_chi2=5e-324, scale_test_fixes=1, accel_updates_pose=False,
        distance_scale_std=MIN_SCALE_STD, turn_scale_std=MIN_SCALE_STD))
    with pytest.raises(ValueError, match='turn_scale_std must be 0 .never estimated. or at least 1e-06, got 5e-324'):
        EstimatorConfig(turn_scale_std=5e-324)


SHAPE_CASES = [pytest.param(shape, name, value, id=f'{shape}.{name}={value}')
               for shape, cls in ANALYTIC_TRAJECTORIES.items()
               for case in extreme_cases([p for p in cls.PARAMETERS if p.type == FLOAT and
                                          (p.gt, p.ge, p.lt, p.le).count(None) < 4], '')
               for name, value in [case.values]]


@pytest.mark.parametrize('shape, name, value', SHAPE_CASES)
def test_a_shape_parameter_at_an_end_of_its_range_gives_a_finite_reference(shape, name, value):
    """(Sizes, periods and speeds: the bounded ones; a centre or a heading only moves the shape.)"""
    points = discretise(make_trajectory(shape, **{name: value}, duration_s=2.0), 100.0)
    assert all(np.isfinite(column).all() for column in points)
