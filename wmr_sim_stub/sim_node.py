"""`sim_stub` node: the simulator core on the ROS graph, in lockstep or free-running.

Publishes `/clock`, `odom`, `imu/data`, `ground_truth/odom`, `joint_states`, `diagnostics` and
consumes `cmd_wheel_effort` (interfaces.md). In lockstep each step's sensors go out stamped t_k and
the step [t_k, t_k + T] is integrated on the command stamped t_k (wmr_sim_stub.lockstep); free-running,
a steady-clock timer steps at `real_time_factor` and a command older than `command_timeout_s` of sim
time counts as zero torque. The node never uses its own ROS clock: it is the clock.
"""
from __future__ import annotations

import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState

from wmr_common import diagnostics
from wmr_common.node_runtime import run_nodes
from wmr_common.ros_params import declare, declare_config_group, declare_number, on_parameter_change
from wmr_common.ros_time import ns_from_stamp, stamp_from_ns
from wmr_common.wheel_command import WHEEL_JOINTS, wheel_torques_from_command
from wmr_control.geometry import PoseTwist, yaw_to_quaternion
from wmr_control.model import robot_params_from_mapping
from wmr_sim_stub.lockstep import LockstepGate
from wmr_sim_stub.plant import SensorNoise, Simulator, scenario_by_name
from wmr_sim_stub.sensors import (LATERAL_SPEED_UNKNOWN_VARIANCE, POSE_COVARIANCE_DIAGONAL, RobotSensorConfig,
                                  RobotSensors, SENSOR_PARAMETERS)

NOISE_FIELDS = ('position_m', 'yaw_rad', 'speed_m_s', 'yaw_rate_rad_s', 'lateral_speed_m_s', 'gyro_rad_s', 'accel_m_s2')
RUNTIME_PARAMETERS = ('real_time_factor', 'lockstep_timeout_s', 'command_timeout_s')
SENSOR_MODELS = ('ideal', 'robot')
POLL_PERIOD_S = 0.005   # wall period of the lockstep watchdog / readiness check
SETTLE_S = 0.3          # wall time given to discovery once the controller is seen, before step 0


def _check_positive(name: str, value) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f'{name} must be a finite number > 0, got {value!r}')


