"""What raw CDR saves (issue 14, docs/robot.md §6): publishing from wmr_common/cdr_messages.py's encoders
against filling and publishing rclpy message objects, and state_estimator's CPU per estimate against a
bare node that only does its messaging.

1. publish: nav_msgs/Odometry, sensor_msgs/Imu, sensor_msgs/JointState, N times each way, interleaved
   over 3 rounds, CPU µs per message (process time) and the ratio encoder / message object.
2. state_estimator: a feeder process publishes `odom` at 200 Hz and `imu/data` at 100 Hz (raw, real
   stamps); the node runs in this process on the package's executor for --window-s, then a bare node
   with the same raw subscriptions that republishes each odom's bytes: CPU µs per estimate, both.

    .venv/bin/python bench/bench_raw_messages.py [--window-s 10]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 110))

import rclpy  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.qos import QoSProfile, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from wmr_common.cdr_messages import ImuEncoder, JointStateEncoder, OdometryEncoder  # noqa: E402
from wmr_common.node_runtime import make_executor  # noqa: E402
from wmr_common.ros_time import stamp_from_ns  # noqa: E402
from wmr_common.wheel_command import WHEEL_JOINTS  # noqa: E402

MESSAGES = 5000
TWIST_COVARIANCE = [1e-3 if k in (0, 35) else 0.0 for k in range(36)]


def feed(duration_s: float) -> None:
    """The feeder process: odom at 200 Hz, imu/data at 100 Hz, raw, stamped with the node clock."""
    rclpy.init()
    node = rclpy.create_node('bench_feeder')
    odom_pub = node.create_publisher(Odometry, 'odom', qos_profile_sensor_data)
    imu_pub = node.create_publisher(Imu, 'imu/data', qos_profile_sensor_data)
    odometry = OdometryEncoder('odom', 'base_link', twist_covariance=TWIST_COVARIANCE)
    imu = ImuEncoder('imu_link', [-1.0] + [0.0] * 8, [7.6e-7] * 9, [9.6e-3] * 9)
    start = time.monotonic()
    step = 0
    while time.monotonic() - start < duration_s:
        step += 1
        while time.monotonic() < start + step * 0.005:
            time.sleep(0.0005)
        now_ns = node.get_clock().now().nanoseconds
        odom_pub.publish(odometry.encode(now_ns, 0.001 * step, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0))
        if step % 2 == 0:
            imu_pub.publish(imu.encode(now_ns, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 9.81))
    node.destroy_node()
    rclpy.shutdown()


def publish_costs(node) -> None:
    qos = QoSProfile(depth=10)
    odometry_msg, imu_msg = Odometry(), Imu()
    odometry_msg.header.frame_id, odometry_msg.child_frame_id, imu_msg.header.frame_id = 'odom', 'base_link', 'imu_link'
    joints_msg = JointState(name=list(WHEEL_JOINTS))
    encoders = {'Odometry': OdometryEncoder('odom', 'base_link'), 'Imu': ImuEncoder('imu_link'),
                'JointState': JointStateEncoder(WHEEL_JOINTS)}
    pubs = {name: node.create_publisher(kind, f'bench/{name}', qos)
            for name, kind in (('Odometry', Odometry), ('Imu', Imu), ('JointState', JointState))}

    def with_message(name: str, k: int) -> None:
        if name == 'Odometry':
            msg = odometry_msg
            msg.header.stamp = stamp_from_ns(k * 1000)
            msg.pose.pose.position.x, msg.pose.pose.position.y = 0.001 * k, 2.0
            q = msg.pose.pose.orientation
            q.z, q.w = 0.1, 0.995
            msg.twist.twist.linear.x, msg.twist.twist.angular.z = 0.3, 0.1
        elif name == 'Imu':
            msg = imu_msg
            msg.header.stamp = stamp_from_ns(k * 1000)
            msg.angular_velocity.z, msg.linear_acceleration.z = 0.001 * k, 9.81
        else:
            msg = joints_msg
            msg.header.stamp = stamp_from_ns(k * 1000)
            msg.position, msg.velocity, msg.effort = [0.001 * k, 2.0], [0.5, 0.6], [0.1, -0.1]
        pubs[name].publish(msg)

    def with_encoder(name: str, k: int) -> None:
        encoder = encoders[name]
        if name == 'Odometry':
            data = encoder.encode(k * 1000, 0.001 * k, 2.0, 0.0, 0.0, 0.0, 0.1, 0.995, 0.3, 0.0, 0.0, 0.0, 0.0, 0.1)
        elif name == 'Imu':
            data = encoder.encode(k * 1000, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.001 * k, 0.0, 0.0, 9.81)
        else:
            data = encoder.encode(k * 1000, (0.001 * k, 2.0), (0.5, 0.6), (0.1, -0.1))
        pubs[name].publish(data)

    print(f'1. publish, CPU µs per message ({MESSAGES:,} per round), load average {os.getloadavg()[0]:.1f}')
    for round_index in range(3):
        cells = []
        for name in pubs:
            costs = []
            for way in (with_message, with_encoder):
                t0 = time.process_time()
                for k in range(MESSAGES):
                    way(name, k)
                costs.append((time.process_time() - t0) / MESSAGES * 1e6)
            cells.append(f'{name} {costs[0]:5.1f} -> {costs[1]:4.1f} ({costs[1] / costs[0]:.2f}x)')
        print(f'   round {round_index + 1}: message object -> encoder: ' + '; '.join(cells))


def estimator_cost(window_s: float) -> None:
    from wmr_control.estimator_node import StateEstimatorNode  # noqa: PLC0415

    class Bare(rclpy.node.Node):
        def __init__(self) -> None:
            super().__init__('state_estimator')
            self.published = 0
            self.pub = self.create_publisher(Odometry, 'odometry/filtered', QoSProfile(depth=10))
            self.create_subscription(Odometry, 'odom', self._on_odom, qos_profile_sensor_data, raw=True)
            self.create_subscription(Imu, 'imu/data', lambda data: self.get_clock().now(), qos_profile_sensor_data,
                                     raw=True)

        def _on_odom(self, data: bytes) -> None:
            self.get_clock().now()
            self.pub.publish(data)
            self.published += 1

    print(f'2. state_estimator fed odom 200 Hz + imu/data 100 Hz, {window_s:g} s windows after 3 s')
    for label, make in (('state_estimator', StateEstimatorNode), ('bare node (its messaging only)', Bare)):
        feeder = subprocess.Popen([sys.executable, __file__, '--feed', str(window_s + 4.0)])
        node = make()
        executor = make_executor()
        executor.add_node(node)
        try:
            for phase_s in (3.0, window_s):
                start_cpu, start_count, end = time.process_time(), node.published, time.monotonic() + phase_s
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.1)
            used, count = time.process_time() - start_cpu, node.published - start_count
            print(f'   {label}: {count} estimates, {100 * used / window_s:.1f} % of a core, '
                  f'{1e6 * used / max(count, 1):,.0f} µs per estimate; load average {os.getloadavg()[0]:.1f}')
        finally:
            executor.remove_node(node)
            node.destroy_node()
            executor.shutdown()
            feeder.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--window-s', type=float, default=10.0)
    parser.add_argument('--feed', type=float, help=argparse.SUPPRESS)   # the feeder process
    args = parser.parse_args()
    if args.feed is not None:
        return feed(args.feed)
    rclpy.init()
    node = rclpy.create_node('bench_raw_messages')
    try:
        publish_costs(node)
    finally:
        node.destroy_node()
    estimator_cost(args.window_s)
    rclpy.shutdown()


if __name__ == '__main__':
    main()
