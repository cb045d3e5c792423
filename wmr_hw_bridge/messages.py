"""Message layer of the motor-board link: one dataclass per message, packed little-endian with struct.

docs/protocol.md §3-§4 is the reference (byte tables, units, golden vectors). Type ids with the high
bit clear travel host -> board, with it set board -> host. Units are SI at the wheel, and every
wheel quantity is signed so that positive moves the robot forward (REP-103, interfaces.md).

Commands are validated when packed (``pack()`` raises ValueError with the reason, e.g. for a NaN
torque); received payloads are unpacked as they are (a receiver decides what to do with an odd
value), and ``decode_message`` returns None for anything it cannot decode, counting why.
The dataclasses use slots and are not frozen: a frozen dataclass's __init__ costs about ten times
as much (3.5 µs against 0.3 µs for TELEMETRY here), paid on every received frame at up to 1 kHz.
"""
from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import ClassVar, Union

from .framing import PROTOCOL_VERSION, Frame, encode_frame


class ControlMode(enum.IntEnum):
    """What the board's wheel targets are: wheel torque (needs current control) or PWM duty."""

    TORQUE = 0
    DUTY = 1


class StatusFlag(enum.IntFlag):
    """Board state bits of TELEMETRY and STATUS (u16)."""

    ESTOP_BUTTON = 1 << 0      # the physical e-stop button is pressed now
    ESTOP_LATCHED = 1 << 1     # an e-stop (button or host ESTOP) is latched until ESTOP_RESET
    ARMED = 1 << 2             # outputs follow the targets; otherwise the bridges are off
    WATCHDOG_TRIPPED = 1 << 3  # the watchdog fired since the last arming heartbeat
    DUTY_MODE = 1 << 4         # control mode is DUTY (clear: TORQUE)


class FaultFlag(enum.IntFlag):
    """Fault bits of TELEMETRY and STATUS (u16); any fault disarms the board."""

    OVERCURRENT_LEFT = 1 << 0
    OVERCURRENT_RIGHT = 1 << 1
    DRIVER_LEFT = 1 << 2       # BTS7960 IS pin reports over-temperature / short
    DRIVER_RIGHT = 1 << 3
    UNDERVOLTAGE = 1 << 4
    OVERVOLTAGE = 1 << 5
    ENCODER_LEFT = 1 << 6      # impossible quadrature transition
    ENCODER_RIGHT = 1 << 7
    RX_OVERFLOW = 1 << 8       # the board's receive buffer overflowed (bytes were lost)


class AckResult(enum.IntEnum):
    """Result code of ACK: OK, or why the acknowledged frame was refused (a NACK)."""

    OK = 0
    UNKNOWN_TYPE = 1
    BAD_LENGTH = 2
    BAD_VALUE = 3
    VERSION_MISMATCH = 4
    REFUSED_WHILE_ARMED = 5
    ESTOP_BUTTON_PRESSED = 6
    WRONG_MODE = 7
    UNSUPPORTED_MODE = 8
    FAULT_ACTIVE = 9


class Capability(enum.IntFlag):
    """What the board can do (HELLO)."""

    TORQUE_MODE = 1 << 0  # a current loop per wheel: ControlMode.TORQUE is accepted
    DUTY_MODE = 1 << 1


WATCHDOG_MS_RANGE = (10, 1000)
TELEMETRY_HZ_RANGE = (1, 1000)


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return value


def _pack(layout: struct.Struct, *values) -> bytes:
    try:
        return layout.pack(*values)
    except (struct.error, OverflowError) as error:  # e.g. a finite float beyond float32 range
        raise ValueError(f'cannot pack {values!r}: {error}') from None


def _unpack(layout: struct.Struct, payload: bytes, name: str) -> tuple:
    if len(payload) != layout.size:
        raise ValueError(f'{name} payload must be {layout.size} bytes, got {len(payload)}')
    return layout.unpack(payload)


class _EmptyMessage:
    """A message whose type id is its whole meaning (no payload)."""

    __slots__ = ()
    TYPE_ID: ClassVar[int]

    def pack(self) -> bytes:
        return b''

    @classmethod
    def unpack(cls, payload: bytes):
        if payload:
            raise ValueError(f'{cls.__name__} has no payload, got {len(payload)} bytes')
        return cls()


# --- host -> board -------------------------------------------------------------------------------

@dataclass(slots=True)
class Heartbeat:
    """Feeds the board's watchdog; arm=True arms it (unless e-stopped or faulted), False disarms."""

    TYPE_ID: ClassVar[int] = 0x01
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<B')
    arm: bool

    def pack(self) -> bytes:
        if self.arm not in (True, False):
            raise ValueError(f'HEARTBEAT arm must be a bool, got {self.arm!r}')
        return self.LAYOUT.pack(1 if self.arm else 0)

    @classmethod
    def unpack(cls, payload: bytes) -> Heartbeat:
        (arm,) = _unpack(cls.LAYOUT, payload, 'HEARTBEAT')
        if arm > 1:
            raise ValueError(f'HEARTBEAT arm must be 0 or 1, got {arm}')
        return cls(arm=bool(arm))


