"""experiment's process placement (``--affinity``) as a pure function; the processes themselves
are checked in test/nodes/test_graph.py."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from servo_sim.cli.bench_ring import count_hops
from servo_sim.cli.experiment import (cpu_affinity, ExperimentError, pin_process,
                                      pin_processes, Runner, ScheduledChange, SIDE_NODES)
from servo_sim.errors import ParameterError
from servo_sim.params import RECORDER
from servo_sim.presets import load, run_nodes

LOOP = ('plant', 'encoder', 'step_reference', 'p_controller', 'lead_compensator',
        'friction_compensator')
#: the critical path of a lockstep tick, written out
RELAY = ('plant', 'encoder', 'p_controller', 'lead_compensator', 'friction_compensator')


def test_the_graph_is_the_loop_nodes_and_the_recorder():
    assert sorted(run_nodes()) == sorted(LOOP + (RECORDER,))


def test_side_nodes_are_the_nodes_off_the_critical_path():
    path = count_hops().critical_path
    assert set(path) == set(RELAY)
    assert SIDE_NODES == set(run_nodes()) - set(path) == {'step_reference', RECORDER}


@pytest.mark.parametrize('cpus, relay, side', [
    ({0, 1}, {1}, {0}),
    ({0, 1, 2, 3}, {3}, {0, 1, 2}),
    ({2, 5}, {5}, {2}),
    ({7, 3, 5}, {7}, {3, 5}),
])
def test_relay_nodes_share_the_last_cpu_and_the_side_nodes_get_the_rest(cpus, relay, side):
    plan = cpu_affinity(run_nodes(), cpus=cpus)
    assert set(plan) == set(run_nodes())
    for name in RELAY:
        assert plan[name] == relay, name
    for name in ('step_reference', RECORDER):
        assert plan[name] == side, name


@pytest.mark.parametrize('cpus', [set(), {0}, {3}])
def test_fewer_than_two_cpus_pin_nothing(cpus):
    assert cpu_affinity(run_nodes(), cpus=cpus) == {}


@pytest.mark.parametrize('kwargs, pinned', [
    ({}, True),
    ({'affinity': 'pin'}, True),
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
    with pytest.raises(ExperimentError,
                       match="--affinity must be one of auto, pin, off, not 'on'"):
        Runner(name=name, config=config, out=tmp_path / 'bag', duration=0.1, affinity='on')


def test_an_integer_duration_is_seconds_for_every_node(tmp_path):
    name, config = load('linear')
    runner = Runner(name=name, config=config, out=tmp_path / 'bag', duration=2)
    for node in ('experiment', 'plant'):
        value = runner.config[node]['duration']
        assert value.__class__ is float and value == 2.0, node
    assert runner.ticks == 2000


@pytest.mark.parametrize('duration', [0, -1.0, float('inf'), float('nan'), True, '5'])
def test_a_bad_duration_is_refused(duration, tmp_path):
    name, config = load('linear')
    with pytest.raises(ExperimentError, match=f'--duration must be a finite number > 0 s, '
                                              f'not {duration!r}'):
        Runner(name=name, config=config, out=tmp_path / 'bag', duration=duration)


@pytest.mark.parametrize('text, fragment', [
    ('10:p_controller.kp=[', "'[' is not a parameter value"),     # not YAML
    # a value as rcl reads it: 30 is an integer, which the double parameter refuses
    ('10:p_controller.kp=30', "parameter 'p_controller.kp': 30 (integer) is not allowed; "
     "expected a finite number [V/V] (write 30.0: ROS reads 30 as an integer)"),
    ('10:p_controller.kp=1_0', "parameter 'p_controller.kp': 1_0 (string) is not allowed"),
    ('ten:p_controller.kp=30.0', 'expected TICK:NODE.NAME=VALUE'),
    ('-5:p_controller.kp=30.0', 'expected TICK:NODE.NAME=VALUE with a tick >= 0'),
    ('10:p_controller=30.0', 'expected TICK:NODE.NAME=VALUE'),
    ('10:p_controller.kq=30.0', "parameter p_controller.'kq' does not exist"),
    ('10:lead_compensator.t2=-1.0', "parameter 'lead_compensator.t2': -1.0 is not allowed"),
    ('10:plant.rate_hz=500.0', "parameter plant.'rate_hz' is read-only"),
    ('10:lead_compensator.mode=realtime', "parameter lead_compensator.'mode' is read-only"),
])
def test_a_bad_set_is_refused_before_the_run(text, fragment):
    with pytest.raises(ParameterError, match=re.escape(fragment)) as info:
        ScheduledChange.parse(text)
    assert '\n' not in str(info.value)


def test_a_good_set_is_parsed_and_validated():
    assert ScheduledChange.parse('1500:lead_compensator.enabled=true') == ScheduledChange(
        1500, 'lead_compensator', 'enabled', True)
    for spelling in ('30.0', '3e1', '+30.', '3.0E+1'):   # rcl's spellings of a double
        change = ScheduledChange.parse(f'10:p_controller.kp={spelling}')
        assert change == ScheduledChange(10, 'p_controller', 'kp', 30.0)
        assert change.value.__class__ is float and change.target == 'p_controller.kp=30.0'
    assert ScheduledChange.parse('5:encoder.counts_per_revolution=0x400').value == 1024


@pytest.mark.parametrize('namespace', ['/1bad', 'a//b', 'x-y'])
def test_a_bad_namespace_is_refused_with_one_line(namespace, tmp_path):
    name, config = load('linear')
    with pytest.raises(ExperimentError, match=re.escape(f'--namespace {namespace!r}: Invalid '
                                                        f'namespace: ')) as info:
        Runner(name=name, config=config, out=tmp_path / 'bag', namespace=namespace)
    assert '\n' not in str(info.value)


def test_an_unwritable_bag_directory_is_refused_before_any_node_starts(tmp_path):
    (tmp_path / 'file').write_text('')
    name, config = load('linear')
    runner = Runner(name=name, config=config, out=tmp_path / 'file' / 'bag', duration=0.1)
    with pytest.raises(ExperimentError, match='file/bag: cannot write the bag directory: '):
        runner.run()
    assert runner.procs == {}


def test_an_os_without_cpu_affinity_pins_nothing(monkeypatch):
    monkeypatch.delattr('os.sched_getaffinity')
    assert cpu_affinity(run_nodes()) == {}


#: a child with three threads that starts a fourth once it reads a line; prints each
#: thread's CPU set (sorted lists) as one JSON line per request
_CHILD = """
import json, os, sys, threading
stop = threading.Event()
def idle():
    stop.wait()
