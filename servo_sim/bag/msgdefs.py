"""ROS 2 message definitions (MCAP schema data) and type hashes, as rosbag2 records them.

The schema ``data`` of a channel in a rosbag2 MCAP file is the root type's ``.msg`` text
followed, for each nested type (depth first, each once, sorted per level), by a line of 80
``=``, a line ``MSG: pkg/Type`` and that type's text -- the layout of rosbag2's mcap storage
plugin (``message_definition_cache.cpp``) and of mcap-ros2-support. The schema name is
``pkg/msg/Type`` and its encoding ``ros2msg``.

The ``.msg`` files are read from the installed share directories (through
``ament_index_python`` when AMENT_PREFIX_PATH is set, else ``<sys.prefix>/share``); the types
servo_sim records have an embedded fallback copy. Pure module: it must not import rclpy.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path
import re
import sys
from typing import Iterator, List, Optional, Set

from servo_sim.bag._embedded_msgs import MSG_TEXTS, TYPE_HASHES
from servo_sim.errors import BagError

__all__ = ['SCHEMA_ENCODING', 'message_definition', 'message_text', 'normalize_type',
           'type_description_hash']

SCHEMA_ENCODING = 'ros2msg'
DELIMITER = '=' * 80 + '\n'

_TYPE_RE = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
# Field types in a .msg text: "pkg/Type" in "pkg/Type[] name" (rosbag2's MSG_FIELD_TYPE_REGEX).
_FIELD_TYPE_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string'))
_MAX_DEPTH = 50


def normalize_type(name: str) -> str:
    """Return ``pkg/msg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``; BagError if malformed."""
    match = _TYPE_RE.match(name)
    if match is None:
        raise BagError(f'message type {name!r} is not of the form pkg/msg/Type')
    return f'{match[1]}/{match[2] or "msg"}/{match[3]}'


def _share_dirs(package: str) -> Iterator[Path]:
    """Yield candidate share directories of ``package``, most specific first."""
    try:
        from ament_index_python.packages import get_package_share_directory
        yield Path(get_package_share_directory(package))
    except Exception:  # not installed, AMENT_PREFIX_PATH unset, or no such package
        pass
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            yield Path(prefix) / 'share' / package
    for prefix in dict.fromkeys((sys.prefix, sys.base_prefix)):
        yield Path(prefix) / 'share' / package


def _find_file(msgtype: str, suffix: str) -> Optional[Path]:
    """Return the installed ``share/<pkg>/<ns>/<Type><suffix>`` of ``msgtype``, if any."""
    package, namespace, type_name = msgtype.split('/')
    for share in _share_dirs(package):
        path = share / namespace / f'{type_name}{suffix}'
        if path.is_file():
            return path
    return None


@functools.lru_cache(maxsize=None)
def message_text(msgtype: str) -> str:
    """Return the ``.msg`` text of one type (installed file, else embedded copy)."""
    msgtype = normalize_type(msgtype)
    path = _find_file(msgtype, '.msg')
    if path is not None:
        try:
            return path.read_text(encoding='utf-8')
        except (OSError, UnicodeDecodeError) as err:
            raise BagError(f'{path}: cannot read message definition: {err}') from err
    try:
        return MSG_TEXTS[msgtype]
    except KeyError as err:
        raise BagError(f'no message definition found for {msgtype} (no share/'
                       f'{msgtype.split("/")[0]}/msg/{msgtype.split("/")[2]}.msg installed)') \
            from err


def _dependencies(text: str, package: str) -> List[str]:
    """Return the sorted nested types (``pkg/Type``) a .msg text uses."""
    deps: Set[str] = set()
    for match in _FIELD_TYPE_RE.finditer(text):
        field_type = match[1]
        if field_type in _PRIMITIVES:
            continue
        deps.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def message_definition(msgtype: str) -> str:
    """Return the full rosbag2 message definition (schema data) of ``msgtype``."""
    root = normalize_type(msgtype)
    seen: Set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f'message definition of {root} nests deeper than {_MAX_DEPTH}')
        text = message_text(name)
        out = [text]
        for dep in _dependencies(text, name.split('/')[0]):
            if dep not in seen:
                seen.add(dep)
                out += ['\n', DELIMITER, f'MSG: {dep}\n', append(normalize_type(dep), depth - 1)]
        return ''.join(out)

    return append(root, _MAX_DEPTH)


@functools.lru_cache(maxsize=None)
def type_description_hash(msgtype: str) -> str:
    """Return the RIHS01 type hash of ``msgtype`` (from its installed .json), or ''."""
    msgtype = normalize_type(msgtype)
    path = _find_file(msgtype, '.json')
    if path is not None:
        try:
            for entry in json.loads(path.read_text(encoding='utf-8'))['type_hashes']:
                if entry['type_name'] == msgtype:
                    return str(entry['hash_string'])
        except (OSError, ValueError, KeyError, TypeError):
            pass
    return TYPE_HASHES.get(msgtype, '')
