"""The launch files (launch/*.launch.py) through a stand-in of the launch API (test/launch_standin).

`launch` and `launch_ros` cannot be installed here (docs/toolchain.md §6), so each file is loaded and its
generate_launch_description() executed by the stand-in with given arguments, against an install
prefix laid out as colcon installs the package (share/wmr/{config,launch}, lib/wmr/<console script>,
the ament index marker). The tests check what `ros2 launch` would start: executables of setup.py's
console_scripts, parameter files of the installed share directory, arguments, conditions and the
namespace; then that every node accepts what its launch file gives it, by constructing it in-process
with the very command line (--ros-args, --params-file ...) the launch would pass. The fixtures
(`prefix`, `standin`, `launch`) are in test/integration/conftest.py.
"""
import importlib
import inspect
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from rclpy.node import Node as RclpyNode
from launch_support import console_scripts
from support import ros_executor

from wmr_bringup.runner import RunOptions, graph_specs

REPO = Path(__file__).resolve().parents[2]
LAUNCH_FILES = ('sim', 'mock_hardware', 'robot', 'tracking')
TRACKING_NODES = ['trajectory_publisher', 'controller']
DEFAULT_NODES = {
    'sim': TRACKING_NODES + ['sim_stub'],
    'mock_hardware': TRACKING_NODES + ['hw_bridge', 'imu_driver', 'state_estimator'],
    'robot': TRACKING_NODES + ['hw_bridge', 'imu_driver', 'state_estimator'],
    'tracking': TRACKING_NODES,
}


def nodes_by_executable(context) -> dict:
    started = [s for s in context.started if hasattr(s, 'executable')]
    by_name = {s.executable: s for s in started}
    assert len(by_name) == len(started), f'an executable started twice: {[s.executable for s in started]}'
    return by_name


def overrides(node) -> dict:
    """The launch file's own values for a node (its parameter dictionaries, merged in order)."""
    merged = {}
    for params in node.parameters:
        if isinstance(params, dict):
            merged.update(params)
    return merged


# what the runner sets per run and a launch leaves to the files or the user: the reference's length,
# the bag's description, the simulator's start condition (the runner also waits for its own monitor)
RUN_SPECIFIC = {'duration_s', 'custom_data', 'wait_for_subscribers'}


def effective_parameters(node) -> dict:
    """Every value a node gets: its parameter files, then its dictionaries, in order."""
    merged = {}
    for params in node.parameters:
        merged.update(params if isinstance(params, dict) else file_parameters(params))
    return merged


def file_parameters(path: Path) -> dict:
    """The parameters of a ROS parameter file, flattened to dotted names; it must use the /** wildcard."""
    data = yaml.safe_load(path.read_text())
    assert list(data) == ['/**'], f'{path.name}: parameters must be under the /** wildcard, found {list(data)}'
    flat = {}

    def walk(prefix: str, mapping: dict) -> None:
        for key, value in mapping.items():
            if isinstance(value, dict):
                walk(f'{prefix}{key}.', value)
            else:
                flat[prefix + key] = value
    walk('', data['/**']['ros__parameters'])
    return flat


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_defaults_start_console_scripts_of_the_package_with_installed_parameter_files(launch, prefix, name):
    context = launch(name)
    scripts = console_scripts()
    nodes = nodes_by_executable(context)
    assert sorted(nodes) == sorted(DEFAULT_NODES[name])
    config = prefix / 'share' / 'wmr' / 'config'
    for node in nodes.values():
        assert node.package == 'wmr' and node.executable in scripts
        assert node.executable_path == str(prefix / 'lib' / 'wmr' / node.executable)
        assert node.namespace == '/'
        assert node.parameter_files, f'{node.executable} gets no parameter file'
        for path in node.parameter_files:
            assert path.parent == config and path.is_file(), f'{node.executable}: {path} is not installed config'
            names = file_parameters(path)
            assert path.name == 'robot.yaml' or not any(n.startswith('robot.') for n in names), \
                f'{path.name} sets robot constants: they live only in robot.yaml'
        assert not any(n.startswith('robot.') for n in overrides(node)), 'a launch file sets a robot constant'


