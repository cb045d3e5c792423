"""Simulated seconds per wall second of the simulator core alone (issue target: >= 200x at 1 kHz substeps).

Usage: python bench/bench_sim_core.py [seconds_of_sim]
"""
import sys
import time

from wmr_control.model import load_robot_params
from wmr_sim_stub.plant import SCENARIOS, Simulator


def speed(scenario: str, sim_seconds: float, control_period_s: float = 0.005, max_substep_s: float = 0.001):
    sim = Simulator(load_robot_params(), SCENARIOS[scenario], control_period_s=control_period_s,
                    max_substep_s=max_substep_s)
    steps = round(sim_seconds / control_period_s)
    start = time.perf_counter()
    for k in range(steps):
        sim.step(0.3 + 0.2 * (k % 400 < 200), 0.4)
    wall = time.perf_counter() - start
    return sim.t / wall, wall / (steps * sim.substeps) * 1e6


def main() -> None:
    sim_seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    print(f'simulator core, {sim_seconds:g} s of sim per case, 5 ms control period, RK4 substeps of 1 ms')
    print(f'{"scenario":<10} {"x real time":>12} {"us/substep":>11}')
    for scenario in SCENARIOS:
        factor, per_substep = speed(scenario, sim_seconds)
        print(f'{scenario:<10} {factor:>12.1f} {per_substep:>11.2f}')


if __name__ == '__main__':
    main()
