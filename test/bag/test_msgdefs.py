"""Message definitions (MCAP schema data) in rosbag2's layout; embedded copies; purity."""
import os
from pathlib import Path
import subprocess
import sys

from mcap_ros2._dynamic import generate_dynamic
import pytest
from rosbags.typesys import get_types_from_msg

from servo_sim.bag import msgdefs
from servo_sim.bag._embedded_msgs import MSG_TEXTS, TYPE_HASHES
from servo_sim.bag.msgdefs import (DELIMITER, message_definition, message_text, normalize_type,
                                   type_description_hash)
from servo_sim.errors import BagError

ROOT = Path(__file__).resolve().parents[2]
SHARE = Path(sys.prefix) / 'share'


def _sections(text):
    """Split a full definition into [(name or None for the root, text)]."""
    parts = text.split('\n' + DELIMITER)
    out = [(None, parts[0])]
    for part in parts[1:]:
        head, _, body = part.partition('\n')
        assert head.startswith('MSG: ')
        out.append((head[len('MSG: '):], body))
    return out


def test_joint_state_definition_layout():
    text = message_definition('sensor_msgs/msg/JointState')
    sections = _sections(text)
    assert [name for name, _ in sections] == [None, 'std_msgs/Header', 'builtin_interfaces/Time']
    assert sections[0][1] == (SHARE / 'sensor_msgs/msg/JointState.msg').read_text()
    assert sections[1][1] == (SHARE / 'std_msgs/msg/Header.msg').read_text()
    assert sections[2][1] == (SHARE / 'builtin_interfaces/msg/Time.msg').read_text()
    assert DELIMITER == '=' * 80 + '\n'


@pytest.mark.parametrize('msgtype, deps', [
    ('rosgraph_msgs/msg/Clock', ['builtin_interfaces/Time']),
    ('diagnostic_msgs/msg/DiagnosticArray', ['diagnostic_msgs/DiagnosticStatus',
                                             'diagnostic_msgs/KeyValue', 'std_msgs/Header',
                                             'builtin_interfaces/Time']),
    ('rcl_interfaces/msg/ParameterEvent', ['builtin_interfaces/Time', 'rcl_interfaces/Parameter',
                                           'rcl_interfaces/ParameterValue']),
])
def test_dependencies_each_once_depth_first(msgtype, deps):
    names = [name for name, _ in _sections(message_definition(msgtype))[1:]]
    assert names == deps


@pytest.mark.parametrize('msgtype', sorted(MSG_TEXTS))
def test_definitions_parse_in_mcap_ros2_and_rosbags(msgtype):
    text = message_definition(msgtype)
    assert msgtype in generate_dynamic(msgtype, text)        # mcap_ros2's schema parser
    for name, body in _sections(text):                       # rosbags' .msg parser
        name = msgtype if name is None else normalize_type(name)
        assert name in get_types_from_msg(body, name)


@pytest.mark.parametrize('msgtype', sorted(MSG_TEXTS))
def test_embedded_copies_equal_installed_files(msgtype):
    package, _, name = msgtype.split('/')
    assert MSG_TEXTS[msgtype] == (SHARE / package / 'msg' / f'{name}.msg').read_text()
    assert TYPE_HASHES[msgtype] == type_description_hash(msgtype)
    assert TYPE_HASHES[msgtype].startswith('RIHS01_')


def test_embedded_fallback_without_share_dirs(monkeypatch):
    installed = {t: message_definition(t) for t in MSG_TEXTS}
    for func in (message_text, message_definition, type_description_hash):
        func.cache_clear()
    monkeypatch.setattr(msgdefs, '_share_dirs', lambda package: iter(()))
    try:
        assert {t: message_definition(t) for t in MSG_TEXTS} == installed
        assert type_description_hash('sensor_msgs/msg/JointState') == \
            TYPE_HASHES['sensor_msgs/msg/JointState']
        with pytest.raises(BagError, match='no message definition'):
            message_text('geometry_msgs/msg/Twist')
        assert type_description_hash('geometry_msgs/msg/Twist') == ''
    finally:
        for func in (message_text, message_definition, type_description_hash):
            func.cache_clear()


def test_other_installed_types_work():
    text = message_definition('geometry_msgs/msg/TwistStamped')
    assert [n for n, _ in _sections(text)[1:]] == ['geometry_msgs/Twist', 'geometry_msgs/Vector3',
                                                   'std_msgs/Header', 'builtin_interfaces/Time']


def test_normalize_type():
    assert normalize_type('sensor_msgs/JointState') == 'sensor_msgs/msg/JointState'
    assert normalize_type('sensor_msgs/msg/JointState') == 'sensor_msgs/msg/JointState'
    for bad in ('JointState', 'a/b/c/d', 'sensor_msgs/action/X', '1pkg/msg/X'):
        with pytest.raises(BagError):
            normalize_type(bad)


def test_pure_modules_do_not_import_rclpy():
    code = ('import sys, pkgutil, importlib, servo_sim.bag\n'
            'for m in pkgutil.iter_modules(servo_sim.bag.__path__):\n'
            '    importlib.import_module("servo_sim.bag." + m.name)\n'
            'import servo_sim.core.cdr, servo_sim.cli.reindex\n'
            'bad = sorted(m for m in sys.modules if m.split(".")[0] in ("rclpy", "rpyutils"))\n'
            'assert not bad, bad\n')
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
