"""`wmr demo` timed by phase: wall, CPU, idle core-seconds and what each worker spent its time on.

Runs the demo (six 60 s recorded runs, their bag analyses and plots, two tables; issue 14 target: `make demo`
<= 45 s wall on a quiet 2-core machine) in this process with its pool tasks wrapped to log the wall and CPU
time of each phase (worker start-up imports, run, bag analysis, per-run plots, group plots), then prints the
totals, per worker busy CPU and the per-phase figures, with the load average beside them (docs/simulator.md
"Fifth round"). Usage:
    python bench/bench_demo.py [--output DIR] [--jobs N]
For the figures before a change, the same script on another checkout's code:
    PYTHONPATH=/other/checkout python bench/bench_demo.py
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from wmr_bringup import cli

LOG_ENV = 'WMR_BENCH_DEMO_LOG'
ORIGINAL = {name: getattr(cli, name) for name in ('_run_and_analyze', '_plot_run', '_group_plots') if hasattr(cli, name)}


def _log(phase: str, wall_start: float, cpu_start: float, **details) -> None:
    with open(os.environ[LOG_ENV], 'a', encoding='utf-8') as log:
        log.write(json.dumps({'pid': os.getpid(), 'phase': phase, 'start': wall_start, 'end': time.time(),
                              'cpu_s': time.process_time() - cpu_start, **details}) + '\n')


def _timed(phase: str, function, **details):
    def timed(*args, **kwargs):
        wall, cpu = time.time(), time.process_time()
        try:
            return function(*args, **kwargs)
        finally:
            _log(phase, wall, cpu, **details)
    return timed


def traced_run_and_analyze(options, *rest):
    """cli._run_and_analyze with its run and bag analysis timed (and, the first time in a process, the
    imports of the worker before it: from the interpreter's start, as a spawned worker pays them)."""
    from wmr_bringup import bag_analysis, runner  # noqa: PLC0415

    if not getattr(traced_run_and_analyze, 'started', False):
        traced_run_and_analyze.started = True
        _log('worker start-up', float(os.environ.get('WMR_BENCH_DEMO_T0', time.time())), 0.0)
    kind = f'run, {options.sensors} sensors'
    saved = runner.run_tracking, bag_analysis.analyze_bag
    runner.run_tracking = _timed(kind, saved[0], controller=options.controller)
    bag_analysis.analyze_bag = _timed('bag analysis', saved[1])
    try:
        return ORIGINAL['_run_and_analyze'](options, *rest)
    finally:
        runner.run_tracking, bag_analysis.analyze_bag = saved


def traced_plot_run(analysis, options):
    return _timed('per-run plots', ORIGINAL['_plot_run'])(analysis, options)


def traced_group_plots(analyses, plots):
    return _timed('group plots', ORIGINAL['_group_plots'])(analyses, plots)


cli._run_and_analyze = traced_run_and_analyze
cli._group_plots = traced_group_plots
if '_plot_run' in ORIGINAL:
    cli._plot_run = traced_plot_run
else:   # code before the per-run plots were pool tasks: they are made inside _run_and_analyze
    from wmr_bringup import plots as _plots

    _plots.plot_analysis = _timed('per-run plots', _plots.plot_analysis)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--output', type=Path, default=None, help='demo folder (default: a temporary one)')
    parser.add_argument('--jobs', type=int, default=None)
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    folder = Path(tempfile.mkdtemp(prefix='wmr_bench_demo_'))
    output = args.output or folder / 'demo'
    os.environ[LOG_ENV] = str(folder / 'phases.jsonl')
    os.environ['WMR_BENCH_DEMO_T0'] = repr(time.time())   # a spawned worker's interpreter starts after this
    load_before = os.getloadavg()
    wall, cpu = time.perf_counter(), time.process_time()
    argv = ['demo', '--output', str(output)] + (['--jobs', str(args.jobs)] if args.jobs else [])
    with open(folder / 'demo.txt', 'w', encoding='utf-8') as printed:
        stdout, sys.stdout = sys.stdout, printed
        try:
            code = cli.main(argv)
        finally:
            sys.stdout = stdout
    wall = time.perf_counter() - wall
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    total_cpu = time.process_time() - cpu + children.ru_utime + children.ru_stime
    load_after = os.getloadavg()
    if code:
        sys.exit(f'wmr demo failed ({code}); its output is in {folder / "demo.txt"}')
    phases = [json.loads(line) for line in open(folder / 'phases.jsonl', encoding='utf-8')]
    jobs = len({p['pid'] for p in phases})
    print(f'wmr demo ({cli.__file__}): {wall:.1f} s wall, {total_cpu:.1f} s CPU (parent and workers), '
          f'{jobs} workers: {jobs * wall - total_cpu:.1f} idle core-seconds; '
          f'load average {load_before[0]:.2f} before, {load_after[0]:.2f} after')
    by_phase = defaultdict(list)
    for p in phases:
        by_phase[p['phase']].append(p)
    print(f'{"phase":<22} {"count":>5} {"CPU s each":>16} {"wall s each":>16} {"CPU s total":>11}')
    for phase, entries in by_phase.items():
        cpus, walls = [p['cpu_s'] for p in entries], [p['end'] - p['start'] for p in entries]
        print(f'{phase:<22} {len(entries):>5} {min(cpus):>7.2f} - {max(cpus):<6.2f} {min(walls):>7.2f} - {max(walls):<6.2f} '
              f'{sum(cpus):>11.2f}')
    t0 = min(p['start'] for p in phases)
    for pid in sorted({p['pid'] for p in phases}):
        mine = [p for p in phases if p['pid'] == pid]
        print(f'worker {pid}: busy {sum(p["cpu_s"] for p in mine):.1f} s CPU, last task ends at '
              f'{max(p["end"] for p in mine) - t0:.1f} s: ' + ', '.join(
                  p['phase'].replace(' sensors', '') for p in sorted(mine, key=lambda p: p['start'])))
    print(f'(the demo\'s output and the phase log: {folder})')


if __name__ == '__main__':
    main()
