"""The HWT901B driver core (docs/imu.md): ``CycleAssembler`` groups one output cycle's frames into
one IMU sample; ``SampleGate`` refuses samples no robot can produce (a one-byte SUM lets about 1 in
256 damaged frames through); ``WitImuDriver`` runs a non-blocking byte port (link.SerialPort): baud scan, lock,
reconnect, the unlock/write/save configuration sequence spread over time, health. Pure: no rclpy, no
I/O of its own.
"""
from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Mapping, Protocol

from wmr_common.config import config_file, ros_parameters
from wmr_common.health import Level
from wmr_common.parameters import FLOAT, Param, check_fields

from .imu_mounting import (
    Mounting,
    QuaternionXYZW,
    Vector,
    normalised_quaternion,
    quaternion_from_euler,
    rotation_angle_between,
)
from .wit_commands import BITS_PER_BYTE, DeviceConfiguration, baud_code
from .wit_protocol import (
    Acceleration,
    Angle,
    AngularVelocity,
    FRAME_LEN,
    ChipTime,
    Frame,
    FrameType,
    MagneticField,
    OutputContent,
    ParserCounters,
    Quaternion,
    Reading,
    WitParser,
    content_names,
    content_of,
    decode_frame,
)


def sample_stamps_ns(poll_ns: int, count: int, poll_period_s: float, frames_per_cycle: int, baud: int,
                     output_period_s: float, after_ns: int | None = None) -> list[int]:
    """The stamps of the `count` samples one poll at poll_ns completed: when the device measured them
    (docs/imu.md "Stamps"), not when the poll ran. The last sample's set finished arriving on average half
    a poll period before the poll (bytes wait in the port for the next poll), and its device measured it
    one cycle's transmission earlier (frames_per_cycle × 11 bytes at `baud`); samples completed by the same
    (late) poll came one output period apart. Stamps always increase: none is at or before after_ns (the
    previous stamp published)."""
    delay_s = 0.5 * poll_period_s + frames_per_cycle * FRAME_LEN * BITS_PER_BYTE / baud
    newest_ns = poll_ns - round(delay_s * 1e9)
    stamps = [newest_ns - round((count - 1 - i) * output_period_s * 1e9) for i in range(count)]
    floor_ns = after_ns if after_ns is not None else -math.inf
    for i, stamp in enumerate(stamps):
        stamps[i] = floor_ns = max(stamp, floor_ns + 1)
    return stamps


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


# --- plausibility ---------------------------------------------------------------------------------

GYRO_STEP_FLOOR_RAD_S = 0.5     # a rate may always move this much between samples (noise, vibration)
MAX_TEMPERATURE_STEP_C = 2.0    # the chip's temperature cannot move faster between two cycles
REBASELINE_AFTER = 5            # this many rate-of-change refusals in a row: the motion was real
MAX_REFERENCE_AGE_S = 0.5       # an older accepted sample is no reference for the rate of change


PLAUSIBILITY_PARAMETERS = (   # a sample beyond these is dropped and counted (docs/imu.md, Plausibility)
    Param('max_angular_rate_rad_s', FLOAT, 10.0, 'largest plausible |angular rate| per axis (the robot spins at 6 '
          'rad/s at most; gyro full scale 34.9)', 'rad/s', gt=0, le=34.9),
    Param('max_acceleration_m_s2', FLOAT, 39.2, 'largest plausible |specific force| per axis (4 g; full scale 16 g)',
          'm/s²', gt=0, le=157.0),
    Param('max_angular_acceleration_rad_s2', FLOAT, 300.0, 'largest plausible change of the angular rate (plus 0.5 '
          'rad/s of noise between two samples)', 'rad/s²', gt=0, le=100_000.0),
    Param('max_acceleration_step_m_s2', FLOAT, 20.0, 'largest plausible change of the acceleration between two '
          'samples (bumps included)', 'm/s²', gt=0, le=1000.0),
)


@dataclass(frozen=True)
class PlausibilityLimits:
    """What a sample of a robot-mounted IMU can say; SI units, per axis. The defaults are config/imu.yaml's
    (load_plausibility_limits)."""

    max_angular_rate_rad_s: float
    max_acceleration_m_s2: float
    max_angular_acceleration_rad_s2: float
    max_acceleration_step_m_s2: float      # between consecutive samples

    def __post_init__(self) -> None:
        check_fields(self, PLAUSIBILITY_PARAMETERS)


PLAUSIBILITY_NAMES = tuple(f.name for f in dataclasses.fields(PlausibilityLimits))


