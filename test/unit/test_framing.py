"""Frame layer: COBS and CRC against independent implementations, frame layout, streaming decoder."""
from __future__ import annotations

import random

import crc
import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wmr_hw_bridge.framing import (
    CRC_INIT,
    MAX_ENCODED_LEN,
    MAX_PAYLOAD_LEN,
    PROTOCOL_VERSION,
    Frame,
    FrameDecoder,
    cobs_decode,
    cobs_encode,
    crc16_ccitt_false,
    encode_frame,
)

CCITT_FALSE = crc.Calculator(crc.Configuration(width=16, polynomial=0x1021, init_value=0xFFFF,
                                               final_xor_value=0, reverse_input=False, reverse_output=False))
PROPERTY = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

payloads = st.binary(max_size=MAX_PAYLOAD_LEN)
frame_specs = st.tuples(st.integers(0, 255), st.integers(0, 0xFFFF), payloads)


def frame_crc_is_valid(frame: Frame) -> bool:
    raw = cobs.decode(encode_frame(frame.msg_type, frame.seq, frame.payload, frame.version)[:-1])
    return CCITT_FALSE.checksum(raw[:-2]) == int.from_bytes(raw[-2:], 'little')


# --- CRC --------------------------------------------------------------------------------------------

def test_crc_check_value_and_the_crc_package_agree_on_the_configuration():
    assert crc16_ccitt_false(b'123456789') == 0x29B1
    assert CCITT_FALSE.checksum(b'123456789') == 0x29B1
    assert crc.Calculator(crc.Crc16.IBM_3740).checksum(b'123456789') == 0x29B1  # CCITT-FALSE's other name


@PROPERTY
@given(st.binary(max_size=600))
def test_crc_matches_the_crc_package(data):
    assert crc16_ccitt_false(data) == CCITT_FALSE.checksum(data)


@PROPERTY
@given(st.binary(max_size=200), st.binary(max_size=200))
def test_crc_continues_over_pieces(first, second):
    assert crc16_ccitt_false(second, crc16_ccitt_false(first)) == crc16_ccitt_false(first + second)
    assert crc16_ccitt_false(b'', CRC_INIT) == CRC_INIT


# --- COBS -------------------------------------------------------------------------------------------

cobs_inputs = st.one_of(st.binary(max_size=800),
                        st.lists(st.sampled_from([b'\x00', b'\x01', b'\xff', b'\x01' * 253, b'\x02' * 254]),
                                 max_size=6).map(b''.join))


@PROPERTY
@given(cobs_inputs)
def test_cobs_encode_is_byte_identical_to_the_cobs_package(data):
    encoded = cobs_encode(data)
    assert encoded == cobs.encode(data)
    assert 0 not in encoded
    assert cobs_decode(encoded) == data
    assert cobs_decode(cobs.encode(data)) == data


@pytest.mark.parametrize('data, encoded', [
    (b'', b'\x01'),
    (b'\x00', b'\x01\x01'),
    (b'\x00\x00', b'\x01\x01\x01'),
    (b'\x11\x22\x00\x33', b'\x03\x11\x22\x02\x33'),
    (b'\x11\x00\x00\x00', b'\x02\x11\x01\x01\x01'),
    (bytes(range(1, 255)), b'\xff' + bytes(range(1, 255))),                 # full block, nothing after
    (bytes(range(1, 256)), b'\xff' + bytes(range(1, 255)) + b'\x02\xff'),   # 255 non-zero bytes
    (b'\x00' + bytes(range(1, 255)), b'\x01\xff' + bytes(range(1, 255))),
])
def test_cobs_known_encodings(data, encoded):
    assert cobs_encode(data) == encoded
    assert cobs_decode(encoded) == data


@pytest.mark.parametrize('bad', [b'', b'\x00', b'\x03\x11', b'\x05\x01\x02', b'\x02\x11\x00\x01'])
def test_cobs_decode_rejects_invalid_input(bad):
    with pytest.raises(ValueError, match='COBS'):
        cobs_decode(bad)


# --- frame layout -----------------------------------------------------------------------------------

