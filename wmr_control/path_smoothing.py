"""A planner's path (geometry only) → a time-parameterised trajectory that starts where the robot is
(docs/trajectories.md "Planned paths").

Planners give dense, jagged poses (grid cells, 8-connected steps). This module
1. checks the poses (finite, a bounded count, at least two distinct points, no reversal),
2. simplifies the polyline (Ramer-Douglas-Peucker, tolerance `simplify_tolerance_m`),
3. joins it to the start state (position, heading, speed) with a straight start leg along the start
   heading when moving,
4. rounds every corner with the fillet construction of the waypoint paths (trajectories.WaypointPath),
   one radius per corner: as large as the neighbouring segments allow, at most what keeps the corner
   within `corner_deviation_m` of the polyline, and never below `min_corner_radius_m` (the curvature
   bound),
5. times it with the waypoint paths' speed profile (v_max, a_long, a_lat), from the start speed to rest.

`splice` puts the result after the reference being tracked: the new path starts from the old reference's
state at the splice point (now + lead time), so position, heading and speed are continuous, and it is
stamped with the splice time, at which the controller takes it (docs/interfaces.md "Continuation").
Pure: numpy and trajectories only, no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from wmr_common.parameters import FLOAT, Param, check_fields, require_number
from wmr_control.geometry import wrap_angle
from wmr_control.trajectories import (
    COLLINEAR_TURN_RAD,
    MAX_COORDINATE_M,
    MIN_LEG_M,
    DensePoints,
    TrajectorySample,
    Trajectory,
    WaypointPath,
    discretise,
)

MAX_PLAN_POSES = 10_000
"""Longest plan accepted: 500 m at a 5 cm grid (decoding it takes about 0.3 s: bench/bench_plan_smoothing.py)."""
MAX_CORNERS = 1_000
"""Most vertices a simplified plan may keep: more is noise, not a route (and bounds the simplification's
time, one vectorised split per vertex)."""
REVERSAL_TURN_RAD = math.radians(150.0)
"""A simplified corner turning more than this is a reversal: the robot only drives forward."""
REST_SPEED_M_S = 0.05
"""Below this start speed the robot may turn on the spot: the path starts along the plan, not along
the robot's heading."""
TURN_THRESHOLD_RAD = 1e-3
"""From rest, a heading this far or more from the path's is turned on the spot first."""
SPLICE_SEARCH_S = 2.0
"""A splice goes to the first point within this time after now + lead time where the old reference runs
straight (ω_d = 0), if there is one, so that ω_d does not step there either."""


class StartState(NamedTuple):
    """Where the trajectory starts: position [m], heading [rad], speed [m/s] (≥ 0) in the world frame."""

    x: float
    y: float
    yaw: float
    speed: float


PLAN_PARAMETERS = tuple(p.prefixed('plan.') for p in (
    Param('simplify_tolerance_m', FLOAT, 0.05, 'a plan is simplified to a polyline this close to its poses', 'm',
          gt=0, le=10.0, dynamic=True),
    Param('corner_deviation_m', FLOAT, 0.2, 'a planned corner is rounded at most this far from its vertex', 'm', gt=0,
          le=10.0, dynamic=True),
    Param('min_corner_radius_m', FLOAT, 0.1, 'the smallest corner radius of a planned path (its curvature bound)',
          'm', gt=0, le=100.0, dynamic=True),
    Param('turn_rate_rad_s', FLOAT, 1.0, 'peak yaw rate of the turn on the spot that starts a plan from rest',
          'rad/s', gt=0, le=10.0, dynamic=True),
    Param('max_yaw_rate_step_rad_s', FLOAT, 0.6, "largest step of the yaw rate where a planned path's curvature "
          'steps', 'rad/s', gt=0, le=10.0, dynamic=True),
))
"""The tolerances of planned paths (the trajectory_publisher's `plan.*` parameters)."""
_LIMIT_PARAMETERS = tuple(p for p in WaypointPath.PARAMETERS
                          if p.name in ('max_speed_m_s', 'max_accel_m_s2', 'max_lateral_accel_m_s2')) + PLAN_PARAMETERS


