"""Wheel odometry from the board's cumulative int32 encoder counts (REP-103, docs/model.md §3.1).

Over one telemetry interval each wheel rolls a distance d = 2π r Δticks / ticks_per_rev (no
longitudinal slip). With the right wheel at body y = -L and the left at +L (track 2L) the axle
midpoint travels Δs = (d_r + d_l)/2 and turns Δθ = (d_r - d_l)/(2L). Taking v and ω constant over the
interval, the midpoint moves on a circular arc, integrated in closed form:

    x += Δs · cos(θ + Δθ/2) · sinc(Δθ/2),   y += Δs · sin(θ + Δθ/2) · sinc(Δθ/2),   θ += Δθ,

with sinc(h) = sin(h)/h evaluated by its series near 0, so the straight-line limit needs no
division. The arc is exact for constant wheel rates and splitting an interval changes nothing.
Encoders do not see lateral slip (η̇ of docs/model.md §3.1): the pose drifts with it, and the ROS
layer states that through the covariance.

A step that would need a wheel faster than `max_wheel_rate_rad_s` (plus two ticks of quantisation)
is a glitch, not motion: it raises ImplausibleStep, the pose stays at the last good one, and the next
sample is differenced against the last good counts over the whole time since. After
`rebaseline_after` implausible steps in a row the counts really moved (e.g. the board's counters were
reset unseen): the latest counts become the new baseline, the motion between is lost, not guessed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
QUANTISATION_TICKS = 2      # a step may exceed the rate limit by this many ticks (edges on both ends)


class ImplausibleStep(ValueError):
    """An encoder step beyond the robot's physical wheel rate: the sample is refused."""
_SINC_SERIES_BELOW = 1e-4  # |h| where 1 - h²/6 + h⁴/120 equals sin(h)/h to double precision


def wrapping_delta(current: int, previous: int, bits: int = 32) -> int:
    """current - previous for a counter that wraps modulo 2^bits (signed or unsigned): the shortest
    signed difference, so a step across the wrap is small, as it physically was."""
    modulus = 1 << bits
    delta = (current - previous) % modulus
    return delta - modulus if delta >= modulus >> 1 else delta


def _sinc(h: float) -> float:
    if abs(h) < _SINC_SERIES_BELOW:
        h2 = h * h
        return 1.0 - h2 / 6.0 + h2 * h2 / 120.0
    return math.sin(h) / h