def test_encode_frame_layout():
    wire = encode_frame(0x81, 0x1234, b'\x00\xaa')
    assert wire[-1] == 0 and 0 not in wire[:-1]
    raw = cobs.decode(wire[:-1])
    body = bytes([PROTOCOL_VERSION, 0x81, 0x34, 0x12, 0x00, 0xAA])
    assert raw == body + CCITT_FALSE.checksum(body).to_bytes(2, 'little')


@pytest.mark.parametrize('args, reason', [
    ((256, 0, b''), 'message type'),
    ((-1, 0, b''), 'message type'),
    ((1, 65536, b''), 'sequence'),
    ((1, -1, b''), 'sequence'),
    ((1, 0, bytes(MAX_PAYLOAD_LEN + 1)), 'payload'),
])
def test_encode_frame_rejects_out_of_range_fields(args, reason):
    with pytest.raises(ValueError, match=reason):
        encode_frame(*args)


@PROPERTY
@given(frame_specs)
def test_frame_round_trip(spec):
    msg_type, seq, payload = spec
    decoder = FrameDecoder()
    assert decoder.feed(encode_frame(msg_type, seq, payload)) == [Frame(PROTOCOL_VERSION, msg_type, seq, payload)]
    assert decoder.counters.frames == 1
    assert len(encode_frame(msg_type, seq, payload)) <= MAX_ENCODED_LEN + 1


# --- streaming decoder ------------------------------------------------------------------------------

def test_any_chunking_gives_the_same_frames():
    rng = random.Random(7)
    specs = [(rng.randrange(256), i, rng.randbytes(rng.randrange(MAX_PAYLOAD_LEN + 1))) for i in range(200)]
    stream = b''.join(encode_frame(*spec) for spec in specs)
    expected = [Frame(PROTOCOL_VERSION, *spec) for spec in specs]
    whole = FrameDecoder()
    assert whole.feed(stream) == expected
    bytewise = FrameDecoder()
    assert [f for i in range(len(stream)) for f in bytewise.feed(stream[i:i + 1])] == expected
    chunked, frames, position = FrameDecoder(), [], 0
    while position < len(stream):
        size = rng.randrange(1, 300)
        frames += chunked.feed(memoryview(stream)[position:position + size])
        position += size
    assert frames == expected
    for decoder in (whole, bytewise, chunked):
        assert decoder.counters.bytes == len(stream)
        assert decoder.counters.frames == 200
        assert decoder.counters.crc_errors == decoder.counters.framing_errors == decoder.counters.sequence_gaps == 0


def test_counters_classify_each_error():
    good = encode_frame(1, 10, b'\x05\x06')
    decoder = FrameDecoder()
    corrupt = bytearray(good)
    corrupt[3] ^= 0x40  # a payload byte: still valid COBS, CRC fails
    assert decoder.feed(bytes(corrupt)) == []
    assert decoder.counters.crc_errors == 1
    decoder.feed(b'\x09' + b'\x01' * 7 + b'\x00')  # code points past the end: bad COBS
    decoder.feed(b'\x02\x01\x00')      # decodes to one byte: too short
    decoder.feed(b'\x01' * (MAX_ENCODED_LEN + 1) + b'\x00')  # oversize
    assert decoder.counters.framing_errors == 3
    assert decoder.feed(b'\x00\x00\x00') == []  # empty frames are not errors
    assert decoder.counters.framing_errors == 3 and decoder.counters.crc_errors == 1
    assert decoder.feed(good) == [Frame(PROTOCOL_VERSION, 1, 10, b'\x05\x06')]


def test_sequence_gaps_count_missing_or_repeated_numbers_and_wrap_is_not_a_gap():
    decoder = FrameDecoder()
    seqs = [65534, 65535, 0, 1, 3, 3, 4]
    frames = decoder.feed(b''.join(encode_frame(0x81, s) for s in seqs))
    assert [f.seq for f in frames] == seqs
    assert decoder.counters.sequence_gaps == 2  # 1 -> 3 and 3 -> 3
    decoder.reset()
    decoder.feed(encode_frame(0x81, 100))  # after a reset any first number is accepted
    assert decoder.counters.sequence_gaps == 2


