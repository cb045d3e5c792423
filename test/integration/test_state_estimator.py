"""state_estimator through real rclpy: the lockstep graph sim_stub(robot) → state_estimator → controller."""
import math
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Imu
from support import ros_executor, spin_until

from wmr_bringup.metrics import compute_metrics, estimator_errors
from wmr_bringup.offline import simulate_closed_loop
from wmr_bringup.run_monitor import RunMonitor
from wmr_bringup.runner import RunOptions, graph_specs
from wmr_common.ros_time import stamp_from_ns
from wmr_control.estimator_node import StateEstimatorNode
from wmr_control.model import load_robot_params
from wmr_control.tracking import ControllerConfig
from wmr_control.trajectories import discretise, make_trajectory
from wmr_sim_stub.plant import SCENARIOS

pytestmark = [pytest.mark.integration, pytest.mark.hang_bound_s(900)]   # two_runs: 2 graphs of up to 310 s each
ROBOT = load_robot_params()
DURATION_S = 12.0
ON_CIRCLE = (5.0, 0.0, math.pi / 2)   # the circle's start point: the steady state comes within seconds
WINDOW = (6.0, DURATION_S)


def run_graph(lockstep: bool = True):
    """One run of the runner's robot-sensor graph (started on the circle), in one process: in lockstep, or
    with sim_stub free-running on its timer (`lockstep: false`, sim.launch.py lockstep:=false)."""
    options = RunOptions(sensors='robot', duration_s=DURATION_S)
    specs = graph_specs(options, DURATION_S, None)
    specs[-1].parameters['initial_pose'] = list(ON_CIRCLE)
    specs[-1].parameters['lockstep_timeout_s'] = 10.0    # a loaded CI machine stalls for seconds: never a missed step
    specs[-1].parameters['lockstep'] = lockstep
    end = DURATION_S + options.start_delay_s
    with ros_executor() as executor:
        monitor = RunMonitor(context=executor.context)
        executor.add_node(monitor)
        nodes = []
        for spec in specs:
            nodes.append(spec.construct(executor.context, None))
            executor.add_node(nodes[-1])
        sim, estimator = nodes[-1], nodes[1]
        assert spin_until(executor, lambda: sim.sim.t >= end, timeout_s=300)
        end_ns = round(end * 1e9)
        assert spin_until(executor, lambda: end_ns in monitor.estimate and end_ns in monitor.command, timeout_s=10)
        counters = sim.gate.counters
        status = {kv.key: kv.value for kv in estimator.diagnostics_status().values}
        start_ns = round(options.start_delay_s * 1e9)
        return (dict(monitor.estimate), monitor.run(start_ns=start_ns),
                estimator_errors(monitor.measured, monitor.estimate, WINDOW, start_ns), counters, status)


@pytest.fixture(scope='module')
def two_runs():
    return run_graph(), run_graph()


def test_graph_is_deterministic_and_tracks_within_2_cm(two_runs):
    (estimates_a, run_a, errors_a, counters, status), (estimates_b, *_rest) = two_runs
    assert counters.missed == 0 and counters.ignored == 0
    assert estimates_a == estimates_b                       # bit-equal estimates, every step
    metrics = compute_metrics(run_a, WINDOW)
    assert max(metrics.max_e_x_m, metrics.max_e_y_m) < 0.02
    assert errors_a.max_position_m < 0.02 and errors_a.rms_lateral_speed_m_s < 0.005
    assert status['calibration'] == 'calibrated'
    assert int(status['fixes_accepted']) >= 100 and int(status['refused_odom']) == 0
    assert int(status['fix_recoveries']) == 0      # 1 % outliers never gate fix_recovery_count fixes in a row
    assert 1.0 <= float(status['force_scale_noise_factor']) < 2.0   # consistent fixes: k's noise barely adapted
    assert float(status['fix_covariance_factor']) == 1.0            # and their covariance believed (§3.13)
    # calibrated: the score test never releases the scales (§3.15)
    assert status['odometry_scales'].startswith('1.00000 1.00000 (auto: held at 1, score ')
    assert int(status['odometry_scale_releases']) == 0


