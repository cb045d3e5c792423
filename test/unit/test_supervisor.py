"""The controller's per-step decisions (supervisor.py): safety conditions, reference timing, state sources."""
import math

import numpy as np

import pytest

from wmr_common.health import Level
from wmr_control.model import load_robot_params
from wmr_control.geometry import PoseTwist
from wmr_control.supervisor import (
    NO_TRAJECTORY,
    ControlSupervisor,
    ImuSample,
    OdometryFrameRefused,
    SupervisorConfig,
    odometry_frame_problem,
)
from wmr_control.tracking import ControllerConfig, TrackingController
from wmr_control.trajectories import discretise, interpolate, make_trajectory

ROBOT = load_robot_params()
CIRCLE = discretise(make_trajectory('circle', duration_s=10.0), 100)
ON_START = PoseTwist(5.0, 0.0, math.pi / 2, math.pi / 3, math.pi / 15, -0.0067)   # on the circle, moving along it


def supervisor(**config):
    return ControlSupervisor(TrackingController(ROBOT, ControllerConfig(algorithm='afnndsc')), SupervisorConfig(**config))


def supervisor_with_reference(**config):
    sup = supervisor(**config)
    sup.set_trajectory(CIRCLE, 0.0)
    return sup


def tracking(sup, t0=0.0, steps=1, odometry=ON_START):
    result = None
    for k in range(steps):
        t = t0 + 0.005 * k
        sup.set_odometry(t, odometry)
        result = sup.step(t)
    return result


def test_zero_torque_with_the_reason_until_there_is_a_reference():
    sup = supervisor()
    sup.set_odometry(0.0, ON_START)
    result = sup.step(0.0)
    assert (result.torque_left_nm, result.torque_right_nm, result.health, result.reason) == (0.0, 0.0, Level.ERROR, NO_TRAJECTORY)
    sup.set_trajectory(CIRCLE, None)
    result = tracking(sup, 0.005)
    assert result.health == Level.OK and result.reason == '' and result.output.fault_reason == ''
    assert result.torque_left_nm != 0.0


def test_a_zero_stamp_reference_starts_at_the_first_step_after_it_arrives():
    sup = supervisor()
    sup.set_trajectory(CIRCLE, None)
    tracking(sup, 3.0)
    assert sup.start_s == 3.0
    result = tracking(sup, 3.5)
    assert result.reference.x == pytest.approx(5 * math.cos(math.pi * 0.5 / 15), abs=1e-5)


def test_a_future_start_waits_with_a_warning():
    sup = supervisor()
    sup.set_trajectory(CIRCLE, 2.0)
    result = tracking(sup, 1.5)
    assert result.health == Level.WARN and result.reason.startswith('trajectory starts in 0.500')
    assert tracking(sup, 2.0).health == Level.OK


def test_stale_or_missing_odometry_gives_zero_torque():
    sup = supervisor(odom_timeout_s=0.1)
    sup.set_trajectory(CIRCLE, 0.0)
    assert sup.step(0.0).reason == 'no odometry received yet'
    assert tracking(sup, 0.0, steps=3).health == Level.OK
    result = sup.step(0.2)
    assert result.health == Level.ERROR and result.reason.startswith('odometry is 0.190 s old')
    assert (result.torque_left_nm, result.torque_right_nm) == (0.0, 0.0)


def test_an_imu_once_seen_must_stay_fresh_and_its_gyro_is_the_yaw_rate():
    sup = supervisor(imu_timeout_s=0.05)
    sup.set_trajectory(CIRCLE, 0.0)
    sup.set_imu(0.0, ImuSample(0.25, 0.0, 0.3))
    result = tracking(sup, 0.0)
    assert result.health == Level.OK
    assert result.output.signals.s_omega_rad_s != tracking(supervisor_with_reference(), 0.0).output.signals.s_omega_rad_s
    result = tracking(sup, 0.1)
    assert result.health == Level.ERROR and result.reason.startswith('IMU is 0.100 s old')


