"""Reading back a rosbag2 bag folder without ROS (docs/recording.md): `inspect_bag` counts what a bag
holds, complete or cut short by a crash (every finished chunk of a killed recorder is read);
`scan_bag` walks its channels and messages; `recover_bag` rewrites what survived into a complete bag.
Pure: no rclpy.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, InvalidMagic, RecordLengthLimitExceeded, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import Channel, Message, Schema

from wmr_bringup.bag_writer import (
    MCAP_TRUNCATION_ERRORS,
    MESSAGE_ENCODING,
    METADATA_FILE,
    SCHEMA_ENCODING,
    BagWriter,
    TimeSpan,
)


@dataclass(frozen=True)
class FileReport:
    """What could be read of one MCAP file."""
    path: Path
    size_bytes: int
    readable_bytes: int          # end of the last complete record (a chunk, an index...) read
    message_count: int           # messages of the complete chunks
    complete: bool               # the footer was reached: the file was closed cleanly
    stopped_by: str = ''         # why reading stopped before the footer ('' when complete)

    @property
    def lost_bytes(self) -> int:
        return self.size_bytes - self.readable_bytes


@dataclass(frozen=True)
class BagReport:
    """Counts per topic, time span and completeness of a bag (see inspect_bag)."""
    path: Path
    files: tuple[FileReport, ...]
    topic_types: dict[str, str]
    topic_message_counts: dict[str, int]
    start_ns: int | None
    end_ns: int | None
    metadata_message_count: int | None   # metadata.yaml's total: final after close, else the last flush
    custom_data: dict[str, str]

    @property
    def message_count(self) -> int:
        return sum(self.topic_message_counts.values())

    @property
    def truncated(self) -> bool:
        """True if a file was never closed (recorder killed, power lost) or a bag folder lacks metadata.yaml."""
        folder_without_metadata = self.path.is_dir() and self.metadata_message_count is None
        return folder_without_metadata or not all(f.complete for f in self.files)

    @property
    def duration_ns(self) -> int:
        return 0 if self.start_ns is None else self.end_ns - self.start_ns

    @property
    def readable_bytes(self) -> int:
        return sum(f.readable_bytes for f in self.files)

    @property
    def lost_bytes(self) -> int:
        return sum(f.lost_bytes for f in self.files)


def _bag_files(path: Path) -> tuple[list[Path], dict | None]:
    """The MCAP files of a bag and its metadata.yaml mapping (None if absent).

    A folder: the files metadata.yaml lists, then any other `.mcap` in it by index (one opened
    after the last checkpoint). A `.mcap` path: that file alone.
    """
    if path.is_file():
        return [path], None
    if not path.is_dir():
        raise ValueError(f'no bag at {path}')
    metadata_path = path / METADATA_FILE
    metadata = None
    listed: list[Path] = []
    if metadata_path.exists():
        metadata = yaml.safe_load(metadata_path.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
        listed = [path / name for name in metadata['relative_file_paths']]
        missing = [str(file) for file in listed if not file.exists()]
        if missing:
            raise ValueError(f'{metadata_path} lists missing files {missing}')

    def index(file: Path) -> tuple[int, str]:
        suffix = file.stem.rpartition('_')[2]
        return (int(suffix) if suffix.isdigit() else -1, file.name)

    unlisted = sorted((file for file in path.glob('*.mcap') if file not in listed), key=index)
    return listed + unlisted, metadata


MAGIC = b'\x89MCAP0\r\n'
RECORD_SIZE_LIMIT = 4 * 2**30           # mcap's StreamReader's default: a longer record is taken as corrupt
_RECORD = struct.Struct('<BQ')          # opcode, length
_MESSAGE = struct.Struct('<HIQQ')       # channel id, sequence, log time, publish time
_CHUNK = struct.Struct('<QQQII')        # start time, end time, uncompressed size, uncompressed crc, compression length
_LENGTH8 = struct.Struct('<Q')


def _read_exactly(stream, size: int) -> bytes:
    data = stream.read(size)
    if len(data) < size:
        raise EndOfFile()
    return data


def _chunk_content(body: bytes) -> bytes:
    """The records of a Chunk record's body, decompressed."""
    _, _, uncompressed_size, _, compression_length = _CHUNK.unpack_from(body)
    offset = _CHUNK.size
    compression = body[offset:offset + compression_length].decode('utf-8')
    offset += compression_length
    (data_length,) = _LENGTH8.unpack_from(body, offset)
    data = body[offset + 8:offset + 8 + data_length]
    if len(data) < data_length:
        raise EndOfFile()
    if compression == 'zstd':
        import zstandard  # noqa: PLC0415 (mcap's own optional dependencies)
        return zstandard.decompress(data, uncompressed_size)
    if compression == 'lz4':
        import lz4.frame  # noqa: PLC0415
        return lz4.frame.decompress(data)
    if compression:
        raise UnsupportedCompressionError(compression)
    return data


