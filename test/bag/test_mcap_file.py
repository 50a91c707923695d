"""McapFileWriter writes the same bytes as the mcap library's Writer for the same calls."""

import io
import random

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from servo_sim.bag.mcap_file import McapFileWriter
from servo_sim.errors import BagError

_LIBRARY_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                        '': CompressionType.NONE}


class _Sink(io.BytesIO):
    """BytesIO that notes when the library writer emitted records."""

    dirty = False

    def write(self, data):
        self.dirty = True
        return super().write(data)


def _calls(seed: int, messages: int):
    """A reproducible call sequence: schemas, channels, metadata and messages mixed."""
    rng = random.Random(seed)
    calls = [('schema', 'sensor_msgs/msg/JointState', 'ros2msg', b'float64[] position\n'),
             ('schema', 'rosgraph_msgs/msg/Clock', 'ros2msg', b'builtin_interfaces/Time c\n'),
             ('channel', '/clock', 'cdr', 2, {'offered_qos_profiles': '- depth: 1'}),
             ('channel', '/joint_states', 'cdr', 1, {}),
             ('metadata', 'servo_sim', {'preset': 'linear', 'config': 'x' * 300})]
    for k in range(messages):
        if k == messages // 2:
            calls.append(('channel', '/late', 'cdr', 1, {'a': 'b'}))
            calls.append(('metadata', 'middle', {'k': str(k)}))
        channel = rng.choice((1, 2, 3)) if k > messages // 2 else rng.choice((1, 2))
        stamp = 1_000_000 * k + rng.choice((0, 0, 0, -2_000_000, 500))  # some out of order
        data = bytes(rng.getrandbits(8) for _ in range(rng.choice((12, 24, 60, 400))))
        calls.append(('message', channel, max(stamp, 0), data, max(stamp, 0) + 7, k))
    return calls


def _ours(calls, *, compression, chunk_size, chunk_messages, batched=False):
    """Our writer's file; ``batched``: runs of messages go to ``add_messages`` in batches of
    1 to 150 (boundaries fall anywhere in a chunk, some chunks partly serialized)."""
    out = io.BytesIO()
    writer = McapFileWriter(out, chunk_size=chunk_size, chunk_messages=chunk_messages,
                            compression=compression)
    writer.start(profile='ros2', library='test')
    if batched:
        _replay_batched(writer, calls)
    else:
        _replay(writer, calls, lambda: None, lambda: None)
    writer.finish()
    writer.finish()  # idempotent
    return out.getvalue()


def _library(calls, *, compression, chunk_size, chunk_messages):
    """The library writer, flushed every ``chunk_messages`` messages of an open chunk."""
    out = _Sink()
    writer = Writer(out, chunk_size=chunk_size, compression=_LIBRARY_COMPRESSION[compression],
                    index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                    use_chunking=True, use_statistics=True, use_summary_offsets=True,
                    enable_crcs=True, enable_data_crcs=True)
    writer.start(profile='ros2', library='test')
    out.dirty = False
    pending = [0]

    def after_message():
        pending[0] += 1
        if out.dirty:  # the library wrote a full chunk by size
            pending[0] = 0
        elif chunk_messages and pending[0] >= chunk_messages:
            writer.flush()
            pending[0] = 0
        out.dirty = False

    def after_other():
        out.dirty = False  # a metadata record written, or a chunk closed by a channel

    _replay(writer, calls, after_message, after_other)
    writer.finish()
    return out.getvalue()


def _replay(writer, calls, after_message, after_other):
    for call in calls:
        kind, args = call[0], call[1:]
        if kind == 'schema':
            writer.register_schema(*args)
            after_other()
        elif kind == 'channel':
            writer.register_channel(*args)
            after_other()
        elif kind == 'metadata':
            writer.add_metadata(*args)
            after_other()
        else:
            channel, log_time, data, publish_time, sequence = args
            writer.add_message(channel, log_time, data, publish_time, sequence)
            after_message()


def _replay_batched(writer, calls):
    rng = random.Random(1)
    batch = []
    for call in calls + [('end',)]:
        if call[0] == 'message' and len(batch) < rng.choice((1, 2, 7, 37, 150)):
            channel, log_time, data, publish_time, sequence = call[1:]
            batch.append((channel, sequence, log_time, publish_time, data))
            continue
        writer.add_messages(iter(batch))  # any iterable
        batch = []
        if rng.random() < 0.3:
            assert writer.message_end_time >= 0  # serializes the queue into the open chunk
        if call[0] == 'message':
            channel, log_time, data, publish_time, sequence = call[1:]
            batch.append((channel, sequence, log_time, publish_time, data))
        elif call[0] != 'end':
            _replay(writer, [call], lambda: None, lambda: None)


