"""The controller node through real rclpy: lockstep tracking with sim_stub, safety, parameters."""
import math
import subprocess
import sys
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory
from support import ros_executor, spin_until

from wmr_bringup.metrics import compute_metrics
from wmr_bringup.offline import simulate_closed_loop
from wmr_bringup.run_monitor import RunMonitor
from wmr_common.ros_time import ns_from_stamp, stamp_from_ns
from wmr_control.controller_node import ControllerNode
from wmr_control.geometry import wrap_angle
from wmr_control.model import load_robot_params
from wmr_control.tracking import SIGNAL_NAMES, ControllerConfig
from wmr_control.trajectories import discretise, make_trajectory
from wmr_control.trajectory_msgs_codec import points_to_cdr
from wmr_control.trajectory_node import REFERENCE_QOS, TrajectoryPublisher
from wmr_sim_stub.plant import SCENARIOS
from wmr_sim_stub.sim_node import SimStubNode

pytestmark = [pytest.mark.integration, pytest.mark.hang_bound_s(900)]   # circle_runs: 3 runs of up to 250 s each
SIM_TIME = [Parameter('use_sim_time', value=True)]
ROBOT = load_robot_params()
NAMESPACE = '/robot1'


def lockstep_graph(executor, algorithm, scenario='friction', controller_params=(), trajectory_params=()):
    """sim_stub + trajectory_publisher + controller + run monitor under one namespace, in one process."""
    context = executor.context
    # a loaded machine stalls one process for a second and more: the lockstep wait must outlast that, or a step
    # is missed (zero torque) and the run is no longer the offline loop's
    nodes = [SimStubNode(context=context, namespace=NAMESPACE, parameter_overrides=[
                 Parameter('scenario', value=scenario), Parameter('lockstep_timeout_s', value=10.0)]),
             TrajectoryPublisher(context=context, namespace=NAMESPACE, parameter_overrides=SIM_TIME + list(trajectory_params)),
             ControllerNode(context=context, namespace=NAMESPACE, parameter_overrides=SIM_TIME + [
                 Parameter('algorithm', value=algorithm), *controller_params]),
             RunMonitor(context=context, namespace=NAMESPACE)]
    for node in nodes:
        executor.add_node(node)
    return nodes


@pytest.fixture(scope='module')
def circle_runs():
    """Each algorithm on the circle with friction variation, 60 s of sim time, robust gains, 200 Hz."""
    runs = {}
    for algorithm in ('dsc', 'afdsc', 'afnndsc'):
        with ros_executor() as executor:
            # dsc with the reduced debug rate, the others with the default (every control step)
            debug = [Parameter('debug_rate_hz', value=20.0)] if algorithm == 'dsc' else []
            sim, _, controller, monitor = lockstep_graph(executor, algorithm, controller_params=debug)
            states, references = [], []
            controller.create_subscription(Float64MultiArray, 'controller/state', states.append, QoSProfile(depth=100))
            controller.create_subscription(Odometry, 'controller/reference', references.append, QoSProfile(depth=100))
            assert spin_until(executor, lambda: sim.sim.t >= 60.0, timeout_s=240)
            end = 60 * 10**9
            assert spin_until(executor, lambda: end in monitor.command and end in monitor.measured, timeout_s=10)
            runs[algorithm] = (monitor.run(start_ns=0), sim.gate.counters, states[-1], references)
    return runs


@pytest.mark.parametrize(('algorithm', 'period_ns', 'count'), [('afnndsc', 5_000_000, 12001), ('dsc', 50_000_000, 1201)])
def test_debug_outputs_come_at_their_rate_and_match_the_rebuilt_reference(circle_runs, algorithm, period_ns, count):
    # debug_rate_hz unset (the default): every control step; 20 Hz: every 50 ms of sim time, from t = 0
    run, _, _, references = circle_runs[algorithm]
    stamps = [ns_from_stamp(m.header.stamp) for m in references]
    assert stamps[:3] == [0, period_ns, 2 * period_ns] and len(stamps) >= 0.95 * count
    assert len(stamps) <= count and all(b - a >= period_ns for a, b in zip(stamps, stamps[1:]))
    rebuilt = dict(zip(np.round(run.t * 1e9).astype(np.int64).tolist(), zip(run.x_d, run.y_d, run.yaw_d)))
    for stamp, msg in zip(stamps, references):
        x_d, y_d, yaw_d = rebuilt[stamp]
        q = msg.pose.pose.orientation
        assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == (x_d, y_d)
        assert abs(wrap_angle(2 * math.atan2(q.z, q.w) - yaw_d)) < 1e-12