def test_graph_reproduces_the_offline_loop(two_runs):
    _, run, errors, _, _ = two_runs[0]
    offline = simulate_closed_loop(ROBOT, ControllerConfig(), discretise(make_trajectory('circle', duration_s=DURATION_S), 100),
                                   SCENARIOS['friction'], DURATION_S, seed=11, initial_pose=ON_CIRCLE, sensors='robot',
                                   start_delay_s=1.0)
    live, reference = compute_metrics(run, WINDOW), compute_metrics(offline, WINDOW)
    # round-off of the messages' quaternions and stamps, amplified by the gates and adaptive weights
    # (a 1e-12 m change of the start moves max|e_y| by 0.5 %): the same figures within a few per cent
    for name in ('max_e_x_m', 'max_e_y_m', 'rms_e_x_m', 'rms_e_y_m'):
        assert getattr(live, name) == pytest.approx(getattr(reference, name), rel=0.05), name


def test_free_running_graph_applies_the_late_fixes_at_their_stamps_and_tracks():
    """sim_stub free-running (its own timer, the latest command; the nodes on its /clock) instead of in
    lockstep, 10 Hz fixes published 80 ms after their stamps: every fix reaches the filter, none is too
    late for its history, and the loop tracks (docs/estimation.md §6.1: real time with fixes, 2026-12-18:
    the 60 s circle's figures equal the lockstep ones within 0.1 mm). The bound is loose: a loaded
    machine delays the timer's steps and the commands (the latest one is applied, not the step's own)."""
    _, run, errors, counters, status = run_graph(lockstep=False)
    assert counters.missed == 0                      # (counts lockstep steps only: none free-running)
    fixes = int(status['fixes_accepted']) + int(status['fixes_gated'])
    assert fixes >= 0.8 * 10 * (DURATION_S + 1.0)    # 10 Hz over the run and its second at rest
    assert int(status['fixes_late']) == 0 and int(status['fixes_refused']) == 0
    assert int(status['fixes_accepted']) >= 0.9 * fixes
    assert status['fixes_deferred'] == '0' and int(status['replayed_steps']) >= fixes   # under the replay budget (§3.4)
    metrics = compute_metrics(run, WINDOW)
    assert max(metrics.max_e_x_m, metrics.max_e_y_m) < 0.05
    assert errors.max_position_m < 0.05 and errors.rms_lateral_speed_m_s < 0.01


def _odometry(stamp_ns, frame='odom', var=1e-4, x=0.0):
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp_from_ns(stamp_ns), frame, 'base_link'
    msg.pose.pose.position.x = x
    msg.pose.pose.orientation.w = 1.0
    cov = [0.0] * 36
    cov[0] = cov[35] = var
    msg.twist.covariance = cov
    return msg


def _imu(stamp_ns, frame='imu_link', var=1e-3):
    msg = Imu()
    msg.header.stamp, msg.header.frame_id = stamp_from_ns(stamp_ns), frame
    msg.orientation.w = 1.0
    msg.linear_acceleration.z = 9.81
    msg.angular_velocity_covariance = [var * 1e-3] * 9
    msg.linear_acceleration_covariance = [var] * 9
    return msg


def _estimator_and_feeder(executor, depth: int, **parameters):
    """A state_estimator on sim time (and `parameters`) and a feeder node with odom and imu/data publishers
    and the estimates it receives (a list), both on `executor`."""
    from rclpy.parameter import Parameter  # noqa: PLC0415

    overrides = [Parameter('use_sim_time', value=True)] + [Parameter(k, value=v) for k, v in parameters.items()]
    node = StateEstimatorNode(context=executor.context, parameter_overrides=overrides)
    feeder = Node('feeder', context=executor.context)
    for n in (node, feeder):
        executor.add_node(n)
    qos = QoSProfile(depth=depth)
    out = []
    feeder.create_subscription(Odometry, 'odometry/filtered', out.append, qos)
    return node, feeder, feeder.create_publisher(Odometry, 'odom', qos), feeder.create_publisher(Imu, 'imu/data', qos), out