def test_the_simulation_runs_in_lockstep_under_sim_time(launch):
    nodes = nodes_by_executable(launch('sim'))
    for name in TRACKING_NODES:
        assert overrides(nodes[name])['use_sim_time'] is True
    assert 'use_sim_time' not in overrides(nodes['sim_stub'])        # the clock's source runs on wall time
    assert overrides(nodes['sim_stub']) == {'scenario': 'friction', 'seed': 0, 'lockstep': True, 'sensor_model': 'ideal',
                                            'localization.rate_hz': 10.0, 'end_after_reference_s': 2.0, 'at_end': 'exit'}
    controller = overrides(nodes['controller'])
    assert controller['trigger'] == 'odom' and controller['slip_source'] == 'odom'
    assert [p.name for p in nodes['controller'].parameter_files] == ['robot.yaml', 'controller.yaml']


def test_the_simulation_is_the_graph_wmr_run_starts(launch):
    """Same nodes, the same clock on each, the same run settings for the same choices (runner.graph_specs)."""
    options = RunOptions(controller='dsc', trajectory='lemniscate', scenario='noise_hi', seed=33, gains='robust')
    nodes = nodes_by_executable(launch('sim', algorithm='dsc', trajectory='lemniscate', scenario='noise_hi', seed='33',
                                       gain_set='robust', record='true', record_output='runs/x'))
    module_of = {name: target.split(':')[0] for name, target in console_scripts().items()}
    specs = {spec.module: spec.parameters for spec in graph_specs(options, 40.0, Path('runs/x'))}
    assert {module_of[name] for name in nodes} == set(specs)
    for name, node in nodes.items():
        runner, launched = specs[module_of[name]], effective_parameters(node)
        assert launched.get('use_sim_time', False) == runner.get('use_sim_time', False), name
        shared = set(runner) & set(launched) - RUN_SPECIFIC
        assert {k: launched[k] for k in shared} == {k: runner[k] for k in shared}, name
    assert overrides(nodes['sim_stub'])['wait_for_subscribers'] == ['joint_states']


def test_the_simulation_with_robot_sensors_is_the_graph_wmr_run_starts(launch):
    """sensors:=robot: sim_stub senses like the robot and state_estimator feeds the controller, as
    `wmr run --sensors robot` (runner.graph_specs) starts them."""
    nodes = nodes_by_executable(launch('sim', sensors='robot'))
    assert sorted(nodes) == sorted(DEFAULT_NODES['sim'] + ['state_estimator'])
    module_of = {name: target.split(':')[0] for name, target in console_scripts().items()}
    specs = {spec.module: spec for spec in graph_specs(RunOptions(sensors='robot', seed=0), 60.0, None)}
    assert {module_of[name] for name in nodes} == set(specs)
    for name, node in nodes.items():
        spec, launched = specs[module_of[name]], effective_parameters(node)
        shared = set(spec.parameters) & set(launched) - RUN_SPECIFIC
        assert {k: launched[k] for k in shared} == {k: spec.parameters[k] for k in shared}, name
        assert {a: b for a, b in node.remappings if a != b} == spec.remappings, name   # identity remaps are none
    assert overrides(nodes['sim_stub'])['sensor_model'] == 'robot'
    assert overrides(nodes['trajectory_publisher'])['start_time_s'] == 1.0
    assert overrides(nodes['state_estimator'])['publish_after_rest_s'] == 0.0   # lockstep: every step answered


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_record_adds_the_recorder_and_only_then(launch, name):
    assert 'recorder' not in nodes_by_executable(launch(name))
    nodes = nodes_by_executable(launch(name, record='true', record_output='runs/one', algorithm='afdsc'))
    assert sorted(nodes) == sorted(DEFAULT_NODES[name] + ['recorder'])
    recorder = overrides(nodes['recorder'])
    assert recorder['output'] == 'runs/one'
    assert 'algorithm=afdsc' in recorder['custom_data'] and 'trajectory=circle' in recorder['custom_data']
    assert recorder['use_sim_time'] is (name == 'sim')
    if name == 'sim':   # the simulator then holds step 0 until the recorder subscribes
        assert overrides(nodes['sim_stub'])['wait_for_subscribers'] == ['joint_states']


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_the_namespace_applies_to_every_node(launch, name):
    for node in nodes_by_executable(launch(name, namespace='robot1')).values():
        assert node.namespace == '/robot1'


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_arguments_reach_the_controller_and_the_reference(launch, name):
    nodes = nodes_by_executable(launch(name, algorithm='dsc', gain_set='paper', trajectory='/tmp/path 1.yaml'))
    controller = overrides(nodes['controller'])
    assert (controller['algorithm'], controller['gain_set']) == ('dsc', 'paper')
    assert overrides(nodes['trajectory_publisher'])['trajectory'] == '/tmp/path 1.yaml'


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_the_wall_clock_graphs_predict_over_the_command_latency_and_the_simulation_does_not(launch, name):
    """docs/controllers.md §16: the controller of mock_hardware and robot predicts its state over the
    measured command latency (an argument); sim (lockstep, and free-running: measured 0) and tracking alone
    do not. One process or two, the controller gets the same value."""
    expected = 0.002 if name in ('mock_hardware', 'robot') else 0.0
    assert overrides(nodes_by_executable(launch(name))['controller'])['command_latency_s'] == expected
    if name in ('mock_hardware', 'robot'):
        assert overrides(nodes_by_executable(launch(name, command_latency_s='0.004'))['controller'])[
            'command_latency_s'] == 0.004
        one = nodes_by_executable(launch(name, one_process='true'))['estimator_controller']
        assert overrides(one)['command_latency_s'] == expected


