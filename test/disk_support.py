"""A full disk on demand for the tests of bag writing (test/bag, test/nodes)."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest


def small_disk_at(tmp_path: Path) -> Iterator[Path]:
    """A directory on a tmpfs of 1 MiB of its own; skipped where mounting is not allowed
    (not root).  A pytest fixture in the conftest files that import it."""
    mount = tmp_path / 'small_disk'
    mount.mkdir()
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=1m', 'tmpfs', str(mount)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f'cannot mount a small tmpfs here: {done.stderr.strip()}')
    try:
        yield mount
    finally:
        subprocess.run(['umount', '-l', str(mount)], check=False)
