"""Where the controller's CPU per control step goes: its callbacks against the executor around them, per thread.

The controller runs as bench_node_cpu.py runs it (trigger timer at 200 Hz, AFNNDSC, debug outputs off,
driven by odom at 200 Hz from this process) with its callbacks and the calls inside them timed on the main
thread's CPU clock (time.thread_time_ns; the wrappers add a few µs each). Printed: the main thread's CPU
per step, each timed call's CPU per call and per step, what is left to the executor (rclpy's C++ side,
rmw, the wake-ups), and the CPU of every thread of the process over the window (DDS's own threads).
docs/robot.md §6, "Per-step CPU".

    .venv/bin/python bench/bench_controller_split.py [--window-s 10]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

TIMED_CALLBACKS = ('_on_timer', '_on_odom', '_publish_diagnostics')


def run_instrumented(args: list[str]) -> None:
    """The controller node with its callbacks and their main calls timed; prints the split at exit."""
    from rclpy import clock, publisher  # noqa: PLC0415

    from wmr_common import cdr_messages  # noqa: PLC0415
    from wmr_control import controller_node, supervisor  # noqa: PLC0415

    spent: dict[str, list[int]] = {}
    origin = []   # the main thread's CPU clock at the first control step: start-up and warm-up left out

    def timed(owner, name: str, label: str) -> None:
        call = getattr(owner, name)

        def wrapper(*a, **k):
            start = time.thread_time_ns()
            if not origin and label == 'callback _on_timer':
                origin.append(start)
                spent.clear()
            try:
                return call(*a, **k)
            finally:
                entry = spent.setdefault(label, [0, 0])
                entry[0] += time.thread_time_ns() - start
                entry[1] += 1
        setattr(owner, name, wrapper)

    for name in TIMED_CALLBACKS:
        timed(controller_node.ControllerNode, name, f'callback {name}')
    timed(supervisor.ControlSupervisor, 'step', '  ControlSupervisor.step')
    timed(publisher.Publisher, 'publish', '  Publisher.publish')
    timed(cdr_messages.JointStateEncoder, 'encode', '  JointStateEncoder.encode')
    timed(controller_node, 'odometry_from_cdr', '  odometry_from_cdr')
    timed(clock.Clock, 'now', '  Clock.now')
    try:
        controller_node.main(args)
    except SystemExit:
        pass
    total = time.thread_time_ns() - origin[0] if origin else 0
    steps = max(spent.get('callback _on_timer', [0, 1])[1], 1)
    print(f'main thread: {total / 1e3 / steps:.0f} µs CPU per step over {steps} steps (from the first one on)')
    in_callbacks = sum(ns for label, (ns, _) in spent.items() if label.startswith('callback'))
    for label, (ns, calls) in spent.items():
        print(f'  {label:34s} {calls:6d} calls {ns / 1e3 / calls:7.1f} µs/call {ns / 1e3 / steps:7.1f} µs/step')
    print(f'  {"outside the callbacks (executor)":34s} {"":24s} {(total - in_callbacks) / 1e3 / steps:7.1f} µs/step',
          flush=True)


def thread_cpu_ticks(pid: int) -> dict[str, tuple[str, int]]:
    """{tid: (name, utime + stime ticks)} of every thread of `pid`."""
    threads = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            stat = Path(f'/proc/{pid}/task/{tid}/stat').read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(')') + 2:].split()
        threads[tid] = (stat[stat.index('(') + 1:stat.rindex(')')], int(fields[11]) + int(fields[12]))
    return threads


def main() -> None:
    if sys.argv[1:2] == ['--instrumented']:
        run_instrumented(sys.argv[2:])
        return
    import bench_node_cpu  # noqa: PLC0415

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--window-s', type=float, default=10.0)
    options = parser.parse_args()
    started, snapshots = [], {}
    popen, meter = subprocess.Popen, bench_node_cpu.CpuMeter

    class Meter(meter):   # snapshots of the subject's threads at the window's ends
        def start(self, now):
            snapshots['start'] = thread_cpu_ticks(started[-1].pid)
            return super().start(now)

        def share(self, now):
            snapshots['end'] = thread_cpu_ticks(started[-1].pid)
            return super().share(now)

    def spawn(*a, **k):
        started.append(popen(*a, **k))
        return started[-1]

    bench_node_cpu.subprocess.Popen, bench_node_cpu.CpuMeter = spawn, Meter
    print(f'load average {os.getloadavg()[0]:.1f} at the start')
    command = [sys.executable, __file__, '--instrumented', '--ros-args', '-p', 'trigger:=timer',
               '-p', f'rate_hz:={bench_node_cpu.RATE_HZ}', '-p', 'debug_rate_hz:=0.0']
    share, per_step = bench_node_cpu.measure(command, 'odom', options.window_s)
    print(f'process: {share:.1f} % of a core, {per_step:.0f} µs CPU per step over the window; by thread:')
    tick = os.sysconf('SC_CLK_TCK')
    for tid, (name, ticks) in snapshots['end'].items():
        used = ticks - snapshots['start'].get(tid, (name, 0))[1]
        if used:
            print(f'  {name:16s} {used / tick / options.window_s * 100:5.1f} % of a core')
    print(f'load average {os.getloadavg()[0]:.1f} at the end')


if __name__ == '__main__':
    main()
