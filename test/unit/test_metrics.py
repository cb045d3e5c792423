"""Tracking metrics of docs/controllers.md §11 and the join of live samples by stamp."""
import math

import numpy as np
import pytest

from wmr_bringup.bag_analysis import _shares_clock, hold_measurements
from wmr_bringup.metrics import Run, compute_metrics, flip_fraction, interpolated_rows
from wmr_bringup.metrics import join_on_stamps


def run_with(errors_x, t=None, torque=None, lateral=0.0):
    n = len(errors_x)
    t = np.arange(n) * 0.01 if t is None else t
    zeros = np.zeros(n)
    torque = np.full(n, 0.5) if torque is None else torque
    return Run(t, np.asarray(errors_x, float), zeros, zeros + 0.1, zeros + 1.0, zeros + lateral,
               zeros, zeros, zeros, torque, torque * 0.5)


def test_window_maxima_rms_and_settling_time():
    errors = np.concatenate([np.linspace(2.0, 0.02, 100), np.full(100, 0.005) * np.sign(np.sin(np.arange(100)))])
    m = compute_metrics(run_with(errors), (1.0, 2.0))
    assert m.t_1cm_s == pytest.approx(0.99)          # last sample at or above 1 cm
    assert m.max_e_x_m == pytest.approx(0.005) and m.rms_e_x_m == pytest.approx(0.005, rel=0.01)
    assert m.max_e_theta_rad == pytest.approx(0.1) and m.max_e_y_m == 0.0
    assert m.max_e_chi_rad == pytest.approx(0.1)
    assert m.samples == 100                           # t = 1.00 … 1.99 s
    assert compute_metrics(run_with(np.full(50, 0.02)), (0.0, 0.4)).t_1cm_s == math.inf


def test_course_error_includes_the_slip_angle():
    m = compute_metrics(run_with(np.zeros(10), lateral=-0.1), (0.0, 0.09))
    assert m.max_e_chi_rad == pytest.approx(abs(0.1 + math.atan2(-0.1, 1.0)))


def test_torque_variation_and_chatter():
    smooth = np.linspace(0.0, 1.0, 101)
    m = compute_metrics(run_with(np.zeros(101), torque=smooth), (0.0, 1.0))
    assert m.torque_tv_nm_per_s == pytest.approx(1.0) and m.flip_fraction == 0.0
    assert m.peak_torque_run_nm == pytest.approx(1.0)
    chatter = np.tile([1.0, -1.0], 50)
    assert flip_fraction(chatter, 1e-4) == 1.0
    assert compute_metrics(run_with(np.zeros(100), torque=chatter), (0.0, 0.99)).flip_fraction == 1.0


def test_bad_runs_are_refused():
    with pytest.raises(ValueError, match='increasing'):
        compute_metrics(run_with([0.0, 0.0], t=np.array([0.0, 0.0])), (0, 1))
    with pytest.raises(ValueError, match='window'):
        compute_metrics(run_with(np.zeros(10)), (5.0, 6.0))


def test_join_keeps_only_complete_steps():
    measured = {0: (1, 2, 0.1, 1, 0), 5: (1.1, 2, 0.1, 1, 0), 10: (1.2, 2, 0.1, 1, 0)}
    reference = {0: (1, 2, 0.1), 5: (1, 2, 0.1), 10: (1, 2, 0.1)}
    command = {0: (0.1, 0.2), 10: (0.3, 0.4)}
    run = join_on_stamps(measured, reference, command)
    assert run.t.tolist() == [0.0, 1e-8] and run.x.tolist() == [1, 1.2] and run.torque_right.tolist() == [0.2, 0.4]
    with pytest.raises(ValueError, match='fewer than 2'):
        join_on_stamps(measured, reference, {0: (0.0, 0.0)})


def test_timer_stepped_bags_hold_the_newest_measurement():
    measured = {10: 'a', 20: 'b', 30: 'c'}
    assert hold_measurements(measured, [5, 10, 25, 40]) == {10: 'a', 25: 'b', 40: 'c'}


def test_a_truth_on_its_own_clock_is_interpolated_at_the_wanted_stamps():
    """mock_board's ground truth shares no stamp with the control steps: linear in x, y, v, η̇, yaw
    along the shorter arc across ±π; stamps outside its span are left out."""
    truth = {1000: (0.0, 1.0, math.pi - 0.1, 1.0, 0.01), 2000: (1.0, 3.0, -math.pi + 0.1, 2.0, 0.03),
             3000: (2.0, 3.0, -math.pi + 0.3, 2.0, 0.03)}
    rows = interpolated_rows(truth, [500, 1250, 2000, 2500, 3500])
    assert sorted(rows) == [1250, 2000, 2500]
    assert rows[1250] == pytest.approx((0.25, 1.5, math.pi - 0.05, 1.25, 0.015))
    assert rows[2000] == pytest.approx(truth[2000])
    assert rows[2500] == pytest.approx((1.5, 3.0, -math.pi + 0.2, 2.0, 0.03))
    assert interpolated_rows({1000: truth[1000]}, [1000]) == {}


def test_the_reference_is_rebuilt_from_the_trajectories_and_the_debug_samples():
    from wmr_bringup.metrics import rebuilt_reference
    from wmr_control.trajectories import DenseSampler, Line, discretise, make_trajectory

    circle, line = discretise(make_trajectory('circle', duration_s=10.0), 100), discretise(Line(), 100)
    period = 5_000_000
    stamps = list(range(0, 6_000_000_000, period))
    switch = 2_500_000_000                     # the line (stamped 2 s) taken at 2.5 s
    restart = 4_000_000_000                    # the circle again (zero stamp) from 4 s

    def pose(points, start_ns, stamp):
        return DenseSampler(points).pose_and_rates(stamp / 1e9 - start_ns / 1e9)[:3]

    truth = {s: pose(circle, 0, s) if s < switch else pose(line, 2_000_000_000, s) if s < restart
             else pose(circle, restart, s) for s in stamps}
    markers = {s: truth[s] for s in stamps[::10] + [switch, restart]}   # 20 Hz and each start
    markers[5_500_000_000] = (9.0, 9.0, 0.0)  # a sample no reference explains
    rows, unexplained = rebuilt_reference([(None, circle), (2_000_000_000, line), (None, circle)], markers, stamps)
    assert unexplained == 1
    assert all(rows[s] == truth[s] for s in stamps)
    # a single reference of known start needs no samples
    rows, _ = rebuilt_reference([(0, circle)], {}, stamps[:100])
    assert rows == {s: truth[s] for s in stamps[:100]}


def test_a_truth_on_its_own_clock_stays_interpolated_where_one_stamp_coincides_with_an_estimate():
    """bag_analysis joins mock_board's truth (its own 200 Hz clock) with the estimates by interpolation;
    one estimate stamped to the ns like a truth sample (it happened: 1 of 7124) had made it take the one
    shared stamp as the join and fail ('fewer than 2 estimates'). In lockstep every stamp is shared."""
    truth = {k * 5_000_000: (0.0,) * 5 for k in range(100)}
    own_clock = {k * 5_000_000 + 1_234_567: (0.0,) * 5 for k in range(99)}
    own_clock[40 * 5_000_000] = (0.0,) * 5                     # the coincidence
    assert not _shares_clock(truth, own_clock)
    assert _shares_clock(truth, {k * 5_000_000: (0.0,) * 5 for k in range(3, 90)})
