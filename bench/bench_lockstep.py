"""Lockstep speed: sim_stub with a trivial answering node, and the whole `wmr run` graph.

Default: steps per second of sim_stub answered by a trivial node (the floor of any lockstep graph), in
one process (both nodes on one executor) and two processes (sim_stub as a child process), with the
EventsExecutor (default) and the SingleThreadedExecutor. Usage: python bench/bench_lockstep.py [wall_s]

`--run [sim_s] [--robot]`: `wmr run` in one process (sim_stub + trajectory_publisher + controller + run
monitor, AFNNDSC on the friction circle; with --robot the robot sensors and state_estimator; issue target
>= 8x real time), timed, then profiled once for a per-step breakdown (µs of CPU per control step by kind
of work; the profiler inflates the Python parts, so the shares matter more than the sum). Run it with
another checkout's venv for the figures before a change:
    /other/checkout/.venv/bin/python bench/bench_lockstep.py --run 20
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


CATEGORIES = (   # (kind of work, test on the profiled function's file and name), first match wins
    ('physics (plant)', lambda f, n: 'wmr_sim_stub/plant.py' in f or 'wmr_control/model.py' in f),
    ('control law + supervisor', lambda f, n: any(f'wmr_control/{m}.py' in f for m in (
        'tracking', 'los', 'dsc', 'fuzzy', 'rbf', 'slip_observer', 'supervisor', 'trajectories', 'geometry')) or 'numpy' in f),
    ('publish (serialise + send)', lambda f, n: 'publish' in n and ('rclpy' in f or '~' in f)),
    ('message objects (build, fill, deserialise)', lambda f, n: '/msg/_' in f),
    ('executor + take (rclpy)', lambda f, n: 'rclpy' in f or n.startswith('<built-in method rclpy') or '~' in f),
    ('node code (wmr nodes, monitor)', lambda f, n: '/wmr_' in f),
)


def breakdown(stats, steps: int) -> list[tuple[str, float]]:
    totals = {name: 0.0 for name, _ in CATEGORIES}
    totals['other'] = 0.0
    for (filename, _, function), (_, _, tottime, _, _) in stats.stats.items():
        name = next((c for c, test in CATEGORIES if test(filename, function)), 'other')
        totals[name] += tottime
    return [(name, 1e6 * t / steps) for name, t in totals.items()]


def graph_run(sim_s: float, sensors: str = 'ideal') -> None:
    import cProfile  # noqa: PLC0415
    import pstats  # noqa: PLC0415

    from wmr_bringup.runner import RunOptions, run_tracking  # noqa: PLC0415

    options = RunOptions(controller='afnndsc', duration_s=sim_s, sensors=sensors)
    factors, steady, cpu_per_step = [], [], []
    for _ in range(2):
        reports = []   # (wall, CPU, sim time) at each progress report: the steady state, start-up left out
        cpu = time.process_time()
        result = run_tracking(options, progress_period_s=1.0, progress=lambda line: reports.append(
            (time.monotonic(), time.process_time(), float(line.split('t =')[1].split('/')[0]))))
        factors.append(result.duration_s / result.wall_s)
        cpu_per_step.append(1e6 * (time.process_time() - cpu) / len(result.run.t))
        if len(reports) >= 2:
            (wall0, cpu0, t0), (wall1, cpu1, t1) = reports[0], reports[-1]
            steady.append(((t1 - t0) / (wall1 - wall0), 1e6 * (cpu1 - cpu0) / ((t1 - t0) / PERIOD_S)))
    print(f'wmr run, one process, {sensors} sensors, {sim_s:g} s sim, load average {os.getloadavg()[0]:.1f}: '
          + ', '.join(f'{f:.1f}x' for f in factors) + ' real time (wall includes start-up and the 1 s drain); '
          'CPU per step (start-up included) ' + ', '.join(f'{us:.0f}' for us in cpu_per_step) + ' µs')
    print('  steady state (between the first and the last progress report): '
          + ', '.join(f'{factor:.1f}x real time, {us:.0f} µs CPU per step' for factor, us in steady)
          + (f' = {5000 / min(us for _, us in steady):.1f}x real time on a core of its own' if steady else ''))
    profile = cProfile.Profile()
    profile.enable()
    result = run_tracking(options, progress=lambda line: None)
    profile.disable()
    steps = len(result.run.t)
    rows = breakdown(pstats.Stats(profile), steps)
    print(f'profiled run ({result.duration_s / result.wall_s:.1f}x under the profiler), CPU µs per control step:')
    for name, us in rows:
        print(f'  {name:<45} {us:8.0f}')
    print(f'  {"total":<45} {sum(us for _, us in rows):8.0f}')


def main() -> None:
    if '--run' in sys.argv:
        rest = [a for a in sys.argv[sys.argv.index('--run') + 1:] if a != '--robot']
        graph_run(float(rest[0]) if rest else 20.0, 'robot' if '--robot' in sys.argv else 'ideal')
        return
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
