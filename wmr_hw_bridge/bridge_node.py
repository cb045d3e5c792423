"""`hw_bridge` node: the STM32 motor board on the ROS graph (interfaces.md, docs/hw_bridge.md).

Consumes `cmd_wheel_effort`; publishes `odom`, `joint_states`, `estop` (latched) and `diagnostics`;
serves `reset_estop`. Every decision is bridge_core's (pure, unit-tested); this module wires the
non-blocking serial link, the parameters, a steady-clock poll timer and the messages to it. The
executor is never blocked: the link is polled from a timer (at the telemetry rate, at least 200 Hz),
commands are written the moment they arrive, and `reset_estop` waits for the board's ACK by
servicing the link itself for at most 0.5 s (rclpy here has no asynchronous services).

Stamps: a sample's board time is mapped to the steady clock (bridge_core.BoardClock) and shifted to
the node clock by the present (node clock − steady clock) difference, so a step of the system clock
moves the stamps with it and never bends the mapping.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from wmr_common import diagnostics
from wmr_common.cdr_messages import JointStateEncoder, OdometryEncoder, joint_state_from_cdr
from wmr_common.health import Level
from wmr_common.node_runtime import clock_reader, run_nodes
from wmr_common.parameters import FLOAT, FLOAT_LIST, INT, STR, Param, Schema, group_values
from wmr_common.ros_params import NodeParameters, refuse_sim_time
from wmr_common.ros_time import ClockOffset
from wmr_common.wheel_command import WHEEL_JOINTS, wheel_torques_from_command
from wmr_control.geometry import yaw_to_quaternion
from wmr_control.model import ROBOT_PARAMETERS, RobotParams

from .bridge_core import BRIDGE_PARAMETERS, BridgeConfig, BridgeCore, WheelSample, control_mode_from_name
from .link import DEFAULT_BAUD, LinkManager
from .motor_model import DRIVE_LIMIT_PARAMETERS, MOTOR_PARAMETERS, DriveLimits, MotorParams
from .wheel_odometry import WheelOdometry

MIN_POLL_HZ = 200.0
DIAGNOSTICS_PERIOD_S = 1.0
LEVEL_CHECK_PERIOD_S = 0.02   # the health level is checked this often for an immediate diagnostics message
ESTOP_RESET_TIMEOUT_S = 0.5
COVARIANCE_DIAGONAL = (0, 7, 14, 21, 28, 35)


def covariance_from_diagonal(values) -> list[float]:
    """The 6×6 row-major covariance of a (validated) 6-value diagonal (ROS order x, y, z, roll, pitch, yaw)."""
    matrix = [0.0] * 36
    for index, value in zip(COVARIANCE_DIAGONAL, values):
        matrix[index] = value
    return matrix


def _bridge_config(values: dict) -> BridgeConfig:
    return BridgeConfig(control_mode_from_name(values['control_mode']), values['command_timeout_s'],
                        values['heartbeat_hz'], values['watchdog_ms'], values['telemetry_hz'],
                        values['robot.torque_limit_nm'], telemetry_timeout_s=values['telemetry_timeout_s'],
                        duty_feedforward_full_nm=values['duty_feedforward_full_nm'],
                        drive_limits=DriveLimits(**group_values(values, 'drive_limits.')))


def _check(values: dict) -> None:
    _bridge_config(values)
    RobotParams(**group_values(values, 'robot.'))


PARAMETERS = Schema('hw_bridge', (
    Param('device', STR, '/dev/serial/by-id/usb-wmr_motor_board-if00', 'serial device (a stable by-id / by-path link)'),
    Param('baud', INT, DEFAULT_BAUD, 'line rate (USB CDC ignores it)', 'baud', ge=1, le=10_000_000),
    *BRIDGE_PARAMETERS,
    Param('publish_rate_hz', FLOAT, 200.0, 'rate of odom and joint_states (every TELEMETRY sample is integrated; '
          '>= telemetry_hz: every sample); the control rate', 'Hz', gt=0, le=10_000.0),
    Param('odom_frame_id', STR, 'odom', 'world frame of odom', non_empty=True),
    Param('base_frame_id', STR, 'base_link', 'body frame of odom', non_empty=True),
    Param('initial_pose', FLOAT_LIST, (0.0, 0.0, 0.0), 'pose of base_link in odom at start [x m, y m, yaw rad]', length=3),
    Param('pose_covariance_diagonal', FLOAT_LIST, (1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2),
          'odom pose variances x, y, z, roll, pitch, yaw', length=6, ge=0, dynamic=True),
    Param('twist_covariance_diagonal', FLOAT_LIST, (1e-3, 1e6, 1e6, 1e6, 1e6, 1e-3),
          'the same for the twist; linear.y (lateral slip) is unobserved', length=6, ge=0, dynamic=True),
    *MOTOR_PARAMETERS,
    *DRIVE_LIMIT_PARAMETERS,
    *ROBOT_PARAMETERS,
), checks=(_check,))
"""The hw_bridge's parameters (docs/hw_bridge.md)."""


