"""experiment's process placement (``--affinity``) as a pure function; the processes themselves
are checked in test/nodes/test_graph.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

import pytest

from servo_sim.cli.experiment import child_setup, cpu_affinity, ExperimentError, Runner
from servo_sim.params import RECORDER
from servo_sim.presets import load, run_nodes

LOOP = ('plant', 'encoder', 'step_reference', 'p_controller', 'lead_compensator',
        'friction_compensator')


def test_the_graph_is_the_loop_nodes_and_the_recorder():
    assert sorted(run_nodes()) == sorted(LOOP + (RECORDER,))


@pytest.mark.parametrize('cpus, loop, recorder', [
    ({0, 1}, {1}, {0}),
    ({0, 1, 2, 3}, {3}, {0, 1, 2}),
    ({2, 5}, {5}, {2}),
    ({7, 3, 5}, {7}, {3, 5}),
])
def test_loop_nodes_share_the_last_cpu_and_the_recorder_gets_the_rest(cpus, loop, recorder):
    plan = cpu_affinity(run_nodes(), cpus=cpus)
    assert set(plan) == set(run_nodes())
    assert plan[RECORDER] == recorder
    for name in LOOP:
        assert plan[name] == loop, name


@pytest.mark.parametrize('cpus', [set(), {0}, {3}])
def test_fewer_than_two_cpus_pin_nothing(cpus):
    assert cpu_affinity(run_nodes(), cpus=cpus) == {}


@pytest.mark.parametrize('kwargs, pinned', [
    ({}, True),
    ({'affinity': 'off'}, False),
    ({'mode': 'realtime'}, False),
    ({'single_process': True}, False),
])
def test_only_a_lockstep_run_of_processes_is_pinned(kwargs, pinned, tmp_path, monkeypatch):
    monkeypatch.setattr('os.sched_getaffinity', lambda pid: {0, 1})
    name, config = load('linear')
    runner = Runner(name=name, config=config, out=tmp_path / 'bag', duration=0.1, **kwargs)
    assert runner.cpus == (cpu_affinity(run_nodes(), cpus={0, 1}) if pinned else {})


def test_unknown_affinity_is_refused(tmp_path):
    name, config = load('linear')
    with pytest.raises(ExperimentError, match="--affinity must be one of auto, off, not 'on'"):
        Runner(name=name, config=config, out=tmp_path / 'bag', duration=0.1, affinity='on')


def test_an_os_without_cpu_affinity_pins_nothing(monkeypatch):
    monkeypatch.delattr('os.sched_getaffinity')
    assert cpu_affinity(run_nodes()) == {}


def _cpus_of_child(preexec: Any) -> list[int]:
    done = subprocess.run([sys.executable, '-c',
                           'import os; print(sorted(os.sched_getaffinity(0)))'],
                          preexec_fn=preexec, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def test_child_setup_pins_the_child_before_it_starts():
    allowed = sorted(os.sched_getaffinity(0))
    assert _cpus_of_child(child_setup({allowed[-1]})) == [allowed[-1]]
    assert _cpus_of_child(child_setup(None)) == allowed


def test_child_setup_with_a_cpu_that_is_gone_runs_the_child_unpinned():
    allowed = sorted(os.sched_getaffinity(0))
    missing = max(allowed) + 1000
    assert _cpus_of_child(child_setup({missing})) == allowed
