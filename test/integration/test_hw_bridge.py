"""hw_bridge against the mock board through a real pseudo-terminal, with real rclpy pub/sub: exact
odometry, unplug/replug, the board's watchdog after the bridge is killed, the e-stop latch and its
reset service, stale commands, duty mode, line errors, parameters."""
import math
import os
import subprocess
import sys
import time
from contextlib import contextmanager
from types import SimpleNamespace

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from support import ros_executor, spin_until

from wmr_common.cdr_messages import odometry_from_cdr
from wmr_common.ros_time import ns_from_stamp
from wmr_control.geometry import quaternion_to_yaw
from wmr_control.model import load_robot_params
from wmr_hw_bridge.bridge_core import Phase
from wmr_hw_bridge.bridge_node import HwBridgeNode
from wmr_hw_bridge.messages import Capability, ControlMode, FaultFlag, StatusFlag, Telemetry, WheelTorqueCommand
from wmr_hw_bridge.wheel_odometry import WheelOdometry
from wmr_sim_stub.mock_board import MockBoard

pytestmark = pytest.mark.integration
ROBOT = load_robot_params()
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
WHEELS = ['left_wheel_joint', 'right_wheel_joint']


class Probe(Node):
    """The rest of the graph: publishes cmd_wheel_effort, records what hw_bridge publishes."""

    def __init__(self, context, name='probe') -> None:
        super().__init__(name, context=context)
        self.odom, self.joints, self.estop, self.diagnostics = [], [], [], []
        self.create_subscription(Odometry, 'odom', self.odom.append, QoSProfile(depth=1000))
        self.create_subscription(JointState, 'joint_states', self.joints.append, QoSProfile(depth=1000))
        self.create_subscription(Bool, 'estop', self.estop.append, LATCHED)
        self.create_subscription(DiagnosticArray, 'diagnostics', lambda m: self.diagnostics.append(m.status[0]),
                                 QoSProfile(depth=100))
        self.cmd_pub = self.create_publisher(JointState, 'cmd_wheel_effort', QoSProfile(depth=1))
        self.reset_client = self.create_client(Trigger, 'reset_estop')

    def command(self, left_nm: float, right_nm: float) -> None:
        msg = JointState(name=WHEELS, effort=[left_nm, right_nm])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.cmd_pub.publish(msg)


def drive(rig, torques, duration_s: float, rate_hz: float = 100.0) -> None:
    """Publish constant torques at rate_hz for duration_s while spinning (a controller stand-in)."""
    end = time.monotonic() + duration_s
    next_publish = 0.0
    while time.monotonic() < end:
        if time.monotonic() >= next_publish:
            rig.probe.command(*torques)
            next_publish = time.monotonic() + 1.0 / rate_hz
        rig.executor.spin_once(timeout_sec=0.002)


