"""Planner paths to trajectories (path_smoothing.py): limits, distance to the plan, start state, splicing,
refusals; the plan message decoder; how the supervisor tells a continuation from a new run."""
import math
import re

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from geometry_msgs.msg import PoseStamped
from grid_planner import corridor_grid, plan, room_grid
from nav_msgs.msg import Path
from std_msgs.msg import Header

from wmr_control import path_smoothing as ps
from wmr_control.model import load_robot_params
from wmr_control.path_smoothing import PlanLimits, Reference, StartState, plan_path, simplify_polyline, splice
from wmr_control.geometry import PoseTwist
from wmr_control.supervisor import ControlSupervisor
from wmr_control.tracking import ControllerConfig, TrackingController
from wmr_control.trajectories import DensePoints, discretise, interpolate, make_trajectory
from wmr_control.trajectory_msgs_codec import path_to_cdr, plan_from_cdr, plan_pose_count, points_from_cdr, trajectory_to_msg

LIMITS = PlanLimits()
RATE_HZ = 100.0
AT_REST = StartState(0.0, 0.0, 0.0, 0.0)


def distance_to_polyline(points, xy):
    """Distance from each of `points` (m, 2) to the broken line through xy (n, 2)."""
    a, ab = xy[:-1], np.diff(xy, axis=0)
    rel = points[:, None, :] - a[None]
    f = np.clip(np.einsum('mnk,nk->mn', rel, ab) / np.maximum(np.einsum('nk,nk->n', ab, ab), 1e-300), 0, 1)
    return np.hypot(*(rel - f[..., None] * ab).transpose(2, 0, 1)).min(axis=1)


def check_limits(p, limits=LIMITS):
    """Speed, longitudinal and lateral acceleration, curvature; position and heading without jumps."""
    dt = np.diff(p.t)
    assert p.speed.max() <= limits.max_speed_m_s * (1 + 1e-12)
    tangential = p.ax * np.cos(p.yaw) + p.ay * np.sin(p.yaw)
    assert np.abs(tangential).max() <= limits.max_accel_m_s2 * (1 + 1e-9)
    assert np.abs(np.diff(p.speed) / dt).max() <= limits.max_accel_m_s2 * (1 + 1e-9)
    assert np.abs(p.speed**2 * p.curvature).max() <= limits.max_lateral_accel_m_s2 * (1 + 1e-9)
    assert np.abs(p.curvature).max() <= 1 / limits.min_corner_radius_m
    assert np.all(np.hypot(np.diff(p.x), np.diff(p.y)) <= limits.max_speed_m_s * dt * (1 + 1e-9))
    heading_step = np.abs(np.angle(np.exp(1j * np.diff(p.yaw))))
    assert np.all(heading_step <= limits.max_speed_m_s * dt / limits.min_corner_radius_m + 1e-12)


@pytest.mark.parametrize('grid, goal', [(corridor_grid(), (10.0, 6.0)), (room_grid(), (-2.0, 2.0)),
                                        (room_grid(), (2.0, 2.0))])
def test_a_jagged_grid_path_gives_a_trajectory_within_the_limits_and_near_the_plan(grid, goal):
    cells = plan(grid, (0.0, 0.0), goal)
    steps = np.diff(cells, axis=0)
    assert len(cells) > 60 and len(np.unique(np.round(np.arctan2(steps[:, 1], steps[:, 0]), 6))) >= 2  # jagged
    p = discretise(plan_path(cells, AT_REST, LIMITS), 1000.0)
    check_limits(p)
    assert (p.x[0], p.y[0], p.speed[0]) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert (p.x[-1], p.y[-1]) == pytest.approx(tuple(cells[-1]), abs=1e-9) and p.speed[-1] == pytest.approx(0, abs=1e-12)
    # within the stated distance of the plan, both ways (the robot starts 0.035 m from the first cell centre)
    on_path = np.column_stack((p.x, p.y))
    assert distance_to_polyline(on_path, cells).max() <= LIMITS.distance_bound_m
    assert distance_to_polyline(cells, on_path).max() <= LIMITS.distance_bound_m
    assert np.count_nonzero(np.diff(np.sign(p.curvature))) <= 20   # a few corners, not one per grid step


