"""The floor of the lockstep node graph: its topology with no model work (``servo_benchmark``).

One lockstep tick of the graph is a fixed set of messages, read here from the node classes
(:func:`loop_topology`): the plant publishes ``/clock``, ``joint_states`` and ``motor_state``;
each block node waits for all its inputs of the tick and publishes one output; the recorder
subscribes to the 8 loop topics and the runner's monitor to ``joint_states``.  The critical
path is plant -> encoder -> p_controller -> lead_compensator -> friction_compensator -> plant
(5 hops); step_reference (a parallel 2-hop branch into p_controller), the second input of
friction_compensator and the recorder/monitor are fan-out.

The floor ring reproduces exactly that: the same nodes and topics (in a namespace of its own),
the same QoS (LOOP_QOS, the recorder's RECORD_QOS), raw subscriptions, the same publish path
(:func:`~servo_sim.nodes.runtime.raw_publish`), the same executor
(:func:`servo_sim.nodes.runtime.make_executor` driven by
:class:`~servo_sim.nodes.runtime.Spinner`) and pre-encoded JointState/Clock bytes of the
sizes the real nodes publish.  A node publishes when it has one message of each input (one
tick in flight at a time, as in lockstep); nothing is decoded, computed or written.  With
one process per node the ring is placed on the CPUs as the runner places the graph
(``affinity='auto'``: :func:`servo_sim.cli.experiment.cpu_affinity`), or not at all.
``python -m servo_sim.cli.bench_ring ROLE --ticks N --namespace NS`` is one ring node in a
process of its own.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from servo_sim.cli.experiment import (check_affinity, cpu_affinity, pdeathsig, pin_processes,
                                      PINNING_MODES, stop_processes)
from servo_sim.core.cdr import encode_clock, encode_joint_state
from servo_sim.params import PLANT, RECORDER

MONITOR = 'monitor'
CONNECT_TIMEOUT_S = 60.0
STALL_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 5.0

#: Topology of one node: its input topics and output topics.
Topology = Mapping[str, tuple[tuple[str, ...], tuple[str, ...]]]


def loop_topology() -> dict[str, tuple[tuple[str, ...], tuple[str, ...]]]:
    """node -> (inputs, outputs) of one lockstep tick, from the node classes.

    The plant's topics are fixed in :class:`servo_sim.nodes.plant.PlantNode` (``/clock``,
    ``joint_states``, ``motor_state`` out, ``drive_command`` in); the block nodes declare
    ``inputs``/``output``; the recorder subscribes to ``LOOP_TOPICS``; the experiment runner's
    monitor subscribes to ``joint_states``.
    """
    from servo_sim.nodes.encoder import EncoderNode
    from servo_sim.nodes.friction_compensator import FrictionCompensatorNode
    from servo_sim.nodes.lead_compensator import LeadCompensatorNode
    from servo_sim.nodes.p_controller import PControllerNode
    from servo_sim.nodes.recorder import LOOP_TOPICS
    from servo_sim.nodes.step_reference import StepReferenceNode
    topo: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
        PLANT: (('drive_command',), ('/clock', 'joint_states', 'motor_state'))}
    for cls in (EncoderNode, StepReferenceNode, PControllerNode, LeadCompensatorNode,
                FrictionCompensatorNode):
        topo[cls.schema_node] = (tuple(cls.inputs), (cls.output,))
    topo[RECORDER] = (tuple(topic for topic, _, _ in LOOP_TOPICS), ())
    topo[MONITOR] = (('joint_states',), ())
    return topo


@dataclass(frozen=True)
class HopCount:
    """Messages of one lockstep tick."""

    publishes: int           #: messages published (one per loop topic)
    deliveries: int          #: (message, subscription) pairs, recorder and monitor included
    loop_deliveries: int     #: deliveries to the loop nodes only
    critical_path: tuple[str, ...]  #: the longest chain plant -> ... -> plant

    @property
    def critical_hops(self) -> int:
        """Serial hops of one tick."""
        return len(self.critical_path) - 1


def count_hops(topo: Topology | None = None) -> HopCount:
    """Count the messages of one tick and find the critical path of ``topo``."""
    topo = loop_topology() if topo is None else topo
    publisher = {out: node for node, (_, outs) in topo.items() for out in outs}
    sinks = (RECORDER, MONITOR)

    def longest(node: str) -> tuple[str, ...]:
        """Longest chain from the plant's outputs to ``node`` (inputs are a DAG per tick)."""
        if node == PLANT:
            return (PLANT,)
        best: tuple[str, ...] = ()
        for topic in topo[node][0]:
            chain = longest(publisher[topic])
            if len(chain) > len(best):
                best = chain
        return best + (node,)

    path = longest(publisher['drive_command']) + (PLANT,)
    deliveries = sum(len(inputs) for inputs, _ in topo.values())
    loop = sum(len(inputs) for node, (inputs, _) in topo.items() if node not in sinks)
    return HopCount(publishes=len(publisher), deliveries=deliveries, loop_deliveries=loop,
                    critical_path=path)


