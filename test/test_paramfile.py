"""servo_sim.paramfile against rcl itself: every reading is compared with what a node started
with the same file receives (``rcl_oracle.node_overrides``: rcl's YAML parser, rclpy's
section matching)."""
from __future__ import annotations

import math
import random
from pathlib import Path

import pytest
import yaml

from servo_sim import paramfile
from servo_sim.errors import ParameterError

from rcl_oracle import node_overrides, RclRefused

_ROS_TYPE = {bool: 'BOOL', int: 'INTEGER', float: 'DOUBLE', str: 'STRING'}


def as_rclpy(value):
    """Our value as (rclpy type name, value), the oracle's form."""
    if value is None:
        return ('NOT_SET', None)
    if isinstance(value, list):
        return (_ROS_TYPE[type(value[0])] + '_ARRAY', value)
    return (_ROS_TYPE[type(value)], value)


def same(a, b) -> bool:
    """Equal readings, nan equal to nan."""
    if a == b:
        return True
    return (a is not None and b is not None and a[0] == b[0] == 'DOUBLE'
            and math.isnan(a[1]) and math.isnan(b[1]))


# Scalar spellings, each written as a parameter value.  What rcl makes of each is what the
# oracle says; the comments say what it is (checked against rcl, not assumed).
SPELLINGS = [
    # exponents: with and without sign, with and without a dot (PyYAML: strings)
    '1e5', '1E5', '1e+5', '1e-5', '-1e5', '+1e5', '2e-5', '1.5e3', '1.e3', '.5e1',
    # dots and signs
    '.5', '-.5', '+.5', '5.', '1.0', '10', '10.0', '-0.0', '+3', '-3', '0', '-0', '00',
    # other bases, digit groups: strtol base 0 (hex, octal), strtod (hex floats)
    '0x10', '0X1f', '-0x10', '010', '007', '08', '0o10', '0b101', '1_000', '0x', '0xg',
    '0x1p3', '0x1.8p1', '0x.8', '0x1.', '0X1P3',
    # the limits of int64 and double: out of range is not a number for rcl
    '9223372036854775807', '9223372036854775808', '-9223372036854775808',
    '-9223372036854775809', '99999999999999999999', '1e308', '1e999', '-1e999', '1e-320',
    '1e-400', '0x1p-1074', '0x1p-1022', '2.2250738585072014e-308', '4.9e-324',
    # infinities and not-a-number, YAML's and C's spellings
    'inf', '-inf', '+inf', 'Inf', 'INF', 'infinity', 'Infinity', '-Infinity', 'nan', 'NaN',
    'NAN', '-nan', 'nan(123)', '.nan', '.NaN', '.NAN', '.Nan', '.inf', '.Inf', '.INF', '+.inf',
    '-.inf', '-.INF',
    # null and booleans (YAML 1.1 and 1.2 differ; rcl has its own list)
    '~', 'null', 'Null', 'NULL', 'true', 'True', 'TRUE', 'tRUE', 'false', 'False', 'FALSE',
    'yes', 'Yes', 'YES', 'y', 'Y', 'n', 'N', 'no', 'on', 'ON', 'On', 'off', 'Off',
    # quoted: always strings
    '"5"', "'5'", '"1e5"', "'yes'", '"true"', '""', "''",
    # tags: only !!str counts
    '!!str 5', '!!str 1e5', '!!float 1', '!!int 1.5',
    # not numbers
    '1e', '1e+', 'e5', '..5', '1.2.3', 'abc', '12:30', '1:00:00', '2001-12-14', '+', '.',
    '0.5.',
    # lists: one type each; an empty one is a parameter with no value
    '[1, 2]', '[1.0, 2.0]', '[1.0, 2.5]', '[1e5, .5]', '[0x10, 010]', '[true, no]', '[a, b]',
    "['1', \"2\"]", '[]',
]


