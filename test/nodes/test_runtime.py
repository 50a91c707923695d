"""servo_sim.nodes.runtime.frozen_heap: what the loop phase leaves out of the collector."""

from __future__ import annotations

import gc
import subprocess
import sys
import time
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


def test_a_destroy_that_never_returns_ends_the_process(tmp_path):
    """bounded_destroy: the node's close() first, then a destroy_node that spins forever in
    C holding the GIL (as rclpy's was seen to) ends the process with exit code 1 after the
    timeout instead of running forever."""
    script = tmp_path / 'spin.py'
    script.write_text(
        'import sys, time\n'
        'from servo_sim.nodes import runtime\n'
        'runtime.TEARDOWN_TIMEOUT_S = 1.0\n'
        'class Node:\n'
        '    def close(self):\n'
        '        print("closed", flush=True)\n'
        '    def destroy_node(self):\n'
        '        while True:\n'
        '            sum(range(10**7))   # holds the GIL most of the time\n'
        'runtime.bounded_destroy(Node())\n')
    start = time.monotonic()
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 1
    assert done.stdout == 'closed\n'
    assert 'Timeout (0:00:01)!' in done.stderr
    assert time.monotonic() - start < 30
