"""ROS 2 parameter files, read and written exactly as rcl reads them for ``--params-file``.

A node started with ``--ros-args --params-file FILE`` gets its values from rcl's YAML parser
(``rcl_yaml_param_parser``, on libyaml), not from a YAML 1.1 or 1.2 loader: PyYAML reads
``1e5`` as the string ``'1e5'`` and ``1_000`` as 1000, rcl the other way round.  Every
servo_sim reader of a parameter file (the runner, report, the launch file, the engine
helpers) goes through :func:`read` so it sees what a node sees.  rcl's rules:

* A quoted scalar (``'5'``, ``"yes"``) is a string.  Any other scalar (plain, ``|``, ``>``;
  YAML tags are ignored) is, in this order: a bool if it is one of ``y Y yes Yes YES true
  True TRUE on On ON`` (``n ... OFF`` for false); an integer if C ``strtol`` in base 0
  reads all of it (``+3``, ``0x10`` = 16, ``010`` = 8 octal) within 64 bits; a double if C
  ``strtod`` reads all of it (``1e5``, ``.5``, ``1.``, ``08`` = 8.0, ``inf``, ``nan``,
  ``0x1p3``, the YAML ``.inf``/``.nan`` forms) without overflow or underflow (``1e999`` and
  ``1e-320`` stay strings); else a string (``~``, ``null``, ``1_000``).  An empty plain
  value is an error (``No value``).
* A sequence of scalars is an array of one type (``[1, 2]`` integers, ``[1.0, 2.0]``
  doubles); mixed types are an error, an empty sequence (or ``{}``) is a parameter with no
  value.  Aliases are an error.
* Keys above ``ros__parameters`` name the node: nested keys join with ``/`` (``ns:`` then
  ``plant:`` is ``ns/plant``), ``/**`` and ``*`` are wildcards; names are validated like
  ROS names.  Keys below it nest parameter names with ``.``.
* A node gets the parameters of every section whose name matches its fully qualified name
  (leading ``/`` added; ``/*`` one namespace level, ``/**`` any number), in the order the
  sections first appear in the file: a later section overrides an earlier one.

The module is pure Python (PyYAML's event parser); the test suite checks it against rcl
itself (a node started with the same file).
"""

from __future__ import annotations

import array
import json
import math
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, Union

import yaml

from servo_sim.errors import one_line, ParameterError

__all__ = ['FileValue', 'ParamsFile', 'dump', 'format_value', 'parse', 'parse_value', 'read',
           'ros_type', 'scalar_value', 'section_matches', 'spellings_table']

Scalar = Union[bool, int, float, str]
#: A parameter value as rcl reads it: a scalar, an array of one scalar type, or None (no
#: value: an empty sequence or mapping).
ParamValue = Union[Scalar, list, None]

PARAMS_KEY = 'ros__parameters'
_TRUE = frozenset('y Y yes Yes YES true True TRUE on On ON'.split())
_FALSE = frozenset('n N no No NO false False FALSE off Off OFF'.split())
_YAML_SPECIAL = {
    **dict.fromkeys(('.nan', '.NaN', '.NAN'), math.nan),
    **dict.fromkeys(('.inf', '.Inf', '.INF', '+.inf', '+.Inf', '+.INF'), math.inf),
    **dict.fromkeys(('-.inf', '-.Inf', '-.INF'), -math.inf),
}
_SPACE = ' \t\n\v\f\r'  # C isspace() in the C locale: strtol/strtod skip these in front
_STRTOL = re.compile(r'([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')
_DECIMAL = re.compile(r'[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?')
_HEX = re.compile(r'([+-]?)0[xX]([0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)'
                  r'(?:[pP]([+-]?[0-9]+))?')
_INF = re.compile(r'[+-]?(?:inf|infinity)', re.IGNORECASE)
_NAN = re.compile(r'[+-]?nan(?:\([0-9A-Za-z_]*\))?', re.IGNORECASE)
_INT64 = (-2 ** 63, 2 ** 63 - 1)
_STR_TAG = 'tag:yaml.org,2002:str'  # !!str: a string whatever it looks like
_SMALLEST_NORMAL = 2.2250738585072014e-308
#: ROS name tokens (rmw_validate_node_name / _namespace): letters, digits, underscores, not
#: starting with a digit.
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')
_NAME_MAX = 255
#: A string rcl reads back as itself when written plain (anything else is written quoted).
_PLAIN_STRING = re.compile(r'[A-Za-z_/][A-Za-z0-9_/.\-]*')
#: A section name written plain (``/**/plant``; a leading ``*`` would be a YAML alias).
_SECTION_KEY = re.compile(r'[A-Za-z_/][A-Za-z0-9_/*]*')


