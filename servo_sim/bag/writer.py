"""BagWriter: a rosbag2 (Jazzy) bag directory with one MCAP file, written without ROS.

``BagWriter(path)`` creates ``path/`` holding ``<name>_0.mcap`` (profile ``ros2``, one
``ros2msg`` schema per type, channels with ``cdr`` encoding and rosbag2's channel metadata
``offered_qos_profiles`` / ``topic_type_hash``) and, on ``finish()``, the MCAP metadata record
``rosbag2`` (``serialized_metadata``) and ``metadata.yaml`` (version 9).

Crash safety (chunk/flush policy): messages go into an in-memory MCAP chunk that is written
and flushed to the OS when it holds ``chunk_messages`` messages or ``chunk_size`` bytes
(uncompressed), whichever comes first. After a SIGKILL only the messages of that one open
chunk are lost (at most ``chunk_messages``); everything before is in the file and readable
by BagReader and ``reindex``. Schema and Channel records travel in the chunks, as with the
mcap library's writer; ``flush()`` closes the open chunk on demand (e.g. from a timer when
traffic pauses), also one that holds only such records, so the topics added before it
survive a SIGKILL even before the first message. The ``metadata`` and ``custom_data``
records are written and flushed at creation, so a killed bag still carries the
configuration that produced it.

Disk trouble (no space left, an I/O error): the file is written unbuffered, and a write
that fails ends the bag at once: the file is cut after its last flushed chunk and closed
with a Footer without summary (valid MCAP, read by scanning), and metadata.yaml lists what
that part holds, so the bag stays readable (mcap library, rosbags, BagReader); the BagError
raised says so.  To have room for that ending, the writer keeps :data:`RESERVE_BYTES`
allocated in the bag directory (:data:`RESERVE_FILE`) while it writes and frees them first.
Not thread-safe. Pure module: it must not import rclpy.
"""

from __future__ import annotations

import errno
from importlib.metadata import PackageNotFoundError, version
import os
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Dict, Iterable, List, Mapping, Optional, Tuple, Type, Union

from servo_sim.bag.mcap_file import close_damaged, McapFileWriter
from servo_sim.bag.metadata import (
    build_metadata, METADATA_FILE, serialized_metadata, TopicInfo, write_metadata_file)
from servo_sim.bag.msgdefs import (
    message_definition, normalize_type, SCHEMA_ENCODING, type_description_hash)
from servo_sim.bag.qos import parse_qos_profiles, ProfilesLike, qos_profiles_yaml
from servo_sim.errors import BagError, BagExistsError

__all__ = ['BagWriter', 'CUSTOM_DATA_RECORD', 'DEFAULT_CHUNK_MESSAGES', 'DEFAULT_CHUNK_SIZE',
           'DERIVED_FILES', 'ROSBAG2_RECORD', 'existing_bag', 'remove_bag']

RESERVE_FILE = '.servo_sim_reserve'
"""Space held in the bag directory while writing, freed to end the bag on a full disk."""
RESERVE_BYTES = 256 * 1024
"""Size of RESERVE_FILE: the Footer and metadata.yaml of the bag need a few KiB of it."""
DEFAULT_CHUNK_SIZE = 64 * 1024
"""Chunk size limit in bytes of uncompressed records (rosbag2's default is 768 KiB)."""
DEFAULT_CHUNK_MESSAGES = 100
"""Messages per chunk: the most a SIGKILL of the writer can lose."""
ROSBAG2_RECORD = 'rosbag2'
"""MCAP metadata record rosbag2 writes on close (key ``serialized_metadata``)."""
CUSTOM_DATA_RECORD = 'servo_sim.custom_data'
"""MCAP metadata record holding the initial custom_data (read back by reindex after a kill)."""
_U64_MAX = 2 ** 64 - 1
_COMPRESSION = {'zstd': 'zstd', 'lz4': 'lz4', 'none': ''}

try:
    _VERSION = version('servo_sim')
except PackageNotFoundError:
    _VERSION = '0.1.0'
LIBRARY = f'servo_sim/{_VERSION}'


def _str_map(mapping: Mapping[str, str], what: str) -> Dict[str, str]:
    """Return ``mapping`` as a dict of str -> str; BagError naming ``what`` otherwise."""
    out = dict(mapping)
    for key, value in out.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise BagError(f'{what} must map str to str, got {key!r}: {value!r}')
    return out


#: files the runner and ``report`` derive from a bag, written beside it: replacing the bag
#: removes them too, so nothing describes a run that no longer exists
DERIVED_FILES = ('metrics.json', 'response.png', 'params.yaml')


def existing_bag(path: Union[str, Path]) -> Optional[Path]:
    """The first file of a bag already in directory ``path`` (metadata.yaml or an .mcap
    file), or None."""
    path = Path(path)
    if not path.is_dir():
        return None
    return next((p for p in sorted(path.iterdir())
                 if p.name == METADATA_FILE or p.suffix == '.mcap'), None)


