"""The node graph (real processes) against the in-process engine, and its failure modes."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_sim.bag.reader import BagReader
from servo_sim.bag.trace import read_trace
from servo_sim.bag.writer import RESERVE_FILE
from servo_sim.cli.experiment import stop_processes
from servo_sim.cli.soak import tick_topics
from servo_sim.core.engine import Change, simulate
from servo_sim.params import defaults
from servo_sim.presets import PAPER_PRESETS, PRESETS, run_nodes

from graph_support import (alive, assert_every_tick_once, children_of, exe, loop_stamps,
                           node_under_test, run_experiment)

#: every tick, rad (SPEC §6: the graph reproduces the engine to 1e-9 rad)
EXACT = 1e-9


def _assert_equals_engine(bag: Path, changes: tuple[Change, ...] = ()) -> None:
    recorded = read_trace(bag)
    reference = simulate(recorded.config, ticks=len(recorded) - 1, changes=changes)
    np.testing.assert_array_equal(recorded.t_ns, reference.t_ns)
    for signal_name in ('theta_s', 'u_drive', 'reference', 'theta_meas', 'current'):
        np.testing.assert_allclose(recorded[signal_name], reference[signal_name], rtol=0,
                                   atol=EXACT, err_msg=signal_name)


@pytest.mark.parametrize('preset', PAPER_PRESETS)   # the others: in one process, below
def test_separate_processes_equal_engine(preset, ros_env, tmp_path):
    out = tmp_path / preset
    done = run_experiment([preset, '--out', str(out), '--duration', '1.2'], ros_env)
    assert done.returncode == 0, done.stderr
    assert 'rise s' in done.stdout  # the metrics table was printed
    _assert_equals_engine(out)
    assert (out / 'metrics.json').is_file()


@pytest.mark.parametrize('preset', PRESETS)
def test_single_process_equals_engine(preset, ros_env, tmp_path):
    out = tmp_path / preset
    done = run_experiment([preset, '--out', str(out), '--single-process'], ros_env)
    assert done.returncode == 0, done.stderr
    _assert_equals_engine(out)


def test_a_run_that_ends_before_the_step_says_so(ros_env, tmp_path):
    done = run_experiment(['linear', '--duration', '0.3', '--single-process', '--out',
                           str(tmp_path / 'short')], ros_env)
    assert done.returncode == 0, done.stderr
    assert ('experiment: note: the run ends at 0.3 s, before the step at 0.5 s: no step '
            'metrics (nan)') in done.stderr


#: --set changes of the swap test: before the start, two at one tick (a block and the plant),
#: one at the next tick, one later, one at the last tick; the engine applies each before its
#: tick is computed
SWAPS = (Change(0, 'p_controller', 'kp', 12.0),
         Change(800, 'lead_compensator', 'enabled', True),
         Change(800, 'plant', 'load_torque', 0.02),
         Change(801, 'p_controller', 'kp', 18.0),       # the next tick
         Change(1100, 'p_controller', 'kp', 20.0),
         Change(1500, 'p_controller', 'kp', 25.0))      # the run's last tick


@pytest.mark.parametrize('mode', [[], ['--single-process']], ids=['processes', 'single'])
def test_runtime_swap_equals_engine(mode, ros_env, tmp_path):
    """Parameters set while the loop runs (``--set``) apply exactly from their tick, also
    with separate processes (the plant holds that tick until every change is queued): the
    engine with the same changes at the same ticks reproduces every tick."""
    out = tmp_path / 'swap'
    sets = [arg for c in SWAPS for arg in ('--set', f'{c.tick}:{c.node}.{c.name}={c.value}')]
    done = run_experiment(['backlash', '--out', str(out), '--duration', '1.5', *mode, *sets],
                          ros_env)
    assert done.returncode == 0, done.stderr
    for c in SWAPS:
        shown = str(c.value).lower() if isinstance(c.value, bool) else c.value
        assert f'backlash: set {c.node}.{c.name}={shown} at tick {c.tick}\n' in done.stdout
    recorded = read_trace(out)
    differs = np.nonzero(recorded['u_lead'] != recorded['u_controller'])[0]
    assert differs.size and differs[0] == 800, 'the lead compensator was not enabled at 800'
    _assert_equals_engine(out, SWAPS)
    # and the recording is not the same as a run without the changes
    plain = simulate(recorded.config, ticks=len(recorded) - 1)
    assert np.abs(plain['theta_s'] - recorded['theta_s']).max() > 1e-3
    with BagReader(out) as reader:
        changes = json.loads(reader.custom_data['servo_sim.parameter_changes'])
    assert {(c['node'].rsplit('/', 1)[-1], c['name']) for c in changes} >= {
        (c.node, c.name) for c in SWAPS}


@pytest.mark.parametrize('node, args, expected', [
    ('lead_compensator', ['-p', 't2:=0.0'],
     "'lead_compensator.t2': 0.0 is not allowed; expected a finite number in (0, inf) [s]"),
    ('plant', ['-p', 'friction.model:=magic'], "'plant.friction.model': 'magic' is not"),
    ('plant', ['-p', 'rotor_inertia:=-1.0'], "'plant.rotor_inertia': -1.0 is not allowed"),
    ('p_controller', ['-p', 'kp:=.nan'], "'p_controller.kp': nan is not allowed"),
    # a type rclpy refuses before our check: the same shape, with the value and its type
    ('p_controller', ['-p', 'kp:=10'], "'p_controller.kp': 10 (integer) is not allowed; "
     "expected a finite number [V/V] (write 10.0: ROS reads 10 as an integer)"),
    # ... and where the double is out of range too, it is not suggested
    ('plant', ['-p', 'rate_hz:=0'], "'plant.rate_hz': 0 (integer) is not allowed; expected a "
     "finite number in [1, 100000] [Hz] (and a double: ROS reads 0 as an integer)"),
    ('lead_compensator', ['-p', 'enabled:=maybe'],
     "'lead_compensator.enabled': maybe (string) is not allowed; expected true or false"),
    # rcl's spellings: 1e999 is a string (out of the double range), 0x10 the integer 16
    ('plant', ['-p', 'friction.bristle_stiffness:=1e999'],
     "'plant.friction.bristle_stiffness': 1e999 (string) is not allowed; expected a finite "
     "number in (0, inf) [N*m/rad]"),
    ('plant', ['-p', 'gear_ratio:=0x10'], "'plant.gear_ratio': 16 (integer) is not allowed; "
     "expected a finite number in [1, inf) [dimensionless] (write 16.0: ROS reads 16 as an "
     "integer)"),
    # a combination the plant refuses: sim time in real time, where nobody publishes /clock
    ('plant', ['-p', 'use_sim_time:=true', '-p', 'mode:=realtime'],
     "'plant.use_sim_time': true is not allowed with mode 'realtime'"),
    ('encoder', ['-p', 'counts_per_revolution:=-5'],
     "'encoder.counts_per_revolution': -5 is not allowed; expected an integer in [0, "),
])
def test_bad_startup_parameter_exits_with_one_line(node, args, expected, ros_env):
    done = subprocess.run([exe(node), '--ros-args', *args], env=ros_env, capture_output=True,
                          text=True, timeout=30)
    assert done.returncode == 2
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith('error: parameter ') and expected in lines[0], lines[0]
    assert 'Traceback' not in done.stderr


@pytest.mark.parametrize('node', ['plant', 'encoder', 'step_reference', 'p_controller',
                                  'lead_compensator', 'friction_compensator', 'recorder'])
def test_help_lists_the_parameters_and_starts_nothing(node, ros_env, tmp_path):
    """``NODE --help`` (before any --ros-args) prints usage and every parameter of the
    schema, exits 0, and starts no node: a recorder makes no bag."""
    from servo_sim.params import params_of
    done = subprocess.run([exe(node), '--help'], env=ros_env, capture_output=True, text=True,
                          timeout=30, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f'usage: {node} [-h] [--ros-args')
    for spec in params_of(node).values():
        assert f'  {spec.name} ({spec.ros_type}, default {spec.shown_default}' in \
            done.stdout, spec.name
    assert list(tmp_path.iterdir()) == [] and done.stderr == ''


@pytest.mark.parametrize('node', ['plant', 'encoder', 'recorder'])
def test_bad_ros_arguments_exit_with_one_line(node, ros_env):
    """rcl refuses ``--ros-args -p`` (no rule) at init: exit 2, our one line, no traceback
    (rcl logs its own line first)."""
    done = subprocess.run([exe(node), '--ros-args', '-p'], env=ros_env, capture_output=True,
                          text=True, timeout=30)
    assert done.returncode == 2, done.stderr
    ours = [ln for ln in done.stderr.splitlines() if ln.startswith('error: ')]
    assert len(ours) == 1 and 'bad ROS arguments' in ours[0] and "'-p'" not in ours[0]
    assert 'trailing -p flag' in ours[0] and 'Traceback' not in done.stderr


def test_bad_parameter_file_names_the_parameter(ros_env, tmp_path):
    params = tmp_path / 'bad.yaml'
    params.write_text('plant:\n  ros__parameters:\n    load_inertia: -2.0\n')
    done = run_experiment([str(params), '--out', str(tmp_path / 'bag')], ros_env, timeout=30)
    assert done.returncode == 1
    assert 'load_inertia' in done.stderr and '-2' in done.stderr
    assert 'Traceback' not in done.stderr


def test_bad_runtime_parameter_is_refused_and_node_keeps_running(ros_env):
    from rcl_interfaces.srv import GetParameters

    from servo_sim.cli.experiment import set_remote_parameter

    with node_under_test([exe('lead_compensator')], ros_env) as under:
        node, spin = under.client, under.spinner.spin
        reason = set_remote_parameter(node, '/lead_compensator', 't2', -1.0, spin=spin,
                                      timeout=30)
        assert 't2' in reason and '-1' in reason
        reason = set_remote_parameter(node, '/lead_compensator', 'mode', 'realtime',
                                      spin=spin)
        assert 'read-only' in reason.lower() or 'read only' in reason.lower()
        from servo_sim.nodes.runtime import call_service
        client = node.create_client(GetParameters, '/lead_compensator/get_parameters')
        got = call_service(client, GetParameters.Request(names=['t2']), spin=spin, timeout=30)
        assert got.values[0].double_value == defaults('lead_compensator')['t2']
        assert under.proc.poll() is None
        assert set_remote_parameter(node, '/lead_compensator', 't2', 0.02, spin=spin) == ''
    assert under.proc.returncode == 0, under.stderr


def test_refused_changes_are_warnings_and_closed_ranges_are_described(ros_env):
    """A refused ``ros2 param set`` (by the schema, by rclpy's type check, by the range
    rclpy itself enforces, read-only) is a WARN with the schema's one line, never an
    ERROR; the node keeps running.  ``ros2 param describe`` shows closed ranges as
    floating_point_range / integer_range (what rqt_reconfigure draws sliders from)."""
    from rcl_interfaces.srv import DescribeParameters

    from servo_sim.cli.experiment import set_remote_parameter

    refused = {
        ('substeps', 0): "refused: parameter 'plant.substeps': 0 is not allowed; "
                         "expected an integer in [1, 10000] [per tick]",
        ('gear_ratio', 50): "refused: parameter 'plant.gear_ratio': 50 (integer) is not "
                            "allowed; expected a finite number in [1, inf) "
                            "[dimensionless] (write 50.0: ROS reads 50 as an integer)",
        ('gear_ratio', 0.5): "refused: parameter 'plant.gear_ratio': 0.5 is not allowed",
        ('rate_hz', 500.0): "refused: parameter plant.'rate_hz' is read-only",
    }
    with node_under_test([exe('plant')], ros_env) as under:
        node, spin = under.client, under.spinner.spin
        for (name, value), _ in refused.items():
            reason = set_remote_parameter(node, '/plant', name, value, spin=spin, timeout=30)
            assert reason, (name, value)
        from servo_sim.nodes.runtime import call_service
        client = node.create_client(DescribeParameters, '/plant/describe_parameters')
        rate, substeps, gear, model = call_service(client, DescribeParameters.Request(
            names=['rate_hz', 'substeps', 'gear_ratio', 'friction.model']), spin=spin,
            timeout=30).descriptors
        assert [(r.from_value, r.to_value) for r in rate.floating_point_range] == \
            [(1.0, 100000.0)]
        assert [(r.from_value, r.to_value) for r in substeps.integer_range] == [(1, 10000)]
        assert not gear.floating_point_range and gear.additional_constraints == \
            'a finite number in [1, inf) [dimensionless]'
        assert "one of 'none', 'lugre', 'coulomb_viscous'" in model.additional_constraints
        assert set_remote_parameter(node, '/plant', 'substeps', 4, spin=spin) == ''
        assert under.proc.poll() is None
    assert under.proc.returncode == 0, under.stderr
    warnings = [ln for ln in under.stderr.splitlines() if '[WARN]' in ln]
    for expected in refused.values():
        assert sum(expected in ln for ln in warnings) == 1, (expected, under.stderr)
    assert '[ERROR]' not in under.stderr, under.stderr


def test_plant_parameters_take_effect_before_and_during_the_run(ros_env):
    """``autostart`` set true on a waiting plant starts it (no tick yet: a change counts at
    once); a ``duration`` shorter than the time run so far ends the run at the next tick
    (the test sees that within two ticks of its set: the answer may trail the plant).
    The test node is the loop: it answers every tick with a command."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from servo_sim.cli.experiment import set_remote_parameter
    from servo_sim.core.cdr import encode_joint_state
    from servo_sim.nodes.recorder import stamp_of
    from servo_sim.nodes.runtime import LATEST_QOS, LOOP_QOS

    ticks: list[int] = []
    states: list[str] = []
    with node_under_test([exe('plant'), '--ros-args', '-p', 'autostart:=false'], ros_env,
                         client='test_loop') as under:
        node, spinner, proc = under.client, under.spinner, under.proc
        pub = node.create_publisher(JointState, 'drive_command', LOOP_QOS)

        def answer(data: bytes) -> None:
            ticks.append(stamp_of(data))
            pub.publish(encode_joint_state(stamp_ns=ticks[-1], names=('joint1',),
                                           position=(), effort=(1.0,)))
        node.create_subscription(JointState, 'joint_states', answer, LOOP_QOS, raw=True)
        node.create_subscription(DiagnosticArray, 'diagnostics',
                                 lambda msg: states.extend(s.message for s in msg.status),
                                 LATEST_QOS)

        def spin_until(condition: Any, what: str) -> None:
            deadline = time.monotonic() + 30
            while not condition():
                assert time.monotonic() < deadline, f'timed out waiting for {what}'
                assert proc.poll() is None, 'the plant died'
                spinner.spin()
        spin_until(lambda: pub.get_subscription_count() > 0
                   and node.count_publishers('joint_states') > 0, 'the plant')
        assert set_remote_parameter(node, '/plant', 'autostart', True, spin=spinner.spin,
                                    timeout=30) == ''
        spin_until(lambda: len(ticks) > 20, 'the plant to start on its own')
        assert set_remote_parameter(node, '/plant', 'duration', 0.01,
                                    spin=spinner.spin) == ''
        at_set = ticks[-1] // 1_000_000
        spin_until(lambda: 'finished' in states, 'the plant to finish')
        # the change counts at the plant's next tick; its answer may be one tick behind
        assert at_set <= ticks[-1] // 1_000_000 <= at_set + 2
        assert ticks == [k * 1_000_000 for k in range(len(ticks))]
    stderr = under.stderr
    assert proc.returncode == 0, stderr
    assert f'finished {len(ticks) - 1} ticks' in stderr