def test_bad_input_is_refused_and_counted_never_crashes():
    """Wrong frames, missing covariances, NaN and a fix that is not positive definite: refused with the
    reason; good input after it still gives an estimate; lockstep waits for the IMU of each stamp."""
    with ros_executor() as executor:
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=10, imu_wait_s=60.0)
        fix_pub = feeder.create_publisher(PoseWithCovarianceStamped, 'localization/pose', QoSProfile(depth=10))
        assert spin_until(executor, lambda: node.count_publishers('odom') and feeder.count_subscribers('odometry/filtered'))
        odom_pub.publish(_odometry(5_000_000, frame='map'))
        odom_pub.publish(_odometry(5_000_000, var=-1e-4))
        nan = _odometry(5_000_000)
        nan.twist.twist.linear.x = math.nan
        odom_pub.publish(nan)
        imu_pub.publish(_imu(5_000_000, frame='base_link'))
        bad_fix = PoseWithCovarianceStamped()
        bad_fix.header.frame_id = 'odom'
        bad_fix.pose.covariance = [-1.0] * 36
        fix_pub.publish(bad_fix)
        assert spin_until(executor, lambda: node.refused['odom'] >= 3 and node.refused['imu'] >= 1
                          and node.filter.counters.fixes_refused >= 1)
        assert not out
        status = node.diagnostics_status()     # every odometry sample refused: nothing is estimated, and it says so
        assert status.level == DiagnosticStatus.ERROR and status.message.startswith('odometry refused: ')
        for k in (1, 2, 3):
            odom_pub.publish(_odometry(k * 10_000_000))
            spin_until(executor, lambda: False, timeout_s=0.05)
            assert len(out) == k - 1                  # waits for the IMU of that stamp
            imu_pub.publish(_imu(k * 10_000_000))
            assert spin_until(executor, lambda: len(out) == k)
        values = [out[-1].pose.pose.position.x, out[-1].twist.twist.linear.y, *out[-1].pose.covariance]
        assert all(math.isfinite(v) for v in values)
        status = {kv.key: kv.value for kv in node.diagnostics_status().values}
        assert status['refused_odom'] == '3' and status['refused_imu'] == '1' and status['fixes_refused'] == '1'
        assert 'non-finite' in status['last_refusal_odom'] and 'frame' in status['last_refusal_imu']


def test_hostile_bytes_on_the_raw_inputs_are_refused_with_the_reason_never_crash():
    """odom and imu/data are read as bytes: truncated, corrupted and random payloads are refused and
    counted; the node then estimates from good input as before."""
    import random  # noqa: PLC0415

    from rclpy.serialization import serialize_message  # noqa: PLC0415

    rng = random.Random(14)
    good_odom, good_imu = serialize_message(_odometry(5_000_000)), serialize_message(_imu(5_000_000))
    hostile = [b'\x00', b'\x00\x01\x00\x00', good_odom[:40], good_imu[:100], bytes(rng.randrange(256) for _ in range(300)),
               good_odom[:12] + b'\xff\xff\xff\x7f' + good_odom[16:]]
    with ros_executor() as executor:
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=20)
        fix_pub = feeder.create_publisher(PoseWithCovarianceStamped, 'localization/pose', QoSProfile(depth=20))
        assert spin_until(executor, lambda: node.count_publishers('odom') and node.count_publishers('localization/pose')
                          and feeder.count_subscribers('odometry/filtered'))
        for count, data in enumerate(hostile, start=1):   # one at a time: the inputs' QoS keeps the last 5
            odom_pub.publish(data)
            imu_pub.publish(data)
            fix_pub.publish(data)
            assert spin_until(executor, lambda: node.refused['odom'] == node.refused['imu'] == node.refused['fix'] == count), \
                node.refused
        assert not out and node.filter.counters.fixes_refused == 0
        assert node.reasons['odom'] == 'odometry message has a malformed string'   # the last one's reason
        assert node.reasons['imu'] == 'IMU message has a malformed string'
        assert node.reasons['fix'] == 'pose message has a malformed string'
        odom_pub.publish(serialize_message(_odometry(10_000_000, x=0.5)))
        imu_pub.publish(serialize_message(_imu(10_000_000)))
        assert spin_until(executor, lambda: len(out) == 1)
        assert out[0].header.frame_id == 'odom' and out[0].child_frame_id == 'base_link'
        assert out[0].pose.pose.position.x == pytest.approx(0.5) and out[0].pose.covariance[14] == 1e6


