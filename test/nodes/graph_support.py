"""Helpers for tests that start real node processes."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

BIN = Path(sys.executable).parent


def exe(name: str) -> str:
    """Path of a servo_sim executable of this environment."""
    return str(BIN / name)


def run_experiment(args: list[str], env: dict[str, str], *, timeout: float = 180.0,
                   cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``experiment ARGS`` to completion."""
    return subprocess.run([exe('experiment'), *args], env=env, capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def children_of(pid: int) -> list[int]:
    """Direct children of process ``pid`` (from /proc)."""
    out = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
        except OSError:
            continue
        fields = stat.rsplit(')', 1)[1].split()
        if int(fields[1]) == pid:
            out.append(int(entry.name))
    return out


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return False
    return stat.rsplit(')', 1)[1].split()[0] != 'Z'


@dataclass
class NodeUnderTest:
    """A node process and the test's own rclpy node beside it (see :func:`node_under_test`);
    ``stderr`` holds the process's log once it has been stopped."""

    proc: subprocess.Popen
    client: Any
    spinner: Any
    stderr: str = ''


@contextmanager
def node_under_test(command: list[str], env: dict[str, str], *,
                    client: str = 'test_client') -> Iterator[NodeUnderTest]:
    """Start ``command`` (a node process) and an rclpy node ``client`` with an executor and
    a Spinner of 0.05-s slices; at the end tear the client down, then SIGINT the process
    and collect its log (its exit code is the test's to check)."""
    import rclpy

    from servo_sim.nodes.runtime import make_executor, release, Spinner
    proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    rclpy.init()
    node = rclpy.create_node(client)
    executor = make_executor()
    executor.add_node(node)
    under = NodeUnderTest(proc, node, Spinner(executor, node, 0.05))
    try:
        yield under
    finally:
        release(executor, [node])
        rclpy.try_shutdown()
        proc.send_signal(signal.SIGINT)
        _, under.stderr = proc.communicate(timeout=15)


def loop_stamps(bag: Path) -> dict[str, list[int]]:
    """Log times [ns] per topic of ``bag``'s MCAP file, read with the mcap library (not
    servo_sim's reader); the bag's metadata.yaml must agree with it (read by rosbags)."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    stamps: dict[str, list[int]] = {}
    (mcap,) = bag.glob('*.mcap')
    with open(mcap, 'rb') as fh:
        for _, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            stamps.setdefault(channel.topic, []).append(message.log_time)
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections if c.msgcount}
    found = {topic: len(times) for topic, times in stamps.items()}
    assert counts == found, (counts, found)
    return stamps


def assert_every_tick_once(stamps: list[int], ts_ns: int, topic: str) -> None:
    """``stamps`` are ticks 0, 1, 2, ... of ``ts_ns`` each: none lost, none twice."""
    expected = [k * ts_ns for k in range(len(stamps))]
    assert stamps == expected, (
        f'{topic}: {len(stamps)} messages, first difference at index '
        f'{next(i for i, (a, b) in enumerate(zip(stamps, expected)) if a != b)}')
