"""Every executable ends cleanly on any number of SIGINT/SIGTERM (and on SIGHUP), in any timing (docs/robot.md, "Stopping").

A terminal's Ctrl-C sends SIGINT to every process of the foreground group, and `ros2 launch` then
sends each node its own SIGINT (then SIGTERM after sigterm_timeout, SIGKILL after sigkill_timeout).
Each case starts the real executable (`python -m <module>`, what the console script runs) as a
child process, waits until it is up (its node visible in the graph, or mock_board's link made),
sends a pattern of signals and requires exit 0, none of the abort/fatal traces of rclpy's default
handlers, and, for the recorder, a bag that was closed (footer and final metadata.yaml).
"""
from __future__ import annotations

import itertools
import re
import signal
import subprocess
import sys
import time

import pytest
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from support import ros_executor, spin_until

from wmr_bringup.bag_inspection import inspect_bag
from wmr_bringup.graph import ProcessGraph
from wmr_bringup.runner import RunOptions, graph_specs

pytestmark = pytest.mark.integration
INT, TERM, HUP = signal.SIGINT, signal.SIGTERM, signal.SIGHUP
# (delay before the signal [s], signal): at once, and spaced so that a later one lands during the shutdown
PATTERNS = {
    'one SIGINT': [(0.0, INT)],
    'two SIGINT at once': [(0.0, INT), (0.0, INT)],
    'three at once': [(0.0, INT), (0.0, INT), (0.0, TERM)],
    'three spaced': [(0.0, TERM), (0.05, INT), (0.3, INT)],
    'SIGHUP': [(0.0, HUP)],                       # the terminal closed: it killed the process (exit 129)
}
BAD_OUTPUT = re.compile(r'FATAL|Fatal Python error|Aborted|terminate called|Traceback|KeyboardInterrupt|'
                        r'Failed to|context is invalid|error_already_set')
_names = itertools.count()


def unique_namespace(label: str) -> str:
    return f'/sig_{re.sub(r"[^a-z0-9]", "_", label)}_{next(_names)}'