def remove_bag(path: Union[str, Path], *, overwrite: bool,
               keep: Iterable[Union[str, Path]] = ()) -> None:
    """Make directory ``path`` ready for a new bag: BagExistsError (one line naming the path)
    if it holds one and not ``overwrite``; with ``overwrite`` remove the bag and the files
    derived from it (:data:`DERIVED_FILES`), except those in ``keep``."""
    path = Path(path)
    found = existing_bag(path)
    if found is None:
        return
    if not overwrite:
        raise BagExistsError(f'{path}: already holds a bag ({found.name}); nothing was written. '
                             f'Choose another directory, or replace it with --overwrite '
                             f'(nodes and launch: overwrite:=true)')
    kept = {Path(k).absolute() for k in keep}
    try:
        for old in sorted(path.iterdir()):
            if (old.name in (METADATA_FILE, RESERVE_FILE) or old.suffix == '.mcap'
                    or old.name in DERIVED_FILES) and old.absolute() not in kept:
                old.unlink()
    except OSError as err:
        raise BagError(f'{path}: cannot replace the bag: {err.strerror or err}') from err


class BagWriter:
    """Write a rosbag2 bag directory (metadata v9 + one MCAP file); a context manager.

    ``path`` is the bag directory (created; it must not already hold a bag unless
    ``overwrite``, which also removes the files derived from the old one, except ``keep``:
    :func:`remove_bag`). ``compression``: ``'zstd'``, ``'lz4'`` or ``'none'`` (MCAP chunk
    compression). ``chunk_size`` (bytes) and ``chunk_messages`` bound an open chunk, i.e. what
    a kill can lose. ``custom_data`` goes to metadata.yaml's custom_data; ``metadata`` maps
    MCAP metadata record names to str -> str mappings (e.g. the full configuration).
    """

    def __init__(self, path: Union[str, Path], *, compression: str = 'zstd',
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 chunk_messages: int = DEFAULT_CHUNK_MESSAGES,
                 custom_data: Optional[Mapping[str, str]] = None,
                 metadata: Optional[Mapping[str, Mapping[str, str]]] = None,
                 overwrite: bool = False, keep: Iterable[Union[str, Path]] = ()) -> None:
        self.path = Path(path)
        self.mcap_path = self.path / f'{self.path.name}_0.mcap'
        if compression not in _COMPRESSION:
            raise BagError(f'{self.path}: compression {compression!r} is not one of '
                           f'{", ".join(_COMPRESSION)}')
        if not isinstance(chunk_size, int) or chunk_size < 1:
            raise BagError(f'{self.path}: chunk_size {chunk_size!r} must be an int >= 1')
        if not isinstance(chunk_messages, int) or chunk_messages < 1:
            raise BagError(f'{self.path}: chunk_messages {chunk_messages!r} must be an int >= 1')
        self._custom_data = _str_map(custom_data or {}, 'custom_data')
        records = {str(name): _str_map(value, f'metadata[{name!r}]')
                   for name, value in (metadata or {}).items()}
        if ROSBAG2_RECORD in records:
            raise BagError(f'{self.path}: metadata record name {ROSBAG2_RECORD!r} is reserved')
        self._file = self._create(overwrite, keep)
        self._mcap = McapFileWriter(self._file, chunk_size=chunk_size,
                                    chunk_messages=chunk_messages,
                                    compression=_COMPRESSION[compression])
        self._schemas: Dict[str, int] = {}
        self._topic_ids: Dict[str, int] = {}
        self._topics: Dict[int, TopicInfo] = {}
        self._sent: Dict[int, int] = {}  # channel id -> messages written (empty once finished)
        self._add_messages = self._mcap.add_messages
        self._info: Optional[Dict[str, Any]] = None
        try:
            self._mcap.start(profile='ros2', library=LIBRARY)
            for name, value in records.items():
                self._mcap.add_metadata(name, value)
            if self._custom_data:
                self._mcap.add_metadata(CUSTOM_DATA_RECORD, dict(self._custom_data))
        except OSError as err:
            self._file.close()
            self._free_reserve()
            raise BagError(f'{self.mcap_path}: cannot write: {err.strerror or err}') from err

    def _create(self, overwrite: bool, keep: Iterable[Union[str, Path]]) -> IO[bytes]:
        """Create the bag directory and open the MCAP file exclusively."""
        remove_bag(self.path, overwrite=overwrite, keep=keep)
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self._reserve_space()
            return open(self.mcap_path, 'xb', buffering=0)
        except OSError as err:
            self._free_reserve()
            raise BagError(f'{self.path}: cannot create bag: {err.strerror or err}') from err

    def _reserve_space(self) -> None:
        """Allocate RESERVE_BYTES in RESERVE_FILE (real blocks, not a sparse file)."""
        with open(self.path / RESERVE_FILE, 'wb') as fh:
            try:
                os.posix_fallocate(fh.fileno(), 0, RESERVE_BYTES)
            except OSError as err:
                if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                    raise
                fh.write(bytes(RESERVE_BYTES))   # a file system without fallocate
                fh.flush()
                os.fsync(fh.fileno())

    def _free_reserve(self) -> None:
        try:
            (self.path / RESERVE_FILE).unlink(missing_ok=True)
        except OSError:
            pass   # a directory that became unwritable: the reserve stays (remove_bag)

    def _damaged(self, err: OSError, doing: str = 'write') -> BagError:
        """End the bag after a failed write (see the module docstring); the BagError to
        raise, one line saying what the bag now holds."""
        why = err.strerror or str(err)
        where = f'{self.mcap_path}: cannot {doing}: {why}'
        if self._info is not None:
            return BagError(where)
        position, counts, _, start, end = self._mcap.durable
        self._sent.clear()
        self._free_reserve()
        topics = [TopicInfo(t.name, t.msgtype, counts.get(cid, 0), t.serialization_format,
                            t.offered_qos_profiles, t.type_description_hash)
                  for cid, t in self._topics.items()]
        kept = sum(counts.values())
        info = build_metadata(file_name=self.mcap_path.name, topics=topics,
                              start_ns=start if kept else None, end_ns=end if kept else None,
                              custom_data={**self._custom_data, 'servo_sim.damaged': where})
        self._info = info
        try:
            close_damaged(self._file.fileno(), position)
        except OSError as again:
            return BagError(f'{where}; the file could not be ended either '
                            f'({again.strerror or again}): free space, then reindex '
                            f'{self.path} keeps what was flushed')
        finally:
            self._file.close()
        try:
            write_metadata_file(self.path, info)
        except BagError as again:
            return BagError(f'{where}; the .mcap keeps {kept} messages up to '
                            f'{end * 1e-9:.3f} s, but {again}: reindex {self.path} writes '
                            f'metadata.yaml')
        return BagError(f'{where}; the bag is closed with the {kept} messages written '
                        f'before (up to {end * 1e-9:.3f} s) and stays readable')

    # --- context manager ----------------------------------------------------------------

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, exc_type: Optional[Type[BaseException]],
                 exc: Optional[BaseException], tb: Optional[TracebackType]) -> None:
        self.finish()

    # --- topics and messages --------------------------------------------------------------

    def add_topic(self, name: str, msgtype: str, *,
                  offered_qos_profiles: ProfilesLike = None,
                  type_hash: Optional[str] = None) -> int:
        """Register topic ``name`` (fully qualified, e.g. ``/joint_states``) of ``msgtype``.

        ``offered_qos_profiles``: QosProfile(s), mappings or a rosbag2 YAML string; None =
        the loop QoS (RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 1000). ``type_hash`` defaults to
        the installed RIHS01 hash of the type. Returns the channel id; registering the same
        topic again with the same type returns the same id.
        """
        self._check_open()
        msgtype = normalize_type(msgtype)
        if not isinstance(name, str) or not name:
            raise BagError(f'{self.mcap_path}: topic name {name!r} must be a non-empty str')
        if name in self._topic_ids:
            channel_id = self._topic_ids[name]
            if self._topics[channel_id].msgtype != msgtype:
                raise BagError(f'{self.mcap_path}: topic {name} already has type '
                               f'{self._topics[channel_id].msgtype}, not {msgtype}')
            return channel_id
        qos = qos_profiles_yaml(parse_qos_profiles(offered_qos_profiles))
        type_hash = type_description_hash(msgtype) if type_hash is None else type_hash
        try:
            schema_id = self._schemas.get(msgtype)
            if schema_id is None:
                schema_id = self._mcap.register_schema(
                    msgtype, SCHEMA_ENCODING, message_definition(msgtype).encode('utf-8'))
                self._schemas[msgtype] = schema_id
            channel_id = self._mcap.register_channel(
                name, 'cdr', schema_id,
                {'offered_qos_profiles': qos, 'topic_type_hash': type_hash})
        except OSError as err:
            raise self._damaged(err) from err
        self._topic_ids[name] = channel_id
        self._topics[channel_id] = TopicInfo(name, msgtype, 0, 'cdr', qos, type_hash)
        self._sent[channel_id] = 0
        return channel_id

    def write(self, topic: Union[str, int], data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """Append one serialized (CDR) message to ``topic`` (name or channel id).

        ``log_time_ns``: receive/log time in integer ns (the sim time of its tick);
        ``publish_time_ns`` defaults to it.
        """
        channel_id = topic if topic.__class__ is int else self._topic_ids.get(topic)
        if channel_id not in self._sent:  # not registered, or finished (finish() empties it)
            self._check_open()
            raise BagError(f'{self.mcap_path}: unknown topic {topic!r} (call add_topic first)')
        self.write_many(((channel_id, data, log_time_ns,
                          log_time_ns if publish_time_ns is None else publish_time_ns),))

    def write_many(self, messages: Iterable[Tuple[int, bytes, int, int]]) -> None:
        """Append serialized (CDR) messages ``(channel id, data, log time [ns], publish time
        [ns])`` in order: :meth:`write` for each, in one call (a recorder writes a batch of
        loop messages at a time).  The MCAP sequence of a message is its 1-based number on
        its topic (u32, wrapping).

        A message with an unknown channel id or a time outside [0, 2**64) raises BagError
        naming it; the messages before it are written, none after it.
        """
        sent = self._sent
        records: List[Tuple[int, int, int, int, bytes]] = []
        append = records.append
        bad = ''
        for channel_id, data, log_time, publish_time in messages:
            count = sent.get(channel_id)
            if count is None:
                self._check_open()
                bad = f'unknown channel id {channel_id!r} (call add_topic first)'
            elif log_time.__class__ is not int or not 0 <= log_time <= _U64_MAX:
                bad = f'log time {log_time!r} must be an int in [0, 2**64) ns'
            elif publish_time.__class__ is not int or not 0 <= publish_time <= _U64_MAX:
                bad = f'publish time {publish_time!r} must be an int in [0, 2**64) ns'
            if bad:
                break
            count += 1
            sent[channel_id] = count
            append((channel_id, count & 0xFFFFFFFF, log_time, publish_time, data))
        try:
            self._add_messages(records)
        except OSError as err:
            raise self._damaged(err) from err
        if bad:
            raise BagError(f'{self.mcap_path}: {bad}')

    def flush(self) -> None:
        """Close the open chunk (if it holds messages or topics added since the last one) and
        flush the file to the OS: a writer killed later keeps its topics too."""
        self._check_open()
        try:
            self._mcap.flush(records=True)
        except OSError as err:
            raise self._damaged(err) from err

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write an MCAP metadata record now (str -> str), e.g. results at the end of a run."""
        self._check_open()
        if name == ROSBAG2_RECORD:
            raise BagError(f'{self.mcap_path}: metadata record name {name!r} is reserved')
        record = _str_map(data, f'metadata[{name!r}]')
        try:
            self._mcap.add_metadata(name, record)
            self._file.flush()
        except OSError as err:
            raise self._damaged(err) from err

    def set_custom_data(self, key: str, value: str) -> None:
        """Set one custom_data entry of metadata.yaml (written by finish())."""
        self._check_open()
        self._custom_data.update(_str_map({key: value}, 'custom_data'))

    # --- state ----------------------------------------------------------------------------

    @property
    def finished(self) -> bool:
        """True once finish() has run."""
        return self._info is not None

    @property
    def message_count(self) -> int:
        """Number of messages written so far."""
        return self._mcap.message_count

    @property
    def chunk_room(self) -> int:
        """Messages the open chunk takes before it is written and flushed (at most
        ``chunk_messages``): what a caller may hold back without widening the SIGKILL
        bound."""
        return self._mcap.room

    @property
    def topics(self) -> List[TopicInfo]:
        """The registered topics with their message counts so far."""
        counts = self._mcap.channel_message_counts
        return [TopicInfo(t.name, t.msgtype, counts.get(cid, 0), t.serialization_format,
                          t.offered_qos_profiles, t.type_description_hash)
                for cid, t in self._topics.items()]

    def _check_open(self) -> None:
        if self._info is not None:
            raise BagError(f'{self.mcap_path}: bag is already finished')

    def finish(self) -> Dict[str, Any]:
        """Write the summary, the rosbag2 record and metadata.yaml; return the metadata.

        Idempotent: later calls return the same metadata mapping.
        """
        if self._info is not None:
            return self._info
        seen = self._mcap.message_count > 0
        info = build_metadata(file_name=self.mcap_path.name, topics=self.topics,
                              start_ns=self._mcap.message_start_time if seen else None,
                              end_ns=self._mcap.message_end_time if seen else None,
                              custom_data=self._custom_data)
        try:
            self._mcap.add_metadata(ROSBAG2_RECORD,
                                    {'serialized_metadata': serialized_metadata(info)})
            self._mcap.finish()
            os.fsync(self._file.fileno())
        except OSError as err:
            raise self._damaged(err, 'finish') from err
        self._info = info
        self._sent.clear()
        self._file.close()
        try:
            write_metadata_file(self.path, info)
        except BagError as err:
            raise BagError(f'{err}; the .mcap is complete: reindex {self.path} writes '
                           f'metadata.yaml') from err
        self._free_reserve()
        return info
