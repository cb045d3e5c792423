"""rosbag2 bag folders (metadata.yaml version 9 + MCAP files) written and inspected without ROS.

What `ros2 bag info/play`, Foxglove and `rosbags` need, and how rosbag2 (Jazzy) itself writes it
(docs/toolchain.md §4, docs/prior-art.md §1):

- each `.mcap` has profile `ros2`, message encoding `cdr`, one `ros2msg` schema per type named
  `pkg/msg/Type` (the complete text of wmr_bringup.message_definitions), one channel per topic with
  metadata `offered_qos_profiles` (the v9 YAML string) and `topic_type_hash` when known, chunks
  with message indexes, statistics, summary, and a `rosbag2` metadata record (`serialized_metadata`);
- `metadata.yaml` (`rosbag2_bagfile_information`, version 9) lists the same topics with
  `offered_qos_profiles` as a YAML sequence that parses equal to the channel's string (rosbags drops
  a topic silently otherwise), the files, `custom_data` (the run description) and `ros_distro`.
  `compression_format`/`compression_mode` stay empty: MCAP chunk compression is internal to the
  storage, and those keys would make rosbag2 decompress whole files.

Crash behaviour: `flush()` ends the chunk in progress, hands the file to the OS and rewrites
metadata.yaml (atomically), so after a SIGKILL every message written before the last flush, and
every chunk completed since, can still be read (`inspect_bag` counts them); only the summary and
the messages of the unfinished chunk are missing. Pure: no rclpy.
"""
from __future__ import annotations

import os
import re
import struct
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import yaml
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

METADATA_FILE = 'metadata.yaml'
BAG_VERSION = 9
ROS_DISTRO = 'jazzy'
STORAGE_IDENTIFIER = 'mcap'
PROFILE = 'ros2'
MESSAGE_ENCODING = 'cdr'
SCHEMA_ENCODING = 'ros2msg'
LIBRARY = 'wmr_bringup.bag_writer'
DEFAULT_CHUNK_SIZE_BYTES = 1024 * 1024
COMPRESSIONS = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}

RMW_DURATION_INFINITE_NS = 9_223_372_036_854_775_807   # rmw/time.h: {sec 9223372036, nsec 854775807}
QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
            'liveliness_lease_duration', 'avoid_ros_namespace_conventions')
QOS_CHOICES = {
    'history': ('keep_last', 'keep_all', 'system_default', 'unknown'),
    'reliability': ('reliable', 'best_effort', 'system_default', 'best_available', 'unknown'),
    'durability': ('volatile', 'transient_local', 'system_default', 'best_available', 'unknown'),
    'liveliness': ('automatic', 'manual_by_topic', 'system_default', 'best_available', 'unknown'),
}
TYPE_NAME_PATTERN = re.compile(r'^[a-zA-Z][a-zA-Z0-9_]*/msg/[a-zA-Z][a-zA-Z0-9_]*$')
MCAP_TRUNCATION_ERRORS = (McapError, struct.error)   # EndOfFile is a McapError; short fixed fields: struct.error
YAML_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)   # libyaml: 6x faster, the same text


MESSAGE_RECORD = struct.Struct('<BQHIQQ')   # opcode, record length, channel id, sequence, log time, publish time
MESSAGE_FIELDS_BYTES = 22                     # the record length counts these and the data


CHUNKED_WRITER_MCAP_VERSIONS = ('1.6.0',)    # the mcap releases whose private state ChunkedWriter was tested on


class ChunkedWriter(Writer):
    """mcap's Writer with a faster add_message for chunked files: the same bytes (tested against mcap's
    own), 2-3 µs a message instead of 11-15 µs (docs/simulator.md "Fifth round"; a recorded run writes 7-11
    messages a step). It fills mcap's own statistics, chunk builder and message indexes, i.e. the private
    state of the pinned mcap (1.6.0); everything else (schemas, channels, chunks, summary) is mcap's.
    `writer_class()` picks it only with an mcap release it was tested on; with any other, mcap's Writer."""

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        chunk = self._Writer__chunk_builder
        if chunk is None:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        statistics = self._Writer__statistics
        if statistics.message_count == 0 or log_time < statistics.message_start_time:
            statistics.message_start_time = log_time
        if log_time > statistics.message_end_time:
            statistics.message_end_time = log_time
        statistics.channel_message_counts[channel_id] += 1
        statistics.message_count += 1
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        buffer = chunk.record_writer._buffer
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, buffer.tell()))
        chunk.num_messages += 1
        buffer.write(MESSAGE_RECORD.pack(Opcode.MESSAGE, MESSAGE_FIELDS_BYTES + len(data), channel_id, sequence,
                                         log_time, publish_time))
        buffer.write(data)
        self._Writer__maybe_finalize_chunk()


