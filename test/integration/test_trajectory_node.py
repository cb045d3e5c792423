"""trajectory_publisher through real rclpy: latched reference, decoding, parameter changes, namespaces."""
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from support import ros_executor, spin_until
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_control.trajectories import discretise, make_trajectory
from wmr_control.trajectory_msgs_codec import points_from_cdr
from wmr_control.trajectory_node import REFERENCE_QOS, TrajectoryPublisher

pytestmark = pytest.mark.integration
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


class Listener(Node):
    """Subscribes to the reference topics with the contract's QoS and keeps every message."""

    def __init__(self, context, prefix='', name='listener'):
        super().__init__(name, context=context)
        self.trajectories, self.paths = [], []
        self.create_subscription(MultiDOFJointTrajectory, prefix + 'trajectory', self.trajectories.append,
                                 REFERENCE_QOS)
        self.create_subscription(Path, prefix + 'planned_path', self.paths.append, REFERENCE_QOS)


def make_publisher(executor, namespace=None, **params):
    node = TrajectoryPublisher(context=executor.context, namespace=namespace,
                               parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    executor.add_node(node)
    return node


def add_listener(executor, prefix=''):
    listener = Listener(executor.context, prefix)
    executor.add_node(listener)
    return listener


def assert_is_reference(msg, trajectory, rate_hz=100.0):
    """The message decodes to exactly the library's samples of `trajectory`."""
    expected = discretise(trajectory, rate_hz)
    got = points_from_cdr(serialize_message(msg))[1]
    np.testing.assert_allclose(got.t, expected.t, atol=1e-9)
    for field in ('x', 'y', 'vx', 'vy', 'yaw_rate', 'ax', 'ay'):
        np.testing.assert_array_equal(getattr(got, field), getattr(expected, field), err_msg=field)
    np.testing.assert_allclose(np.cos(got.yaw - expected.yaw), 1.0, atol=1e-15)


def test_a_late_subscriber_receives_the_latched_reference():
    with ros_executor() as executor:
        make_publisher(executor)
        executor.spin_once(timeout_sec=0.2)
        listener = add_listener(executor)  # created after the publication
        assert spin_until(executor, lambda: listener.trajectories and listener.paths, timeout_s=20)
        msg = listener.trajectories[0]
        assert msg.header.frame_id == 'odom' and (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 0)
        assert_is_reference(msg, make_trajectory('circle'))
        path = listener.paths[0]
        assert path.header.frame_id == 'odom' and len(path.poses) == len(msg.points) == 6001
        assert path.poses[1500].pose.position.x == msg.points[1500].transforms[0].translation.x


def test_parameter_changes_republish_and_bad_values_are_refused_with_the_reason():
    with ros_executor() as executor:
        publisher = make_publisher(executor, **{'circle.radius_m': 3})  # an integer is a fine number
        listener = add_listener(executor)
        assert spin_until(executor, lambda: listener.trajectories, timeout_s=20)
        assert_is_reference(listener.trajectories[-1], make_trajectory('circle', radius_m=3.0))
        # A real parameter service call from another node switches to the lemniscate.
        client = AsyncParameterClient(listener, 'trajectory_publisher')
        assert client.wait_for_services(timeout_sec=10)
        future = client.set_parameters_atomically([Parameter('trajectory', value='lemniscate'),
                                                   Parameter('lemniscate.period_s', value=16.0)])
        assert spin_until(executor, future.done, timeout_s=20)
        assert future.result().result.successful
        assert spin_until(executor, lambda: len(listener.trajectories) == 2, timeout_s=20)
        assert_is_reference(listener.trajectories[-1], make_trajectory('lemniscate', period_s=16.0))
        # Refused: the reason comes back, the old value and the old (latched) reference stay.
        for name, value, reason in [('lemniscate.period_s', -1.0, 'period_s must be >= 0.1'),
                                    ('trajectory', 'spiral', "unknown trajectory 'spiral'"),
                                    ('rate_hz', 20.0, 'rate_hz must be >= 50'),
                                    ('duration_s', 1e6, 'more than 100000'),
                                    ('frame_id', '', 'frame_id must be a non-empty string')]:
            result = publisher.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful and reason in result.reason
        assert publisher.get_parameter('lemniscate.period_s').value == 16.0
        assert publisher.get_parameter('trajectory').value == 'lemniscate'
        executor.spin_once(timeout_sec=0.3)
        assert len(listener.trajectories) == 2
        latecomer = Listener(executor.context, name='latecomer')
        executor.add_node(latecomer)
        assert spin_until(executor, lambda: latecomer.trajectories, timeout_s=20)
        assert_is_reference(latecomer.trajectories[0], make_trajectory('lemniscate', period_s=16.0))


def test_waypoint_paths_and_their_parameter_rules():
    with ros_executor() as executor:
        publisher = make_publisher(executor, trajectory='room', rate_hz=50.0)
        listener = add_listener(executor)
        assert spin_until(executor, lambda: listener.trajectories, timeout_s=20)
        assert_is_reference(listener.trajectories[-1], make_trajectory('room'), rate_hz=50.0)
        # A waypoint path's duration follows from its speed profile.
        result = publisher.set_parameters([Parameter('duration_s', value=30.0)])[0]
        assert not result.successful and 'duration_s must be 0 for the waypoint path' in result.reason
        # The flat `waypoints` parameter replaces the file's, together with a path limit.
        result = publisher.set_parameters_atomically([Parameter('waypoints', value=[0.0, 0.0, 4.0, 0.0, 4.0, 3.0]),
                                                      Parameter('path.max_speed_m_s', value=0.6)])
        assert result.successful
        assert spin_until(executor, lambda: len(listener.trajectories) == 2, timeout_s=20)
        expected = make_trajectory('room', waypoints=[(0, 0), (4, 0), (4, 3)], max_speed_m_s=0.6)
        assert_is_reference(listener.trajectories[-1], expected, rate_hz=50.0)
        result = publisher.set_parameters([Parameter('waypoints', value=[0.0, 0.0, 1.0])])[0]
        assert not result.successful and 'even number of values' in result.reason
        result = publisher.set_parameters([Parameter('path.corner_radius_m', value=5.0)])[0]
        assert not result.successful and 'too big for the segment' in result.reason


def test_invalid_start_up_parameters_raise_with_the_reason():
    with ros_executor() as executor:
        with pytest.raises(ValueError, match='circle.radius_m must be >= 0.001'):
            make_publisher(executor, **{'circle.radius_m': -5.0})
        with pytest.raises(ValueError, match='rate_hz must be >= 50'):
            make_publisher(executor, rate_hz=10.0)
        with pytest.raises(ValueError, match="duration_s must be a number >= 0, got 'long'"):
            make_publisher(executor, duration_s='long')


def test_start_time_and_frame_parameters_reach_the_header():
    with ros_executor() as executor:
        make_publisher(executor, trajectory='line', duration_s=2.0, start_time_s=12.5, frame_id='odom')
        listener = add_listener(executor)
        assert spin_until(executor, lambda: listener.trajectories, timeout_s=20)
        msg = listener.trajectories[0]
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 500_000_000)
        assert_is_reference(msg, make_trajectory('line', duration_s=2.0))


