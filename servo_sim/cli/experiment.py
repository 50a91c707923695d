"""``experiment``: run one step experiment through the node graph, record it, print metrics.

    experiment PRESET|PARAMS_FILE [--out BAG_DIR] [--duration SECONDS] [--single-process]
               [--mode lockstep|realtime] [--namespace NS] [--set TICK:NODE.NAME=VALUE ...]
               [--affinity auto|pin|off] [--allow-late]
    experiment --all [--single-process] [--affinity auto|pin|off] [--allow-late] [--no-report]

Every node runs as its own process (``--single-process``: all nodes in this process with one
executor).  The runner writes the run's complete parameter file next to the bag, starts the
nodes with it, waits until the graph is connected (matched endpoints, no fixed sleeps), starts
the plant (``~/start``), shows progress, lets the recorder close the bag after the last tick,
stops every process (also on Ctrl-C or when a node dies) and prints the step metrics.
A lockstep run of separate processes pins the nodes of its critical path to one CPU and the
others to the rest once the graph is connected (:func:`cpu_affinity`, :func:`pin_process`).
A real-time run ends with the plant's verdict (did real time hold? :mod:`servo_sim.core.realtime`),
printed and stored in ``metrics.json`` and the bag.
Exit code 0 on success; 1 with a one-line reason on any failure; 3 when real time did not hold
(unless ``--allow-late``); 130 on Ctrl-C or SIGTERM; 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import copy
import ctypes
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from servo_sim.bag.metadata import METADATA_FILE
from servo_sim.bag.writer import remove_bag
from servo_sim.cli.report import (metrics_table as report_table, rejection_of, summary_lines,
                                  tracking_of, write_metrics)
from servo_sim.core.engine import duration_ticks
from servo_sim.core.metrics import StepInfo, step_metrics
from servo_sim.errors import BagExistsError, ExperimentError, ParameterError, ServoSimError
from servo_sim.paramfile import format_value, parse_value
from servo_sim.params import (EXPERIMENT, LOOP_NODES, PLANT, RECORDER, STEP_REFERENCE, Config,
                              check_combinations, model_mismatches, params_of, tick_ns)
from servo_sim.presets import PRESETS, params_file_text, read, run_nodes

#: topic -> minimum subscriptions the runner waits for (the recorder is one of them).
EXPECTED_SUBSCRIBERS = {
    'joint_states': 3, 'measured_joint_states': 3, 'reference': 2, 'controller_command': 2,
    'lead_command': 2, 'drive_command': 2, 'motor_state': 1, '/clock': 1,
}
CONNECT_TIMEOUT_S = 60.0
#: A second publisher on a loop topic (another graph in this ROS domain and namespace) that
#: is still there after this long [s] fails the run; it may be a dead run's stale endpoint.
FOREIGN_TIMEOUT_S = 5.0
#: While the loop runs, the runner looks for a second publisher this often [s].
FOREIGN_CHECK_S = 0.2
STOP_TIMEOUT_S = 5.0
DRAIN_TIMEOUT_S = 120.0
#: real time: the runner closes the recorder itself once its output has not grown for this
#: long after the last tick (a safety net: the recorder closes itself on the plant's final
#: diagnostics, stop_when_finished) [s]
DRAIN_QUIET_S = 5.0
#: The runner checks children, stalls, progress and --set changes at least this often [s].
SLICE_S = 0.05
#: ``--affinity``: ``auto`` pins a lockstep graph of separate processes (see cpu_affinity);
#: ``pin`` is the same (it once differed; scripts may name it); ``off`` leaves the processes
#: to the OS.
AFFINITY_MODES = ('auto', 'pin', 'off')
#: The ``--affinity`` modes that pin.
PINNING_MODES = ('auto', 'pin')
#: The processes ``--affinity auto`` keeps off the relay's CPU: the nodes off a lockstep
#: tick's critical path (the test suite checks this against the node classes' topology).
SIDE_NODES = frozenset((RECORDER, STEP_REFERENCE))
#: notes about a parameter file printed at most (a file of many unknown names: the rest counted)
MAX_NOTES = 10
#: Parameters only the runner sets (a --set of them is refused), and why.
RUNNER_OWNED = {
    (PLANT, 'duration'): 'from --duration; the recorder stops after that many ticks',
    (PLANT, 'autostart'): 'the plant starts when the recorder is ready',
    (PLANT, 'hold_at_tick'): 'to apply every --set exactly at its tick',
}


@dataclass(frozen=True)
class ScheduledChange:
    """``--set TICK:NODE.NAME=VALUE``: set a parameter from tick TICK on (see
    :meth:`Runner._apply_changes`)."""

    tick: int
    node: str
    name: str
    value: Any

    def __str__(self) -> str:
        return f'{self.tick}:{self.target}'

    @property
    def target(self) -> str:
        """``NODE.NAME=VALUE``, the value as a parameter file writes it (true, 20.0)."""
        return f'{self.node}.{self.name}={format_value(self.value)}'

    @classmethod
    def parse(cls, text: str) -> 'ScheduledChange':
        """Parse and validate ``TICK:NODE.NAME=VALUE`` (ParameterError if invalid)."""
        try:
            tick, rest = text.split(':', 1)
            target, value = rest.split('=', 1)
            node, name = target.split('.', 1)
            tick_number = int(tick)
            if tick_number < 0:
                raise ValueError(f'tick {tick_number} < 0')
        except ValueError as err:
            raise ParameterError(f'--set {text!r}: expected TICK:NODE.NAME=VALUE with a tick '
                                 f'>= 0') from err
        spec = params_of(node).get(name)
        if spec is None:
            raise ParameterError(f'--set {text!r}: parameter {node}.{name!r} does not exist')
        try:
            # VALUE as ``ros2 param set`` / ``-p name:=VALUE`` take it: rcl's spellings and
            # types (20 is an integer, which a double parameter refuses)
            value = spec.validate(parse_value(value), node=node, ros_typed=True,
                                  text=value.strip())
        except ParameterError as err:
            raise ParameterError(f'--set {text!r}: {err}') from err
        if spec.read_only:
            raise ParameterError(f'--set {text!r}: parameter {node}.{name!r} is read-only '
                                 f'(set it at start-up, in the parameter file)')
        return cls(tick_number, node, name, value)


def set_remote_parameter(node: Any, target: str, name: str, value: Any, *,
                         spin: Any, timeout: float = 10.0, check: Any = lambda: None,
                         clients: dict[str, Any] | None = None) -> str:
    """Set ``name`` on node ``target`` via its set_parameters service; '' or the reason.

    ``spin(wake)`` runs the caller's executor for a while, returning early once the future
    ``wake`` (when not None) is done; ``check()`` runs between (e.g. to fail when a child
    process died).  ``clients`` (target -> client) keeps the clients for later calls, which
    then skip the service's discovery; without it the client is destroyed afterwards.
    """
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    from servo_sim.nodes.runtime import call_service, ServiceTimeout
    client = clients.get(target) if clients is not None else None
    if client is None:
        client = node.create_client(SetParameters, f'{target}/set_parameters')
        if clients is not None:
            clients[target] = client
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    try:
        result = call_service(client, request, spin=spin, timeout=timeout,
                              check=check).results[0]
    except ServiceTimeout as err:
        return str(err)
    finally:
        if clients is None:
            node.destroy_client(client)
    return '' if result.successful else result.reason


@dataclass
class Result:
    """Outcome of one experiment."""

    name: str
    bag: Path
    ticks: int
    wall_s: float
    metrics: StepInfo
    trace: Any
    #: loop phase: wall time from the plant's start to the last tick's joint_states [s]
    loop_s: float = 0.0
    #: wall time from the last tick until the recorder closed the bag [s]
    drain_s: float = 0.0
    #: real time: the verdict on the run (None in lockstep, or if none was recorded)
    realtime: Any = None
    #: tracking metrics of a reference that is not a step (report.tracking_of), else None
    tracking: Any = None
    #: disturbance-rejection metrics with a generated disturbance (report.rejection_of)
    rejection: Any = None


def pdeathsig() -> None:  # pragma: no cover - runs in the child
    """Children die with the runner (no orphans even if it is SIGKILLed)."""
    try:
        ctypes.CDLL('libc.so.6').prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def pin_process(pid: int, cpus: Collection[int]) -> None:
    """Pin every thread of the live process ``pid`` to ``cpus``; best effort (Linux /proc).

    Threads it starts later inherit the CPU set of the thread that starts them, so once every
    thread is pinned the whole process stays pinned.  Two passes: a thread started during
    the first is pinned by the second.  A thread or process that is gone is skipped.
    """
    for _ in range(2):
        try:
            tids = [int(task.name) for task in Path(f'/proc/{pid}/task').iterdir()]
        except OSError:
            return
        for tid in tids:
            try:
                os.sched_setaffinity(tid, cpus)
            except OSError:
                pass  # the thread ended, or a CPU went away (cpuset changed)


def pin_processes(pids: Mapping[str, int], plan: Mapping[str, Collection[int]]) -> None:
    """:func:`pin_process` every process of ``pids`` (name -> pid) that ``plan`` names.

    Only the CPU set changes: the threads keep their scheduling policy.  The middleware's
    timed-event threads (``dds.ev.N``: heartbeats, repairs of lost samples) must not be
    starved: a lockstep run waits for every repair.
    """
    for name, cpus in plan.items():
        if name in pids:
            pin_process(pids[name], cpus)


def check_affinity(affinity: str) -> None:
    """Raise ExperimentError unless ``affinity`` is one of AFFINITY_MODES."""
    if affinity not in AFFINITY_MODES:
        raise ExperimentError(f'--affinity must be one of {", ".join(AFFINITY_MODES)}, '
                              f'not {affinity!r}')


def cpu_affinity(names: Iterable[str], *, cpus: Collection[int] | None = None
                 ) -> dict[str, frozenset[int]]:
    """CPU sets of a lockstep graph's processes (``--affinity auto``); {} = no pinning.

    A lockstep tick is a relay along its critical path (plant -> encoder -> p_controller ->
    lead_compensator -> friction_compensator -> plant): one node at a time computes and hands
    its message to the next.  A hand-over between processes on one CPU is a context switch;
    between two CPUs it also wakes the other CPU, which costs more CPU time than the node's
    own work (``servo_benchmark`` measures both placements side by side).  So the relay
    nodes share the last allowed CPU, and the nodes beside the relay (:data:`SIDE_NODES`:
    the recorder, which only listens, and step_reference, which feeds p_controller from the
    side) get the others.  With fewer than two allowed
    CPUs (``cpus``, default this process's) nothing is pinned.  Real time is not pinned: at
    1 kHz the relay nodes alone need 0.9-1.2 ms of CPU per 1-ms period here, no slack for a
    one-period deadline.  Nor is anything on an OS without ``sched_setaffinity``.
    """
    if cpus is None and not hasattr(os, 'sched_getaffinity'):
        return {}  # no CPU affinity on this OS
    allowed = sorted(os.sched_getaffinity(0) if cpus is None else cpus)
    if len(allowed) < 2:
        return {}
    relay, side = frozenset(allowed[-1:]), frozenset(allowed[:-1])
    return {name: side if name in SIDE_NODES else relay for name in names}


def stop_processes(procs: Any, timeout: float = STOP_TIMEOUT_S) -> None:
    """SIGINT every live process, SIGKILL what has not exited after ``timeout`` [s]."""
    alive = [p for p in procs if p.poll() is None]
    for proc in alive:
        proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + timeout
    for proc in alive:
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def executable(name: str) -> list[str]:
    """Command line of a servo_sim executable (next to this Python, else on PATH)."""
    here = Path(sys.executable).parent / name
    if here.exists():
        return [str(here)]
    found = shutil.which(name)
    if found:
        return [found]
    package = 'cli' if name in ('experiment', 'report', 'reindex', 'verify') else 'nodes'
    return [sys.executable, '-m', f'servo_sim.{package}.{name}']


def parse_node_command(text: str) -> tuple[str, list[str]]:
    """``NAME=COMMAND`` of ``--node`` -> (node name, command line split as a shell would);
    ExperimentError naming what is wrong."""
    name, sep, command = text.partition('=')
    name = name.strip()
    if not sep or not name or not command.strip():
        raise ExperimentError(f'--node {text!r}: expected NAME=COMMAND, e.g. '
                              f'p_controller="python3 examples/pid_controller.py"')
    try:
        words = shlex.split(command)
    except ValueError as err:
        raise ExperimentError(f'--node {text!r}: cannot split the command: {err}') from err
    return name, words


def check_commands(commands: Mapping[str, Sequence[str]], *, single_process: bool) -> None:
    """ExperimentError unless every replaced node is a loop node of the graph (not the
    recorder: the runner checks the bag it writes) and the run has separate processes."""
    for name, words in commands.items():
        if name not in LOOP_NODES:
            raise ExperimentError(f'--node {name}=...: {name!r} is not a loop node of the '
                                  f'graph; expected one of {", ".join(LOOP_NODES)}')
        if single_process:
            raise ExperimentError(f'--node {name}=...: a node of your own runs as a process '
                                  f'of its own; leave out --single-process')
        if not shutil.which(words[0]) and not Path(words[0]).is_file():
            raise ExperimentError(f'--node {name}={shlex.join(words)}: {words[0]!r} is not '
                                  f'an executable on PATH or a file')


def default_bag_dir(name: str, namespace: str = '') -> Path:
    """``bags/<name>``, or ``bags/<ns>/<name>`` for a graph in a namespace (two graphs in
    two namespaces do not write one bag)."""
    ns = namespace.strip('/')
    return Path('bags', *ns.split('/'), name) if ns else Path('bags') / name


def graph_namespace(namespace: str) -> str:
    """``/ns`` of ``--namespace ns`` ('' for none); ExperimentError if ROS refuses it."""
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    if ns:
        from rclpy.exceptions import NameValidationException
        from rclpy.validate_namespace import validate_namespace
        try:
            validate_namespace(ns)
        except NameValidationException as err:  # its text ends in a caret diagram
            reason = str(err).splitlines()[0].rstrip(': ')
            raise ExperimentError(f'--namespace {namespace!r}: {reason}') from err
    return ns


def run_duration(config: Config, duration: Any = None) -> float:
    """The run's sim time [s]: ``duration`` (default: the experiment's), a finite number of
    seconds holding at least one tick (5 is 5.0: the nodes declare a double)."""
    duration = config[EXPERIMENT]['duration'] if duration is None else duration
    if (isinstance(duration, bool) or not isinstance(duration, (int, float))
            or not 0 < duration < math.inf):
        raise ExperimentError(f'--duration must be a finite number > 0 s, not {duration!r}')
    ts_s = tick_ns(config[PLANT]['rate_hz']) * 1e-9
    if round(duration / ts_s) < 1:
        raise ExperimentError(f'--duration {duration!r} s is less than one tick '
                              f'({ts_s:g} s)')
    return float(duration)


def run_config(config: Config, *, name: str, out: Path, duration: float,
               mode: str | None = None) -> Config:
    """The configuration the nodes of a run get: duration, no autostart, no hold (the runner
    sets ``hold_at_tick`` at run time, so a run file never holds a plant by itself),
    recorder output."""
    run = copy.deepcopy(config)
    run[EXPERIMENT]['duration'] = duration
    run[PLANT]['duration'] = duration
    run[PLANT]['autostart'] = False
    run[PLANT]['hold_at_tick'] = 0
    if mode:
        for node in LOOP_NODES:
            run[node]['mode'] = mode
        try:
            check_combinations(run)
        except ParameterError as err:
            raise ExperimentError(f'--mode {mode}: {err}') from err
    # lockstep: the recorder closes itself once it holds every tick; real time (where a
    # loaded node may skip ticks): once it has the plant's final diagnostics (its verdict)
    # and the loop has been quiet for a second, as in the launch file (stop_when_finished);
    # the runner closes it itself only if that does not happen (see Runner._wait_done)
    lockstep = run[PLANT]['mode'] == 'lockstep'
    run[RECORDER].update(output=str(out),
                         stop_after_ticks=duration_ticks(run) + 1 if lockstep else 0,
                         stop_when_finished=not lockstep,
                         config_file=str(out / 'params.yaml'), preset=name)
    return run


def write_run_file(run: Config, *, name: str, by: str = 'experiment') -> Path:
    """Write ``run`` (see :func:`run_config`) as the parameter file every node gets, into its
    bag directory; return the path.  ExperimentError if it cannot be written."""
    path = Path(run[RECORDER]['config_file'])
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f'# servo_sim run file of {name!r} ({by}): every parameter of every '
                        f'node\n' + params_file_text(run))
    except OSError as err:
        raise ExperimentError(f'{path.parent}: cannot write the bag directory: '
                              f'{err.strerror or err}') from err
    return path


class Runner:
    """Runs one experiment; see the module docstring."""

    def __init__(self, *, name: str, config: Config, out: Path, duration: float | None = None,
                 single_process: bool = False, mode: str | None = None,
                 namespace: str = '', changes: tuple[ScheduledChange, ...] = (),
                 progress: bool | None = None, drain_timeout: float = DRAIN_TIMEOUT_S,
                 affinity: str = 'auto', overwrite: bool = False,
                 commands: Mapping[str, Sequence[str]] | None = None) -> None:
        check_affinity(affinity)
        #: node -> the command line that replaces its executable (``--node NAME=COMMAND``)
        self.commands = {name: list(cmd) for name, cmd in (commands or {}).items()}
        check_commands(self.commands, single_process=single_process)
        if not overwrite:
            remove_bag(out, overwrite=False)   # BagExistsError before anything starts
        self.name = name
        self.drain_timeout = drain_timeout
        self.namespace = graph_namespace(namespace)
        self.changes = sorted(changes, key=lambda c: c.tick)
        self.applied: list[tuple[int, ScheduledChange]] = []
        self._spinner: Any = None  # servo_sim.nodes.runtime.Spinner on the monitor node
        self._stop: Any = lambda: False
        self._check: Any = lambda: None  # raises if a node process died (separate processes)
        self.out = out
        self.overwrite = overwrite
        self.config = run_config(config, name=name, out=out,
                                 duration=run_duration(config, duration), mode=mode)
        self.ts_ns = tick_ns(self.config[PLANT]['rate_hz'])
        self.ticks = duration_ticks(self.config)
        self.lockstep = self.config[PLANT]['mode'] == 'lockstep'
        for change in self.changes:
            if change.tick > self.ticks:
                raise ExperimentError(f'--set {change}: tick {change.tick} is after the '
                                      f"run's last tick {self.ticks}")
            if change.node not in run_nodes():
                raise ExperimentError(f'--set {change}: {change.node} is not a node of the '
                                      f'graph (one of {", ".join(run_nodes())})')
            owned = RUNNER_OWNED.get((change.node, change.name))
            if owned:
                raise ExperimentError(f'--set {change}: the runner sets {change.node}.'
                                      f'{change.name} itself ({owned})')
        self.held_tick: int | None = None  # the tick the plant says it holds (lockstep)
        self._holding = 0  # the tick the runner asked the plant to hold (0: none)
        self._clients: dict[str, Any] = {}  # set_parameters clients, by target node
        self.single_process = single_process
        #: process name -> CPU set the runner pins it to ({}: none; see cpu_affinity)
        self.cpus = (cpu_affinity(run_nodes()) if affinity in PINNING_MODES and self.lockstep
                     and not single_process else {})
        self.progress = sys.stderr.isatty() if progress is None else progress
        self.stall_s = self.config[PLANT]['stall_timeout']
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.last_stamp = -1
        self.recorder_ready = False
        self._last_progress = time.monotonic()
        self._loop_start = self._loop_end = self._done_at = 0.0
        self._verdict_json = ''  # real time: the plant's verdict, as its diagnostics say

    # -- public ---------------------------------------------------------------------------
    def run(self) -> Result:
        """Run, record and evaluate; raises ExperimentError with a one-line reason
        (BagExistsError if ``out`` holds a bag and ``overwrite`` is false)."""
        remove_bag(self.out, overwrite=self.overwrite)
        params = write_run_file(self.config, name=self.name)
        start = time.monotonic()
        if self.single_process:
            self._run_in_process(params)
        else:
            self._run_processes(params)
        wall = time.monotonic() - start
        return self._evaluate(wall)

    # -- separate processes ------------------------------------------------------------------
    def _run_processes(self, params: Path) -> None:
        import rclpy
        from servo_sim.nodes.runtime import frozen_heap, init, make_executor, release, Spinner
        logdir = Path(tempfile.mkdtemp(prefix='servo_sim_logs_'))
        self._stop = init([])
        node = executor = None
        try:
            node = self._monitor_node(rclpy)
            for name in run_nodes():
                log = logdir / f'{name}.log'
                self.logs[name] = log
                with open(log, 'wb') as fh:
                    self.procs[name] = subprocess.Popen(
                        (self.commands.get(name) or executable(name)) + self._ros_args(params),
                        stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                        preexec_fn=pdeathsig)
            executor = make_executor()
            executor.add_node(node)
            self._spinner = Spinner(executor, node, SLICE_S)
            self._check = lambda: self._check_children(done_ok=True)
            self._connect(node, self._check_children)
            # pinned once connected: the processes start up on every CPU, the loop runs on one
            pids = {name: proc.pid for name, proc in self.procs.items()}
            pin_processes(pids, self.cpus)
            self._apply_changes(node, before_start=True)
            mcap = self.out / f'{self.out.name}_0.mcap'
            with frozen_heap():
                self._start_plant(node)
                self._loop_start = time.monotonic()
                self._wait_done(node, lambda: self._check_children(done_ok=True),
                                lambda: self.procs[RECORDER].poll() is not None,
                                drained=lambda: mcap.stat().st_size if mcap.exists() else 0,
                                close=lambda: self.procs[RECORDER].send_signal(signal.SIGINT))
            if self.cpus:  # the loop is over: shut down on every CPU
                pin_processes(pids, dict.fromkeys(self.cpus, os.sched_getaffinity(0)))
            self._stop_children()
            code = self.procs[RECORDER].returncode
            if code != 0:
                raise self._died(RECORDER, code)
        finally:
            self._stop_children()
            release(executor, [node])
            rclpy.try_shutdown()
        shutil.rmtree(logdir, ignore_errors=True)

    def _ros_args(self, params: Path) -> list[str]:
        args = ['--ros-args', '--params-file', str(params)]
        if self.namespace:
            # one /clock per graph: two namespaced graphs must not share sim time
            args += ['-r', f'__ns:={self.namespace}', '-r', f'/clock:={self.namespace}/clock']
        return args

    def _check_children(self, done_ok: bool = False) -> None:
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is None or (done_ok and name == RECORDER and code == 0):
                continue
            raise self._died(name, code)

    def _died(self, name: str, code: int) -> ExperimentError:
        """The one-line error of a node process that exited (with ``code``) before its time."""
        why = f'log: {self._log_tail(name)}'
        if name == RECORDER and not (self.out / METADATA_FILE).exists():
            why += f'; the bag is unfinished: reindex {self.out} rebuilds its metadata'
        return ExperimentError(f'node {name} (pid {self.procs[name].pid}) exited with code '
                               f'{code} at tick {max(self.last_stamp, 0) // self.ts_ns}; {why}')

    def _log_tail(self, name: str) -> str:
        try:
            lines = [ln for ln in self.logs[name].read_text(errors='replace').splitlines()
                     if ln.strip()]
        except (OSError, KeyError):
            return 'no log'
        errors = [ln for ln in lines if 'error' in ln.lower()]
        return (errors or lines or ['no output'])[-1].strip()

    def _stop_children(self) -> None:
        stop_processes(self.procs.values())

    # -- one process -------------------------------------------------------------------------
    def _run_in_process(self, params: Path) -> None:
        import rclpy
        from servo_sim.nodes.encoder import EncoderNode
        from servo_sim.nodes.friction_compensator import FrictionCompensatorNode
        from servo_sim.nodes.lead_compensator import LeadCompensatorNode
        from servo_sim.nodes.p_controller import PControllerNode
        from servo_sim.nodes.plant import PlantNode
        from servo_sim.nodes.recorder import RecorderNode
        from servo_sim.nodes.runtime import (frozen_heap, init, make_executor, release,
                                             Spinner)
        from servo_sim.nodes.step_reference import StepReferenceNode
        self._stop = init(self._ros_args(params))
        nodes: list[Any] = []
        executor = None
        try:
            recorder = RecorderNode(on_complete=self._poke)
            nodes = [recorder] + [cls() for cls in (
                PlantNode, EncoderNode, StepReferenceNode, PControllerNode,
                LeadCompensatorNode, FrictionCompensatorNode)]
            plant = nodes[1]
            monitor = self._monitor_node(rclpy)
            nodes.append(monitor)
            executor = make_executor()
            for n in nodes:
                executor.add_node(n)
            self._spinner = Spinner(executor, monitor, SLICE_S)
            self._connect(monitor, lambda: None)
            self._apply_changes(monitor, before_start=True)
            with frozen_heap():
                self._loop_start = time.monotonic()
                plant.request_start()
                self._wait_done(monitor, lambda: None, lambda: recorder.writer.finished,
                                # loop messages only: the plant's 1 Hz diagnostics go on
                                # after its last tick and would never let it be quiet
                                drained=lambda: recorder.loop_messages,
                                close=recorder.close)
        except ServoSimError as err:
            raise ExperimentError(str(err)) from err
        finally:
            release(executor, nodes)
            rclpy.try_shutdown()

    # -- shared ------------------------------------------------------------------------------
    def _monitor_node(self, rclpy: Any) -> Any:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool

        from diagnostic_msgs.msg import DiagnosticArray

        from servo_sim.core.realtime import DIAGNOSTICS_PREFIX
        from servo_sim.nodes.plant import HELD
        from servo_sim.nodes.recorder import stamp_of
        from servo_sim.nodes.runtime import LATEST_QOS, LOOP_QOS
        node = rclpy.create_node('experiment_monitor', namespace=self.namespace or None)

        def on_state(data: bytes) -> None:
            self.last_stamp = stamp_of(data)
            self._last_progress = time.monotonic()
            if not self._loop_end and self.last_stamp >= self.ticks * self.ts_ns:
                self._loop_end = self._last_progress
                self._poke()
            elif self._due():
                self._poke()  # a --set change is due (real time)

        def on_ready(msg: Bool) -> None:
            self.recorder_ready = msg.data
            self._poke()

        def on_diagnostics(msg: DiagnosticArray) -> None:
            for status in msg.status:
                if status.name == f'{PLANT}: servo loop':
                    self._verdict_json = next(
                        (v.value for v in status.values
                         if v.key == f'{DIAGNOSTICS_PREFIX}verdict'), self._verdict_json)
            if any(s.name == f'{PLANT}: servo loop' and s.message == HELD for s in msg.status):
                # the plant holds a --set tick; the header stamp is its sim time (exact)
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                self.held_tick = stamp // self.ts_ns
                self._poke()
        node.create_subscription(JointState, 'joint_states', on_state, LOOP_QOS, raw=True)
        node.create_subscription(DiagnosticArray, 'diagnostics', on_diagnostics, LATEST_QOS)
        ready_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(Bool, f'{RECORDER}/ready', on_ready, ready_qos)
        return node

    def _poke(self) -> None:
        """End the current :meth:`_spin` early (called from callbacks)."""
        if self._spinner is not None:
            self._spinner.poke()

    def _spin(self, wake: Any = None) -> None:
        """Run callbacks for one slice (<= SLICE_S) or until ``wake`` is done or a poke."""
        self._spinner.spin(wake)
        if self._stop():
            raise KeyboardInterrupt  # Ctrl-C/SIGTERM, raised here: between callbacks

    def _connect(self, node: Any, check: Any) -> None:
        start = time.monotonic()
        deadline = start + CONNECT_TIMEOUT_S
        missing = 'nothing yet'
        while time.monotonic() < deadline:
            check()
            foreign = self._foreign_publishers(node)
            if foreign and time.monotonic() - start > FOREIGN_TIMEOUT_S:
                raise ExperimentError(foreign)
            missing = foreign or self._missing_endpoints(node)
            if not missing and not self.recorder_ready:
                missing = 'the recorder has not matched every loop publisher yet'
            if not missing:
                return
            self._spin()
        raise ExperimentError(f'graph did not connect within {CONNECT_TIMEOUT_S:g} s: '
                              f'{missing}')

    def _loop_topics(self) -> list[tuple[str, int]]:
        """(topic as the graph names it, subscribers the runner waits for) of this run."""
        topics = []
        for topic, subs in EXPECTED_SUBSCRIBERS.items():
            if topic == '/clock' and not self.lockstep:
                continue  # no sim time in real-time mode
            if self.namespace and topic == '/clock':
                topic = 'clock'  # remapped into the namespace
            topics.append((topic, subs))
        return topics

    def _foreign_publishers(self, node: Any) -> str:
        """Why the run cannot be trusted if a loop topic has a second publisher, else ''.

        Another graph in the same ROS domain and namespace feeds its ticks into this one's
        nodes and bag (a waiting plant even starts once it sees this graph).
        """
        for topic, _ in self._loop_topics():
            pubs = node.count_publishers(topic)
            if pubs > 1:
                return (f'{topic} has {pubs} publishers: another servo graph runs in ROS '
                        f'domain {os.environ.get("ROS_DOMAIN_ID", "0")} under namespace '
                        f'{self.namespace or "/"}; use --namespace NS or another '
                        f'ROS_DOMAIN_ID')
        return ''

    def _missing_endpoints(self, node: Any) -> str:
        for topic, subs in self._loop_topics():
            pubs = node.count_publishers(topic)
            have = node.count_subscribers(topic) - (topic == 'joint_states')
            if pubs < 1 or have < subs:
                return f'{topic} has {pubs} publisher(s) and {have} of {subs} subscriber(s)'
        return ''

    def _start_plant(self, node: Any) -> None:
        from std_srvs.srv import Trigger

        from servo_sim.nodes.runtime import call_service, ServiceTimeout
        client = node.create_client(Trigger, f'{self.namespace}/{PLANT}/start')
        try:
            call_service(client, Trigger.Request(), spin=lambda wake: self._spin(wake=wake),
                         timeout=CONNECT_TIMEOUT_S, check=self._check_children)
        except ServiceTimeout as err:
            raise ExperimentError(f'cannot start the plant: {err}') from err

    def _wait_done(self, node: Any, check: Any, done: Any, *, drained: Any,
                   close: Any) -> None:
        """Spin until ``done()``; stall and drain watchdogs.

        Lockstep: the recorder closes itself after the last tick.  Real time (where an
        overloaded node may skip ticks): it closes itself on the plant's final diagnostics
        (``stop_when_finished``); should that not happen, once the plant is done and the
        recorder's output ``drained()`` has not grown for DRAIN_QUIET_S, ``close()`` it.
        """
        self._last_progress = time.monotonic()
        shown = time.monotonic()
        started = time.monotonic()
        end_stamp = self.ticks * self.ts_ns
        level, level_since, closed = -1, time.monotonic(), False
        checked = started
        while not done():
            check()
            now = time.monotonic()
            if self.last_stamp >= end_stamp:
                if not self.lockstep and not closed:
                    current = drained()
                    if current != level:
                        level, level_since = current, now
                    elif now - level_since > DRAIN_QUIET_S:
                        close()
                        closed = True
                # the plant is done; the recorder may still be writing its backlog
                if now - self._last_progress > self.drain_timeout:
                    raise ExperimentError(f'the recorder did not finish within '
                                          f'{self.drain_timeout:g} s after the last tick')
            elif now - self._last_progress > self.stall_s + 1.0:
                raise ExperimentError(self._stall_reason(node))
            if self.progress and now - shown > 0.5 and now - started > 2.0:
                shown = now
                k = max(self.last_stamp, 0) // self.ts_ns
                print(f'\r{self.name}: tick {k}/{self.ticks} ({100 * k / self.ticks:.0f} %)'
                      f'  {k / (now - started):.0f} ticks/s', end='', file=sys.stderr)
            if now - checked > FOREIGN_CHECK_S:
                checked = now
                foreign = self._foreign_publishers(node)
                if foreign:
                    raise ExperimentError(f'at tick {max(self.last_stamp, 0) // self.ts_ns}: '
                                          f'{foreign}')
            self._apply_changes(node)
            self._spin()
        self._done_at = time.monotonic()
        if self.progress and time.monotonic() - started > 2.0:
            print(file=sys.stderr)

    def _apply_changes(self, node: Any, *, before_start: bool = False) -> None:
        """Send due scheduled changes through the target nodes' set_parameters services.

        Before the start: the changes of tick 0, and (lockstep) ``hold_at_tick`` = the next
        change's tick T.  Lockstep, exact: once the plant says it holds T (advanced to, not
        yet published), the changes of T, then ``hold_at_tick`` = the next change's tick (0:
        none), which releases T.  Every node has then queued its change before it computes
        tick T, so the change applies from T as in the engine, whatever the machine load.
        Real time: once the monitor has seen tick T (wherever the loop is then).
        """
        if before_start:
            while self.changes and self.changes[0].tick == 0:
                self._send(node, self.changes.pop(0), 0)
            if self.lockstep and self.changes:
                self._hold(node, self.changes[0].tick)
            return
        if not self.lockstep:
            while self._due():
                self._send(node, self.changes.pop(0), self.last_stamp // self.ts_ns)
            return
        held, self.held_tick = self.held_tick, None
        if held is None or held != self._holding:
            return  # nothing held, or a repeated report of a tick already released
        self._last_progress = time.monotonic()  # serving a hold is progress
        while self.changes and self.changes[0].tick == held:
            self._send(node, self.changes.pop(0), held)
        self._hold(node, self.changes[0].tick if self.changes else 0)
        self._last_progress = time.monotonic()

    def _due(self) -> bool:
        """Real time: the first scheduled change's tick has been seen."""
        return (not self.lockstep and bool(self.changes)
                and self.last_stamp >= self.changes[0].tick * self.ts_ns)

    def _hold(self, node: Any, tick: int) -> None:
        """Have the plant hold ``tick`` (0: none), which releases a tick it holds."""
        self._holding = tick
        self._send(node, ScheduledChange(tick, PLANT, 'hold_at_tick', tick))

    def _send(self, node: Any, change: ScheduledChange, tick: int | None = None) -> None:
        """Set one parameter through its node's set_parameters service; record it as
        applied at ``tick`` (None: the runner's own hold, not a --set)."""
        reason = set_remote_parameter(node, f'{self.namespace}/{change.node}', change.name,
                                      change.value, spin=lambda wake: self._spin(wake=wake),
                                      check=self._check, clients=self._clients)
        if reason and tick is None:
            raise ExperimentError(f'cannot set {PLANT}.hold_at_tick={change.value} (the '
                                  f'runner holds a --set tick with it): {reason}')
        if reason:
            raise ExperimentError(f'--set {change}: failed: {reason}')
        if tick is not None:
            self.applied.append((tick, change))

    def _stall_reason(self, node: Any) -> str:
        k = max(self.last_stamp, 0) // self.ts_ns
        silent = [topic for topic, _ in self._loop_topics() if node.count_publishers(topic) < 1]
        if silent:
            return (f'loop stalled at tick {k}: no publisher left on {", ".join(silent)}')
        return (f'loop stalled at tick {k}: no progress for {self.stall_s + 1.0:g} s '
                f'(see the plant log: it names the input that went silent)')

    def _evaluate(self, wall: float) -> Result:
        from servo_sim.bag.trace import read_trace, tick_summary
        try:
            trace = read_trace(self.out, strict=self.lockstep)
        except ServoSimError as err:
            raise ExperimentError(f'{self.out}: cannot read the recording: {err}') from err
        if self.lockstep and len(trace) != self.ticks + 1:
            raise ExperimentError(f'{self.out}: recorded {len(trace)} ticks, expected '
                                  f'{self.ticks + 1} '
                                  f'({tick_summary(self.out, ts_ns=self.ts_ns)})')
        metrics = step_metrics(trace.t_ns, trace['reference'], trace['theta_s'])
        verdict = None if self.lockstep else self._verdict()
        tracking, rejection = tracking_of(trace), rejection_of(trace)
        write_metrics(self.out, self.name, len(trace), metrics, wall_s=wall, realtime=verdict,
                      tracking=tracking, rejection=rejection)
        loop_s = self._loop_end - self._loop_start if self._loop_end else 0.0
        drain_s = max(0.0, self._done_at - self._loop_end) if self._loop_end else 0.0
        return Result(self.name, self.out, len(trace), wall, metrics, trace, loop_s=loop_s,
                      drain_s=drain_s, realtime=verdict, tracking=tracking,
                      rejection=rejection)

    def _verdict(self) -> Any:
        """The plant's final real-time verdict: the bag's (servo_sim.realtime), else the
        newest the monitor saw in the diagnostics; None if neither holds one."""
        from servo_sim.bag.reader import BagReader
        from servo_sim.cli.report import recorded_verdict
        from servo_sim.core.realtime import Verdict
        try:
            with BagReader(self.out) as reader:
                verdict = recorded_verdict(reader.custom_data, self.out)
        except ServoSimError:
            verdict = None
        if verdict is None and self._verdict_json:
            try:
                verdict = Verdict.from_dict(json.loads(self._verdict_json))
            except ValueError:
                verdict = None
        return verdict


