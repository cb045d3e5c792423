"""The mock board: firmware contract with injected board time (arming, watchdog, e-stop latch,
configuration, NACKs, telemetry content), and the pseudo-terminal runner (link, throttling, faults,
unplug/replug) and the `mock_board` process."""
from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import time

import pytest
import serial

from support import FakeClock, wait_until
from wmr_control.model import load_robot_params
from wmr_hw_bridge.framing import FrameDecoder, encode_frame
from wmr_hw_bridge.messages import (
    Ack,
    AckResult,
    Capability,
    Configure,
    ControlMode,
    EStop,
    EStopReset,
    FaultFlag,
    Heartbeat,
    Hello,
    Ping,
    Status,
    StatusFlag,
    Telemetry,
    WheelDutyCommand,
    WheelTorqueCommand,
    decode_message,
    encode_message,
)
from wmr_hw_bridge.motor_model import load_motor_params, wheel_torque_nm
from wmr_sim_stub.board_firmware import BITS_PER_BYTE, EVENT_LOG_LENGTH, NACK_RATE_PER_S, BoardFirmware
from wmr_sim_stub.mock_board import MockBoard

ROBOT = load_robot_params()
MOTOR = load_motor_params()
TICK_RAD = 2 * math.pi / ROBOT.encoder_ticks_per_rev
AMPS_PER_NM = 1 / (MOTOR.torque_constant_nm_per_a * MOTOR.gear_ratio)


class Host:
    """The host side of a firmware stepped by hand: sends frames at board times, decodes the answers."""

    def __init__(self, **options) -> None:
        self.board = BoardFirmware(ROBOT, MOTOR, **options)
        self.decoder = FrameDecoder()
        self.seq = 0
        self.t = 0.0
        self._inbox = []

    def send(self, *messages) -> None:
        for message in messages:
            self.send_raw(encode_message(message, self.seq))

    def send_raw(self, wire: bytes) -> None:
        self.board.advance(self.t)   # as the runner does: the control loop first, then the bytes
        self.board.receive(wire, self.t)
        self.seq += 1

    def run(self, until_s: float, heartbeat_every_s: float | None = None, arm: bool = True,
            drain: bool = True) -> None:
        """Advance the board in 1 ms slices to until_s, optionally with heartbeats, reading its output
        as it goes (drain=False leaves it in the board's transmit buffer)."""
        next_beat = self.t
        while self.t < until_s - 1e-12:
            self.t = min(until_s, round(self.t + 0.001, 9))
            self.board.advance(self.t)
            if heartbeat_every_s is not None and self.t >= next_beat - 1e-12:
                self.send(Heartbeat(arm=arm))
                next_beat = self.t + heartbeat_every_s
            if drain:
                self._inbox += self._read()

    def _read(self) -> list:
        return [decode_message(frame) for frame in self.decoder.feed(self.board.take_output(1 << 20))]

    def received(self) -> list:
        """Everything the board sent since the last call."""
        messages, self._inbox = self._inbox + self._read(), []
        return messages

    def of(self, message_type) -> list:
        return [m for m in self.received() if isinstance(m, message_type)]


def armed_host(**options) -> Host:
    host = Host(**options)
    host.run(0.05)
    host.send(Heartbeat(arm=True))
    host.received()
    return host


# --- boot, telemetry -------------------------------------------------------------------------

def test_the_boot_hello_is_frame_seq_0_and_an_answer_to_ping_is_not():
    """docs/protocol.md §6.1: how the host tells a restart from a late answer to a repeated PING."""
    host = Host(telemetry_hz=500)
    boot = FrameDecoder().feed(host.board.take_output(1 << 20))
    assert boot[0].msg_type == Hello.TYPE_ID and boot[0].seq == 0
    host.run(0.1, drain=False)
    host.board.take_output(1 << 20)
    host.send(Ping())
    host.run(0.102, drain=False)
    answers = [f for f in FrameDecoder().feed(host.board.take_output(1 << 20)) if f.msg_type == Hello.TYPE_ID]
    assert len(answers) == 1 and answers[0].seq != 0


