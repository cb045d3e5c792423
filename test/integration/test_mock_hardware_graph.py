"""The mock-hardware graph with the emulated IMU tracks (issue 11): mock_hardware.launch.py's processes,
real, in real time, scored against the board's ground truth.

The commands are the ones the launch file gives (through the stand-in, test/launch_standin):
mock_board (--link, --imu-link: the emulated HWT901B, --ground-truth) + hw_bridge + imu_driver +
state_estimator + controller (odom remapped to odometry/filtered, slip_source odom) +
trajectory_publisher + recorder, each a child process on this test's ROS domain, tracking the
friction circle. What the test adds to them (a parameter file after the launch's own, and the
board's start pose): the robot starts at rest on the circle where the reference starts, and the
reference's start (`start_time_s`, a dynamic parameter of trajectory_publisher) is set to
START_DELAY_S ahead once the estimator publishes, so it has calibrated at standstill and no capture
transient is scored (processes take seconds to start on a loaded machine); and the staleness limits
of a loaded machine.
The run is recorded, SIGINT ends every process (exit 0, the bag closed) and `wmr analyze`'s reader
scores the bag: the true error from mock_board's ground_truth/odom, and the estimator's error
against the same truth.

From the circle's centre (the launch's default start, `centre_run`): the 5 m capture on mock_board's
24 V drive lost the robot with AFNNDSC and AFDSC until the controllers' wheel-speed bound
(docs/controllers.md §4.3, docs/robot.md §6); that run is scored after the capture (CAPTURE_WINDOW).
Bound: real time on a shared 2-core machine, where a late executor step lets the robot run on the
previous command for up to the staleness limits: BOUND_M = 0.2 m of true error and of estimator
error, the bound test_mock_hardware_loop.py asserts for the same loop on raw odometry; the figures
are printed. Under the load this was written in (load average 9-16) odometry reached the controller
0.4-0.9 s old and the loop went unstable: a miss of the tracking bound is therefore excused only when the
recorded control steps show a stall (a gap over STALL_EVIDENCE_S), which makes it an expected failure with
the evidence; the run itself (clean start, commands, finite estimates, scoring, SIGINT) and the
estimator's η̇ against the truth are always asserted. Issue 11: η̇ had run away (RMS 168 mm/s, estimator
max 1.14 m at load 7) from hw_bridge stamping odometry 30 ms early (misaligned with the IMU) and the
accelerometer update following forces its tyre model cannot explain. After both fixes a wheel could still
pass hw_bridge's 40 rad/s plausibility limit at the start, because mock_board's torque mode had no
back-EMF limit (its refused samples rebaselined the counts: lost ticks, a heading error no sensor here
sees); mock_board's drive now limits the torque by the bus voltage as the firmware does. The estimator
was then still 3-5× worse than offline (RMS 45-83 mm from the circle at load 1): the IMU samples it took
were 5-14 ms older than the odometry step they went with (imu_driver stamped at the poll, the node paired
by arrival; docs/estimation.md §6.1). After that fix, at load 1: from the circle true max 9.7-21.7 /
9.6-38.2 mm, estimator RMS 2.2-21.5 mm, η̇ RMS 1.3-1.8 mm/s; from the centre estimator RMS 4.5-42 mm
(16-33 before: the capture's share, not the IMU's) (no fixes: encoders and IMU only). That scatter was the
lateral accelerometer moving the pose offset through its correlation with η̇ in the capture, by the ms of
the IMU's timing; in real time the pose is a consider state of that update (docs/estimation.md §3.17).
"""
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mock_graph_support import LOADED_MACHINE, estimator_diagnostics, run_mock_hardware_graph
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile
from support import ros_executor, spin_until

from wmr_bringup.bag_analysis import analyze_bag
from wmr_common.ros_time import ns_from_stamp

pytestmark = [pytest.mark.integration, pytest.mark.realtime, pytest.mark.slow]
RUN_S = 30.0                 # of the reference (a full lap of the circle)
WINDOW = (10.0, RUN_S)       # past the start at rest and its settling
BOUND_M = 0.2
STALL_EVIDENCE_S = 0.05      # 10 control periods without a step: the loop stalled
START_POSE = (5.0, 0.0, math.pi / 2)   # where the circle starts
CAPTURE_RUN_S = 25.0         # from the circle's centre (the launch's start): 5 m off, 90° off the circle's heading
CAPTURE_WINDOW = (12.0, CAPTURE_RUN_S)   # past the capture (offline with this drive: within 1 cm after 6.2 s)