def test_the_room_loop_through_its_corners_goes_round_from_the_start():
    """A path through poses (Nav2's ComputePathThroughPoses) that ends where it starts, as the room run."""
    corners = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (-2.0, 2.0), (-2.0, 0.0), (0.0, 0.0)]
    loop = np.vstack([plan(room_grid(), a, b)[1 if i else 0:] for i, (a, b) in enumerate(zip(corners, corners[1:]))])
    trajectory = ps.plan_trajectory(loop, AT_REST, LIMITS)
    p = discretise(trajectory, 200.0)
    check_limits(p)
    assert trajectory.path.length_m == pytest.approx(11.2, abs=0.1)        # once round, not the last 4 cm
    on_path = np.column_stack((p.x, p.y))
    assert distance_to_polyline(on_path, loop).max() <= LIMITS.distance_bound_m
    assert distance_to_polyline(loop, on_path).max() <= LIMITS.distance_bound_m


def test_simplification_keeps_every_point_within_the_tolerance():
    cells = plan(corridor_grid(), (0.0, 0.0), (10.0, 6.0))
    simplified = simplify_polyline(cells, 0.05)
    assert len(simplified) < len(cells) / 20
    assert (simplified[0] == cells[0]).all() and (simplified[-1] == cells[-1]).all()
    assert distance_to_polyline(cells, simplified).max() <= 0.05


def test_a_moving_start_keeps_position_heading_and_speed():
    cells = plan(corridor_grid(), (0.0, 0.0), (10.0, 6.0))
    start = StartState(3.0, 0.2, 0.15, 0.8)   # beside the plan, heading a little left of it, at 0.8 m/s
    p = discretise(plan_path(cells, start, LIMITS), 1000.0)
    check_limits(p)
    assert (p.x[0], p.y[0], p.yaw[0], p.speed[0]) == pytest.approx(tuple(start), abs=1e-12)
    # it rejoins the plan after the start leg (stopping distance + min radius, 0.74 m) and a corner
    rejoined = p.t >= p.t[np.argmax(np.hypot(p.x - 3.0, p.y - 0.2) > 2.0)]
    assert distance_to_polyline(np.column_stack((p.x[rejoined], p.y[rejoined])), cells).max() <= LIMITS.distance_bound_m


def test_from_rest_the_robot_first_turns_on_the_spot_to_face_along_the_plan():
    cells = plan(corridor_grid(), (0.0, 0.0), (10.0, 6.0))
    trajectory = ps.plan_trajectory(cells, StartState(0.0, 0.0, 3.0, 0.0), LIMITS)
    path_heading = trajectory.path.sample(0.0).yaw
    turn = abs(math.remainder(path_heading - 3.0, math.tau))
    assert trajectory.turn_s == pytest.approx(math.pi * turn / (2 * LIMITS.turn_rate_rad_s))
    p = discretise(trajectory, 1000.0)
    turning = p.t <= trajectory.turn_s
    assert p.yaw[0] == 3.0 and trajectory.sample(trajectory.turn_s).yaw == pytest.approx(path_heading, abs=1e-12)
    assert np.all(p.speed[turning] == 0) and np.all(p.x[turning] == p.x[0]) and np.all(p.y[turning] == p.y[0])
    assert np.abs(p.yaw_rate[turning]).max() == pytest.approx(LIMITS.turn_rate_rad_s, rel=1e-5)
    yaw = np.unwrap(p.yaw[turning])
    np.testing.assert_allclose(np.gradient(yaw, p.t[turning]), p.yaw_rate[turning], atol=2e-3)
    check_limits(DensePoints._make(a[~turning] for a in p))
    # facing along the plan already: no turn
    assert isinstance(ps.plan_trajectory(cells, StartState(0.0, 0.0, path_heading, 0.0), LIMITS), ps.WaypointPath)


def reference_along(goal, start_s=100.0):
    cells = plan(corridor_grid(), (0.0, 0.0), goal)
    return Reference(discretise(plan_path(cells, AT_REST, LIMITS), RATE_HZ), start_s)


