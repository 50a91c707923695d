"""The recorder node (real processes): bags real tools read, Ctrl-C, SIGKILL, parameter changes.

Synchronisation polls observable conditions (log lines, the bag file's contents); the only
sleeps are the poll interval.  Loss bound of a SIGKILL (servo_sim.bag.writer): the writer
flushes its open chunk every DEFAULT_CHUNK_MESSAGES (100) messages or DEFAULT_CHUNK_SIZE
(64 KiB) of records, so a killed recorder loses at most the 99 messages of its open chunk.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
import numpy as np
import pytest
import yaml

from servo_sim.bag.reader import BagReader
from servo_sim.bag.trace import embedded_config, read_trace
from servo_sim.bag.writer import DEFAULT_CHUNK_MESSAGES
from servo_sim.core.cdr import decode_joint_state
from servo_sim.core.engine import SIGNALS, Change, simulate
from servo_sim.errors import BagError
from servo_sim.params import LOOP_NODES, PLANT

from graph_support import exe, run_experiment

#: every tick [rad, V] (SPEC §6)
EXACT = 1e-9
TS_NS = 1_000_000
LOOP_TOPICS = ('/clock', '/joint_states', '/motor_state', '/reference', '/measured_joint_states',
               '/controller_command', '/lead_command', '/drive_command')
POLL_S = 0.05
#: wall-time limits of the polls [s]: generous, the machine is shared
START_TIMEOUT_S = 30.0
RECORD_TIMEOUT_S = 60.0
#: a standalone recorder is killed / interrupted once every loop topic has this many messages
MID_RUN_MESSAGES = 300


def _wait_for(condition: Callable[[], Any], what: str, timeout: float,
              procs: tuple[subprocess.Popen, ...] = ()) -> Any:
    """Poll ``condition`` until it returns a true value (fail on timeout or a dead process)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        for proc in procs:
            assert proc.poll() is None, f'{proc.args[0]} exited with {proc.returncode} ' \
                f'while waiting for {what}'
        assert time.monotonic() < deadline, f'timed out after {timeout:g} s waiting for {what}'
        time.sleep(POLL_S)


def _start_recorder(out: Path, env: dict[str, str], log: Path) -> subprocess.Popen:
    """A standalone ``recorder`` writing to ``out``, once it is recording."""
    with open(log, 'wb') as fh:
        proc = subprocess.Popen([exe('recorder'), '--ros-args', '-p', f'output:={out}'],
                                env=env, stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
    _wait_for(lambda: 'recording to' in log.read_text(errors='replace'),
              'the recorder to start', START_TIMEOUT_S, (proc,))
    return proc


def _start_graph(out: Path, env: dict[str, str], duration: float, log: Path,
                 preset: str = 'linear') -> subprocess.Popen:
    """A node graph publishing in lockstep (``experiment``, separate processes).

    Separate processes, not ``--single-process``: the runner then waits for discovery
    between processes before the start, which also matches a recorder already running
    beside it.  A single-process graph connects within itself at once and may run more
    than its 1000 ticks of transient-local history before such a recorder has discovered
    it (seen on a loaded machine: the recorder's ticks began at 2167-3483, with gaps).
    """
    with open(log, 'wb') as fh:
        return subprocess.Popen([exe('experiment'), preset, '--out', str(out), '--duration',
                                 str(duration)], env=env, stdout=fh,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def _stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 30.0) -> int:
    """Send ``sig`` (if still running) and wait; kill on timeout."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise


def _file_count(bag: Path) -> int:
    """Messages readable in the (possibly unfinished) bag file right now (0 if none yet)."""
    try:
        with BagReader(bag) as reader:
            return reader.message_count
    except BagError:
        return 0


def _loop_stamps(bag: Path) -> dict[str, list[int]]:
    """Header stamps [ns] per loop topic, in file order (checks log time == stamp)."""
    out: dict[str, list[int]] = {topic: [] for topic in LOOP_TOPICS}
    with BagReader(bag) as reader:
        for msg in reader.messages(LOOP_TOPICS):
            if msg.topic == '/clock':
                stamp = msg.log_time_ns
            else:
                stamp = decode_joint_state(msg.data).stamp_ns
                assert stamp == msg.log_time_ns, msg.topic
            out[msg.topic].append(stamp)
    return out


def _min_loop_count(bag: Path) -> int:
    """Fewest messages of any loop topic in the (possibly unfinished) file right now."""
    try:
        with BagReader(bag) as reader:
            topics = reader.topics
    except BagError:
        return 0
    return min(topics[t].message_count if t in topics else 0 for t in LOOP_TOPICS)


def _assert_ticks(stamps: list[int], topic: str, last: int | None = None) -> None:
    """Whole ticks, each at most once (and all of 0..``last`` if given)."""
    assert stamps, f'{topic}: nothing recorded'
    ticks = np.asarray(stamps) // TS_NS
    assert np.all(ticks * TS_NS == np.asarray(stamps)), topic
    assert len(set(ticks.tolist())) == len(ticks), f'{topic}: a tick recorded twice'
    if last is not None:
        assert ticks.min() >= 0 and ticks.max() <= last, topic


def _rosbags_read(bag: Path) -> tuple[dict[str, int], dict[str, list[tuple[int, Any]]]]:
    """(msgcount per topic from metadata.yaml, {topic: [(log time, message)]}) via rosbags."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    decoded: dict[str, list[tuple[int, Any]]] = {}
    with Reader(bag) as reader:
        counts = {name: topic.msgcount for name, topic in reader.topics.items()}
        for conn, log_time, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)   # every topic, every message
            decoded.setdefault(conn.topic, []).append((log_time, msg))
    return counts, decoded


