"""The tracking half of every graph: trajectory_publisher + controller (+ recorder), and the arguments they share.

Included first by sim.launch.py, mock_hardware.launch.py and robot.launch.py, which set the trigger,
the slip source, the clock and whether state_estimator stands between the sensors and the controller
(`estimator`: the controller's odom is then odometry/filtered, slip_source odom, no IMU of its own;
docs/estimation.md) for their robot through the include's launch arguments (`trigger`, `slip_source`,
`use_sim_time`, `estimator`, `estimator_use_imu`, `one_process`, `start_time_s`, `fix_hold_s`,
`localization_topic`, `world_frame`, `command_latency_s`: not declared here, so `--show-args` does not offer what the including file fixes); on its own it tracks on a timer, on wall time, without a slip estimate, against whatever
publishes `odom` in the namespace. Every node is required: when one exits (a refused parameter, a
crash) the whole launch shuts down. An argument nobody declares is refused before anything starts.
Parameters: config/trajectory.yaml, config/robot.yaml and config/controller.yaml from the installed
share directory, then the arguments (docs/robot.md).
"""
import os
import time

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from wmr_bringup.launch_arguments import reject_unknown_arguments, world_frame_problem
from wmr_control.gains import PRESETS   # the registries (docs/extending.md)
from wmr_control.tracking import ALGORITHMS

BOOLEAN = ['true', 'false']


def text(name):
    """A launch argument passed as a string parameter (not re-read as YAML: paths, file names)."""
    return ParameterValue(LaunchConfiguration(name), value_type=str)


def required(name):
    """on_exit of a node the graph cannot live without: its exit ends the launch."""
    return Shutdown(reason=f'{name} exited: the graph cannot run without it')