def test_slip_source_imu_needs_an_imu_and_none_disables_compensation():
    sup = supervisor_with_reference(slip_source='imu')
    assert tracking(sup, 0.0).reason.startswith('IMU is never received')
    sup.set_imu(0.0, ImuSample(math.pi / 15, 0.0, math.pi ** 2 / 45))
    assert tracking(sup, 0.0).health == Level.OK
    # η̇ from odometry vs none: the slip angle estimate differs
    odom_source = tracking(supervisor_with_reference(slip_source='odom'), 0.0).output.signals.beta_bar_rad
    assert odom_source == pytest.approx(math.atan(-0.0067 * (math.pi / 3) / ((math.pi / 3) ** 2 + 0.01)), rel=1e-9)
    assert tracking(supervisor_with_reference(slip_source='none'), 0.0).output.signals.beta_bar_rad == 0.0


def test_estop_and_non_finite_odometry_zero_the_torque_and_tracking_restarts_afresh():
    sup = supervisor_with_reference()
    tracking(sup, 0.0, steps=50)
    assert sup.controller.weights.any()
    sup.estop = True
    result = tracking(sup, 0.25)
    assert result.reason == 'e-stop active' and result.torque_left_nm == 0.0
    assert not sup.controller.weights.any()          # adaptive state cleared: nothing integrates over the stop
    sup.estop = False
    bad = ON_START._replace(v=math.nan)
    result = tracking(sup, 0.26, odometry=bad)
    assert result.health == Level.ERROR and 'not finite' in result.reason
    assert tracking(sup, 0.27).health == Level.OK


def test_trajectory_end_stops_or_holds():
    stop = supervisor_with_reference(on_trajectory_end='stop')
    assert tracking(stop, 10.5).reason == 'trajectory finished'
    hold = supervisor_with_reference(on_trajectory_end='hold')
    result = tracking(hold, 10.5)
    assert result.health == Level.OK
    assert (result.reference.v, result.reference.omega) == (0.0, 0.0)
    assert result.reference.x == pytest.approx(CIRCLE.x[-1]) and result.reference.y == pytest.approx(CIRCLE.y[-1])


def test_reset_restarts_a_zero_stamp_reference():
    sup = supervisor()
    sup.set_trajectory(CIRCLE, None)
    tracking(sup, 1.0)
    sup.reset()
    tracking(sup, 4.0)
    assert sup.start_s == 4.0


@pytest.mark.parametrize('config, message', [
    ({'slip_source': 'gps'}, 'slip_source'), ({'on_trajectory_end': 'loop'}, 'on_trajectory_end'),
    ({'odom_timeout_s': 0.0}, 'odom_timeout_s'), ({'imu_timeout_s': math.inf}, 'imu_timeout_s')])
def test_bad_configuration_is_refused(config, message):
    with pytest.raises(ValueError, match=message):
        SupervisorConfig(**config)


# --- stamps from the future, staleness from arrival (issue 10 item 2) ---------------------------

def test_a_message_stamped_beyond_the_tolerance_ahead_is_refused_and_silence_still_stops():
    sup = supervisor_with_reference(future_stamp_tolerance_s=0.05)
    assert tracking(sup, 0.0).health == Level.OK
    with pytest.raises(ValueError, match='stamped 3600.000 s ahead'):
        sup.set_odometry(3600.005, ON_START, received_s=0.005)     # one message an hour ahead
    assert sup.refused_future_stamps == 1
    result = sup.step(0.2)                                         # then silence
    assert (result.torque_left_nm, result.torque_right_nm, result.health) == (0.0, 0.0, Level.ERROR)
    assert result.reason.startswith('odometry is 0.200 s old')
    with pytest.raises(ValueError, match='IMU stamped'):
        sup.set_imu(10.0, ImuSample(0.2, 0.0, 0.0), received_s=0.2)
    assert sup.refused_future_stamps == 2


