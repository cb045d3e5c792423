"""Tracking metrics of docs/controllers.md §11 from time series (pure numpy; the same code for live runs and bags).

Errors are in world axes, actual − reference, as the paper's Table 4: e_x = x − x_d, e_y = y − y_d,
e_θ = wrap(θ − θ_d); e_χ = wrap(θ + atan2(η̇, v) − θ_d) is the course (velocity-direction) error.
Max and RMS are over the steady window; t_1cm is the first time after which ‖p − p_d‖ < 1 cm for the
rest of the run; TV is the total variation of the torque per second in the window (max over wheels);
`flip` the fraction of consecutive torque increments that change sign (increments above 1e-4 τ_max).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from wmr_common.cdr_messages import odometry_from_cdr
from wmr_control.geometry import quaternion_to_yaw
from wmr_control.trajectories import DenseSampler

if TYPE_CHECKING:
    from nav_msgs.msg import Odometry

NS_PER_S = 1_000_000_000


class Run(NamedTuple):
    """Aligned samples of one run (one row per control step)."""

    t: np.ndarray              # [s] since the start of the run
    x: np.ndarray              # measured (ground truth when available) pose of A [m, m, rad]
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray              # forward speed [m/s]
    lateral_speed: np.ndarray  # η̇ [m/s]
    x_d: np.ndarray            # reference [m, m, rad]
    y_d: np.ndarray
    yaw_d: np.ndarray
    torque_left: np.ndarray    # commanded wheel torques [N·m]
    torque_right: np.ndarray


@dataclass(frozen=True)
class Metrics:
    t_1cm_s: float             # inf: never settled within 1 cm
    max_e_x_m: float
    max_e_y_m: float
    max_e_theta_rad: float
    max_e_chi_rad: float
    rms_e_x_m: float
    rms_e_y_m: float
    rms_e_theta_rad: float
    peak_torque_run_nm: float
    peak_torque_window_nm: float
    torque_tv_nm_per_s: float
    flip_fraction: float
    window_s: tuple[float, float]
    samples: int

    def as_dict(self) -> dict:
        return asdict(self)


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.remainder(a + np.pi, 2 * np.pi) - np.pi


def flip_fraction(torque: np.ndarray, threshold: float) -> float:
    """Fraction of consecutive significant increments that change sign (chatter if > 0.3)."""
    increments = np.diff(torque)
    increments = increments[np.abs(increments) > threshold]
    if len(increments) < 2:
        return 0.0
    return float(np.mean(np.sign(increments[1:]) != np.sign(increments[:-1])))


def compute_metrics(run: Run, window: tuple[float, float], torque_limit_nm: float = 2.5) -> Metrics:
    """The §11 metrics of `run` over the steady window [t0, t1] (s)."""
    t = np.asarray(run.t, dtype=float)
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError('a run needs at least 2 samples at increasing times')
    t0, t1 = window
    inside = (t >= t0) & (t <= t1)
    if inside.sum() < 2:
        raise ValueError(f'the window {t0}–{t1} s holds fewer than 2 of the run\'s samples ({t[0]:.2f}–{t[-1]:.2f} s)')
    e_x, e_y = run.x - run.x_d, run.y - run.y_d
    e_theta = _wrap(run.yaw - run.yaw_d)
    e_chi = _wrap(run.yaw + np.arctan2(run.lateral_speed, run.v) - run.yaw_d)
    distance = np.hypot(e_x, e_y)
    outside = np.nonzero(distance >= 0.01)[0]
    if len(outside) == 0:
        t_1cm = float(t[0])
    elif outside[-1] == len(t) - 1:
        t_1cm = math.inf
    else:
        t_1cm = float(t[outside[-1]])
    torques = np.vstack([run.torque_left, run.torque_right])
    tw = torques[:, inside]
    duration = float(t[inside][-1] - t[inside][0])
    tv = float(np.max(np.sum(np.abs(np.diff(tw, axis=1)), axis=1)) / duration) if duration > 0 else 0.0
    threshold = 1e-4 * torque_limit_nm
    flip = max(flip_fraction(tw[0], threshold), flip_fraction(tw[1], threshold))

    def peak(a):
        return float(np.max(np.abs(a)))

    def rms(a):
        return float(np.sqrt(np.mean(np.square(a))))
    return Metrics(t_1cm, peak(e_x[inside]), peak(e_y[inside]), peak(e_theta[inside]), peak(e_chi[inside]),
                   rms(e_x[inside]), rms(e_y[inside]), rms(e_theta[inside]), peak(torques), peak(tw), tv, flip,
                   (float(t0), float(t1)), int(inside.sum()))


@dataclass(frozen=True)
class EstimatorErrors:
    """The state estimator's own error (estimate − ground truth) over the steady window."""

    rms_position_m: float
    max_position_m: float
    rms_yaw_rad: float
    rms_lateral_speed_m_s: float
    samples: int

    def summary(self) -> str:
        return (f'estimator error (estimate - truth, steady window): position RMS {self.rms_position_m * 1e3:.2f} mm, '
                f'max {self.max_position_m * 1e3:.2f} mm; yaw RMS {self.rms_yaw_rad * 1e3:.2f} mrad; '
                f'lateral slip speed RMS {self.rms_lateral_speed_m_s * 1e3:.2f} mm/s ({self.samples} steps)')