def test_boot_sends_a_delimiter_then_hello_then_telemetry_at_the_power_up_rate():
    host = Host(telemetry_hz=500)
    first = host.board.take_output(1)
    assert first == b'\x00'
    assert host.received() == [Hello(1, (0, 1, 0), 0x4D4F434B, Capability.TORQUE_MODE | Capability.DUTY_MODE)]
    host.run(1.0)
    telemetry = [m for m in host.received() if isinstance(m, Telemetry)]
    assert len(telemetry) == 500
    assert [m.timestamp_us for m in telemetry] == [2000 * (k + 1) for k in range(500)]
    assert telemetry[-1].flags == StatusFlag(0) and telemetry[-1].bus_voltage_v == 24.0


@pytest.mark.parametrize('rate_hz', [1000, 300, 1])
def test_telemetry_follows_the_configured_rate(rate_hz):
    host = Host()
    host.send(Configure(ControlMode.TORQUE, 200, rate_hz))
    assert host.of(Ack) == [Ack(0, Configure.TYPE_ID, AckResult.OK)]
    host.run(2.0)
    stamps = [m.timestamp_us for m in host.of(Telemetry)]
    assert len(stamps) == pytest.approx(2 * rate_hz, abs=1)
    assert all(b > a for a, b in zip(stamps, stamps[1:]))


def test_status_every_second_and_at_once_on_a_change():
    host = Host()
    host.run(3.0)
    assert len(host.of(Status)) == 3
    host.send(Heartbeat(arm=True))
    statuses = host.of(Status)
    assert len(statuses) == 1 and statuses[0].flags == StatusFlag.ARMED and statuses[0].rx_frames == 1


# --- arming and the watchdog -----------------------------------------------------------------

def test_nothing_moves_until_a_heartbeat_arms_the_board():
    host = Host()
    host.run(0.1)
    host.send(WheelTorqueCommand(2.0, 2.0))
    host.run(0.5)
    assert host.board.rx_rejected == 1 and host.board.targets == (0.0, 0.0)
    assert host.board.sim.state.v == 0.0 and not host.of(Ack)   # ignored, not NACKed
    host.send(Heartbeat(arm=True), WheelTorqueCommand(1.0, 0.5))
    host.run(0.8, heartbeat_every_s=0.05)
    last = host.of(Telemetry)[-1]
    assert last.flags == StatusFlag.ARMED and last.left_count > last.right_count > 0
    assert (last.left_current_a, last.right_current_a) == pytest.approx((1.0 * AMPS_PER_NM, 0.5 * AMPS_PER_NM), rel=1e-6)


def test_watchdog_zeroes_and_disarms_200_ms_after_the_last_valid_command():
    host = armed_host()
    host.t = 0.1234
    host.send(WheelTorqueCommand(1.0, 1.0))
    host.run(1.0)
    (trip,) = host.board.watchdog_trips
    assert trip.last_command_s == 0.1234
    assert 0.2 <= trip.t_s - trip.last_command_s < 0.2 + host.board.sim.control_period_s
    assert not host.board.armed and host.board.targets == (0.0, 0.0) and host.board.motor_torque_nm == (0.0, 0.0)
    received = host.received()
    status = [m for m in received if isinstance(m, Status)]
    assert status[0].flags == StatusFlag.WATCHDOG_TRIPPED and status[0].watchdog_trips == 1
    # stale commands trickling in after the stall cannot restart the motors
    host.send(WheelTorqueCommand(1.0, 1.0))
    host.run(1.2)
    assert host.board.targets == (0.0, 0.0) and host.board.rx_rejected == 1
    host.send(Heartbeat(arm=True))
    assert host.board.armed and not host.board.watchdog_tripped


def test_heartbeats_feed_the_watchdog_and_configure_changes_its_period():
    host = armed_host()
    host.run(2.0, heartbeat_every_s=0.15)
    assert host.board.armed and host.board.watchdog_trip_count == 0
    host.send(Heartbeat(arm=False), Configure(ControlMode.TORQUE, 50, 500), Heartbeat(arm=True))
    start = host.t
    host.run(start + 0.2)
    assert host.board.watchdog_trips[0].t_s - start == pytest.approx(0.05, abs=0.0011)