def _file(tmp_path: Path, values: list[str], section: str = '/**') -> Path:
    path = tmp_path / 'spellings.yaml'
    lines = [f'{section}:', '  ros__parameters:'] + [f'    p{i}: {v}' for i, v in
                                                     enumerate(values)]
    path.write_text('\n'.join(lines) + '\n')
    return path


@pytest.fixture(scope='module')
def spelling_readings(tmp_path_factory):
    """(rcl's, ours) reading of every spelling, from one file and one node."""
    path = _file(tmp_path_factory.mktemp('spellings'), SPELLINGS)
    rcl = node_overrides(path)
    ours = paramfile.read(path).for_node('/probe')
    return rcl, {name: as_rclpy(entry.value) for name, entry in ours.items()}


@pytest.mark.parametrize('index, spelling', list(enumerate(SPELLINGS)),
                         ids=[repr(s) for s in SPELLINGS])
def test_scalar_spelling_is_read_as_rcl_reads_it(spelling_readings, index, spelling):
    rcl, ours = spelling_readings
    assert same(ours.get(f'p{index}'), rcl.get(f'p{index}')), (spelling, ours.get(
        f'p{index}'), rcl.get(f'p{index}'))


def test_the_spellings_pyyaml_gets_wrong_are_numbers(spelling_readings):
    """The class of the original bug: PyYAML (YAML 1.1) reads 1e5 and 2e-5 as strings and
    1_000 as a number; rcl the other way round, and so do we."""
    rcl, ours = spelling_readings
    by_spelling = {s: ours[f'p{i}'] for i, s in enumerate(SPELLINGS)}
    assert by_spelling['1e5'] == ('DOUBLE', 100000.0) == rcl[f'p{SPELLINGS.index("1e5")}']
    assert by_spelling['2e-5'] == ('DOUBLE', 2e-05)
    assert by_spelling['1_000'] == ('STRING', '1_000')
    assert by_spelling['0x10'] == ('INTEGER', 16) and by_spelling['010'] == ('INTEGER', 8)
    assert by_spelling['~'] == ('STRING', '~') and by_spelling['yes'] == ('BOOL', True)
    assert isinstance(yaml.safe_load('1e5'), str)   # what the runner read before


def _fuzz_spellings(count: int, seed: int) -> list[str]:
    """Random plain scalars from the characters numbers are made of (deterministic)."""
    rng = random.Random(seed)
    alphabet = '0123456789' * 3 + '+-.eExXpP_abcdfinINFAty'
    out = []
    while len(out) < count:
        text = ''.join(rng.choice(alphabet) for _ in range(rng.randint(1, 8)))
        if text[0] in '-?:,[]{}#&*!|>\'"%@`' or text != text.strip():
            continue
        try:  # only texts that are one plain YAML scalar
            events = list(yaml.parse(f'k: {text}\n', Loader=yaml.SafeLoader))
        except yaml.YAMLError:
            continue
        if any(isinstance(e, yaml.ScalarEvent) and e.value == text and e.style is None
               for e in events):
            out.append(text)
    return out


def test_random_number_like_spellings_are_read_as_rcl_reads_them(tmp_path):
    """400 random strings of digits, signs, dots, exponents, hex and inf/nan letters: the
    rules, not a list of spellings."""
    spellings = _fuzz_spellings(400, seed=20261221)
    path = _file(tmp_path, spellings)
    rcl = node_overrides(path)
    ours = {n: as_rclpy(e.value) for n, e in paramfile.read(path).for_node('/probe').items()}
    differ = [(s, ours.get(f'p{i}'), rcl.get(f'p{i}')) for i, s in enumerate(spellings)
              if not same(ours.get(f'p{i}'), rcl.get(f'p{i}'))]
    kinds = {v[0] for v in rcl.values()}
    assert {'INTEGER', 'DOUBLE', 'STRING'} <= kinds   # the draw exercises every outcome
    assert not differ, differ[:10]


