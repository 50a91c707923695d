"""BagReader: foreign bags, unfinished files, and one-line BagErrors for broken input."""
import os

from bag_support import TICKS, write_sample_bag
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer as Ros2Writer
import pytest

from servo_sim.bag import BagReader, message_definition
from servo_sim.bag.reader import MAGIC
from servo_sim.core.cdr import decode_clock, decode_joint_state
from servo_sim.errors import BagError


def _write_foreign(path):
    """A bag written by mcap-ros2-support, no metadata.yaml: the MCAP file only."""
    with open(path, 'wb') as f:
        writer = Ros2Writer(f)
        joint = writer.register_msgdef('sensor_msgs/msg/JointState',
                                       message_definition('sensor_msgs/msg/JointState'))
        clock = writer.register_msgdef('rosgraph_msgs/msg/Clock',
                                       message_definition('rosgraph_msgs/msg/Clock'))
        for k in range(50):
            t = 10**9 + k * 10**6
            stamp = {'sec': t // 10**9, 'nanosec': t % 10**9}
            writer.write_message('/clock', clock, {'clock': stamp}, log_time=t)
            writer.write_message('/joint_states', joint, {
                'header': {'stamp': stamp, 'frame_id': ''}, 'name': ['j'],
                'position': [0.5 * k], 'velocity': [], 'effort': [1.0]}, log_time=t)
        writer.finish()


def test_foreign_mcap_ros2_bag_is_readable(tmp_path):
    path = tmp_path / 'foreign.mcap'
    _write_foreign(path)
    with BagReader(path) as reader:
        assert reader.complete and reader.bag_dir is None
        assert {t.name: (t.msgtype, t.message_count) for t in reader.topics.values()} == {
            '/clock': ('rosgraph_msgs/msg/Clock', 50),
            '/joint_states': ('sensor_msgs/msg/JointState', 50)}
        assert reader.topics['/clock'].offered_qos_profiles == ''
        assert reader.custom_data == {} and reader.rosbag2_metadata is None
        messages = list(reader)
    joints = [decode_joint_state(m.data) for m in messages if m.topic == '/joint_states']
    assert [j.position for j in joints] == [(0.5 * k,) for k in range(50)]
    assert [j.effort for j in joints] == [(1.0,)] * 50
    clocks = [decode_clock(m.data) for m in messages if m.topic == '/clock']
    assert clocks == [10**9 + k * 10**6 for k in range(50)]
    (tmp_path / 'dir').mkdir()                     # a bag directory without metadata.yaml
    os.replace(path, tmp_path / 'dir' / 'foreign.mcap')
    with BagReader(tmp_path / 'dir') as reader:
        assert reader.bag_dir == tmp_path / 'dir' and reader.bag_metadata is None
        assert reader.message_count == 100


def _broken(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _expect_error(path, match):
    with pytest.raises(BagError, match=match) as info:
        with BagReader(path) as reader:
            list(reader)
    text = str(info.value)
    assert str(path) in text and '\n' not in text
    return text


@pytest.fixture
def finished(tmp_path):
    sample = write_sample_bag(tmp_path / 'good')
    return (sample.path / 'good_0.mcap').read_bytes()


def test_non_mcap_files_raise(tmp_path):
    _expect_error(_broken(tmp_path, 'empty.mcap', b''), 'empty file')
    _expect_error(_broken(tmp_path, 'text.mcap', b'hello world\n' * 50), 'not an MCAP file')
    _expect_error(_broken(tmp_path, 'random.mcap', os.urandom(4096)), 'not an MCAP file')
    _expect_error(_broken(tmp_path, 'magic.mcap', MAGIC), 'no complete Header')
    _expect_error(_broken(tmp_path, 'garbage.mcap', MAGIC + b'\x07' + os.urandom(4096)),
                  'first record is not a Header')
    _expect_error(tmp_path / 'missing.mcap', 'no such bag')
    (tmp_path / 'nobag').mkdir()
    _expect_error(tmp_path / 'nobag', 'no .mcap file')


def test_corrupt_finished_file_raises(tmp_path, finished):
    with open(_broken(tmp_path, 'good.mcap', finished), 'rb') as f:
        chunk = make_reader(f).get_summary().chunk_indexes[2]
    flipped = bytearray(finished)
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    flipped[middle:middle + 16] = bytes(16)
    _expect_error(_broken(tmp_path, 'zeroed.mcap', bytes(flipped)), 'corrupt MCAP')
    summary = bytearray(finished)
    summary[-300:-290] = b'\xff' * 10
    _expect_error(_broken(tmp_path, 'summary.mcap', bytes(summary)), 'CRC')
    cut_inside = finished[:len(finished) // 2] + finished[-8:]     # claims to be complete
    _expect_error(_broken(tmp_path, 'spliced.mcap', cut_inside), 'corrupt MCAP')


def test_truncated_file_is_read_up_to_the_cut(tmp_path, finished):
    """A file cut anywhere (a killed writer) yields a clean prefix of the messages."""
    with BagReader(_broken(tmp_path, 'whole.mcap', finished)) as reader:
        full = list(reader)
    seen = set()
    for fraction in (0.1, 0.3, 0.5, 0.7, 0.85):
        cut = int(len(finished) * fraction)
        with BagReader(_broken(tmp_path, f'cut{cut}.mcap', finished[:cut])) as reader:
            assert not reader.complete and not reader.indexed
            got = list(reader)
            assert reader.message_count == len(got)
        assert got == full[:len(got)]
        seen.add(len(got))
    assert len(seen) > 3 and min(seen) < len(full)


def test_header_only_cut_raises(tmp_path, finished):
    _expect_error(_broken(tmp_path, 'head.mcap', finished[:12]), 'no complete Header')


def test_non_ros2_mcap_raises(tmp_path):
    path = tmp_path / 'json.mcap'
    with open(path, 'wb') as f:
        writer = McapWriter(f)
        writer.start(profile='', library='test')
        schema = writer.register_schema('Thing', 'jsonschema', b'{}')
        channel = writer.register_channel('/thing', 'json', schema)
        writer.add_message(channel, 1, b'{}', 1)
        writer.finish()
    _expect_error(path, "message encoding 'json'")
    path = tmp_path / 'noschema.mcap'
    with open(path, 'wb') as f:
        writer = McapWriter(f)
        writer.start(profile='ros2', library='test')
        channel = writer.register_channel('/raw', 'cdr', 0)
        writer.add_message(channel, 1, b'\x00\x01\x00\x00', 1)
        writer.finish()
    _expect_error(path, 'no schema')
    path = tmp_path / 'nothing.mcap'
    with open(path, 'wb') as f:
        writer = McapWriter(f)
        writer.start(profile='', library='test')
        writer.finish()
    _expect_error(path, 'not a ROS 2 bag')


def test_bad_metadata_yaml_raises(tmp_path):
    sample = write_sample_bag(tmp_path / 'bag')
    (sample.path / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
    _expect_error(sample.path, 'not valid YAML')
    (sample.path / 'metadata.yaml').write_text('something: else\n')
    _expect_error(sample.path, 'not rosbag2 metadata')
    with BagReader(sample.path / 'bag_0.mcap') as reader:      # the .mcap itself still reads
        assert reader.message_count == sample.count


def test_topic_and_time_filters(sample):
    with BagReader(sample.path) as reader:
        clocks = list(reader.messages('/clock', start_ns=10 * 10**6, end_ns=20 * 10**6))
        assert [m.log_time_ns for m in clocks] == [k * 10**6 for k in range(10, 20)]
        assert list(reader.messages(['/nothing'])) == []
        both = list(reader.messages(['/clock', '/diagnostics']))
        assert len(both) == TICKS + 3
        assert set(reader.message_definitions) == set(sample.types.values())
