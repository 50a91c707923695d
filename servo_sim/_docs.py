"""Generated blocks of the docs: text between two marker lines, rewritten by a command."""

from __future__ import annotations

from pathlib import Path

from servo_sim.errors import ParameterError


def update_block(path: str | Path, begin: str, end: str, body: str) -> bool:
    """Replace what stands between the markers ``begin`` and ``end`` in ``path`` with
    ``body``; True if the file changed.  ParameterError if a marker is missing."""
    path = Path(path)
    text = path.read_text()
    head, found_begin, rest = text.partition(begin)
    _, found_end, tail = rest.partition(end)
    if not (found_begin and found_end):
        raise ParameterError(f'{path}: no {begin} ... {end} markers')
    new = f'{head}{begin}\n{body}\n{end}{tail}'
    if new != text:
        path.write_text(new)
    return new != text
