"""A simulation ends when the run is over: sim_stub, as `sim.launch.py` starts it, after the reference's
last point plus the settle time either exits (which ends the launch) or holds still and idle.

Real processes: trajectory_publisher (a 2 s line), controller and sim_stub as the console scripts run
them (wmr_bringup.graph.ProcessGraph), in lockstep.
"""
import itertools

import pytest
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from support import ros_executor, spin_until

from wmr_bringup.graph import ProcessGraph
from wmr_bringup.runner import RunOptions, graph_specs

pytestmark = pytest.mark.integration
REFERENCE_S, SETTLE_S = 2.0, 0.5
_names = itertools.count()


def logged_time(log: str, prefix: str) -> float:
    [line] = [line for line in log.splitlines() if prefix in line]
    return float(line.split(prefix)[1].split()[0])


def planned_end_s(log: str) -> float:
    """When sim_stub said the run would end: the reference's start (its arrival: the stamp is zero;
    later than t = 0 when the simulator stepped before it came) + its 2 s + the settle time."""
    return logged_time(log, 'the run ends at t = ')


def start_graph(tmp_path, namespace: str, wait_for: list[str], **end) -> ProcessGraph:
    *specs, simulator = graph_specs(RunOptions(trajectory='line', duration_s=REFERENCE_S), REFERENCE_S, None)
    simulator.parameters.update(wait_for_subscribers=wait_for, **end)
    return ProcessGraph([*specs, simulator], namespace, log_dir=tmp_path)


def test_the_simulator_exits_once_the_reference_and_the_settle_time_are_over(tmp_path):
    graph = start_graph(tmp_path, f'/run_end_{next(_names)}', [], end_after_reference_s=SETTLE_S, at_end='exit')
    try:
        [(_, simulator)] = [(s, c) for s, c in graph.children if s.name == 'sim_node']
        simulator.wait(timeout=120)
        log = (tmp_path / 'sim_node.log').read_text()
        assert simulator.returncode == 0, log
        planned, t_end = planned_end_s(log), logged_time(log, 'run over at t = ')
        assert planned >= REFERENCE_S + SETTLE_S and planned <= t_end <= planned + 0.005, log   # within a step
        assert sorted(graph.alive()) == ['controller_node', 'trajectory_node']   # the launch stops them (on_exit)
    finally:
        graph.stop()


def test_a_kept_alive_simulator_holds_still_after_the_run(tmp_path):
    """The listener follows ground truth, which the simulator waits for before step 0: it sees every step."""
    namespace = f'/run_end_{next(_names)}'
    truth, graph = [], None
    try:
        with ros_executor() as executor:
            listener = Node('run_end_check', context=executor.context)
            listener.create_subscription(Odometry, f'{namespace}/ground_truth/odom', truth.append, QoSProfile(depth=1000))
            executor.add_node(listener)
            graph = start_graph(tmp_path, namespace, ['ground_truth/odom'], end_after_reference_s=SETTLE_S, at_end='hold')
            held = lambda: 'holding' in (tmp_path / 'sim_node.log').read_text()  # noqa: E731
            assert spin_until(executor, lambda: held() or graph.failed(), timeout_s=120), graph.failed()
            spin_until(executor, lambda: False, timeout_s=0.5)       # what was in flight arrives
            seen = len(truth)
            spin_until(executor, lambda: False, timeout_s=1.5)
            assert len(truth) == seen and seen > 0, 'the held simulator still steps'
            last_s = truth[-1].header.stamp.sec + truth[-1].header.stamp.nanosec * 1e-9
            assert 0 <= last_s - planned_end_s((tmp_path / 'sim_node.log').read_text()) <= 0.005
        assert 'sim_node' in graph.alive()
    finally:
        if graph is not None:
            graph.stop()
    assert not graph.failed() or all(code == 0 for _, code in graph.failed())
