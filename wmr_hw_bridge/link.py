"""Serial links that never block: a byte-stream port that reopens itself, and the motor board's link on it.

Everything here is safe to call from a ROS executor callback: no call waits for the device.
``SerialPort`` is protocol-agnostic: ``poll()`` returns the bytes that have arrived and ``write()``
queues bytes and writes what the OS accepts. When the device goes away (USB unplug, board reset, a
pseudo-terminal closing) the read or write raises ``serial.SerialException`` or a plain ``OSError``
(pyserial's ``in_waiting`` and raw writes raise the latter: docs/toolchain.md §7); both mean
"disconnected". The port then drops outgoing writes (counted) and reopens the device from ``poll()``
with exponential backoff, so it is back within ``max_backoff_s`` of the device reappearing. Use a
stable path such as ``/dev/serial/by-id/usb-...`` (a ttyACM number can change across a re-enumeration).
A protocol on top (``LinkManager`` for the board's COBS frames, ``wit_driver.WitImuDriver`` for the IMU)
notices a new connection by ``connects`` changing and resets its decoder.

Writes bypass pyserial on purpose: ``Serial.write`` with ``write_timeout=0`` spins until the kernel
buffer has room when it is full (it retries EAGAIN in a loop), which would block the executor. The
port writes with ``os.write`` on the non-blocking descriptor and keeps the unsent rest, bounded.
"""
from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple

import serial

from .framing import DELIMITER, SEQ_MODULO, DecoderCounters, FrameDecoder
from .messages import Message, MessageCounters, decode_message, encode_message

DEFAULT_BAUD = 921600
READ_CHUNK_BYTES = 4096
MAX_READ_BYTES_PER_POLL = 65536  # bounds one poll's work whatever the device sends
LINK_ERRORS = (serial.SerialException, OSError)


def open_serial_port(device: str, baud: int) -> serial.Serial:
    """Open device for non-blocking use: reads return at once, exclusive access (no second reader)."""
    return serial.Serial(device, baud, timeout=0, write_timeout=0, exclusive=True)


@dataclass(frozen=True)
class PortState:
    """A snapshot of a SerialPort for diagnostics: connection, why, and every counter."""

    device: str
    baud: int
    connected: bool
    reason: str                   # 'connected', or why not (last open/read/write error, 'closed')
    connects: int                 # successful opens
    disconnects: int              # connections lost to an I/O error
    open_failures: int
    rx_bytes: int
    tx_bytes: int                 # bytes the OS accepted
    tx_dropped: int               # writes dropped: disconnected, or the send queue full
    last_rx_s: float | None       # clock() when bytes last arrived


class SerialPort:
    """One serial device as a non-blocking byte stream: ``poll()`` to receive (and reconnect), ``write()``."""

    def __init__(self, device: str, baud: int, *, clock: Callable[[], float] = time.monotonic,
                 open_port: Callable[[str, int], serial.Serial] = open_serial_port,
                 initial_backoff_s: float = 0.05, max_backoff_s: float = 0.5,
                 tx_queue_limit_bytes: int = 2048) -> None:
        if not device:
            raise ValueError('device path is empty')
        _check_baud(baud)
        if not 0 < initial_backoff_s <= max_backoff_s:
            raise ValueError(f'need 0 < initial_backoff_s <= max_backoff_s, got {initial_backoff_s}, {max_backoff_s}')
        if tx_queue_limit_bytes <= 0:
            raise ValueError(f'tx_queue_limit_bytes must be > 0, got {tx_queue_limit_bytes}')
        self.device = device
        self._baud = baud
        self._clock = clock
        self._open_port = open_port
        self._initial_backoff_s = initial_backoff_s
        self._max_backoff_s = max_backoff_s
        self._tx_queue_limit = tx_queue_limit_bytes
        self._port: serial.Serial | None = None
        self._closed = False
        self._reason = 'not opened yet'
        self._next_attempt_s = -float('inf')
        self._backoff_s = initial_backoff_s
        self._tx_queue = bytearray()
        self._connects = self._disconnects = self._open_failures = 0
        self._rx_bytes = self._tx_bytes = self._tx_dropped = 0
        self._last_rx_s: float | None = None

    @property
    def connected(self) -> bool:
        return self._port is not None

    @property
    def connects(self) -> int:
        """Successful opens so far: a change tells a protocol decoder to start over."""
        return self._connects

    @property
    def baud(self) -> int:
        return self._baud

    def state(self) -> PortState:
        return PortState(self.device, self._baud, self.connected, self._reason, self._connects, self._disconnects,
                         self._open_failures, self._rx_bytes, self._tx_bytes, self._tx_dropped, self._last_rx_s)

    def poll(self) -> bytes:
        """Reopen the device if it is due, send queued bytes, return the bytes that have arrived.

        What arrived before a read error is returned; the error itself ends the connection.
        """
        if self._closed:
            return b''
        now = self._clock()
        if self._port is None:
            if now < self._next_attempt_s:
                return b''
            self._try_open(now)
            if self._port is None:
                return b''
        received = bytearray()
        try:
            self._flush()
            while len(received) < MAX_READ_BYTES_PER_POLL:
                data = self._port.read(READ_CHUNK_BYTES)
                if not data:
                    break
                received += data
        except LINK_ERRORS as error:
            self._lose_connection(f'read failed: {error}', now)
        if received:
            self._rx_bytes += len(received)
            self._last_rx_s = now
        return bytes(received)

    def write(self, data: bytes) -> bool:
        """Queue data and write what the OS takes; False if dropped (disconnected or the queue full).

        Never raises for I/O: a failed write ends the connection (data queued before it is lost).
        """
        if self._port is None or len(self._tx_queue) + len(data) > self._tx_queue_limit:
            self._tx_dropped += 1
            return False
        self._tx_queue += data
        try:
            self._flush()
        except LINK_ERRORS as error:
            self._lose_connection(f'write failed: {error}', self._clock())
        return True

    def set_baud(self, baud: int) -> None:
        """Change the line rate now (an open port is reconfigured at once) and for every later open."""
        _check_baud(baud)
        self._baud = baud
        if self._port is not None:
            try:
                self._port.baudrate = baud
            except LINK_ERRORS as error:
                self._lose_connection(f'setting {baud} baud failed: {error}', self._clock())

    def close(self) -> None:
        """Release the device for good: later polls do nothing and writes are dropped."""
        self._closed = True
        self._release_port()
        self._reason = 'closed'

    def _flush(self) -> None:
        while self._tx_queue:
            try:
                written = os.write(self._port.fileno(), self._tx_queue)
            except BlockingIOError:
                return  # kernel buffer full: the rest goes out on a later poll or write
            del self._tx_queue[:written]
            self._tx_bytes += written

    def _try_open(self, now: float) -> None:
        try:
            port = self._open_port(self.device, self._baud)
        except LINK_ERRORS as error:
            self._open_failures += 1
            self._reason = f'open failed: {error}'
            self._next_attempt_s = now + self._backoff_s
            self._backoff_s = min(2 * self._backoff_s, self._max_backoff_s)
            return
        self._port = port   # (pyserial's open has already flushed the stale input)
        self._connects += 1
        self._reason = 'connected'
        self._backoff_s = self._initial_backoff_s

    def _lose_connection(self, reason: str, now: float) -> None:
        self._release_port()
        self._disconnects += 1
        self._reason = reason
        self._next_attempt_s = now  # first retry on the next poll, then with backoff

    def _release_port(self) -> None:
        port, self._port = self._port, None
        self._tx_queue.clear()
        if port is not None:
            try:
                port.close()
            except LINK_ERRORS:
                pass  # the device is already gone; nothing left to release