for _ in range(3):
    threading.Thread(target=idle, daemon=True).start()
print('up', flush=True)
sys.stdin.readline()
threading.Thread(target=idle, daemon=True).start()
tids = [int(t) for t in os.listdir('/proc/self/task')]
print(json.dumps(sorted(sorted(os.sched_getaffinity(t)) for t in tids)), flush=True)
sys.stdin.readline()
"""


def _child(code: str = _CHILD) -> subprocess.Popen:
    """A Python child running ``code``, once it has printed 'up'."""
    proc = subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == 'up'
    return proc


def _thread_cpus(proc: subprocess.Popen) -> list[list[int]]:
    """Start the child's fourth thread, then read every thread's CPU set."""
    proc.stdin.write('\n')
    proc.stdin.flush()
    found = json.loads(proc.stdout.readline())
    proc.stdin.write('\n')
    proc.stdin.flush()
    proc.wait(timeout=10)
    return found


def test_pin_process_pins_every_thread_and_the_ones_it_starts_later():
    allowed = sorted(os.sched_getaffinity(0))
    proc = _child()
    pin_process(proc.pid, {allowed[-1]})
    found = _thread_cpus(proc)
    assert len(found) == 5  # main + 3 + the one started after pinning
    assert found == [[allowed[-1]]] * 5


def test_pin_process_with_a_cpu_that_is_gone_leaves_the_process_as_it_was():
    allowed = sorted(os.sched_getaffinity(0))
    proc = _child()
    pin_process(proc.pid, {max(allowed) + 1000})
    assert _thread_cpus(proc) == [allowed] * 5


def test_pin_processes_pins_the_named_processes_of_the_plan_only():
    allowed = sorted(os.sched_getaffinity(0))
    pinned, left = _child(), _child()
    plan = {'pinned': {allowed[-1]}, 'not_running': {allowed[0]}}
    pin_processes({'pinned': pinned.pid, 'left': left.pid}, plan)
    assert _thread_cpus(pinned) == [[allowed[-1]]] * 5
    assert _thread_cpus(left) == [allowed] * 5


#: a child with threads named like Fast DDS's (comm set by each thread itself)
_NAMED_CHILD = """
import sys, threading
stop = threading.Event()
named = threading.Barrier(4)
def run(name):
    with open(f'/proc/self/task/{threading.get_native_id()}/comm', 'w') as comm:
        comm.write(name)
    named.wait()
    stop.wait()
