"""WitMotion HWT901B over the "WIT standard protocol": frames, scaling, commands, mounting, the driver core.

Pure (no rclpy, no I/O of its own); docs/imu.md describes the device, prior-art.md §2 the sources.

* Output frame, 11 bytes: ``0x55 TYPE d0 … d7 SUM`` where d0…d7 are four little-endian int16 words
  and SUM is the low byte of the sum of bytes 0-9. ``WitParser`` checks the sum and resynchronises
  on the next 0x55 after a bad frame or stray bytes (as the official SDK does), and counts all of it.
* Scaling (``decode_frame``): acceleration word/32768 × 16 g in m/s² plus temperature word/100 °C
  (0x51); angular rate word/32768 × 2000 °/s in rad/s (0x52); angles word/32768 × 180 ° in rad plus
  the firmware **version** word, not a temperature (0x53); magnetic field in raw counts (0x54); the
  quaternion's words /32768 (0x59); the chip time's bytes YY MM DD hh mm ss and ms (0x50).
  ``encode_reading`` is the device side (the inverse, for emulators and tests).
* Commands, 5 bytes ``FF AA reg lo hi``, no checksum: ``unlock`` (KEY 0x69 = 0xB588, valid 10 s),
  ``set_output_content`` (RSW 0x02), ``set_output_rate`` (RRATE 0x03), ``set_baud`` (BAUD 0x04),
  ``save`` (SAVE 0x00 = 0).
* ``Mounting`` turns the sensor's axes into `imu_link` (REP-103) and its orientation into one of
  `imu_link` in ENU; ``CycleAssembler`` groups one output cycle's frames into one IMU sample;
  ``WitImuDriver`` runs a non-blocking byte port (link.SerialPort): baud scan, lock, reconnect,
  the unlock/write/save configuration sequence spread over time, health.
"""
from __future__ import annotations

import enum
import math
import struct
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Mapping, NamedTuple, Protocol, Sequence, Union

from .bridge_core import Level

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


# --- configuration commands -----------------------------------------------------------------------

class Register(enum.IntEnum):
    SAVE = 0x00
    RSW = 0x02       # output content
    RRATE = 0x03     # output rate
    BAUD = 0x04
    KEY = 0x69


UNLOCK_KEY = 0xB588
UNLOCK_VALID_S = 10.0   # the device locks its registers again this long after an unlock
OUTPUT_RATE_CODES = {0.2: 0x01, 0.5: 0x02, 1.0: 0x03, 2.0: 0x04, 5.0: 0x05, 10.0: 0x06, 20.0: 0x07,
                     50.0: 0x08, 100.0: 0x09, 125.0: 0x0A, 200.0: 0x0B}
BAUD_CODES = {4800: 1, 9600: 2, 19200: 3, 38400: 4, 57600: 5, 115200: 6, 230400: 7, 460800: 8, 921600: 9}
BITS_PER_BYTE = 10      # 8N1 on the UART


def write_register(register: int, value: int) -> bytes:
    """``FF AA reg lo hi``."""
    if not 0 <= register <= 0xFF or not 0 <= value <= 0xFFFF:
        raise ValueError(f'register 0x{register:X} = {value}: need register 0 ... 0xFF and value 0 ... 0xFFFF')
    return bytes([0xFF, 0xAA, register, value & 0xFF, value >> 8])


def unlock() -> bytes:
    return write_register(Register.KEY, UNLOCK_KEY)


def save() -> bytes:
    return write_register(Register.SAVE, 0)


def set_output_rate(rate_hz: float) -> bytes:
    return write_register(Register.RRATE, output_rate_code(rate_hz))


def set_output_content(content: OutputContent) -> bytes:
    if not content or int(content) & ~int(ALL_CONTENT):
        raise ValueError(f'output content must be a non-empty set of OutputContent bits, got 0x{int(content):X}')
    return write_register(Register.RSW, int(content))


def set_baud(baud: int) -> bytes:
    return write_register(Register.BAUD, baud_code(baud))


def output_rate_code(rate_hz: float) -> int:
    for rate, code in OUTPUT_RATE_CODES.items():
        if math.isclose(rate_hz, rate, rel_tol=1e-9):
            return code
    raise ValueError(f'output rate {rate_hz!r} Hz is not one the device has: {sorted(OUTPUT_RATE_CODES)}')


