"""`state_estimator` node: the filter of wmr_control.estimation on the ROS graph (docs/estimation.md §6).

Consumes `odom` (wheel odometry), `imu/data` and `localization/pose` (optional late fixes);
publishes `odometry/filtered` (pose of A in the world frame, twist with linear.y = η̇, covariances) and
`diagnostics` (interfaces.md "State estimation"). Lockstep: the estimate of t_k is published once
`odom` of t_k and, with `use_imu`, `imu/data` of t_k are in, whichever came first; fixes are queued
on arrival and applied at their stamps (`estimator.fix_hold_s` makes that deterministic in lockstep).
Every input is checked; a refused one is counted with its reason and never reaches the filter.
`odom`, `imu/data` and `localization/pose` are taken and `odometry/filtered` is given as serialized
bytes (wmr_common/cdr_messages.py): rclpy's conversion of those messages to Python objects and back cost
most of the node's CPU (docs/robot.md §6), and a malformed message is then refused with the decoder's
reason and counted instead of dropped by rclpy unseen.
"""
from __future__ import annotations

import math
import sys
from collections import deque
from typing import NamedTuple

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Imu

from wmr_common import diagnostics
from wmr_common.cdr_messages import (ImuFields, OdometryEncoder, OdometryFields, PoseWithCovarianceFields, imu_from_cdr,
                                      odometry_from_cdr, pose_with_covariance_from_cdr)
from wmr_common.node_runtime import clock_reader, run_nodes
from wmr_common.parameters import BOOL, FLOAT, FLOAT_LIST, STR, Param, Schema, group_values
from wmr_common.qos_report import IncompatibleQos
from wmr_common.ros_params import NodeParameters
from wmr_common.ros_time import NS_PER_S
from wmr_control.estimation.config import ESTIMATOR_PARAMETERS, EstimatorConfig
from wmr_control.estimation.filter import StateEstimator
from wmr_control.estimation.inputs import ImuInput, OdometryInput, PoseFix, check_imu, check_odometry
from wmr_control.geometry import check_unit_quaternion, quaternion_to_yaw, yaw_to_quaternion
from wmr_control.model import ROBOT_PARAMETERS, RobotParams

UNKNOWN_VARIANCE = 1e6          # covariance of the components the filter does not estimate (z, roll, pitch)
FUTURE_TOLERANCE_S = 0.5        # real time: a stamp further ahead of the node clock is refused
PENDING_STEPS = 50              # lockstep: odometry/IMU stamps kept while waiting for the partner
MAX_HALF_PERIOD_NS = 25_000_000  # real time: a step takes IMU samples at most this far from its stamp (§3.5)
REFUSED_IN_A_ROW = 10           # diagnostics: this many samples refused in a row (or every one so far) say so


def roll_pitch_of(x: float, y: float, z: float, w: float) -> tuple[float, float]:
    """Roll and pitch (ZYX Euler) of the unit quaternion (x, y, z, w); ValueError for one that is not a rotation."""
    check_unit_quaternion(x, y, z, w)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch


class UnknownCovariance(NamedTuple):
    """The variances used where a message's covariance is 0, ROS's "unknown" (docs/estimation.md §3.5)."""

    var_v: float
    var_omega: float
    var_gyro: float
    var_accel: float
    var_fix: tuple[float, float, float]     # x, y, yaw


def odometry_input(msg: OdometryFields, unknown: UnknownCovariance) -> tuple[OdometryInput, bool]:
    """The filter's sample and whether a twist variance was 0 (unknown: the documented default used);
    ValueError for an orientation that is not a unit quaternion."""
    c = msg.twist_covariance
    var_v, var_omega = c[0], c[35]
    defaulted = var_v == 0 or var_omega == 0
    if defaulted:
        var_v, var_omega = var_v or unknown.var_v, var_omega or unknown.var_omega
    return OdometryInput(msg.x, msg.y, quaternion_to_yaw(msg.qx, msg.qy, msg.qz, msg.qw), msg.linear_x, msg.angular_z,
                         var_v, var_omega), defaulted


