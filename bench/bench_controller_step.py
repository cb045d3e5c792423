"""Time one controller step (docs/controllers.md §13) inside a closed-loop run on the paper's circle.

For each algorithm (and n = 9 / 25 / 49 kernels for AFNNDSC) the controller tracks the §10 circle
in the pure simulator at 200 Hz with the `robust` gains (friction scenario); every `step()` call is
timed with perf_counter_ns and the first 200 steps (approach transient, warm-up) are dropped.
Prints median, p90, p99 and mean in µs, and the median of the simulator's step (five pure-Python RK4
substeps) timed in the same loop: a yardstick of the machine's speed during that run, since shared
machines vary by 2-3× over minutes. Target (issue 3): AFNNDSC median ≤ 40 µs.

    .venv/bin/python bench/bench_controller_step.py [--duration-s 20] [--repeat 3]
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wmr_control.gains import gain_set  # noqa: E402
from wmr_control.geometry import wrap_angle  # noqa: E402
from wmr_control.model import load_robot_params  # noqa: E402
from wmr_control.rbf import RbfConfig  # noqa: E402
from wmr_control.tracking import ControllerConfig, ReferenceSample, TrackingController  # noqa: E402
from wmr_sim_stub.plant import SCENARIOS, Simulator  # noqa: E402

CONTROL_PERIOD_S = 0.005
WARM_UP_STEPS = 200
CIRCLE_RATE = math.pi / 15


def circle_reference(t: float) -> ReferenceSample:
    """The paper's circle (docs/controllers.md §10): radius 5 m, π/3 m/s."""
    return ReferenceSample(5 * math.cos(CIRCLE_RATE * t), 5 * math.sin(CIRCLE_RATE * t),
                           wrap_angle(CIRCLE_RATE * t + math.pi / 2), math.pi / 3, CIRCLE_RATE)


def step_times_us(algorithm: str, kernel_count: int, duration_s: float) -> tuple[list[float], list[float]]:
    """Per-step wall times of the controller and of the simulator, in µs, warm-up dropped."""
    robot = load_robot_params()
    config = ControllerConfig(algorithm=algorithm, gains=gain_set('robust'), rbf=RbfConfig(kernel_count=kernel_count),
                              control_period_s=CONTROL_PERIOD_S)
    controller = TrackingController(robot, config)
    sim = Simulator(robot, scenario=SCENARIOS['friction'], control_period_s=CONTROL_PERIOD_S)
    clock = time.perf_counter_ns
    times, sim_times = [], []
    for k in range(round(duration_s / CONTROL_PERIOD_S)):
        measured, reference = sim.ground_truth(), circle_reference(k * CONTROL_PERIOD_S)
        start = clock()
        out = controller.step(measured, reference, CONTROL_PERIOD_S)
        between = clock()
        sim.step(out.torque_left_nm, out.torque_right_nm)
        end = clock()
        times.append((between - start) / 1000.0)
        sim_times.append((end - between) / 1000.0)
    return times[WARM_UP_STEPS:], sim_times[WARM_UP_STEPS:]


def percentile(sorted_values: list[float], fraction: float) -> float:
    return sorted_values[min(len(sorted_values) - 1, int(fraction * len(sorted_values)))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration-s', type=float, default=20.0, help='simulated seconds per run')
    parser.add_argument('--repeat', type=int, default=3, help='runs per configuration (figures of each)')
    args = parser.parse_args()
    cases = [('dsc', 25), ('afdsc', 25), ('afnndsc', 9), ('afnndsc', 25), ('afnndsc', 49)]
    print(f'controller step, closed-loop circle/friction at {1 / CONTROL_PERIOD_S:.0f} Hz, robust gains, '
          f'{args.duration_s:g} s per run, first {WARM_UP_STEPS} steps dropped; µs')
    print(f'{"algorithm":10s} {"n":>3s} {"median":>7s} {"p90":>7s} {"p99":>7s} {"mean":>7s} {"sim":>7s}')
    for algorithm, n in cases:
        for _ in range(args.repeat):
            times, sim_times = step_times_us(algorithm, n, args.duration_s)
            times.sort()
            label = str(n) if algorithm == 'afnndsc' else '-'
            print(f'{algorithm:10s} {label:>3s} {statistics.median(times):7.1f} {percentile(times, 0.9):7.1f} '
                  f'{percentile(times, 0.99):7.1f} {statistics.fmean(times):7.1f} {statistics.median(sim_times):7.1f}')


if __name__ == '__main__':
    main()