def run_graph(prefix, standin, tmp_path, start_pose, run_s, window):
    """One run of the launched graph (mock_graph_support), the robot at rest at start_pose (None: the
    launch's, the scenario's start at the circle's centre) and the reference run_s long: (exit codes after
    SIGINT, mock_board's output, the bag's analysis over window, the processes' output, the estimator's
    recorded diagnostics)."""
    bridge = {**LOADED_MACHINE['hw_bridge'], **({'initial_pose': list(start_pose)} if start_pose else {})}
    codes, board_log, output = run_mock_hardware_graph(
        prefix, standin, tmp_path, run_s, {**LOADED_MACHINE, 'hw_bridge': bridge},
        ['--initial-pose', *map(str, start_pose)] if start_pose else [])
    analysis = analyze_bag(tmp_path / 'bag', window)
    m, e = analysis.metrics, analysis.estimator
    where = 'the circle' if start_pose else "the circle's centre"
    run = analysis.run
    scored = (run.t >= window[0]) & (run.t <= window[1])
    chatter = np.diff(run.torque_left[scored])   # torque step to step (docs/controllers.md §16)
    print(f'\nmock-hardware graph, emulated IMU, {run_s:.0f} s of the friction circle from {where}, window {window} s: '
          f'true max |e_x| {m.max_e_x_m * 1e3:.1f} mm, |e_y| {m.max_e_y_m * 1e3:.1f} mm, RMS {m.rms_e_x_m * 1e3:.1f} / '
          f'{m.rms_e_y_m * 1e3:.1f} mm; estimator position RMS {e.rms_position_m * 1e3:.1f} mm, max '
          f'{e.max_position_m * 1e3:.1f} mm, η̇ RMS {e.rms_lateral_speed_m_s * 1e3:.2f} mm/s; left torque step to step '
          f'RMS {np.sqrt(np.mean(chatter * chatter)):.3f} N m; notes: {analysis.notes}')
    return codes, board_log, analysis, output, estimator_diagnostics(tmp_path / 'bag')


@pytest.fixture(scope='module')
def centre_run(prefix, standin, tmp_path_factory):
    """The robot at the circle's centre, the launch's default start: CAPTURE_RUN_S, scored over CAPTURE_WINDOW."""
    return run_graph(prefix, standin, tmp_path_factory.mktemp('mock_hardware_capture'), None, CAPTURE_RUN_S,
                     CAPTURE_WINDOW)


@pytest.fixture(scope='module')
def graph_run(prefix, standin, tmp_path_factory):
    """The robot on the circle where the reference starts: RUN_S, scored over WINDOW."""
    return run_graph(prefix, standin, tmp_path_factory.mktemp('mock_hardware_graph'), START_POSE, RUN_S, WINDOW)


def test_the_mock_hardware_graph_runs_is_scored_against_truth_and_stops_on_sigint(graph_run):
    """Every process exits 0 on SIGINT; the controller armed and drove the board; the estimator's
    estimates are finite throughout; the bag has mock_board's ground truth and is scored against it."""
    codes, board_log, analysis, output, _ = graph_run
    assert codes == dict.fromkeys(codes, 0), output
    assert ' armed' in board_log, board_log
    assert int(board_log.split('rx_frames ')[1].split()[0]) > RUN_S * 100, board_log   # commanded at its rate
    assert int(board_log.split('ground_truth ')[1].split()[0]) > RUN_S * 100, board_log
    assert analysis.measured_topic == 'ground_truth/odom', analysis.notes
    assert analysis.metrics.peak_torque_run_nm > 0                                    # torque, not just zeros
    estimates = np.array(list(analysis.estimate_rows.values()))
    assert len(estimates) > RUN_S * 50 and np.isfinite(estimates).all()
    assert analysis.estimator is not None and analysis.estimator.samples > (WINDOW[1] - WINDOW[0]) * 50


def test_the_estimators_lateral_speed_does_not_run_away_on_the_mock_hardware_graph(graph_run):
    """Encoders through hw_bridge + the emulated HWT901B through imu_driver: η̇ stays near the board's
    truth (issue 11: it ran away to 0.4-0.56 m/s, RMS 168-736 mm/s; after the fixes 3-11 mm/s)."""
    _, _, analysis, _, _ = graph_run
    assert analysis.estimator.rms_lateral_speed_m_s < 0.05


def assert_tracked(analysis, run_s):
    """The true error and the estimator's error within BOUND_M over the scored window. A miss is excused only
    when the control loop stalled: a gap of over STALL_EVIDENCE_S between control steps means the robot ran
    on an old command (a loaded machine, not the graph under test), and the test is an expected failure with
    that evidence."""
    m, e = analysis.metrics, analysis.estimator
    true_max_m = math.hypot(m.max_e_x_m, m.max_e_y_m)
    if true_max_m < BOUND_M and e.max_position_m < BOUND_M:
        return
    steps = np.asarray(analysis.run.t)
    steps = steps[(steps >= 0.0) & (steps <= run_s)]
    worst_gap_s = float(np.max(np.diff(steps))) if len(steps) > 1 else math.inf
    if worst_gap_s > STALL_EVIDENCE_S:
        pytest.xfail(f'true max {true_max_m:.3f} m, estimator max {e.max_position_m:.3f} m, and the control loop '
                     f'stalled for {worst_gap_s * 1e3:.0f} ms (real time lost on a loaded machine)')
    assert true_max_m < BOUND_M
    assert e.max_position_m < BOUND_M


