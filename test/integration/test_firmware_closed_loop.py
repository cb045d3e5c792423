"""Closed loop through the firmware: trajectory_publisher + controller + hw_bridge track the circle on
the `friction` scenario in real time, once with `mock_board` and once with `firmware/run_emulated`
(the robot image on the emulated board; its encoders and PWM are the same simulator plant), both as
child processes started with the same seed and pose: the two boards are drop-ins for each other.

The difference between the runs (docs/firmware.md "Closed loop"): the mock applies the commanded torque
exactly and reports the plant's true wheel rates; the firmware makes the torque through the motor model
and reports its observer's rates (within a few hundredths of a rad/s). Real time on a shared machine:
the figures printed vary from run to run; the bound asserted is the mock-hardware loop's."""
import math
import os
import subprocess
import sys

import pytest
from firmware_support import FIRMWARE, build_firmware
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from rclpy.qos import QoSProfile
from support import ros_executor, spin_until
from test_mock_hardware_loop import (
    BOUND_M,
    CONTROL_HZ,
    STALL_TOLERANCE_S,
    STALL_TOLERANT_BRIDGE,
    START_POSE,
    TELEMETRY_HZ,
    with_parameters,
)

from wmr_common.ros_time import ns_from_stamp
from wmr_control.controller_node import ControllerNode
from wmr_control.trajectory_node import TrajectoryPublisher
from wmr_hw_bridge.bridge_node import HwBridgeNode

pytestmark = [pytest.mark.integration, pytest.mark.slow]
RUN_S = 15.0
SEED = 3
BOARD_ARGS = ['--scenario', 'friction', '--seed', str(SEED), '--initial-pose', *map(str, START_POSE)]


def track_the_circle(tmp_path, board_command: list[str]) -> dict:
    """Run the loop against a board process for RUN_S; the tracking errors (odometry) it reached."""
    link = tmp_path / 'usb-wmr_motor_board-if00'
    board = subprocess.Popen([*board_command, '--link', str(link), *BOARD_ARGS], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, env={**os.environ, 'PYTHON': sys.executable})
    try:
        assert board.stdout.readline().strip() == str(link)
        with ros_executor() as executor:
            context = executor.context
            errors = []   # (stamp [s], |e_xy| [m])
            listener = Node('listener', context=context)
            listener.create_subscription(Vector3Stamped, 'controller/tracking_error', lambda m: errors.append(
                (ns_from_stamp(m.header.stamp) * 1e-9, math.hypot(m.vector.x, m.vector.y))), QoSProfile(depth=100))
            nodes = [listener,
                     with_parameters(HwBridgeNode, context, device=str(link), initial_pose=list(START_POSE),
                                     telemetry_hz=TELEMETRY_HZ, **STALL_TOLERANT_BRIDGE),
                     with_parameters(TrajectoryPublisher, context, duration_s=RUN_S + 2.0),
                     with_parameters(ControllerNode, context, trigger='timer', rate_hz=CONTROL_HZ, slip_source='none',
                                     odom_timeout_s=STALL_TOLERANCE_S)]
            for node in nodes:
                executor.add_node(node)
            controller, bridge = nodes[-1], nodes[1]
            assert spin_until(executor, lambda: controller.supervisor.start_s is not None, timeout_s=30)
            start = controller.supervisor.start_s
            while controller.get_clock().now().nanoseconds * 1e-9 - start < RUN_S:
                executor.spin_once(timeout_sec=0.01)
            counters = bridge.core.counters
            result = {'max': max((e for _, e in errors), default=math.nan),
                      'last_5_s': max((e for t, e in errors if t - start > RUN_S - 5.0), default=math.nan),
                      'timeouts': counters.command_timeouts, 'telemetry': counters.telemetry}
    finally:
        board.terminate()
        output, _ = board.communicate(timeout=20)
    result['watchdog_trips'] = output.count(' watchdog_trip ')
    result['board_events'] = [line for line in output.splitlines() if ' command ' not in line][:40]
    result['skipped'] = [line for line in output.splitlines() if ' cpu_skipped ' in line]
    return result


def test_the_firmware_tracks_the_friction_circle_like_the_mock_board(tmp_path):
    build_firmware()
    mock = track_the_circle(tmp_path, [sys.executable, '-m', 'wmr_sim_stub.mock_board'])
    firmware = track_the_circle(tmp_path, [str(FIRMWARE / 'run_emulated')])
    print(f'\nfriction circle, seed {SEED}, {RUN_S:.0f} s: tracking error max / last 5 s: mock_board '
          f'{mock["max"]:.3f} / {mock["last_5_s"]:.3f} m, firmware {firmware["max"]:.3f} / {firmware["last_5_s"]:.3f} m; '
          f'command timeouts {mock["timeouts"]} / {firmware["timeouts"]}, watchdog trips {mock["watchdog_trips"]} / '
          f'{firmware["watchdog_trips"]}, {firmware["skipped"] or "the emulator kept up with real time"}')
    overload = [f'{name}: {evidence}' for name, run in (('mock_board', mock), ('firmware', firmware))
                for evidence in (run['skipped'][:3] + [f'{run["timeouts"]} command timeouts'] * bool(run['timeouts'])
                                 + [f'{run["watchdog_trips"]} watchdog trips'] * bool(run['watchdog_trips']))]
    if overload:
        # Real time was lost (docs/firmware.md "Closed loop"): the emulator skipped firmware execution or the
        # bridge missed its deadlines, so the loop is not the one under test; the deterministic comparison,
        # independent of load, is test/unit/test_board_in_the_loop.py.
        pytest.xfail(f'the machine could not keep real time: {overload}')
    for name, run in (('mock_board', mock), ('firmware', firmware)):
        assert run['last_5_s'] < BOUND_M, f'{name}: {run}'