def drive_until(rig, torques, predicate, timeout_s: float = 10.0) -> bool:
    """drive() in 50 ms slices until predicate() holds (False after timeout_s)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        drive(rig, torques, 0.05)
    return True


def spin_for(executor, duration_s: float) -> None:
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)


def call_reset(rig):
    future = rig.probe.reset_client.call_async(Trigger.Request())
    assert spin_until(rig.executor, future.done, timeout_s=10)
    return future.result()


def rig(tmp_path, board_options=None, **params):
    """Mock board (thread) behind a by-id style link, hw_bridge and a probe on one executor, connected."""
    return connected(MockBoard(tmp_path / 'usb-wmr_motor_board-if00', **(board_options or {})).start(), **params)


@contextmanager
def connected(board, ready_timeout_s: float = 10, **params):
    """hw_bridge (params) and a probe on one executor, connected to a started board, which is stopped after."""
    try:
        with ros_executor() as executor:
            probe = Probe(executor.context)
            overrides = [Parameter(k, value=v) for k, v in {'device': board.path, **params}.items()]
            bridge = HwBridgeNode(context=executor.context, parameter_overrides=overrides)
            executor.add_node(probe)
            executor.add_node(bridge)
            assert spin_until(executor, lambda: bridge.core.phase is Phase.READY and probe.odom
                              and probe.cmd_pub.get_subscription_count() > 0, timeout_s=ready_timeout_s)
            yield SimpleNamespace(executor=executor, board=board, bridge=bridge, probe=probe)
    finally:
        board.stop()


def test_every_sample_is_integrated_and_odometry_published_at_its_rate(tmp_path):
    # telemetry at 500 Hz (the default), odom and joint_states at publish_rate_hz = 200 Hz (the default)
    with rig(tmp_path) as r:
        r.board.spin_wheels(1, 1, 0.5)
        first, samples0 = len(r.probe.odom), r.bridge.core.counters.telemetry
        assert spin_until(r.executor, lambda: len(r.probe.odom) >= first + 100, timeout_s=20)
        published, integrated = len(r.probe.odom) - first, r.bridge.core.counters.telemetry - samples0
        stamps = [ns_from_stamp(m.header.stamp) for m in r.probe.odom[first:]]
        # one sample per slot of the 5 ms grid at most (late polls publish less, never more)
        assert len(stamps) - 1 <= (stamps[-1] - stamps[0]) / 5e6 + 1
        assert integrated >= 2 * published
        spin_for(r.executor, 0.2)    # the wheels have stopped: the last sample published is the whole turn
        assert list(r.probe.joints[-1].position) == pytest.approx([2 * math.pi] * 2, abs=1e-12)
        assert r.probe.odom[-1].pose.pose.position.x == pytest.approx(2 * math.pi * ROBOT.wheel_radius_m, abs=1e-12)


def test_odometry_after_whole_revolutions_and_along_a_turn_is_exact(tmp_path):
    with rig(tmp_path, publish_rate_hz=1000.0) as r:   # every sample published: the last one is the estimate
        # three revolutions of both wheels, straight: 3 · 2πr, no turn
        r.board.spin_wheels(3, 3, 0.6)
        assert spin_until(r.executor, lambda: r.probe.joints[-1].position[0] >= 3 * 2 * math.pi - 1e-9, timeout_s=10)
        spin_for(r.executor, 0.05)
        odom, joints = r.probe.odom[-1], r.probe.joints[-1]
        assert odom.pose.pose.position.x == pytest.approx(3 * 2 * math.pi * ROBOT.wheel_radius_m, abs=1e-12)
        assert odom.pose.pose.position.y == 0.0 and odom.pose.pose.orientation.z == 0.0
        assert list(joints.position) == pytest.approx([3 * 2 * math.pi] * 2, abs=1e-12)
        # a real turn through the dynamics: the bridge's pose is the arc integration of the board's counts
        x0 = r.bridge.core.odometry.estimate.x_m
        with r.board.lock:
            r.board.firmware.telemetry_log = log = []
        drive(r, (1.2, 0.6), 1.0)
        r.board.stall(60)                 # silence the line, then let the bridge read what is in flight
        spin_for(r.executor, 0.3)
        last_us = r.bridge.core.last_telemetry.timestamp_us
        received = [m for m in log if m.timestamp_us <= last_us]
        assert received and received[-1].timestamp_us == last_us
        reference = WheelOdometry.from_robot_params(ROBOT)
        reference.reset_pose(x0, 0.0, 0.0)
        for sample in received:
            reference.update(sample.left_count, sample.right_count, 0.002)
        state = r.bridge.link.state()
        assert state.framing.sequence_gaps == 0 and r.bridge.core.counters.telemetry_refused == 0
        expected, got = reference.estimate, r.bridge.core.odometry.estimate
        assert (got.x_m, got.y_m, got.yaw_rad) == (expected.x_m, expected.y_m, expected.yaw_rad)
        assert got.yaw_rad < -0.1 and got.y_m < -0.01   # it did turn right
        last = r.probe.odom[-1]
        assert (last.pose.pose.position.x, last.pose.pose.position.y) == (got.x_m, got.y_m)
        q = last.pose.pose.orientation
        assert quaternion_to_yaw(q.x, q.y, q.z, q.w) == pytest.approx(got.yaw_rad, abs=1e-12)
        assert last.twist.twist.linear.y == 0.0 and last.twist.covariance[7] >= 1e3   # slip unseen: huge variance


def test_unplug_and_replug_reconnects_and_arms_only_on_a_fresh_command(tmp_path):
    with rig(tmp_path) as r:
        assert drive_until(r, (0.0, 0.0), lambda: r.board.firmware.armed)
        r.board.disappear()
        assert spin_until(r.executor, lambda: not r.bridge.core.connected, timeout_s=5)
        assert spin_until(r.executor, lambda: r.probe.diagnostics
                          and r.probe.diagnostics[-1].message.startswith('link to the board is down'), timeout_s=5)
        assert r.probe.diagnostics[-1].level == DiagnosticStatus.ERROR
        odom_before, last_before = len(r.probe.odom), r.probe.odom[-1]
        r.board.spin_wheels(2, 2, 0.2)     # the wheels turn while the link is down (pushed by hand)
        drive(r, (0.5, 0.5), 0.5)          # the controller keeps publishing: nothing is forwarded or published
        assert len(r.probe.odom) == odom_before
        assert r.board.firmware.watchdog_trips and not r.board.firmware.armed
        replugged = time.monotonic()
        r.board.reappear()
        assert spin_until(r.executor, lambda: len(r.probe.odom) > odom_before, timeout_s=5)
        reconnect_s = time.monotonic() - replugged
        print(f'\nreconnected and publishing odometry {reconnect_s * 1e3:.0f} ms after the replug')
        assert reconnect_s < 3.0
        # odometry resumes from a new baseline: the two turns made while down are not integrated
        assert r.probe.odom[odom_before].pose.pose.position == last_before.pose.pose.position
        assert r.bridge.core.last_telemetry.left_count == 2400
        spin_for(r.executor, 0.3)
        assert r.bridge.core.phase is Phase.READY and not r.board.firmware.armed   # no command since the replug
        assert r.bridge.core.last_revocation == 'link (re)connected'
        assert drive_until(r, (0.5, 0.5), lambda: r.board.firmware.armed and r.board.firmware.targets == (0.5, 0.5))
        assert r.bridge.link.state().connects == 2


def test_a_reconnect_behind_a_failed_write_is_still_a_reconnect(tmp_path):
    """The port can fail in a write and reopen in the next poll: the core must still see a new link."""
    with rig(tmp_path) as r:
        assert drive_until(r, (0.5, 0.5), lambda: r.board.firmware.armed)
        r.board.disappear()
        time.sleep(0.05)   # the kernel hangs the old pty up asynchronously
        r.board.reappear()
        r.bridge._on_command(serialize_message(JointState(name=WHEELS, effort=[0.5, 0.5])))   # the write fails: the port closes
        assert not r.bridge.link.connected
        r.bridge._poll()                                                     # ... and reopens at once
        assert r.bridge.link.connected and r.bridge.link.state().connects == 2
        assert r.bridge.core.phase is Phase.IDENTIFYING and r.bridge.core.last_revocation == 'link (re)connected'
        assert spin_until(r.executor, lambda: r.bridge.core.phase is Phase.READY, timeout_s=5)
        assert drive_until(r, (0.25, 0.25), lambda: r.board.firmware.targets == (0.25, 0.25))


def test_killing_the_bridge_lets_the_board_watchdog_zero_the_torque_within_200_ms(tmp_path):
    board = MockBoard(tmp_path / 'usb-wmr_motor_board-if00').start()
    child = subprocess.Popen([sys.executable, '-m', 'wmr_hw_bridge.bridge_node', '--ros-args',
                              '-p', f'device:={board.path}'], env=dict(os.environ),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        with ros_executor() as executor:
            probe = Probe(executor.context)
            executor.add_node(probe)
            r = SimpleNamespace(executor=executor, probe=probe)
            assert drive_until(r, (0.75, 0.75), lambda: board.firmware.armed and board.firmware.targets == (0.75, 0.75),
                               timeout_s=30), 'the bridge process never drove the board'
            child.kill()
            child.wait(timeout=10)
            # the controller still publishes; nobody forwards it
            assert drive_until(r, (0.75, 0.75), lambda: board.firmware.watchdog_trips, timeout_s=5), \
                'the board watchdog never fired'
        (trip,) = board.firmware.watchdog_trips
        silence_s = trip.t_s - trip.last_command_s
        print(f'\nboard watchdog zeroed the torque {silence_s * 1e3:.1f} ms (board time) after the last valid command')
        assert 0.2 <= silence_s < 0.2 + board.firmware.sim.control_period_s
        assert not board.firmware.armed and board.firmware.motor_torque_nm == (0.0, 0.0)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=10)
        board.stop()


def test_estop_latch_is_published_and_reset_through_the_service(tmp_path):
    with rig(tmp_path) as r:
        assert spin_until(r.executor, lambda: r.probe.estop and r.probe.estop[-1].data is False, timeout_s=5)
        assert drive_until(r, (0.5, 0.5), lambda: r.board.firmware.armed)
        r.board.press_estop_button()
        assert spin_until(r.executor, lambda: r.probe.estop[-1].data is True, timeout_s=5)
        assert not r.board.firmware.armed
        late = Probe(r.executor.context, name='late_joiner')   # transient_local: a late subscriber hears it
        r.executor.add_node(late)
        assert spin_until(r.executor, lambda: late.estop and late.estop[-1].data is True, timeout_s=5)
        refused = call_reset(r)
        assert not refused.success and 'ESTOP_BUTTON_PRESSED' in refused.message
        r.board.release_estop_button()
        drive(r, (0.5, 0.5), 0.2)          # still latched after the release, whatever is commanded
        assert r.probe.estop[-1].data is True and not r.board.firmware.armed
        accepted = call_reset(r)
        assert accepted.success, accepted.message
        assert spin_until(r.executor, lambda: r.probe.estop[-1].data is False, timeout_s=5)
        spin_for(r.executor, 0.2)
        assert not r.board.firmware.armed   # a reset does not arm
        assert drive_until(r, (0.5, 0.5), lambda: r.board.firmware.armed)


def test_a_stale_command_becomes_zero_torque_on_the_board_then_disarms_it(tmp_path):
    with rig(tmp_path, command_timeout_s=0.1) as r:
        r.probe.command(1.0, 1.0)
        assert spin_until(r.executor, lambda: r.board.firmware.targets == (1.0, 1.0), timeout_s=5)
        assert spin_until(r.executor, lambda: r.board.firmware.targets == (0.0, 0.0), timeout_s=5)
        assert spin_until(r.executor, lambda: not r.board.firmware.armed, timeout_s=5)   # heartbeat arm=0
        assert r.bridge.core.counters.command_timeouts == 1
        spin_for(r.executor, 0.3)   # disarmed by the host, not by the watchdog; it stays so
        assert not r.board.firmware.armed and r.board.firmware.watchdog_trip_count == 0
        assert r.probe.joints[-1].effort.tolist() == [0.0, 0.0]
        r.probe.command(1.0, 1.0)
        assert spin_until(r.executor, lambda: r.board.firmware.targets == (1.0, 1.0), timeout_s=5)
        r.probe.cmd_pub.publish(JointState(name=['front', 'back'], effort=[1.0, 1.0]))   # malformed: zero at once
        assert spin_until(r.executor, lambda: r.board.firmware.targets == (0.0, 0.0), timeout_s=5)
        assert r.bridge.core.counters.commands_refused == 1 and r.bridge.core.counters.command_timeouts == 1


def test_duty_mode_makes_the_commanded_torque_through_the_motor_model(tmp_path):
    with rig(tmp_path, control_mode='duty') as r:
        assert r.board.firmware.control_mode is ControlMode.DUTY
        with r.board.lock:
            r.board.firmware.telemetry_log = log = []
        drive(r, (0.35, 0.35), 0.6)
        # the duty follows every TELEMETRY; in between the wheels speed up (4 rad/s²) and the back-EMF grows
        amps_per_nm = 1 / (r.board.firmware.motor.torque_constant_nm_per_a * r.board.firmware.motor.gear_ratio)
        driven = [m for m in log if m.flags & m.flags.ARMED][50:]   # from 0.1 s after arming
        mean_torque = sum(m.left_current_a + m.right_current_a for m in driven) / (2 * len(driven)) / amps_per_nm
        # exact only if the duty followed every frame at once: a late executor lets the back-EMF run ahead
        # and the torque fall short (0.28 N·m seen under heavy load); the formula is exact in test_bridge_core
        assert len(driven) > 100 and 0.25 < mean_torque < 0.38
        assert list(r.probe.joints[-1].effort) == pytest.approx([0.35, 0.35], abs=0.05)   # measured current
        assert r.board.firmware.sim.state.v > 0.1


def test_duty_mode_zero_torque_stops_the_robot_even_with_a_wrong_back_emf_constant(tmp_path):
    """Issue 10 item 1: with k_e 30 % above the board's, "zero torque" used to keep full duty (1.81 m/s)."""
    wrong_k_e = 1.3 * MockBoard().firmware.motor.back_emf_v_s_per_rad
    board_options = {'capabilities': Capability.DUTY_MODE}
    with rig(tmp_path, board_options, control_mode='duty', **{'motor.back_emf_v_s_per_rad': wrong_k_e}) as r:
        drive(r, (1.0, 1.0), 1.5)
        assert r.board.firmware.sim.state.v > 0.5
        drive(r, (0.0, 0.0), 1.5)                     # the controller's stop
        assert abs(r.board.firmware.sim.state.v) < 0.05
        assert r.board.firmware.armed                 # stopped by the duty, not by a disarm


