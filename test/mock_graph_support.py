"""Run mock_hardware.launch.py's processes for real, in real time, and read what they recorded
(test_mock_hardware_graph.py, test_imu_check_realtime.py).

The commands are the ones the launch file gives (through the stand-in, test/launch_standin); what a
test adds: a parameter file after the launch's own (`added`), mock_board arguments (the start pose, an
IMU fault) and the reference's start (`start_time_s` of trajectory_publisher), set START_DELAY_S ahead
once the estimator publishes, so it has calibrated at standstill (processes take seconds to start on a
loaded machine)."""
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from support import ros_executor, spin_until

from wmr_bringup.bag_inspection import scan_bag

START_DELAY_S = 6.0          # the estimator publishing to the reference's start (the robot at rest): trajectory_publisher
#                              took 3 s to republish the 6001-point circle at load 1-2, and a reference that arrives after its
#                              start makes the capture of a robot at rest part of the score
# This VM's executors stall for 50 ms and more under load (test_mock_hardware_loop.py): staleness limits
# of a few hundred ms keep the loop closed through them; 200 Hz telemetry (the control rate), debug
# outputs at 20 Hz and a recorder of the scored topics only cost the least CPU. Given to every node after the launch's own files (the limits themselves are tested in
# test_hw_bridge, test_controller_node and test_state_estimator).
STALL_TOLERANCE_S = 0.4
LOADED_MACHINE = {
    'hw_bridge': {'command_timeout_s': STALL_TOLERANCE_S, 'telemetry_timeout_s': STALL_TOLERANCE_S,
                  'watchdog_ms': 600, 'telemetry_hz': 200},
    'controller': {'odom_timeout_s': STALL_TOLERANCE_S, 'debug_rate_hz': 20.0},   # fewer messages per step
    'state_estimator': {'silence_timeout_s': STALL_TOLERANCE_S},
    # what the scoring reads (the reference is rebuilt from `trajectory`; imu/data: the IMU's age against the
    # truth, bench/bench_command_latency.py), not every topic at 200 Hz
    'recorder': {'topics': ['trajectory', 'controller/reference', 'cmd_wheel_effort', 'ground_truth/odom',
                            'odometry/filtered', 'imu/data', 'diagnostics']},
}
NODES = ['controller', 'hw_bridge', 'imu_driver', 'recorder', 'state_estimator', 'trajectory_publisher']


def run_mock_hardware_graph(prefix, standin, tmp_path: Path, run_s: float, added: dict, board_args: list[str]):
    """One run of the launched graph, recorded to tmp_path/bag, RUN_S of the reference after its start;
    SIGINT ends every process. Returns (exit codes, mock_board's output, every process's output tail)."""
    context = standin.evaluate(prefix / 'share' / 'wmr' / 'launch' / 'mock_hardware.launch.py', {
        'board_device': str(tmp_path / 'board'), 'imu_device': str(tmp_path / 'imu'), 'record': 'true',
        'record_output': str(tmp_path / 'bag')})
    [board] = [s for s in context.started if not hasattr(s, 'executable')]
    nodes = {s.executable: s for s in context.started if hasattr(s, 'executable')}
    assert sorted(nodes) == NODES
    logs, processes = {}, {}

    def start(name, command):
        logs[name] = (tmp_path / f'{name}.log').open('w+')
        processes[name] = subprocess.Popen(command, stdout=logs[name], stderr=subprocess.STDOUT, text=True)

    def report() -> str:
        for log in logs.values():
            log.flush()
        return '\n'.join(f'--- {name} (exit {p.poll()}):\n{(tmp_path / f"{name}.log").read_text()[-3000:]}'
                         for name, p in processes.items())

    added = {**added, 'trajectory_publisher': {**added.get('trajectory_publisher', {}),
                                               'start_time_s': time.time() + 3600.0}}   # at rest until set below
    allowances = tmp_path / 'added.yaml'
    allowances.write_text(yaml.safe_dump({name: {'ros__parameters': values} for name, values in added.items()}))
    try:
        start('mock_board', board.cmd + board_args)
        for name, node in nodes.items():
            start(name, node.command(tmp_path) + ['--params-file', str(allowances)])
        with ros_executor() as executor:   # only until the controller tracks: the test adds no load after
            estimates, tracking = [], []   # messages of odometry/filtered, of the controller's steps on a reference
            listener = Node('listener', context=executor.context)
            listener.create_subscription(Odometry, 'odometry/filtered', lambda m: estimates.append(1), QoSProfile(depth=1))
            listener.create_subscription(Vector3Stamped, 'controller/tracking_error', lambda m: tracking.append(1),
                                         QoSProfile(depth=1))
            executor.add_node(listener)
            exited = lambda: any(p.poll() is not None for p in processes.values())   # noqa: E731
            assert spin_until(executor, lambda: estimates or exited(), timeout_s=120), report()
            start_ns = time.time_ns() + round(START_DELAY_S * 1e9)
            client = listener.create_client(SetParameters, 'trajectory_publisher/set_parameters')
            assert client.wait_for_service(timeout_sec=30), report()
            future = client.call_async(SetParameters.Request(
                parameters=[Parameter('start_time_s', value=start_ns * 1e-9).to_parameter_msg()]))
            assert spin_until(executor, future.done, timeout_s=30) and future.result().results[0].successful
            spin_until(executor, lambda: tracking or exited(), timeout_s=START_DELAY_S + 30)   # asserted below
        # real time: the reference's time is the host clock's (the stamps' clock) since its start
        while time.time_ns() - start_ns < run_s * 1e9 and not exited():
            time.sleep(0.1)
        assert not exited(), report()
        for process in processes.values():
            process.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 60
        for name, process in processes.items():
            try:
                process.wait(timeout=max(1.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pytest.fail(f'{name} still ran 60 s after SIGINT\n{report()}')
        codes, output = {name: p.returncode for name, p in processes.items()}, report()
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.kill()
                process.wait(timeout=10)
        for log in logs.values():
            log.close()
    return codes, (tmp_path / 'mock_board.log').read_text(), output


def estimator_diagnostics(bag: Path) -> list[tuple[int, int, str, dict]]:
    """state_estimator's statuses on the recorded `diagnostics`: (stamp ns, level, message, values)."""
    decoders, statuses = {}, []
    factory = DecoderFactory()

    def on_channel(channel, schema) -> None:
        if channel.topic.endswith('diagnostics') and schema is not None:
            decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)

    def on_message(channel, message) -> None:
        array: DiagnosticArray = decoders[channel.id](message.data)
        stamp = array.header.stamp.sec * 1_000_000_000 + array.header.stamp.nanosec
        for status in array.status:
            if 'state_estimator' in status.name:
                statuses.append((stamp, int.from_bytes(status.level, 'little') if isinstance(status.level, bytes)
                                 else int(status.level), status.message, {v.key: v.value for v in status.values}))

    scan_bag(bag, on_channel, on_message, wanted=lambda channel: channel.id in decoders)
    return sorted(statuses, key=lambda s: s[0])
