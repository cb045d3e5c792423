"""`wmr run` in a ROS domain of its own (issue 10 item 7; wmr_bringup/runner.py).

A foreign graph (this test's node, publishing on `cmd_wheel_effort` as another run's controller would)
sits on a domain: a run told to use that domain stops with `another ROS graph is using domain N`; a
run left to choose takes another domain under the lock (not the environment's ROS_DOMAIN_ID, here
the foreign graph's own) and finishes untroubled.
"""
import os

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from sensor_msgs.msg import JointState

from wmr_bringup.cli import main
from wmr_bringup.runner import foreign_nodes
from wmr_common.node_runtime import make_executor
from wmr_common.ros_domain import claim_domain

pytestmark = pytest.mark.integration


@pytest.fixture
def foreign_graph():
    """A node on a free domain, found under the lock, then released so that a run may try it."""
    lock = claim_domain()
    domain_id = lock.domain_id
    lock.release()
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    executor = make_executor(context)
    node = Node('controller', context=context)            # named as ours, so only the count can tell
    node.create_publisher(JointState, 'cmd_wheel_effort', 1)
    executor.add_node(node)
    try:
        yield domain_id
    finally:
        executor.shutdown()     # before the node, as in support.ros_executor: no destroy inside the shutdown
        node.destroy_node()
        rclpy.shutdown(context=context)


def test_a_run_on_a_domain_with_another_graph_stops_with_the_reason(foreign_graph, capfd):
    code = main(['run', '--trajectory', 'line', '--duration', '3', '--domain-id', str(foreign_graph)])
    error = capfd.readouterr().err
    assert code == 2 and f'wmr: error: another ROS graph is using domain {foreign_graph}' in error, error


def test_a_run_left_to_choose_takes_a_domain_of_its_own(foreign_graph, monkeypatch, capfd):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(foreign_graph))
    code = main(['run', '--trajectory', 'line', '--duration', '3'])
    output = capfd.readouterr()
    assert code == 0, output.err
    assert '601 control steps' in output.out, output.out


def test_foreign_nodes_count_duplicates_of_our_names():
    ours = [('controller', '/'), ('sim_stub', '/'), ('run_monitor', '/')]
    assert foreign_nodes([('controller', '/'), ('sim_stub', '/'), ('run_monitor', '/')], ours) == []
    assert foreign_nodes([('controller', '/'), ('controller', '/'), ('bench', '/x')], ours) == ['/controller', '/x/bench']
    assert os.environ['ROS_DOMAIN_ID']     # (the session's own domain is untouched by these runs)