def _fix(stamp_ns, x=0.0, frame='odom', variance=0.0):
    msg = PoseWithCovarianceStamped()
    msg.header.stamp, msg.header.frame_id = stamp_from_ns(stamp_ns), frame
    msg.pose.pose.position.x = x
    msg.pose.pose.orientation.w = 1.0
    msg.pose.covariance = [variance if i in (0, 7, 35) else 0.0 for i in range(36)]
    return msg


def test_unknown_covariances_use_the_documented_defaults_counted_not_refused():
    """ROS's "all zeros = unknown" (diff_drive_controller's default twist covariance, many IMU drivers,
    a motion-capture pose): the node estimates with the unknown_covariance.* defaults and counts each,
    instead of refusing every message (which would stop the robot); negative stays refused."""
    with ros_executor() as executor:
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=10)
        fix_pub = feeder.create_publisher(PoseWithCovarianceStamped, 'localization/pose', QoSProfile(depth=10))
        assert spin_until(executor, lambda: node.count_publishers('odom') and node.count_publishers('localization/pose')
                          and feeder.count_subscribers('odometry/filtered'))
        for k in range(1, 31):
            imu = _imu(k * 10_000_000, var=0.0)
            if k > 15:
                imu.orientation_covariance[0] = -1.0      # no attitude: levelled with the standstill tilt
            imu_pub.publish(imu)
            odom_pub.publish(_odometry(k * 10_000_000, var=0.0, x=0.001 * (k > 20)))
            if k == 10:
                fix_pub.publish(_fix(k * 10_000_000, x=0.002))
            assert spin_until(executor, lambda: len(out) == k), (k, node.refused, node.reasons)
        status = {kv.key: kv.value for kv in node.diagnostics_status().values}
        assert status['refused_odom'] == status['refused_imu'] == status['fixes_refused'] == '0', status
        assert int(status['unknown_covariance_odom']) == 30 and int(status['unknown_covariance_imu']) == 30
        assert status['unknown_covariance_fix'] == '1' and status['fixes_accepted'] == '1'
        assert node.diagnostics_status().message == 'covariance unknown (0) on odom, imu, fix: defaults used'
        last = out[-1]
        assert last.twist.covariance[0] > 0 and last.pose.covariance[0] > 0
        assert all(math.isfinite(v) for v in (last.pose.pose.position.x, *last.pose.covariance, *last.twist.covariance))
        assert abs(last.pose.pose.position.x - 0.001) < 0.005 and status['calibration'] == 'calibrated'
        odom_pub.publish(_odometry(40_000_000, var=-1.0))
        assert spin_until(executor, lambda: node.refused['odom'] == 1)
        assert 'covariance' in node.reasons['odom']


def _feed_lockstep(executor, node, odom_pub, imu_pub, out, imu_stamps, steps=40):
    """Publish as a lockstep simulator would: per step k the IMU samples stamped up to t_k (+ its offset),
    then odom t_k, and wait for the estimate of t_k before the next step. Returns the estimates' stamps."""
    imu_stamps = list(imu_stamps)
    for k in range(1, steps + 1):
        t_ns = k * 5_000_000
        while imu_stamps and imu_stamps[0] <= t_ns + 1_000_000:
            imu_pub.publish(_imu(imu_stamps.pop(0)))
        odom_pub.publish(_odometry(t_ns))
        assert spin_until(executor, lambda: len(out) == k, timeout_s=20), f'no estimate of step {k}: stalled'
    return [e.header.stamp.sec * 10 ** 9 + e.header.stamp.nanosec for e in out]


