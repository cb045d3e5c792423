"""The estimator step of this tree against another revision's, side by side (docs/estimation.md §3.6).

bench_estimator.py's case (20 s, one seed) is run alternately on this work tree (as it is) and on REV (`git archive`
into a temporary directory, run with this venv), so both see the same load; prints each run's estimator
and controller step medians, then the ratio of the medians (this tree / REV) and the load average.

    .venv/bin/python bench/bench_estimator_ab.py [--against main] [--only "circle friction 10 Hz"] [--runs 3]
"""
from __future__ import annotations

import argparse
import io
import os
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ROW = re.compile(r'(\d+) /\s+\d+\s+(\d+)\s+[\d.]+x')   # "est p50 / p90  ctl  est/ctl" of a bench_estimator row


def step_medians(tree: Path, case: str) -> tuple[float, float]:
    """(estimator, controller) step medians [µs] of one quick run of `case` on the code in `tree`."""
    out = subprocess.run([sys.executable, str(tree / 'bench' / 'bench_estimator.py'), '--quick', '--seeds', '1',
                          '--only', case], capture_output=True, text=True, check=True, cwd=tree).stdout
    match = ROW.search(out)
    if match is None:
        raise SystemExit(f'no result row for {case!r} in the output of {tree}:\n{out}')
    return float(match.group(1)), float(match.group(2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--against', default='main', help='the git revision to compare with (default main)')
    parser.add_argument('--only', default='circle friction 10 Hz', help="bench_estimator.py's case label (or a part of it)")
    parser.add_argument('--runs', type=int, default=3, help='runs per tree, alternated')
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix='wmr-ab-') as other:
        archive = subprocess.run(['git', 'archive', args.against], capture_output=True, cwd=ROOT)
        if archive.returncode:
            print(f'skipped: no revision {args.against!r} to compare with ({archive.stderr.decode().strip()})')
            return
        archive = archive.stdout
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(other, filter='data')
        trees = {'this tree': ROOT, args.against: Path(other)}
        results: dict[str, list[tuple[float, float]]] = {name: [] for name in trees}
        print(f'{args.only!r}, {args.runs} runs per tree, alternated; load average {os.getloadavg()[0]:.2f}')
        for run in range(args.runs):
            for name, tree in trees.items():
                est, ctl = step_medians(tree, args.only)
                results[name].append((est, ctl))
                print(f'{name:>12} run {run + 1}: estimator {est:5.0f} µs, controller {ctl:5.0f} µs', flush=True)
    (est_a, ctl_a), (est_b, ctl_b) = ([statistics.median(r[i] for r in rows) for i in (0, 1)] for rows in results.values())
    print(f'medians: estimator {est_a:.0f} vs {est_b:.0f} µs ({est_a / est_b:.2f}x), '
          f'controller {ctl_a:.0f} vs {ctl_b:.0f} µs ({ctl_a / ctl_b:.2f}x); this tree\'s estimator / {args.against}\'s '
          f'controller {est_a / ctl_b:.2f}x; load average {os.getloadavg()[0]:.2f}')


if __name__ == '__main__':
    main()