def _wait_running(runner: subprocess.Popen, bag: Path, timeout: float = 60.0) -> list[int]:
    """Children of the runner once the recording has grown (the loop is running)."""
    deadline = time.monotonic() + timeout
    mcap = bag / f'{bag.name}_0.mcap'
    while time.monotonic() < deadline:
        if runner.poll() is not None:
            pytest.fail(f'runner exited early: {runner.stderr.read()}')
        if mcap.exists() and mcap.stat().st_size > 200_000:
            return children_of(runner.pid)
        time.sleep(0.05)  # polling an observable condition, not synchronising by sleep
    pytest.fail('the loop never started')


def _node_pid(children: list[int], name: str) -> int:
    for pid in children:
        cmdline = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
        if any(part.endswith(name.encode()) for part in cmdline[:2]):
            return pid
    pytest.fail(f'no {name} process among {children}')


#: loop topics the recorder writes once per tick (the others: diagnostics, parameter events)
TICK_TOPICS = tick_topics()
#: the loop topics each node publishes (as the recorder names them)
OUTPUTS = {'plant': ('/clock', '/joint_states', '/motor_state'),
           'step_reference': ('/reference',), 'encoder': ('/measured_joint_states',),
           'p_controller': ('/controller_command',), 'lead_compensator': ('/lead_command',),
           'friction_compensator': ('/drive_command',)}


