"""servo_sim.nodes.runtime: the Fast DDS profile every servo_sim process loads."""

from __future__ import annotations

import subprocess
import sys

import pytest

from servo_sim.nodes.runtime import PROFILE_VARIABLES, use_fastdds_profile
from servo_sim.presets import config_dir

PROFILE = config_dir() / 'fastdds.xml'

#: a child that inits rclpy the way every servo_sim node does and creates a reliable writer
_CHILD = """
import rclpy
from sensor_msgs.msg import JointState
from servo_sim.nodes.runtime import init, LOOP_QOS
init([])
node = rclpy.create_node('profile_check')
node.create_publisher(JointState, 'joint_states', LOOP_QOS)
node.destroy_node()
rclpy.try_shutdown()
print('ok')
"""


@pytest.fixture
def no_profile_env(monkeypatch):
    for name in PROFILE_VARIABLES:
        monkeypatch.delenv(name, raising=False)


def test_the_profile_is_used_when_the_user_chose_none(no_profile_env):
    import os
    assert PROFILE.is_file()
    assert use_fastdds_profile() == str(PROFILE)
    assert os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(PROFILE)


@pytest.mark.parametrize('name, value', [
    ('FASTRTPS_DEFAULT_PROFILES_FILE', '/somewhere/mine.xml'),
    ('FASTDDS_DEFAULT_PROFILES_FILE', '/somewhere/mine.xml'),
    ('FASTRTPS_DEFAULT_PROFILES_FILE', ''),  # empty: no profile at all
])
def test_a_profile_the_user_set_is_left_alone(no_profile_env, monkeypatch, name, value):
    import os
    monkeypatch.setenv(name, value)
    assert use_fastdds_profile() == value
    assert os.environ[name] == value
    assert all(os.environ.get(other) is None for other in PROFILE_VARIABLES if other != name)


def _child(ros_env: dict[str, str], **profile: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in ros_env.items() if k not in PROFILE_VARIABLES}
    env.update(profile)
    return subprocess.run([sys.executable, '-c', _CHILD], env=env, capture_output=True,
                          text=True, timeout=60)


def test_fast_dds_parses_the_profile(ros_env):
    done = _child(ros_env)  # no variable: init() points Fast DDS at config/fastdds.xml
    output = done.stdout + done.stderr  # Fast DDS logs to stdout
    assert done.returncode == 0 and done.stdout.strip().endswith('ok'), output
    assert 'XMLPARSER' not in output and 'Error' not in output, output


def test_a_broken_profile_is_reported_by_fast_dds(ros_env, tmp_path):
    """The control of the test above: Fast DDS really reads the file the variable names."""
    broken = tmp_path / 'broken.xml'
    broken.write_text(PROFILE.read_text().replace('</qos>', '</qos><qos></qos>', 1))
    done = _child(ros_env, FASTRTPS_DEFAULT_PROFILES_FILE=str(broken))
    assert 'XMLPARSER' in done.stdout + done.stderr, done.stdout + done.stderr
