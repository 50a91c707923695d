"""reindex after a lost metadata.yaml and after SIGKILL of a real writer process."""
import os
from pathlib import Path
import signal
import subprocess
import sys

from bag_support import CUSTOM, write_sample_bag
from mcap.reader import make_reader
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader
import yaml

from servo_sim.bag import BagReader, reindex
from servo_sim.bag.writer import DEFAULT_CHUNK_MESSAGES
from servo_sim.cli.reindex import main
from servo_sim.core.cdr import decode_joint_state
from servo_sim.errors import BagError

ROOT = Path(__file__).resolve().parents[2]

# A recorder stand-in: a 1-joint JointState stream at 1 kHz sim time, default chunk policy.
# argv: bag dir, messages to write (then report and hang) or 0 (stream, report every 250).
CHILD = r'''
import sys, time
from servo_sim.bag import BagWriter
from servo_sim.core.cdr import encode_joint_state
writer = BagWriter(sys.argv[1], custom_data={'servo_sim.preset': 'killed'},
                   metadata={'servo_sim': {'config': 'plant: {}'}})
channel = writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
stop = int(sys.argv[2]) or 10**7
for k in range(stop):
    t = k * 1_000_000
    writer.write(channel, encode_joint_state(stamp_ns=t, names=('joint1',),
                                             position=(0.001 * k,), velocity=(1.0,)), t)
    if not int(sys.argv[2]) and (k + 1) % 250 == 0:
        print(k + 1, flush=True)
print(stop, flush=True)
time.sleep(60)
'''


def _killed_bag(bag, count, *, until=None):
    """Run CHILD, SIGKILL it once it reports ``count`` (or >= ``until``); return last report."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    proc = subprocess.Popen([sys.executable, '-c', CHILD, str(bag), str(count)], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, text=True)
    try:
        while True:
            line = proc.stdout.readline()
            assert line, 'writer process died before reporting'
            reported = int(line)
            if until is None or reported >= until:
                break
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
    return reported


def _check_prefix(reader, n):
    messages = list(reader)
    assert len(messages) == n == reader.message_count
    for k, message in enumerate(messages):
        msg = decode_joint_state(message.data)
        assert message.log_time_ns == msg.stamp_ns == k * 1_000_000
        assert msg.position == (0.001 * k,)


def test_reindex_rebuilds_deleted_metadata(tmp_path):
    sample = write_sample_bag(tmp_path / 'bag')
    original = (sample.path / 'metadata.yaml').read_text()
    (sample.path / 'metadata.yaml').unlink()
    info = reindex(sample.path)
    assert (sample.path / 'metadata.yaml').read_text() == original
    assert info['message_count'] == sample.count and info['custom_data'] == CUSTOM
    with RosbagsReader(sample.path) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == \
            {topic: len(v) for topic, v in sample.written.items()}


def test_sigkill_mid_stream_loses_at_most_one_chunk(tmp_path):
    """Killed after 4950 of a 5000-message stream: the 4900 of the full chunks survive."""
    bag = tmp_path / 'killed'
    assert _killed_bag(bag, 4950) == 4950
    assert not (bag / 'metadata.yaml').exists()
    survivors = 4950 - 4950 % DEFAULT_CHUNK_MESSAGES
    with BagReader(bag) as reader:
        assert not reader.complete
        _check_prefix(reader, survivors)
        assert reader.custom_data == {'servo_sim.preset': 'killed'}
        assert reader.metadata_records['servo_sim'] == {'config': 'plant: {}'}
    info = reindex(bag)
    assert info['message_count'] == survivors
    assert info['topics_with_message_count'][0]['message_count'] == survivors
    assert info['custom_data'] == {'servo_sim.preset': 'killed'}
    assert info['duration']['nanoseconds'] == (survivors - 1) * 1_000_000
    with BagReader(bag) as reader:                 # repaired: finished and indexed now
        assert reader.complete and reader.indexed
        _check_prefix(reader, survivors)
    with RosbagsReader(bag) as reader:
        assert reader.message_count == survivors == sum(1 for _ in reader.messages())
    with open(bag / 'killed_0.mcap', 'rb') as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == survivors


def test_sigkill_at_a_random_moment(tmp_path):
    """Killed while streaming: a clean prefix with all but the open chunk survives."""
    bag = tmp_path / 'streaming'
    reported = _killed_bag(bag, 0, until=5000)
    with BagReader(bag) as reader:
        n = reader.message_count
        assert n >= reported - reported % DEFAULT_CHUNK_MESSAGES
        _check_prefix(reader, n)
    assert reindex(bag)['message_count'] == n
    with RosbagsReader(bag) as reader:
        assert reader.message_count == n


def test_reindex_without_repair_keeps_the_file(tmp_path):
    bag = tmp_path / 'killed'
    _killed_bag(bag, 1234)
    before = (bag / 'killed_0.mcap').read_bytes()
    info = reindex(bag, repair=False)
    assert info['message_count'] == 1200
    assert (bag / 'killed_0.mcap').read_bytes() == before
    with BagReader(bag) as reader:
        assert not reader.complete and reader.message_count == 1200
        assert reader.bag_metadata == info


def test_reindex_errors(tmp_path):
    with pytest.raises(BagError, match='not a bag directory'):
        reindex(tmp_path / 'missing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagError, match='no .mcap file'):
        reindex(tmp_path / 'empty')
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'junk_0.mcap').write_bytes(b'not an mcap file')
    with pytest.raises(BagError, match='not an MCAP file'):
        reindex(tmp_path / 'junk')
    assert not (tmp_path / 'junk' / 'metadata.yaml').exists()


def test_cli(tmp_path, capsys):
    sample = write_sample_bag(tmp_path / 'bag')
    (sample.path / 'metadata.yaml').unlink()
    assert main([str(sample.path)]) == 0
    out, err = capsys.readouterr()
    assert out.startswith(f'reindexed {sample.path}: {sample.count} messages on 4 topics')
    assert err == ''
    assert yaml.safe_load((sample.path / 'metadata.yaml').read_text())
    assert main([str(tmp_path / 'nope')]) == 1
    out, err = capsys.readouterr()
    assert out == '' and err.count('\n') == 1 and err.startswith('reindex: error: ')
    assert str(tmp_path / 'nope') in err


def test_cli_process_fails_without_traceback(tmp_path):
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'junk_0.mcap').write_bytes(b'\x89MCAP0\r\n\x01garbage')
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    proc = subprocess.run([sys.executable, '-m', 'servo_sim.cli.reindex', str(tmp_path / 'junk')],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert proc.stdout == '' and proc.stderr.count('\n') == 1
    assert 'Traceback' not in proc.stderr and 'junk_0.mcap' in proc.stderr