@pytest.mark.parametrize('node', run_nodes())
def test_killed_node_fails_the_run_and_leaves_nothing(
        node, ros_env, start_runner, tmp_path, faults):
    """SIGKILL of any one node mid-run: the runner ends (under 1 s after the kill on an idle
    machine here; not asserted), exit 1, one line naming the node and the tick; no process
    is left; the bag holds every tick up to the fault once (read by the mcap library, its
    metadata by rosbags); when the recorder itself dies, ``reindex`` repairs the bag, losing
    at most one chunk (100 messages)."""
    import os
    if node == 'plant':   # this run also checks the discovery default of the executables
        ros_env.pop('ROS_AUTOMATIC_DISCOVERY_RANGE')
    bag = tmp_path / 'killed'
    runner = start_runner(['linear', '--out', str(bag), '--duration', '600'])
    children = _wait_running(runner, bag)
    assert len(children) == 7
    if node == 'plant':
        for pid in children:
            environ = Path(f'/proc/{pid}/environ').read_bytes().split(b'\0')
            assert b'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST' in environ
    victim = _node_pid(children, node)
    killed_at = time.monotonic()
    os.kill(victim, signal.SIGKILL)
    _, stderr = runner.communicate(timeout=30)
    elapsed = time.monotonic() - killed_at
    assert runner.returncode == 1
    assert len(stderr.strip().splitlines()) == 1, stderr
    found = re.search(rf'node {node} \(pid {victim}\) exited with code -9 at tick (\d+); '
                      rf'log: ', stderr)
    assert found, stderr
    fault_tick = int(found.group(1))
    assert elapsed < 10.0   # a hang guard; the time itself is measured, not asserted
    assert not [pid for pid in children if alive(pid)]
    ts_ns = 1_000_000
    if node == 'recorder':
        assert f'the bag is unfinished: reindex {bag} rebuilds its metadata' in stderr
        assert not (bag / 'metadata.yaml').exists()
        assert (bag / RESERVE_FILE).exists()   # the writer's space for ending the bag
        done = subprocess.run([exe('reindex'), str(bag)], capture_output=True, text=True,
                              timeout=60)
        assert done.returncode == 0, done.stderr
        assert not (bag / RESERVE_FILE).exists()
    else:
        assert sorted(p.name for p in bag.iterdir()) == [
            'killed_0.mcap', 'metadata.yaml', 'params.yaml']
    stamps = loop_stamps(bag)
    for topic in TICK_TOPICS:
        assert_every_tick_once(stamps[topic], ts_ns, topic)
    recorded = len(stamps['/joint_states'])
    if node == 'recorder':
        assert recorded >= fault_tick + 1 - 100, (recorded, fault_tick)
    else:   # closed properly: every tick the runner saw, and the plant's last one at most
        assert recorded >= fault_tick + 1, (recorded, fault_tick)
        # the killed node's own last message may have reached the next node and not yet the
        # recorder (seen: p_controller's controller_command 890 of ticks 0..891): one less
        short = {topic: len(stamps[topic]) for topic in TICK_TOPICS
                 if len(stamps[topic]) < recorded - 1 - (topic in OUTPUTS.get(node, ()))}
        assert not short, (recorded, short)
    # lost: none where the bag was closed properly (asserted above); what a killed recorder
    # loses is measured by test_sigkill_loses_at_most_the_open_chunk (here the loop runs on
    # without it until the runner stops it, so ticks after the kill were never recordable)
    faults.add('faults in the loop', 'SIGKILL of one node mid-run (each of the 7)', handled=1,
               checked=sum(len(stamps[t]) for t in TICK_TOPICS),
               **({} if node == 'recorder' else {'lost': 0}))


def test_a_full_disk_stops_the_recorder_with_one_line(small_disk, start_runner, faults):
    """The bag on a 1 MiB file system: when it is full the recorder ends the bag at its last
    flushed chunk and exits 2 with one line; the runner stops the run and names it; the bag
    is readable as it is (no reindex), every tick once from 0."""
    bag = small_disk / 'full'
    runner = start_runner(['linear', '--out', str(bag), '--duration', '600'])
    _, stderr = runner.communicate(timeout=120)
    assert runner.returncode == 1
    assert len(stderr.strip().splitlines()) == 1, stderr
    assert re.search(r'node recorder \(pid \d+\) exited with code 2 at tick \d+; log: error: '
                     r'\S+full_0.mcap: cannot write: No space left on device; the bag is closed '
                     r'with the \d+ messages written before', stderr), stderr
    assert 'reindex' not in stderr
    stamps = loop_stamps(bag)
    for topic in TICK_TOPICS:
        assert_every_tick_once(stamps[topic], 1_000_000, topic)
    assert len(stamps['/joint_states']) > 500
    faults.add('disk', 'no space left while recording (1 MiB tmpfs)', handled=1,
               checked=sum(len(stamps[t]) for t in TICK_TOPICS), lost=0)


def test_a_directory_that_becomes_unwritable_keeps_the_recording(
        start_runner, tmp_path, faults):
    """The bag directory made immutable (chattr +i: not even root may add a file) while
    the loop runs: the .mcap, open already, is finished and complete; metadata.yaml cannot
    be written, which the recorder says in one line (exit 2) with the way out; once the
    directory is writable again ``reindex`` writes it and rosbags reads every tick."""
    import shutil
    if shutil.which('chattr') is None:
        pytest.skip('no chattr here')
    bag = tmp_path / 'locked'
    runner = start_runner(['linear', '--out', str(bag), '--duration', '4'])
    _wait_running(runner, bag)
    locked = subprocess.run(['chattr', '+i', str(bag)], capture_output=True, text=True)
    if locked.returncode != 0:
        runner.kill()
        pytest.skip(f'chattr +i is not allowed here: {locked.stderr.strip()}')
    try:
        _, stderr = runner.communicate(timeout=120)
    finally:
        subprocess.run(['chattr', '-i', str(bag)], check=True)
    assert runner.returncode == 1
    assert len(stderr.strip().splitlines()) == 1, stderr
    assert re.search(r'node recorder \(pid \d+\) exited with code 2 at tick 4000; log: error: '
                     r'\S+metadata.yaml: cannot write metadata: Operation not permitted; the '
                     r'.mcap is complete: reindex \S+locked writes metadata.yaml', stderr), stderr
    from mcap.reader import make_reader
    with open(bag / 'locked_0.mcap', 'rb') as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics.message_count > 8 * 4001
    done = subprocess.run([exe('reindex'), str(bag)], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    stamps = loop_stamps(bag)
    for topic in TICK_TOPICS:
        assert len(stamps[topic]) == 4001
        assert_every_tick_once(stamps[topic], 1_000_000, topic)
    faults.add('disk', 'bag directory made unwritable while recording', handled=1,
               checked=4001 * len(TICK_TOPICS), lost=0)


@contextmanager
def _graph_by_hand(env: dict[str, str], bag: Path, duration: float, *, hold_at_tick: int = 0
                   ) -> Iterator[tuple[dict[str, subprocess.Popen], Callable[[str], None]]]:
    """The linear preset's seven nodes started one by one as a user does (no runner; the
    plant starts by itself), recording into ``bag``; yields the processes and
    ``start(name)``, which starts a node (again).  Waits until the loop runs (the bag has
    grown); every process is stopped at the end.  ``hold_at_tick``: the plant holds that
    tick until its ``hold_at_tick`` is set again."""
    from servo_sim.cli.experiment import run_config, write_run_file
    from servo_sim.presets import load
    _, config = load('linear')
    bag.mkdir()
    run = run_config(config, name='linear', out=bag, duration=duration)
    run['plant']['autostart'] = True
    run['plant']['hold_at_tick'] = hold_at_tick
    params = write_run_file(run, name='linear')
    procs: dict[str, subprocess.Popen] = {}

    def start(name: str) -> None:
        procs[name] = subprocess.Popen([exe(name), '--ros-args', '--params-file', str(params)],
                                       env=env, stdout=subprocess.DEVNULL,
                                       stderr=subprocess.PIPE, text=True)
    try:
        for name in run_nodes():
            start(name)
        mcap = bag / f'{bag.name}_0.mcap'
        deadline = time.monotonic() + 60
        while not (mcap.exists() and mcap.stat().st_size > 100_000):
            assert time.monotonic() < deadline, 'the loop never started'
            time.sleep(0.05)  # polling an observable condition, not synchronising by sleep
        yield procs, start
    finally:
        stop_processes(procs.values())


def test_a_restarted_controller_resumes_the_loop(ros_env, tmp_path, faults):
    """A graph started by hand (lockstep): p_controller SIGKILLed mid-run and started again.
    The plant waits at the tick in flight; the new controller gets the last 1000 ticks of
    its inputs from the transient-local history and answers the one the plant waits for;
    the loop resumes with every tick once on every topic and theta_s equal to an
    uninterrupted engine run (the P controller has no state).  The replayed commands for
    ticks already done are dropped downstream and by the recorder, which counts them."""
    import os
    bag = tmp_path / 'restarted'
    with _graph_by_hand(ros_env, bag, 3.0) as (procs, start):
        os.kill(procs['p_controller'].pid, signal.SIGKILL)
        procs['p_controller'].communicate(timeout=10)
        start('p_controller')
        _, log = procs['recorder'].communicate(timeout=120)   # it closes after tick 3000
        assert procs['recorder'].returncode == 0, log
    stamps = loop_stamps(bag)
    for topic in TICK_TOPICS:
        assert len(stamps[topic]) == 3001, topic
        assert_every_tick_once(stamps[topic], 1_000_000, topic)
    with BagReader(bag) as reader:
        repeated = json.loads(reader.custom_data['servo_sim.repeated_ticks'])
    replayed = repeated.pop('/controller_command')
    assert 0 < replayed <= 1000
    # killed before tick 1000, the history starts at tick 0: the lead compensator (one
    # input) takes it as a new run and replays it too, to the same values; the command the
    # controller published as it was killed may have reached the lead and not the recorder
    # or the other way round (one tick more or less)
    assert repeated == {} or set(repeated) == {'/lead_command'} and \
        abs(repeated['/lead_command'] - replayed) <= 1, (replayed, repeated)
    assert 'a restarted publisher replays its history' in log
    _assert_equals_engine(bag)
    faults.add('faults in the loop', 'p_controller killed and restarted mid-run', handled=1,
               checked=3001 * len(TICK_TOPICS), lost=0)


#: what test_bad_messages_in_a_running_graph publishes on every loop topic: (kind, the
#: message or None for a message of another type, why its node drops it)
_FAR = 10 ** 15   # ns: 11.6 days after the start


def _bad_messages() -> list[tuple[str, Any]]:
    from sensor_msgs.msg import JointState

    def state(stamp_ns: int = 1_000_000, **fields: Any) -> Any:
        msg = JointState(name=fields.pop('name', ['joint1']), **fields)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10 ** 9)
        return msg
    return [('nan', state(position=[math.nan], velocity=[0.0], effort=[math.nan])),
            ('inf', state(position=[math.inf], velocity=[-math.inf], effort=[math.inf])),
            ('empty arrays', state(position=[], velocity=[], effort=[])),
            ('mismatched arrays', state(position=[0.1, 0.2], velocity=[1.0], effort=[])),
            ('wrong joint name', state(name=['joint7'], position=[0.1], velocity=[0.0],
                                       effort=[1.0])),
            ('stamp from the past', state(position=[0.1], velocity=[0.0], effort=[1.0])),
            ('stamp from the far future', state(_FAR, position=[0.1], velocity=[0.0],
                                                effort=[1.0]))]


