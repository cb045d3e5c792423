"""The closed loop through each board on injected board time, deterministic: the controller
(ControlSupervisor + TrackingController, 200 Hz, robust gains) tracks the circle on the `friction`
scenario, seed 3, for 20 s, through mock_board's firmware model and through the firmware image on the
emulated board. The host side is what hw_bridge does, in its pure pieces: HEARTBEAT arm=1 + WHEEL_TORQUE
every control period, TELEMETRY (200 Hz) into WheelOdometry (exact arcs from the counts) and the
board's wheel rates into the twist. The same seed and start pose: the two runs differ only by the board.

Why they differ (docs/firmware.md "Closed loop"): the mock applies the torque asked exactly and reports
the plant's true wheel rates; the firmware makes the torque through the motor model at its rate
observer's estimate and reports the observer's rates. A third run, the firmware with the plant's true
rates given to the controller, shows which of the two makes the firmware's torque chatter: the rates. The real-time version with ROS and the hw_bridge node
is test/integration/test_firmware_closed_loop.py."""
import math

import pytest
from firmware_support import build_firmware

from wmr_control.geometry import PoseTwist
from wmr_control.model import load_robot_params
from wmr_control.supervisor import ControlSupervisor, SupervisorConfig
from wmr_control.tracking import ControllerConfig, TrackingController
from wmr_control.trajectories import discretise, make_trajectory
from wmr_hw_bridge.framing import FrameDecoder
from wmr_hw_bridge.messages import Configure, ControlMode, Heartbeat, Telemetry, WheelTorqueCommand, decode_message, encode_message
from wmr_hw_bridge.motor_model import load_motor_params
from wmr_hw_bridge.wheel_odometry import WheelOdometry
from wmr_sim_stub.board_firmware import BoardFirmware
from wmr_sim_stub.emulated_board import EmulatedBoardFirmware
from wmr_sim_stub.plant import SCENARIOS

pytestmark = pytest.mark.slow   # two closed-loop runs of 30 s through the firmware models

ROBOT = load_robot_params()
START_POSE = (5.0, 0.0, math.pi / 2)   # on the circle, where the reference starts
PERIOD_S = 0.005
RUN_S = 15.0
SEED = 3
CURRENT_LIMIT_A = ROBOT.torque_limit_nm / (load_motor_params().torque_constant_nm_per_a * load_motor_params().gear_ratio)


def track(board, true_rates: bool = False) -> dict:
    """One run; with true_rates the twist is made from the plant's wheel rates instead of the board's
    (the diagnosis of docs/firmware.md "Closed loop")."""
    guard = ControlSupervisor(TrackingController(ROBOT, ControllerConfig()), SupervisorConfig(slip_source='none'))
    points = discretise(make_trajectory('circle'), 100)
    guard.set_trajectory(points, 0.0)
    odometry = WheelOdometry.from_robot_params(ROBOT)
    odometry.reset_pose(*START_POSE)
    decoder, seq, last_stamp_s = FrameDecoder(), 0, None
    board.receive(encode_message(Configure(ControlMode.TORQUE, 200, 200), seq), 0.0)
    tracking, truth_errors, rates, currents = [], [], [], []
    for k in range(round(RUN_S / PERIOD_S) + 1):
        t_s = k * PERIOD_S
        board.advance(t_s)
        for frame in decoder.feed(board.take_output(1 << 20)):
            message = decode_message(frame)
            if not isinstance(message, Telemetry):
                continue
            stamp_s = message.timestamp_us * 1e-6
            estimate = odometry.update(message.left_count, message.right_count,
                                       stamp_s - last_stamp_s if last_stamp_s is not None else PERIOD_S)
            last_stamp_s = stamp_s
            wheels = board.sim.wheels()
            left_rate, right_rate = ((wheels.rate_left_rad_s, wheels.rate_right_rad_s) if true_rates
                                     else (message.left_rate_rad_s, message.right_rate_rad_s))
            v, omega = odometry.twist_from_wheel_rates(left_rate, right_rate)
            guard.set_odometry(stamp_s, PoseTwist(estimate.x_m, estimate.y_m, estimate.yaw_rad, v, omega, 0.0))
            rates.append(abs(message.left_rate_rad_s - wheels.rate_left_rad_s))
            if stamp_s > RUN_S - 5.0:
                currents.append(message.left_current_a)
        result = guard.step(t_s)
        for message in (Heartbeat(True), WheelTorqueCommand(result.torque_left_nm, result.torque_right_nm)):
            seq += 1
            board.receive(encode_message(message, seq), t_s)
        if result.reference is not None:
            truth = board.sim.ground_truth()
            odom = odometry.estimate
            tracking.append((t_s, math.hypot(odom.x_m - result.reference.x, odom.y_m - result.reference.y)))
            truth_errors.append((t_s, math.hypot(truth.x - result.reference.x, truth.y - result.reference.y)))
    last = lambda errors: max(e for t, e in errors if t > RUN_S - 5.0)  # noqa: E731
    return {'max': max(e for _, e in tracking), 'last_5_s': last(tracking), 'truth_last_5_s': last(truth_errors),
            'rate_error': sum(rates) / len(rates), 'watchdog_trips': len(board.watchdog_trips),
            'at_current_limit': sum(abs(i) > 0.98 * CURRENT_LIMIT_A for i in currents) / len(currents)}