def load_plausibility_limits() -> PlausibilityLimits:
    """The limits of the package's config/imu.yaml."""
    values = ros_parameters(config_file('imu.yaml'))
    return PlausibilityLimits(**{name: values[name] for name in PLAUSIBILITY_NAMES})


class SampleGate:
    """Refuses implausible samples: beyond the range, changing faster than the limits against the
    last accepted sample, or with frames that contradict the ones before (the acceleration frame's
    temperature, the angle frame's firmware version). A run of REBASELINE_AFTER rate-of-change
    refusals is taken as real motion: the next sample becomes the reference."""

    def __init__(self, limits: PlausibilityLimits) -> None:
        self.limits = limits
        self.rejected = 0
        self.last_rejection = ''
        self._reference: tuple[float, Acceleration, AngularVelocity] | None = None
        self._version: int | None = None
        self._run = 0

    def reset(self) -> None:
        self._reference, self._version, self._run = None, None, 0

    def problem(self, readings: Mapping[int, Reading | None], now: float) -> str:
        """Why this cycle's sample is implausible ('' if it is not); an accepted one becomes the reference."""
        limits = self.limits
        accel, rate = readings[FrameType.ACCELERATION], readings[FrameType.ANGULAR_VELOCITY]
        angle = readings.get(FrameType.ANGLE)
        rates = (rate.x_rad_s, rate.y_rad_s, rate.z_rad_s)
        accels = (accel.x_m_s2, accel.y_m_s2, accel.z_m_s2)
        problem = ''
        if max(map(abs, rates)) > limits.max_angular_rate_rad_s:
            problem = f'angular rate {rates} beyond {limits.max_angular_rate_rad_s:g} rad/s'
        elif max(map(abs, accels)) > limits.max_acceleration_m_s2:
            problem = f'acceleration {accels} beyond {limits.max_acceleration_m_s2:g} m/s²'
        elif isinstance(angle, Angle) and self._version is not None and angle.version != self._version:
            problem = f'angle frame version word {angle.version} after {self._version}'
        elif self._reference is not None and now - self._reference[0] <= MAX_REFERENCE_AGE_S:
            problem = self._change_problem(now, accel, rate)
        if problem:
            self.rejected += 1
            self.last_rejection = problem
            return problem
        self._reference, self._run = (now, accel, rate), 0
        if isinstance(angle, Angle):
            self._version = angle.version
        return ''

    def _change_problem(self, now: float, accel: Acceleration, rate: AngularVelocity) -> str:
        limits = self.limits
        then, previous_accel, previous_rate = self._reference
        dt = now - then
        allowed_rate_step = limits.max_angular_acceleration_rad_s2 * dt + GYRO_STEP_FLOOR_RAD_S
        rate_step = max(abs(rate.x_rad_s - previous_rate.x_rad_s), abs(rate.y_rad_s - previous_rate.y_rad_s),
                        abs(rate.z_rad_s - previous_rate.z_rad_s))
        accel_step = max(abs(accel.x_m_s2 - previous_accel.x_m_s2), abs(accel.y_m_s2 - previous_accel.y_m_s2),
                         abs(accel.z_m_s2 - previous_accel.z_m_s2))
        problem = ''
        if abs(accel.temperature_c - previous_accel.temperature_c) > MAX_TEMPERATURE_STEP_C:
            problem = (f'temperature {accel.temperature_c:g} °C after {previous_accel.temperature_c:g} °C: '
                       'a damaged acceleration frame')
        elif rate_step > allowed_rate_step:
            problem = f'angular rate changed by {rate_step:.3g} rad/s in {dt:.3f} s (allowed {allowed_rate_step:.3g})'
        elif accel_step > limits.max_acceleration_step_m_s2:
            problem = f'acceleration changed by {accel_step:.3g} m/s² (allowed {limits.max_acceleration_step_m_s2:g})'
        if problem:
            self._run += 1
            if self._run >= REBASELINE_AFTER:
                self._reference, self._run = None, 0   # a lasting change: the next sample is the new reference
        return problem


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
    plausibility: PlausibilityLimits = field(default_factory=load_plausibility_limits)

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
    rejected_samples: int = 0                    # implausible samples dropped (SampleGate)
    last_rejection: str = ''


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
        self._gate = SampleGate(settings.plausibility)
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
                            self._disagreement_rad, self._gate.rejected, self._gate.last_rejection)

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
        self._gate.reset()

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
            if readings is not None and not self._gate.problem(readings, now):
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
            return normalised_quaternion((q.q1, q.q2, q.q3, q.q0))
        return normalised_quaternion((q.q0, q.q1, q.q2, q.q3))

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
