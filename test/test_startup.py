"""servo_sim._startup: Ctrl-C while an executable starts up is a quiet exit, and a Ctrl-C
that comes once its main is imported is not lost.  Each case runs in a child process that
starts as a servo_sim console script does (argv[0] = the executable's name, then
``from servo_sim.nodes.<node> import main``) and sends itself SIGINT at a chosen point."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from servo_sim import _startup

ROOT = Path(__file__).resolve().parents[1]


def _child(code: str, argv0: str = '/somewhere/lib/servo_sim/p_controller',
           timeout: float = 60) -> subprocess.CompletedProcess:
    script = f'import sys\nsys.argv[0] = {argv0!r}\n{code}'
    return subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize('package, code', [('servo_sim.nodes', 0), ('servo_sim.cli', 130)])
def test_a_ctrl_c_while_importing_exits_quietly(package, code):
    done = _child(f'import os, signal\nimport {package}\n'
                  f'os.kill(os.getpid(), signal.SIGINT)\n'
                  f'import time\ntime.sleep(5)\nprint("not reached")')
    assert (done.returncode, done.stdout, done.stderr) == (code, '', '')


def test_once_main_is_imported_a_ctrl_c_is_a_keyboard_interrupt_and_is_remembered(tmp_path):
    """After the import (the script holds ``main``) the handler raises KeyboardInterrupt as
    Python's default does; runtime.init then starts with the stop already requested, so
    even an interrupt some library swallowed stops the node."""
    done = _child('import os, signal\nfrom servo_sim.nodes.p_controller import main\n'
                  'try:\n    os.kill(os.getpid(), signal.SIGINT)\n    import time\n'
                  '    time.sleep(5)\nexcept KeyboardInterrupt:\n    print("interrupt")\n'
                  'from servo_sim.nodes.runtime import init\nimport rclpy\n'
                  'stop = init([])\nprint("requested", stop.requested)\n'
                  'rclpy.try_shutdown()\n')
    assert done.returncode == 0, done.stderr
    assert done.stdout.split('\n')[:2] == ['interrupt', 'requested True']


def test_a_node_interrupted_before_its_handler_stops_at_once():
    """A Ctrl-C between importing main and rclpy.init: main() returns 0 right away."""
    done = _child('import os, signal, sys\nfrom servo_sim.nodes.encoder import main\n'
                  'import servo_sim.nodes.runtime as runtime\n'
                  'handler = signal.getsignal(signal.SIGINT)\n'
                  'handler.seen = True  # as if a SIGINT came and was swallowed\n'
                  'sys.exit(main(["encoder"]))\n', argv0='/x/encoder')
    assert done.returncode == 0, done.stderr
    assert 'Traceback' not in done.stderr


def test_nothing_changes_outside_an_executable():
    """In a test run or a Python session the package leaves SIGINT alone."""
    done = _child('import signal\nimport servo_sim.nodes, servo_sim.cli\n'
                  'print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)',
                  argv0='/usr/bin/python3')
    assert done.stdout.strip() == 'True', done.stderr
    assert not _startup.started_as_executable(['pytest'])
    assert _startup.started_as_executable(['/opt/ws/install/servo_sim/lib/servo_sim/plant'])


def test_the_executables_are_setup_pys():
    tree = ast.parse((ROOT / 'setup.py').read_text())
    scripts = next(ast.literal_eval(node.value) for node in tree.body
                   if isinstance(node, ast.Assign)
                   and getattr(node.targets[0], 'id', '') == 'CONSOLE_SCRIPTS')
    assert {entry.split('=')[0].strip() for entry in scripts} == _startup.EXECUTABLES


@pytest.mark.parametrize('argv0, given, expected', [
    ('/x/lib/servo_sim/plant', None, 'LOCALHOST'),         # unset: this host only
    ('/x/lib/servo_sim/plant', '', 'LOCALHOST'),           # empty counts as unset
    ('/x/bin/experiment', 'SUBNET', 'SUBNET'),             # the user's choice is kept
    ('/x/bin/replay', 'OFF', 'OFF'),
    ('/usr/bin/python3', None, None),                      # not an executable: untouched
])
def test_executables_keep_discovery_on_this_host_unless_told(argv0, given, expected):
    """What a process of servo_sim's executables (and so every process it starts) has in
    ROS_AUTOMATIC_DISCOVERY_RANGE once ``servo_sim.nodes`` / ``servo_sim.cli`` is imported,
    which is before rclpy is (rcl reads the variable at rclpy.init)."""
    import os
    env = {k: v for k, v in os.environ.items() if k != 'ROS_AUTOMATIC_DISCOVERY_RANGE'}
    if given is not None:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = given
    package = 'servo_sim.cli' if argv0.endswith(('experiment', 'replay')) else 'servo_sim.nodes'
    script = (f'import sys\nsys.argv[0] = {argv0!r}\nimport {package}, os, subprocess\n'
              f'print(os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"))\n'
              f'print(subprocess.run(["printenv", "ROS_AUTOMATIC_DISCOVERY_RANGE"], '
              f'capture_output=True, text=True).stdout.strip() or None)\n')
    done = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          env=env, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [str(expected)] * 2   # its own and its children's