def test_runs_as_its_own_process_under_a_namespace_with_ros_args():
    """`python -m wmr_control.trajectory_node --ros-args ...`: topics move with the namespace, SIGINT exits 0."""
    child = subprocess.Popen(
        [sys.executable, '-m', 'wmr_control.trajectory_node', '--ros-args', '-r', '__ns:=/robot1',
         '--params-file', os.path.join(REPO, 'config', 'trajectory.yaml'), '-p', 'trajectory:=corridor'],
        cwd=REPO, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        with ros_executor() as executor:
            listener = add_listener(executor, prefix='/robot1/')
            bystander = Listener(executor.context, name='bystander')  # the un-namespaced topics stay silent
            executor.add_node(bystander)
            assert spin_until(executor, lambda: listener.trajectories and listener.paths, timeout_s=30)
            assert_is_reference(listener.trajectories[0], make_trajectory('corridor'))
            assert not bystander.trajectories
    finally:
        child.send_signal(signal.SIGINT)
        output = child.communicate(timeout=20)[0].decode()
    assert child.returncode == 0, output
    assert 'published corridor' in output and 'Traceback' not in output


def test_invalid_parameter_in_a_process_exits_with_the_reason():
    result = subprocess.run([sys.executable, '-m', 'wmr_control.trajectory_node', '--ros-args',
                             '-p', 'trajectory:=spiral'], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "unknown trajectory 'spiral'" in result.stderr and 'Traceback' not in result.stderr


@pytest.mark.parametrize('setting, reason', [
    ('waypoints:=[0.0, 0.0, 1.0e-13, 0.0]', 'closer than 1e-06 m'),          # IndexError in the timing
    ('waypoints:=[0.0, 0.0, 1.0e+300, 0.0]', 'more than 1e+06 m from the origin'),   # ZeroDivisionError
    ('path.max_speed_m_s:=1.0e-200', 'would be driven at 0 m/s'),              # ZeroDivisionError
    ('trajectory:=not_yaml.yaml', 'not a YAML file'),                          # yaml's ParserError
], ids=['1e-13 m leg', 'huge', 'speed limit 1e-200', 'file not YAML'])
def test_a_waypoint_path_no_check_foresaw_exits_2_with_the_reason(tmp_path, setting, reason):
    """Each was a traceback (exit 1) from building the path at start-up."""
    (tmp_path / 'not_yaml.yaml').write_text('/**:\n  ros__parameters:\n    waypoints: [0.0,\n')
    trajectory = [] if setting.startswith('trajectory') else ['-p', 'trajectory:=room']
    result = subprocess.run([sys.executable, '-m', 'wmr_control.trajectory_node', '--ros-args', *trajectory,
                             '-p', setting], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert reason in result.stderr and 'Traceback' not in result.stderr, result.stderr


def test_reports_what_it_published_on_diagnostics():
    with ros_executor() as executor:
        listener = Node('diagnostics_listener', context=executor.context)
        seen = []
        listener.create_subscription(DiagnosticArray, 'diagnostics', lambda m: seen.extend(m.status), QoSProfile(depth=10))
        executor.add_node(listener)
        executor.add_node(TrajectoryPublisher(context=executor.context))
        assert spin_until(executor, lambda: any(s.name == 'trajectory_publisher' for s in seen), timeout_s=15)
        status = next(s for s in seen if s.name == 'trajectory_publisher')
        assert status.level == DiagnosticStatus.OK and 'published circle: 6001 points' in status.message


def test_without_plans_it_subscribes_to_no_plan_and_no_odometry_and_still_publishes_the_reference():
    with ros_executor() as executor:
        with_plans, without = make_publisher(executor, 'planned'), make_publisher(executor, 'fixed', plans=False)
        listener = add_listener(executor, '/fixed/')
        assert spin_until(executor, lambda: len(listener.trajectories) == 1)
        assert_is_reference(listener.trajectories[0], make_trajectory('circle'))
        for topic in ('plan', 'odom', 'odometry/filtered'):
            assert with_plans.count_subscribers(f'/planned/{topic}') == 1, topic
            assert without.count_subscribers(f'/fixed/{topic}') == 0, topic