@pytest.mark.parametrize('arguments, reason', [
    ({'algorithm': 'pid'}, 'Valid options'),
    ({'record': 'yes'}, 'Valid options'),
    ({'scenario': 'ice'}, 'Valid options'),
    ({'at_end': 'stay'}, 'Valid options'),
    ({'board_device': '/dev/ttyACM0'}, "unknown launch argument 'board_device'"),
    ({'algoritm': 'dsc'}, "unknown launch argument 'algoritm' \\(did you mean 'algorithm'\\?\\)"),
    ({'trigger': 'timer'}, "unknown launch argument 'trigger'"),           # fixed by the graph
    ({'use_sim_time': 'false'}, "unknown launch argument 'use_sim_time'"),
])
def test_a_bad_argument_is_refused_before_anything_starts(launch, arguments, reason):
    with pytest.raises(RuntimeError, match=reason):
        launch('sim', **arguments)


FRAME_CASES = [('sim', {}), ('sim', {'sensors': 'robot'}), ('mock_hardware', {}), ('mock_hardware', {'estimator': 'false'}),
               ('mock_hardware', {'one_process': 'true'}), ('robot', {}), ('robot', {'world_frame': 'map'}),
               ('robot', {'world_frame': 'map', 'one_process': 'true'}), ('robot', {'estimator': 'false'}), ('tracking', {})]


@pytest.mark.parametrize('name, arguments', FRAME_CASES)
def test_the_controllers_odometry_is_in_the_references_frame_in_every_graph(launch, name, arguments):
    """docs/interfaces.md "Controller inputs": the controller refuses odometry in another frame than its
    world_frame, so every graph gives it odometry in that frame: the estimate in state_estimator's
    world_frame, or the wheel odometry in `odom` (sim_stub's; hw_bridge's odom_frame_id), and the reference
    in the same frame (trajectory_publisher's frame_id)."""
    nodes = nodes_by_executable(launch(name, **arguments))
    controller = nodes.get('controller') or nodes['estimator_controller']
    world_frame = effective_parameters(controller).get('world_frame', 'odom')
    assert effective_parameters(nodes['trajectory_publisher'])['frame_id'] == world_frame
    if 'estimator_controller' in nodes or ('odom', 'odometry/filtered') in controller.remappings:
        estimator = nodes.get('state_estimator') or controller
        assert effective_parameters(estimator).get('world_frame', 'odom') == world_frame
    elif 'hw_bridge' in nodes:
        assert effective_parameters(nodes['hw_bridge'])['odom_frame_id'] == world_frame
    else:
        assert world_frame == 'odom'   # sim_stub's odom, or whatever publishes it beside tracking.launch.py


def test_a_reference_in_map_without_the_estimator_is_refused_before_anything_starts(launch):
    """The wheel odometry is in `odom`: the controller would refuse it at every step."""
    with pytest.raises(RuntimeError, match="world_frame:=map needs estimator:=true"):
        launch('robot', estimator='false', world_frame='map')