@dataclass(frozen=True)
class PlanLimits:
    """Limits of a planned trajectory: the waypoint paths' speed limits plus the smoothing tolerances."""

    max_speed_m_s: float = 1.0
    max_accel_m_s2: float = 0.5
    max_lateral_accel_m_s2: float = 0.8
    simplify_tolerance_m: float = 0.05
    corner_deviation_m: float = 0.2
    min_corner_radius_m: float = 0.1
    turn_rate_rad_s: float = 1.0
    max_yaw_rate_step_rad_s: float = 0.6

    def __post_init__(self) -> None:
        check_fields(self, _LIMIT_PARAMETERS, 'plan.')

    @property
    def distance_bound_m(self) -> float:
        """How far the trajectory may be from the plan (after the start leg): simplification + corner."""
        return self.simplify_tolerance_m + self.corner_deviation_m


def check_plan(xy: np.ndarray) -> np.ndarray:
    """The plan's (n, 2) positions without consecutive duplicates; ValueError with the reason."""
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f'plan positions must be an (n, 2) array, got shape {xy.shape}')
    if len(xy) == 0:
        raise ValueError('plan is empty')
    if len(xy) > MAX_PLAN_POSES:
        raise ValueError(f'plan has {len(xy)} poses, more than the maximum {MAX_PLAN_POSES}')
    if not np.all(np.isfinite(xy)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(xy), axis=1))[0])
        raise ValueError(f'plan pose {bad} is not finite: {tuple(xy[bad])}')
    far = np.flatnonzero(np.abs(xy).max(axis=1) > MAX_COORDINATE_M)
    if len(far):
        raise ValueError(f'plan pose {far[0]} {tuple(xy[far[0]])} is more than {MAX_COORDINATE_M:g} m from the origin')
    if len(xy) == 1:
        raise ValueError('plan has one pose: a path needs at least two')
    step = np.hypot(*np.diff(xy, axis=0).T)
    distinct = np.concatenate(([True], step > MIN_LEG_M))
    xy = xy[distinct]
    if len(xy) < 2:
        raise ValueError('plan poses are all the same point: nothing to follow')
    return xy


def simplify_polyline(xy: np.ndarray, tolerance_m: float, max_vertices: int = MAX_CORNERS + 2) -> np.ndarray:
    """Ramer-Douglas-Peucker: the vertices of `xy` such that every dropped point is within tolerance_m of
    the simplified polyline (first and last kept). Iterative, vectorised per split; ValueError once it
    would keep more than max_vertices (a jagged plan, refused in bounded time)."""
    n = len(xy)
    kept = 2
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        a, ab = xy[i], xy[j] - xy[i]
        rel = xy[i + 1:j] - a
        length2 = float(ab @ ab)
        f = np.clip(rel @ ab / length2, 0.0, 1.0) if length2 > 0 else np.zeros(len(rel))
        distance = np.hypot(*(rel - f[:, None] * ab).T)
        k = int(np.argmax(distance))
        if distance[k] > tolerance_m:
            kept += 1
            if kept > max_vertices:
                raise ValueError(f'plan is too jagged: more than {max_vertices - 2} corners stay after simplifying '
                                 f'it to {tolerance_m} m')
            keep[i + 1 + k] = True
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return xy[keep]


def _arc_lengths(xy: np.ndarray) -> np.ndarray:
    return np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))))


def _projection_arc_length(xy: np.ndarray, point: np.ndarray, slack_m: float) -> float:
    """Arc length along the polyline of its point nearest to `point`; of the earliest one within slack_m
    of the nearest distance (a loop ends where it starts: the robot is at its start)."""
    a, ab = xy[:-1], np.diff(xy, axis=0)
    length2 = np.einsum('ij,ij->i', ab, ab)
    f = np.clip(np.einsum('ij,ij->i', point - a, ab) / length2, 0.0, 1.0)
    distance = np.hypot(*(a + f[:, None] * ab - point).T)
    k = int(np.argmax(distance <= distance.min() + slack_m))
    return float(_arc_lengths(xy)[k] + f[k] * math.sqrt(length2[k]))


