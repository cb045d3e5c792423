"""sim_stub through real rclpy: the lockstep contract, equivalence with the core, safety, namespaces."""
import contextlib
import math
import os
import subprocess
import sys

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState
from support import ros_executor, spin_until

from wmr_common.ros_time import ns_from_stamp, stamp_from_ns
from wmr_control.model import load_robot_params
from wmr_sim_stub.open_loop import OpenLoopDriver
from wmr_sim_stub.plant import SCENARIOS, Simulator
from wmr_sim_stub.sim_node import SimStubNode

pytestmark = pytest.mark.integration
PERIOD_NS = 5_000_000


class AnsweringController(OpenLoopDriver):
    """The open-loop lockstep peer with constant torques, also recording /clock."""

    def __init__(self, context, torques=(0.6, 0.6), namespace=None, answer=True):
        super().__init__(lambda t: torques, answer=answer, context=context, namespace=namespace)
        self.clock = []
        self.create_subscription(ClockMsg, '/clock', lambda m: self.clock.append(ns_from_stamp(m.clock)), QoSProfile(depth=100))


def make_sim(context, **params):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return SimStubNode(context=context, parameter_overrides=overrides)


def test_each_answer_advances_exactly_one_control_period_and_matches_the_core():
    with ros_executor() as executor:
        controller = AnsweringController(executor.context, torques=(0.6, 0.6))
        sim = make_sim(executor.context, scenario='friction', initial_pose=[1.0, 2.0, 0.5])
        executor.add_node(controller)
        executor.add_node(sim)
        assert spin_until(executor, lambda: len(controller.odom) >= 401 and len(controller.clock) >= 401, timeout_s=60)
        odom = controller.odom[:401]
        stamps = [ns_from_stamp(m.header.stamp) for m in odom]
        assert stamps == [k * PERIOD_NS for k in range(401)]
        assert sim.gate.counters.missed == 0 and sim.gate.counters.ignored == 0
        assert controller.clock[:401] == stamps    # /clock = t_k before the sensors of t_k
        # the same 400 steps in the pure core: bit-identical pose
        core = Simulator(load_robot_params(), SCENARIOS['friction'], initial_pose=(1.0, 2.0, 0.5))
        for _ in range(400):
            core.step(0.6, 0.6)
        last = odom[400].pose.pose.position
        assert (last.x, last.y) == (core.state.x, core.state.y)
        # equal torques: a straight line along the initial heading
        assert math.atan2(last.y - 2.0, last.x - 1.0) == pytest.approx(0.5, abs=1e-12)
        assert odom[400].twist.twist.linear.x > 0.3


def test_a_silent_controller_costs_missed_steps_and_stops_the_robot():
    with ros_executor() as executor:
        controller = AnsweringController(executor.context, torques=(1.0, 1.0))
        sim = make_sim(executor.context, lockstep_timeout_s=0.02)
        executor.add_node(controller)
        executor.add_node(sim)
        assert spin_until(executor, lambda: len(controller.odom) >= 200, timeout_s=60)
        speed_before = controller.odom[-1].twist.twist.linear.x
        assert speed_before > 0.2 and sim.gate.counters.missed == 0
        controller.answer = False
        missed_from = sim.gate.counters.missed
        assert spin_until(executor, lambda: sim.gate.counters.missed - missed_from >= 40, timeout_s=60)
        # zero torque after the timeouts: friction slows the robot down
        assert controller.odom[-1].twist.twist.linear.x < speed_before - 0.05
        assert sim.diagnostics_status().level == DiagnosticStatus.WARN
        assert 'missed' in sim.diagnostics_status().message


def test_commands_with_another_stamp_are_ignored_and_counted():
    with ros_executor() as executor:
        node = Node('stale_controller', context=executor.context)
        pub = node.create_publisher(JointState, 'cmd_wheel_effort', QoSProfile(depth=1))
        odom = []

        def answer_late(msg):
            odom.append(msg)
            stale = JointState(name=['left_wheel_joint', 'right_wheel_joint'], effort=[2.0, 2.0])
            stale.header.stamp.sec = 1000   # never the awaited t_k
            pub.publish(stale)
        node.create_subscription(Odometry, 'odom', answer_late, QoSProfile(depth=10))
        sim = make_sim(executor.context, lockstep_timeout_s=0.02, start_timeout_s=1.0)
        executor.add_node(node)
        executor.add_node(sim)
        assert spin_until(executor, lambda: sim.gate.counters.missed >= 10, timeout_s=30)
        assert sim.gate.counters.ignored >= 9 and sim.gate.counters.answered == 0
        assert odom[-1].twist.twist.linear.x == 0.0   # the 2 N·m never applied


def test_the_whole_graph_moves_under_a_namespace():
    with ros_executor() as executor:
        controller = AnsweringController(executor.context, namespace='/robot1')
        sim = SimStubNode(context=executor.context, namespace='/robot1')
        bystander = Node('bystander', context=executor.context)
        global_odom = []
        bystander.create_subscription(Odometry, '/odom', global_odom.append, QoSProfile(depth=10))
        imu = []
        bystander.create_subscription(Imu, '/robot1/imu/data', imu.append, QoSProfile(depth=10))
        for n in (controller, sim, bystander):
            executor.add_node(n)
        assert spin_until(executor, lambda: len(controller.odom) >= 50 and imu, timeout_s=60)
        assert sim.get_namespace() == '/robot1' and not global_odom
        assert controller.clock[:3] == [0, PERIOD_NS, 2 * PERIOD_NS]   # /clock stays global
        assert imu[0].header.frame_id == 'imu_link'


