"""Fixtures for tests that start real node processes (DDS on loopback, own domain id)."""

from __future__ import annotations

import os
import random
import subprocess
from collections.abc import Callable, Iterator

import pytest

from disk_support import small_disk_at  # test/ (pytest pythonpath), shared with test/bag

small_disk = pytest.fixture(small_disk_at)


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment of one test: a ROS domain of its own (0-101), discovery on localhost only."""
    base = int(os.environ.get('ROS_DOMAIN_ID', random.randint(1, 101)))
    domain = (base + random.randint(1, 100)) % 102
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return dict(os.environ)


@pytest.fixture
def start_runner(ros_env: dict[str, str]) -> Iterator[Callable[[list[str]], subprocess.Popen]]:
    """``start_runner(ARGS)``: ``experiment ARGS`` in the background (text stdout/stderr
    pipes).  A runner still running at teardown (a failed test) is killed; its nodes die
    with it (PR_SET_PDEATHSIG), so a 600 s run never outlives its test."""
    from graph_support import exe
    procs: list[subprocess.Popen] = []

    def start(args: list[str]) -> subprocess.Popen:
        proc = subprocess.Popen([exe('experiment'), *args], env=ros_env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(proc)
        return proc
    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