# --- a graph recording and the tools outside the project ------------------------------
def test_graph_bag_opens_with_rosbags_and_mcap(ros_env, tmp_path):
    out = tmp_path / 'full_kp30'
    ticks = 800   # the step is at 0.5 s
    done = run_experiment(['full_kp30', '--out', str(out), '--duration', '0.8'], ros_env)
    assert done.returncode == 0, done.stderr
    metadata = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    config = embedded_config(metadata['custom_data'])
    assert config is not None and config['p_controller']['kp'] == 30.0
    engine = simulate(config, ticks=ticks)

    # rosbags: metadata.yaml lists every topic with the right count; CDR deserializes
    counts, by_rosbags = _rosbags_read(out)
    for topic in LOOP_TOPICS:
        assert counts[topic] == ticks + 1, topic
        assert len(by_rosbags[topic]) == ticks + 1, topic  # one message per tick, none lost
    assert sum(counts.values()) == metadata['message_count']
    joints = dict(by_rosbags['/joint_states'])
    drives = dict(by_rosbags['/drive_command'])
    theta = np.array([joints[t].position[0] for t in engine.t_ns])
    drive = np.array([drives[t].effort[0] for t in engine.t_ns])
    np.testing.assert_allclose(theta, engine['theta_s'], rtol=0, atol=EXACT)
    np.testing.assert_allclose(drive, engine['u_drive'], rtol=0, atol=EXACT)

    # mcap + mcap_ros2: the same values, the embedded configuration in a metadata record
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    theta_mcap: dict[int, float] = {}
    drive_mcap: dict[int, float] = {}
    seen: dict[str, int] = {}
    with open(next(out.glob('*.mcap')), 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        records = {m.name: m.metadata for m in reader.iter_metadata()}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if channel.topic == '/joint_states':
                theta_mcap[message.log_time] = decoded.position[0]
            elif channel.topic == '/drive_command':
                drive_mcap[message.log_time] = decoded.effort[0]
    assert {t: seen[t] for t in LOOP_TOPICS} == {t: ticks + 1 for t in LOOP_TOPICS}
    np.testing.assert_allclose([theta_mcap[t] for t in engine.t_ns], engine['theta_s'],
                               rtol=0, atol=EXACT)
    np.testing.assert_allclose([drive_mcap[t] for t in engine.t_ns], engine['u_drive'],
                               rtol=0, atol=EXACT)
    assert records['servo_sim']['servo_sim.config'] == metadata['custom_data'][
        'servo_sim.config']

    # the embedded configuration re-runs exactly: every recorded signal, every tick
    recorded = read_trace(out)
    np.testing.assert_array_equal(recorded.t_ns, engine.t_ns)
    for name in SIGNALS:
        np.testing.assert_allclose(recorded[name], engine[name], rtol=0, atol=EXACT,
                                   err_msg=name)


# --- Ctrl-C and SIGKILL of a standalone recorder ------------------------------------------
def _stop_recorder_mid_run(out, ros_env, tmp_path, signum):
    """Record a running graph into ``out``, stop the recorder with ``signum`` mid-run while
    the graph still publishes; return the recorder's exit code."""
    recorder = _start_recorder(out, ros_env, tmp_path / 'recorder.log')
    graph = _start_graph(tmp_path / 'graph', ros_env, 60.0, tmp_path / 'graph.log')
    try:
        _wait_for(lambda: _min_loop_count(out) >= MID_RUN_MESSAGES,
                  f'{MID_RUN_MESSAGES} recorded messages on every loop topic',
                  RECORD_TIMEOUT_S, (recorder, graph))
        code = _stop(recorder, signum)
        assert graph.poll() is None, 'the graph must still be publishing'
    finally:
        _stop(recorder, signal.SIGKILL)
        _stop(graph)
    return code


def test_sigint_closes_the_bag_while_the_graph_publishes(ros_env, tmp_path):
    out = tmp_path / 'standalone'
    code = _stop_recorder_mid_run(out, ros_env, tmp_path, signal.SIGINT)
    assert code == 0, (tmp_path / 'recorder.log').read_text()
    log = (tmp_path / 'recorder.log').read_text(errors='replace')
    # a SIGINT must not interrupt a write half-way (KeyboardInterrupt inside
    # BagWriter.write leaves a torn record in the last chunk / counts off by one)
    assert 'Exception in' not in log, log
    assert (out / 'metadata.yaml').is_file()
    with BagReader(out) as reader:
        assert reader.complete and reader.indexed and not reader.truncated
        in_file = {name: t.message_count for name, t in reader.topics.items()}
        assert sum(1 for _ in reader.messages()) == sum(in_file.values())
    counts, decoded = _rosbags_read(out)
    assert counts == in_file   # metadata.yaml agrees with the MCAP summary
    assert {t: len(v) for t, v in decoded.items()} == {t: n for t, n in in_file.items() if n}
    stamps = _loop_stamps(out)
    for topic in LOOP_TOPICS:
        _assert_ticks(stamps[topic], topic)


def test_sigkill_mid_run_leaves_a_readable_bag(ros_env, tmp_path):
    out = tmp_path / 'killed'
    assert _stop_recorder_mid_run(out, ros_env, tmp_path, signal.SIGKILL) == -signal.SIGKILL
    assert not (out / 'metadata.yaml').exists()
    with BagReader(out) as reader:
        assert not reader.complete
        before = {name: t.message_count for name, t in reader.topics.items()}
        assert reader.custom_data.get('servo_sim.preset') == ''  # written at creation
    assert min(before[t] for t in LOOP_TOPICS) >= MID_RUN_MESSAGES
    stamps = _loop_stamps(out)
    for topic in LOOP_TOPICS:
        _assert_ticks(stamps[topic], topic)
        # the precondition of what follows: the recorder saw the run from its start
        assert min(stamps[topic]) == 0, f'{topic}: the recorder joined at {min(stamps[topic])}'
    # the trace (report's) ends at the last tick every loop topic holds: the open chunk
    # ended anywhere inside a tick
    last = min(max(stamps[topic]) for topic in LOOP_TOPICS if topic != '/clock')
    assert list(read_trace(out).t_ns) == list(range(0, last + 1, TS_NS))
    done = subprocess.run([exe('report'), str(out), '--no-figures'], env=ros_env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    # reindex rebuilds metadata.yaml; rosbags then opens the bag with the same counts
    done = subprocess.run([exe('reindex'), str(out)], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert (out / 'metadata.yaml').is_file()
    counts, decoded = _rosbags_read(out)
    assert {t: n for t, n in counts.items() if n} == {t: n for t, n in before.items() if n}
    assert {t: len(v) for t, v in decoded.items()} == {t: n for t, n in before.items() if n}


def _start_loop_nodes(env: dict[str, str], logdir: Path, ticks: int) -> list[subprocess.Popen]:
    """The six loop nodes as processes; the plant autostarts, runs ``ticks`` and idles."""
    procs = []
    for name in LOOP_NODES:
        args = ['-p', f'duration:={ticks / 1000}'] if name == PLANT else []
        with open(logdir / f'{name}.log', 'wb') as fh:
            procs.append(subprocess.Popen([exe(name), '--ros-args', *args], env=env,
                                          stdout=fh, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL))
    return procs


def test_a_recorder_killed_before_any_message_keeps_its_topics(ros_env, tmp_path):
    """The recorder flushes its topics once subscribed: killed before the first message, its
    bag still names every topic it recorded (reindex writes them to metadata.yaml)."""
    out = tmp_path / 'early'
    proc = subprocess.Popen([exe('recorder'), '--ros-args', '-p', f'output:={out}'],
                            env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def topics() -> list[str]:
        try:
            with BagReader(out) as reader:
                return sorted(reader.topics)
        except BagError:
            return []  # not created yet
    try:
        expected = sorted(LOOP_TOPICS + ('/diagnostics', '/disturbance', '/parameter_events'))
        assert _wait_for(lambda: topics() == expected, 'the topics in the file',
                         START_TIMEOUT_S, (proc,))
    finally:
        proc.kill()
        proc.communicate()
    done = subprocess.run([exe('reindex'), str(out)], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    info = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert sorted(t['topic_metadata']['name'] for t in info['topics_with_message_count']) == \
        expected


def test_sigkill_loses_at_most_the_open_chunk(ros_env, tmp_path, record_property, faults):
    """Kill once every message has arrived: the file holds all but < 100 (measured).

    The loop nodes stay alive (idle) after the last tick, so every sample reaches the
    recorder (reliable QoS; 901 ticks fit the transient-local history of 1000, so even a
    late-matched recorder gets tick 0).
    """
    out = tmp_path / 'killed'
    ticks = 900
    sent = len(LOOP_TOPICS) * (ticks + 1)
    recorder = _start_recorder(out, ros_env, tmp_path / 'recorder.log')
    nodes = _start_loop_nodes(ros_env, tmp_path, ticks)
    try:
        _wait_for(lambda: f'finished {ticks} ticks' in (tmp_path / 'plant.log').read_text(
            errors='replace'), 'the plant to finish', RECORD_TIMEOUT_S, (recorder, *nodes))
        # everything up to the open chunk reaches the file while the recorder lives ...
        bound = sent - (DEFAULT_CHUNK_MESSAGES - 1)
        _wait_for(lambda: _file_count(out) and sum(map(len, _loop_stamps(out).values()))
                  >= bound, f'{bound} of {sent} loop messages in the file', RECORD_TIMEOUT_S,
                  (recorder, *nodes))
        assert _stop(recorder, signal.SIGKILL) == -signal.SIGKILL
    finally:
        _stop(recorder, signal.SIGKILL)
        for proc in nodes:
            _stop(proc)
    # ... and stays readable after the kill
    stamps = _loop_stamps(out)
    for topic in LOOP_TOPICS:
        _assert_ticks(stamps[topic], topic, last=ticks)
    lost = sent - sum(map(len, stamps.values()))
    lost_ticks = max(ticks + 1 - len(s) for s in stamps.values())
    record_property('sigkill_lost_loop_messages', lost)
    record_property('sigkill_lost_ticks', lost_ticks)
    print(f'SIGKILL after the run: {lost} of {sent} loop messages lost '
          f'(at most {lost_ticks} ticks on a topic)')
    assert 0 <= lost < DEFAULT_CHUNK_MESSAGES
    faults.add('faults in the loop', 'recorder SIGKILLed (loses at most the open chunk)',
               handled=1, checked=sent, lost=lost)


def test_a_second_graph_is_reported_once_per_topic(ros_env, tmp_path):
    """Two plants in one domain and namespace: the recorder says so, once per topic."""
    log = tmp_path / 'recorder.log'
    recorder = _start_recorder(tmp_path / 'crowded', ros_env, log)
    plants = [subprocess.Popen([exe(PLANT), '--ros-args', '-p', 'autostart:=false'],
                               env=ros_env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
              for _ in range(2)]
    try:
        def warned() -> list[str]:
            return [ln for ln in log.read_text(errors='replace').splitlines()
                    if 'has 2 publishers: another graph' in ln]
        lines = _wait_for(lambda: len(warned()) >= 3 and warned(), 'the warnings',
                          START_TIMEOUT_S, (recorder, *plants))
        # not a synchronisation: a window of 2 more checks (1 s apart), still one line a topic
        time.sleep(2.5)
        lines = warned()
    finally:
        for proc in plants:
            _stop(proc)
        _stop(recorder)
    topics = sorted(ln.split(']: ', 1)[1].split(' has ')[0] for ln in lines)
    assert topics == ['/clock', '/joint_states', '/motor_state'], lines


# --- parameter changes during a run -----------------------------------------------------
def _effect_tick(recorded: Any, before: float, after: float) -> int:
    """First tick whose controller output matches gain ``after`` instead of ``before``."""
    error = 4.0 * recorded['reference'] - 4.0 * recorded['theta_meas']
    u = recorded['u_controller']
    moved = np.nonzero(np.abs(error) > 1e-6)[0]
    for k in moved:
        if abs(u[k] - after * error[k]) < 1e-9 and abs(u[k] - before * error[k]) > 1e-6:
            return int(k)
    raise AssertionError('the change never took effect')


def test_parameter_changes_are_recorded_with_their_tick(ros_env, tmp_path):
    """``experiment --set``: custom_data servo_sim.parameter_changes and /parameter_events."""
    out = tmp_path / 'changes'
    done = run_experiment(['linear', '--out', str(out), '--duration', '1.0', '--single-process',
                           '--set', '600:p_controller.kp=20.0'], ros_env)
    assert done.returncode == 0, done.stderr
    recorded = read_trace(out)
    assert _effect_tick(recorded, 10.0, 20.0) == 600    # exact: the plant held tick 600
    engine = simulate(recorded.config, ticks=len(recorded) - 1,
                      changes=(Change(600, 'p_controller', 'kp', 20.0),))
    np.testing.assert_allclose(recorded['theta_s'], engine['theta_s'], rtol=0, atol=EXACT)

    with BagReader(out) as reader:
        changes = json.loads(reader.custom_data['servo_sim.parameter_changes'])
    kp = [c for c in changes if c['node'] == '/p_controller' and c['name'] == 'kp']
    assert [c['value'] for c in kp] == [20.0]
    logged_tick = kp[0]['stamp_ns'] // TS_NS
    # the latest tick the recorder had seen when the event arrived: the runner sets the
    # change while the plant holds tick 600 unpublished, so 599 at most (less if the
    # recorder lags behind the loop)
    assert 500 <= logged_tick <= 599, logged_tick

    _, decoded = _rosbags_read(out)
    events = [(t, m) for t, m in decoded['/parameter_events']
              if m.node == '/p_controller'
              and any(p.name == 'kp' for p in m.changed_parameters)]
    assert len(events) == 1
    log_time, event = events[0]
    assert log_time == kp[0]['stamp_ns']
    value = next(p.value for p in event.changed_parameters if p.name == 'kp')
    assert value.double_value == 20.0


@contextmanager
def _direct_recorder(out: Path, *params: str,
                     on_complete: Callable[[], None] = lambda: None) -> Iterator[Any]:
    """A RecorderNode writing to ``out`` in this process, whose callbacks the test calls
    directly (no DDS traffic needed); ``params``: more ``NAME:=VALUE`` overrides."""
    import rclpy

    from servo_sim.nodes.recorder import RecorderNode
    overrides = [arg for param in params for arg in ('-p', param)]
    rclpy.init(args=['--ros-args', '-p', f'output:={out}', *overrides])
    node = None
    try:
        node = RecorderNode(on_complete=on_complete)
        yield node
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def _channel(node: Any, topic: str) -> int:
    """The recorder's channel id of ``topic``."""
    return next(c for c, sub in node._subs_by_channel.items() if sub.topic_name == topic)


def test_message_without_a_usable_stamp_is_dropped_and_recording_goes_on(ros_env, tmp_path):
    """Truncated or negative-time loop messages are logged and dropped (the callbacks are
    called directly; no DDS needed); the good ones around them are in the bag."""
    from servo_sim.core.cdr import encode_joint_state

    out = tmp_path / 'bag'
    good = [encode_joint_state(stamp_ns=k * TS_NS, names=('joint1',), position=(0.1 * k,))
            for k in range(3)]
    negative = encode_joint_state(stamp_ns=-5 * TS_NS, names=('joint1',), position=(1.0,))
    with _direct_recorder(out) as node:
        channel = _channel(node, '/joint_states')
        for data in (good[0], b'\x00\x01\x00', good[1], negative, good[2]):
            node._on_loop(channel, data)
        node._on_stamped(_channel(node, '/diagnostics'), b'\x00\x01')
        node.close()
    with BagReader(out) as reader:
        got = [(m.log_time_ns, m.data) for m in reader.messages() if m.topic == '/joint_states']
        assert reader.topics['/diagnostics'].message_count == 0
    assert got == [(k * TS_NS, good[k]) for k in range(3)]


def test_a_parameter_event_rclpy_cannot_use_is_recorded_and_the_bag_closes(ros_env,
                                                                           tmp_path):
    """/parameter_events is domain-wide, so anyone can publish on it: an event that is not
    CDR, or holds a value type rclpy does not know, is recorded and left out of
    ``servo_sim.parameter_changes``; a byte-array value is listed as ints (it is not JSON as
    rclpy gives it), and the bag still closes (callbacks called directly; no DDS needed)."""
    from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterType, ParameterValue
    from rclpy.serialization import serialize_message

    def event(name: str, value: ParameterValue) -> bytes:
        return serialize_message(ParameterEvent(
            node='/someone', changed_parameters=[Parameter(name=name, value=value)]))
    sent = [b'\x00\x01\x00\x00garbage', event('odd', ParameterValue(type=42)),
            event('blob', ParameterValue(type=ParameterType.PARAMETER_BYTE_ARRAY,
                                         byte_array_value=[b'\x01', b'\xff'])),
            event('kp', ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=30.0))]
    out = tmp_path / 'bag'
    with _direct_recorder(out) as node:
        channel = _channel(node, '/parameter_events')
        for data in sent:
            node._on_parameter_event(channel, data)
        node.close()
    with BagReader(out) as reader:
        recorded = [m.data for m in reader.messages() if m.topic == '/parameter_events']
        changes = json.loads(reader.custom_data['servo_sim.parameter_changes'])
    assert recorded == sent
    assert changes == [{'stamp_ns': 0, 'node': '/someone', 'name': 'blob', 'value': [1, 255]},
                       {'stamp_ns': 0, 'node': '/someone', 'name': 'kp', 'value': 30.0}]


def test_queued_loop_messages_reach_the_file_in_time_and_before_events(ros_env, tmp_path):
    """The recorder queues loop messages and writes them in batches: never more than the
    open chunk's room stays unwritten (what a SIGKILL loses, < DEFAULT_CHUNK_MESSAGES, also
    with other topics' messages in between), and a parameter event is logged at the newest
    tick received before it, after those ticks (callbacks called directly; no DDS)."""
    from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterValue, ParameterType
    from rclpy.serialization import serialize_message

    from servo_sim.core.cdr import encode_joint_state

    out = tmp_path / 'bag'
    event = serialize_message(ParameterEvent(node='/p_controller', changed_parameters=[
        Parameter(name='kp', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                  double_value=20.0))]))
    with _direct_recorder(out) as node:
        by_topic = {sub.topic_name: c for c, sub in node._subs_by_channel.items()}
        loop = [by_topic[t] for t in ('/joint_states', '/motor_state')]
        sent = 0
        for k in range(300):
            for channel in loop:
                node._on_loop(channel, encode_joint_state(stamp_ns=k * TS_NS,
                                                          names=('joint1',), position=(0.1,)))
                sent += 1
            if k % 37 == 5:  # diagnostics between the ticks take room in the open chunk
                node._on_stamped(by_topic['/diagnostics'], encode_joint_state(
                    stamp_ns=k * TS_NS, names=('joint1',), position=()))
                sent += 1
            if k == 150:
                node._on_parameter_event(by_topic['/parameter_events'], event)
                sent += 1
            assert 0 <= sent - _file_count(out) < DEFAULT_CHUNK_MESSAGES
        node.close()
    with BagReader(out) as reader:
        assert reader.message_count == sent
        changes = json.loads(reader.custom_data['servo_sim.parameter_changes'])
    with open(next(out.glob('*.mcap')), 'rb') as stream:  # file order: the mcap library
        order = [(channel.topic, message.log_time) for _, channel, message
                 in make_reader(stream).iter_messages(log_time_order=False)]
    assert changes[0]['stamp_ns'] == 150 * TS_NS
    at = order.index(('/parameter_events', 150 * TS_NS))
    assert order[at - 2:at] == [('/joint_states', 150 * TS_NS), ('/motor_state', 150 * TS_NS)]
    assert order[at + 1] == ('/joint_states', 151 * TS_NS)


@pytest.mark.parametrize('ticks, closes_at', [
    ((0, 0, 1, 0, 1, 2, 2), 6),     # copies of ticks (a second graph's) in between
    ((0, 1, 2, 3, 4), 3),           # the messages after the third tick are not recorded
    ((0, 1, 1, 1, 2, 3), 5),
])
def test_stop_after_counts_ticks_not_messages(ros_env, tmp_path, ticks, closes_at):
    """``stop_after_ticks``: a repeated or older stamp (a second graph's copy, a restarted
    publisher's history) is not recorded and does not count, so the bag closes at the N-th
    distinct tick, not the N-th message, and holds nothing after it; the dropped copies are
    counted in the bag's custom_data (callbacks called directly; no DDS publisher, so only
    this topic counts)."""
    from servo_sim.core.cdr import encode_joint_state

    out = tmp_path / 'bag'
    closed_after: list[int] = []
    with _direct_recorder(out, 'stop_after_ticks:=3',
                          on_complete=lambda: closed_after.append(sent)) as node:
        channel = _channel(node, '/joint_states')
        for sent, k in enumerate(ticks, start=1):
            node._on_loop(channel, encode_joint_state(stamp_ns=k * TS_NS, names=('joint1',),
                                                      position=(0.1 * k,)))
    assert closed_after == [closes_at]                        # at the third distinct tick
    with BagReader(out) as reader:
        got = [m.log_time_ns // TS_NS for m in reader.messages() if m.topic == '/joint_states']
        repeated = json.loads(reader.custom_data.get('servo_sim.repeated_ticks', '{}'))
    assert got == [0, 1, 2]                                   # each tick once, the first
    copies = closes_at - 3
    assert repeated == ({'/joint_states': copies} if copies else {})


def _spin_until(executor: Any, node: Any, condition: Callable[[], bool], what: str,
                timeout: float = START_TIMEOUT_S) -> None:
    """Spin ``executor`` until ``condition()`` holds (checked by a 10 ms timer of ``node``)."""
    from rclpy.task import Future
    done = Future()
    timer = node.create_timer(0.01, lambda: condition() and not done.done()
                              and done.set_result(True))
    try:
        executor.spin_until_future_complete(done, timeout_sec=timeout)
    finally:
        node.destroy_timer(timer)
    assert done.done(), f'timed out after {timeout:g} s waiting for {what}'


@pytest.mark.parametrize('stop_after, clock_needed', [(5, True), (0, False)])
def test_ready_waits_for_a_publisher_on_every_loop_topic(stop_after, clock_needed, ros_env,
                                                         tmp_path):
    """``~/ready`` (the runner starts the plant on it) needs a matched publisher on every loop
    topic, not only the ones the recorder happens to know of; ``/clock`` only in lockstep
    runs (``stop_after_ticks`` > 0)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    from servo_sim.nodes.recorder import RecorderNode
    from servo_sim.nodes.runtime import LOOP_QOS, release

    rclpy.init(args=['--ros-args', '-p', f'output:={tmp_path / "bag"}', '-p',
                     f'stop_after_ticks:={stop_after}'])
    recorder = peer = executor = None
    try:
        recorder = RecorderNode(on_complete=lambda: None)
        peer = rclpy.create_node('peer')
        executor = SingleThreadedExecutor()
        executor.add_node(recorder)
        executor.add_node(peer)
        ready: list[bool] = []
        peer.create_subscription(Bool, '/recorder/ready', lambda msg: ready.append(msg.data),
                                 QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        subs = {sub.topic_name: sub for sub in recorder._subs_by_channel.values()}
        last = '/clock' if clock_needed else '/drive_command'
        first = [t for t in LOOP_TOPICS if t != last and (clock_needed or t != '/clock')]
        pubs = [peer.create_publisher(Clock if t == '/clock' else JointState, t, LOOP_QOS)
                for t in first]
        _spin_until(executor, peer, lambda: all(subs[t].get_publisher_count() == 1
                                                for t in first), 'the first publishers')
        recorder._check_ready()  # its timer does this every 20 ms; publishing cancels it
        assert not recorder._ready_timer.is_canceled(), f'ready with no publisher on {last}'
        executor.spin_once(timeout_sec=0.05)  # a ready message would be taken here
        assert ready == [], f'ready with no publisher on {last}'
        pubs.append(peer.create_publisher(Clock if last == '/clock' else JointState, last,
                                          LOOP_QOS))
        _spin_until(executor, peer, lambda: ready == [True], f'ready after {last} matched')
    finally:
        release(executor, [peer, recorder])
        rclpy.try_shutdown()


def test_an_existing_bag_is_never_replaced_by_a_recorder_by_hand(ros_env, tmp_path, faults):
    """recorder -p output:=BAG on an earlier run: one line, exit 2, the bag as it was (the
    mcap library still reads every message); -p overwrite:=true replaces it and the files
    derived from the old run."""
    out = tmp_path / 'run1'
    done = run_experiment(['linear', '--single-process', '--duration', '0.05', '--out',
                           str(out)], ros_env)
    assert done.returncode == 0, done.stderr
    (out / 'response.png').write_bytes(b'figure of run1')
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    refused = subprocess.run([exe('recorder'), '--ros-args', '-p', f'output:={out}'],
                             env=ros_env, capture_output=True, text=True, timeout=60,
                             stdin=subprocess.DEVNULL)
    assert refused.returncode == 2, refused.stderr
    lines = [line for line in refused.stderr.splitlines() if 'already holds a bag' in line]
    assert len(lines) == 1 and str(out) in lines[0] and 'overwrite:=true' in lines[0]
    assert 'Traceback' not in refused.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    with open(out / 'run1_0.mcap', 'rb') as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) > 50
    proc = subprocess.Popen([exe('recorder'), '--ros-args', '-p', f'output:={out}',
                             '-p', 'overwrite:=true'], env=ros_env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_for(lambda: not (out / 'response.png').exists(), 'the old run to go',
                  START_TIMEOUT_S, (proc,))
    finally:
        assert _stop(proc) == 0
    assert sorted(p.name for p in out.iterdir()) == ['metadata.yaml', 'run1_0.mcap']
    with BagReader(out) as reader:
        assert reader.message_count == 0
    faults.add('no data lost by the tools', 'recorder by hand into an existing bag',
               refused=1)
