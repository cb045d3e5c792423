"""WitMotion HWT901B "WIT standard protocol": output frames, checksum, parser and scaling (docs/imu.md).

Pure (no rclpy, no I/O). Output frame, 11 bytes: ``0x55 TYPE d0 … d7 SUM`` (four little-endian int16
words, SUM the low byte of the sum of bytes 0-9); ``WitParser`` checks the sum, resynchronises on the
next 0x55 and counts all of it; ``decode_frame`` scales words to SI units, ``encode_reading`` is the
device side (for emulators and tests).
"""
from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import NamedTuple, Sequence, Union

HEADER = 0x55
FRAME_LEN = 11
PAYLOAD = struct.Struct('<4h')       # the four signed words of bytes 2-9
TIME_PAYLOAD = struct.Struct('<6BH')  # YY MM DD hh mm ss, then milliseconds
STANDARD_GRAVITY_M_S2 = 9.80665
FULL_SCALE = 32768
ACCELERATION_LSB_M_S2 = 16.0 * STANDARD_GRAVITY_M_S2 / FULL_SCALE   # ±16 g
ANGULAR_RATE_LSB_RAD_S = math.radians(2000.0) / FULL_SCALE           # ±2000 °/s
ANGLE_LSB_RAD = math.pi / FULL_SCALE                                 # ±180 °
QUATERNION_LSB = 1.0 / FULL_SCALE
TEMPERATURE_LSB_C = 0.01


class FrameType(enum.IntEnum):
    """Type byte of an output frame (SDK REG.h)."""

    TIME = 0x50
    ACCELERATION = 0x51        # + temperature
    ANGULAR_VELOCITY = 0x52
    ANGLE = 0x53               # + firmware version
    MAGNETIC_FIELD = 0x54
    PORT_STATUS = 0x55
    PRESSURE = 0x56
    LONGITUDE_LATITUDE = 0x57
    GPS = 0x58                 # GPS height, heading, ground speed
    QUATERNION = 0x59
    GPS_ACCURACY = 0x5A
    REGISTER_VALUES = 0x5F     # answer to a register read


KNOWN_TYPES = frozenset(FrameType)


class OutputContent(enum.IntFlag):
    """RSW register bits: which frames each output cycle carries; bit n is frame type 0x50 + n."""

    TIME = 0x001
    ACCELERATION = 0x002
    ANGULAR_VELOCITY = 0x004
    ANGLE = 0x008
    MAGNETIC_FIELD = 0x010
    PORT_STATUS = 0x020
    PRESSURE = 0x040
    LONGITUDE_LATITUDE = 0x080
    GPS = 0x100
    QUATERNION = 0x200
    GPS_ACCURACY = 0x400


def content_of(frame_type: int) -> OutputContent:
    """The RSW bit that enables frames of frame_type (0x50 ... 0x5A)."""
    if not FrameType.TIME <= frame_type <= FrameType.GPS_ACCURACY:
        raise ValueError(f'frame type 0x{frame_type:02X} is not an output frame')
    return OutputContent(1 << (frame_type - FrameType.TIME))


def content_from_names(names: Sequence[str]) -> OutputContent:
    """OutputContent of names such as ['acceleration', 'angular_velocity', 'angle']."""
    content = OutputContent(0)
    for name in names:
        try:
            content |= OutputContent[name.upper()]
        except KeyError:
            choices = ', '.join(flag.name.lower() for flag in OutputContent)
            raise ValueError(f'unknown output content {name!r}; choose from {choices}') from None
    return content


def content_names(content: OutputContent) -> list[str]:
    return [flag.name.lower() for flag in OutputContent if flag & content]


ALL_CONTENT = OutputContent(sum(OutputContent))


# --- frames ---------------------------------------------------------------------------------------

class Frame(NamedTuple):
    """One checksum-valid frame of a known type."""

    type: int              # a FrameType value
    payload: bytes         # bytes 2-9
    dropped_before: int    # bytes discarded between the previous frame and this one (0: contiguous)