def imu_input(msg: ImuFields, unknown: UnknownCovariance) -> tuple[ImuInput | str, bool, str]:
    """The filter's sample (or why it cannot be one), whether a variance was 0 (unknown: default used) and
    why its attitude was ignored ('' if it was not).

    sensor_msgs/Imu: covariance[0] = -1 means "no estimate" of that quantity: without an attitude the
    filter levels with the standstill tilt (§3.3); without a gyro or an accelerometer the sample is refused.
    An attitude that is not a unit quaternion (a driver that zeroes the orientation it does not estimate
    without setting covariance[0] = -1) is no estimate either: ignored, the gyro and accelerometer kept."""
    if msg.angular_velocity_covariance[0] == -1 or msg.linear_acceleration_covariance[0] == -1:
        return ('IMU reports no angular velocity or no linear acceleration (covariance[0] = -1): set use_imu false',
                False, '')
    has_attitude = msg.orientation_covariance[0] >= 0   # -1: no orientation estimate (sensor_msgs/Imu)
    lac = msg.linear_acceleration_covariance
    var_gyro, var_accel = msg.angular_velocity_covariance[8], max(lac[0], lac[4])
    defaulted = var_gyro == 0 or var_accel == 0
    if defaulted:
        var_gyro, var_accel = var_gyro or unknown.var_gyro, var_accel or unknown.var_accel
    attitude, attitude_problem = None, ''
    if has_attitude:
        try:
            attitude = roll_pitch_of(msg.qx, msg.qy, msg.qz, msg.qw)
        except ValueError as error:
            attitude_problem = str(error)
    return ImuInput((msg.gyro_x, msg.gyro_y, msg.gyro_z), (msg.accel_x, msg.accel_y, msg.accel_z), attitude,
                    var_gyro, var_accel), defaulted, attitude_problem


_FIX_BLOCK = (0, 1, 5, 6, 7, 11, 30, 31, 35)    # (x, y, yaw) rows and columns of the 6×6 pose covariance


def pose_fix(msg: PoseWithCovarianceFields, unknown: UnknownCovariance) -> tuple[PoseFix, bool]:
    """The filter's fix and whether an axis's variance was unknown (0 with its whole row 0): the default used;
    ValueError for an orientation that is not a unit quaternion."""
    c = msg.covariance
    cov = [c[i] for i in _FIX_BLOCK]
    defaulted = False
    for axis in range(3):
        if all(cov[3 * axis + j] == 0 for j in range(3)):
            cov[4 * axis] = unknown.var_fix[axis]
            defaulted = True
    return PoseFix(msg.x, msg.y, quaternion_to_yaw(msg.qx, msg.qy, msg.qz, msg.qw), tuple(cov)), defaulted


FRAMES = ('world_frame', 'base_frame', 'imu_frame')


def _check_frames(values: dict) -> None:
    for name in (*FRAMES, 'odom_frame'):
        if values[name].startswith('/') or ' ' in values[name]:
            raise ValueError(f'{name} must be a frame id without a leading slash or spaces, got {values[name]!r}')


def estimator_config(values: dict) -> EstimatorConfig:
    """EstimatorConfig from the `estimator.` parameter values."""
    return EstimatorConfig(**group_values(values, 'estimator.'))


def robot_params(values: dict) -> RobotParams:
    return RobotParams(**group_values(values, 'robot.'))


