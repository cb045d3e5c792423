"""wmr_common.node_runtime.run_nodes in a real process: the start-up's objects are frozen out of the
cyclic GC once the nodes are built, so that no later collection traverses them (docs/robot.md §6), and
a teardown that hangs ends the process within the shutdown deadline (docs/robot.md, "Stopping")."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.integration

# A node that, from its first timer callback (the executor spinning), reports what the collector
# tracks and what is frozen, then ends the process (`finished`).
PROBE = '''
import gc, json, sys
from rclpy.node import Node
from wmr_common.node_runtime import run_nodes
import wmr_control.controller_node   # a real node's imports: numpy, message types, the control law


class Probe(Node):
    def __init__(self):
        super().__init__('gc_probe')
        self.finished = False
        self.create_timer(0.01, self._report)

    def _report(self):
        if not self.finished:
            print(json.dumps({'tracked': len(gc.get_objects()), 'frozen': gc.get_freeze_count()}), flush=True)
            self.finished = True


sys.exit(run_nodes(lambda: [Probe()], []))
'''


def test_start_up_objects_are_frozen_before_spinning():
    done = subprocess.run([sys.executable, '-c', PROBE], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    # the imports alone are some 40,000 tracked objects (bench/bench_gc_pause.py); a collection now
    # sees only what was made since the freeze
    assert figures['frozen'] > 20_000
    assert figures['tracked'] < figures['frozen'] / 10


# A node spinning until SIGINT, with a hang put into its teardown: run_nodes' deadline of 1 s must end
# the process with every thread's stack, the hanging frame named.
TEARDOWN_PROBE = '''
import sys, time
from rclpy.node import Node
from wmr_common.node_runtime import run_nodes
{prelude}

class Spinning(Node):
    def __init__(self):
        super().__init__('teardown_probe')
        self.create_timer(0.01, lambda: print('spinning', flush=True))
{method}

sys.exit(run_nodes(lambda: [Spinning()], [], shutdown_deadline_s=1.0))
'''
# the node's own teardown never returns: ours to fix, exit 1
IN_DESTROY_NODE = {'prelude': '', 'method': '''
    def destroy_node(self):
        while True:
            time.sleep(1.0)
'''}
# the middleware's teardown hangs with the GIL held (as Fast DDS 2.14's participant livelock does;
# ctypes.PyDLL keeps the GIL through the C call): the node's work is done, so exit 0
IN_THE_MIDDLEWARE = {'method': '', 'prelude': '''
import ctypes, rclpy
rclpy.try_shutdown = lambda: ctypes.PyDLL(None).sleep(100)
'''}


@pytest.mark.parametrize('hang, exit_code, frame', [(IN_DESTROY_NODE, 1, 'in destroy_node'),
                                                    (IN_THE_MIDDLEWARE, 0, 'in <lambda>')],
                         ids=['in destroy_node', 'in the middleware, the GIL held'])
def test_a_teardown_that_hangs_ends_the_process_with_the_stacks(hang, exit_code, frame):
    process = subprocess.Popen([sys.executable, '-c', TEARDOWN_PROBE.format(**hang)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline().strip() == 'spinning', process.stderr.read()
        process.send_signal(signal.SIGINT)
        stopped_at = time.monotonic()
        returncode = process.wait(timeout=30)
        ended_after_s = time.monotonic() - stopped_at
    finally:
        process.kill()
        stderr = process.communicate(timeout=10)[1]
    assert returncode == exit_code, stderr
    assert ended_after_s >= 1.0   # not before the deadline
    assert 'Timeout (0:00:01)!' in stderr and frame in stderr, stderr
