"""BagReader: read a rosbag2 MCAP bag -- finished, or cut short by a crash -- without ROS.

A finished file (footer + summary) is read through its index: messages come in log-time
order. A file without a usable summary (the writer was killed) is scanned record by record
from the start; the scan stops cleanly at a truncated tail and yields messages in file order
(log-time order for servo_sim's recorder, which writes tick by tick). A file that is not
MCAP, is corrupt, or has channels that are not ROS 2 (``cdr`` + ``ros2msg``/``ros2idl``)
raises BagError with a one-line message naming the file. Pure module: no rclpy.
"""

from __future__ import annotations

import io
from operator import itemgetter
from pathlib import Path
from struct import error as StructError
from struct import Struct
from types import TracebackType
from typing import (IO, Any, Callable, Dict, Iterable, Iterator, List, NamedTuple, Optional,
                    Set, Tuple, Type, Union)
import zlib

import lz4.frame
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, ChunkIndex, Footer, Header, Metadata, Schema
from mcap.stream_reader import CRCValidationError
import yaml
import zstandard

from servo_sim.bag.metadata import METADATA_FILE, read_metadata_file, TopicInfo
from servo_sim.bag.writer import CUSTOM_DATA_RECORD, ROSBAG2_RECORD
from servo_sim.errors import BagError, one_line

__all__ = ['BagMessage', 'BagReader', 'find_mcap_file']

MAGIC = b'\x89MCAP0\r\n'
_RECORD_HEAD = Struct('<BQ')
_FOOTER = Struct('<BQQQI')                # opcode, length, summary start, offset start, crc
_FOOTER_LEN = _FOOTER.size
_MESSAGE_HEAD = Struct('<HIQQ')           # channel id, sequence, log time, publish time
_CHUNK_HEAD = Struct('<QQQII')            # start, end, uncompressed size, crc, compression len
_U64 = Struct('<Q')
_DATA_END = Struct('<BQI')                # opcode, length, data section crc
_MESSAGE_ENCODING = 'cdr'
_SCHEMA_ENCODINGS = ('ros2msg', 'ros2idl')
# What a broken file can make the mcap library, zstandard or lz4.frame raise on parsing.
_PARSE_ERRORS: Tuple[Type[BaseException], ...] = (
    McapError, CRCValidationError, StructError, ValueError, KeyError, IndexError, EOFError,
    MemoryError, OverflowError, TypeError, RuntimeError, zstandard.ZstdError)
_ZSTD = zstandard.ZstdDecompressor()
_OP_MESSAGE = int(Opcode.MESSAGE)
_OP_SCHEMA = int(Opcode.SCHEMA)
_OP_CHANNEL = int(Opcode.CHANNEL)

# A message inside the reader: (channel id, log time ns, data).
_Msg = Tuple[int, int, bytes]


def _read_record(opcode: int, body: bytes) -> Any:
    """Parse one non-message record body with the mcap library (None if not needed)."""
    reader = _RECORD_READERS.get(opcode)
    return None if reader is None else reader(ReadDataStream(io.BytesIO(body)))


_RECORD_READERS: Dict[int, Callable[[ReadDataStream], Any]] = {
    Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
    Opcode.METADATA: Metadata.read, Opcode.FOOTER: Footer.read}


def _chunk_data(body: bytes) -> bytes:
    """Return the decompressed, CRC-checked records of a Chunk record body."""
    _, _, size, crc, name_len = _CHUNK_HEAD.unpack_from(body, 0)
    pos = _CHUNK_HEAD.size + name_len
    compression = body[_CHUNK_HEAD.size:pos].decode('utf-8')
    (length,) = _U64.unpack_from(body, pos)
    raw = body[pos + 8:pos + 8 + length]
    if len(raw) != length:
        raise ValueError(f'chunk holds {len(raw)} of {length} record bytes')
    if compression == 'zstd':
        data = _ZSTD.decompress(raw, max_output_size=size)
    elif compression == 'lz4':
        data = lz4.frame.decompress(raw)
    elif compression == '':
        data = raw
    else:
        raise ValueError(f'unsupported chunk compression {compression!r}')
    if len(data) != size:
        raise ValueError(f'chunk decompresses to {len(data)} bytes, not {size}')
    if crc and zlib.crc32(data) != crc:
        raise ValueError('chunk fails its CRC check')
    return data