def writer_class(mcap_version: str | None = None) -> type[Writer]:
    """ChunkedWriter with the installed mcap (or `mcap_version`) it was tested on, else mcap's own Writer
    (setup.py does not pin mcap: a robot's pip may bring another release)."""
    installed = version('mcap') if mcap_version is None else mcap_version
    return ChunkedWriter if installed in CHUNKED_WRITER_MCAP_VERSIONS else Writer


WRITER_CLASS = writer_class()


def _dump_yaml(data) -> str:
    return yaml.dump(data, Dumper=YAML_DUMPER, sort_keys=False, default_flow_style=False)


def rmw_duration(nanoseconds: int) -> dict:
    """A duration in the rosbag2 QoS layout {sec, nsec}."""
    if not isinstance(nanoseconds, int) or nanoseconds < 0:
        raise ValueError(f'a QoS duration must be an integer number of ns >= 0, got {nanoseconds!r}')
    sec, nsec = divmod(nanoseconds, 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def qos_profile(reliability: str = 'reliable', durability: str = 'volatile', *, history: str = 'unknown',
                depth: int = 0, deadline_ns: int = RMW_DURATION_INFINITE_NS,
                lifespan_ns: int = RMW_DURATION_INFINITE_NS, liveliness: str = 'automatic',
                liveliness_lease_duration_ns: int = RMW_DURATION_INFINITE_NS,
                avoid_ros_namespace_conventions: bool = False) -> dict:
    """One offered QoS profile as rosbag2 v9 writes it (defaults: what a recorder sees of a publisher)."""
    for name, value in (('history', history), ('reliability', reliability), ('durability', durability),
                        ('liveliness', liveliness)):
        if value not in QOS_CHOICES[name]:
            raise ValueError(f'QoS {name} must be one of {QOS_CHOICES[name]}, got {value!r}')
    if not isinstance(depth, int) or depth < 0:
        raise ValueError(f'QoS depth must be an integer >= 0, got {depth!r}')
    return {'history': history, 'depth': depth, 'reliability': reliability, 'durability': durability,
            'deadline': rmw_duration(deadline_ns), 'lifespan': rmw_duration(lifespan_ns),
            'liveliness': liveliness, 'liveliness_lease_duration': rmw_duration(liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions)}


def qos_profiles_yaml(profiles: Sequence[Mapping]) -> str:
    """The channel metadata string `offered_qos_profiles`: the profiles as one YAML sequence."""
    return _dump_yaml([dict(p) for p in profiles]) if profiles else ''


def _check_qos_profiles(topic: str, profiles: Sequence[Mapping]) -> list[dict]:
    checked = []
    for profile in profiles:
        if tuple(profile) != QOS_KEYS:
            raise ValueError(f'{topic}: a QoS profile needs exactly the keys {QOS_KEYS} in that order '
                             f'(see qos_profile()), got {tuple(profile)}')
        checked.append(dict(profile))
    return checked


def parse_custom_data(entries: Iterable[str]) -> dict[str, str]:
    """custom_data from `key=value` strings (the recorder's `custom_data` parameter); the value may hold '='."""
    parsed: dict[str, str] = {}
    for entry in entries:
        key, equals, value = str(entry).partition('=')
        key = key.strip()
        if not equals or not key:
            raise ValueError(f'custom_data entries are "key=value", got {entry!r}')
        if key in parsed:
            raise ValueError(f'custom_data key {key!r} is given twice')
        parsed[key] = value
    return parsed


def _check_custom_data(custom_data: Mapping[str, str] | None) -> dict[str, str]:
    checked = dict(custom_data or {})
    for key, value in checked.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise ValueError(f'custom_data maps strings to strings, got {key!r}: {value!r}')
    return checked


@dataclass
class _Topic:
    name: str
    type_name: str
    schema_text: str
    qos_profiles: list[dict]
    type_hash: str
    message_count: int = 0
    channel_id: int = 0      # in the current file


@dataclass
class TimeSpan:
    """First and last log time of a set of messages (None until the first)."""
    start_ns: int | None = None
    end_ns: int | None = None

    def add(self, time_ns: int) -> None:
        if self.start_ns is None:
            self.start_ns = self.end_ns = time_ns
        elif time_ns > self.end_ns:
            self.end_ns = time_ns
        elif time_ns < self.start_ns:
            self.start_ns = time_ns

    def merge(self, other: TimeSpan) -> None:
        if other.start_ns is not None:
            self.add(other.start_ns)
            self.add(other.end_ns)

    @property
    def duration_ns(self) -> int:
        return 0 if self.start_ns is None else self.end_ns - self.start_ns


@dataclass
class _File:
    """One open MCAP file of the bag and what has gone into it."""
    relative_path: str
    stream: object
    writer: Writer
    schema_ids: dict[str, int] = field(default_factory=dict)
    span: TimeSpan = field(default_factory=TimeSpan)
    message_count: int = 0

    def register(self, topic: _Topic) -> None:
        if topic.type_name not in self.schema_ids:
            self.schema_ids[topic.type_name] = self.writer.register_schema(
                name=topic.type_name, encoding=SCHEMA_ENCODING, data=topic.schema_text.encode('utf-8'))
        metadata = {'offered_qos_profiles': qos_profiles_yaml(topic.qos_profiles)}
        if topic.type_hash:
            metadata['topic_type_hash'] = topic.type_hash
        topic.channel_id = self.writer.register_channel(
            topic=topic.name, message_encoding=MESSAGE_ENCODING, schema_id=self.schema_ids[topic.type_name],
            metadata=metadata)

    def file_information(self) -> dict:
        return {'path': self.relative_path, 'starting_time': {'nanoseconds_since_epoch': self.span.start_ns or 0},
                'duration': {'nanoseconds': self.span.duration_ns}, 'message_count': self.message_count}


class BagWriter:
    """Writes a rosbag2 bag folder `path` (created; an existing non-empty folder is refused).

    :param compression: chunk compression, `none` | `zstd` | `lz4`.
    :param max_file_size_bytes: start a new `<name>_<i>.mcap` once the file reaches this size
        (0: never); the split happens at a chunk boundary, and chunks are made no larger.
    :param max_file_duration_ns: start a new file once a message's log time is this far past the
        file's first one (0: never).
    :param custom_data: the run description, str -> str, stored in metadata.yaml and in each file.
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = 'zstd', max_file_size_bytes: int = 0,
                 max_file_duration_ns: int = 0, chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES,
                 custom_data: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        if compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {tuple(COMPRESSIONS)}, got {compression!r}')
        for name, value in (('max_file_size_bytes', max_file_size_bytes), ('max_file_duration_ns', max_file_duration_ns)):
            if not isinstance(value, int) or value < 0:
                raise ValueError(f'{name} must be an integer >= 0 (0: no splitting), got {value!r}')
        if not isinstance(chunk_size_bytes, int) or chunk_size_bytes <= 0:
            raise ValueError(f'chunk_size_bytes must be an integer > 0, got {chunk_size_bytes!r}')
        self.custom_data = _check_custom_data(custom_data)
        check_new_bag_folder(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.compression = compression
        self.max_file_size_bytes = max_file_size_bytes
        self.max_file_duration_ns = max_file_duration_ns
        self.chunk_size_bytes = min(chunk_size_bytes, max_file_size_bytes) if max_file_size_bytes else chunk_size_bytes
        self._topics: dict[str, _Topic] = {}
        self._closed_files: list[dict] = []
        self._closed_span = TimeSpan()
        self.message_count = 0
        self.closed = False
        self._file = self._open_file(0)
        self._write_metadata()

    # --- writing --------------------------------------------------------------------------------

    def add_topic(self, name: str, type_name: str, schema_text: str, qos_profiles: Sequence[Mapping],
                  type_hash: str | None = None) -> None:
        """Declare a topic before writing to it: type `pkg/msg/Type`, its complete ros2msg text, offered QoS."""
        self._check_open()
        if name in self._topics:
            raise ValueError(f'topic {name} is already in the bag')
        if not name.startswith('/'):
            raise ValueError(f'topic names in a bag are absolute, got {name!r}')
        if not TYPE_NAME_PATTERN.match(type_name):
            raise ValueError(f'{name}: type must be package/msg/Type (rosbags needs it), got {type_name!r}')
        if not schema_text:
            raise ValueError(f'{name}: the schema text of {type_name} is empty')
        topic = _Topic(name, type_name, schema_text, _check_qos_profiles(name, qos_profiles), type_hash or '')
        self._topics[name] = topic
        self._file.register(topic)

    def write(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None) -> None:
        """Append one CDR-serialized message of `topic`, received at `log_time_ns`."""
        entry = self._topics.get(topic)
        if entry is None:
            raise ValueError(f'topic {topic} was not added to the bag')
        if self.closed:
            raise ValueError(f'the bag {self.path} is closed')
        if self._should_split(log_time_ns):
            self._split()
        file = self._file
        file.writer.add_message(channel_id=entry.channel_id, log_time=log_time_ns, data=data,
                                publish_time=log_time_ns if publish_time_ns is None else publish_time_ns)
        file.message_count += 1
        file.span.add(log_time_ns)
        entry.message_count += 1
        self.message_count += 1

    def flush(self) -> None:
        """End the chunk in progress, pass the file to the OS and rewrite metadata.yaml (a checkpoint)."""
        self._check_open()
        self._file.writer.flush()
        self._write_metadata()

    def close(self) -> None:
        """Finish the current file (summary, statistics, indexes) and write the final metadata.yaml."""
        if self.closed:
            return
        self._finish_file()
        self.closed = True
        self._write_metadata()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # --- state ----------------------------------------------------------------------------------

    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> type of every topic added."""
        return {name: t.type_name for name, t in self._topics.items()}

    def topic_message_counts(self) -> dict[str, int]:
        return {name: t.message_count for name, t in self._topics.items()}

    @property
    def relative_file_paths(self) -> list[str]:
        current = [] if self.closed else [self._file.relative_path]
        return [f['path'] for f in self._closed_files] + current

    def bytes_written(self) -> int:
        """Bytes of every file so far (the current one as far as written, excluding its open chunk)."""
        closed = sum((self.path / f['path']).stat().st_size for f in self._closed_files)
        return closed + (0 if self.closed else self._file.stream.tell())

    def metadata(self) -> dict:
        """The `rosbag2_bagfile_information` mapping of the bag as it stands."""
        files = self._closed_files + ([] if self.closed else [self._file.file_information()])
        span = TimeSpan()
        span.merge(self._closed_span)
        if not self.closed:
            span.merge(self._file.span)
        return {
            'version': BAG_VERSION,
            'storage_identifier': STORAGE_IDENTIFIER,
            'duration': {'nanoseconds': span.duration_ns},
            'starting_time': {'nanoseconds_since_epoch': span.start_ns or 0},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': t.name, 'type': t.type_name, 'serialization_format': MESSAGE_ENCODING,
                                    'offered_qos_profiles': t.qos_profiles, 'type_description_hash': t.type_hash},
                 'message_count': t.message_count}
                for t in self._topics.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [f['path'] for f in files],
            'files': files,
            'custom_data': dict(self.custom_data),
            'ros_distro': ROS_DISTRO,
        }

    # --- files ----------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self.closed:
            raise ValueError(f'the bag {self.path} is closed')

    def _open_file(self, index: int) -> _File:
        relative_path = f'{self.path.name}_{index}.mcap'
        stream = open(self.path / relative_path, 'wb')  # closed in _finish_file
        writer = WRITER_CLASS(stream, chunk_size=self.chunk_size_bytes, compression=COMPRESSIONS[self.compression])
        writer.start(profile=PROFILE, library=LIBRARY)
        file = _File(relative_path, stream, writer)
        for topic in self._topics.values():
            file.register(topic)
        return file

    def _finish_file(self) -> None:
        file = self._file
        file.writer.add_metadata('rosbag2', {'serialized_metadata': _dump_yaml(self.metadata())})
        file.writer.finish()
        file.stream.close()
        self._closed_files.append(file.file_information())
        self._closed_span.merge(file.span)

    def _should_split(self, log_time_ns: int) -> bool:
        file = self._file
        if not file.message_count:
            return False
        if self.max_file_size_bytes and file.stream.tell() >= self.max_file_size_bytes:
            return True
        return bool(self.max_file_duration_ns) and log_time_ns - file.span.start_ns >= self.max_file_duration_ns

    def _split(self) -> None:
        self._finish_file()
        self._file = self._open_file(len(self._closed_files))
        self._write_metadata()

    def _write_metadata(self) -> None:
        """metadata.yaml replaced atomically, so a reader never sees half of one."""
        text = _dump_yaml({'rosbag2_bagfile_information': self.metadata()})
        temporary = self.path / (METADATA_FILE + '.tmp')
        temporary.write_text(text, encoding='utf-8')
        os.replace(temporary, self.path / METADATA_FILE)


def check_new_bag_folder(path: str | os.PathLike) -> None:
    """ValueError with the reason unless `path` can become a new bag folder (absent, or an empty folder)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f'bag output {path} exists and is not a folder')
    if path.is_dir() and any(path.iterdir()):
        raise ValueError(f'bag output {path} exists and is not empty; choose a new folder')
