"""``replay``: recorded timing, byte-identical payloads, topic selection, loop, /clock, the
controller-regression use case, foreign bags and one-line errors for broken bags.

Real processes; discovery is awaited through matched endpoint counts, never with fixed
sleeps.  Discovery has two sides, and a volatile subscriber misses every message sent before
both matched: replay waits for its publishers' side (``--wait-for-subscribers``), then pauses
(``--start-paused``) until the test calls ``~/resume`` once each subscription counts its
publisher (:meth:`Collector.resume`).  Every test also pushes its graph into a namespace of
its own (``/clock`` remapped into it), so a concurrent run that happens to share the ROS
domain cannot inject messages.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
import uuid
from collections.abc import Callable, Iterable
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer as Ros2Writer
import pytest
import rclpy
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from servo_sim.bag import BagReader, message_definition
from servo_sim.bag.qos import QosProfile
from servo_sim.bag.trace import embedded_config, tick_summary
from servo_sim.core.blocks import PController
from servo_sim.core.cdr import decode_clock, decode_joint_state
from servo_sim.nodes.replay import (message_class, offered_qos, parse_remaps, plan_replay,
                                    publish_name, MAX_HISTORY, ReplayError, rclpy_qos,
                                    Schedule, select_topics, split_ros_args)
from servo_sim.nodes.runtime import release
from servo_sim.params import P_CONTROLLER

from graph_support import exe, run_experiment

LOOP = ('/clock', '/joint_states', '/motor_state', '/reference', '/measured_joint_states',
        '/controller_command', '/lead_command', '/drive_command')
#: reliable + volatile: compatible with every reliable publisher; deep enough for a bag.
COLLECT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100_000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
READY_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
TIMEOUT_S = 30.0
#: Wait for a service answer [s] before the call is repeated.
RETRY_S = 2.0


def on_wire(data: bytes) -> bytes:
    """A payload as another process receives it: Fast DDS pads every serialized payload to a
    multiple of 4 bytes (RTPS submessage alignment) with zeros the receiver cannot tell from
    data.  An in-process recording (or a foreign writer) can hold unpadded payloads."""
    return data + bytes(-len(data) % 4)


def _messages(bag: Path, topics: Iterable[str] | None = None) -> dict[str, list]:
    """topic -> [(log time ns, bytes)] of a bag."""
    out: dict[str, list] = {}
    with BagReader(bag) as reader:
        for m in reader.messages(topics):
            out.setdefault(m.topic, []).append((m.log_time_ns, m.data))
    return out


class Collector:
    """Test-side rclpy node (own context): raw subscriptions, arrival time of every message."""

    def __init__(self, topics: dict[str, str], prefix: str = '') -> None:
        self.prefix = prefix
        self.resume_calls = 0
        self.context = Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node('replay_test_collector', context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in topics}
        self.subs = {t: self.node.create_subscription(
            message_class(msgtype), prefix + t, self._callback(t), COLLECT_QOS, raw=True)
            for t, msgtype in topics.items()}

    def _callback(self, topic: str) -> Callable[[bytes], None]:
        store = self.got[topic]
        return lambda data: store.append((time.monotonic_ns(), data))

    def data(self, topic: str) -> list[bytes]:
        """Payloads received on ``topic`` in arrival order."""
        return [d for _, d in self.got[topic]]

    def spin_until(self, done: Callable[[], bool], what: str,
                   proc: subprocess.Popen | None = None) -> None:
        """Spin until ``done()``; fail after TIMEOUT_S or when ``proc`` failed."""
        deadline = time.monotonic() + TIMEOUT_S
        while not done():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            if proc is not None and proc.poll() not in (None, 0):
                pytest.fail(f'replay exited {proc.returncode}: {proc.stderr.read()}')
            self.executor.spin_once(timeout_sec=0.05)

    def resume(self, proc: subprocess.Popen, topics: Iterable[str] | None = None, *,
               ready: str | None = None) -> None:
        """Call ``proc``'s (a ``replay --start-paused``) ``~/resume`` once every subscription
        of ``topics`` (default: all) counts its publisher and, with ``ready``, once that
        transient-local Bool topic (a recorder's ``~/ready``) said True."""
        subs = [self.subs[t] for t in (self.subs if topics is None else topics)]
        said: list[bool] = []
        if ready is not None:
            self.node.create_subscription(Bool, self.prefix + ready,
                                          lambda m: said.append(m.data), READY_QOS)
        self.spin_until(lambda: all(s.get_publisher_count() >= 1 for s in subs)
                        and (ready is None or True in said), 'matched publishers', proc)
        assert not any(self.got.values()), 'replay published while paused'
        answer, calls = self.call_resume(proc)
        self.resume_calls = calls
        # a retried call (first answer lost) finds replay playing already
        assert (answer.success, answer.message) == ((True, 'playing') if calls == 1 else
                                                    (False, 'already playing'))

    def call_resume(self, proc: subprocess.Popen) -> tuple[Trigger.Response, int]:
        """Call ``~/resume`` of ``proc`` (a replay in this namespace): (its answer, calls).

        A call is repeated after RETRY_S without an answer: rmw_fastrtps drops a response
        whose reader the service has not matched within 100 ms (a busy CPU).
        """
        client = self.node.create_client(Trigger, self.prefix + '/replay/resume')
        try:
            self.spin_until(client.service_is_ready, 'replay/resume', proc)
            deadline = time.monotonic() + TIMEOUT_S
            calls = 0
            while True:
                calls += 1
                future = client.call_async(Trigger.Request())
                retry = time.monotonic() + RETRY_S
                self.spin_until(lambda: future.done() or time.monotonic() > retry,
                                'the resume answer', proc)
                if future.done():
                    return future.result(), calls
                client.remove_pending_request(future)
                assert time.monotonic() < deadline, 'no answer from replay/resume'
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        """Shut the executor down, destroy the node, shut its context down."""
        release(self.executor, [self.node])
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ns() -> str:
    """A namespace of this test's own."""
    return f'/replay_test_{uuid.uuid4().hex[:8]}'


def in_ns(ns: str) -> list[str]:
    """ROS arguments pushing a process (relative names and /clock) into ``ns``."""
    return ['--ros-args', '-r', f'__ns:={ns}', '-r', f'/clock:={ns}/clock', '--']


@pytest.fixture
def collector_factory(ns):
    """Collectors subscribing under ``ns`` (topics are given as recorded)."""
    made: list[Collector] = []

    def make(topics: dict[str, str]) -> Collector:
        made.append(Collector(topics, prefix=ns))
        return made[-1]
    yield make
    for c in made:
        c.close()


@pytest.fixture(scope='module')
def recorded(tmp_path_factory) -> Path:
    """A 1 s ``linear`` recording (single process, in a ROS domain of its own)."""
    out = tmp_path_factory.mktemp('replay') / 'linear'
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 101)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    done = run_experiment(['linear', '--out', str(out), '--duration', '1.0',
                           '--single-process'], env)
    assert done.returncode == 0, done.stderr
    return out


