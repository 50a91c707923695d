"""The committed recording bags/friction_compensated re-runs tick by tick (SPEC issue 4 §5).

Re-records the preset with ``experiment friction_compensated --single-process`` and compares
every signal of every tick with the committed bag (1e-9), so a change of the model, the
preset or the node graph that alters the results shows up here.  Skipped (with the reason)
only while bags/ holds no recording of the preset.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_sim.bag.trace import read_trace
from servo_sim.core.engine import SIGNALS
from servo_sim.params import LOOP_NODES

ROOT = Path(__file__).resolve().parents[1]
PRESET = 'friction_compensated'
COMMITTED = ROOT / 'bags' / PRESET
#: every tick [rad, rad/s, A, V]
EXACT = 1e-9


def _recorded() -> bool:
    return COMMITTED.is_dir() and any(COMMITTED.glob('*.mcap'))


@pytest.mark.skipif(not _recorded(), reason=f'no committed recording in {COMMITTED} yet '
                    '(run the main job: ./run_experiments.sh, then commit bags/)')
def test_rerun_equals_committed_bag(tmp_path):
    committed = read_trace(COMMITTED)
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 101)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    out = tmp_path / PRESET
    done = subprocess.run([str(Path(sys.executable).parent / 'experiment'), PRESET,
                           '--single-process', '--out', str(out)], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    rerun = read_trace(out)
    for node in LOOP_NODES:  # a changed preset or default explains a difference below
        assert rerun.config[node] == committed.config[node], (
            f'{node} parameters differ from those of the committed bag: re-run the main job '
            f'and commit bags/ if the change is intended')
    np.testing.assert_array_equal(rerun.t_ns, committed.t_ns)
    for name in SIGNALS:
        np.testing.assert_allclose(rerun[name], committed[name], rtol=0, atol=EXACT,
                                   err_msg=f'{name} differs from {COMMITTED}')
    metrics = COMMITTED / 'metrics.json'
    if metrics.is_file():
        old = json.loads(metrics.read_text())['metrics']
        new = json.loads((out / 'metrics.json').read_text())['metrics']
        assert old.keys() == new.keys()
        for key, value in old.items():
            assert (value is None) == (new[key] is None), key
            if value is not None:
                assert new[key] == pytest.approx(value, rel=0, abs=EXACT), key
