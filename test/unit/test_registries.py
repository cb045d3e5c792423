"""The registries of controllers, trajectories and scenarios, read by the CLI, runner and nodes (docs/extending.md)."""
import pytest

from wmr_bringup.cli import build_parser
from wmr_bringup.report import LABELS
from wmr_bringup.runner import NODE_NAMES, RunOptions, graph_specs
from wmr_control.controller_node import PARAMETERS as CONTROLLER_PARAMETERS
from wmr_control.tracking import ALGORITHMS, ControllerConfig
from wmr_control.trajectories import TRAJECTORY_NAMES, WaypointPath, takes_duration, trajectory_class
from wmr_sim_stub.plant import SCENARIOS
from wmr_sim_stub.sim_node import PARAMETERS as SIM_PARAMETERS


def choices(parser, command, option):
    sub = next(a for a in parser._actions if a.dest == 'command').choices[command]
    return list(next(a for a in sub._actions if option in a.option_strings).choices)


def test_the_cli_and_the_nodes_offer_the_registries():
    parser = build_parser()
    assert choices(parser, 'run', '--controller') == list(ALGORITHMS)
    assert choices(parser, 'run', '--scenario') == list(SCENARIOS) == list(SIM_PARAMETERS.by_name['scenario'].choices)
    assert list(CONTROLLER_PARAMETERS.by_name['algorithm'].choices) == list(ALGORITHMS)
    assert set(LABELS) == set(ALGORITHMS)


@pytest.mark.parametrize('name', list(ALGORITHMS))
def test_each_algorithm_s_flags_reach_the_controller(name):
    config = ControllerConfig(algorithm=name, control_period_s=0.001)
    assert (config.fuzzy_scheduled, config.uses_network) == (ALGORITHMS[name].fuzzy_scheduled,
                                                             ALGORITHMS[name].uses_network)


@pytest.mark.parametrize('name', TRAJECTORY_NAMES)
def test_duration_works_for_every_trajectory(name):
    """--duration shortens or stretches an analytic shape; a waypoint path keeps its own profile and the run
    ends at the duration (runner.run_tracking)."""
    options = RunOptions(controller='dsc', trajectory=name, duration_s=7.5)
    assert takes_duration(name) == (trajectory_class(name) is not WaypointPath)
    trajectory_params = graph_specs(options, 7.5, None)[0].parameters
    if takes_duration(name):
        assert options.reference().duration_s == 7.5 and trajectory_params['duration_s'] == 7.5
    else:
        assert 'duration_s' not in trajectory_params


@pytest.mark.parametrize('sensors', ['ideal', 'robot'])
def test_the_runner_knows_the_name_of_every_node_it_starts(sensors, tmp_path):
    """run_tracking tells its own nodes from a foreign graph's by NODE_NAMES (a node it does not know
    stopped `wmr demo`'s robot-sensor half with a KeyError)."""
    specs = graph_specs(RunOptions(sensors=sensors, record=tmp_path / 'bag'), 10.0, tmp_path / 'bag')
    assert {spec.module for spec in specs} <= set(NODE_NAMES)
