"""Time-parameterised reference trajectories (docs/controllers.md §10) and their dense sampled form.

A trajectory gives, for 0 ≤ t ≤ duration_s, the reference the kinematic layer needs (docs/controllers.md §4.3:
p_d, θ_d, v_d, ω_d) plus the world-frame velocity and acceleration the trajectory message carries
(docs/trajectories.md). Shapes: the paper's circle, the straight line and the Gerono lemniscate of
§10 (analytic), and waypoint paths (the "room" and "corridor" runs): straight segments joined by
circular-arc fillets, timed by a speed profile that respects max speed, max longitudinal and max
lateral acceleration. Pure: no rclpy.

Conventions: world frame `odom`; yaw is the tangent heading atan2(ẏ, ẋ) wrapped to (−π, π]; speed
= |ṗ| ≥ 0; curvature is signed (positive turning left), yaw_rate = speed · curvature.
"""
from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from bisect import bisect_right
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, Sequence

import numpy as np

from wmr_common.config import config_file, ros_parameters
from wmr_common.parameters import FLOAT, Param, check_fields, require_number
from wmr_control.geometry import wrap_angle

MAX_SPEED_M_S = 5.0
MAX_ACCEL_M_S2 = 10.0
"""Upper bounds of the speed and acceleration limits of a reference (no drive of this size goes faster)."""
MAX_COORDINATE_M = 1e6
"""Waypoint (and plan) positions beyond this are refused (no robot's world is larger; the arithmetic stays exact)."""
MIN_SIZE_M = 1e-3
"""The analytic shapes' sizes lie in [MIN_SIZE_M, MAX_COORDINATE_M]: a radius of 5e-324 m made the speed
underflow to 0 (ZeroDivisionError in the yaw rate), one of 1e155 m overflowed its square, and
trajectory_publisher went down on the change (the run-time fuzz of test_parameter_fuzz.py)."""
PERIOD_RANGE_S = (0.1, 1e6)
"""The analytic shapes' periods lie in this range: a period of 1e300 s made the speed underflow to 0, as
a tiny size did (MIN_SIZE_M)."""
MIN_LINE_SPEED_M_S = 1e-3
"""A line's speed is at least this: the curves never stop (v_d > 0, _AnalyticTrajectory), and at 0 the yaw
rate's division by v_d² raised ZeroDivisionError."""
DURATION = Param('duration_s', FLOAT, 60.0, "the trajectory's length in time", 's', gt=0)


class TrajectorySample(NamedTuple):
    """The reference at time t: pose, world-frame velocity and acceleration, speed and curvature."""

    t: float
    x: float
    y: float
    yaw: float
    vx: float
    vy: float
    yaw_rate: float
    ax: float
    ay: float
    speed: float
    curvature: float


class DensePoints(NamedTuple):
    """A trajectory sampled at increasing times: one float64 array per TrajectorySample field."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    yaw_rate: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    speed: np.ndarray
    curvature: np.ndarray


def _shape(name: str, default: float, description: str, unit: str, **bounds: float) -> Param:
    return Param(name, FLOAT, default, description, unit, dynamic=True, **bounds)


class Trajectory(ABC):
    """Common interface: `sample(t)` for 0 ≤ t ≤ `duration_s` (finite; every run has an end)."""

    duration_s: float
    PARAMETERS: ClassVar[tuple[Param, ...]] = ()
    """The shape's keyword arguments: meaning, unit, range (the trajectory_publisher declares them)."""

    def sample(self, t: float) -> TrajectorySample:
        """The reference at t; t outside [0, duration_s] is an error, not extrapolated."""
        t = require_number('t', t)
        if not 0.0 <= t <= self.duration_s:
            raise ValueError(f't = {t} s is outside the trajectory [0, {self.duration_s}] s')
        return self._sample(t)

    @abstractmethod
    def _sample(self, t: float) -> TrajectorySample:
        """The reference at a t already checked to lie in [0, duration_s]."""