def test_only_the_outermost_file_checks_the_command_line(launch):
    """tracking.launch.py alone refuses sim's arguments; included by sim.launch.py it lets them through."""
    with pytest.raises(RuntimeError, match="unknown launch argument 'scenario'"):
        launch('tracking', scenario='nominal')
    assert 'sim_stub' in nodes_by_executable(launch('sim', scenario='nominal', sigterm_timeout='10'))


TRACKING_ARGUMENTS = {'namespace': '', 'algorithm': 'afnndsc', 'gain_set': 'robust', 'trajectory': 'circle',
                      'record': 'false', 'record_output': None}
SHOW_ARGS = {   # exactly what a user may set, with the defaults that really apply
    'tracking': TRACKING_ARGUMENTS,
    'sim': {'sensors': 'ideal', 'fix_rate_hz': '10.0', **TRACKING_ARGUMENTS, 'scenario': 'friction', 'seed': '0',
            'lockstep': 'true', 'settle_s': '2.0', 'at_end': 'exit'},
    'mock_hardware': {'board_device': '/tmp/wmr-board', 'imu_device': '/tmp/wmr-imu', 'estimator': 'true',
                      'one_process': 'false', 'command_latency_s': '0.002', 'scenario': 'friction', **TRACKING_ARGUMENTS},
    'robot': {'board_device': '/dev/wmr_board', 'imu_device': '/dev/wmr_imu', 'use_imu': 'true', 'estimator': 'true',
              'one_process': 'false', 'slip_source': 'none', 'localization_topic': 'localization/pose',
              'command_latency_s': '0.002', 'world_frame': 'odom', **TRACKING_ARGUMENTS},
}


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_show_args_lists_exactly_the_arguments_a_user_may_set_with_their_true_defaults(standin, prefix, name):
    listed = standin.show_args(prefix / 'share' / 'wmr' / 'launch' / f'{name}.launch.py')
    assert list(listed) == list(SHOW_ARGS[name])
    for argument, default in SHOW_ARGS[name].items():
        # sim includes the tracking half once per sensor model, so launch marks those as conditional
        conditional = name == 'sim' and argument in TRACKING_ARGUMENTS
        if default is not None:
            assert listed[argument] == (default, conditional), argument
    assert listed['record_output'][0].startswith('runs/wmr-')
    for fixed in ('trigger', 'use_sim_time') + (('slip_source',) if name != 'robot' else ()):
        assert fixed not in listed


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_every_process_is_required_its_exit_shuts_the_launch_down(launch, name):
    context = launch(name, record='true', record_output='runs/x')
    assert context.started
    for started in context.started:
        what = getattr(started, 'executable', getattr(started, 'name', '?'))
        assert [type(action).__name__ for action in started.on_exit] == ['Shutdown'], what
        assert what in started.on_exit[0].reason


def test_mock_hardware_links_the_bridge_to_the_mock_board_in_real_time(launch, prefix):
    context = launch('mock_hardware', board_device='/tmp/wmr-test-board', scenario='noise_lo')
    [board] = [s for s in context.started if not hasattr(s, 'executable')]
    assert board.cmd == [str(prefix / 'lib' / 'wmr' / 'mock_board'),
                         '--link', '/tmp/wmr-test-board', '--scenario', 'noise_lo', '--imu-link', '/tmp/wmr-imu',
                         '--ground-truth', '--namespace=']
    nodes = nodes_by_executable(context)
    assert overrides(nodes['hw_bridge']) == {'device': '/tmp/wmr-test-board'}
    assert [p.name for p in nodes['hw_bridge'].parameter_files] == ['robot.yaml', 'motor.yaml', 'hw_bridge.yaml']
    controller = overrides(nodes['controller'])
    assert (controller['trigger'], controller['slip_source'], controller['use_sim_time']) == ('timer', 'odom', False)
    assert nodes['controller'].remappings == (('odom', 'odometry/filtered'),)
    assert overrides(nodes['state_estimator'])['use_imu'] is True        # the board's emulated HWT901B
    assert overrides(nodes['imu_driver'])['device'] == '/tmp/wmr-imu'
    raw = overrides(nodes_by_executable(launch('mock_hardware', estimator='false'))['controller'])
    assert raw['slip_source'] == 'none'