def _turns(xy: np.ndarray) -> np.ndarray:
    """Turn angle at each interior vertex, wrapped to (−π, π]."""
    heading = np.arctan2(*np.diff(xy, axis=0)[:, ::-1].T)
    return np.array([wrap_angle(float(d)) for d in np.diff(heading)])


def corner_radii(xy: np.ndarray, limits: PlanLimits) -> list[float]:
    """One fillet radius per interior vertex: the largest that fits both neighbouring segments (shared
    in proportion to the corners' tangent lengths), keeps the arc within corner_deviation_m of the
    vertex and is no larger than v_max²/a_lat (beyond which a corner needs no slowing). ValueError when
    a corner reverses or needs a radius below min_corner_radius_m."""
    turns = _turns(xy)
    lengths = np.hypot(*np.diff(xy, axis=0).T)
    half_tan = np.concatenate(([0.0], np.tan(np.abs(turns) / 2), [0.0]))
    no_slowing = limits.max_speed_m_s**2 / limits.max_lateral_accel_m_s2
    radii = []
    for i, turn in enumerate(turns, start=1):
        if abs(turn) < COLLINEAR_TURN_RAD:
            radii.append(no_slowing)   # WaypointPath puts no arc there
            continue
        where = f'plan corner at ({xy[i][0]:.3f}, {xy[i][1]:.3f})'
        if abs(turn) > REVERSAL_TURN_RAD:
            raise ValueError(f'{where} turns {math.degrees(abs(turn)):.0f}°: a reversal the robot cannot '
                             f'follow (at most {math.degrees(REVERSAL_TURN_RAD):.0f}°)')
        fit = min(lengths[i - 1] / (half_tan[i - 1] + half_tan[i]), lengths[i] / (half_tan[i] + half_tan[i + 1]))
        within = limits.corner_deviation_m / (1 / math.cos(turn / 2) - 1)
        radius = min(fit, within, no_slowing)
        if radius < limits.min_corner_radius_m:
            raise ValueError(f'{where} turns {math.degrees(abs(turn)):.0f}° within {min(lengths[i - 1], lengths[i]):.3f} m: '
                             f'it needs a radius of {radius:.3f} m, below min_corner_radius_m = '
                             f'{limits.min_corner_radius_m} m')
        radii.append(float(radius))
    return radii


def _path_through(polyline: np.ndarray, start: StartState, limits: PlanLimits) -> WaypointPath:
    return WaypointPath([tuple(p) for p in polyline.tolist()], corner_radius_m=corner_radii(polyline, limits),
                        max_speed_m_s=limits.max_speed_m_s, max_accel_m_s2=limits.max_accel_m_s2,
                        max_lateral_accel_m_s2=limits.max_lateral_accel_m_s2, start_speed_m_s=start.speed,
                        end_speed_m_s=0.0, max_yaw_rate_step_rad_s=limits.max_yaw_rate_step_rad_s)


def plan_trajectory(plan_xy: np.ndarray, start: StartState, limits: PlanLimits) -> Trajectory:
    """plan_path from `start`; from rest (below REST_SPEED_M_S, taken as 0), preceded by a turn on the
    spot to the path's heading when the robot faces elsewhere (more than TURN_THRESHOLD_RAD off)."""
    if start.speed >= REST_SPEED_M_S:
        return plan_path(plan_xy, start, limits)
    path = plan_path(plan_xy, start._replace(speed=0.0), limits)
    if abs(wrap_angle(path.sample(0.0).yaw - start.yaw)) > TURN_THRESHOLD_RAD:
        return TurnThenPath(start.yaw, path, limits.turn_rate_rad_s)
    return path