class HwBridgeNode(Node):
    """Thin adapter from the serial link and ROS to BridgeCore."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('hw_bridge', **node_kwargs)
        self.parameters = NodeParameters(self, PARAMETERS, apply=self._apply_change, others=refuse_sim_time(
            'hw_bridge stamps with the board clock mapped to the host clock'))
        values = self.parameters.values
        robot = RobotParams(**group_values(values, 'robot.'))
        motor = MotorParams(**group_values(values, 'motor.'))
        config = _bridge_config(values)
        odometry = WheelOdometry.from_robot_params(robot, config.drive_limits.max_wheel_rate_rad_s)
        odometry.reset_pose(*values['initial_pose'])
        self.link = LinkManager(values['device'], values['baud'])
        self.core = BridgeCore(config, odometry, motor, self.link.send)

        self.clock_offset = ClockOffset()   # sample times are steady-clock; stamps on the node clock
        self._now_ns = clock_reader(self.get_clock())   # read on every sample and command (docs/robot.md §6)
        # odom and joint_states are written as bytes in place (wmr_common/cdr_messages.py): building and
        # converting the message objects cost more than the rest of a sample's work
        self.odom_encoder = OdometryEncoder(values['odom_frame_id'], values['base_frame_id'])
        self._set_covariances(values)
        self.joints_encoder = JointStateEncoder(WHEEL_JOINTS)
        self._estop_published: bool | None = None
        self._connects = 0   # the link's successful opens the core has been told about
        self.publish_period_s = 1.0 / values['publish_rate_hz']
        self._next_publish_s = -math.inf   # steady-clock stamp from which the next sample is published
        self._next_level_check_s = -math.inf
        self._reported: tuple[Level, bool] | None = None   # (level, connected) of the last diagnostics
        reliable = QoSProfile(depth=10)
        self.odom_pub = self.create_publisher(Odometry, 'odom', reliable)
        self.joints_pub = self.create_publisher(JointState, 'joint_states', reliable)
        self.estop_pub = self.create_publisher(Bool, 'estop', QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', reliable)
        # raw: decoded by wmr_common/cdr_messages.py, a fraction of rclpy's message objects' cost
        self.create_subscription(JointState, 'cmd_wheel_effort', self._on_command, QoSProfile(depth=1), raw=True)
        self.create_service(Trigger, 'reset_estop', self._on_reset_estop)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / max(MIN_POLL_HZ, self.core.config.telemetry_hz), self._poll, clock=steady)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics, clock=steady)

    # --- parameters ---------------------------------------------------------------------------

    def _apply_change(self, values: dict, changed: set) -> None:
        if 'command_timeout_s' in changed:
            self.core.config = dataclasses.replace(self.core.config, command_timeout_s=values['command_timeout_s'])
        self._set_covariances(values)

    def _set_covariances(self, values: dict) -> None:
        self.odom_encoder.set_covariances(covariance_from_diagonal(values['pose_covariance_diagonal']),
                                          covariance_from_diagonal(values['twist_covariance_diagonal']))

    # --- the link -----------------------------------------------------------------------------

    def _poll(self) -> None:
        """The steady-clock timer's job: service the link (see _service_link)."""
        try:
            self._service_link()
        except RuntimeError:   # rclpy's RCLError, e.g. "publisher's context is invalid"
            if self.context.ok():
                raise
            # SIGINT/SIGTERM shut the context down during this callback: its publishers are gone

    def _service_link(self) -> None:
        """Read the link, let the core react, publish the newest sample when due, e-stop and diagnostics changes.

        Every TELEMETRY sample goes into the odometry (BridgeCore.on_message); `odom` and `joint_states`
        go out at publish_rate_hz. The link's counters are read only for diagnostics (state() copies
        them all), the health level every LEVEL_CHECK_PERIOD_S.
        """
        core, link = self.core, self.link
        messages = link.poll()
        # read after the bytes: a receive time taken before them would be early by any preemption
        # in between, and the board clock's minimum-delay mapping would keep that as its offset,
        # stamping every later sample early (docs/hw_bridge.md "Stamps")
        now = time.monotonic()
        connects = link.connects
        if connects != self._connects:         # the port (re)opened in this poll
            if core.connected:                 # the previous connection ended in a failed write
                self._lose_link(now, 'a write failed; the port reopened at once')
            self._connects = connects
            core.on_connected(now)
            self.get_logger().info(f'connected to {link.device}')
        sample = None
        for message, seq in messages:
            result = core.on_message(message, now, seq)
            if result is not None:
                sample = result
        if not link.connected and core.connected:
            self._lose_link(now, link.state().reason)
        core.tick(now)
        if sample is not None and sample.stamp_s >= self._next_publish_s:
            self._publish_sample(sample)
            period = self.publish_period_s
            # on the rate's grid; a gap (silence, a late poll) restarts the grid at this sample
            late = sample.stamp_s >= self._next_publish_s + period
            self._next_publish_s = (sample.stamp_s if late else self._next_publish_s) + period
        latched = core.estop_latched
        if latched is not None and latched != self._estop_published:
            self.estop_pub.publish(Bool(data=latched))
            self._estop_published = latched
            if latched:
                self.get_logger().warning('e-stop latched on the board')
            else:
                self.get_logger().info('e-stop clear')
        if now >= self._next_level_check_s or self._reported is None or core.connected != self._reported[1]:
            self._next_level_check_s = now + LEVEL_CHECK_PERIOD_S
            if (core.health(now)[0], core.connected) != self._reported:
                self._publish_diagnostics()   # at once when the level or the link changes, else once a second

    def _lose_link(self, now: float, reason: str) -> None:
        self.core.on_disconnected(now)
        self.get_logger().warning(f'link to the board lost ({reason}); odometry stops')

    def _publish_sample(self, sample: WheelSample) -> None:
        before_ns = time.monotonic_ns()
        node_ns = self._now_ns()
        node_minus_steady_ns = self.clock_offset.update(before_ns, node_ns, time.monotonic_ns())
        stamp_ns = round(sample.stamp_s * 1e9) + node_minus_steady_ns
        estimate = sample.odometry
        if self.joints_pub.get_subscription_count():   # the wheel states are for recording and display
            self.joints_pub.publish(self.joints_encoder.encode(
                stamp_ns, (estimate.left_wheel_rad, estimate.right_wheel_rad),
                (sample.left_rate_rad_s, sample.right_rate_rad_s), (sample.left_effort_nm, sample.right_effort_nm)))
        # linear.y stays 0: lateral slip is not measured
        self.odom_pub.publish(self.odom_encoder.encode(
            stamp_ns, estimate.x_m, estimate.y_m, 0.0, *yaw_to_quaternion(estimate.yaw_rad),
            sample.linear_m_s, 0.0, 0.0, 0.0, 0.0, sample.angular_rad_s))

    def _on_command(self, serialized: bytes) -> None:
        now = time.monotonic()
        try:
            msg = joint_state_from_cdr(serialized)
            left, right = wheel_torques_from_command(msg)
        except ValueError as error:
            self.core.refuse_command(now)
            self._warn_refused(error)
            return
        stamp_ns = msg.stamp_ns
        age_s = (self._now_ns() - stamp_ns) / 1e9 if stamp_ns else None
        try:
            self.core.on_command(left, right, now, age_s)
        except ValueError as error:
            self._warn_refused(error)

    def _warn_refused(self, error: ValueError) -> None:
        self.get_logger().warning(f'cmd_wheel_effort refused, zero torque: {error}', throttle_duration_sec=5.0)

    def _on_reset_estop(self, request, response):  # Trigger has an empty request
        core = self.core
        if core.request_estop_reset() is None:
            response.success, response.message = False, 'not sent: the link to the board is down'
            return response
        deadline = time.monotonic() + ESTOP_RESET_TIMEOUT_S
        while core.estop_reset_answer() is None and core.connected and time.monotonic() < deadline:
            time.sleep(0.0005)
            self._poll()
        ack = core.estop_reset_answer()
        if ack is None:
            response.success, response.message = False, f'no answer from the board within {ESTOP_RESET_TIMEOUT_S} s'
        elif ack.accepted:
            response.success = True
            response.message = 'board cleared the e-stop latch; it stays disarmed until the next command'
        else:
            response.success, response.message = False, f'board refused the reset: {ack.result.name}'
        return response

    # --- diagnostics --------------------------------------------------------------------------

    def diagnostics_status(self) -> DiagnosticStatus:
        """Link, handshake, arming and every counter of the link, decoder, messages and board."""
        now = time.monotonic()
        level, message = self.core.health(now)
        state = self.link.state()
        if not state.connected:
            message = f'{message}: {state.reason}'
        values = {'device': state.device, 'connected': state.connected, 'link_reason': state.reason,
                  'connects': state.connects, 'disconnects': state.disconnects, 'open_failures': state.open_failures,
                  'tx_frames': state.tx_frames, 'tx_bytes': state.tx_bytes, 'tx_dropped': state.tx_dropped,
                  'last_rx_age_s': f'{now - state.last_rx_s:.3f}' if state.last_rx_s is not None else 'never'}
        values.update({f'rx_{name}': value for name, value in dataclasses.asdict(state.framing).items()})
        values.update({f'rx_{name}': value for name, value in dataclasses.asdict(state.messages).items()})
        values.update(self.core.diagnostic_values(now))
        self._reported = (level, self.core.connected)
        return diagnostics.status(level, 'hw_bridge', message, f'motor board at {state.device}', values)

    def _publish_diagnostics(self) -> None:
        diagnostics.publish(self.diagnostics_pub, self.get_clock().now().to_msg(), self.diagnostics_status())

    def destroy_node(self) -> None:
        self.link.close()
        super().destroy_node()


def main(args=None) -> None:
    sys.exit(run_nodes(lambda: [HwBridgeNode()], args))


if __name__ == '__main__':
    main()