def test_a_board_that_stops_talking_is_disarmed_until_it_talks_and_a_command_comes(tmp_path):
    """Issue 10 item 6: half a frame, then no telemetry; the bridge used to send torque for seconds."""
    with rig(tmp_path) as r:
        received = []
        r.board.firmware.on_message = lambda message, board_s: received.append((board_s, message))
        drive(r, (1.0, 1.0), 0.2)
        assert r.board.firmware.armed
        r.board.drop(30_000)                        # the next ~1.3 s of telemetry (22 kB/s) is lost
        silent_from = r.board.firmware.now_s
        drive(r, (1.0, 1.0), 1.0)                   # the controller goes on commanding
        late = [m for t, m in received if t > silent_from + 0.2 and isinstance(m, WheelTorqueCommand)]
        assert all((m.left_nm, m.right_nm) == (0.0, 0.0) for m in late)
        assert not r.board.firmware.armed and r.bridge.core.counters.telemetry_timeouts == 1
        assert drive_until(r, (0.5, 0.5), lambda: r.board.firmware.armed and r.board.firmware.targets == (0.5, 0.5))


def test_line_errors_are_counted_and_the_stream_goes_on(tmp_path):
    with rig(tmp_path) as r:
        r.board.corrupt(5)
        r.board.drop(100)
        spin_for(r.executor, 0.3)
        count = len(r.probe.odom)   # odom at publish_rate_hz (200 Hz): the stream goes on
        assert spin_until(r.executor, lambda: len(r.probe.odom) > count + 20, timeout_s=10)
        values = {kv.key: kv.value for kv in r.bridge.diagnostics_status().values}
        assert int(values['rx_crc_errors']) + int(values['rx_framing_errors']) >= 1
        assert int(values['rx_sequence_gaps']) >= 1 and values['phase'] == 'ready'
        # healthy again once the stream flows (a loaded machine can stall it past the telemetry timeout)
        assert spin_until(r.executor, lambda: r.bridge.diagnostics_status().level == DiagnosticStatus.OK, timeout_s=10), \
            r.bridge.diagnostics_status().message


