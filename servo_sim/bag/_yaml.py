"""A small YAML emitter in yaml-cpp's block style (what rosbag2 writes metadata.yaml with).

Mappings and sequences in block style, a sequence under a key indented by two, strings plain
when they cannot be read back as anything else, else double-quoted with escapes (pure ASCII
output), ``~`` for null and empty mappings, ``[]`` for empty sequences.
"""

from __future__ import annotations

import re
from typing import Any, List, Mapping

from servo_sim.paramfile import format_value

__all__ = ['dump_yaml', 'scalar']

_PLAIN_RE = re.compile(r'[A-Za-z_/][A-Za-z0-9_/.\-]*')
_RESERVED = frozenset((
    'y', 'n', 'yes', 'no', 'true', 'false', 'on', 'off', 'null', '~'))
_ESCAPES = {'\\': '\\\\', '"': '\\"', '\n': '\\n', '\t': '\\t', '\r': '\\r', '\0': '\\0'}


def _quote(text: str) -> str:
    """Return ``text`` as an ASCII YAML double-quoted scalar."""
    out = ['"']
    for ch in text:
        code = ord(ch)
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif 0x20 <= code < 0x7f:
            out.append(ch)
        elif code < 0x100:
            out.append(f'\\x{code:02x}')
        elif code < 0x10000:
            out.append(f'\\u{code:04x}')
        else:
            out.append(f'\\U{code:08x}')
    out.append('"')
    return ''.join(out)


def scalar(value: Any) -> str:
    """Return the YAML text of a scalar (None, bool, int, float or str)."""
    if value is None:
        return '~'
    if isinstance(value, (bool, int, float)):
        return format_value(value)  # true, 42, 1e-05, .inf: what rcl and yaml-cpp read back
    text = str(value)
    if _PLAIN_RE.fullmatch(text) and text.lower() not in _RESERVED:
        return text
    return _quote(text)


def _emit(value: Any, indent: int, lines: List[str]) -> None:
    """Append the block lines of a non-empty mapping or sequence at ``indent``."""
    pad = ' ' * indent
    if isinstance(value, Mapping):
        for key, item in value.items():
            head = f'{pad}{scalar(key)}:'
            if isinstance(item, (Mapping, list, tuple)) and item:
                lines.append(head)
                _emit(item, indent + 2, lines)
            elif isinstance(item, Mapping) or item is None:
                lines.append(f'{head} ~')
            elif isinstance(item, (list, tuple)):
                lines.append(f'{head} []')
            else:
                lines.append(f'{head} {scalar(item)}')
        return
    for item in value:
        if isinstance(item, (Mapping, list, tuple)) and item:
            start = len(lines)
            _emit(item, indent + 2, lines)
            lines[start] = f'{pad}- {lines[start][indent + 2:]}'
        elif isinstance(item, Mapping):
            lines.append(f'{pad}- {{}}')
        elif isinstance(item, (list, tuple)):
            lines.append(f'{pad}- []')
        else:
            lines.append(f'{pad}- {scalar(item)}')


def dump_yaml(value: Any, indent: int = 0) -> str:
    """Return ``value`` (nested mappings/sequences of scalars) as block YAML, newline-ended."""
    if isinstance(value, (Mapping, list, tuple)):
        if not value:
            return ('{}' if isinstance(value, Mapping) else '[]') + '\n'
        lines: List[str] = []
        _emit(value, indent, lines)
        return '\n'.join(lines) + '\n'
    return scalar(value) + '\n'
