"""CPU of the controller and hw_bridge processes against bare rclpy nodes doing the same messaging.

Issue targets: controller <= 1.1x its floor, hw_bridge <= 1.1x its floor. Each subject runs as its own
process (EventsExecutor, as deployed); this process drives it and counts what it answers. Variants are
interleaved round by round (--repeat), each measured over --window-s after a warm-up; printed: % of
one core, CPU µs per control step, and the ratio to the floor of the same round; then medians.

controller (trigger timer at 200 Hz, AFNNDSC; this process publishes the circle and odom at 200 Hz on it, so
that every step runs the whole control law):
  floor          bare node: the controller's subscriptions, a 200 Hz timer publishing the command
  floor+debug    the same, also publishing reference, tracking_error and state every step (the old messaging)
  debug 200 Hz   controller, debug outputs every step (the default), subscribed here (a recorder running)
  debug 20 Hz    controller, debug_rate_hz 20, subscribed here
  debug off      controller, debug_rate_hz 0 (odom taken at each step: poll_inputs, the default)
  debug off, callbacks   the same with poll_inputs false: odom in a callback of its own (as before)
hw_bridge (mock_board streaming TELEMETRY at 500 Hz; this process publishes commands at 200 Hz):
  floor          bare node: the same link (poll, decode), odom at 200 Hz, a frame per command
  publish 200    hw_bridge, publish_rate_hz 200 (the default)
  publish 500    hw_bridge, publish_rate_hz 500 (every sample, as before)

    .venv/bin/python bench/bench_node_cpu.py [controller|bridge|both] [--window-s 10] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'bench'))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 110))

import rclpy  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cpu_usage import CpuMeter  # noqa: E402
from wmr_common.node_runtime import make_executor  # noqa: E402
from wmr_common.ros_time import stamp_from_ns  # noqa: E402
from wmr_common.wheel_command import WHEEL_JOINTS  # noqa: E402
from wmr_control.geometry import yaw_to_quaternion  # noqa: E402

RATE_HZ = 200.0
WARM_UP_S = 4.0
REFERENCE_DELAY_NS = 2_000_000_000   # the controller's reference starts this long after the driver (in the warm-up)
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
DEBUG_TOPICS = ('controller/reference', 'controller/tracking_error', 'controller/state')


# --- the bare nodes (run as child processes: this file with --bare-controller / --bare-bridge) ------

def bare_controller(debug: bool) -> None:
    """The controller's messaging without its computation: a command per 200 Hz tick (and the debug outputs)."""
    from diagnostic_msgs.msg import DiagnosticArray  # noqa: PLC0415
    from geometry_msgs.msg import Vector3Stamped  # noqa: PLC0415
    from rclpy.clock import Clock, ClockType  # noqa: PLC0415
    from sensor_msgs.msg import Imu  # noqa: PLC0415
    from std_msgs.msg import Bool, Float64MultiArray  # noqa: PLC0415
    from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: PLC0415

    from wmr_common.node_runtime import run_nodes  # noqa: PLC0415

    class Bare(Node):
        def __init__(self) -> None:
            super().__init__('controller')
            self.command = JointState(name=list(WHEEL_JOINTS), effort=[0.0, 0.0])
            self.latest = None
            self.cmd_pub = self.create_publisher(JointState, 'cmd_wheel_effort', QoSProfile(depth=1))
            self.debug = [(self.create_publisher(kind, topic, QoSProfile(depth=10)), kind())
                          for kind, topic in zip((Odometry, Vector3Stamped, Float64MultiArray), DEBUG_TOPICS)] if debug else []
            self.diagnostics_pub = self.create_publisher(DiagnosticArray, 'diagnostics', QoSProfile(depth=10))
            self.create_subscription(Odometry, 'odom', self._on_odom, qos_profile_sensor_data)
            self.create_subscription(Imu, 'imu/data', lambda msg: None, qos_profile_sensor_data)
            self.create_subscription(MultiDOFJointTrajectory, 'trajectory', lambda msg: None, LATCHED)
            self.create_subscription(Bool, 'estop', lambda msg: None, LATCHED)
            self.create_timer(1.0 / RATE_HZ, self._step)
            self.create_timer(1.0, lambda: self.diagnostics_pub.publish(DiagnosticArray()),
                              clock=Clock(clock_type=ClockType.STEADY_TIME))

        def _on_odom(self, msg) -> None:
            self.latest = msg.pose.pose.position.x

        def _step(self) -> None:
            self.command.header.stamp = self.get_clock().now().to_msg()
            self.command.effort = [0.1, 0.1]
            self.cmd_pub.publish(self.command)
            for publisher, msg in self.debug:
                publisher.publish(msg)

    sys.exit(run_nodes(lambda: [Bare()], ['--ros-args']))