class _AnalyticTrajectory(Trajectory):
    """A curve given by closed-form p, ṗ, p̈; yaw, speed, yaw rate and curvature follow from them.

    θ_d = atan2(ẏ, ẋ), v_d = |ṗ|, ω_d = (ẋÿ − ẏẍ)/v_d², κ = ω_d/v_d (docs/controllers.md §10); the curves
    here never stop (v_d > 0), as the LOS law of §4.4 requires.
    """

    def _sample(self, t: float) -> TrajectorySample:
        x, y, vx, vy, ax, ay = self._derivatives(t)
        speed = math.hypot(vx, vy)
        yaw_rate = (vx * ay - vy * ax) / speed**2
        return TrajectorySample(t, x, y, math.atan2(vy, vx), vx, vy, yaw_rate, ax, ay, speed, yaw_rate / speed)

    @abstractmethod
    def _derivatives(self, t: float) -> tuple[float, float, float, float, float, float]:
        """x, y, ẋ, ẏ, ẍ, ÿ at t."""

    def __post_init__(self) -> None:
        check_fields(self, self.PARAMETERS + (DURATION,))


@dataclass(frozen=True)
class Circle(_AnalyticTrajectory):
    """The paper's circle (§10): p = c + R(cos ωt, sin ωt), ω = 2π/period, counter-clockwise.

    Defaults give x = 5cos(πt/15), y = 5sin(πt/15): θ_d = πt/15 + π/2, v_d = π/3 m/s, ω_d = π/15 rad/s.
    """

    radius_m: float = 5.0
    period_s: float = 30.0
    centre_x_m: float = 0.0
    centre_y_m: float = 0.0
    duration_s: float = 60.0

    PARAMETERS = (_shape('radius_m', 5.0, 'circle radius', 'm', ge=MIN_SIZE_M, le=MAX_COORDINATE_M),
                  _shape('period_s', 30.0, 'time of one lap', 's', ge=PERIOD_RANGE_S[0], le=PERIOD_RANGE_S[1]),
                  _shape('centre_x_m', 0.0, 'centre x', 'm'), _shape('centre_y_m', 0.0, 'centre y', 'm'))

    def _derivatives(self, t: float) -> tuple[float, float, float, float, float, float]:
        w = math.tau / self.period_s
        c, s = math.cos(w * t), math.sin(w * t)
        r = self.radius_m
        return (self.centre_x_m + r * c, self.centre_y_m + r * s, -r * w * s, r * w * c,
                -r * w * w * c, -r * w * w * s)


@dataclass(frozen=True)
class Line(_AnalyticTrajectory):
    """Straight line at constant speed (§10): p = p0 + v t (cos φ, sin φ); default from (0, 1) at
    φ = atan2(5, 3) and 1 m/s (the paper's garbled `x = 5*3t`)."""

    start_x_m: float = 0.0
    start_y_m: float = 1.0
    heading_rad: float = math.atan2(5.0, 3.0)
    speed_m_s: float = 1.0
    duration_s: float = 30.0

    PARAMETERS = (_shape('start_x_m', 0.0, 'start x', 'm'), _shape('start_y_m', 1.0, 'start y', 'm'),
                  _shape('heading_rad', math.atan2(5.0, 3.0), 'direction of travel', 'rad'),
                  _shape('speed_m_s', 1.0, 'constant speed', 'm/s', ge=MIN_LINE_SPEED_M_S, le=MAX_SPEED_M_S))

    def _derivatives(self, t: float) -> tuple[float, float, float, float, float, float]:
        vx = self.speed_m_s * math.cos(self.heading_rad)
        vy = self.speed_m_s * math.sin(self.heading_rad)
        return self.start_x_m + vx * t, self.start_y_m + vy * t, vx, vy, 0.0, 0.0