# Whole files: sections, namespaces, order, errors.  (name, text)
FILES = [
    ('empty', ''),
    ('comment only', '# nothing\n'),
    ('a scalar document', '5\n'),
    ('empty ros__parameters mapping', 'plant:\n  ros__parameters: {}\n'),
    ('nested namespace keys', 'ns:\n  plant:\n    ros__parameters:\n      a: 1\n'
     '  encoder:\n    ros__parameters:\n      b: 2\n'),
    ('absolute namespace', '/ns/plant:\n  ros__parameters:\n    a: 1\n'),
    ('relative namespace', 'a/b/plant:\n  ros__parameters:\n    a: 1\n'),
    ('one-level wildcard', '/*/plant:\n  ros__parameters:\n    a: 1\n'),
    ('wildcard in the middle', '/a/*/plant:\n  ros__parameters:\n    a: 1\n'),
    ('any-level wildcard', '/**/plant:\n  ros__parameters:\n    a: 1\n'),
    ('any-level wildcard in the middle', '/a/**/plant:\n  ros__parameters:\n    a: 1\n'),
    ('wildcard node', '/ns/*:\n  ros__parameters:\n    a: 1\n'),
    ('any-level wildcard node', '/ns/**:\n  ros__parameters:\n    a: 1\n'),
    ('root wildcard', '/*:\n  ros__parameters:\n    a: 1\n'),
    ('/** then a node', '/**:\n  ros__parameters:\n    a: 1\nplant:\n  ros__parameters:\n'
     '    a: 2\n'),
    ('a node then /**', 'plant:\n  ros__parameters:\n    a: 2\n/**:\n  ros__parameters:\n'
     '    a: 1\n'),
    ('a section repeated', 'plant:\n  ros__parameters:\n    a: 2\n/**:\n  ros__parameters:\n'
     '    a: 1\nplant:\n  ros__parameters:\n    a: 3\n'),
    ('a key repeated', 'plant:\n  ros__parameters:\n    a: 2\n    a: 3\n'),
    ('nested parameter names', 'plant:\n  ros__parameters:\n    friction:\n      model: lugre\n'
     '      coulomb: 0.1\n    backlash: {enabled: true}\n    saturation.enabled: yes\n'),
    ('deep nesting', 'plant:\n  ros__parameters:\n    a:\n      b:\n        c: 1\n      d: 2\n'
     '    e: 3\n'),
    ('empty sequence', 'plant:\n  ros__parameters:\n    a: []\n    b: 1\n'),
    ('block sequence', 'plant:\n  ros__parameters:\n    a:\n      - 1\n      - 2\n'),
    ('block scalars', 'plant:\n  ros__parameters:\n    a: |\n      5\n    b: >-\n      6\n'),
    ('two documents', 'plant:\n  ros__parameters:\n    a: 1\n---\nplant:\n'
     '  ros__parameters:\n    b: 2\n'),
    ('quoted keys', '"plant":\n  ros__parameters:\n    "a": 1\n'),
    ('an anchor', 'plant:\n  ros__parameters:\n    a: &x 1\n'),
    ('prefix of ros__parameters', 'plant:\n  ros__parameters_x:\n    a: 1\n'),
    # refused by rcl, and so by us
    ('empty ros__parameters', 'plant:\n  ros__parameters:\n'),
    ('no node name', 'ros__parameters:\n  a: 1\n'),
    ('a value above ros__parameters', 'plant: 5\n'),
    ('no value', 'plant:\n  ros__parameters:\n    z:\n'),
    ('an empty !!str', 'plant:\n  ros__parameters:\n    a: !!str\n'),
    ('mixed sequence', 'plant:\n  ros__parameters:\n    a: [1, 2.0]\n'),
    ('an alias', 'plant:\n  ros__parameters:\n    a: &x 1\n    b: *x\n'),
    ('a dash', 'plant:\n  ros__parameters:\n    a: -\n'),
    ('empty sequence item', 'plant:\n  ros__parameters:\n    a:\n      -\n      - 1\n'),
    ('a sequence of parameters', 'plant:\n  ros__parameters:\n    - 1\n'),
    ('a sequence document', '- a\n'),
    ('bad node name', 'my-node:\n  ros__parameters:\n    a: 1\n'),
    ('node name with a digit first', '1node:\n  ros__parameters:\n    a: 1\n'),
    ('bad namespace', '/n-s/plant:\n  ros__parameters:\n    a: 1\n'),
    ('namespace level with a digit first', '/a/1b/plant:\n  ros__parameters:\n    a: 1\n'),
    ('trailing slash', '/ns/:\n  ros__parameters:\n    a: 1\n'),
    ('repeated slash', '//plant:\n  ros__parameters:\n    a: 1\n'),
    ('partial wildcard', '/a*/plant:\n  ros__parameters:\n    a: 1\n'),
    ('partial wildcard node', '/pl*:\n  ros__parameters:\n    a: 1\n'),
    ('root only', '/:\n  ros__parameters:\n    a: 1\n'),
    ('not YAML', 'plant: [unclosed\n'),
]
#: Files rcl accepts that paramfile refuses, each with the reason it gives; none is a usable
#: parameter value (paramfile's docstring lists them).
REFUSED_HERE = [
    ('empty mapping value', 'plant:\n  ros__parameters:\n    a: 1\n    b: {}\n',
     'an empty mapping is not a parameter value'),
    ('nested sequence', 'plant:\n  ros__parameters:\n    a: [[1, 2]]\n', 'scalars only'),
    ('mapping in a sequence', 'plant:\n  ros__parameters:\n    a: [{b: 1}]\n', 'scalars only'),
]
NODES = ['/plant', '/encoder', '/ns/plant', '/ns/encoder', '/a/b/plant', '/a/x/y/plant']


