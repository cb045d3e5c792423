"""The experiments of docs/controllers.md §10 as data: start poses, disturbance seeds, steady windows (pure).

Shared by the ROS-graph runs (`wmr run`, wmr_bringup.runner) and the offline sweeps (`wmr sweep`,
wmr_bringup.sweep), so both set a run up the same way.
"""
from __future__ import annotations

from wmr_control.tracking import MAX_CONTROL_RATE_HZ
from wmr_control.trajectories import Trajectory, make_trajectory, takes_duration

MAX_DURATION_S = 2000.0
"""The longest run: trajectory_publisher's longest reference (MAX_POINTS at MIN_RATE_HZ; test/unit/test_sweep.py
checks they agree). A longer one overflowed the run's end stamp (a traceback)."""


def check_rate_and_duration(rate_hz, duration_s) -> None:
    """ValueError unless the control rate is in (0, MAX_CONTROL_RATE_HZ] and the duration (None: the
    trajectory's own) in (0, MAX_DURATION_S]: `wmr run`, `compare` and `sweep` alike."""
    if not (isinstance(rate_hz, (int, float)) and 0 < rate_hz <= MAX_CONTROL_RATE_HZ):   # (NaN: refused)
        raise ValueError(f'rate must be > 0 Hz and <= {MAX_CONTROL_RATE_HZ:g} Hz, got {rate_hz!r}')
    if duration_s is not None and not (isinstance(duration_s, (int, float)) and 0 < duration_s <= MAX_DURATION_S):
        raise ValueError(f'duration must be > 0 s and <= {MAX_DURATION_S:g} s, got {duration_s!r}')

# The paper's starts (docs/controllers.md §10); other references start on their first point.
START_POSES = {'circle': (0.0, 0.0, 0.0), 'line': (0.0, 0.0, 0.0), 'lemniscate': (0.0, -0.5, 0.0)}
# Disturbance seeds of docs/controllers.md §10 per trajectory.
NOISE_SEEDS = {'circle': 11, 'line': 22, 'lemniscate': 33}


def reference(trajectory: str, duration_s: float | None = None) -> Trajectory:
    """The named trajectory (or waypoint file); duration_s sets an analytic shape's length (a waypoint
    path's speed profile fixes its own)."""
    params = {'duration_s': duration_s} if duration_s is not None and takes_duration(trajectory) else {}
    return make_trajectory(trajectory, **params)


def start_pose(trajectory: str, duration_s: float | None = None) -> tuple[float, float, float]:
    """Where the robot starts: the paper's start, else the reference's first point."""
    if trajectory in START_POSES:
        return START_POSES[trajectory]
    first = reference(trajectory, duration_s).sample(0.0)
    return (first.x, first.y, first.yaw)


def steady_window(duration_s: float) -> tuple[float, float]:
    """The second half of the run (docs/controllers.md §10: circle 30-60 s, line 15-30 s, lemniscate 20-40 s)."""
    return duration_s / 2, duration_s
