"""servo_sim.nodes.loop.TickInputs: which inputs make a tick (lockstep and real time)."""

from __future__ import annotations

import pytest

from servo_sim.nodes.loop import TickInputs


def _feed(inputs: TickInputs, messages: list[tuple[str, int]]) -> list[tuple[int, bool]]:
    """(stamp, restarted) of every tick ``put`` returns; the value is the stamp."""
    out = []
    for name, stamp in messages:
        ready = inputs.put(name, stamp, stamp)
        if ready is not None:
            out.append((ready[0], inputs.restarted))
            inputs.restarted = False
    return out


@pytest.mark.parametrize('stamps, ticks', [
    ([0, 1, 2, 3], [0, 1, 2, 3]),
    ([0, 1, 2, 1, 2, 3], [0, 1, 2, 3]),                  # a tick again: dropped
    ([0, 0, 1], [0, 1]),                                 # tick 0 twice is not a new run
    ([0, 5, 3, 6], [0, 5, 6]),                           # an older tick: dropped
])
def test_one_input_returns_each_tick_once(stamps, ticks):
    inputs = TickInputs(['a'], lockstep=True, trigger='a')
    assert _feed(inputs, [('a', s) for s in stamps]) == [(t, False) for t in ticks]


def test_tick_0_after_later_ticks_is_a_new_run():
    inputs = TickInputs(['a'], lockstep=True, trigger='a')
    got = _feed(inputs, [('a', s) for s in (0, 1, 2, 0, 1, 1, 2)])
    assert got == [(0, False), (1, False), (2, False), (0, True), (1, False), (2, False)]


def test_two_inputs_make_a_tick_once_both_arrived_and_only_once():
    inputs = TickInputs(['a', 'b'], lockstep=True, trigger='a')
    messages = [('a', 0), ('b', 0), ('b', 1), ('a', 1),
                ('a', 1), ('b', 1),                      # tick 1 again: no slot, no tick
                ('a', 2), ('b', 2),
                ('a', 0), ('b', 0)]                      # a new run
    assert _feed(inputs, messages) == [(0, False), (1, False), (2, False), (0, True)]
    assert inputs._by_stamp == {}                        # nothing left waiting


def test_a_history_replayed_on_one_input_is_not_a_new_run():
    """An upstream node restarted early in a run replays its outputs from tick 0 on input
    ``a``: not a new run (``b`` has not brought tick 0 again); the tick in flight (3, whose
    ``b`` arrived before the restart) completes with its first ``b`` and the new ``a``."""
    inputs = TickInputs(['a', 'b'], lockstep=True, trigger='a')
    before = [('a', 0), ('b', 0), ('a', 1), ('b', 1), ('a', 2), ('b', 2), ('b', 3)]
    replay = [('a', 0), ('a', 1), ('a', 2), ('a', 3)]
    assert _feed(inputs, before + replay) == [(0, False), (1, False), (2, False), (3, False)]
    # the replay's tick 0 is forgotten once a tick completed: a later real new run needs
    # tick 0 again on every input
    assert _feed(inputs, [('b', 0), ('a', 4), ('b', 4)]) == [(4, False)]
    assert _feed(inputs, [('a', 0), ('b', 0)]) == [(0, True)]


def test_a_stamp_far_past_the_newest_tick_is_refused():
    """Lockstep with a horizon of 3 ticks: a stamp 4 ticks past the newest tick returned is
    no tick of this run (taking it would make every later tick look old): MessageError; a
    node that has returned no tick yet (it joined late) takes any stamp."""
    from servo_sim.errors import MessageError
    inputs = TickInputs(['a'], lockstep=True, trigger='a', horizon_ns=3)
    assert _feed(inputs, [('a', 5)]) == [(5, False)]                # joined late
    with pytest.raises(MessageError, match='after the newest tick'):
        inputs.put('a', 9, 9)
    assert _feed(inputs, [('a', 8), ('a', 9)]) == [(8, False), (9, False)]


def test_a_completed_tick_drops_older_incomplete_ticks_and_keeps_newer_ones():
    inputs = TickInputs(['a', 'b'], lockstep=True, trigger='a')
    messages = [('a', 1),                                # tick 1: its b never comes
                ('a', 3),                                # tick 3 waits for its b
                ('a', 2), ('b', 2)]                      # tick 2 completes
    assert _feed(inputs, messages) == [(2, False)]
    assert set(inputs._by_stamp) == {3}                  # 1 dropped, 3 still waiting
    assert _feed(inputs, [('b', 1), ('b', 3)]) == [(3, False)]
    assert inputs._by_stamp == {}


def test_real_time_computes_on_the_trigger_with_the_latest_other_input():
    inputs = TickInputs(['a', 'b'], lockstep=False, trigger='a')
    assert inputs.put('a', 0, 'a0') is None              # b not seen yet
    assert inputs.put('b', 0, 'b0') is None              # not the trigger
    assert inputs.put('a', 1, 'a1') == ('a1', 'b0')
    assert inputs.put('a', 1, 'a1 again') == ('a1 again', 'b0')   # no de-duplication
