"""state_estimator through real rclpy: the lockstep graph sim_stub(robot) → state_estimator → controller."""
import math

import pytest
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

pytestmark = pytest.mark.integration
ROBOT = load_robot_params()
DURATION_S = 12.0
ON_CIRCLE = (5.0, 0.0, math.pi / 2)   # the circle's start point: the steady state comes within seconds
WINDOW = (6.0, DURATION_S)


def run_graph():
    """One lockstep run of the runner's robot-sensor graph (started on the circle), in one process."""
    options = RunOptions(sensors='robot', duration_s=DURATION_S)
    specs = graph_specs(options, DURATION_S, None)
    specs[-1].parameters['initial_pose'] = list(ON_CIRCLE)
    specs[-1].parameters['lockstep_timeout_s'] = 10.0    # a loaded CI machine stalls for seconds: never a missed step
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


def _odometry(stamp_ns, frame='odom', var=1e-4, x=0.0):
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp_from_ns(stamp_ns), frame, 'base_link'
    msg.pose.pose.position.x = x
    msg.pose.pose.orientation.w = 1.0
    cov = [0.0] * 36
    cov[0] = cov[35] = var
    msg.twist.covariance = cov
    return msg


def _imu(stamp_ns, frame='imu_link'):
    msg = Imu()
    msg.header.stamp, msg.header.frame_id = stamp_from_ns(stamp_ns), frame
    msg.orientation.w = 1.0
    msg.linear_acceleration.z = 9.81
    msg.angular_velocity_covariance = [1e-6] * 9
    msg.linear_acceleration_covariance = [1e-3] * 9
    return msg


def _estimator_and_feeder(executor, depth: int):
    """A state_estimator on sim time and a feeder node with odom and imu/data publishers and the estimates
    it receives (a list), both on `executor`."""
    from rclpy.parameter import Parameter  # noqa: PLC0415

    node = StateEstimatorNode(context=executor.context, parameter_overrides=[Parameter('use_sim_time', value=True)])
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
        node, feeder, odom_pub, imu_pub, out = _estimator_and_feeder(executor, depth=10)
        fix_pub = feeder.create_publisher(PoseWithCovarianceStamped, 'localization/pose', QoSProfile(depth=10))
        assert spin_until(executor, lambda: node.count_publishers('odom') and feeder.count_subscribers('odometry/filtered'))
        odom_pub.publish(_odometry(5_000_000, frame='map'))
        odom_pub.publish(_odometry(5_000_000, var=0.0))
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
        assert spin_until(executor, lambda: node.count_publishers('odom') and feeder.count_subscribers('odometry/filtered'))
        for count, data in enumerate(hostile, start=1):   # one at a time: the inputs' QoS keeps the last 5
            odom_pub.publish(data)
            imu_pub.publish(data)
            assert spin_until(executor, lambda: node.refused['odom'] == node.refused['imu'] == count), node.refused
        assert node.refused['fix'] == 0 and not out
        assert node.reasons['odom'] == 'odometry message has a malformed string'   # the last one's reason
        assert node.reasons['imu'] == 'IMU message has a malformed string'
        odom_pub.publish(serialize_message(_odometry(10_000_000, x=0.5)))
        imu_pub.publish(serialize_message(_imu(10_000_000)))
        assert spin_until(executor, lambda: len(out) == 1)
        assert out[0].header.frame_id == 'odom' and out[0].child_frame_id == 'base_link'
        assert out[0].pose.pose.position.x == pytest.approx(0.5) and out[0].pose.covariance[14] == 1e6
