"""The lockstep simulation: sim_stub + trajectory_publisher + controller (+ recorder).

The graph `wmr run` starts (wmr_bringup/runner.py), under `ros2 launch`: every node but sim_stub on
sim time (sim_stub publishes /clock), the controller stepping on each odometry message, its lateral
slip speed from the simulator's odometry (trigger odom, slip_source odom, use_sim_time true: fixed
here, not arguments). sensors:=robot makes the simulator sense like the robot and puts
state_estimator between it and the controller (docs/estimation.md). With record:=true the simulator holds step 0 until the recorder subscribes, so
the bag starts at t = 0. The run ends settle_s of sim time after the reference's last point: with
at_end:=exit (the default) sim_stub exits and the launch ends; with at_end:=hold it stops stepping and
everything stays up, idle, until Ctrl-C. lockstep:=false free-runs at real time instead (a live
view), and ends the same way. Any node that exits ends the launch. Shared arguments:
tracking.launch.py; docs/robot.md, docs/simulator.md.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription, OpaqueFunction, Shutdown
from launch.conditions import IfCondition, LaunchConfigurationEquals, UnlessCondition
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from wmr_bringup.launch_arguments import reject_unknown_arguments
from wmr_sim_stub.plant import SCENARIOS   # the registry of scenarios (docs/extending.md)


def generate_launch_description():
    share = get_package_share_directory('wmr')
    record = LaunchConfiguration('record')
    lockstep = [('trigger', 'odom'), ('slip_source', 'odom'), ('use_sim_time', 'true')]
    source = PythonLaunchDescriptionSource(os.path.join(share, 'launch', 'tracking.launch.py'))
    tracking = [
        IncludeLaunchDescription(source, launch_arguments=lockstep, condition=LaunchConfigurationEquals('sensors', 'ideal')),
        # the robot's sensors: state_estimator feeds the controller; the reference starts after 1 s at rest
        # (standstill calibration); a fix is applied one step after the one it is published in
        IncludeLaunchDescription(source, condition=LaunchConfigurationEquals('sensors', 'robot'), launch_arguments=lockstep + [
            ('estimator', 'true'), ('start_time_s', '1.0'), ('fix_hold_s', '0.085')]),
    ]
    arguments = [
        DeclareLaunchArgument('sensors', default_value='ideal', choices=['ideal', 'robot'],
                              description='ideal: odom is the true state (the paper); robot: encoders, IMU and '
                                          'fixes through state_estimator (docs/estimation.md)'),
        DeclareLaunchArgument('fix_rate_hz', default_value='10.0',
                              description='sensors:=robot: localization/pose fixes per second (0: none)'),
        DeclareLaunchArgument('scenario', default_value='friction', choices=list(SCENARIOS),
                              description='simulated disturbances (docs/simulator.md)'),
        DeclareLaunchArgument('seed', default_value='0',
                              description='disturbance seed (wmr run uses circle 11, line 22, lemniscate 33)'),
        DeclareLaunchArgument('lockstep', default_value='true', choices=['true', 'false'],
                              description="step only on the controller's answer (false: free-run at real time)"),
        DeclareLaunchArgument('settle_s', default_value='2.0',
                              description="sim seconds after the reference's last point at which the run ends"),
        DeclareLaunchArgument('at_end', default_value='exit', choices=['exit', 'hold'],
                              description='exit: the launch ends with the run; hold: the simulator holds still, '
                                          'every node stays up (idle) until Ctrl-C'),
    ]

    def sim_stub(condition, extra):
        return Node(package='wmr', executable='sim_stub', namespace=LaunchConfiguration('namespace'), output='screen',
                    condition=condition, on_exit=Shutdown(reason='sim_stub exited: the run is over or it failed'),
                    parameters=[os.path.join(share, 'config', 'robot.yaml'),
                                {'scenario': LaunchConfiguration('scenario'), 'seed': LaunchConfiguration('seed'),
                                 'lockstep': LaunchConfiguration('lockstep'),
                                 'sensor_model': LaunchConfiguration('sensors'),
                                 'localization.rate_hz': LaunchConfiguration('fix_rate_hz'),
                                 'end_after_reference_s': LaunchConfiguration('settle_s'),
                                 'at_end': LaunchConfiguration('at_end'), **extra}])

    simulators = [
        sim_stub(UnlessCondition(record), {}),
        # step 0 waits for a subscriber on joint_states, which only the recorder has
        sim_stub(IfCondition(record), {'wait_for_subscribers': ['joint_states']}),
    ]
    description = LaunchDescription()
    description.add_action(OpaqueFunction(function=reject_unknown_arguments, args=[description]))
    for entity in arguments[:2] + tracking + arguments[2:] + simulators:
        description.add_action(entity)
    return description
