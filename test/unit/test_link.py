"""Serial port and link manager: through a real pseudo-terminal (unplug = close master + remove link),
and with an injected clock and port for the exact reconnect schedule."""
from __future__ import annotations

import errno
import math
import os
import termios
import time

import pytest
import serial

from support import FakeClock, PtyBoard
from wmr_hw_bridge.link import LinkManager, SerialPort
from wmr_hw_bridge.messages import (
    Ack,
    AckResult,
    FaultFlag,
    Heartbeat,
    StatusFlag,
    Telemetry,
    WheelTorqueCommand,
    encode_message,
)

HANG_GUARD_S = 0.5  # every call must return well within this; a hang guard, not a latency figure


@pytest.fixture
def board(tmp_path):
    device = PtyBoard(tmp_path / 'usb-wmr_motor_board-if00')
    yield device
    if device.link.is_symlink():
        device.unplug()


def guarded(call, *args):
    start = time.monotonic()
    result = call(*args)
    assert time.monotonic() - start < HANG_GUARD_S
    return result


def poll_until(link: LinkManager, predicate, timeout_s: float = 5.0) -> list:
    """Poll (each call hang-guarded) until predicate(messages so far) holds; returns the messages."""
    messages, deadline = [], time.monotonic() + timeout_s
    while not predicate(messages):
        assert time.monotonic() < deadline, f'gave up waiting; link state {link.state()}'
        messages += [received.message for received in guarded(link.poll)]
        time.sleep(0.002)
    return messages


def telemetry(i: int) -> Telemetry:
    return Telemetry(1000 * i, i, -i, 0.5, -0.5, 0.125, 0.25, 24.0, StatusFlag.ARMED, FaultFlag(0))


def test_frames_round_trip_both_ways(board):
    board.send(telemetry(999))  # arrives before the host opens the port: stale, must be discarded
    link = LinkManager(str(board.link))
    assert poll_until(link, lambda _: link.connected) == []
    assert link.send(Heartbeat(arm=True)) == 0
    assert link.send(WheelTorqueCommand(0.5, -0.25)) == 1
    assert board.receive(2) == [Heartbeat(arm=True), WheelTorqueCommand(0.5, -0.25)]
    board.send(*[telemetry(i) for i in range(50)], Ack(1, WheelTorqueCommand.TYPE_ID, AckResult.WRONG_MODE))
    messages = poll_until(link, lambda m: len(m) >= 51)
    assert messages == [telemetry(i) for i in range(50)] + [Ack(1, WheelTorqueCommand.TYPE_ID, AckResult.WRONG_MODE)]
    state = link.state()
    assert state.connected and state.reason == 'connected'
    assert state.framing.frames == 51 and state.framing.sequence_gaps == 0
    assert state.framing.crc_errors == state.framing.framing_errors == 0
    assert state.tx_frames == 2 and state.tx_dropped == 0
    link.close()


def test_corrupt_bytes_on_the_line_are_counted_not_fatal(board):
    link = LinkManager(str(board.link))
    poll_until(link, lambda _: link.connected)
    os.write(board.master, b'\x13\x37garbage\x00' + bytes(range(1, 200)) + b'\x00')
    board.send(telemetry(1), telemetry(2))
    assert poll_until(link, lambda m: len(m) >= 2) == [telemetry(1), telemetry(2)]
    assert link.state().framing.framing_errors == 2
    link.close()


def test_unplug_is_detected_and_sends_are_dropped(board):
    link = LinkManager(str(board.link))
    poll_until(link, lambda _: link.connected)
    board.unplug()
    poll_until(link, lambda _: not link.connected)
    state = link.state()
    assert state.disconnects == 1
    assert 'failed' in state.reason
    assert guarded(link.send, Heartbeat(arm=True)) is None
    assert link.state().tx_dropped == 1
    link.close()


