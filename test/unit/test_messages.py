"""Message layer: golden byte vectors (docs/protocol_vectors.json, shown in docs/protocol.md §8), round trips, validation."""
from __future__ import annotations

import json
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

VECTORS_FILE = PROTOCOL_DOC.with_name('protocol_vectors.json')


def message_from_vector(vector: dict):
    """The message a golden vector describes: its fields by the names of docs/protocol.md §4."""
    cls, fields = MESSAGE_TYPES[vector['type_id']], dict(vector['fields'])
    if cls is Hello:
        firmware = tuple(fields.pop(name) for name in ('fw_major', 'fw_minor', 'fw_patch'))
        return Hello(fields['protocol_version'], firmware, fields['board_id'], Capability(fields['capabilities']))
    return cls(**fields)


# (message, seq, payload hex, wire hex): docs/protocol_vectors.json, the one copy the C tests read too
GOLDEN = [(message_from_vector(v), v['seq'], v['payload'], v['wire'])
          for v in json.loads(VECTORS_FILE.read_text(encoding='utf-8'))['vectors']]


def doc_golden_rows() -> list[tuple[int, str, str]]:
    """(message, seq, payload hex, wire hex) of every row of the golden-vector table in docs/protocol.md."""
    section = PROTOCOL_DOC.read_text(encoding='utf-8').split('## 8. Golden vectors', 1)[1]
    row = re.compile(r'^\| ([^|]+) \| (\d+) \| (?:`([0-9a-f ]+)`|\(none\)) \| `([0-9a-f ]+)` \|$', re.M)
    return [(text, int(seq), payload or '', wire) for text, seq, payload, wire in row.findall(section)]


def test_every_message_type_has_a_golden_vector():
    assert {type(message) for message, *_ in GOLDEN} == set(MESSAGE_TYPES.values())


def test_golden_vectors_are_identical_in_the_protocol_doc():
    vectors = json.loads(VECTORS_FILE.read_text(encoding='utf-8'))['vectors']
    assert doc_golden_rows() == [(v['description'], v['seq'], v['payload'], v['wire']) for v in vectors]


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
