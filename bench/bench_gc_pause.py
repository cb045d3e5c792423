"""How long a full cyclic-GC collection pauses a node, before and after gc.freeze() (docs/robot.md §6).

Each node is built in a process of its own, as its executable builds it (rclpy, its imports, its node);
then a full collection (generation 2, what Python runs now and then when enough objects have survived)
is timed a few times, and again after `gc.freeze()`, which wmr_common.node_runtime.run_nodes calls once
the nodes are built: the start-up's objects go to the permanent generation and no collection traverses
them any more. Printed per node: objects the collector tracks, CPU ms of a full collection (median of
--repeat), after the freeze. Under a CPU quota of 1/k of a core a pause lasts about k times its CPU time.

    .venv/bin/python bench/bench_gc_pause.py [--repeat 5]
"""
from __future__ import annotations

import argparse
import gc
import importlib
import json
import os
import statistics
import subprocess
import sys
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 110))

NODES = {   # name: (module, class)
    'controller': ('wmr_control.controller_node', 'ControllerNode'),
    'state_estimator': ('wmr_control.estimator_node', 'StateEstimatorNode'),
    'hw_bridge': ('wmr_hw_bridge.bridge_node', 'HwBridgeNode'),
    'imu_driver': ('wmr_hw_bridge.imu_node', 'ImuDriverNode'),
}


def full_collection_ms(repeat: int) -> float:
    """Median CPU time of gc.collect() on this thread [ms]."""
    times = []
    for _ in range(repeat):
        start = time.thread_time()
        gc.collect()
        times.append((time.thread_time() - start) * 1e3)
    return statistics.median(times)


def measure(name: str, repeat: int) -> dict:
    """Build the node (in this process) and time full collections before and after gc.freeze()."""
    import rclpy  # noqa: PLC0415
    module, cls = NODES[name]
    rclpy.init(args=[])
    node = getattr(importlib.import_module(module), cls)()
    tracked, before = len(gc.get_objects()), full_collection_ms(repeat)
    gc.freeze()
    result = {'tracked': tracked, 'before_ms': before, 'frozen': gc.get_freeze_count(),
              'after_ms': full_collection_ms(repeat)}
    node.destroy_node()
    rclpy.shutdown()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=5)
    parser.add_argument('--node', choices=tuple(NODES), help=argparse.SUPPRESS)   # the child's part
    args = parser.parse_args()
    if args.node:
        print(json.dumps(measure(args.node, args.repeat)))
        return
    print(f'{"node":<16} {"tracked objects":>16} {"full collection, CPU ms":>24} {"after gc.freeze()":>18}')
    for name in NODES:
        output = subprocess.run([sys.executable, __file__, '--node', name, '--repeat', str(args.repeat)],
                                capture_output=True, text=True, check=True).stdout
        figures = json.loads(output.strip().splitlines()[-1])
        print(f'{name:<16} {figures["tracked"]:>16,} {figures["before_ms"]:>24.2f} {figures["after_ms"]:>18.3f}')
    print(f'load average {os.getloadavg()[0]:.1f}')


if __name__ == '__main__':
    main()
