"""Schema texts built as rosbag2 builds them, and decodable by mcap_ros2 and rosbags for the contract's types."""
import sys
from pathlib import Path

import pytest
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Transform, Twist
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from wmr_bringup import message_definitions as md

DELIMITER = '\n' + '=' * 80 + '\n'


def header_of(msg, frame_id='odom'):
    msg.header.stamp = Time(sec=12, nanosec=345_000_678)
    msg.header.frame_id = frame_id
    return msg


def odometry():
    msg = header_of(Odometry())
    msg.child_frame_id = 'base_link'
    msg.pose.pose.position.x, msg.pose.pose.position.y = 1.25, -0.5
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = 0.6, 0.8
    msg.pose.covariance = [float(i) / 7 for i in range(36)]
    msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.angular.z = 0.3, -0.01, 0.2
    msg.twist.covariance = [float(-i) for i in range(36)]
    return msg


def imu():
    msg = header_of(Imu(), 'imu_link')
    msg.orientation.z, msg.orientation.w = 0.28, 0.96
    msg.orientation_covariance = [0.0] * 8 + [1e-4]
    msg.angular_velocity.z = 0.51
    msg.linear_acceleration.x, msg.linear_acceleration.z = 0.12, 9.81
    msg.linear_acceleration_covariance = [0.01, 0, 0, 0, 0.02, 0, 0, 0, 0.03]
    return msg


def joint_state():
    msg = header_of(JointState(), '')
    msg.name = ['left_wheel_joint', 'right_wheel_joint']
    msg.position, msg.velocity, msg.effort = [1.5, -2.25], [10.0, 11.0], [0.4]
    return msg


def trajectory():
    msg = header_of(MultiDOFJointTrajectory())
    msg.joint_names = ['base_link']
    for k in range(3):
        point = MultiDOFJointTrajectoryPoint()
        transform = Transform()
        transform.translation.x, transform.translation.y = 0.1 * k, 0.2 * k
        transform.rotation.z, transform.rotation.w = 0.0, 1.0
        velocity, acceleration = Twist(), Twist()
        velocity.linear.x, velocity.angular.z = 0.5, 0.25 * k
        acceleration.linear.y = -0.125
        point.transforms, point.velocities, point.accelerations = [transform], [velocity], [acceleration]
        point.time_from_start = Duration(sec=k, nanosec=20_000_000 * k)
        msg.points.append(point)
    return msg


def diagnostics():
    msg = DiagnosticArray()
    msg.header.stamp = Time(sec=3, nanosec=4)
    msg.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name='sim_stub', message='3 steps missed',
                                   hardware_id='wmr_sim_stub',
                                   values=[KeyValue(key='missed', value='3'), KeyValue(key='seed', value='7')]),
                  DiagnosticStatus(level=DiagnosticStatus.OK, name='recorder', message='recording')]
    return msg


def multi_array():
    msg = Float64MultiArray(data=[0.5, -1.5, 2.0e-9, 1e300])
    msg.layout.dim = [MultiArrayDimension(label='gains', size=4, stride=4)]
    msg.layout.data_offset = 0
    return msg


def clock():
    return Clock(clock=Time(sec=100, nanosec=5_000_000))


CONTRACT_MESSAGES = {
    'nav_msgs/msg/Odometry': odometry, 'sensor_msgs/msg/Imu': imu, 'sensor_msgs/msg/JointState': joint_state,
    'trajectory_msgs/msg/MultiDOFJointTrajectory': trajectory, 'diagnostic_msgs/msg/DiagnosticArray': diagnostics,
    'std_msgs/msg/Float64MultiArray': multi_array, 'rosgraph_msgs/msg/Clock': clock,
}


def assert_same(original, decoded, where='msg'):
    """Field by field (names from the rclpy message), exact values: CDR round trips are bit-exact."""
    fields = original.get_fields_and_field_types()
    for name, idl_type in fields.items():
        mine, theirs = getattr(original, name), getattr(decoded, name)
        path = f'{where}.{name}'
        if hasattr(mine, 'get_fields_and_field_types'):
            assert_same(mine, theirs, path)
        elif idl_type == 'octet':
            assert int(theirs) == mine[0], path
        elif isinstance(mine, (str, bool, int, float)):
            assert theirs == mine and type(theirs) is type(mine), path
        else:
            mine, theirs = list(mine), list(theirs)
            assert len(theirs) == len(mine), path
            for index, (a, b) in enumerate(zip(mine, theirs)):
                if hasattr(a, 'get_fields_and_field_types'):
                    assert_same(a, b, f'{path}[{index}]')
                else:
                    assert b == a, f'{path}[{index}]'


# --- the algorithm --------------------------------------------------------------------------------

def test_field_types_are_found_qualified_and_sorted_like_rosbag2():
    text = ('# Pose of the thing, with a Header in the comment\n'
            'std_msgs/Header header\n'
            'uint8 MODE_A=1\n'
            'string[] names\n'
            'Point[<=4] corners   # bare name: this package\n'
            '  float64[9] covariance\n'
            'builtin_interfaces/Time[] stamps\n'
            'Point single\n')
    assert md.field_type_dependencies(text, 'geometry_msgs') == [
        'builtin_interfaces/Time', 'geometry_msgs/Point', 'std_msgs/Header']