def test_watchdog_is_fed_only_by_accepted_commands():
    host = armed_host()
    host.t = 0.06
    host.send(WheelTorqueCommand(1.0, 1.0))
    for k in range(1, 6):   # refused commands (wrong mode) every 30 ms do not feed it
        host.run(0.06 + 0.03 * k)
        host.send(WheelDutyCommand(0.1, 0.1))
    host.run(0.5)
    (trip,) = host.board.watchdog_trips
    assert trip.last_command_s == 0.06 and trip.t_s == pytest.approx(0.26, abs=0.0011)


# --- e-stop ----------------------------------------------------------------------------------

def test_estop_latches_through_heartbeats_until_reset_and_the_board_stays_disarmed():
    host = armed_host()
    host.send(WheelTorqueCommand(1.0, 1.0), EStop())
    assert host.of(Ack) == [Ack(2, EStop.TYPE_ID, AckResult.OK)]
    assert not host.board.armed and host.board.targets == (0.0, 0.0)
    host.run(0.5, heartbeat_every_s=0.05)
    assert not host.board.armed and host.of(Telemetry)[-1].flags == StatusFlag.ESTOP_LATCHED
    host.send(EStopReset())
    assert host.of(Ack) == [Ack(host.seq - 1, EStopReset.TYPE_ID, AckResult.OK)]
    assert not host.board.estop_latched and not host.board.armed
    host.send(Heartbeat(arm=True))
    assert host.board.armed


def test_the_button_latches_and_a_reset_is_refused_while_it_is_held():
    host = armed_host()
    host.board.press_estop_button()
    host.board.release_estop_button()
    host.board.press_estop_button()
    assert host.board.flags == StatusFlag.ESTOP_BUTTON | StatusFlag.ESTOP_LATCHED
    host.send(EStopReset())
    assert host.of(Ack)[-1].result == AckResult.ESTOP_BUTTON_PRESSED and host.board.estop_latched
    host.board.release_estop_button()
    host.send(Heartbeat(arm=True))
    assert not host.board.armed   # released, but still latched
    host.send(EStopReset())
    assert host.of(Ack)[-1].result == AckResult.OK and host.board.flags == StatusFlag(0)


def test_faults_disarm_latching_ones_stay_until_a_reset_after_the_cause_is_gone():
    host = armed_host()
    host.board.set_fault_condition(FaultFlag.OVERCURRENT_LEFT | FaultFlag.UNDERVOLTAGE)
    assert not host.board.armed
    host.send(EStopReset())
    assert host.of(Ack)[-1].result == AckResult.FAULT_ACTIVE
    host.board.set_fault_condition(FaultFlag(0))
    assert host.board.faults == FaultFlag.OVERCURRENT_LEFT   # undervoltage cleared by itself
    host.send(Heartbeat(arm=True))
    assert not host.board.armed
    host.send(EStopReset(), Heartbeat(arm=True))
    assert host.board.faults == FaultFlag(0) and host.board.armed


# --- configuration and refusals --------------------------------------------------------------

def test_configure_only_while_disarmed_and_in_range():
    host = armed_host()
    host.send(Configure(ControlMode.DUTY, 100, 1000))
    assert host.of(Ack)[-1].result == AckResult.REFUSED_WHILE_ARMED and host.board.control_mode is ControlMode.TORQUE
    host.send(Heartbeat(arm=False))
    host.send_raw(encode_frame(Configure.TYPE_ID, host.seq, struct.pack('<BHH', 1, 5, 500)))   # watchdog 5 ms
    assert host.of(Ack)[-1].result == AckResult.BAD_VALUE and host.board.watchdog_ms == 200
    host.send_raw(encode_frame(Configure.TYPE_ID, host.seq, struct.pack('<BHH', 7, 100, 500)))   # no mode 7
    assert host.of(Ack)[-1].result == AckResult.BAD_VALUE
    host.send(Configure(ControlMode.DUTY, 100, 1000))
    assert host.of(Ack)[-1].result == AckResult.OK
    assert (host.board.control_mode, host.board.watchdog_ms, host.board.telemetry_hz) == (ControlMode.DUTY, 100, 1000)


def test_a_board_without_current_control_refuses_torque_mode():
    host = Host(capabilities=Capability.DUTY_MODE)
    assert host.board.control_mode is ControlMode.DUTY
    host.send(Configure(ControlMode.TORQUE, 200, 500))
    assert host.of(Ack)[-1].result == AckResult.UNSUPPORTED_MODE