def plan_path(plan_xy: np.ndarray, start: StartState, limits: PlanLimits) -> WaypointPath:
    """The smoothed, timed path from `start` along the plan to rest at its last pose.

    The plan is simplified, then the part of it behind the start (up to the start's projection onto it)
    is dropped. Moving (speed ≥ REST_SPEED_M_S), the path first runs straight along the start heading
    for a start leg of length ℓ, long enough to brake to rest (v²/2a, at least min_corner_radius_m;
    doubled up to three times if the corners after it do not fit), then heads for the plan's point 2ℓ
    beyond the start's projection (or the vertex within min_corner_radius_m after it) and follows the
    plan from there. At rest there is no start leg: it heads straight for that point, ℓ =
    min_corner_radius_m (the robot may turn on the spot to face along the plan).
    """
    start = StartState(*(require_number(f'start.{name}', value) for name, value in zip(StartState._fields, start)))
    if start.speed < 0:
        raise ValueError(f'start.speed must be >= 0 (forward only), got {start.speed}')
    simplified = simplify_polyline(check_plan(plan_xy), limits.simplify_tolerance_m)
    reversal = np.flatnonzero(np.abs(_turns(simplified)) > REVERSAL_TURN_RAD) if len(simplified) > 2 else []
    if len(reversal):
        corner = simplified[reversal[0] + 1]
        raise ValueError(f'plan reverses at ({corner[0]:.3f}, {corner[1]:.3f}): a turn of more than '
                         f'{math.degrees(REVERSAL_TURN_RAD):.0f}° the robot cannot follow forwards')
    origin = np.array([start.x, start.y])
    along = _arc_lengths(simplified)
    s_start = _projection_arc_length(simplified, origin, limits.simplify_tolerance_m)
    moving = start.speed >= REST_SPEED_M_S
    leg = max(start.speed**2 / (2 * limits.max_accel_m_s2), limits.min_corner_radius_m)
    heading = np.array([math.cos(start.yaw), math.sin(start.yaw)])
    error = None
    for attempt in range(4 if moving else 1):
        length = leg * 2**attempt
        reach = min(s_start + 2 * length, along[-1])
        k = min(int(np.searchsorted(along, reach, side='right')), len(simplified) - 1)
        if along[k] - reach < limits.min_corner_radius_m:   # next to a vertex: rejoin there
            rejoin, k = simplified[k], k + 1
        else:
            rejoin = simplified[k - 1] + (reach - along[k - 1]) / (along[k] - along[k - 1]) * (simplified[k] - simplified[k - 1])
        head = [origin, origin + length * heading] if moving else [origin]
        polyline = np.vstack(head + [rejoin[None], simplified[k:]])
        polyline = polyline[np.concatenate(([True], np.hypot(*np.diff(polyline, axis=0).T) > MIN_LEG_M))]
        if len(polyline) < 2:
            raise ValueError('the robot is already at the end of the plan')
        try:
            return _path_through(polyline, start, limits)
        except ValueError as problem:
            error = problem
    raise ValueError(f'no path from the robot (x {start.x:.3f} m, y {start.y:.3f} m, heading '
                     f'{start.yaw:.3f} rad, {start.speed:.3f} m/s) onto the plan: {error}')


class TurnThenPath(Trajectory):
    """A turn on the spot from `yaw0` to the path's first heading, then the path.

    The turn is yaw(t) = yaw0 + δ(1 − cos(πt/T))/2 with T = π|δ|/(2 ω_max): the yaw rate rises from 0 to
    ω_max and back, at rest (speed 0, position fixed). It is the one part of a reference whose yaw is not
    the tangent heading (a robot at rest has none): a differential drive turns on the spot, which the
    controller follows through ω_d (docs/trajectories.md "Planned paths").
    """

    def __init__(self, yaw0: float, path: WaypointPath, turn_rate_rad_s: float) -> None:
        self.path = path
        first = path.sample(0.0)
        self._x, self._y, self._yaw0 = first.x, first.y, yaw0
        self._delta = wrap_angle(first.yaw - yaw0)
        self.turn_s = math.pi * abs(self._delta) / (2 * turn_rate_rad_s)
        self.duration_s = self.turn_s + path.duration_s

    def _sample(self, t: float) -> TrajectorySample:
        if t >= self.turn_s:
            sample = self.path.sample(min(t - self.turn_s, self.path.duration_s))
            return sample._replace(t=t)
        phase = math.pi * t / self.turn_s
        yaw = wrap_angle(self._yaw0 + self._delta * (1 - math.cos(phase)) / 2)
        yaw_rate = self._delta * math.pi / (2 * self.turn_s) * math.sin(phase)
        return TrajectorySample(t, self._x, self._y, yaw, 0.0, 0.0, yaw_rate, 0.0, 0.0, 0.0, 0.0)


