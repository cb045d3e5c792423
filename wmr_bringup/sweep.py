"""`wmr sweep`: Monte Carlo over seeds × controllers × scenarios × trajectories on the offline loop (pure).

Each case is one wmr_bringup.offline.simulate_closed_loop run, which the integration tests show equals
the lockstep ROS graph to round-off, so a sweep needs no ROS and runs one case per worker process on
every core. Every result is appended to `<output>/results.jsonl` (one JSON line, flushed) the moment
it is done: an interrupted sweep started again with the same output skips the cases already there.
The summary gives mean / std / worst of each metric over the seeds of every other combination, as a
text table, `summary.csv` and box plots (docs/simulator.md, "Sweeps").

A case is a mapping over DIMENSIONS; a new dimension (e.g. the sensor model) is one more entry there,
one more field of Case and its effect in `_run_inputs` / `is_seeded`.
"""
from __future__ import annotations

import csv
import json
import math
import multiprocessing
import os
import statistics
import sys
import time
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from itertools import product
from pathlib import Path
from typing import Callable, Iterable, Sequence, TextIO

from wmr_bringup.experiment import check_rate_and_duration, reference, start_pose, steady_window
from wmr_bringup.metrics import compute_metrics
from wmr_bringup.offline import simulate_closed_loop
from wmr_control.gains import gain_set
from wmr_control.model import load_robot_params
from wmr_control.tracking import ALGORITHMS, ControllerConfig
from wmr_control.trajectories import discretise
from wmr_sim_stub.plant import scenario_by_name

RESULTS_FILE, SETTINGS_FILE, SUMMARY_FILE = 'results.jsonl', 'sweep.json', 'summary.csv'
# Every metric is "larger is worse", so the worst case is the maximum over the seeds.
SUMMARY_METRICS = ('max_e_x_m', 'max_e_y_m', 'max_e_theta_rad', 'max_e_chi_rad', 'rms_e_x_m', 'rms_e_y_m',
                   'rms_e_theta_rad', 't_1cm_s', 'peak_torque_window_nm', 'torque_tv_nm_per_s', 'flip_fraction')
TABLE_METRICS = ('max_e_x_m', 'max_e_y_m', 'max_e_theta_rad', 't_1cm_s', 'torque_tv_nm_per_s')
HEADINGS = {'max_e_x_m': 'max|e_x| m', 'max_e_y_m': 'max|e_y| m', 'max_e_theta_rad': 'max|e_th| rad',
            'max_e_chi_rad': 'max|e_chi| rad', 'rms_e_x_m': 'rms e_x m', 'rms_e_y_m': 'rms e_y m',
            'rms_e_theta_rad': 'rms e_th rad', 't_1cm_s': 't_1cm s', 'peak_torque_window_nm': 'peak tau window Nm',
            'torque_tv_nm_per_s': 'TV Nm/s', 'flip_fraction': 'flip'}