@dataclass(slots=True)
class WheelTorqueCommand:
    """Wheel torque targets in N·m at the wheel (ControlMode.TORQUE); float32 on the wire."""

    TYPE_ID: ClassVar[int] = 0x02
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<ff')
    left_nm: float
    right_nm: float

    def pack(self) -> bytes:
        return _pack(self.LAYOUT, _finite('left_nm', self.left_nm), _finite('right_nm', self.right_nm))

    @classmethod
    def unpack(cls, payload: bytes) -> WheelTorqueCommand:
        return cls(*_unpack(cls.LAYOUT, payload, 'WHEEL_TORQUE'))


@dataclass(slots=True)
class WheelDutyCommand:
    """PWM duty targets in [-1, 1] (fraction of bus voltage; ControlMode.DUTY); float32 on the wire."""

    TYPE_ID: ClassVar[int] = 0x03
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<ff')
    left: float
    right: float

    def pack(self) -> bytes:
        for name in ('left', 'right'):
            if not -1.0 <= _finite(name, getattr(self, name)) <= 1.0:
                raise ValueError(f'duty {name} must lie in [-1, 1], got {getattr(self, name)!r}')
        return self.LAYOUT.pack(self.left, self.right)

    @classmethod
    def unpack(cls, payload: bytes) -> WheelDutyCommand:
        return cls(*_unpack(cls.LAYOUT, payload, 'WHEEL_DUTY'))


@dataclass(slots=True)
class EStop(_EmptyMessage):
    """Latch the e-stop: outputs off and disarmed until ESTOP_RESET."""

    TYPE_ID: ClassVar[int] = 0x04


@dataclass(slots=True)
class EStopReset(_EmptyMessage):
    """Clear the e-stop latch, the watchdog flag and latched faults whose cause is gone."""

    TYPE_ID: ClassVar[int] = 0x05


@dataclass(slots=True)
class Configure:
    """Control mode, watchdog period (ms) and telemetry rate (Hz); refused while armed."""

    TYPE_ID: ClassVar[int] = 0x06
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<BHH')
    control_mode: ControlMode
    watchdog_ms: int
    telemetry_hz: int

    def pack(self) -> bytes:
        mode = ControlMode(self.control_mode)
        for name, (low, high) in (('watchdog_ms', WATCHDOG_MS_RANGE), ('telemetry_hz', TELEMETRY_HZ_RANGE)):
            value = getattr(self, name)
            if not isinstance(value, int) or not low <= value <= high:
                raise ValueError(f'{name} must be an integer in [{low}, {high}], got {value!r}')
        return self.LAYOUT.pack(mode, self.watchdog_ms, self.telemetry_hz)

    @classmethod
    def unpack(cls, payload: bytes) -> Configure:
        mode, watchdog_ms, telemetry_hz = _unpack(cls.LAYOUT, payload, 'CONFIGURE')
        return cls(ControlMode(mode), watchdog_ms, telemetry_hz)


@dataclass(slots=True)
class Ping(_EmptyMessage):
    """Ask the board to identify itself; it answers with HELLO."""

    TYPE_ID: ClassVar[int] = 0x07


# --- board -> host -------------------------------------------------------------------------------

@dataclass(slots=True)
class Hello:
    """Board identity, sent once at boot and in answer to PING. Its layout never changes between
    protocol versions, so a host can always tell which version the board speaks."""

    TYPE_ID: ClassVar[int] = 0x80
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<BBBBIB')
    protocol_version: int
    firmware_version: tuple[int, int, int]
    board_id: int
    capabilities: Capability

    def pack(self) -> bytes:
        major, minor, patch = self.firmware_version
        return _pack(self.LAYOUT, self.protocol_version, major, minor, patch, self.board_id,
                     Capability(self.capabilities))

    @classmethod
    def unpack(cls, payload: bytes) -> Hello:
        version, major, minor, patch, board_id, capabilities = _unpack(cls.LAYOUT, payload, 'HELLO')
        return cls(version, (major, minor, patch), board_id, Capability(capabilities))


