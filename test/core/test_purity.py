"""The model core, the schema and the bag package never import rclpy (DESIGN: core/ is PURE).

Each check runs in a fresh interpreter with an import hook that records (and refuses) any
attempt to import a ROS client module, so the test fails whether or not rclpy is installed
and even if the import is wrapped in try/except.
"""
import json
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[2]
FORBIDDEN = ('rclpy', 'rosidl_runtime_py', 'rosidl_parser', 'rcl_interfaces', 'rosgraph_msgs',
             'sensor_msgs', 'std_msgs', 'builtin_interfaces')

PROBE = r'''
import importlib, json, pkgutil, sys
FORBIDDEN = {forbidden!r}
attempts = []

class Refuse:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in FORBIDDEN:
            attempts.append(name)
            raise ImportError('forbidden in a pure module: ' + name)
        return None

sys.meta_path.insert(0, Refuse())
names = [{package!r}]
errors = {{}}
try:
    package = importlib.import_module({package!r})
except Exception as err:  # report, do not hide
    errors[{package!r}] = repr(err)
    package = None
if hasattr(package, '__path__'):
    for info in pkgutil.walk_packages(package.__path__, {package!r} + '.'):
        names.append(info.name)
for name in names[1:]:
    try:
        importlib.import_module(name)
    except Exception as err:  # report, do not hide
        errors[name] = repr(err)
loaded = sorted(m for m in sys.modules if m.split('.')[0] in FORBIDDEN)
print(json.dumps({{'modules': names, 'attempts': attempts, 'loaded': loaded,
                  'errors': errors}}))
'''


def probe(package):
    code = PROBE.format(forbidden=FORBIDDEN, package=package)
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


PACKAGES = ['servo_sim.core', 'servo_sim.params', 'servo_sim.errors']
if (ROOT / 'servo_sim' / 'bag').is_dir():
    PACKAGES.append('servo_sim.bag')


@pytest.mark.parametrize('package', PACKAGES)
def test_pure_package_does_not_import_ros(package):
    result = probe(package)
    assert not result['attempts'], f'{package} tried to import {result["attempts"]}'
    assert not result['loaded'], f'{package} loaded {result["loaded"]}'
    assert not result['errors'], result['errors']


def test_core_modules_are_all_probed():
    names = set(probe('servo_sim.core')['modules'])
    for module in ('plant', 'blocks', 'engine', 'metrics', 'claims'):
        assert f'servo_sim.core.{module}' in names


def test_probe_detects_a_ros_import():
    """The hook works: a module that imports rclpy (the nodes' runtime) is caught."""
    if not (ROOT / 'servo_sim' / 'nodes' / 'runtime.py').exists():
        pytest.skip('no servo_sim.nodes.runtime yet')
    result = probe('servo_sim.nodes.runtime')
    assert result['attempts'] or result['errors']
