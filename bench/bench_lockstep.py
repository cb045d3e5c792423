"""Lockstep steps per second of sim_stub with a trivial answering node (target: >= 20x real time at 200 Hz).

One process (both nodes on one executor) and two processes (sim_stub as a child process), with the
EventsExecutor (default) and the SingleThreadedExecutor. Usage: python bench/bench_lockstep.py [wall_s]
"""
import os
import subprocess
import sys
import time

import rclpy
from rclpy.context import Context

from wmr_common.node_runtime import make_executor, spin
from wmr_common.ros_time import NS_PER_S, ns_from_stamp
from wmr_sim_stub.open_loop import OpenLoopDriver
from wmr_sim_stub.sim_node import SimStubNode

PERIOD_S = 0.005


def measure(driver, executor, wall_s):
    """Steps per wall second over a window after the first 200 steps."""
    spin(executor, until=lambda: len(driver.odom) >= 200, slice_s=0.05)
    first, start = len(driver.odom), time.monotonic()
    spin(executor, until=lambda: time.monotonic() - start >= wall_s, slice_s=0.05)
    steps = len(driver.odom) - first
    stamps = [ns_from_stamp(m.header.stamp) for m in driver.odom[first:]]
    assert all(b - a == round(PERIOD_S * NS_PER_S) for a, b in zip(stamps, stamps[1:])), 'a step was skipped'
    return steps / (time.monotonic() - start)


def run(processes: int, wall_s: float) -> float:
    context = Context()
    rclpy.init(context=context, args=[])
    executor = make_executor(context)
    driver = OpenLoopDriver(lambda t: (0.3, 0.35), context=context)
    executor.add_node(driver)
    child = sim = None
    if processes == 1:
        sim = SimStubNode(context=context)
        executor.add_node(sim)
    else:
        child = subprocess.Popen([sys.executable, '-m', 'wmr_sim_stub.sim_node'], env=dict(os.environ))
    try:
        return measure(driver, executor, wall_s)
    finally:
        if child:
            child.terminate()
            child.wait(timeout=20)
        for node in (driver, sim):
            if node:
                executor.remove_node(node)
                node.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)


def main() -> None:
    wall_s = float(sys.argv[1]) if len(sys.argv) > 1 else 5.0
    print(f'lockstep sim_stub + answering node, {PERIOD_S * 1e3:g} ms steps (200 Hz), {wall_s:g} s windows')
    print(f'{"executor":<8} {"processes":>9} {"steps/s":>9} {"x real time":>12}')
    for kind in ('events', 'single'):
        os.environ['WMR_EXECUTOR'] = kind
        for processes in (1, 2):
            rate = run(processes, wall_s)
            print(f'{kind:<8} {processes:>9} {rate:>9.0f} {rate * PERIOD_S:>12.1f}')


if __name__ == '__main__':
    main()