def test_a_replan_at_speed_is_continuous_and_is_stamped_with_the_splice_time():
    old = reference_along((10.0, 6.0))
    now_s, lead_s = 108.0, 0.5
    here = interpolate(old.points, now_s - old.start_s)
    assert here.speed == pytest.approx(1.0)                                 # cruising
    new_cells = plan(corridor_grid(), (here.x, here.y), (9.6, 3.0))         # the goal moved
    followed, published = splice(old, now_s, lead_s, RATE_HZ, lambda s: plan_path(new_cells, s, LIMITS), robot=None)
    # Published: the new path alone, stamped with the splice time, an old point at or after now + lead time.
    splice_s = published.start_s
    assert now_s + lead_s <= splice_s <= now_s + lead_s + ps.SPLICE_SEARCH_S
    joint = int(np.flatnonzero(np.isclose(old.points.t + old.start_s, splice_s, rtol=0, atol=1e-9))[0])
    q = published.points
    assert (q.t[0], q.x[0], q.y[0], q.yaw[0], q.speed[0]) == pytest.approx(
        (0.0, old.points.x[joint], old.points.y[joint], old.points.yaw[joint], old.points.speed[joint]), abs=1e-12)
    # Followed (the base of the next splice): the old points from now to the splice, bit for bit on the
    # same absolute times, then the published ones.
    p, dt = followed.points, np.diff(followed.points.t)
    assert now_s - 0.01 < followed.start_s <= now_s
    kept = p.t + followed.start_s <= splice_s + 1e-9
    first = int(np.searchsorted(old.points.t, followed.start_s - old.start_s - 1e-9))
    for field in ('x', 'y', 'yaw', 'vx', 'vy', 'speed'):
        np.testing.assert_array_equal(getattr(p, field)[kept], getattr(old.points, field)[first:first + kept.sum()])
        np.testing.assert_array_equal(getattr(p, field)[kept.sum() - 1:], getattr(q, field))
    np.testing.assert_allclose(p.t[kept] + followed.start_s, old.points.t[first:first + kept.sum()] + old.start_s,
                               atol=1e-12)
    np.testing.assert_allclose(p.t[kept.sum() - 1:] + followed.start_s, q.t + splice_s, atol=1e-9)
    # Across the splice: position and velocity continuous (no step beyond one sample's motion), limits kept.
    check_limits(p)
    joint = int(kept.sum()) - 1
    assert np.abs(np.diff(p.vx[joint - 1:joint + 3])).max() <= (LIMITS.max_accel_m_s2 + 1.0) * dt.max()
    assert np.abs(np.diff(p.vy[joint - 1:joint + 3])).max() <= (LIMITS.max_accel_m_s2 + 1.0) * dt.max()
    new_start = plan_path(new_cells, StartState(p.x[joint], p.y[joint], p.yaw[joint], p.speed[joint]), LIMITS).sample(0.0)
    assert (new_start.x, new_start.y, new_start.vx, new_start.vy) == pytest.approx(
        (p.x[joint], p.y[joint], p.vx[joint], p.vy[joint]), abs=1e-12)
    assert (p.x[-1], p.y[-1]) == pytest.approx(tuple(new_cells[-1]), abs=1e-9) and p.speed[-1] == pytest.approx(0, abs=1e-12)


def test_without_an_active_reference_the_plan_starts_at_the_robot_and_needs_odometry():
    cells = plan(corridor_grid(), (0.0, 0.0), (10.0, 6.0))
    robot = StartState(0.1, -0.05, 0.05, 0.3)
    build = lambda s: plan_path(cells, s, LIMITS)   # noqa: E731
    finished = reference_along((10.0, 6.0), start_s=1.0)   # over at 120 s
    for current in (None, finished, Reference(finished.points, 0.0)):   # none, over, unknown start
        followed, ref = splice(current, 150.0, 0.5, RATE_HZ, build, robot)
        assert followed is ref and ref.start_s == 150.0
        assert (ref.points.x[0], ref.points.y[0], ref.points.yaw[0], ref.points.speed[0]) == pytest.approx(tuple(robot))
    with pytest.raises(ValueError, match='no odometry yet'):
        splice(None, 150.0, 0.5, RATE_HZ, build, None)