@dataclass(frozen=True)
class Lemniscate(_AnalyticTrajectory):
    """Gerono lemniscate (§10): x = c_x + A sin(ωt), y = c_y + B sin(2ωt), ω = 2π/period.

    Defaults give x = 4 sin(πt/10), y = 2 sin(πt/5): v_d in 0.83-1.78 m/s, |ω_d| ≤ 1.0 rad/s. ẋ and ẏ
    never vanish together (cos ωt = 0 makes cos 2ωt = −1), so v_d > 0 for any amplitudes.
    """

    amplitude_x_m: float = 4.0
    amplitude_y_m: float = 2.0
    period_s: float = 20.0
    centre_x_m: float = 0.0
    centre_y_m: float = 0.0
    duration_s: float = 40.0

    PARAMETERS = (_shape('amplitude_x_m', 4.0, 'half-width in x', 'm', ge=MIN_SIZE_M, le=MAX_COORDINATE_M),
                  _shape('amplitude_y_m', 2.0, 'half-height in y', 'm', ge=MIN_SIZE_M, le=MAX_COORDINATE_M),
                  _shape('period_s', 20.0, 'time of one figure', 's', ge=PERIOD_RANGE_S[0], le=PERIOD_RANGE_S[1]),
                  _shape('centre_x_m', 0.0, 'centre x', 'm'), _shape('centre_y_m', 0.0, 'centre y', 'm'))

    def _derivatives(self, t: float) -> tuple[float, float, float, float, float, float]:
        w = math.tau / self.period_s
        a, b = self.amplitude_x_m, self.amplitude_y_m
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
        return (self.centre_x_m + a * s1, self.centre_y_m + b * s2, a * w * c1, 2 * b * w * c2,
                -a * w * w * s1, -4 * b * w * w * s2)


class _Segment(NamedTuple):
    """A straight line (curvature 0) or circular arc of the path, from arc length s0."""

    s0: float
    length: float
    x0: float
    y0: float
    heading0: float
    curvature: float
    speed_limit: float

    def pose(self, u: float) -> tuple[float, float, float]:
        """Position and heading at arc length u along this segment."""
        k, h0 = self.curvature, self.heading0
        if k == 0.0:
            return self.x0 + u * math.cos(h0), self.y0 + u * math.sin(h0), h0
        h = h0 + k * u
        return self.x0 + (math.sin(h) - math.sin(h0)) / k, self.y0 - (math.cos(h) - math.cos(h0)) / k, h


class _Phase(NamedTuple):
    """A piece of the speed profile with constant longitudinal acceleration, inside one segment."""

    t0: float
    duration: float
    s0: float
    speed0: float
    accel: float
    segment: int


COLLINEAR_TURN_RAD = 1e-9  # a smaller turn at a waypoint is rounding of collinear points: no fillet
MIN_LEG_M = 1e-6
"""Consecutive waypoints closer than this are one point (a repeated point carries no direction). Shorter
legs broke the timing: 1e-13 m gave no phase at all (IndexError); 1e300 m a cruise at speed 0 (ZeroDivisionError)."""