@pytest.mark.parametrize('imu_period_ns, offset_ns, expired', [
    (20_000_000, 0, 1),         # 50 Hz IMU beside 200 Hz odom: the first step waits once, then never
    (5_000_000, 1_000_000, 0),  # the same rate, stamped 1 ms after odom
    (5_000_000, -1_000_000, 1),  # ... and 1 ms before it
    (2_500_000, 0, 0),          # 400 Hz: a sample at every odometry stamp (waited for: deterministic)
    (None, 0, 1),               # use_imu true but no IMU at all
])
def test_sim_time_never_stalls_on_an_imu_not_stamped_like_odom(imu_period_ns, offset_ns, expired):
    """Lockstep waits for the IMU sample of t only while the IMU is stamped like odom: an IMU at another
    rate, with an offset or silent costs at most one bounded wait (imu_wait_s), never a stall."""
    with ros_executor() as executor:
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=50, imu_wait_s=0.3)
        assert spin_until(executor, lambda: node.count_publishers('odom') and feeder.count_subscribers('odometry/filtered'))
        stamps = [] if imu_period_ns is None else range(imu_period_ns + offset_ns, 10 ** 9, imu_period_ns)
        published = _feed_lockstep(executor, node, odom_pub, imu_pub, out, stamps)
        assert published == [k * 5_000_000 for k in range(1, 41)]
        assert node.imu_waits_expired == expired
        assert node._imu_like_odom == (imu_period_ns == 2_500_000)
        assert node.refused == {'odom': 0, 'imu': 0, 'fix': 0}


def test_sim_time_an_imu_sample_refused_at_a_stamp_does_not_hold_its_step():
    """An IMU sample of t that came but is refused (NaN, another frame) releases the step of t at once,
    wheels only; an IMU in the wrong frame throughout never holds a step (diagnostics say why)."""
    with ros_executor() as executor:
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=10, imu_wait_s=60.0)
        assert spin_until(executor, lambda: node.count_publishers('odom') and feeder.count_subscribers('odometry/filtered'))
        for k in range(1, 16):
            imu = _imu(k * 5_000_000, frame='base_link' if k > 3 else 'imu_link')
            if k == 2:
                imu.angular_velocity.z = math.nan
            imu_pub.publish(imu)
            odom_pub.publish(_odometry(k * 5_000_000))
            assert spin_until(executor, lambda: len(out) == k), k
            if k == 2:
                assert node.refused['imu'] == 1 and 'non-finite' in node.reasons['imu']
        assert node.refused['imu'] == 13 and node.imu_waits_expired == 0
        assert node.diagnostics_status().message == "IMU refused: frame 'base_link', expected 'imu_link': wheels only"


def test_fixes_in_map_with_odometry_in_odom_give_the_estimate_in_map():
    """A localiser in `map` (AMCL, slam_toolbox) beside wheel odometry in `odom`: with world_frame map (and
    odom_frame's default odom) the filter's pose offset absorbs map -> odom (docs/estimation.md §3.5). The first fix,
    2.2 m and 0.5 rad away, is gated until the lost-filter net (§3.7) lets the fixes pull the estimate over;
    then the odometry's motion is carried into map along the map heading."""
    offset_x, offset_y, offset_yaw = 2.0, 1.0, 0.5
    with ros_executor() as executor:
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=10, world_frame='map')
        fix_pub = feeder.create_publisher(PoseWithCovarianceStamped, 'localization/pose', QoSProfile(depth=10))
        assert spin_until(executor, lambda: node.count_publishers('odom') and node.count_publishers('localization/pose')
                          and feeder.count_subscribers('odometry/filtered'))
        x_odom = 0.0
        for k in range(1, 301):
            t_ns = k * 5_000_000
            moving = k > 150
            x_odom += 0.0005 if moving else 0.0       # 0.1 m/s along odom's x
            odom = _odometry(t_ns, x=x_odom)
            odom.twist.twist.linear.x = 0.1 if moving else 0.0
            imu_pub.publish(_imu(t_ns))
            odom_pub.publish(odom)
            if k % 10 == 0:
                fix = _fix(t_ns, frame='map', variance=4e-4)
                fix.pose.pose.position.x = offset_x + x_odom * math.cos(offset_yaw)
                fix.pose.pose.position.y = offset_y + x_odom * math.sin(offset_yaw)
                fix.pose.pose.orientation.z, fix.pose.pose.orientation.w = math.sin(offset_yaw / 2), math.cos(offset_yaw / 2)
                fix_pub.publish(fix)
            assert spin_until(executor, lambda: len(out) == k), (k, node.refused, node.reasons)
        last = out[-1]
        assert last.header.frame_id == 'map' and node.refused == {'odom': 0, 'imu': 0, 'fix': 0}
        c = node.filter.counters
        assert c.fix_recoveries >= 1 and c.fixes_accepted >= 20
        assert last.pose.pose.position.x == pytest.approx(offset_x + x_odom * math.cos(offset_yaw), abs=0.01)
        assert last.pose.pose.position.y == pytest.approx(offset_y + x_odom * math.sin(offset_yaw), abs=0.01)
        assert 2 * math.atan2(last.pose.pose.orientation.z, last.pose.pose.orientation.w) == pytest.approx(offset_yaw, abs=0.01)
        fix_pub.publish(_fix(301 * 5_000_000, frame='odom', variance=4e-4))
        assert spin_until(executor, lambda: node.refused['fix'] == 1)
        assert node.reasons['fix'] == "frame 'odom', expected 'map'"