def test_robot_uses_the_devices_given_and_the_imu_only_when_asked(launch):
    nodes = nodes_by_executable(launch('robot', board_device='/dev/serial/by-id/usb-x-if00', imu_device='/dev/ttyTHS1',
                                       slip_source='imu'))
    assert overrides(nodes['hw_bridge'])['device'] == '/dev/serial/by-id/usb-x-if00'
    assert overrides(nodes['imu_driver'])['device'] == '/dev/ttyTHS1'
    controller = overrides(nodes['controller'])
    # the estimator is on: the controller tracks its estimate, whatever slip_source says
    assert (controller['trigger'], controller['slip_source'], controller['use_sim_time']) == ('timer', 'odom', False)
    assert nodes['controller'].remappings == (('odom', 'odometry/filtered'),) and controller['use_imu'] is False
    # the estimate only after a 1 s standstill (its calibration): the controller holds the robot still until then
    assert overrides(nodes['state_estimator'])['publish_after_rest_s'] == 1.0
    mock = nodes_by_executable(launch('mock_hardware'))
    assert overrides(mock['state_estimator'])['publish_after_rest_s'] == 1.0
    raw = nodes_by_executable(launch('robot', estimator='false', slip_source='imu'))
    assert 'state_estimator' not in raw and overrides(raw['controller'])['slip_source'] == 'imu'
    assert raw['controller'].remappings == ()
    assert overrides(nodes_by_executable(launch('robot', estimator='false'))['controller'])['slip_source'] == 'none'
    without_imu = nodes_by_executable(launch('robot', use_imu='false'))
    assert 'imu_driver' not in without_imu and overrides(without_imu['state_estimator'])['use_imu'] is False
    fixes = nodes_by_executable(launch('robot', localization_topic='amcl_pose'))['state_estimator']
    assert fixes.remappings == (('localization/pose', 'amcl_pose'),) and overrides(fixes)['world_frame'] == 'odom'
    in_map = nodes_by_executable(launch('robot', localization_topic='amcl_pose', world_frame='map'))
    # AMCL's fixes in map: the estimate and the reference in map, wheel odometry still in odom (odom_frame's default)
    assert overrides(in_map['state_estimator'])['world_frame'] == 'map'
    assert overrides(in_map['trajectory_publisher'])['frame_id'] == 'map'
    assert overrides(in_map['controller'])['world_frame'] == 'map'      # it takes the reference in map
    with pytest.raises(RuntimeError, match='Valid options'):
        launch('robot', slip_source='odom')    # wheel odometry cannot see lateral slip


@pytest.mark.parametrize('name', ['robot', 'mock_hardware'])
def test_one_process_runs_the_estimator_and_the_controller_in_one(launch, name):
    """one_process:=true: estimator_controller instead of state_estimator + controller, with the files
    and values of both (the controller's estimator wiring is the executable's own)."""
    two = nodes_by_executable(launch(name, algorithm='dsc', localization_topic='amcl_pose') if name == 'robot'
                              else launch(name, algorithm='dsc'))
    one = nodes_by_executable(launch(name, algorithm='dsc', one_process='true', localization_topic='amcl_pose')
                              if name == 'robot' else launch(name, algorithm='dsc', one_process='true'))
    assert sorted(one) == sorted(set(two) - {'state_estimator', 'controller'} | {'estimator_controller'})
    composed = one['estimator_controller']
    assert [p.name for p in composed.parameter_files] == ['robot.yaml', 'controller.yaml', 'estimator.yaml']
    assert composed.remappings == two['state_estimator'].remappings
    merged = overrides(composed)
    assert merged == {**overrides(two['state_estimator']),
                      **{k: v for k, v in overrides(two['controller']).items() if k not in ('use_imu', 'slip_source')}}
    assert merged['use_imu'] is True and merged['algorithm'] == 'dsc'
    assert 'estimator_controller' not in nodes_by_executable(launch(name, estimator='false', one_process='true'))


def make_nodes(executable: str):
    """What builds the console script's nodes: its module's `make_nodes` (several nodes in one process), or
    the one rclpy Node subclass the module defines; called with the node's cli_args and context, it gives a list."""
    module = importlib.import_module(console_scripts()[executable].split(':')[0])
    if hasattr(module, 'make_nodes'):
        return module.make_nodes
    [cls] = [c for _, c in inspect.getmembers(module, inspect.isclass)
             if issubclass(c, RclpyNode) and c.__module__ == module.__name__]
    return lambda **kwargs: [cls(**kwargs)]


