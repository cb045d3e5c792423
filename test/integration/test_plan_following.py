"""Planner paths through real rclpy: `plan` in, `trajectory` out; refusals; the lockstep graph following a
scripted sequence of plans (a grid planner's paths through the paper's room), replanning at speed."""
import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from grid_planner import plan, room_grid
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from std_msgs.msg import Header
from support import ros_executor, spin_until
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_bringup.run_monitor import RunMonitor
from wmr_common.ros_time import ns_from_stamp
from wmr_control.controller_node import ControllerNode
from wmr_control.path_smoothing import MAX_PLAN_POSES
from wmr_control.trajectories import discretise, make_trajectory
from wmr_control.trajectory_msgs_codec import path_to_cdr, points_from_cdr
from wmr_control.trajectory_node import PLAN_QOS, REFERENCE_QOS, TrajectoryPublisher
from wmr_sim_stub.sim_node import SimStubNode

pytestmark = [pytest.mark.integration, pytest.mark.hang_bound_s(1200)]   # run_scripted_plans: waits of up to 600 s
SIM_TIME = [Parameter('use_sim_time', value=True)]
ROOM = room_grid()


def path_msg(xy, stamp=None, frame='odom'):
    msg = Path(header=Header(frame_id=frame))
    if stamp is not None:
        msg.header.stamp = stamp
    for x, y in xy:
        pose = PoseStamped(header=Header(frame_id=frame))
        pose.pose.position.x, pose.pose.position.y, pose.pose.orientation.w = float(x), float(y), 1.0
        msg.poses.append(pose)
    return msg


class Listener(Node):
    def __init__(self, context):
        super().__init__('plan_listener', context=context)
        self.trajectories, self.statuses = [], []
        self.create_subscription(MultiDOFJointTrajectory, 'trajectory', self.trajectories.append, REFERENCE_QOS)
        self.create_subscription(DiagnosticArray, 'diagnostics', lambda m: self.statuses.extend(
            s for s in m.status if s.name == 'trajectory_publisher'), QoSProfile(depth=100))
        self.plan_pub = self.create_publisher(Path, 'plan', PLAN_QOS)
        self.odom_pub = self.create_publisher(Odometry, 'odom', qos_profile_sensor_data)

    def publish_odometry(self, x, y, yaw, v):
        msg = Odometry(header=Header(frame_id='odom', stamp=self.get_clock().now().to_msg()))
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        msg.twist.twist.linear.x = v
        self.odom_pub.publish(msg)


def test_a_plan_becomes_a_trajectory_from_the_robot_and_bad_plans_are_refused_with_the_reason():
    # 10^6 poses (80 MB), made before the odometry below goes stale: refused from the declared count;
    # rclpy's deserialization of it took 28 s of CPU and about a gigabyte before the node could count them
    million = path_to_cdr(discretise(make_trajectory('line', duration_s=9999.99), 100.0))
    with ros_executor() as executor:
        publisher = TrajectoryPublisher(context=executor.context, parameter_overrides=[
            Parameter('trajectory', value='none')])
        listener = Listener(executor.context)
        for node in (publisher, listener):
            executor.add_node(node)
        assert spin_until(executor, lambda: listener.plan_pub.get_subscription_count() > 0, timeout_s=20)
        cells = plan(ROOM, (0.0, 0.0), (2.0, 2.0))
        listener.plan_pub.publish(path_msg(cells))      # no odometry yet: nowhere to start from
        assert spin_until(executor, lambda: listener.statuses and 'no odometry yet' in listener.statuses[-1].message,
                          timeout_s=20)
        assert not listener.trajectories
        # The robot moving at 0.4 m/s, 5 cm off the first cell, heading 10° left of +x.
        robot = (0.05, -0.03, math.radians(10), 0.4)
        def odometry_then_plan():
            listener.publish_odometry(*robot)
            listener.plan_pub.publish(path_msg(cells))   # until one finds the odometry in
            return listener.trajectories
        assert spin_until(executor, odometry_then_plan, timeout_s=20)
        points = points_from_cdr(serialize_message(listener.trajectories[-1]))[1]
        assert (points.x[0], points.y[0], points.yaw[0], points.speed[0]) == pytest.approx(robot, abs=1e-9)
        assert (points.x[-1], points.y[-1]) == pytest.approx(tuple(cells[-1]), abs=1e-9)
        assert points.speed[-1] == pytest.approx(0.0, abs=1e-9) and points.speed.max() <= 1.0 + 1e-12
        assert listener.trajectories[-1].header.stamp.sec > 0       # stamped with the time it starts
        # Bad plans: refused with the reason, the previous reference stays (nothing new is published).
        nan_plan = cells.copy()
        nan_plan[5, 1] = math.nan
        bad = [(path_msg(cells, frame='map'), "plan frame is 'map'"),
               (path_msg([]), 'plan is empty'),
               (path_msg(cells[:1]), 'plan has one pose'),
               (path_msg(nan_plan), 'plan pose 5 is not finite'),
               (path_msg([(1.0, 1.0)] * 4), 'all the same point'),
               (path_msg([(0.0, 0.0), (2.0, 0.0), (0.3, 0.05)]), 'reverses'),
               (path_msg([(1.0, 1.0)] * 2), 'all the same point'),
               (path_msg(np.zeros((MAX_PLAN_POSES + 1, 2))), 'more than the maximum'),
               (million, 'plan refused (1000000 poses): plan has 1000000 poses, more than the maximum 10000'),
               (b'\x00\x01\x00\x00', 'plan refused (? poses): plan message is truncated')]
        for msg, reason in bad:
            refused = publisher.plans_refused
            listener.plan_pub.publish(msg)
            assert spin_until(executor, lambda: publisher.plans_refused > refused, timeout_s=20), reason
            assert spin_until(executor, lambda: reason in listener.statuses[-1].message, timeout_s=10), reason
            assert 'the previous reference stays' in listener.statuses[-1].message
        assert len(listener.trajectories) == 1 and publisher.plans_accepted == 1
        # The same plan again (a planner republishing it) leaves the reference as it is.
        listener.plan_pub.publish(path_msg(cells))
        executor.spin_once(timeout_sec=0.5)
        assert len(listener.trajectories) == 1