def _check_baud(baud) -> None:
    if isinstance(baud, bool) or not isinstance(baud, int) or baud <= 0:
        raise ValueError(f'baud must be a positive integer, got {baud!r}')


@dataclass(frozen=True)
class LinkState:
    """A snapshot of the board link for diagnostics: connection, why, and every counter."""

    device: str
    connected: bool
    reason: str                   # 'connected', or why not (last open/read/write error, 'closed')
    connects: int                 # successful opens
    disconnects: int              # connections lost to an I/O error
    open_failures: int
    tx_frames: int                # frames queued for sending
    tx_bytes: int                 # bytes the OS accepted
    tx_dropped: int               # frames dropped: disconnected, or the send queue full
    last_rx_s: float | None       # clock() when bytes last arrived
    framing: DecoderCounters
    messages: MessageCounters


class Received(NamedTuple):
    """A decoded message from the board and the seq of the frame that carried it."""

    message: Message
    seq: int


class LinkManager:
    """The motor board's link: COBS frames and messages over a SerialPort (one frame per write)."""

    def __init__(self, device: str, baud: int = DEFAULT_BAUD, *, clock: Callable[[], float] = time.monotonic,
                 open_port: Callable[[str, int], serial.Serial] = open_serial_port,
                 initial_backoff_s: float = 0.05, max_backoff_s: float = 0.5,
                 tx_queue_limit_bytes: int = 2048) -> None:
        self.port = SerialPort(device, baud, clock=clock, open_port=open_port, initial_backoff_s=initial_backoff_s,
                               max_backoff_s=max_backoff_s, tx_queue_limit_bytes=tx_queue_limit_bytes)
        self._decoder = FrameDecoder()
        self._message_counters = MessageCounters()
        self._connection = 0          # the port's `connects` the decoder belongs to
        self._tx_seq = 0
        self._tx_frames = 0

    @property
    def device(self) -> str:
        return self.port.device

    @property
    def baud(self) -> int:
        return self.port.baud

    @property
    def connected(self) -> bool:
        return self.port.connected

    def state(self) -> LinkState:
        port = self.port.state()
        return LinkState(port.device, port.connected, port.reason, port.connects, port.disconnects,
                         port.open_failures, self._tx_frames, port.tx_bytes, port.tx_dropped, port.last_rx_s,
                         dataclasses.replace(self._decoder.counters), dataclasses.replace(self._message_counters))

    def poll(self) -> list[Received]:
        """Reopen the device if it is due, send queued bytes, return the messages that have arrived,
        each with its frame's seq (bridge_core tells a boot HELLO, seq 0, from an answer to PING)."""
        data = self.port.poll()
        if self.port.connects != self._connection:
            # a new connection: forget the old partial frame, end whatever partial frame the board holds
            self._connection = self.port.connects
            self._decoder.reset()
            self.port.write(bytes([DELIMITER]))
        messages = []
        for frame in self._decoder.feed(data):
            message = decode_message(frame, self._message_counters)
            if message is not None:
                messages.append(Received(message, frame.seq))
        return messages

    def send(self, message: Message) -> int | None:
        """Queue message and write what the OS takes; its sequence number, or None if dropped.

        Never raises for I/O; ValueError only for an invalid message (e.g. a NaN torque), a caller bug.
        """
        wire = encode_message(message, self._tx_seq)
        if not self.port.write(wire):
            return None
        seq = self._tx_seq
        self._tx_seq = (seq + 1) % SEQ_MODULO
        self._tx_frames += 1
        return seq

    def close(self) -> None:
        """Release the device for good: later polls do nothing and sends are dropped."""
        self.port.close()
