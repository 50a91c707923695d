"""A chunked, fully indexed MCAP writer with a fast message path (pure; no rclpy).

:class:`McapFileWriter` writes the bytes ``mcap.writer.Writer`` (mcap 1.6.0) writes when it is
configured as :class:`servo_sim.bag.writer.BagWriter` needs it -- chunked, every index,
statistics, summary offsets, CRCs of chunks, data section and summary -- for the same
sequence of calls (a test asserts byte equality).  The difference is the cost of a message:
``add_message`` only queues it (one tuple appended, the chunk limits checked;
``add_messages`` does the same for a batch without a call per message); the queue is
serialized in one loop when the chunk is written or a Schema/Channel record follows (one
``struct.pack`` and four list appends per message), about 1.4 us per message in all instead
of the library's record objects and stream writes (about 6 us).  A chunk's MessageIndex
records are one ``struct.pack`` per channel (the library writes two stream calls per
message), its Chunk record is packed here without copying the compressed records into a
builder first, and one zstd compression context serves every chunk (``zstandard.compress``
makes a new one per call, ~28 us).  Every other record is serialized by ``mcap.records``.

Chunk policy: the open chunk is written, and the stream flushed to the OS, once it holds
more than ``chunk_size`` bytes of records or ``chunk_messages`` messages.  Schema and
Channel records go into the open chunk (as the library does); Metadata records go straight
to the file.  Times are integer nanoseconds.
"""

from __future__ import annotations

import errno
import os
import struct
import zlib
from typing import IO, Any, Dict, Iterable, List, Mapping, Optional, Tuple

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, ChunkIndex, DataEnd, Footer, Header,
                          Metadata, MetadataIndex, Schema, Statistics, SummaryOffset)

from servo_sim.errors import BagError

__all__ = ['COMPRESSIONS', 'MAGIC', 'McapFileWriter', 'close_damaged']

MAGIC = b'\x89MCAP0\r\n'
"""The MCAP magic at both ends of a file."""
COMPRESSIONS = ('zstd', 'lz4', '')
"""Chunk compressions (``''`` = none), as named in Chunk records."""

# opcode, record length, channel id, sequence, log time, publish time (then the data)
_MESSAGE = struct.Struct('<BQHIQQ')
_MESSAGE_FIELDS = _MESSAGE.size - 9
_MESSAGE_SIZE = _MESSAGE.size
_MESSAGE_OPCODE = int(Opcode.MESSAGE)
_FOOTER_PREFIX = struct.Struct('<BQQQ')
# opcode, record length, start time, end time, uncompressed size, uncompressed crc, length of
# the compression name (then the name, the u64 length of the records and the records)
_CHUNK_HEAD = struct.Struct('<BQQQQII')
_CHUNK_FIELDS = _CHUNK_HEAD.size - 9 + 8
_CHUNK_OPCODE = int(Opcode.CHUNK)
_U64 = struct.Struct('<Q')
_INDEX_STRUCTS: Dict[int, struct.Struct] = {}


def _message_index(channel_id: int, flat: List[int]) -> bytes:
    """A MessageIndex record of ``flat`` = [log time, offset, log time, offset, ...]."""
    n = len(flat)
    st = _INDEX_STRUCTS.get(n)
    if st is None:
        st = _INDEX_STRUCTS[n] = struct.Struct(f'<BQHI{n}Q')
    return st.pack(Opcode.MESSAGE_INDEX, 6 + 8 * n, channel_id, 8 * n, *flat)


def _compressor(compression: str) -> Any:
    """The ``bytes -> bytes`` compressor of a chunk compression name."""
    if compression == 'zstd':
        import zstandard
        # the same bytes as zstandard.compress (level 3, content size written), one context
        return zstandard.ZstdCompressor().compress
    if compression == 'lz4':
        import lz4.frame
        return lz4.frame.compress
    if compression == '':
        return None
    raise BagError(f'chunk compression {compression!r} is not one of zstd, lz4 or none')


