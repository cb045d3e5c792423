"""A stand-in for a grid planner (Nav2's NavFn / Smac 2D): 8-connected A* over an occupancy grid, giving
the dense, jagged cell-centre paths those planners give. For tests of wmr_control.path_smoothing."""
from __future__ import annotations

import heapq
import math

import numpy as np

RESOLUTION_M = 0.05


def corridor_grid(resolution_m: float = RESOLUTION_M):
    """The paper's L-shaped corridor (config/waypoints_corridor.yaml): 2 m wide, 10 m along +x, then
    6 m along +y; free cells are those at least 0.3 m from the walls (an inflated costmap)."""
    xs = np.arange(-1.0, 11.0, resolution_m) + resolution_m / 2
    ys = np.arange(-1.0, 7.0, resolution_m) + resolution_m / 2
    x, y = np.meshgrid(xs, ys, indexing='ij')
    free = ((np.abs(y) < 0.7) & (x > -0.7)) | ((np.abs(x - 10.0) < 0.7) & (y > -0.7))
    return xs, ys, free


def room_grid(resolution_m: float = RESOLUTION_M):
    """The 6 m × 4 m room of config/waypoints_room.yaml (x in [−3, 3], y in [−1, 3]) with a 2.6 m × 0.6 m
    table in its middle, walls and table inflated by 0.3 m."""
    xs = np.arange(-3.0, 3.0, resolution_m) + resolution_m / 2
    ys = np.arange(-1.0, 3.0, resolution_m) + resolution_m / 2
    x, y = np.meshgrid(xs, ys, indexing='ij')
    inside = (np.abs(x) < 2.7) & (y > -0.7) & (y < 2.7)
    table = (np.abs(x) < 1.6) & (np.abs(y - 1.0) < 0.6)
    return xs, ys, inside & ~table


def plan(grid, start_xy, goal_xy) -> np.ndarray:
    """Cell centres of the shortest 8-connected path from start to goal, as an (n, 2) array."""
    xs, ys, free = grid
    res = xs[1] - xs[0]

    def cell(p):
        return int(round((p[0] - xs[0]) / res)), int(round((p[1] - ys[0]) / res))

    start, goal = cell(start_xy), cell(goal_xy)
    came, cost = {}, {start: 0.0}
    frontier = [(0.0, 0.0, start, None)]
    while frontier:
        _, g, c, parent = heapq.heappop(frontier)
        if c in came:
            continue
        came[c] = parent
        if c == goal:
            break
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                n = (c[0] + dx, c[1] + dy)
                if (dx, dy) == (0, 0) or not (0 <= n[0] < free.shape[0] and 0 <= n[1] < free.shape[1]) or not free[n]:
                    continue
                ng = g + math.hypot(dx, dy)
                if ng < cost.get(n, math.inf):
                    cost[n] = ng
                    heapq.heappush(frontier, (ng + math.hypot(n[0] - goal[0], n[1] - goal[1]), ng, n, c))
    if goal not in came:
        raise ValueError(f'no path from {start_xy} to {goal_xy}')
    cells = [goal]
    while came[cells[-1]] is not None:
        cells.append(came[cells[-1]])
    return np.array([(xs[i], ys[j]) for i, j in reversed(cells)])
