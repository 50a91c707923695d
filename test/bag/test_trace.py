"""servo_sim.bag.trace on real bag files: the per-topic tick summary of a runner's error."""

from __future__ import annotations

import pytest

from servo_sim.bag import BagWriter
from servo_sim.bag.trace import read_trace, tick_summary
from servo_sim.core.cdr import encode_joint_state

TS_NS = 1_000_000


def _write(path, ticks: dict[str, list[int]]) -> None:
    """A bag with the given ticks per loop topic (JointState, position = tick)."""
    with BagWriter(path) as writer:
        for topic, ks in ticks.items():
            channel = writer.add_topic(f'/{topic}', 'sensor_msgs/msg/JointState')
            for k in ks:
                writer.write(channel, encode_joint_state(
                    stamp_ns=k * TS_NS, names=('j',), position=(float(k),),
                    velocity=(0.0,), effort=(0.0,)), k * TS_NS)


@pytest.mark.parametrize('ticks, expected', [
    ({'joint_states': [0, 1, 2, 3]}, 'joint_states 4 messages, 4 ticks 0..3'),
    # a tick recorded twice and the last one missing: the count alone looks complete
    ({'joint_states': [0, 1, 1, 2], 'drive_command': [0, 1, 2, 3]},
     'drive_command 4 messages, 4 ticks 0..3; joint_states 4 messages, 3 ticks 0..2'),
    ({'motor_state': [5, 7]}, 'motor_state 2 messages, 2 ticks 5..7'),
    ({'diagnostics_other': [0]}, 'no loop topic'),
])
def test_tick_summary_counts_messages_and_distinct_ticks(tmp_path, ticks, expected):
    _write(tmp_path / 'bag', ticks)
    assert tick_summary(tmp_path / 'bag', ts_ns=TS_NS) == expected


def test_a_duplicated_tick_is_one_row_of_the_trace(tmp_path):
    _write(tmp_path / 'bag', {'joint_states': [0, 1, 1, 2]})
    trace = read_trace(tmp_path / 'bag')
    assert list(trace.t_ns) == [0, TS_NS, 2 * TS_NS]
    assert list(trace['theta_s']) == [0.0, 1.0, 2.0]


@pytest.mark.parametrize('strict', [True, False])
def test_a_last_tick_cut_mid_way_is_dropped(tmp_path, strict):
    """A recorder stopped mid-tick (killed: its open chunk ends at any message) holds the
    first topics of its last tick only: the trace ends at the last complete tick."""
    _write(tmp_path / 'bag', {'joint_states': [0, 1, 2, 3], 'lead_command': [0, 1, 2],
                              'drive_command': [0, 1]})
    trace = read_trace(tmp_path / 'bag', strict=strict)
    assert list(trace.t_ns) == [0, TS_NS]
    assert list(trace['u_drive']) == [0.0, 0.0] and list(trace['theta_s']) == [0.0, 1.0]


def test_a_tick_missing_inside_the_run_is_an_error_when_strict(tmp_path):
    from servo_sim.errors import BagError
    _write(tmp_path / 'bag', {'joint_states': [0, 1, 2, 3], 'drive_command': [0, 2, 3]})
    with pytest.raises(BagError, match='topic drive_command lacks 1 tick'):
        read_trace(tmp_path / 'bag')
    assert list(read_trace(tmp_path / 'bag', strict=False).t_ns) == [0, 2 * TS_NS, 3 * TS_NS]


def test_a_loop_message_without_its_value_is_a_bag_error(tmp_path):
    from servo_sim.bag import BagWriter
    from servo_sim.errors import BagError
    with BagWriter(tmp_path / 'bag') as writer:
        channel = writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for k, position in enumerate([(0.0,), ()]):
            writer.write(channel, encode_joint_state(stamp_ns=k * TS_NS, names=('j',),
                                                     position=position), k * TS_NS)
    with pytest.raises(BagError, match=f'topic joint_states has no position value at {TS_NS} '):
        read_trace(tmp_path / 'bag')
