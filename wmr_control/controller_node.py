"""`controller` node: DSC / AFDSC / AFNNDSC on the ROS graph (interfaces.md, docs/controller.md).

Consumes `odom`, `imu/data`, `trajectory`, `estop`; publishes `cmd_wheel_effort`,
`controller/reference`, `controller/tracking_error`, `controller/state`, `diagnostics`; serves
`controller/reset`. Each step is decided by wmr_control.supervisor (pure); this module only wires
topics, parameters and timers to it. With `trigger: odom` (the default under sim time, required for
lockstep) every odometry message is answered with a command stamped like it; a repeated stamp (the
simulator resending a step) is answered with the same command without stepping again.
"""
from __future__ import annotations

import hashlib
import re
import sys
from array import array
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Bool, Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_common import diagnostics
from wmr_common.cdr_messages import JointStateEncoder, OdometryEncoder, imu_from_cdr, odometry_from_cdr
from wmr_common.health import Level
from wmr_common.node_runtime import clock_reader, run_nodes
from wmr_common.parameters import BOOL, FLOAT, INT, STR, Param, Schema, group_values
from wmr_common.polled_subscription import PolledSubscription
from wmr_common.qos_report import IncompatibleQos
from wmr_common.ros_params import NodeParameters
from wmr_common.ros_time import NS_PER_S, stamp_from_ns
from wmr_common.wheel_command import WHEEL_JOINTS
from wmr_control.gains import GAIN_PARAMETERS, PRESETS, gain_set
from wmr_control.geometry import PoseTwist, quaternion_to_yaw, yaw_to_quaternion
from wmr_control.model import ROBOT_PARAMETERS, RobotParams
from wmr_control.rbf import RBF_PARAMETERS, RbfConfig
from wmr_control.supervisor import (
    NO_TRAJECTORY,
    SUPERVISOR_PARAMETERS,
    ControlSupervisor,
    ImuSample,
    OdometryFrameRefused,
    SupervisorConfig,
    robot_reference_limits,
)
from wmr_control.tracking import ALGORITHMS, SIGNAL_NAMES, ControllerConfig, TrackingController
from wmr_control.trajectory_msgs_codec import points_from_cdr
from wmr_control.trajectories import DenseSampler

TRIGGERS = ('auto', 'odom', 'timer')
STATE_LAYOUT_LABEL = ','.join(SIGNAL_NAMES)
MAX_RATE_HZ = 5000.0
MAX_TRAJECTORY_POINTS_LIMIT = 2_000_000   # upper bound of max_trajectory_points (368 MB of message)
INTAKE_POLL_S = 0.01                      # how often a reference being decoded is looked for (only then)
REFERENCE_LIMITS = ('reference_max_speed_m_s', 'reference_max_acceleration_m_s2')
_FIGURE = re.compile(r'[-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?')


def reason_kind(reason: str) -> str:
    """The condition a zero-torque reason names, its figures left out ('odometry is # s old (timeout # s)')."""
    return _FIGURE.sub('#', reason)


def _gain_override(param: Param) -> Param:
    return replace(param, default=None, optional=True, dynamic=True,
                   description=f"override of the gain set's {param.description} (unset: the gain set's value)")


def controller_config(values: dict) -> ControllerConfig:
    """ControllerConfig from parameter values; `gains.<field>` left unset keeps the gain set's value."""
    overrides = {name: value for name, value in group_values(values, 'gains.').items() if value is not None}
    return ControllerConfig(algorithm=values['algorithm'], gains=gain_set(values['gain_set'], **overrides),
                            rbf=RbfConfig(**group_values(values, 'rbf.')),
                            slip_compensation=values['slip_compensation'] and values['slip_source'] != 'none',
                            control_period_s=1.0 / values['rate_hz'])