@pytest.mark.parametrize('wire_of, result, zeroes', [
    (lambda seq: encode_frame(0x42, seq), AckResult.UNKNOWN_TYPE, False),
    (lambda seq: encode_frame(Heartbeat.TYPE_ID, seq, b'\x01\x00'), AckResult.BAD_LENGTH, False),
    (lambda seq: encode_frame(Heartbeat.TYPE_ID, seq, b'\x02'), AckResult.BAD_VALUE, False),
    (lambda seq: encode_frame(Heartbeat.TYPE_ID, seq, b'\x01', version=2), AckResult.VERSION_MISMATCH, False),
    (lambda seq: encode_frame(WheelTorqueCommand.TYPE_ID, seq, b'\x00' * 4), AckResult.BAD_LENGTH, True),
    (lambda seq: encode_frame(WheelTorqueCommand.TYPE_ID, seq, struct.pack('<ff', math.nan, 0.0)), AckResult.BAD_VALUE, True),
    (lambda seq: encode_frame(WheelTorqueCommand.TYPE_ID, seq, struct.pack('<ff', 3.0, 0.0)), AckResult.BAD_VALUE, True),
    (lambda seq: encode_message(WheelDutyCommand(0.5, 0.5), seq), AckResult.WRONG_MODE, True),
])
def test_refused_frames_are_nacked_and_a_refused_command_zeroes_the_targets(wire_of, result, zeroes):
    host = armed_host()
    host.send(WheelTorqueCommand(1.0, 1.0))
    seq = host.seq
    host.send_raw(wire_of(seq))
    (ack,) = host.of(Ack)
    assert ack.acked_seq == seq and ack.result == result
    assert host.board.targets == ((0.0, 0.0) if zeroes else (1.0, 1.0))
    assert host.board.armed   # a refusal is no reason to disarm
    unknown = result == AckResult.UNKNOWN_TYPE
    assert (host.board.rx_unknown_types, host.board.rx_rejected) == ((1, 0) if unknown else (0, 1))


def test_ping_is_answered_with_hello():
    host = Host()
    host.received()
    host.send(Ping())
    assert host.of(Hello) == [Hello(1, (0, 1, 0), 0x4D4F434B, Capability.TORQUE_MODE | Capability.DUTY_MODE)]


# --- telemetry content -----------------------------------------------------------------------

def test_telemetry_counts_are_the_simulated_wheel_angles_and_wrap_at_int32():
    host = armed_host(count_offset=2**31 - 50, scenario='friction')
    host.send(WheelTorqueCommand(2.0, 1.0))
    host.run(0.4, heartbeat_every_s=0.05)
    last = host.of(Telemetry)[-1]
    wheels = host.board.sim.wheels()
    left_ticks = round(wheels.angle_left_rad / TICK_RAD)
    assert left_ticks > 100   # so the left count crossed the int32 limit
    assert last.left_count == left_ticks + 2**31 - 50 - 2**32
    right = round(wheels.angle_right_rad / TICK_RAD) + 2**31 - 50
    assert last.right_count == (right + 2**31) % 2**32 - 2**31
    assert (last.left_rate_rad_s, last.right_rate_rad_s) == pytest.approx((wheels.rate_left_rad_s, wheels.rate_right_rad_s), rel=1e-6)


def test_duty_mode_drives_the_motor_model_torque():
    host = Host()
    host.send(Configure(ControlMode.DUTY, 200, 500), Heartbeat(arm=True), WheelDutyCommand(0.05, 0.5))
    host.run(0.001)
    # at rest 0.5 of 24 V would make 14 N·m: limited like a current limit; 0.05 makes 1.4 N·m
    assert host.board.motor_torque_nm == pytest.approx((1.05 * 0.05 * 24.0 / 0.9, ROBOT.torque_limit_nm), rel=1e-6)
    host.run(0.3, heartbeat_every_s=0.05)
    wheels = host.board.sim.wheels()
    host.run(0.301)
    duty_left, duty_right = struct.unpack('<ff', struct.pack('<ff', 0.05, 0.5))   # float32 on the wire
    expected = (wheel_torque_nm(MOTOR, duty_left * 24.0, wheels.rate_left_rad_s),
                wheel_torque_nm(MOTOR, duty_right * 24.0, wheels.rate_right_rad_s))
    assert host.board.motor_torque_nm == pytest.approx(expected, rel=1e-12)   # back-EMF: far below the limit now
    assert abs(expected[1]) < 0.5
    assert host.of(Telemetry)[-1].flags == StatusFlag.ARMED | StatusFlag.DUTY_MODE