class WaypointPath(Trajectory):
    """Straight segments through the waypoints, each corner rounded by a circular-arc fillet.

    Geometry: at waypoint i the path turns by δ_i (|δ_i| < π) along an arc of radius r_i =
    corner_radius_m (one number for every corner, or one per interior waypoint, as the plan smoother of
    path_smoothing.py gives), tangent to both segments at distance r·tan(|δ_i|/2) from the waypoint, so it passes the waypoint at
    r(1/cos(δ_i/2) − 1) (0.41 r at 90°) with continuous heading; curvature steps between 0 and ±1/r
    (no clothoids), so ω_d = v κ steps at the fillet ends. The path starts at the first and ends at
    the last waypoint.

    Timing: the fastest speed profile v(s) with v ≤ max_speed_m_s, v² |κ| ≤ max_lateral_accel_m_s2,
    |dv/dt| ≤ max_accel_m_s2, v(0) = start_speed_m_s, v(end) = end_speed_m_s, and, where the curvature
    steps (the fillet ends), v |Δκ| ≤ max_yaw_rate_step_rad_s (off by default; the planned paths use it). The limit is constant
    on each segment, so the exact solution of the usual forward/backward pass is v² piecewise linear
    in s (slopes ±2a or 0): each phase has constant acceleration and is timed in closed form.
    With the default zero end speeds v_d → 0 at both ends (see docs/trajectories.md for what that
    means for the LOS law).
    """

    PARAMETERS = (
        _shape('corner_radius_m', 0.5, 'radius of the arc fillet at each waypoint', 'm', gt=0),
        _shape('max_speed_m_s', 1.0, 'speed limit', 'm/s', gt=0, le=MAX_SPEED_M_S),
        _shape('max_accel_m_s2', 0.5, 'longitudinal acceleration limit', 'm/s²', gt=0, le=MAX_ACCEL_M_S2),
        _shape('max_lateral_accel_m_s2', 0.8, 'limit of v² · curvature', 'm/s²', gt=0, le=MAX_ACCEL_M_S2),
        _shape('start_speed_m_s', 0.0, 'speed at the first waypoint', 'm/s', ge=0, le=MAX_SPEED_M_S),
        _shape('end_speed_m_s', 0.0, 'speed at the last waypoint', 'm/s', ge=0, le=MAX_SPEED_M_S))

    def __init__(self, waypoints: Sequence[Sequence[float]], corner_radius_m: float | Sequence[float] = 0.5,
                 max_speed_m_s: float = 1.0, max_accel_m_s2: float = 0.5,
                 max_lateral_accel_m_s2: float = 0.8, start_speed_m_s: float = 0.0,
                 end_speed_m_s: float = 0.0, max_yaw_rate_step_rad_s: float = math.inf) -> None:
        self.waypoints = _checked_waypoints(waypoints)
        values = {'corner_radius_m': corner_radius_m, 'max_speed_m_s': max_speed_m_s, 'max_accel_m_s2': max_accel_m_s2,
                  'max_lateral_accel_m_s2': max_lateral_accel_m_s2, 'start_speed_m_s': start_speed_m_s,
                  'end_speed_m_s': end_speed_m_s}
        for param in self.PARAMETERS[1:]:
            setattr(self, param.name, param.check(values[param.name]))
        self.corner_radius_m = _corner_radii(self.PARAMETERS[0], corner_radius_m, len(self.waypoints))
        self.max_yaw_rate_step_rad_s = math.inf if max_yaw_rate_step_rad_s == math.inf \
            else require_number('max_yaw_rate_step_rad_s', max_yaw_rate_step_rad_s, gt=0)
        self.segments = self._build_segments()
        self.length_m = self.segments[-1].s0 + self.segments[-1].length
        self._phases = self._build_phases()
        self._phase_starts = [phase.t0 for phase in self._phases]
        last = self._phases[-1]
        self.duration_s = last.t0 + last.duration

    def _build_segments(self) -> list[_Segment]:
        points = self.waypoints
        radii = self.corner_radius_m if isinstance(self.corner_radius_m, tuple) \
            else (self.corner_radius_m,) * (len(points) - 2)
        radii = (0.0, *radii, 0.0)  # per waypoint; none at the two ends
        legs = [(b[0] - a[0], b[1] - a[1]) for a, b in zip(points, points[1:])]
        lengths = [math.hypot(dx, dy) for dx, dy in legs]
        headings = [math.atan2(dy, dx) for dx, dy in legs]
        turns = [0.0]  # turn at each waypoint; none at the two ends
        for i in range(1, len(points) - 1):
            turn = wrap_angle(headings[i] - headings[i - 1])
            if abs(turn) < COLLINEAR_TURN_RAD:
                turn = 0.0
            elif abs(turn) > math.pi - 1e-9:
                raise ValueError(f'waypoint {i} {points[i]} reverses the direction of travel (turn of 180°)')
            turns.append(turn)
        turns.append(0.0)
        tangent = [r * math.tan(abs(turn) / 2) for r, turn in zip(radii, turns)]
        segments: list[_Segment] = []
        s = 0.0
        for i, (length, heading) in enumerate(zip(lengths, headings)):
            straight = length - tangent[i] - tangent[i + 1]
            if straight < -1e-9 * length:
                r = max(radii[i], radii[i + 1])
                raise ValueError(
                    f'corner_radius_m = {r} m is too big for the segment from waypoint {i} {points[i]} to '
                    f'{i + 1} {points[i + 1]}: its fillets need {tangent[i] + tangent[i + 1]:.4g} m of its '
                    f'{length:.4g} m')
            c, sn = math.cos(heading), math.sin(heading)
            if straight > 1e-12 * length:
                x0, y0 = points[i][0] + tangent[i] * c, points[i][1] + tangent[i] * sn
                segments.append(_Segment(s, straight, x0, y0, heading, 0.0, self.max_speed_m_s))
                s += straight
            turn = turns[i + 1]
            if turn != 0.0:
                r = radii[i + 1]
                arc_limit = min(self.max_speed_m_s, math.sqrt(self.max_lateral_accel_m_s2 * r))
                x0, y0 = points[i + 1][0] - tangent[i + 1] * c, points[i + 1][1] - tangent[i + 1] * sn
                segments.append(_Segment(s, r * abs(turn), x0, y0, heading, math.copysign(1 / r, turn), arc_limit))
                s += r * abs(turn)
        return segments

    def _build_phases(self) -> list[_Phase]:
        a = self.max_accel_m_s2
        segs = self.segments
        limit2 = [seg.speed_limit**2 for seg in segs]
        v0, v1 = self.start_speed_m_s, self.end_speed_m_s
        if v0 > segs[0].speed_limit:
            raise ValueError(f'start_speed_m_s = {v0} exceeds the speed limit {segs[0].speed_limit:.4g} m/s '
                             'of the first segment')
        # v² at the segment junctions: forward pass (accelerate at most a), then backward (brake at most a).
        junction = [v0**2]
        for k, seg in enumerate(segs):
            cap = min(limit2[k], limit2[k + 1], self._yaw_rate_step_cap2(seg, segs[k + 1])) \
                if k + 1 < len(segs) else limit2[k]
            junction.append(min(cap, junction[-1] + 2 * a * seg.length))
        if v1**2 > junction[-1] * (1 + 1e-12):
            raise ValueError(f'end_speed_m_s = {v1} cannot be reached: at most {math.sqrt(junction[-1]):.4g} m/s '
                             'with these speed and acceleration limits')
        junction[-1] = v1**2
        for k in range(len(segs) - 1, -1, -1):
            junction[k] = min(junction[k], junction[k + 1] + 2 * a * segs[k].length)
        if junction[0] < v0**2 * (1 - 1e-12):
            raise ValueError(f'start_speed_m_s = {v0} is too fast to brake for the first limit within '
                             f'max_accel_m_s2 = {a} (at most {math.sqrt(junction[0]):.4g} m/s)')
        phases: list[_Phase] = []
        t = 0.0
        for k, seg in enumerate(segs):
            u_in, u_out, length = junction[k], junction[k + 1], seg.length
            peak2 = (u_in + u_out + 2 * a * length) / 2
            if peak2 >= limit2[k]:  # accelerate to the limit, cruise, brake
                accel_len = (limit2[k] - u_in) / (2 * a)
                brake_len = (limit2[k] - u_out) / (2 * a)
                pieces = [(accel_len, a, limit2[k]), (max(length - accel_len - brake_len, 0.0), 0.0, limit2[k]),
                          (brake_len, -a, u_out)]
            else:  # accelerate to the peak, brake
                accel_len = (u_out - u_in + 2 * a * length) / (4 * a)
                pieces = [(accel_len, a, peak2), (length - accel_len, -a, u_out)]
            s, speed = seg.s0, math.sqrt(u_in)
            for piece_len, accel, end2 in pieces:  # end2: v² at the end, exact (not accumulated)
                end_speed = math.sqrt(end2)
                if piece_len <= 1e-12 * max(length, 1.0):
                    speed = end_speed   # the next piece starts at this one's end speed, not at its start
                    continue
                if accel == 0.0 and speed == 0.0:   # v² of the limit underflowed (max_speed_m_s = 1e-200)
                    raise ValueError(f'segment {k} would be driven at 0 m/s: max_speed_m_s = {self.max_speed_m_s} '
                                     f'and max_lateral_accel_m_s2 = {self.max_lateral_accel_m_s2} are too small')
                duration = piece_len / speed if accel == 0.0 else (end_speed - speed) / accel
                phases.append(_Phase(t, duration, s, speed, accel, k))
                t += duration
                s += piece_len
                speed = end_speed
        return phases

    def _yaw_rate_step_cap2(self, before: _Segment, after: _Segment) -> float:
        """v² at which the step of ω_d = vκ between two segments is max_yaw_rate_step_rad_s."""
        jump = abs(after.curvature - before.curvature)
        return math.inf if jump == 0 else (self.max_yaw_rate_step_rad_s / jump)**2

    def _sample(self, t: float) -> TrajectorySample:
        phase = self._phases[max(bisect_right(self._phase_starts, t) - 1, 0)]
        tau = min(t - phase.t0, phase.duration)
        speed = max(phase.speed0 + phase.accel * tau, 0.0)
        seg = self.segments[phase.segment]
        u = min(max(phase.s0 + phase.speed0 * tau + 0.5 * phase.accel * tau**2 - seg.s0, 0.0), seg.length)
        x, y, heading = seg.pose(u)
        c, s = math.cos(heading), math.sin(heading)
        lateral = speed**2 * seg.curvature
        return TrajectorySample(t, x, y, wrap_angle(heading), speed * c, speed * s, speed * seg.curvature,
                               phase.accel * c - lateral * s, phase.accel * s + lateral * c, speed, seg.curvature)


