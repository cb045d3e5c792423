"""Fuzz the motor-board frame decoder with 1,000,000 frames and time the telemetry path.

The stream mixes valid frames (real TELEMETRY / STATUS / ACK messages, and some of an unknown type),
frames with one flipped bit, truncated frames and random garbage, fed to one FrameDecoder in random chunk sizes as a serial read
loop would. Prints frames/s, MB/s and the counters, and checks the decoder's guarantees: it never
raises, every decoded frame is one that was sent intact (or, with odds 2^-16 per damaged piece, a
CRC collision), and every intact frame that follows a delimiter comes through. Then times
encode + decode of one TELEMETRY frame (median µs). Run: .venv/bin/python bench/bench_decoder_fuzz.py
"""
from __future__ import annotations

import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wmr_hw_bridge.framing import FrameDecoder, encode_frame  # noqa: E402
from wmr_hw_bridge.messages import (  # noqa: E402
    Ack,
    AckResult,
    ControlMode,
    FaultFlag,
    MessageCounters,
    Status,
    StatusFlag,
    Telemetry,
    decode_message,
    encode_message,
)

FRAMES = 1_000_000
POOL = 50_000          # distinct fuzzed frames; the stream draws from them
KINDS = ('valid', 'unknown_type', 'bit_flip', 'truncated', 'garbage')
WEIGHTS = (0.5, 0.05, 0.2, 0.15, 0.1)
TIMING_REPEATS = 20_000


def random_message(rng: random.Random):
    pick = rng.random()
    if pick < 0.8:
        return Telemetry(rng.getrandbits(32), rng.randint(-2**31, 2**31 - 1), rng.randint(-2**31, 2**31 - 1),
                         rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-20, 20), rng.uniform(-20, 20),
                         rng.uniform(0, 30), StatusFlag(rng.getrandbits(5)), FaultFlag(rng.getrandbits(9)))
    if pick < 0.9:
        return Status(rng.getrandbits(32), ControlMode(rng.getrandbits(1)), 200, 100, StatusFlag(rng.getrandbits(5)),
                      FaultFlag(0), *(rng.getrandbits(32) for _ in range(7)))
    return Ack(rng.getrandbits(16), rng.randint(1, 7), rng.choice(list(AckResult)))