def test_bad_messages_in_a_running_graph_are_dropped_and_counted(ros_env, tmp_path, faults):
    """Into a running graph (started by hand), a test node publishes on every loop input
    topic one message of each bad kind (nan, inf, empty and mismatched arrays, another
    joint's name, a stamp from the past and one from the far future) and a message of
    another type.  The loop goes on undisturbed: every tick once on every topic and
    theta_s equal to the engine's run; each node counts what it dropped in its diagnostics
    (recorded in the bag).  The plant holds tick 3000 until the test has seen every count in
    the live diagnostics, so the run cannot end before they are recorded."""
    import rclpy
    from rclpy.serialization import deserialize_message
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from servo_sim.cli.experiment import set_remote_parameter
    from servo_sim.nodes.runtime import LATEST_QOS, LOOP_QOS, make_executor, release, Spinner
    inputs = {'joint_states': ('encoder', 'step_reference'),
              'measured_joint_states': ('p_controller', 'friction_compensator'),
              'reference': ('p_controller',), 'controller_command': ('lead_compensator',),
              'lead_command': ('friction_compensator',), 'drive_command': ('plant',)}
    bag = tmp_path / 'bad'
    sent = 0
    live: dict[str, dict[str, int]] = {}

    def on_diagnostics(msg: Any) -> None:
        for status in msg.status:
            counts = {v.key.removeprefix('dropped '): int(v.value) for v in status.values
                      if v.key.startswith('dropped ')}
            if counts:
                live[status.name.split(':')[0]] = counts
    with _graph_by_hand(ros_env, bag, 4.0, hold_at_tick=3000) as (procs, _):
        rclpy.init()
        other = rclpy.Context()   # a participant of its own: DDS allows one type per topic
        rclpy.init(context=other)
        node = rclpy.create_node('test_bad_publisher')
        typed = rclpy.create_node('test_other_type', context=other)
        executor = make_executor()
        executor.add_node(node)
        spinner = Spinner(executor, node, 0.05)
        try:
            pubs = {t: node.create_publisher(JointState, t, LOOP_QOS) for t in inputs}
            others = {t: typed.create_publisher(String, t, LOOP_QOS) for t in inputs}
            node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics,
                                     LATEST_QOS)
            deadline = time.monotonic() + 30
            while any(p.get_subscription_count() < len(inputs[t]) for t, p in pubs.items()):
                assert time.monotonic() < deadline, 'the graph never matched'
                spinner.spin()
            for topic, pub in pubs.items():
                for _, msg in _bad_messages():
                    pub.publish(msg)
                    sent += 1
                others[topic].publish(String(data='not a joint state'))
            # 7 bad messages per input topic of each node (the other type never reaches it)
            expected = {n: 7 * sum(n in ns for ns in inputs.values())
                        for ns in inputs.values() for n in ns}
            deadline = time.monotonic() + 60
            while any(sum(live.get(n, {}).values()) < total for n, total in expected.items()):
                assert time.monotonic() < deadline, f'counts never complete: {live}'
                spinner.spin()
            reason = set_remote_parameter(node, '/plant', 'hold_at_tick', 0, spin=spinner.spin,
                                          timeout=30)
            assert reason == '', reason
            _, log = procs['recorder'].communicate(timeout=120)
        finally:
            release(executor, [node])
            typed.destroy_node()
            rclpy.try_shutdown(context=other)
            rclpy.try_shutdown()
        assert procs['recorder'].returncode == 0, log
    stamps = loop_stamps(bag)
    for topic in TICK_TOPICS:
        assert len(stamps[topic]) == 4001, topic
        assert_every_tick_once(stamps[topic], 1_000_000, topic)
    _assert_equals_engine(bag)
    dropped: dict[str, dict[str, int]] = {}
    with BagReader(bag) as reader:
        for message in reader.messages():
            if message.topic != '/diagnostics':
                continue
            for status in deserialize_message(message.data, DiagnosticArray).status:
                counts = {v.key.removeprefix('dropped '): int(v.value) for v in status.values
                          if v.key.startswith('dropped ')}
                if counts:
                    dropped[status.name.split(':')[0]] = counts
    # each node dropped every bad message of each of its inputs: nan, inf, mismatched
    # arrays, the other joint and the far-future stamp for what they are, the empty arrays
    # and the past stamp as old ticks (stamped tick 1); the other type never reached it.
    # The plant reads a command's effort before its stamp (so the empty arrays count as
    # content) and takes only the command of the tick it waits for.
    for topic, nodes in inputs.items():
        for name in nodes:
            got = dropped.get(name, {})
            if name == 'plant':
                assert got == {topic: 6, f'{topic} (old tick)': 1}, (name, got)
                continue
            assert got.get(topic, 0) == 5, (name, topic, got)
            assert got.get(f'{topic} (old tick)', 0) == 2, (name, topic, got)
    assert sent == 6 * 7
    faults.add('bad input on topics', 'nan, inf, empty/mismatched arrays, wrong joint, past '
               'and far-future stamps, another type', tried=sent + len(inputs),
               handled=sent + len(inputs), checked=4001 * len(TICK_TOPICS), lost=0)


def _foreign_plant(env: dict[str, str]) -> subprocess.Popen:
    """A second plant in the same domain and namespace: it autostarts once it sees a graph."""
    return subprocess.Popen([exe('plant')], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)


def test_a_second_graph_in_the_domain_is_refused(ros_env, tmp_path):
    """Its ticks would flow into this graph's nodes and bag: the runner refuses to go on."""
    foreign = _foreign_plant(ros_env)
    try:
        done = run_experiment(['linear', '--out', str(tmp_path / 'bag'), '--duration', '60'],
                              ros_env, timeout=90)
    finally:
        foreign.send_signal(signal.SIGINT)
        foreign.wait(timeout=30)
    assert done.returncode == 1, done.stderr
    lines = [ln for ln in done.stderr.splitlines() if ln.startswith('experiment:')]
    assert len(lines) == 1, done.stderr
    assert 'joint_states has 2 publishers: another servo graph runs in ROS domain ' \
        f'{ros_env["ROS_DOMAIN_ID"]}' in lines[0]
    assert 'under namespace /;' in lines[0] and '--namespace' in lines[0]


