"""The `wmr` command: run, analyze, compare, demo and sweep (README "The wmr command").

Every failure a user can cause (a bad argument, a missing or truncated bag, a bag without the needed
topics, a run that stalls) ends in `wmr: error: <reason>` and a non-zero exit, never a traceback.
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from wmr_control.gains import PRESETS
from wmr_control.tracking import ALGORITHMS
from wmr_control.trajectories import TRAJECTORY_NAMES
from wmr_sim_stub.plant import SCENARIOS

DEMO_ROOT = Path('runs')


def _window(text: str) -> tuple[float, float]:
    try:
        t0, t1 = (float(v) for v in text.split(':'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'window must be T0:T1 in seconds, got {text!r}') from None
    if not t1 > t0 >= 0:
        raise argparse.ArgumentTypeError(f'window needs 0 <= T0 < T1, got {text!r}')
    return t0, t1


def _positive(kind):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f'must be > 0, got {text!r}')
        return value
    return parse


def _trajectory(text: str) -> str:
    if text in TRAJECTORY_NAMES or Path(text).is_file():
        return text
    raise argparse.ArgumentTypeError(f'{text!r} is neither one of {", ".join(TRAJECTORY_NAMES)} nor a waypoint file')


def _choice(choices):
    def parse(text: str) -> str:
        if text not in choices:
            raise argparse.ArgumentTypeError(f'{text!r} is not one of {", ".join(choices)}')
        return text
    return parse


def _names(parse_one):
    """A comma-separated list, each item checked by parse_one."""
    def parse(text: str) -> list:
        items = [parse_one(item.strip()) for item in text.split(',') if item.strip()]
        if not items:
            raise argparse.ArgumentTypeError('expected at least one name')
        return items
    return parse


def _add_run_arguments(parser: argparse.ArgumentParser, single: bool) -> None:
    if single:
        parser.add_argument('--controller', choices=ALGORITHMS, default='afnndsc')
    parser.add_argument('--trajectory', type=_trajectory, default='circle',
                        help=f'{" | ".join(TRAJECTORY_NAMES)} | a waypoint YAML file')
    parser.add_argument('--scenario', choices=list(SCENARIOS), default='friction')
    parser.add_argument('--seed', type=int, default=None, help="disturbance seed (default: docs/controllers.md §10's per trajectory)")
    parser.add_argument('--duration', type=_positive(float), default=None, help='sim seconds (default: the trajectory)')
    parser.add_argument('--rate', type=_positive(float), default=200.0, help='control rate [Hz]')
    parser.add_argument('--gains', choices=list(PRESETS), default='robust')
    parser.add_argument('--processes', action='store_true', help='one process per node instead of one for all')
    parser.add_argument('--sensors', choices=['ideal', 'robot'], default='ideal',
                        help='ideal: the controller gets the true state (the paper); robot: encoders, IMU and fixes '
                             'through state_estimator (docs/estimation.md)')
    parser.add_argument('--no-fixes', action='store_true', help='robot sensors without localization/pose fixes')
    _add_domain_argument(parser)


def _domain_id(text: str) -> int:
    from wmr_common.ros_domain import check_domain_id  # noqa: PLC0415

    try:
        return check_domain_id(int(text))
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error) if text.strip().lstrip('-').isdigit() else
                                         f'expected an integer, got {text!r}') from None


def _add_domain_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--domain-id', type=_domain_id, default=None,
                        help='ROS domain of the run (default: a free one, taken under a lock; ROS_DOMAIN_ID is not used)')


def _add_jobs_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--jobs', type=_positive(int), default=None,
                        help='runs side by side, each in a process of its own (default: one per core)')


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='wmr', description='Trajectory tracking runs, recordings and their analysis.')
    commands = parser.add_subparsers(dest='command', required=True)
    run = commands.add_parser('run', help='one lockstep run through the ROS graph')
    _add_run_arguments(run, single=True)
    run.add_argument('--record', type=Path, default=None, help='bag folder to record the run into')
    analyze = commands.add_parser('analyze', help='metrics (and plots) of a recorded bag')
    analyze.add_argument('bag', type=Path)
    analyze.add_argument('--window', type=_window, default=None, help='T0:T1 steady window [s] (default: second half)')
    analyze.add_argument('--plots', type=Path, default=None, help='folder for PNG plots')
    compare = commands.add_parser('compare', help='DSC, AFDSC and AFNNDSC on the same scenario, side by side')
    _add_run_arguments(compare, single=False)
    compare.add_argument('--output', type=Path, default=None, help='folder for the bags and plots')
    _add_jobs_argument(compare)
    demo = commands.add_parser('demo', help='the paper experiment: compare on the circle with friction variation')
    demo.add_argument('--output', type=Path, default=None, help=f'folder (default: {DEMO_ROOT}/demo-<time>)')
    demo.add_argument('--processes', action='store_true')
    _add_domain_argument(demo)
    _add_jobs_argument(demo)
    sweep = commands.add_parser('sweep', help='Monte Carlo over seeds x controllers x scenarios x trajectories, offline')
    sweep.add_argument('--trajectories', type=_names(_trajectory), default=['circle'],
                       help=f'comma-separated: {" | ".join(TRAJECTORY_NAMES)} | waypoint YAML files (default circle)')
    sweep.add_argument('--scenarios', type=_names(_choice(list(SCENARIOS))), default=['friction', 'noise_lo', 'noise_hi'],
                       help=f'comma-separated: {" | ".join(SCENARIOS)} (default friction,noise_lo,noise_hi)')
    sweep.add_argument('--controllers', type=_names(_choice(ALGORITHMS)), default=list(ALGORITHMS),
                       help=f'comma-separated: {" | ".join(ALGORITHMS)} (default all)')
    sweep.add_argument('--seeds', type=_positive(int), default=20, help='seeds 0 .. N-1 per noisy case (default 20)')
    sweep.add_argument('--duration', type=_positive(float), default=None, help='sim seconds (default: the trajectory)')
    sweep.add_argument('--rate', type=_positive(float), default=200.0, help='control rate [Hz]')
    sweep.add_argument('--gains', choices=['paper', 'robust'], default='robust')
    sweep.add_argument('--jobs', type=_positive(int), default=None, help='worker processes (default: every core)')
    sweep.add_argument('--output', type=Path, default=None,
                       help=f'folder; an existing one resumes its sweep (default: {DEMO_ROOT}/sweep-<time>)')
    return parser


def _options(args, controller: str, record: Path | None):
    from wmr_bringup.runner import RunOptions  # noqa: PLC0415 (rclpy only where a run starts)

    return RunOptions(controller=controller, trajectory=args.trajectory, scenario=args.scenario, seed=args.seed,
                      duration_s=args.duration, rate_hz=args.rate, gains=args.gains, record=record,
                      processes=args.processes, sensors=args.sensors, fixes=not args.no_fixes,
                      domain_id=args.domain_id)


def command_run(args) -> int:
    from wmr_bringup.report import metrics_table
    from wmr_bringup.runner import run_tracking

    options = _options(args, args.controller, args.record)
    print(f'wmr run: {options.controller} on {options.trajectory}, scenario {options.scenario}, '
          f'{options.gains} gains at {options.rate_hz:g} Hz, {"one process per node" if options.processes else "one process"}'
          + ('' if options.sensors == 'ideal' else f', robot sensors{"" if options.fixes else " without fixes"} through state_estimator'))
    result = run_tracking(options)
    print(f'{len(result.run.t)} control steps, {result.duration_s:g} s sim in {result.wall_s:.1f} s wall '
          f'({result.duration_s / result.wall_s:.1f}x real time)')
    print(metrics_table({options.controller: result.metrics}))
    if result.estimator:
        print(result.estimator.summary())
    if result.bag:
        print(f'bag: {result.bag}')
    return 0


def command_analyze(args) -> int:
    from wmr_bringup.bag_analysis import analyze_bag
    from wmr_bringup.report import metrics_table

    analysis = analyze_bag(args.bag, args.window)
    for line in analysis.notes:
        print(line)
    print(metrics_table({analysis.label: analysis.metrics}))
    if analysis.estimator:
        print(analysis.estimator.summary())
    if args.plots:
        from wmr_bringup.plots import plot_analysis

        for path in plot_analysis(analysis, args.plots):
            print(f'plot: {path}')
    return 0


def _run_and_analyze(options, plots: bool = True):
    """One run (in a worker process when runs go side by side): its result, and with a bag the bag's
    analysis and, if `plots`, the run's plots (<bag>-plots; else _plot_run makes them)."""
    from wmr_bringup.runner import run_tracking  # noqa: PLC0415

    result = run_tracking(options, progress=lambda line: None)
    if options.record is None:
        return result, None
    from wmr_bringup.bag_analysis import analyze_bag  # noqa: PLC0415

    analysis = analyze_bag(options.record)
    if plots:
        _plot_run(analysis, options)
    return result, analysis


