"""The recorder through real rclpy pub/sub: counts, QoS matching, latched topics, sim time, signals, SIGKILL."""
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import rclpy
import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray
from support import destroy_node_now, ros_executor, spin_until
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_bringup import recorder_node
from wmr_bringup.bag_inspection import inspect_bag, recover_bag
from wmr_bringup.message_definitions import DefinitionNotFoundError, definition_from_share
from wmr_bringup.recorder_node import RecorderNode

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Publishers(Node):
    """Several contract topics with their contract QoS; the trajectory is latched at creation."""

    def __init__(self, context, namespace=None):
        super().__init__('contract_publishers', context=context, namespace=namespace)
        self.trajectory = self.create_publisher(MultiDOFJointTrajectory, 'trajectory', LATCHED)
        self.trajectory.publish(MultiDOFJointTrajectory(joint_names=['base_link']))
        self.streams = {
            'odom': self.create_publisher(Odometry, 'odom', QoSProfile(depth=10)),
            'imu/data': self.create_publisher(Imu, 'imu/data', qos_profile_sensor_data),
            'cmd_wheel_effort': self.create_publisher(JointState, 'cmd_wheel_effort', QoSProfile(depth=1)),
            'controller/state': self.create_publisher(Float64MultiArray, 'controller/state', QoSProfile(depth=10)),
        }

    def message(self, topic, i):
        if topic == 'odom':
            msg = Odometry(child_frame_id='base_link')
            msg.pose.pose.position.x = float(i)
        elif topic == 'imu/data':
            msg = Imu()
            msg.angular_velocity.z = float(i)
        elif topic == 'cmd_wheel_effort':   # effort only, as the controller sends it
            msg = JointState(name=['left_wheel_joint', 'right_wheel_joint'], effort=[float(i), -float(i)])
        else:
            msg = Float64MultiArray(data=[float(i), 0.5])
        return msg

    def matched(self):
        return all(p.get_subscription_count() > 0 for p in self.streams.values())

    def publish_all(self, executor, count):
        for i in range(count):
            for topic, publisher in self.streams.items():
                publisher.publish(self.message(topic, i))
            executor.spin_once(timeout_sec=0)


SEQUENCE_NUMBER = {   # the i that Publishers.message(topic, i) carries, from the decoded message
    '/odom': lambda msg: msg.pose.pose.position.x, '/imu/data': lambda msg: msg.angular_velocity.z,
    '/cmd_wheel_effort': lambda msg: msg.effort[0], '/controller/state': lambda msg: msg.data[0],
}


def make_recorder(context, output, **params):
    overrides = [Parameter(name, value=value) for name, value in params.items()]
    return RecorderNode(context=context, parameter_overrides=overrides + [Parameter('output', value=str(output))])


def read_back(bag):
    """{topic: [decoded messages]} and {topic: offered QoS list}, through rosbags on the folder."""
    with Reader(bag) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    values = {}
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            values.setdefault(connection.topic, []).append(msg)
    return values, qos


def test_records_every_message_of_several_types_and_the_latched_trajectory(tmp_path):
    bag = tmp_path / 'run'
    with ros_executor() as executor:
        publishers = Publishers(executor.context)          # trajectory latched before the recorder exists
        executor.add_node(publishers)
        recorder = make_recorder(executor.context, bag, discovery_period_s=0.1,
                                 custom_data=['algorithm=afnndsc', 'seed=4'])
        executor.add_node(recorder)
        wanted = {'/trajectory', '/odom', '/imu/data', '/cmd_wheel_effort', '/controller/state'}
        assert spin_until(executor, lambda: wanted <= set(recorder.subscriptions_by_topic) and publishers.matched())
        assert spin_until(executor, lambda: recorder.bag.topic_message_counts().get('/trajectory') == 1)
        publishers.publish_all(executor, 200)
        streams = {f'/{t}' for t in publishers.streams}
        assert spin_until(executor, lambda: all(recorder.bag.topic_message_counts()[t] >= 200 for t in streams))
        spin_until(executor, lambda: False, timeout_s=0.3)   # nothing more arrives
        destroy_node_now(executor, recorder)                  # closes the bag
    report = inspect_bag(bag)
    assert not report.truncated and report.custom_data == {'algorithm': 'afnndsc', 'seed': '4'}
    assert {t: report.topic_message_counts[t] for t in streams} == {t: 200 for t in streams}
    values, qos = read_back(bag)
    for topic in streams:
        assert [SEQUENCE_NUMBER[topic](m) for m in values[topic]] == [float(i) for i in range(200)]
    assert values['/trajectory'][0].joint_names == ['base_link'] and len(values['/trajectory']) == 1
    assert [q.durability for q in qos['/trajectory']] == [QosDurability.TRANSIENT_LOCAL]
    assert [q.reliability for q in qos['/imu/data']] == [QosReliability.BEST_EFFORT]
    assert [q.reliability for q in qos['/odom']] == [QosReliability.RELIABLE]
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    hashes = {e['topic_metadata']['name']: e['topic_metadata']['type_description_hash']
              for e in metadata['topics_with_message_count']}
    assert hashes['/odom'] == 'RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0'