def bare_bridge(device: str, publish_rate_hz: float) -> None:
    """hw_bridge's messaging without its core: poll and decode the link, odom at the rate, a frame per command."""
    from rclpy.clock import Clock, ClockType  # noqa: PLC0415

    from wmr_common.node_runtime import run_nodes  # noqa: PLC0415
    from wmr_common.wheel_command import wheel_torques_from_command  # noqa: PLC0415
    from wmr_hw_bridge.link import LinkManager  # noqa: PLC0415
    from wmr_hw_bridge.messages import Telemetry, WheelTorqueCommand  # noqa: PLC0415

    class Bare(Node):
        def __init__(self) -> None:
            super().__init__('hw_bridge')
            self.link = LinkManager(device)
            self.odom = Odometry()
            self.odom.header.frame_id, self.odom.child_frame_id = 'odom', 'base_link'   # as hw_bridge's
            self.next_publish = 0.0
            self.odom_pub = self.create_publisher(Odometry, 'odom', QoSProfile(depth=10))
            self.create_publisher(JointState, 'joint_states', QoSProfile(depth=10))
            self.create_subscription(JointState, 'cmd_wheel_effort', self._on_command, QoSProfile(depth=1))
            self.create_timer(1.0 / 500.0, self._poll, clock=Clock(clock_type=ClockType.STEADY_TIME))

        def _poll(self) -> None:
            latest = None
            for received in self.link.poll():
                if isinstance(received.message, Telemetry):
                    latest = received.message
            now = time.monotonic()
            if latest is not None and now >= self.next_publish:
                self.next_publish = now + 1.0 / publish_rate_hz
                self.odom.header.stamp = self.get_clock().now().to_msg()
                self.odom.pose.pose.position.x = float(latest.left_count)
                self.odom_pub.publish(self.odom)

        def _on_command(self, msg) -> None:
            left, right = wheel_torques_from_command(msg)
            self.link.send(WheelTorqueCommand(left, right))

    sys.exit(run_nodes(lambda: [Bare()], ['--ros-args']))


# --- the driver (this process) ----------------------------------------------------------------------