CASES = [('sim', {}), ('sim', {'record': 'true', 'namespace': 'robot1'}), ('mock_hardware', {'record': 'true'}),
         ('sim', {'sensors': 'robot', 'fix_rate_hz': '0'}),
         ('robot', {'namespace': 'robot1', 'slip_source': 'imu', 'estimator': 'false'}),
         ('robot', {'record': 'true', 'use_imu': 'false'}), ('mock_hardware', {'one_process': 'true'}),
         ('mock_hardware', {'command_latency_s': '0.01'}),
         ('robot', {'one_process': 'true', 'namespace': 'robot1', 'use_imu': 'false', 'world_frame': 'map'}),
         ('tracking', {'algorithm': 'afdsc', 'gain_set': 'robust', 'trajectory': 'room'})]


@pytest.mark.integration
@pytest.mark.parametrize('name, arguments', CASES)
def test_every_node_accepts_the_parameters_its_launch_file_gives(launch, tmp_path, name, arguments):
    """Each node is built in-process from the command line the launch would run: a parameter name the
    node does not declare, a value of the wrong type or an invalid value fails here."""
    if arguments.get('record') == 'true':
        arguments = {**arguments, 'record_output': str(tmp_path / 'bag')}
    context = launch(name, **arguments)
    with ros_executor() as executor:
        for started in nodes_by_executable(context).values():
            command = started.command(tmp_path)
            nodes = make_nodes(started.executable)(context=executor.context, cli_args=command[1:])
            for node in nodes:
                executor.add_node(node)
                assert node.get_namespace() == started.namespace
            undeclared = sorted(n for n in effective_parameters(started) if not any(node.has_parameter(n) for node in nodes))
            assert not undeclared, f'{started.executable} does not declare {undeclared}'
            for parameter, value in overrides(started).items():
                declaring = [node for node in nodes if node.has_parameter(parameter)]
                if len(nodes) > 1 and parameter in ('use_imu', 'slip_source'):   # the estimator's; the controller's are fixed
                    declaring = [node for node in declaring if node.get_name() == 'state_estimator']
                assert declaring and all(node.get_parameter(parameter).value == value for node in declaring), \
                    (started.executable, parameter)
            if len(nodes) > 1:   # estimator_controller: the controller on the estimate, without an IMU of its own
                controller = next(node for node in nodes if node.get_name() == 'controller')
                assert controller.get_parameter('use_imu').value is False
                assert controller.get_parameter('slip_source').value == 'odom'
                assert controller.resolve_topic_name('odom') == f'{started.namespace.rstrip("/")}/odometry/filtered'
                assert nodes[0].resolve_topic_name('odom') == f'{started.namespace.rstrip("/")}/odom'


@pytest.mark.integration
def test_the_mock_board_process_accepts_its_command_line(launch, tmp_path):
    link = tmp_path / 'board'
    [board] = [s for s in launch('mock_hardware', board_device=str(link)).started if not hasattr(s, 'executable')]
    process = subprocess.Popen(board.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 30
    while not link.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    output = process.communicate(timeout=15)[0]
    assert output.splitlines()[:1] == [str(link)], output   # (a refused argument: argparse's usage, exit 2)


def test_the_launch_files_offer_the_registries_choices(launch):
    """docs/extending.md: a controller, gain set or scenario added to its registry is offered by every launch file."""
    from wmr_control.gains import PRESETS
    from wmr_control.supervisor import SLIP_SOURCES
    from wmr_control.tracking import ALGORITHMS
    from wmr_sim_stub.plant import SCENARIOS

    registries = {'algorithm': list(ALGORITHMS), 'gain_set': list(PRESETS), 'scenario': list(SCENARIOS)}
    seen = set()
    for name in LAUNCH_FILES:
        for argument in launch(name).declared_arguments.values():
            if argument.name in registries:
                assert argument.choices == registries[argument.name], (name, argument.name)
                seen.add(argument.name)
            elif argument.name == 'slip_source':
                assert set(argument.choices) <= set(SLIP_SOURCES), name
    assert seen == set(registries)