# --- the odometry's frame (docs/interfaces.md "Controller inputs") -----------------------------

def test_odometry_is_tracked_only_in_the_references_frame_and_an_empty_frame_is_malformed():
    assert odometry_frame_problem('map', 'map') == ''
    assert odometry_frame_problem('odom', 'map') == \
        "odometry in frame 'odom', the reference in 'map': refused (a remapping to the wrong source?)"
    assert odometry_frame_problem('', 'odom') == "odometry without a frame_id (the reference is in 'odom'): refused"
    with pytest.raises(ValueError, match='world_frame'):
        SupervisorConfig(world_frame='')


def test_odometry_in_another_frame_commands_zero_torque_with_the_reason_until_the_right_frame_returns():
    """A fresh estimate in `odom` against a reference in `map` stops the robot at once (the odometry taken
    before it is not used meanwhile) and counts; odometry in `map` again tracks again."""
    sup = supervisor_with_reference(world_frame='map')
    sup.set_odometry(0.0, ON_START, frame_id='map')
    assert sup.step(0.0).health == Level.OK
    for k, frame in enumerate(('odom', '')):
        t = 0.005 * (k + 1)
        with pytest.raises(OdometryFrameRefused, match='refused'):
            sup.set_odometry(t, ON_START, frame_id=frame)
        result = sup.step(t)
        assert (result.torque_left_nm, result.torque_right_nm, result.health) == (0.0, 0.0, Level.ERROR)
        assert result.reason == odometry_frame_problem(frame, 'map')
    assert sup.refused_odometry_frames == 2
    sup.set_odometry(0.015, ON_START, frame_id='map')
    result = sup.step(0.015)
    assert result.health == Level.OK and result.torque_left_nm != 0.0


def test_staleness_counts_from_arrival_as_well_as_from_the_stamp():
    sup = supervisor_with_reference(odom_timeout_s=0.1, imu_timeout_s=0.1, future_stamp_tolerance_s=0.05,
                                    max_tracking_error_m=5.0)   # the robot stands still while the reference moves
    assert tracking(sup, 0.0).health == Level.OK
    sup.set_odometry(1.04, ON_START, received_s=1.0)   # 40 ms ahead: within the tolerance, accepted
    assert sup.step(1.0).health == Level.OK
    result = sup.step(1.11)                            # 70 ms after its stamp, 110 ms after it arrived
    assert result.health == Level.ERROR and 'odometry' in result.reason and '0.110 s old' in result.reason
    sup.set_odometry(1.2, ON_START, received_s=1.2)
    sup.set_imu(1.24, ImuSample(math.pi / 15, 0.0, 0.0), received_s=1.2)
    assert sup.step(1.2).health == Level.OK
    sup.set_odometry(1.31, ON_START, received_s=1.31)
    result = sup.step(1.31)
    assert result.health == Level.ERROR and result.reason.startswith('IMU is 0.110 s old')


# --- reference plausibility and the tracking-error limit (issue 10 item 10) -----------------------

LIMITS = {'reference_max_speed_m_s': 3.2, 'reference_max_acceleration_m_s2': 4.8}


def _with(points, **arrays):
    return points._replace(**{name: np.asarray(value, dtype=float) for name, value in arrays.items()})


@pytest.mark.parametrize('change, reason', [
    (lambda p: _with(p, x=np.where(p.t >= 5.0, p.x + 1000.0, p.x)), 'jumps'),
    (lambda p: _with(p, vx=p.vx * 5), 'speed'),
    (lambda p: _with(p, ax=p.ax + 10.0), 'acceleration'),
])
def test_an_implausible_reference_is_refused_at_reception_with_the_reason(change, reason):
    sup = supervisor_with_reference(**LIMITS)
    with pytest.raises(ValueError, match=reason):
        sup.set_trajectory(change(CIRCLE), 0.0)
    assert tracking(sup, 0.0).health == Level.OK          # the previous reference stays in use