# -- scalars -----------------------------------------------------------------------------


def _strtol(text: str) -> int | None:
    """C ``strtol(text, &end, 0)`` if it reads all of ``text`` without overflow, else None."""
    match = _STRTOL.fullmatch(text.lstrip(_SPACE))
    if match is None:
        return None
    sign, digits = match.groups()
    if digits[:2] in ('0x', '0X'):
        value = int(digits[2:], 16)
    elif digits[0] == '0':
        value = int(digits, 8)
    else:
        value = int(digits)
    value = -value if sign == '-' else value
    return value if _INT64[0] <= value <= _INT64[1] else None  # ERANGE: not an integer


def _hex_fraction(mantissa: str, exponent: str | None) -> Fraction:
    whole, _, frac = mantissa.partition('.')
    digits = (whole + frac) or '0'
    return Fraction(int(digits, 16)) * Fraction(2) ** (int(exponent or 0) - 4 * len(frac))


def _strtod(text: str) -> float | None:
    """C ``strtod`` (glibc, C locale) if it reads all of ``text`` with no range error, else
    None: an overflow to infinity or an inexact result below the smallest normal double
    (ERANGE) leaves the value a string in rcl."""
    body = text.lstrip(_SPACE)
    if _INF.fullmatch(body):
        return -math.inf if body[0] == '-' else math.inf
    if _NAN.fullmatch(body):
        return math.nan
    hexa = _HEX.fullmatch(body)
    if hexa:
        sign, mantissa, exponent = hexa.groups()
        exact = _hex_fraction(mantissa, exponent)
        try:
            value = float.fromhex(body)
        except OverflowError:
            return None
        value = abs(value)
    elif _DECIMAL.fullmatch(body):
        sign = body[0] if body[0] in '+-' else ''
        exact = Fraction(body.lstrip('+-'))
        value = abs(float(body))
    else:
        return None
    if math.isinf(value):
        return None  # overflow
    if exact and value < _SMALLEST_NORMAL and Fraction(value) != exact:
        return None  # underflow (glibc: tiny and inexact)
    return -value if sign == '-' else value


def scalar_value(text: str, *, quoted: bool = False) -> Scalar:
    """The value rcl gives the scalar ``text`` (``quoted``: it was written in quotes)."""
    if quoted:
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    integer = _strtol(text)
    if integer is not None:
        return integer
    special = _YAML_SPECIAL.get(text)
    if special is not None:
        return special
    double = _strtod(text)
    return text if double is None else double


def ros_type(value: ParamValue) -> str:
    """ROS parameter type of ``value`` in words: ``double``, ``integer array``, ``no value``."""
    if value is None:
        return 'no value'
    if isinstance(value, (list, tuple, array.array)):
        return f'{ros_type(value[0])} array' if len(value) else 'no value'
    if isinstance(value, bool):
        return 'bool'
    return {int: 'integer', float: 'double', str: 'string'}.get(type(value), 'unknown type')


# -- reading -----------------------------------------------------------------------------


@dataclass(frozen=True)
class FileValue:
    """One parameter value of a file: what rcl reads (``value``), how the file writes it
    (``text``, whitespace collapsed) and where (``line``, 1-based)."""

    value: ParamValue
    text: str
    line: int

    @property
    def type_name(self) -> str:
        """The ROS type rcl gives it, in words (see :func:`ros_type`)."""
        return ros_type(self.value)


@dataclass
class ParamsFile:
    """A parameter file as rcl holds it: section name (as rcl stores it: ``/**``,
    ``/**/plant``, ``ns/plant``) -> parameter name -> value, sections in file order."""

    sections: dict[str, dict[str, FileValue]]
    source: str = ''

    def matches(self, fqn: str) -> list[str]:
        """Names of the sections that apply to the node ``fqn`` (``/plant``, ``/ns/plant``),
        in the order rclpy applies them."""
        return [name for name in self.sections if section_matches(name, fqn)]

    def for_node(self, fqn: str) -> dict[str, FileValue]:
        """What the node ``fqn`` gets from this file: later sections override earlier ones."""
        out: dict[str, FileValue] = {}
        for name in self.matches(fqn):
            out.update(self.sections[name])
        return out


