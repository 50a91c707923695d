"""servo_sim.nodes.runtime.frozen_heap: what the loop phase leaves out of the collector."""

from __future__ import annotations

import gc
import weakref

from servo_sim.nodes.runtime import frozen_heap


class _Cycle:
    """An object that refers to itself: only the cyclic collector frees it."""

    def __init__(self) -> None:
        self.me = self


def test_frozen_heap_skips_what_was_alive_and_still_frees_new_cycles():
    old = _Cycle()
    old_ref = weakref.ref(old)
    before = gc.get_freeze_count()
    with frozen_heap():
        assert gc.get_freeze_count() > before
        del old
        new = _Cycle()
        new_ref = weakref.ref(new)
        del new
        gc.collect()
        assert new_ref() is None          # made during the loop: collected
        assert old_ref() is not None      # alive at the start: frozen, not walked
    assert gc.get_freeze_count() == before
    gc.collect()
    assert old_ref() is None              # back in the collector's generations