@dataclass(frozen=True)
class Case:
    """One run of the sweep: a point of the product of the dimensions."""

    trajectory: str
    scenario: str
    controller: str
    seed: int

    @property
    def key(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @property
    def group(self) -> tuple:
        """The case without its seed: the seeds of one group are the Monte Carlo samples."""
        return tuple(getattr(self, f.name) for f in fields(self) if f.name != 'seed')


DIMENSIONS = tuple(f.name for f in fields(Case))
GROUP_DIMENSIONS = tuple(name for name in DIMENSIONS if name != 'seed')


@dataclass(frozen=True)
class SweepSettings:
    """What every case of a sweep shares (a resumed sweep must have the same)."""

    duration_s: float | None = None      # None: each trajectory's own duration
    rate_hz: float = 200.0               # control rate
    gains: str = 'robust'
    reference_rate_hz: float = 100.0     # points per second of the reference (trajectory_publisher's default)

    def __post_init__(self) -> None:
        check_rate_and_duration(self.rate_hz, self.duration_s)
        if not (isinstance(self.reference_rate_hz, (int, float)) and math.isfinite(self.reference_rate_hz)
                and self.reference_rate_hz > 0):
            raise ValueError(f'reference_rate_hz must be a finite number > 0, got {self.reference_rate_hz!r}')
        gain_set(self.gains)


def is_seeded(case: Case) -> bool:
    """Whether the seed changes the run (a disturbance is drawn); otherwise one seed stands for all."""
    return scenario_by_name(case.scenario).torque_noise_std_nm > 0


def expand_cases(trajectories: Sequence[str], scenarios: Sequence[str], controllers: Sequence[str],
                 seeds: Sequence[int]) -> list[Case]:
    """The product of the dimensions, validated; a deterministic combination keeps only its first seed."""
    for name in scenarios:
        scenario_by_name(name)
    for name in controllers:
        if name not in ALGORITHMS:
            raise ValueError(f'unknown controller {name!r}; choose from {", ".join(ALGORITHMS)}')
    for name in trajectories:
        reference(name)
    if not seeds or any(not isinstance(s, int) or s < 0 for s in seeds):
        raise ValueError(f'seeds must be integers >= 0, got {list(seeds)!r}')
    cases = []
    for trajectory, scenario, controller in product(trajectories, scenarios, controllers):
        first = Case(trajectory, scenario, controller, seeds[0])
        cases += [Case(trajectory, scenario, controller, s) for s in seeds] if is_seeded(first) else [first]
    return cases


# --- one case (runs in a worker process) ------------------------------------------------------------

@lru_cache(maxsize=None)
def _robot():
    return load_robot_params()


@lru_cache(maxsize=8)
def _points(trajectory: str, duration_s: float | None, rate_hz: float):
    return discretise(reference(trajectory, duration_s), rate_hz)


def _run_inputs(case: Case, settings: SweepSettings) -> dict:
    """simulate_closed_loop's arguments for a case."""
    points = _points(case.trajectory, settings.duration_s, settings.reference_rate_hz)
    period_s = 1.0 / settings.rate_hz
    return {'robot': _robot(), 'points': points, 'scenario': scenario_by_name(case.scenario), 'seed': case.seed,
            'controller': ControllerConfig(algorithm=case.controller, gains=gain_set(settings.gains),
                                           control_period_s=period_s),
            'duration_s': float(points.t[-1]), 'control_period_s': period_s,
            'initial_pose': start_pose(case.trajectory, settings.duration_s)}


def run_case(case: Case, settings: SweepSettings) -> dict:
    """One closed-loop run and its §11 metrics, as the JSON record of results.jsonl."""
    start, cpu_start = time.perf_counter(), time.process_time()
    inputs = _run_inputs(case, settings)
    run = simulate_closed_loop(**inputs)
    metrics = compute_metrics(run, steady_window(inputs['duration_s']), _robot().torque_limit_nm)
    return {'case': asdict(case), 'seeded': is_seeded(case), 'metrics': metrics.as_dict(),
            'sim_s': inputs['duration_s'], 'wall_s': time.perf_counter() - start,
            'cpu_s': time.process_time() - cpu_start}


def _run_case_star(arguments) -> dict:
    return run_case(*arguments)


# --- the results file --------------------------------------------------------------------------------

def load_results(path: Path) -> list[dict]:
    """The complete records of a results file; a line cut off by a kill is dropped from the file."""
    if not path.exists():
        return []
    text = path.read_text()
    complete = text[:text.rfind('\n') + 1]
    if complete != text:
        path.write_text(complete)   # the next append must start on a fresh line
    return [json.loads(line) for line in complete.splitlines() if line.strip()]


def _check_settings(output: Path, settings: SweepSettings) -> None:
    path = output / SETTINGS_FILE
    wanted = asdict(settings)
    if path.exists():
        found = json.loads(path.read_text())
        if found != wanted:
            raise ValueError(f'{output} holds a sweep with other settings ({found}); '
                             f'give a new output folder or the same settings ({wanted})')
    else:
        path.write_text(json.dumps(wanted, indent=2))


# --- progress ----------------------------------------------------------------------------------------

class Progress:
    """A one-line progress bar on a terminal, a line every 10 % otherwise."""

    def __init__(self, total: int, stream: TextIO = sys.stderr) -> None:
        self.total, self.stream, self.done, self.sim_s = total, stream, 0, 0.0
        self.start = time.monotonic()
        self.tty = stream.isatty()
        self._next_line = 0.0

    def update(self, record: dict) -> None:
        self.done += 1
        self.sim_s += record['sim_s']
        fraction = self.done / self.total if self.total else 1.0
        if not self.tty and fraction < self._next_line and self.done < self.total:
            return
        self._next_line = fraction + 0.1
        wall = time.monotonic() - self.start
        eta = wall / self.done * (self.total - self.done)
        bar = '#' * round(30 * fraction)
        line = (f'[{bar:<30}] {self.done}/{self.total} cases, {self.sim_s:.0f} s sim in {wall:.0f} s wall '
                f'({self.sim_s / max(wall, 1e-9):.1f}x real time), ETA {eta:.0f} s')
        self.stream.write(('\r' + line) if self.tty else line + '\n')
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self.done:
            self.stream.write('\n')
            self.stream.flush()


# --- the sweep ---------------------------------------------------------------------------------------

@dataclass
class SweepOutcome:
    records: list[dict]            # one per requested case (from this run or an earlier one)
    ran: int                       # cases run now
    skipped: int                   # cases found in the results file
    wall_s: float
    jobs: int
    sim_s_run: float               # sim seconds of the cases run now
    cpu_s_run: float               # the workers' CPU time on them (sum over cases)


def run_sweep(cases: Sequence[Case], settings: SweepSettings, output: Path, jobs: int | None = None,
              progress: Callable[[int], Progress] | None = Progress) -> SweepOutcome:
    """Run the cases not yet in output/results.jsonl, in `jobs` processes (default: every core)."""
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    _check_settings(output, settings)
    results_path = output / RESULTS_FILE
    found = {json.dumps(r['case'], sort_keys=True): r for r in load_results(results_path)}
    pending = [c for c in cases if c.key not in found]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(pending) or 1))
    bar = progress(len(pending)) if progress and pending else None
    start = time.monotonic()
    new = []
    with open(results_path, 'a') as results:
        def keep(record: dict) -> None:
            line = json.dumps(record)
            results.write(line + '\n')
            results.flush()
            record = json.loads(line)   # as a resumed sweep reads it back
            new.append(record)
            if bar:
                bar.update(record)
        try:
            if jobs == 1:
                for case in pending:
                    keep(run_case(case, settings))
            elif pending:
                # fork: the workers inherit the imported modules (no rclpy is imported here)
                with multiprocessing.get_context('fork').Pool(jobs) as pool:
                    for record in pool.imap_unordered(_run_case_star, [(c, settings) for c in pending]):
                        keep(record)
        finally:
            if bar:
                bar.close()
    for record in new:
        found[json.dumps(record['case'], sort_keys=True)] = record
    return SweepOutcome([found[c.key] for c in cases], len(new), len(cases) - len(pending),
                        time.monotonic() - start, jobs, sum(r['sim_s'] for r in new), sum(r['cpu_s'] for r in new))


