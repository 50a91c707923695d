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


class _Reader:
    """What Unannounced uses of an rclpy Subscription: a handle that takes from a queue."""

    topic_name = '/probe'
    msg_type = None
    raw = True

    def __init__(self, waiting: list[bytes], got: list[bytes]) -> None:
        self.handle = self
        self.waiting = waiting
        self.callback = got.append

    def __enter__(self) -> '_Reader':
        return self

    def __exit__(self, *exc: object) -> bool:
        return False

    def take_message(self, msg_type: object, raw: bool) -> tuple[bytes, None] | None:
        return (self.waiting.pop(0), None) if self.waiting else None


def test_messages_left_without_an_event_are_taken_in_order_once_idle(ros_env):
    """Unannounced takes nothing while callbacks run; idle for its period, it takes every
    waiting message in the reader's order into the subscription's callback and counts it."""
    import rclpy
    from servo_sim.nodes.runtime import make_executor, release, Spinner, Unannounced

    rclpy.init()
    node = rclpy.create_node('test_unannounced')
    executor = make_executor()
    executor.add_node(node)
    spinner = Spinner(executor, node, 0.01)
    got: list[bytes] = []
    reader = _Reader([], got)
    guard = Unannounced(node, [reader], lambda: len(got), idle_s=0.02)
    busy = [True]

    def deliver() -> None:   # an event-driven callback every 5 ms: never idle
        if busy[0]:
            reader.callback(b'by event')
    node.create_timer(0.005, deliver)
    try:
        reader.waiting.extend([b'a', b'b', b'c'])
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            spinner.spin()
        assert set(got) == {b'by event'} and len(reader.waiting) == 3
        assert guard.total == 0
        busy[0] = False
        deadline = time.monotonic() + 10
        while reader.waiting:
            assert time.monotonic() < deadline, 'the waiting messages were never taken'
            spinner.spin()
        assert got[-3:] == [b'a', b'b', b'c'] and guard.taken == {'/probe': 3}
    finally:
        release(executor, [node])
        rclpy.try_shutdown()


class _Header:
    class request_id:   # noqa: N801 (the shape of rmw_request_id_t as rclpy gives it)
        sequence_number = 7


class _Service:
    """An rclpy Service as take_request sees it: one waiting request."""

    srv_name = '/probe/service'

    class srv_type:   # noqa: N801
        Request = Response = dict

    def __init__(self) -> None:
        self.handle = self
        self.waiting = [({'x': 2}, _Header())]
        self.sent: list[tuple[dict, object]] = []
        self.callback = lambda request, response: {**response, 'y': request['x'] * 3}

    def __enter__(self) -> '_Service':
        return self

    def __exit__(self, *exc: object) -> bool:
        return False

    def service_take_request(self, request_type: object) -> tuple:
        return self.waiting.pop(0) if self.waiting else (None, None)

    def send_response(self, response: dict, header: object) -> None:
        self.sent.append((response, header))


class _Client(_Service):
    """An rclpy Client as take_response sees it: one waiting response, one pending future."""

    def __init__(self) -> None:
        from rclpy.task import Future
        super().__init__()
        self.future = Future()
        self.waiting = [(_Header(), {'answer': 42})]

    def take_response(self, response_type: object) -> tuple:
        return self.waiting.pop(0) if self.waiting else (None, None)

    def get_pending_request(self, sequence_number: int) -> object:
        assert sequence_number == 7
        return self.future


def test_a_waiting_request_is_answered_and_a_waiting_response_completes_its_future():
    from servo_sim.nodes.runtime import take_request, take_response
    service = _Service()
    assert take_request(service) and not take_request(service)
    assert [response for response, _ in service.sent] == [{'y': 6}]
    client = _Client()
    assert take_response(client) and not take_response(client)
    assert client.future.done() and client.future.result() == {'answer': 42}