def test_topics_follow_the_namespace_and_a_late_publisher_is_picked_up(tmp_path):
    bag = tmp_path / 'ns'
    with ros_executor() as executor:
        recorder = make_recorder(executor.context, bag, discovery_period_s=0.1, topics=['odom', '/clock'])
        recorder_ns = RecorderNode(context=executor.context, namespace='/robot1', parameter_overrides=[
            Parameter('output', value=str(tmp_path / 'ns1')), Parameter('topics', value=['odom', '/clock']),
            Parameter('discovery_period_s', value=0.1)])
        assert recorder_ns.wanted == ['/robot1/odom', '/clock'] and recorder.wanted == ['/odom', '/clock']
        for node in (recorder, recorder_ns):
            executor.add_node(node)
        spin_until(executor, lambda: False, timeout_s=0.3)    # nothing published yet
        late = Node('late', context=executor.context, namespace='/robot1')
        executor.add_node(late)
        odom = late.create_publisher(Odometry, 'odom', QoSProfile(depth=10))
        assert spin_until(executor, lambda: odom.get_subscription_count() > 0)
        for i in range(20):
            odom.publish(Odometry(child_frame_id=str(i)))
        assert spin_until(executor, lambda: recorder_ns.bag.topic_message_counts().get('/robot1/odom') == 20)
        assert recorder.bag.topics == {}                     # /odom never had a publisher


def test_under_sim_time_log_times_and_file_splits_follow_the_simulated_clock(tmp_path):
    bag = tmp_path / 'sim'
    with ros_executor() as executor:
        source = Node('sim', context=executor.context)
        clock = source.create_publisher(Clock, '/clock', QoSProfile(depth=10))
        odom = source.create_publisher(Odometry, 'odom', QoSProfile(depth=10))
        recorder = make_recorder(executor.context, bag, use_sim_time=True, discovery_period_s=0.1,
                                 topics=['odom'], max_file_duration_s=0.5)
        for node in (source, recorder):
            executor.add_node(node)
        assert spin_until(executor, lambda: odom.get_subscription_count() > 0 and clock.get_subscription_count() > 0)
        expected = []
        for seconds in (1000, 1001):
            clock.publish(Clock(clock=Time(sec=seconds)))
            assert spin_until(executor, lambda: recorder.get_clock().now().nanoseconds == seconds * 10**9)
            for _ in range(5):
                odom.publish(Odometry())
                expected.append(seconds * 10**9)
            assert spin_until(executor, lambda: recorder.bag.topic_message_counts()['/odom'] == len(expected))
        destroy_node_now(executor, recorder)
    with AnyReader([bag]) as reader:
        assert [t for c, t, _ in reader.messages() if c.topic == '/odom'] == expected
    files = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']['files']
    assert [(f['starting_time']['nanoseconds_since_epoch'], f['message_count']) for f in files] == [
        (1000 * 10**9, 5), (1001 * 10**9, 5)]          # split by sim-time duration