def section_matches(section: str, fqn: str) -> bool:
    """rclpy's rule: ``section`` (leading ``/`` added, ``/*`` -> one namespace level,
    ``/**`` -> any number) matches all of the fully qualified node name ``fqn``."""
    name = section if section.startswith('/') else '/' + section
    pattern = re.escape(name).replace(r'/\*', r'(/\w+)').replace(r'\*', '*')
    return re.fullmatch(pattern, fqn, re.ASCII) is not None


class _Error(Exception):
    """A file refused: the message, the 1-based line, and whether rcl takes it all the same
    (``rcl_takes``: the few files without a usable value that rcl does not refuse)."""

    def __init__(self, message: str, line: int, *, rcl_takes: bool = False) -> None:
        super().__init__(message)
        self.line = line
        self.rcl_takes = rcl_takes


def _check_section_name(name: str, line: int) -> None:
    """rcl's check of a section name: ``[namespace/]node``, each namespace level a ROS name
    token or a ``*``/``**`` wildcard, the node a token or ``*``/``**``; ``/**`` and ``/*``
    alone name every node."""
    if name in ('/**', '/*'):
        return
    prefix, _, node = name.rpartition('/')
    if node not in ('*', '**') and not (_TOKEN.fullmatch(node) and len(node) <= _NAME_MAX):
        raise _Error(f'section {name!r}: {node!r} is not a valid node name (letters, digits '
                     f'and underscores, not starting with a digit)', line)
    if '/' not in name:
        return
    levels = ('/' + prefix.lstrip('/')).split('/')[1:] if prefix else []
    if prefix.startswith('//') or '' in levels:
        raise _Error(f'section {name!r}: repeated forward slash', line)
    for level in levels:
        if level not in ('*', '**') and not _TOKEN.fullmatch(level):
            raise _Error(f'section {name!r}: {level!r} is not a valid namespace name', line)