def test_every_built_in_trajectory_is_plausible():
    from wmr_control.trajectories import TRAJECTORY_NAMES
    sup = supervisor(**LIMITS)
    for name in TRAJECTORY_NAMES:
        sup.set_trajectory(discretise(make_trajectory(name), 100), 0.0)


def _on_reference(t):
    """Odometry exactly on the circle's reference at t."""
    ref = interpolate(CIRCLE, t)
    return PoseTwist(ref.x, ref.y, ref.yaw, ref.speed, ref.yaw_rate, 0.0)


def test_a_tracking_error_beyond_the_limit_stops_with_an_error_until_a_new_reference():
    sup = supervisor_with_reference(max_tracking_error_m=1.0)
    for k in range(250):                                    # 1.25 s on the reference: captured
        assert tracking(sup, 0.005 * k, odometry=_on_reference(0.005 * k)).health == Level.OK
    away = _on_reference(1.25)._replace(x=_on_reference(1.25).x + 1.5)   # 1.5 m off (slip, a stuck wheel)
    result = tracking(sup, 1.25, odometry=away)
    assert (result.torque_left_nm, result.torque_right_nm, result.health) == (0.0, 0.0, Level.ERROR)
    assert result.reason.startswith('tracking error 1.5') and 'beyond 1.000 m' in result.reason
    latched = tracking(sup, 1.3, odometry=_on_reference(1.3))
    assert latched.reason.startswith('tracking error') and latched.reference is not None   # still published
    sup.set_trajectory(CIRCLE, None)
    assert tracking(sup, 1.4, odometry=ON_START).health == Level.OK


def test_a_start_at_rest_may_lag_the_reference_by_up_to_the_limit_more():
    sup = supervisor_with_reference(max_tracking_error_m=1.0)
    half_off = ON_START._replace(x=ON_START.x + 0.5)
    assert tracking(sup, 0.0, odometry=half_off).health == Level.OK
    lagging = ON_START._replace(x=ON_START.x + 1.8)           # within max(0.5, 1) + 1 = 2 m
    assert tracking(sup, 0.005, odometry=lagging).health == Level.OK
    assert tracking(sup, 0.01, odometry=ON_START._replace(x=ON_START.x + 2.2)).reason.startswith('tracking error')


def test_a_capture_from_afar_is_allowed_while_the_error_does_not_grow():
    sup = supervisor_with_reference(max_tracking_error_m=1.0)
    far = ON_START._replace(x=0.0, y=0.0, yaw=0.0)           # the paper's start: 5 m from the reference
    assert tracking(sup, 0.0, steps=5, odometry=far).health == Level.OK
    farther = far._replace(x=-1.5)
    assert tracking(sup, 0.03, odometry=farther).reason.startswith('tracking error')


def test_a_timer_step_moves_the_odometry_on_to_its_own_time_so_a_jittering_age_makes_no_chatter():
    """docs/estimation.md §6.1: a timer-stepped controller takes the latest odometry (an estimate) some ms
    old, by an age that jitters with the executors. The state is moved on by its own twist to the step's
    time: the torques are those of odometry stamped at the step (before, v × age, 2-12 mm here, entered the
    position error and the torques jumped from step to step)."""
    fresh, late = supervisor_with_reference(), supervisor_with_reference()
    worst = 0.0
    for k in range(400):                                   # 2 s on the circle, the robot on the reference
        t = 0.05 + 0.005 * k
        age = 0.002 if k % 2 else 0.012                    # the estimate's age at the step, jittering
        fresh.set_odometry(t, _on_reference(t))
        late.set_odometry(t - age, _on_reference(t - age), received_s=t - age + 0.001)
        a, b = fresh.step(t), late.step(t)
        assert a.health == b.health == Level.OK
        worst = max(worst, abs(a.torque_left_nm - b.torque_left_nm), abs(a.torque_right_nm - b.torque_right_nm))
    assert worst < 0.02, worst                             # N m (without moving it on: 2.4)