for name in ('dds.ev.0', 'dds.shm.7001', 'worker'):
    threading.Thread(target=run, args=(name,), daemon=True).start()
named.wait()
print('up', flush=True)
sys.stdin.readline()
"""


def _policies(proc: subprocess.Popen) -> dict[str, int]:
    """Thread name -> scheduling policy of every thread of ``proc``; then end it."""
    try:
        found = {}
        for task in os.listdir(f'/proc/{proc.pid}/task'):
            with open(f'/proc/{proc.pid}/task/{task}/comm') as comm:
                found[comm.read().strip()] = os.sched_getscheduler(int(task))
        return found
    finally:
        proc.communicate('\n', timeout=10)


def test_pin_processes_leaves_every_thread_at_its_scheduling_policy():
    """Only CPU sets change: the middleware's event thread (``dds.ev.N``) keeps its policy
    (at SCHED_IDLE it starved on a loaded machine and lockstep runs stalled)."""
    allowed = sorted(os.sched_getaffinity(0))
    relay, side = _child(_NAMED_CHILD), _child(_NAMED_CHILD)
    pin_processes({'plant': relay.pid, RECORDER: side.pid},
                  {'plant': {allowed[-1]}, RECORDER: {allowed[0]}})
    for proc in (relay, side):
        policies = _policies(proc)
        assert 'dds.ev.0' in policies and set(policies.values()) == {os.SCHED_OTHER}, policies


def test_pin_process_of_a_process_that_is_gone_does_nothing():
    proc = subprocess.Popen([sys.executable, '-c', 'pass'])
    proc.wait()
    pin_process(proc.pid, {0})


def test_a_short_recording_is_reported_with_its_ticks_per_topic(tmp_path):
    """The runner's "recorded N ticks" error says which topic holds which ticks."""
    from servo_sim.bag import BagWriter
    from servo_sim.core.cdr import encode_joint_state
    name, config = load('linear')
    runner = Runner(name=name, config=config, out=tmp_path / 'bag', duration=0.003)
    assert runner.ticks == 3
    ts = runner.ts_ns
    with BagWriter(tmp_path / 'bag') as writer:
        channel = writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for k in (0, 1, 1, 2):  # tick 1 twice, tick 3 missing
            writer.write(channel, encode_joint_state(stamp_ns=k * ts, names=('j',),
                                                     position=(0.0,), velocity=(0.0,)), k * ts)
    with pytest.raises(ExperimentError, match=r'recorded 3 ticks, expected 4 '
                       r'\(joint_states 4 messages, 3 ticks 0\.\.2\)'):
        runner._evaluate(0.0)


def _scheduled(tmp_path, texts, **kwargs):
    """A Runner with ``--set`` changes ``texts`` whose service calls are recorded, not sent."""
    name, config = load('backlash')
    runner = Runner(name=name, config=config, out=tmp_path / 'bag', duration=1.0,
                    changes=tuple(ScheduledChange.parse(t) for t in texts), **kwargs)
    sent = []
    runner._send = lambda node, change, tick=None: sent.append(
        (tick, change.node, change.name, change.value))
    return runner, sent