def test_bad_parameters_are_refused_with_the_reason():
    with ros_executor() as executor:
        with pytest.raises(ValueError, match='scenario must be one of nominal'):
            make_sim(executor.context, scenario='ice')
        with pytest.raises(ValueError, match='control_period_s must be'):
            make_sim(executor.context, control_period_s=-0.01)
        with pytest.raises(ValueError, match='robot.wheel_radius_m must be >= 0.001'):
            make_sim(executor.context, **{'robot.wheel_radius_m': 0.0})
        sim = make_sim(executor.context)
        result = sim.set_parameters([Parameter('real_time_factor', value=-2.0)])[0]
        assert not result.successful and 'real_time_factor must be' in result.reason
        assert sim.get_parameter('real_time_factor').value == 1.0
        result = sim.set_parameters([Parameter('scenario', value='friction')])[0]
        assert not result.successful and 'fixed at start-up' in result.reason
        assert sim.set_parameters([Parameter('real_time_factor', value=4.0)])[0].successful
        assert sim.real_time_factor == 4.0


@contextlib.contextmanager
def free_running_sim_driven_at_1_5_and_1_nm():
    """(executor, command publisher, joint_states received, sim): a free-running sim_stub (5x real time,
    command_timeout_s 0.05) that has taken one command of (1.5, 1.0) N·m from a teleop node."""
    with ros_executor() as executor:
        node = Node('teleop', context=executor.context)
        pub = node.create_publisher(JointState, 'cmd_wheel_effort', QoSProfile(depth=1))
        joints = []
        node.create_subscription(JointState, 'joint_states', joints.append, QoSProfile(depth=100))
        sim = make_sim(executor.context, lockstep=False, real_time_factor=5.0, command_timeout_s=0.05)
        executor.add_node(node)
        executor.add_node(sim)
        assert spin_until(executor, lambda: len(joints) >= 5, timeout_s=30)
        pub.publish(JointState(name=['left_wheel_joint', 'right_wheel_joint'], effort=[1.5, 1.0]))
        assert spin_until(executor, lambda: joints[-1].effort[0] == 1.5, timeout_s=30)
        yield executor, pub, joints, sim


def test_free_running_zeroes_a_stale_command():
    with free_running_sim_driven_at_1_5_and_1_nm() as (executor, _, joints, _):
        assert joints[-1].effort[1] == 1.0
        # no further command: 0.05 s of sim time later the torque is zero again
        assert spin_until(executor, lambda: list(joints[-1].effort) == [0.0, 0.0], timeout_s=30)


def test_runs_as_its_own_process_with_ros_args():
    """`python -m wmr_sim_stub.sim_node --ros-args ...` in a child process, answered from this one."""
    env = dict(os.environ)
    child = subprocess.Popen([sys.executable, '-m', 'wmr_sim_stub.sim_node', '--ros-args', '-r', '__ns:=/proc_test',
                              '-p', 'scenario:=noise_lo', '-p', 'seed:=11'], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        with ros_executor() as executor:
            controller = AnsweringController(executor.context, torques=(0.5, 0.5), namespace='/proc_test')
            executor.add_node(controller)
            assert spin_until(executor, lambda: len(controller.odom) >= 100, timeout_s=60)
            stamps = [ns_from_stamp(m.header.stamp) for m in controller.odom[:100]]
            assert stamps == [k * PERIOD_NS for k in range(100)]
    finally:
        child.terminate()
        output = child.communicate(timeout=20)[0].decode()
    assert child.returncode in (0, -15), output


def test_invalid_parameter_in_a_process_exits_with_the_reason():
    result = subprocess.run([sys.executable, '-m', 'wmr_sim_stub.sim_node', '--ros-args', '-p', 'scenario:=ice'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert 'error: scenario must be one of nominal' in result.stderr and 'Traceback' not in result.stderr


def test_free_running_zeroes_a_command_stamped_ahead_of_the_simulation():
    """A command stamped 1 h of sim time ahead counted as fresh until the simulation reached its stamp: one
    message, then silence, drove the wheels for an hour. Now it is refused and counted."""
    with free_running_sim_driven_at_1_5_and_1_nm() as (executor, pub, joints, sim):
        ahead = JointState(name=['left_wheel_joint', 'right_wheel_joint'], effort=[2.0, 2.0])
        ahead.header.stamp = stamp_from_ns(sim.stamp_ns + 3600 * 10**9)
        pub.publish(ahead)
        count = len(joints)
        assert spin_until(executor, lambda: len(joints) >= count + 60, timeout_s=30)   # 0.3 s of sim time
        assert all(list(j.effort) == [0.0, 0.0] for j in joints[-20:]), joints[-1].effort
        assert sim.invalid_commands == 1