def _scan_file(path: Path, on_channel, on_message, wanted) -> tuple[FileReport, dict[str, int], TimeSpan]:
    """Read one MCAP front to back, up to a truncation: its report, messages per topic and log-time span.

    A chunk is handed on only once it has been read whole, so a file cut anywhere yields exactly
    the messages of its complete chunks (mcap's make_reader/SeekingReader first reads the footer and
    fails on such a file). The records are walked here rather than with mcap's StreamReader, which
    builds every record and every message field by field in Python (most of a bag analysis' time,
    docs/simulator.md "Speed"): a message is built and handed to `on_message` only when `wanted(channel)`,
    the others are only counted; the message indexes and summary records are skipped.
    """
    size = path.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    wanted_ids: set[int] = set()
    tallies: dict[int, list[int]] = {}   # channel id: [messages, first log time, last log time]
    readable = 0
    complete, stopped_by = False, ''

    def record(opcode: int, data: bytes, start: int, end: int) -> None:
        if opcode == Opcode.MESSAGE:
            channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(data, start)
            tally = tallies.get(channel_id)
            if tally is None:
                channel = channels[channel_id]   # a message of an unknown channel: KeyError, not a readable bag
                tallies[channel_id] = [1, log_time, log_time]
            else:
                tally[0] += 1
                if log_time < tally[1]:
                    tally[1] = log_time
                elif log_time > tally[2]:
                    tally[2] = log_time
            if channel_id in wanted_ids:
                on_message(channels[channel_id], Message(channel_id=channel_id, log_time=log_time,
                                                         data=data[start + _MESSAGE.size:end],
                                                         publish_time=publish_time, sequence=sequence))
        elif opcode == Opcode.SCHEMA:
            schema = Schema.read(ReadDataStream(BytesIO(data[start:end])))
            schemas[schema.id] = schema
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(ReadDataStream(BytesIO(data[start:end])))
            channels[channel.id] = channel
            on_channel(channel, schemas.get(channel.schema_id))
            if wanted(channel):
                wanted_ids.add(channel.id)
            else:
                wanted_ids.discard(channel.id)

    with open(path, 'rb') as stream:
        try:
            magic = _read_exactly(stream, len(MAGIC))
            if magic != MAGIC:
                raise InvalidMagic(magic)
            while not complete:
                opcode, length = _RECORD.unpack(_read_exactly(stream, _RECORD.size))
                if length > RECORD_SIZE_LIMIT:
                    raise RecordLengthLimitExceeded(opcode, length, RECORD_SIZE_LIMIT)
                body = _read_exactly(stream, length)
                if opcode == Opcode.CHUNK:
                    content, offset = _chunk_content(body), 0
                    while offset < len(content):
                        inner, inner_length = _RECORD.unpack_from(content, offset)
                        start = offset + _RECORD.size
                        offset = start + inner_length
                        if offset > len(content):
                            raise EndOfFile()
                        record(inner, content, start, offset)
                elif opcode in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
                    record(opcode, body, 0, length)
                complete = opcode == Opcode.FOOTER
                readable = stream.tell()
            if _read_exactly(stream, len(MAGIC)) != MAGIC:
                raise InvalidMagic(MAGIC)
            readable = stream.tell()
        except MCAP_TRUNCATION_ERRORS as error:
            stopped_by = f'{type(error).__name__} {error}'.strip() + f' after byte {readable} of {size}'
    counts: dict[str, int] = {}
    span = TimeSpan()
    for channel_id, (count, first, last) in tallies.items():
        topic = channels[channel_id].topic
        counts[topic] = counts.get(topic, 0) + count
        span.add(first)
        span.add(last)
    report = FileReport(path, size, readable, sum(counts.values()), complete, stopped_by)
    return report, counts, span