def start(module: str, *arguments: str) -> subprocess.Popen:
    """The executable as a terminal starts it: SIGHUP at its default action even when this test runs
    under nohup (which a node keeps ignoring, docs/robot.md "Stopping"), so that the SIGHUP pattern tests
    the terminal's case wherever the suite runs."""
    inherited = signal.signal(HUP, signal.SIG_DFL)
    try:
        return subprocess.Popen([sys.executable, '-m', module, *arguments], stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
    finally:
        if inherited is not None:   # None: set outside Python, which Python cannot put back
            signal.signal(HUP, inherited)


def send(processes: list[subprocess.Popen], pattern) -> None:
    for delay, signum in pattern:
        time.sleep(delay)
        for process in processes:
            if process.poll() is None:
                process.send_signal(signum)


def finish(process: subprocess.Popen, what: str) -> str:
    try:
        output = process.communicate(timeout=30)[0]
    except subprocess.TimeoutExpired:
        process.kill()
        output = process.communicate(timeout=10)[0]
        pytest.fail(f'{what} still ran 30 s after the signals:\n{output}')
    assert process.returncode == 0, f'{what} exited {process.returncode}:\n{output}'
    assert not BAD_OUTPUT.search(output), f'{what}:\n{output}'
    return output


def wait_until_in_graph(executor, listener: Node, namespace: str, processes) -> None:
    def up() -> bool:
        return any(ns == namespace for _, ns in listener.get_node_names_and_namespaces())
    assert spin_until(executor, lambda: up() or any(p.poll() is not None for p in processes), timeout_s=60), \
        f'nothing came up in {namespace}'
    for process in processes:
        assert process.poll() is None, process.communicate(timeout=10)[0]


NODES = {   # executable -> (module, extra --ros-args parameters given a scratch folder)
    'sim_stub': ('wmr_sim_stub.sim_node', lambda tmp: []),
    'trajectory_publisher': ('wmr_control.trajectory_node', lambda tmp: []),
    'controller': ('wmr_control.controller_node', lambda tmp: []),
    'recorder': ('wmr_bringup.recorder_node', lambda tmp: ['-p', f'output:={tmp / "bag"}']),
    'imu_driver': ('wmr_hw_bridge.imu_node', lambda tmp: ['-p', f'device:={tmp / "no-imu"}']),
    'hw_bridge': ('wmr_hw_bridge.bridge_node', lambda tmp: ['-p', f'device:={tmp / "board"}']),
    'estimator_controller': ('wmr_control.estimator_controller', lambda tmp: []),   # two nodes, one executor
}


@pytest.mark.parametrize('pattern', PATTERNS, ids=list(PATTERNS))
@pytest.mark.parametrize('executable', NODES)
def test_an_executable_ends_cleanly_on_any_signals(tmp_path, executable, pattern):
    """hw_bridge runs against mock_board (its timers and serial link busy), which gets the same signals."""
    module, parameters = NODES[executable]
    namespace = unique_namespace(executable)
    processes, names = [], []
    if executable == 'hw_bridge':
        processes.append(start('wmr_sim_stub.mock_board', '--link', str(tmp_path / 'board')))
        names.append('mock_board')
    processes.append(start(module, '--ros-args', '-r', f'__ns:={namespace}', *parameters(tmp_path)))
    names.append(executable)
    try:
        with ros_executor() as executor:
            listener = Node('signal_check', context=executor.context)
            executor.add_node(listener)
            wait_until_in_graph(executor, listener, namespace, processes)
        send(processes, PATTERNS[pattern])
    finally:
        outputs = [finish(process, name) for process, name in zip(processes, names)]
    if executable == 'recorder':
        assert not inspect_bag(tmp_path / 'bag').truncated, outputs[-1]


@pytest.mark.parametrize('pattern', ['two SIGINT at once', 'three spaced'])
def test_a_running_lockstep_graph_ends_cleanly_and_the_bag_is_closed(tmp_path, pattern):
    """Ctrl-C in a terminal under `ros2 launch wmr sim.launch.py record:=true`: every process gets the
    signals while messages are in flight (the simulator stepping as fast as the controller answers)."""
    namespace = unique_namespace('graph')
    bag = tmp_path / 'bag'
    *specs, simulator = graph_specs(RunOptions(trajectory='line'), 30.0, bag)
    simulator.parameters['wait_for_subscribers'] = ['joint_states']    # the recorder; no run monitor here
    graph = ProcessGraph([*specs, simulator], namespace, log_dir=tmp_path)
    processes = [child for _, child in graph.children]
    try:
        with ros_executor() as executor:
            listener = Node('signal_check', context=executor.context)
            odometry = []
            listener.create_subscription(Odometry, f'{namespace}/odom', odometry.append, qos_profile_sensor_data)
            executor.add_node(listener)
            assert spin_until(executor, lambda: len(odometry) >= 50 or graph.failed(), timeout_s=60), \
                f'the graph did not step: {graph.failed()}'
            assert not graph.failed()
        send(processes, PATTERNS[pattern])
        deadline = time.monotonic() + 30
        for spec, child in graph.children:
            try:
                child.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass   # killed below and reported with its log
    finally:
        graph.stop()   # (only kills what still runs)
    for spec, child in graph.children:
        output = (tmp_path / f'{spec.name}.log').read_text()
        assert child.returncode == 0, f'{spec.name} exited {child.returncode}:\n{output}'
        assert not BAD_OUTPUT.search(output), f'{spec.name}:\n{output}'
    report = inspect_bag(bag)
    assert not report.truncated and report.topic_message_counts.get(f'{namespace}/odom', 0) >= 50


@pytest.mark.parametrize('make_output', [
    lambda tmp: tmp / 'a_file' / 'bag',                                     # under a regular file
    pytest.param(lambda tmp: tmp / 'read_only' / 'bag', marks=pytest.mark.skipif(
        sys.platform != 'linux' or __import__('os').geteuid() == 0, reason='root writes into read-only folders')),
], ids=['under a file', 'read-only folder'])
def test_the_recorder_refuses_an_output_it_cannot_create_with_the_reason(tmp_path, make_output):
    (tmp_path / 'a_file').write_text('')
    (tmp_path / 'read_only').mkdir(mode=0o555)
    output = make_output(tmp_path)
    result = subprocess.run([sys.executable, '-m', 'wmr_bringup.recorder_node', '--ros-args', '-r',
                             f'__ns:={unique_namespace("recorder_refused")}', '-p', f'output:={output}'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr.startswith('error: ') and str(output.parent) in result.stderr, result.stderr
    assert 'Traceback' not in result.stderr