def test_mixed_publishers_are_all_reached_and_an_incompatible_late_one_is_reported(tmp_path):
    bag = tmp_path / 'mixed'
    with ros_executor() as executor:
        source = Node('mixed_source', context=executor.context)
        latched = source.create_publisher(Float64MultiArray, 'controller/state', LATCHED)
        sensor = source.create_publisher(Float64MultiArray, 'controller/state', qos_profile_sensor_data)
        odom = source.create_publisher(Odometry, 'odom', QoSProfile(depth=10))
        recorder = make_recorder(executor.context, bag, discovery_period_s=0.1, topics=['controller/state', 'odom'])
        for node in (source, recorder):
            executor.add_node(node)
        assert spin_until(executor, lambda: latched.get_subscription_count() > 0 and sensor.get_subscription_count() > 0
                          and odom.get_subscription_count() > 0)
        state_qos = recorder.subscriptions_by_topic['/controller/state'].qos_profile
        assert (state_qos.reliability, state_qos.durability) == (ReliabilityPolicy.BEST_EFFORT,
                                                                 DurabilityPolicy.VOLATILE)
        assert 'mixed QoS' in recorder.problems['/controller/state']
        latched.publish(Float64MultiArray(data=[1.0]))
        sensor.publish(Float64MultiArray(data=[2.0]))
        assert spin_until(executor, lambda: recorder.bag.topic_message_counts()['/controller/state'] == 2)
        source.create_publisher(Odometry, 'odom', qos_profile_sensor_data)   # the reliable subscription misses it
        assert spin_until(executor, lambda: '/odom' in recorder.problems)
        assert 'incompatible' in recorder.problems['/odom']
        assert recorder.diagnostics_status().level == DiagnosticStatus.WARN
        # another type on a recorded topic (from a participant of its own: one refuses a second type) is reported too
        other_context = rclpy.Context()
        rclpy.init(context=other_context)
        try:
            other = Node('fake_odom', context=other_context)
            other.create_publisher(Float64MultiArray, 'odom', QoSProfile(depth=10))
            assert spin_until(executor, lambda: 'fake_odom' in recorder.problems['/odom'])
            other.destroy_node()
        finally:
            rclpy.shutdown(context=other_context)
        problem = recorder.problems['/odom']   # both publishers left out, in one problem
        assert ('publisher fake_odom publishes std_msgs/msg/Float64MultiArray, the topic is recorded as '
                'nav_msgs/msg/Odometry: its messages are not recorded') in problem and 'incompatible' in problem
    _, qos = read_back(bag)
    assert sorted(q.reliability.name for q in qos['/controller/state']) == ['BEST_EFFORT', 'RELIABLE']


def test_a_topic_without_installed_msg_files_gets_its_schema_from_the_type_description_service(tmp_path, monkeypatch):
    def no_share_files(type_name):
        raise DefinitionNotFoundError(f'(test) no .msg files for {type_name}')
    monkeypatch.setattr(recorder_node, 'definition_from_share', no_share_files)
    bag = tmp_path / 'described'
    with ros_executor() as executor:
        source = Node('described_source', context=executor.context)
        matched = []      # the writer's own match (the graph can show the reader before it is matched)
        odom = source.create_publisher(Odometry, 'odom', QoSProfile(depth=10), event_callbacks=PublisherEventCallbacks(
            matched=lambda info: matched.append(info.current_count)))
        recorder = make_recorder(executor.context, bag, discovery_period_s=0.1, topics=['odom'])
        for node in (source, recorder):
            executor.add_node(node)
        assert spin_until(executor, lambda: odom.get_subscription_count() > 0 and matched and matched[-1] > 0)
        for i in range(10):
            msg = Odometry()
            msg.pose.pose.position.x = float(i)
            odom.publish(msg)
        assert spin_until(executor, lambda: recorder.bag.topic_message_counts().get('/odom') == 10)
        destroy_node_now(executor, recorder)
    with AnyReader([bag]) as reader:
        connection, = reader.connections
        assert connection.msgdef.data == definition_from_share('nav_msgs/msg/Odometry')
        assert [reader.deserialize(raw, c.msgtype).pose.pose.position.x for c, _, raw in reader.messages()] == [
            float(i) for i in range(10)]


def test_bad_parameters_are_refused_with_the_reason(tmp_path):
    (tmp_path / 'used').mkdir()
    (tmp_path / 'used' / 'metadata.yaml').write_text('x')
    with ros_executor() as executor:
        cases = [({'output': ''}, 'output'),
                 ({'output': str(tmp_path / 'used')}, 'not empty'),
                 ({'compression': 'gzip'}, 'compression'),
                 ({'custom_data': ['seed']}, 'key=value'),
                 ({'topics': ['bad topic']}, 'not a valid topic name'),
                 ({'subscription_depth': 0}, 'subscription_depth'),
                 ({'flush_period_s': 0.0}, 'flush_period_s'),
                 ({'max_file_duration_s': -1.0}, 'max_file_duration_s'),
                 ({'max_file_size_bytes': -1}, 'max_file_size_bytes')]
        for params, reason in cases:
            overrides = [Parameter('output', value=str(tmp_path / 'new'))] + [
                Parameter(k, value=v) for k, v in params.items()]
            with pytest.raises(ValueError, match=reason):
                RecorderNode(context=executor.context, parameter_overrides=overrides)
        assert not (tmp_path / 'new').exists()
        recorder = make_recorder(executor.context, tmp_path / 'fixed')
        executor.add_node(recorder)
        result = recorder.set_parameters([Parameter('use_sim_time', value=True)])[0]
        assert not result.successful and 'fixed' in result.reason