def inspect_bag(path: str | os.PathLike) -> BagReport:
    """Count what a bag folder (or a bare .mcap) holds, reading each file up to its last complete chunk.

    Works on the bag of a killed recorder: its last file has no summary, so every file is read
    linearly; the report says where reading stopped and how many bytes could not be used.
    """
    return scan_bag(path)


def recover_bag(source: str | os.PathLike, destination: str | os.PathLike, compression: str = 'zstd') -> BagReport:
    """Copy every readable message of a (killed) bag into a new, complete bag at `destination`.

    rosbags and mcap_ros2 refuse an MCAP without its summary ("File end magic is invalid"); the copy
    has one again, so every tool opens it. Topics, schemas, QoS and type hashes come from the
    channels, custom_data from the source's metadata.yaml. Returns the report of the source.
    """
    metadata = _bag_files(Path(source))[1]
    with BagWriter(destination, compression=compression, custom_data=(metadata or {}).get('custom_data')) as writer:

        def copy_channel(channel: Channel, schema: Schema | None) -> None:
            if channel.topic in writer.topics:
                return
            if schema is None or schema.encoding != SCHEMA_ENCODING or channel.message_encoding != MESSAGE_ENCODING:
                raise ValueError(f'{channel.topic}: only cdr messages with ros2msg schemas can be copied')
            profiles = yaml.safe_load(channel.metadata.get('offered_qos_profiles') or '[]') or []
            writer.add_topic(channel.topic, schema.name, schema.data.decode('utf-8'), profiles,
                             channel.metadata.get('topic_type_hash'))

        def copy_message(channel: Channel, message: Message) -> None:
            writer.write(channel.topic, message.log_time, message.data, message.publish_time)

        return scan_bag(source, copy_channel, copy_message)


def scan_bag(path: str | os.PathLike, also_on_channel=None, also_on_message=None, wanted=None) -> BagReport:
    """inspect_bag, also handing every channel `(channel, schema)` and every message `(channel, message)`
    of the channels for which `wanted(channel)` holds (all by default) to the callbacks (mcap records; a
    message's `data` is its CDR bytes): how readers of a bag see it."""
    path = Path(path)
    files, metadata = _bag_files(path)
    topic_types: dict[str, str] = {}
    counts: dict[str, int] = {}
    span = TimeSpan()

    def on_channel(channel: Channel, schema: Schema | None) -> None:
        counts.setdefault(channel.topic, 0)
        if schema is not None:
            topic_types.setdefault(channel.topic, schema.name)
        if also_on_channel is not None:
            also_on_channel(channel, schema)

    if also_on_message is None:
        wanted = lambda channel: False  # noqa: E731
    elif wanted is None:
        wanted = lambda channel: True  # noqa: E731
    reports = []
    for file in files:
        report, file_counts, file_span = _scan_file(file, on_channel, also_on_message, wanted)
        reports.append(report)
        for topic, count in file_counts.items():
            counts[topic] += count
        span.merge(file_span)
    return BagReport(path=path, files=tuple(reports), topic_types=topic_types, topic_message_counts=counts,
                     start_ns=span.start_ns, end_ns=span.end_ns,
                     metadata_message_count=None if metadata is None else metadata['message_count'],
                     custom_data=dict((metadata or {}).get('custom_data') or {}))