class ScriptedPlanner(Node):
    """Stands in for Nav2's planner_server: at scripted sim times it plans on the room grid from the robot's
    measured pose (its odometry at that step) to the next goal and publishes the path on `plan`, stamped
    with the step's time. An entry with frame 'map' is a bad plan (the wrong frame)."""

    def __init__(self, context, namespace, script):
        super().__init__('scripted_planner', context=context, namespace=namespace)
        self.script = list(script)
        self.sent = []
        self.reference_seen = False
        self.plan_pub = self.create_publisher(Path, 'plan', PLAN_QOS)
        self.create_subscription(Odometry, 'odom', self._on_odom, qos_profile_sensor_data)
        self.create_subscription(MultiDOFJointTrajectory, 'trajectory', self._on_reference, REFERENCE_QOS)

    def _on_reference(self, msg):
        self.reference_seen = True

    def _on_odom(self, msg):
        t_s = ns_from_stamp(msg.header.stamp) / 1e9
        if self.script and self.script[0][0] == 0.0 and self.reference_seen:
            self.script.pop(0)   # the first plan was taken
        if not self.script or t_s < self.script[0][0]:
            return
        when, goal, frame = self.script[0]
        if when > 0.0:
            self.script.pop(0)
        # (the first plan goes with every resent step 0, until the reference exists)
        p = msg.pose.pose.position
        self.plan_pub.publish(path_msg(plan(ROOM, (p.x, p.y), goal), msg.header.stamp, frame))
        self.sent.append((t_s, goal, frame))


# Counter-clockwise round the room's table, as the paper's "room" run, one goal at a time: the goal moves
# on while the robot drives, so each new plan is spliced into the reference at speed. At 6 s a plan in
# the wrong frame is refused and changes nothing.
SCRIPT = [(0.0, (2.0, 2.0), 'odom'), (4.0, (0.0, 2.0), 'odom'), (6.0, (-2.0, 0.0), 'map'),
          (8.0, (-2.0, 0.0), 'odom')]


def run_scripted_plans():
    """The lockstep graph (sim_stub, trajectory_publisher, controller, run monitor) with the scripted planner."""
    with ros_executor() as executor:
        context, ns = executor.context, '/planned'
        sim = SimStubNode(context=context, namespace=ns, parameter_overrides=[  # planning stalls the one executor
            Parameter('scenario', value='friction'), Parameter('lockstep_timeout_s', value=60.0)])   # (on a loaded
        # machine the first plan, at step 0, took more than 10 s)
        publisher = TrajectoryPublisher(context=context, namespace=ns, parameter_overrides=SIM_TIME + [
            Parameter('trajectory', value='none')])
        controller = ControllerNode(context=context, namespace=ns, parameter_overrides=SIM_TIME)
        monitor = RunMonitor(context=context, namespace=ns)
        planner = ScriptedPlanner(context, ns, SCRIPT)
        for node in (sim, publisher, controller, monitor, planner):
            executor.add_node(node)
        assert spin_until(executor, lambda: publisher.plans_accepted == 3, timeout_s=600)   # the last plan
        end_s = publisher._current.start_s + publisher._current.points.t[-1]
        end_ns = math.floor(end_s / 0.005 - 1e-6) * 5_000_000   # the last step with a reference
        # (on a counter, not on monitor.reference, whose polling rebuilds the whole run again and again)
        assert spin_until(executor, lambda: sim.gate.counters.steps * 5_000_000 > end_ns + 50_000_000,
                          timeout_s=600)
        assert end_ns in monitor.rebuild()
        supervisor = controller.supervisor
        return (monitor.run(start_ns=0), sim.gate.counters, publisher.plans_accepted, publisher.plans_refused,
                supervisor.continuations, supervisor.new_runs, planner.sent)


@pytest.fixture(scope='module')
def scripted_runs():
    return run_scripted_plans(), run_scripted_plans()


def test_the_lockstep_graph_follows_a_sequence_of_plans_within_a_centimetre(scripted_runs):
    run, counters, accepted, refused, continuations, new_runs, sent = scripted_runs[0]
    assert counters.missed == 0 and counters.ignored == 0
    assert [entry[0] for entry in sent if entry[0] > 0] == [4.0, 6.0, 8.0]
    assert accepted == 3 and refused >= 1   # the wrong frame (and the first plan, if it beat the first odometry)
    assert (continuations, new_runs) == (2, 1)   # both replans taken without resetting the controller
    tracked = ~np.isnan(run.x_d)
    error = np.hypot(run.x - run.x_d, run.y - run.y_d)[tracked]
    assert error.max() < 0.01, error.max()
    # it went round the table to the last goal and stopped there
    assert (run.x[-1], run.y[-1]) == pytest.approx((-2.0, 0.0), abs=0.06)
    assert abs(run.v[-1]) < 0.01


def test_the_lockstep_graph_with_scripted_plans_is_deterministic(scripted_runs):
    first, second = (r[0] for r in scripted_runs)
    assert len(first.t) == len(second.t)
    for field in first._fields:
        np.testing.assert_array_equal(getattr(first, field), getattr(second, field), err_msg=field)
