"""Frame layer of the motor-board link: COBS byte stuffing, CRC-16/CCITT-FALSE, a streaming decoder.

A frame on the wire (docs/protocol.md §2) is ``COBS(header ‖ payload ‖ crc) 0x00`` where header =
protocol version (u8), message type (u8), sequence number (u16 LE), and crc = CRC-16/CCITT-FALSE
(poly 0x1021, init 0xFFFF, not reflected, xorout 0) of header ‖ payload, little-endian. COBS removes
every 0x00 from the frame, so 0x00 only ever delimits frames and the receiver resynchronises at the
next delimiter after any corruption.

Pure (no rclpy, no I/O). The hot paths do their byte work in C: ``bytes.split`` finds the
delimiters, COBS works block by block (one Python step per zero byte, not per byte) and the CRC is
``binascii.crc_hqx``, CPython's table-driven CRC-CCITT, which with init 0xFFFF is exactly
CRC-16/CCITT-FALSE (check value 0x29B1 for b"123456789"; cross-checked in test_framing.py).
"""
from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from typing import NamedTuple, Union

PROTOCOL_VERSION = 1
DELIMITER = 0x00
HEADER = struct.Struct('<BBH')  # protocol version, message type, sequence number
HEADER_LEN = HEADER.size
CRC_LEN = 2
MIN_FRAME_LEN = HEADER_LEN + CRC_LEN
MAX_FRAME_LEN = 128  # decoded bytes: header + payload + crc; a firmware receive buffer of 128 bytes
MAX_PAYLOAD_LEN = MAX_FRAME_LEN - MIN_FRAME_LEN
MAX_ENCODED_LEN = MAX_FRAME_LEN + 1  # COBS adds one byte per started 254-byte block (frames < 254 B)
SEQ_MODULO = 1 << 16
CRC_INIT = 0xFFFF
_COBS_BLOCK = 254
_CODE_BYTES = tuple(bytes([code]) for code in range(256))

BytesLike = Union[bytes, bytearray, memoryview]