def test_lockstep_changes_are_sent_while_their_tick_is_held(tmp_path):
    """Tick-0 changes and the first hold before the start; then, for each tick the plant
    reports held, its changes and the next hold (the last one 0: none), which releases it."""
    runner, sent = _scheduled(tmp_path, ['0:p_controller.kp=12.0', '700:plant.load_torque=0.1',
                                         '500:lead_compensator.enabled=true',
                                         '500:p_controller.kp=20.0', '501:p_controller.kp=25.0',
                                         '1000:p_controller.kp=30.0'])
    runner._apply_changes(None, before_start=True)
    assert sent == [(0, 'p_controller', 'kp', 12.0), (None, 'plant', 'hold_at_tick', 500)]
    sent.clear()
    runner._apply_changes(None)                      # nothing held yet: nothing sent
    runner.held_tick = 499                           # not the tick asked for: ignored
    runner._apply_changes(None)
    assert sent == []
    for held, expected in [
            (500, [(500, 'lead_compensator', 'enabled', True), (500, 'p_controller', 'kp', 20.0),
                   (None, 'plant', 'hold_at_tick', 501)]),
            (500, []),                               # a repeated report of a released tick
            (501, [(501, 'p_controller', 'kp', 25.0), (None, 'plant', 'hold_at_tick', 700)]),
            (700, [(700, 'plant', 'load_torque', 0.1), (None, 'plant', 'hold_at_tick', 1000)]),
            (1000, [(1000, 'p_controller', 'kp', 30.0), (None, 'plant', 'hold_at_tick', 0)])]:
        runner.held_tick = held
        runner._apply_changes(None)
        assert sent == expected, held
        sent.clear()
    assert runner.changes == [] and runner.held_tick is None


def test_realtime_changes_are_sent_once_their_tick_is_seen(tmp_path):
    runner, sent = _scheduled(tmp_path, ['0:p_controller.kp=12.0', '300:p_controller.kp=20.0'],
                              mode='realtime')
    runner._apply_changes(None, before_start=True)
    assert sent == [(0, 'p_controller', 'kp', 12.0)]         # no hold in real time
    runner.last_stamp = 299 * runner.ts_ns
    runner._apply_changes(None)
    runner.last_stamp = 302 * runner.ts_ns                     # the loop ran on meanwhile
    runner._apply_changes(None)
    assert sent[1:] == [(302, 'p_controller', 'kp', 20.0)]


@pytest.mark.parametrize('text, fragment', [
    ('1001:p_controller.kp=20.0', "tick 1001 is after the run's last tick 1000"),
    ('10:experiment.duration=2.0', 'experiment is not a node of the graph'),
    ('10:plant.duration=0.5', 'the runner sets plant.duration itself'),
    ('10:plant.autostart=true', 'the runner sets plant.autostart itself'),
    ('10:plant.hold_at_tick=20', 'the runner sets plant.hold_at_tick itself'),
])
def test_a_set_the_runner_cannot_honour_is_refused_before_the_run(text, fragment, tmp_path):
    with pytest.raises(ExperimentError, match=re.escape(f'--set {text}: {fragment}')):
        _scheduled(tmp_path, [text])


def test_a_run_file_never_holds_the_plant(tmp_path):
    """hold_at_tick is set at run time only: a run file reused elsewhere (launch,
    --params-file) must not leave a plant held with nobody to release it."""
    from servo_sim.cli.experiment import write_run_file
    runner, _ = _scheduled(tmp_path, ['500:p_controller.kp=20.0'])
    from servo_sim.params import load_config
    config = load_config(write_run_file(runner.config, name='backlash'))
    assert config['plant']['hold_at_tick'] == 0


