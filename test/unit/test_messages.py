"""Message layer: golden byte vectors (identical to docs/protocol.md §8), round trips, validation."""
from __future__ import annotations

import math
import re
from pathlib import Path

import crc
import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from wmr_hw_bridge.framing import PROTOCOL_VERSION, Frame, FrameDecoder, encode_frame
from wmr_hw_bridge.messages import (
    BOARD_TO_HOST,
    MESSAGE_TYPES,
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
    MessageCounters,
    Ping,
    Status,
    StatusFlag,
    Telemetry,
    WheelDutyCommand,
    WheelTorqueCommand,
    decode_message,
    encode_message,
)

PROTOCOL_DOC = Path(__file__).resolve().parents[2] / 'docs' / 'protocol.md'
CCITT_FALSE = crc.Calculator(crc.Crc16.IBM_3740)  # = CRC-16/CCITT-FALSE (0x1021, init 0xFFFF, no reflection)

# (message, seq, payload hex, wire hex): the table of docs/protocol.md §8, row for row.
GOLDEN = [
    (Heartbeat(arm=True), 1, '01', '04 01 01 01 04 01 f8 ea 00'),
    (WheelTorqueCommand(left_nm=1.25, right_nm=-0.5), 2, '00 00 a0 3f 00 00 00 bf',
     '04 01 02 02 01 01 03 a0 3f 01 01 04 bf be 27 00'),
    (WheelDutyCommand(left=0.25, right=-0.75), 3, '00 00 80 3e 00 00 40 bf',
     '04 01 03 03 01 01 03 80 3e 01 05 40 bf 27 02 00'),
    (EStop(), 4, '', '04 01 04 04 03 70 e2 00'),
    (EStopReset(), 5, '', '04 01 05 05 03 71 e6 00'),
    (Configure(ControlMode.DUTY, watchdog_ms=200, telemetry_hz=500), 6, '01 c8 00 f4 01',
     '04 01 06 06 03 01 c8 05 f4 01 ad 81 00'),
    (Ping(), 7, '', '04 01 07 07 03 73 ee 00'),
    (Hello(1, (0, 3, 2), 0x1234ABCD, Capability.TORQUE_MODE | Capability.DUTY_MODE), 0,
     '01 00 03 02 cd ab 34 12 03', '03 01 80 01 02 01 0a 03 02 cd ab 34 12 03 93 d5 00'),
    (Telemetry(123456789, 2400, -1200, 6.25, -3.125, 1.5, -0.75, 24.0, StatusFlag.ARMED, FaultFlag(0)), 256,
     '15 cd 5b 07 60 09 00 00 50 fb ff ff 00 00 c8 40 00 00 48 c0 00 00 c0 3f 00 00 40 bf 00 00 c0 41 04 00 00 00',
     '03 01 81 08 01 15 cd 5b 07 60 09 01 05 50 fb ff ff 01 03 c8 40 01 03 48 c0 01 03 c0 3f 01 03 40 bf '
     '01 04 c0 41 04 01 01 03 d6 a1 00'),
    (Status(1_000_000, ControlMode.TORQUE, 200, 200, StatusFlag.ESTOP_LATCHED | StatusFlag.WATCHDOG_TRIPPED,
            FaultFlag.UNDERVOLTAGE, 1000, 2, 3, 4, 5, 6, 7), 65535,
     '40 42 0f 00 00 c8 00 c8 00 0a 00 10 00 e8 03 00 00 02 00 00 00 03 00 00 00 04 00 00 00 05 00 00 00 '
     '06 00 00 00 07 00 00 00',
     '08 01 82 ff ff 40 42 0f 01 02 c8 02 c8 02 0a 02 10 03 e8 03 01 02 02 01 01 02 03 01 01 02 04 01 01 02 '
     '05 01 01 02 06 01 01 02 07 01 01 03 0e fb 00'),
    (Ack(6, Configure.TYPE_ID, AckResult.OK), 9, '06 00 06 00', '04 01 83 09 02 06 02 06 03 4b c0 00'),
    (Ack(42, EStopReset.TYPE_ID, AckResult.ESTOP_BUTTON_PRESSED), 10, '2a 00 05 06',
     '04 01 83 0a 02 2a 05 05 06 42 43 00'),
]