class McapFileWriter:
    """Write one MCAP file to ``stream`` (binary, positioned at 0); see the module docstring.

    ``chunk_size`` [bytes] and ``chunk_messages`` bound the open chunk; ``compression`` is
    ``'zstd'``, ``'lz4'`` or ``''``.  Call :meth:`start` first and :meth:`finish` last
    (idempotent; it does not close ``stream``).
    """

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 1024 * 1024,
                 chunk_messages: Optional[int] = None, compression: str = 'zstd') -> None:
        self._stream = stream
        self._compress = _compressor(compression)
        self._compression = compression
        self._compression_name = compression.encode()
        self._chunk_size = chunk_size
        self._chunk_messages = chunk_messages or 2 ** 63
        self._pos = 0                      # bytes written to stream
        self._records = RecordBuilder()    # records on their way to the file
        # the open chunk: _parts holds its records; messages added since the last
        # _materialize wait in _pending as (channel id, sequence, log time, publish time, data)
        self._parts: List[bytes] = []
        self._pending: List[Tuple[int, int, int, int, bytes]] = []
        self._size = 0                     # bytes of the open chunk, pending messages included
        self._built = 0                    # bytes of _parts
        self._num = 0                      # messages in _parts
        self._chunk_start = 0
        self._chunk_end = 0
        self._index: Dict[int, List[int]] = {}  # channel -> [log time, offset, ...]
        # summary
        self._schemas: Dict[int, Schema] = {}
        self._channels: Dict[int, Channel] = {}
        # the summary's ChunkIndex records, serialized as each chunk is written (a record
        # object holds ~6x its bytes: 13.6 MiB against 2.4 for 200,000 ticks of the graph)
        self._chunk_indexes: List[bytes] = []
        self._index_builder = RecordBuilder()
        self._metadata_indexes: List[MetadataIndex] = []
        self._counts: Dict[int, int] = {}
        self._message_count = 0
        self._start_time = 0
        self._end_time = 0
        self._chunk_count = 0
        self._metadata_count = 0
        self._finished = False
        # CRC-32 of the data section (magic to DataEnd) so far; None once DataEnd is written
        self._data_crc: Optional[int] = 0
        # what the stream holds for sure: (position, messages per channel, messages, first
        # and last log time) at the last successful flush() (see :meth:`durable`)
        self._durable: Tuple[int, Dict[int, int], int, int, int] = (0, {}, 0, 0, 0)

    # -- records -----------------------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        """Write all of ``data`` (an unbuffered file may take it in parts); OSError if the
        stream takes nothing."""
        written = self._stream.write(data)
        if written is not None and written < len(data):
            view = memoryview(data)[written:]
            while view:
                more = self._stream.write(view)
                if not more:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                view = view[more:]
        self._pos += len(data)
        if self._data_crc is not None:
            self._data_crc = zlib.crc32(data, self._data_crc)

    def _flush_records(self) -> None:
        self._write(self._records.end())

    def _chunk_record(self, record: Any) -> None:
        """Serialize a Schema/Channel record into the open chunk."""
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        self._materialize()
        self._parts.append(data)
        self._size += len(data)
        self._built = self._size
        self._maybe_finalize()

    def start(self, profile: str = '', library: str = '') -> None:
        """Write the magic and the Header record."""
        self._write(MAGIC)
        Header(profile, library).write(self._records)
        self._flush_records()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a Schema record; returns its id (1, 2, ...)."""
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas[schema.id] = schema
        self._chunk_record(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str]) -> int:
        """Add a Channel record; returns its id (1, 2, ...)."""
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata))
        self._channels[channel.id] = channel
        self._chunk_record(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """Append a Message record (times [ns], u64) to the open chunk.

        The record is serialized when the chunk is written (or a Schema/Channel record
        follows it): here the message is only queued and counted against the chunk limits.
        """
        self.add_messages(((channel_id, sequence, log_time, publish_time, data),))

    def add_messages(self, messages: Iterable[Tuple[int, int, int, int, bytes]]) -> None:
        """Append Message records ``(channel id, sequence, log time, publish time, data)``
        (times [ns], u64) in order, without a call per message: the same bytes and chunk
        boundaries however the messages are batched (:meth:`add_message` is a batch of
        one)."""
        pending = self._pending
        append, limit = pending.append, self._chunk_size
        size, room = self._size, self.room
        for message in messages:
            append(message)
            size += _MESSAGE_SIZE + len(message[4])
            room -= 1
            if size > limit or room <= 0:
                self._size = size
                self.flush()
                size, room = self._size, self.room
        self._size = size

    @property
    def room(self) -> int:
        """Messages the open chunk takes before it is written (by the message limit)."""
        return self._chunk_messages - self._num - len(self._pending)

    def _materialize(self) -> None:
        """Serialize the queued messages into the open chunk, index and count them."""
        pending = self._pending
        if not pending:
            return
        parts, index, counts = self._parts, self._index, self._counts
        append, pack = parts.append, _MESSAGE.pack
        offset = self._built
        start, end = self._chunk_start, self._chunk_end
        if self._num == 0:
            start = end = pending[0][2]
        for channel_id, sequence, log_time, publish_time, data in pending:
            size = len(data)
            append(pack(_MESSAGE_OPCODE, _MESSAGE_FIELDS + size, channel_id, sequence,
                        log_time, publish_time))
            append(data)
            records = index.get(channel_id)
            if records is None:
                records = index[channel_id] = []
                counts.setdefault(channel_id, 0)
            records.append(log_time)
            records.append(offset)
            offset += _MESSAGE_SIZE + size
            if log_time < start:
                start = log_time
            elif log_time > end:
                end = log_time
            counts[channel_id] += 1
        if self._message_count == 0 or start < self._start_time:
            self._start_time = start
        if end > self._end_time:
            self._end_time = end
        self._chunk_start, self._chunk_end = start, end
        n = len(pending)
        self._num += n
        self._message_count += n
        self._built = offset
        pending.clear()

    @property
    def message_count(self) -> int:
        """Messages added so far."""
        return self._message_count + len(self._pending)

    @property
    def message_start_time(self) -> int:
        """Earliest log time added [ns] (0 before the first message)."""
        self._materialize()
        return self._start_time

    @property
    def message_end_time(self) -> int:
        """Latest log time added [ns]."""
        self._materialize()
        return self._end_time

    @property
    def channel_message_counts(self) -> Dict[int, int]:
        """Messages added per channel id (in order of each channel's first message); a
        copy."""
        self._materialize()
        return dict(self._counts)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a Metadata record (and its index entry) to the file now."""
        self._flush_records()
        offset = self._pos
        self._metadata_count += 1
        Metadata(name=name, metadata=dict(data)).write(self._records)
        self._metadata_indexes.append(
            MetadataIndex(offset=offset, length=self._records.count, name=name))
        self._flush_records()

    def _maybe_finalize(self) -> None:
        if self._size > self._chunk_size:
            self._finalize_chunk()

    def _finalize_chunk(self, *, records: bool = False) -> None:
        """Write the open chunk and its MessageIndex records if it holds messages (or, with
        ``records``, only Schema/Channel records)."""
        self._materialize()
        if self._num == 0 and not (records and self._parts):
            return
        self._chunk_count += 1
        data = b''.join(self._parts)
        packed = data if self._compress is None else self._compress(data)
        name = self._compression_name
        self._flush_records()
        chunk_start = self._pos
        # the Chunk record as mcap.records.Chunk writes it, without copying the data twice
        self._write(_CHUNK_HEAD.pack(
            _CHUNK_OPCODE, _CHUNK_FIELDS + len(name) + len(packed), self._chunk_start,
            self._chunk_end, len(data), zlib.crc32(data), len(name)) + name
            + _U64.pack(len(packed)))
        self._write(packed)
        index = ChunkIndex(message_start_time=self._chunk_start,
                           message_end_time=self._chunk_end,
                           chunk_start_offset=chunk_start, chunk_length=self._pos - chunk_start,
                           message_index_offsets={}, message_index_length=0,
                           compression=self._compression, compressed_size=len(packed),
                           uncompressed_size=len(data))
        offsets = index.message_index_offsets
        indexes = []
        position = index_start = self._pos
        for channel_id, flat in self._index.items():
            offsets[channel_id] = position
            record = _message_index(channel_id, flat)
            indexes.append(record)
            position += len(record)
        self._write(b''.join(indexes))
        index.message_index_length = position - index_start
        index.write(self._index_builder)
        self._chunk_indexes.append(self._index_builder.end())
        self._parts = []
        self._size = self._built = 0
        self._num = 0
        self._chunk_start = self._chunk_end = 0
        self._index = {}

    def flush(self, *, records: bool = False) -> None:
        """Write the open chunk (if it holds messages; with ``records`` also if it holds only
        Schema/Channel records) and flush the stream to the OS."""
        self._finalize_chunk(records=records)
        self._flush_records()
        self._stream.flush()
        self._durable = (self._pos, dict(self._counts), self._message_count,
                         self._start_time, self._end_time)

    @property
    def durable(self) -> Tuple[int, Dict[int, int], int, int, int]:
        """At the last successful :meth:`flush`: bytes in the stream, messages per channel
        id, messages, first and last log time [ns] (what a failed write cannot take back:
        :func:`close_damaged` cuts the file there)."""
        return self._durable

    # -- end -----------------------------------------------------------------------------

    def finish(self) -> None:
        """Write the last chunk, DataEnd, the summary section and the footer (idempotent)."""
        if self._finished:
            return
        self._finished = True
        self._finalize_chunk()
        self._flush_records()
        DataEnd(self._data_crc or 0).write(self._records)
        self._data_crc = None
        self._flush_records()
        summary_start = self._pos
        summary = RecordBuilder()
        offsets: List[SummaryOffset] = []

        def group(opcode: Opcode, records: Any) -> None:
            begin = summary.count
            for record in records:
                if isinstance(record, bytes):   # serialized already
                    summary.write(record)
                else:
                    record.write(summary)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=summary.count - begin))

        statistics = Statistics(
            message_count=self.message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=self._metadata_count, chunk_count=self._chunk_count,
            message_start_time=self.message_start_time,
            message_end_time=self.message_end_time,
            channel_message_counts=self.channel_message_counts)
        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, (statistics,))
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, ())
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        data = summary.end()
        start = summary_start if data else 0
        crc = zlib.crc32(_FOOTER_PREFIX.pack(Opcode.FOOTER, 20, start, offset_start),
                         zlib.crc32(data))
        self._write(data)
        Footer(summary_start=start, summary_offset_start=offset_start,
               summary_crc=crc).write(self._records)
        self._flush_records()
        self._write(MAGIC)


def close_damaged(fd: int, position: int) -> None:
    """End an MCAP file whose writing failed (no space left, an I/O error): cut it at
    ``position`` (the end of its last flushed record, :attr:`McapFileWriter.durable`) and
    write DataEnd and a Footer without a summary section (valid MCAP: readers scan it) on
    the file descriptor ``fd``.  OSError if even that cannot be written."""
    tail = RecordBuilder()
    DataEnd(0).write(tail)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(tail)
    data = tail.end() + MAGIC
    os.ftruncate(fd, position)
    written = os.pwrite(fd, data, position)
    if written != len(data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    os.fsync(fd)
