"""The firmware's C framing (firmware/core, built for the host) against wmr_hw_bridge: random frames
round-trip both ways byte for byte, and both decoders count the same errors on the same damaged
stream. The golden vectors are checked on the C side by firmware/test/test_core.c (make -C firmware test)."""
import ctypes
import random

from firmware_support import CDecoder, CFrame, core_library

from wmr_hw_bridge.framing import MAX_PAYLOAD_LEN, Frame, FrameDecoder, encode_frame


def c_encode(lib, version: int, msg_type: int, seq: int, payload: bytes) -> bytes:
    out = ctypes.create_string_buffer(160)
    n = lib.wmr_frame_encode(version, msg_type, seq, payload, len(payload), out, len(out))
    return out.raw[:n]


def c_decode(lib, stream: bytes) -> tuple[list[Frame], CDecoder]:
    decoder = CDecoder()
    lib.wmr_decoder_init(ctypes.byref(decoder))
    frame, frames = CFrame(), []
    for byte in stream:
        if lib.wmr_decoder_feed(ctypes.byref(decoder), byte, ctypes.byref(frame)):
            frames.append(Frame(frame.version, frame.type, frame.seq, bytes(frame.payload[:frame.payload_len])))
    return frames, decoder


def random_frames(rng: random.Random, count: int) -> list[tuple[int, int, int, bytes]]:
    sizes = [0, 1, MAX_PAYLOAD_LEN]
    return [(rng.choice([1, 1, 1, rng.getrandbits(8)]), rng.getrandbits(8), rng.getrandbits(16),
             bytes(rng.choice([0, 0, rng.getrandbits(8)]) for _ in range(sizes[i] if i < 3 else rng.randrange(MAX_PAYLOAD_LEN + 1))))
            for i in range(count)]


def test_c_encoder_is_byte_identical_to_the_python_encoder_and_decodes_there():
    lib = core_library()
    for version, msg_type, seq, payload in random_frames(random.Random(1), 2000):
        wire = c_encode(lib, version, msg_type, seq, payload)
        assert wire == encode_frame(msg_type, seq, payload, version)
        assert FrameDecoder().feed(wire) == [Frame(version, msg_type, seq, payload)]


def test_python_frames_decode_in_c():
    lib = core_library()
    specs = random_frames(random.Random(2), 2000)
    stream = b''.join(encode_frame(msg_type, seq, payload, version) for version, msg_type, seq, payload in specs)
    frames, _ = c_decode(lib, stream)
    assert frames == [Frame(*spec) for spec in specs]


def test_both_decoders_count_the_same_errors_on_a_damaged_stream():
    lib = core_library()
    rng = random.Random(3)
    pieces = []
    for seq, (version, msg_type, _, payload) in enumerate(random_frames(rng, 3000)):
        wire = bytearray(encode_frame(msg_type, seq % 65536, payload, version))
        kind = rng.random()
        if kind < 0.2:
            bit = rng.randrange(8 * len(wire))
            wire[bit // 8] ^= 1 << bit % 8
        elif kind < 0.3:
            wire = wire[:rng.randrange(len(wire))]
        elif kind < 0.35:
            wire = bytearray(rng.randbytes(rng.randrange(1, 400)))
        elif kind < 0.4:
            wire = bytearray()   # lost: a sequence gap
        pieces.append(bytes(wire))
    stream = b''.join(pieces)
    python = FrameDecoder()
    expected = python.feed(stream)
    frames, decoder = c_decode(lib, stream)
    assert frames == expected
    c = decoder.counters
    assert (c.bytes, c.frames, c.crc_errors, c.framing_errors, c.sequence_gaps) == (
        python.counters.bytes, python.counters.frames, python.counters.crc_errors,
        python.counters.framing_errors, python.counters.sequence_gaps)
    assert c.crc_errors > 100 and c.framing_errors > 100 and c.sequence_gaps > 100