def _checked_waypoints(waypoints: Sequence[Sequence[float]]) -> tuple[tuple[float, float], ...]:
    if isinstance(waypoints, (str, bytes)) or not isinstance(waypoints, (Sequence, np.ndarray)):
        raise ValueError(f'waypoints must be a sequence of (x, y) pairs, got {waypoints!r}')
    points = []
    for i, point in enumerate(waypoints):
        if isinstance(point, (str, bytes)) or not isinstance(point, (Sequence, np.ndarray)) or len(point) != 2:
            raise ValueError(f'waypoints[{i}] must be an (x, y) pair, got {point!r}')
        points.append((require_number(f'waypoints[{i}].x', point[0]), require_number(f'waypoints[{i}].y', point[1])))
    if len(points) < 2:
        raise ValueError(f'a waypoint path needs at least 2 waypoints, got {len(points)}')
    for i, (x, y) in enumerate(points):
        if max(abs(x), abs(y)) > MAX_COORDINATE_M:
            raise ValueError(f'waypoints[{i}] {points[i]} is more than {MAX_COORDINATE_M:g} m from the origin')
    for i in range(len(points) - 1):
        if math.dist(points[i], points[i + 1]) < MIN_LEG_M:
            raise ValueError(f'waypoints {i} and {i + 1} are the same point {points[i]}'
                             + ('' if points[i] == points[i + 1] else f' (closer than {MIN_LEG_M:g} m: {points[i + 1]})'))
    return tuple(points)


