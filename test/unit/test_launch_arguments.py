"""Launch-argument names checked against the declared ones, and the reference's frame against the
controller's odometry's (wmr_bringup.launch_arguments)."""
from wmr_bringup.launch_arguments import command_line_names, unknown_arguments_message, world_frame_problem

DECLARED = ['namespace', 'algorithm', 'gain_set', 'trajectory', 'record', 'record_output']


def test_names_come_from_name_value_items_only():
    assert command_line_names(['algorithm:=dsc', 'x', 'seed:=1:=2', 'algorithm:=afdsc', ':=3']) == ['algorithm', 'seed']


def test_declared_and_launch_own_names_pass():
    assert unknown_arguments_message(['algorithm', 'record', 'sigterm_timeout', 'launch-prefix'], DECLARED) == ''


def test_a_misspelt_name_is_reported_with_the_closest_declared_one():
    message = unknown_arguments_message(['algoritm', 'trigger'], DECLARED)
    assert message.startswith("unknown launch arguments 'algoritm' (did you mean 'algorithm'?), 'trigger';")
    assert 'this launch file takes: algorithm, gain_set, namespace, record, record_output, trajectory' in message


def test_a_reference_outside_odom_needs_the_estimator():
    """Without state_estimator the controller's odometry is the wheel odometry, in odom (docs/interfaces.md
    "Controller inputs")."""
    assert world_frame_problem(estimator=False, world_frame='odom') == ''
    assert world_frame_problem(estimator=True, world_frame='map') == ''
    assert world_frame_problem(estimator=False, world_frame='map').startswith('world_frame:=map needs estimator:=true')
