"""``verify``: every committed bag is reproduced by the engine; an edited copy, a bag with
run-time changes, a bag that cannot be re-run and the graph re-run."""

from __future__ import annotations

import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from servo_sim.bag import BagWriter
from servo_sim.bag.reader import BagReader
from servo_sim.cli import verify
from servo_sim.core.cdr import decode_joint_state, encode_joint_state
from servo_sim.presets import PRESETS

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _env() -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 101)),
                ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


@pytest.mark.parametrize('preset', PRESETS)
def test_every_committed_bag_is_reproduced_by_the_engine(preset):
    verdict = verify.verify(ROOT / 'bags' / preset)
    assert verdict.matches and verdict.ticks == verdict.of > 1000, verdict
    assert verdict.worst['theta_s'] <= verify.ATOL


def _edited_copy(source: Path, dest: Path, *, topic: str, tick: int, delta: float) -> None:
    """``source`` rewritten into ``dest`` with position[0] of ``topic`` at ``tick`` moved
    by ``delta``; everything else as recorded."""
    with BagReader(source) as reader:
        custom = reader.custom_data
        topics = reader.topics
        messages = list(reader.messages())
    with BagWriter(dest, custom_data=custom) as writer:
        for name, info in topics.items():
            writer.add_topic(name, info.msgtype)
        first = min(m.log_time_ns for m in messages)
        ts = 1_000_000
        for m in messages:
            data = m.data
            if m.topic == topic and m.log_time_ns - first == tick * ts:
                msg = decode_joint_state(data)
                data = encode_joint_state(stamp_ns=msg.stamp_ns, frame_id=msg.frame_id,
                                          names=msg.names, position=[msg.position[0] + delta],
                                          velocity=msg.velocity, effort=msg.effort)
            writer.write(m.topic, data, m.log_time_ns)


def test_an_edited_copy_differs_from_the_tick_it_was_edited(tmp_path, capsys):
    edited = tmp_path / 'friction'
    _edited_copy(ROOT / 'bags' / 'friction', edited, topic='/joint_states', tick=1234,
                 delta=1e-6)
    verdict = verify.verify(edited)
    assert not verdict.matches
    assert (verdict.first_tick, verdict.first_signal) == (1234, 'theta_s')
    assert verdict.worst['theta_s'] == pytest.approx(1e-6, rel=1e-6)
    assert verify.main([str(edited)]) == verify.EXIT_DIFFERS
    out = capsys.readouterr()
    assert 'DIFFERS from the engine from tick 1234 (t = 1.234 s) on, first in theta_s' in out.out
    # below the tolerance it matches
    assert verify.verify(edited, atol=2e-6).matches


def test_changes_set_by_the_runner_are_applied_at_their_ticks(tmp_path):
    out = tmp_path / 'changed'
    done = subprocess.run(
        [str(BIN / 'experiment'), 'linear', '--duration', '1.0', '--single-process', '--out',
         str(out), '--set', '0:p_controller.kp=12.0', '--set', '600:p_controller.kp=20.0',
         '--set', '600:lead_compensator.enabled=true'],
        env=_env(), capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    with BagReader(out) as reader:
        changes, last = verify.scheduled_changes(reader.custom_data, 1_000_000)
    assert last is None
    assert sorted((c.tick, c.node, c.name, c.value) for c in changes) == [
        (0, 'p_controller', 'kp', 12.0), (600, 'lead_compensator', 'enabled', True),
        (600, 'p_controller', 'kp', 20.0)]
    verdict = verify.verify(out)
    assert verdict.matches and verdict.ticks == 1001, verdict
    # without the changes the re-run differs from the first changed tick on
    from servo_sim.bag.trace import read_trace
    from servo_sim.core.engine import simulate
    recorded = read_trace(out)
    plain = verify.compare(recorded, simulate(recorded.config, ticks=1000))
    assert plain.first_tick is not None and plain.first_tick <= 600


def test_a_change_by_hand_ends_the_comparison_at_its_logged_tick():
    custom = {'servo_sim.parameter_changes':
              '[{"node": "/p_controller", "name": "kp", "value": 20.0, "stamp_ns": 734000000}]'}
    assert verify.scheduled_changes(custom, 1_000_000) == ([], 734)


@pytest.mark.parametrize('edit, message', [
    ({'plant': {'mode': 'realtime'}}, 'real-time recording'),
    ({'step_reference': {'signal': 'topic'}}, 'reference came on a topic'),
])
def test_bags_that_cannot_be_rerun_are_named(edit, message):
    from servo_sim.presets import load
    config = load('linear')[1]
    for node, values in edit.items():
        config[node].update(values)
    with pytest.raises(verify.NotReproducible, match=message):
        verify._check_reproducible(config, Path('bag'))
    with pytest.raises(verify.NotReproducible, match='no embedded configuration'):
        verify._check_reproducible(None, Path('bag'))


def test_the_graph_rerun_reproduces_a_bag(tmp_path):
    out = tmp_path / 'short'
    done = subprocess.run(
        [str(BIN / 'experiment'), 'backlash_compensated', '--duration', '0.8',
         '--single-process', '--out', str(out)],
        env=_env(), capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    done = subprocess.run([str(BIN / 'verify'), str(out), '--graph'], env=_env(),
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr
    assert 'reproduced by the node graph: 801 of 801 ticks' in done.stdout


def test_an_unreadable_bag_is_one_line_and_exit_1(tmp_path, capsys):
    (tmp_path / 'nothing').mkdir()
    assert verify.main([str(tmp_path / 'nothing')]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('verify: ') and 'nothing' in err[0], err
