"""Issue 10.4: no parameter value of any type, at start-up or at run time, takes a node down.

A property test over random values for every parameter of every node: at start-up the node is built
or refused with a ParameterError (a ValueError: run_nodes prints `error: <reason>`, exit 2); at run
time set_parameters succeeds or fails with a reason, and the node's values stay valid and agree with
its ROS parameters. One real process per node shows the exit code and the message.
"""
import itertools
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from rcl_interfaces.msg import Parameter as RosParameter
from rcl_interfaces.msg import ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.node import Node
from rclpy.parameter import Parameter

from support import ros_executor, spin_until
from wmr_bringup.recorder_node import RecorderNode
from wmr_control.controller_node import ControllerNode
from wmr_control.estimator_node import StateEstimatorNode
from wmr_control.trajectory_node import TrajectoryPublisher
from wmr_hw_bridge.bridge_node import HwBridgeNode
from wmr_hw_bridge.imu_node import ImuDriverNode
from wmr_sim_stub.sim_node import SimStubNode

_serial = itertools.count()

# (node class, the overrides it needs to start here: no serial device, a fresh bag folder)
NODES = {
    'controller': (ControllerNode, lambda tmp: {}),
    'trajectory_publisher': (TrajectoryPublisher, lambda tmp: {}),
    'sim_stub': (SimStubNode, lambda tmp: {}),
    'hw_bridge': (HwBridgeNode, lambda tmp: {'device': str(tmp / 'no_board')}),
    'imu_driver': (ImuDriverNode, lambda tmp: {'device': str(tmp / 'no_imu')}),
    'recorder': (RecorderNode, lambda tmp: {'output': str(tmp / f'bag{next(_serial)}')}),
    'state_estimator': (StateEstimatorNode, lambda tmp: {}),
}

INT64 = st.integers(-2**63, 2**63 - 1)
FLOATS = st.floats(allow_nan=True, allow_infinity=True)
EDGES = st.sampled_from([0, -1, 1, 2, 1e9, -1e9, 0.0, 0.5, 1e-9, float('nan'), float('inf'), '', 'x', 'odom', True,
                         False, [1.0, 2.0, 3.0], [0.0] * 6, [1, 2, 3], ['+x', '+y', '+z'], ['a=b'], [True]])
ROS_VALUES = st.one_of(EDGES, st.booleans(), INT64, FLOATS, st.text(max_size=12),
                       st.lists(st.booleans(), min_size=1, max_size=7), st.lists(INT64, min_size=1, max_size=7),
                       st.lists(FLOATS, min_size=1, max_size=7), st.lists(st.text(max_size=6), min_size=1, max_size=4))
FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                         HealthCheck.too_slow])


@pytest.fixture(autouse=True)
def _cwd_in_tmp_path(tmp_path, monkeypatch):
    """Fuzzed relative paths (the recorder's `output`: a bag folder) land in tmp_path, never in the repo."""
    monkeypatch.chdir(tmp_path)