def doc_golden_rows() -> list[tuple[int, str, str]]:
    """(seq, payload hex, wire hex) of every row of the golden-vector table in docs/protocol.md."""
    section = PROTOCOL_DOC.read_text(encoding='utf-8').split('## 8. Golden vectors', 1)[1]
    row = re.compile(r'^\| [^|]+ \| (\d+) \| (?:`([0-9a-f ]+)`|\(none\)) \| `([0-9a-f ]+)` \|$', re.M)
    return [(int(seq), payload or '', wire) for seq, payload, wire in row.findall(section)]


def test_every_message_type_has_a_golden_vector():
    assert {type(message) for message, *_ in GOLDEN} == set(MESSAGE_TYPES.values())


def test_golden_vectors_are_identical_in_the_protocol_doc():
    assert doc_golden_rows() == [(seq, payload, wire) for _, seq, payload, wire in GOLDEN]


@pytest.mark.parametrize('message, seq, payload_hex, wire_hex', GOLDEN, ids=lambda v: type(v).__name__)
def test_golden_vector(message, seq, payload_hex, wire_hex):
    wire = bytes.fromhex(wire_hex)
    assert message.pack() == bytes.fromhex(payload_hex)
    assert encode_message(message, seq) == wire
    # the bytes mean what the spec says, checked with the independent cobs and crc packages
    raw = cobs.decode(wire[:-1])
    assert raw[:4] == bytes([PROTOCOL_VERSION, message.TYPE_ID]) + seq.to_bytes(2, 'little')
    assert raw[4:-2] == bytes.fromhex(payload_hex)
    assert int.from_bytes(raw[-2:], 'little') == CCITT_FALSE.checksum(raw[:-2])
    (frame,) = FrameDecoder().feed(wire)
    assert decode_message(frame) == message


def test_type_ids_carry_the_direction():
    host_to_board = {Heartbeat, WheelTorqueCommand, WheelDutyCommand, EStop, EStopReset, Configure, Ping}
    for type_id, cls in MESSAGE_TYPES.items():
        assert bool(type_id & BOARD_TO_HOST) == (cls not in host_to_board)
        assert cls.TYPE_ID == type_id


finite_f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
int32 = st.integers(-(1 << 31), (1 << 31) - 1)
u32 = st.integers(0, (1 << 32) - 1)
u16 = st.integers(0, 0xFFFF)


@settings(max_examples=100, deadline=None)
@given(st.one_of(
    st.builds(Heartbeat, st.booleans()),
    st.builds(WheelTorqueCommand, finite_f32, finite_f32),
    st.builds(WheelDutyCommand, st.floats(-1, 1, width=32), st.floats(-1, 1, width=32)),
    st.builds(Configure, st.sampled_from(ControlMode), st.integers(10, 1000), st.integers(1, 1000)),
    st.builds(Telemetry, u32, int32, int32, finite_f32, finite_f32, finite_f32, finite_f32, finite_f32,
              u16.map(StatusFlag), u16.map(FaultFlag)),
    st.builds(Status, u32, st.sampled_from(ControlMode), u16, u16, u16.map(StatusFlag), u16.map(FaultFlag),
              u32, u32, u32, u32, u32, u32, u32),
    st.builds(Ack, u16, st.integers(0, 255), st.sampled_from(AckResult)),
    st.builds(Hello, st.integers(0, 255), st.tuples(*[st.integers(0, 255)] * 3), u32, st.sampled_from(Capability)),
), st.integers(0, 0xFFFF))
def test_round_trip_through_the_wire(message, seq):
    (frame,) = FrameDecoder().feed(encode_message(message, seq))
    assert frame.seq == seq
    assert decode_message(frame) == message


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf, 1e39])
def test_non_finite_or_unrepresentable_torque_is_refused_at_pack_time(bad):
    with pytest.raises(ValueError, match='left_nm|cannot pack'):
        WheelTorqueCommand(bad, 0.0).pack()
    with pytest.raises(ValueError):
        WheelTorqueCommand(0.0, bad).pack()


