"""BagWriter: bags readable by servo_sim, rosbags and mcap(+mcap_ros2); format details."""
import math

from bag_support import CONFIG, CUSTOM, joint_values, JOINT, TICKS, TS_NS, write_sample_bag
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import get_typestore, Stores
import yaml

from servo_sim.bag import BagReader, BagWriter, message_definition, QosProfile
from servo_sim.bag.qos import qos_profiles_yaml
from servo_sim.bag.writer import CUSTOM_DATA_RECORD, DERIVED_FILES
from servo_sim.core.cdr import decode_clock, decode_joint_state, encode_clock
from servo_sim.errors import BagError, BagExistsError

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _check_joint_state(k, stamp_ns, names, position, velocity, effort):
    theta, omega = joint_values(k)
    assert stamp_ns == k * TS_NS
    assert list(names) == [JOINT]
    assert list(position) == [theta] and list(velocity) == [omega] and len(effort) == 0


def test_round_trip_with_bag_reader(sample):
    with BagReader(sample.path) as reader:
        assert reader.complete and reader.indexed and not reader.truncated
        assert {n: t.msgtype for n, t in reader.topics.items()} == sample.types
        assert {n: t.message_count for n, t in reader.topics.items()} == \
            {topic: len(v) for topic, v in sample.written.items()}
        assert reader.message_count == sample.count
        assert reader.start_time_ns == 0 and reader.end_time_ns == (TICKS - 1) * TS_NS
        assert reader.custom_data == CUSTOM
        assert reader.metadata_records['servo_sim'] == CONFIG
        assert reader.metadata_records[CUSTOM_DATA_RECORD] == CUSTOM
        assert reader.profile == 'ros2'
        messages = list(reader)
    assert len(messages) == sample.count
    times = [m.log_time_ns for m in messages]
    assert times == sorted(times)
    for topic, items in sample.written.items():
        got = [(m.log_time_ns, m.data) for m in messages if m.topic == topic]
        assert got == items
        assert all(m.msgtype == sample.types[topic] for m in messages if m.topic == topic)
    joints = [decode_joint_state(m.data) for m in messages if m.topic == '/joint_states']
    for k, msg in enumerate(joints):
        assert msg.frame_id == ''
        _check_joint_state(k, msg.stamp_ns, msg.names, msg.position, msg.velocity, msg.effort)
    clocks = [decode_clock(m.data) for m in messages if m.topic == '/clock']
    assert clocks == [k * TS_NS for k in range(TICKS)]
    diag = [m for m in messages if m.topic == '/diagnostics']
    from diagnostic_msgs.msg import DiagnosticArray
    decoded = deserialize_message(diag[1].data, DiagnosticArray)
    assert decoded.status[0].values[1].value == '12.5'


def test_round_trip_with_rosbags(sample):
    with RosbagsReader(sample.path) as reader:
        assert reader.message_count == sample.count
        assert reader.duration == (TICKS - 1) * TS_NS + 1          # rosbags adds 1 ns
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {topic: len(v) for topic, v in sample.written.items()}
        assert {c.topic: c.msgtype for c in reader.connections} == sample.types
        assert reader.storage.metadata.custom == CUSTOM
        assert reader.ros_distro == 'jazzy'
        for connection in reader.connections:
            (qos,) = connection.ext.offered_qos_profiles
            assert (qos.history.name, qos.depth, qos.reliability.name, qos.durability.name) == \
                ('KEEP_LAST', 1000, 'RELIABLE', 'TRANSIENT_LOCAL')
        joints, diags, events = [], [], []
        for connection, t, raw in reader.messages():
            msg = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
            if connection.topic == '/joint_states':
                joints.append((t, msg))
            elif connection.topic == '/diagnostics':
                diags.append(msg)
            elif connection.topic == '/parameter_events':
                events.append(msg)
    assert len(joints) == TICKS
    for k, (t, msg) in enumerate(joints):
        assert t == k * TS_NS
        _check_joint_state(k, msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                           msg.name, msg.position, msg.velocity, msg.effort)
    assert diags[2].status[0].name == 'plant: loop' and diags[2].status[0].level == 1
    assert diags[2].header.stamp.sec * 10**9 + diags[2].header.stamp.nanosec == 200 * TS_NS
    assert events[0].changed_parameters[0].value.double_value == 30.0


