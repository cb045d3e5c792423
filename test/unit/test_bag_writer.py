"""BagWriter bags read back by rosbags, mcap and mcap_ros2; splitting; what survives a crash; inspect/recover."""
import io
import shutil
import struct

import warnings

import pytest
import yaml
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from sensor_msgs.msg import Imu, JointState

from wmr_bringup.bag_inspection import inspect_bag, recover_bag
from wmr_bringup.bag_writer import (BagWriter, ChunkedWriter, parse_custom_data, qos_profile, qos_profiles_yaml,
                                    writer_class)
from wmr_bringup.message_definitions import definition_from_share

with warnings.catch_warnings():   # the module warns that it is deprecated; read_ros2_messages still works
    warnings.simplefilter('ignore', DeprecationWarning)
    from mcap_ros2.reader import read_ros2_messages

ODOM_HASH = 'RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0'
RUN = {'algorithm': 'afnndsc', 'seed': '7', 'control_period_s': '0.005'}
MS = 1_000_000


def odom(i):
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
    msg.pose.pose.position.x = float(i)
    msg.pose.covariance[35] = i / 3
    return serialize_message(msg)


def imu(i):
    msg = Imu()
    msg.header.frame_id = 'imu_link'
    msg.angular_velocity.z = -float(i)
    return serialize_message(msg)


def joints(i):
    # every array filled: serialize_message pads a JointState with empty double arrays with up to 8
    # stray bytes, which rosbags rejects ("CDR message size mismatch"); messages off the wire are exact
    return serialize_message(JointState(name=['left_wheel_joint', 'right_wheel_joint'], position=[1.0, 2.0],
                                        velocity=[0.0, 0.0], effort=[0.5 * i, -0.5 * i]))


TOPICS = {   # topic: (type, encoder, offered QoS, type hash)
    '/odom': ('nav_msgs/msg/Odometry', odom, [qos_profile()], ODOM_HASH),
    '/imu/data': ('sensor_msgs/msg/Imu', imu, [qos_profile('best_effort'), qos_profile('reliable')], None),
    '/trajectory': ('sensor_msgs/msg/JointState', joints, [qos_profile('reliable', 'transient_local', history='keep_last',
                                                                         depth=1)], None),
}


def write_bag(path, counts, **options):
    """A closed bag of TOPICS with counts[topic] messages each, interleaved 1 ms apart."""
    with BagWriter(path, custom_data=RUN, **options) as bag:
        add_topics(bag)
        fill(bag, counts)


def add_topics(bag):
    for topic, (type_name, _, profiles, type_hash) in TOPICS.items():
        bag.add_topic(topic, type_name, definition_from_share(type_name), profiles, type_hash)


def fill(bag, ends, start=0):
    """Messages number start .. ends[topic] - 1 of each topic; number i has log time i ms + len(topic) ns."""
    for i in range(start, max(ends.values())):
        for topic, end in ends.items():
            if i < end:
                bag.write(topic, i * MS + len(topic), TOPICS[topic][1](i))


def sequence_number(msg):
    """The i that odom(i), imu(i) or joints(i) encoded, from a decoded message."""
    if hasattr(msg, 'pose'):
        return msg.pose.pose.position.x
    if hasattr(msg, 'angular_velocity'):
        return -msg.angular_velocity.z
    return msg.effort[0] * 2


def metadata_of(path):
    return yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


COUNTS = {'/odom': 300, '/imu/data': 250, '/trajectory': 1}