@pytest.mark.parametrize('left, right', [(1.01, 0.0), (0.0, -1.5), (math.nan, 0.0), (0.0, math.inf)])
def test_duty_outside_unit_range_is_refused(left, right):
    with pytest.raises(ValueError, match='duty|finite'):
        WheelDutyCommand(left, right).pack()


@pytest.mark.parametrize('kwargs, reason', [
    (dict(control_mode=2, watchdog_ms=200, telemetry_hz=100), 'ControlMode'),
    (dict(control_mode=ControlMode.TORQUE, watchdog_ms=5, telemetry_hz=100), 'watchdog_ms'),
    (dict(control_mode=ControlMode.TORQUE, watchdog_ms=200, telemetry_hz=0), 'telemetry_hz'),
    (dict(control_mode=ControlMode.TORQUE, watchdog_ms=200.0, telemetry_hz=100), 'watchdog_ms'),
])
def test_configure_out_of_range_is_refused(kwargs, reason):
    with pytest.raises(ValueError, match=reason):
        Configure(**kwargs).pack()


def test_unknown_types_are_skipped_and_counted():
    counters = MessageCounters()
    decoder = FrameDecoder()
    stream = encode_frame(0x7E, 0, b'future') + encode_message(Ping(), 1) + encode_frame(0xFE, 2)
    messages = [decode_message(frame, counters) for frame in decoder.feed(stream)]
    assert messages == [None, Ping(), None]
    assert counters == MessageCounters(unknown_types=2)


def test_wrong_payload_length_and_undefined_enum_values_are_malformed():
    counters = MessageCounters()
    frames = [Frame(PROTOCOL_VERSION, Heartbeat.TYPE_ID, 0, b'\x01\x00'),
              Frame(PROTOCOL_VERSION, Heartbeat.TYPE_ID, 1, b'\x02'),
              Frame(PROTOCOL_VERSION, Ping.TYPE_ID, 2, b'\x00'),
              Frame(PROTOCOL_VERSION, Ack.TYPE_ID, 3, b'\x00\x00\x01\xee'),
              Frame(PROTOCOL_VERSION, Configure.TYPE_ID, 4, b'\x07\xc8\x00\x64\x00')]
    assert [decode_message(frame, counters) for frame in frames] == [None] * 5
    assert counters == MessageCounters(malformed=5)


def test_other_protocol_versions_are_refused_except_hello():
    counters = MessageCounters()
    hello = Hello(2, (1, 0, 0), 7, Capability.DUTY_MODE)
    telemetry = Frame(2, Telemetry.TYPE_ID, 0, bytes(Telemetry.LAYOUT.size))
    assert decode_message(Frame(2, Hello.TYPE_ID, 0, hello.pack()), counters) == hello
    assert decode_message(telemetry, counters) is None
    assert counters == MessageCounters(version_mismatches=1)


def test_ack_accepted_and_unknown_flag_bits_survive():
    assert Ack(1, 2, AckResult.OK).accepted and not Ack(1, 2, AckResult.BAD_VALUE).accepted
    telemetry = Telemetry(0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, StatusFlag(0x8000), FaultFlag(0x8001))
    assert Telemetry.unpack(telemetry.pack()).faults == 0x8001


def test_heartbeat_arm_must_be_a_bool():
    assert Heartbeat(arm=False).pack() == b'\x00'
    with pytest.raises(ValueError, match='arm'):
        Heartbeat(arm=2).pack()
