"""Reference trajectories (docs/controllers.md §10), their dense form, interpolation and the message codec."""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from nav_msgs.msg import Path
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_control import trajectories as tr
from wmr_control.trajectories import (Circle, DenseSampler, Lemniscate, Line, WaypointPath, discretise, interpolate,
                                      load_waypoints, make_trajectory, sample_many, waypoints_from_flat,
                                      wrap_angle)
from wmr_control.trajectory_msgs_codec import (path_to_cdr, points_from_cdr, points_to_cdr, trajectory_to_msg,
                                               trajectory_to_path)


def decode(msg):
    """The controller's decode of a message: from its serialized bytes."""
    return points_from_cdr(serialize_message(msg))[1]

ANALYTIC = [Circle(), Line(), Lemniscate(), Circle(radius_m=2.0, period_s=10.0, centre_x_m=1.0),
            Lemniscate(amplitude_x_m=1.5, amplitude_y_m=3.0, period_s=13.0, centre_y_m=-2.0)]
PATH_LIMITS = dict(max_speed_m_s=1.0, max_accel_m_s2=0.5, max_lateral_accel_m_s2=0.8)


def wrapped_diff(a, b):
    return (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi


# --- analytic shapes -------------------------------------------------------------------------------

def test_circle_is_the_papers_reference():
    circle = make_trajectory('circle')
    assert circle.duration_s == 60.0
    for t in np.linspace(0, 60, 37):
        s = circle.sample(t)
        assert (s.x, s.y) == pytest.approx((5 * math.cos(math.pi * t / 15), 5 * math.sin(math.pi * t / 15)), abs=1e-12)
        assert wrap_angle(s.yaw - (math.pi * t / 15 + math.pi / 2)) == pytest.approx(0, abs=1e-12)
        assert (s.speed, s.yaw_rate, s.curvature) == pytest.approx((math.pi / 3, math.pi / 15, 0.2), rel=1e-12)


def test_line_is_the_spec_line():
    line = make_trajectory('line')
    phi = math.atan2(5, 3)
    assert line.duration_s == 30.0
    s = line.sample(12.5)
    assert (s.x, s.y, s.yaw, s.speed) == pytest.approx((12.5 * math.cos(phi), 1 + 12.5 * math.sin(phi), phi, 1.0))
    assert (s.yaw_rate, s.ax, s.ay, s.curvature) == (0.0, 0.0, 0.0, 0.0)


def test_lemniscate_matches_the_ranges_of_control_md():
    lem = make_trajectory('lemniscate')
    assert lem.duration_s == 40.0
    p = discretise(lem, 200)
    np.testing.assert_allclose(p.x, 4 * np.sin(np.pi * p.t / 10), atol=1e-12)
    np.testing.assert_allclose(p.y, 2 * np.sin(np.pi * p.t / 5), atol=1e-12)
    assert p.speed.min() == pytest.approx(0.8312, abs=1e-3) and p.speed.max() == pytest.approx(1.7772, abs=1e-3)
    assert np.abs(p.yaw_rate).max() == pytest.approx(0.996, abs=2e-3)
    assert np.abs(p.speed**2 * p.curvature).max() == pytest.approx(0.83, abs=2e-3)
    assert p.yaw[0] == pytest.approx(math.pi / 4, abs=1e-3)


@pytest.mark.parametrize('trajectory', ANALYTIC, ids=repr)
def test_analytic_derivatives_match_finite_differences(trajectory):
    h = 1e-5
    for t in np.linspace(0.01, trajectory.duration_s - 0.01, 23):
        before, s, after = (trajectory.sample(t + d) for d in (-h, 0.0, h))
        def rate(field):
            return (getattr(after, field) - getattr(before, field)) / (2 * h)

        assert (rate('x'), rate('y')) == pytest.approx((s.vx, s.vy), abs=1e-7)
        assert (rate('vx'), rate('vy')) == pytest.approx((s.ax, s.ay), abs=1e-7)
        assert wrap_angle(after.yaw - before.yaw) / (2 * h) == pytest.approx(s.yaw_rate, abs=1e-7)
        assert s.yaw == pytest.approx(math.atan2(s.vy, s.vx), abs=1e-15)
        assert s.speed == pytest.approx(math.hypot(s.vx, s.vy), rel=1e-15)
        assert s.yaw_rate == pytest.approx(s.speed * s.curvature, abs=1e-15)


# --- waypoint paths ---------------------------------------------------------------------------------

def turn_angles(waypoints):
    headings = [math.atan2(b[1] - a[1], b[0] - a[0]) for a, b in zip(waypoints, waypoints[1:])]
    return [wrap_angle(h1 - h0) for h0, h1 in zip(headings, headings[1:])]


def distance_to_polyline(point, x, y):
    """Distance from a point to the broken line through the samples (x, y)."""
    ax, ay, dx, dy = x[:-1], y[:-1], np.diff(x), np.diff(y)
    f = np.clip(((point[0] - ax) * dx + (point[1] - ay) * dy) / np.maximum(dx * dx + dy * dy, 1e-300), 0, 1)
    return np.hypot(ax + f * dx - point[0], ay + f * dy - point[1]).min()


def forward_backward_speed(s, curvature, v_max, a_max, a_lat, v_start, v_end):
    """The textbook discrete speed profile on the sample grid, to check the closed-form one against."""
    limit2 = np.minimum(v_max**2, a_lat / np.maximum(np.abs(curvature), 1e-12))
    v2 = limit2.copy()
    v2[0], v2[-1] = v_start**2, v_end**2
    ds = np.diff(s)
    for k in range(len(s) - 1):
        v2[k + 1] = min(v2[k + 1], v2[k] + 2 * a_max * ds[k])
    for k in range(len(s) - 2, -1, -1):
        v2[k] = min(v2[k], v2[k + 1] + 2 * a_max * ds[k])
    return np.sqrt(v2)


def assert_rates_are_derivatives(trajectory, p, h=1e-7, tol=2e-5):
    """velocity = d(position)/dt, acceleration = d(velocity)/dt, yaw_rate = d(yaw)/dt, accel along the
    path = d(speed)/dt, by one-sided differences at each sample time t (forward or backward: one of
    them stays inside a phase of constant longitudinal acceleration)."""
    t, end = p.t, trajectory.duration_s
    forward, backward = t + h <= end, t - h >= 0
    ahead, behind = sample_many(trajectory, t[forward] + h), sample_many(trajectory, t[backward] - h)
    tangential = p.ax * np.cos(p.yaw) + p.ay * np.sin(p.yaw)
    for value, rate in [('x', p.vx), ('y', p.vy), ('vx', p.ax), ('vy', p.ay), ('yaw', p.yaw_rate),
                        ('speed', tangential)]:
        error_ahead, error_behind = np.full(len(t), np.inf), np.full(len(t), np.inf)
        here = getattr(p, value)
        step_ahead = getattr(ahead, value) - here[forward]
        step_behind = here[backward] - getattr(behind, value)
        if value == 'yaw':
            step_ahead, step_behind = wrapped_diff(step_ahead, 0), wrapped_diff(step_behind, 0)
        error_ahead[forward] = np.abs(step_ahead / h - rate[forward])
        error_behind[backward] = np.abs(step_behind / h - rate[backward])
        assert np.minimum(error_ahead, error_behind).max() < tol, value


def check_waypoint_path(path, rate_hz=1000.0):
    """Every invariant a waypoint path must satisfy, checked on its dense samples."""
    p = discretise(path, rate_hz)
    dt = np.diff(p.t)
    r, a_max, a_lat = path.corner_radius_m, path.max_accel_m_s2, path.max_lateral_accel_m_s2
    wps = path.waypoints
    # Ends: at the first/last waypoint, at the given speeds, along the first/last leg.
    assert (p.x[0], p.y[0]) == pytest.approx(wps[0], abs=1e-9)
    assert (p.x[-1], p.y[-1]) == pytest.approx(wps[-1], abs=1e-9)
    assert p.speed[0] == pytest.approx(path.start_speed_m_s, abs=1e-9)
    assert p.speed[-1] == pytest.approx(path.end_speed_m_s, abs=1e-9)
    first_leg = math.atan2(wps[1][1] - wps[0][1], wps[1][0] - wps[0][0])
    assert wrap_angle(p.yaw[0] - first_leg) == pytest.approx(0, abs=1e-12)
    # Each corner is passed at r (1/cos(δ/2) - 1) from its waypoint, within r for turns up to 120°.
    # The pass is where the unwrapped heading is half-way through the turn (corners in order).
    heading = np.unwrap(p.yaw) - p.yaw[0] + first_leg
    leg_headings = first_leg + np.cumsum([0.0] + turn_angles(wps))
    k = 0
    for i, (waypoint, turn) in enumerate(zip(wps[1:-1], turn_angles(wps))):
        if abs(turn) < tr.COLLINEAR_TURN_RAD:  # straight through: the path runs over the waypoint
            assert distance_to_polyline(waypoint, p.x, p.y) < 1e-9
            continue
        half_way = (leg_headings[i] + leg_headings[i + 1]) / 2
        k += int(np.argmax(np.sign(turn) * (heading[k:] - half_way) >= 0))
        closest = distance_to_polyline(waypoint, p.x[max(k - 2, 0):k + 3], p.y[max(k - 2, 0):k + 3])
        assert closest == pytest.approx(r * (1 / math.cos(turn / 2) - 1), abs=1e-4)
        if abs(turn) <= math.radians(120):
            assert closest <= r + 1e-9
        k += int(np.argmax(np.abs(heading[k:] - leg_headings[i + 1]) < 1e-9))  # on to the next leg
    # Continuity of position and heading between samples (no jumps).
    assert np.all(np.hypot(np.diff(p.x), np.diff(p.y)) <= path.max_speed_m_s * dt + 1e-12)
    assert np.all(np.abs(wrapped_diff(p.yaw[1:], p.yaw[:-1])) <= path.max_speed_m_s * dt / r + 1e-12)
    # Limits: speed, lateral and longitudinal acceleration (sampled values and finite differences).
    assert p.speed.max() <= path.max_speed_m_s + 1e-12
    assert np.abs(p.speed**2 * p.curvature).max() <= a_lat * (1 + 1e-12)
    tangential = p.ax * np.cos(p.yaw) + p.ay * np.sin(p.yaw)
    lateral = -p.ax * np.sin(p.yaw) + p.ay * np.cos(p.yaw)
    assert np.abs(tangential).max() <= a_max * (1 + 1e-12)
    assert np.abs(np.diff(p.speed) / dt).max() <= a_max * (1 + 1e-9)
    np.testing.assert_allclose(lateral, p.speed**2 * p.curvature, atol=1e-12)
    np.testing.assert_allclose(p.yaw_rate, p.speed * p.curvature, atol=1e-15)
    np.testing.assert_allclose(p.vx, p.speed * np.cos(p.yaw), atol=1e-12)
    np.testing.assert_allclose(p.vy, p.speed * np.sin(p.yaw), atol=1e-12)
    # Each rate is the derivative of its value, on one side at least of every sample (the acceleration
    # steps between profile phases and at the ends of the fillets).
    assert_rates_are_derivatives(path, p)
    # The closed-form profile is the (fastest) forward/backward-pass profile.
    s = np.concatenate(([0.0], np.cumsum((p.speed[1:] + p.speed[:-1]) / 2 * dt)))
    assert s[-1] == pytest.approx(path.length_m, abs=3 * len(path.segments) * a_max / rate_hz**2)
    reference = forward_backward_speed(s, p.curvature, path.max_speed_m_s, a_max, a_lat,
                                       path.start_speed_m_s, path.end_speed_m_s)
    np.testing.assert_allclose(p.speed, reference, atol=3 * a_max / rate_hz)
    return p


@pytest.mark.parametrize('name', ['room', 'corridor'])
def test_room_and_corridor_paths_keep_every_invariant(name):
    path = make_trajectory(name)
    p = check_waypoint_path(path)
    arc_speed = math.sqrt(path.max_lateral_accel_m_s2 * path.corner_radius_m)
    on_arcs = p.curvature != 0
    assert p.speed[on_arcs].max() == pytest.approx(arc_speed, rel=1e-9)  # corners taken at the grip limit
    assert p.speed.min() == 0.0


def test_corridor_reaches_cruise_speed_and_takes_the_expected_time():
    path = make_trajectory('corridor')
    # 10 m + 6 m legs, a 90° fillet of 0.5 m: 16 - 1 + π/4 m; accelerations of 0.5 m/s² to 1 m/s and
    # down to 0.632 m/s for the arc, then back up and down to rest.
    assert path.length_m == pytest.approx(15 + math.pi / 4, abs=1e-12)
    p = discretise(path, 200)
    assert p.speed.max() == pytest.approx(1.0)
    v_arc = math.sqrt(0.4)
    ramp_time = 2 * (1 / 0.5) + 2 * ((1 - v_arc) / 0.5)
    ramp_distance = 2 * (1 / (2 * 0.5)) + 2 * ((1 - v_arc**2) / (2 * 0.5))
    expected = ramp_time + (path.length_m - math.pi / 4 - ramp_distance) / 1.0 + (math.pi / 4) / v_arc
    assert path.duration_s == pytest.approx(expected, rel=1e-12)


def test_flying_start_and_end_keep_the_reference_moving():
    path = WaypointPath([(0, 0), (4, 0), (4, 3), (8, 3)], start_speed_m_s=0.3, end_speed_m_s=0.5, **PATH_LIMITS)
    p = check_waypoint_path(path)
    assert p.speed.min() == pytest.approx(0.3)


def test_each_corner_can_have_its_own_radius_and_the_yaw_rate_step_can_be_limited():
    waypoints = [(0, 0), (4, 0), (4, 3), (8, 3)]
    path = WaypointPath(waypoints, corner_radius_m=[0.3, 1.0])
    arcs = [seg for seg in path.segments if seg.curvature != 0]
    assert [seg.curvature for seg in arcs] == pytest.approx([1 / 0.3, -1 / 1.0])
    assert [seg.speed_limit for seg in arcs] == pytest.approx([math.sqrt(0.8 * 0.3), math.sqrt(0.8 * 1.0)])
    with pytest.raises(ValueError, match='one radius per interior waypoint'):
        WaypointPath(waypoints, corner_radius_m=[0.3])
    with pytest.raises(ValueError, match=r'corner_radius_m\[1\] must be > 0'):
        WaypointPath(waypoints, corner_radius_m=[0.3, 0.0])
    # ω_d = vκ steps at each end of an arc: limited to 0.2 rad/s there, the junction speed is 0.2 r
    limited = WaypointPath(waypoints, corner_radius_m=[0.3, 1.0], max_yaw_rate_step_rad_s=0.2)
    p = discretise(limited, 1000.0)
    steps = np.abs(np.diff(p.yaw_rate))
    assert steps.max() <= 0.2 + 0.5 / 0.3 / 1000 and limited.duration_s > path.duration_s   # + a κ dt within a sample
    assert np.abs(np.diff(discretise(path, 1000.0).yaw_rate)).max() > 0.4


def test_collinear_waypoints_need_no_fillet():
    path = WaypointPath([(0, 0), (1, 1), (3, 3)], corner_radius_m=100.0)
    assert path.length_m == pytest.approx(3 * math.sqrt(2))
    assert all(seg.curvature == 0 for seg in path.segments)
    rounded = [(0.0, 0.0), (math.cos(1.0), math.sin(1.0)), (2 * math.cos(1.0), 2 * math.sin(1.0) + 1e-16)]
    assert all(seg.curvature == 0 for seg in WaypointPath(rounded).segments)  # no 1e-16 rad "corner"


@st.composite
def polylines(draw):
    """Random waypoint paths with turns below 150° and legs long enough for their fillets."""
    radius = draw(st.floats(0.1, 1.0))
    turn = st.one_of(st.just(0.0), st.floats(-2.6, -0.05), st.floats(0.05, 2.6))  # collinear or a real corner
    turns = [0.0] + draw(st.lists(turn, max_size=4)) + [0.0]  # none at the two ends
    headings = draw(st.floats(-math.pi, math.pi)) + np.cumsum(turns[:-1])
    points = [(draw(st.floats(-5, 5)), draw(st.floats(-5, 5)))]
    for i, heading in enumerate(headings):
        length = radius * (math.tan(abs(turns[i]) / 2) + math.tan(abs(turns[i + 1]) / 2)) + draw(st.floats(0.05, 3))
        points.append((points[-1][0] + length * math.cos(heading), points[-1][1] + length * math.sin(heading)))
    max_speed = draw(st.floats(0.2, 2.0))
    limits = dict(corner_radius_m=radius, max_speed_m_s=max_speed, max_accel_m_s2=draw(st.floats(0.2, 2.0)),
                  max_lateral_accel_m_s2=draw(st.floats(0.2, 3.0)),
                  start_speed_m_s=draw(st.sampled_from([0.0, 0.1 * max_speed])),
                  end_speed_m_s=draw(st.sampled_from([0.0, 0.1 * max_speed])))
    return points, limits


@settings(max_examples=20, deadline=None)
@given(polylines())
def test_random_waypoint_paths_keep_every_invariant(case):
    waypoints, limits = case
    try:
        path = WaypointPath(waypoints, **limits)
    except ValueError as error:  # a flying start or end that the limits cannot brake for in time
        assert limits['start_speed_m_s'] or limits['end_speed_m_s']
        assert 'too fast to brake' in str(error) or 'cannot be reached' in str(error)
        assume(False)
    check_waypoint_path(path, rate_hz=200.0)


def test_waypoint_file_and_parameter_override(tmp_path):
    file = tmp_path / 'square.yaml'
    file.write_text('/**:\n  ros__parameters:\n    waypoints: [0, 0, 3, 0, 3, 3]\n')
    assert load_waypoints(file) == [(0, 0), (3, 0), (3, 3)]
    from_file = make_trajectory(str(file), corner_radius_m=1.0)
    direct = WaypointPath([(0, 0), (3, 0), (3, 3)], corner_radius_m=1.0)
    assert from_file.sample(2.0) == direct.sample(2.0)
    overridden = make_trajectory('room', waypoints=[(0, 0), (3, 0), (3, 3)], corner_radius_m=1.0)
    assert overridden.duration_s == direct.duration_s
    assert make_trajectory('room').waypoints == tuple(waypoints_from_flat(
        [0, 0, 2, 0, 2, 2, -2, 2, -2, 0, 0, 0]))


# --- validation ------------------------------------------------------------------------------------

@pytest.mark.parametrize('build, reason', [
    (lambda: make_trajectory('square'), "unknown trajectory 'square'"),
    (lambda: make_trajectory('circle', bogus=1.0), "has no parameter.*bogus"),
    (lambda: make_trajectory('room', duration_s=5.0), "has no parameter.*duration_s"),
    (lambda: make_trajectory('/nonexistent/path.yaml'), 'no such waypoint file'),
    (lambda: Circle(radius_m=-1.0), 'radius_m must be >= 0.001'),
    (lambda: Circle(period_s=float('nan')), 'period_s must be finite'),
    (lambda: Circle(duration_s=0.0), 'duration_s must be > 0'),
    (lambda: Line(speed_m_s=-1.0), 'speed_m_s must be >= 0.001'),
    (lambda: Line(speed_m_s=True), 'speed_m_s must be a number'),
    (lambda: Line(heading_rad='north'), 'heading_rad must be a number'),
    (lambda: Lemniscate(amplitude_y_m=float('inf')), 'amplitude_y_m must be finite'),
    (lambda: WaypointPath([(0, 0)]), 'at least 2 waypoints'),
    (lambda: WaypointPath([(0, 0), (1, 0), (1, 0), (2, 0)]), 'waypoints 1 and 2 are the same point'),
    (lambda: WaypointPath([(0, 0), (1, float('nan'))]), r'waypoints\[1\].y must be finite'),
    # each of these four crashed the timing (IndexError: no phase; ZeroDivisionError: a cruise at 0 m/s)
    (lambda: WaypointPath([(0, 0), (1e-13, 0)]), r'waypoints 0 and 1 are the same point .* \(closer than 1e-06 m'),
    (lambda: WaypointPath([(0, 0), (1e300, 0)]), r'waypoints\[1\] .* is more than 1e\+06 m from the origin'),
    (lambda: WaypointPath([(-1e308, 0), (1e308, 0)]), r'waypoints\[0\] .* is more than 1e\+06 m'),
    (lambda: WaypointPath([(0, 0), (1, 0)], max_speed_m_s=1e-200), 'segment 0 would be driven at 0 m/s'),
    (lambda: WaypointPath([(0, 0), (1, 0, 0)]), r'waypoints\[1\] must be an \(x, y\) pair'),
    (lambda: WaypointPath([(0, 0), (1, 0), (0, 0)]), 'waypoint 1 .* reverses the direction'),
    (lambda: WaypointPath([(0, 0), (1, 0), (1, 1)], corner_radius_m=1.5), 'corner_radius_m = 1.5 m is too big'),
    (lambda: WaypointPath([(0, 0), (1, 0)], corner_radius_m=0.0), 'corner_radius_m must be > 0'),
    (lambda: WaypointPath([(0, 0), (1, 0)], max_speed_m_s=-1.0), 'max_speed_m_s must be > 0'),
    (lambda: WaypointPath([(0, 0), (1, 0)], start_speed_m_s=-0.1), 'start_speed_m_s must be >= 0'),
    (lambda: WaypointPath([(0, 0), (1, 0)], start_speed_m_s=2.0), 'start_speed_m_s = 2.0 exceeds'),
    (lambda: WaypointPath([(0, 0), (1, 0)], end_speed_m_s=1.0, max_accel_m_s2=0.1), 'cannot be reached'),
    (lambda: WaypointPath([(0, 0), (1, 0)], start_speed_m_s=1.0, max_accel_m_s2=0.1), 'too fast to brake'),
    (lambda: waypoints_from_flat([0.0, 0.0, 1.0]), 'even number of values'),
    (lambda: Circle().sample(60.5), 'outside the trajectory'),
    (lambda: Circle().sample(float('nan')), 't must be finite'),
    (lambda: discretise(Circle(), 0.0), 'rate_hz must be > 0'),
    (lambda: sample_many(Circle(), [1.0, 1.0]), 'strictly increasing'),
    (lambda: interpolate(discretise(Line(), 50), 30.01), 'outside the points'),
])
def test_bad_input_is_refused_with_the_reason(build, reason):
    with pytest.raises(ValueError, match=reason):
        build()


def test_the_longest_legs_and_the_slowest_limits_accepted_are_timed():
    """At the bounds just inside the refusals above: a finite, positive duration."""
    for path in (WaypointPath([(-1e6, -1e6), (1e6, 1e6)]), WaypointPath([(0, 0), (1e-6, 0)]),
                 WaypointPath([(0, 0), (1, 0), (1, 1)], max_speed_m_s=1e-150)):
        assert 0 < path.duration_s < math.inf


BAD_WAYPOINT_FILES = [   # (file name, content, the reason expected)
    ('not_yaml.yaml', b'/**:\n  ros__parameters:\n    waypoints: [0.0, 0.0,\n', 'not_yaml.yaml: not a YAML file'),  # was a traceback
    ('binary.yaml', b'\x00\xff\xfe', 'binary.yaml: not a YAML file'),
    ('scalar.yaml', b'/**:\n  ros__parameters: 5\n', 'must be a mapping'),
    ('flat.yaml', b'waypoints: [0, 0, 1, 0]\n', 'ros__parameters'),
    ('missing.yaml', b'/**:\n  ros__parameters:\n    corner_radius_m: 1.0\n', 'expected a "waypoints'),
]


@pytest.mark.parametrize('name, content, reason', BAD_WAYPOINT_FILES, ids=[case[0] for case in BAD_WAYPOINT_FILES])
def test_bad_waypoint_files_are_refused(tmp_path, name, content, reason):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(ValueError, match=reason):
        load_waypoints(path)


# --- dense points and interpolation -----------------------------------------------------------------

def test_discretise_covers_the_whole_trajectory_at_the_rate():
    p = discretise(Circle(), 100.0)
    assert len(p.t) == 6001 and p.t[0] == 0.0 and p.t[-1] == 60.0
    np.testing.assert_allclose(np.diff(p.t), 0.01, rtol=1e-9)
    p = discretise(make_trajectory('room'), 50.0)
    assert p.t[-1] == make_trajectory('room').duration_s and np.diff(p.t).max() <= 1 / 50


def circle_interpolation_error(rate_hz):
    circle = Circle()
    points = discretise(circle, rate_hz)
    times = np.linspace(0, 60, 20011)
    worst = 0.0
    for t in times:
        got, exact = interpolate(points, t), circle.sample(t)
        worst = max(worst, math.hypot(got.x - exact.x, got.y - exact.y))
        assert abs(wrap_angle(got.yaw - exact.yaw)) < 1e-12  # yaw is linear in t on the circle
    return worst


@pytest.mark.parametrize('rate_hz', [50.0, 100.0])
def test_linear_interpolation_error_on_the_papers_circle(rate_hz):
    # The chord of an arc ωΔt deviates R (ωΔt)²/8 at mid-interval: 2.74e-6 m at 100 points/s, but
    # 1.10e-5 m at 50/s, which does NOT meet the contract's "well under 1e-5 m" (docs/trajectories.md).
    bound = 5.0 * (math.pi / 15 / rate_hz) ** 2 / 8
    worst = circle_interpolation_error(rate_hz)
    assert worst == pytest.approx(bound, rel=0.01)
    assert (worst < 1e-5) == (rate_hz == 100.0)


def test_interpolation_returns_the_points_and_wraps_yaw_across_pi():
    circle = Circle()
    points = discretise(circle, 100.0)
    assert interpolate(points, 7.5) == tuple(col[750] for col in points)
    # Between 7.50 s (yaw = π) and 7.51 s (yaw ≈ -π + 0.0021) the yaw must stay near ±π, not pass 0.
    got = interpolate(points, 7.505)
    assert abs(wrap_angle(got.yaw - circle.sample(7.505).yaw)) < 1e-12
    assert abs(got.yaw) > 3.1


# --- message codec ----------------------------------------------------------------------------------

@pytest.mark.parametrize('name', ['circle', 'room'])
def test_message_round_trip_keeps_every_point(name):
    points = discretise(make_trajectory(name), 100.0)
    msg = trajectory_to_msg(points, 'odom', start_time_s=12.25)
    assert (msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec) == ('odom', 12, 250_000_000)
    assert list(msg.joint_names) == ['base_link'] and len(msg.points) == len(points.t)
    k = len(points.t) // 3
    point = msg.points[k]
    transform, velocity, acceleration = point.transforms[0], point.velocities[0], point.accelerations[0]
    assert (transform.translation.x, transform.translation.y, transform.translation.z) == (points.x[k], points.y[k], 0)
    q = transform.rotation
    assert (q.x, q.y, q.z, q.w) == pytest.approx((0, 0, math.sin(points.yaw[k] / 2), math.cos(points.yaw[k] / 2)))
    assert (velocity.linear.x, velocity.linear.y) == (points.vx[k], points.vy[k])
    assert velocity.angular.z == points.yaw_rate[k]
    assert (acceleration.linear.x, acceleration.linear.y) == (points.ax[k], points.ay[k])
    assert point.time_from_start.sec + point.time_from_start.nanosec * 1e-9 == pytest.approx(points.t[k], abs=1e-9)
    decoded = decode(deserialize_message(serialize_message(msg), MultiDOFJointTrajectory))
    np.testing.assert_allclose(decoded.t, points.t, atol=1e-9)
    for field in ('x', 'y', 'vx', 'vy', 'yaw_rate', 'ax', 'ay'):
        np.testing.assert_array_equal(getattr(decoded, field), getattr(points, field), err_msg=field)
    np.testing.assert_allclose(wrapped_diff(decoded.yaw, points.yaw), 0, atol=1e-14)
    np.testing.assert_allclose(decoded.speed, points.speed, atol=1e-14)
    np.testing.assert_allclose(decoded.curvature, points.curvature, atol=1e-12)
    path = trajectory_to_path(points, 'odom', start_time_s=12.25)
    assert len(path.poses) == len(points.t) and path.header.frame_id == 'odom'
    last = path.poses[-1]
    assert (last.pose.position.x, last.pose.position.y) == (points.x[-1], points.y[-1])
    assert last.header.stamp.sec + last.header.stamp.nanosec * 1e-9 == pytest.approx(12.25 + points.t[-1], abs=1e-9)


def test_message_with_a_bad_layout_is_refused():
    good = trajectory_to_msg(discretise(Line(duration_s=1.0), 50.0))
    assert good.header.stamp.sec == 0 and good.header.stamp.nanosec == 0
    with pytest.raises(ValueError, match="frame is 'map'"):
        decode(trajectory_to_msg(discretise(Line(duration_s=1.0), 50.0), frame_id='map'))
    msg = trajectory_to_msg(discretise(Line(duration_s=1.0), 50.0))
    msg.joint_names = ['base_footprint']
    with pytest.raises(ValueError, match='joint_names'):
        decode(msg)
    msg = trajectory_to_msg(discretise(Line(duration_s=1.0), 50.0))
    msg.points[3].accelerations = []
    with pytest.raises(ValueError, match='point 3 must have one transform'):
        decode(msg)
    msg = trajectory_to_msg(discretise(Line(duration_s=1.0), 50.0))
    msg.points[5].time_from_start = msg.points[4].time_from_start
    with pytest.raises(ValueError, match='strictly increasing'):
        decode(msg)
    msg = trajectory_to_msg(discretise(Line(duration_s=1.0), 50.0))
    msg.points = msg.points[:1]
    with pytest.raises(ValueError, match='at least 2 points'):
        decode(msg)
    with pytest.raises(ValueError, match='finite and >= 0'):
        trajectory_to_msg(discretise(Line(duration_s=1.0), 50.0), start_time_s=-1.0)


def test_sampler_moving_forward_back_and_jumping_gives_the_one_shot_samples():
    # The forward-moving index must land on the interval a fresh bisection finds, whatever the order.
    points = discretise(Circle(), 100.0)
    sampler = DenseSampler(points)
    times = [0.0, 0.004, 0.01, 0.013, 0.02, 0.0299, 5.0, 4.99, 4.995, 60.0, 59.995, 0.0, 30.0, 30.01, 30.02]
    for t in times:
        assert sampler.sample(t) == interpolate(points, t)
        x, y, yaw, speed, yaw_rate = sampler.pose_and_rates(t)
        exact = interpolate(points, t)
        assert (x, y, yaw, speed, yaw_rate) == (exact.x, exact.y, exact.yaw, exact.speed, exact.yaw_rate)
    with pytest.raises(ValueError, match='outside the points'):
        sampler.sample(-0.001)


# --- decoding from the serialized bytes (issue 10 item 9) -----------------------------------------

@pytest.mark.parametrize('frame_id', ['odom', 'map_frame'])   # the points start 4 or 0 bytes off 8-byte alignment
def test_the_cdr_decode_equals_the_encoded_points_at_either_alignment(frame_id):
    points = discretise(Circle(duration_s=2.0), 100.0)
    msg = trajectory_to_msg(points, frame_id=frame_id, start_time_s=12.5)
    stamp_ns, decoded = points_from_cdr(serialize_message(msg), frame_id=frame_id)
    assert stamp_ns == 12_500_000_000
    np.testing.assert_allclose(decoded.t, points.t, atol=1e-9)
    for field in ('x', 'y', 'vx', 'vy', 'yaw_rate', 'ax', 'ay'):
        np.testing.assert_array_equal(getattr(decoded, field), getattr(points, field), err_msg=field)
    np.testing.assert_allclose(wrapped_diff(decoded.yaw, points.yaw), 0, atol=1e-14)


def test_the_cdr_decode_refuses_too_many_points_and_truncated_or_foreign_bytes():
    raw = serialize_message(trajectory_to_msg(discretise(Line(duration_s=1.0), 50.0)))
    with pytest.raises(ValueError, match='51 points, more than max_trajectory_points 50'):
        points_from_cdr(raw, max_points=50)
    with pytest.raises(ValueError, match='truncated'):
        points_from_cdr(raw[:-100])
    with pytest.raises(ValueError, match='little-endian CDR'):
        points_from_cdr(b'\x00\x00\x00\x00' + raw[4:])
    for cut in range(4, 60):   # every cut through the header is a clear refusal, never a crash
        with pytest.raises(ValueError):
            points_from_cdr(raw[:cut])


@pytest.mark.parametrize('frame_id', ['odom', 'map_frame'])
def test_the_numpy_encoder_gives_rclpys_bytes(frame_id):
    points = discretise(Circle(duration_s=1.0), 100.0)
    encoded = points_to_cdr(points, frame_id, 3.25)   # rclpy reads it back as trajectory_to_msg's message
    assert deserialize_message(encoded, MultiDOFJointTrajectory) == trajectory_to_msg(points, frame_id, 3.25)
    assert len(encoded) == len(serialize_message(trajectory_to_msg(points, frame_id, 3.25)))


@pytest.mark.parametrize('frame_id', ['odom', 'map', 'a', 'map_frame', 'abcdefgh'])   # every padding after the strings
@pytest.mark.parametrize('start_time_s', [0.0, 12.25])
def test_the_numpy_path_encoder_gives_the_message_rclpy_serializes(frame_id, start_time_s):
    # rclpy leaves CDR padding bytes uninitialised, so the bytes are compared through its deserializer
    points = discretise(make_trajectory('room'), 100.0)
    encoded = path_to_cdr(points, frame_id, start_time_s)
    expected = trajectory_to_path(points, frame_id, start_time_s)
    assert deserialize_message(encoded, Path) == expected
    assert len(encoded) == len(serialize_message(expected))