def supervisor_config(values: dict) -> SupervisorConfig:
    """SupervisorConfig from parameter values; an unset reference limit is the robot's (robot_reference_limits)."""
    limits = dict(zip(REFERENCE_LIMITS, robot_reference_limits(robot_params(values))))
    limits.update({name: values[name] for name in REFERENCE_LIMITS if values[name] is not None})
    return SupervisorConfig(**{p.name: values[p.name] for p in SUPERVISOR_PARAMETERS}, **limits,
                            world_frame=values['world_frame'])


def robot_params(values: dict) -> RobotParams:
    return RobotParams(**group_values(values, 'robot.'))


def _check(values: dict) -> None:
    TrackingController(robot_params(values), controller_config(values))
    supervisor_config(values)


PARAMETERS = Schema('controller', (
    Param('algorithm', STR, 'afnndsc', 'tracking controller', choices=tuple(ALGORITHMS), dynamic=True),
    Param('gain_set', STR, 'robust', 'gain preset (controllers.md §9)', choices=tuple(PRESETS), dynamic=True),
    Param('trigger', STR, 'auto', 'odom: step on each odometry message; timer: at rate_hz; auto: odom under sim '
          'time, else timer', choices=TRIGGERS),
    Param('rate_hz', FLOAT, 200.0, 'control rate (timer trigger) / expected odometry rate (odom trigger); also the '
          "loop-gain guard's period", 'Hz', gt=0, le=MAX_RATE_HZ, dynamic=True),
    SUPERVISOR_PARAMETERS[0],
    Param('slip_compensation', BOOL, True, 'compensate the slip angle in the kinematic layer (off with slip_source '
          'none)', dynamic=True),
    Param('world_frame', STR, 'odom', 'frame of the reference it takes (trajectory header.frame_id), of the odometry '
          "it accepts (another frame_id is refused: zero torque) and of its debug outputs: the trajectory_publisher's "
          "frame_id and state_estimator's world_frame ('map' beside AMCL, docs/robot.md)", non_empty=True),
    Param('use_imu', BOOL, True, 'subscribe to imu/data (false behind state_estimator: ω and η̇ come from '
          'odometry/filtered, docs/estimation.md)'),
    Param('poll_inputs', BOOL, True, 'trigger timer: take odom and imu/data at each step instead of in callbacks of '
          'their own (one executor wake-up per step; docs/controller.md, "Inputs on the timer")'),
    *SUPERVISOR_PARAMETERS[1:],
    Param('reference_max_speed_m_s', FLOAT, None, 'a reference faster than this (or jumping) is refused; unset: '
          'drive_limits.max_wheel_rate_rad_s × robot.wheel_radius_m (config/motor.yaml, robot.yaml)', 'm/s', gt=0,
          le=10.0, optional=True, dynamic=True),
    Param('reference_max_acceleration_m_s2', FLOAT, None, 'a reference accelerating harder is refused; unset: '
          '2 robot.torque_limit_nm / (r m)', 'm/s²', gt=0, le=100.0, optional=True, dynamic=True),
    Param('debug_rate_hz', FLOAT, None, 'rate of controller/reference, tracking_error and state, each only while it '
          'has a subscriber; unset: every control step (the contract, docs/interfaces.md); 0: off', 'Hz', ge=0,
          le=MAX_RATE_HZ, optional=True, dynamic=True),
    Param('max_trajectory_points', INT, 500_000, 'larger references are refused (decoded with numpy off the '
          'executor thread: docs/controller.md)', ge=2,
          le=MAX_TRAJECTORY_POINTS_LIMIT),
    *(_gain_override(p) for p in GAIN_PARAMETERS),
    *(replace(p, dynamic=True) for p in RBF_PARAMETERS),
    *ROBOT_PARAMETERS,
), checks=(_check,))
"""The controller's parameters (docs/controller.md)."""


def debug_period_ns(rate_hz: float | None) -> int | None:
    """The debug outputs' period for debug_rate_hz (0: every control step; None: off)."""
    if rate_hz is None:
        return 0
    return round(NS_PER_S / rate_hz) if rate_hz > 0 else None