@pytest.mark.parametrize('compression', ['zstd', 'lz4', ''])
@pytest.mark.parametrize('chunk_size, chunk_messages', [
    (64 * 1024, 100),     # BagWriter's defaults: the message count closes chunks
    (2048, 100),          # the size closes most chunks
    (1024 * 1024, None),  # one chunk
    (1, None),            # every record closes its chunk
])
def test_bytes_equal_the_library_writer(compression, chunk_size, chunk_messages):
    calls = _calls(seed=7, messages=1500)
    ours = _ours(calls, compression=compression, chunk_size=chunk_size,
                 chunk_messages=chunk_messages)
    theirs = _library(calls, compression=compression, chunk_size=chunk_size,
                      chunk_messages=chunk_messages)
    assert len(ours) == len(theirs)
    assert ours == theirs
    batched = _ours(calls, compression=compression, chunk_size=chunk_size,
                    chunk_messages=chunk_messages, batched=True)
    assert batched == theirs


@pytest.mark.parametrize('messages', [0, 1])
def test_empty_and_single_message_files_equal_the_library(messages):
    calls = _calls(seed=3, messages=messages)
    kwargs = dict(compression='zstd', chunk_size=64 * 1024, chunk_messages=100)
    assert _ours(calls, **kwargs) == _library(calls, **kwargs)


def test_library_reader_reads_every_message_back_with_crcs_checked():
    calls = _calls(seed=11, messages=700)
    data = _ours(calls, compression='zstd', chunk_size=4096, chunk_messages=50)
    sent = [(c[1], c[2], c[3], c[4], c[5]) for c in calls if c[0] == 'message']
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    got = [(ch.id, m.log_time, m.data, m.publish_time, m.sequence)
           for _, ch, m in reader.iter_messages(log_time_order=False)]
    assert got == sent
    summary = reader.get_summary()
    assert summary.statistics.message_count == len(sent)
    assert summary.statistics.chunk_count == len(summary.chunk_indexes)
    assert summary.statistics.message_start_time == min(s[1] for s in sent)
    assert summary.statistics.message_end_time == max(s[1] for s in sent)
    # every chunk but the last one holds 50 messages or more than 4096 bytes
    sizes = [i.uncompressed_size for i in summary.chunk_indexes]
    assert all(size <= 4096 + 431 for size in sizes)


def test_unknown_compression_is_refused():
    with pytest.raises(BagError, match='brotli'):
        McapFileWriter(io.BytesIO(), compression='brotli')


def test_counts_and_times_are_exact_while_messages_wait_in_the_open_chunk():
    """Messages are serialized when their chunk is written; the counters must not wait."""
    calls = [c for c in _calls(seed=5, messages=400) if c[0] == 'message']
    writer = McapFileWriter(io.BytesIO(), chunk_size=4096, chunk_messages=50,
                            compression='')
    writer.start()
    for channel in (1, 2, 3):
        writer.register_channel(f'/t{channel}', 'cdr', 0, {})
    counts: dict = {}
    for n, (_, channel, log_time, data, publish_time, sequence) in enumerate(calls, 1):
        writer.add_message(channel, log_time, data, publish_time, sequence)
        counts[channel] = counts.get(channel, 0) + 1
        assert writer.message_count == n
        if n % 7 == 0 or n < 5:  # reading the times or counts serializes the open chunk
            assert writer.channel_message_counts == counts
            assert writer.message_start_time == min(c[2] for c in calls[:n])
            assert writer.message_end_time == max(c[2] for c in calls[:n])
    writer.finish()


def test_room_counts_the_messages_the_open_chunk_still_takes():
    """``room``: what a caller may hold back without a kill losing more than one chunk."""
    calls = [c for c in _calls(seed=9, messages=130) if c[0] == 'message']
    out = io.BytesIO()
    writer = McapFileWriter(out, chunk_size=1024 * 1024, chunk_messages=50, compression='')
    writer.start()
    for channel in (1, 2, 3):
        writer.register_channel(f'/t{channel}', 'cdr', 0, {})
    assert writer.room == 50
    for n, (_, channel, log_time, data, publish_time, sequence) in enumerate(calls, 1):
        writer.add_message(channel, log_time, data, publish_time, sequence)
        assert writer.room == 50 - n % 50
        if n == 20:
            assert writer.message_start_time >= 0  # serializes the queue: room stays
            assert writer.room == 30
    written = len(out.getvalue())
    writer.add_messages([])
    assert writer.room == 20 and len(out.getvalue()) == written