def test_realtime_mode_on_a_sim_time_file_is_refused_before_any_node_starts(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n')
    name, config = load(str(path))
    with pytest.raises(ExperimentError, match="--mode realtime: parameter 'plant.use_sim_time':"
                       " true is not allowed with mode 'realtime'"):
        Runner(name=name, config=config, out=tmp_path / 'bag', mode='realtime')
    assert not (tmp_path / 'bag').exists()


def test_a_run_into_an_existing_bag_is_refused_before_anything_starts(tmp_path):
    from servo_sim.errors import BagExistsError
    bag = tmp_path / 'bag'
    bag.mkdir()
    (bag / 'bag_0.mcap').write_bytes(b'an earlier recording')
    name, config = load('linear')
    with pytest.raises(BagExistsError, match=f'{bag}: already holds a bag'):
        Runner(name=name, config=config, out=bag, duration=0.1)
    assert sorted(p.name for p in bag.iterdir()) == ['bag_0.mcap']


def test_experiment_refuses_an_existing_bag_and_overwrite_replaces_it(tmp_path, faults):
    out = tmp_path / 'linear'
    command = [os.path.join(os.path.dirname(sys.executable), 'experiment'), 'linear',
               '--single-process', '--duration', '0.05', '--out', str(out)]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    first = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr
    (out / 'response.png').write_bytes(b'figure of the first run')
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    second = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    assert second.returncode == 2
    assert second.stderr.strip() == (
        f'experiment: {out}: already holds a bag (linear_0.mcap); nothing was written. Choose '
        f'another directory, or replace it with --overwrite (nodes and launch: overwrite:=true)')
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    third = subprocess.run(command + ['--overwrite'], env=env, capture_output=True, text=True,
                           timeout=120)
    assert third.returncode == 0, third.stderr
    assert not (out / 'response.png').exists()   # derived from the replaced bag: gone
    assert json.loads((out / 'metrics.json').read_text())['metrics']
    faults.add('no data lost by the tools', 'experiment into an existing bag', refused=1)


@pytest.mark.parametrize('child, code', [(0, 0), (1, 1), (2, 2), (3, 3), (130, 1)])
def test_all_stops_at_a_failed_preset_with_its_exit_code(monkeypatch, child, code):
    """--all runs each preset in a child ``experiment``; a child that did not hold real time
    (3) or got bad arguments (2) ends the run with that code, any other failure with 1."""
    from servo_sim.cli import experiment
    ran = []

    def fake_run(command, **kwargs):
        ran.append(command)
        return subprocess.CompletedProcess(command, child)
    monkeypatch.setattr(experiment.subprocess, 'run', fake_run)
    monkeypatch.setattr(experiment, '_report', lambda bags: 0)
    assert experiment.main(['--all', '--mode', 'realtime', '--allow-late']) == code
    assert '--allow-late' in ran[0] and ran[0][ran[0].index('--mode') + 1] == 'realtime'
    assert len(ran) == (len(experiment.PRESETS) if child == 0 else 1)


def test_realtime_verdict_exit_codes(capsys):
    from servo_sim.cli.experiment import _realtime_verdict, EXIT_NOT_REAL_TIME
    from servo_sim.core.realtime import Timing
    held, late = Timing(1_000_000), Timing(1_000_000)
    for k in range(100):
        held.period(k * 1_000_000, k * 1_000_000, (k - 1) * 1_000_000)
        held.latency(200_000)
        late.period(k * 1_000_000, (k - 3) * 1_000_000, (k - 1) * 1_000_000)
    assert _realtime_verdict('x', held.verdict(101), allow_late=False) == 0
    assert _realtime_verdict('x', late.verdict(101), allow_late=False) == EXIT_NOT_REAL_TIME
    assert _realtime_verdict('x', late.verdict(101), allow_late=True) == 0
    assert _realtime_verdict('x', None, allow_late=False) == EXIT_NOT_REAL_TIME
    out = capsys.readouterr()
    assert out.out.count('real time NOT held') == 2 and 'no verdict recorded' in out.out
    assert 'exit 3' in out.err and '--allow-late' in out.err