@dataclass
class ParserCounters:
    """What a WitParser has seen; counters only grow (reset() keeps them)."""

    bytes: int = 0             # bytes fed
    frames: int = 0            # valid frames of known types returned
    checksum_errors: int = 0   # header found, sum wrong (the 0x55 is dropped and the search goes on)
    unknown_types: int = 0     # sum right, type byte unknown: the 11 bytes are skipped
    resyncs: int = 0           # times alignment was lost (a run of discarded bytes)
    dropped_bytes: int = 0     # bytes discarded while looking for the next header


def checksum(data: bytes) -> int:
    """The frame's SUM byte: the low byte of the sum of data (bytes 0-9)."""
    return sum(data) & 0xFF


class WitParser:
    """Streaming decoder of output frames: feed any chunks, get the whole frames they complete."""

    def __init__(self) -> None:
        self.counters = ParserCounters()
        self._buffer = bytearray()
        self._dropped_since_frame = 0

    def reset(self) -> None:
        """Forget the partial frame (after a reconnect or a baud change); keep the counters."""
        self._buffer.clear()
        self._dropped_since_frame = 0

    def feed(self, data: bytes) -> list[Frame]:
        counters, buffer = self.counters, self._buffer
        counters.bytes += len(data)
        buffer += data
        frames: list[Frame] = []
        position, end = 0, len(buffer)
        while True:
            start = buffer.find(HEADER, position)
            if start < 0:
                start = end
            if start > position:
                self._drop(start - position)
                position = start
            if end - position < FRAME_LEN:
                break
            if checksum(buffer[position:position + FRAME_LEN - 1]) != buffer[position + FRAME_LEN - 1]:
                counters.checksum_errors += 1
                self._drop(1)
                position += 1
                continue
            frame_type = buffer[position + 1]
            if frame_type in KNOWN_TYPES:
                frames.append(Frame(frame_type, bytes(buffer[position + 2:position + 10]), self._dropped_since_frame))
                counters.frames += 1
                self._dropped_since_frame = 0
            else:
                counters.unknown_types += 1
            position += FRAME_LEN
        del buffer[:position]
        return frames

    def _drop(self, count: int) -> None:
        if self._dropped_since_frame == 0:
            self.counters.resyncs += 1
        self._dropped_since_frame += count
        self.counters.dropped_bytes += count


def encode_frame(frame_type: int, payload: bytes) -> bytes:
    """The 11 bytes of a frame with an 8-byte payload (the device side)."""
    if len(payload) != 8:
        raise ValueError(f'a frame payload has 8 bytes, got {len(payload)}')
    head = bytes([HEADER, frame_type]) + payload
    return head + bytes([checksum(head)])


# --- readings -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ChipTime:
    year: int          # 2000 + YY
    month: int
    day: int
    hour: int
    minute: int
    second: int
    millisecond: int


@dataclass(frozen=True)
class Acceleration:
    """Specific force in the sensor's axes (+1 g on z lying flat) and the chip temperature."""

    x_m_s2: float
    y_m_s2: float
    z_m_s2: float
    temperature_c: float


@dataclass(frozen=True)
class AngularVelocity:
    """Angular rate in the sensor's axes; the frame's 4th word (model-dependent) is not used."""

    x_rad_s: float
    y_rad_s: float
    z_rad_s: float