def _plot_run(analysis, options) -> list[Path]:
    """The per-run figures of a recorded run, in <controller>-plots beside its bag."""
    from wmr_bringup.plots import plot_analysis  # noqa: PLC0415

    return plot_analysis(analysis, Path(options.record).parent / f'{options.controller}-plots')


# CPU per simulated second of a run by sensor model, relative (docs/simulator.md "Speed": a robot-sensor
# run, with its state estimator, takes about twice an ideal one)
RELATIVE_WORK = {'ideal': 1.0, 'robot': 2.0}


def longest_first(runs: list) -> list[int]:
    """The runs' indices, the longest expected CPU first (sensor model × duration), so that the last runs
    to finish are short and no worker idles long at the end; equal ones keep their order."""
    def expected_work(options) -> float:
        return RELATIVE_WORK[options.sensors] * (options.duration_s or options.reference().duration_s)

    return sorted(range(len(runs)), key=lambda i: expected_work(runs[i]), reverse=True)


@dataclass(frozen=True)
class GroupPlots:
    """The figures of a group of runs (a comparison's three), made once all of them are in."""
    runs: range                       # indices into the runs
    folder: Path                      # comparison.png goes here
    estimate_folder: Path | None = None   # and estimate_vs_truth.png of the group's AFNNDSC run here