class Reference(NamedTuple):
    """A published reference: dense points and the absolute time of their t = 0 (header.stamp)."""

    points: DensePoints
    start_s: float


def _take(points: DensePoints, index: slice) -> DensePoints:
    return DensePoints._make(field[index] for field in points)


def active_at(reference: Reference | None, now_s: float) -> bool:
    """Whether `reference` has a known start (stamp ≠ 0) and covers now_s."""
    if reference is None or reference.start_s <= 0:
        return False
    t = now_s - reference.start_s
    return bool(reference.points.t[0] <= t <= reference.points.t[-1])


def plan_time(stamp_s: float, now_s: float, lead_time_s: float) -> float:
    """When a plan counts as made: its header stamp (so the splice point, stamp + lead time, does not
    depend on when the message is delivered: a lockstep run is deterministic), unless the stamp is zero,
    more than half the lead time old or in the future (another clock): then now. Never exactly 0 s, which
    as a reference stamp would mean "start when received" (sim time at step 0)."""
    fresh = 0.0 < stamp_s <= now_s and now_s - stamp_s <= lead_time_s / 2
    return max(stamp_s if fresh else now_s, 1e-9)


class Spliced(NamedTuple):
    """A plan put into the reference timeline: what the controller follows from now on (`followed`: the
    old points from now to the splice point, then the new path; the base of the next splice) and what is
    published (`published`: the new path alone, stamped with the splice time)."""

    followed: Reference
    published: Reference


def splice(current: Reference | None, now_s: float, lead_time_s: float, rate_hz: float,
           build: Callable[[StartState], Trajectory], robot: StartState | None) -> Spliced:
    """The reference for a new plan made at now_s.

    While `current` is active, the splice point is the first old point at or after now + lead_time_s,
    or the first within SPLICE_SEARCH_S after it where the old reference runs straight. `build` starts the
    new path from the old reference's state there, and the published reference is that path stamped with
    the splice time: a controller keeps the old reference up to then and takes the new one at its first
    step at or after the stamp, a function of the stamps only. Otherwise the new path starts from the
    robot's state (`robot`, from odometry) at now_s, and is followed and published alike.
    """
    if active_at(current, now_s):
        old = current.points
        t_now = now_s - current.start_s
        first = max(int(np.searchsorted(old.t, t_now, side='right')) - 1, 0)
        joint = min(int(np.searchsorted(old.t, t_now + lead_time_s, side='left')), len(old.t) - 1)
        horizon = int(np.searchsorted(old.t, old.t[joint] + SPLICE_SEARCH_S, side='right'))
        straight = np.flatnonzero(old.yaw_rate[joint:horizon] == 0.0)
        if len(straight):   # a point where ω_d = 0: the new path, which starts straight, continues ω_d too
            joint += int(straight[0])
        state = StartState(float(old.x[joint]), float(old.y[joint]), float(old.yaw[joint]), float(old.speed[joint]))
        new = discretise(build(state), rate_hz)
        kept = _take(old, slice(first, joint + 1))
        t0 = float(old.t[first])
        joined = DensePoints(np.concatenate((kept.t - t0, new.t[1:] + (old.t[joint] - t0))),
                             *(np.concatenate((a, b[1:])) for a, b in zip(kept[1:], new[1:])))
        return Spliced(Reference(joined, current.start_s + t0), Reference(new, current.start_s + float(old.t[joint])))
    if robot is None:
        raise ValueError('no odometry yet: a planned trajectory starts at the robot\'s pose')
    reference = Reference(discretise(build(robot), rate_hz), now_s)
    return Spliced(reference, reference)