def baud_code(baud: int) -> int:
    if isinstance(baud, bool) or baud not in BAUD_CODES:
        raise ValueError(f'baud {baud!r} is not one the device has: {sorted(BAUD_CODES)}')
    return BAUD_CODES[baud]


@dataclass(frozen=True)
class DeviceConfiguration:
    """What the driver writes to the device: output content and rate, and the line rate.

    Refused (ValueError) when the output does not fit the line: each cycle carries one 11-byte frame
    per content bit, 10 bits per byte.
    """

    output_rate_hz: float
    content: OutputContent
    baud: int

    def __post_init__(self) -> None:
        output_rate_code(self.output_rate_hz)
        set_output_content(self.content)
        baud_code(self.baud)
        needed = self.bits_per_second
        if needed > self.baud:
            raise ValueError(f'{len(content_names(self.content))} frames at {self.output_rate_hz} Hz need '
                             f'{needed:.0f} bit/s, more than {self.baud} baud carries')

    @property
    def bits_per_second(self) -> float:
        return self.output_rate_hz * len(content_names(self.content)) * FRAME_LEN * BITS_PER_BYTE

    def steps(self, device_baud: int) -> list[bytes | int]:
        """The sequence for a device answering at device_baud: commands (bytes) to write in order, and
        where the host must follow a baud change, the new baud (int).

        unlock, content, rate, then save; with a baud change the BAUD write comes before the save, the
        host follows, and unlock + save go out at the new baud so that everything is saved there.
        """
        head = [unlock(), set_output_content(self.content), set_output_rate(self.output_rate_hz)]
        if device_baud == self.baud:
            return head + [save()]
        return head + [set_baud(self.baud), self.baud, unlock(), save()]


# --- mounting and orientation ---------------------------------------------------------------------

Vector = tuple[float, float, float]
QuaternionXYZW = tuple[float, float, float, float]
_AXES = {'x': 0, 'y': 1, 'z': 2}


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> QuaternionXYZW:
    """(x, y, z, w) of R = Rz(yaw)·Ry(pitch)·Rx(roll) (the device's angle convention)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def quaternion_multiply(a: QuaternionXYZW, b: QuaternionXYZW) -> QuaternionXYZW:
    """Hamilton product a ⊗ b of (x, y, z, w) quaternions (b applied first)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def rotation_angle_between(a: QuaternionXYZW, b: QuaternionXYZW) -> float:
    """Angle [rad] of the rotation taking unit quaternion a to b (0 ... π)."""
    dot = abs(sum(p * q for p, q in zip(a, b)))
    return 2 * math.acos(min(1.0, dot))


def _normalised(q: Sequence[float]) -> QuaternionXYZW:
    norm = math.sqrt(sum(c * c for c in q))
    if not norm > 0:
        raise ValueError('zero quaternion')
    return tuple(c / norm for c in q)