class SimStubNode(Node):
    """Thin adapter from the Simulator to the contract's topics and the lockstep handshake."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('sim_stub', **node_kwargs)
        robot = robot_params_from_mapping(declare_config_group(self, 'robot', 'robot.yaml'))
        scenario = scenario_by_name(declare(self, 'scenario', 'nominal', 'nominal | noise_lo | noise_hi | friction | mismatch'))
        seed = declare(self, 'seed', 0, 'seed of the torque disturbance (and of sensor noise, + 1000)')
        period = declare(self, 'control_period_s', 0.005, 'sim time per step [s]')
        substep = declare(self, 'max_substep_s', 0.001, 'largest RK4 substep [s]')
        pose = declare(self, 'initial_pose', list(scenario.initial_pose), 'start pose [x m, y m, yaw rad]')
        self.lockstep = declare(self, 'lockstep', True, 'step only on the command stamped t_k')
        self.lockstep_timeout_s = declare(self, 'lockstep_timeout_s', 1.0, 'wall wait for a command before a missed step [s]')
        self.real_time_factor = declare(self, 'real_time_factor', 1.0, 'free-running speed-up over wall time')
        self.command_timeout_s = declare(self, 'command_timeout_s', 0.1, 'free-running: older commands count as zero [s of sim time]')
        start_timeout_s = declare(self, 'start_timeout_s', 10.0, 'lockstep: longest wait for a controller before stepping [s]')
        self.wait_for_subscribers = self.declare_parameter('wait_for_subscribers', Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description='lockstep: topics that must have a subscriber before step 0 (e.g. a recorder\'s)',
            read_only=True)).value or []
        diagnostics_period_s = declare(self, 'diagnostics_period_s', 1.0, 'wall period of diagnostics [s]')
        noise = SensorNoise(**{name: float(declare(self, f'noise.{name}', 0.0, f'sensor noise σ, {name}'))
                               for name in NOISE_FIELDS})
        self.sensor_model = declare(self, 'sensor_model', 'ideal', 'ideal: odom is the true state | robot: what the robot senses',
                                    dynamic_typing=True)
        if self.sensor_model not in SENSOR_MODELS:
            raise ValueError(f'sensor_model must be one of {SENSOR_MODELS}, got {self.sensor_model!r}')
        defaults = RobotSensorConfig()
        sensor_values = {field: declare_number(self, name, getattr(defaults, field), f'robot sensor model: {field}')
                         for name, field in SENSOR_PARAMETERS.items()}
        sensor_config = RobotSensorConfig(**sensor_values)
        if not isinstance(seed, int) or seed < 0:
            raise ValueError(f'seed must be an integer >= 0, got {seed!r}')
        for name, value in (('control_period_s', period), ('max_substep_s', substep),
                            ('start_timeout_s', start_timeout_s), ('diagnostics_period_s', diagnostics_period_s)):
            _check_positive(name, value)
        self._validate_runtime({name: getattr(self, name) for name in RUNTIME_PARAMETERS})
        self.sim = Simulator(robot, scenario, seed=seed, control_period_s=period, max_substep_s=substep,
                             sensor_noise=noise, initial_pose=tuple(pose))
        self.robot_sensors = (RobotSensors(robot, sensor_config, seed, tuple(float(v) for v in pose))
                              if self.sensor_model == 'robot' else None)
        on_parameter_change(self, self._validate_runtime)
        self.add_post_set_parameters_callback(self._apply_runtime)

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
        self.create_subscription(JointState, 'cmd_wheel_effort', self._on_command, QoSProfile(depth=1))

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(POLL_PERIOD_S, self._poll, clock=steady)
        self.create_timer(diagnostics_period_s, self._publish_diagnostics, clock=steady)
        self._free_timer = None

    # --- parameters ---------------------------------------------------------------------------

    def _validate_runtime(self, changes: dict) -> None:
        for name, value in changes.items():
            if name in RUNTIME_PARAMETERS:
                _check_positive(name, value)
            elif name != 'use_sim_time':
                raise ValueError(f'{name} is fixed at start-up; restart sim_stub to change it')
        if changes.get('use_sim_time'):
            raise ValueError('sim_stub publishes /clock itself and must not use sim time')

    def _apply_runtime(self, parameters) -> None:
        for parameter in parameters:
            if parameter.name in RUNTIME_PARAMETERS:
                setattr(self, parameter.name, parameter.value)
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
            if not seen and now - self._created_at < self.get_parameter('start_timeout_s').value:
                return
            if self._ready_at is None:
                self._ready_at = now
            if now - self._ready_at < SETTLE_S:
                return
        self.started = True
        self._wall_start = now
        self._publish_step()
        if not self.lockstep:
            self._free_timer = self.create_timer(self.sim.control_period_s / self.real_time_factor,
                                                 self._free_run, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_command(self, msg: JointState) -> None:
        try:
            torques = wheel_torques_from_command(msg)
        except ValueError as error:
            self.invalid_commands += 1
            self.get_logger().warning(str(error), throttle_duration_sec=5.0)
            return
        stamp_ns = ns_from_stamp(msg.header.stamp)
        if not self.lockstep:
            self.command, self.command_stamp_ns = torques, stamp_ns or self.stamp_ns
        elif self.started and self.gate.command(stamp_ns):
            self._advance(*torques)

    def _free_run(self) -> None:
        fresh = (self.command_stamp_ns is not None
                 and self.stamp_ns - self.command_stamp_ns <= self.command_timeout_s * 1e9)
        self._advance(*(self.command if fresh else (0.0, 0.0)))

    def _advance(self, torque_left_nm: float, torque_right_nm: float) -> None:
        self.sim.step(torque_left_nm, torque_right_nm)
        self.gate.counters.steps = self.sim.steps
        self._publish_step()

    # --- messages -----------------------------------------------------------------------------

    def _build_messages(self, noise: SensorNoise) -> None:
        """Preallocate the per-step messages (construction costs more than filling them)."""
        self.clock_msg = ClockMsg()
        self.odom_msg, self.truth_msg = Odometry(), Odometry()
        for msg in (self.odom_msg, self.truth_msg):
            msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
        pose_cov = [0.0] * 36
        pose_cov[0] = pose_cov[7] = noise.position_m ** 2
        pose_cov[35] = noise.yaw_rad ** 2
        twist_cov = [0.0] * 36
        twist_cov[0], twist_cov[7], twist_cov[35] = noise.speed_m_s ** 2, noise.lateral_speed_m_s ** 2, noise.yaw_rate_rad_s ** 2
        self.odom_msg.pose.covariance, self.odom_msg.twist.covariance = pose_cov, twist_cov
        self.imu_msg = Imu()
        self.imu_msg.header.frame_id = 'imu_link'
        self.imu_msg.orientation_covariance = [0.0] * 8 + [noise.yaw_rad ** 2]
        self.imu_msg.angular_velocity_covariance = [0.0] * 8 + [noise.gyro_rad_s ** 2]
        self.imu_msg.linear_acceleration_covariance = [noise.accel_m_s2 ** 2, 0.0, 0.0, 0.0, noise.accel_m_s2 ** 2,
                                                       0.0, 0.0, 0.0, noise.accel_m_s2 ** 2]
        self.joints_msg = JointState()
        self.joints_msg.name = list(WHEEL_JOINTS)
        if self.robot_sensors is not None:   # the robot's drivers' covariances (docs/simulator.md "Robot sensors")
            self.odom_msg.pose.covariance = [POSE_COVARIANCE_DIAGONAL[i // 6] if i % 7 == 0 else 0.0 for i in range(36)]
            config = self.robot_sensors.config
            c = config.attitude_noise_rad ** 2
            self.imu_msg.orientation_covariance = [c, 0.0, 0.0, 0.0, c, 0.0, 0.0, 0.0, config.yaw_noise_rad ** 2]

    @staticmethod
    def _fill_odometry(msg: Odometry, stamp, reading: PoseTwist) -> None:
        msg.header.stamp = stamp
        msg.pose.pose.position.x, msg.pose.pose.position.y = reading.x, reading.y
        q = msg.pose.pose.orientation
        q.x, q.y, q.z, q.w = yaw_to_quaternion(reading.yaw)
        msg.twist.twist.linear.x, msg.twist.twist.linear.y = reading.v, reading.lateral_speed
        msg.twist.twist.angular.z = reading.omega

    def _publish_step(self, resend: bool = False) -> None:
        """/clock first, then the sensors, all stamped t_k (interfaces.md lockstep step 1)."""
        sim, stamp_ns = self.sim, self.stamp_ns
        stamp = stamp_from_ns(stamp_ns)
        fixes = []
        if not resend:
            self._odometry, self._truth, self._imu, self._wheels = sim.odometry(), sim.ground_truth(), sim.imu(), sim.wheels()
            if self.robot_sensors is not None:
                self._robot_odom, self._robot_imu, fixes = self.robot_sensors.read(sim)
        self.clock_msg.clock = stamp
        self.clock_pub.publish(self.clock_msg)
        self._fill_odometry(self.truth_msg, stamp, self._truth)
        if self.robot_sensors is None:
            self._fill_odometry(self.odom_msg, stamp, self._odometry)
            imu = self._imu
            self.imu_msg.header.stamp = stamp
            q = self.imu_msg.orientation
            q.x, q.y, q.z, q.w = yaw_to_quaternion(imu.yaw)
            self.imu_msg.angular_velocity.z = imu.gyro_z
            a = self.imu_msg.linear_acceleration
            a.x, a.y, a.z = imu.accel_x, imu.accel_y, imu.accel_z
        else:
            self._fill_robot_sensors(stamp)
            for fix in fixes:
                self.fix_pub.publish(_fix_message(fix))
        w = self._wheels
        self.joints_msg.header.stamp = stamp
        self.joints_msg.position = [w.angle_left_rad, w.angle_right_rad]
        self.joints_msg.velocity = [w.rate_left_rad_s, w.rate_right_rad_s]
        self.joints_msg.effort = [w.torque_left_nm, w.torque_right_nm]
        self.truth_pub.publish(self.truth_msg)
        self.joints_pub.publish(self.joints_msg)
        self.imu_pub.publish(self.imu_msg)
        self.odom_pub.publish(self.odom_msg)   # last: the controller computes on odom
        if self.lockstep and not resend:
            now = self._wall()
            # step 0 waits up to start_timeout_s for its answer: a controller answers once it is ready
            patience = self._wall_start + self.get_parameter('start_timeout_s').value if self.sim.steps == 0 else None
            self.gate.published(stamp_ns, now, patience)

    def _fill_robot_sensors(self, stamp) -> None:
        odom, imu = self._robot_odom, self._robot_imu
        self._fill_odometry(self.odom_msg, stamp, PoseTwist(odom.x_m, odom.y_m, odom.yaw_rad, odom.v_m_s,
                                                            odom.omega_rad_s, 0.0))
        twist_cov = [0.0] * 36
        twist_cov[0], twist_cov[7], twist_cov[35] = odom.var_v, LATERAL_SPEED_UNKNOWN_VARIANCE, odom.var_omega
        twist_cov[14] = twist_cov[21] = twist_cov[28] = LATERAL_SPEED_UNKNOWN_VARIANCE
        self.odom_msg.twist.covariance = twist_cov
        msg = self.imu_msg
        msg.header.stamp = stamp
        q = msg.orientation
        q.x, q.y, q.z, q.w = quaternion_from_euler(imu.roll_rad, imu.pitch_rad, imu.yaw_rad)
        g, a = msg.angular_velocity, msg.linear_acceleration
        g.x, g.y, g.z = imu.gyro
        a.x, a.y, a.z = imu.accel
        msg.angular_velocity_covariance = [imu.var_gyro, 0.0, 0.0, 0.0, imu.var_gyro, 0.0, 0.0, 0.0, imu.var_gyro]
        msg.linear_acceleration_covariance = [imu.var_accel, 0.0, 0.0, 0.0, imu.var_accel, 0.0, 0.0, 0.0, imu.var_accel]

    def diagnostics_status(self) -> DiagnosticStatus:
        """Health of the simulator: counters of the handshake and achieved speed."""
        c, sim = self.gate.counters, self.sim
        wall = self._wall() - self._wall_start if self._wall_start is not None else 0.0
        level, message = DiagnosticStatus.OK, 'running'
        if not self.started:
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