def test_an_endless_run_without_delimiter_is_dropped_and_memory_stays_bounded():
    decoder = FrameDecoder()
    for _ in range(1000):
        assert decoder.feed(b'\x07' * 1000) == []
    assert decoder.counters.framing_errors == 1  # counted once, then discarded until a delimiter
    assert len(decoder._pending) <= MAX_ENCODED_LEN
    tail = b'\x07' * 50  # the end of the oversize run, not a frame of its own
    assert decoder.feed(tail + b'\x00' + encode_frame(2, 5, b'ok')) == [Frame(PROTOCOL_VERSION, 2, 5, b'ok')]
    assert decoder.counters.framing_errors == 1


def test_reset_drops_a_partial_frame():
    frame = encode_frame(3, 1, b'abc')
    decoder = FrameDecoder()
    decoder.feed(frame[:5])
    decoder.reset()
    assert decoder.feed(frame[5:]) == []  # the tail alone is not a frame
    assert decoder.feed(frame) == [Frame(PROTOCOL_VERSION, 3, 1, b'abc')]


# --- properties under corruption --------------------------------------------------------------------

def feed_in_chunks(decoder: FrameDecoder, data: bytes, sizes: list[int]) -> list[Frame]:
    frames, position = [], 0
    for size in sizes + [len(data)]:
        frames += decoder.feed(data[position:position + size])
        position += size
    return frames


@PROPERTY
@given(st.binary(max_size=2000), st.lists(st.integers(1, 200), max_size=20))
def test_random_bytes_never_raise_and_only_yield_crc_valid_frames(data, sizes):
    decoder = FrameDecoder()
    frames = feed_in_chunks(decoder, data, sizes)
    assert all(frame_crc_is_valid(frame) for frame in frames)
    assert decoder.counters.bytes == len(data)
    assert decoder.counters.frames == len(frames)


@PROPERTY
@given(st.lists(frame_specs, min_size=1, max_size=8), st.data())
def test_bit_flips_truncations_and_concatenations(specs, data):
    frames = [encode_frame(*spec) for spec in specs]
    damaged = []
    for wire in frames:
        kind = data.draw(st.sampled_from(['intact', 'flip', 'truncate', 'drop']))
        if kind == 'flip':
            wire = bytearray(wire)
            bit = data.draw(st.integers(0, 8 * len(wire) - 1))
            wire[bit // 8] ^= 1 << bit % 8
            wire = bytes(wire)
        elif kind == 'truncate':
            wire = wire[:data.draw(st.integers(0, len(wire) - 1))]
        elif kind == 'drop':
            wire = b''
        damaged.append(wire)
    stream = b''.join(damaged)
    decoder = FrameDecoder()
    decoded = feed_in_chunks(decoder, stream, data.draw(st.lists(st.integers(1, 64), max_size=10)))
    assert all(frame_crc_is_valid(frame) for frame in decoded)
    sent = [Frame(PROTOCOL_VERSION, *spec) for spec in specs]
    # every intact frame whose predecessor ended cleanly comes through
    for index, wire in enumerate(damaged):
        if wire == frames[index] and (index == 0 or damaged[index - 1][-1:] == b'\x00'):
            assert sent[index] in decoded


@PROPERTY
@given(st.binary(min_size=1, max_size=600), frame_specs, frame_specs)
def test_resync_within_one_frame_after_garbage(garbage, first, second):
    decoder = FrameDecoder()
    frames = decoder.feed(garbage + encode_frame(*first) + encode_frame(*second))
    assert Frame(PROTOCOL_VERSION, *second) in frames[-1:]  # the frame after the one garbage touched
    assert all(frame_crc_is_valid(frame) for frame in frames)
    delimited = FrameDecoder()
    frames = delimited.feed(garbage + b'\x00' + encode_frame(*first))
    assert frames[-1:] == [Frame(PROTOCOL_VERSION, *first)]  # a leading 0x00 saves even the first one