@pytest.mark.parametrize('compression', ['none', 'zstd', 'lz4'])
def test_rosbags_opens_the_folder_and_the_bare_mcap_and_every_message_decodes(tmp_path, compression):
    bag = tmp_path / 'run1'
    write_bag(bag, COUNTS, compression=compression)
    with Reader(bag) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == COUNTS
        assert reader.message_count == sum(COUNTS.values())
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert [q.reliability for q in qos['/imu/data']] == [QosReliability.BEST_EFFORT, QosReliability.RELIABLE]
        trajectory_qos, = qos['/trajectory']
        assert (trajectory_qos.durability, trajectory_qos.history, trajectory_qos.depth) == (
            QosDurability.TRANSIENT_LOCAL, QosHistory.KEEP_LAST, 1)
        assert {c.topic: c.digest for c in reader.connections}['/odom'] == ODOM_HASH
    for source in ([bag], [bag / 'run1_0.mcap']):
        with AnyReader(source) as reader:
            seen = {topic: [] for topic in COUNTS}
            for connection, _, raw in reader.messages():
                seen[connection.topic].append(sequence_number(reader.deserialize(raw, connection.msgtype)))
        assert seen == {topic: [float(i) for i in range(n)] for topic, n in COUNTS.items()}
    seen = {topic: [] for topic in COUNTS}
    for message in read_ros2_messages(str(bag / 'run1_0.mcap')):
        seen[message.channel.topic].append(sequence_number(message.ros_msg))
        assert message.log_time_ns == int(sequence_number(message.ros_msg)) * MS + len(message.channel.topic)
    assert seen == {topic: [float(i) for i in range(n)] for topic, n in COUNTS.items()}