def _group_plots(analyses: dict, plots: GroupPlots) -> list[Path]:
    """comparison.png of the group's analyses (by controller), and estimate_vs_truth.png when asked."""
    from wmr_bringup.plots import plot_comparison, plot_estimate  # noqa: PLC0415

    paths = plot_comparison(analyses, plots.folder)
    if plots.estimate_folder is not None:
        paths.append(plot_estimate(analyses['afnndsc'], plots.estimate_folder))
    return paths


def _analyses(outcomes: list[tuple], indices: range) -> dict:
    return {outcomes[i][0].options.controller: outcomes[i][1] for i in indices}


def run_side_by_side(runs: list, jobs: int | None, plots: list[GroupPlots] = ()) -> tuple[list[tuple], list[list[Path]]]:
    """(result, analysis) of each run, in order, and the paths of each of `plots` (recorded runs only);
    `jobs` runs at a time, each in a process of its own on its own ROS domain (a run takes a free one under
    a lock; with a given --domain-id they go one after the other). A group's figures are made in the pool
    as soon as its runs are in, while the others still run (docs/simulator.md "Speed")."""
    jobs = min(jobs or os.cpu_count() or 1, len(runs))
    if jobs <= 1 or any(options.domain_id is not None for options in runs):
        outcomes = [_run_and_analyze(options) for options in runs]
        return outcomes, [_group_plots(_analyses(outcomes, group.runs), group) for group in plots]
    print(f'{len(runs)} runs, {jobs} at a time')
    outcomes: list = [None] * len(runs)
    # spawned, not forked: each worker starts its own rclpy
    with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context('spawn')) as pool:
        futures = {pool.submit(_run_and_analyze, runs[i], False): i for i in longest_first(runs)}
        plotting, run_plots = [None] * len(plots), []
        for done, future in enumerate(as_completed(futures), start=1):
            outcomes[futures[future]] = (result, analysis) = future.result()
            print(f'  [{done}/{len(runs)}] {result.options.controller}, {result.options.sensors} sensors: '
                  f'{result.duration_s / result.wall_s:.1f}x real time', flush=True)
            # the figures queue behind the runs not yet started: they fill the workers that would idle at the
            # end while the last runs simulate (docs/simulator.md "Fifth round")
            if analysis is not None:
                run_plots.append(pool.submit(_plot_run, analysis, result.options))
            for k, group in enumerate(plots):
                if plotting[k] is None and all(outcomes[i] is not None for i in group.runs):
                    plotting[k] = pool.submit(_group_plots, _analyses(outcomes, group.runs), group)
        for future in run_plots:
            future.result()
        return outcomes, [future.result() for future in plotting]


def _comparison_runs(args, output: Path | None) -> list:
    return [_options(args, controller, output / controller if output else None) for controller in ALGORITHMS]


def _report_comparison(args, outcomes: list[tuple], output: Path | None, plot_paths: list[Path]) -> None:
    """Print a comparison's runs and table (and the bag check, the comparison plot's path)."""
    from wmr_bringup.report import metrics_table  # noqa: PLC0415

    results = {}
    for result, _ in outcomes:
        options, r = result.options, result
        results[options.controller] = r
        print(f'{options.controller}: {options.trajectory}, scenario {options.scenario}, {options.gains} gains, '
              f'{options.rate_hz:g} Hz')
        print(f'  {len(r.run.t)} steps in {r.wall_s:.1f} s wall ({r.duration_s / r.wall_s:.1f}x real time)')
    paper_case = args.trajectory == 'circle' and args.scenario == 'friction'
    print()
    sensors = 'the robot\'s sensors through state_estimator' + ('' if args.no_fixes else ', 10 Hz fixes') \
        if args.sensors == 'robot' else 'ideal sensors (the true state, the paper\'s conditions)'
    print(f'{sensors}; errors against ground truth')
    print(metrics_table({c: r.metrics for c, r in results.items()}, with_paper=paper_case))
    for controller, r in results.items():
        if r.estimator:
            print(f'{controller}: {r.estimator.summary()}')
    if not output:
        return
    agree = all(analysis.metrics == result.metrics for result, analysis in outcomes)
    print(f'metrics from the bags {"equal" if agree else "DIFFER from"} the live metrics above')
    for path in plot_paths:
        print(f'plot: {path}')
    print(f'bags: {", ".join(str(r.bag) for r in results.values())}; per-run plots in {output}/<controller>-plots')