def test_parameters_are_validated_at_start_and_on_change(tmp_path):
    with ros_executor() as executor:
        def make(**params):
            return HwBridgeNode(context=executor.context, parameter_overrides=[
                Parameter(k, value=v) for k, v in {'device': str(tmp_path / 'none'), **params}.items()])
        for params, reason in (({'control_mode': 'current'}, 'control_mode must be one of'),
                               ({'heartbeat_hz': 10}, 'heartbeat_hz must be >= 20'),
                               ({'telemetry_hz': 2000}, 'telemetry_hz must be an integer in'),
                               ({'pose_covariance_diagonal': [1.0, 2.0]}, 'pose_covariance_diagonal must be 6'),
                               ({'motor.gear_ratio': -30.0}, 'motor.gear_ratio must be > 0'),
                               ({'pose_covariance_diagonal': 1.0}, 'pose_covariance_diagonal must be 6'),  # issue 10.4
                               ({'device': ''}, 'device path is empty')):
            with pytest.raises(ValueError, match=reason):
                make(**params)
        bridge = make(heartbeat_hz=100)   # an integer is a fine number
        executor.add_node(bridge)
        assert bridge.set_parameters([Parameter('command_timeout_s', value=0.25)])[0].successful
        assert bridge.core.config.command_timeout_s == 0.25
        result = bridge.set_parameters([Parameter('command_timeout_s', value=-1.0)])[0]
        assert not result.successful and 'command_timeout_s must be' in result.reason
        result = bridge.set_parameters([Parameter('command_timeout_s', value=1e9)])[0]   # issue 10.3: bounded
        assert not result.successful and 'command_timeout_s must be > 0 and <= 0.5' in result.reason
        assert bridge.core.config.command_timeout_s == 0.25
        result = bridge.set_parameters([Parameter('device', value='/dev/ttyACM1')])[0]
        assert not result.successful and 'fixed at start-up' in result.reason
        assert bridge.set_parameters([Parameter('twist_covariance_diagonal', value=[1e-2, 1e6, 1e6, 1e6, 1e6, 1e-2])])[0].successful
        assert odometry_from_cdr(bridge.odom_encoder.encode(1, *[0.0] * 13)).twist_covariance[:8] == (1e-2, 0, 0, 0, 0, 0, 0, 1e6)
        # no board at that path: the bridge waits, never blocks, and says why
        spin_for(executor, 0.2)
        status = bridge.diagnostics_status()
        assert status.level == DiagnosticStatus.ERROR and 'open failed' in status.message