def test_the_mock_hardware_graph_with_the_emulated_imu_tracks(graph_run):
    """From the circle (no capture): assert_tracked over WINDOW."""
    assert_tracked(graph_run[2], RUN_S)


def test_from_the_circles_centre_afnndsc_captures_and_tracks_on_the_24_v_drive(centre_run):
    """The launch's default start, 5 m inside the circle: AFNNDSC captures within the drive's speed-dependent
    torque (mock_board's back-EMF limit at 24 V) and tracks, scored on mock_board's ground truth over
    CAPTURE_WINDOW (assert_tracked), with torque commanded to the end (no latched tracking-error stop).
    Before the §4.3 wheel-speed bound (docs/controllers.md) the capture asked the outer wheel for more than
    its no-load speed, had no torque left to turn, and the robot was lost (12 of 12 runs, docs/robot.md §6)."""
    codes, _, analysis, output, _ = centre_run
    assert codes == dict.fromkeys(codes, 0), output
    run = analysis.run
    late = run.t >= CAPTURE_RUN_S - 1.0
    assert late.any() and np.abs(np.concatenate([run.torque_left[late], run.torque_right[late]])).max() > 0, \
        'zero torque at the end: the controller stopped'
    assert 'stopped until a new reference' not in output, output
    assert_tracked(analysis, CAPTURE_RUN_S)


@pytest.mark.parametrize('run', ['graph_run', 'centre_run'])
def test_the_healthy_emulated_imu_is_never_refused_for_contradicting_the_wheels(run, request):
    """docs/estimation.md §3.12: the unsynchronised 100 Hz IMU lags the wheel odometry in real time, most
    when the robot leaves the circle's centre at full torque; the check against the wheels' yaw rate at
    every lag up to imu_check_window_s never refuses it (the instantaneous check did, in that transient).
    The estimator's diagnostics, recorded, count 0 samples refused."""
    *_, diagnostics = request.getfixturevalue(run)
    assert diagnostics, 'no state_estimator diagnostics recorded'
    last = diagnostics[-1][3]
    print(f"\n{run}: IMU check: {last['imu_disagreed']} samples refused, {last['imu_outside_band']} single samples "
          f"skipped, {last['imu_stale']} stale (§3.14), peak disagreeing share {last['imu_disagreement_peak']} (0.6 refuses)")
    assert int(last['imu_disagreed']) == 0, last
    assert not any('disagrees' in message for _, _, message, _ in diagnostics)


def test_mock_board_publishes_its_ground_truth_in_its_namespace(tmp_path):
    """At rest at --initial-pose: ground_truth/odom in the namespace, frames odom -> base_link, the pose
    given, stamped on the host clock (after the process started, not after its reception); SIGINT: exit 0
    with the count of published truths. A refused rate: exit 2 with the reason."""
    link = tmp_path / 'board'
    started_ns = time.time_ns()
    process = subprocess.Popen([sys.executable, '-m', 'wmr_sim_stub.mock_board', '--link', str(link), '--ground-truth',
                                '--namespace=robot1', '--initial-pose', '1.5', '-2.0', '0.5'],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with ros_executor() as executor:
            received = []
            listener = Node('listener', context=executor.context)
            listener.create_subscription(Odometry, '/robot1/ground_truth/odom',
                                         lambda m: received.append((m, time.time_ns())), QoSProfile(depth=10))
            executor.add_node(listener)
            assert spin_until(executor, lambda: received or process.poll() is not None, timeout_s=60)
            assert received, process.communicate(timeout=10)[0]
            message, received_ns = received[0]
            assert started_ns < ns_from_stamp(message.header.stamp) <= received_ns
            assert (message.header.frame_id, message.child_frame_id) == ('odom', 'base_link')
            p, q = message.pose.pose.position, message.pose.pose.orientation
            assert (p.x, p.y) == (1.5, -2.0) and 2 * math.atan2(q.z, q.w) == pytest.approx(0.5)
    finally:
        process.send_signal(signal.SIGINT)
        output = process.communicate(timeout=30)[0]
    assert process.returncode == 0, output
    assert int(output.split('ground_truth ')[1].split()[0]) >= 1, output
    refused = subprocess.run([sys.executable, '-m', 'wmr_sim_stub.mock_board', '--link', str(link), '--ground-truth',
                              '--ground-truth-hz', '0'], capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and 'ground truth rate must be a positive number' in refused.stdout