@pytest.mark.parametrize('algorithm', ['dsc', 'afdsc', 'afnndsc'])
def test_each_algorithm_tracks_the_circle_like_the_pure_loop(circle_runs, algorithm):
    run, counters, _, _ = circle_runs[algorithm]
    assert counters.missed == 0 and counters.ignored == 0
    assert len(run.t) == 12001                         # every step measured, referenced and commanded
    live = compute_metrics(run, (30.0, 60.0))
    assert live.t_1cm_s < 8.0
    offline = simulate_closed_loop(ROBOT, ControllerConfig(algorithm=algorithm), discretise(make_trajectory('circle'), 100),
                                   SCENARIOS['friction'], 60.0)
    reference = compute_metrics(offline, (30.0, 60.0))
    # the graph is the pure loop plus message round trips: the same figures to round-off
    for name in ('max_e_x_m', 'max_e_y_m', 'max_e_theta_rad', 'max_e_chi_rad', 'rms_e_x_m'):
        assert getattr(live, name) == pytest.approx(getattr(reference, name), rel=1e-3), name
    assert live.t_1cm_s == pytest.approx(reference.t_1cm_s, abs=0.006)


def test_afnndsc_within_1_5x_of_the_prototype_and_the_ranking_holds(circle_runs):
    """docs/controllers.md §15: circle, friction, robust gains, 200 Hz, max error after 30 s."""
    metrics = {a: compute_metrics(circle_runs[a][0], (30.0, 60.0)) for a in circle_runs}
    worst = {a: max(m.max_e_x_m, m.max_e_y_m) for a, m in metrics.items()}
    assert worst['dsc'] > worst['afdsc'] > worst['afnndsc']
    assert metrics['afnndsc'].max_e_x_m < 1.5 * 6.8e-5 and metrics['afnndsc'].max_e_y_m < 1.5 * 1.0e-4


def test_controller_state_has_the_documented_layout(circle_runs):
    state = circle_runs['afnndsc'][2]
    assert state.layout.dim[0].label.split(',') == list(SIGNAL_NAMES)
    values = dict(zip(SIGNAL_NAMES, state.data))
    assert values['fault'] == 0.0 and values['phi_hat_v_m_s2'] != 0.0
    assert values['c2_v'] == values['c3_v'] and 20 <= values['c2_v'] <= 40   # fuzzy-scheduled


class FakeRobot(Node):
    """Publishes odometry on a wall timer (timer-triggered controller), records commands and diagnostics."""

    def __init__(self, context):
        super().__init__('fake_robot', context=context)
        self.publishing = True
        self.frame_id = 'odom'   # the controller's world_frame by default
        self.last_odom_ns = None
        self.commands, self.diagnostics = [], []
        self.odom_pub = self.create_publisher(Odometry, 'odom', QoSProfile(depth=10))
        self.estop_pub = self.create_publisher(Bool, 'estop', REFERENCE_QOS)
        self.create_subscription(JointState, 'cmd_wheel_effort', self.commands.append, QoSProfile(depth=100))
        self.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, QoSProfile(depth=100))
        self.create_timer(0.01, self._publish)

    def _on_diagnostics(self, msg):
        self.diagnostics.extend(s for s in msg.status if s.name == 'controller')

    def _publish(self):
        if not self.publishing:
            return
        msg = Odometry()
        msg.header.stamp, msg.header.frame_id = self.get_clock().now().to_msg(), self.frame_id
        msg.pose.pose.position.x = 5.0                       # on the circle's start, heading along it
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(math.pi / 4), math.cos(math.pi / 4)
        msg.twist.twist.linear.x = math.pi / 3
        self.odom_pub.publish(msg)
        self.last_odom_ns = ns_from_stamp(msg.header.stamp)


def timer_graph(executor, **params):
    context = executor.context
    robot = FakeRobot(context)
    trajectory = TrajectoryPublisher(context=context)
    controller = ControllerNode(context=context, parameter_overrides=[
        Parameter('trigger', value='timer'), Parameter('rate_hz', value=200.0),
        *(Parameter(k, value=v) for k, v in params.items())])
    for node in (robot, trajectory, controller):
        executor.add_node(node)
    return robot, controller