def _chunk_records(data: bytes) -> Iterator[Union[_Msg, Schema, Channel]]:
    """Yield the messages (as _Msg tuples), schemas and channels of decompressed chunk data."""
    pos = 0
    size = len(data)
    unpack_head = _RECORD_HEAD.unpack_from
    unpack_message = _MESSAGE_HEAD.unpack_from
    while pos < size:
        opcode, length = unpack_head(data, pos)
        start = pos + 9
        pos = start + length
        if pos > size:
            raise ValueError('record runs past the end of its chunk')
        if opcode == _OP_MESSAGE:
            channel_id, _, log_time, _ = unpack_message(data, start)
            yield (channel_id, log_time, data[start + 22:pos])
        elif opcode == _OP_SCHEMA or opcode == _OP_CHANNEL:
            yield _read_record(opcode, data[start:pos])


class BagMessage(NamedTuple):
    """One message: topic, ``pkg/msg/Type``, log time in ns and the CDR bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


def find_mcap_file(path: Union[str, Path]) -> Tuple[Optional[Path], Path]:
    """Return (bag directory or None, .mcap file) for a bag directory or an .mcap path."""
    path = Path(path)
    if path.is_dir():
        candidates = sorted(p for p in path.iterdir() if p.suffix == '.mcap' and p.is_file())
        if (path / METADATA_FILE).is_file():
            try:
                listed = read_metadata_file(path).get('relative_file_paths') or []
            except BagError:
                listed = []
            named = [path / str(name) for name in listed if (path / str(name)).is_file()]
            if named:
                candidates = named
        if not candidates:
            raise BagError(f'{path}: no .mcap file in the bag directory')
        if len(candidates) > 1:
            raise BagError(f'{path}: split bags are not supported '
                           f'({len(candidates)} .mcap files)')
        return path, candidates[0]
    if not path.exists():
        raise BagError(f'{path}: no such bag directory or file')
    return None, path


class BagReader:
    """Read a rosbag2 bag directory (or one .mcap file); a context manager.

    Iterating yields BagMessage(topic, msgtype, log_time_ns, data). ``topics`` maps names to
    TopicInfo (with counts). ``complete`` is False for a file that was never finished,
    ``indexed`` True when messages are read through the summary (log-time order), ``truncated``
    True when a partly written record at the end was skipped.
    """

    def __init__(self, path: Union[str, Path]) -> None:
        self.bag_dir, self.path = find_mcap_file(path)
        self.bag_metadata: Optional[Dict[str, Any]] = None
        if self.bag_dir is not None and (self.bag_dir / METADATA_FILE).is_file():
            self.bag_metadata = read_metadata_file(self.bag_dir)
        try:
            self._file: IO[bytes] = open(self.path, 'rb')
            self._size = self._file.seek(0, io.SEEK_END)
        except OSError as err:
            raise BagError(f'{self.path}: cannot open: {err.strerror or err}') from err
        try:
            self._open()
        except BaseException:
            self._file.close()
            raise

    # --- opening --------------------------------------------------------------------------

    def _open(self) -> None:
        self.complete = False
        self.indexed = False
        self.truncated = False
        self.profile = ''
        self.library = ''
        self._schemas: Dict[int, Schema] = {}
        self._channels: Dict[int, Channel] = {}
        self._metadata: List[Metadata] = []
        self._counts: Dict[int, int] = {}
        self.start_time_ns: Optional[int] = None
        self.end_time_ns: Optional[int] = None
        self._seeking: Optional[SeekingReader] = None
        self._chunks: Optional[List[ChunkIndex]] = None
        if self._size == 0:
            raise BagError(f'{self.path}: empty file, not an MCAP bag')
        self._file.seek(0)
        head = self._file.read(len(MAGIC))
        if head != MAGIC:
            raise BagError(f'{self.path}: not an MCAP file (starts with {head[:8]!r})')
        ends_with_magic = False
        if self._size >= 2 * len(MAGIC) + _FOOTER_LEN:
            self._file.seek(-len(MAGIC), io.SEEK_END)
            ends_with_magic = self._file.read(len(MAGIC)) == MAGIC
        if not (ends_with_magic and self._open_indexed()):
            self._open_scanned(expect_complete=ends_with_magic)
        self._check_ros2()

    def _summary_crc_ok(self) -> bool:
        """Check the footer's summary CRC (when set); False if there is no valid footer."""
        footer_at = self._size - len(MAGIC) - _FOOTER_LEN
        self._file.seek(footer_at)
        opcode, length, summary_start, _, crc = _FOOTER.unpack(self._file.read(_FOOTER_LEN))
        if opcode != Opcode.FOOTER or length != _FOOTER_LEN - 9:
            return False
        if crc and summary_start:
            if not len(MAGIC) <= summary_start <= footer_at:
                return False
            self._file.seek(summary_start)
            covered = self._file.read(footer_at + _FOOTER_LEN - 4 - summary_start)
            if zlib.crc32(covered) != crc:
                raise BagError(f'{self.path}: corrupt MCAP: summary section fails its CRC check')
        return True

    def _check_data_crc(self, data_end_at: int) -> None:
        """Check the data-section CRC of the DataEnd record at byte ``data_end_at`` (when
        there is one and it is set): it covers every byte before it, the records outside
        chunks (Header, Metadata) too."""
        self._file.seek(data_end_at)
        record = self._file.read(_DATA_END.size)
        if len(record) != _DATA_END.size:
            return
        opcode, length, crc = _DATA_END.unpack(record)
        if opcode != Opcode.DATA_END or length != 4 or not crc:
            return
        self._file.seek(0)
        computed = 0
        left = data_end_at
        while left > 0:
            block = self._file.read(min(left, 1 << 20))
            if not block:
                return
            computed = zlib.crc32(block, computed)
            left -= len(block)
        if computed != crc:
            raise BagError(f'{self.path}: corrupt MCAP: data section fails its CRC check')

    def _open_indexed(self) -> bool:
        """Read header, summary and metadata through the index; False if not usable."""
        if not self._summary_crc_ok():
            return False
        self._file.seek(self._size - len(MAGIC) - _FOOTER_LEN)
        _, _, summary_start, _, _ = _FOOTER.unpack(self._file.read(_FOOTER_LEN))
        data_end = summary_start or self._size - len(MAGIC) - _FOOTER_LEN
        self._check_data_crc(data_end - _DATA_END.size)
        try:
            self._file.seek(0)
            reader = SeekingReader(self._file, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return False
            header = reader.get_header()
            metadata = list(reader.iter_metadata())
        except _PARSE_ERRORS:
            return False
        self._seeking = reader
        self.complete = self.indexed = True
        self.profile, self.library = header.profile, header.library
        self._schemas = dict(summary.schemas)
        self._channels = dict(summary.channels)
        self._metadata = metadata
        stats = summary.statistics
        self._counts = {cid: stats.channel_message_counts.get(cid, 0) for cid in self._channels}
        if stats.message_count:
            self.start_time_ns = stats.message_start_time
            self.end_time_ns = stats.message_end_time
        chunks = sorted(summary.chunk_indexes,
                        key=lambda c: (c.message_start_time, c.chunk_start_offset))
        # Chunks that follow each other in time can be read one by one (no merge needed).
        if chunks and all(a.message_end_time <= b.message_start_time
                          for a, b in zip(chunks, chunks[1:])):
            self._chunks = chunks
        return True

    def _open_scanned(self, *, expect_complete: bool) -> None:
        """Scan the whole file once for header, schemas, channels, metadata and counts."""
        self._file.seek(len(MAGIC))
        opcode = self._file.read(1)
        if opcode and opcode[0] != Opcode.HEADER:
            raise BagError(f'{self.path}: corrupt MCAP: first record is not a Header '
                           f'(opcode 0x{opcode[0]:02x})')
        first = True
        counts = self._counts
        start = end = None
        for record in self._scan(expect_complete=expect_complete):
            if record.__class__ is tuple:
                cid, t, _ = record
                if cid not in self._channels:
                    raise BagError(f'{self.path}: corrupt MCAP: message on unknown channel {cid}')
                counts[cid] += 1
                if start is None or t < start:
                    start = t
                if end is None or t > end:
                    end = t
            elif first:
                if not isinstance(record, Header):
                    raise BagError(f'{self.path}: corrupt MCAP: first record is not a Header')
                self.profile, self.library = record.profile, record.library
                first = False
            elif isinstance(record, Schema):
                self._schemas[record.id] = record
            elif isinstance(record, Channel):
                self._channels[record.id] = record
                counts.setdefault(record.id, 0)
            elif isinstance(record, Metadata):
                self._metadata.append(record)
            elif isinstance(record, Footer):
                # finished only with the closing magic after it (not cut within the magic)
                self.complete = expect_complete
        if first:
            raise BagError(f'{self.path}: truncated MCAP file: no complete Header record')
        self.start_time_ns, self.end_time_ns = start, end

    def _scan(self, *, expect_complete: bool) -> Iterator[Any]:
        """Yield records from the start (chunks opened, messages as _Msg tuples).

        Stops cleanly at a truncated tail (sets ``truncated``) unless the file claims to be
        complete (ends with the magic), where that and any unparsable record is corruption.
        """
        f = self._file
        size = self._size
        pos = len(MAGIC)
        while pos < size:
            f.seek(pos)
            head = f.read(9)
            if len(head) < 9:
                break
            opcode, length = _RECORD_HEAD.unpack(head)
            end = pos + 9 + length
            if end > size:
                if expect_complete:
                    raise BagError(f'{self.path}: corrupt MCAP: record at byte {pos} runs past '
                                   f'the end of the file')
                self.truncated = True
                return
            if opcode in _RECORD_READERS or opcode in (Opcode.CHUNK, Opcode.MESSAGE):
                body = f.read(length)
                try:
                    if opcode == Opcode.CHUNK:
                        records = list(_chunk_records(_chunk_data(body)))
                    elif opcode == Opcode.MESSAGE:
                        channel_id, _, log_time, _ = _MESSAGE_HEAD.unpack_from(body, 0)
                        records = [(channel_id, log_time, body[22:])]
                    else:
                        records = [_read_record(opcode, body)]
                except _PARSE_ERRORS as err:
                    raise BagError(f'{self.path}: corrupt MCAP: bad {Opcode(opcode).name} record '
                                   f'at byte {pos}: {one_line(err)}') from err
                yield from records
                if opcode == Opcode.FOOTER:
                    return
            elif opcode == Opcode.DATA_END:
                self._check_data_crc(pos)
            pos = end
        if expect_complete:
            raise BagError(f'{self.path}: corrupt MCAP: no Footer record')
        self.truncated = pos != size

    def _check_ros2(self) -> None:
        """Raise BagError unless every channel is ROS 2 (cdr + ros2msg/ros2idl schema)."""
        if not self._channels and self.profile != 'ros2':
            raise BagError(f'{self.path}: not a ROS 2 bag: MCAP profile {self.profile!r} and no '
                           f'channels')
        for channel in self._channels.values():
            schema = self._schemas.get(channel.schema_id)
            if channel.message_encoding != _MESSAGE_ENCODING:
                raise BagError(f'{self.path}: not a ROS 2 bag: channel {channel.topic!r} has '
                               f'message encoding {channel.message_encoding!r}, expected cdr')
            if schema is None or schema.encoding not in _SCHEMA_ENCODINGS:
                found = 'no schema' if schema is None else f'schema encoding {schema.encoding!r}'
                raise BagError(f'{self.path}: not a ROS 2 bag: channel {channel.topic!r} has '
                               f'{found}, expected ros2msg')

    # --- context manager ------------------------------------------------------------------

    def __enter__(self) -> 'BagReader':
        return self

    def __exit__(self, exc_type: Optional[Type[BaseException]],
                 exc: Optional[BaseException], tb: Optional[TracebackType]) -> None:
        self.close()

    def close(self) -> None:
        """Close the file (idempotent)."""
        self._file.close()

    # --- contents -------------------------------------------------------------------------

    @property
    def topics(self) -> Dict[str, TopicInfo]:
        """Topics by name: type, message count, serialized offered QoS, type hash."""
        out: Dict[str, TopicInfo] = {}
        for cid, channel in sorted(self._channels.items()):
            schema = self._schemas[channel.schema_id]
            count = self._counts.get(cid, 0)
            old = out.get(channel.topic)
            if old is not None:
                count += old.message_count
            out[channel.topic] = TopicInfo(
                channel.topic, schema.name, count, channel.message_encoding,
                channel.metadata.get('offered_qos_profiles', ''),
                channel.metadata.get('topic_type_hash', ''))
        return out

    @property
    def message_count(self) -> int:
        """Number of (readable) messages in the file."""
        return sum(self._counts.values())

    @property
    def duration_ns(self) -> int:
        """Last minus first log time in ns (0 without messages)."""
        if self.start_time_ns is None or self.end_time_ns is None:
            return 0
        return self.end_time_ns - self.start_time_ns

    @property
    def mcap_schemas(self) -> Dict[int, Schema]:
        """The MCAP Schema records by id."""
        return dict(self._schemas)

    @property
    def mcap_channels(self) -> Dict[int, Channel]:
        """The MCAP Channel records by id."""
        return dict(self._channels)

    @property
    def mcap_metadata(self) -> List[Metadata]:
        """The MCAP Metadata records in file order."""
        return list(self._metadata)

    @property
    def message_definitions(self) -> Dict[str, str]:
        """Schema data (message definition text) by ``pkg/msg/Type``."""
        return {s.name: s.data.decode('utf-8', 'replace') for s in self._schemas.values()}

    @property
    def metadata_records(self) -> Dict[str, Dict[str, str]]:
        """MCAP metadata records by name (the last one wins for a repeated name)."""
        return {m.name: dict(m.metadata) for m in self._metadata}

    @property
    def rosbag2_metadata(self) -> Optional[Dict[str, Any]]:
        """The BagMetadata mapping rosbag2 stored in the ``rosbag2`` record, if any."""
        record = self.metadata_records.get(ROSBAG2_RECORD, {})
        text = record.get('serialized_metadata')
        if not text:
            return None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise BagError(f'{self.path}: rosbag2 metadata record is not valid YAML: '
                           f'{one_line(err)}') from err
        return data if isinstance(data, dict) else None

    @property
    def custom_data(self) -> Dict[str, str]:
        """custom_data from metadata.yaml, else from the MCAP records (``{}`` if none)."""
        for source in (self.bag_metadata, self.rosbag2_metadata):
            if source is not None and 'custom_data' in source:
                return {str(k): str(v) for k, v in (source['custom_data'] or {}).items()}
        return dict(self.metadata_records.get(CUSTOM_DATA_RECORD, {}))

    def __iter__(self) -> Iterator[BagMessage]:
        return self.messages()

    def messages(self, topics: Optional[Iterable[str]] = None, *,
                 start_ns: Optional[int] = None,
                 end_ns: Optional[int] = None) -> Iterator[BagMessage]:
        """Yield messages (optionally of ``topics`` only, log time in [start_ns, end_ns))."""
        wanted = None if topics is None else set([topics] if isinstance(topics, str) else topics)
        if self._chunks is not None:
            yield from self._chunked_messages(wanted, start_ns, end_ns)
        elif self._seeking is not None:
            yield from self._merged_messages(wanted, start_ns, end_ns)
        else:
            yield from self._scanned_messages(wanted, start_ns, end_ns)

    def _selection(self, wanted: Optional[Set[str]]) -> Dict[int, Tuple[str, str]]:
        """Return {channel id: (topic, type)} of the selected channels."""
        return {cid: (c.topic, self._schemas[c.schema_id].name)
                for cid, c in self._channels.items() if wanted is None or c.topic in wanted}

    def _chunked_messages(self, wanted: Optional[Set[str]], start_ns: Optional[int],
                          end_ns: Optional[int]) -> Iterator[BagMessage]:
        """Log-time order for chunks that do not overlap in time: read them one by one."""
        assert self._chunks is not None
        selected = self._selection(wanted)
        ids = set(selected)
        lo = -1 if start_ns is None else start_ns
        hi = 2 ** 64 if end_ns is None else end_ns
        for index in self._chunks:
            if (index.message_end_time < lo or index.message_start_time >= hi
                    or (index.message_index_offsets
                        and ids.isdisjoint(index.message_index_offsets))):
                continue
            messages = self._read_chunk(index)
            for cid, t, data in messages:
                info = selected.get(cid)
                if info is not None and lo <= t < hi:
                    yield BagMessage(info[0], info[1], t, data)

    def _read_chunk(self, index: ChunkIndex) -> List[_Msg]:
        """Return the messages of one indexed chunk sorted by log time (stable)."""
        pos = index.chunk_start_offset
        try:
            self._file.seek(pos)
            record = self._file.read(index.chunk_length)
            opcode, length = _RECORD_HEAD.unpack_from(record, 0)
            if opcode != Opcode.CHUNK or len(record) != 9 + length:
                raise ValueError('chunk index does not point at a chunk record')
            messages = [r for r in _chunk_records(_chunk_data(record[9:]))
                        if r.__class__ is tuple]
        except _PARSE_ERRORS as err:
            raise BagError(f'{self.path}: corrupt MCAP: bad chunk at byte {pos}: '
                           f'{one_line(err)}') from err
        if any(a[1] > b[1] for a, b in zip(messages, messages[1:])):
            messages.sort(key=itemgetter(1))
        return messages

    def _merged_messages(self, wanted: Optional[Set[str]], start_ns: Optional[int],
                         end_ns: Optional[int]) -> Iterator[BagMessage]:
        """Log-time order through the mcap library's merge (chunks overlap in time)."""
        assert self._seeking is not None
        selected = self._selection(wanted)
        try:
            for _, _, message in self._seeking.iter_messages(
                    topics=wanted, log_time_order=True, starting_at=start_ns,
                    ending_before=end_ns):
                topic, msgtype = selected[message.channel_id]
                yield BagMessage(topic, msgtype, message.log_time, message.data)
        except _PARSE_ERRORS as err:
            raise BagError(f'{self.path}: corrupt MCAP chunk: {one_line(err)}') from err

    def _scanned_messages(self, wanted: Optional[Set[str]], start_ns: Optional[int],
                          end_ns: Optional[int]) -> Iterator[BagMessage]:
        """File order, by scanning (unfinished files)."""
        selected = self._selection(wanted)
        lo = -1 if start_ns is None else start_ns
        hi = 2 ** 64 if end_ns is None else end_ns
        for record in self._scan(expect_complete=self.complete):
            if record.__class__ is tuple:
                info = selected.get(record[0])
                if info is not None and lo <= record[1] < hi:
                    yield BagMessage(info[0], info[1], record[1], record[2])