@dataclass(frozen=True)
class Angle:
    """Roll (about x), pitch (about y), yaw (about z), composed yaw·pitch·roll; and the firmware version."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    version: int       # the 4th word, unsigned: not a temperature


@dataclass(frozen=True)
class MagneticField:
    """Raw counts (datasheet: mG; unverified, so left unscaled)."""

    x: int
    y: int
    z: int


@dataclass(frozen=True)
class Quaternion:
    """The words Q0..Q3 / 32768 as sent; which one is the scalar is DriverSettings.quaternion_scalar_first."""

    q0: float
    q1: float
    q2: float
    q3: float


Reading = Union[ChipTime, Acceleration, AngularVelocity, Angle, MagneticField, Quaternion]


def decode_frame(frame: Frame) -> Reading | None:
    """The physical reading of a frame; None for the types this driver does not use (GPS, port, ...)."""
    kind = frame.type
    if kind == FrameType.TIME:
        return ChipTime(*_time_fields(frame.payload))
    w0, w1, w2, w3 = PAYLOAD.unpack(frame.payload)
    if kind == FrameType.ACCELERATION:
        a = ACCELERATION_LSB_M_S2
        return Acceleration(w0 * a, w1 * a, w2 * a, w3 * TEMPERATURE_LSB_C)
    if kind == FrameType.ANGULAR_VELOCITY:
        g = ANGULAR_RATE_LSB_RAD_S
        return AngularVelocity(w0 * g, w1 * g, w2 * g)
    if kind == FrameType.ANGLE:
        return Angle(w0 * ANGLE_LSB_RAD, w1 * ANGLE_LSB_RAD, w2 * ANGLE_LSB_RAD, w3 & 0xFFFF)
    if kind == FrameType.MAGNETIC_FIELD:
        return MagneticField(w0, w1, w2)
    if kind == FrameType.QUATERNION:
        return Quaternion(w0 * QUATERNION_LSB, w1 * QUATERNION_LSB, w2 * QUATERNION_LSB, w3 * QUATERNION_LSB)
    return None


def _time_fields(payload: bytes) -> tuple[int, ...]:
    yy, month, day, hour, minute, second, millisecond = TIME_PAYLOAD.unpack(payload)
    return 2000 + yy, month, day, hour, minute, second, millisecond


def encode_reading(reading: Reading) -> bytes:
    """The frame a device sends for reading (values rounded to the nearest count); the inverse of decode_frame.

    ValueError when a value does not fit its word (e.g. more than 16 g).
    """
    if isinstance(reading, ChipTime):
        r = reading
        if not 2000 <= r.year <= 2255:
            raise ValueError(f'chip time year must be 2000 ... 2255, got {r.year}')
        payload = TIME_PAYLOAD.pack(r.year - 2000, r.month, r.day, r.hour, r.minute, r.second, r.millisecond)
        return encode_frame(FrameType.TIME, payload)
    if isinstance(reading, Acceleration):
        a = ACCELERATION_LSB_M_S2
        return _words_frame(FrameType.ACCELERATION, (reading.x_m_s2 / a, reading.y_m_s2 / a, reading.z_m_s2 / a,
                                                     reading.temperature_c / TEMPERATURE_LSB_C))
    if isinstance(reading, AngularVelocity):
        g = ANGULAR_RATE_LSB_RAD_S
        return _words_frame(FrameType.ANGULAR_VELOCITY,
                            (reading.x_rad_s / g, reading.y_rad_s / g, reading.z_rad_s / g, 0))
    if isinstance(reading, Angle):
        if not 0 <= reading.version <= 0xFFFF:
            raise ValueError(f'version must be 0 ... 65535, got {reading.version}')
        version = reading.version - 0x10000 if reading.version >= 0x8000 else reading.version
        return _words_frame(FrameType.ANGLE, (reading.roll_rad / ANGLE_LSB_RAD, reading.pitch_rad / ANGLE_LSB_RAD,
                                              reading.yaw_rad / ANGLE_LSB_RAD, version))
    if isinstance(reading, MagneticField):
        return _words_frame(FrameType.MAGNETIC_FIELD, (reading.x, reading.y, reading.z, 0))
    if isinstance(reading, Quaternion):
        q = QUATERNION_LSB
        return _words_frame(FrameType.QUATERNION, (reading.q0 / q, reading.q1 / q, reading.q2 / q, reading.q3 / q))
    raise TypeError(f'not a WIT reading: {reading!r}')


def _words_frame(frame_type: FrameType, values: Sequence[float]) -> bytes:
    words = [round(value) for value in values]
    for value, word in zip(values, words):
        if not -FULL_SCALE <= word < FULL_SCALE:
            raise ValueError(f'{frame_type.name.lower()}: {value / FULL_SCALE:+.4f} of full scale '
                             'does not fit a word')
    return encode_frame(frame_type, PAYLOAD.pack(*words))
