"""The robot's graph against the emulated motor board: mock_board + hw_bridge + trajectory_publisher +
controller (+ recorder), in real time.

mock_board (wmr_sim_stub/mock_board.py) runs the simulator behind a pseudo-terminal linked at
board_device, and hw_bridge opens that link (it retries until the board is up) exactly as it would
open the real board. The controller steps on a timer at rate_hz; there is no IMU in this graph, so
no slip estimate (trigger timer, slip_source none, use_sim_time false: fixed here, not arguments) and
ω comes from odometry. Every process is required: when one exits the launch ends. For bench tests
without the robot; shared arguments: tracking.launch.py; docs/robot.md, docs/hw_bridge.md.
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

from wmr_bringup.launch_arguments import reject_unknown_arguments
from wmr_sim_stub.plant import SCENARIOS   # the registry of scenarios (docs/extending.md)


def generate_launch_description():
    share = get_package_share_directory('wmr')
    config = os.path.join(share, 'config')
    board_device = LaunchConfiguration('board_device')
    tracking = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(os.path.join(share, 'launch', 'tracking.launch.py')),
        launch_arguments=[('trigger', 'timer'), ('slip_source', 'none'), ('use_sim_time', 'false')])
    arguments = [
        DeclareLaunchArgument('board_device', default_value='/tmp/wmr-board',
                              description='path of the symbolic link to the mock board\'s pseudo-terminal'),
        DeclareLaunchArgument('scenario', default_value='friction', choices=list(SCENARIOS),
                              description='disturbances of the simulated robot behind the board (docs/simulator.md)'),
    ]
    board = ExecuteProcess(
        cmd=[ExecutableInPackage(package='wmr', executable='mock_board'),
             '--link', board_device, '--scenario', LaunchConfiguration('scenario')],
        name='mock_board', output='screen', on_exit=Shutdown(reason='mock_board exited'))
    bridge = Node(package='wmr', executable='hw_bridge', namespace=LaunchConfiguration('namespace'), output='screen',
                  on_exit=Shutdown(reason='hw_bridge exited: the graph cannot run without it'),
                  parameters=[os.path.join(config, 'robot.yaml'), os.path.join(config, 'motor.yaml'),
                              os.path.join(config, 'hw_bridge.yaml'),
                              {'device': ParameterValue(board_device, value_type=str)}])
    description = LaunchDescription()
    description.add_action(OpaqueFunction(function=reject_unknown_arguments, args=[description]))
    for entity in [tracking] + arguments + [board, bridge]:
        description.add_action(entity)
    return description