def metrics_table(results: list[Result]) -> str:
    """Text table of the step metrics of ``results`` (shared with ``report``)."""
    return report_table((r.name, r.metrics) for r in results)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='experiment', description=__doc__.split('\n')[0])
    parser.add_argument('preset', nargs='?', help=f'preset ({", ".join(PRESETS)}) or a ROS 2 '
                        'parameter file')
    parser.add_argument('--all', action='store_true', help='run every preset')
    parser.add_argument('--out', type=Path, help='bag directory (default bags/<preset>/, '
                        'with --namespace NS bags/NS/<preset>/)')
    parser.add_argument('--duration', type=float, help='sim time to run [s]')
    parser.add_argument('--single-process', action='store_true',
                        help='all nodes in this process, one executor')
    parser.add_argument('--mode', choices=('lockstep', 'realtime'),
                        help='override the mode of every node')
    parser.add_argument('--namespace', default='', help='push the whole graph into this '
                        'namespace (and its /clock to <ns>/clock)')
    parser.add_argument('--set', action='append', default=[], metavar='TICK:NODE.NAME=VALUE',
                        help='set a parameter while the loop runs, through the node\'s '
                        'set_parameters service: in lockstep exactly from tick TICK (the plant '
                        'holds that tick meanwhile), in real time once TICK is seen; '
                        'repeatable')
    parser.add_argument('--affinity', choices=AFFINITY_MODES, default='auto',
                        help='auto (default): a lockstep run of separate processes pins the '
                        'relay nodes (plant, encoder, p_controller, lead_compensator, '
                        'friction_compensator) to one CPU and step_reference and the recorder '
                        'to the others (with >= 2 CPUs); pin: the same (kept for scripts '
                        'that name it); off: the OS places every process')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace a bag already in the output directory (and its '
                        'metrics.json, response.png and params.yaml); without it such a run '
                        'is refused (exit 2)')
    parser.add_argument('--allow-late', action='store_true',
                        help='real time: exit 0 even when real time did not hold (the '
                        'verdict is printed and recorded either way; without this flag such '
                        'a run exits 3)')
    parser.add_argument('--node', action='append', default=[], metavar='NAME=COMMAND',
                        help='run COMMAND instead of the loop node NAME (a node of your own '
                        'that keeps its topic contract; it gets the same --ros-args: the '
                        'run\'s parameter file, namespace and remaps); repeatable; separate '
                        'processes only')
    parser.add_argument('--no-report', action='store_true',
                        help='with --all: skip figures and the claims check')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``experiment``."""
    args = _parser().parse_args(argv)
    if not args.all and not args.preset:
        _parser().error('give a preset or parameter file, or --all')
    try:
        if args.all:
            return _run_all(args)
        changes = tuple(ScheduledChange.parse(text) for text in args.set)
        commands = dict(parse_node_command(text) for text in args.node)
        name, loaded = read(args.preset, namespace=args.namespace)
        for note in loaded.notes[:MAX_NOTES]:
            print(f'experiment: note: {note}', file=sys.stderr)
        if len(loaded.notes) > MAX_NOTES:
            print(f'experiment: note: ... and {len(loaded.notes) - MAX_NOTES} more notes of '
                  f'the same kinds', file=sys.stderr)
        config = loaded.config
        mismatch = model_mismatches(config)
        if mismatch:
            print(f'experiment: note: deliberate model mismatch (set for the compensator '
                  f'itself): {"; ".join(mismatch)}', file=sys.stderr)
        runner = Runner(name=name, config=config,
                        out=args.out or default_bag_dir(name, args.namespace),
                        duration=args.duration, single_process=args.single_process,
                        mode=args.mode, namespace=args.namespace, changes=changes,
                        affinity=args.affinity, overwrite=args.overwrite,
                        commands=commands)
        result = runner.run()
        for tick, change in runner.applied:
            print(f'{name}: set {change.target} at tick {tick}')
        rate = f'{result.ticks / result.loop_s:.0f} ticks/s' if result.loop_s else 'n/a'
        print(f'{name}: {result.ticks} ticks, loop {result.loop_s:.2f} s ({rate}), '
              f'{result.wall_s:.2f} s with start-up and checks -> {result.bag}', flush=True)
        print(metrics_table([result]))
        for line in summary_lines(name, result.trace, result.tracking, result.rejection):
            print(line)
        if not runner.lockstep:
            late = _realtime_verdict(name, result.realtime, allow_late=args.allow_late)
            if late:
                return late
        step_s = runner.config[STEP_REFERENCE]['step_time']
        if result.ticks and result.trace.t[-1] <= step_s:
            print(f'experiment: note: the run ends at {result.trace.t[-1]:g} s, before the step '
                  f'at {step_s:g} s: no step metrics (nan)', file=sys.stderr)
    except KeyboardInterrupt:
        print('experiment: interrupted; every node stopped', file=sys.stderr)
        return 130
    except BagExistsError as err:
        print(f'experiment: {err}', file=sys.stderr)
        return 2
    except ServoSimError as err:
        print(f'experiment: {err}', file=sys.stderr)
        return 1
    return 0


#: exit code of a real-time run in which real time did not hold (without --allow-late)
EXIT_NOT_REAL_TIME = 3


def _realtime_verdict(name: str, verdict: Any, *, allow_late: bool) -> int:
    """Print a real-time run's verdict; EXIT_NOT_REAL_TIME if it did not hold and late runs
    are not allowed, else 0."""
    if verdict is None:
        print(f'{name}: real time: no verdict recorded (the plant\'s final diagnostics did '
              f'not arrive): treated as not held', flush=True)
    else:
        print(f'{name}: {verdict.summary()}', flush=True)
    if verdict is not None and verdict.held:
        return 0
    if allow_late:
        print('experiment: note: real time did not hold; the run is kept (--allow-late): '
              'its response describes this machine\'s scheduler as much as the servo',
              file=sys.stderr)
        return 0
    print(f'experiment: real time did not hold (exit {EXIT_NOT_REAL_TIME}); the bag is kept; '
          f'--allow-late accepts such runs, --single-process or a lower rate_hz may hold it',
          file=sys.stderr)
    return EXIT_NOT_REAL_TIME


def _run_all(args: argparse.Namespace) -> int:
    """Every preset, each in a fresh ``experiment`` process (a clean DDS participant: no
    endpoint of the previous run can linger into the next), then ``report`` on all bags."""
    bags = []
    for name in PRESETS:
        out = default_bag_dir(name, args.namespace or '')
        command = executable('experiment') + [name, '--out', str(out)]
        for flag, value in (('--duration', args.duration), ('--mode', args.mode),
                            ('--namespace', args.namespace or None)):
            if value is not None:
                command += [flag, str(value)]
        command += ['--single-process'] if args.single_process else []
        command += ['--overwrite'] if args.overwrite else []
        command += ['--allow-late'] if args.allow_late else []
        command += ['--affinity', args.affinity]
        for text in args.set:
            command += ['--set', text]
        for text in args.node:
            command += ['--node', text]
        done = subprocess.run(command, stdin=subprocess.DEVNULL)
        if done.returncode != 0:
            print(f'experiment: preset {name} failed (exit {done.returncode})',
                  file=sys.stderr)
            return done.returncode if done.returncode in (2, EXIT_NOT_REAL_TIME) else 1
        bags.append(out)
    return 0 if args.no_report else _report(bags)


def _report(bags: list[Path]) -> int:
    from servo_sim.cli import report
    return report.main([str(b) for b in bags])


if __name__ == '__main__':
    os.environ.setdefault('PYTHONUNBUFFERED', '1')
    raise SystemExit(main())