def test_a_localiser_whose_qos_cannot_reach_the_fixes_input_is_reported_and_amcl_qos_is_heard():
    """localization/pose is reliable: a best-effort localiser (some motion-capture and SLAM drivers) delivers
    nothing, which the node only showed as fixes never accepted; it is now counted with the policy at fault,
    logged and in diagnostics. AMCL's amcl_pose QoS (reliable, transient_local, depth 1) is heard."""
    from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data  # noqa: PLC0415

    with ros_executor() as executor:
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=10, use_imu=False)
        amcl = feeder.create_publisher(PoseWithCovarianceStamped, 'localization/pose',
                                       QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        assert spin_until(executor, lambda: node.count_publishers('localization/pose') == 1)
        assert node.incompatible_qos.summary() == ''
        feeder.create_publisher(PoseWithCovarianceStamped, 'localization/pose', qos_profile_sensor_data)
        assert spin_until(executor, lambda: node.incompatible_qos.topics)
        assert node.incompatible_qos.summary() == '/localization/pose: 1 publisher(s) with incompatible RELIABILITY'
        status = node.diagnostics_status()
        assert status.level == DiagnosticStatus.ERROR           # no odometry yet, and the localiser said too
        assert status.message == ('no odometry; QoS incompatible, nothing arrives from: '
                                  '/localization/pose: 1 publisher(s) with incompatible RELIABILITY')
        for k in range(1, 4):
            odom_pub.publish(_odometry(k * 10_000_000))
            if k == 2:
                amcl.publish(_fix(k * 10_000_000, variance=1e-4))
            assert spin_until(executor, lambda: len(out) == k)
        assert spin_until(executor, lambda: node.filter.counters.fixes_accepted == 1)
        values = {kv.key: kv.value for kv in node.diagnostics_status().values}
        assert values['incompatible_qos'] == '/localization/pose: 1 publisher(s) with incompatible RELIABILITY'


def test_a_new_simulation_forgets_what_the_last_run_taught_about_the_imu():
    """The clock jumps back (a new run, sim_stub restarted): the filter resets, and the node forgets the
    last run's IMU stamps, so lockstep waits for the IMU of each step again (deterministic), whichever
    of odom and imu/data comes first."""
    with ros_executor() as executor:
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=50, imu_wait_s=60.0)
        assert spin_until(executor, lambda: node.count_publishers('odom') and feeder.count_subscribers('odometry/filtered'))
        for k in range(1, 31):                               # run 1, at 10 s on: the IMU stamped like odom
            imu_pub.publish(_imu(10 ** 10 + k * 5_000_000))
            odom_pub.publish(_odometry(10 ** 10 + k * 5_000_000))
            assert spin_until(executor, lambda: len(out) == k)
        assert node._imu_like_odom and node._newest_imu_ns == 10 ** 10 + 150_000_000
        for k in range(1, 4):                                # run 2 from t = 5 ms: odom first, its IMU after
            odom_pub.publish(_odometry(k * 5_000_000))
            spin_until(executor, lambda: False, timeout_s=0.1)
            assert len(out) == 30 + k - 1                    # waits for the IMU of that stamp
            imu_pub.publish(_imu(k * 5_000_000))
            assert spin_until(executor, lambda: len(out) == 30 + k)
        assert node.filter.counters.resets == 1 and node.imu_waits_expired == 0