@dataclass(slots=True)
class Telemetry:
    """The board's periodic measurement; counts are cumulative and wrap at the int32 limits."""

    TYPE_ID: ClassVar[int] = 0x81
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<IiifffffHH')
    timestamp_us: int          # board clock, µs, wraps every 2^32 µs ≈ 71.6 min
    left_count: int            # encoder ticks, cumulative, int32
    right_count: int
    left_rate_rad_s: float     # wheel rate measured on the board
    right_rate_rad_s: float
    left_current_a: float      # motor current, signed like the torque it makes
    right_current_a: float
    bus_voltage_v: float
    flags: StatusFlag
    faults: FaultFlag

    def pack(self) -> bytes:
        return _pack(self.LAYOUT, self.timestamp_us, self.left_count, self.right_count,
                     self.left_rate_rad_s, self.right_rate_rad_s, self.left_current_a,
                     self.right_current_a, self.bus_voltage_v, StatusFlag(self.flags), FaultFlag(self.faults))

    @classmethod
    def unpack(cls, payload: bytes) -> Telemetry:
        *values, flags, faults = _unpack(cls.LAYOUT, payload, 'TELEMETRY')
        return cls(*values, StatusFlag(flags), FaultFlag(faults))


@dataclass(slots=True)
class Status:
    """Board configuration, state and receive counters; sent at 1 Hz and on every change."""

    TYPE_ID: ClassVar[int] = 0x82
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<IBHHHHIIIIIII')
    timestamp_us: int
    control_mode: ControlMode
    watchdog_ms: int
    telemetry_hz: int
    flags: StatusFlag
    faults: FaultFlag
    rx_frames: int
    rx_crc_errors: int
    rx_framing_errors: int
    rx_sequence_gaps: int
    rx_unknown_types: int
    rx_rejected: int           # decoded frames refused (NACKed or ignored while disarmed)
    watchdog_trips: int

    def pack(self) -> bytes:
        return _pack(self.LAYOUT, self.timestamp_us, ControlMode(self.control_mode), self.watchdog_ms,
                     self.telemetry_hz, StatusFlag(self.flags), FaultFlag(self.faults), self.rx_frames,
                     self.rx_crc_errors, self.rx_framing_errors, self.rx_sequence_gaps,
                     self.rx_unknown_types, self.rx_rejected, self.watchdog_trips)

    @classmethod
    def unpack(cls, payload: bytes) -> Status:
        timestamp_us, mode, watchdog_ms, telemetry_hz, flags, faults, *counters = _unpack(
            cls.LAYOUT, payload, 'STATUS')
        return cls(timestamp_us, ControlMode(mode), watchdog_ms, telemetry_hz, StatusFlag(flags),
                   FaultFlag(faults), *counters)


@dataclass(slots=True)
class Ack:
    """Answer to a host frame: its seq and type, and OK or the reason it was refused (a NACK)."""

    TYPE_ID: ClassVar[int] = 0x83
    LAYOUT: ClassVar[struct.Struct] = struct.Struct('<HBB')
    acked_seq: int
    acked_type: int
    result: AckResult

    @property
    def accepted(self) -> bool:
        return self.result == AckResult.OK

    def pack(self) -> bytes:
        return _pack(self.LAYOUT, self.acked_seq, self.acked_type, AckResult(self.result))

    @classmethod
    def unpack(cls, payload: bytes) -> Ack:
        seq, msg_type, result = _unpack(cls.LAYOUT, payload, 'ACK')
        return cls(seq, msg_type, AckResult(result))


Message = Union[Heartbeat, WheelTorqueCommand, WheelDutyCommand, EStop, EStopReset, Configure, Ping,
                Hello, Telemetry, Status, Ack]

MESSAGE_TYPES: dict[int, type] = {cls.TYPE_ID: cls for cls in (
    Heartbeat, WheelTorqueCommand, WheelDutyCommand, EStop, EStopReset, Configure, Ping,
    Hello, Telemetry, Status, Ack)}

BOARD_TO_HOST = 0x80  # type-id bit: set for messages the board sends


@dataclass
class MessageCounters:
    """Why CRC-valid frames did not become messages."""

    unknown_types: int = 0      # type id not in MESSAGE_TYPES: skipped
    version_mismatches: int = 0  # frame of another protocol version (HELLO excepted)
    malformed: int = 0          # known type, but wrong payload length or an undefined enum value


def encode_message(message: Message, seq: int) -> bytes:
    """The wire bytes of a message as frame number seq (validates the message: ValueError)."""
    return encode_frame(message.TYPE_ID, seq, message.pack())


def decode_message(frame: Frame, counters: MessageCounters | None = None) -> Message | None:
    """The message a frame carries, or None (counted in counters) if it cannot be decoded."""
    counters = counters if counters is not None else MessageCounters()
    cls = MESSAGE_TYPES.get(frame.msg_type)
    if cls is None:
        counters.unknown_types += 1
        return None
    if frame.version != PROTOCOL_VERSION and cls is not Hello:
        counters.version_mismatches += 1
        return None
    try:
        return cls.unpack(frame.payload)
    except ValueError:
        counters.malformed += 1
        return None