def _quaternion_from_matrix(m: Sequence[Sequence[float]]) -> QuaternionXYZW:
    """(x, y, z, w) of a rotation matrix (rows), by the largest of the four diagonal combinations."""
    trace = m[0][0] + m[1][1] + m[2][2]
    if trace > 0:
        s = 2 * math.sqrt(1 + trace)
        return ((m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, s / 4)
    i = max(range(3), key=lambda k: m[k][k])
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2 * math.sqrt(1 + m[i][i] - m[j][j] - m[k][k])
    q = [0.0, 0.0, 0.0, (m[k][j] - m[j][k]) / s]
    q[i], q[j], q[k] = s / 4, (m[j][i] + m[i][j]) / s, (m[k][i] + m[i][k]) / s
    return tuple(q)


class Mounting:
    """How the sensor sits in `imu_link` (x forward, y left, z up: REP-103) and where its yaw zero is.

    ``axes[i]`` names the sensor axis along `imu_link` axis i, with a sign: the default
    ('+x', '+y', '+z') is the sensor flat, its X arrow forward; ('+x', '-y', '-z') is it upside down;
    ('-y', '+x', '+z') is its X arrow pointing left. Only proper rotations are accepted. The device's
    orientation is its own frame in its own world frame (z up, yaw zero at its reference heading);
    ``yaw_offset_rad`` is that reference heading measured in ENU (counter-clockwise from east), so the
    published orientation is `imu_link` in ENU: q = Rz(yaw_offset) ⊗ q_device ⊗ q(sensor ← imu_link).
    """

    def __init__(self, axes: Sequence[str] = ('+x', '+y', '+z'), yaw_offset_rad: float = 0.0) -> None:
        axes = list(axes)
        rows = []
        for name in axes:
            if not isinstance(name, str) or not 1 <= len(name) <= 2 or name[-1] not in _AXES or \
                    (len(name) == 2 and name[0] not in '+-'):
                raise ValueError(f'mounting axes must be three of +x -x +y -y +z -z, got {axes!r}')
            rows.append((_AXES[name[-1]], -1.0 if name[0] == '-' else 1.0))
        if len(rows) != 3 or sorted(index for index, _ in rows) != [0, 1, 2]:
            raise ValueError(f'mounting axes must name x, y and z once each, got {axes!r}')
        matrix = [[sign if column == index else 0.0 for column in range(3)] for index, sign in rows]
        if _determinant(matrix) < 0:
            raise ValueError(f'mounting axes {axes!r} are a mirror image, not a rotation: flip one sign')
        if not math.isfinite(yaw_offset_rad):
            raise ValueError(f'yaw_offset_rad must be finite, got {yaw_offset_rad!r}')
        self.axes = tuple(axes)
        self.yaw_offset_rad = float(yaw_offset_rad)
        self._rows = tuple(rows)
        sensor_from_imu = [[matrix[column][row] for column in range(3)] for row in range(3)]   # the transpose
        self._sensor_from_imu = _quaternion_from_matrix(sensor_from_imu)
        self._yaw_offset = (0.0, 0.0, math.sin(yaw_offset_rad / 2), math.cos(yaw_offset_rad / 2))

    def vector(self, x: float, y: float, z: float) -> Vector:
        """A sensor-axes vector in `imu_link` (exact: a signed permutation)."""
        sensor = (x, y, z)
        return tuple(sign * sensor[index] for index, sign in self._rows)

    def orientation(self, device: QuaternionXYZW) -> QuaternionXYZW:
        """`imu_link` in ENU from the device's orientation (sensor in the device's world), normalised."""
        return _normalised(quaternion_multiply(quaternion_multiply(self._yaw_offset, _normalised(device)),
                                               self._sensor_from_imu))


def _determinant(m: Sequence[Sequence[float]]) -> float:
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))


# --- one sample per output cycle ------------------------------------------------------------------

class CycleAssembler:
    """Groups the frames of one output cycle and hands them over once the required types are in.

    The device sends a cycle's frames in increasing type order (time, acceleration, rate, angle, ...,
    quaternion), so a type not above the previous one starts the next cycle, and so does a gap (bytes
    dropped before a frame): frames of different cycles are never combined.
    """

    def __init__(self, required: frozenset[int]) -> None:
        if not required:
            raise ValueError('a cycle needs at least one required frame type')
        self.required = frozenset(required)
        self.incomplete_cycles = 0                 # cycles that ended without every required frame
        self.whole_cycles = 0                      # cycles seen from start to end without a gap
        self.observed_content: OutputContent | None = None   # frame types of the last whole cycle
        self.reset()

    def reset(self) -> None:
        """Forget the cycle in progress (the next frame starts one, not counted: its start is unknown)."""
        self._readings: dict[int, Reading | None] = {}
        self._last_type: int | None = None
        self._clean = False
        self._emitted = False

    @property
    def current(self) -> Mapping[int, Reading | None]:
        return self._readings

    def add(self, frame: Frame, reading: Reading | None) -> dict[int, Reading | None] | None:
        """Add a frame; the cycle's readings by type when this frame completes the required set."""
        contiguous = frame.dropped_before == 0
        if self._last_type is not None and (not contiguous or frame.type <= self._last_type):
            self._end_cycle(whole=contiguous)
        self._readings[frame.type] = reading
        self._last_type = frame.type
        if not self._emitted and self.required <= self._readings.keys():
            self._emitted = True
            return dict(self._readings)
        return None

    def _end_cycle(self, whole: bool) -> None:
        if self._clean and not self._emitted and self.required & self._readings.keys():
            self.incomplete_cycles += 1
        if self._clean and whole:
            self.whole_cycles += 1
            self.observed_content = OutputContent(sum(content_of(t) for t in self._readings
                                                      if t <= FrameType.GPS_ACCURACY))
        self._readings = {}
        self._emitted = False
        self._clean = whole


# --- the driver core ------------------------------------------------------------------------------