def compare(args, output: Path | None) -> list[tuple]:
    """DSC, AFDSC and AFNNDSC side by side (docs: README "The wmr command"); their (result, analysis)."""
    runs = _comparison_runs(args, output)
    outcomes, plot_paths = run_side_by_side(runs, args.jobs, [GroupPlots(range(len(runs)), output)] if output else [])
    paths = plot_paths[0] if plot_paths else []
    _report_comparison(args, outcomes, output, paths)
    return outcomes


def command_compare(args) -> int:
    compare(args, args.output)
    return 0


def command_demo(args) -> int:
    output = args.output or DEMO_ROOT / time.strftime('demo-%Y%m%d-%H%M%S')
    print(f'wmr demo: the paper\'s Table 4 experiment (circle, friction variation) through the ROS graph; '
          f'bags and plots in {output}')
    ideal = build_parser().parse_args(['compare'])
    robot = build_parser().parse_args(['compare', '--sensors', 'robot'])
    for kind in (ideal, robot):
        kind.processes, kind.domain_id = args.processes, args.domain_id
    # the six runs go side by side (args.jobs at a time), each group's figures as soon as its runs are in; then
    # the two reports
    n = len(ALGORITHMS)
    outcomes, (ideal_plots, robot_plots) = run_side_by_side(
        _comparison_runs(ideal, output / 'ideal') + _comparison_runs(robot, output / 'robot'), args.jobs,
        [GroupPlots(range(n), output / 'ideal'), GroupPlots(range(n, 2 * n), output / 'robot', output)])
    _report_comparison(ideal, outcomes[:n], output / 'ideal', ideal_plots)
    print()
    *comparison, estimate = robot_plots
    _report_comparison(robot, outcomes[n:], output / 'robot', comparison)
    print(f'plot: {estimate}')
    return 0


def command_sweep(args) -> int:
    from wmr_bringup.plots import plot_sweep  # noqa: PLC0415
    from wmr_bringup.sweep import (SUMMARY_FILE, SweepSettings, expand_cases, run_sweep,  # noqa: PLC0415
                                   summarise, summary_table, write_summary_csv)

    output = args.output or DEMO_ROOT / time.strftime('sweep-%Y%m%d-%H%M%S')
    settings = SweepSettings(duration_s=args.duration, rate_hz=args.rate, gains=args.gains)
    cases = expand_cases(args.trajectories, args.scenarios, args.controllers, list(range(args.seeds)))
    print(f'wmr sweep: {len(cases)} cases ({", ".join(args.trajectories)} x {", ".join(args.scenarios)} x '
          f'{", ".join(args.controllers)} x {args.seeds} seeds; a scenario without noise runs once), '
          f'{settings.gains} gains at {settings.rate_hz:g} Hz; results in {output}')
    try:
        outcome = run_sweep(cases, settings, output, args.jobs)
    except KeyboardInterrupt:
        print(f'wmr: interrupted; the finished cases are in {output}; the same command resumes', file=sys.stderr)
        return 130
    if outcome.skipped:
        print(f'{outcome.skipped} cases were already in {output} (resumed)')
    if outcome.ran:
        print(f'{outcome.ran} cases, {outcome.sim_s_run:.0f} s sim in {outcome.wall_s:.1f} s wall on {outcome.jobs} '
              f'processes: {outcome.sim_s_run / outcome.wall_s:.1f}x real time, '
              f'{outcome.sim_s_run / outcome.cpu_s_run:.1f}x per CPU-second of the workers (per core)')
    summary = summarise(outcome.records)
    print(summary_table(summary))
    print(f'summary: {write_summary_csv(summary, output / SUMMARY_FILE)}')
    for path in plot_sweep(outcome.records, output):
        print(f'plot: {path}')
    return 0


COMMANDS = {'run': command_run, 'analyze': command_analyze, 'compare': command_compare, 'demo': command_demo,
            'sweep': command_sweep}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except (ValueError, RuntimeError, OSError) as error:
        print(f'wmr: error: {error}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('wmr: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