def test_silenced_odometry_gives_zero_torque_after_the_timeout():
    with ros_executor() as executor:
        robot, controller = timer_graph(executor, odom_timeout_s=0.1)
        assert spin_until(executor, lambda: sum(any(c.effort) for c in robot.commands) >= 20, timeout_s=30)
        robot.publishing = False
        silenced_at = robot.last_odom_ns
        assert spin_until(executor, lambda: robot.commands and ns_from_stamp(robot.commands[-1].header.stamp)
                          > silenced_at + 0.3e9, timeout_s=30)
        late = [c for c in robot.commands if ns_from_stamp(c.header.stamp) > silenced_at + 0.1e9]
        on_time = [c for c in robot.commands if ns_from_stamp(c.header.stamp) <= silenced_at]
        assert late and all(list(c.effort) == [0.0, 0.0] for c in late)
        assert all(any(c.effort) for c in on_time[-5:])
        assert spin_until(executor, lambda: robot.diagnostics and 'odometry is' in robot.diagnostics[-1].message, timeout_s=10)
        assert robot.diagnostics[-1].level == DiagnosticStatus.ERROR
        # the growing age is one condition: diagnostics once a second with it, not at every step
        robot.diagnostics.clear()
        steps = controller.steps
        assert spin_until(executor, lambda: controller.steps >= steps + 400, timeout_s=30)   # 2 s of steps
        ages = [d.message for d in robot.diagnostics]
        assert 1 <= len(ages) <= 4 and all(message.startswith('odometry is') for message in ages), ages


def test_one_odometry_stamped_an_hour_ahead_then_silence_gives_zero_torque():
    """Issue 10 item 2: the future stamp used to disable the staleness check (3 s of saturated torque)."""
    with ros_executor() as executor:
        robot, controller = timer_graph(executor, odom_timeout_s=0.1)
        assert spin_until(executor, lambda: sum(any(c.effort) for c in robot.commands) >= 20, timeout_s=30)
        robot.publishing = False
        msg = Odometry()
        msg.header.stamp = stamp_from_ns(robot.get_clock().now().nanoseconds + 3600 * 10**9)
        msg.pose.pose.position.x = 5.0
        robot.odom_pub.publish(msg)
        silenced_ns = robot.get_clock().now().nanoseconds
        assert spin_until(executor, lambda: controller.supervisor.refused_future_stamps == 1, timeout_s=10)
        assert spin_until(executor, lambda: ns_from_stamp(robot.commands[-1].header.stamp) > silenced_ns + 0.3e9,
                          timeout_s=30)
        late = [c for c in robot.commands if ns_from_stamp(c.header.stamp) > silenced_ns + 0.15e9]
        assert late and all(list(c.effort) == [0.0, 0.0] for c in late)
        assert spin_until(executor, lambda: 'odometry is' in robot.diagnostics[-1].message, timeout_s=10)
        assert robot.diagnostics[-1].level == DiagnosticStatus.ERROR


def test_odometry_in_another_frame_than_the_reference_gives_zero_torque_with_the_reason():
    """docs/interfaces.md "Controller inputs": odometry in `map` against the controller's world_frame `odom`
    (the reference's frame) is refused: zero torque, the reason and a count in diagnostics; odometry in
    `odom` then tracks."""
    with ros_executor() as executor:
        robot, controller = timer_graph(executor)
        robot.frame_id = 'map'
        assert spin_until(executor, lambda: controller.supervisor.refused_odometry_frames >= 20
                          and len(robot.commands) >= 20, timeout_s=30)
        assert all(list(c.effort) == [0.0, 0.0] for c in robot.commands)
        def refused() -> int:   # as the latest diagnostics count them (once a second, and at once on a change)
            return int({v.key: v.value for v in robot.diagnostics[-1].values}['refused_odometry_frames'])

        assert spin_until(executor, lambda: robot.diagnostics and refused() >= 20, timeout_s=10)
        status = robot.diagnostics[-1]
        assert status.level == DiagnosticStatus.ERROR
        assert status.message == "odometry in frame 'map', the reference in 'odom': refused (a remapping to the wrong source?)"
        robot.frame_id = 'odom'
        assert spin_until(executor, lambda: sum(any(c.effort) for c in robot.commands) >= 20, timeout_s=30)
        assert spin_until(executor, lambda: robot.diagnostics[-1].message == 'tracking', timeout_s=10)


