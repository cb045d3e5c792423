"""`sim_stub` node: the simulator core on the ROS graph, in lockstep or free-running.

Publishes `/clock`, `odom`, `imu/data`, `ground_truth/odom`, `joint_states`, `diagnostics` and
consumes `cmd_wheel_effort` (interfaces.md). In lockstep each step's sensors go out stamped t_k and
the step [t_k, t_k + T] is integrated on the command stamped t_k (wmr_sim_stub.lockstep); free-running,
a steady-clock timer steps at `real_time_factor` and a command older than `command_timeout_s` of sim
time, or stamped further ahead than that, counts as zero torque. The node never uses its own ROS clock: it is the clock.

The run can end (docs/robot.md, "When a simulation ends"): with `end_after_reference_s` >= 0 the
simulator stops stepping that many sim seconds after the last point of the reference on `trajectory`
(from its header stamp, or from the sim time it was received when the stamp is zero), then exits
(`at_end: exit`, which ends `ros2 launch`) or holds still and idle (`hold`: no stepping, no messages
but diagnostics). Negative: it steps for ever.
"""
from __future__ import annotations

import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_common import diagnostics
from wmr_common.cdr_messages import ImuEncoder, JointStateEncoder, OdometryEncoder, clock_to_cdr, joint_state_from_cdr
from wmr_common.node_runtime import run_nodes
from wmr_common.parameters import BOOL, FLOAT, FLOAT_LIST, INT, STR, STR_LIST, Param, Schema, group_values
from wmr_common.ros_params import NodeParameters, refuse_sim_time
from wmr_common.ros_time import stamp_from_ns
from wmr_common.wheel_command import WHEEL_JOINTS, wheel_torques_from_command
from wmr_control.geometry import PoseTwist, yaw_to_quaternion
from wmr_control.model import ROBOT_PARAMETERS, RobotParams
from wmr_control.trajectory_msgs_codec import stamp_to_seconds
from wmr_control.trajectory_node import REFERENCE_QOS
from wmr_sim_stub.ground_truth import odometry_to_cdr
from wmr_sim_stub.lockstep import LockstepGate
from wmr_sim_stub.plant import NOISE_PARAMETERS, SCENARIOS, SensorNoise, Simulator, scenario_by_name
from wmr_sim_stub.sensors import (LATERAL_SPEED_UNKNOWN_VARIANCE, POSE_COVARIANCE_DIAGONAL, SENSOR_PARAMETERS,
                                  RobotSensorConfig, RobotSensors)

SENSOR_MODELS = ('ideal', 'robot')
POLL_PERIOD_S = 0.005   # wall period of the lockstep watchdog / readiness check
PARAMETERS = Schema('sim_stub', (
    Param('scenario', STR, 'nominal', 'plant preset: one of the scenarios above (controllers.md §10)', choices=tuple(SCENARIOS)),
    Param('seed', INT, 0, 'seed of the torque disturbance (and of sensor noise, + 1000)', ge=0, le=2**32 - 1),
    Param('control_period_s', FLOAT, 0.005, 'sim time per step', 's', gt=0, le=1.0),
    Param('max_substep_s', FLOAT, 0.001, 'largest RK4 substep', 's', gt=0, le=0.1),
    Param('initial_pose', FLOAT_LIST, None, "start pose [x m, y m, yaw rad]; unset: the scenario's", length=3,
          optional=True),
    Param('lockstep', BOOL, True, 'step only on the command stamped t_k'),
    Param('lockstep_timeout_s', FLOAT, 1.0, 'wall wait for a command before a missed step', 's', gt=0, le=60.0,
          dynamic=True),
    Param('real_time_factor', FLOAT, 1.0, 'free-running speed-up over wall time', gt=0, le=1000.0, dynamic=True),
    Param('command_timeout_s', FLOAT, 0.1, 'free-running: older commands count as zero', 's of sim time', gt=0,
          le=0.5, dynamic=True),
    Param('start_timeout_s', FLOAT, 10.0, 'lockstep: longest wait for a controller before stepping', 's', gt=0,
          le=3600.0),
    Param('discovery_settle_s', FLOAT, 0.3, 'lockstep: wall time given to discovery once the controller and the '
          'subscribers are seen, before step 0 (nodes in one process match at once: `wmr run` gives 0.02)', 's', ge=0,
          le=10.0),
    Param('wait_for_subscribers', STR_LIST, (), "lockstep: topics that must have a subscriber before step 0 (e.g. a "
          "recorder's)"),
    Param('diagnostics_period_s', FLOAT, 1.0, 'wall period of diagnostics', 's', gt=0, le=60.0),
    Param('end_after_reference_s', FLOAT, -1.0, "sim time after the reference's last point at which the run ends "
          '(from its header stamp, or its arrival when the stamp is zero); negative: never', 's', ge=-1.0, le=3600.0),
    Param('at_end', STR, 'exit', 'at the end of the run: exit (the process ends, code 0) or hold (no more steps '
          'or messages but diagnostics: idle until stopped)', choices=('exit', 'hold')),
    *NOISE_PARAMETERS,
    Param('sensor_model', STR, 'ideal', 'ideal: odom is the true state; robot: what the robot senses (the '
          'odom.*, imu.*, localization.* parameters, docs/simulator.md "Robot sensors")', choices=SENSOR_MODELS),
    *SENSOR_PARAMETERS,
    *ROBOT_PARAMETERS,
), checks=(lambda values: RobotParams(**group_values(values, 'robot.')),))
"""The simulator node's parameters (docs/simulator.md)."""


