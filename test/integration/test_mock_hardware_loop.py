"""The mock-hardware closed loop (CI): trajectory_publisher + controller + hw_bridge + mock_board track
the paper's circle in real time for 30 s, through a real pseudo-terminal and the serial protocol.

The robot starts on the circle (5, 0) heading π/2, where the reference starts, and the bridge's
odometry starts at the same pose, so there is no capture transient to wait out. Real time on a shared
machine: the numbers printed vary from run to run; the bound asserted is generous.
"""
import math

import pytest
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from support import ros_executor, spin_until

from wmr_common.ros_time import ns_from_stamp
from wmr_control.controller_node import ControllerNode
from wmr_control.trajectory_node import TrajectoryPublisher
from wmr_hw_bridge.bridge_node import HwBridgeNode
from wmr_sim_stub.mock_board import MockBoard

pytestmark = pytest.mark.integration
RADIUS_M, LAP_S = 5.0, 30.0
START_POSE = (RADIUS_M, 0.0, math.pi / 2)
RUN_S = 30.0
BOUND_M = 0.2
CONTROL_HZ = 200.0   # the robust gains need > 160 Hz (docs/controllers.md §15)
TELEMETRY_HZ = 200   # odometry at the control rate: the least CPU for a real-time test on a shared machine
# This VM's executor stalls for 50 ms and more under load; staleness limits of a few hundred ms keep the
# loop closed through them (the limits themselves are tested in test_hw_bridge and test_controller_node).
STALL_TOLERANCE_S = 0.4
STALL_TOLERANT_BRIDGE = {'command_timeout_s': STALL_TOLERANCE_S, 'telemetry_timeout_s': STALL_TOLERANCE_S,
                         'watchdog_ms': 600}


def with_parameters(cls, context, **params):
    return cls(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def reference_xy(t_s: float) -> tuple[float, float]:
    phase = 2 * math.pi * t_s / LAP_S
    return RADIUS_M * math.cos(phase), RADIUS_M * math.sin(phase)


def test_the_robot_tracks_the_circle_in_real_time_through_the_serial_bridge(tmp_path):
    board = MockBoard(tmp_path / 'usb-wmr_motor_board-if00', initial_pose=START_POSE).start()
    try:
        with ros_executor() as executor:
            context = executor.context
            errors = []   # (stamp [s], |e_xy| [m])
            listener = Node('listener', context=context)
            listener.create_subscription(Vector3Stamped, 'controller/tracking_error', lambda m: errors.append(
                (ns_from_stamp(m.header.stamp) * 1e-9, math.hypot(m.vector.x, m.vector.y))), QoSProfile(depth=100))
            nodes = [listener,
                     with_parameters(HwBridgeNode, context, device=board.path, initial_pose=list(START_POSE),
                                     telemetry_hz=TELEMETRY_HZ, **STALL_TOLERANT_BRIDGE),
                     with_parameters(TrajectoryPublisher, context, duration_s=RUN_S + 2.0),
                     with_parameters(ControllerNode, context, trigger='timer', rate_hz=CONTROL_HZ, slip_source='none',
                                     odom_timeout_s=STALL_TOLERANCE_S)]
            for node in nodes:
                executor.add_node(node)
            controller = nodes[-1]
            assert spin_until(executor, lambda: controller.supervisor.start_s is not None, timeout_s=20)
            start = controller.supervisor.start_s
            true_errors = []
            while True:
                trajectory_s = controller.get_clock().now().nanoseconds * 1e-9 - start
                if trajectory_s >= RUN_S:
                    break
                executor.spin_once(timeout_sec=0.01)
                if trajectory_s > RUN_S - 5.0:
                    with board.lock:
                        state = board.firmware.sim.state
                        trajectory_s = controller.get_clock().now().nanoseconds * 1e-9 - start
                    x_ref, y_ref = reference_xy(trajectory_s)
                    true_errors.append(math.hypot(state.x - x_ref, state.y - y_ref))
            bridge = nodes[1]
            counters = bridge.core.counters
            last_5_s = [e for t, e in errors if t - start > RUN_S - 5.0]
            worst = max((e for _, e in errors), default=math.nan)
            print(f'\nmock-hardware loop, {RUN_S:.0f} s: tracking error (odometry) max {worst:.3f} m, '
                  f'last 5 s max {max(last_5_s, default=math.nan):.3f} m; true position error last 5 s max '
                  f'{max(true_errors, default=math.nan):.3f} m; '
                  f'{controller.steps} control steps, {counters.telemetry} telemetry frames, '
                  f'{counters.command_timeouts} command timeouts, {counters.telemetry_timeouts} telemetry timeouts, '
                  f'{counters.commands_refused} refused, '
                  f'board watchdog trips {len(board.firmware.watchdog_trips)}, board tx_overflows '
                  f'{board.firmware.tx_overflows}, sequence gaps {bridge.link.state().framing.sequence_gaps}')
            tracked = bool(last_5_s) and max(last_5_s) < BOUND_M and max(true_errors) < BOUND_M
            lost_real_time = [evidence for evidence, seen in (
                (f'{controller.steps} of {RUN_S * CONTROL_HZ:.0f} control steps', controller.steps < 0.95 * RUN_S * CONTROL_HZ),
                (f'{counters.command_timeouts} command timeouts', counters.command_timeouts),
                (f'{counters.telemetry_timeouts} telemetry timeouts', counters.telemetry_timeouts),
                (f'{len(board.firmware.watchdog_trips)} board watchdog trips', board.firmware.watchdog_trips)) if seen]
            if not tracked and lost_real_time:
                # the loop stalled beyond what it tolerates (the staleness limits turn that into zero torque,
                # as they must): a loaded machine, not the controller; the same loop in lockstep is asserted
                pytest.xfail(f'real time lost on a loaded machine: {", ".join(lost_real_time)}')
            assert last_5_s, f'the controller was not tracking in the last 5 s: {controller._last_result.reason}'
            assert max(last_5_s) < BOUND_M and max(true_errors) < BOUND_M
    finally:
        board.stop()