def test_a_graph_that_appears_mid_run_fails_the_run(ros_env, start_runner, tmp_path):
    bag = tmp_path / 'intruded'
    runner = start_runner(['linear', '--out', str(bag), '--duration', '600'])
    children = _wait_running(runner, bag)
    foreign = _foreign_plant(ros_env)
    try:
        _, stderr = runner.communicate(timeout=60)
    finally:
        foreign.send_signal(signal.SIGINT)
        foreign.wait(timeout=30)
    assert runner.returncode == 1, stderr
    # the first of the foreign plant's topics discovery shows (it varies) is named
    assert re.search(r'^experiment: at tick \d+: (joint_states|motor_state|/clock) has 2 '
                     r'publishers: another servo graph', stderr, re.MULTILINE), stderr
    assert not [pid for pid in children if alive(pid)]


def _thread_cpus(pid: int) -> set[frozenset[int]]:
    """The CPU sets of every thread of ``pid`` (its DDS and executor threads included)."""
    import os
    return {frozenset(os.sched_getaffinity(int(task.name)))
            for task in Path(f'/proc/{pid}/task').iterdir()}


def _idle_threads(pid: int) -> list[str]:
    """Names of the threads of ``pid`` that run at SCHED_IDLE."""
    import os
    return sorted((task / 'comm').read_text().strip()
                  for task in Path(f'/proc/{pid}/task').iterdir()
                  if os.sched_getscheduler(int(task.name)) == os.SCHED_IDLE)


@pytest.mark.parametrize('affinity', ['auto', 'pin', 'off'])
def test_lockstep_processes_are_pinned_by_affinity(affinity, start_runner, tmp_path):
    import os
    allowed = sorted(os.sched_getaffinity(0))
    if affinity != 'off' and len(allowed) < 2:
        pytest.skip('pinning needs two CPUs')
    bag = tmp_path / affinity
    runner = start_runner(['linear', '--out', str(bag), '--duration', '600',
                           '--affinity', affinity])
    try:
        children = _wait_running(runner, bag)
        names = ('plant', 'encoder', 'step_reference', 'p_controller', 'lead_compensator',
                 'friction_compensator', 'recorder')
        found = {name: _thread_cpus(_node_pid(children, name)) for name in names}
        idle = {name: _idle_threads(_node_pid(children, name)) for name in names}
    finally:
        runner.send_signal(signal.SIGINT)
        runner.communicate(timeout=30)
    every = frozenset(allowed)
    relay, side = (frozenset(allowed[-1:]), frozenset(allowed[:-1])) if affinity != 'off' \
        else (every, every)
    for name, cpus in found.items():
        assert cpus == {side if name in ('step_reference', 'recorder') else relay}, name
    # pinning changes CPU sets only: no thread runs at SCHED_IDLE (Fast DDS's event
    # threads starved there on a loaded machine and lockstep runs stalled)
    for name, threads in idle.items():
        assert threads == [], (name, threads)
    assert runner.returncode == 130
    assert not [pid for pid in children if alive(pid)]


def test_stalled_node_is_reported(start_runner, tmp_path):
    params = tmp_path / 'stall.yaml'
    params.write_text('plant:\n  ros__parameters:\n    stall_timeout: 3.0\n')
    bag = tmp_path / 'stall'
    runner = start_runner([str(params), '--out', str(bag), '--duration', '600'])
    children = _wait_running(runner, bag)
    lead = _node_pid(children, 'lead_compensator')
    import os
    os.kill(lead, signal.SIGSTOP)
    try:
        _, stderr = runner.communicate(timeout=30)
    finally:
        if alive(lead):
            os.kill(lead, signal.SIGCONT)
    assert runner.returncode == 1
    assert 'stalled' in stderr
    assert not [pid for pid in children if alive(pid)]


def test_realtime_mode_reports_deadlines_and_latency(ros_env, tmp_path):
    out = tmp_path / 'rt'
    started = time.monotonic()
    done = run_experiment(['linear', '--out', str(out), '--mode', 'realtime',
                           '--duration', '2', '--allow-late'], ros_env)
    wall_us = (time.monotonic() - started) * 1e6
    assert done.returncode == 0, done.stderr
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    with BagReader(out) as reader:
        diags = [deserialize_message(m.data, DiagnosticArray)
                 for m in reader.messages() if m.topic.endswith('/diagnostics')]
        counts = {name.rsplit('/', 1)[-1]: info.message_count
                  for name, info in reader.topics.items()}
    assert diags, 'no diagnostics recorded'
    values = {kv.key: kv.value for kv in diags[-1].status[0].values}
    assert values['mode'] == 'realtime'
    # the plant reports once its loop has ended: the last figures cover the whole run
    assert diags[-1].status[0].message.startswith('finished')
    assert int(float(values['tick'])) == 2000
    assert 0 <= int(float(values['deadline_misses'])) <= 2000   # counted per period
    period = [float(values[f'period_{q}_us']) for q in ('p50', 'p99', 'max')]
    # 1 kHz: the median period is a period or less (late periods are caught up back to back,
    # so a VM stall lowers the median: 153 us was seen once), and the quantiles are ordered
    assert 0.0 < period[0] < 2000.0 and period[0] <= period[1] <= period[2], period
    # an overloaded CPU lets the nodes fall behind (a p50 of 320 ms was seen once): no
    # speed bound, but the quantiles are ordered and no latency outlasts the whole run
    latency = [float(values[f'latency_{q}_us']) for q in ('p50', 'p99', 'max')]
    assert 0.0 < latency[0] <= latency[1] <= latency[2] < wall_us, (latency, wall_us)
    assert counts['joint_states'] == 2001  # the plant published every tick; none lost
    # the verdict: the same in the diagnostics, the bag's custom_data, metrics.json and
    # what the runner printed; its late periods are the deadline misses counted per period
    verdict = json.loads(values['realtime verdict'])
    with BagReader(out) as reader:
        assert json.loads(reader.custom_data['servo_sim.realtime']) == verdict
    assert json.loads((out / 'metrics.json').read_text())['realtime'] == verdict
    assert verdict['late_periods'] == int(float(values['deadline_misses']))
    assert verdict['periods'] == 2000
    assert values['realtime held'] == str(verdict['held']).lower()
    assert ('real time held:' if verdict['held'] else 'real time NOT held:') in done.stdout


def _recorded_verdict(bag):
    """The verdict of a real-time bag, read twice: our reader's custom_data (metadata.yaml)
    and the mcap library's metadata record; both must agree."""
    from mcap.reader import make_reader
    with BagReader(bag) as reader:
        ours = json.loads(reader.custom_data['servo_sim.realtime'])
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        records = [m for m in make_reader(f).iter_metadata() if m.name == 'servo_sim.realtime']
    assert len(records) == 1
    assert json.loads(records[0].metadata['verdict']) == ours
    return ours


def test_realtime_run_that_cannot_keep_up_says_so_and_exits_3(ros_env, tmp_path):
    """Starved on purpose: a 20 kHz tick (50 us) through five node processes and DDS, which
    no machine here answers within a tick.  The verdict says real time did not hold, the
    runner exits 3 and keeps the bag; --allow-late exits 0 with the same verdict."""
    params = tmp_path / 'fast.yaml'
    params.write_text('/**:\n  ros__parameters:\n    rate_hz: 20000.0\n')
    out = tmp_path / 'fast'
    done = run_experiment([str(params), '--out', str(out), '--mode', 'realtime',
                           '--duration', '0.2'], ros_env)
    assert done.returncode == 3, done.stderr
    assert 'real time NOT held' in done.stdout
    assert 'experiment: real time did not hold (exit 3)' in done.stderr
    verdict = _recorded_verdict(out)
    assert verdict['held'] is False and verdict['periods'] == 4000
    assert verdict['latency_p99'] > 1.0   # ticks
    assert json.loads((out / 'metrics.json').read_text())['realtime'] == verdict
    again = run_experiment([str(params), '--out', str(out), '--mode', 'realtime',
                            '--duration', '0.2', '--allow-late', '--overwrite'], ros_env)
    assert again.returncode == 0, again.stderr
    assert 'real time NOT held' in again.stdout and '--allow-late' in again.stderr
    assert _recorded_verdict(out)['held'] is False


