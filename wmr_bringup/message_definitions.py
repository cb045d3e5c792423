"""Complete `ros2msg` message definitions: the schema text of a rosbag2 MCAP channel.

The text is built exactly as rosbag2 (Jazzy) builds it in rosbag2_cpp's
LocalMessageDefinitionSource, so a bag of ours carries the same schemas as one from `ros2 bag record`
(docs/toolchain.md §4, docs/prior-art.md §1):

- the root type's .msg text comes first, with no delimiter;
- the field types of a text are found with rosbag2's regex, primitives skipped, bare names qualified
  with the package of the text (`Pose` inside geometry_msgs is `geometry_msgs/Pose`), and visited in
  sorted order (std::set), depth first, each type once;
- each dependency is appended as "\\n" + 80 "=" + "\\nMSG: " + name as written in the referencing
  .msg (e.g. `geometry_msgs/PoseWithCovariance`) + "\\n" + its .msg text.

Two sources of .msg text: the installed `<prefix>/share/<pkg>/msg/<Type>.msg` files, and the
`type_sources` of a `type_description_interfaces/srv/GetTypeDescription` response (every rclpy node
serves `~/get_type_description`), for types whose files are not installed here. Pure: no rclpy.
"""
from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import Callable, Iterable

# rosbag2_cpp local_message_definition_source.cpp: MSG_FIELD_TYPE_REGEX and PRIMITIVE_TYPES
FIELD_TYPE_PATTERN = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
PRIMITIVE_TYPES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                             'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'})
# ... PACKAGE_TYPENAME_REGEX: `pkg/Type` or `pkg/msg/Type`
TYPE_NAME_PATTERN = re.compile(r'^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$')
DELIMITER = '=' * 80
MAX_RECURSION_DEPTH = 50   # ROSBAG2_CPP_LOCAL_MESSAGE_DEFINITION_SOURCE_MAX_RECURSION_DEPTH
SCHEMA_ENCODING = 'ros2msg'

MsgLoader = Callable[[str, str], str]   # (package, type) -> .msg text; raises DefinitionNotFoundError


class DefinitionNotFoundError(LookupError):
    """No .msg text for a type (or one of its dependencies) in the source asked."""


def split_type_name(type_name: str) -> tuple[str, str]:
    """(`package`, `Type`) of `package/msg/Type` or `package/Type`; ValueError for anything else."""
    match = TYPE_NAME_PATTERN.match(type_name)
    if match is None:
        raise ValueError(f'{type_name!r} is not a message type name (package/msg/Type)')
    return match.group(1), match.group(2)


def field_type_dependencies(msg_text: str, package: str) -> list[str]:
    """Non-primitive field types of one .msg text, package-qualified, in sorted (std::set) order."""
    found = set()
    for match in FIELD_TYPE_PATTERN.finditer(msg_text):
        name = match.group(1)
        if name in PRIMITIVE_TYPES:
            continue
        found.add(name if '/' in name else f'{package}/{name}')
    return sorted(found)


def full_definition(type_name: str, load: MsgLoader) -> str:
    """The complete ros2msg schema text of `type_name` (e.g. `nav_msgs/msg/Odometry`), texts from `load`."""
    seen: set[str] = set()

    def append_recursive(name: str, depth: int) -> str:
        if depth <= 0:
            raise ValueError(f'reached the maximum depth {MAX_RECURSION_DEPTH} resolving {type_name}')
        package, short_name = split_type_name(name)
        text = load(package, short_name)
        parts = [text]
        for dependency in field_type_dependencies(text, package):
            if dependency not in seen:
                seen.add(dependency)
                parts.append(f'\n{DELIMITER}\nMSG: {dependency}\n')
                parts.append(append_recursive(dependency, depth - 1))
        return ''.join(parts)

    return append_recursive(type_name, MAX_RECURSION_DEPTH)


def share_directory(package: str) -> Path:
    """The share directory of an installed package: the ament index (AMENT_PREFIX_PATH), else sys.prefix/share.

    The PyPI ROS wheels install every interface package under the venv's share/ and do not set
    AMENT_PREFIX_PATH (docs/toolchain.md §1), hence the fallback.
    """
    if os.environ.get('AMENT_PREFIX_PATH'):
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            return Path(get_package_share_directory(package, print_warning=False))
        except PackageNotFoundError:
            pass
    return Path(sys.prefix) / 'share' / package


def load_from_share(package: str, short_name: str) -> str:
    """The installed `<share>/<package>/msg/<Type>.msg` text (a MsgLoader)."""
    path = share_directory(package) / 'msg' / f'{short_name}.msg'
    try:
        return path.read_text(encoding='utf-8')
    except OSError:
        raise DefinitionNotFoundError(f'no {path} for {package}/msg/{short_name}') from None


def definition_from_share(type_name: str) -> str:
    """The complete schema text of `type_name` from the installed .msg files."""
    return full_definition(type_name, load_from_share)


def loader_from_type_sources(type_sources: Iterable[tuple[str, str, str]]) -> MsgLoader:
    """A MsgLoader over GetTypeDescription `type_sources` given as (type_name, encoding, raw_file_contents).

    rosidl embeds each source as its lines joined by "\\n", which drops the file's final newline;
    it is put back, so the text equals the installed file for every file that ends in one newline
    (all but two of the 156 .msg files here: std_msgs/Empty is empty, sensor_msgs/MagneticField has
    no final newline, a difference of one trailing character).
    """
    texts = {}
    for name, encoding, contents in type_sources:
        if encoding == 'msg':
            texts[split_type_name(name)] = contents + '\n' if contents else ''

    def load(package: str, short_name: str) -> str:
        try:
            return texts[(package, short_name)]
        except KeyError:
            raise DefinitionNotFoundError(f'the type sources lack the .msg of {package}/msg/{short_name}') from None

    return load


def definition_from_type_sources(type_name: str, type_sources: Iterable[tuple[str, str, str]]) -> str:
    """The complete schema text of `type_name` from a GetTypeDescription response's type_sources."""
    return full_definition(type_name, loader_from_type_sources(type_sources))
