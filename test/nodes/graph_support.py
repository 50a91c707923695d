"""Helpers for tests that start real node processes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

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