def test_reconnects_after_replug_and_traffic_resumes(board):
    link = LinkManager(str(board.link))
    poll_until(link, lambda _: link.connected)
    board.send(telemetry(1))
    assert poll_until(link, lambda m: len(m) >= 1) == [telemetry(1)]
    os.write(board.master, encode_message(telemetry(2), 1)[:20])  # unplugged in the middle of a frame
    poll_until(link, lambda _: link.state().framing.bytes > 44 + 20 - 1)
    board.unplug()
    poll_until(link, lambda _: not link.connected)
    end = time.monotonic() + 0.3
    while time.monotonic() < end:  # unplugged for a while: open keeps failing, never blocks
        assert guarded(link.poll) == []
        time.sleep(0.005)
    assert link.state().open_failures >= 2
    assert 'open failed' in link.state().reason
    board.plug()
    poll_until(link, lambda _: link.connected)
    link.send(Heartbeat(arm=True))
    assert board.receive(1) == [Heartbeat(arm=True)]
    board.send(telemetry(7))  # the new board's first frame (seq 0 again): no merge with the old half
    assert poll_until(link, lambda m: len(m) >= 1) == [telemetry(7)]
    state = link.state()
    assert state.connects == 2 and state.disconnects == 1
    assert state.framing.sequence_gaps == 0 and state.framing.crc_errors == state.framing.framing_errors == 0
    link.close()


def test_send_never_blocks_when_the_board_stops_reading(board):
    link = LinkManager(str(board.link))
    poll_until(link, lambda _: link.connected)
    for _ in range(3000):  # far more than the kernel buffer and the send queue hold
        guarded(link.send, WheelTorqueCommand(1.0, 1.0))
        guarded(link.poll)
    state = link.state()
    assert state.tx_dropped > 0 and state.connected
    assert state.tx_frames + state.tx_dropped == 3000
    # the board reads again: poll() sends the queued rest, and no frame was cut by a partial write
    received, deadline = [], time.monotonic() + 5.0
    while len(received) < state.tx_frames and time.monotonic() < deadline:
        guarded(link.poll)
        received += board.receive(1, timeout_s=0.01)
    assert received == [WheelTorqueCommand(1.0, 1.0)] * state.tx_frames
    assert board.decoder.counters.crc_errors == board.decoder.counters.framing_errors == 0
    assert link.state().tx_bytes == 1 + 16 * state.tx_frames  # the leading 0x00, then 16-byte frames
    link.close()


def test_a_second_link_cannot_share_the_device(board):
    first, second = LinkManager(str(board.link)), LinkManager(str(board.link))
    poll_until(first, lambda _: first.connected)
    guarded(second.poll)
    assert not second.connected and 'open failed' in second.state().reason
    first.close()
    second.close()


def test_an_invalid_message_is_a_caller_error(board):
    link = LinkManager(str(board.link))
    poll_until(link, lambda _: link.connected)
    with pytest.raises(ValueError, match='finite'):
        link.send(WheelTorqueCommand(math.nan, 0.0))
    link.close()


def test_the_port_carries_any_byte_stream_and_counts_it(board):
    port = SerialPort(str(board.link), 115200)
    deadline = time.monotonic() + 5
    while not port.connected:
        assert time.monotonic() < deadline
        assert guarded(port.poll) == b''
    assert port.connects == 1 and port.state().reason == 'connected'
    assert port.write(bytes.fromhex('ff aa 69 88 b5'))
    assert os.read(board.master, 100) == bytes.fromhex('ff aa 69 88 b5')
    os.write(board.master, bytes(range(256)))
    received = b''
    while len(received) < 256:
        assert time.monotonic() < deadline
        received += guarded(port.poll)
    assert received == bytes(range(256))
    state = port.state()
    assert (state.rx_bytes, state.tx_bytes, state.tx_dropped, state.baud) == (256, 5, 0, 115200)
    port.close()
    assert not port.write(b'x') and port.state().tx_dropped == 1


def test_set_baud_reconfigures_the_open_port_at_once(board):
    port = SerialPort(str(board.link), 9600)
    while not port.connected:
        guarded(port.poll)
    assert termios.tcgetattr(board.master)[4] == termios.B9600   # a pty master reads the slave's settings
    port.set_baud(230400)
    assert termios.tcgetattr(board.master)[4] == termios.B230400 and port.baud == 230400
    assert port.connected and port.connects == 1
    with pytest.raises(ValueError):
        port.set_baud(0)
    port.close()


# --- injected clock and port: the exact reconnect schedule ------------------------------------------