class Driver(Node):
    """Publishes odom (controller runs) or commands (bridge runs) at 200 Hz; counts the answers."""

    def __init__(self, context, publishes: str, debug_subscribers: bool = False) -> None:
        super().__init__('bench_driver', context=context)
        self.answers = self.driven = 0
        self.publishes = publishes
        if publishes == 'odom':
            from wmr_control.trajectories import discretise, make_trajectory  # noqa: PLC0415
            from wmr_control.trajectory_msgs_codec import trajectory_to_msg  # noqa: PLC0415
            from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: PLC0415

            self.pub = self.create_publisher(Odometry, 'odom', QoSProfile(depth=10))
            self.msg = Odometry()
            self.msg.header.frame_id = 'odom'   # the controller's world_frame
            self.circle = make_trajectory('circle', duration_s=120.0)
            # the reference starts at this stamp and the odometry follows it exactly, so the controller
            # runs its whole control law on every step (a robot left behind would latch a tracking error)
            self.start_ns = self.get_clock().now().nanoseconds + REFERENCE_DELAY_NS
            self.trajectory_pub = self.create_publisher(MultiDOFJointTrajectory, 'trajectory', LATCHED)
            self.trajectory_pub.publish(trajectory_to_msg(discretise(self.circle, 100), start_time_s=self.start_ns / 1e9))
            self.create_subscription(JointState, 'cmd_wheel_effort', self._on_answer, QoSProfile(depth=1000))
            if debug_subscribers:
                from geometry_msgs.msg import Vector3Stamped  # noqa: PLC0415
                from std_msgs.msg import Float64MultiArray  # noqa: PLC0415
                for kind, topic in zip((Odometry, Vector3Stamped, Float64MultiArray), DEBUG_TOPICS):
                    self.create_subscription(kind, topic, lambda msg: None, QoSProfile(depth=100))
        else:
            self.pub = self.create_publisher(JointState, 'cmd_wheel_effort', QoSProfile(depth=1))
            self.msg = JointState(name=list(WHEEL_JOINTS), effort=[0.05, 0.05])
            self.create_subscription(Odometry, 'odom', self._on_answer, QoSProfile(depth=1000))

    def _on_answer(self, msg) -> None:
        self.answers += 1
        self.driven += self.publishes == 'odom' and any(msg.effort)   # a step that ran the control law

    def publish(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        self.msg.header.stamp = stamp_from_ns(now_ns)
        if self.publishes == 'odom':
            reference = self.circle.sample(min(max(0.0, (now_ns - self.start_ns) / 1e9), self.circle.duration_s))
            pose, twist = self.msg.pose.pose, self.msg.twist.twist
            pose.position.x, pose.position.y = reference.x, reference.y
            _, _, pose.orientation.z, pose.orientation.w = yaw_to_quaternion(reference.yaw)
            twist.linear.x, twist.angular.z = reference.speed, reference.yaw_rate
        self.pub.publish(self.msg)


def drive(driver: Driver, executor, duration_s: float) -> None:
    period, next_due = 1.0 / RATE_HZ, time.monotonic()
    end = next_due + duration_s
    while time.monotonic() < end:
        now = time.monotonic()
        if now >= next_due:
            driver.publish()
            next_due = max(next_due + period, now - period)
        executor.spin_once(timeout_sec=max(0.0, min(next_due - time.monotonic(), 0.005)))


def measure(command: list[str], publishes: str, window_s: float, debug_subscribers: bool = False,
            board: list[str] | None = None) -> tuple[float, float]:
    """(% of one core, CPU µs per answer) of the subject process over the window."""
    children = []
    context = Context()
    rclpy.init(context=context, args=[])
    executor = make_executor(context)
    driver = Driver(context, publishes, debug_subscribers)
    executor.add_node(driver)
    try:
        if board:
            children.append(subprocess.Popen(board, stdout=subprocess.PIPE, text=True))
            children[-1].stdout.readline()   # the device path: the pty is up
        subject = subprocess.Popen(command)
        children.append(subject)
        drive(driver, executor, WARM_UP_S)
        meter = CpuMeter({'subject': subject.pid})
        answers0, driven0, start = driver.answers, driver.driven, time.monotonic()
        meter.start(start)
        drive(driver, executor, window_s)
        now = time.monotonic()
        share, used = meter.share(now)['subject'], meter.used()['subject']
        answers = driver.answers - answers0
        if publishes == 'odom' and '--bare-controller' not in command and driver.driven - driven0 < 0.95 * answers:
            print(f'  note: only {driver.driven - driven0} of {answers} commands ran the control law', flush=True)
        if subject.poll() is not None:
            raise RuntimeError(f'{command} exited with {subject.returncode}')
        return share, 1e6 * used / max(answers, 1)
    finally:
        for child in reversed(children):
            child.send_signal(signal.SIGINT)
            try:
                child.wait(timeout=20)
            except subprocess.TimeoutExpired:
                child.kill()
        executor.remove_node(driver)
        driver.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)