@pytest.mark.parametrize('xy, reason', [
    (np.zeros((0, 2)), 'plan is empty'),
    (np.array([[1.0, 2.0]]), 'plan has one pose'),
    (np.array([[0.0, 0.0], [1.0, math.nan], [2.0, 0.0]]), 'plan pose 1 is not finite'),
    (np.array([[1.0, 1.0]] * 5), 'all the same point'),
    (np.array([[0.0, 0.0], [1e300, 0.0]]), 'more than 1e+06 m from the origin'),
    (np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 0.01]]), 'reverses at (2.000, 0.000)'),
    (np.zeros((ps.MAX_PLAN_POSES + 1, 2)), 'more than the maximum 10000'),
    (np.column_stack((np.arange(3000) * 0.05, np.arange(3000) % 2 * 0.2)), 'more than 1000 corners'),
    (np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.12], [2.0, 0.12]]), 'below min_corner_radius_m'),
])
def test_bad_plans_are_refused_with_the_reason(xy, reason):
    with pytest.raises(ValueError, match=re.escape(reason)):
        plan_path(xy, AT_REST, LIMITS)


def test_duplicate_poses_inside_a_plan_are_one_point():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 0.0]])
    path = plan_path(xy, AT_REST, LIMITS)
    assert path.length_m == pytest.approx(2.0)


def test_a_plan_behind_a_moving_robot_is_refused():
    xy = np.array([[0.0, 0.0], [-3.0, 0.0]])
    with pytest.raises(ValueError, match='no path from the robot'):
        plan_path(xy, StartState(0.0, 0.0, 0.0, 1.0), LIMITS)


def path_msg(xy, frame='odom', pose_frame='odom'):
    msg = Path(header=Header(frame_id=frame))
    for x, y in xy:
        pose = PoseStamped(header=Header(frame_id=pose_frame))
        pose.pose.position.x, pose.pose.position.y, pose.pose.orientation.w = float(x), float(y), 1.0
        msg.poses.append(pose)
    return msg


def test_the_plan_message_is_decoded_from_its_bytes_and_checked():
    xy = plan(room_grid(), (0.0, 0.0), (2.0, 2.0))

    def decoded(msg):
        return plan_from_cdr(serialize_message(msg))

    stamped = path_msg(xy)
    stamped.header.stamp.sec, stamped.header.stamp.nanosec = 12, 500_000_000
    stamp_s, positions = decoded(stamped)
    assert stamp_s == 12.5
    np.testing.assert_array_equal(positions, xy)
    assert decoded(path_msg(xy, pose_frame=''))[1].shape == xy.shape
    mixed = path_msg(xy)
    mixed.poses[2].header.frame_id = ''                  # a mix of frame lengths
    np.testing.assert_array_equal(decoded(mixed)[1], xy)
    assert decoded(path_msg([]))[1].shape == (0, 2)
    with pytest.raises(ValueError, match="plan frame is 'map', expected the world frame 'odom'"):
        decoded(path_msg(xy, frame='map'))
    with pytest.raises(ValueError, match=r"plan poses are in frame\(s\) \['map'\]"):
        decoded(path_msg(xy, pose_frame='map'))
    bad = path_msg(xy)
    bad.poses[3].pose.orientation.z = math.inf
    with pytest.raises(ValueError, match='plan pose 3 is not finite'):
        decoded(bad)
    data = serialize_message(path_msg(xy))
    for broken, reason in ((data[:-8], 'plan message is truncated'), (b'\x01\x00', 'not little-endian CDR'),
                           (data[:12] + b'\xff\xff\xff\x7f' + data[16:], 'malformed string')):
        with pytest.raises(ValueError, match=reason):
            plan_from_cdr(broken)
    assert plan_pose_count(data) == len(xy) and plan_pose_count(b'\x00') is None


def test_a_plan_of_a_million_poses_is_refused_from_its_declared_count_without_reading_them():
    """The count is read from the sequence length: a 10^6-pose Path (80 MB; rclpy's deserialization took 28 s
    of CPU) is refused as it is, and so is a short buffer that only claims 10^6 poses."""
    million = path_to_cdr(discretise(make_trajectory('line', duration_s=9999.99), 100.0))
    assert plan_pose_count(million) == 1_000_000
    with pytest.raises(ValueError, match='plan has 1000000 poses, more than the maximum 10000'):
        plan_from_cdr(million)
    data = serialize_message(path_msg([(0.0, 0.0), (1.0, 0.0)]))
    claims = data[:24] + (1_000_000).to_bytes(4, 'little') + data[28:]
    assert plan_pose_count(claims) == 1_000_000
    with pytest.raises(ValueError, match='more than the maximum'):
        plan_from_cdr(claims)
    lying = data[:24] + (3).to_bytes(4, 'little') + data[28:]      # 3 poses declared, 2 sent
    with pytest.raises(ValueError, match='plan message is truncated'):
        plan_from_cdr(lying)