def _wrap_angle(angle: float) -> float:
    """Map to (-π, π]."""
    wrapped = math.remainder(angle, 2 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


@dataclass(frozen=True)
class OdometryEstimate:
    """Pose of base_link in odom, body twist, and wheel angles (rad, unwrapped, for joint_states)."""

    x_m: float
    y_m: float
    yaw_rad: float        # wrapped to (-π, π]
    linear_m_s: float     # v over the last interval
    angular_rad_s: float  # ω over the last interval
    left_wheel_rad: float
    right_wheel_rad: float


class WheelOdometry:
    """Integrates encoder counts into pose and twist; the first sample only sets the baseline."""

    def __init__(self, wheel_radius_m: float, track_width_m: float, ticks_per_rev: int,
                 max_wheel_rate_rad_s: float = math.inf, rebaseline_after: int = 5) -> None:
        for name, value in (('wheel_radius_m', wheel_radius_m), ('track_width_m', track_width_m),
                            ('ticks_per_rev', ticks_per_rev)):
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f'{name} must be finite and > 0, got {value!r}')
        if int(ticks_per_rev) != ticks_per_rev:
            raise ValueError(f'ticks_per_rev must be a whole number, got {ticks_per_rev!r}')
        if not max_wheel_rate_rad_s > 0:
            raise ValueError(f'max_wheel_rate_rad_s must be > 0, got {max_wheel_rate_rad_s!r}')
        if isinstance(rebaseline_after, bool) or not isinstance(rebaseline_after, int) or rebaseline_after < 1:
            raise ValueError(f'rebaseline_after must be an integer >= 1, got {rebaseline_after!r}')
        self.max_wheel_rate_rad_s = float(max_wheel_rate_rad_s)
        self.rebaseline_after = rebaseline_after
        self.refused_steps = 0      # implausible steps, counted
        self.forced_rebaselines = 0
        self._refused_run = 0
        self._refused_dt_s = 0.0    # time covered by the refused steps since the last good one
        self.wheel_radius_m = float(wheel_radius_m)
        self.track_width_m = float(track_width_m)
        self.ticks_per_rev = int(ticks_per_rev)
        self._rad_per_tick = 2 * math.pi / self.ticks_per_rev
        self._previous_counts: tuple[int, int] | None = None
        self._wheel_ticks = [0, 0]  # unwrapped left, right since construction
        self._x = self._y = self._yaw = 0.0
        self._v = self._omega = 0.0

    @classmethod
    def from_robot_params(cls, params, max_wheel_rate_rad_s: float = math.inf) -> WheelOdometry:
        """Build from wmr_control.model.RobotParams (config/robot.yaml) and the drive's rate limit
        (config/motor.yaml `drive_limits.max_wheel_rate_rad_s`)."""
        return cls(params.wheel_radius_m, params.track_width_m, params.encoder_ticks_per_rev, max_wheel_rate_rad_s)

    @property
    def estimate(self) -> OdometryEstimate:
        left_ticks, right_ticks = self._wheel_ticks
        return OdometryEstimate(self._x, self._y, self._yaw, self._v, self._omega,
                                left_ticks * self._rad_per_tick, right_ticks * self._rad_per_tick)

    def update(self, left_count: int, right_count: int, dt_s: float) -> OdometryEstimate:
        """Advance by the counts of a new telemetry sample taken dt_s after the previous one."""
        for name, count in (('left_count', left_count), ('right_count', right_count)):
            if int(count) != count or not INT32_MIN <= count <= INT32_MAX:
                raise ValueError(f'{name} must be an int32, got {count!r}')
        if not math.isfinite(dt_s) or dt_s <= 0:
            raise ValueError(f'dt_s must be finite and > 0, got {dt_s!r}')
        counts = (int(left_count), int(right_count))
        if self._previous_counts is None:
            self._previous_counts = counts
            return self.estimate
        delta_left = wrapping_delta(counts[0], self._previous_counts[0])
        delta_right = wrapping_delta(counts[1], self._previous_counts[1])
        dt_s += self._refused_dt_s
        max_ticks = self.max_wheel_rate_rad_s * dt_s / self._rad_per_tick + QUANTISATION_TICKS
        if max(abs(delta_left), abs(delta_right)) > max_ticks:
            self.refused_steps += 1
            self._refused_run += 1
            self._refused_dt_s = dt_s
            reason = (f'encoder step ({delta_left}, {delta_right}) ticks in {dt_s:.4f} s: faster than '
                      f'{self.max_wheel_rate_rad_s:g} rad/s')
            if self._refused_run >= self.rebaseline_after:
                self.forced_rebaselines += 1
                self._previous_counts = counts
                self._refused_run, self._refused_dt_s = 0, 0.0
                reason += f'; {self.rebaseline_after} in a row: new count baseline'
            raise ImplausibleStep(reason)
        self._refused_run, self._refused_dt_s = 0, 0.0
        self._previous_counts = counts
        self._wheel_ticks[0] += delta_left
        self._wheel_ticks[1] += delta_right
        # sums and differences of whole ticks are exact, so a small turn on a long step keeps its digits
        metres_per_tick = self._rad_per_tick * self.wheel_radius_m
        ds = (delta_right + delta_left) * metres_per_tick / 2
        dtheta = (delta_right - delta_left) * metres_per_tick / self.track_width_m
        half = dtheta / 2
        chord = ds * _sinc(half)
        heading = self._yaw + half
        self._x += chord * math.cos(heading)
        self._y += chord * math.sin(heading)
        self._yaw = _wrap_angle(self._yaw + dtheta)
        self._v = ds / dt_s
        self._omega = dtheta / dt_s
        return self.estimate

    def twist_from_wheel_rates(self, left_rad_s: float, right_rad_s: float) -> tuple[float, float]:
        """(v, ω) from wheel rates, e.g. the board's filtered TELEMETRY rates. Differencing counts
        is coarse: one 1200-tick step in 5 ms is 0.084 m/s at r = 0.08 m (docs/controllers.md §14 risk 2)."""
        v = self.wheel_radius_m * (right_rad_s + left_rad_s) / 2
        omega = self.wheel_radius_m * (right_rad_s - left_rad_s) / self.track_width_m
        return v, omega

    def reset_pose(self, x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0) -> None:
        """Put the robot at a pose; the count baseline is kept."""
        self._x, self._y, self._yaw = float(x_m), float(y_m), _wrap_angle(float(yaw_rad))

    def rebaseline(self) -> None:
        """Forget the previous counts: the next update only sets the baseline. Call it when the board
        restarted (HELLO) or the link reconnected, so a count reset is not taken as motion."""
        self._previous_counts = None
        self._refused_run, self._refused_dt_s = 0, 0.0
