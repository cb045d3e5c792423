"""The firmware image on the emulated board, on injected board time (no pty): boot, identity, bus
voltage, faults, the IWDG against a hung firmware, and garbage and fuzzed frames that never arm it.
hw_bridge against it over a pty: test/integration/test_firmware_emulated.py."""
import random
import subprocess
import zlib

import pytest
from firmware_support import build_firmware

from wmr_hw_bridge.framing import FrameDecoder, encode_frame
from wmr_hw_bridge.messages import (
    FaultFlag,
    Heartbeat,
    Hello,
    Ping,
    Status,
    StatusFlag,
    Telemetry,
    WheelTorqueCommand,
    decode_message,
    encode_message,
)
from wmr_sim_stub.emulated_board import EmulatedBoardFirmware


class Host:
    """Sends frames to the emulated firmware and decodes what it sends back."""

    def __init__(self, board: EmulatedBoardFirmware) -> None:
        self.board, self.seq, self.decoder, self.received = board, 0, FrameDecoder(), []

    def send(self, message, t_s: float) -> None:
        self.board.receive(encode_message(message, self.seq), t_s)
        self.seq += 1

    def run_to(self, t_s: float) -> list:
        self.board.advance(t_s)
        new = [(frame.seq, decode_message(frame)) for frame in self.decoder.feed(self.board.take_output(1 << 20))]
        self.received += new
        return new


def symbol(name: str) -> int:
    out = subprocess.run(['arm-none-eabi-nm', str(build_firmware())], capture_output=True, text=True, check=True).stdout
    return next(int(line.split()[0], 16) for line in out.splitlines() if line.endswith(f' {name}'))


@pytest.fixture
def board():
    return EmulatedBoardFirmware(build_firmware())


def test_boot_identity_telemetry_and_bus_voltage(board):
    host = Host(board)
    received = host.run_to(1.001)   # boot takes a superloop pass: samples at 10 ms + 50 µs
    (seq, hello), *rest = received
    assert seq == 0 and isinstance(hello, Hello) and hello.protocol_version == 1
    assert hello.board_id == zlib.crc32(board.uid) and hello.capabilities == 3
    telemetry = [m for _, m in rest if isinstance(m, Telemetry)]
    assert len(telemetry) == 100   # the contract's power-up rate
    assert {t.timestamp_us % 10_000 for t in telemetry[1:]} == {telemetry[1].timestamp_us % 10_000}
    assert all(abs(t.bus_voltage_v - 24.0) < 3.3 * 11 / 4095 for t in telemetry)
    assert all(t.flags == 0 and t.faults == 0 and t.left_count == t.right_count == 0 for t in telemetry)
    assert board.events[0].kind == 'hello' and not board.armed


def test_undervoltage_disarms_and_clears_itself(board):
    host = Host(board)
    host.run_to(0.1)
    host.send(Heartbeat(True), 0.1)
    host.run_to(0.12)
    assert board.armed
    board.bus_voltage_v = 12.0
    statuses = [m for _, m in host.run_to(0.15) if isinstance(m, Status)]
    assert statuses[-1].faults == FaultFlag.UNDERVOLTAGE and not board.armed
    board.bus_voltage_v = 24.0
    statuses = [m for _, m in host.run_to(0.2) if isinstance(m, Status)]
    assert statuses[-1].faults == 0
    host.send(Heartbeat(True), 0.2)
    host.run_to(0.21)
    assert board.armed


def test_the_iwdg_resets_a_hung_firmware_which_boots_disarmed(board):
    host = Host(board)
    host.run_to(0.1)
    host.send(Heartbeat(True), 0.1)
    host.send(WheelTorqueCommand(1.0, 1.0), 0.101)
    host.run_to(0.2)
    assert board.armed and board.duty[0] > 0
    clock = symbol('bsp_clock_us')
    original = board.peek(clock, 2)
    board.poke(clock, b'\xfe\xe7')   # `b .`: the superloop never gets its clock again
    host.send(Heartbeat(True), 0.2)
    host.run_to(0.23)
    assert board.armed and board.resets == 0   # the bridges still run on the last duty ...
    t_s, before = 0.23, len(host.received)
    while board.resets == 0 and t_s < 0.4:
        t_s += 0.001
        host.run_to(t_s)
    assert board.resets == 1 and not board.armed   # ... until the IWDG resets the board
    board.poke(clock, original)                # the image repaired, so that the reboot runs
    host.run_to(0.4)
    reset = next(e for e in board.events if e.kind == 'iwdg_reset')
    assert 0.2 + 0.034 <= reset.t_s <= 0.2 + 0.094   # RLR 50 at LSI / 32: 51 ms nominal, 34-94 ms over the LSI's spread
    assert (0, Hello) in [(seq, type(m)) for seq, m in host.received[before:]]   # it boots again: seq 0, HELLO
    host.send(Heartbeat(True), 0.4)
    host.run_to(0.41)
    assert board.armed


def fuzz_corpus(rng: random.Random) -> list[bytes]:
    """What a UART sees at a Jetson boot and on a bad line: random bytes with and without delimiters,
    and valid frames (most dangerous: HEARTBEAT arm=1) with one bit flipped, truncated, or run together
    without their delimiters, of another version, or of unknown types."""
    arm = encode_message(Heartbeat(True), 1)
    corpus = [rng.randbytes(rng.randrange(1, 300)) for _ in range(300)]
    corpus += [bytes(rng.choice([0, rng.getrandbits(8)]) for _ in range(200)) for _ in range(100)]
    for _ in range(1500):
        wire = bytearray(encode_message(Heartbeat(True), rng.getrandbits(16)))
        bit = rng.randrange(8 * (len(wire) - 1))
        wire[bit // 8] ^= 1 << bit % 8
        corpus.append(bytes(wire))
    corpus += [arm[:rng.randrange(1, len(arm) - 1)] for _ in range(100)]
    corpus += [arm[:-1] * rng.randrange(2, 5) + b'\x00' for _ in range(100)]
    corpus += [encode_frame(0x01, rng.getrandbits(16), b'\x01', version=rng.randrange(2, 256)) for _ in range(100)]
    corpus += [encode_frame(rng.randrange(0x08, 0x80), rng.getrandbits(16), rng.randbytes(rng.randrange(20)))
               for _ in range(100)]
    rng.shuffle(corpus)
    return corpus


def test_garbage_and_fuzzed_frames_never_arm_or_crash_it(board):
    host = Host(board)
    host.run_to(0.05)
    t_s = 0.05
    for piece in fuzz_corpus(random.Random(7)):
        board.receive(piece, t_s)
        t_s += 0.0005
        host.run_to(t_s)
        assert not board.armed and board.duty == (0.0, 0.0)
    assert board.resets == 0 and not [e for e in board.events if e.kind in ('cpu_fault', 'iwdg_reset')]
    status = [m for _, m in host.received if isinstance(m, Status)][-1]
    assert status.rx_crc_errors + status.rx_framing_errors > 1000 and not status.flags & StatusFlag.ARMED
    # and it still works: answers PING, arms on a valid HEARTBEAT
    board.receive(b'\x00', t_s)
    host.send(Ping(), t_s)
    assert any(isinstance(m, Hello) for _, m in host.run_to(t_s + 0.01))
    host.send(Heartbeat(True), t_s + 0.01)
    host.run_to(t_s + 0.02)
    assert board.armed