def payloads() -> dict[str, bytes]:
    """Serialized messages of the shapes the real nodes publish, one per loop topic."""
    names = ('joint1',)
    state = encode_joint_state(stamp_ns=1_234_000_000, names=names, position=(0.5,),
                               velocity=(0.25,))
    command = encode_joint_state(stamp_ns=1_234_000_000, names=names, position=(),
                                 effort=(3.0,))
    return {
        '/clock': encode_clock(1_234_000_000),
        'joint_states': state,
        'motor_state': encode_joint_state(stamp_ns=1_234_000_000, names=names,
                                          position=(50.0,), velocity=(25.0,), effort=(1.5,)),
        'reference': encode_joint_state(stamp_ns=1_234_000_000, names=names, position=(1.0,)),
        'measured_joint_states': state,
        'controller_command': command,
        'lead_command': command,
        'drive_command': command,
    }


def _topic(name: str, namespace: str) -> str:
    """Topic name in the ring's namespace (``/clock`` becomes ``<ns>/clock``)."""
    return f'{namespace}/{name.lstrip("/")}' if namespace else name


def make_ring_node(role: str, *, ticks: int, namespace: str, topo: Topology | None = None,
                   on_tick: Callable[[int], None] | None = None) -> Any:
    """One node of the floor ring (an rclpy Node; rclpy must be initialised).

    ``plant`` publishes tick 0 on its ``~/start`` service (std_srvs/Trigger) and tick k+1 on
    each ``drive_command``, ``ticks`` times; a block role forwards once per tick; the sinks
    count.  ``on_tick(count)`` is called on each message of a sink's first input.
    """
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from servo_sim.nodes.runtime import LOOP_QOS, raw_publish, RECORD_QOS
    topo = loop_topology() if topo is None else topo
    inputs, outputs = topo[role]
    data = payloads()

    class RingNode(Node):
        """A ring node: forwards pre-encoded bytes; no decoding, no model."""

        def __init__(self) -> None:
            super().__init__(f'ring_{role}', namespace=namespace or None)
            self.count = 0
            self.k = 0
            self.started = False
            self._got = 0
            self._needed = len(inputs)
            self._out = [(raw_publish(self.create_publisher(
                Clock if t == '/clock' else JointState, _topic(t, namespace), LOOP_QOS)), data[t])
                for t in outputs]
            qos = RECORD_QOS if role == RECORDER else LOOP_QOS
            callback = self._on_plant if role == PLANT else self._on_input
            self._subs = [self.create_subscription(
                Clock if t == '/clock' else JointState, _topic(t, namespace),
                self._on_first if (i == 0 and on_tick) else callback, qos, raw=True)
                for i, t in enumerate(inputs)]
            if role == PLANT:
                self._srv = self.create_service(Trigger, '~/start', self._on_start)

        def _publish(self) -> None:
            for publish, payload in self._out:
                publish(payload)

        def _on_start(self, request: Any, response: Any) -> Any:
            response.success = not self.started
            if not self.started:
                self.started = True
                self._publish()
            return response

        def _on_plant(self, raw: bytes) -> None:
            if self.started and self.k < ticks:
                self.k += 1
                self._publish()

        def _on_input(self, raw: bytes) -> None:
            self._got += 1
            if self._got == self._needed:
                self._got = 0
                self.count += 1
                if self._out:
                    self._publish()

        def _on_first(self, raw: bytes) -> None:
            self._on_input(raw)
            on_tick(self.count)  # type: ignore[misc]

    return RingNode()