def test_torque_mode_is_limited_by_the_bus_voltage_against_the_back_emf():
    """As the firmware's drive (firmware/core/wmr_drive.c): the current limit, then the duty within ±1, so the
    mock robot cannot outrun the motor's no-load rate (22.9 rad/s at 24 V) as an ideal torque source would."""
    host = Host()
    host.send(Configure(ControlMode.TORQUE, 200, 500), Heartbeat(arm=True), WheelTorqueCommand(ROBOT.torque_limit_nm, -1.0))
    host.run(0.001)
    assert host.board.motor_torque_nm == pytest.approx((ROBOT.torque_limit_nm, -1.0), rel=1e-6)   # at rest
    host.send(WheelTorqueCommand(ROBOT.torque_limit_nm, ROBOT.torque_limit_nm))
    host.run(6.0, heartbeat_every_s=0.05)   # full torque forward for 6 s: the wheels reach the voltage limit
    wheels = host.board.sim.wheels()
    no_load_rad_s = 24.0 / (MOTOR.back_emf_v_s_per_rad * MOTOR.gear_ratio)
    assert 0.8 * no_load_rad_s < wheels.rate_left_rad_s < no_load_rad_s
    host.run(6.001, heartbeat_every_s=0.05)
    assert host.board.motor_torque_nm[0] == pytest.approx(
        wheel_torque_nm(MOTOR, 24.0, host.board.sim.wheels().rate_left_rad_s), rel=1e-3)
    assert host.board.motor_torque_nm[0] < ROBOT.torque_limit_nm


def test_spin_wheels_turns_the_encoders_by_exactly_the_revolutions():
    host = Host()
    host.run(0.1)
    host.board.spin_wheels(3, -0.5, 0.5)
    host.run(1.0)
    telemetry = host.of(Telemetry)
    assert (telemetry[-1].left_count, telemetry[-1].right_count) == (3600, -600)
    lefts = [m.left_count for m in telemetry]
    assert lefts == sorted(lefts) and len(set(lefts)) > 200
    moving = [m for m in telemetry if 0 < m.left_count < 3600]
    assert moving[0].left_rate_rad_s == pytest.approx(3 * 2 * math.pi / 0.5, rel=1e-6)
    assert telemetry[-1].left_rate_rad_s == 0.0 and host.board.sim.state.x == 0.0
    with pytest.raises(ValueError, match='whole encoder ticks'):
        host.board.spin_wheels(1 / 7, 0, 1.0)


def test_a_full_transmit_buffer_drops_frames_and_the_host_sees_the_gap():
    host = Host()
    host.send(Configure(ControlMode.TORQUE, 200, 1000))
    host.run(1.0, drain=False)   # nobody takes the output for a second: 44 kB against a 4 kB buffer
    host.received()
    assert host.board.tx_overflows > 800 and host.decoder.counters.sequence_gaps == 0
    host.run(1.01)
    host.received()   # the first frame after the drops shows the loss
    assert host.decoder.counters.sequence_gaps == 1


# --- the pseudo-terminal runner --------------------------------------------------------------

def open_port(path) -> serial.Serial:
    return serial.Serial(str(path), 921600, timeout=0)


def read_all(port: serial.Serial, decoder: FrameDecoder) -> list:
    data = port.read(1 << 20)
    return [decode_message(frame) for frame in decoder.feed(data)]


