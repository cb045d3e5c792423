"""The encoders of wmr_common.cdr_messages on a real rclpy graph: `publish(bytes)` (rclpy's publish_raw)
of an encoder's bytes reaches an ordinary subscription as the message those bytes stand for."""
import pytest
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Imu, JointState
from support import ros_executor, spin_until

from wmr_common.cdr_messages import ImuEncoder, JointStateEncoder, OdometryEncoder
from wmr_common.ros_time import ns_from_stamp

pytestmark = pytest.mark.integration


def test_encoded_bytes_published_raw_arrive_as_messages():
    with ros_executor() as executor:
        import rclpy

        node = rclpy.create_node('cdr_publisher', context=executor.context)
        executor.add_node(node)
        qos = QoSProfile(depth=50)
        received = {name: [] for name in ('odom', 'imu', 'joints')}
        pubs = {'odom': node.create_publisher(Odometry, 'odom', qos), 'imu': node.create_publisher(Imu, 'imu', qos),
                'joints': node.create_publisher(JointState, 'joints', qos)}
        for name, kind in (('odom', Odometry), ('imu', Imu), ('joints', JointState)):
            node.create_subscription(kind, name, received[name].append, qos)
        assert spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()))
        odometry = OdometryEncoder('odom', 'base_link', [float(i) for i in range(36)], [0.5] * 36)
        imu = ImuEncoder('imu_link', [-1.0] + [0.0] * 8, [0.1] * 9, [0.2] * 9)
        joints = JointStateEncoder(['left_wheel_joint', 'right_wheel_joint'])
        for k in range(1, 6):
            stamp_ns = 1_000_000_000 * k + 5_000_000
            pubs['odom'].publish(odometry.encode(stamp_ns, k, -k, 0.0, 0.0, 0.0, 0.6, 0.8, 0.3, 0.0, 0.0, 0.0, 0.0, -0.2))
            pubs['imu'].publish(imu.encode(stamp_ns, 0.0, 0.0, 0.0, 1.0, 0.01, 0.02, k, 0.1, 0.2, 9.81))
            pubs['joints'].publish(joints.encode(stamp_ns, (k, 2.0 * k), (0.5, 0.6), (-0.1, 0.1)))
        assert spin_until(executor, lambda: all(len(r) == 5 for r in received.values()))
        for k, (o, i, j) in enumerate(zip(received['odom'], received['imu'], received['joints']), start=1):
            stamp_ns = 1_000_000_000 * k + 5_000_000
            assert ns_from_stamp(o.header.stamp) == ns_from_stamp(i.header.stamp) == ns_from_stamp(j.header.stamp) == stamp_ns
            assert (o.header.frame_id, o.child_frame_id, i.header.frame_id) == ('odom', 'base_link', 'imu_link')
            p, q = o.pose.pose.position, o.pose.pose.orientation
            assert (p.x, p.y, q.z, q.w, o.twist.twist.linear.x, o.twist.twist.angular.z) == (k, -k, 0.6, 0.8, 0.3, -0.2)
            assert list(o.pose.covariance) == [float(n) for n in range(36)] and list(o.twist.covariance) == [0.5] * 36
            assert (i.angular_velocity.z, i.linear_acceleration.z, i.orientation.w) == (k, 9.81, 1.0)
            assert i.orientation_covariance[0] == -1.0 and list(i.linear_acceleration_covariance) == [0.2] * 9
            assert j.name == ['left_wheel_joint', 'right_wheel_joint']
            assert (list(j.position), list(j.velocity), list(j.effort)) == ([k, 2.0 * k], [0.5, 0.6], [-0.1, 0.1])