def test_a_large_reference_is_taken_in_while_the_controller_answers_and_a_jump_is_refused():
    """Issue 10 items 9 and 10: 300,001 points used to stop the controller for 19 s; a 1 km step in the
    reference used to give saturated torque with "tracking"."""
    with ros_executor() as executor:
        context = executor.context
        robot = FakeRobot(context)
        controller = ControllerNode(context=context, parameter_overrides=[
            Parameter('trigger', value='timer'), Parameter('rate_hz', value=200.0),
            Parameter('max_trajectory_points', value=400_000)])
        publisher = robot.create_publisher(MultiDOFJointTrajectory, 'trajectory', REFERENCE_QOS)
        for node in (robot, controller):
            executor.add_node(node)
        circle = discretise(make_trajectory('circle'), 100.0)
        publisher.publish(points_to_cdr(circle))
        assert spin_until(executor, lambda: sum(any(c.effort) for c in robot.commands) >= 20, timeout_s=30)
        big = points_to_cdr(discretise(make_trajectory('circle', duration_s=3000.0), 100.0))   # 300,001 points
        during = []
        robot.commands.clear()
        publisher.publish(big)
        assert spin_until(executor, lambda: controller._intake is not None or controller.supervisor.intake, timeout_s=30)
        robot.commands.clear()   # steps before the reference arrived tracked the circle
        supervisor_step, reasons = controller.supervisor.step, []

        def recorded_step(now_s):
            result = supervisor_step(now_s)
            reasons.append(result.reason)
            return result
        controller.supervisor.step = recorded_step
        deadline = time.monotonic() + 60.0   # a hang guard: the intake takes a few seconds under load
        while True:
            assert time.monotonic() < deadline, 'the reference was never taken in'
            reasons.clear()
            executor.spin_once(timeout_sec=0.01)
            if controller._intake is None:
                break   # the step that took the reference in may already track it
            during.extend(reasons)
            robot.commands.clear()
        controller.supervisor.step = supervisor_step
        # taken in at the next step
        assert spin_until(executor, lambda: len(controller.supervisor._points.t) == 300_001, timeout_s=10)
        assert controller.refused_trajectories == 0
        # answered meanwhile, with the circle still in use (not zeroed for the intake; under load a step may
        # find the fixed odometry too old, or the circle gone too far from it)
        assert during and not any(reason.startswith('taking in') for reason in during), set(during)
        jumped = circle._replace(x=np.where(circle.t >= 5.0, circle.x + 1000.0, circle.x))
        publisher.publish(points_to_cdr(jumped))
        assert spin_until(executor, lambda: controller.refused_trajectories == 1, timeout_s=30)
        assert len(controller.supervisor._points.t) == 300_001     # the previous reference stays
        too_many = points_to_cdr(discretise(make_trajectory('circle', duration_s=4500.0), 100.0))
        publisher.publish(too_many)
        assert spin_until(executor, lambda: controller.refused_trajectories == 2, timeout_s=60)


def test_a_controller_in_map_tracks_a_reference_in_map_one_in_odom_refuses_it_with_the_reason():
    """robot.launch.py world_frame:=map (AMCL): trajectory_publisher publishes the reference in map and the
    controller is given world_frame map; a controller left on odom refused every such reference (it stood
    still with 'no trajectory received yet'), so the AMCL graph never moved."""
    with ros_executor() as executor:
        context = executor.context
        robot = FakeRobot(context)
        robot.frame_id = 'map'   # the estimate in map (state_estimator's world_frame), as the controller takes it
        trajectory = TrajectoryPublisher(context=context, parameter_overrides=[Parameter('frame_id', value='map')])
        in_map = ControllerNode(context=context, parameter_overrides=[
            Parameter('trigger', value='timer'), Parameter('world_frame', value='map')])
        in_odom = ControllerNode(context=context, namespace='/in_odom', parameter_overrides=[Parameter('trigger', value='timer')])
        references = []
        robot.create_subscription(Odometry, 'controller/reference', references.append, QoSProfile(depth=10))
        publisher = robot.create_publisher(MultiDOFJointTrajectory, '/in_odom/trajectory', REFERENCE_QOS)
        for node in (robot, trajectory, in_map, in_odom):
            executor.add_node(node)
        assert spin_until(executor, lambda: sum(any(c.effort) for c in robot.commands) >= 20 and references, timeout_s=30)
        assert in_map.refused_trajectories == 0 and references[-1].header.frame_id == 'map'
        publisher.publish(points_to_cdr(discretise(make_trajectory('circle'), 100.0), 'map'))
        assert spin_until(executor, lambda: in_odom.refused_trajectories == 1, timeout_s=30)
        assert in_odom.supervisor.step(in_odom._now_ns() / 1e9).reason == 'no trajectory received yet'