# --- the controller side: continuation or new run ---------------------------------------------------

def step_on_reference(sup, points, start_s, t):
    ref = interpolate(points, t - start_s)
    sup.set_odometry(t, PoseTwist(ref.x, ref.y, ref.yaw, ref.speed, ref.yaw_rate, 0.0))
    return sup.step(t)


def decoded(reference):
    """The reference as the controller gets it: through the message codec (stamps in nanoseconds)."""
    msg = trajectory_to_msg(reference.points, 'odom', reference.start_s)
    return points_from_cdr(serialize_message(msg))[1], msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def test_the_controller_keeps_its_adaptive_state_on_a_continuation_and_starts_afresh_on_a_new_run():
    robot = load_robot_params()
    sup = ControlSupervisor(TrackingController(robot, ControllerConfig(algorithm='afnndsc')))
    old = reference_along((10.0, 6.0))
    points, start = decoded(old)
    sup.set_trajectory(points, start)
    t = 104.0
    for k in range(400):   # 2 s of tracking at 200 Hz
        result = step_on_reference(sup, points, start, t + 0.005 * k)
    t += 0.005 * 400
    assert result.health.name == 'OK' and np.abs(sup.controller.weights).max() > 0
    here = interpolate(points, t - start)
    new_cells = plan(corridor_grid(), (here.x, here.y), (9.6, 3.0))
    _, spliced = splice(old, t, 0.5, RATE_HZ, lambda s: plan_path(new_cells, s, LIMITS), robot=None)
    new_points, new_start = decoded(spliced)
    assert new_start >= t + 0.5
    sup.intake = 'taking in a new trajectory'   # being decoded: the reference in use goes on meanwhile
    assert step_on_reference(sup, points, start, t).health.name == 'OK'
    sup.set_trajectory(new_points, new_start)
    # Until its stamp the new reference waits and the old one is tracked; it is taken at the first step
    # at or after the stamp, as a continuation.
    k = 1
    while t + 0.005 * k < new_start:
        weights = sup.controller.weights
        result = step_on_reference(sup, points, start, t + 0.005 * k)
        assert result.health.name == 'OK' and sup.waiting_start_s == new_start
        assert (sup.continuations, sup.new_runs) == (0, 1)      # the first reference was a new run
        k += 1
    t += 0.005 * k
    result = step_on_reference(sup, points, start, t)
    assert (sup.continuations, sup.new_runs) == (1, 1) and sup.waiting_start_s is None and sup.start_s == new_start
    assert result.health.name == 'OK' and np.abs(sup.controller.weights - weights).max() < 1e-3  # adapted on, not reset
    weights = sup.controller.weights
    # A reference that does not pass through the current one (here: the same one, restarted now) is a new run.
    sup.set_trajectory(new_points, t + 0.005)
    sup.set_odometry(t + 0.005, PoseTwist(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    sup.step(t + 0.005)
    assert (sup.continuations, sup.new_runs) == (1, 2)
    assert np.abs(sup.controller.weights).max() < np.abs(weights).max() / 10   # started afresh


def test_a_plan_counts_from_its_stamp_when_that_is_fresh_else_from_now():
    assert ps.plan_time(99.8, 100.0, 0.5) == 99.8          # the splice does not depend on delivery
    assert ps.plan_time(99.7, 100.0, 0.5) == 100.0         # older than half the lead time
    assert ps.plan_time(100.2, 100.0, 0.5) == 100.0        # from another clock's future
    assert ps.plan_time(0.0, 100.0, 0.5) == 100.0          # unstamped
    assert ps.plan_time(0.0, 0.0, 0.5) == 1e-9             # sim time 0: a stamp that is not "when received"