def generate_launch_description():
    config = os.path.join(get_package_share_directory('wmr'), 'config')
    namespace = LaunchConfiguration('namespace')
    # set by the including file (launch_arguments); these defaults hold when this file runs alone
    trigger = LaunchConfiguration('trigger', default='timer')
    slip_source = LaunchConfiguration('slip_source', default='none')
    use_sim_time = LaunchConfiguration('use_sim_time', default='false')
    estimator = LaunchConfiguration('estimator', default='false')
    world_frame = ParameterValue(LaunchConfiguration('world_frame', default='odom'), value_type=str)   # reference, fixes, estimate
    # on the wall clock: the step's command acts this much later; the controller predicts the state to then
    # (docs/controllers.md §16); 0 in lockstep
    command_latency = LaunchConfiguration('command_latency_s', default='0.0')
    arguments = [
        DeclareLaunchArgument('namespace', default_value='', description='namespace of every node (e.g. robot1)'),
        DeclareLaunchArgument('algorithm', default_value='afnndsc', choices=list(ALGORITHMS),
                              description='tracking controller'),
        DeclareLaunchArgument('gain_set', default_value='robust', choices=list(PRESETS),
                              description='gain set (paper needs >= 1.7 kHz with the fuzzy schedule: refused at 200 Hz)'),
        DeclareLaunchArgument('trajectory', default_value='circle',
                              description='circle | line | lemniscate | room | corridor | a waypoint YAML file | '
                                          'none (follow plans on `plan`)'),
        DeclareLaunchArgument('record', default_value='false', choices=BOOLEAN,
                              description='record the run to an MCAP bag'),
        DeclareLaunchArgument('record_output', default_value=f'runs/wmr-{time.strftime("%Y%m%d-%H%M%S")}',
                              description='bag folder to create (must not exist or be empty; default: the launch time)'),
    ]

    def check_world_frame(context):
        """The reference's frame must be the controller's odometry's (launch_arguments.world_frame_problem)."""
        problem = world_frame_problem(estimator.perform(context) == 'true',
                                      LaunchConfiguration('world_frame', default='odom').perform(context))
        if problem:
            raise RuntimeError(problem)
        return []

    def estimator_and_controller(context):
        """Behind the estimator the controller reads its estimate and no IMU of its own: two processes, or
        with one_process one (estimator_controller, which fixes those controller parameters itself)."""
        # real time: the IMU is aligned with the odometry to a few ms only; its lateral accelerometer then
        # corrects η̇ but not the pose (docs/estimation.md §3.17); on sim time the two share their stamps
        estimator_parameters = {'use_sim_time': use_sim_time,
                                'estimator.accel_updates_pose': use_sim_time.perform(context) == 'true',
                                'use_imu': LaunchConfiguration('estimator_use_imu', default='true'),
                                'estimator.fix_hold_s': LaunchConfiguration('fix_hold_s', default='0.0'),
                                'publish_after_rest_s': LaunchConfiguration('estimator_rest_s', default='0.0'),
                                'world_frame': world_frame}
        localization = [('localization/pose', LaunchConfiguration('localization_topic', default='localization/pose'))]
        if LaunchConfiguration('one_process', default='false').perform(context) == 'true':
            return [Node(package='wmr', executable='estimator_controller', namespace=namespace, output='screen',
                         on_exit=required('estimator_controller'),
                         parameters=[os.path.join(config, 'robot.yaml'), os.path.join(config, 'controller.yaml'),
                                     os.path.join(config, 'estimator.yaml'),
                                     {'algorithm': LaunchConfiguration('algorithm'),
                                      'gain_set': LaunchConfiguration('gain_set'), 'trigger': trigger,
                                      'command_latency_s': command_latency},
                                     estimator_parameters],
                         remappings=localization)]
        return [controller(None, {'use_imu': False, 'slip_source': 'odom'}, [('odom', 'odometry/filtered')]),
                Node(package='wmr', executable='state_estimator', namespace=namespace, output='screen',
                     on_exit=required('state_estimator'),
                     parameters=[os.path.join(config, 'robot.yaml'), os.path.join(config, 'estimator.yaml'), estimator_parameters],
                     remappings=localization)]

    def controller(condition, extra, remappings):
        return Node(package='wmr', executable='controller', namespace=namespace, output='screen', condition=condition,
                    on_exit=required('controller'),
                    parameters=[os.path.join(config, 'robot.yaml'), os.path.join(config, 'controller.yaml'),
                                {'algorithm': LaunchConfiguration('algorithm'), 'gain_set': LaunchConfiguration('gain_set'),
                                 'trigger': trigger, 'slip_source': slip_source, 'use_sim_time': use_sim_time,
                                 'world_frame': world_frame, 'command_latency_s': command_latency, **extra}],
                    remappings=remappings)

    nodes = [
        Node(package='wmr', executable='trajectory_publisher', namespace=namespace, output='screen',
             on_exit=required('trajectory_publisher'),
             parameters=[os.path.join(config, 'trajectory.yaml'),
                         {'trajectory': text('trajectory'), 'use_sim_time': use_sim_time, 'frame_id': world_frame,
                          'start_time_s': LaunchConfiguration('start_time_s', default='0.0')}]),
        controller(UnlessCondition(estimator), {}, []),
        OpaqueFunction(function=estimator_and_controller, condition=IfCondition(estimator)),
        Node(package='wmr', executable='recorder', namespace=namespace, output='screen',
             condition=IfCondition(LaunchConfiguration('record')), on_exit=required('recorder'),
             parameters=[{'output': text('record_output'), 'discovery_period_s': 0.1, 'use_sim_time': use_sim_time,
                          'custom_data': [['algorithm=', LaunchConfiguration('algorithm')],
                                          ['gain_set=', LaunchConfiguration('gain_set')],
                                          ['trajectory=', LaunchConfiguration('trajectory')],
                                          ['slip_source=', slip_source]]}]),
    ]
    description = LaunchDescription()
    description.add_action(OpaqueFunction(function=reject_unknown_arguments, args=[description]))
    description.add_action(OpaqueFunction(function=check_world_frame))
    for entity in arguments + nodes:
        description.add_action(entity)
    return description
