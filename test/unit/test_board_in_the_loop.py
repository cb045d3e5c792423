"""The closed loop through each board on injected board time, deterministic: the controller
(ControlSupervisor + TrackingController, 200 Hz, robust gains) tracks the circle on the `friction`
scenario, seed 3, for 15 s, through mock_board's firmware model and through the firmware image on the
emulated board. The host side is what hw_bridge does, in its pure pieces: wait for HELLO, CONFIGURE,
then HEARTBEAT arm=1 + WHEEL_TORQUE every control period, TELEMETRY (200 Hz) into WheelOdometry (exact
arcs from the counts) and the board's wheel rates into the twist. The same seed and start pose: the
runs differ only by the board.

How they may differ (docs/firmware.md "Closed loop"): the mock applies the torque asked exactly and
reports the plant's true wheel rates; the firmware makes the torque through the motor model at its rate
observer's estimate and reports the observer's rates. The measures of chatter: the fraction of
TELEMETRY samples at the current limit and the torque's sign changes per second. The third run, the
firmware with the plant's true rates given to the controller, separates the torque ripple the estimated
rates cause from the one the model-based drive causes; the fourth, the `mismatch` scenario (mass and
inertia 25 % above the values the firmware's observer takes its model input from), shows that the
model need not be exact. The real-time version with ROS and the hw_bridge
node is test/integration/test_firmware_closed_loop.py."""
import dataclasses
import math

import pytest
from firmware_support import build_firmware

from wmr_control.geometry import PoseTwist
from wmr_control.model import load_robot_params
from wmr_control.supervisor import ControlSupervisor, SupervisorConfig
from wmr_control.tracking import ControllerConfig, TrackingController
from wmr_control.trajectories import discretise, make_trajectory
from wmr_hw_bridge.framing import FrameDecoder
from wmr_hw_bridge.messages import (
    Ack,
    AckResult,
    Configure,
    ControlMode,
    Heartbeat,
    Hello,
    Telemetry,
    WheelTorqueCommand,
    decode_message,
    encode_message,
)
from wmr_hw_bridge.motor_model import load_motor_params
from wmr_hw_bridge.wheel_odometry import WheelOdometry
from wmr_sim_stub.board_firmware import BoardFirmware
from wmr_sim_stub.emulated_board import EmulatedBoardFirmware
from wmr_sim_stub.plant import SCENARIOS

pytestmark = pytest.mark.slow   # two closed-loop runs of 30 s through the firmware models

ROBOT = load_robot_params()
START_POSE = (5.0, 0.0, math.pi / 2)   # on the circle, where the reference starts
CENTRE_POSE = (0.0, 0.0, 0.0)          # the circle's centre: the scenarios' and mock_hardware.launch.py's start
CAPTURE_RUN_S = 15.0
PERIOD_S = 0.005
RUN_S = 15.0
SEED = 3
TELEMETRY_HZ = 200
CURRENT_LIMIT_A = ROBOT.torque_limit_nm / (load_motor_params().torque_constant_nm_per_a * load_motor_params().gear_ratio)


def configure(board, decoder: FrameDecoder) -> float:
    """What hw_bridge does on connect: wait for the boot HELLO, CONFIGURE (TORQUE, 200 ms, 200 Hz), wait
    for its ACK; returns the board time the run starts at, on the control grid. (A CONFIGURE sent before
    the image has set up its receive DMA is lost: the firmware stays at its power-up 100 Hz, and every
    other control step sees no new odometry.) It is sent 1 ms before a grid point, so both boards' 200 Hz
    telemetry is taken 1 ms before each control step (the firmware's a superloop pass later: 0.8 ms)."""
    t_s, send_at_s, acked = 0.0, None, False
    while not acked:
        t_s = round(t_s + 0.001, 6)
        board.advance(t_s)
        if send_at_s is not None and math.isclose(t_s, send_at_s):
            board.receive(encode_message(Configure(ControlMode.TORQUE, 200, TELEMETRY_HZ), 0), t_s)
        for frame in decoder.feed(board.take_output(1 << 20)):
            message = decode_message(frame)
            if isinstance(message, Hello) and send_at_s is None:
                send_at_s = round(math.ceil((t_s + 0.002) / PERIOD_S) * PERIOD_S - 0.001, 6)
            acked |= isinstance(message, Ack) and message.acked_type == Configure.TYPE_ID and message.result == AckResult.OK
        assert t_s < 1.0, 'the board did not boot and take the configuration'
    return math.ceil(t_s / PERIOD_S - 1e-9) * PERIOD_S


