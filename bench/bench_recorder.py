"""Recorder throughput: published vs recorded, and capacity in messages/s (targets: 0 lost, >= 10,000 msg/s).

Three processes: this orchestrator, the recorder (`python -m wmr_bringup.recorder_node`, as deployed)
and a publisher (this script with --publish). Two runs:
- steady: 1 kHz nav_msgs/Odometry on `odom` + 1 kHz sensor_msgs/Imu on `imu/data` + 200 Hz
  sensor_msgs/JointState on `cmd_wheel_effort` (2,200 msg/s) for `--duration` s (default 60);
- burst: `--burst` messages per topic published as fast as one Python process can; the recorder's
  capacity is what it wrote per second of its own log time over the burst.
Lost messages are located by their sequence numbers (runs of consecutive losses). Also the pure
write path (BagWriter.write alone). Usage:
    python bench/bench_recorder.py [--duration 60] [--burst 20000] [--compression zstd|none|lz4]
                                   [--executor events|single] [--depth 1000]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from wmr_common.ros_domain import claim_domain

REPO = Path(__file__).resolve().parent.parent
STEADY_RATES_HZ = {'odom': 1000, 'imu/data': 1000, 'cmd_wheel_effort': 200}


# --- publisher process ----------------------------------------------------------------------------

def publish(mode: str, duration_s: float, burst: int) -> None:
    """Publish the streams once the recorder listens; print the counts sent as one JSON line."""
    import rclpy  # the orchestrator needs no rclpy
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from sensor_msgs.msg import Imu, JointState

    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    odom, imu = Odometry(child_frame_id='base_link'), Imu()
    command = JointState(name=['left_wheel_joint', 'right_wheel_joint'], effort=[0.0, 0.0])
    streams = {   # topic: (publisher, message, set the sequence number)
        'odom': (node.create_publisher(Odometry, 'odom', QoSProfile(depth=10)), odom,
                 lambda i: setattr(odom.pose.pose.position, 'x', float(i))),
        'imu/data': (node.create_publisher(Imu, 'imu/data', qos_profile_sensor_data), imu,
                     lambda i: setattr(imu.angular_velocity, 'z', float(i))),
        'cmd_wheel_effort': (node.create_publisher(JointState, 'cmd_wheel_effort', QoSProfile(depth=1)), command,
                             lambda i: setattr(command, 'effort', [float(i), -float(i)])),
    }
    deadline = time.monotonic() + 60
    while any(p.get_subscription_count() == 0 for p, _, _ in streams.values()):
        if time.monotonic() > deadline:
            raise SystemExit('publisher: the recorder never subscribed')
        time.sleep(0.05)
    time.sleep(0.5)   # let discovery settle on both sides
    sent = dict.fromkeys(streams, 0)
    start = time.monotonic()
    if mode == 'steady':   # paced by the clock, catching up after oversleeping: exactly rate x duration
        total = {topic: round(duration_s * rate) for topic, rate in STEADY_RATES_HZ.items()}
        while True:
            elapsed = time.monotonic() - start
            for topic, (publisher, message, number) in streams.items():
                due = min(int(elapsed * STEADY_RATES_HZ[topic]) + 1, total[topic])
                while sent[topic] < due:
                    number(sent[topic])
                    publisher.publish(message)
                    sent[topic] += 1
            if elapsed >= duration_s:
                break
            time.sleep(0.0005)
    else:
        for i in range(burst):
            for topic, (publisher, message, number) in streams.items():
                number(i)
                publisher.publish(message)
                sent[topic] += 1
    wall_s = time.monotonic() - start
    time.sleep(1.0)   # reliable repairs
    print(json.dumps({'sent': sent, 'wall_s': wall_s}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


# --- orchestrator ---------------------------------------------------------------------------------

def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def run(mode: str, args, workdir: Path) -> dict:
    from wmr_bringup.bag_inspection import inspect_bag

    bag = workdir / f'{mode}_bag'
    env = dict(os.environ, WMR_EXECUTOR=args.executor)
    topics = '[' + ','.join(STEADY_RATES_HZ) + ']'
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'wmr_bringup.recorder_node', '--ros-args', '-p', f'output:={bag}',
         '-p', f'topics:={topics}', '-p', f'compression:={args.compression}', '-p', 'discovery_period_s:=0.1',
         '-p', f'subscription_depth:={args.depth}', '--log-level', 'warn'], cwd=REPO, env=env)
    publisher = subprocess.Popen(
        [sys.executable, __file__, '--publish', mode, '--duration', str(args.duration), '--burst', str(args.burst)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    try:
        cpu_before = cpu_seconds(recorder.pid)
        output, _ = publisher.communicate(timeout=args.duration + 180)
        if publisher.returncode:
            raise SystemExit(f'publisher failed ({publisher.returncode})')
        result = json.loads(output.strip().splitlines()[-1])
        time.sleep(2.0)   # the recorder drains its queues
        cpu = cpu_seconds(recorder.pid) - cpu_before
    finally:
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=60)
    report = inspect_bag(bag)
    recorded = {topic: report.topic_message_counts.get('/' + topic, 0) for topic in STEADY_RATES_HZ}
    result['gaps'] = missing_runs(bag, result['sent'])
    result.update(recorded=recorded, bag_bytes=report.readable_bytes, truncated=report.truncated,
                  recorder_cpu_s=cpu, record_span_s=report.duration_ns / 1e9)
    return result


def missing_runs(bag: Path, sent: dict) -> dict:
    """Per topic, the runs of sequence numbers missing from the bag, as (first, length)."""
    from rosbags.highlevel import AnyReader

    numbers = {topic: set() for topic in sent}
    with AnyReader([bag]) as reader:
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            topic = connection.topic[1:]
            if topic == 'odom':
                numbers[topic].add(int(msg.pose.pose.position.x))
            elif topic == 'imu/data':
                numbers[topic].add(int(msg.angular_velocity.z))
            else:
                numbers[topic].add(int(msg.effort[0]))
    runs = {}
    for topic, count in sent.items():
        missing = sorted(set(range(count)) - numbers[topic])
        topic_runs = []
        for number in missing:
            if topic_runs and topic_runs[-1][0] + topic_runs[-1][1] == number:
                topic_runs[-1][1] += 1
            else:
                topic_runs.append([number, 1])
        runs[topic] = [tuple(run) for run in topic_runs]
    return runs


def write_path_us(compression: str, count: int = 50_000) -> float:
    """µs per BagWriter.write of a 724-byte payload (the Odometry CDR size), no ROS involved."""
    from wmr_bringup.bag_writer import BagWriter, qos_profile
    from wmr_bringup.message_definitions import definition_from_share

    folder = Path(tempfile.mkdtemp(prefix='wmr_write_path_')) / 'bag'
    payload = bytes(range(256)) * 2 + bytes(212)
    try:
        with BagWriter(folder, compression=compression) as bag:
            bag.add_topic('/odom', 'nav_msgs/msg/Odometry', definition_from_share('nav_msgs/msg/Odometry'),
                          [qos_profile()])
            start = time.perf_counter()
            for i in range(count):
                bag.write('/odom', i * 1000, payload)
            elapsed = time.perf_counter() - start
        return elapsed / count * 1e6
    finally:
        shutil.rmtree(folder.parent)


def add_message_us(writer_class, compression: str, count: int = 50_000) -> float:
    """µs per add_message of a 724-byte payload into an in-memory MCAP (1 MiB chunks), no ROS involved."""
    import io

    from wmr_bringup.bag_writer import COMPRESSIONS

    writer = writer_class(io.BytesIO(), chunk_size=1024 * 1024, compression=COMPRESSIONS[compression])
    writer.start(profile='ros2', library='bench')
    channel = writer.register_channel(topic='/odom', message_encoding='cdr',
                                      schema_id=writer.register_schema(name='nav_msgs/msg/Odometry',
                                                                       encoding='ros2msg', data=b''))
    payload = bytes(range(256)) * 2 + bytes(212)
    start = time.perf_counter()
    for i in range(count):
        writer.add_message(channel_id=channel, log_time=i * 1000, data=payload, publish_time=i * 1000)
    elapsed = time.perf_counter() - start
    writer.finish()
    return elapsed / count * 1e6


def show(mode: str, result: dict) -> None:
    sent, recorded = result['sent'], result['recorded']
    total_sent, total_recorded = sum(sent.values()), sum(recorded.values())
    lost = total_sent - total_recorded
    offered = total_sent / result['wall_s']
    print(f'{mode}: published {total_sent} msgs in {result["wall_s"]:.2f} s ({offered:,.0f} msg/s offered)')
    for topic in STEADY_RATES_HZ:
        runs = result['gaps'][topic]
        where = f'  in {len(runs)} runs, longest {max(n for _, n in runs)} (first at #{runs[0][0]})' if runs else ''
        print(f'  {topic:<17} published {sent[topic]:>7}  recorded {recorded[topic]:>7}  '
              f'lost {sent[topic] - recorded[topic]}{where}')
    print(f'  lost {lost} ({100 * lost / total_sent:.3f} %); recorder CPU {result["recorder_cpu_s"]:.2f} s '
          f'(start-up and the 2 s drain included) = {100 * result["recorder_cpu_s"] / result["wall_s"]:.0f} % '
          'of one core over the publishing time; '
          f'bag {result["bag_bytes"] / 1e6:.2f} MB, complete: {not result["truncated"]}')
    if mode == 'burst' and result['record_span_s'] > 0:
        print(f'  capacity: {total_recorded / result["record_span_s"]:,.0f} msg/s recorded over '
              f'{result["record_span_s"]:.2f} s of receive time')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=60.0, help='steady run length [s]')
    parser.add_argument('--burst', type=int, default=20_000, help='messages per topic in the burst')
    parser.add_argument('--compression', default='zstd', choices=('none', 'zstd', 'lz4'))
    parser.add_argument('--executor', default='events', choices=('events', 'single'))
    parser.add_argument('--depth', type=int, default=1000, help='recorder subscription_depth')
    parser.add_argument('--publish', choices=('steady', 'burst'), help=argparse.SUPPRESS)
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if 'ROS_DOMAIN_ID' not in os.environ:   # a free domain, held until the bench ends; children inherit it
        domain = claim_domain()
        os.environ['ROS_DOMAIN_ID'] = str(domain.domain_id)
    os.environ.setdefault('ROS_LOG_DIR', str(REPO / 'build' / 'ros_log'))
    if args.publish:
        publish(args.publish, args.duration, args.burst)
        return
    sys.path.insert(0, str(REPO))
    print(f'BagWriter.write alone ({args.compression}): {write_path_us(args.compression):.1f} us/msg')
    from mcap.writer import Writer

    from wmr_bringup.bag_writer import ChunkedWriter
    theirs, ours = add_message_us(Writer, args.compression), add_message_us(ChunkedWriter, args.compression)
    print(f'add_message ({args.compression}): mcap Writer {theirs:.1f} us/msg, ChunkedWriter {ours:.1f} us/msg '
          f'({theirs / ours:.1f}x; the same bytes, test_bag_writer.py)')
    print(f'recorder: executor {args.executor}, compression {args.compression}, subscription_depth {args.depth}')
    workdir = Path(tempfile.mkdtemp(prefix='wmr_bench_recorder_'))
    try:
        for mode in ('steady', 'burst'):
            show(mode, run(mode, args, workdir))
    finally:
        shutil.rmtree(workdir)


if __name__ == '__main__':
    main()
