"""examples/pid_controller.py: a controller written only against the topic contract
(docs/controller.md) replaces p_controller in the graph and computes what the built-in PID
computes in-process."""

from __future__ import annotations

import ast
import importlib.util
import os
import random
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_sim.bag.trace import read_trace
from servo_sim.cli.experiment import check_commands, parse_node_command
from servo_sim.core.blocks import PController
from servo_sim.core.engine import simulate
from servo_sim.errors import ExperimentError
from servo_sim.presets import load

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / 'examples' / 'pid_controller.py'
BIN = Path(sys.executable).parent
#: gains of the graph run (not a preset's): integral, filtered derivative, output limit
GAINS = {'ki': 20.0, 'kd': 0.01, 'derivative_filter': 0.002, 'output_limit': 60.0}


def _example():
    spec = importlib.util.spec_from_file_location('pid_controller_example', EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_example_imports_nothing_of_servo_sim():
    tree = ast.parse(EXAMPLE.read_text())
    names = [alias.name for node in ast.walk(tree) if isinstance(node, ast.Import)
             for alias in node.names]
    names += [node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)]
    assert names and not [n for n in names if n.split('.')[0] == 'servo_sim'], names


@pytest.mark.parametrize('seed', range(4))
def test_the_examples_law_is_the_built_in_pid(seed):
    rng = np.random.default_rng(seed)
    gains = {'kp': float(rng.uniform(1, 30)), 'input_gain': float(rng.uniform(1, 5)),
             'feedback_gain': float(rng.uniform(1, 5)), 'ki': float(rng.uniform(0, 50)),
             'kd': float(rng.uniform(0, 0.05)),
             'derivative_filter': float(rng.choice([0.0, 0.001, 0.01])),
             'output_limit': float(rng.choice([0.0, 5.0, 40.0]))}
    rate_hz = float(rng.choice([500.0, 1000.0, 2000.0]))
    built_in = PController({**gains, 'rate_hz': rate_hz})
    example = _example().Pid(gains, round(1e9 / rate_hz) * 1e-9)
    for ref, meas in rng.normal(size=(500, 2)):
        assert example.update(ref, meas) == built_in.command(ref, meas)


def test_the_example_in_the_graph_equals_the_built_in_pid_in_process(tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 101)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    sets = [f'--set=0:p_controller.{name}={value!r}' for name, value in GAINS.items()]
    out = tmp_path / 'pid'
    import subprocess
    done = subprocess.run(
        [str(BIN / 'experiment'), 'full_kp30', '--duration', '1.0', '--out', str(out),
         '--node', f'p_controller={sys.executable} {EXAMPLE}', *sets],
        env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    recorded = read_trace(out)
    config = load('full_kp30')[1]
    config['p_controller'].update(GAINS)
    engine = simulate(config, ticks=len(recorded) - 1)
    assert len(recorded) == 1001
    for signal in ('u_controller', 'theta_s', 'u_drive'):
        np.testing.assert_allclose(recorded[signal], engine[signal], rtol=0, atol=1e-9)
    # the terms were there: the output limit was reached, the law is not the P law
    assert np.max(np.abs(recorded['u_controller'])) == pytest.approx(60.0, abs=1e-12)
    p_only = simulate(load('full_kp30')[1], ticks=len(recorded) - 1)
    assert np.max(np.abs(p_only['theta_s'] - recorded['theta_s'])) > 1e-3


@pytest.mark.parametrize('text, message', [
    ('p_controller', 'expected NAME=COMMAND'),
    ('=python3 x.py', 'expected NAME=COMMAND'),
    ('p_controller=', 'expected NAME=COMMAND'),
    ('p_controller="unclosed', 'cannot split'),
])
def test_bad_node_options_are_refused(text, message):
    with pytest.raises(ExperimentError, match=message):
        parse_node_command(text)


@pytest.mark.parametrize('name, words, single, message', [
    ('recorder', ['/bin/true'], False, 'not a loop node'),
    ('p_controller', ['no-such-program-here'], False, 'not an executable'),
    ('p_controller', ['/bin/true'], True, 'leave out --single-process'),
])
def test_bad_node_commands_are_refused(name, words, single, message):
    with pytest.raises(ExperimentError, match=message):
        check_commands({name: words}, single_process=single)
    check_commands({'p_controller': ['/bin/true']}, single_process=False)   # a good one