def test_realtime_run_at_an_easy_rate_holds(ros_env, tmp_path):
    """50 Hz (a 20 ms tick) in one process: held, exit 0, the verdict in the bag."""
    params = tmp_path / 'slow.yaml'
    params.write_text('/**:\n  ros__parameters:\n    rate_hz: 50.0\n')
    out = tmp_path / 'slow'
    done = run_experiment([str(params), '--out', str(out), '--mode', 'realtime',
                           '--duration', '4', '--single-process'], ros_env)
    assert done.returncode == 0, done.stderr
    assert 'real time held' in done.stdout
    verdict = _recorded_verdict(out)
    assert verdict['held'] is True and verdict['periods'] == 200
    assert verdict['latency_p99'] < 1.0 and verdict['unanswered'] == 0


def test_realtime_plant_reports_its_end_at_once(ros_env):
    """The real-time loop ends in its own thread; the plant publishes its final diagnostics
    from that thread right after the last tick, not at the next 1 Hz report."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    from servo_sim.nodes.plant import PlantNode
    from servo_sim.nodes.runtime import LATEST_QOS, make_executor, release, Spinner

    rclpy.init(args=['--ros-args', '-p', 'mode:=realtime', '-p', 'duration:=0.2'])
    plant = PlantNode()
    listener = rclpy.create_node('test_diagnostics')
    finished_at = []
    listener.create_subscription(
        DiagnosticArray, 'diagnostics',
        lambda msg: finished_at.append(time.monotonic())
        if msg.status[0].message.startswith('finished') else None, LATEST_QOS)
    executor = make_executor()
    executor.add_node(plant)
    executor.add_node(listener)
    spinner = Spinner(executor, listener, 0.01)
    try:
        deadline = time.monotonic() + 30
        while plant.diag_pub.get_subscription_count() < 1:
            assert time.monotonic() < deadline, 'diagnostics never matched'
            spinner.spin()
        plant.start()
        while not plant.done:
            assert time.monotonic() < deadline, 'the real-time loop never ended'
            spinner.spin()
        done_at = time.monotonic()
        while not finished_at:
            assert time.monotonic() < deadline, 'no final diagnostics'
            spinner.spin()
        assert finished_at[0] - done_at < 0.3
        assert plant.k == 200
    finally:
        release(executor, [plant, listener])
        rclpy.try_shutdown()


def test_realtime_plant_applies_the_safe_state_without_commands(ros_env, faults):
    """Real time, command_timeout 0.1 s: while a command of 6 V arrives every 10 ms the
    drive applies it; when the commands stop, the plant applies 0 V (the safe state of a
    servo drive) within the timeout and two periods, reports it in its diagnostics (WARN,
    safe_state 1), and leaves it at the first command that comes again."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import JointState

    from servo_sim.nodes.plant import PlantNode, SAFE_STATE
    from servo_sim.nodes.runtime import LATEST_QOS, LOOP_QOS, make_executor, release, Spinner

    rclpy.init(args=['--ros-args', '-p', 'mode:=realtime', '-p', 'command_timeout:=0.1',
                     '-p', 'autostart:=false'])
    plant = PlantNode()
    driver = rclpy.create_node('test_driver')
    statuses: list[Any] = []
    driver.create_subscription(DiagnosticArray, 'diagnostics',
                               lambda msg: statuses.append(msg.status[0]), LATEST_QOS)
    command_pub = driver.create_publisher(JointState, 'drive_command', LOOP_QOS)
    sending = [True]
    sent_at: list[float] = []

    def send() -> None:
        if sending[0]:
            command_pub.publish(JointState(name=['joint1'], effort=[6.0]))
            sent_at.append(time.monotonic())
    driver.create_timer(0.01, send)
    executor = make_executor()
    executor.add_node(plant)
    executor.add_node(driver)
    spinner = Spinner(executor, driver, 0.01)

    def spin_until(condition: Any, what: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            spinner.spin()
    try:
        spin_until(lambda: plant.diag_pub.get_subscription_count() > 0
                   and plant.command_sub.get_publisher_count() > 0, 'discovery')
        spin_until(lambda: plant.latest_command == 6.0, 'the first command')
        plant.start()
        spin_until(lambda: plant.k > 300, '300 ticks')
        assert plant.plant.u_a == 6.0 and not plant.safe_state
        sending[0] = False
        spin_until(lambda: plant.safe_state, 'the safe state')
        entered = time.monotonic()
        assert 0.1 <= entered - sent_at[-1] < 0.1 + 0.5
        spin_until(lambda: plant.plant.u_a == 0.0, '0 V applied', timeout=1.0)
        spin_until(lambda: statuses and statuses[-1].message == SAFE_STATE, 'diagnostics')
        warn = statuses[-1]
        assert warn.level == DiagnosticStatus.WARN
        assert {v.key: v.value for v in warn.values}['safe_state'] == '1'
        sending[0] = True
        spin_until(lambda: not plant.safe_state, 'commands to be taken again')
        spin_until(lambda: plant.plant.u_a == 6.0, '6 V applied again', timeout=1.0)
        spin_until(lambda: statuses[-1].message.startswith('running'), 'running diagnostics')
        back = {v.key: v.value for v in statuses[-1].values}
        # the safe state is left; what WARN remains is the verdict's (this test's commands
        # answer no tick, so real time does not hold)
        assert back['realtime held'] == 'false'
        assert statuses[-1].level == DiagnosticStatus.WARN
        assert 'real time not held' in statuses[-1].message
        assert (back['safe_state'], back['safe_state_entries']) == ('0', '1')
        faults.add('faults in the loop', 'real time: commands stop (watchdog, safe state 0 V)',
                   handled=1)
    finally:
        release(executor, [plant, driver])
        rclpy.try_shutdown()


def test_a_released_graph_leaves_no_publisher_behind(ros_env):
    """``runtime.release`` (every in-process teardown: the runner, the benchmark, ``spin``)
    takes a graph's publishers out of the ROS domain while the process goes on.

    The EventsExecutor keeps them, with their transient-local history, until it is shut down.
    ``destroy_node`` alone left the plant of this module's real-time test in the pytest
    process, and a later test's run in the same domain received its 201 ticks.  A node that
    joins afterwards sees such a publisher: the probe starts after the teardown and looks once
    it has discovered a sentinel publisher of the plant's own participant (same context).
    """
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import Bool

    from servo_sim.nodes.plant import PlantNode
    from servo_sim.nodes.runtime import make_executor, release, Spinner

    ns = f'/linger_{uuid.uuid4().hex[:8]}'
    topic = f'{ns}/joint_states'
    rclpy.init(args=['--ros-args', '-r', f'__ns:={ns}'])
    probe_context = Context()
    rclpy.init(args=[], context=probe_context)
    sentinel = probe = None
    try:
        sentinel = rclpy.create_node('linger_sentinel')
        sentinel.create_publisher(Bool, 'sentinel', 1)
        plant = PlantNode()
        executor = make_executor()
        executor.add_node(plant)
        spinner = Spinner(executor, plant, 0.01)
        try:
            deadline = time.monotonic() + 30
            spinner.spin()  # the executor has run (unspun, it holds nothing)
            while sentinel.count_publishers(topic) < 1:
                assert time.monotonic() < deadline, 'the plant never appeared'
                spinner.spin()
        finally:
            release(executor, [plant])
        probe = rclpy.create_node('linger_probe', context=probe_context)
        deadline = time.monotonic() + 30
        while probe.count_publishers(f'{ns}/sentinel') < 1:
            assert time.monotonic() < deadline, 'the probe never saw the sentinel'
            time.sleep(0.01)
        assert probe.count_publishers(topic) == 0, f'{topic} still has a publisher'
    finally:
        for node in (probe, sentinel):
            if node is not None:
                node.destroy_node()
        rclpy.try_shutdown()
        rclpy.try_shutdown(context=probe_context)


@pytest.mark.parametrize('apart, presets, duration', [
    ('namespaces', ('friction', 'saturation', 'backlash'), '3.0'),
    ('domains', ('friction', 'saturation', 'backlash'), '3.0'),
])
def test_graphs_at_once_neither_lose_nor_mix(apart, presets, duration, ros_env, tmp_path,
                                             faults):
    """Graphs of different presets run at the same time, under namespaces of one ROS
    domain or in domains of their own: each bag holds only its own graph's topics, every
    tick once (mcap library, rosbags), and equals its engine run."""
    base = int(ros_env['ROS_DOMAIN_ID'])
    runs = {}
    ticks = round(float(duration) * 1000)
    for k, preset in enumerate(presets):
        out = tmp_path / preset
        env, args = dict(ros_env), []
        if apart == 'namespaces':
            args = ['--namespace', f'/joint{k + 1}']
        else:
            env['ROS_DOMAIN_ID'] = str((base + k) % 102)
        runs[preset] = (out, args, subprocess.Popen(
            [exe('experiment'), preset, '--out', str(out), '--duration', duration, *args],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    for preset, (out, args, proc) in runs.items():
        _, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, (preset, stderr)
        prefix = args[1] if args else ''
        stamps = loop_stamps(out)
        assert all(topic.startswith(prefix + '/') or topic == '/parameter_events'
                   for topic in stamps), (preset, sorted(stamps))
        for topic in TICK_TOPICS:
            if prefix and topic == '/clock':
                topic = f'{prefix}/clock'   # one /clock per namespaced graph
            else:
                topic = prefix + topic
            assert len(stamps[topic]) == ticks + 1, (preset, topic)
            assert_every_tick_once(stamps[topic], 1_000_000, topic)
        _assert_equals_engine(out)
        faults.add('load', f'{len(presets)} graphs at once, {apart}, {ticks} ticks each',
                   handled=1, checked=(ticks + 1) * len(TICK_TOPICS), lost=0)


def _feed(node: list[str], env: dict[str, str], topic: str, output: str,
          messages: list[bytes], count: int, *, after: int = 0) -> tuple[list, str]:
    """Start ``node``, publish ``messages`` on ``topic`` once it is matched and has published
    ``after`` messages on ``output``, collect ``count`` decoded messages from ``output``;
    return them and the node's stderr (after SIGINT, which must end it with 0: it survived
    the input)."""
    import rclpy
    from sensor_msgs.msg import JointState

    from servo_sim.core.cdr import decode_joint_state
    from servo_sim.nodes.runtime import LOOP_QOS, make_executor, release

    proc = subprocess.Popen(node, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    rclpy.init()
    probe = rclpy.create_node('test_bad_input')
    executor = make_executor()
    executor.add_node(probe)
    got: list = []
    pub = probe.create_publisher(JointState, topic, LOOP_QOS)
    probe.create_subscription(JointState, output,
                              lambda data: got.append(decode_joint_state(data)), LOOP_QOS,
                              raw=True)
    try:
        deadline = time.monotonic() + 30
        while (pub.get_subscription_count() < 1 or probe.count_publishers(output) < 1
               or len(got) < after):
            assert time.monotonic() < deadline, f'{node[0]} never appeared or published'
            executor.spin_once(timeout_sec=0.05)
        for data in messages:
            pub.publish(data)
        while len(got) < count:
            assert time.monotonic() < deadline, f'{len(got)} of {count} messages on {output}'
            executor.spin_once(timeout_sec=0.05)
        assert proc.poll() is None
    finally:
        release(executor, [probe])
        rclpy.try_shutdown()
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=10)
    assert proc.returncode == 0, stderr
    return got, stderr


def test_bad_message_is_dropped_and_the_node_keeps_running(ros_env):
    """Messages the encoder cannot use (nan, inf, no position, not CDR) are logged and
    dropped, its state untouched: the good messages around them are measured as if the bad
    ones never came."""
    from servo_sim.core.blocks import Encoder
    from servo_sim.core.cdr import encode_joint_state

    def state(stamp_ns: int, theta: float) -> bytes:
        return encode_joint_state(stamp_ns=stamp_ns, names=('joint1',), position=(theta,),
                                  velocity=(1.5,))
    messages = [state(1, float('nan')), state(2, 0.25), state(3, float('inf')),
                encode_joint_state(stamp_ns=4, names=('joint1',), position=()),
                b'\x00\x01\x00\x00garbage', state(5, 0.5)]
    got, stderr = _feed([exe('encoder'), '--ros-args', '-p', 'counts_per_revolution:=4096'],
                        ros_env, 'joint_states', 'measured_joint_states', messages, 2)
    encoder = Encoder({**defaults('encoder'), 'counts_per_revolution': 4096})
    expected = [encoder.measure(0.25, 1.5), encoder.measure(0.5, 1.5)]
    assert [m.stamp_ns for m in got] == [2, 5]
    np.testing.assert_allclose([m.position[0] for m in got], [e[0] for e in expected],
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose([m.velocity[0] for m in got], [e[1] for e in expected],
                               rtol=1e-12)
    # the first rejection is logged (later ones within a second are throttled)
    assert ('ignored a message on joint_states: a position, velocity or effort is not '
            'finite (nan or inf)') in stderr


def test_a_tick_again_is_dropped_and_tick_0_again_starts_afresh(ros_env):
    """Lockstep: the encoder (its velocity is a backward difference: it has state) computes
    each tick once; tick 1 again is dropped, so tick 3 differs from tick 2, not from the
    repeat; tick 0 after later ticks is a new run, measured from a fresh encoder."""
    from servo_sim.core.blocks import Encoder
    from servo_sim.core.cdr import encode_joint_state

    def state(k: int, theta: float) -> bytes:
        return encode_joint_state(stamp_ns=k * 1_000_000, names=('joint1',),
                                  position=(theta,), velocity=(0.0,))
    sent = [(0, 0.1), (1, 0.2), (2, 0.3), (1, 0.9), (3, 0.5), (0, 0.7), (1, 0.8)]
    got, stderr = _feed([exe('encoder'), '--ros-args', '-p', 'counts_per_revolution:=4096'],
                        ros_env, 'joint_states', 'measured_joint_states',
                        [state(k, theta) for k, theta in sent], 6)
    params = {**defaults('encoder'), 'counts_per_revolution': 4096}
    first, second = Encoder(params), Encoder(params)
    expected = [first.measure(t, 0.0) for t in (0.1, 0.2, 0.3, 0.5)] + \
        [second.measure(t, 0.0) for t in (0.7, 0.8)]
    assert [m.stamp_ns // 1_000_000 for m in got] == [0, 1, 2, 3, 0, 1]
    np.testing.assert_allclose([(m.position[0], m.velocity[0]) for m in got], expected,
                               rtol=1e-12, atol=0)
    assert 'tick 0 again: a new run, the block state starts afresh' in stderr


def test_a_non_finite_command_is_dropped_by_the_plant(ros_env):
    """Once tick 0 is out, a nan/inf drive command for it is refused; the good one advances
    the plant exactly as the model core does (its state is not poisoned)."""
    from servo_sim.core.cdr import encode_joint_state
    from servo_sim.core.plant import Plant

    def command(volts: float) -> bytes:
        return encode_joint_state(stamp_ns=0, names=('joint1',), position=(), effort=(volts,))
    got, stderr = _feed([exe('plant')], ros_env, 'drive_command', 'joint_states',
                        [command(float('nan')), command(float('-inf')), command(6.0)], 2, after=1)
    plant = Plant()
    plant.advance(6.0)
    assert [m.stamp_ns for m in got] == [0, 1_000_000]
    np.testing.assert_allclose(got[1].position + got[1].velocity,
                               (plant.theta_s, plant.omega_s), rtol=1e-12, atol=0)
    assert plant.theta_s > 0.0
    assert 'ignored a message on drive_command: effort[0] is nan, not a finite voltage' in stderr


# -- use_sim_time ------------------------------------------------------------------------

def test_a_sim_time_graph_runs_and_equals_the_engine(ros_env, tmp_path):
    """``/**: use_sim_time: true`` (how ROS users set it): every node on /clock, which only
    the plant publishes once it has started; the run completes and is the engine's."""
    params = tmp_path / 'sim_time.yaml'
    params.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n'
                      'experiment:\n  ros__parameters:\n    duration: 0.8\n'
                      'plant:\n  ros__parameters:\n    friction:\n      model: lugre\n'
                      'friction_compensator:\n  ros__parameters:\n    enabled: true\n')
    out = tmp_path / 'bag'
    done = run_experiment([str(params), '--out', str(out)], ros_env)
    assert done.returncode == 0, done.stderr
    _assert_equals_engine(out)
    config = read_trace(out).config
    assert {n: v['use_sim_time'] for n, v in config.items() if 'use_sim_time' in v} == \
        dict.fromkeys(['plant', 'encoder', 'step_reference', 'p_controller',
                       'lead_compensator', 'friction_compensator', 'recorder'], True)


@pytest.mark.parametrize('node', ['plant', 'encoder', 'step_reference', 'p_controller',
                                  'lead_compensator', 'friction_compensator', 'recorder'])
def test_every_node_runs_with_use_sim_time(node, ros_env, tmp_path):
    """``ros2 run servo_sim NODE --ros-args -p use_sim_time:=true``: the node comes up (its
    parameter service answers), and the plant, given a loop, starts and publishes /clock;
    SIGINT ends it with exit code 0."""
    from rcl_interfaces.srv import GetParameters
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from servo_sim.core.cdr import encode_joint_state
    from servo_sim.nodes.recorder import stamp_of
    from servo_sim.nodes.runtime import call_service, LOOP_QOS, raw_publish

    extra = ['-p', f'output:={tmp_path / "bag"}'] if node == 'recorder' else []
    clocks: list[int] = []
    with node_under_test([exe(node), '--ros-args', '-p', 'use_sim_time:=true', *extra],
                         ros_env, client='test_sim_time') as under:
        client_node, spinner, proc = under.client, under.spinner, under.proc
        client = client_node.create_client(GetParameters, f'/{node}/get_parameters')
        deadline = time.monotonic() + 30

        def alive() -> None:
            assert proc.poll() is None, f'{node} exited'
        got = call_service(client, GetParameters.Request(names=['use_sim_time']),
                           spin=spinner.spin, timeout=30, check=alive)
        assert got.values[0].bool_value is True
        if node == 'plant':  # the test is the loop: it answers every tick with 0 V
            publish = raw_publish(client_node.create_publisher(JointState, 'drive_command',
                                                               LOOP_QOS))
            client_node.create_subscription(
                Clock, '/clock', lambda data: clocks.append(stamp_of(data)), LOOP_QOS,
                raw=True)
            client_node.create_subscription(
                JointState, 'joint_states', lambda data: publish(encode_joint_state(
                    stamp_ns=stamp_of(data), names=('joint1',), position=(),
                    effort=(0.0,))), LOOP_QOS, raw=True)
            while len(clocks) < 50:
                assert time.monotonic() < deadline + 30 and proc.poll() is None
                spinner.spin()
            assert clocks[:50] == [k * 1_000_000 for k in range(50)]
    assert proc.returncode == 0, under.stderr
    assert 'Traceback' not in under.stderr


# -- one plant, one set of motor constants ----------------------------------------------

_MOTOR = ('    armature_resistance: 2.0\n    torque_constant: 0.08\n'
          '    back_emf_constant: 0.08\n    gear_ratio: 50.0\n')


def _motor_file(tmp_path: Path, name: str, compensator: str = '') -> Path:
    path = tmp_path / f'{name}.yaml'
    path.write_text('experiment:\n  ros__parameters:\n    duration: 1.0\n'
                    f'plant:\n  ros__parameters:\n{_MOTOR}    rotor_inertia: 2e-5\n'
                    '    friction:\n      model: lugre\n'
                    'friction_compensator:\n  ros__parameters:\n    enabled: true\n'
                    f'{compensator}')
    return path


def test_a_non_default_motor_runs_as_with_its_constants_written_twice(ros_env, tmp_path):
    """The plant's constants reach the compensator: one file sets them for the plant only,
    the other for both, and the two runs are the same run; the compensator with the default
    motor's constants (the old behaviour) would be another."""
    once, twice = _motor_file(tmp_path, 'once'), _motor_file(
        tmp_path, 'twice', _MOTOR + '    inertia: 0.00042\n')
    runs = {}
    for path in (once, twice):
        out = tmp_path / f'bag_{path.stem}'
        done = run_experiment([str(path), '--out', str(out), '--single-process'], ros_env)
        assert done.returncode == 0, done.stderr
        assert 'mismatch' not in done.stderr, done.stderr
        runs[path.stem] = read_trace(out)
        _assert_equals_engine(out)
        with BagReader(out) as reader:
            assert reader.custom_data['servo_sim.model_mismatch'] == ''
    np.testing.assert_array_equal(runs['once']['theta_s'], runs['twice']['theta_s'])
    stale = {node: dict(values) for node, values in runs['once'].config.items()}
    stale['friction_compensator'].update(defaults('friction_compensator'), enabled=True)
    other = simulate(stale, ticks=len(runs['once']) - 1)
    assert np.abs(other['theta_s'] - runs['once']['theta_s']).max() > 1e-4


def test_a_deliberate_mismatch_is_run_and_reported(ros_env, tmp_path):
    path = _motor_file(tmp_path, 'mismatch', '    gear_ratio: 60.0\n')
    out = tmp_path / 'bag'
    done = run_experiment([str(path), '--out', str(out), '--single-process'], ros_env)
    assert done.returncode == 0, done.stderr
    note = ('experiment: note: deliberate model mismatch (set for the compensator itself): '
            'friction_compensator.gear_ratio = 60 (plant: 50)')
    assert note in done.stderr.splitlines(), done.stderr
    with BagReader(out) as reader:
        assert reader.custom_data['servo_sim.model_mismatch'] == \
            'friction_compensator.gear_ratio = 60 (plant: 50)'
    config = read_trace(out).config
    assert (config['plant']['gear_ratio'], config['friction_compensator']['gear_ratio']) == \
        (50.0, 60.0)
    _assert_equals_engine(out)


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_a_launched_graph_ends_by_itself_and_stops_quietly(mode, ros_env, tmp_path):
    """The nodes as launch/servo.launch.py starts them (its run file, autostart): the
    recorder closes the bag and exits 0 by itself, in lockstep after the last tick, in real
    time once the plant has finished and the loop is quiet (the launch then shuts down);
    SIGINT, what the shutdown sends, ends every other node with exit code 0."""
    from servo_sim.launch_support import plan

    run = plan({'preset': 'linear', 'mode': mode, 'duration': '1.0',
                'output': str(tmp_path / 'bag')})
    procs = {node.executable: subprocess.Popen(
        [exe(node.executable), '--ros-args', '--params-file', str(run.params_file)],
        env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        for node in run.nodes}
    try:
        assert procs['recorder'].wait(timeout=90) == 0, procs['recorder'].communicate()[1]
        assert all(p.poll() is None for n, p in procs.items() if n != 'recorder')
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        codes, errors = {}, {}
        for name, proc in procs.items():
            try:
                _, errors[name] = proc.communicate(timeout=15)
                codes[name] = proc.returncode
            except subprocess.TimeoutExpired:   # never leave it running (it may spin)
                proc.kill()
                _, errors[name] = proc.communicate()
                codes[name] = 'did not end within 15 s of SIGINT'
    assert codes == dict.fromkeys(procs, 0), (codes, errors)
    for name, stderr in errors.items():
        assert 'Traceback' not in stderr, (name, stderr)
    trace = read_trace(tmp_path / 'bag', strict=mode == 'lockstep')
    assert trace.t_ns[-1] == 1_000_000_000
    if mode == 'lockstep':
        assert len(trace) == 1001
        _assert_equals_engine(tmp_path / 'bag')


def test_realtime_priority_raises_the_deadline_thread_or_warns(ros_env, monkeypatch):
    """realtime.priority 30: the thread that calls it runs at SCHED_FIFO 30 where the process
    may (root or CAP_SYS_NICE); refused, it stays at normal scheduling and says so."""
    import threading

    import rclpy

    from servo_sim.nodes import plant as plant_module
    from servo_sim.nodes.plant import PlantNode
    from servo_sim.nodes.runtime import release

    rclpy.init(args=['--ros-args', '-p', 'mode:=realtime', '-p', 'realtime.priority:=30'])
    node = PlantNode()
    try:
        seen = {}

        def run() -> None:
            seen['raised'] = node._raise_priority()
            seen['policy'] = os.sched_getscheduler(0)
            seen['priority'] = os.sched_getparam(0).sched_priority
        probe: dict[str, bool] = {}

        def may_raise() -> None:   # may this process raise a thread to SCHED_FIFO at all?
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
                probe['allowed'] = True
            except PermissionError:
                probe['allowed'] = False
        thread = threading.Thread(target=may_raise)
        thread.start()
        thread.join()
        thread = threading.Thread(target=run)
        thread.start()
        thread.join()
        if probe['allowed']:
            assert seen == {'raised': True, 'policy': os.SCHED_FIFO, 'priority': 30}
        else:
            assert seen == {'raised': False, 'policy': os.SCHED_OTHER, 'priority': 0}
        # refused: the thread stays at normal scheduling
        monkeypatch.setattr(plant_module.os, 'sched_setscheduler',
                            lambda *a: (_ for _ in ()).throw(PermissionError(1, 'denied')))
        thread = threading.Thread(target=run)
        thread.start()
        thread.join()
        assert seen == {'raised': False, 'policy': os.SCHED_OTHER, 'priority': 0}
        assert os.sched_getscheduler(0) == os.SCHED_OTHER   # never the caller's thread
    finally:
        release(None, [node])
        rclpy.try_shutdown()
