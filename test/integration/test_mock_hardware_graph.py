"""The mock-hardware graph with the emulated IMU tracks (issue 11): mock_hardware.launch.py's processes,
real, in real time, scored against the board's ground truth.

The commands are the ones the launch file gives (through the stand-in, test/launch_standin):
mock_board (--link, --imu-link: the emulated HWT901B, --ground-truth) + hw_bridge + imu_driver +
state_estimator + controller (odom remapped to odometry/filtered, slip_source odom) +
trajectory_publisher + recorder, each a child process on this test's ROS domain. The robot starts at
the centre of the friction circle (the scenario's start) and tracks the circle; the run is recorded,
SIGINT ends every process (exit 0, the bag closed) and `wmr analyze`'s reader scores the bag: the
true error from mock_board's ground_truth/odom, the estimator's error against the same truth.

Real time on a loaded 2-core machine (5 test runs at once): a late executor step lets the robot run
on the previous command for up to the staleness limits, and hw_bridge maps the board clock to the
host's by minimum latency, which a throttled board moves by milliseconds (docs/robot.md, "Timing on
the Nano"): ~1 mm per ms of stamp error at 1 m/s. BOUND_M allows 5 cm of true error in the window,
≈ 1.7× the issue's 30 mm lockstep target without fixes (encoders + IMU only); the figures are printed.
"""
import math
import signal
import subprocess
import time

import numpy as np
import pytest
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from rclpy.qos import QoSProfile
from support import ros_executor, spin_until

from wmr_bringup.bag_analysis import analyze_bag
from wmr_common.ros_time import ns_from_stamp

pytestmark = [pytest.mark.integration, pytest.mark.realtime, pytest.mark.slow]
RUN_S = 30.0                 # of the reference (a full lap of the circle)
WINDOW = (15.0, RUN_S)       # past the start from the centre (≈ 4 s at full torque) and its settling
BOUND_M = 0.05


def test_the_mock_hardware_graph_with_the_emulated_imu_tracks(launch, tmp_path):
    bag = tmp_path / 'bag'
    context = launch('mock_hardware', board_device=str(tmp_path / 'board'), imu_device=str(tmp_path / 'imu'),
                     record='true', record_output=str(bag))
    [board] = [s for s in context.started if not hasattr(s, 'executable')]
    nodes = {s.executable: s for s in context.started if hasattr(s, 'executable')}
    assert sorted(nodes) == ['controller', 'hw_bridge', 'imu_driver', 'recorder', 'state_estimator',
                             'trajectory_publisher']
    logs, processes = {}, {}

    def start(name, command):
        logs[name] = (tmp_path / f'{name}.log').open('w+')
        processes[name] = subprocess.Popen(command, stdout=logs[name], stderr=subprocess.STDOUT, text=True)

    def output(name) -> str:
        logs[name].flush()
        return (tmp_path / f'{name}.log').read_text()

    def report() -> str:
        return '\n'.join(f'--- {name} (exit {p.poll()}):\n{output(name)[-3000:]}' for name, p in processes.items())

    try:
        start('mock_board', board.cmd)
        for name, node in nodes.items():
            start(name, node.command(tmp_path))
        with ros_executor() as executor:
            stamps = []   # of the controller's steps while it tracks
            listener = Node('listener', context=executor.context)
            listener.create_subscription(Vector3Stamped, 'controller/tracking_error',
                                         lambda m: stamps.append(ns_from_stamp(m.header.stamp)), QoSProfile(depth=100))
            executor.add_node(listener)

            def tracked_s() -> float:
                return (stamps[-1] - stamps[0]) * 1e-9 if stamps else 0.0
            exited = lambda: any(p.poll() is not None for p in processes.values())   # noqa: E731
            assert spin_until(executor, lambda: tracked_s() >= RUN_S or exited(), timeout_s=RUN_S * 4 + 60), report()
            assert not exited(), report()
        for process in processes.values():
            process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 60
        for name, process in processes.items():
            try:
                process.wait(timeout=max(1.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pytest.fail(f'{name} still ran 60 s after SIGINT\n{report()}')
        assert {name: p.returncode for name, p in processes.items()} == dict.fromkeys(processes, 0), report()
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.kill()
                process.wait()
        for log in logs.values():
            log.close()

    board_log = (tmp_path / 'mock_board.log').read_text()
    assert ' armed' in board_log, board_log                       # the controller armed the board ...
    rx_frames = int(board_log.split('rx_frames ')[1].split()[0])
    assert rx_frames > RUN_S * 100, board_log                     # ... and commanded it at its rate
    assert int(board_log.split('ground_truth ')[1].split()[0]) > RUN_S * 100, board_log

    analysis = analyze_bag(bag, WINDOW)
    assert analysis.measured_topic == 'ground_truth/odom', analysis.notes
    estimates = np.array(list(analysis.estimate_rows.values()))
    assert len(estimates) > RUN_S * 50 and np.isfinite(estimates).all()   # finite estimates throughout
    m, e = analysis.metrics, analysis.estimator
    print(f'\nmock-hardware graph, emulated IMU, {RUN_S:.0f} s of the friction circle, window {WINDOW} s: '
          f'true max |e_x| {m.max_e_x_m * 1e3:.1f} mm, |e_y| {m.max_e_y_m * 1e3:.1f} mm, RMS {m.rms_e_x_m * 1e3:.1f} / '
          f'{m.rms_e_y_m * 1e3:.1f} mm; estimator position RMS {e.rms_position_m * 1e3:.1f} mm, max '
          f'{e.max_position_m * 1e3:.1f} mm, η̇ RMS {e.rms_lateral_speed_m_s * 1e3:.2f} mm/s; '
          f'{rx_frames} frames to the board; notes: {analysis.notes}')
    assert math.hypot(m.max_e_x_m, m.max_e_y_m) < BOUND_M
    assert e.max_position_m < BOUND_M
