"""``verify``: re-run a recorded experiment from the configuration its bag embeds and check
that the new run matches the recording tick by tick.

    verify BAG_DIR... [--graph] [--atol RAD]

The engine (``servo_sim.core.engine.simulate``, or the node graph through ``experiment``
with ``--graph``) runs the bag's embedded configuration (custom_data ``servo_sim.config``)
for the recorded number of ticks, with the parameter changes the bag records: a change set
by ``experiment --set`` is applied at its exact tick (the runner's ``plant.hold_at_tick``
events say which), any other change ends the comparison at the tick the recorder logged it.
Every recorded loop signal is compared; the first tick where one differs by more than
``--atol`` is reported.

Exit codes: 0 every bag reproduced; 1 a bag cannot be read or cannot be re-run from its
configuration alone (a real-time recording, a reference received on a topic); 2 a bad
command line; 3 a bag does not match its re-run.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from servo_sim.core.engine import SIGNALS, Change, Trace
from servo_sim.errors import ServoSimError, one_line
from servo_sim.params import PLANT, STEP_REFERENCE, tick_ns

#: exit code of a bag that does not match its re-run
EXIT_DIFFERS = 3
#: default tolerance [rad, rad/s, A, V]: the graph reproduces the engine to round-off
ATOL = 1e-9


class NotReproducible(ServoSimError):
    """A bag that cannot be re-run from its configuration alone."""


@dataclass(frozen=True)
class Verdict:
    """Outcome of one bag: ``ticks`` compared (``of`` recorded), the largest difference per
    signal, the first differing tick (None: none) and a note."""

    ticks: int
    of: int
    worst: dict[str, float]
    first_tick: int | None
    first_signal: str = ''
    note: str = ''
    ts_ns: int = 0

    @property
    def matches(self) -> bool:
        """Whether the re-run matched on every compared tick."""
        return self.first_tick is None


def scheduled_changes(custom_data: dict[str, str], ts_ns: int) -> tuple[list[Change], int | None]:
    """The recorded parameter changes as engine Changes at their ticks, and the last tick
    that can be compared (None: all): changes between the runner's ``plant.hold_at_tick``
    events apply at the tick held; changes without such events end the comparison at the
    tick the recorder logged them."""
    text = custom_data.get('servo_sim.parameter_changes', '')
    events = json.loads(text) if text else []
    changes: list[Change] = []
    held = 0          # the tick the runner holds while it sets changes (0: before the start)
    runner = any(e.get('name') == 'hold_at_tick' for e in events)
    limit = None
    for event in events:
        node = str(event.get('node', '')).rsplit('/', 1)[-1]
        name, value = event.get('name'), event.get('value')
        if node == PLANT and name == 'hold_at_tick':
            held = int(value) if value else held
            continue
        if node == PLANT and name in ('autostart', 'duration'):
            continue      # the runner's own
        if runner:
            changes.append(Change(held, node, name, value))
        elif limit is None:
            limit = max(0, int(event.get('stamp_ns', 0)) // ts_ns)
    return changes, limit


def compare(recorded: Trace, rerun: Trace, *, atol: float = ATOL,
            last_tick: int | None = None) -> Verdict:
    """Compare two traces signal by signal up to ``last_tick`` (None: all)."""
    n = min(len(recorded), len(rerun))
    if last_tick is not None:
        n = min(n, last_tick + 1)
    worst: dict[str, float] = {}
    first: tuple[int, str] | None = None
    for name in SIGNALS:
        a = np.asarray(recorded[name][:n], dtype=float)
        b = np.asarray(rerun[name][:n], dtype=float)
        known = np.isfinite(a)          # a signal the bag lacks is NaN
        if not known.any():
            continue
        diff = np.where(known, np.abs(a - b), 0.0)
        worst[name] = float(diff.max()) if diff.size else 0.0
        bad = np.flatnonzero(diff > atol)
        if bad.size and (first is None or bad[0] < first[0]):
            first = (int(bad[0]), name)
    note = ''
    if last_tick is not None:
        note = f'compared up to tick {n - 1}: a parameter was changed then, not by --set'
    if len(recorded) != len(rerun):
        note = (note + '; ' if note else '') + (f'{len(recorded)} ticks recorded, '
                                                f'{len(rerun)} re-run')
    return Verdict(n, len(recorded), worst, first[0] if first else None,
                   first[1] if first else '', note)


def _check_reproducible(config: Any, bag: Path) -> None:
    if config is None:
        raise NotReproducible(f'{bag}: no embedded configuration (custom_data '
                              f'servo_sim.config): not recorded by servo_sim')
    if config[PLANT]['mode'] == 'realtime':
        raise NotReproducible(f'{bag}: a real-time recording: its ticks depend on the '
                              f'machine, not only on the configuration')
    if config[STEP_REFERENCE]['signal'] == 'topic':
        raise NotReproducible(f'{bag}: the reference came on a topic (signal topic), which '
                              f'the configuration does not hold')


def verify(bag: str | Path, *, graph: bool = False, atol: float = ATOL) -> Verdict:
    """Re-run ``bag`` (engine, or the node graph) and compare; ServoSimError with one line
    if it cannot be read or re-run."""
    from servo_sim.bag.reader import BagReader
    from servo_sim.bag.trace import embedded_config, read_trace
    from servo_sim.core.engine import simulate
    bag = Path(bag)
    with BagReader(bag) as reader:
        custom = reader.custom_data
    config = embedded_config(custom)
    _check_reproducible(config, bag)
    recorded = read_trace(bag)
    ts = tick_ns(config[PLANT]['rate_hz'])
    changes, last = scheduled_changes(custom, ts)
    ticks = len(recorded) - 1
    if graph:
        rerun = _graph_run(config, changes, ticks, ts)
    else:
        rerun = simulate(config, ticks=ticks, changes=changes)
    verdict = compare(recorded, rerun, atol=atol, last_tick=last)
    return replace(verdict, ts_ns=ts)


def _graph_run(config: Any, changes: list[Change], ticks: int, ts: int) -> Trace:
    """The configuration through ``experiment`` (separate processes) into a temporary bag."""
    from servo_sim.bag.trace import read_trace
    from servo_sim.cli.experiment import executable
    from servo_sim.paramfile import format_value
    from servo_sim.presets import params_file_text
    with tempfile.TemporaryDirectory(prefix='servo_sim_verify_') as tmp:
        params = Path(tmp) / 'run.yaml'
        params.write_text(params_file_text(config))
        out = Path(tmp) / 'rerun'
        command = executable('experiment') + [str(params), '--out', str(out), '--duration',
                                              repr(ticks * ts * 1e-9)]
        for change in changes:
            command += ['--set', f'{change.tick}:{change.node}.{change.name}='
                                 f'{format_value(change.value)}']
        done = subprocess.run(command, capture_output=True, text=True,
                              stdin=subprocess.DEVNULL)
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or ['(no output)'])[-1]
            raise ServoSimError(f'the graph re-run failed (exit {done.returncode}): {last}')
        return read_trace(out)


def _line(bag: Path, verdict: Verdict, kind: str) -> str:
    worst = ', '.join(f'{name} {value:.1e}' for name, value in verdict.worst.items()
                      if name in ('theta_s', 'u_drive', 'current', 'reference'))
    note = f' ({verdict.note})' if verdict.note else ''
    if verdict.matches:
        return (f'{bag}: reproduced by the {kind}: {verdict.ticks} of {verdict.of} ticks, '
                f'max |d| {worst}{note}')
    at = f' (t = {verdict.first_tick * verdict.ts_ns * 1e-9:g} s)' if verdict.ts_ns else ''
    return (f'{bag}: DIFFERS from the {kind} from tick {verdict.first_tick}{at} on, first in '
            f'{verdict.first_signal}: max |d| {worst}{note}')


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='verify', description=__doc__.split('\n')[0])
    parser.add_argument('bags', nargs='+', type=Path, metavar='BAG_DIR')
    parser.add_argument('--graph', action='store_true',
                        help='re-run through the node graph (experiment) instead of the engine')
    parser.add_argument('--atol', type=float, default=ATOL,
                        help=f'largest difference that still matches (default {ATOL:g})')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``verify``; see the module docstring for the exit codes."""
    args = _parser().parse_args(argv)
    if not (math.isfinite(args.atol) and args.atol >= 0):
        _parser().error(f'--atol {args.atol}: expected a finite number >= 0')
    kind = 'node graph' if args.graph else 'engine'
    unreadable = differs = 0
    for bag in args.bags:
        try:
            verdict = verify(bag, graph=args.graph, atol=args.atol)
        except (ServoSimError, OSError, ValueError) as err:
            text = one_line(err)
            print(f'verify: {text if str(bag) in text else f"{bag}: {text}"}',
                  file=sys.stderr)
            unreadable += 1
            continue
        print(_line(bag, verdict, kind), flush=True)
        differs += not verdict.matches
    if unreadable:
        return 1
    if differs:
        print(f'verify: {differs} of {len(args.bags)} bags differ from their re-run',
              file=sys.stderr)
        return EXIT_DIFFERS
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