def crc16_ccitt_false(data: BytesLike, crc: int = CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE of data; pass a previous result as crc to continue over several pieces."""
    return binascii.crc_hqx(data, crc)


def cobs_encode(data: BytesLike) -> bytes:
    """COBS-encode data (Cheshire & Baker, minimal form): the result contains no 0x00 byte.

    Each run of non-zero bytes becomes (length + 1, run); runs of 254 or more are cut into full
    blocks with code 0xFF, which imply no zero after them.
    """
    blocks = bytes(data).split(b'\x00')
    out = []
    for block in blocks:
        while len(block) >= _COBS_BLOCK:
            out.append(b'\xff' + block[:_COBS_BLOCK])
            block = block[_COBS_BLOCK:]
        out.append(_CODE_BYTES[len(block) + 1] + block)
    if blocks[-1] and len(blocks[-1]) % _COBS_BLOCK == 0:
        out.pop()  # the data ends with a full block: no zero follows it, so no final code byte
    return b''.join(out)


def _cobs_decode_or_none(data: BytesLike) -> bytes | None:
    """Decode COBS, or None when data is not valid COBS (a code of 0 or one pointing past the end).

    Works in place: every code byte is where the decoded data has a zero (the first one excepted),
    so the codes are overwritten with zeros and the first byte dropped. A code after a full block
    (0xFF) stands for no zero and is removed instead.
    """
    buffer = bytearray(data)
    position, end, previous_code = 0, len(buffer), 0
    after_full_blocks = []
    while position < end:
        code = buffer[position]
        if code == 0:
            return None
        if previous_code == 0xFF:
            after_full_blocks.append(position)
        buffer[position] = 0
        position += code
        previous_code = code
    if position != end:
        return None
    for position in reversed(after_full_blocks):
        del buffer[position]
    return bytes(memoryview(buffer)[1:])


def cobs_decode(data: BytesLike) -> bytes:
    """Inverse of cobs_encode (no delimiter in data); ValueError if data is not valid COBS."""
    if not data:
        raise ValueError('COBS: empty input (an encoded frame has at least one code byte)')
    if DELIMITER in data:
        raise ValueError('COBS: input contains a 0x00 byte')
    decoded = _cobs_decode_or_none(data)
    if decoded is None:
        raise ValueError('COBS: a code byte points past the end of the input')
    return decoded


class Frame(NamedTuple):
    """One CRC-valid frame as received: header fields and the raw payload."""

    version: int
    msg_type: int
    seq: int
    payload: bytes


def encode_frame(msg_type: int, seq: int, payload: BytesLike = b'', version: int = PROTOCOL_VERSION) -> bytes:
    """The wire bytes of one frame, including the trailing 0x00 delimiter (docs/protocol.md §2)."""
    if not 0 <= msg_type <= 0xFF:
        raise ValueError(f'message type must be a u8, got {msg_type!r}')
    if not 0 <= seq < SEQ_MODULO:
        raise ValueError(f'sequence number must be a u16, got {seq!r}')
    if not 0 <= version <= 0xFF:
        raise ValueError(f'protocol version must be a u8, got {version!r}')
    if len(payload) > MAX_PAYLOAD_LEN:
        raise ValueError(f'payload of {len(payload)} bytes exceeds the maximum of {MAX_PAYLOAD_LEN}')
    body = HEADER.pack(version, msg_type, seq) + bytes(payload)
    return cobs_encode(body + crc16_ccitt_false(body).to_bytes(2, 'little')) + b'\x00'


@dataclass
class DecoderCounters:
    """What a FrameDecoder has seen; counters only grow (reset() keeps them)."""

    bytes: int = 0            # bytes fed
    frames: int = 0           # CRC-valid frames returned
    crc_errors: int = 0       # well-formed COBS whose CRC does not match
    framing_errors: int = 0   # bad COBS, oversize (> MAX_ENCODED_LEN before a delimiter) or too short
    sequence_gaps: int = 0    # frames whose seq is not the previous one + 1 (mod 2^16)


class FrameDecoder:
    """Streaming decoder: feed it byte chunks of any size, get the CRC-valid frames they complete.

    Never raises on any input. Empty frames (consecutive delimiters) are ignored, so a sender may
    put a 0x00 in front of a frame to end whatever garbage preceded it. A piece that grows beyond
    MAX_ENCODED_LEN without a delimiter is counted once and discarded up to the next delimiter, so
    memory stays bounded whatever arrives.
    """

    def __init__(self) -> None:
        self.counters = DecoderCounters()
        self._pending = bytearray()
        self._discarding = False
        self._last_seq: int | None = None

    def reset(self) -> None:
        """Forget the partial frame and the sequence history (after a reconnect); keep the counters."""
        self._pending.clear()
        self._discarding = False
        self._last_seq = None

    def feed(self, data: BytesLike) -> list[Frame]:
        """Consume data; return the frames whose final delimiter it contains, in order."""
        if not isinstance(data, (bytes, bytearray)):
            data = bytes(data)
        self.counters.bytes += len(data)
        last_delimiter = data.rfind(DELIMITER)
        if last_delimiter < 0:
            self._keep_tail(data)
            return []
        if self._pending:
            self._pending += data[:last_delimiter]
            complete = bytes(self._pending)
            self._pending.clear()
        else:
            complete = data[:last_delimiter]
        pieces = complete.split(b'\x00')
        if self._discarding:
            del pieces[0]  # the tail of an oversize piece, already counted
            self._discarding = False
        frames = [frame for frame in map(self._decode_piece, pieces) if frame is not None]
        self._keep_tail(data[last_delimiter + 1:])
        return frames

    def _keep_tail(self, tail: BytesLike) -> None:
        if self._discarding or not tail:
            return
        self._pending += tail
        if len(self._pending) > MAX_ENCODED_LEN:
            self.counters.framing_errors += 1
            self._pending.clear()
            self._discarding = True

    def _decode_piece(self, piece: bytes) -> Frame | None:
        if not piece:
            return None
        counters = self.counters
        if not MIN_FRAME_LEN < len(piece) <= MAX_ENCODED_LEN:
            counters.framing_errors += 1
            return None
        raw = _cobs_decode_or_none(piece)
        if raw is None or len(raw) < MIN_FRAME_LEN:
            counters.framing_errors += 1
            return None
        if binascii.crc_hqx(raw[:-CRC_LEN], CRC_INIT) != raw[-2] | raw[-1] << 8:
            counters.crc_errors += 1
            return None
        version, msg_type, seq = HEADER.unpack_from(raw)
        if self._last_seq is not None and seq != (self._last_seq + 1) % SEQ_MODULO:
            counters.sequence_gaps += 1
        self._last_seq = seq
        counters.frames += 1
        return Frame(version, msg_type, seq, raw[HEADER_LEN:-CRC_LEN])
