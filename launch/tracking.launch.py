"""The tracking half of every graph: trajectory_publisher + controller (+ recorder), and the arguments they share.

Included first by sim.launch.py, mock_hardware.launch.py and robot.launch.py, which set the trigger,
the slip source, the clock and whether state_estimator stands between the sensors and the controller
(estimator:=true: the controller's odom is odometry/filtered, slip_source odom, no IMU of its own)
for their robot (an include shares the launch configurations, so the
arguments declared here serve the including file too); on its own it tracks against whatever
publishes `odom` in the namespace. Parameters: config/trajectory.yaml, config/robot.yaml and
config/controller.yaml from the installed share directory, then the arguments (docs/robot.md).
"""
import os
import time

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from wmr_control.gains import PRESETS   # the registries (docs/extending.md)
from wmr_control.tracking import ALGORITHMS

BOOLEAN = ['true', 'false']


def text(name):
    """A launch argument passed as a string parameter (not re-read as YAML: paths, file names)."""
    return ParameterValue(LaunchConfiguration(name), value_type=str)


def generate_launch_description():
    config = os.path.join(get_package_share_directory('wmr'), 'config')
    namespace = LaunchConfiguration('namespace')
    use_sim_time = LaunchConfiguration('use_sim_time')
    arguments = [
        DeclareLaunchArgument('namespace', default_value='', description='namespace of every node (e.g. robot1)'),
        DeclareLaunchArgument('algorithm', default_value='afnndsc', choices=list(ALGORITHMS),
                              description='tracking controller'),
        DeclareLaunchArgument('gain_set', default_value='robust', choices=list(PRESETS),
                              description='gain set (paper needs >= 1.7 kHz with the fuzzy schedule)'),
        DeclareLaunchArgument('trajectory', default_value='circle',
                              description='circle | line | lemniscate | room | corridor | a waypoint YAML file | '
                                          'none (follow plans on `plan`)'),
        DeclareLaunchArgument('trigger', default_value='timer', choices=['odom', 'timer'],
                              description='controller step: on each odometry message, or at rate_hz'),
        DeclareLaunchArgument('slip_source', default_value='none', choices=['odom', 'imu', 'none'],
                              description='lateral slip speed from odometry, the IMU observer, or none'),
        DeclareLaunchArgument('use_sim_time', default_value='false', choices=BOOLEAN,
                              description='run on /clock (a simulator)'),
        DeclareLaunchArgument('estimator', default_value='false', choices=BOOLEAN,
                              description='state_estimator between the sensors and the controller (its odom is '
                                          'odometry/filtered, no IMU of its own; docs/estimation.md)'),
        DeclareLaunchArgument('estimator_use_imu', default_value='true', choices=BOOLEAN,
                              description='state_estimator fuses imu/data (false where the graph has no IMU)'),
        DeclareLaunchArgument('start_time_s', default_value='0.0',
                              description='sim time at which the reference starts (the robot rests before it: the '
                                          'estimator\'s standstill calibration); 0: when received'),
        DeclareLaunchArgument('fix_hold_s', default_value='0.0',
                              description='state_estimator: apply a fix at the first step this long after its stamp '
                                          '(lockstep: the simulator\'s fix latency + one period)'),
        DeclareLaunchArgument('localization_topic', default_value='localization/pose',
                              description='absolute pose fixes for state_estimator (PoseWithCovarianceStamped)'),
        DeclareLaunchArgument('record', default_value='false', choices=BOOLEAN,
                              description='record the run to an MCAP bag'),
        DeclareLaunchArgument('record_output', default_value=f'runs/wmr-{time.strftime("%Y%m%d-%H%M%S")}',
                              description='bag folder to create (must not exist or be empty)'),
    ]
    estimator = LaunchConfiguration('estimator')

    def controller(condition, extra, remappings):
        return Node(package='wmr', executable='controller', namespace=namespace, output='screen', condition=condition,
                    parameters=[os.path.join(config, 'robot.yaml'), os.path.join(config, 'controller.yaml'),
                                {'algorithm': LaunchConfiguration('algorithm'), 'gain_set': LaunchConfiguration('gain_set'),
                                 'trigger': LaunchConfiguration('trigger'),
                                 'slip_source': LaunchConfiguration('slip_source'), 'use_sim_time': use_sim_time,
                                 **extra}],
                    remappings=remappings)

    nodes = [
        Node(package='wmr', executable='trajectory_publisher', namespace=namespace, output='screen',
             parameters=[os.path.join(config, 'trajectory.yaml'),
                         {'trajectory': text('trajectory'), 'use_sim_time': use_sim_time,
                          'start_time_s': LaunchConfiguration('start_time_s')}]),
        controller(UnlessCondition(estimator), {}, []),
        # behind the estimator the controller reads its estimate and no IMU of its own
        controller(IfCondition(estimator), {'use_imu': False, 'slip_source': 'odom'}, [('odom', 'odometry/filtered')]),
        Node(package='wmr', executable='state_estimator', namespace=namespace, output='screen',
             condition=IfCondition(estimator),
             parameters=[os.path.join(config, 'robot.yaml'),
                         {'use_sim_time': use_sim_time, 'use_imu': LaunchConfiguration('estimator_use_imu'),
                          'estimator.fix_hold_s': LaunchConfiguration('fix_hold_s')}],
             remappings=[('localization/pose', LaunchConfiguration('localization_topic'))]),
        Node(package='wmr', executable='recorder', namespace=namespace, output='screen',
             condition=IfCondition(LaunchConfiguration('record')),
             parameters=[{'output': text('record_output'), 'discovery_period_s': 0.1, 'use_sim_time': use_sim_time,
                          'custom_data': [['algorithm=', LaunchConfiguration('algorithm')],
                                          ['gain_set=', LaunchConfiguration('gain_set')],
                                          ['trajectory=', LaunchConfiguration('trajectory')],
                                          ['slip_source=', LaunchConfiguration('slip_source')]]}]),
    ]
    return LaunchDescription(arguments + nodes)
