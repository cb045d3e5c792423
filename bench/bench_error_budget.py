"""Error budget of the robot-sensor runs: how much of the true tracking error is the estimator's.

The true tracking error splits exactly into the estimator's and the controller's share:
truth − reference = (estimate − reference) − (estimate − truth). Per case and seed of
bench/bench_estimator.py this prints, at the instant of the largest max(|e_x|, |e_y|) in the steady
window: the tracking error, the estimator's share (truth − estimate) and the control share
(estimate − reference), in the world frame and along the reference's longitudinal / lateral axes, and
the heading split; then the window's RMS and max of the three magnitudes; and where in time the
estimator error |estimate − truth| builds up (at fixed times and its max per stretch: the start until
the robot first comes within 1 cm of the path, then 4-8 s, 8 s to the window, the window).
docs/estimation.md §7.1 gives the figures and what they decide.

    .venv/bin/python bench/bench_error_budget.py [--seeds 3] [--only lemniscate] [--set NAME=VALUE]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_estimator import CASES, COLUMNS, estimator_overrides, simulate_case  # noqa: E402

TIMES_S = (1.0, 2.0, 4.0, 6.0, 10.0, 20.0, 30.0)


def _wrap(angle):
    return np.remainder(angle + np.pi, 2 * np.pi) - np.pi


def budget(run, trace: np.ndarray, window: tuple[float, float]) -> dict:
    """The split of the tracking error of one run (lengths in m, angles in rad)."""
    c = COLUMNS
    t = run.t
    truth = np.stack([run.x, run.y])
    estimate = np.stack([trace[:, c['est_x']], trace[:, c['est_y']]])
    reference = np.stack([run.x_d, run.y_d])
    tracking, estimator, control = truth - reference, truth - estimate, estimate - reference
    inside = (t >= window[0]) & (t <= window[1])
    peak = np.where(inside, np.max(np.abs(tracking), axis=0), -1.0)
    i = int(np.argmax(peak))
    heading = run.yaw_d[i]
    axes = np.array([[np.cos(heading), np.sin(heading)], [-np.sin(heading), np.cos(heading)]])  # longitudinal, lateral
    norms = {name: np.hypot(*e) for name, e in (('tracking', tracking), ('estimator', estimator), ('control', control))}
    reached = np.nonzero(norms['tracking'] < 0.01)[0]
    on_path_s = float(t[reached[0]]) if len(reached) else float('inf')
    stretches = ((0.0, on_path_s), (4.0, 8.0), (8.0, window[0]), window)
    return {
        't': float(t[i]), 'on_path_s': on_path_s,
        'world': {name: e[:, i] for name, e in (('tracking', tracking), ('estimator', estimator), ('control', control))},
        'body': {name: axes @ e[:, i] for name, e in (('tracking', tracking), ('estimator', estimator), ('control', control))},
        'heading': {'tracking': _wrap(run.yaw[i] - run.yaw_d[i]),
                    'estimator': _wrap(run.yaw[i] - trace[i, c['est_yaw']]),
                    'control': _wrap(trace[i, c['est_yaw']] - run.yaw_d[i])},
        'window_rms': {name: float(np.sqrt(np.mean(n[inside] ** 2))) for name, n in norms.items()},
        'window_max': {name: float(n[inside].max()) for name, n in norms.items()},
        'estimator_at': {s: float(norms['estimator'][min(np.searchsorted(t, s), len(t) - 1)]) for s in TIMES_S if s < t[-1]},
        'estimator_max_in': {(a, b): float(norms['estimator'][(t >= a) & (t <= b)].max(initial=0.0)) for a, b in stretches},
    }


def _mm(values) -> str:
    return ', '.join(f'{v * 1e3:6.2f}' for v in values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, default=3, help='seeds per case (11.. on the circle, 33.. on the lemniscate)')
    parser.add_argument('--only', default='lemniscate', help='the cases whose label contains this')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE', help='an estimator.* value (repeatable)')
    args = parser.parse_args()
    overrides = estimator_overrides(args.set)
    for trajectory, scenario, start, fixes in CASES:
        label = f'{trajectory} {scenario} {"10 Hz fixes" if fixes else "no fixes"}'
        if args.only not in label:
            continue
        base = 33 if trajectory == 'lemniscate' else 11
        for seed in range(base, base + args.seeds):
            run, trace, _, window = simulate_case(trajectory, scenario, start, fixes, seed, None, estimator=overrides)
            b = budget(run, trace, window)
            print(f'{label}, seed {seed}: largest error at t = {b["t"]:.2f} s (on the path from {b["on_path_s"]:.2f} s)')
            for name in ('tracking', 'estimator', 'control'):
                print(f'  {name:9} world x, y [{_mm(b["world"][name])}] mm  longitudinal, lateral [{_mm(b["body"][name])}] mm  '
                      f'heading {b["heading"][name] * 1e3:7.2f} mrad  window RMS {b["window_rms"][name] * 1e3:6.2f} mm, '
                      f'max {b["window_max"][name] * 1e3:6.2f} mm')
            print('  |estimate - truth| at ' + ', '.join(f'{s:g} s {e * 1e3:.1f}' for s, e in b['estimator_at'].items())
                  + ' mm; max over ' + ', '.join(f'{a:g}-{e:g} s {m * 1e3:.1f}' for (a, e), m in b['estimator_max_in'].items()) + ' mm',
                  flush=True)


if __name__ == '__main__':
    main()