class BytePort(Protocol):
    """What the driver needs of link.SerialPort."""

    @property
    def connected(self) -> bool: ...
    @property
    def connects(self) -> int: ...
    @property
    def baud(self) -> int: ...
    def poll(self) -> bytes: ...
    def write(self, data: bytes) -> bool: ...
    def set_baud(self, baud: int) -> None: ...


class LinkPhase(enum.Enum):
    DISCONNECTED = 'disconnected'
    SEARCHING = 'searching'      # connected, waiting for LOCK_FRAMES contiguous valid frames at the present baud
    STREAMING = 'streaming'


class ConfigurationPhase(enum.Enum):
    OFF = 'off'                  # not asked for
    PENDING = 'pending'          # waiting for the device to stream
    SENDING = 'sending'
    SENT = 'sent'                # waiting to see the configured content arrive
    CONFIRMED = 'confirmed'
    UNCONFIRMED = 'unconfirmed'  # sent, but the device's output stayed different


class OrientationSource(enum.Enum):
    ANGLE = FrameType.ANGLE
    QUATERNION = FrameType.QUATERNION


LOCK_FRAMES = 3           # contiguous valid frames that confirm a baud (random bytes essentially never give 3)
COMMAND_GAP_S = 0.1       # between configuration commands (the official Python SDK waits 100 ms after unlock)
CONFIRM_TIMEOUT_S = 3.0   # after the last command, time for the configured content to appear


@dataclass(frozen=True)
class DriverSettings:
    """How the driver finds, reads and (optionally) configures the device."""

    baud: int                                   # the line rate tried first
    scan_bauds: tuple[int, ...] = ()            # tried in turn when the present one gives no valid frames
    scan_timeout_s: float = 1.0                 # per baud tried; also: no valid frame this long = lock lost
    orientation_source: OrientationSource | None = None   # None: no orientation in the samples
    quaternion_scalar_first: bool = True        # Q0 is w (WIT's naming); False: Q0..Q3 = x, y, z, w
    mounting: Mounting = field(default_factory=Mounting)
    configuration: DeviceConfiguration | None = None       # written once, when the device first streams

    def __post_init__(self) -> None:
        for baud in (self.baud, *self.scan_bauds):
            baud_code(baud)
        if not (math.isfinite(self.scan_timeout_s) and self.scan_timeout_s > 0):
            raise ValueError(f'scan_timeout_s must be a finite number > 0, got {self.scan_timeout_s!r}')

    @property
    def candidates(self) -> tuple[int, ...]:
        """The bauds in the order they are tried: `baud` first, then the scan list without repeats."""
        return tuple(dict.fromkeys((self.baud, *self.scan_bauds)))

    @property
    def required_types(self) -> frozenset[int]:
        """The frame types every sample is made of."""
        required = {FrameType.ACCELERATION, FrameType.ANGULAR_VELOCITY}
        if self.orientation_source is not None:
            required.add(self.orientation_source.value)
        return frozenset(required)

    @property
    def required_content(self) -> OutputContent:
        return OutputContent(sum(content_of(t) for t in self.required_types))


@dataclass(frozen=True)
class ImuSample:
    """One output cycle in `imu_link`; orientation is `imu_link` in ENU, or None when not asked for."""

    linear_acceleration_m_s2: Vector
    angular_velocity_rad_s: Vector
    orientation_xyzw: QuaternionXYZW | None
    temperature_c: float


@dataclass(frozen=True)
class DriverStatus:
    """A snapshot of the driver for diagnostics."""

    phase: LinkPhase
    baud: int                          # the present line rate
    detected_baud: int | None          # where the device last streamed
    baud_switches: int
    lock_losses: int
    parser: ParserCounters
    samples: int
    incomplete_cycles: int
    observed_content: OutputContent | None
    configuration: ConfigurationPhase
    firmware_version: int | None
    temperature_c: float | None
    magnetic_field: MagneticField | None
    chip_time: ChipTime | None
    orientation_disagreement_rad: float | None   # angle frame vs quaternion frame of one cycle, when both come