@pytest.mark.realtime
def test_the_link_points_at_the_pty_and_the_line_rate_is_throttled(tmp_path):
    clock = FakeClock(1000.0)
    board = MockBoard(tmp_path / 'usb-board-if00', baud=9600, clock=clock, telemetry_hz=1000)
    try:
        assert board.path == str(tmp_path / 'usb-board-if00')
        assert os.path.realpath(board.path) == board.pty_name and board.pty_name.startswith('/dev/pts/')
        port = open_port(board.path)
        received = 0
        for _ in range(100):   # 1 s of board time at 9600 baud: 960 bytes at most
            clock.now += 0.01
            board.service()
            time.sleep(0.001)
            received += len(port.read(1 << 16))
        received += len(port.read(1 << 16))
        assert 900 <= received <= 960
        port.close()
    finally:
        board.stop()
    assert not (tmp_path / 'usb-board-if00').exists()


@pytest.mark.realtime
def test_dropped_and_corrupted_bytes_reach_the_host_as_counted_errors(tmp_path):
    board = MockBoard(tmp_path / 'board').start()
    try:
        port, decoder = open_port(board.path), FrameDecoder()
        assert wait_until(lambda: read_all(port, decoder))
        before = decoder.counters.crc_errors + decoder.counters.framing_errors
        board.corrupt(3)
        board.drop(50)
        messages = []
        assert wait_until(lambda: messages.extend(read_all(port, decoder)) or (
            decoder.counters.sequence_gaps >= 1 and sum(isinstance(m, Telemetry) for m in messages) > 10))
        assert decoder.counters.crc_errors + decoder.counters.framing_errors > before
        assert decoder.counters.sequence_gaps >= 1
        assert sum(isinstance(m, Telemetry) for m in messages) > 10   # and the stream goes on
        # host -> board: the board's own counters see it
        counters = board.firmware.decoder.counters
        os.write(port.fileno(), b'\x00' + encode_message(Heartbeat(arm=False), 0))
        assert wait_until(lambda: counters.frames == 1)   # read by the board before the fault is set
        board.corrupt(2, to_host=False)
        os.write(port.fileno(), encode_message(Heartbeat(arm=False), 1))
        assert wait_until(lambda: counters.crc_errors + counters.framing_errors == 1)
        assert counters.frames == 1 and counters.crc_errors + counters.framing_errors == 1
        port.close()
    finally:
        board.stop()


@pytest.mark.realtime
def test_unplug_removes_the_link_and_replug_relinks_a_new_pty(tmp_path):
    board = MockBoard(tmp_path / 'board').start()
    try:
        port = open_port(board.path)
        board.disappear()
        assert not os.path.lexists(board.path) and not board.plugged
        with pytest.raises((serial.SerialException, OSError)):
            for _ in range(20):
                port.read(100)
                time.sleep(0.005)
        port.close()
        with pytest.raises(serial.SerialException):
            open_port(board.path)
        board.reappear()
        assert os.path.realpath(board.path) == board.pty_name and board.plugged
        port, decoder = open_port(board.path), FrameDecoder()
        telemetry = []
        assert wait_until(lambda: telemetry.extend(m for m in read_all(port, decoder) if isinstance(m, Telemetry))
                          or telemetry)
        assert telemetry and telemetry[0].timestamp_us > 0   # no reboot: the board clock ran on
        assert [e.kind for e in board.firmware.events][-2:] == ['unplugged', 'replugged']
        port.close()
    finally:
        board.stop()


@pytest.mark.realtime
def test_a_stall_silences_the_line_while_the_firmware_runs_on(tmp_path):
    clock = FakeClock(1000.0)
    board = MockBoard(tmp_path / 'board', clock=clock)
    try:
        port = open_port(board.path)
        board.stall(0.3)
        for elapsed in (0.1, 0.2, 0.29):
            clock.now = 1000.0 + elapsed
            board.service()
        time.sleep(0.01)
        assert port.read(1 << 16) == b''
        assert board.firmware.steps >= 289   # the control loop ran on
        clock.now = 1000.35
        board.service()
        assert wait_until(lambda: port.read(1 << 16))
        port.close()
    finally:
        board.stop()


# --- the process -----------------------------------------------------------------------------