def estimator_errors(truth: dict, estimate: dict, window: tuple[float, float], start_ns: int) -> EstimatorErrors:
    """Errors of {stamp_ns: (x, y, yaw, v, η̇)} estimate rows against the truth rows of the same stamps."""
    stamps = sorted(set(truth) & set(estimate))
    t = (np.array(stamps, dtype=np.int64) - start_ns) / NS_PER_S
    inside = (t >= window[0]) & (t <= window[1])
    if inside.sum() < 2:
        raise ValueError('fewer than 2 estimates with ground truth in the steady window')
    e = np.array([estimate[s] for s in stamps], dtype=float)[inside]
    g = np.array([truth[s] for s in stamps], dtype=float)[inside]
    position = np.hypot(e[:, 0] - g[:, 0], e[:, 1] - g[:, 1])
    yaw = _wrap(e[:, 2] - g[:, 2])
    return EstimatorErrors(float(np.sqrt(np.mean(position ** 2))), float(position.max()),
                           float(np.sqrt(np.mean(yaw ** 2))), float(np.sqrt(np.mean((e[:, 4] - g[:, 4]) ** 2))),
                           int(inside.sum()))


def interpolated_rows(rows: dict, stamps) -> dict:
    """{stamp_ns: (x, y, yaw, v, η̇)} rows linearly interpolated at `stamps` (yaw along the shorter arc);
    stamps outside the rows' span are left out. For a ground truth sampled on its own clock (mock_board),
    which no control step or estimate shares a stamp with."""
    keys = np.array(sorted(rows), dtype=np.int64)
    wanted = np.array(sorted(stamps), dtype=np.int64)
    if len(keys) < 2 or not len(wanted):
        return {}
    wanted = wanted[(wanted >= keys[0]) & (wanted <= keys[-1])]
    table = np.array([rows[k] for k in keys], dtype=float)
    table[:, 2] = np.unwrap(table[:, 2])
    t, at = (keys - keys[0]).astype(float), (wanted - keys[0]).astype(float)
    columns = [np.interp(at, t, table[:, i]) for i in range(table.shape[1])]
    columns[2] = _wrap(columns[2])
    return {int(s): tuple(float(c[i]) for c in columns) for i, s in enumerate(wanted)}


def pose_twist_row(msg: Odometry) -> tuple[float, float, float, float, float]:
    """(x, y, yaw, v, lateral speed) of a nav_msgs/Odometry (an rclpy message or a decoded one)."""
    p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    return p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w), t.linear.x, t.linear.y


def stamped_odometry_row(serialized: bytes, pose_only: bool = False) -> tuple[int, tuple[float, ...]]:
    """(stamp ns, pose_twist_row) of a serialized nav_msgs/Odometry, its pose alone if pose_only, read straight
    from the CDR bytes (wmr_common/cdr_messages.py); ValueError if malformed."""
    msg = odometry_from_cdr(serialized)
    yaw = quaternion_to_yaw(msg.qx, msg.qy, msg.qz, msg.qw)
    return msg.stamp_ns, (msg.x, msg.y, yaw) if pose_only else (msg.x, msg.y, yaw, msg.linear_x, msg.linear_y)


