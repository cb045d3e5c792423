"""The robot: hw_bridge (STM32 motor board) + imu_driver (HWT901B) + trajectory_publisher + controller
(+ recorder), in real time.

By default state_estimator fuses the encoders, the IMU and optional fixes on localization_topic into
the state the controller tracks (docs/estimation.md), so the controller's odom is odometry/filtered.
With estimator:=false the controller steps on raw wheel odometry, ω from the gyro, and its lateral
slip estimate defaults to none: the IMU observer integrates the lateral acceleration, and an
uncorrected accelerometer bias or a 1° floor tilt (0.17 m/s²) makes its error several times the slip
itself (docs/control_notes.md, "Slip observer"); slip_source:=imu turns it on. The controller steps
on a timer at rate_hz (trigger timer, use_sim_time false: fixed here, not arguments). The default
device paths are the links of udev/99-wmr.rules. Every node is required: when one exits the launch
ends (the board's watchdog zeroes the motors 200 ms after the last command). Shared arguments:
tracking.launch.py; docs/robot.md.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription, OpaqueFunction, Shutdown
from launch.conditions import IfCondition
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from wmr_bringup.launch_arguments import COMMAND_LATENCY_S, reject_unknown_arguments


def generate_launch_description():
    share = get_package_share_directory('wmr')
    config = os.path.join(share, 'config')
    namespace = LaunchConfiguration('namespace')
    arguments = [
        DeclareLaunchArgument('board_device', default_value='/dev/wmr_board',
                              description='motor board serial device (a udev link or /dev/serial/by-id/...)'),
        DeclareLaunchArgument('imu_device', default_value='/dev/wmr_imu',
                              description='IMU serial device (a udev link or /dev/serial/by-id/...)'),
        DeclareLaunchArgument('use_imu', default_value='true', choices=['true', 'false'],
                              description='start imu_driver'),
        DeclareLaunchArgument('estimator', default_value='true', choices=['true', 'false'],
                              description='state_estimator between the sensors and the controller (false: the '
                                          'controller on raw wheel odometry, slip from slip_source)'),
        DeclareLaunchArgument('one_process', default_value='false', choices=['true', 'false'],
                              description='with the estimator: state_estimator and the controller in one process '
                                          '(estimator_controller, one executor) instead of two'),
        DeclareLaunchArgument('slip_source', default_value='none', choices=['none', 'imu'],
                              description='without the estimator: lateral slip speed none, or the IMU observer'),
        DeclareLaunchArgument('localization_topic', default_value='localization/pose',
                              description='an external localiser\'s fixes for state_estimator (AMCL: amcl_pose)'),
        DeclareLaunchArgument('command_latency_s', default_value=COMMAND_LATENCY_S,
                              description="from a control step to its torque acting (the controller predicts the "
                                          "state to then; docs/controllers.md §16); 0: off"),
        DeclareLaunchArgument('world_frame', default_value='odom',
                              description='frame of the fixes, of the estimate and of the reference (AMCL, '
                                          'slam_toolbox: map; wheel odometry stays in odom, REP-105)'),
    ]
    tracking = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(os.path.join(share, 'launch', 'tracking.launch.py')),
        launch_arguments=[('trigger', 'timer'), ('slip_source', LaunchConfiguration('slip_source')),
                          ('use_sim_time', 'false'), ('estimator', LaunchConfiguration('estimator')),
                          ('estimator_use_imu', LaunchConfiguration('use_imu')), ('estimator_rest_s', '1.0'),
                          ('one_process', LaunchConfiguration('one_process')),
                          ('localization_topic', LaunchConfiguration('localization_topic')),
                          ('world_frame', LaunchConfiguration('world_frame')),
                          ('command_latency_s', LaunchConfiguration('command_latency_s'))])
    bridge = Node(package='wmr', executable='hw_bridge', namespace=namespace, output='screen',
                  on_exit=Shutdown(reason='hw_bridge exited: the graph cannot run without it'),
                  parameters=[os.path.join(config, 'robot.yaml'), os.path.join(config, 'motor.yaml'),
                              os.path.join(config, 'hw_bridge.yaml'),
                              {'device': ParameterValue(LaunchConfiguration('board_device'), value_type=str)}])
    imu = Node(package='wmr', executable='imu_driver', namespace=namespace, output='screen',
               condition=IfCondition(LaunchConfiguration('use_imu')),
               on_exit=Shutdown(reason='imu_driver exited: the controller takes its rate from the IMU'),
               parameters=[os.path.join(config, 'imu.yaml'),
                           {'device': ParameterValue(LaunchConfiguration('imu_device'), value_type=str)}])
    description = LaunchDescription()
    description.add_action(OpaqueFunction(function=reject_unknown_arguments, args=[description]))
    for entity in arguments + [tracking, bridge, imu]:
        description.add_action(entity)
    return description