class WitImuDriver:
    """The device behind a BytePort: call ``poll()`` often (from a timer); it never waits.

    On every new connection it searches at the port's present baud: LOCK_FRAMES contiguous valid
    frames lock it (STREAMING); none within scan_timeout_s moves to the next of settings.candidates.
    While streaming, scan_timeout_s without a valid frame drops the lock and the search starts again
    at the same baud. Only locked frames make samples. A configuration goes out once per driver,
    the first time the device streams, one step per COMMAND_GAP_S (again after a disconnect in the
    middle of it), and is confirmed by the content of the cycles that follow.
    """

    def __init__(self, port: BytePort, settings: DriverSettings, clock: Callable[[], float] = time.monotonic) -> None:
        self.settings = settings
        self._port = port
        self._clock = clock
        self._parser = WitParser()
        self._assembler = CycleAssembler(settings.required_types)
        self._phase = LinkPhase.DISCONNECTED
        self._connection = 0
        self._search_since_s = self._last_frame_s = -math.inf
        self._contiguous = 0
        self._detected_baud: int | None = None
        self._baud_switches = self._lock_losses = self._samples = 0
        self._locked_at_s = self._last_sample_s = -math.inf
        self._configuration = ConfigurationPhase.OFF if settings.configuration is None else ConfigurationPhase.PENDING
        self._steps: deque[tuple[float, bytes | int]] = deque()
        self._sent_at_s = 0.0
        self._whole_cycles_at_sent = 0
        self._firmware_version: int | None = None
        self._temperature_c: float | None = None
        self._magnetic_field: MagneticField | None = None
        self._chip_time: ChipTime | None = None
        self._disagreement_rad: float | None = None

    @property
    def phase(self) -> LinkPhase:
        return self._phase

    def status(self) -> DriverStatus:
        return DriverStatus(self._phase, self._port.baud, self._detected_baud, self._baud_switches, self._lock_losses,
                            ParserCounters(**vars(self._parser.counters)), self._samples,
                            self._assembler.incomplete_cycles, self._assembler.observed_content, self._configuration,
                            self._firmware_version, self._temperature_c, self._magnetic_field, self._chip_time,
                            self._disagreement_rad)

    def poll(self) -> list[ImuSample]:
        """Service the port: read, lock or scan, configure; the samples completed by what arrived."""
        data = self._port.poll()
        now = self._clock()
        if self._port.connects != self._connection:
            self._connection = self._port.connects
            self._start_search(now)
        if not self._port.connected:
            self._phase = LinkPhase.DISCONNECTED
            if self._configuration is ConfigurationPhase.SENDING:
                self._steps.clear()
                self._configuration = ConfigurationPhase.PENDING
            return []
        samples = self._consume(data, now)
        self._watch_lock(now)
        self._configure(now)
        return samples

    def health(self, now: float) -> tuple[Level, str]:
        """Diagnostics level and message (the link state comes from the port)."""
        baud, wanted = self._port.baud, self.settings.baud
        if self._phase is LinkPhase.DISCONNECTED:
            return Level.ERROR, 'IMU link is down'
        if self._phase is LinkPhase.SEARCHING:
            scanning = 'scanning' if len(self.settings.candidates) > 1 else 'baud scan off'
            return Level.WARN, f'no valid frames at {baud} baud ({scanning})'
        if now - max(self._locked_at_s, self._last_sample_s) > self.settings.scan_timeout_s:
            required = content_names(self.settings.required_content)
            seen = content_names(self._assembler.observed_content or OutputContent(0))
            return Level.WARN, f'frames arrive but no complete sample: the device sends {seen}, needs {required}'
        if self._configuration is ConfigurationPhase.UNCONFIRMED:
            configured = content_names(self.settings.configuration.content)
            seen = content_names(self._assembler.observed_content or OutputContent(0))
            return Level.WARN, f'configuration sent, but the device sends {seen}, not {configured}'
        if self._detected_baud != wanted:
            return Level.WARN, f'streaming at {baud} baud, not the configured {wanted} (configure_on_start moves it)'
        return Level.OK, f'streaming at {baud} baud'

    # --- internals ------------------------------------------------------------------------------

    def _start_search(self, now: float) -> None:
        self._phase = LinkPhase.SEARCHING
        self._search_since_s = now
        self._contiguous = 0
        self._parser.reset()
        self._assembler.reset()

    def _consume(self, data: bytes, now: float) -> list[ImuSample]:
        samples = []
        for frame in self._parser.feed(data):
            self._last_frame_s = now
            if self._phase is LinkPhase.SEARCHING:
                self._contiguous = self._contiguous + 1 if frame.dropped_before == 0 else 1
                if self._contiguous < LOCK_FRAMES:
                    continue
                self._phase = LinkPhase.STREAMING
                self._detected_baud = self._port.baud
                self._locked_at_s = now
            reading = decode_frame(frame)
            self._note(reading)
            readings = self._assembler.add(frame, reading)
            cycle = self._assembler.current
            if frame.type == FrameType.QUATERNION and FrameType.ANGLE in cycle:
                self._disagreement_rad = rotation_angle_between(self._angle_quaternion(cycle[FrameType.ANGLE]),
                                                                self._device_quaternion(reading))
            if readings is not None:
                samples.append(self._sample(readings))
        if samples:
            self._samples += len(samples)
            self._last_sample_s = now
        return samples

    def _note(self, reading: Reading | None) -> None:
        if isinstance(reading, Acceleration):
            self._temperature_c = reading.temperature_c
        elif isinstance(reading, Angle):
            self._firmware_version = reading.version
        elif isinstance(reading, MagneticField):
            self._magnetic_field = reading
        elif isinstance(reading, ChipTime):
            self._chip_time = reading

    def _sample(self, readings: Mapping[int, Reading | None]) -> ImuSample:
        mounting = self.settings.mounting
        accel, rate = readings[FrameType.ACCELERATION], readings[FrameType.ANGULAR_VELOCITY]
        orientation = None
        source = self.settings.orientation_source
        if source is OrientationSource.ANGLE:
            orientation = mounting.orientation(self._angle_quaternion(readings[FrameType.ANGLE]))
        elif source is OrientationSource.QUATERNION:
            orientation = mounting.orientation(self._device_quaternion(readings[FrameType.QUATERNION]))
        return ImuSample(mounting.vector(accel.x_m_s2, accel.y_m_s2, accel.z_m_s2),
                         mounting.vector(rate.x_rad_s, rate.y_rad_s, rate.z_rad_s), orientation, accel.temperature_c)

    @staticmethod
    def _angle_quaternion(angle: Angle) -> QuaternionXYZW:
        return quaternion_from_euler(angle.roll_rad, angle.pitch_rad, angle.yaw_rad)

    def _device_quaternion(self, q: Quaternion) -> QuaternionXYZW:
        if self.settings.quaternion_scalar_first:
            return _normalised((q.q1, q.q2, q.q3, q.q0))
        return _normalised((q.q0, q.q1, q.q2, q.q3))

    def _watch_lock(self, now: float) -> None:
        timeout = self.settings.scan_timeout_s
        if self._phase is LinkPhase.STREAMING:
            if now - self._last_frame_s >= timeout:
                self._lock_losses += 1
                self._start_search(now)
        elif now - self._search_since_s >= timeout:
            candidates = self.settings.candidates
            baud = self._port.baud
            index = candidates.index(baud) + 1 if baud in candidates else 0
            following = candidates[index % len(candidates)]
            if following != baud:
                self._baud_switches += 1
                self._port.set_baud(following)
            self._start_search(now)

    def _configure(self, now: float) -> None:
        phase = self._configuration
        if phase is ConfigurationPhase.PENDING and self._phase is LinkPhase.STREAMING:
            steps = self.settings.configuration.steps(self._port.baud)
            self._steps = deque((now + i * COMMAND_GAP_S, step) for i, step in enumerate(steps))
            self._configuration = phase = ConfigurationPhase.SENDING
        while self._steps and self._steps[0][0] <= now:
            _, step = self._steps.popleft()
            if isinstance(step, int):           # the device has moved to this baud: follow it
                self._port.set_baud(step)
                self._start_search(now)
            elif not self._port.write(step):    # not sent: start over once the device streams again
                self._steps.clear()
                self._configuration = ConfigurationPhase.PENDING
                return
        if phase is ConfigurationPhase.SENDING and not self._steps:
            self._configuration = ConfigurationPhase.SENT
            self._sent_at_s = now
            self._whole_cycles_at_sent = self._assembler.whole_cycles
        elif phase in (ConfigurationPhase.SENT, ConfigurationPhase.UNCONFIRMED):
            if (self._assembler.whole_cycles >= self._whole_cycles_at_sent + 2
                    and self._assembler.observed_content == self.settings.configuration.content):
                self._configuration = ConfigurationPhase.CONFIRMED
            elif phase is ConfigurationPhase.SENT and now - self._sent_at_s > CONFIRM_TIMEOUT_S:
                self._configuration = ConfigurationPhase.UNCONFIRMED