# --- summary -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Spread:
    n: int
    mean: float
    std: float      # sample standard deviation over the seeds (0 for one seed)
    worst: float    # the maximum: every metric is "larger is worse"


def spread(values: Iterable[float]) -> Spread:
    values = list(values)
    finite = [v for v in values if math.isfinite(v)]
    if len(finite) != len(values):   # t_1cm = inf (never settled) makes the mean and the worst inf
        return Spread(len(values), math.inf, math.nan, math.inf)
    std = statistics.stdev(values) if len(values) > 1 else 0.0
    return Spread(len(values), statistics.fmean(values), std, max(values))


def summarise(records: Sequence[dict]) -> dict[tuple, dict[str, Spread]]:
    """{group (trajectory, scenario, controller): {metric: Spread over the seeds}} in the records' order."""
    groups: dict[tuple, list[dict]] = {}
    for record in records:
        case = record['case']
        groups.setdefault(tuple(case[name] for name in GROUP_DIMENSIONS), []).append(record)
    return {group: {metric: spread(r['metrics'][metric] for r in members) for metric in SUMMARY_METRICS}
            for group, members in groups.items()}


def _g(value: float) -> str:
    return 'never' if math.isinf(value) else f'{value:.3g}'


def summary_table(summary: dict[tuple, dict[str, Spread]], metrics: Sequence[str] = TABLE_METRICS) -> str:
    """One row per group: n seeds, and mean ± std (worst) of each metric."""
    header = [*GROUP_DIMENSIONS, 'n'] + [HEADINGS[m] + ' mean ± std (worst)' for m in metrics]
    rows = []
    for group, spreads in summary.items():
        n = next(iter(spreads.values())).n
        rows.append([*map(str, group), f'{n}' if n > 1 else '1 (no noise)']
                    + [f'{_g(s.mean)} ± {_g(s.std) if math.isfinite(s.std) else "-"} ({_g(s.worst)})'
                       for s in (spreads[m] for m in metrics)])
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]
    render = lambda r: '  '.join(c.ljust(w) for c, w in zip(r, widths))  # noqa: E731
    return '\n'.join([render(header), render(['-' * w for w in widths])] + [render(r) for r in rows])


def write_summary_csv(summary: dict[tuple, dict[str, Spread]], path: Path) -> Path:
    with open(path, 'w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow([*GROUP_DIMENSIONS, 'n'] + [f'{m}_{stat}' for m in SUMMARY_METRICS
                                                    for stat in ('mean', 'std', 'worst')])
        for group, spreads in summary.items():
            writer.writerow([*group, next(iter(spreads.values())).n]
                            + [getattr(spreads[m], stat) for m in SUMMARY_METRICS for stat in ('mean', 'std', 'worst')])
    return path