class ControllerNode(Node):
    """Thin adapter from ROS topics and parameters to ControlSupervisor."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('controller', **node_kwargs)
        self.parameters = NodeParameters(self, PARAMETERS, apply=self._apply_change)
        values = self.parameters.values
        self.robot = robot_params(values)
        self.trigger = values['trigger']
        if self.trigger == 'auto':
            self.trigger = 'odom' if self.get_parameter('use_sim_time').value else 'timer'
        self.supervisor = ControlSupervisor(TrackingController(self.robot, controller_config(values)),
                                            supervisor_config(values))
        self.max_trajectory_points = values['max_trajectory_points']
        self.world_frame = values['world_frame']
        self._now_ns = clock_reader(self.get_clock())   # read on every input and step (docs/robot.md §6)

        # the outputs as CDR templates, published raw (wmr_common/cdr_messages.py; docs/simulator.md "Speed")
        self._command_encoder = JointStateEncoder(WHEEL_JOINTS, arrays=('effort',))
        self.command_torques = (0.0, 0.0)   # (left, right) N·m of the last command
        self._command_cdr = None            # its serialized message, resent as it is
        self.debug_period_ns = debug_period_ns(values['debug_rate_hz'])
        self._build_debug_messages()
        self._debug_due_ns = None    # stamp from which the next debug outputs are due
        self._debug_start_s = None   # (start, reference count) they were last published for
        self._answered_ns = None     # stamp of the last published command
        self._pending_ns = None      # odometry stamp waiting for its IMU sample (trigger odom)
        self._imu_ns = None          # stamp of the latest IMU sample
        self._reference_key = None   # digest of the serialized reference in use
        self._intake: Future | None = None   # the reference being decoded off the executor thread
        self._decoder = ThreadPoolExecutor(max_workers=1, thread_name_prefix='trajectory_decode')
        self.refused_trajectories = 0
        self._last_result = None
        self.steps = 0
        reliable = QoSProfile(depth=10)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.cmd_pub = self.create_publisher(JointState, 'cmd_wheel_effort', QoSProfile(depth=1))
        self.reference_pub = self.create_publisher(Odometry, 'controller/reference', reliable)
        self.error_pub = self.create_publisher(Vector3Stamped, 'controller/tracking_error', reliable)
        self.state_pub = self.create_publisher(Float64MultiArray, 'controller/state', reliable)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', reliable)
        # raw: the few fields a step reads, decoded from the bytes (wmr_common/cdr_messages.py). On the timer
        # they are taken at each step, not in callbacks of their own: one executor wake-up per step instead
        # of one per message (wmr_common/polled_subscription.py; docs/controller.md, docs/robot.md §6)
        # (best effort, volatile: every publisher's QoS reaches them). A publisher whose QoS cannot reach the
        # latched inputs is counted and reported (wmr_common/qos_report.py)
        inputs = [(Odometry, 'odom', self._on_odom)] + ([(Imu, 'imu/data', self._on_imu)] if values['use_imu'] else [])
        self._polled_inputs = []
        for msg_type, topic, take in inputs:
            if self.trigger == 'timer' and values['poll_inputs']:
                self._polled_inputs.append((PolledSubscription(self, msg_type, topic, qos_profile_sensor_data), take))
            else:
                self.create_subscription(msg_type, topic, take, qos_profile_sensor_data, raw=True)
        self.incompatible_qos = IncompatibleQos(self)
        self.create_subscription(MultiDOFJointTrajectory, 'trajectory', self._on_trajectory, latched, raw=True,
                                 event_callbacks=self.incompatible_qos.callbacks('trajectory', latched))
        self.create_subscription(Bool, 'estop', self._on_estop, latched,
                                 event_callbacks=self.incompatible_qos.callbacks('estop', latched))
        self.create_service(Trigger, 'controller/reset', self._on_reset)
        if self.trigger == 'timer':
            self.create_timer(1.0 / values['rate_hz'], self._on_timer)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        # polls only while a reference is being decoded: an idle 100 Hz timer costs a wake-up per tick
        self._intake_timer = self.create_timer(INTAKE_POLL_S, self._poll_intake, clock=steady, autostart=False)

    # --- parameters ---------------------------------------------------------------------------

    def _apply_change(self, values: dict, changed: set) -> None:
        supervisor = {p.name for p in SUPERVISOR_PARAMETERS} | set(REFERENCE_LIMITS)
        if 'debug_rate_hz' in changed:
            self.debug_period_ns = debug_period_ns(values['debug_rate_hz'])
            self._debug_due_ns = None
        if changed & supervisor:
            self.supervisor.config = supervisor_config(values)
        if changed - supervisor - {'debug_rate_hz'}:
            self.supervisor.controller = TrackingController(self.robot, controller_config(values))
            self.supervisor.reset()
            self.get_logger().info(f'controller reconfigured: {values["algorithm"]}, gains {values["gain_set"]}')

    # --- inputs -------------------------------------------------------------------------------

    def _on_odom(self, serialized: bytes, received_ns: int | None = None) -> None:
        """Odometry that arrived at received_ns (node clock; None: now, in its callback). One in the wrong
        frame is still answered (trigger odom): with zero torque and the reason."""
        try:
            msg = odometry_from_cdr(serialized)
            stamp_ns = msg.stamp_ns
            self.supervisor.set_odometry(stamp_ns / NS_PER_S, PoseTwist(
                msg.x, msg.y, quaternion_to_yaw(msg.qx, msg.qy, msg.qz, msg.qw), msg.linear_x, msg.angular_z,
                msg.linear_y), received_s=self._arrival_s(received_ns), frame_id=msg.frame_id)
        except OdometryFrameRefused as error:
            self.get_logger().error(str(error), throttle_duration_sec=5.0)
        except ValueError as error:
            self.get_logger().warning(str(error), throttle_duration_sec=5.0)
            return
        if self.trigger != 'odom':
            return
        if stamp_ns == self._answered_ns:
            self.cmd_pub.publish(self._command_cdr)   # the simulator resent step t_k: the same answer
            return
        resent = stamp_ns == self._pending_ns
        self._pending_ns = stamp_ns
        self._step_when_inputs_are_in(force=resent)

    def _step_when_inputs_are_in(self, force: bool = False) -> None:
        """Step on odometry t_k once IMU data up to t_k is in (when an IMU is present), so the result does
        not depend on which of the two arrived first; a resent step is computed with what there is."""
        pending = self._pending_ns
        if pending is None:
            return
        if not force and self._imu_ns is not None and self._imu_ns < pending:
            return
        self._pending_ns = None
        self._step(pending)

    def _on_imu(self, serialized: bytes, received_ns: int | None = None) -> None:
        """An IMU sample; like _on_odom."""
        try:
            msg = imu_from_cdr(serialized)
            stamp_ns = msg.stamp_ns
            self.supervisor.set_imu(stamp_ns / NS_PER_S, ImuSample(msg.gyro_z, msg.accel_x, msg.accel_y),
                                    received_s=self._arrival_s(received_ns))
        except ValueError as error:
            self.get_logger().warning(str(error), throttle_duration_sec=5.0)
            return
        self._imu_ns = stamp_ns
        if self.trigger == 'odom':
            self._step_when_inputs_are_in()

    def _on_trajectory(self, serialized: bytes) -> None:
        """A reference, as its serialized bytes: decoded on a worker thread (points_from_cdr, numpy),
        so the executor goes on answering until it is taken in (_finish_intake): tracking the reference
        in use, else with zero torque."""
        self._intake = self._decoder.submit(_decode_reference, serialized, self.world_frame, self.max_trajectory_points)
        self._intake_timer.reset()
        self.supervisor.intake = f'taking in a new trajectory ({len(serialized) / 1e6:.1f} MB)'

    def _poll_intake(self) -> None:
        """Take in a decoded reference; with `trigger: odom`, then answer a step held for the lack of one."""
        if self._finish_intake() and self.trigger == 'odom':
            self._step_when_inputs_are_in()

    def _finish_intake(self) -> bool:
        """Hand a decoded reference to the supervisor; whether a decoding finished."""
        intake = self._intake
        if intake is None or not intake.done():
            return False
        self._intake = None
        self._intake_timer.cancel()
        self.supervisor.intake = ''
        try:
            key, start_ns, points, sampler = intake.result()
            if key == self._reference_key:
                return True   # the same reference again (a duplicate delivery): do not restart it
            self.supervisor.set_trajectory(points, start_ns / NS_PER_S if start_ns else None, sampler)
        except ValueError as error:
            self.refused_trajectories += 1
            self.get_logger().error(f'trajectory refused: {error}')
            return True
        self._reference_key = key
        self.get_logger().info(f'trajectory received: {len(points.t)} points, {points.t[-1]:.1f} s, '
                               f'start {start_ns / NS_PER_S:g} s')
        return True

    def _on_estop(self, msg: Bool) -> None:
        self.supervisor.estop = bool(msg.data)

    def _on_reset(self, request, response):
        self.supervisor.reset()
        response.success, response.message = True, 'filters and adaptive weights cleared'
        return response

    def _arrival_s(self, received_ns: int | None) -> float:
        return (self._now_ns() if received_ns is None else received_ns) / NS_PER_S

    def _on_timer(self) -> None:
        """A step at the node clock's now, on every input message that arrived since the last one (in order)."""
        for subscription, take in self._polled_inputs:
            for serialized, received_ns in subscription.take_all(self._now_ns):
                take(serialized, received_ns)
        self._step(self._now_ns())   # read after the inputs are in: no arrival after the step's now

    # --- outputs ------------------------------------------------------------------------------

    def _step(self, stamp_ns: int) -> None:
        self._finish_intake()
        result = self.supervisor.step(stamp_ns / NS_PER_S)
        if self.trigger == 'odom' and (result.reason == NO_TRAJECTORY
                                       or (self.supervisor.intake and not self.supervisor.has_reference)):
            # Not ready: in lockstep the simulator holds step 0 until the first answer, so every run
            # starts with its reference at t = 0 (a real robot's bridge zeroes a missing command). The
            # step stays pending: the first reference taken in answers it (_poll_intake).
            self._pending_ns = stamp_ns
            self._report(result)
            return
        self.command_torques = (result.torque_left_nm, result.torque_right_nm)
        self._command_cdr = self._command_encoder.encode(stamp_ns, self.command_torques)
        self.cmd_pub.publish(self._command_cdr)
        self._answered_ns = stamp_ns
        self.steps += 1
        self._report(result)
        if result.reference is not None and self._debug_due(stamp_ns):
            self._publish_debug(stamp_ns, result)

    def _debug_due(self, stamp_ns: int) -> bool:
        """Debug outputs at debug_rate_hz, and always on the first step of a new or restarted reference,
        so that a recording shows which reference was in use from when (docs/controller.md, "Debug outputs")."""
        period = self.debug_period_ns
        if period is None:
            return False
        supervisor = self.supervisor
        start_s = (supervisor.start_s, supervisor.continuations + supervisor.new_runs)   # which reference, from when
        if start_s != self._debug_start_s or self._debug_due_ns is None or stamp_ns >= self._debug_due_ns \
                or stamp_ns < self._debug_due_ns - period:   # the clock went back (a restarted simulation)
            self._debug_start_s = start_s
            self._debug_due_ns = stamp_ns + period
            return True
        return False

    def _build_debug_messages(self) -> None:
        """The debug outputs' messages, built once and refilled on each publication."""
        self._reference_encoder = OdometryEncoder(self.world_frame, 'base_link')
        self.error_msg = Vector3Stamped()
        self.error_msg.header.frame_id = self.world_frame
        self.state_msg = Float64MultiArray()
        self.state_msg.layout.dim = [MultiArrayDimension(label=STATE_LAYOUT_LABEL, size=len(SIGNAL_NAMES),
                                                         stride=len(SIGNAL_NAMES))]

    def _publish_debug(self, stamp_ns: int, result) -> None:
        """controller/reference, and tracking_error and state of a step that ran the controller; each
        only while someone subscribes to it."""
        if self.reference_pub.get_subscription_count():
            reference = result.reference
            self.reference_pub.publish(self._reference_encoder.encode(
                stamp_ns, reference.x, reference.y, 0.0, *yaw_to_quaternion(reference.yaw),
                reference.v, 0.0, 0.0, 0.0, 0.0, reference.omega))
        if result.output is None or result.output.fault_reason:
            return
        signals = result.output.signals
        if self.error_pub.get_subscription_count():
            error = self.error_msg
            error.header.stamp = stamp_from_ns(stamp_ns)
            # the contract's sign: reference minus measured
            error.vector.x, error.vector.y, error.vector.z = -signals.e_x_m, -signals.e_y_m, -signals.e_theta_rad
            self.error_pub.publish(error)
        if self.state_pub.get_subscription_count():
            self.state_msg.data = array('d', signals)
            self.state_pub.publish(self.state_msg)

    def _report(self, result) -> None:
        """Diagnostics at once when the condition changes (health, or the reason beyond its figures: a
        countdown or a growing age is the same condition, else every step of it would publish), else once a
        second with the latest reason."""
        previous, self._last_result = self._last_result, result
        if previous is None or previous.health != result.health or (
                previous.reason != result.reason and reason_kind(previous.reason) != reason_kind(result.reason)):
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        result = self._last_result
        if result is None:
            level, message = Level.WARN, 'no control step yet (waiting for odometry)'
        else:
            level, message = result.health, result.reason or 'tracking'
        incompatible = self.incompatible_qos.summary()
        if incompatible:   # an e-stop or a reference that can never arrive (a volatile or best-effort publisher)
            level = max(level, Level.ERROR if self.incompatible_qos.has('estop') else Level.WARN)
            message = f'{message}; QoS incompatible, nothing arrives from: {incompatible}'
        values = {'algorithm': self.parameters['algorithm'], 'gain_set': self.parameters['gain_set'],
                  'trigger': self.trigger, 'steps': self.steps,
                  'refused_future_stamps': self.supervisor.refused_future_stamps,
                  'refused_odometry_frames': self.supervisor.refused_odometry_frames,
                  'refused_trajectories': self.refused_trajectories,
                  'continuations': self.supervisor.continuations, 'new_runs': self.supervisor.new_runs,
                  'incompatible_qos': incompatible or 'none'}
        if self.supervisor.waiting_start_s is not None:
            values['next_reference_start_s'] = f'{self.supervisor.waiting_start_s:.3f}'   # taken at that step
        status = diagnostics.status(level, 'controller', message, 'wmr_controller', values)
        diagnostics.publish(self.diagnostics_pub, self.get_clock().now().to_msg(), status)


    def destroy_node(self) -> None:
        self._decoder.shutdown(wait=False, cancel_futures=True)
        for subscription, _ in self._polled_inputs:
            subscription.destroy()
        super().destroy_node()


def _decode_reference(serialized: bytes, frame_id: str, max_points: int):
    """(digest, start stamp ns, points, their DenseSampler) of a serialized reference in frame_id; runs on
    the decoder thread, so that no O(n) work is left for the executor."""
    start_ns, points = points_from_cdr(serialized, frame_id, max_points=max_points)
    return hashlib.blake2b(serialized, digest_size=16).digest(), start_ns, points, DenseSampler(points)


def main(args=None) -> None:
    sys.exit(run_nodes(lambda: [ControllerNode()], args))


if __name__ == '__main__':
    main()
