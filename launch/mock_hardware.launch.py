"""The robot's graph against the emulated motor board: mock_board + hw_bridge + trajectory_publisher +
controller (+ recorder), in real time.

mock_board (wmr_sim_stub/mock_board.py) runs the simulator behind a pseudo-terminal linked at
board_device, and hw_bridge opens that link (it retries until the board is up) exactly as it would
open the real board; mock_board also emulates the HWT901B on a second pty (imu_device), sensing the
same plant, which imu_driver reads, and publishes the plant's true state on ground_truth/odom, which
record:=true records for `wmr analyze` to score against. The controller steps on a timer at rate_hz on state_estimator's
estimate (encoders + IMU; estimator:=false gives the controller the raw wheel odometry and the gyro,
no slip estimate; trigger timer, slip_source none, use_sim_time false: fixed here, not arguments).
Every process is required: when one exits the launch ends. For bench tests without the robot;
shared arguments: tracking.launch.py; docs/robot.md, docs/hw_bridge.md.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, IncludeLaunchDescription, OpaqueFunction, Shutdown
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import ExecutableInPackage

from wmr_bringup.launch_arguments import COMMAND_LATENCY_S, reject_unknown_arguments
from wmr_sim_stub.plant import SCENARIOS   # the registry of scenarios (docs/extending.md)


def generate_launch_description():
    share = get_package_share_directory('wmr')
    config = os.path.join(share, 'config')
    board_device = LaunchConfiguration('board_device')
    tracking = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(os.path.join(share, 'launch', 'tracking.launch.py')),
        launch_arguments=[('trigger', 'timer'), ('slip_source', 'none'), ('use_sim_time', 'false'),
                          ('estimator', LaunchConfiguration('estimator')), ('estimator_use_imu', 'true'),
                          ('estimator_rest_s', '1.0'),
                          ('one_process', LaunchConfiguration('one_process')),
                          ('command_latency_s', LaunchConfiguration('command_latency_s'))])
    arguments = [
        DeclareLaunchArgument('board_device', default_value='/tmp/wmr-board',
                              description='path of the symbolic link to the mock board\'s pseudo-terminal'),
        DeclareLaunchArgument('imu_device', default_value='/tmp/wmr-imu',
                              description='path of the symbolic link to the mock board\'s emulated HWT901B'),
        DeclareLaunchArgument('estimator', default_value='true', choices=['true', 'false'],
                              description='state_estimator (encoders + the emulated IMU) feeds the controller'),
        DeclareLaunchArgument('one_process', default_value='false', choices=['true', 'false'],
                              description='with the estimator: state_estimator and the controller in one process '
                                          '(estimator_controller, one executor) instead of two'),
        DeclareLaunchArgument('command_latency_s', default_value=COMMAND_LATENCY_S,
                              description="from a control step to its torque acting (the controller predicts the "
                                          "state to then; docs/controllers.md §16); 0: off"),
        DeclareLaunchArgument('scenario', default_value='friction', choices=list(SCENARIOS),
                              description='disturbances of the simulated robot behind the board (docs/simulator.md)'),
    ]
    board = ExecuteProcess(
        cmd=[ExecutableInPackage(package='wmr', executable='mock_board'),
             '--link', board_device, '--scenario', LaunchConfiguration('scenario'),
             '--imu-link', LaunchConfiguration('imu_device'),
             '--ground-truth', ['--namespace=', LaunchConfiguration('namespace')]],
        name='mock_board', output='screen', on_exit=Shutdown(reason='mock_board exited'))
    bridge = Node(package='wmr', executable='hw_bridge', namespace=LaunchConfiguration('namespace'), output='screen',
                  on_exit=Shutdown(reason='hw_bridge exited: the graph cannot run without it'),
                  parameters=[os.path.join(config, 'robot.yaml'), os.path.join(config, 'motor.yaml'),
                              os.path.join(config, 'hw_bridge.yaml'),
                              {'device': ParameterValue(board_device, value_type=str)}])
    imu = Node(package='wmr', executable='imu_driver', namespace=LaunchConfiguration('namespace'), output='screen',
               on_exit=Shutdown(reason='imu_driver exited: the graph cannot run without it'),
               parameters=[os.path.join(config, 'imu.yaml'),
                           {'device': ParameterValue(LaunchConfiguration('imu_device'), value_type=str)}])
    description = LaunchDescription()
    description.add_action(OpaqueFunction(function=reject_unknown_arguments, args=[description]))
    for entity in arguments + [tracking, board, bridge, imu]:
        description.add_action(entity)
    return description