class SimStubNode(Node):
    """Thin adapter from the Simulator to the contract's topics and the lockstep handshake."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('sim_stub', **node_kwargs)
        self.parameters = NodeParameters(self, PARAMETERS, apply=self._apply_runtime, others=refuse_sim_time(
            'sim_stub publishes /clock itself and must not use sim time'))
        values = self.parameters.values
        scenario = scenario_by_name(values['scenario'])
        period = values['control_period_s']
        self.lockstep = values['lockstep']
        self.lockstep_timeout_s = values['lockstep_timeout_s']
        self.real_time_factor = values['real_time_factor']
        self.command_timeout_s = values['command_timeout_s']
        self.wait_for_subscribers = list(values['wait_for_subscribers'])
        self.end_after_reference_s, self.at_end = values['end_after_reference_s'], values['at_end']
        self.end_ns: int | None = None     # sim time at which the run ends, once the reference is known
        self.ended = False
        self.finished = False              # run_nodes ends the process when this is set (at_end: exit)
        noise = SensorNoise(**group_values(values, 'noise.'))
        pose = values['initial_pose'] if values['initial_pose'] is not None else scenario.initial_pose
        robot = RobotParams(**group_values(values, 'robot.'))
        self.sim = Simulator(robot, scenario, seed=values['seed'], control_period_s=period,
                             max_substep_s=values['max_substep_s'], sensor_noise=noise, initial_pose=tuple(pose))
        self.sensor_model = values['sensor_model']
        sensor_config = RobotSensorConfig.from_values(values)
        self.robot_sensors = (RobotSensors(robot, sensor_config, values['seed'], tuple(pose))
                              if self.sensor_model == 'robot' else None)

        self.period_ns = round(period * 1e9)
        self.gate = LockstepGate(self.lockstep_timeout_s)
        self.invalid_commands = 0
        self.command = (0.0, 0.0)          # (left, right) N·m
        self.command_stamp_ns = None
        self.started = False
        self._wall = time.monotonic
        self._created_at = self._wall()
        self._ready_at = None
        self._wall_start = None
        self._build_messages(noise)

        reliable = QoSProfile(depth=10)
        self.clock_pub = self.create_publisher(ClockMsg, '/clock', reliable)
        self.odom_pub = self.create_publisher(Odometry, 'odom', reliable)
        self.imu_pub = self.create_publisher(Imu, 'imu/data', reliable)
        self.truth_pub = self.create_publisher(Odometry, 'ground_truth/odom', reliable)
        self.fix_pub = (self.create_publisher(PoseWithCovarianceStamped, 'localization/pose', reliable)
                        if self.robot_sensors is not None and sensor_config.fix_rate_hz > 0 else None)
        self.joints_pub = self.create_publisher(JointState, 'joint_states', reliable)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', reliable)
        # raw: decoded by wmr_common/cdr_messages.py (rclpy's message objects cost more than the step's physics)
        self.create_subscription(JointState, 'cmd_wheel_effort', self._on_command, QoSProfile(depth=1), raw=True)
        if self.end_after_reference_s >= 0:
            self.create_subscription(MultiDOFJointTrajectory, 'trajectory', self._on_reference, REFERENCE_QOS)

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._poll_timer = self.create_timer(POLL_PERIOD_S, self._poll, clock=steady)
        self.create_timer(values['diagnostics_period_s'], self._publish_diagnostics, clock=steady)
        self._free_timer = None

    # --- parameters ---------------------------------------------------------------------------

    def _apply_runtime(self, values: dict, changed: set) -> None:
        for name in changed:
            setattr(self, name, values[name])
        self.gate.timeout_s = self.lockstep_timeout_s
        self.gate.resend_period_s = self.lockstep_timeout_s / 4
        if self._free_timer is not None:
            self._free_timer.timer_period_ns = round(self.sim.control_period_s / self.real_time_factor * 1e9)

    # --- stepping -----------------------------------------------------------------------------

    @property
    def stamp_ns(self) -> int:
        return self.sim.steps * self.period_ns

    def _poll(self) -> None:
        now = self._wall()
        if not self.started:
            self._start_when_ready(now)
        elif self.lockstep:
            if self.gate.timed_out(now):
                self._advance(0.0, 0.0)
            elif self.gate.should_resend(now):
                self._publish_step(resend=True)

    def _start_when_ready(self, now: float) -> None:
        """Lockstep waits for a controller (a cmd_wheel_effort publisher and an odom subscriber) and for
        a subscriber on each of `wait_for_subscribers`."""
        if self.lockstep:
            seen = (self.count_publishers('cmd_wheel_effort') > 0 and self.count_subscribers('odom') > 0
                    and all(self.count_subscribers(topic) > 0 for topic in self.wait_for_subscribers))
            if not seen and now - self._created_at < self.parameters['start_timeout_s']:
                return
            if self._ready_at is None:
                self._ready_at = now
            if now - self._ready_at < self.parameters['discovery_settle_s']:
                return
        self.started = True
        self._wall_start = now
        self._publish_step()
        if not self.lockstep:
            self._free_timer = self.create_timer(self.sim.control_period_s / self.real_time_factor,
                                                 self._free_run, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_reference(self, msg: MultiDOFJointTrajectory) -> None:
        """The run ends end_after_reference_s after the newest reference's last point."""
        if not msg.points:
            return
        try:
            start_s = stamp_to_seconds(msg.header.stamp) or self.sim.t
            end_s = start_s + stamp_to_seconds(msg.points[-1].time_from_start) + self.end_after_reference_s
        except (TypeError, ValueError, OverflowError):
            return
        if math.isfinite(end_s):
            self.end_ns = round(end_s * 1e9)
            self.get_logger().info(f'the run ends at t = {end_s:.3f} s of sim time ({self.at_end})')

    def _end_run(self) -> None:
        """Stop stepping for good: exit, or stay up idle (timers off but diagnostics)."""
        self.ended = True
        self.get_logger().info(f'run over at t = {self.sim.t:.3f} s of sim time: '
                               f'{"exiting" if self.at_end == "exit" else "holding (idle) until stopped"}')
        for timer in (self._poll_timer, self._free_timer):
            if timer is not None:
                timer.cancel()
        self.finished = self.at_end == 'exit'

    def _on_command(self, serialized: bytes) -> None:
        try:
            msg = joint_state_from_cdr(serialized)
            torques = wheel_torques_from_command(msg)
        except ValueError as error:
            self.invalid_commands += 1
            self.get_logger().warning(str(error), throttle_duration_sec=5.0)
            return
        stamp_ns = msg.stamp_ns
        if not self.lockstep:
            ahead_s = (stamp_ns - self.stamp_ns) / 1e9
            if ahead_s > self.command_timeout_s:   # would count as fresh until sim time reached its stamp
                self.invalid_commands += 1
                self.command_stamp_ns = None       # zero torque at once
                self.get_logger().warning(f'command stamped {ahead_s:.3f} s of sim time ahead of the simulation '
                                          f'(more than command_timeout_s): zero torque', throttle_duration_sec=5.0)
                return
            self.command, self.command_stamp_ns = torques, stamp_ns or self.stamp_ns
        elif self.started and self.gate.command(stamp_ns):
            self._advance(*torques)

    def _free_run(self) -> None:
        fresh = (self.command_stamp_ns is not None
                 and self.stamp_ns - self.command_stamp_ns <= self.command_timeout_s * 1e9)
        self._advance(*(self.command if fresh else (0.0, 0.0)))

    def _advance(self, torque_left_nm: float, torque_right_nm: float) -> None:
        if self.ended:
            return
        self.sim.step(torque_left_nm, torque_right_nm)
        self.gate.counters.steps = self.sim.steps
        self._publish_step()
        if self.end_ns is not None and self.stamp_ns >= self.end_ns:
            self._end_run()

    # --- messages -----------------------------------------------------------------------------

    def _build_messages(self, noise: SensorNoise) -> None:
        """The per-step messages as CDR templates (wmr_common/cdr_messages.py), published raw: building and
        converting rclpy messages cost more than the step's physics (docs/simulator.md, "Speed")."""
        pose_cov = [0.0] * 36
        pose_cov[0] = pose_cov[7] = noise.position_m ** 2
        pose_cov[35] = noise.yaw_rad ** 2
        twist_cov = [0.0] * 36
        twist_cov[0], twist_cov[7], twist_cov[35] = noise.speed_m_s ** 2, noise.lateral_speed_m_s ** 2, noise.yaw_rate_rad_s ** 2
        orientation_cov = [0.0] * 8 + [noise.yaw_rad ** 2]
        if self.robot_sensors is not None:   # the robot's drivers' covariances (docs/simulator.md "Robot sensors")
            pose_cov = [POSE_COVARIANCE_DIAGONAL[i // 6] if i % 7 == 0 else 0.0 for i in range(36)]
            config = self.robot_sensors.config
            c = config.attitude_noise_rad ** 2
            orientation_cov = [c, 0.0, 0.0, 0.0, c, 0.0, 0.0, 0.0, config.yaw_noise_rad ** 2]
        self._pose_covariance, self._orientation_covariance = pose_cov, orientation_cov
        self.odom_encoder = OdometryEncoder('odom', 'base_link', pose_cov, twist_cov)
        self.truth_encoder = OdometryEncoder('odom', 'base_link')
        accel = noise.accel_m_s2 ** 2
        self.imu_encoder = ImuEncoder('imu_link', orientation_cov, [0.0] * 8 + [noise.gyro_rad_s ** 2],
                                      [accel, 0.0, 0.0, 0.0, accel, 0.0, 0.0, 0.0, accel])
        self.joints_encoder = JointStateEncoder(WHEEL_JOINTS)
        self._robot_variances = None   # (var v, var ω, var gyro, var accel) in the templates (robot sensors)

    def _publish_step(self, resend: bool = False) -> None:
        """/clock first, then the sensors, all stamped t_k (interfaces.md lockstep step 1).

        `odom` always goes out (it paces the lockstep); /clock, ground truth, joint states and the IMU
        only while someone subscribes (each publication costs about as much as the physics of a step,
        docs/simulator.md "Speed"). The readings are taken either way, so that the sensor noise streams
        do not depend on who listens.
        """
        sim, stamp_ns = self.sim, self.stamp_ns
        fixes = []
        if not resend:
            self._odometry, self._truth, self._imu, self._wheels = sim.odometry(), sim.ground_truth(), sim.imu(), sim.wheels()
            if self.robot_sensors is not None:
                self._robot_odom, self._robot_imu, fixes = self.robot_sensors.read(sim)
        if self.clock_pub.get_subscription_count():
            self.clock_pub.publish(clock_to_cdr(stamp_ns))
        if self.truth_pub.get_subscription_count():
            self.truth_pub.publish(odometry_to_cdr(self.truth_encoder, stamp_ns, self._truth))
        if self.joints_pub.get_subscription_count():
            w = self._wheels
            self.joints_pub.publish(self.joints_encoder.encode(
                stamp_ns, (w.angle_left_rad, w.angle_right_rad), (w.rate_left_rad_s, w.rate_right_rad_s),
                (w.torque_left_nm, w.torque_right_nm)))
        if self.robot_sensors is not None:
            odom, imu = self._robot_odom, self._robot_imu
            self._set_robot_variances(odom, imu)
            for fix in fixes:
                self.fix_pub.publish(_fix_message(fix))
            if self.imu_pub.get_subscription_count():
                self.imu_pub.publish(self.imu_encoder.encode(
                    stamp_ns, *quaternion_from_euler(imu.roll_rad, imu.pitch_rad, imu.yaw_rad), *imu.gyro, *imu.accel))
            odom_cdr = odometry_to_cdr(self.odom_encoder, stamp_ns, PoseTwist(
                odom.x_m, odom.y_m, odom.yaw_rad, odom.v_m_s, odom.omega_rad_s, 0.0))
        else:
            if self.imu_pub.get_subscription_count():
                imu = self._imu
                self.imu_pub.publish(self.imu_encoder.encode(stamp_ns, *yaw_to_quaternion(imu.yaw), 0.0, 0.0,
                                                             imu.gyro_z, imu.accel_x, imu.accel_y, imu.accel_z))
            odom_cdr = odometry_to_cdr(self.odom_encoder, stamp_ns, self._odometry)
        self.odom_pub.publish(odom_cdr)   # last: the controller computes on odom
        if self.lockstep and not resend:
            now = self._wall()
            # step 0 waits up to start_timeout_s for its answer: a controller answers once it is ready
            patience = self._wall_start + self.parameters['start_timeout_s'] if self.sim.steps == 0 else None
            self.gate.published(stamp_ns, now, patience)

    def _set_robot_variances(self, odom, imu) -> None:
        """The robot sensors' reported variances into the odom and IMU templates, when they change."""
        variances = (odom.var_v, odom.var_omega, imu.var_gyro, imu.var_accel)
        if variances == self._robot_variances:
            return
        self._robot_variances = variances
        twist_cov = [0.0] * 36
        twist_cov[0], twist_cov[7], twist_cov[35] = odom.var_v, LATERAL_SPEED_UNKNOWN_VARIANCE, odom.var_omega
        twist_cov[14] = twist_cov[21] = twist_cov[28] = LATERAL_SPEED_UNKNOWN_VARIANCE
        self.odom_encoder.set_covariances(self._pose_covariance, twist_cov)
        self.imu_encoder.set_covariances(
            self._orientation_covariance, [imu.var_gyro, 0.0, 0.0, 0.0, imu.var_gyro, 0.0, 0.0, 0.0, imu.var_gyro],
            [imu.var_accel, 0.0, 0.0, 0.0, imu.var_accel, 0.0, 0.0, 0.0, imu.var_accel])

    def diagnostics_status(self) -> DiagnosticStatus:
        """Health of the simulator: counters of the handshake and achieved speed."""
        c, sim = self.gate.counters, self.sim
        wall = self._wall() - self._wall_start if self._wall_start is not None else 0.0
        level, message = DiagnosticStatus.OK, 'running'
        if self.ended:
            message = 'run over: holding' if self.at_end == 'hold' else 'run over'
        elif not self.started:
            level, message = DiagnosticStatus.WARN, 'waiting for a controller (cmd_wheel_effort publisher, odom subscriber)'
        elif c.missed:
            level, message = DiagnosticStatus.WARN, f'{c.missed} lockstep steps missed (zero torque)'
        values = {'sim_time_s': f'{sim.t:.6f}', 'steps': sim.steps, 'answered': c.answered, 'missed': c.missed,
                  'ignored_commands': c.ignored, 'resent': c.resent, 'invalid_commands': self.invalid_commands,
                  'real_time_factor_achieved': f'{sim.t / wall:.2f}' if wall > 0 else '0',
                  'scenario': sim.scenario.name, 'seed': sim.seed, 'lockstep': self.lockstep}
        return diagnostics.status(level, 'sim_stub', message, 'wmr_sim_stub', values)

    def _publish_diagnostics(self) -> None:
        diagnostics.publish(self.diagnostics_pub, stamp_from_ns(self.stamp_ns), self.diagnostics_status())


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of R = Rz(yaw)·Ry(pitch)·Rx(roll) (the HWT901B's angle convention, docs/imu.md)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def _fix_message(fix) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.stamp, msg.header.frame_id = stamp_from_ns(round(fix.stamp_s * 1e9)), 'odom'
    msg.pose.pose.position.x, msg.pose.pose.position.y = fix.x_m, fix.y_m
    q = msg.pose.pose.orientation
    q.x, q.y, q.z, q.w = yaw_to_quaternion(fix.yaw_rad)
    cov = [0.0] * 36
    cov[0] = cov[7] = fix.var_position
    cov[35] = fix.var_yaw
    cov[14] = cov[21] = cov[28] = LATERAL_SPEED_UNKNOWN_VARIANCE
    msg.pose.covariance = cov
    return msg


def main(args=None) -> None:
    sys.exit(run_nodes(lambda: [SimStubNode()], args))


if __name__ == '__main__':
    main()