def test_a_volatile_trajectory_or_estop_publisher_is_reported_it_can_never_reach_the_controller():
    """trajectory and estop are transient_local: a publisher with ROS's default QoS (volatile) delivers nothing,
    and a script's e-stop so published never stopped the robot without a word; now counted, logged, and
    diagnostics say it (ERROR for the e-stop)."""
    with ros_executor() as executor:
        robot, controller = timer_graph(executor)
        assert spin_until(executor, lambda: sum(any(c.effort) for c in robot.commands) >= 20, timeout_s=30)
        assert controller.incompatible_qos.summary() == ''
        robot.create_publisher(MultiDOFJointTrajectory, 'trajectory', QoSProfile(depth=1))
        assert spin_until(executor, lambda: controller.incompatible_qos.has('trajectory'), timeout_s=10)
        assert spin_until(executor, lambda: robot.diagnostics[-1].message == 'tracking; QoS incompatible, nothing '
                          'arrives from: /trajectory: 1 publisher(s) with incompatible DURABILITY', timeout_s=10)
        assert robot.diagnostics[-1].level == DiagnosticStatus.WARN
        estop = robot.create_publisher(Bool, 'estop', QoSProfile(depth=1))
        assert spin_until(executor, lambda: controller.incompatible_qos.has('estop'), timeout_s=10)
        estop.publish(Bool(data=True))
        assert spin_until(executor, lambda: robot.diagnostics[-1].level == DiagnosticStatus.ERROR, timeout_s=10)
        assert '/estop: 1 publisher(s) with incompatible DURABILITY' in robot.diagnostics[-1].message
        assert not controller.supervisor.estop         # (it never arrived: what the report is for)


def test_estop_zeroes_the_torque_until_it_clears_and_reset_is_served():
    with ros_executor() as executor:
        robot, controller = timer_graph(executor)
        assert spin_until(executor, lambda: robot.commands and any(robot.commands[-1].effort), timeout_s=30)
        robot.estop_pub.publish(Bool(data=True))
        assert spin_until(executor, lambda: list(robot.commands[-1].effort) == [0.0, 0.0], timeout_s=10)
        assert spin_until(executor, lambda: robot.diagnostics and robot.diagnostics[-1].message == 'e-stop active', timeout_s=10)
        robot.estop_pub.publish(Bool(data=False))
        assert spin_until(executor, lambda: any(robot.commands[-1].effort), timeout_s=10)
        client = robot.create_client(Trigger, 'controller/reset')
        assert client.wait_for_service(timeout_sec=10)
        future = client.call_async(Trigger.Request())
        assert spin_until(executor, future.done, timeout_s=10)
        assert future.result().success


def test_a_bad_gain_is_refused_over_the_parameter_service_with_its_reason():
    with ros_executor() as executor:
        robot, controller = timer_graph(executor)
        client = AsyncParameterClient(robot, 'controller')
        assert client.wait_for_services(timeout_sec=10)
        cases = [(Parameter('gain_set', value='paper'), 'loop gain'),
                 (Parameter('algorithm', value='pid'), 'algorithm must be one of'),
                 (Parameter('gains.c1', value=[11.0, 11.0]), 'c1'),
                 (Parameter('gains.max_speed_m_s', value=[1.0, 2.0]), 'gains.max_speed_m_s must be'),  # issue 10.4
                 (Parameter('odom_timeout_s', value=-1.0), 'odom_timeout_s'),
                 (Parameter('odom_timeout_s', value=1e9), 'odom_timeout_s must be > 0 and <= 0.5')]   # issue 10.3
        for parameter, reason in cases:
            future = client.set_parameters([parameter])
            assert spin_until(executor, future.done, timeout_s=10)
            result = future.result().results[0]
            assert not result.successful and reason in result.reason, (parameter.name, result.reason)
        assert controller.get_parameter('gain_set').value == 'robust'
        assert controller.get_parameter('algorithm').value == 'afnndsc'
        future = client.set_parameters([Parameter('algorithm', value='dsc')])
        assert spin_until(executor, future.done, timeout_s=10) and future.result().results[0].successful
        assert controller.supervisor.controller.config.algorithm == 'dsc'


def test_lockstep_trajectory_end_stops_the_robot_with_an_error():
    with ros_executor() as executor:
        sim, _, controller, _ = lockstep_graph(executor, 'afnndsc', scenario='nominal',
                                               trajectory_params=[Parameter('duration_s', value=2.0)])
        assert spin_until(executor, lambda: sim.sim.t >= 2.5, timeout_s=60)
        assert controller._last_result.reason == 'trajectory finished'
        assert controller.command_torques == (0.0, 0.0)
        assert sim.gate.counters.missed == 0       # zero commands still answer every step


def test_invalid_start_up_parameters_exit_with_the_reason():
    result = subprocess.run([sys.executable, '-m', 'wmr_control.controller_node', '--ros-args', '-p', 'gain_set:=paper'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert 'error:' in result.stderr and 'loop gain' in result.stderr and 'Traceback' not in result.stderr