def fuzzed(rng: random.Random, kind: str, seq: int) -> tuple[bytes, bool]:
    """(bytes, intact) for one fuzzed frame."""
    if kind == 'unknown_type':  # a valid frame of a type this host does not know (a newer firmware)
        return encode_frame(0x7F, seq, rng.randbytes(rng.randrange(40))), True
    wire = encode_message(random_message(rng), seq)
    if kind == 'valid':
        return wire, True
    if kind == 'bit_flip':
        damaged = bytearray(wire)
        bit = rng.randrange(8 * len(wire))
        damaged[bit // 8] ^= 1 << bit % 8
        return bytes(damaged), False
    if kind == 'truncated':
        return wire[:rng.randrange(len(wire))], False
    return rng.randbytes(rng.randrange(1, 80)), False


def build_stream(rng: random.Random) -> tuple[bytes, set, int, int]:
    """The fuzzed stream, the set of intact frames in it, how many were sent intact and how many of
    those follow a delimiter (so must decode)."""
    pool = [fuzzed(rng, kind, i % 65536) for i, kind in enumerate(rng.choices(KINDS, WEIGHTS, k=POOL))]
    intact_frames = {FrameDecoder().feed(wire)[0] for wire, ok in pool if ok}
    picks = [pool[i] for i in rng.choices(range(POOL), k=FRAMES)]
    intact = sum(ok for _, ok in picks)
    must_decode = sum(ok and (i == 0 or picks[i - 1][0][-1:] == b'\x00') for i, (_, ok) in enumerate(picks))
    return b''.join(wire for wire, _ in picks), intact_frames, intact, must_decode


def chunk_sizes(rng: random.Random, total: int) -> list[int]:
    sizes, covered = [], 0
    while covered < total:
        size = rng.randint(1, 4096)
        sizes.append(size)
        covered += size
    return sizes


def fuzz() -> None:
    rng = random.Random(20260901)
    started = time.perf_counter()
    stream, intact_frames, intact, must_decode = build_stream(rng)
    sizes = chunk_sizes(rng, len(stream))
    print(f'built {FRAMES:,} fuzzed frames ({len(stream) / 1e6:.1f} MB, mix {dict(zip(KINDS, WEIGHTS))}) '
          f'in {time.perf_counter() - started:.1f} s')
    view = memoryview(stream)
    decoder = FrameDecoder()
    message_counters = MessageCounters()
    decoded_frames = messages = 0
    position = 0
    started = time.perf_counter()
    for size in sizes:
        frames = decoder.feed(view[position:position + size])
        position += size
        decoded_frames += len(frames)
        for frame in frames:
            messages += decode_message(frame, message_counters) is not None
    elapsed = time.perf_counter() - started
    counters = decoder.counters
    print(f'decoder + message layer: {elapsed:.2f} s for {FRAMES:,} frames in {len(sizes):,} chunks: '
          f'{FRAMES / elapsed:,.0f} frames/s, {len(stream) / elapsed / 1e6:.2f} MB/s')
    print(f'  counters: {counters}')
    print(f'  messages: {messages:,} decoded, {message_counters}')
    print(f'  intact frames sent {intact:,}, of which after a delimiter {must_decode:,}; '
          f'frames decoded {decoded_frames:,}')
    assert counters.bytes == len(stream) and counters.frames == decoded_frames
    # second, untimed pass: which decoded frames were not sent intact (CRC collisions of damaged pieces)
    checker, intact_decoded, foreign = FrameDecoder(), 0, 0
    position = 0
    for size in sizes:
        for frame in checker.feed(view[position:position + size]):
            if frame in intact_frames:
                intact_decoded += 1
            else:
                foreign += 1
        position += size
    print(f'  decoded {intact_decoded:,} intact frames and {foreign} others (CRC collisions; '
          f'expected about {counters.crc_errors / 2**16:.1f}: 2^-16 per CRC-checked damaged piece)')
    assert must_decode <= intact_decoded <= intact, 'an intact frame after a delimiter was lost'
    assert foreign <= counters.crc_errors / 2**16 * 4 + 5, 'far more CRC collisions than 2^-16 per damaged piece'
    assert message_counters.malformed + message_counters.version_mismatches <= foreign, 'only collisions are odd'


def time_telemetry_round_trip() -> None:
    telemetry = Telemetry(123456789, 2400, -1200, 6.25, -3.125, 1.5, -0.75, 24.0, StatusFlag.ARMED, FaultFlag(0))
    decoder = FrameDecoder()
    encode_ns, decode_ns, total_ns = [], [], []
    clock = time.perf_counter_ns
    for seq in range(TIMING_REPEATS):
        start = clock()
        wire = encode_message(telemetry, seq)
        middle = clock()
        (frame,) = decoder.feed(wire)
        message = decode_message(frame)
        end = clock()
        encode_ns.append(middle - start)
        decode_ns.append(end - middle)
        total_ns.append(end - start)
        assert message == telemetry
    print(f'TELEMETRY frame ({len(wire)} bytes on the wire), median of {TIMING_REPEATS:,}: '
          f'encode {statistics.median(encode_ns) / 1e3:.2f} µs, decode {statistics.median(decode_ns) / 1e3:.2f} µs, '
          f'encode + decode {statistics.median(total_ns) / 1e3:.2f} µs '
          f'(p99 {statistics.quantiles(total_ns, n=100)[98] / 1e3:.2f} µs)')


if __name__ == '__main__':
    print(f'Python {sys.version.split()[0]}')
    fuzz()
    time_telemetry_round_trip()