# --- as a process: signals --------------------------------------------------------------------

class RecorderProcess:
    """`python -m wmr_bringup.recorder_node` in a child process, and its diagnostics seen from here."""

    def __init__(self, node, output, log_path):
        self.log = open(log_path, 'w')
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'wmr_bringup.recorder_node', '--ros-args', '-p', f'output:={output}',
             '-p', 'discovery_period_s:=0.1', '-p', 'flush_period_s:=0.2', '-p', 'diagnostics_period_s:=0.2'],
            cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT)
        self.counts = {}
        node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, QoSProfile(depth=10))

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name == 'recorder':
                self.counts = {kv.key[len('messages '):]: int(kv.value) for kv in status.values
                               if kv.key.startswith('messages ')}

    def stop(self, signum):
        self.process.send_signal(signum)
        try:
            return self.process.wait(timeout=20)
        finally:
            self.log.close()


def checkpoint_counts(bag, topics):
    """Per-topic counts of the last metadata.yaml checkpoint."""
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    counts = {e['topic_metadata']['name']: e['message_count'] for e in metadata['topics_with_message_count']}
    return {topic: counts.get(topic) for topic in topics}


def record_in_child(tmp_path, count):
    """Start the child, publish `count` of each stream once it listens, wait until it has them all."""
    executor_context = ros_executor()
    executor = executor_context.__enter__()
    publishers = Publishers(executor.context)
    executor.add_node(publishers)
    child = RecorderProcess(publishers, tmp_path / 'bag', tmp_path / 'recorder.log')
    try:
        assert spin_until(executor, publishers.matched, timeout_s=30)
        publishers.publish_all(executor, count)
        streams = [f'/{t}' for t in publishers.streams] + ['/trajectory']
        expected = dict.fromkeys(streams, count) | {'/trajectory': 1}
        assert spin_until(executor, lambda: {t: child.counts.get(t) for t in streams} == expected, timeout_s=30)
        # and a checkpoint has flushed them all to the file (flush_period_s 0.2)
        assert spin_until(executor, lambda: checkpoint_counts(tmp_path / 'bag', streams) == expected, timeout_s=30)
    except BaseException:
        child.stop(signal.SIGKILL)
        executor_context.__exit__(None, None, None)
        raise
    return child, executor_context, expected


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_sigint_and_sigterm_finish_a_complete_bag(tmp_path, signum):
    child, executor_context, expected = record_in_child(tmp_path, 300)
    try:
        assert child.stop(signum) == 0, (tmp_path / 'recorder.log').read_text()
    finally:
        executor_context.__exit__(None, None, None)
    report = inspect_bag(tmp_path / 'bag')
    assert not report.truncated and all(f.complete for f in report.files)
    assert {t: report.topic_message_counts[t] for t in expected} == expected
    values, _ = read_back(tmp_path / 'bag')
    assert [SEQUENCE_NUMBER['/odom'](m) for m in values['/odom']] == [float(i) for i in range(300)]


def test_sigkill_leaves_an_mcap_readable_up_to_its_last_chunk(tmp_path):
    child, executor_context, expected = record_in_child(tmp_path, 300)
    try:
        assert child.stop(signal.SIGKILL) == -signal.SIGKILL
    finally:
        executor_context.__exit__(None, None, None)
    report = inspect_bag(tmp_path / 'bag')
    assert report.truncated and not report.files[-1].complete and report.files[-1].stopped_by
    assert report.metadata_message_count is not None and report.metadata_message_count <= report.message_count
    assert {t: report.topic_message_counts[t] for t in expected} == expected   # all before the last checkpoint
    recover_bag(tmp_path / 'bag', tmp_path / 'recovered')
    values, _ = read_back(tmp_path / 'recovered')
    assert [SEQUENCE_NUMBER['/cmd_wheel_effort'](m) for m in values['/cmd_wheel_effort']] == [
        float(i) for i in range(300)]


def test_the_process_refuses_an_existing_bag_with_the_reason_and_exit_code_2(tmp_path):
    (tmp_path / 'bag').mkdir()
    (tmp_path / 'bag' / 'bag_0.mcap').write_bytes(b'old')
    result = subprocess.run([sys.executable, '-m', 'wmr_bringup.recorder_node', '--ros-args', '-p',
                             f'output:={tmp_path / "bag"}'], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and 'not empty' in result.stderr
    assert (tmp_path / 'bag' / 'bag_0.mcap').read_bytes() == b'old'