def test_full_definition_is_depth_first_sorted_each_type_once_with_rosbag2_delimiters():
    texts = {
        ('pkg', 'Root'): 'pkg/B b\npkg/A a\nint32 x\n',
        ('pkg', 'A'): 'C c\nother/D d\n',
        ('pkg', 'B'): 'pkg/C c\n',
        ('pkg', 'C'): 'float64 v\n',
        ('other', 'D'): 'pkg/C c\nstring s',
    }
    text = md.full_definition('pkg/msg/Root', lambda package, name: texts[(package, name)])
    assert text == ('pkg/B b\npkg/A a\nint32 x\n'
                    + DELIMITER + 'MSG: pkg/A\n' + 'C c\nother/D d\n'
                    + DELIMITER + 'MSG: other/D\n' + 'pkg/C c\nstring s'
                    + DELIMITER + 'MSG: pkg/C\n' + 'float64 v\n'
                    + DELIMITER + 'MSG: pkg/B\n' + 'pkg/C c\n')


def test_odometry_from_share_has_its_nine_dependencies_in_rosbag2_order():
    text = md.definition_from_share('nav_msgs/msg/Odometry')
    share = Path(sys.prefix) / 'share'
    assert text.startswith((share / 'nav_msgs/msg/Odometry.msg').read_text())
    assert [line[5:] for line in text.splitlines() if line.startswith('MSG: ')] == [
        'geometry_msgs/PoseWithCovariance', 'geometry_msgs/Pose', 'geometry_msgs/Point', 'geometry_msgs/Quaternion',
        'geometry_msgs/TwistWithCovariance', 'geometry_msgs/Twist', 'geometry_msgs/Vector3', 'std_msgs/Header',
        'builtin_interfaces/Time']
    assert DELIMITER + 'MSG: std_msgs/Header\n' + (share / 'std_msgs/msg/Header.msg').read_text() in text


def test_bad_and_unknown_type_names_are_refused_with_the_reason():
    with pytest.raises(ValueError, match='not a message type name'):
        md.definition_from_share('nav_msgs/srv/X/Y')
    with pytest.raises(md.DefinitionNotFoundError, match='nav_msgs/msg/NoSuchType'):
        md.definition_from_share('nav_msgs/msg/NoSuchType')


def test_share_directory_uses_the_ament_index_when_set_and_the_venv_otherwise(monkeypatch):
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    assert md.share_directory('nav_msgs') == Path(sys.prefix) / 'share' / 'nav_msgs'
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(Path(sys.prefix)))
    assert md.share_directory('nav_msgs').resolve() == (Path(sys.prefix) / 'share' / 'nav_msgs').resolve()
    monkeypatch.setenv('AMENT_PREFIX_PATH', '/nonexistent/prefix')   # not in the index: the venv still works
    assert md.share_directory('nav_msgs') == Path(sys.prefix) / 'share' / 'nav_msgs'


# --- the contract's types decode ----------------------------------------------------------------

@pytest.mark.parametrize('type_name', sorted(CONTRACT_MESSAGES))
def test_schema_text_decodes_cdr_with_mcap_ros2_and_rosbags(type_name):
    original = CONTRACT_MESSAGES[type_name]()
    data = serialize_message(original)
    text = md.definition_from_share(type_name)

    schema = Schema(id=1, name=type_name, encoding=md.SCHEMA_ENCODING, data=text.encode())
    assert_same(original, DecoderFactory().decoder_for('cdr', schema)(data))

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, type_name))
    assert_same(original, store.deserialize_cdr(data, type_name))


def rosidl_sources(type_name):
    """What ~/get_type_description returns as type_sources: each file's lines joined by "\\n"."""
    text = md.definition_from_share(type_name)
    names = [type_name] + [line[5:] for line in text.splitlines() if line.startswith('MSG: ')]
    sources = []
    for name in names:
        package, short_name = md.split_type_name(name)
        contents = md.load_from_share(package, short_name)
        sources.append((f'{package}/msg/{short_name}', 'msg', '\n'.join(contents.splitlines())))
    return sources


@pytest.mark.parametrize('type_name', sorted(CONTRACT_MESSAGES))
def test_type_description_sources_give_the_same_text_as_the_files(type_name):
    assert md.definition_from_type_sources(type_name, rosidl_sources(type_name)) == md.definition_from_share(type_name)


def test_type_sources_lacking_a_dependency_are_refused():
    sources = [s for s in rosidl_sources('nav_msgs/msg/Odometry') if s[0] != 'std_msgs/msg/Header']
    with pytest.raises(md.DefinitionNotFoundError, match='std_msgs/msg/Header'):
        md.definition_from_type_sources('nav_msgs/msg/Odometry', sources)