def test_a_poll_preempted_before_its_read_does_not_stamp_later_samples_early(tmp_path):
    """The arrival time of a read is taken after it (issue 11): a poll that stalls before its bytes
    arrive (a preemption on a loaded machine) must not make the minimum-delay clock mapping keep an
    offset that stamps every later sample before it arrived. Seen in the mock-hardware graph at load 7:
    odometry stamped 30 ms early, the estimator pairing it with IMU samples 30 ms too old, η̇ ran away."""
    stall_s, period_s = 0.05, 0.005

    class StallingLink:
        """The board's frames as a link delivers them; the first poll stalls before its read."""
        connects, connected = 0, False

        def __init__(self, real) -> None:
            self.polls, self.boot_s, self.real, self.state = 0, None, real, real.state   # the real link's (closed) state

        def poll(self):
            if self.polls == 0:
                time.sleep(stall_s)          # preempted before the read: the frame is sampled after it
                self.boot_s = time.monotonic()
            board_s = time.monotonic() - self.boot_s
            self.polls += 1
            telemetry = Telemetry(round(board_s * 1e6), 0, 0, 0.0, 0.0, 0.0, 0.0, 24.0, StatusFlag(0), FaultFlag(0))
            return [(telemetry, self.polls)]

    with ros_executor() as executor:
        bridge = HwBridgeNode(context=executor.context, parameter_overrides=[Parameter('device', value=str(tmp_path / 'none'))])
        link, lags = StallingLink(bridge.link), []
        bridge.link = link
        bridge._publish_sample = lambda sample: lags.append(time.monotonic() - sample.stamp_s)   # arrival − stamp
        for _ in range(60):
            bridge._service_link()
            time.sleep(period_s)
        bridge.link = link.real
    assert len(lags) >= 5, lags
    # every frame is read at once after its board time: stamps lag their reads by the read alone,
    # never by the stall (before the fix every lag was ≥ the 50 ms stall)
    assert np.median(lags) < stall_s / 2, lags