PARAMETERS = Schema('state_estimator', (
    Param('world_frame', STR, 'odom', "frame of the fixes and the estimate ('map' for a localiser in map, §3.5)",
          non_empty=True),
    Param('odom_frame', STR, 'odom', 'frame_id of the wheel odometry (REP-105 odom; may differ from world_frame, §3.5)',
          non_empty=True),
    Param('base_frame', STR, 'base_link', 'body frame (child of the estimate)', non_empty=True),
    Param('imu_frame', STR, 'imu_link', 'frame_id of imu/data', non_empty=True),
    Param('use_imu', BOOL, True, 'fuse imu/data (and in lockstep wait for the IMU sample of each step, §3.5)'),
    Param('publish_after_rest_s', FLOAT, 0.0, 'odometry/filtered only once the robot has stood still this long, '
          'the standstill calibration done (the controller, without an estimate, holds it still meanwhile); '
          'again after a new run. 0: from the first step (lockstep: the simulator waits for every answer). '
          'robot.launch.py and mock_hardware.launch.py: 1 s (docs/estimation.md §5)', 's', ge=0, le=60.0),
    Param('silence_timeout_s', FLOAT, 0.2, 'an input older than this is reported silent', 's', gt=0, le=60.0),
    Param('diagnostics_period_s', FLOAT, 1.0, 'wall period of diagnostics', 's', gt=0, le=60.0),
    Param('imu_wait_s', FLOAT, 0.5, 'sim time: wall wait for the IMU sample stamped like an odometry sample, while the '
          'IMU is stamped like odom (§3.5)', 's', gt=0, le=60.0),
    Param('unknown_covariance.odom_twist', FLOAT_LIST, (1e-3, 1e-3), 'variances [v m²/s², ω rad²/s²] used where the '
          'odom twist covariance is 0 (ROS: unknown); hw_bridge\'s default', length=2, gt=0, le=1e6),
    Param('unknown_covariance.gyro_rad2_s2', FLOAT, 1e-5, 'gyro z variance used where imu/data\'s is 0 (unknown); '
          'the accelerometer\'s: estimator.accel_noise_m_s2 squared', 'rad²/s²', gt=0, le=1e6),
    Param('unknown_covariance.fix', FLOAT_LIST, (2.5e-3, 2.5e-3, 2.5e-3), 'variances [x m², y m², yaw rad²] used '
          'where a fix\'s covariance row is 0 (unknown)', length=3, gt=0, le=1e6),
    *ESTIMATOR_PARAMETERS,
    *ROBOT_PARAMETERS,
), checks=(_check_frames, estimator_config, robot_params))
"""The state estimator's parameters (docs/estimation.md §6), all fixed at start-up."""