@pytest.mark.realtime
def test_the_process_prints_the_link_first_streams_telemetry_and_unplugs_on_sigusr1(tmp_path):
    link = tmp_path / 'usb-wmr_motor_board-if00'
    child = subprocess.Popen([sys.executable, '-m', 'wmr_sim_stub.mock_board', '--link', str(link),
                              '--telemetry-hz', '1000', '--unplug-s', '0.2'],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert child.stdout.readline().strip() == str(link)
        assert os.path.realpath(link).startswith('/dev/pts/')
        port, decoder = open_port(link), FrameDecoder()
        deadline = time.monotonic() + 10
        telemetry = []
        while len(telemetry) < 200 and time.monotonic() < deadline:
            telemetry += [m for m in read_all(port, decoder) if isinstance(m, Telemetry)]
            time.sleep(0.01)
        assert len(telemetry) >= 200 and decoder.counters.sequence_gaps == 0
        steps = [b.timestamp_us - a.timestamp_us for a, b in zip(telemetry, telemetry[1:])]
        assert set(steps) == {1000}
        port.close()
        child.send_signal(signal.SIGUSR1)
        lines = []
        while not any('replugged' in line for line in lines) and len(lines) < 50:
            lines.append(child.stdout.readline())
        assert any(' unplugged' in line for line in lines)
        assert os.path.realpath(link).startswith('/dev/pts/')
    finally:
        child.terminate()
        child.wait(timeout=20)
    assert child.returncode == 0 and not os.path.lexists(link)


@pytest.mark.realtime
def test_a_closed_stdout_loses_the_log_not_the_board(tmp_path):
    """`mock_board ... | head -1`: its first print into the closed pipe (BrokenPipeError) ended the process
    with a traceback, the link gone with it. Now it serves on, through an unplug/replug and its events."""
    link = tmp_path / 'board'
    read_end, write_end = os.pipe()
    os.close(read_end)                                             # the reader has gone before the first line
    child = subprocess.Popen([sys.executable, '-m', 'wmr_sim_stub.mock_board', '--link', str(link),
                              '--telemetry-hz', '500', '--unplug-s', '1.0'], stdout=write_end,
                             stderr=subprocess.PIPE, text=True)
    os.close(write_end)

    def telemetry_flows() -> bool:
        port, decoder, telemetry = open_port(link), FrameDecoder(), []
        deadline = time.monotonic() + 10
        while len(telemetry) < 50 and time.monotonic() < deadline and child.poll() is None:
            telemetry += [m for m in read_all(port, decoder) if isinstance(m, Telemetry)]
            time.sleep(0.01)
        port.close()
        return len(telemetry) >= 50
    try:
        assert wait_until(lambda: os.path.lexists(link) or child.poll() is not None, timeout_s=30)
        assert telemetry_flows(), child.poll()
        child.send_signal(signal.SIGUSR1)                          # events printed: unplugged, replugged
        assert wait_until(lambda: not os.path.lexists(link), timeout_s=30), 'no unplug'
        assert wait_until(lambda: os.path.lexists(link) or child.poll() is not None, timeout_s=30), 'no replug'
        assert telemetry_flows(), child.poll()
    finally:
        child.terminate()
        stderr = child.communicate(timeout=20)[1]
    assert child.returncode == 0 and 'Traceback' not in stderr, stderr


def test_the_process_refuses_bad_arguments():
    result = subprocess.run([sys.executable, '-m', 'wmr_sim_stub.mock_board', '--telemetry-hz', '5000'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and 'telemetry_hz must be an integer in [1, 1000]' in result.stdout


@pytest.mark.parametrize('arguments, reason', [
    (['--link', '{file}'], '--link {file} exists and is not a symbolic link'),
    (['--link', '{tmp}/board', '--imu-link', '{file}'], '--imu-link {file} exists and is not a symbolic link'),
    (['--link', '{tmp}/board', '--imu-link', '{tmp}/board'], '--imu-link must differ from --link'),
], ids=['board link on a file', 'imu link on a file', 'one path for both'])
def test_the_process_refuses_a_link_path_that_would_destroy_a_file_or_the_other_link(tmp_path, arguments, reason):
    """The link was made by replacing whatever held the path and removed at exit: a regular file given by
    mistake was deleted (2026-12-18); one path for both links pointed the board's at the IMU."""
    file = tmp_path / 'robot.yaml'
    file.write_text('keep me\n')
    fill = {'file': file, 'tmp': tmp_path}
    result = subprocess.run([sys.executable, '-m', 'wmr_sim_stub.mock_board', *(a.format(**fill) for a in arguments)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and f'error: {reason.format(**fill)}' in result.stdout, result.stdout
    assert file.read_text() == 'keep me\n'


def test_a_stale_link_is_replaced_but_a_file_is_refused(tmp_path):
    stale = tmp_path / 'stale'
    stale.symlink_to('/dev/pts/nonexistent')
    board = MockBoard(stale)
    try:
        assert os.readlink(stale) == board.pty_name
    finally:
        board.disappear()
    (tmp_path / 'file').write_text('')
    with pytest.raises(ValueError, match='exists and is not a symbolic link'):
        MockBoard(tmp_path / 'file')


@pytest.mark.realtime
def test_the_emulated_imu_senses_the_board_s_robot_with_the_robot_sensor_model(tmp_path):
    """--imu-link: an HWT901B on a second pty, from the same plant: at rest it reads gravity through
    the mounting tilt (1° roll, −0.5° pitch by default) and the tilt as its attitude."""
    from wmr_hw_bridge.wit_protocol import Acceleration, Angle, WitParser, decode_frame  # noqa: PLC0415

    board_link, imu_link = tmp_path / 'board', tmp_path / 'imu'
    child = subprocess.Popen([sys.executable, '-m', 'wmr_sim_stub.mock_board', '--link', str(board_link),
                              '--imu-link', str(imu_link)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = [child.stdout.readline().strip() for _ in range(3)]
        assert lines[0] == str(board_link) and f'imu {imu_link}' in lines
        port = serial.Serial(str(imu_link), 115200, timeout=0)
        parser, readings = WitParser(), []
        deadline = time.monotonic() + 10
        while len([r for r in readings if isinstance(r, Angle)]) < 20 and time.monotonic() < deadline:
            readings += [decode_frame(f) for f in parser.feed(port.read(4096))]
            time.sleep(0.02)
        port.close()
        angles = [r for r in readings if isinstance(r, Angle)]
        forces = [r for r in readings if isinstance(r, Acceleration)]
        assert len(angles) >= 20 and len(forces) >= 20
        roll = sum(a.roll_rad for a in angles) / len(angles)
        pitch = sum(a.pitch_rad for a in angles) / len(angles)
        assert roll == pytest.approx(math.radians(1.0), abs=1e-3) and pitch == pytest.approx(math.radians(-0.5), abs=1e-3)
        f_z = sum(f.z_m_s2 for f in forces) / len(forces)
        assert f_z == pytest.approx(9.81, abs=0.15)                  # gravity, bias and noise of the model
        assert len({f.x_m_s2 for f in forces}) > 1                   # noise: not a constant
    finally:
        child.terminate()
        child.wait(timeout=20)
    assert child.returncode == 0


@pytest.mark.realtime
def test_a_flood_of_refused_frames_neither_grows_memory_nor_starves_telemetry():
    """Issue 10 item 12: 85,000 bad heartbeats grew the event log by 16.5 MB and their NACKs filled the
    transmit buffer, so telemetry fell from 500 to 10 Hz."""
    host = Host(telemetry_hz=500)
    host.board.take_output(1 << 20)
    bad_heartbeat = encode_frame(Heartbeat.TYPE_ID, 0, b'\x02')   # arm=2: NACK BAD_VALUE
    decoder, telemetry, nacks = FrameDecoder(), 0, 0
    line_bytes_per_ms = 921600 // BITS_PER_BYTE // 1000            # what the line carries to the host
    for ms in range(1, 1001):                                      # 1 s, 85 bad heartbeats per ms
        host.t = ms / 1000
        host.board.advance(host.t)
        host.board.receive(bad_heartbeat * 85, host.t)
        for frame in decoder.feed(host.board.take_output(line_bytes_per_ms)):
            telemetry += frame.msg_type == Telemetry.TYPE_ID
            nacks += frame.msg_type == Ack.TYPE_ID
    assert host.board.rx_rejected == 85_000
    assert telemetry >= 490                                        # the stream keeps its rate
    assert len(host.board.events) <= EVENT_LOG_LENGTH
    assert nacks <= 2 * NACK_RATE_PER_S and host.board.nacks_suppressed >= 85_000 - 2 * NACK_RATE_PER_S