def test_mcap_layout_is_what_ros2_bag_and_foxglove_need(tmp_path):
    bag = tmp_path / 'run1'
    write_bag(bag, COUNTS, compression='zstd')
    with open(bag / 'run1_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {'nav_msgs/msg/Odometry', 'sensor_msgs/msg/Imu', 'sensor_msgs/msg/JointState'}
        assert {s.encoding for s in schemas.values()} == {'ros2msg'}
        assert schemas['nav_msgs/msg/Odometry'].data.decode() == definition_from_share('nav_msgs/msg/Odometry')
        channels = {c.topic: c for c in summary.channels.values()}
        assert {c.message_encoding for c in channels.values()} == {'cdr'}
        for topic, (_, _, profiles, type_hash) in TOPICS.items():
            assert yaml.safe_load(channels[topic].metadata['offered_qos_profiles']) == profiles
            assert channels[topic].metadata.get('topic_type_hash') == type_hash
        stats = summary.statistics
        assert stats.message_count == sum(COUNTS.values()) and stats.channel_count == 3
        assert {channels_by_id.topic: stats.channel_message_counts[cid]
                for cid, channels_by_id in summary.channels.items()} == COUNTS
        assert summary.chunk_indexes and all(index.message_index_offsets for index in summary.chunk_indexes)
        assert {index.compression for index in summary.chunk_indexes} == {'zstd'}
        record, = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
    embedded = yaml.safe_load(record.metadata['serialized_metadata'])
    assert embedded['custom_data'] == RUN and embedded['version'] == 9
    bare = inspect_bag(bag / 'run1_0.mcap')
    assert not bare.truncated and bare.topic_message_counts == COUNTS and bare.metadata_message_count is None
    (bag / 'metadata.yaml').unlink()
    assert inspect_bag(bag).truncated              # a folder without its metadata.yaml is not a whole bag


def test_metadata_yaml_has_the_rosbag2_v9_layout_and_matches_the_channels(tmp_path):
    bag = tmp_path / 'run1'
    write_bag(bag, COUNTS)
    metadata = metadata_of(bag)
    assert list(metadata) == ['version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
                              'topics_with_message_count', 'compression_format', 'compression_mode',
                              'relative_file_paths', 'files', 'custom_data', 'ros_distro']
    assert (metadata['version'], metadata['storage_identifier'], metadata['ros_distro']) == (9, 'mcap', 'jazzy')
    assert (metadata['compression_format'], metadata['compression_mode']) == ('', '')
    assert metadata['message_count'] == 551 and metadata['custom_data'] == RUN
    assert metadata['starting_time'] == {'nanoseconds_since_epoch': len('/odom')}
    assert metadata['duration'] == {'nanoseconds': 299 * MS}
    assert metadata['relative_file_paths'] == ['run1_0.mcap']
    assert metadata['files'] == [{'path': 'run1_0.mcap', 'starting_time': {'nanoseconds_since_epoch': 5},
                                  'duration': {'nanoseconds': 299 * MS}, 'message_count': 551}]
    entries = {e['topic_metadata']['name']: e for e in metadata['topics_with_message_count']}
    for topic, (type_name, _, profiles, type_hash) in TOPICS.items():
        entry = entries[topic]
        assert list(entry['topic_metadata']) == ['name', 'type', 'serialization_format', 'offered_qos_profiles',
                                                 'type_description_hash']
        assert entry['topic_metadata']['type'] == type_name
        assert entry['topic_metadata']['serialization_format'] == 'cdr'
        assert entry['topic_metadata']['offered_qos_profiles'] == profiles   # a sequence, equal to the channel's
        assert entry['topic_metadata']['type_description_hash'] == (type_hash or '')
        assert entry['message_count'] == COUNTS[topic]


def test_qos_profile_is_the_rosbag2_v9_profile():
    assert yaml.safe_load(qos_profiles_yaml([qos_profile()])) == [{
        'history': 'unknown', 'depth': 0, 'reliability': 'reliable', 'durability': 'volatile',
        'deadline': {'sec': 9223372036, 'nsec': 854775807}, 'lifespan': {'sec': 9223372036, 'nsec': 854775807},
        'liveliness': 'automatic', 'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
        'avoid_ros_namespace_conventions': False}]
    assert qos_profile(deadline_ns=1_500_000_000)['deadline'] == {'sec': 1, 'nsec': 500_000_000}
    assert qos_profiles_yaml([]) == ''
    with pytest.raises(ValueError, match='reliability'):
        qos_profile('sometimes')
    with pytest.raises(ValueError, match='depth'):
        qos_profile(depth=-1)


def test_size_split_gives_complete_files_that_read_back_as_one_bag(tmp_path):
    bag = tmp_path / 'long'
    counts = {'/odom': 3000, '/imu/data': 3000}
    write_bag(bag, counts, compression='none', max_file_size_bytes=256 * 1024)
    metadata = metadata_of(bag)
    names = metadata['relative_file_paths']
    assert len(names) >= 4 and names == [f'long_{i}.mcap' for i in range(len(names))]
    assert sorted(p.name for p in bag.glob('*.mcap')) == sorted(names)
    assert sum(f['message_count'] for f in metadata['files']) == 6000 == metadata['message_count']
    for file in metadata['files'][:-1]:   # each ends at the first chunk boundary past the limit
        assert 256 * 1024 <= (bag / file['path']).stat().st_size <= 2 * 256 * 1024 + 64 * 1024
    with Reader(bag) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {**counts, '/trajectory': 0}
        assert sum(1 for _ in reader.messages()) == 6000
    with AnyReader([bag]) as reader:
        xs = [reader.deserialize(raw, c.msgtype).pose.pose.position.x
              for c, _, raw in reader.messages() if c.topic == '/odom']
    assert xs == [float(i) for i in range(3000)]
    report = inspect_bag(bag)
    assert not report.truncated and report.topic_message_counts == {**counts, '/trajectory': 0}
    assert [f.message_count for f in report.files] == [f['message_count'] for f in metadata['files']]


def test_duration_split_starts_a_file_per_interval_of_log_time(tmp_path):
    bag = tmp_path / 'timed'
    with BagWriter(bag, max_file_duration_ns=1000 * MS) as writer:
        add_topics(writer)
        for i in range(3500):
            writer.write('/odom', i * MS, odom(i))
    files = metadata_of(bag)['files']
    assert [f['message_count'] for f in files] == [1000, 1000, 1000, 500]
    assert [f['starting_time']['nanoseconds_since_epoch'] for f in files] == [0, 1000 * MS, 2000 * MS, 3000 * MS]
    assert all(f['duration']['nanoseconds'] == 999 * MS for f in files[:3])
    with Reader(bag) as reader:
        assert reader.message_count == 3500


def test_a_killed_writer_leaves_everything_up_to_the_last_flush_and_complete_chunk(tmp_path):
    bag = tmp_path / 'killed'
    writer = BagWriter(bag, compression='zstd', chunk_size_bytes=32 * 1024, custom_data=RUN)
    add_topics(writer)
    fill(writer, {'/odom': 2000, '/imu/data': 2000})
    writer.flush()                        # a checkpoint: metadata.yaml says 4000
    fill(writer, {'/odom': 2020, '/imu/data': 2020}, start=2000)   # 40 messages, less than a chunk: in memory
    # the process dies here: no close(). The file is what the OS has.
    killed = tmp_path / 'copy'
    shutil.copytree(bag, killed)
    report = inspect_bag(killed)
    assert report.truncated and report.metadata_message_count == 4000 and report.custom_data == RUN
    assert report.message_count == 4000
    assert report.topic_message_counts == {'/odom': 2000, '/imu/data': 2000, '/trajectory': 0}
    file, = report.files
    assert not file.complete and file.lost_bytes == 0 and 'EndOfFile' in file.stopped_by
    assert (report.start_ns, report.end_ns) == (len('/odom'), 1999 * MS + len('/imu/data'))
    # the tools refuse a file without summary; the recovered copy opens everywhere
    with pytest.raises(ReaderError, match='File end magic is invalid'):
        with Reader(killed):
            pass
    recovered = tmp_path / 'recovered'
    assert recover_bag(killed, recovered).message_count == 4000
    with Reader(recovered) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == report.topic_message_counts
        assert {c.topic: c.digest for c in reader.connections}['/odom'] == ODOM_HASH
    assert metadata_of(recovered)['custom_data'] == RUN
    writer.close()
    assert inspect_bag(bag).message_count == 4040 and not inspect_bag(bag).truncated


def test_a_file_cut_inside_a_chunk_yields_exactly_the_complete_chunks(tmp_path):
    bag = tmp_path / 'cut'
    write_bag(bag, {'/odom': 3000, '/imu/data': 3000}, compression='zstd', chunk_size_bytes=64 * 1024)
    path = bag / 'cut_0.mcap'
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        chunks = reader.get_summary().chunk_indexes
        log_times = [message.log_time for _, _, message in reader.iter_messages()]
    assert len(chunks) >= 4
    cut_at = chunks[-2].chunk_start_offset + chunks[-2].chunk_length // 2   # half-way through the last-but-one
    path.write_bytes(path.read_bytes()[:cut_at])
    in_complete_chunks = sum(t <= chunks[-3].message_end_time for t in log_times)

    # mcap's seeking reader needs the footer; its non-seeking reader yields the complete chunks, then raises
    with open(path, 'rb') as stream, pytest.raises(McapError):
        next(make_reader(stream).iter_messages())
    streamed = 0
    with open(path, 'rb') as stream, pytest.raises((McapError, struct.error)):
        for _ in NonSeekingReader(stream).iter_messages(log_time_order=False):
            streamed += 1
    assert streamed == in_complete_chunks
    sorted_first = 0   # docs/recording.md: the default log_time_order=True sorts first, so it yields nothing
    with open(path, 'rb') as stream, pytest.raises((McapError, struct.error)):
        for _ in NonSeekingReader(stream).iter_messages():
            sorted_first += 1
    assert sorted_first == 0

    report = inspect_bag(bag)
    file, = report.files
    assert report.message_count == file.message_count == in_complete_chunks
    assert report.truncated and not file.complete
    assert file.readable_bytes == chunks[-2].chunk_start_offset   # chunk -3 and its message indexes
    assert file.lost_bytes == cut_at - chunks[-2].chunk_start_offset


def test_refusals_carry_the_reason(tmp_path):
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    with pytest.raises(ValueError, match='not empty'):
        BagWriter(tmp_path / 'full')
    with pytest.raises(ValueError, match='compression'):
        BagWriter(tmp_path / 'a', compression='gzip')
    with pytest.raises(ValueError, match='strings'):
        BagWriter(tmp_path / 'b', custom_data={'seed': 7})
    (tmp_path / 'empty').mkdir()
    with BagWriter(tmp_path / 'empty') as bag:        # an empty folder is fine
        text = definition_from_share('nav_msgs/msg/Odometry')
        with pytest.raises(ValueError, match='package/msg/Type'):
            bag.add_topic('/odom', 'nav_msgs/Odometry', text, [])
        with pytest.raises(ValueError, match='absolute'):
            bag.add_topic('odom', 'nav_msgs/msg/Odometry', text, [])
        with pytest.raises(ValueError, match='exactly the keys'):
            bag.add_topic('/odom', 'nav_msgs/msg/Odometry', text, [{'reliability': 'reliable'}])
        bag.add_topic('/odom', 'nav_msgs/msg/Odometry', text, [])
        with pytest.raises(ValueError, match='already'):
            bag.add_topic('/odom', 'nav_msgs/msg/Odometry', text, [])
        with pytest.raises(ValueError, match='not added'):
            bag.write('/imu', 0, b'')
    with pytest.raises(ValueError, match='closed'):
        bag.write('/odom', 0, odom(0))
    assert metadata_of(tmp_path / 'empty')['message_count'] == 0


def test_custom_data_entries_are_key_value_strings():
    assert parse_custom_data(['algorithm=afnndsc', 'gains=k1=2.0,k2=3', 'note=']) == {
        'algorithm': 'afnndsc', 'gains': 'k1=2.0,k2=3', 'note': ''}
    for bad in (['seed'], ['=3'], ['a=1', 'a=2']):
        with pytest.raises(ValueError, match='custom_data'):
            parse_custom_data(bad)


@pytest.mark.parametrize('compression', [CompressionType.NONE, CompressionType.ZSTD, CompressionType.LZ4])
@pytest.mark.parametrize('use_chunking', [True, False])
def test_chunked_writer_writes_the_bytes_of_mcaps_own_writer(compression, use_chunking):
    """Its fast add_message (docs/simulator.md "Fifth round") against mcap's Writer: two channels, messages of
    varied sizes, log times out of order, chunks ended by size and by flush(), the summary at the end."""
    messages = [odom(i)[:40 + i % 300] for i in range(2000)]   # once: serialize_message's padding bytes vary

    def write(writer_class) -> bytes:
        stream = io.BytesIO()
        writer = writer_class(stream, chunk_size=4096, compression=compression, use_chunking=use_chunking)
        writer.start(profile='ros2', library='test')
        schema = writer.register_schema(name='nav_msgs/msg/Odometry', encoding='ros2msg', data=b'schema')
        channels = [writer.register_channel(topic=topic, message_encoding='cdr', schema_id=schema)
                    for topic in ('/odom', '/imu/data')]
        for i, data in enumerate(messages):
            log_time = (i * 7919) % 3000 * MS + 5
            writer.add_message(channel_id=channels[i % 3 == 0], log_time=log_time, data=data,
                               publish_time=log_time + i, sequence=i % 5)
            if i in (17, 1200):
                writer.flush()
        writer.finish()
        return stream.getvalue()

    reference = write(Writer)
    assert len(reference) > 100_000
    assert write(ChunkedWriter) == reference


def test_the_fast_writer_is_used_only_with_the_mcap_release_it_was_tested_on():
    """ChunkedWriter reads mcap's private state: another mcap release (setup.py does not pin it) gets mcap's
    own Writer; the release installed here is the tested one, so recordings here use the fast one."""
    import wmr_bringup.bag_writer as bag_writer

    assert writer_class() is ChunkedWriter is bag_writer.WRITER_CLASS
    assert writer_class('1.6.0') is ChunkedWriter
    for other in ('1.6.1', '1.7.0', '2.0.0', '1.5.0'):
        assert writer_class(other) is Writer