def track(board, true_rates: bool = False, start_pose=START_POSE, run_s: float = RUN_S) -> dict:
    """One run of run_s, the board's plant at rest at start_pose; with true_rates the twist is made from the
    plant's wheel rates instead of the board's (the diagnosis of docs/firmware.md "Closed loop")."""
    decoder, seq, last_stamp_s = FrameDecoder(), 0, None
    true_rates_at_ms = {}   # the plant's wheel rates after each of its 1 ms steps: the truth a TELEMETRY sampled
    plant_step = board.sim.step

    def recording_step(left_nm: float, right_nm: float) -> None:
        plant_step(left_nm, right_nm)
        wheels = board.sim.wheels()
        true_rates_at_ms[round(board.sim.t * 1000)] = (wheels.rate_left_rad_s, wheels.rate_right_rad_s)

    board.sim.step = recording_step
    start_s = configure(board, decoder)
    guard = ControlSupervisor(TrackingController(ROBOT, ControllerConfig()), SupervisorConfig(slip_source='none'))
    points = discretise(make_trajectory('circle'), 100)
    guard.set_trajectory(points, start_s)
    odometry = WheelOdometry.from_robot_params(ROBOT)
    odometry.reset_pose(*start_pose)
    tracking, truth_errors, rates, currents, torques, stamps = [], [], [], [], [], []
    for k in range(round(run_s / PERIOD_S) + 1):
        elapsed_s = k * PERIOD_S
        t_s = start_s + elapsed_s
        board.advance(t_s)
        for frame in decoder.feed(board.take_output(1 << 20)):
            message = decode_message(frame)
            if not isinstance(message, Telemetry):
                continue
            stamp_s = message.timestamp_us * 1e-6
            stamps.append(stamp_s)
            estimate = odometry.update(message.left_count, message.right_count,
                                       stamp_s - last_stamp_s if last_stamp_s is not None else PERIOD_S)
            last_stamp_s = stamp_s
            wheels = board.sim.wheels()
            left_rate, right_rate = ((wheels.rate_left_rad_s, wheels.rate_right_rad_s) if true_rates
                                     else (message.left_rate_rad_s, message.right_rate_rad_s))
            v, omega = odometry.twist_from_wheel_rates(left_rate, right_rate)
            guard.set_odometry(stamp_s, PoseTwist(estimate.x_m, estimate.y_m, estimate.yaw_rad, v, omega, 0.0))
            rates.append(abs(message.left_rate_rad_s - true_rates_at_ms[message.timestamp_us // 1000][0]))
            if stamp_s - start_s > run_s - 5.0:
                currents.append(message.left_current_a)
        result = guard.step(t_s)
        if elapsed_s > run_s - 5.0:
            torques.append(result.torque_left_nm)
        for message in (Heartbeat(True), WheelTorqueCommand(result.torque_left_nm, result.torque_right_nm)):
            seq += 1
            board.receive(encode_message(message, seq), t_s)
        if result.reference is not None:
            truth = board.sim.ground_truth()
            odom = odometry.estimate
            tracking.append((elapsed_s, math.hypot(odom.x_m - result.reference.x, odom.y_m - result.reference.y)))
            truth_errors.append((elapsed_s, math.hypot(truth.x - result.reference.x, truth.y - result.reference.y)))
    last = lambda errors: max(e for t, e in errors if t > run_s - 5.0)  # noqa: E731
    return {'max': max(e for _, e in tracking), 'last_5_s': last(tracking), 'truth_last_5_s': last(truth_errors),
            'rate_error': sum(rates) / len(rates), 'watchdog_trips': len(board.watchdog_trips),
            'at_current_limit': sum(abs(i) > 0.98 * CURRENT_LIMIT_A for i in currents) / len(currents),
            'telemetry_hz': (len(stamps) - 1) / (stamps[-1] - stamps[0]),
            'sign_changes_per_s': sum((a < 0) != (b < 0) for a, b in zip(torques, torques[1:])) / 5.0,
            'torque_step_rms_nm': math.sqrt(sum((b - a) ** 2 for a, b in zip(torques, torques[1:])) / (len(torques) - 1))}


@pytest.fixture(scope='module')
def runs():
    options = dict(scenario=SCENARIOS['friction'], seed=SEED, initial_pose=START_POSE)
    return {'mock_board': track(BoardFirmware(telemetry_hz=200, **options)),
            'firmware': track(EmulatedBoardFirmware(build_firmware(), **options)),
            'firmware, true rates to the controller': track(EmulatedBoardFirmware(build_firmware(), **options),
                                                            true_rates=True),
            # the observer's model input is the nominal robot's inertia: here the plant is 25 % heavier
            'firmware, mismatch scenario': track(EmulatedBoardFirmware(build_firmware(), **{
                **options, 'scenario': SCENARIOS['mismatch']}))}


def test_both_boards_track_the_friction_circle_alike(runs):
    mock, firmware = runs['mock_board'], runs['firmware']
    print(f'\nboard in the loop, friction circle, seed {SEED}, {RUN_S:.0f} s at 200 Hz (last 5 s: tracking error by '
          f'odometry, true position error, left current at its limit, left torque sign changes, step-to-step rms '
          f'of the left torque; mean |rate error| against the plant):')
    for name, run in runs.items():
        print(f'  {name}: max {run["max"]:.4f} m, last 5 s {run["last_5_s"]:.4f} m, true {run["truth_last_5_s"]:.4f} m, '
              f'at the limit {run["at_current_limit"]:.1%}, sign changes {run["sign_changes_per_s"]:.1f}/s, '
              f'step rms {run["torque_step_rms_nm"]:.3f} N·m, rate error {run["rate_error"]:.4f} rad/s, '
              f'telemetry {run["telemetry_hz"]:.1f} Hz')
        assert run['watchdog_trips'] == 0, name
        assert run['telemetry_hz'] == pytest.approx(TELEMETRY_HZ, rel=0.01), name
        assert run['last_5_s'] < 0.05 and run['truth_last_5_s'] < 0.1, (name, run)
    # the errors agree: the true error is the lateral slip odometry cannot see, the same through both boards
    assert abs(firmware['truth_last_5_s'] - mock['truth_last_5_s']) < 0.002
    assert abs(firmware['max'] - mock['max']) < 0.01
    # the mock reports the plant's true rates (float32); the firmware's observer is within a few hundredths
    assert mock['rate_error'] < 1e-5 < firmware['rate_error'] < 0.05


def test_no_torque_chatter_through_either_board(runs):
    """The fault this test used to measure (docs/firmware.md "Closed loop"): the firmware's rate observer,
    without the drive torques as its input, lagged the true rate by 70° at 11 Hz, where the controller's
    velocity loop closes, and the torque limit-cycled between the current limits (43 % of the samples,
    20 sign changes per second). With the input it follows a torque change at once."""
    for name, run in runs.items():
        assert run['at_current_limit'] < 0.01, (name, run)
        assert run['sign_changes_per_s'] < 10, (name, run)
        assert run['torque_step_rms_nm'] < 0.2, (name, run)
    assert runs['mock_board']['sign_changes_per_s'] == 0.0


@pytest.mark.parametrize('mass_scale', [1.0, 1.5])
def test_from_the_circles_centre_the_capture_stays_within_the_24_v_drive(mass_scale):
    """The launch's start, 5 m inside the circle, through mock_board's drive (the torque within the 24 V bus
    against the back-EMF at the wheel's rate): AFNNDSC captures and tracks, also with a robot 1.5× as heavy
    (mass and yaw inertia) as the controller's model. Before the §4.3 wheel-speed bound (docs/controllers.md)
    the capture drove the outer wheel to its no-load speed, with no torque left to turn, and the robot was
    lost (docs/robot.md §6)."""
    scenario = dataclasses.replace(SCENARIOS['friction'], mass_scale=mass_scale, inertia_scale=mass_scale)
    board = BoardFirmware(telemetry_hz=200, scenario=scenario, seed=SEED, initial_pose=CENTRE_POSE)
    run = track(board, start_pose=CENTRE_POSE, run_s=CAPTURE_RUN_S)
    print(f'\nfrom the centre, mass x{mass_scale}: last 5 s of {CAPTURE_RUN_S:.0f} s: true {run["truth_last_5_s"]:.4f} m, '
          f'by odometry {run["last_5_s"]:.4f} m')
    assert run['watchdog_trips'] == 0
    # the tracking error the controller sees (odometry); the true error adds the lateral slip of the capture's
    # turns, which wheel odometry cannot see (9 cm at mass x1, 14 cm at x1.5 here)
    assert run['last_5_s'] < 0.05 and run['truth_last_5_s'] < 0.2, run
