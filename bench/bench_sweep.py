"""Sweep throughput (issue target: >= 25x real time per core) beside the bare offline loop, one run.

Six cases (circle, noise_lo / noise_hi × the three controllers, seed 0): as the baseline each run by
calling `simulate_closed_loop` directly in this process, then as `run_sweep` with one worker and with
every core, interleaved over --repeat rounds. Prints sim seconds per CPU second (per
core) and per wall second, and each against the baseline of the same round.

    .venv/bin/python bench/bench_sweep.py [--duration-s 20] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wmr_bringup.offline import simulate_closed_loop  # noqa: E402
from wmr_bringup.sweep import SweepSettings, _run_inputs, expand_cases, run_sweep  # noqa: E402


CASES = expand_cases(['circle'], ['noise_lo', 'noise_hi'], ['dsc', 'afdsc', 'afnndsc'], [0])


def bare(settings: SweepSettings) -> float:
    """Sim seconds per CPU second of the cases run directly, one after the other."""
    sim_s = cpu_s = 0.0
    for case in CASES:
        inputs = _run_inputs(case, settings)
        cpu = time.process_time()
        simulate_closed_loop(**inputs)
        cpu_s += time.process_time() - cpu
        sim_s += inputs['duration_s']
    return sim_s / cpu_s


def sweep(settings: SweepSettings, jobs: int) -> tuple[float, float]:
    """(sim s per worker CPU s, sim s per wall s) of a fresh sweep of the cases."""
    with tempfile.TemporaryDirectory() as folder:
        outcome = run_sweep(CASES, settings, Path(folder), jobs=jobs, progress=None)
    return outcome.sim_s_run / outcome.cpu_s_run, outcome.sim_s_run / outcome.wall_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration-s', type=float, default=20.0)
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args()
    settings = SweepSettings(duration_s=args.duration_s)
    cores = os.cpu_count() or 1
    print(f'{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; {args.duration_s:g} s of sim per case; '
          'x real time per CPU-second (per core) and per wall second')
    print(f'{"round":>5} {"bare loop":>10} {"sweep 1 job":>12} {"ratio":>6} {f"sweep {cores} jobs":>13} {"ratio":>6} '
          f'{"wall x":>7}')
    rows = []
    for k in range(args.repeat):
        base = bare(settings)
        one, _ = sweep(settings, 1)
        many, many_wall = sweep(settings, cores)
        rows.append((base, one, many, many_wall))
        print(f'{k + 1:>5} {base:>10.1f} {one:>12.1f} {one / base:>6.2f} {many:>13.1f} {many / base:>6.2f} {many_wall:>7.1f}')
    median = [statistics.median(column) for column in zip(*rows)]
    print(f'{"median":>6} {median[0]:>9.1f} {median[1]:>12.1f} {median[1] / median[0]:>6.2f} {median[2]:>13.1f} '
          f'{median[2] / median[0]:>6.2f} {median[3]:>7.1f}')


if __name__ == '__main__':
    main()
