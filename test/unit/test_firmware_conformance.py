"""mock_board's firmware model and the real firmware (the robot image on the emulated board) must not
disagree: the same command script, at the same board times, goes to both (wmr_sim_stub.board_firmware
.BoardFirmware and wmr_sim_stub.emulated_board.EmulatedBoardFirmware, both on injected board time, no
pty), and their answers, state changes, counters, watchdog timing and telemetry are compared.

Differences that are allowed, and why (docs/firmware.md "Conformance"): the HELLO identity (board id,
firmware version); telemetry instants (the firmware samples at its control step, the model at the
end of its step); the wheel rates (the firmware's observer of the counts, the model's true rates) and
so the currents and, slightly, the motion (the firmware's torque goes through its motor model at its
estimated rate); the bus voltage (12-bit ADC through the divider)."""
import math
import struct

import pytest
from firmware_support import build_firmware

from wmr_hw_bridge.framing import FrameDecoder, encode_frame
from wmr_hw_bridge.messages import (
    Ack,
    Configure,
    ControlMode,
    EStop,
    EStopReset,
    Heartbeat,
    Hello,
    Ping,
    Status,
    WheelDutyCommand,
    WheelTorqueCommand,
    decode_message,
    encode_message,
)
from wmr_sim_stub.board_firmware import BoardFirmware
from wmr_sim_stub.emulated_board import EmulatedBoardFirmware

PRESS, RELEASE = 'press', 'release'


def raw(msg_type: int, payload: bytes = b'', version: int = 1):
    return lambda seq: encode_frame(msg_type, seq, payload, version)


def drive(start_s: float, end_s: float, command, period_s: float = 0.05):
    """A host streaming HEARTBEAT arm=1 + a command every period_s (as hw_bridge does while armed)."""
    steps = round((end_s - start_s) / period_s)
    return [item for k in range(steps) for item in
            ((start_s + k * period_s, Heartbeat(True)), (start_s + k * period_s + 0.001, command))]


SCRIPT = [
    (0.050, Ping()),
    (0.100, Configure(ControlMode.TORQUE, 200, 200)),
    (0.200, WheelTorqueCommand(0.5, 0.5)),            # disarmed: ignored, counted, no answer
    (0.250, Heartbeat(True)),                         # arms
    (0.260, WheelTorqueCommand(0.5, -0.5)),
    (0.270, WheelDutyCommand(0.1, 0.1)),              # WRONG_MODE, targets zeroed
    (0.280, raw(0x02, struct.pack('<ff', math.nan, 0.0))),   # BAD_VALUE
    (0.290, WheelTorqueCommand(3.0, 0.0)),            # beyond robot.torque_limit_nm: BAD_VALUE
    (0.300, Configure(ControlMode.DUTY, 200, 100)),   # REFUSED_WHILE_ARMED
    (0.310, raw(0x01, b'\x01\x00')),                  # BAD_LENGTH
    (0.320, raw(0x07, version=2)),                    # VERSION_MISMATCH
    (0.330, raw(0x7E, b'future')),                    # UNKNOWN_TYPE
    (0.340, raw(0x01, b'\x02')),                      # HEARTBEAT arm=2: BAD_VALUE (feeds nothing)
    (0.345, raw(0x82, bytes(41))),                    # a board -> host type: UNKNOWN_TYPE
    # silence: the watchdog trips 200 ms after the last valid command (0.250)
    (0.700, EStop()),
    (0.750, Heartbeat(True)),                         # latched: does not arm
    (0.800, PRESS),
    (0.850, EStopReset()),                            # ESTOP_BUTTON_PRESSED
    (0.900, RELEASE),
    (0.950, EStopReset()),                            # OK, stays disarmed
    *drive(1.000, 1.600, WheelTorqueCommand(0.8, 0.4)),
    (1.650, Heartbeat(False)),                        # soft stop
    (1.700, Configure(ControlMode.DUTY, 100, 500)),
    *drive(1.800, 2.200, WheelDutyCommand(0.06, -0.03), period_s=0.04),
    *((2.250, raw(0x01, b'\x07')) for _ in range(30)),   # a flood of bad frames: 20 NACKs (the burst), 10 only counted
    (2.300, EStop()),                                 # (the duty stream ended at 2.2: a second watchdog trip)
                                                      # a STATUS at once: the counters are compared there
]
END_S = 2.5


def run(board, script=SCRIPT, end_s=END_S):
    """Feed the script at its board times; [(board time collected, message)] of what the board sent."""
    decoder, sent, seq = FrameDecoder(), [], 0

    def collect(t_s: float) -> None:
        sent.extend((t_s, decode_message(frame)) for frame in decoder.feed(board.take_output(1 << 20)))

    for t_s, action in script:
        board.advance(t_s)
        collect(t_s)
        if action == PRESS:
            board.press_estop_button()
        elif action == RELEASE:
            board.release_estop_button()
        else:
            board.receive(action(seq) if callable(action) else encode_message(action, seq), t_s)
            seq += 1
    board.advance(end_s)
    collect(end_s)
    assert decoder.counters.crc_errors == decoder.counters.framing_errors == decoder.counters.sequence_gaps == 0
    return sent


@pytest.fixture(scope='module')
def runs():
    model = BoardFirmware(telemetry_hz=100)   # the contract's power-up rate, as the firmware has it
    model.telemetry_log = []
    firmware = EmulatedBoardFirmware(build_firmware())
    firmware.telemetry_log = []
    return {'model': (model, run(model)), 'firmware': (firmware, run(firmware))}