class StateEstimatorNode(Node):
    """Thin adapter from the sensor topics to StateEstimator."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('state_estimator', **node_kwargs)
        self.parameters = NodeParameters(self, PARAMETERS)
        values = self.parameters.values
        self.sim_time = bool(self.get_parameter('use_sim_time').value)
        self.world_frame, self.base_frame, self.imu_frame = (values[name] for name in FRAMES)
        self.odom_frame = values['odom_frame']
        self.use_imu = values['use_imu']
        self.silence_s = values['silence_timeout_s']
        self.imu_wait_ns = round(values['imu_wait_s'] * NS_PER_S)
        self.unknown = UnknownCovariance(*values['unknown_covariance.odom_twist'], values['unknown_covariance.gyro_rad2_s2'],
                                         values['estimator.accel_noise_m_s2'] ** 2, tuple(values['unknown_covariance.fix']))
        period = values['diagnostics_period_s']
        robot, config = robot_params(values), estimator_config(values)
        self.history_ns = round(config.history_s * NS_PER_S)
        self.filter = StateEstimator(robot, config)

        self.refused = {'odom': 0, 'imu': 0, 'fix': 0}
        self.reasons = {'odom': '', 'imu': '', 'fix': ''}
        self.defaulted = {'odom': 0, 'imu': 0, 'fix': 0}     # messages whose covariance was unknown (0)
        self.imu_waits_expired = 0
        self.attitudes_ignored = 0     # IMU samples whose orientation was not a unit quaternion (attitude ignored)
        self.published = 0
        self.publish_after_rest_s = values['publish_after_rest_s']
        self.held = 0                 # estimates not published: the robot not yet at rest for publish_after_rest_s
        self._holding = self.publish_after_rest_s > 0
        self._odom: dict[int, OdometryInput] = {}
        self._odom_arrival_ns: dict[int, int] = {}        # steady-clock ns at which each waiting odom came
        self._imu: dict[int, ImuInput | None] = {}        # None: an IMU sample of that stamp came and was refused
        # sim time: whether the IMU is stamped like odom (then the step of t waits for the IMU of t, §3.5)
        self._imu_like_odom = True
        self._newest_imu_ns: int | None = None
        self._recent_odom_ns: deque[int] = deque(maxlen=PENDING_STEPS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # read on every input: integer ns without an rclpy Time per read (docs/robot.md §6)
        self._now_ns, self._steady_ns = clock_reader(self.get_clock()), clock_reader(self._steady)
        self._last_ns = {'odom': None, 'imu': None, 'fix': None}      # node-clock ns of the last arrival
        self._refused_run = {'odom': 0, 'imu': 0}       # samples refused in a row (diagnostics)
        self._accepted_any = {'odom': False, 'imu': False}
        self._answered: tuple[int, bytes] | None = None   # (stamp, serialized estimate) of the last step
        self._previous_step_ns: int | None = None         # stamp of the last step (real time: the IMU's reach)
        self.encoder = OdometryEncoder(self.world_frame, self.base_frame)
        reliable = QoSProfile(depth=10)
        self.pub = self.create_publisher(Odometry, 'odometry/filtered', reliable)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', reliable)
        # inputs a publisher's QoS cannot reach are counted and reported (wmr_common/qos_report.py)
        self.incompatible_qos = IncompatibleQos(self)
        inputs = [(Odometry, 'odom', self._on_odom, qos_profile_sensor_data)]
        if self.use_imu:
            inputs.append((Imu, 'imu/data', self._on_imu, qos_profile_sensor_data))
        inputs.append((PoseWithCovarianceStamped, 'localization/pose', self._on_fix, reliable))
        for msg_type, topic, callback, qos in inputs:
            self.create_subscription(msg_type, topic, callback, qos, raw=True,
                                     event_callbacks=self.incompatible_qos.callbacks(topic, qos))
        self.create_timer(period, self._publish_diagnostics, clock=self._steady)
        if self.use_imu and self.sim_time:
            self.create_timer(min(0.05, values['imu_wait_s'] / 2), self._step_waiting, clock=self._steady)

    # --- inputs -------------------------------------------------------------------------------

    def _refuse(self, source: str, reason: str) -> None:
        self.refused[source] += 1
        if source in self._refused_run:
            self._refused_run[source] += 1
        self.reasons[source] = reason
        self.get_logger().warning(f'{source} refused: {reason}', throttle_duration_sec=5.0)

    def _default_used(self, source: str) -> None:
        if not self.defaulted[source]:
            self.get_logger().warning(f'{source}: covariance 0 (unknown, ROS convention): using the defaults of '
                                      f'unknown_covariance.* (docs/estimation.md §3.5); counted in diagnostics')
        self.defaulted[source] += 1

    def _stamp_problem(self, stamp_ns: int, now_ns: int) -> str:
        """'' or why a stamp is refused; now_ns: the node clock at the arrival."""
        if stamp_ns <= 0 and not self.sim_time:
            return 'stamp is zero'
        if not self.sim_time:
            ahead = (stamp_ns - now_ns) / NS_PER_S
            if ahead > FUTURE_TOLERANCE_S:
                return f'stamp is {ahead:.3f} s in the future'
        return ''

    def _on_odom(self, serialized: bytes) -> None:
        self._last_ns['odom'] = now_ns = self._now_ns()
        try:
            msg = odometry_from_cdr(serialized)
        except ValueError as error:
            return self._refuse('odom', str(error))
        stamp_ns = msg.stamp_ns
        if msg.frame_id != self.odom_frame or msg.child_frame_id != self.base_frame:
            return self._refuse('odom', f'frames {msg.frame_id!r} -> {msg.child_frame_id!r}, '
                                        f'expected {self.odom_frame!r} -> {self.base_frame!r}')
        problem = self._stamp_problem(stamp_ns, now_ns)
        if problem:
            return self._refuse('odom', problem)
        if self._answered is not None and stamp_ns == self._answered[0]:
            self.pub.publish(self._answered[1])     # a resent step: the same answer
            return
        if self._answered is not None and stamp_ns < self._answered[0] - self.history_ns:
            self._new_run()
        try:
            sample, defaulted = odometry_input(msg, self.unknown)
        except ValueError as error:
            return self._refuse('odom', str(error))
        reason = check_odometry(sample)
        if reason:
            return self._refuse('odom', reason)
        if defaulted:
            self._default_used('odom')
        self._refused_run['odom'], self._accepted_any['odom'] = 0, True
        if self.use_imu and self.sim_time:
            if stamp_ns not in self._odom:      # (a resend while waiting does not restart the wait)
                self._odom_arrival_ns[stamp_ns] = self._steady_ns()
                self._recent_odom_ns.append(stamp_ns)
                newest_imu = self._newest_imu_ns
                if newest_imu is not None and newest_imu > stamp_ns and stamp_ns not in self._imu:
                    self._imu_like_odom = False     # the IMU passed this stamp without a sample at it
            self._odom[stamp_ns] = sample
            return self._step_waiting()
        self._odom[stamp_ns] = sample
        if self.use_imu:
            return self._step_held()
        self._step(stamp_ns)

    def _on_imu(self, serialized: bytes) -> None:
        self._last_ns['imu'] = now_ns = self._now_ns()
        try:
            msg = imu_from_cdr(serialized)
        except ValueError as error:
            return self._refuse('imu', str(error))
        stamp_ns = msg.stamp_ns
        sample, defaulted = None, False
        if msg.frame_id != self.imu_frame:
            reason = f'frame {msg.frame_id!r}, expected {self.imu_frame!r}'
        else:
            reason = self._stamp_problem(stamp_ns, now_ns)
        if not reason:
            sample, defaulted, attitude_problem = imu_input(msg, self.unknown)
            reason = sample if isinstance(sample, str) else check_imu(sample)
        if reason:
            self._refuse('imu', reason)
            sample = None              # sim time: the sample of this stamp came; its step does not wait for it
        else:
            self._refused_run['imu'], self._accepted_any['imu'] = 0, True
            if defaulted:
                self._default_used('imu')
            if attitude_problem:
                self.attitudes_ignored += 1
                self.get_logger().warning(f'imu/data: {attitude_problem}: its attitude ignored, levelled with the '
                                          'standstill tilt (docs/estimation.md §3.5)', throttle_duration_sec=5.0)
        if self.sim_time:
            self._note_imu_stamp(stamp_ns)
        if sample is not None or self.sim_time:
            self._imu[stamp_ns] = sample
            while len(self._imu) > PENDING_STEPS:
                del self._imu[min(self._imu)]
        if self.sim_time:
            self._step_waiting()
        elif sample is not None:
            self._step_held()

    def _on_fix(self, serialized: bytes) -> None:
        self._last_ns['fix'] = now_ns = self._now_ns()
        try:
            msg = pose_with_covariance_from_cdr(serialized)
        except ValueError as error:
            return self._refuse('fix', str(error))
        if msg.frame_id != self.world_frame:
            return self._refuse('fix', f'frame {msg.frame_id!r}, expected {self.world_frame!r}')
        stamp_ns = msg.stamp_ns
        problem = self._stamp_problem(stamp_ns, now_ns)
        if problem:
            return self._refuse('fix', problem)
        try:
            fix, defaulted = pose_fix(msg, self.unknown)
        except ValueError as error:
            return self._refuse('fix', str(error))
        reason = self.filter.add_fix(stamp_ns / NS_PER_S, fix)
        if reason:
            self.reasons['fix'] = reason
        elif defaulted:
            self._default_used('fix')

    # --- stepping -------------------------------------------------------------------------------

    def _new_run(self) -> None:
        """The clock jumped back past the history (a new simulation; the filter resets itself): forget the
        previous run's samples, answer and what its stamps taught about the IMU."""
        self._odom.clear()
        self._odom_arrival_ns.clear()
        self._imu.clear()
        self._recent_odom_ns.clear()
        self._answered, self._newest_imu_ns, self._imu_like_odom = None, None, True
        self._previous_step_ns = None
        self._holding = self.publish_after_rest_s > 0

    def _note_imu_stamp(self, stamp_ns: int) -> None:
        """Sim time: learn whether the IMU is stamped like odom. An IMU sample that passes an odometry
        stamp it had no sample at (another rate, an offset) shows it is not; one at an odometry stamp
        with none skipped since the last IMU sample shows it is."""
        previous = self._newest_imu_ns
        if previous is not None and stamp_ns < previous - self.history_ns:    # a new run (see _new_run)
            self._newest_imu_ns = previous = None
            self._recent_odom_ns.clear()
            self._imu_like_odom = True
        if previous is None or stamp_ns > previous:
            skipped = any(previous is not None and previous < t < stamp_ns for t in self._recent_odom_ns)
            if skipped:
                self._imu_like_odom = False
            elif stamp_ns in self._recent_odom_ns:
                self._imu_like_odom = True
            self._newest_imu_ns = stamp_ns

    def _step_waiting(self) -> None:
        """Sim time with an IMU: step the waiting odometry stamps in order. The step of t takes the IMU
        sample of t when it is in; it waits for it only while the IMU is stamped like odom, no newer
        odometry or IMU sample has come and for at most imu_wait_s of wall time; otherwise it takes the
        newest IMU sample before t (docs/estimation.md §3.5). Lockstep stays deterministic with an IMU
        stamped like odom and never stalls with one that is not (another rate, an offset, silent)."""
        while self._odom:
            stamp_ns = min(self._odom)
            if stamp_ns not in self._imu:
                newer = (len(self._odom) > 1 or not self._imu_like_odom
                         or (self._newest_imu_ns is not None and self._newest_imu_ns > stamp_ns))
                if not newer:
                    waited = self._steady_ns() - self._odom_arrival_ns[stamp_ns]
                    if waited < self.imu_wait_ns:
                        return
                    self.imu_waits_expired += 1
                    self._imu_like_odom = False
            self._step(stamp_ns)

    def _half_period_ns(self, stamp_ns: int) -> int | None:
        """Real time: half the odometry period before stamp_ns (None before the first step)."""
        if self._previous_step_ns is None:
            return None
        return min(stamp_ns - self._previous_step_ns, 2 * MAX_HALF_PERIOD_NS) // 2

    def _step_held(self) -> None:
        """Real time with an IMU: step the held odometry stamps in order, each once the IMU samples nearest it
        can have come: the next odometry sample has, or an IMU sample stamped beyond half an odometry period
        after it (docs/estimation.md §3.5). Stepped on its own arrival, a step took the newest IMU sample
        that had arrived, 4-14 ms older than the step in the mock-hardware graph (§6.1)."""
        while self._odom:
            stamp_ns = min(self._odom)
            half_ns = self._half_period_ns(stamp_ns)
            if not (half_ns is None or len(self._odom) > 1 or (self._imu and max(self._imu) > stamp_ns + half_ns)):
                return
            self._step(stamp_ns)

    def _step(self, stamp_ns: int) -> None:
        """Step the filter with the odometry of stamp_ns and the IMU sample of that stamp, else the newest
        one before it (none in the store: wheels only); in real time the newest one stamped within half an
        odometry period of it, the samples nearest the step (docs/estimation.md §3.5). That sample and older
        ones are dropped."""
        imu, used_ns = None, stamp_ns
        if self.use_imu:
            if stamp_ns in self._imu:
                imu = self._imu[stamp_ns]
            else:
                half_ns = None if self.sim_time else self._half_period_ns(stamp_ns)
                near = [s for s in self._imu if s <= stamp_ns] if half_ns is None else \
                    [s for s in self._imu if stamp_ns - half_ns < s <= stamp_ns + half_ns]
                if near:
                    used_ns = max(near)
                    imu = self._imu[used_ns]
        odom = self._odom.pop(stamp_ns)
        self._odom_arrival_ns.pop(stamp_ns, None)
        self._previous_step_ns = stamp_ns
        self._drop_old(stamp_ns, max(stamp_ns, used_ns))
        result = self.filter.step(stamp_ns / NS_PER_S, odom, imu)
        if isinstance(result, str):
            return self._refuse('odom', result)
        self._publish(stamp_ns, result)

    def _drop_old(self, done_ns: int, imu_done_ns: int) -> None:
        """Forget the odometry samples up to done_ns (an odometry sample older than a step is refused by the
        filter anyway) and the IMU samples up to imu_done_ns (the one used), and keep the stores bounded."""
        for store, done in ((self._odom, done_ns), (self._imu, imu_done_ns)):
            for s in [s for s in store if s <= done]:
                del store[s]
            while len(store) > PENDING_STEPS:
                del store[min(store)]
        for s in [s for s in self._odom_arrival_ns if s not in self._odom]:
            del self._odom_arrival_ns[s]

    # --- outputs ------------------------------------------------------------------------------

    def _publish(self, stamp_ns: int, estimate) -> None:
        if self._holding:
            if self.filter.rest_duration_s(stamp_ns / NS_PER_S) < self.publish_after_rest_s:
                self.held += 1
                return
            self._holding = False
        encoder = self.encoder
        encoder.set_covariances(_covariance_6x6(estimate.pose_covariance), _covariance_6x6(estimate.twist_covariance))
        serialized = encoder.encode(stamp_ns, estimate.x_m, estimate.y_m, 0.0, *yaw_to_quaternion(estimate.yaw_rad),
                                    estimate.v_m_s, estimate.lateral_speed_m_s, 0.0, 0.0, 0.0, estimate.omega_rad_s)
        self.pub.publish(serialized)
        self._answered = (stamp_ns, serialized)
        self.published += 1

    def diagnostics_status(self) -> DiagnosticStatus:
        f, c = self.filter, self.filter.counters
        now = self._now_ns()
        sources = ('odom', 'imu') if self.use_imu else ('odom',)
        silent = [name for name in sources
                  if self._last_ns[name] is None or (now - self._last_ns[name]) / NS_PER_S > self.silence_s]
        refused = [name for name in sources if self._refused_run[name] >= (1 if not self._accepted_any[name]
                                                                              else REFUSED_IN_A_ROW)]
        level, message = DiagnosticStatus.OK, 'estimating'
        if 'odom' in silent:
            level, message = DiagnosticStatus.ERROR, 'no odometry' if self._last_ns['odom'] is None else 'odometry silent'
        elif 'odom' in refused:      # it comes, but every sample is refused: nothing is estimated
            level, message = DiagnosticStatus.ERROR, f'odometry refused: {self.reasons["odom"]}'
        elif silent:
            level, message = DiagnosticStatus.WARN, 'IMU silent: wheels only'
        elif refused:
            level, message = DiagnosticStatus.WARN, f'IMU refused: {self.reasons["imu"]}: wheels only'
        elif f.imu_check.disagrees:
            level, message = DiagnosticStatus.WARN, f'{f.imu_check.reason}: wheels only'
        elif f.accel_failure:        # docs/estimation.md §3.16: the gyro is still fused
            level, message = DiagnosticStatus.WARN, f.accel_failure
        elif self.refused['fix'] and not c.fixes_accepted:
            level, message = DiagnosticStatus.WARN, f'fixes refused: {self.reasons["fix"]}'
        elif self._holding:
            level, message = DiagnosticStatus.WARN, (f'holding odometry/filtered until the robot has stood still for '
                                                     f'{self.publish_after_rest_s:g} s (standstill calibration)')
        elif f.calibration == 'waiting for rest':
            level, message = DiagnosticStatus.WARN, 'not calibrated yet (needs a standstill)'
        elif self.attitudes_ignored:
            level, message = DiagnosticStatus.WARN, ('IMU orientation not a unit quaternion: attitude ignored, '
                                                     'levelled with the standstill tilt')
        elif any(self.defaulted.values()):
            level, message = DiagnosticStatus.WARN, ('covariance unknown (0) on ' + ', '.join(
                name for name, count in self.defaulted.items() if count) + ': defaults used')
        incompatible = self.incompatible_qos.summary()
        if incompatible:     # a publisher that can never deliver: say so whatever else is reported
            level = max(level, DiagnosticStatus.WARN)
            message = f'{message}; QoS incompatible, nothing arrives from: {incompatible}'
        values = {'published': self.published, 'held': self.held, 'incompatible_qos': incompatible or 'none', 'steps': c.steps, 'calibration': f.calibration,
                  'tilt_rad': 'none' if f.tilt is None else f'{f.tilt[0]:.5f} {f.tilt[1]:.5f}',
                  'fixes_accepted': c.fixes_accepted, 'fixes_gated': c.fixes_gated,
                  'fix_recoveries': c.fix_recoveries, 'fixes_frozen': c.fixes_frozen, 'accel_gated': c.accel_gated, 'fixes_late': c.fixes_late,
                  'fixes_deferred': c.fixes_deferred, 'replayed_steps': c.replayed_steps,   # the replay budget: §3.4
                  'imu_disagreed': c.imu_disagreed, 'imu_outside_band': c.imu_outside_band, 'imu_stale': c.imu_stale, 'accel_lagging': c.accel_lagging, 'accel_failed': c.accel_failed, 'imu_disagreement_peak': f'{c.imu_disagreement_peak:.3f}',
                  'fixes_refused': c.fixes_refused + self.refused['fix'], 'refused_odom': c.refused_odometry + self.refused['odom'],
                  'refused_imu': c.refused_imu + self.refused['imu'], 'resets': c.resets,
                  **{f'unknown_covariance_{name}': count for name, count in self.defaulted.items()},
                  'imu_waits_expired': self.imu_waits_expired, 'imu_attitudes_ignored': self.attitudes_ignored,
                  'imu_stamped_like_odom': self._imu_like_odom if self.sim_time and self.use_imu else 'n/a',
                  'mean_nis_recent_fixes': f'{f.mean_recent_fix_nis():.3f}',
                  **{f'innovation_{name}': stats.summary() for name, stats in f.innovations.items()},
                  **{f'last_refusal_{name}': reason for name, reason in self.reasons.items() if reason},
                  'last_refusal': c.last_refusal}
        state = f.state
        if state is not None:
            values['gyro_bias_rad_s'] = f'{state[6]:.6f}'
            values['accel_bias_m_s2'] = f'{state[7]:.5f} {state[8]:.5f}'
            values['lateral_force_scale'] = f'{state[9]:.4f}'
            values['force_scale_noise_factor'] = f'{f.k_noise_scale:.3g}'   # docs/estimation.md §3.9
            values['fix_covariance_factor'] = f'{f.fix_noise_scale:.3g}'    # docs/estimation.md §3.13
            values['odometry_scales'] = f'{state[10]:.5f} {state[11]:.5f} ({self._scales_mode()})'   # distance ρ, turn λ: §3.15
            values['odometry_scale_releases'] = c.scale_releases
        return diagnostics.status(level, 'state_estimator', message, 'wmr_state_estimator', values)

    def _scales_mode(self) -> str:
        """odometry_scales' mode and, under auto, the score test's state (docs/estimation.md §3.15)."""
        f, mode = self.filter, self.filter.config.odometry_scales
        if mode != 'auto':
            return mode
        if f.scales_released_at is not None:
            return f'auto: released at {f.scales_released_at:.1f} s'
        statistic = f.scale_statistic
        return 'auto: held at 1' + ('' if statistic is None else f', score {statistic:.1f} of {f.config.scale_release_chi2:g}')

    def _publish_diagnostics(self) -> None:
        diagnostics.publish(self.diagnostics_pub, self.get_clock().now().to_msg(), self.diagnostics_status())


_BLOCK_IN_6X6 = tuple(6 * row + column for row in (0, 1, 5) for column in (0, 1, 5))
_UNKNOWN_6X6 = [UNKNOWN_VARIANCE if k in (14, 21, 28) else 0.0 for k in range(36)]   # z, roll, pitch


def _covariance_6x6(block) -> list[float]:
    """A 6×6 row-major covariance with the 3×3 block on (0, 1, 5) and the rest unknown."""
    cov = _UNKNOWN_6X6.copy()
    for index, value in zip(_BLOCK_IN_6X6, np.ravel(block).tolist()):
        cov[index] = value
    return cov


def main(args=None) -> None:
    sys.exit(run_nodes(lambda: [StateEstimatorNode()], args))


if __name__ == '__main__':
    main()
