"""What ``launch/servo.launch.py`` starts and when it ends, as plain data and functions.

The launch file is a thin adapter around this module (it imports ``launch`` and
``launch_ros``, which this module does not, so the test suite checks the logic without a full
ROS install):

* :data:`ARGUMENTS` declares every launch argument once (name, default, description).
* :func:`plan` validates every argument before anything is written or started (one line
  naming the argument, its value and what is allowed), then writes the run file with the
  runner's own functions (the same configuration ``experiment`` would run) and returns the
  nodes to start.
* :func:`exit_action` decides what the launch does when a node exits: the recorder closing
  its bag at the end of the run ends the launch (exit 0); any other node that exits on its
  own ends it with an error (exit 1); exits while the launch shuts down are expected.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from servo_sim.bag.writer import remove_bag
from servo_sim.errors import BagExistsError, ServoSimError
from servo_sim.paramfile import scalar_value
from servo_sim.params import LOOP_NODES, PLANT, RECORDER

#: The executables the launch file starts, in start order.
NODE_EXECUTABLES = LOOP_NODES + (RECORDER,)
#: The nodes off a lockstep tick's critical path (``experiment``'s SIDE_NODES).
SIDE_NODES = ('step_reference', 'recorder')
_CPU_LIST = re.compile(r'\d+(-\d+)?(,\d+(-\d+)?)*')


class LaunchArgumentError(ServoSimError, ValueError):
    """A launch argument has a value the launch file cannot use (one line)."""


@dataclass(frozen=True)
class Argument:
    """One launch argument: ``name:=VALUE`` on the ``ros2 launch`` command line."""

    name: str
    default: str
    description: str


ARGUMENTS = (
    Argument('preset', 'linear', 'preset name (share/servo_sim/config/<preset>.yaml) or the '
             'path of a ROS 2 parameter file'),
    Argument('namespace', '', 'namespace of the whole node graph (its /clock becomes '
             '<namespace>/clock)'),
    Argument('duration', '', "sim time to run [s] (empty: the preset's experiment.duration)"),
    Argument('mode', '', "lockstep or realtime for every loop node (empty: the preset's)"),
    Argument('use_sim_time', '', "true or false for every node (empty: the preset's, "
             'default false); realtime mode needs false'),
    Argument('output', '', 'bag directory (empty: bags/<preset>/, in a namespace '
             'bags/<namespace>/<preset>/)'),
    Argument('overwrite', 'false', 'true: replace a bag already in the output directory (and '
             'its metrics.json, response.png, params.yaml); false: refuse to start'),
    Argument('relay_cpus', '', 'taskset CPU list of the five relay nodes, e.g. 1 (empty: no '
             'pinning)'),
    Argument('side_cpus', '', 'taskset CPU list of step_reference and the recorder, e.g. 0 '
             '(empty: no pinning)'),
)


@dataclass(frozen=True)
class NodeLaunch:
    """One node process: its executable (= node name) and an optional command prefix."""

    executable: str
    prefix: str | None = None


@dataclass(frozen=True)
class Plan:
    """What the launch starts: every node with the run file ``params_file``."""

    params_file: Path
    namespace: str
    remappings: tuple[tuple[str, str], ...]
    nodes: tuple[NodeLaunch, ...]
    lockstep: bool
    bag: Path
    notes: tuple[str, ...] = ()


def _cpu_list(name: str, value: str) -> str:
    """A taskset CPU list (``0``, ``0-2``, ``1,3``) of CPUs this machine lets us use."""
    if not value:
        return ''
    if not _CPU_LIST.fullmatch(value):
        raise LaunchArgumentError(f'{name}:={value!r}: expected a taskset CPU list such as '
                                  f'0, 1-3 or 0,2 (empty: no pinning)')
    cpus: set[int] = set()
    for part in value.split(','):
        low, _, high = part.partition('-')
        cpus.update(range(int(low), int(high or low) + 1))
    allowed = os.sched_getaffinity(0) if hasattr(os, 'sched_getaffinity') else cpus
    if not cpus or not cpus <= set(allowed):
        raise LaunchArgumentError(f'{name}:={value!r}: CPU(s) {sorted(cpus - set(allowed))} '
                                  f'are not available here (allowed: '
                                  f'{",".join(map(str, sorted(allowed)))})')
    return value


def check_arguments(values: Mapping[str, str]) -> dict[str, object]:
    """Every argument of :data:`ARGUMENTS` parsed and validated (missing ones: defaults);
    LaunchArgumentError (one line) for the first bad one."""
    from servo_sim.cli.experiment import graph_namespace, run_duration
    from servo_sim.presets import read

    raw = {arg.name: str(values.get(arg.name, arg.default)).strip() for arg in ARGUMENTS}
    out: dict[str, object] = dict(raw)
    try:
        out['namespace'] = graph_namespace(raw['namespace'])
    except ServoSimError as err:
        raise LaunchArgumentError(str(err).replace('--namespace ', 'namespace:=')) from err
    try:
        name, loaded = read(raw['preset'], namespace=str(out['namespace']))
    except ServoSimError as err:
        raise LaunchArgumentError(f'preset:={raw["preset"]!r}: {err}') from err
    out['name'], out['loaded'] = name, loaded
    if raw['mode'] not in ('', 'lockstep', 'realtime'):
        raise LaunchArgumentError(f'mode:={raw["mode"]!r}: expected lockstep or realtime '
                                  f"(empty: the preset's)")
    sim_time = scalar_value(raw['use_sim_time']) if raw['use_sim_time'] else None
    if raw['use_sim_time'] and not isinstance(sim_time, bool):
        raise LaunchArgumentError(f'use_sim_time:={raw["use_sim_time"]!r}: expected true or '
                                  f"false (empty: the preset's)")
    out['use_sim_time'] = sim_time
    mode = raw['mode'] or loaded.config[PLANT]['mode']
    if sim_time and mode == 'realtime':
        raise LaunchArgumentError(f'use_sim_time:=true with mode {mode}: nobody publishes '
                                  f'/clock in realtime mode; use mode:=lockstep or '
                                  f'use_sim_time:=false')
    if raw['duration']:
        try:
            seconds: object = float(raw['duration'])
        except ValueError:
            seconds = raw['duration']
        try:
            out['duration'] = run_duration(loaded.config, seconds)
        except ServoSimError as err:
            raise LaunchArgumentError(str(err).replace('--duration', 'duration:=')) from err
    else:
        out['duration'] = None
    overwrite = scalar_value(raw['overwrite'])
    if not isinstance(overwrite, bool):
        raise LaunchArgumentError(f'overwrite:={raw["overwrite"]!r}: expected true or false')
    out['overwrite'] = overwrite
    for arg in ('relay_cpus', 'side_cpus'):
        out[arg] = _cpu_list(arg, raw[arg])
    return out


def plan(values: Mapping[str, str]) -> Plan:
    """Validate every argument (:func:`check_arguments`), then write the run file into the bag
    directory and return what to start.  LaunchArgumentError / ServoSimError: one line."""
    from servo_sim.cli.experiment import (default_bag_dir, run_config, run_duration,
                                          write_run_file)
    from servo_sim.params import model_mismatches

    args = check_arguments(values)
    loaded = args['loaded']
    name = str(args['name'])
    namespace = str(args['namespace'])
    config = loaded.config  # type: ignore[attr-defined]
    out = Path(str(args['output']) or default_bag_dir(name, namespace)).absolute()
    run = run_config(config, name=name, out=out,
                     duration=run_duration(config, args['duration']),
                     mode=str(args['mode']) or None)
    run[PLANT]['autostart'] = True  # no runner here to call ~/start
    # real time, where ticks are not counted: the recorder closes once the plant finished
    run[RECORDER]['stop_when_finished'] = run[PLANT]['mode'] == 'realtime'
    if args['use_sim_time'] is not None:
        for node_values in run.values():
            if 'use_sim_time' in node_values:
                node_values['use_sim_time'] = bool(args['use_sim_time'])
    try:
        remove_bag(out, overwrite=bool(args['overwrite']))
    except BagExistsError as err:
        raise LaunchArgumentError(str(err).replace('--overwrite (nodes and launch: '
                                                   'overwrite:=true)', 'overwrite:=true')) from err
    params_file = write_run_file(run, name=name, by='servo.launch.py')
    nodes = []
    for exe in NODE_EXECUTABLES:
        cpus = str(args['side_cpus' if exe in SIDE_NODES else 'relay_cpus'])
        nodes.append(NodeLaunch(exe, prefix=f'taskset -c {cpus}' if cpus else None))
    notes = tuple(loaded.notes)  # type: ignore[attr-defined]
    mismatch = model_mismatches(run)
    if mismatch:
        notes += (f'deliberate model mismatch (set for the compensator itself): '
                  f'{"; ".join(mismatch)}',)
    return Plan(params_file=params_file, namespace=namespace,
                remappings=((('/clock', f'{namespace}/clock'),) if namespace else ()),
                nodes=tuple(nodes), lockstep=run[PLANT]['mode'] == 'lockstep', bag=out,
                notes=notes)


def exit_action(node: str, returncode: int, *, shutting_down: bool) -> str:
    """What the launch does when ``node`` exits with ``returncode``: ``'complete'`` (the
    recorder closed its bag after the last tick, lockstep, or once the plant finished, real
    time: end the launch, exit 0), ``'failed'`` (end it with an error: :func:`failure`) or
    ``''`` (nothing: an exit while the launch shuts down)."""
    if shutting_down:
        return ''
    if node == RECORDER and returncode == 0:
        return 'complete'
    return 'failed'


def failure(node: str, returncode: int) -> str:
    """The one line of a node that ended the launch."""
    how = (f'was killed by signal {-returncode}' if returncode < 0
           else f'exited with code {returncode}')
    return (f'servo.launch.py: node {node} {how} before the run was complete (its log is '
            f'above); stopping every node')