@pytest.fixture(scope='module')
def runs():
    options = dict(scenario=SCENARIOS['friction'], seed=SEED, initial_pose=START_POSE)
    return {'mock_board': track(BoardFirmware(telemetry_hz=200, **options)),
            'firmware': track(EmulatedBoardFirmware(build_firmware(), **options)),
            'firmware, true rates to the controller': track(EmulatedBoardFirmware(build_firmware(), **options),
                                                            true_rates=True)}


def test_both_boards_track_the_friction_circle(runs):
    mock, firmware = runs['mock_board'], runs['firmware']
    print(f'\nboard in the loop, friction circle, seed {SEED}, {RUN_S:.0f} s at 200 Hz: tracking error '
          f'(odometry) max / last 5 s, true position error last 5 s, mean |rate error|: '
          f'mock_board {mock["max"]:.4f} / {mock["last_5_s"]:.4f} / {mock["truth_last_5_s"]:.4f} m / '
          f'{mock["rate_error"]:.4f} rad/s; firmware {firmware["max"]:.4f} / {firmware["last_5_s"]:.4f} / '
          f'{firmware["truth_last_5_s"]:.4f} m / {firmware["rate_error"]:.4f} rad/s; left current at its limit '
          f'in the last 5 s: mock {mock["at_current_limit"]:.0%}, firmware {firmware["at_current_limit"]:.0%} '
          f'(docs/firmware.md "Closed loop": the open point)')
    for name, run in runs.items():
        assert run['watchdog_trips'] == 0, name
        print(f'  {name}: current at its limit {run["at_current_limit"]:.0%}, last 5 s {run["last_5_s"]:.4f} m')
        assert run['last_5_s'] < 0.05 and run['truth_last_5_s'] < 0.1, (name, run)
    assert mock['rate_error'] < 1e-5 < firmware['rate_error']   # the mock reports the plant's true rates (float32)


def test_the_torque_chatter_through_the_firmware_comes_from_its_reported_rates(runs):
    """The same firmware and drive, only the controller's twist made from the plant's true rates: no
    chatter. So the drive's feed-forward at the observer's rate is not the cause; the controller's
    velocity loop (robust gains) through the observer's rates is."""
    assert runs['mock_board']['at_current_limit'] == 0.0
    assert runs['firmware, true rates to the controller']['at_current_limit'] < 0.02
    assert runs['firmware']['at_current_limit'] > 0.2   # the open point, measured: when this fails, it is fixed