def _rcl(path: Path, fqn: str):
    namespace, _, node = fqn.rpartition('/')
    try:
        return node_overrides(path, node=node, namespace=namespace or '/')
    except RclRefused:
        return 'refused'


@pytest.mark.parametrize('name, text', FILES, ids=[f[0] for f in FILES])
def test_file_is_read_for_each_node_as_rcl_reads_it(tmp_path, name, text):
    path = tmp_path / 'p.yaml'
    path.write_text(text)
    try:
        pfile = paramfile.read(path)
    except ParameterError as err:
        assert _rcl(path, '/plant') == 'refused', f'we refuse what rcl accepts: {err}'
        msg = str(err)
        assert msg.startswith(f'{path}:') and '\n' not in msg, msg   # file:line: reason
        return
    for fqn in NODES:
        rcl = _rcl(path, fqn)
        assert rcl != 'refused', f'rcl refuses what we accept ({fqn})'
        ours = {n: as_rclpy(e.value) for n, e in pfile.for_node(fqn).items()}
        assert ours == rcl, fqn


@pytest.mark.parametrize('name, text, reason', REFUSED_HERE, ids=[f[0] for f in REFUSED_HERE])
def test_the_files_refused_here_that_rcl_takes(tmp_path, name, text, reason):
    path = tmp_path / 'p.yaml'
    path.write_text(text)
    assert _rcl(path, '/plant') != 'refused'          # rcl takes it, strangely
    with pytest.raises(ParameterError, match=reason):
        paramfile.read(path)