class FakePort:
    """Stands in for serial.Serial: reads return nothing or raise; writes go to a pipe."""

    def __init__(self) -> None:
        self.read_error: Exception | None = None
        self._read_end, self._write_end = os.pipe()
        self.closed = False

    def fileno(self) -> int:
        return self._write_end

    def read(self, size: int) -> bytes:
        if self.read_error is not None:
            raise self.read_error
        return b''

    def close(self) -> None:
        self.closed = True
        os.close(self._read_end)
        os.close(self._write_end)


class FakeDevice:
    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.present = False
        self.attempts: list[float] = []
        self.bauds: list[int] = []
        self.ports: list[FakePort] = []

    def open(self, device: str, baud: int) -> FakePort:
        self.attempts.append(self.clock.now)
        self.bauds.append(baud)
        if not self.present:
            raise serial.SerialException(errno.ENOENT, f'could not open port {device}')
        self.ports.append(FakePort())
        return self.ports[-1]


def run(link: LinkManager | SerialPort, clock: FakeClock, duration_s: float, step_s: float = 0.001) -> None:
    for _ in range(round(duration_s / step_s)):
        clock.now += step_s
        link.poll()


def test_backoff_doubles_from_50_ms_to_a_500_ms_cap_and_resumes_within_it():
    clock = FakeClock()
    device = FakeDevice(clock)
    link = LinkManager('/dev/serial/by-id/board', clock=clock, open_port=device.open)
    link.poll()
    run(link, clock, 2.0)
    gaps = [round(b - a, 6) for a, b in zip(device.attempts, device.attempts[1:])]
    assert gaps[:6] == [0.05, 0.1, 0.2, 0.4, 0.5, 0.5]
    assert set(gaps[4:]) == {0.5}
    assert link.state().open_failures == len(device.attempts)
    device.present = True
    appeared = clock.now
    run(link, clock, 0.6)
    assert link.connected and device.attempts[-1] - appeared <= 0.5
    assert link.state().connects == 1
    device.present = False  # lost again: the schedule starts over from 50 ms, not from the cap
    device.ports[-1].read_error = OSError(errno.EIO, 'Input/output error')
    lost_at = clock.now + 0.001
    attempts_before = len(device.attempts)
    run(link, clock, 0.4)
    assert [round(t - lost_at, 6) for t in device.attempts[attempts_before:]] == [0.001, 0.051, 0.151, 0.351]


@pytest.mark.parametrize('error', [serial.SerialException('device reports readiness to read but returned no data'),
                                   OSError(errno.EIO, 'Input/output error')])
def test_a_lost_device_is_retried_at_once_then_with_backoff_from_the_start(error):
    clock = FakeClock()
    device = FakeDevice(clock)
    device.present = True
    link = LinkManager('/dev/ttyACM0', clock=clock, open_port=device.open)
    link.poll()
    assert link.connected
    device.present = False
    device.ports[0].read_error = error
    link.poll()
    assert not link.connected and device.ports[0].closed
    assert link.state().reason.startswith('read failed') and link.state().disconnects == 1
    lost_at = clock.now
    run(link, clock, 0.4)
    assert [round(t - lost_at, 6) for t in device.attempts[1:]] == [0.001, 0.051, 0.151, 0.351]


def test_closed_link_stays_closed():
    clock = FakeClock()
    device = FakeDevice(clock)
    device.present = True
    link = LinkManager('/dev/ttyACM0', clock=clock, open_port=device.open)
    link.poll()
    link.close()
    run(link, clock, 1.0)
    assert len(device.attempts) == 1 and device.ports[0].closed
    assert link.send(Heartbeat(arm=False)) is None
    assert link.state().reason == 'closed'


def test_a_baud_set_while_disconnected_is_used_by_the_next_open():
    clock = FakeClock()
    device = FakeDevice(clock)
    port = SerialPort('/dev/ttyUSB0', 9600, clock=clock, open_port=device.open)
    port.poll()
    port.set_baud(115200)
    device.present = True
    run(port, clock, 0.1)
    assert port.connected and device.bauds == [9600, 115200]


@pytest.mark.parametrize('kwargs', [dict(device=''), dict(device='/dev/x', baud=0),
                                    dict(device='/dev/x', initial_backoff_s=0.0),
                                    dict(device='/dev/x', initial_backoff_s=1.0, max_backoff_s=0.5),
                                    dict(device='/dev/x', baud=True)])
def test_invalid_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        LinkManager(**kwargs)
    with pytest.raises(ValueError):
        SerialPort(**{'baud': 9600, **kwargs})
