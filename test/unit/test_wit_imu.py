"""WIT standard protocol (wit_protocol, wit_commands, imu_mounting, wit_driver): byte vectors from the documented layout, every scale, the version
word, corrupt/partial/split frames and resync, the commands' exact bytes, mounting into imu_link/ENU,
cycle assembly, and the driver core (lock, baud scan, lock loss, reconnect, configuration) on a fake
port and clock."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from support import FakeClock
from wmr_common.health import Level
from wmr_hw_bridge.imu_mounting import Mounting, quaternion_from_euler, rotation_angle_between
from wmr_hw_bridge.wit_commands import (
    DeviceConfiguration,
    save,
    set_baud,
    set_output_content,
    set_output_rate,
    unlock,
    write_register,
)
from wmr_hw_bridge.wit_driver import (
    COMMAND_GAP_S,
    CONFIRM_TIMEOUT_S,
    ConfigurationPhase,
    CycleAssembler,
    DriverSettings,
    LinkPhase,
    OrientationSource,
    PlausibilityLimits,
    WitImuDriver,
    sample_stamps_ns,
)
from wmr_hw_bridge.wit_protocol import (
    ACCELERATION_LSB_M_S2,
    ANGLE_LSB_RAD,
    Acceleration,
    Angle,
    AngularVelocity,
    ChipTime,
    Frame,
    FrameType,
    MagneticField,
    OutputContent,
    Quaternion,
    WitParser,
    content_from_names,
    content_names,
    decode_frame,
    encode_reading,
)

G = 9.80665
ACC, GYRO, ANGLE, MAG, QUAT = (FrameType.ACCELERATION, FrameType.ANGULAR_VELOCITY, FrameType.ANGLE,
                               FrameType.MAGNETIC_FIELD, FrameType.QUATERNION)


def layout_frame(frame_type: int, *words: int) -> bytes:
    """A frame straight from the documented layout (docs/prior-art.md §2): 0x55, TYPE, four int16 LE, SUM."""
    body = bytes([0x55, frame_type]) + b''.join(w.to_bytes(2, 'little', signed=True) for w in words)
    return body + bytes([sum(body) & 0xFF])


def decode_one(data: bytes):
    frames = WitParser().feed(data)
    assert len(frames) == 1
    return decode_frame(frames[0])


# --- frames and scaling ---------------------------------------------------------------------------

def test_a_frame_is_header_type_four_little_endian_words_and_the_low_byte_of_the_sum():
    frame = bytes.fromhex('55 51 00 00 00 00 00 08 e6 09 9d')   # acc (0, 0, 2048 = 1 g), 25.34 °C
    assert layout_frame(0x51, 0, 0, 2048, 2534) == frame
    assert encode_reading(Acceleration(0.0, 0.0, G, 25.34)) == frame
    assert decode_one(frame) == Acceleration(0.0, 0.0, G, 25.34)


@pytest.mark.parametrize('frame, expected', [
    (layout_frame(0x51, 2048, -2048, 32767, 2534), Acceleration(G, -G, 32767 / 32768 * 16 * G, 25.34)),
    (layout_frame(0x51, -32768, 0, 1, -512), Acceleration(-16 * G, 0.0, 16 * G / 32768, -5.12)),
    (layout_frame(0x52, 16384, -32768, 1, 0x1234),
     AngularVelocity(math.radians(1000), -math.radians(2000), math.radians(2000) / 32768)),
    (layout_frame(0x53, 16384, -16384, -32768, 0), Angle(math.pi / 2, -math.pi / 2, -math.pi, 0)),
    (layout_frame(0x54, -300, 120, 4000, 2500), MagneticField(-300, 120, 4000)),
    (layout_frame(0x59, 16384, -16384, -32768, 0), Quaternion(0.5, -0.5, -1.0, 0.0)),
])
def test_every_scale(frame, expected):
    reading = decode_one(frame)
    assert type(reading) is type(expected)
    assert vars(reading) == pytest.approx(vars(expected), rel=1e-12, abs=1e-15)


def test_the_fourth_word_of_the_angle_frame_is_the_unsigned_firmware_version_not_a_temperature():
    assert decode_one(layout_frame(0x53, 0, 0, 0, 18124)).version == 18124   # /100 would read "181.24 °C"
    assert decode_one(layout_frame(0x53, 0, 0, 0, -1)).version == 0xFFFF
    assert encode_reading(Angle(0.0, 0.0, 0.0, 0xFFFF)) == layout_frame(0x53, 0, 0, 0, -1)


def test_chip_time_bytes():
    frame = bytes([0x55, 0x50, 24, 8, 29, 13, 5, 59]) + (999).to_bytes(2, 'little')
    frame += bytes([sum(frame) & 0xFF])
    assert decode_one(frame) == ChipTime(2024, 8, 29, 13, 5, 59, 999)
    assert encode_reading(ChipTime(2024, 8, 29, 13, 5, 59, 999)) == frame


@pytest.mark.parametrize('reading', [
    Acceleration(1.234, -9.5, 150.0, -12.34), AngularVelocity(0.5, -30.0, 1e-3),
    Angle(0.1, -1.5, 3.1, 4660), MagneticField(-32768, 0, 32767), Quaternion(0.7071, 0.0, -0.7071, 0.01)])
def test_encode_then_decode_is_within_half_a_count(reading):
    decoded = decode_one(encode_reading(reading))
    lsb = {Acceleration: ACCELERATION_LSB_M_S2, AngularVelocity: math.radians(2000) / 32768,
           Angle: ANGLE_LSB_RAD, MagneticField: 1, Quaternion: 1 / 32768}[type(reading)]
    for name, value in vars(reading).items():
        tolerance = 0.005 if name == 'temperature_c' else 0 if name == 'version' else lsb / 2
        assert getattr(decoded, name) == pytest.approx(value, abs=tolerance + 1e-12)


def test_values_beyond_full_scale_are_refused():
    with pytest.raises(ValueError, match='full scale'):
        encode_reading(Acceleration(0.0, 0.0, 16 * G, 20.0))   # +16 g is one count too many
    with pytest.raises(ValueError):
        encode_reading(Angle(0.0, 0.0, 0.0, 70000))


def test_types_this_driver_does_not_read_are_frames_without_a_reading():
    frames = WitParser().feed(layout_frame(0x56, 1, 2, 3, 4) + layout_frame(0x5F, 1, 2, 3, 4))
    assert [f.type for f in frames] == [0x56, 0x5F] and [decode_frame(f) for f in frames] == [None, None]


# --- the parser: corruption, partial and split frames, resync ------------------------------------

A = layout_frame(0x51, 100, 200, 2048, 2500)
B = layout_frame(0x52, -5, 6, 7, 0)
C = layout_frame(0x53, 1000, -1000, 3000, 18124)


def corrupt(frame: bytes, index: int) -> bytes:
    return frame[:index] + bytes([frame[index] ^ 0x01]) + frame[index + 1:]


def test_a_bad_sum_is_counted_and_the_parser_resyncs_on_the_next_header():
    parser = WitParser()
    frames = parser.feed(A + corrupt(B, 4) + C)
    assert [f.type for f in frames] == [0x51, 0x53]
    assert [f.dropped_before for f in frames] == [0, 11]
    c = parser.counters
    assert (c.frames, c.checksum_errors, c.resyncs, c.dropped_bytes, c.unknown_types) == (2, 1, 1, 11, 0)


def test_a_truncated_frame_costs_only_itself():
    parser = WitParser()
    frames = parser.feed(A[:6] + B + C)   # the sum over A[:6] + B[:5] fails; the search finds B's header
    assert [f.type for f in frames] == [0x52, 0x53]
    assert parser.counters.checksum_errors == 1 and parser.counters.dropped_bytes == 6


def test_stray_bytes_before_a_header_are_dropped_and_counted():
    parser = WitParser()
    frames = parser.feed(b'\x00\x13\xff' + A + b'\x42' + B)
    assert [(f.type, f.dropped_before) for f in frames] == [(0x51, 3), (0x52, 1)]
    assert parser.counters.resyncs == 2 and parser.counters.dropped_bytes == 4
    assert parser.counters.checksum_errors == 0


def test_an_unknown_type_with_a_good_sum_is_skipped_whole():
    parser = WitParser()
    frames = parser.feed(A + layout_frame(0x4F, 1, 2, 3, 4) + B)
    assert [(f.type, f.dropped_before) for f in frames] == [(0x51, 0), (0x52, 0)]
    assert parser.counters.unknown_types == 1 and parser.counters.dropped_bytes == 0


def test_header_and_type_bytes_inside_the_payload_do_not_fool_it():
    tricky = layout_frame(0x51, 0x5155, 0x5255, 0x5355, 0x5555)   # every word holds 0x55 and a type byte
    parser = WitParser()
    frames = parser.feed(A + tricky + B + tricky)
    assert [f.payload for f in frames] == [A[2:10], tricky[2:10], B[2:10], tricky[2:10]]
    assert parser.counters.checksum_errors == parser.counters.dropped_bytes == 0


def test_a_frame_split_at_every_byte_comes_out_once_and_whole():
    stream = A + B + C
    for cut in range(1, len(stream)):
        parser = WitParser()
        frames = parser.feed(stream[:cut]) + parser.feed(stream[cut:])
        assert [f.payload for f in frames] == [A[2:10], B[2:10], C[2:10]], cut
    parser = WitParser()
    assert [f for byte in stream for f in parser.feed(bytes([byte]))] == WitParser().feed(stream)


def test_reset_forgets_the_partial_frame_but_keeps_the_counters():
    parser = WitParser()
    parser.feed(A + B[:7])
    parser.reset()
    assert [f.type for f in parser.feed(C)] == [0x53]
    assert parser.counters.frames == 2 and parser.counters.checksum_errors == 0


@settings(max_examples=60, deadline=None)
@given(pieces=st.lists(st.tuples(st.sampled_from([A, B, C]),
                                 st.binary(max_size=15).map(lambda b: b.replace(b'\x55', b''))), max_size=12),
       cuts=st.lists(st.integers(min_value=0, max_value=400), max_size=8))
def test_any_chunking_of_frames_mixed_with_garbage_yields_every_frame(pieces, cuts):
    stream = b''.join(frame + garbage for frame, garbage in pieces)
    parser = WitParser()
    frames = []
    bounds = sorted({min(c, len(stream)) for c in cuts} | {0, len(stream)})
    for start, end in zip(bounds, bounds[1:]):
        frames += parser.feed(stream[start:end])
    assert [f.payload for f in frames] == [frame[2:10] for frame, _ in pieces]
    assert parser.counters.dropped_bytes == sum(len(garbage) for _, garbage in pieces[:-1]) + (
        len(pieces[-1][1]) if pieces else 0)
    assert parser.counters.checksum_errors == 0


# --- commands ------------------------------------------------------------------------------------

def test_command_bytes():
    assert unlock() == bytes.fromhex('ff aa 69 88 b5')
    assert save() == bytes.fromhex('ff aa 00 00 00')
    assert write_register(0x23, 0x0102) == bytes.fromhex('ff aa 23 02 01')
    assert set_output_rate(100) == bytes.fromhex('ff aa 03 09 00')
    assert set_output_rate(0.2) == bytes.fromhex('ff aa 03 01 00')
    assert set_output_rate(200.0) == bytes.fromhex('ff aa 03 0b 00')
    assert set_output_content(content_from_names(['acceleration', 'angular_velocity', 'angle'])) == \
        bytes.fromhex('ff aa 02 0e 00')
    assert set_output_content(OutputContent.ACCELERATION | OutputContent.QUATERNION) == bytes.fromhex('ff aa 02 02 02')
    assert [set_baud(b)[3] for b in (4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)] == \
        list(range(1, 10))


@pytest.mark.parametrize('call, arg', [(set_output_rate, 30.0), (set_baud, 14400), (set_baud, True),
                                       (set_output_content, OutputContent(0)), (content_from_names, ['gyro'])])
def test_values_the_device_does_not_have_are_refused(call, arg):
    with pytest.raises(ValueError):
        call(arg)


def test_output_content_bit_n_is_frame_type_0x50_plus_n():
    for frame_type in range(0x50, 0x5B):
        assert content_names(OutputContent(1 << (frame_type - 0x50))) == [FrameType(frame_type).name.lower()]


def test_configuration_sequence_without_and_with_a_baud_change():
    content = OutputContent.ACCELERATION | OutputContent.ANGULAR_VELOCITY | OutputContent.QUATERNION
    config = DeviceConfiguration(50.0, content, 115200)
    rsw, rate = bytes.fromhex('ff aa 02 06 02'), bytes.fromhex('ff aa 03 08 00')
    assert config.steps(115200) == [unlock(), rsw, rate, save()]
    assert config.steps(9600) == [unlock(), rsw, rate, bytes.fromhex('ff aa 04 06 00'), 115200, unlock(), save()]


def test_a_configuration_that_does_not_fit_the_line_is_refused():
    content = content_from_names(['acceleration', 'angular_velocity', 'angle', 'quaternion'])
    assert DeviceConfiguration(200.0, content, 115200).bits_per_second == 200 * 4 * 11 * 10
    with pytest.raises(ValueError, match='88000 bit/s, more than 57600 baud'):
        DeviceConfiguration(200.0, content, 57600)


# --- mounting into imu_link, orientation in ENU --------------------------------------------------

def rotation_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def euler_matrix(roll, pitch, yaw) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


@pytest.mark.parametrize('angles', [(0.3, -0.2, 2.5), (-1.0, 1.2, -3.0), (math.pi, 0.0, 0.0), (0.0, 0.0, 0.0)])
def test_euler_angles_compose_yaw_pitch_roll(angles):
    assert rotation_matrix(quaternion_from_euler(*angles)) == pytest.approx(euler_matrix(*angles), abs=1e-12)


def test_vectors_map_exactly_by_the_axes():
    assert Mounting().vector(1.5, -2.0, 9.8) == (1.5, -2.0, 9.8)
    assert Mounting(['+x', '-y', '-z']).vector(1.5, -2.0, -9.8) == (1.5, 2.0, 9.8)      # upside down, at rest: +g
    assert Mounting(['-y', '+x', '+z']).vector(1.0, 2.0, 3.0) == (-2.0, 1.0, 3.0)       # X arrow pointing left


@pytest.mark.parametrize('axes', [['+x', '+y', '-z'], ['+x', '+x', '+z'], ['x', 'y'], ['+x', '+y', '+w'], ['*x', 'y', 'z']])
def test_mirror_images_and_bad_axes_are_refused(axes):
    with pytest.raises(ValueError):
        Mounting(axes)


@pytest.mark.parametrize('axes', [['+x', '+y', '+z'], ['+x', '-y', '-z'], ['-y', '+x', '+z'], ['z', 'x', 'y'],
                                  ['-x', '+z', '+y']])
@pytest.mark.parametrize('yaw_offset', [0.0, math.pi / 2, -2.0])
def test_orientation_is_imu_link_in_enu(axes, yaw_offset):
    mounting = Mounting(axes, yaw_offset)
    imu_from_sensor = np.array([mounting.vector(*column) for column in np.eye(3)]).T
    device = quaternion_from_euler(0.3, -0.4, 1.1)
    expected = euler_matrix(0, 0, yaw_offset) @ euler_matrix(0.3, -0.4, 1.1) @ imu_from_sensor.T
    assert rotation_matrix(mounting.orientation(device)) == pytest.approx(expected, abs=1e-12)


def test_a_sensor_mounted_upside_down_on_a_level_robot_gives_a_level_imu_link():
    mounting = Mounting(['+x', '-y', '-z'])
    assert rotation_angle_between(mounting.orientation(quaternion_from_euler(math.pi, 0.0, 0.0)),
                                  (0.0, 0.0, 0.0, 1.0)) == pytest.approx(0.0, abs=1e-7)
    # a sensor whose X arrow points left reports yaw +90° when the robot faces its reference heading
    yawed = Mounting(['-y', '+x', '+z'])
    assert rotation_angle_between(yawed.orientation(quaternion_from_euler(0.0, 0.0, math.pi / 2)),
                                  (0.0, 0.0, 0.0, 1.0)) == pytest.approx(0.0, abs=1e-7)


# --- cycle assembly -------------------------------------------------------------------------------

def frame(kind, dropped_before=0) -> Frame:
    return Frame(kind, bytes(8), dropped_before)


def test_a_sample_is_one_cycle_with_every_required_frame():
    assembler = CycleAssembler(frozenset({ACC, GYRO, ANGLE}))
    out = [assembler.add(frame(kind), kind) for kind in (ACC, GYRO, ANGLE, MAG) * 3]
    emitted = [o for o in out if o is not None]
    assert len(emitted) == 3 and all(o == {ACC: ACC, GYRO: GYRO, ANGLE: ANGLE} for o in emitted)
    assert [i for i, o in enumerate(out) if o is not None] == [2, 6, 10]   # as soon as the angle frame is in
    assert assembler.incomplete_cycles == 0 and assembler.whole_cycles == 1   # the first and last are partial views
    assert assembler.observed_content == content_from_names(['acceleration', 'angular_velocity', 'angle',
                                                             'magnetic_field'])


def test_frames_of_different_cycles_are_never_combined():
    assembler = CycleAssembler(frozenset({ACC, GYRO}))
    assert assembler.add(frame(ACC), 'a0') is None
    assert assembler.add(frame(GYRO), 'g0') == {ACC: 'a0', GYRO: 'g0'}
    assert assembler.add(frame(ACC), 'a1') is None
    # g1, a2 lost on the line (bytes dropped): g2 must not pair with a1
    assert assembler.add(frame(GYRO, dropped_before=22), 'g2') is None
    assert assembler.add(frame(ACC), 'a3') is None
    assert assembler.add(frame(GYRO), 'g3') == {ACC: 'a3', GYRO: 'g3'}
    assert assembler.incomplete_cycles == 1
    # a cycle missing a frame of its own (no gap: the device skipped it) is incomplete too
    assert assembler.add(frame(ACC), 'a4') is None and assembler.add(frame(ACC), 'a5') is None
    assert assembler.incomplete_cycles == 2


# --- the driver core on a fake port and clock ----------------------------------------------------

class FakeImuPort:
    """SerialPort and the device behind it: each poll carries one output cycle when the bauds match,
    as many bytes of garbage (no 0x55) when they do not, nothing when silent or unplugged."""

    def __init__(self, device_baud: int, baud: int, cycle: bytes) -> None:
        self.device_baud, self.baud, self.cycle = device_baud, baud, cycle
        self.connected, self.connects = True, 1
        self.silent = False
        self.extra = b''
        self.writes: list[tuple[int, bytes]] = []
        self.baud_changes: list[tuple[int, float]] = []
        self.clock: FakeClock | None = None
        self._rng = random.Random(7)

    def poll(self) -> bytes:
        if not self.connected:
            return b''
        data, self.extra = self.extra, b''
        if self.silent:
            return data
        if self.baud == self.device_baud:
            return data + self.cycle
        return data + bytes(b for b in self._rng.randbytes(len(self.cycle)) if b != 0x55)

    def write(self, data: bytes) -> bool:
        if not self.connected:
            return False
        self.writes.append((self.baud, data))
        return True

    def set_baud(self, baud: int) -> None:
        self.baud = baud
        self.baud_changes.append((baud, self.clock.now))

    def unplug(self) -> None:
        self.connected = False

    def replug(self) -> None:
        self.connected, self.connects = True, self.connects + 1


ACCEL = Acceleration(0.5, -0.25, G, 31.5)
RATE = AngularVelocity(0.0, 0.0, 0.75)
ATTITUDE = Angle(0.0, 0.0, 0.5, 0x4A2C)
CYCLE = encode_reading(ACCEL) + encode_reading(RATE) + encode_reading(ATTITUDE)


def make_driver(device_baud=115200, cycle=CYCLE, **settings):
    clock = FakeClock()
    port = FakeImuPort(device_baud, settings.get('baud', 115200), cycle)
    port.clock = clock
    driver = WitImuDriver(port, DriverSettings(**{'baud': 115200, **settings}), clock)
    return driver, port, clock


def run(driver, clock, duration_s, step_s=0.01) -> list:
    samples = []
    for _ in range(round(duration_s / step_s)):
        clock.now += step_s
        samples += driver.poll()
    return samples


def test_three_contiguous_frames_lock_the_baud_and_only_locked_frames_make_samples():
    driver, port, clock = make_driver(cycle=CYCLE[:22])   # acceleration and rate frames only
    assert driver.poll() == [] and driver.phase is LinkPhase.SEARCHING   # a whole set, but only 2 frames
    samples = driver.poll()                                               # the 3rd locks, the 4th completes
    assert driver.phase is LinkPhase.STREAMING and len(samples) == 1
    sample = samples[0]
    assert sample.linear_acceleration_m_s2 == pytest.approx((0.5, -0.25, G), abs=ACCELERATION_LSB_M_S2 / 2)
    assert sample.angular_velocity_rad_s == pytest.approx((0.0, 0.0, 0.75), abs=1e-3)
    assert sample.orientation_xyzw is None and sample.temperature_c == pytest.approx(31.5)
    status = driver.status()
    assert status.detected_baud == 115200 and status.samples == 1 and status.firmware_version is None
    assert driver.health(clock.now) == (Level.OK, 'streaming at 115200 baud')


def test_the_scan_moves_on_after_each_timeout_and_locks_at_the_device_baud():
    driver, port, clock = make_driver(device_baud=230400, baud=9600, scan_bauds=(9600, 115200, 230400, 460800),
                                      scan_timeout_s=0.5)
    driver.poll()
    start = clock.now
    run(driver, clock, 1.2)
    assert [(b, round(t - start, 6)) for b, t in port.baud_changes] == [(115200, 0.5), (230400, 1.0)]
    assert driver.phase is LinkPhase.STREAMING and driver.status().detected_baud == 230400
    assert driver.status().parser.dropped_bytes > 0   # the garbage at the wrong bauds was seen and refused
    assert driver.health(clock.now) == (Level.WARN, 'streaming at 230400 baud, not the configured 9600 '
                                                    '(configure_on_start moves it)')


def test_without_a_scan_the_driver_keeps_trying_its_one_baud():
    driver, port, clock = make_driver(device_baud=9600, scan_timeout_s=0.2)
    assert run(driver, clock, 1.0) == [] and port.baud_changes == []
    assert driver.health(clock.now) == (Level.WARN, 'no valid frames at 115200 baud (baud scan off)')


def test_silence_drops_the_lock_then_the_scan_resumes_from_the_same_baud():
    driver, port, clock = make_driver(scan_bauds=(9600,), scan_timeout_s=0.3)
    assert run(driver, clock, 0.1)
    port.silent = True
    silent_at = clock.now
    run(driver, clock, 0.35)
    assert driver.phase is LinkPhase.SEARCHING and driver.status().lock_losses == 1 and port.baud_changes == []
    run(driver, clock, 0.3)
    assert [(b, round(t - silent_at, 6)) for b, t in port.baud_changes] == [(9600, 0.6)]


def test_a_reconnect_discards_the_old_partial_frame_and_searches_again():
    driver, port, clock = make_driver()
    run(driver, clock, 0.05)
    port.silent, port.extra = True, CYCLE[:5]     # unplugged in the middle of a frame
    driver.poll()
    port.unplug()
    assert driver.poll() == [] and driver.phase is LinkPhase.DISCONNECTED
    assert driver.health(clock.now) == (Level.ERROR, 'IMU link is down')
    port.replug()
    port.silent = False
    driver.poll()
    assert driver.phase is LinkPhase.STREAMING   # a whole cycle of 3 frames re-locks
    assert run(driver, clock, 0.05) and driver.status().parser.checksum_errors == 0


def test_orientation_from_the_angle_or_the_quaternion_frame_in_imu_link_enu():
    q = quaternion_from_euler(0.0, 0.0, 0.5)
    wxyz = encode_reading(Quaternion(q[3], q[0], q[1], q[2]))
    cycle = CYCLE + wxyz
    for source, order in ((OrientationSource.ANGLE, True), (OrientationSource.QUATERNION, True)):
        driver, port, clock = make_driver(cycle=cycle, orientation_source=source, quaternion_scalar_first=order,
                                          mounting=Mounting(['+x', '+y', '+z'], math.pi / 2))
        sample = run(driver, clock, 0.05)[-1]
        expected = quaternion_from_euler(0.0, 0.0, 0.5 + math.pi / 2)
        assert rotation_angle_between(sample.orientation_xyzw, expected) == pytest.approx(0.0, abs=1e-3)
        assert driver.status().orientation_disagreement_rad == pytest.approx(0.0, abs=1e-3)
        assert driver.status().firmware_version == 0x4A2C
    driver, port, clock = make_driver(cycle=cycle, orientation_source=OrientationSource.QUATERNION,
                                      quaternion_scalar_first=False)
    run(driver, clock, 0.05)
    assert driver.status().orientation_disagreement_rad > 1.0   # the wrong order shows in diagnostics


def test_a_device_that_never_sends_a_required_frame_is_reported():
    driver, port, clock = make_driver(orientation_source=OrientationSource.QUATERNION, scan_timeout_s=0.5)
    assert run(driver, clock, 1.0) == []
    assert driver.status().incomplete_cycles > 50
    assert driver.health(clock.now) == (Level.WARN, "frames arrive but no complete sample: the device sends "
                                        "['acceleration', 'angular_velocity', 'angle'], needs "
                                        "['acceleration', 'angular_velocity', 'quaternion']")


CONTENT = OutputContent.ACCELERATION | OutputContent.ANGULAR_VELOCITY | OutputContent.ANGLE


def test_configuration_goes_out_once_streaming_one_step_per_gap_and_is_confirmed():
    driver, port, clock = make_driver(cycle=CYCLE + encode_reading(MagneticField(1, 2, 3)),
                                      configuration=DeviceConfiguration(100.0, CONTENT, 115200))
    assert driver.status().configuration is ConfigurationPhase.PENDING
    driver.poll()
    locked_at = clock.now
    run(driver, clock, 0.35)
    assert driver.status().configuration is ConfigurationPhase.SENT
    assert [data for _, data in port.writes] == [unlock(), set_output_content(CONTENT), set_output_rate(100), save()]
    port.cycle = CYCLE                                 # the device now sends what it was told
    run(driver, clock, 0.05)
    assert driver.status().configuration is ConfigurationPhase.CONFIRMED
    assert len(port.writes) == 4 and locked_at == 100.0
    run(driver, clock, 1.0)
    assert len(port.writes) == 4                       # once per driver


def test_command_timing_is_one_gap_apart():
    driver, port, clock = make_driver(configuration=DeviceConfiguration(100.0, CONTENT, 115200))
    times = []
    for _ in range(60):
        clock.now += 0.01
        before = len(port.writes)
        driver.poll()
        times += [clock.now] * (len(port.writes) - before)
    gaps = [round(b - a, 6) for a, b in zip(times, times[1:])]
    assert gaps == [COMMAND_GAP_S] * 3


def test_a_baud_change_is_followed_by_the_host_and_saved_at_the_new_baud():
    driver, port, clock = make_driver(device_baud=9600, baud=115200, scan_bauds=(9600,), scan_timeout_s=0.3,
                                      configuration=DeviceConfiguration(100.0, CONTENT, 115200))
    run(driver, clock, 0.35)
    assert driver.status().detected_baud == 9600
    run(driver, clock, 0.3)
    assert port.writes == [(9600, unlock()), (9600, set_output_content(CONTENT)), (9600, set_output_rate(100)),
                           (9600, set_baud(115200))]
    port.device_baud = 115200                          # the device switched on the BAUD write
    run(driver, clock, 0.35)
    assert port.writes[4:] == [(115200, unlock()), (115200, save())]
    assert driver.phase is LinkPhase.STREAMING and driver.status().detected_baud == 115200
    assert driver.status().configuration is ConfigurationPhase.CONFIRMED
    assert driver.health(clock.now) == (Level.OK, 'streaming at 115200 baud')


def test_an_unplug_while_configuring_sends_the_whole_sequence_again_after_the_replug():
    driver, port, clock = make_driver(configuration=DeviceConfiguration(100.0, CONTENT, 115200))
    run(driver, clock, 0.15)
    assert len(port.writes) == 2
    port.unplug()
    run(driver, clock, 0.2)
    assert driver.status().configuration is ConfigurationPhase.PENDING
    port.replug()
    run(driver, clock, 0.4)
    assert [data for _, data in port.writes[2:]] == [unlock(), set_output_content(CONTENT), set_output_rate(100), save()]


def test_a_device_that_ignores_the_configuration_is_reported():
    quat_content = OutputContent.ACCELERATION | OutputContent.ANGULAR_VELOCITY | OutputContent.QUATERNION
    driver, port, clock = make_driver(configuration=DeviceConfiguration(100.0, quat_content, 115200))
    run(driver, clock, 0.4 + CONFIRM_TIMEOUT_S + 0.1)
    assert driver.status().configuration is ConfigurationPhase.UNCONFIRMED
    assert driver.health(clock.now) == (Level.WARN, "configuration sent, but the device sends "
                                        "['acceleration', 'angular_velocity', 'angle'], not "
                                        "['acceleration', 'angular_velocity', 'quaternion']")


@pytest.mark.parametrize('kwargs', [dict(baud=14400), dict(baud=9600, scan_bauds=(9600, 1000)),
                                    dict(baud=9600, scan_timeout_s=0.0), dict(baud=9600, scan_timeout_s=math.inf)])
def test_invalid_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        DriverSettings(**kwargs)


# --- plausibility (issue 10 item 11) --------------------------------------------------------------

def test_bit_flipped_samples_that_pass_the_checksum_are_dropped_and_counted():
    limits = PlausibilityLimits(max_angular_rate_rad_s=10.0, max_acceleration_m_s2=39.2,
                                max_angular_acceleration_rad_s2=300.0, max_acceleration_step_m_s2=20.0)
    driver, port, clock = make_driver(plausibility=limits)
    assert len(run(driver, clock, 0.1)) >= 9                      # locked, samples flow
    bad_cycles = {
        'gyro z 18.2 rad/s': encode_reading(AngularVelocity(0.0, 0.0, 18.2)),
        'gyro x jump': encode_reading(AngularVelocity(6.0, 0.0, 0.75)),
        'acceleration 12 g': encode_reading(Acceleration(0.5, -0.25, 12 * G, 31.5)),
        'acceleration step': encode_reading(Acceleration(0.5, 24.0, G, 31.5)),
        'temperature step': encode_reading(Acceleration(0.5, -0.25, G, 45.0)),
    }
    for name, replaced in bad_cycles.items():
        kind = replaced[1]
        frames = [CYCLE[i:i + 11] for i in range(0, len(CYCLE), 11)]
        port.cycle = b''.join(replaced if f[1] == kind else f for f in frames)
        clock.now += 0.01
        assert driver.poll() == [], name
        port.cycle = CYCLE
        clock.now += 0.01
        (sample,) = driver.poll()
        assert sample.angular_velocity_rad_s == pytest.approx((0.0, 0.0, 0.75), abs=1e-3), name
    assert driver.status().rejected_samples == len(bad_cycles)
    assert driver.status().last_rejection.startswith('temperature')


def test_samples_are_stamped_when_the_device_measured_them_not_when_the_poll_ran():
    """docs/imu.md "Stamps": half a poll period (the mean wait in the port) and the cycle's transmission at the
    baud before the poll; samples completed by one late poll an output period apart; always increasing."""
    transmission_ns = round(3 * 11 * 10 / 115200 * 1e9)        # acceleration, angular rate, angle: 2.86 ms
    [stamp] = sample_stamps_ns(1_000_000_000, 1, 0.005, 3, 115200, 0.01)
    assert stamp == 1_000_000_000 - 2_500_000 - transmission_ns
    late = sample_stamps_ns(1_000_000_000, 3, 0.005, 3, 115200, 0.01)
    assert np.diff(late).tolist() == [10_000_000, 10_000_000] and late[-1] == stamp
    assert sample_stamps_ns(1_000_000_000, 3, 0.005, 3, 115200, 0.01, after_ns=late[1]) == [late[1] + 1, late[1] + 2, stamp]
