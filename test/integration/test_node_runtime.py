"""wmr_common.node_runtime.run_nodes in a real process: the start-up's objects are frozen out of the
cyclic GC once the nodes are built, so that no later collection traverses them (docs/robot.md §6)."""
from __future__ import annotations

import json
import subprocess
import sys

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