def test_the_estimate_is_held_until_the_robot_has_stood_still_for_publish_after_rest_s():
    """robot.launch.py's 1 s (here 0.5 s): no odometry/filtered, so the controller keeps zero torque, until
    the robot has stood still that long (the standstill calibration); then every step, moving or not."""
    with ros_executor() as executor:
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=400, use_imu=False,
                                                                     publish_after_rest_s=0.5)
        assert spin_until(executor, lambda: node.count_publishers('odom') and feeder.count_subscribers('odometry/filtered'))
        for k in range(1, 141):    # still from the first sample (rest from the second, 10 ms), moving from 121
            odom_pub.publish(_odometry(k * 5_000_000, x=max(k - 120, 0) * 0.005))
            assert spin_until(executor, lambda: node.filter.counters.steps == k)
            if k == 101:
                assert node.held == 101 and node.diagnostics_status().message.startswith(
                    'holding odometry/filtered until the robot')
        assert spin_until(executor, lambda: len(out) == 140 - 101)
        assert out[0].header.stamp.nanosec == 510_000_000    # stood still 0.5 s (10 ms ... 510 ms)
        assert node.held == 101


def test_real_time_a_step_takes_the_imu_sample_nearest_it_once_the_next_odometry_or_a_later_imu_sample_came():
    """docs/estimation.md §3.5, §6.1: in real time a step is held until the IMU samples nearest it can have come
    (the next odometry sample came, or an IMU sample stamped beyond half an odometry period after it) and takes
    the newest one stamped within half a period of it, once; on its own arrival it took the newest sample in,
    which in the mock-hardware graph was 4-14 ms older than the step and cost the estimator 3-5× its error."""
    from rclpy.serialization import serialize_message  # noqa: PLC0415

    with ros_executor() as executor:
        node = StateEstimatorNode(context=executor.context)
        used = []
        step = node.filter.step
        node.filter.step = lambda t, odom, imu: used.append((round(t * 1e3 - base_ms), imu and imu.gyro[2])) \
            or step(t, odom, imu)
        base = time.time_ns() - 1_000_000_000
        base_ms, ms = base / 1e6, 1_000_000

        def imu(stamp_ms, gyro_z):
            msg = _imu(base + stamp_ms * ms)
            msg.angular_velocity.z = gyro_z
            node._on_imu(serialize_message(msg))

        def odom(stamp_ms):
            node._on_odom(serialize_message(_odometry(base + stamp_ms * ms)))

        odom(0)                   # the first step: at once
        imu(2, 0.1)
        imu(7, 0.2)               # nearer the step of 5 than the sample of 2
        odom(5)                   # held: the IMU has not passed 7.5
        assert used == [(0, None)]
        odom(10)                  # releases 5
        imu(18, 0.3)              # past 12.5: releases 10 (no sample within 2.5 ms of it)
        odom(15)                  # 18 is past 17.5: at once, and 18 is not within 2.5 ms of 15
        odom(20)
        imu(31, 0.4)              # releases 20, with 18
        assert used == [(0, None), (5, 0.2), (10, None), (15, None), (20, 0.3)]
        assert node.refused == {'odom': 0, 'imu': 0, 'fix': 0}
        node.destroy_node()


def test_a_stuck_accelerometer_is_refused_with_a_warning_and_the_gyro_still_fused():
    """docs/estimation.md §3.16: the robot drives (0.5 m/s) while the IMU's accelerometer repeats one
    reading: after ACCEL_STUCK_SAMPLES samples it is refused for the run, diagnostics WARN with the reason
    and count the samples; the estimates keep coming (wheels and gyro)."""
    with ros_executor() as executor:
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=50, imu_wait_s=60.0)
        assert spin_until(executor, lambda: node.count_publishers('odom') and feeder.count_subscribers('odometry/filtered'))
        for k in range(1, 41):
            odom = _odometry(k * 5_000_000, x=0.0025 * k)
            odom.twist.twist.linear.x = 0.5
            imu_pub.publish(_imu(k * 5_000_000))
            odom_pub.publish(odom)
            assert spin_until(executor, lambda: len(out) == k)
        status = node.diagnostics_status()
        values = {kv.key: kv.value for kv in status.values}
        assert status.level == DiagnosticStatus.WARN and 'for the rest of the run' in status.message, status.message
        assert int(values['accel_failed']) >= 20 and values['imu_disagreed'] == '0', values
