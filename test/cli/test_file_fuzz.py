"""Damaged bags given to ``report``, ``replay`` and ``reindex``: one line and exit 1 each,
never a traceback or a hang; what a tool still accepts is read right (issue 16, files).

The bag is a real recording (``experiment linear --single-process``).  Every corruption is
seeded, so each run tries the same files.  The tools run in this process (their ``main``)
under a time bound; a tool that raises fails the test with the traceback.
"""

from __future__ import annotations

import os
import random
import re
import shutil
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from mcap.reader import make_reader
import pytest
from rosbags.highlevel import AnyReader

from servo_sim.cli import reindex as reindex_cli
from servo_sim.cli import report as report_cli
from servo_sim.nodes import replay as replay_node

BIN = Path(sys.executable).parent
#: sim time of the source recording [s]
DURATION = 0.2
#: longest one tool may take on one damaged bag [s] (the good bag takes well under 1 s)
BOUND_S = 30
#: corruptions of each kind (truncation offsets, bit flips)
CUTS = 24
FLIPS = 32
SEED = 16


class Hang(Exception):
    """A tool ran past BOUND_S."""


@contextmanager
def bounded(seconds: float) -> Iterator[None]:
    """Raise Hang in this (the main) thread once ``seconds`` have passed."""
    def expire(signum: int, frame: object) -> None:
        raise Hang(f'still running after {seconds} s')
    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