def _start(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def paused(subscribers: int = 1) -> list[str]:
    """Replay options for an exact start: wait until each publisher matched ``subscribers``
    (the writer's side of discovery), then pause until :meth:`Collector.resume` (the
    subscribers' side)."""
    return ['--wait-for-subscribers', str(subscribers), '--start-paused']


def _replay(bag: Path, args: list[str], env: dict[str, str], ns: str = '') -> subprocess.Popen:
    return _start([exe('replay'), str(bag), *args, *(in_ns(ns) if ns else [])], env)


def _finish(proc: subprocess.Popen, timeout: float = TIMEOUT_S) -> tuple[str, str]:
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    return out, err


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# --- 1. timing, payloads, counts -----------------------------------------------------------

def test_replay_reproduces_the_recording(recorded, ros_env, ns, tmp_path, collector_factory):
    """Into a recorder and a test node: same bytes, same counts, timing ~ recorded / rate."""
    rate = 2.0
    bag = _messages(recorded)
    with BagReader(recorded) as reader:
        types = {n: t.msgtype for n, t in reader.topics.items()}
    replayed = [t for t, msgs in bag.items() if t not in ('/clock', '/parameter_events')]
    collector = collector_factory({t: types[t] for t in replayed + ['/clock']})
    ticks = len(bag['/joint_states'])
    again = tmp_path / 'again'
    recorder = _start([exe('recorder'), *in_ns(ns), '--ros-args', '-p', f'output:={again}',
                       '-p', f'stop_after_ticks:={ticks}'], ros_env)
    try:
        proc = _replay(recorded, ['--rate', str(rate), '--clock', *paused(2)], ros_env, ns)
        collector.resume(proc, ready='/recorder/ready')
        collector.spin_until(lambda: all(len(collector.got[t]) == len(bag[t])
                                         for t in replayed)
                             and len(collector.got['/clock']) == ticks, 'all messages', proc)
        out, err = _finish(proc)
        try:
            recorder.wait(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            _stop(recorder)                                  # closes the bag: what is in it?
            pytest.fail(f'the recorder did not see {ticks} ticks: '
                        f'{tick_summary(again, ts_ns=10**6)}; {recorder.stderr.read()}')
        assert recorder.returncode == 0, recorder.stderr.read()
    finally:
        _stop(recorder)
    # (a lost resume answer leaves rclpy's "failed to send response (timeout)" warning)
    assert err == '' if collector.resume_calls == 1 else 'failed to send response' in err
    total = sum(len(bag[t]) for t in replayed)
    assert f'published {total} messages of {len(replayed)} topic(s)' in out
    assert f'paused; call {ns}/replay/resume (std_srvs/srv/Trigger) to play' in out
    for topic in replayed:                                   # byte-identical, same order
        assert collector.data(topic) == [on_wire(d) for _, d in bag[topic]], topic
    for topic in LOOP:                                       # (no padding on loop topics)
        assert all(on_wire(d) == d for _, d in bag[topic]), topic
    assert collector.data('/clock') == [d for _, d in bag['/clock']]    # --clock == recorded
    again_bag = _messages(again)                             # the recorder's bag is the same
    for topic in LOOP:
        assert again_bag[ns + topic] == bag[topic], topic
    _assert_timing([t for t, _ in collector.got['/joint_states']],
                   [t for t, _ in bag['/joint_states']], rate, spread=False)


def _assert_timing(arrivals: list[int], logged: list[int], rate: float, *,
                   spread: bool = True) -> None:
    """Arrival span ~ recorded span / rate, loosely (the CPU is shared with other runs);
    ``spread``: also the middle 80 % of the messages (the first ones may come bunched while
    the subscription completes its matching; a message is never sent before it is due)."""
    windows = [(0, len(arrivals) - 1)]
    if spread:
        windows.append((len(arrivals) // 10, len(arrivals) * 9 // 10))
    for first, last in windows:
        expected = (logged[last] - logged[first]) / rate
        span = arrivals[last] - arrivals[first]
        assert 0.5 * expected <= span <= 3.0 * expected, (first, last, span, expected)


def test_timing_follows_the_recording(recorded, ros_env, ns, collector_factory):
    """One topic (the test node keeps up easily): messages come at log time / rate."""
    rate = 2.5
    logged = [t for t, _ in _messages(recorded, ['/joint_states'])['/joint_states']]
    collector = collector_factory({'/joint_states': 'sensor_msgs/msg/JointState'})
    proc = _replay(recorded, ['--topics', 'joint_states', '--rate', str(rate),
                              *paused()], ros_env, ns)
    collector.resume(proc)
    collector.spin_until(lambda: len(collector.got['/joint_states']) == len(logged),
                         'joint_states', proc)
    out, _ = _finish(proc)
    _assert_timing([t for t, _ in collector.got['/joint_states']], logged, rate)
    played = float(out.split(' in ')[1].split(' s ')[0])     # the replay's own account
    assert 0.5 <= played / ((logged[-1] - logged[0]) / 1e9 / rate) <= 3.0, out


# --- 2. controller regression -------------------------------------------------------------

def test_recorded_inputs_drive_a_new_controller(recorded, ros_env, ns, collector_factory):
    """Replay reference + measured_joint_states into p_controller with kp=20: its output is
    the engine's PController(kp=20) on the same inputs, and differs from the recording."""
    bag = _messages(recorded, ['/reference', '/measured_joint_states', '/controller_command'])
    with BagReader(recorded) as reader:
        config = embedded_config(reader.custom_data)
    assert config is not None
    collector = collector_factory({'/controller_command': 'sensor_msgs/msg/JointState'})
    controller = _start([exe('p_controller'), *in_ns(ns), '--ros-args', '-p', 'kp:=20.0'],
                        ros_env)
    try:
        sub = collector.subs['/controller_command']
        collector.spin_until(lambda: sub.get_publisher_count() >= 1, 'p_controller')
        # p_controller's own side of discovery is not visible here: if its (transient-local)
        # subscriptions match after the first messages, replay's history (the whole topic)
        # repairs them
        proc = _replay(recorded, ['--topics', 'reference', '/measured_joint_states',
                                  '--rate', '5', '--wait-for-subscribers', '1'], ros_env, ns)
        ticks = len(bag['/reference'])
        collector.spin_until(lambda: len(collector.got['/controller_command']) >= ticks,
                             'controller_command', proc)
        _finish(proc)
    finally:
        _stop(controller)
    assert controller.returncode == 0
    block = PController({**config[P_CONTROLLER], 'kp': 20.0})
    measured = {decode_joint_state(d).stamp_ns: decode_joint_state(d).position[0]
                for _, d in bag['/measured_joint_states']}
    reference = [decode_joint_state(d) for _, d in bag['/reference']]
    expected = {r.stamp_ns: block.command(r.position[0], measured[r.stamp_ns])
                for r in reference}
    got = [decode_joint_state(d) for d in collector.data('/controller_command')]
    assert [g.stamp_ns for g in got] == [r.stamp_ns for r in reference]
    for g in got:
        assert abs(g.effort[0] - expected[g.stamp_ns]) <= 1e-12, g.stamp_ns
    old = {decode_joint_state(d).stamp_ns: decode_joint_state(d).effort[0]
           for _, d in bag['/controller_command']}
    assert max(abs(g.effort[0] - old[g.stamp_ns]) for g in got) > 1e-3  # kp 10 -> 20


# --- 3. --topics, --loop, --clock ----------------------------------------------------------

def test_topic_selection_and_clock(recorded, ros_env, ns, collector_factory):
    bag = _messages(recorded)
    collector = collector_factory({'/reference': 'sensor_msgs/msg/JointState',
                                   '/joint_states': 'sensor_msgs/msg/JointState',
                                   '/clock': 'rosgraph_msgs/msg/Clock'})
    # /joint_states is subscribed but not selected: nobody publishes it
    proc = _replay(recorded, ['--topics', 'reference', '--clock', '--rate', '10',
                              *paused()], ros_env, ns)
    collector.resume(proc, ['/reference', '/clock'])
    times = sorted({t for msgs in bag.values() for t, _ in msgs})
    collector.spin_until(lambda: len(collector.got['/reference']) == len(bag['/reference'])
                         and len(collector.got['/clock']) == len(times), 'reference', proc)
    out, _ = _finish(proc)
    assert f'published {len(bag["/reference"])} messages of 1 topic(s)' in out
    assert collector.data('/reference') == [d for _, d in bag['/reference']]
    assert [decode_clock(d) for d in collector.data('/clock')] == times
    assert collector.got['/joint_states'] == []
    assert collector.subs['/joint_states'].get_publisher_count() == 0


def test_loop_plays_again_until_interrupted(recorded, ros_env, ns, collector_factory):
    recorded_ref = [d for _, d in _messages(recorded, ['/reference'])['/reference']]
    collector = collector_factory({'/reference': 'sensor_msgs/msg/JointState'})
    # rate 5: a pass (1001 messages) takes 0.2 s and replay keeps one pass, so the test node
    # may lag that long (at rate 20, 50 ms, one message of the 2nd pass was lost once)
    proc = _replay(recorded, ['--topics', '/reference', '--loop', '--rate', '5',
                              *paused()], ros_env, ns)
    try:
        collector.resume(proc)
        again, _ = collector.call_resume(proc)               # answered while it plays
        assert (again.success, again.message) == (False, 'already playing')
        collector.spin_until(lambda: len(collector.got['/reference'])
                             >= 2 * len(recorded_ref) + 10, 'two passes', proc)
    finally:
        proc.send_signal(signal.SIGINT)
    out, err = _finish(proc, timeout=10)
    assert 'Traceback' not in err
    got = collector.data('/reference')
    n = len(recorded_ref)
    assert got[:2 * n] == recorded_ref * 2
    assert got[2 * n:] == recorded_ref[:len(got) - 2 * n]
    assert 'complete pass(es)' in out


def test_ctrl_c_while_paused(recorded, ros_env, ns):
    """--start-paused: Ctrl-C before ~/resume ends replay cleanly, nothing published."""
    proc = _replay(recorded, ['--start-paused'], ros_env, ns)
    try:
        assert proc.stdout.readline().startswith(f'replay: paused; call {ns}/replay/resume')
    finally:
        proc.send_signal(signal.SIGINT)
    out, err = _finish(proc, timeout=10)
    assert err == ''
    assert 'published 0 messages' in out and '(0 complete pass(es)' in out


# --- 4. broken bags ------------------------------------------------------------------------

def _write_non_ros2(path: Path, *, schema: bool) -> Path:
    with open(path, 'wb') as f:
        writer = McapWriter(f)
        writer.start(profile='' if schema else 'ros2', library='test')
        if schema:
            sid = writer.register_schema('Thing', 'jsonschema', b'{}')
            channel = writer.register_channel('/thing', 'json', sid)
            writer.add_message(channel, 1, b'{}', 1)
        else:
            channel = writer.register_channel('/raw', 'cdr', 0)
            writer.add_message(channel, 1, b'\x00\x01\x00\x00', 1)
        writer.finish()
    return path


def _broken_bags(recorded: Path, tmp: Path) -> dict[str, Path]:
    mcap = recorded / 'linear_0.mcap'
    good = mcap.read_bytes()
    with open(mcap, 'rb') as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    zeroed = bytearray(good)
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    zeroed[middle:middle + 64] = bytes(64)
    cases = {'missing': tmp / 'no_such_bag', 'empty_dir': tmp / 'empty_dir'}
    cases['empty_dir'].mkdir()
    for name, data in (('garbage.mcap', os.urandom(4096)), ('text.mcap', b'hello\n' * 99),
                       ('empty.mcap', b''), ('header_cut.mcap', good[:12]),
                       ('no_messages.mcap', good[:200]), ('zeroed.mcap', bytes(zeroed)),
                       ('spliced.mcap', good[:len(good) // 2] + good[-8:])):
        cases[name] = tmp / name
        cases[name].write_bytes(data)
    cases['json.mcap'] = _write_non_ros2(tmp / 'json.mcap', schema=True)
    cases['no_schema.mcap'] = _write_non_ros2(tmp / 'no_schema.mcap', schema=False)
    bad_meta = tmp / 'bad_meta'
    bad_meta.mkdir()
    (bad_meta / 'bad_meta_0.mcap').write_bytes(good)
    (bad_meta / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed\n')
    cases['bad_meta'] = bad_meta
    return cases


def test_broken_bags_fail_with_one_line(recorded, ros_env, tmp_path):
    cases = _broken_bags(recorded, tmp_path)
    procs = {name: _replay(path, [], ros_env) for name, path in cases.items()}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=TIMEOUT_S)
        lines = err.splitlines()
        assert proc.returncode == 1, (name, err)
        assert len(lines) == 1 and 'Traceback' not in err, (name, err)
        assert lines[0].startswith('replay: ') and str(cases[name]) in lines[0], (name, err)
        assert out == '', name


def test_bad_command_lines(recorded, ros_env, ns):
    mcap = recorded / f'{recorded.name}_0.mcap'
    cases = ((['--topics', 'nope'], 1, f'replay: {mcap}: no topic /nope'),
             (['--topics', 'reference', '--wait-for-subscribers', '1', '--wait-timeout', '0.2',
               *in_ns(ns)], 1, f'waiting for 1 subscriber(s) on {ns}/reference'),
             (['--remap', 'nope:=x'], 1, f'replay: {mcap}: --remap: no topic /nope'),
             (['--remap', 'reference'], 1, 'expected FROM:=TO'),
             (['--rate', '0'], 2, '--rate'),
             (['--wait-timeout', '-1'], 2, "--wait-timeout: '-1' is not a finite number >= 0"),
             (['--wait-timeout', 'nan'], 2, "'nan' is not a finite number >= 0"),
             (['--topics', '/clock', '--clock'], 1,
              f'replay: {mcap}: --topics /clock with --clock: --clock replaces the recorded'),
             (['--ros-args', '-r', 'bad'], 2, 'bad ROS arguments'))
    procs = [_replay(recorded, args, ros_env) for args, _, _ in cases]
    for proc, (args, code, text) in zip(procs, cases):
        _, err = proc.communicate(timeout=TIMEOUT_S)
        assert proc.returncode == code, (args, err)
        assert text in err and 'Traceback' not in err, (args, err)


def test_unfinished_bag_replays_what_it_holds(recorded, ros_env, ns, tmp_path,
                                              collector_factory):
    cut = tmp_path / 'cut.mcap'
    good = (recorded / 'linear_0.mcap').read_bytes()
    cut.write_bytes(good[:len(good) // 2])
    with BagReader(cut) as reader:
        held = [m.data for m in reader.messages(['/joint_states'])]
    assert 0 < len(held) < 1001
    collector = collector_factory({'/joint_states': 'sensor_msgs/msg/JointState'})
    proc = _replay(cut, ['--topics', 'joint_states', '--rate', '10', *paused()],
                   ros_env, ns)
    collector.resume(proc)
    collector.spin_until(lambda: len(collector.got['/joint_states']) == len(held), 'prefix',
                         proc)
    _, err = _finish(proc)
    assert collector.data('/joint_states') == held
    assert err.count('\n') == 1 and 'warning' in err and str(cut) in err


# --- 5. a foreign bag ----------------------------------------------------------------------

def test_foreign_mcap_ros2_bag_replays(ros_env, ns, tmp_path, collector_factory):
    path = tmp_path / 'foreign.mcap'
    with open(path, 'wb') as f:
        writer = Ros2Writer(f)
        joint = writer.register_msgdef('sensor_msgs/msg/JointState',
                                       message_definition('sensor_msgs/msg/JointState'))
        note = writer.register_msgdef('std_msgs/msg/String', 'string data')
        for k in range(100):
            t = 5 * 10**9 + k * 2 * 10**6
            stamp = {'sec': t // 10**9, 'nanosec': t % 10**9}
            writer.write_message('/elbow/joint_states', joint, {
                'header': {'stamp': stamp, 'frame_id': 'base'}, 'name': ['elbow'],
                'position': [0.01 * k], 'velocity': [1.0], 'effort': []}, log_time=t)
            if k % 10 == 0:
                writer.write_message('/note', note, {'data': 'x' * (k // 10)}, log_time=t)
        writer.finish()
    bag = _messages(path)
    recorded = [d for _, d in bag['/elbow/joint_states']]
    collector = collector_factory({'/wrist/joint_states': 'sensor_msgs/msg/JointState',
                                   '/note': 'std_msgs/msg/String'})
    proc = _replay(path, ['--rate', '4', '--remap', 'elbow/joint_states:=wrist/joint_states',
                          *paused()], ros_env, ns)
    collector.resume(proc)
    collector.spin_until(lambda: len(collector.got['/wrist/joint_states']) == 100
                         and len(collector.got['/note']) == 10, 'foreign', proc)
    _finish(proc)
    assert collector.data('/wrist/joint_states') == recorded
    notes = [d for _, d in bag['/note']]                     # unpadded CDR from mcap_ros2
    assert collector.data('/note') == [on_wire(d) for d in notes] != notes
    assert [decode_joint_state(d).position[0] for d in recorded] == [0.01 * k
                                                                     for k in range(100)]


def test_namespace_and_ros_remap(recorded, ros_env, ns, collector_factory):
    """``-r __ns:=NS`` pushes the recorded topics into NS; ``-r FROM:=TO`` renames."""
    n = len(_messages(recorded, ['/reference'])['/reference'])
    collector = collector_factory({'/reference': 'sensor_msgs/msg/JointState',
                                   '/measured': 'sensor_msgs/msg/JointState'})
    proc = _replay(recorded, ['--topics', 'reference', 'measured_joint_states', '--rate',
                              '10', *paused(), '--ros-args', '-r', f'__ns:={ns}', '-r',
                              'measured_joint_states:=measured'], ros_env)
    collector.resume(proc)
    collector.spin_until(lambda: len(collector.got['/reference']) == n
                         and len(collector.got['/measured']) == n, 'namespaced', proc)
    _finish(proc)
    recorded_data = _messages(recorded, ['/reference', '/measured_joint_states'])
    assert collector.data('/reference') == [d for _, d in recorded_data['/reference']]
    assert collector.data('/measured') == [d for _, d in recorded_data['/measured_joint_states']]


# --- pure helpers --------------------------------------------------------------------------

def test_helpers(recorded):
    with BagReader(recorded) as reader:
        topics = reader.topics
        assert '/clock' not in select_topics(topics, None, clock=False)
        assert '/parameter_events' not in select_topics(topics, None, clock=False)
        assert '/disturbance' not in select_topics(topics, None, clock=False)  # no messages
        assert select_topics(topics, ['clock', '/reference'], clock=True) == ['/reference']
        with pytest.raises(ReplayError, match='no topic /nope'):
            select_topics(topics, ['nope'], clock=False)
        plan = plan_replay(reader, topics=['reference'], rate=4.0)
        assert plan.messages == 1001 and plan.span_s == 1.0 and plan.read_topics == {
            '/reference'}
        assert plan.topics['/reference'].qos == QosProfile()     # the loop QoS, as recorded
    assert publish_name('/reference', {}) == 'reference'
    assert publish_name('/clock', {}) == '/clock'
    assert publish_name('/a', parse_remaps(['a:=/b'])) == '/b'
    with pytest.raises(ReplayError):
        parse_remaps(['a:='])
    with pytest.raises(ReplayError, match='not installed'):
        message_class('no_such_pkg/msg/Thing')
    with pytest.raises(ReplayError, match='is not pkg/msg/Type'):
        message_class('os/path/Thing')                        # only msg modules
    assert message_class('sensor_msgs/JointState').__name__ == 'JointState'
    assert offered_qos('') is None and offered_qos('{not: a list}') is None
    qos = rclpy_qos(QosProfile(reliability='best_effort', durability='volatile', depth=7,
                               lifespan_ns=5 * 10**8))
    assert (qos.reliability, qos.durability, qos.depth) == (
        ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE, 7)
    assert qos.lifespan.nanoseconds == 5 * 10**8
    assert rclpy_qos(QosProfile(liveliness='manual_by_node')).liveliness == \
        rclpy_qos(None).liveliness                            # not in rclpy: the loop QoS
    # reliable keep-last: history deep enough for the whole topic, up to MAX_HISTORY
    assert [rclpy_qos(None, keep=n).depth for n in (10, 1001, 10**9)] == [1000, 1001,
                                                                          MAX_HISTORY]
    assert rclpy_qos(QosProfile(depth=2000), keep=1001).depth == 2000
    assert rclpy_qos(QosProfile(reliability='best_effort', depth=7), keep=1001).depth == 7
    assert rclpy_qos(QosProfile(history='keep_all', depth=0), keep=1001).history == \
        HistoryPolicy.KEEP_ALL
    assert rclpy_qos(None).depth == 1000                     # the shared LOOP_QOS unchanged
    assert split_ros_args(['b', '--remap', 'a:=b', '--ros-args', '-r', 'x:=y', '--', '--loop',
                           '--ros-args', '-p', 'p:=1']) == (
        ['b', '--remap', 'a:=b', '--loop'],
        ['--ros-args', '-r', 'x:=y', '--', '--ros-args', '-p', 'p:=1'])
    schedule = Schedule(2.0, 1000, 10**9)
    assert schedule.due_ns(10**9) == 1000 and schedule.due_ns(2 * 10**9) == 1000 + 5 * 10**8


def test_a_bag_cannot_make_replay_import_other_code(tmp_path, monkeypatch):
    """A type name from a bag names an installed package that is not a rosidl interface
    package (it has msg/__init__.py, but not rosidl's): refused in one line, and the package
    is never imported (its code would write a file)."""
    marker = tmp_path / 'ran'
    package = tmp_path / 'site' / 'evil_pkg'
    (package / 'msg').mkdir(parents=True)
    (package / '__init__.py').write_text(f'open({str(marker)!r}, "w").close()\n')
    (package / 'msg' / '__init__.py').write_text('Thing = object\n')
    monkeypatch.syspath_prepend(str(tmp_path / 'site'))
    with pytest.raises(ReplayError, match='no rosidl-generated evil_pkg.msg.Thing'):
        message_class('evil_pkg/msg/Thing')
    assert not marker.exists()
