"""wmr_common.node_runtime.SimClockFeed on a real rclpy graph: the use_sim_time nodes of a process share
one /clock subscription and read every published time, each node's use_sim_time still its own, and a
malformed clock message changes nothing; node_runtime.clock_reader reads what Clock.now() reads."""
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from support import ros_executor, spin_until

from wmr_common.cdr_messages import clock_to_cdr
from wmr_common.node_runtime import SimClockFeed, clock_reader

pytestmark = pytest.mark.integration

ONE_DAY_NS = 86_400 * 1_000_000_000   # sim times here are below it, system time far above


def test_sim_time_nodes_share_one_clock_subscription_and_keep_their_own_use_sim_time():
    with ros_executor() as executor:
        import rclpy

        def node(name, sim_time):
            created = rclpy.create_node(name, context=executor.context,
                                        parameter_overrides=[Parameter('use_sim_time', value=sim_time)])
            executor.add_node(created)
            return created

        first, second, wall = node('first', True), node('second', True), node('wall', False)
        publisher_node = node('clock_source', False)
        before = publisher_node.count_subscribers('/clock')
        assert before == 2   # rclpy's TimeSource: one subscription per use_sim_time node
        readers = {n: clock_reader(n.get_clock()) for n in (first, second, wall)}   # taken before the feed adopts
        feed = SimClockFeed()
        assert [feed.adopt(n) for n in (first, second, wall)] == [True, True, False]
        assert spin_until(executor, lambda: publisher_node.count_subscribers('/clock') == 1)
        clock_pub = publisher_node.create_publisher(Clock, '/clock', QoSProfile(
            depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        assert spin_until(executor, lambda: clock_pub.get_subscription_count() == 1)

        def publish_until_both_read(stamp_ns, nodes=(first, second)):
            return spin_until(executor, lambda: clock_pub.publish(clock_to_cdr(stamp_ns)) or all(
                n.get_clock().now().nanoseconds == stamp_ns == readers[n]() for n in nodes))

        assert publish_until_both_read(5_000_000)
        before = wall.get_clock().now().nanoseconds
        assert ONE_DAY_NS < before <= readers[wall]() <= wall.get_clock().now().nanoseconds
        assert publish_until_both_read(1_005_000_000)

        # malformed (truncated, a negative time): refused, the clocks keep their time, nothing raises
        for junk in (b'\x00\x01\x00\x00\x01', b'\x00\x01\x00\x00' + (-1).to_bytes(4, 'little', signed=True) + bytes(4)):
            clock_pub.publish(junk)
            spin_until(executor, lambda: False, timeout_s=0.2)
            assert first.get_clock().now().nanoseconds == second.get_clock().now().nanoseconds == 1_005_000_000

        # the node that holds the shared subscription leaves sim time: only its own clock does
        assert first.set_parameters([Parameter('use_sim_time', value=False)])[0].successful
        assert first.get_clock().now().nanoseconds > ONE_DAY_NS
        assert readers[first]() > ONE_DAY_NS
        assert publish_until_both_read(2_005_000_000, nodes=(second,))
        # and back: it reads the shared feed's time again
        assert first.set_parameters([Parameter('use_sim_time', value=True)])[0].successful
        assert publish_until_both_read(3_005_000_000)