@pytest.fixture(scope='module')
def source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short real recording: bag directory with metadata.yaml and one .mcap."""
    root = tmp_path_factory.mktemp('fuzz')
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    done = subprocess.run([str(BIN / 'experiment'), 'linear', '--single-process',
                           '--duration', str(DURATION), '--out', str(root / 'linear')],
                          env=env, capture_output=True, text=True, timeout=120, cwd=root)
    assert done.returncode == 0, done.stderr
    bag = root / 'linear'
    for derived in ('metrics.json', 'response.png'):
        (bag / derived).unlink(missing_ok=True)
    return bag


def _mcap(bag: Path) -> Path:
    return next(bag.glob('*.mcap'))


# --- the corruptions: name -> function(bag directory) that damages it in place ---------------
def _rewrite(transform: Callable[[bytes], bytes]) -> Callable[[Path], None]:
    def damage(bag: Path) -> None:
        path = _mcap(bag)
        path.write_bytes(transform(path.read_bytes()))
    return damage


def _flip(offset_fraction: float, bit: int) -> Callable[[bytes], bytes]:
    def flip(data: bytes) -> bytes:
        out = bytearray(data)
        out[int(offset_fraction * (len(data) - 1))] ^= 1 << bit
        return bytes(out)
    return flip


def _metadata(text: str) -> Callable[[Path], None]:
    def damage(bag: Path) -> None:
        (bag / 'metadata.yaml').write_text(text)
    return damage


def _other_type(bag: Path) -> None:
    """Rewrite the bag (mcap library) with /joint_states as std_msgs/msg/String."""
    from mcap.writer import Writer
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    path = _mcap(bag)
    with open(path, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(channel.topic, message.log_time, message.data)
                    for _, channel, message in reader.iter_messages()]
    channels = {c.topic: c for c in summary.channels.values()}
    string = store.types['std_msgs/msg/String']
    with open(path, 'wb') as f:
        writer = Writer(f)
        writer.start('ros2', 'fuzz')
        ids = {}
        for topic, channel in channels.items():
            schema = summary.schemas[channel.schema_id]
            name, text = schema.name, schema.data
            metadata = dict(channel.metadata)
            if topic.endswith('/joint_states'):
                name, text = 'std_msgs/msg/String', b'string data\n'
                metadata['topic_type_hash'] = store.hash_rihs01(name)
            sid = writer.register_schema(name, 'ros2msg', text)
            ids[topic] = writer.register_channel(topic, 'cdr', sid, metadata)
        for topic, log_time, data in messages:
            if topic.endswith('/joint_states'):
                data = bytes(store.serialize_cdr(string(data='not a joint state'),
                                                 'std_msgs/msg/String'))
            writer.add_message(ids[topic], log_time, data, log_time)
        writer.finish()


def _bomb(indent: str) -> str:
    """Billion laughs, as mapping entries at ``indent``: 9**10 items once every alias is
    expanded."""
    lines = [f'{indent}a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]']
    for k in range(1, 10):
        lines.append(f'{indent}a{k}: &a{k} [' + ', '.join([f'*a{k - 1}'] * 9) + ']')
    return '\n'.join(lines) + '\n'


def corruptions(size_hint: int = 200_000) -> list[tuple[str, Callable[[Path], None]]]:
    """Every damaged variant tried: (name, damage)."""
    rng = random.Random(SEED)
    cases: list[tuple[str, Callable[[Path], None]]] = [
        ('empty', _rewrite(lambda d: b'')),
        ('magic only', _rewrite(lambda d: d[:8])),
        ('text', _rewrite(lambda d: b'this is not an MCAP file\n' * 100)),
        ('random bytes', _rewrite(lambda d: random.Random(SEED).randbytes(len(d)))),
        ('zeros', _rewrite(lambda d: bytes(len(d)))),
        ('a PNG', _rewrite(lambda d: b'\x89PNG\r\n\x1a\n' + d[8:])),
        ('no .mcap', lambda bag: _mcap(bag).unlink()),
        ('another message type', _other_type),
        ('metadata.yaml not YAML', _metadata('rosbag2_bagfile_information: [: : {\n')),
        ('metadata.yaml a list', _metadata('- 1\n- 2\n')),
        ('metadata.yaml empty', _metadata('')),
        ('metadata.yaml YAML bomb', _metadata('rosbag2_bagfile_information:\n'
                                              + _bomb('  ') + '  version: 9\n')),
        ('metadata.yaml names a missing file', lambda bag: (bag / 'metadata.yaml').write_text(
            (bag / 'metadata.yaml').read_text().replace(_mcap(bag).name, 'gone_0.mcap'))),
        ('metadata.yaml version 99', lambda bag: (bag / 'metadata.yaml').write_text(
            re.sub(r'version: \d+', 'version: 99', (bag / 'metadata.yaml').read_text(),
                   count=1))),
    ]
    for k in range(CUTS):
        fraction = (k + 0.5) / CUTS if k < CUTS - 4 else None
        if fraction is None:   # the last bytes: footer, magic, summary offsets
            tail = (1, 8, 20, 40)[k - (CUTS - 4)]
            cases.append((f'cut {tail} bytes short',
                          _rewrite(lambda d, tail=tail: d[:len(d) - tail])))
        else:
            cases.append((f'cut at {fraction:.3f}',
                          _rewrite(lambda d, f=fraction: d[:int(f * len(d))])))
    for _ in range(FLIPS):
        fraction, bit = rng.random(), rng.randrange(8)
        cases.append((f'bit {bit} flipped at {fraction:.4f}', _rewrite(_flip(fraction, bit))))
    return cases


CASES = corruptions()


# --- running the tools ------------------------------------------------------------------------
def _run_tool(tool: str, bag: Path, capsys: pytest.CaptureFixture) -> tuple[int, str, str]:
    """Run ``tool`` on ``bag`` in this process; (exit code, stdout, stderr)."""
    capsys.readouterr()
    with bounded(BOUND_S):
        if tool == 'report':
            code = report_cli.main([str(bag), '--no-figures'])
        elif tool == 'reindex':
            code = reindex_cli.main([str(bag)])
        else:
            code = replay_node.main(['replay', str(bag), '--rate', '1000'])
    out, err = capsys.readouterr()
    return code, out, err


def _published(out: str) -> int:
    match = re.search(r'published (\d+) messages', out)
    assert match, out
    return int(match.group(1))


def _readable_by_the_ecosystem(bag: Path) -> int:
    """Messages the mcap library (CRCs checked) and rosbags read from ``bag`` (equal)."""
    with open(_mcap(bag), 'rb') as f:
        count = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    with AnyReader([bag]) as reader:
        assert sum(1 for _ in reader.messages()) == count
    return count


@pytest.mark.parametrize('tool', ['report', 'replay', 'reindex'])
@pytest.mark.parametrize('name, damage', CASES, ids=[name for name, _ in CASES])
def test_a_damaged_bag_gets_one_line_or_a_right_answer(name, damage, tool, source, tmp_path,
                                                       capsys, faults):
    bag = tmp_path / 'linear'
    shutil.copytree(source, bag)
    damage(bag)
    code, out, err = _run_tool(tool, bag, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert 'Traceback' not in err
    if code != 0:
        assert code == 1, (code, err)
        assert len(lines) == 1, err
        assert lines[0].startswith(f'{tool}: '), lines[0]
        assert str(bag) in lines[0], lines[0]
        faults.add('bag files', f'{tool}: damaged bags', refused=1)
        return
    # accepted: only what is still a bag, and read right
    faults.add('bag files', f'{tool}: damaged bags', accepted=1)
    assert not lines or all(': warning: ' in ln for ln in lines), err
    with open(_mcap(source), 'rb') as f:
        total = sum(1 for _ in make_reader(f).iter_messages())
    if tool == 'reindex':   # a repaired bag: the ecosystem reads it, a prefix of the source
        assert _readable_by_the_ecosystem(bag) <= total
    elif tool == 'replay':
        assert _published(out) <= total
    else:
        reference = report_cli.load_recording(source)
        got = report_cli.load_recording(bag)
        assert len(got.trace) <= len(reference.trace)
        assert (got.trace.t_ns == reference.trace.t_ns[:len(got.trace)]).all()
        for signal_name in ('reference', 'theta_s'):
            assert (got.trace[signal_name]
                    == reference.trace[signal_name][:len(got.trace)]).all(), signal_name


# --- parameter files --------------------------------------------------------------------------
def _huge(bad_last: str) -> str:
    """A 20,000-line file (about 0.4 MB) whose last line is ``bad_last``."""
    body = ''.join(f'    p{k}: {k}.5\n' for k in range(20_000))
    return f'plant:\n  ros__parameters:\n{body}    {bad_last}\n'


#: (name, file text, the line named, a fragment of the reason, rcl refuses the file too)
PARAM_FILES = [
    ('wrong type', 'plant:\n  ros__parameters:\n    gear_ratio: "abc"\n', 3,
     "'plant.gear_ratio'", False),
    ('out of range', 'p_controller:\n  ros__parameters:\n    rate_hz: -5.0\n', 3,
     "'p_controller.rate_hz'", False),
    ('unclosed quote', 'plant:\n  ros__parameters:\n    gear_ratio: "100\n', 4,
     'not valid YAML', True),
    ('tab indentation', 'plant:\n\tros__parameters:\n', 2, 'not valid YAML', True),
    ('YAML bomb', 'plant:\n  ros__parameters:\n' + _bomb('    '), 4, 'aliases', True),
    ('mixed sequence', 'plant:\n  ros__parameters:\n    a: [1, "x"]\n', 3, 'same type', True),
    ('no value', 'plant:\n  ros__parameters:\n    gear_ratio:\n', 3, 'no value', True),
    ('huge, bad last line', _huge('gear_ratio: [1, 2]'), 20_003, "'plant.gear_ratio'", False),
]


@pytest.mark.parametrize('name, text, line, reason, rcl_too', PARAM_FILES,
                         ids=[p[0] for p in PARAM_FILES])
def test_a_bad_parameter_file_gets_one_line_naming_file_line_and_key(
        name, text, line, reason, rcl_too, tmp_path, capsys, faults):
    """``experiment FILE`` refuses the file before anything starts: exit 1 and one line
    ``experiment: FILE:LINE: ...``; where rcl refuses the file too (rcl is the oracle), a
    node started with it says the same in one line and exits 2."""
    from rcl_oracle import node_overrides, RclRefused
    from servo_sim.cli import experiment as experiment_cli

    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    capsys.readouterr()
    with bounded(BOUND_S):
        code = experiment_cli.main([str(path), '--out', str(tmp_path / 'bag')])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 1 and out == '', (code, out, err)
    assert len(lines) == 1 and lines[0].startswith(f'experiment: {path}:{line}: '), err
    assert reason in lines[0], lines[0]
    assert not (tmp_path / 'bag').exists()
    faults.add('parameter files', 'experiment: bad files', refused=1)
    try:
        node_overrides(path, node='plant')
        refused_by_rcl = False
    except RclRefused:
        refused_by_rcl = True
    assert refused_by_rcl == rcl_too
    if not rcl_too:
        return
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    done = subprocess.run([str(BIN / 'plant'), '--ros-args', '--params-file', str(path)],
                          env=env, capture_output=True, text=True, timeout=BOUND_S)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert lines[0].startswith(f'error: {path}:{line}: ') and reason in lines[0], lines[0]
    faults.add('parameter files', 'node --params-file: bad files', refused=1)


def test_a_file_of_many_unknown_names_gets_a_bounded_number_of_notes(tmp_path, capsys):
    """Unknown names are ignored as a node ignores them, each noted up to MAX_NOTES, the
    rest counted in one line (a 5,000-name file does not flood the terminal)."""
    from servo_sim.cli import experiment as experiment_cli

    path = tmp_path / 'many.yaml'
    path.write_text('plant:\n  ros__parameters:\n'
                    + ''.join(f'    unknown_{k}: 1.0\n' for k in range(5000)))
    capsys.readouterr()
    code = experiment_cli.main([str(path), '--duration', '-1', '--out', str(tmp_path / 'b')])
    lines = capsys.readouterr().err.strip().splitlines()
    notes = [ln for ln in lines if ln.startswith('experiment: note: ')]
    assert code != 0
    assert len(notes) == experiment_cli.MAX_NOTES + 1, lines
    assert notes[0].startswith(f'experiment: note: {path}:3: ') and 'unknown_0' in notes[0]
    assert notes[-1] == (f'experiment: note: ... and {5000 - experiment_cli.MAX_NOTES} more '
                         f'notes of the same kinds')
