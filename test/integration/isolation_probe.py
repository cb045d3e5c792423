"""Run by test_isolation.py as its own pytest session (not collected by the suite: no test_ prefix)."""
import os
import time

from rclpy.node import Node
from std_msgs.msg import String
from support import ros_executor


def test_no_other_graph_is_visible():
    """Publishes for a while and requires that no other node and no other publisher ever appears."""
    with open(os.environ['PROBE_REPORT'], 'w') as report:
        report.write(os.environ['ROS_DOMAIN_ID'])
    with ros_executor() as executor:
        node = Node('isolation_probe', context=executor.context)
        publisher = node.create_publisher(String, '/isolation_probe', 10)
        executor.add_node(node)
        end = time.monotonic() + float(os.environ['PROBE_S'])
        while time.monotonic() < end:
            publisher.publish(String(data=os.environ['ROS_DOMAIN_ID']))
            executor.spin_once(timeout_sec=0.05)
            names = node.get_node_names_and_namespaces()
            assert names == [('isolation_probe', '/')], f'another graph in domain {os.environ["ROS_DOMAIN_ID"]}: {names}'
            assert node.count_publishers('/isolation_probe') == 1