def of_type(sent, cls):
    return [(t, m) for t, m in sent if isinstance(m, cls)]


def test_the_same_answers(runs):
    acks = {name: [m for _, m in of_type(sent, Ack)] for name, (_, sent) in runs.items()}
    assert acks['firmware'] == acks['model']
    assert [a.result.name for a in acks['model']] == [
        'OK', 'WRONG_MODE', 'BAD_VALUE', 'BAD_VALUE', 'REFUSED_WHILE_ARMED', 'BAD_LENGTH', 'VERSION_MISMATCH',
        'UNKNOWN_TYPE', 'BAD_VALUE', 'UNKNOWN_TYPE', 'OK', 'ESTOP_BUTTON_PRESSED', 'OK', 'OK', *['BAD_VALUE'] * 20, 'OK']


def test_the_same_identity_apart_from_the_board_and_its_version(runs):
    hellos = {name: [m for _, m in of_type(sent, Hello)] for name, (_, sent) in runs.items()}
    assert [(h.protocol_version, h.capabilities) for h in hellos['firmware']] == \
           [(h.protocol_version, h.capabilities) for h in hellos['model']] and len(hellos['model']) == 2
    firmware = runs['firmware'][0]
    assert hellos['firmware'][0].board_id == firmware.board_id   # CRC-32 of the unique ID


def test_the_same_state_changes_and_counters(runs):
    def states(sent):
        sequence = []
        for _, status in of_type(sent, Status):
            state = (status.flags, status.faults, status.control_mode, status.watchdog_ms, status.telemetry_hz)
            if not sequence or sequence[-1] != state:
                sequence.append(state)
        return sequence

    assert states(runs['firmware'][1]) == states(runs['model'][1])
    last = {name: of_type(sent, Status)[-1][1] for name, (_, sent) in runs.items()}
    counters = lambda s: (s.rx_frames, s.rx_crc_errors, s.rx_framing_errors, s.rx_sequence_gaps,  # noqa: E731
                          s.rx_unknown_types, s.rx_rejected, s.watchdog_trips)
    assert counters(last['firmware']) == counters(last['model'])
    assert last['model'].watchdog_trips == 2 and last['model'].rx_rejected == 39   # the script's refusals


def test_the_same_watchdog_timing(runs):
    model_trips, firmware_trips = runs['model'][0].watchdog_trips, runs['firmware'][0].watchdog_trips
    assert [t.last_command_s for t in firmware_trips] == [t.last_command_s for t in model_trips]
    for model_trip, firmware_trip, watchdog_s in zip(model_trips, firmware_trips, (0.200, 0.100)):
        assert model_trip.t_s - model_trip.last_command_s == pytest.approx(watchdog_s, abs=1e-9)
        # the firmware's control step runs at the first superloop pass after each millisecond
        assert watchdog_s <= firmware_trip.t_s - firmware_trip.last_command_s < watchdog_s + 0.001


def test_the_same_telemetry_rates_flags_and_motion(runs):
    telemetry = {name: board.telemetry_log for name, (board, _) in runs.items()}
    for name, log in telemetry.items():
        stamps = [t.timestamp_us for t in log]
        def rate(start_s, end_s):
            return sum(start_s * 1e6 <= s < end_s * 1e6 for s in stamps) / (end_s - start_s)
        assert rate(0.0, 0.1) == pytest.approx(100, abs=10), name       # power-up 100 Hz
        assert rate(0.2, 1.6) == pytest.approx(200, abs=1), name        # configured 200 Hz
        assert rate(1.8, 2.5) == pytest.approx(500, abs=2), name        # then 500 Hz
    model, firmware = telemetry['model'], telemetry['firmware']

    def nearest(log, t_us):
        return min(log, key=lambda t: abs(t.timestamp_us - t_us))

    worst_ticks = worst_rate = 0.0
    rate_errors = []
    for sample in firmware:
        other = nearest(model, sample.timestamp_us)
        if abs(other.timestamp_us - sample.timestamp_us) > 1000:
            continue
        if 40_000 <= sample.timestamp_us % 100_000 < 45_000:   # away from the script's flag changes: the same flags
            assert sample.flags == other.flags and sample.faults == other.faults
        worst_ticks = max(worst_ticks, abs(sample.left_count - other.left_count), abs(sample.right_count - other.right_count))
        errors = (abs(sample.left_rate_rad_s - other.left_rate_rad_s), abs(sample.right_rate_rad_s - other.right_rate_rad_s))
        rate_errors += errors
        worst_rate = max(worst_rate, *errors)
        assert abs(sample.bus_voltage_v - other.bus_voltage_v) < 0.01
    mean_rate = sum(rate_errors) / len(rate_errors)
    print(f'\nfirmware vs model telemetry: counts within {worst_ticks:.0f} ticks, rates within {worst_rate:.3f} rad/s '
          f'(mean {mean_rate:.3f}); '
          f'final counts {firmware[-1].left_count}/{firmware[-1].right_count} vs {model[-1].left_count}/{model[-1].right_count}')
    assert model[-1].left_count > 200 and model[-1].right_count > 100    # the drive phases really moved the wheels
    assert worst_ticks <= 0.05 * model[-1].left_count + 3
    # the observer takes the drive torques in (docs/firmware.md "Drive"), so even the braking step at the
    # current limit (1.8 s) costs it only a few tenths of a rad/s; on average it is within 0.1 rad/s
    assert worst_rate < 0.5 and mean_rate < 0.1