class _Parser:
    """Walks PyYAML's events as rcl walks libyaml's."""

    def __init__(self, text: str) -> None:
        self.text = text
        # libyaml (rcl's parser too) where PyYAML has it: 30x faster than the Python one
        self.events = iter(yaml.parse(text, Loader=getattr(yaml, 'CSafeLoader',
                                                           yaml.SafeLoader)))
        self.sections: dict[str, dict[str, FileValue]] = {}

    def next(self) -> Any:
        event = next(self.events)
        if isinstance(event, yaml.AliasEvent):
            raise _Error('aliases (*name) are not supported', _line(event))
        return event

    def run(self) -> dict[str, dict[str, FileValue]]:
        for event in self.events:
            if isinstance(event, yaml.AliasEvent):
                raise _Error('aliases (*name) are not supported', _line(event))
            if isinstance(event, yaml.MappingStartEvent):
                self.node_level([])
            elif isinstance(event, yaml.SequenceStartEvent):
                raise _Error('a parameter file is a mapping of node names, not a sequence',
                             _line(event))
        return self.sections

    def node_level(self, path: list[str]) -> None:
        """The mapping under the keys ``path`` (above ros__parameters)."""
        while True:
            event = self.next()
            if isinstance(event, yaml.MappingEndEvent):
                return
            if not isinstance(event, yaml.ScalarEvent):
                raise _Error('node names are scalar keys', _line(event))
            key, line = event.value, _line(event)
            if not key:
                raise _Error('empty key', line)
            value = self.next()
            if key.startswith(PARAMS_KEY):
                if not path:
                    raise _Error(f'no node name before {PARAMS_KEY}', line)
                name = '/'.join(path)
                _check_section_name(name, line)
                section = self.sections.setdefault(name, {})
                if isinstance(value, yaml.MappingStartEvent):
                    self.params_level(section, '')
                else:
                    raise _Error(f'{PARAMS_KEY} of {name!r} is not a mapping of names to '
                                 f'values', line)
            elif isinstance(value, yaml.MappingStartEvent):
                self.node_level(path + [key])
            else:
                raise _Error(f'a value before {PARAMS_KEY} (key {key!r})', line)

    def params_level(self, section: dict[str, FileValue], prefix: str) -> None:
        while True:
            event = self.next()
            if isinstance(event, yaml.MappingEndEvent):
                return
            if not isinstance(event, yaml.ScalarEvent) or not event.value:
                raise _Error('parameter names are non-empty scalar keys', _line(event))
            name = prefix + event.value
            value = self.next()
            if isinstance(value, yaml.MappingStartEvent):
                before = len(section)
                self.params_level(section, name + '.')
                if len(section) == before:
                    # rcl ends the whole ros__parameters section at an empty mapping (the
                    # keys after it would name nodes): refused here, with the reason
                    raise _Error(f'{name}: an empty mapping is not a parameter value (rcl '
                                 f'would end the {PARAMS_KEY} section there)', _line(value),
                                 rcl_takes=True)
            elif isinstance(value, yaml.SequenceStartEvent):
                section[name] = self.sequence(value)
            else:
                section[name] = self.scalar(value)

    def scalar(self, event: Any) -> FileValue:
        line = _line(event)
        quoted = event.style in ("'", '"')
        if not quoted and not event.value:
            raise _Error('no value', line)
        value = scalar_value(event.value, quoted=quoted or event.tag == _STR_TAG)
        return FileValue(value, self.source_of(event), line)

    def sequence(self, start: Any) -> FileValue:
        items: list[Scalar] = []
        kind = ''
        while True:
            event = self.next()
            if isinstance(event, yaml.SequenceEndEvent):
                break
            if not isinstance(event, yaml.ScalarEvent):
                raise _Error('a sequence value holds scalars only (no nested sequences or '
                             'mappings)', _line(event), rcl_takes=True)
            item = self.scalar(event)
            if kind and item.type_name != kind:
                raise _Error(f'sequence should be of same type: {item.text} ({item.type_name}) '
                             f'in a {kind} sequence', item.line)
            kind = item.type_name
            items.append(item.value)
        text = ' '.join(self.text[start.start_mark.index:event.end_mark.index].split())
        return FileValue(items or None, text, _line(start))

    def source_of(self, event: Any) -> str:
        return ' '.join(self.text[event.start_mark.index:event.end_mark.index].split())


def _line(event: Any) -> int:
    return event.start_mark.line + 1


def parse(text: str, *, source: str = '') -> ParamsFile:
    """Parse the text of a parameter file; ParameterError (naming ``source`` and the line)
    for a file rcl refuses."""
    where = source or '<parameter file>'
    try:
        sections = _Parser(text).run()
    except _Error as err:
        refused = ParameterError(f'{where}:{err.line}: {err}')
        refused.rcl_takes = err.rcl_takes  # type: ignore[attr-defined]
        raise refused from err
    except yaml.YAMLError as err:
        mark = getattr(err, 'problem_mark', None)
        line = f':{mark.line + 1}' if mark is not None else ''
        problem = getattr(err, 'problem', None) or str(err).splitlines()[0]
        raise ParameterError(f'{where}{line}: not valid YAML: {problem}') from err
    return ParamsFile(sections, source)