def controller_variants() -> dict[str, tuple[list[str], bool]]:
    me, node = [sys.executable, __file__], [sys.executable, '-m', 'wmr_control.controller_node', '--ros-args',
                                          '-p', 'trigger:=timer', '-p', f'rate_hz:={RATE_HZ}']
    return {'floor': (me + ['--bare-controller'], False),
            'floor+debug': (me + ['--bare-controller', '--debug'], True),
            'debug 200 Hz': (node, True),
            'debug 20 Hz': (node + ['-p', 'debug_rate_hz:=20.0'], True),
            'debug off': (node + ['-p', 'debug_rate_hz:=0.0'], False),
            'debug off, callbacks': (node + ['-p', 'debug_rate_hz:=0.0', '-p', 'poll_inputs:=false'], False)}


def bridge_variants(device: str) -> dict[str, tuple[list[str], bool]]:
    node = [sys.executable, '-m', 'wmr_hw_bridge.bridge_node', '--ros-args', '-p', f'device:={device}',
            '-p', 'telemetry_hz:=500']
    return {'floor': ([sys.executable, __file__, '--bare-bridge', device], False),
            'publish 200': (node + ['-p', 'publish_rate_hz:=200.0'], False),
            'publish 500': (node + ['-p', 'publish_rate_hz:=500.0'], False)}


def run_part(name: str, variants: dict, publishes: str, window_s: float, repeat: int, board=None) -> None:
    print(f'\n{name}: % of one core / CPU µs per step, ratio to the floor of the same round')
    print(f'{"round":>6} ' + ' '.join(f'{v:>24}' for v in variants))
    results = {v: [] for v in variants}
    for k in range(repeat):
        row = {v: measure(command, publishes, window_s, debug, board) for v, (command, debug) in variants.items()}
        for v, figures in row.items():
            results[v].append(figures)
        floor = row['floor'][0]
        print(f'{k + 1:>6} ' + ' '.join(f'{share:6.1f}% {per_step:6.0f}µs {share / floor:5.2f}x   '
                                         for share, per_step in row.values()), flush=True)
    floor = statistics.median(s for s, _ in results['floor'])
    print(f'{"median":>6} ' + ' '.join(
        f'{statistics.median(s for s, _ in r):6.1f}% {statistics.median(p for _, p in r):6.0f}µs '
        f'{statistics.median(s for s, _ in r) / floor:5.2f}x   ' for r in results.values()))


def main() -> None:
    if '--bare-controller' in sys.argv:
        bare_controller('--debug' in sys.argv)
    if '--bare-bridge' in sys.argv:
        bare_bridge(sys.argv[sys.argv.index('--bare-bridge') + 1], RATE_HZ)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('part', nargs='?', default='both', choices=('controller', 'bridge', 'both'))
    parser.add_argument('--window-s', type=float, default=10.0)
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args()
    print(f'{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the start; '
          f'{args.window_s:g} s windows after {WARM_UP_S:g} s warm-up')
    if args.part in ('controller', 'both'):
        run_part('controller, timer trigger 200 Hz, AFNNDSC', controller_variants(), 'odom', args.window_s, args.repeat)
    if args.part in ('bridge', 'both'):
        with tempfile.TemporaryDirectory() as folder:
            device = str(Path(folder) / 'usb-bench-board-if00')
            board = [sys.executable, '-m', 'wmr_sim_stub.mock_board', '--link', device, '--telemetry-hz', '500']
            run_part('hw_bridge, TELEMETRY 500 Hz, commands 200 Hz', bridge_variants(device), 'cmd', args.window_s,
                     args.repeat, board)
    print(f'load average {os.getloadavg()[0]:.1f} at the end')


if __name__ == '__main__':
    main()