def process_cpu_s(pid: int) -> float:
    """CPU time (user + system) [s] a live process has used so far (/proc/PID/stat)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class CpuWatch(threading.Thread):
    """CPU time of a set of processes over a loop phase, sampled from a polling thread.

    ``pids()`` names the child processes (this process is always included);
    ``started()``/``ended()`` tell the phase.  After :meth:`join`, :attr:`cpu_s` maps each
    name (``self`` for this process) to its CPU seconds in the phase; empty if it was missed.
    """

    def __init__(self, pids: Callable[[], Mapping[str, int]], started: Callable[[], Any],
                 ended: Callable[[], Any], poll_s: float = 0.002) -> None:
        super().__init__(daemon=True)
        self._pids, self._begin_fn, self._end_fn, self._poll = pids, started, ended, poll_s
        self._stop_event = threading.Event()
        self.cpu_s: dict[str, float] = {}

    def _sample(self) -> dict[str, float]:
        out = {'self': time.process_time()}
        for name, pid in self._pids().items():
            try:
                out[name] = process_cpu_s(pid)
            except (OSError, IndexError, ValueError):
                pass
        return out

    def run(self) -> None:
        while not self._begin_fn():
            if self._stop_event.wait(self._poll):
                return
        first = self._sample()
        while not self._end_fn():
            if self._stop_event.wait(self._poll):
                return
        last = self._sample()
        self.cpu_s = {name: last[name] - first[name] for name in first if name in last}

    def stop(self) -> None:
        """Stop watching (the phase did not end) and wait for the thread."""
        self._stop_event.set()
        if self.ident is not None:
            self.join(timeout=1.0)


@dataclass
class RingResult:
    """One floor-ring run: ``ticks`` lockstep ticks in ``loop_s`` wall seconds."""

    processes: bool
    ticks: int
    loop_s: float
    cpu_s: dict[str, float]  #: CPU seconds per process over the loop phase (``self`` = this)

    @property
    def ticks_per_s(self) -> float:
        """Lockstep ticks per wall-clock second of the loop phase."""
        return self.ticks / self.loop_s if self.loop_s > 0 else 0.0


class Ring:
    """Run the floor ring once: all nodes in this process, or each in its own process.

    ``env`` is the environment of the children (ROS_DOMAIN_ID etc.); the caller sets the same
    in ``os.environ`` before calling :meth:`run` (rclpy reads it at init).  ``affinity``
    places the children as ``experiment --affinity`` places the graph's processes
    (:func:`servo_sim.cli.experiment.cpu_affinity`).
    """

    def __init__(self, *, ticks: int, processes: bool, namespace: str,
                 env: Mapping[str, str] | None = None, affinity: str = 'auto') -> None:
        check_affinity(affinity)
        self.ticks = ticks
        self.processes = processes
        self.affinity = affinity
        self.namespace = '/' + namespace.strip('/')
        self.env = dict(os.environ if env is None else env)
        self.topo = loop_topology()
        self.procs: list[subprocess.Popen] = []
        self._logs: list[Any] = []
        self._seen = 0
        self._last_seen = time.monotonic()
        self._end = 0.0
        self._spinner: Any = None

    def _on_tick(self, count: int) -> None:
        self._seen = count
        self._last_seen = time.monotonic()
        if count == self.ticks + 1:
            self._end = self._last_seen
            self._spinner.poke()

    def run(self) -> RingResult:
        """Start, connect, run ``ticks`` ticks, stop everything; RuntimeError on failure."""
        import rclpy

        from servo_sim.nodes.runtime import frozen_heap, make_executor, release, Spinner
        rclpy.init(args=[])
        nodes: list[Any] = []
        executor = None
        watch: CpuWatch | None = None
        try:
            roles = [r for r in self.topo if r != MONITOR]
            cpus = (cpu_affinity(roles) if self.processes and self.affinity in PINNING_MODES
                    else {})
            if self.processes:
                for role in roles:
                    log = tempfile.TemporaryFile()
                    self._logs.append(log)
                    self.procs.append(subprocess.Popen(
                        [sys.executable, '-m', 'servo_sim.cli.bench_ring', role,
                         '--ticks', str(self.ticks), '--namespace', self.namespace],
                        env=self.env, stdin=subprocess.DEVNULL, stdout=log,
                        stderr=subprocess.STDOUT, preexec_fn=pdeathsig))
            else:
                nodes = [make_ring_node(r, ticks=self.ticks, namespace=self.namespace,
                                        topo=self.topo) for r in roles]
            monitor = make_ring_node(MONITOR, ticks=self.ticks, namespace=self.namespace,
                                     topo=self.topo, on_tick=self._on_tick)
            nodes.append(monitor)
            executor = make_executor()
            for node in nodes:
                executor.add_node(node)
            self._spinner = Spinner(executor, monitor, 0.05)
            self._connect(monitor)
            roles_pids = dict(zip(roles, (p.pid for p in self.procs)))
            # once connected, as the runner does
            pin_processes(roles_pids, cpus)
            start = 0.0
            watch = CpuWatch(lambda: roles_pids, lambda: start, lambda: self._end)
            watch.start()
            with frozen_heap():  # as the runner's loop phase
                self._start(monitor)
                start = time.monotonic()
                self._last_seen = start
                while not self._end:
                    self._spinner.spin()
                    if time.monotonic() - self._last_seen > STALL_TIMEOUT_S:
                        raise RuntimeError(f'floor ring stalled at tick {self._seen}')
                    self._check()
            watch.join(timeout=1.0)
            return RingResult(self.processes, self.ticks, self._end - start, watch.cpu_s)
        finally:
            if watch is not None:
                watch.stop()
            self._stop()
            release(executor, nodes)
            rclpy.try_shutdown()

    def _check(self) -> None:
        for proc, log in zip(self.procs, self._logs):
            if proc.poll() is not None:
                log.seek(0)
                tail = (log.read().decode(errors='replace').strip().splitlines()
                        or ['no output'])[-1]
                raise RuntimeError(f'ring node exited with code {proc.returncode}: {tail}')

    def _expected(self) -> dict[str, tuple[int, int]]:
        """topic -> (publishers, subscribers) once the ring is connected."""
        out: dict[str, tuple[int, int]] = {}
        for _, (inputs, outputs) in self.topo.items():
            for topic in outputs:
                pubs, subs = out.get(topic, (0, 0))
                out[topic] = (pubs + 1, subs)
            for topic in inputs:
                pubs, subs = out.get(topic, (0, 0))
                out[topic] = (pubs, subs + 1)
        return out

    def _connect(self, monitor: Any) -> None:
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        expected = self._expected()
        missing = 'nothing yet'
        while time.monotonic() < deadline:
            self._check()
            missing = ''
            for topic, (pubs, subs) in expected.items():
                name = _topic(topic, self.namespace)
                have = (monitor.count_publishers(name), monitor.count_subscribers(name))
                if have != (pubs, subs):
                    missing = f'{name}: {have[0]}/{pubs} publishers, {have[1]}/{subs} subs'
                    break
            if not missing:
                return
            self._spinner.spin()
        raise RuntimeError(f'floor ring did not connect within {CONNECT_TIMEOUT_S:g} s: '
                           f'{missing}')

    def _start(self, monitor: Any) -> None:
        from std_srvs.srv import Trigger

        from servo_sim.nodes.runtime import call_service, ServiceTimeout
        client = monitor.create_client(Trigger, f'{self.namespace}/ring_{PLANT}/start')
        try:
            call_service(client, Trigger.Request(), spin=self._spinner.spin,
                         timeout=CONNECT_TIMEOUT_S, check=self._check)
        except ServiceTimeout as err:
            raise RuntimeError(f'floor ring: cannot start: {err}') from err

    def _stop(self) -> None:
        stop_processes(self.procs, STOP_TIMEOUT_S)
        for log in self._logs:
            log.close()
        self._logs.clear()


def main(argv: list[str] | None = None) -> int:
    """One ring node in its own process (started by :class:`Ring`)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from servo_sim.nodes.runtime import frozen_heap, spin
    parser = argparse.ArgumentParser(prog='bench_ring')
    parser.add_argument('role')
    parser.add_argument('--ticks', type=int, required=True)
    parser.add_argument('--namespace', default='')
    args = parser.parse_args(argv)
    rclpy.init(args=[])
    node = None
    try:
        with frozen_heap():  # as a servo_sim node process (runtime.main_for)
            node = make_ring_node(args.role, ticks=args.ticks, namespace=args.namespace)
            spin([node])
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
