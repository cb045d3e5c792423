"""Time a plan's way through trajectory_publisher (docs/trajectories.md "Planned paths"): decoding the
nav_msgs/Path from its serialized bytes (plan_from_cdr, as the node takes it), checking and simplifying it, and the whole plan → dense trajectory.

Plans: the corridor's grid path (a grid planner's 290 poses, test/grid_planner.py), the same path
resampled to 1 cm (1400 poses), and the largest accepted plan, MAX_PLAN_POSES poses, as a 500 m grid
staircase (simplified to one segment: a 500 m trajectory) and as random-walk noise (refused as too
jagged after MAX_CORNERS splits). Prints the median of --repeat runs in ms, and the decode time per
pose against the small plan's in the same run (a ratio: shared machines vary 2-3x over minutes).

    .venv/bin/python bench/bench_plan_smoothing.py [--repeat 5]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / 'test')]

from geometry_msgs.msg import PoseStamped  # noqa: E402
from grid_planner import corridor_grid, plan  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from wmr_control.path_smoothing import (MAX_PLAN_POSES, PlanLimits, StartState, check_plan,  # noqa: E402
                                        plan_trajectory, simplify_polyline)
from wmr_control.trajectories import discretise  # noqa: E402
from wmr_control.trajectory_msgs_codec import plan_from_cdr  # noqa: E402


def path_msg(xy: np.ndarray) -> PathMsg:
    msg = PathMsg(header=Header(frame_id='odom'))
    for x, y in xy.tolist():
        pose = PoseStamped(header=Header(frame_id='odom'))
        pose.pose.position.x, pose.pose.position.y, pose.pose.orientation.w = x, y, 1.0
        msg.poses.append(pose)
    return msg


def median_ms(action, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        action()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def simplified(xy: np.ndarray):
    try:
        return simplify_polyline(check_plan(xy), PlanLimits().simplify_tolerance_m)
    except ValueError:
        return None


def to_trajectory(xy: np.ndarray):
    try:
        return discretise(plan_trajectory(xy, StartState(*xy[0], 0.0, 0.0), PlanLimits()), 100.0)
    except ValueError:
        return None   # refused (the noise plan): the time to find out counts


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=5)
    repeat = parser.parse_args().repeat
    grid = plan(corridor_grid(), (0.0, 0.0), (10.0, 6.0))
    fine = np.vstack([np.linspace(a, b, max(int(np.hypot(*(b - a)) / 0.01), 1), endpoint=False)
                      for a, b in zip(grid[:-1], grid[1:])] + [grid[-1:]])
    steps = np.where(np.arange(MAX_PLAN_POSES - 1) % 2 == 0, 0, 1)     # x, y, x, y ... 5 cm steps
    staircase = np.vstack([[0.0, 0.0], np.cumsum(np.column_stack((1 - steps, steps)) * 0.05, axis=0)])
    rng = np.random.default_rng(0)
    noise = np.cumsum(rng.normal(0.0, 0.05, (MAX_PLAN_POSES, 2)), axis=0)
    print(f'{"plan":<28}{"poses":>7}{"decode ms":>11}{"check+simplify ms":>19}{"to trajectory ms":>18}  result')
    per_pose = {}
    for name, xy in [('corridor grid path', grid), ('corridor at 1 cm', fine),
                     ('staircase, maximum size', staircase), ('random walk, maximum size', noise)]:
        serialized = serialize_message(path_msg(xy))
        decode = median_ms(lambda: plan_from_cdr(serialized), repeat)
        simplify = median_ms(lambda: simplified(xy), repeat)
        whole = median_ms(lambda: to_trajectory(xy), repeat)
        points = to_trajectory(xy)
        result = 'refused' if points is None else f'{len(points.t)} points, {points.t[-1]:.1f} s'
        per_pose[name] = decode / len(xy)
        print(f'{name:<28}{len(xy):>7}{decode:>11.2f}{simplify:>19.2f}{whole:>18.1f}  {result}')
    small = per_pose['corridor grid path']
    print('decode time per pose vs the grid path: '
          + ', '.join(f'{name} {value / small:.2f}x' for name, value in per_pose.items()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