def build(cls, context, overrides):
    return cls(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def assert_consistent(node):
    """The node's values are valid, and its ROS parameters say the same."""
    schema, values = node.parameters.schema, node.parameters.values
    assert schema.validate(values) == values
    for param in schema.params:
        ros_value = node.get_parameter(param.name).value
        if ros_value is not None:
            assert param.check(ros_value) == values[param.name], param.name


@pytest.mark.parametrize('name', sorted(NODES))
def test_any_start_up_value_starts_the_node_or_is_refused_with_the_reason(name, tmp_path):
    """The examples: robot constants hypothesis drew, which an OverflowError / ZeroDivisionError took
    sim_stub and state_estimator down with (a node without robot.* ignores the override); now refused
    by the table's bounds (test/unit/test_parameter_extremes.py runs the cores at every bound)."""
    cls, required = NODES[name]
    names = [p.name for p in sys.modules[cls.__module__].PARAMETERS.params]
    with ros_executor() as executor:
        @FUZZ
        @given(parameter=st.sampled_from(names), value=ROS_VALUES)
        @example(parameter='robot.slip_regularisation_speed_m_s', value=2.0 ** 512)   # its square overflowed (CI)
        @example(parameter='robot.track_width_m', value=5e-324)                      # divided by zero
        def start(parameter, value):
            try:
                node = build(cls, executor.context, {**required(tmp_path), parameter: value})
            except ValueError as error:   # ParameterError, or a refusal of the node's own (a device path)
                assert str(error), (parameter, value)
                return
            try:
                assert_consistent(node)
            finally:
                node.destroy_node()
        start()


@pytest.mark.parametrize('name', sorted(NODES))
def test_any_run_time_change_is_applied_or_refused_with_the_reason_and_the_node_stays_up(name, tmp_path):
    cls, required = NODES[name]
    with ros_executor() as executor:
        node = build(cls, executor.context, required(tmp_path))
        executor.add_node(node)
        names = [p.name for p in node.parameters.schema.params] + ['use_sim_time']

        @FUZZ
        @given(changes=st.lists(st.tuples(st.sampled_from(names), ROS_VALUES), min_size=1, max_size=3),
               atomically=st.booleans())
        def change(changes, atomically):
            parameters = [Parameter(k, value=v) for k, v in changes]
            results = [node.set_parameters_atomically(parameters)] if atomically else node.set_parameters(parameters)
            for result in results:
                assert result.successful or result.reason
            assert_consistent(node)
        change()
        executor.spin_once(timeout_sec=0.05)   # callbacks still run
        assert_consistent(node)


BAD_START = {   # one wrong type per node: each crashed a node before (issue 10.4) or names a bound (10.3)
    'wmr_control.controller_node': ['gains.max_speed_m_s:=[1.0, 2.0]', 'gains.max_speed_m_s must be'],
    'wmr_control.trajectory_node': ['rate_hz:=fast', 'rate_hz must be a number'],
    'wmr_sim_stub.sim_node': ['seed:=1.5', 'seed must be an integer'],
    'wmr_hw_bridge.bridge_node': ['command_timeout_s:=1000000000.0', 'command_timeout_s must be > 0 and <= 0.5'],
    'wmr_hw_bridge.imu_node': ['orientation_covariance_diagonal:=1.0', 'orientation_covariance_diagonal must be 3'],
    'wmr_bringup.recorder_node': ['topics:=odom', 'topics must be a list of strings'],
    'wmr_control.estimator_node': ['estimator.initial_pose_std:=0.1', 'estimator.initial_pose_std must be 3'],
}


@pytest.mark.parametrize('module', sorted(BAD_START))
def test_a_bad_value_on_the_command_line_exits_2_with_the_reason(module, tmp_path):
    setting, reason = BAD_START[module]
    result = subprocess.run([sys.executable, '-m', module, '--ros-args', '-p', setting,
                             '-p', f'output:={tmp_path / "bag"}'], cwd=tmp_path, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2, result.stderr
    assert f'error: {reason}' in result.stderr and 'Traceback' not in result.stderr, result.stderr


MALFORMED_COMMAND_LINES = {   # rcl refuses these in rclpy.init: each was a traceback, exit 1
    'params file not YAML': (['--params-file', 'bad.yaml'], "Couldn't parse params file"),
    'params file a list': (['--params-file', 'list.yaml'], "Couldn't parse params file"),
    'params file missing': (['--params-file', 'missing.yaml'], 'Error opening YAML file'),
    '-p without a value': (['-p', 'rate_hz'], "Couldn't parse parameter override rule"),
    'unknown ROS argument': (['--foo'], "unknown ROS arguments ['--foo']"),
}


@pytest.mark.parametrize('case', MALFORMED_COMMAND_LINES)
@pytest.mark.parametrize('module', ['wmr_control.controller_node', 'wmr_bringup.recorder_node'])
def test_a_command_line_rcl_refuses_exits_2_with_the_reason(module, case, tmp_path):
    (tmp_path / 'bad.yaml').write_text('controller:\n  ros__parameters:\n    rate_hz: [1,\n')
    (tmp_path / 'list.yaml').write_text('- a\n- b\n')
    arguments, reason = MALFORMED_COMMAND_LINES[case]
    result = subprocess.run([sys.executable, '-m', module, '--ros-args', *arguments], cwd=tmp_path,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert 'error: ' in result.stderr and reason in result.stderr and 'Traceback' not in result.stderr, result.stderr


def test_a_wildcard_params_file_is_judged_like_any_value(tmp_path):
    """`/**` applies to every node: a value of the wrong type in it is refused with the reason, and a name
    no node declares is ignored (rclpy keeps undeclared overrides unused)."""
    (tmp_path / 'all.yaml').write_text('/**:\n  ros__parameters:\n    rate_hz: fast\n    nonexistent: 3\n')
    result = subprocess.run([sys.executable, '-m', 'wmr_control.controller_node', '--ros-args', '--params-file',
                             'all.yaml'], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and 'error: rate_hz must be a number' in result.stderr, result.stderr


@pytest.mark.parametrize('arguments', [['-p', 'use_sim_time:=abc'], ['--params-file', 'all.yaml']],
                         ids=['-p', '/** params file'])
def test_a_use_sim_time_of_another_type_exits_2_with_the_reason(arguments, tmp_path):
    """rclpy's TimeSource declares use_sim_time as a bool in Node.__init__, before the table sees any value:
    a string or an integer for it raised InvalidParameterTypeException out of the node's constructor (a
    traceback, exit 1; found 2026-12-18)."""
    (tmp_path / 'all.yaml').write_text('/**:\n  ros__parameters:\n    use_sim_time: 1\n')
    result = subprocess.run([sys.executable, '-m', 'wmr_control.controller_node', '--ros-args', *arguments],
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "error: Trying to set parameter 'use_sim_time'" in result.stderr, result.stderr
    assert "expecting type 'BOOL'" in result.stderr and 'Traceback' not in result.stderr, result.stderr


@pytest.mark.parametrize('name', sorted(NODES))
def test_a_malformed_parameter_service_request_is_answered_and_the_node_stays_up(name, tmp_path):
    """A ParameterValue of an unknown type (255) in a SetParameters request raised out of rclpy's parameter
    service (`ValueError: 255 is not a valid Parameter.Type`) and ended every node. Now that parameter
    is refused with the reason, the others of the request are answered as usual, an atomic request is
    refused whole, and the node's values still agree with its ROS parameters."""
    cls, required = NODES[name]
    with ros_executor() as executor:
        node = build(cls, executor.context, required(tmp_path))
        client_node = Node('parameter_attacker', context=executor.context)
        executor.add_node(node)
        executor.add_node(client_node)
        service = f'{node.get_fully_qualified_name()}/'
        first = node.parameters.schema.params[0].name
        valid = Parameter('use_sim_time', value=node.get_parameter('use_sim_time').value).to_parameter_msg()  # as it is
        bad = RosParameter(name=first, value=ParameterValue(type=255))

        def call(srv_type, suffix, request):
            client = client_node.create_client(srv_type, service + suffix)
            assert spin_until(executor, client.service_is_ready, timeout_s=30)
            future = client.call_async(request)
            assert spin_until(executor, future.done, timeout_s=30), f'{suffix}: no answer'
            return future.result()

        results = call(SetParameters, 'set_parameters', SetParameters.Request(parameters=[bad, valid])).results
        as_usual = node.set_parameters([Parameter.from_parameter_msg(valid)])[0]   # what the node says to it alone
        assert not results[0].successful and results[1] == as_usual, results
        assert '255 is not a valid Parameter.Type' in results[0].reason
        result = call(SetParametersAtomically, 'set_parameters_atomically',
                      SetParametersAtomically.Request(parameters=[valid, bad])).result
        assert not result.successful and '255' in result.reason
        assert call(GetParameters, 'get_parameters', GetParameters.Request(names=[first])).values
        assert_consistent(node)