def test_error_names_file_and_line(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('plant:\n  ros__parameters:\n    a: 1\n    b: [1, 2.5]\n')
    with pytest.raises(ParameterError) as info:
        paramfile.read(path)
    assert str(info.value).startswith(f'{path}:4: ') and '2.5' in str(info.value)


def test_value_keeps_the_spelling_and_line(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('plant:\n  ros__parameters:\n    a: 1e5\n    b: [ 1,   2 ]\n'
                    "    c: '5'\n")
    values = paramfile.read(path).for_node('/plant')
    assert (values['a'].text, values['a'].line, values['a'].value) == ('1e5', 3, 100000.0)
    assert values['b'].text == '[ 1, 2 ]' and values['b'].type_name == 'integer array'
    assert values['c'].text == "'5'" and values['c'].type_name == 'string'


# -- writing: what we write, rcl reads back unchanged -----------------------------------

ROUND_TRIP = {
    'd': 1.0, 'e': 1e-05, 'big': 1.5e300, 'tiny': 3e-300, 'neg': -0.25, 'nz': -0.0,
    'ninf': -math.inf, 'pinf': math.inf, 'i': 42, 'ineg': -7, 'imax': 2 ** 63 - 1,
    't': True, 'f': False, 's': 'lugre', 'path': '/tmp/a b/c.yaml',
    's_yes': 'yes', 's_on': 'On', 's_num': '1e5', 's_int': '10', 's_hex': '0x10',
    's_nan': 'nan', 's_inf': '.inf', 's_tilde': '~', 's_null': 'null', 's_empty': '',
    's_colon': 'a: b', 's_hash': 'x #y', 's_dash': '-', 's_star': '*x', 's_quote': 'it\'s "q"',
    's_nl': 'two\nlines', 's_uni': 'gelenk µ', 's_space': ' x ',
    'da': [1.0, 2.5], 'ia': [1, 2], 'ba': [True, False], 'sa': ['a', 'yes', '1'],
    'nested.deeper.name': 3.0,
}


def test_dump_is_read_back_by_rcl_and_by_us_unchanged(tmp_path):
    path = tmp_path / 'out.yaml'
    path.write_text(paramfile.dump({'/**/probe': ROUND_TRIP, 'other': {'x': 1.0}}))
    rcl = node_overrides(path)
    ours = {n: as_rclpy(e.value) for n, e in paramfile.read(path).for_node('/probe').items()}
    expected = {n: as_rclpy(v) for n, v in ROUND_TRIP.items()}
    assert rcl == expected
    assert ours == expected
    for name, value in ROUND_TRIP.items():   # -0.0 keeps its sign
        if isinstance(value, float):
            assert math.copysign(1.0, ours[name][1]) == math.copysign(1.0, value)


@pytest.mark.parametrize('text, value', [
    ('20', 20), ('20.0', 20.0), ('2e1', 20.0), ('true', True), ('lugre', 'lugre'),
    ("'20'", '20'), ('[1, 2]', [1, 2]), ('.inf', math.inf),
])
def test_parse_value_reads_a_command_line_value_as_rcl(text, value):
    got = paramfile.parse_value(text)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize('text', ['', '   ', 'a\nb', '[1, 2.0]', '*x'])
def test_parse_value_refuses_what_is_not_one_value(text):
    with pytest.raises(ParameterError):
        paramfile.parse_value(text)


@pytest.mark.parametrize('section, fqn, matches', [
    ('/**', '/plant', True), ('/**', '/a/b/plant', True), ('plant', '/plant', True),
    ('plant', '/ns/plant', False), ('/**/plant', '/ns/plant', True),
    ('/**/plant', '/plant', True), ('/*/plant', '/plant', False), ('/*/plant', '/a/plant', True),
    ('/*/plant', '/a/b/plant', False), ('/ns/*', '/ns/encoder', True),
    ('ns/plant', '/ns/plant', True),
    ('/**/plant', '/ns/plant2', False),
])
def test_section_matching_is_rclpys(tmp_path, section, fqn, matches):
    path = tmp_path / 'p.yaml'
    path.write_text(f'{section}:\n  ros__parameters:\n    a: 1\n')
    assert paramfile.section_matches(section, fqn) is matches
    assert (_rcl(path, fqn) == {'a': ('INTEGER', 1)}) is matches
