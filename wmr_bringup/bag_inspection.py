"""Reading back a rosbag2 bag folder without ROS (docs/recording.md): `inspect_bag` counts what a bag
holds, complete or cut short by a crash (every finished chunk of a killed recorder is read);
`scan_bag` walks its channels and messages; `recover_bag` rewrites what survived into a complete bag.
Pure: no rclpy.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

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


def _scan_file(path: Path, on_channel, on_message) -> FileReport:
    """Read one MCAP front to back with mcap's non-seeking StreamReader, up to a truncation.

    A chunk is handed on only once it has been read whole, so a file cut anywhere yields exactly
    the messages of its complete chunks. (mcap's make_reader/SeekingReader first reads the footer
    and fails on such a file; its NonSeekingReader yields the complete chunks, then raises.)
    """
    size = path.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    readable = message_count = 0
    complete, stopped_by = False, ''
    with open(path, 'rb') as stream:
        try:
            for record in StreamReader(stream, emit_chunks=True).records:
                for inner in breakup_chunk(record) if isinstance(record, Chunk) else (record,):
                    if isinstance(inner, Schema):
                        schemas[inner.id] = inner
                    elif isinstance(inner, Channel):
                        channels[inner.id] = inner
                        on_channel(inner, schemas.get(inner.schema_id))
                    elif isinstance(inner, Message):
                        on_message(channels[inner.channel_id], inner)
                        message_count += 1
                complete = complete or isinstance(record, Footer)
                readable = stream.tell()
            readable = stream.tell()
        except MCAP_TRUNCATION_ERRORS as error:
            stopped_by = f'{type(error).__name__} {error}'.strip() + f' after byte {readable} of {size}'
    return FileReport(path, size, readable, message_count, complete, stopped_by)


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


def scan_bag(path: str | os.PathLike, also_on_channel=None, also_on_message=None) -> BagReport:
    """inspect_bag, also handing every channel `(channel, schema)` and message `(channel, message)` to
    the callbacks (mcap records; a message's `data` is its CDR bytes): how readers of a bag see it."""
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

    def on_message(channel: Channel, message: Message) -> None:
        counts[channel.topic] += 1
        span.add(message.log_time)
        if also_on_message is not None:
            also_on_message(channel, message)

    reports = tuple(_scan_file(file, on_channel, on_message) for file in files)
    return BagReport(path=path, files=reports, topic_types=topic_types, topic_message_counts=counts,
                     start_ns=span.start_ns, end_ns=span.end_ns,
                     metadata_message_count=None if metadata is None else metadata['message_count'],
                     custom_data=dict((metadata or {}).get('custom_data') or {}))
