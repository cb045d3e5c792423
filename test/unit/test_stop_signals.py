"""StopRequest: the first SIGINT/SIGTERM/SIGHUP is recorded, later ones change nothing, nothing is raised."""
import ast
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from wmr_common.stop_signals import NODE_EXECUTABLES, STOP_SIGNALS, StopRequest, started_as_node_executable

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def saved_handlers():
    saved = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
    yield
    for signum, handler in saved.items():
        signal.signal(signum, handler)


def test_the_first_signal_is_recorded_and_more_change_nothing(saved_handlers):
    stop = StopRequest()
    stop.install()
    assert not stop
    os.kill(os.getpid(), signal.SIGTERM)          # delivered before the next bytecode; no exception
    for _ in range(3):
        os.kill(os.getpid(), signal.SIGINT)
    assert stop and stop.signal == signal.SIGTERM


def test_after_the_stop_signals_are_ignored(saved_handlers):
    stop = StopRequest()
    stop.install()
    stop.ignore_from_now_on()
    os.kill(os.getpid(), signal.SIGINT)           # neither KeyboardInterrupt nor the default action
    assert not stop and all(signal.getsignal(s) is signal.SIG_IGN for s in STOP_SIGNALS)


def test_a_hangup_is_a_stop_request_unless_the_process_was_started_under_nohup(saved_handlers):
    signal.signal(signal.SIGHUP, signal.SIG_DFL)  # as a terminal starts it (this test may itself run under nohup)
    stop = StopRequest()
    stop.install()
    os.kill(os.getpid(), signal.SIGHUP)           # the default action ended the process (exit 129)
    assert stop.signal == signal.SIGHUP
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as nohup starts it
    stop = StopRequest()
    stop.install()
    os.kill(os.getpid(), signal.SIGHUP)
    assert not stop and signal.getsignal(signal.SIGHUP) is signal.SIG_IGN


def test_the_node_executables_are_setup_py_s_console_scripts_but_the_cli():
    setup = ast.parse((REPO / 'setup.py').read_text())
    scripts = next(ast.literal_eval(k.value) for node in ast.walk(setup) if isinstance(node, ast.Call)
                   for k in node.keywords if k.arg == 'entry_points')['console_scripts']
    declared = dict(line.replace(' ', '').split('=') for line in scripts)
    assert {name: target.split(':')[0] for name, target in declared.items() if name != 'wmr'} == NODE_EXECUTABLES


def test_a_node_executable_is_told_by_its_command_line():
    python = '/usr/bin/python3'
    assert started_as_node_executable('-m', [python, '-m', 'wmr_control.controller_node', '--ros-args'])
    assert started_as_node_executable('-m', [python, '-u', '-X', 'dev', '-m', 'wmr_sim_stub.mock_board'])
    assert started_as_node_executable('/venv/bin/controller', [python, '/venv/bin/controller', '--ros-args'])
    assert not started_as_node_executable('-m', [python, '-m', 'pytest', 'test/unit'])
    assert not started_as_node_executable('-m', [python, '-m', 'wmr_bringup.cli', 'run'])
    assert not started_as_node_executable('/x/bench.py', [python, '/x/bench.py', '-m', 'wmr_control.controller_node'])
    assert not started_as_node_executable('-c', [python, '-c', 'import wmr_control'])


def test_a_ctrl_c_while_a_console_script_imports_its_node_ends_it_cleanly(tmp_path):
    """What the `controller` console script does (import the module, call main), with SIGINT arriving after
    its package was imported and before the module's own imports (rclpy, numpy; 1-2 s under load): that
    was KeyboardInterrupt with a traceback, exit -2. Now the stop is recorded, the node is built and
    ends at once, exit 0."""
    script = tmp_path / 'controller'
    script.write_text('import os, signal, sys\n'
                      'import wmr_control\n'
                      'os.kill(os.getpid(), signal.SIGINT)\n'
                      'from wmr_control.controller_node import main\n'
                      'sys.exit(main())\n')
    result = subprocess.run([sys.executable, str(script), '--ros-args', '-r', '__ns:=/early_stop'],
                            capture_output=True, text=True, timeout=120, cwd=REPO)
    assert result.returncode == 0, result.stderr
    assert 'Traceback' not in result.stderr and 'KeyboardInterrupt' not in result.stderr, result.stderr