def read(path: str | Path) -> ParamsFile:
    """Read a parameter file (see :func:`parse`); ParameterError names the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError) as err:
        why = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
        raise ParameterError(f'{path}: cannot read parameter file: {why}') from err
    return parse(text, source=str(path))


def parse_value(text: str) -> ParamValue:
    """A value written as on the command line (``-p name:=VALUE``; rcl parses it as a YAML
    value with the same rules); ParameterError if rcl refuses it."""
    wrapped = f'n:\n  {PARAMS_KEY}:\n    v: {text}\n' if text.strip() else ''
    if '\n' in text or not wrapped:
        raise ParameterError(f'{text!r}: expected one YAML value')
    try:
        sections = _Parser(wrapped).run()
    except _Error as err:
        raise ParameterError(f'{text!r} is not a parameter value: {err}') from err
    except yaml.YAMLError as err:
        problem = getattr(err, 'problem', None) or one_line(err)
        raise ParameterError(f'{text!r} is not a parameter value: not valid YAML: '
                             f'{problem}') from err
    return sections['n']['v'].value


# -- writing -----------------------------------------------------------------------------


def format_value(value: ParamValue) -> str:
    """YAML text that rcl reads back as exactly ``value`` (same type and value); an array
    may also come as a tuple or an ``array.array`` (rclpy's double and integer arrays)."""
    if value is None:
        return '[]'
    if isinstance(value, (list, tuple, array.array)):
        return '[' + ', '.join(format_value(v) for v in value) + ']'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return '.nan'
        if math.isinf(value):
            return '.inf' if value > 0 else '-.inf'
        return repr(value)
    if not isinstance(value, str):
        raise TypeError(f'{value!r} is not a ROS parameter value')
    if _PLAIN_STRING.fullmatch(value) and scalar_value(value) == value:
        return value
    return json.dumps(value, ensure_ascii=False)


def _nest(values: Mapping[str, ParamValue]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in values.items():
        node = out
        *parents, leaf = name.split('.')
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def _emit(tree: Mapping[str, Any], indent: int) -> Iterator[str]:
    pad = ' ' * indent
    for key, value in tree.items():
        if isinstance(value, dict):
            yield f'{pad}{key}:'
            yield from _emit(value, indent + 2)
        else:
            yield f'{pad}{key}: {format_value(value)}'


def dump(sections: Mapping[str, Mapping[str, ParamValue]]) -> str:
    """A parameter file: section name -> dotted parameter name -> value (nested by ``.``),
    every value written so that rcl reads it back unchanged."""
    lines: list[str] = []
    for name, values in sections.items():
        key = name if _SECTION_KEY.fullmatch(name) else format_value(name)
        lines.append(f'{key}:')
        lines.append(f'  {PARAMS_KEY}:')
        lines.extend(_emit(_nest(values), 4) if values else ['    {}'])
    return '\n'.join(lines) + '\n'


def names(sections: Iterable[str]) -> str:
    """Section names for a message: ``'/**', 'plant'``."""
    return ', '.join(repr(s) for s in sections)


# -- docs --------------------------------------------------------------------------------

#: The spellings docs/parameters.md shows (each is checked against rcl in the test suite).
DOC_SPELLINGS = ('1e5', '2e-5', '1.e3', '.5', '+3', '10', '10.0', '1_000', '0x10', '010',
                 '08', '1e999', 'inf', '.nan', '~', 'null', '"5"', 'true', 'True', 'yes',
                 'on', 'y', '[1, 2]', '[1.0, 2.5]', '[]')
DOCS_BEGIN = ('<!-- SPELLINGS:BEGIN (generated by: python -m servo_sim.paramfile --docs '
              'docs/parameters.md) -->')
DOCS_END = '<!-- SPELLINGS:END -->'


def _shown(value: ParamValue) -> str:
    if isinstance(value, str):
        return repr(value)
    return format_value(value)


def spellings_table(spellings: Iterable[str] = DOC_SPELLINGS) -> str:
    """Markdown table: a value as written, what rcl (and servo_sim) reads, what PyYAML's
    safe_load reads, and whether a double parameter's type check passes."""
    rows = ['| written | ROS (rcl) reads | PyYAML reads | for a double parameter |',
            '|---|---|---|---|']
    for text in spellings:
        value = parse_value(text)
        theirs = yaml.safe_load(f'v: {text}')['v']
        kind = {bool: 'bool', int: 'integer', float: 'double', str: 'string',
                type(None): 'null', list: 'list'}[type(theirs)]
        pyyaml = f'{theirs!r} ({kind})' if theirs is not None else 'None (null)'
        takes = ('the right type' if isinstance(value, float)
                 else 'the wrong type: refused')
        rows.append(f'| `{text}` | {_shown(value)} ({ros_type(value)}) | {pyyaml} | '
                    f'{takes} |')
    return '\n'.join(rows)


def update_docs(path: str | Path) -> bool:
    """Rewrite the spellings table between the markers in ``path``; True if it changed."""
    from servo_sim._docs import update_block
    return update_block(path, DOCS_BEGIN, DOCS_END, spellings_table())


if __name__ == '__main__':  # pragma: no cover
    import sys
    if len(sys.argv) == 3 and sys.argv[1] == '--docs':
        update_docs(sys.argv[2])
    else:
        print(spellings_table())
