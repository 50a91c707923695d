"""rosbag2 ``metadata.yaml`` (Jazzy, metadata version 9): build, write, read.

Layout (``rosbag2_storage/yaml.hpp``), all times integer ns::

    rosbag2_bagfile_information:
      version: 9
      storage_identifier: mcap
      duration: {nanoseconds}
      starting_time: {nanoseconds_since_epoch}
      message_count
      topics_with_message_count: [{topic_metadata: {name, type, serialization_format,
                                   offered_qos_profiles: [...], type_description_hash},
                                   message_count}]
      compression_format: ""      # MCAP chunk compression is internal to the storage
      compression_mode: ""
      relative_file_paths: [<name>_0.mcap]
      files: [{path, starting_time: {nanoseconds_since_epoch}, duration: {nanoseconds},
               message_count}]
      custom_data: {str: str} or ~
      ros_distro: jazzy

The same mapping without the top-level key is what rosbag2 stores in the MCAP metadata record
``rosbag2`` under ``serialized_metadata``. Pure module: it must not import rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path
from typing import Any, Dict, Iterable, Mapping, Optional

import yaml

from servo_sim.bag._yaml import dump_yaml
from servo_sim.bag.qos import qos_profile_dicts
from servo_sim.errors import BagError

__all__ = ['METADATA_FILE', 'METADATA_VERSION', 'ROOT_KEY', 'TopicInfo', 'build_metadata',
           'metadata_yaml', 'read_metadata_file', 'serialized_metadata', 'write_metadata_file']

METADATA_FILE = 'metadata.yaml'
METADATA_VERSION = 9
ROOT_KEY = 'rosbag2_bagfile_information'
ROS_DISTRO = 'jazzy'
STORAGE_ID = 'mcap'


@dataclass(frozen=True)
class TopicInfo:
    """One recorded topic: name, ``pkg/msg/Type``, count and rosbag2 topic metadata.

    ``offered_qos_profiles`` is the serialized YAML string of the MCAP channel metadata.
    """

    name: str
    msgtype: str
    message_count: int = 0
    serialization_format: str = 'cdr'
    offered_qos_profiles: str = ''
    type_description_hash: str = ''


def _qos_list(text: str, *, strict: bool) -> list:
    """Return the v9 list of QoS mappings of a serialized string ([] if lenient and bad)."""
    try:
        return qos_profile_dicts(text)
    except BagError:
        if strict:
            raise
        return []


def build_metadata(*, file_name: str, topics: Iterable[TopicInfo], start_ns: Optional[int],
                   end_ns: Optional[int], custom_data: Optional[Mapping[str, str]] = None,
                   strict_qos: bool = True) -> Dict[str, Any]:
    """Return the rosbag2 BagMetadata mapping (the part under ``rosbag2_bagfile_information``).

    ``start_ns``/``end_ns`` are the first and last log times (None when there are no
    messages: both times are then 0).
    """
    topics = list(topics)
    start = start_ns if start_ns is not None else 0
    duration = max(0, end_ns - start) if end_ns is not None else 0
    count = sum(t.message_count for t in topics)
    return {
        'version': METADATA_VERSION,
        'storage_identifier': STORAGE_ID,
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': t.name,
                    'type': t.msgtype,
                    'serialization_format': t.serialization_format,
                    'offered_qos_profiles': _qos_list(t.offered_qos_profiles, strict=strict_qos),
                    'type_description_hash': t.type_description_hash,
                },
                'message_count': t.message_count,
            }
            for t in topics
        ],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{
            'path': file_name,
            'starting_time': {'nanoseconds_since_epoch': start},
            'duration': {'nanoseconds': duration},
            'message_count': count,
        }],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ROS_DISTRO,
    }


def serialized_metadata(info: Mapping[str, Any]) -> str:
    """Return ``info`` as the YAML rosbag2 stores in MCAP metadata ``rosbag2``."""
    return dump_yaml(info)


def metadata_yaml(info: Mapping[str, Any]) -> str:
    """Return the text of ``metadata.yaml`` for ``info``."""
    return f'{ROOT_KEY}:\n' + dump_yaml(info, indent=2)


def write_metadata_file(bag_dir: Path, info: Mapping[str, Any]) -> Path:
    """Write ``bag_dir/metadata.yaml`` atomically (temp file + rename); return its path."""
    path = Path(bag_dir) / METADATA_FILE
    tmp = path.with_name(f'.{METADATA_FILE}.tmp')
    try:
        tmp.write_text(metadata_yaml(info), encoding='utf-8')
        os.replace(tmp, path)
    except OSError as err:
        raise BagError(f'{path}: cannot write metadata: {err.strerror or err}') from err
    return path


def read_metadata_file(bag_dir: Path) -> Dict[str, Any]:
    """Read and check ``bag_dir/metadata.yaml``; return the mapping under the root key."""
    path = Path(bag_dir) / METADATA_FILE
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except FileNotFoundError as err:
        raise BagError(f'{path}: no such file (run reindex to rebuild it)') from err
    except (OSError, UnicodeDecodeError) as err:
        raise BagError(f'{path}: cannot read metadata: {err}') from err
    except yaml.YAMLError as err:
        raise BagError(f'{path}: not valid YAML: {" ".join(str(err).split())}') from err
    info = data.get(ROOT_KEY) if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'{path}: not rosbag2 metadata (no {ROOT_KEY} mapping)')
    for key in ('version', 'storage_identifier', 'topics_with_message_count',
                'relative_file_paths'):
        if key not in info:
            raise BagError(f'{path}: rosbag2 metadata lacks {key!r}')
    return info