def _corner_radii(param: Param, value: Any, waypoint_count: int) -> float | tuple[float, ...]:
    """corner_radius_m: one radius for every corner, or one per interior waypoint (each as `param` says)."""
    if isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, (str, bytes)):
        if len(value) != waypoint_count - 2:
            raise ValueError(f'corner_radius_m needs one radius per interior waypoint ({waypoint_count - 2}), '
                             f'got {len(value)}')
        return tuple(replace(param, name=f'corner_radius_m[{i}]').check(r) for i, r in enumerate(value))
    return param.check(value)


def waypoints_from_flat(values: Sequence[float]) -> list[tuple[float, float]]:
    """[x0, y0, x1, y1, ...] (the `waypoints` parameter layout) as (x, y) pairs."""
    values = list(values)
    if len(values) % 2:
        raise ValueError(f'waypoints needs an even number of values [x0, y0, x1, y1, ...], got {len(values)}')
    return list(zip(values[0::2], values[1::2]))


def load_waypoints(path: Path | str) -> list[tuple[float, float]]:
    """The `waypoints` (flat [x0, y0, ...]) of a `/**: ros__parameters:` YAML file, as (x, y) pairs."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise ValueError(f'{path}: no such waypoint file')
    params = ros_parameters(path)
    if 'waypoints' not in params or not isinstance(params['waypoints'], list):
        raise ValueError(f'{path}: expected a "waypoints: [x0, y0, x1, y1, ...]" list')
    return waypoints_from_flat(params['waypoints'])


ANALYTIC_TRAJECTORIES = {'circle': Circle, 'line': Line, 'lemniscate': Lemniscate}
WAYPOINT_FILES = {'room': 'waypoints_room.yaml', 'corridor': 'waypoints_corridor.yaml'}  # in the package's config/
JUMP_SLACK_M = 0.01   # rounding of stored points: a step may exceed max_speed · Δt by this much


def reference_problem(points: DensePoints, max_speed_m_s: float, max_acceleration_m_s2: float) -> str:
    """Why no robot with these limits can follow the reference ('' if it can): a point's speed or
    acceleration beyond them, or a step between points longer than max_speed · Δt (a jump)."""
    speed = np.hypot(points.vx, points.vy)
    if speed.max() > max_speed_m_s:
        i = int(speed.argmax())
        return f'speed {speed[i]:.3g} m/s at t = {points.t[i]:.3f} s beyond {max_speed_m_s:g} m/s'
    acceleration = np.hypot(points.ax, points.ay)
    if acceleration.max() > max_acceleration_m_s2:
        i = int(acceleration.argmax())
        return (f'acceleration {acceleration[i]:.3g} m/s² at t = {points.t[i]:.3f} s beyond '
                f'{max_acceleration_m_s2:g} m/s²')
    if np.isfinite(max_speed_m_s):
        step = np.hypot(np.diff(points.x), np.diff(points.y))
        excess = step - (max_speed_m_s * np.diff(points.t) + JUMP_SLACK_M)
        if excess.max() > 0:
            i = int(excess.argmax())
            return (f'position jumps {step[i]:.3g} m between t = {points.t[i]:.3f} s and {points.t[i + 1]:.3f} s '
                    f'(at most {max_speed_m_s:g} m/s)')
    return ''


TRAJECTORY_NAMES = tuple(ANALYTIC_TRAJECTORIES) + tuple(WAYPOINT_FILES)


def takes_duration(name: str) -> bool:
    """Whether the trajectory `name` has a free duration_s (the analytic shapes); a waypoint path's speed
    profile fixes its own."""
    return 'duration_s' in inspect.signature(trajectory_class(name)).parameters


def trajectory_class(name: str) -> type:
    """The class make_trajectory builds for `name` (Circle, Line, Lemniscate or WaypointPath)."""
    if name in ANALYTIC_TRAJECTORIES:
        return ANALYTIC_TRAJECTORIES[name]
    if name in WAYPOINT_FILES or name.endswith(('.yaml', '.yml')):
        return WaypointPath
    raise ValueError(f'unknown trajectory {name!r}: expected one of {", ".join(TRAJECTORY_NAMES)} '
                     'or the path of a waypoint .yaml file')


def make_trajectory(name: str, **params: Any) -> Trajectory:
    """Build a trajectory by name: circle, line, lemniscate (keyword arguments of Circle, Line,
    Lemniscate), room, corridor (the waypoint files in config/) or the path of a waypoint YAML file
    (keyword arguments of WaypointPath; `waypoints` given here replaces the file's)."""
    cls = trajectory_class(name)
    if cls is WaypointPath:
        file = config_file(WAYPOINT_FILES[name]) if name in WAYPOINT_FILES else Path(name)
        params = {'waypoints': load_waypoints(file), **params}
    return _construct(name, cls, params)


def _construct(name: str, cls: type, params: dict[str, Any]) -> Trajectory:
    allowed = list(inspect.signature(cls).parameters)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(f'trajectory {name!r} has no parameter(s) {", ".join(unknown)}; '
                         f'it takes {", ".join(allowed)}')
    return cls(**params)


def sample_many(trajectory: Trajectory, times: Sequence[float]) -> DensePoints:
    """The trajectory sampled at the given increasing times."""
    samples = [trajectory.sample(t) for t in times]
    if len(samples) < 2:
        raise ValueError(f'need at least 2 sample times, got {len(samples)}')
    if any(b.t <= a.t for a, b in zip(samples, samples[1:])):
        raise ValueError('sample times must be strictly increasing')
    return DensePoints._make(np.array(samples, dtype=float).T)


def discretise(trajectory: Trajectory, rate_hz: float) -> DensePoints:
    """Evenly spaced samples from 0 to duration_s inclusive, at least rate_hz per second."""
    rate_hz = require_number('rate_hz', rate_hz, gt=0)
    count = math.ceil(trajectory.duration_s * rate_hz - 1e-9) + 1
    return sample_many(trajectory, np.linspace(0.0, trajectory.duration_s, max(count, 2)))


class DenseSampler:
    """Samples DensePoints by linear interpolation (yaw along the shorter arc), fast for increasing t.

    The points are held as plain lists (a numpy scalar index costs several times a list's) and the
    interval is found by moving an index forward from the previous sample, with a bisection only
    when t moves back or jumps: a controller sampling once per step touches one or two points.
    t outside [t_first, t_last] is an error: what to do before the start or after the end is the
    caller's decision.
    """

    def __init__(self, points: DensePoints) -> None:
        self.points = points
        self._columns = [column.tolist() for column in points]
        self._times = self._columns[0]
        self._last = len(self._times) - 2    # the last interval's first index
        self._i = 0
        self.start_s, self.end_s = self._times[0], self._times[-1]

    def _interval(self, t: float) -> tuple[int, float]:
        """(i, f): t lies at fraction f of [t_i, t_i+1] (the last interval for t = t_last)."""
        times, i = self._times, self._i
        if not times[0] <= t <= times[-1]:
            raise ValueError(f't = {t} s is outside the points [{times[0]}, {times[-1]}] s')
        if t < times[i] or (i + 2 < len(times) and t >= times[i + 2]):
            i = min(bisect_right(times, t) - 1, self._last)
        elif i < self._last and t >= times[i + 1]:
            i += 1
        self._i = i
        return i, (t - times[i]) / (times[i + 1] - times[i])

    def _value(self, column: int, i: int, f: float) -> float:
        a = self._columns[column]
        if column == 3:   # yaw
            return wrap_angle(a[i] + f * wrap_angle(a[i + 1] - a[i]))
        return a[i] + f * (a[i + 1] - a[i])

    def sample(self, t: float) -> TrajectorySample:
        """Every field at time t."""
        t = require_number('t', t)
        i, f = self._interval(t)
        return TrajectorySample(t, *(self._value(c, i, f) for c in range(1, len(self._columns))))

    def pose_and_rates(self, t: float) -> tuple[float, float, float, float, float]:
        """(x, y, yaw, speed, yaw_rate) at time t: what a tracking controller takes (once per control
        step: a float goes straight to _interval, whose range check also refuses NaN and ±inf)."""
        i, f = self._interval(t if type(t) is float else require_number('t', t))
        value = self._value
        return value(1, i, f), value(2, i, f), value(3, i, f), value(9, i, f), value(6, i, f)


def interpolate(points: DensePoints, t: float) -> TrajectorySample:
    """The points sampled once at time t, as DenseSampler.sample does, in O(log n) without copying
    them into lists (keep a DenseSampler to sample often)."""
    t = require_number('t', t)
    times = points.t
    if not times[0] <= t <= times[-1]:
        raise ValueError(f't = {t} s is outside the points [{times[0]}, {times[-1]}] s')
    i = min(int(np.searchsorted(times, t, side='right')) - 1, len(times) - 2)
    f = (t - times[i]) / (times[i + 1] - times[i])
    values = [float(a[i] + f * (a[i + 1] - a[i])) for a in points[1:]]
    yaw0 = float(points.yaw[i])
    values[2] = wrap_angle(yaw0 + f * wrap_angle(float(points.yaw[i + 1]) - yaw0))
    return TrajectorySample(t, *values)