def join_on_stamps(measured: dict, reference: dict, command: dict, start_ns: int | None = None) -> Run:
    """A Run from {stamp_ns: row} maps: measured (x, y, yaw, v, η̇), reference (x_d, y_d, yaw_d), command (τ_l, τ_r).

    Only stamps present in all three are kept; t counts from start_ns (default: the first kept stamp).
    """
    stamps = sorted(set(measured) & set(reference) & set(command))
    if len(stamps) < 2:
        raise ValueError(f'fewer than 2 control steps with measurement, reference and command '
                         f'({len(measured)} measured, {len(reference)} reference, {len(command)} commands)')
    origin = stamps[0] if start_ns is None else start_ns
    m = np.array([measured[s] for s in stamps], dtype=float)
    r = np.array([reference[s] for s in stamps], dtype=float)
    c = np.array([command[s] for s in stamps], dtype=float)
    t = (np.array(stamps, dtype=np.int64) - origin) / NS_PER_S
    return Run(t, m[:, 0], m[:, 1], m[:, 2], m[:, 3], m[:, 4], r[:, 0], r[:, 1], r[:, 2], c[:, 0], c[:, 1])


MARKER_TOLERANCE = 1e-9   # [m, rad]: a recorded reference sample equals the rebuilt one to round-off


def rebuilt_reference(trajectories, markers: dict, stamps) -> tuple[dict[int, tuple[float, float, float]], int]:
    """The reference the controller sampled at each stamp, rebuilt from the references it received.

    trajectories: (start_ns, DensePoints) in the order received (start None: a zero header stamp, it
    started when the controller took it); markers: {stamp: (x_d, y_d, yaw_d)} of the recorded `controller/reference`, which the
    controller publishes on the first step of every reference it takes (and of every restart) and at
    `debug_rate_hz` in between (docs/controller.md, "Debug outputs"). Each marker names the reference in
    use from its stamp on: the one that, sampled as the supervisor samples it, gives the marker to
    round-off (for a zero-stamp reference, started at its known start or at this very stamp). Without
    markers a single reference of known start is the one. Stamps outside the reference's span get none
    (zero torque there with on_trajectory_end = stop).

    Returns ({stamp: (x_d, y_d, yaw_d)}, the number of markers no reference explains).
    """
    candidates = [[start_ns, DenseSampler(points), start_ns is None] for start_ns, points in trajectories]
    active, rows, unexplained = None, {}, 0
    if not markers and len(candidates) == 1 and candidates[0][0] is not None:
        active = candidates[0]

    def sample(candidate, start_ns, stamp):
        sampler = candidate[1]
        t = stamp / NS_PER_S - start_ns / NS_PER_S
        return sampler.pose_and_rates(t)[:3] if sampler.start_s <= t <= sampler.end_s else None

    def explains(candidate, start_ns, stamp, marker) -> bool:
        got = sample(candidate, start_ns, stamp)
        return got is not None and abs(got[0] - marker[0]) <= MARKER_TOLERANCE \
            and abs(got[1] - marker[1]) <= MARKER_TOLERANCE \
            and abs(math.remainder(got[2] - marker[2], 2 * math.pi)) <= MARKER_TOLERANCE

    for stamp in sorted(set(stamps) | set(markers)):
        marker = markers.get(stamp)
        if marker is not None:
            order = ([active] if active is not None else []) + [c for c in reversed(candidates) if c is not active]
            for candidate in order:
                starts = [candidate[0]] if candidate[0] is not None else []
                if candidate[2]:
                    starts.append(stamp)   # a zero-stamp reference (re)started at this step
                start = next((s for s in starts if explains(candidate, s, stamp, marker)), None)
                if start is not None:
                    active, candidate[0] = candidate, start
                    break
            else:
                unexplained += 1
        if active is not None:
            got = sample(active, active[0], stamp)
            if got is not None:
                rows[stamp] = got
    return rows, unexplained