def test_round_trip_with_mcap_ros2_decoder(sample):
    with open(sample.path / 'sample_0.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {s.name: (s.encoding, s.data.decode()) for s in summary.schemas.values()} == \
            {t: ('ros2msg', message_definition(t)) for t in sample.types.values()}
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
            assert channel.metadata['offered_qos_profiles'] == qos_profiles_yaml()
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
        decoded = list(reader.iter_decoded_messages())
    assert len(decoded) == sample.count
    joints = [d for d in decoded if d.channel.topic == '/joint_states']
    for k, item in enumerate(joints):
        msg = item.decoded_message
        _check_joint_state(k, msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                           msg.name, msg.position, msg.velocity, msg.effort)
    (event,) = [d.decoded_message for d in decoded if d.channel.topic == '/parameter_events']
    assert event.node == '/p_controller' and event.changed_parameters[0].name == 'kp'
    clocks = [d.decoded_message for d in decoded if d.channel.topic == '/clock']
    assert [c.clock.sec * 10**9 + c.clock.nanosec for c in clocks] == \
        [k * TS_NS for k in range(TICKS)]


def test_metadata_yaml_is_rosbag2_v9(sample):
    text = (sample.path / 'metadata.yaml').read_text()
    info = yaml.safe_load(text)['rosbag2_bagfile_information']
    assert list(info) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['duration'] == {'nanoseconds': (TICKS - 1) * TS_NS}
    assert info['starting_time'] == {'nanoseconds_since_epoch': 0}
    assert info['message_count'] == sample.count
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['relative_file_paths'] == ['sample_0.mcap']
    assert info['files'] == [{'path': 'sample_0.mcap',
                              'starting_time': {'nanoseconds_since_epoch': 0},
                              'duration': {'nanoseconds': (TICKS - 1) * TS_NS},
                              'message_count': sample.count}]
    assert info['custom_data'] == CUSTOM and info['ros_distro'] == 'jazzy'
    for entry in info['topics_with_message_count']:
        meta = entry['topic_metadata']
        assert list(meta) == ['name', 'type', 'serialization_format', 'offered_qos_profiles',
                              'type_description_hash']
        assert meta['serialization_format'] == 'cdr'
        assert entry['message_count'] == len(sample.written[meta['name']])
        assert meta['offered_qos_profiles'] == [{
            'history': 'keep_last', 'depth': 1000, 'reliability': 'reliable',
            'durability': 'transient_local', 'deadline': {'sec': 9223372036, 'nsec': 854775807},
            'lifespan': {'sec': 9223372036, 'nsec': 854775807}, 'liveliness': 'automatic',
            'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
            'avoid_ros_namespace_conventions': False}]
    hashes = {e['topic_metadata']['name']: e['topic_metadata']['type_description_hash']
              for e in info['topics_with_message_count']}
    assert hashes['/joint_states'] == \
        'RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e'
    assert text.startswith('rosbag2_bagfile_information:\n  version: 9\n')
    with BagReader(sample.path) as reader:
        assert reader.rosbag2_metadata == info          # the MCAP 'rosbag2' record
        assert reader.bag_metadata == info


def test_finish_is_idempotent_and_closes(tmp_path):
    writer = BagWriter(tmp_path / 'bag')
    writer.add_topic('/clock', 'rosgraph_msgs/Clock')
    writer.write('/clock', encode_clock(5), 5)
    info = writer.finish()
    assert writer.finished and writer.finish() is info
    assert info['message_count'] == 1
    with pytest.raises(BagError, match='already finished'):
        writer.write('/clock', encode_clock(6), 6)
    with pytest.raises(BagError, match='already finished'):
        writer.add_topic('/x', 'rosgraph_msgs/msg/Clock')


def test_context_manager_finishes_on_exception(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with BagWriter(tmp_path / 'bag') as writer:
            writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
            writer.write('/clock', encode_clock(1), 1)
            raise KeyboardInterrupt
    with BagReader(tmp_path / 'bag') as reader:
        assert reader.complete and reader.message_count == 1


def test_compressions_and_empty_bag(tmp_path):
    for compression in ('none', 'lz4', 'zstd'):
        sample = write_sample_bag(tmp_path / compression, compression=compression)
        with BagReader(sample.path) as reader:
            assert [(m.topic, m.log_time_ns, m.data) for m in reader
                    if m.topic == '/joint_states'] == \
                [('/joint_states', t, d) for t, d in sample.written['/joint_states']]
    with BagWriter(tmp_path / 'empty', custom_data={}) as writer:
        writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    with RosbagsReader(tmp_path / 'empty') as reader:
        assert reader.message_count == 0
    with BagReader(tmp_path / 'empty') as reader:
        assert reader.message_count == 0 and list(reader) == []
        assert reader.custom_data == {} and reader.bag_metadata['custom_data'] is None


def test_add_topic_rules(tmp_path):
    with BagWriter(tmp_path / 'bag') as writer:
        first = writer.add_topic('/a', 'sensor_msgs/msg/JointState')
        assert writer.add_topic('/a', 'sensor_msgs/JointState') == first
        with pytest.raises(BagError, match='already has type'):
            writer.add_topic('/a', 'rosgraph_msgs/msg/Clock')
        with pytest.raises(BagError, match='no message definition'):
            writer.add_topic('/b', 'no_such_pkg/msg/Nothing')
        with pytest.raises(BagError, match='not of the form'):
            writer.add_topic('/b', 'JointState')
        with pytest.raises(BagError, match='unknown topic'):
            writer.write('/nope', b'', 0)
        with pytest.raises(BagError, match='log time'):
            writer.write(first, b'', -1)
        with pytest.raises(BagError, match='log time'):
            writer.write(first, b'', 1.5)
        best_effort = QosProfile(reliability='best_effort', durability='volatile', depth=10,
                                 deadline_ns=1_500_000_000)
        writer.add_topic('/c', 'rosgraph_msgs/msg/Clock', offered_qos_profiles=[best_effort])
        with pytest.raises(BagError, match='reliability'):
            QosProfile(reliability='sometimes')
    with RosbagsReader(tmp_path / 'bag') as reader:
        (qos,) = [c for c in reader.connections if c.topic == '/c'][0].ext.offered_qos_profiles
        assert (qos.reliability.name, qos.durability.name, qos.depth) == \
            ('BEST_EFFORT', 'VOLATILE', 10)
        assert (qos.deadline.sec, qos.deadline.nsec) == (1, 500_000_000)


def test_existing_bag_is_not_overwritten(tmp_path):
    write_sample_bag(tmp_path / 'bag')
    with pytest.raises(BagExistsError, match='already holds a bag') as info:
        BagWriter(tmp_path / 'bag')
    assert str(tmp_path / 'bag') in str(info.value)
    with BagWriter(tmp_path / 'bag', overwrite=True) as writer:
        writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    with BagReader(tmp_path / 'bag') as reader:
        assert reader.message_count == 0
    (tmp_path / 'other').mkdir()
    (tmp_path / 'other' / 'metrics.yaml').write_text('a: 1\n')    # unrelated files are fine
    BagWriter(tmp_path / 'other').finish()


def test_refused_bag_is_left_as_it_was(tmp_path):
    bag = tmp_path / 'bag'
    sample = write_sample_bag(bag)
    (bag / 'metrics.json').write_text('{}')
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    with pytest.raises(BagExistsError, match='--overwrite'):
        BagWriter(bag)
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before
    with open(bag / 'bag_0.mcap', 'rb') as f:   # still a whole bag for the mcap library
        count = sum(1 for _ in make_reader(f).iter_messages())
    assert count == sum(len(v) for v in sample.written.values())


def test_replacing_a_bag_removes_what_was_derived_from_it(tmp_path):
    bag = tmp_path / 'bag'
    write_sample_bag(bag)
    for name in DERIVED_FILES:
        (bag / name).write_text('old run')
    (bag / 'notes.txt').write_text('mine')
    with BagWriter(bag, overwrite=True, keep=[bag / 'params.yaml']) as writer:
        writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    names = sorted(p.name for p in bag.iterdir())
    assert names == sorted(['bag_0.mcap', 'metadata.yaml', 'notes.txt', 'params.yaml'])
    assert (bag / 'params.yaml').read_text() == 'old run'   # kept: the run's own config file


def test_bad_arguments(tmp_path):
    with pytest.raises(BagError, match='compression'):
        BagWriter(tmp_path / 'a', compression='gzip')
    with pytest.raises(BagError, match='chunk_messages'):
        BagWriter(tmp_path / 'b', chunk_messages=0)
    with pytest.raises(BagError, match='custom_data'):
        BagWriter(tmp_path / 'c', custom_data={'a': 1})
    with pytest.raises(BagError, match='reserved'):
        BagWriter(tmp_path / 'd', metadata={'rosbag2': {}})
    (tmp_path / 'file').write_text('x')
    with pytest.raises(BagError, match='cannot create bag'):
        BagWriter(tmp_path / 'file' / 'bag')


def test_flush_policy_bounds_the_unflushed_tail(tmp_path):
    """While writing, everything but the open chunk (< chunk_messages) is on disk."""
    writer = BagWriter(tmp_path / 'live', chunk_messages=50)
    channel = writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    for n in (1, 49, 50, 51, 173):
        while writer.message_count < n:
            t = writer.message_count * TS_NS
            writer.write(channel, encode_clock(t), t)
        with BagReader(writer.mcap_path) as reader:       # read the file as it is now
            assert not reader.complete
            assert reader.message_count == n - n % 50
            assert [m.log_time_ns for m in reader] == [k * TS_NS for k in range(n - n % 50)]
            assert reader.custom_data == {}
    writer.flush()
    with BagReader(writer.mcap_path) as reader:
        assert reader.message_count == 173
    writer.set_custom_data('servo_sim.result', 'ok')
    writer.add_metadata('servo_sim.result', {'ticks': '173'})
    writer.finish()
    with BagReader(tmp_path / 'live') as reader:
        assert reader.custom_data == {'servo_sim.result': 'ok'}
        assert reader.metadata_records['servo_sim.result'] == {'ticks': '173'}


def test_flush_before_the_first_message_keeps_the_topics(tmp_path):
    """flush() writes a chunk holding only the Schema/Channel records: a writer killed
    before its first message still leaves its topics; finished, every reader reads on."""
    writer = BagWriter(tmp_path / 'early')
    writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    writer.flush()
    with BagReader(writer.mcap_path) as reader:          # as a SIGKILL would leave it
        assert not reader.complete
        assert sorted(reader.topics) == ['/clock'] and reader.message_count == 0
    channel = writer.add_topic('/late', 'rosgraph_msgs/msg/Clock')
    writer.write(channel, encode_clock(5 * TS_NS), 5 * TS_NS)
    writer.finish()
    with open(writer.mcap_path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = sorted(c.topic for c in reader.get_summary().channels.values())
        got = [(m.channel.topic, m.message.log_time) for m in reader.iter_decoded_messages()]
    assert topics == ['/clock', '/late'] and got == [('/late', 5 * TS_NS)]
    with RosbagsReader(tmp_path / 'early') as bag:
        assert sorted(bag.topics) == ['/clock', '/late']
        assert [t for _, t, _ in bag.messages()] == [5 * TS_NS]


def test_chunk_size_limit_also_flushes(tmp_path):
    writer = BagWriter(tmp_path / 'big', chunk_size=4096, chunk_messages=10**6)
    channel = writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    payload = bytes(1000)
    for k in range(20):
        writer.write(channel, payload, k)
    with BagReader(writer.mcap_path) as reader:
        assert 15 <= reader.message_count < 20
    writer.finish()


def test_log_time_order_across_topics(tmp_path):
    with BagWriter(tmp_path / 'bag', chunk_messages=3) as writer:
        a = writer.add_topic('/a', 'rosgraph_msgs/msg/Clock')
        b = writer.add_topic('/b', 'rosgraph_msgs/msg/Clock')
        for t in (50, 10, 40, 20, 30, 0, 60):
            writer.write(a if t % 20 else b, encode_clock(t), t)
    with BagReader(tmp_path / 'bag') as reader:
        assert [m.log_time_ns for m in reader] == [0, 10, 20, 30, 40, 50, 60]
        assert [m.log_time_ns for m in reader.messages(['/b'], start_ns=10, end_ns=60)] == \
            [20, 40]
        assert not math.isnan(reader.duration_ns) and reader.duration_ns == 60


def test_sequence_numbers_count_each_topic_from_one(tmp_path):
    """The MCAP sequence of a message is its 1-based number on its topic."""
    with BagWriter(tmp_path / 'seq', chunk_messages=3) as writer:
        clock = writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        writer.add_topic('/other', 'rosgraph_msgs/msg/Clock')
        for k in range(10):
            writer.write(clock, encode_clock(k), k)
            if k % 3 == 0:
                writer.write('/other', encode_clock(k), k)
        with pytest.raises(BagError, match='unknown topic'):
            writer.write(99, encode_clock(0), 0)
    with open(tmp_path / 'seq' / 'seq_0.mcap', 'rb') as stream:
        got = [(channel.topic, message.sequence)
               for _, channel, message in make_reader(stream).iter_messages()]
    assert [s for t, s in got if t == '/clock'] == list(range(1, 11))
    assert [s for t, s in got if t == '/other'] == [1, 2, 3, 4]
    with pytest.raises(BagError, match='already finished'):
        writer.write(clock, encode_clock(0), 0)


def test_write_many_writes_what_write_writes(tmp_path):
    """``write_many`` in batches of 31 = one ``write`` (a batch of one) per message: the
    same file, byte for byte (sequences, chunk boundaries across batches); ``chunk_room``
    counts down to the next chunk."""
    messages = [(k % 3, encode_clock(k * TS_NS), k * TS_NS) for k in range(257)]
    files = []
    for batched in (False, True):
        path = tmp_path / str(batched) / 'bag'
        with BagWriter(path, chunk_messages=50) as writer:
            ids = [writer.add_topic(f'/t{n}', 'rosgraph_msgs/msg/Clock') for n in range(3)]
            assert writer.chunk_room == 50
            todo = [(ids[n], data, t, t) for n, data, t in messages]
            if batched:
                for start in range(0, len(todo), 31):
                    writer.write_many(todo[start:start + 31])
            else:
                for channel, data, t, _ in todo:
                    writer.write(channel, data, t)
            assert writer.chunk_room == 50 - 257 % 50
        files.append(writer.mcap_path.read_bytes())
    assert files[0] == files[1]
    assert [s for _, s, _, _, _ in _messages(path)] == [k // 3 + 1 for k in range(257)]


def _messages(path):
    with open(next(path.glob('*.mcap')), 'rb') as stream:
        return [(channel.topic, message.sequence, message.log_time, message.publish_time,
                 message.data) for _, channel, message in make_reader(stream).iter_messages()]


@pytest.mark.parametrize('bad, match', [
    ((99, b'x', 5, 5), 'unknown channel id 99'),
    ((1, b'x', -1, 5), r'log time -1 must be an int in \[0, 2\*\*64\)'),
    ((1, b'x', 2 ** 64, 5), r'log time 18446744073709551616 must be'),
    ((1, b'x', 5.0, 5), r'log time 5.0 must be'),
    ((1, b'x', 5, -1), r'publish time -1 must be an int in \[0, 2\*\*64\)'),
])
def test_write_many_stops_at_a_bad_message(tmp_path, bad, match):
    """The messages before a bad one are written, none after it."""
    with BagWriter(tmp_path / 'bag') as writer:
        clock = writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        assert clock == 1
        good = [(clock, encode_clock(t), t, t) for t in (1, 2)]
        with pytest.raises(BagError, match=match):
            writer.write_many(good + [bad] + [(clock, encode_clock(3), 3, 3)])
        writer.write(clock, encode_clock(4), 4)
    got = [(s, t) for _, s, t, _, _ in _messages(tmp_path / 'bag')]
    assert got == [(1, 1), (2, 2), (3, 4)]
    with pytest.raises(BagError, match='already finished'):
        writer.write_many(good)


def test_a_full_disk_ends_the_bag_readable(small_disk):
    """Written until a 1 MiB file system is full: the write that fails raises one BagError
    that says what the bag holds; the bag is closed at its last flushed chunk, and the mcap
    library, rosbags and BagReader all read the same messages, every tick once from 0."""
    from servo_sim.bag.writer import RESERVE_FILE
    from servo_sim.core.cdr import encode_joint_state
    out = small_disk / 'bag'
    writer = BagWriter(out, compression='none')
    assert (out / RESERVE_FILE).stat().st_blocks * 512 >= 256 * 1024
    channel = writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    payload = 'x' * 400   # ~0.5 kB a message: the disk is full after ~2,000 of them
    with pytest.raises(BagError) as caught:
        for k in range(100_000):
            writer.write(channel, encode_joint_state(stamp_ns=k * TS_NS, names=(payload,),
                                                     position=(0.001 * k,)), k * TS_NS)
    message = str(caught.value)
    assert '\n' not in message
    assert 'cannot write: No space left on device; the bag is closed with the ' in message
    kept = int(message.split('closed with the ')[1].split()[0])
    assert 1000 < kept < k
    assert writer.finished and not (out / RESERVE_FILE).exists()
    with open(out / 'bag_0.mcap', 'rb') as fh:
        stamps = [m.log_time for _, _, m in make_reader(fh).iter_messages()]
    assert stamps == [i * TS_NS for i in range(kept)]
    with RosbagsReader(out) as reader:
        assert reader.message_count == kept
        assert [t for _, t, _ in reader.messages()] == stamps
    with BagReader(out) as reader:
        assert reader.message_count == kept
        assert 'No space left on device' in reader.custom_data['servo_sim.damaged']
    writer.finish()   # idempotent: nothing more to do
