"""``servo_benchmark``: speed figures of servo_sim next to baselines measured in the same run.

    servo_benchmark [--quick] [--json PATH] [--preset NAME] [--repeat N] [--domain-base ID]
                    [--sections model,graph,realtime,recorder]

Sections (docs/speed.md, "What each figure means", explains every figure):

1. model core: ``engine.simulate`` of the preset in multiples of real time next to what a
   user would pick instead, each at the loosest tolerance that reaches 1e-6 rad of theta_s:
   scipy ``solve_ivp`` (LSODA, hybrid modes at located events: servo_sim.core.reference)
   and python-control's ``input_output_response``; ``Plant.advance`` alone; substeps N vs 2N.
2. lockstep node graph with the recorder (separate processes, single process): ticks per
   wall-clock second of the loop phase next to the floor ring (same hops, no model work).
3. real-time mode at 1 kHz: deadline misses, period and loop latency from the plant's
   diagnostics next to a plain Python deadline-sleep loop and an rcl wall timer.
4. recorder: BagWriter.write_many (the recorder's path) messages per second next to the
   graph's message rate.

Every ROS graph runs in a domain (ROS_DOMAIN_ID) and namespace of its own with discovery on
localhost only; child processes die with the benchmark.  Speed goals are printed, never
enforced: the exit code is 0 unless a measurement failed.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import math
import os
import platform
import random
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from servo_sim.cli.experiment import SIDE_NODES
from servo_sim.core import engine
from servo_sim.core.plant import Plant, drive_voltage, dynamics, play
from servo_sim.params import PLANT, Config, tick_ns

#: The runner waits this long for the recorder after the last tick (experiment's default is
#: 120 s; a 5 s run drains in well under a second, so a stuck run fails sooner here).
DRAIN_TIMEOUT_S = 30.0
#: Goals printed next to the graph figures (not enforced).
GOAL_SINGLE_PROCESS = 5000.0
GOAL_PROCESSES = 1000.0
GOAL_FLOOR_RATIO = 1.5


@dataclass(frozen=True)
class Settings:
    """Sizes of one benchmark run (``--quick`` or full)."""

    quick: bool
    repeat: int               #: repetitions of each timed measurement (best is reported)
    baseline_ticks: int       #: model-core baselines' window [ticks after the step]
    graph_duration: float     #: sim seconds of each node-graph run
    realtime_duration: float  #: wall seconds of each real-time measurement
    recorder_ticks: int       #: ticks of messages written by the BagWriter measurement

    @classmethod
    def of(cls, quick: bool, repeat: int | None) -> 'Settings':
        """Quick smoke sizes or the full run."""
        if quick:
            return cls(True, repeat or 1, 10, 0.5, 2.0, 1000)
        return cls(False, repeat or 3, 300, 5.0, 5.0, 5000)


# -- output ------------------------------------------------------------------------------


class Report:
    """Collects figures (for ``--json``), prints the table as it goes and keeps every printed
    row (``data['table']``) for the markdown table (:func:`markdown`)."""

    def __init__(self) -> None:
        self.data: dict[str, Any] = {'table': []}

    def _rows(self) -> dict[str, Any]:
        if not self.data['table']:
            self.data['table'].append({'title': '', 'rows': [], 'notes': []})
        return self.data['table'][-1]

    def section(self, key: str, title: str) -> dict[str, Any]:
        """Start a section; returns its JSON dict."""
        print(f'\n== {title}', flush=True)
        print(f'  {"figure":44s} {"measured":>16s}  {"baseline (same run)":>22s}  {"ratio":>9s}'
              f'  note', flush=True)
        self.data['table'].append({'title': title, 'rows': [], 'notes': []})
        return self.data.setdefault(key, {})

    def row(self, what: str, measured: str, baseline: str = '', ratio: str = '',
            note: str = '') -> None:
        """One line of the table."""
        print(f'  {what:44s} {measured:>16s}  {baseline:>22s}  {ratio:>9s}  {note}'.rstrip(),
              flush=True)
        self._rows()['rows'].append([what, measured, baseline, ratio, note])

    def note(self, text: str) -> None:
        """A free-text line under the table."""
        print(f'    {text}', flush=True)
        self._rows()['notes'].append(text)

    def failed(self, what: str, err: BaseException) -> None:
        """A measurement that failed (the run goes on)."""
        reason = str(err).splitlines()[0] if str(err) else ''
        print(f'  {what:44s} {"FAILED":>16s}  {reason}', flush=True)
        self._rows()['rows'].append([what, 'FAILED', '', '', reason])


#: markers of the generated block in docs/speed.md (see :func:`markdown`)
MARKDOWN_BEGIN = ('<!-- SPEED:BEGIN (generated by: servo_benchmark --markdown docs/speed.md '
                  '--json docs/speed.json) -->')
MARKDOWN_END = '<!-- SPEED:END -->'


def _md(text: str) -> str:
    return str(text).replace('|', '\\|')


def markdown(data: Mapping[str, Any]) -> str:
    """The figures of one run (``--json`` data) as markdown: the machine and its load, then
    one table per section, with the section's notes under it."""
    machine = data.get('machine', {})
    load = (f'load average {machine.get("load_avg_start")} at the start and '
            f'{machine.get("load_avg_end")} at the end')
    kind = 'a `--quick` smoke run' if machine.get('quick') else 'a full run'
    lines = [f'Figures of {kind} of `servo_benchmark` on {machine.get("date", "n/a")}: '
             f'preset `{machine.get("preset")}`, {machine.get("cpus")} CPUs '
             f'({machine.get("cpu_model", "n/a")}), Python {machine.get("python")}, {load}, '
             f'{machine.get("wall_s", float("nan")):.0f} s in all.']
    for table in data.get('table', []):
        if table['title']:
            lines += ['', f'**{_md(table["title"])}**']
        lines += ['', '| figure | measured | baseline (same run) | ratio | note |',
                  '|---|---|---|---|---|']
        lines += ['| ' + ' | '.join(_md(cell) for cell in row) + ' |' for row in table['rows']]
        if table['notes']:
            lines += [''] + [f'- {_md(note.strip())}' for note in table['notes']]
    return '\n'.join(lines)


def _cpu_model() -> str:
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _num(value: float, digits: int = 3) -> str:
    """Compact number: 3 significant digits, thousands without exponent."""
    if value is None or not math.isfinite(value):
        return 'n/a'
    if value == 0:
        return '0'
    if abs(value) >= 1e5 or abs(value) < 1e-3:
        return f'{value:.{digits - 1}e}'
    if abs(value) >= 100:
        return f'{value:,.0f}'
    return f'{value:.{digits}g}'


def _best(samples: list[float]) -> float:
    return max(samples) if samples else float('nan')


def _load() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


# -- ROS environment -----------------------------------------------------------------------


class Domains:
    """A fresh ROS_DOMAIN_ID (and namespace) for each graph, discovery on localhost only."""

    def __init__(self, base: int | None) -> None:
        self._next = base if base is not None else random.randint(1, 101)
        self._count = 0

    @contextlib.contextmanager
    def fresh(self) -> Iterator[tuple[int, str]]:
        """Set ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE in os.environ for one graph.

        Yields (domain id, namespace); the previous environment is restored afterwards.
        """
        domain = self._next
        self._next = self._next % 101 + 1
        self._count += 1
        keys = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')
        old = {key: os.environ.get(key) for key in keys}
        os.environ['ROS_DOMAIN_ID'] = str(domain)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        try:
            yield domain, f'/bench_{os.getpid()}_{self._count}'
        finally:
            for key, value in old.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


@contextlib.contextmanager
def quiet_stderr() -> Iterator[None]:
    """Send file descriptor 2 (the in-process nodes' rcutils log lines) to a temp file."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)


def _retry(what: str, attempt: Callable[[], Any], tries: int = 2) -> Any:
    """Run ``attempt``; on a failure (a noisy machine, DDS hiccup) try once more."""
    for n in range(tries):
        try:
            return attempt()
        except Exception as err:  # the report says what failed; the run goes on
            if n == tries - 1:
                raise
            print(f'    ({what} failed: {str(err).splitlines()[0] if str(err) else err!r}; '
                  f'retrying)', flush=True)
    return None


# -- 1. model core -------------------------------------------------------------------------


#: theta_s accuracy the baselines must reach, as the engine does [rad]
ACCURACY = 1e-6
#: relative tolerances tried for the solve_ivp baseline, loosest first
RTOL_LADDER = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)


def _step_tick(trace: engine.Trace) -> int:
    """First tick of the step if the run is at rest with zero input before it, else 0.

    At rest the plant's state is its initial state exactly, so a baseline started there
    from the initial state follows the same trajectory.
    """
    ref = trace['reference']
    first = int(np.argmax(ref != 0.0)) if np.any(ref != 0.0) else 0
    signals = trace.signals
    at_rest = all(not np.any(signals[name][:first + 1]) for name in
                  ('theta_s', 'omega_m', 'current')) and not np.any(signals['u_drive'][:first])
    return first if at_rest else 0


def _time_reference(params: Mapping[str, Any], commands: np.ndarray, ts: int,
                    rtol: float) -> tuple[float, np.ndarray]:
    """Wall time [s] and theta_s [rad] of the solve_ivp reference (LSODA, events) driven by
    ``commands`` [V], at ``rtol`` (absolute tolerances scaled with it)."""
    from servo_sim.core import reference
    atol = tuple(a * rtol / reference.RTOL for a in reference.ATOL)
    start = time.perf_counter()
    theta, _ = reference.reference_theta_s(params, commands, ts, rtol=rtol, atol=atol)
    return time.perf_counter() - start, theta


def _time_control(params: Mapping[str, Any], commands: np.ndarray, ts: int,
                  rtol: float) -> tuple[float, np.ndarray]:
    """Wall time [s] and theta_s [rad] of python-control's ``input_output_response`` of
    ``control.nlsys(plant.dynamics)``, one call per tick (Radau at ``rtol``; no events: the
    current limit clips at tick ends, backlash is applied to the tick-end gear angle)."""
    import control
    p = dict(params)
    system = control.nlsys(lambda t, x, u, q: dynamics(t, x, u, q), None, inputs=2, states=4,
                           params=p)
    from servo_sim.core import reference
    atol = [a * rtol / reference.RTOL for a in reference.ATOL]
    gear, half = p['gear_ratio'], p['backlash.half_width'] if p['backlash.enabled'] else -1.0
    imax = p['saturation.current_limit'] if p['saturation.enabled'] else 0.0
    x = np.array([0.0, 0.0, p['initial_position'] * gear, 0.0])
    theta_s = float(p['initial_position'])
    out = np.empty(len(commands))
    out[0] = theta_s
    span = [0.0, ts * 1e-9]
    start = time.perf_counter()
    for k, u_cmd in enumerate(commands[:-1]):
        u = drive_voltage(float(u_cmd), p)
        resp = control.input_output_response(
            system, span, [[u, u], [0.0, 0.0]], x, solve_ivp_method='Radau',
            solve_ivp_kwargs={'rtol': rtol, 'atol': atol})
        x = resp.states[:, -1]
        if imax > 0.0 and abs(x[0]) > imax:
            x[0] = math.copysign(imax, x[0])
        theta_s = play(x[2] / gear, theta_s, half)[0] if half >= 0.0 else x[2] / gear
        out[k + 1] = theta_s
    return time.perf_counter() - start, out


def _time_simulate(config: Config, repeat: int) -> tuple[float, engine.Trace]:
    """Best wall time [s] of ``engine.simulate(config)`` over ``repeat`` runs."""
    best, trace = math.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        trace = engine.simulate(config)
        best = min(best, time.perf_counter() - start)
    assert trace is not None
    return best, trace


def _time_advance(config: Config, commands: list[float], ts: int, repeat: int) -> np.ndarray:
    """Per-tick wall times [us] of Plant.advance over ``commands``: the run with least mean."""
    best: np.ndarray | None = None
    clock = time.perf_counter_ns
    for _ in range(repeat):
        plant = Plant(config[PLANT])
        times = np.empty(len(commands))
        for k, u in enumerate(commands):
            t0 = clock()
            plant.advance(u, ts)
            times[k] = clock() - t0
        if best is None or times.mean() < best.mean():
            best = times
    assert best is not None
    return best * 1e-3


def bench_model(report: Report, settings: Settings, config: Config, preset: str) -> None:
    """Section 1: model core speed against solve_ivp and python-control, Plant.advance,
    substeps convergence."""
    out = report.section('model_core', f'1. Model core ({preset}: friction '
                         f'{config[PLANT]["friction.model"]}, backlash '
                         f'{"on" if config[PLANT]["backlash.enabled"] else "off"}, '
                         f'{config[PLANT]["rate_hz"]:g} Hz, substeps '
                         f'{config[PLANT]["substeps"]})')
    ts = tick_ns(config[PLANT]['rate_hz'])
    sim_s = engine.duration_ticks(config) * ts * 1e-9
    wall, trace = _time_simulate(config, settings.repeat)
    ticks = len(trace) - 1
    speed = sim_s / wall
    out.update(sim_s=sim_s, simulate_wall_s=wall, simulate_x_realtime=speed,
               simulate_us_per_tick=wall / ticks * 1e6)

    # what a user would pick instead: solve_ivp (Radau, located events) and python-control,
    # driven by the engine's drive commands over a window from the step, each at the loosest
    # tolerance of RTOL_LADDER that reaches ACCURACY against the tight reference
    first = _step_tick(trace)
    end = min(first + settings.baseline_ticks, len(trace) - 1)
    commands = trace['u_drive'][first:end + 1]
    window_s = (end - first) * ts * 1e-9
    plant_params = config[PLANT]
    t_ref, truth = _time_reference(plant_params, commands, ts, 1e-10)
    engine_err = float(np.max(np.abs(trace['theta_s'][first:end + 1] - truth)))
    out.update(baseline_window_start_s=first * ts * 1e-9, baseline_window_s=window_s,
               reference_rtol=1e-10, reference_wall_s=t_ref,
               engine_max_dtheta_s_vs_reference_rad=engine_err)
    for name, run in (('solve_ivp', _time_reference), ('control', _time_control)):
        if name == 'control' and importlib.util.find_spec('control') is None:
            report.row('engine.simulate vs control.input_output_response', f'{_num(speed)} x RT',
                       'n/a', '', 'python-control is not installed (pip install control)')
            continue
        picked = None
        for rtol in RTOL_LADDER:
            wall_b, theta = run(plant_params, commands, ts, rtol)
            err = float(np.max(np.abs(theta - truth)))
            if err <= ACCURACY:
                picked = (rtol, wall_b, err)
                break
        if picked is None:
            picked = (RTOL_LADDER[-1], wall_b, err)
        rtol, wall_b, err = picked
        x_rt = window_s / wall_b
        out.update({f'{name}_rtol': rtol, f'{name}_wall_s': wall_b,
                    f'{name}_x_realtime': x_rt, f'{name}_max_dtheta_s_rad': err})
        label = ('solve_ivp LSODA + events' if name == 'solve_ivp'
                 else 'control.input_output_response')
        reached = 'reaches' if err <= ACCURACY else 'does NOT reach'
        report.row(f'engine.simulate vs {label}', f'{_num(speed)} x RT', f'{_num(x_rt)} x RT',
                   f'{_num(speed / x_rt)} x', f'rtol {rtol:g}: {err:.1e} rad, {reached} '
                   f'{ACCURACY:g} rad')
    report.row('engine vs tight reference (rtol 1e-10): max |dtheta_s|', f'{engine_err:.2e} rad',
               '', '', f'goal <= {ACCURACY:g} rad')
    report.note(f'baselines over {end - first} ticks = {window_s:g} s from t = '
                f'{first * ts * 1e-9:g} s, driven by the engine\'s drive commands (ZOH); the '
                f'engine row is the whole {sim_s:g} s closed loop')

    # Plant.advance alone, fed the recorded drive commands (best of N by mean)
    us = _time_advance(config, [float(v) for v in trace['u_drive'][:-1]], ts, settings.repeat)
    out.update(plant_advance_us_mean=float(us.mean()), plant_advance_us_p50=float(
        np.percentile(us, 50)), plant_advance_us_p99=float(np.percentile(us, 99)))
    report.row(f'Plant.advance per tick (mean, best of {settings.repeat})',
               f'{_num(float(us.mean()))} us', '', '',
               f'p50 {_num(float(np.percentile(us, 50)))}, p99 '
               f'{_num(float(np.percentile(us, 99)))} us; '
               f'{_num(float(us.mean()) / (wall / ticks * 1e6) * 100)} % of a simulate tick')

    # substeps convergence
    n = int(config[PLANT]['substeps'])
    fine = {node: dict(values) for node, values in config.items()}
    fine[PLANT]['substeps'] = 2 * n
    trace2 = engine.simulate(fine)
    diff = float(np.max(np.abs(trace2['theta_s'] - trace['theta_s'])))
    out.update(substeps=n, substeps_max_dtheta_s_rad=diff)
    report.row(f'substeps {n} vs {2 * n}: max |dtheta_s| over the run', f'{diff:.2e} rad', '',
               '', 'goal: converged to <= 1e-6 rad')


# -- 2. lockstep node graph ----------------------------------------------------------------


def _graph_run(config: Config, preset: str, *, single: bool, duration: float,
               domains: Domains, workdir: Path, affinity: str = 'auto') -> dict[str, float]:
    """One experiment run through the Runner; loop-phase figures."""
    from servo_sim.cli.bench_ring import CpuWatch
    from servo_sim.cli.experiment import Runner
    with domains.fresh() as (domain, namespace):
        out = workdir / f'graph_{"sp" if single else "mp"}_{domain}'
        runner = Runner(name=preset, config=config, out=out, duration=duration,
                        single_process=single, namespace=namespace, progress=False,
                        drain_timeout=DRAIN_TIMEOUT_S, affinity=affinity, overwrite=True)
        watch = CpuWatch(lambda: {name: p.pid for name, p in list(runner.procs.items())},
                         lambda: getattr(runner, '_loop_start', 0.0),
                         lambda: getattr(runner, '_loop_end', 0.0))
        watch.start()
        try:
            with quiet_stderr():
                result = runner.run()
        finally:
            watch.stop()
    shutil.rmtree(out, ignore_errors=True)
    ticks = runner.ticks
    loop_s = getattr(result, 'loop_s', 0.0) or 0.0
    measured = loop_s if loop_s > 0 else result.wall_s
    return {'ticks': ticks, 'loop_s': measured, 'wall_s': result.wall_s,
            'drain_s': getattr(result, 'drain_s', float('nan')),
            'loop_only': loop_s > 0, 'ticks_per_s': ticks / measured,
            'cpu_us_per_tick': _cpu_per_tick(watch.cpu_s, ticks),
            'pinned': sorted(name for name in runner.cpus)}


def _cpu_per_tick(cpu_s: Mapping[str, float], ticks: int) -> dict[str, float]:
    """CPU microseconds per tick of each process over the loop phase, plus the total."""
    out = {name: value / ticks * 1e6 for name, value in cpu_s.items()}
    if out:
        out['total'] = sum(out.values())
    return out


def _ring_run(*, processes: bool, ticks: int, domains: Domains,
              affinity: str = 'auto') -> dict[str, float]:
    from servo_sim.cli.bench_ring import Ring
    with domains.fresh() as (_, namespace):
        result = Ring(ticks=ticks, processes=processes, namespace=namespace,
                      affinity=affinity).run()
    return {'ticks': result.ticks, 'loop_s': result.loop_s, 'ticks_per_s': result.ticks_per_s,
            'cpu_us_per_tick': _cpu_per_tick(result.cpu_s, result.ticks)}


def bench_graph(report: Report, settings: Settings, config: Config, preset: str,
                domains: Domains) -> dict[str, float]:
    """Section 2: lockstep ticks/s of the graph (with recorder) vs the floor ring."""
    from servo_sim.cli.bench_ring import count_hops
    hops = count_hops()
    out = report.section('graph', f'2. Lockstep node graph with the recorder ({preset}), '
                         f'{settings.graph_duration:g} s sim per run, best of '
                         f'{settings.repeat}')
    out['hops'] = {'critical_path': list(hops.critical_path),
                   'critical_hops': hops.critical_hops, 'publishes': hops.publishes,
                   'deliveries': hops.deliveries, 'loop_deliveries': hops.loop_deliveries}
    report.note(f'one tick = {hops.publishes} messages published, {hops.deliveries} '
                f'deliveries ({hops.loop_deliveries} to loop nodes, '
                f'{hops.deliveries - hops.loop_deliveries} to recorder + runner monitor); '
                f'critical path {hops.critical_hops} hops: ' + ' -> '.join(hops.critical_path))
    report.note('floor ring: the same nodes, topics, QoS, fan-out, raw JointState bytes and '
                'executor; each node forwards pre-encoded bytes, no model, no bag')
    ticks = round(settings.graph_duration * config[PLANT]['rate_hz'])
    workdir = Path(tempfile.mkdtemp(prefix='servo_bench_'))
    rates: dict[str, float] = {}
    modes = (('single_process', True, 'off', GOAL_SINGLE_PROCESS, '--single-process'),
             ('processes', False, 'auto', GOAL_PROCESSES, 'separate processes'),
             ('processes_unpinned', False, 'off', GOAL_PROCESSES,
              'separate processes, --affinity off'))
    runs: dict[str, tuple[list[dict[str, float]], list[dict[str, float]], list[str]]] = {
        key: ([], [], []) for key, *_ in modes}
    try:
        # interleaved, so that a slow phase of the machine hits every mode alike:
        # repetition 1 of every mode (graph, ring), then repetition 2 ...
        for _repeat in range(settings.repeat):
            for key, single, affinity, _goal, label in modes:
                graph, ring, errors = runs[key]
                for done, attempt in (
                        (graph, lambda: _graph_run(config, preset, single=single,
                                                   duration=settings.graph_duration,
                                                   domains=domains, workdir=workdir,
                                                   affinity=affinity)),
                        (ring, lambda: _ring_run(processes=not single, ticks=ticks,
                                                 domains=domains, affinity=affinity))):
                    try:
                        done.append(_retry(label, attempt))
                    except Exception as err:  # reported below; other figures go on
                        errors.append(str(err).splitlines()[0] if str(err) else repr(err))
        for key, single, affinity, goal, label in modes:
            graph, ring, errors = runs[key]
            g = _best([r['ticks_per_s'] for r in graph])
            f = _best([r['ticks_per_s'] for r in ring])
            ratio = f / g if graph and ring else float('nan')
            rates[key] = g
            out[key] = {'graph_ticks_per_s': g, 'floor_ticks_per_s': f, 'floor_over_graph': ratio,
                        'goal_ticks_per_s': goal, 'goal_floor_ratio': GOAL_FLOOR_RATIO,
                        'affinity': affinity, 'graph_runs': graph, 'floor_runs': ring,
                        'errors': errors}
            loop_only = all(r.get('loop_only') for r in graph)
            meets = ('goal met' if g >= goal and ratio <= GOAL_FLOOR_RATIO else
                     'goal missed' if graph and ring else '')
            report.row(f'{label}: ticks/s (graph vs floor)', _num(g), f'floor {_num(f)}',
                       f'{_num(ratio)} x',
                       f'goal >= {goal:.0f} and <= {GOAL_FLOOR_RATIO:g}x floor: {meets}'
                       + ('' if loop_only else ' (wall incl. start-up: Result has no loop_s)'))
            if graph:
                drains = [r['drain_s'] for r in graph
                          if math.isfinite(r.get('drain_s', math.nan))]
                report.note(f'{label}: graph runs ' + ', '.join(
                    _num(r['ticks_per_s']) for r in graph) + ' ticks/s; floor runs ' + ', '.join(
                    _num(r['ticks_per_s']) for r in ring) + ' ticks/s'
                    + (f'; recorder drain after the last tick {max(drains):.2f} s'
                       if drains else ''))
            g_cpu = _min_cpu(graph)
            f_cpu = _min_cpu(ring)
            if g_cpu and f_cpu:
                pinned = bool(graph and graph[0].get('pinned'))
                if pinned:
                    # the relay nodes share one CPU: their CPU per tick bounds the rate
                    g_relay, f_relay = _relay_cpu(g_cpu), _relay_cpu(f_cpu)
                    ceiling = (f'relay nodes on 1 CPU use graph {_num(g_relay)}, floor '
                               f'{_num(f_relay)} us/tick: ceiling graph {_num(1e6 / g_relay)}, '
                               f'floor {_num(1e6 / f_relay)} ticks/s')
                else:
                    # one process: one Python thread does the work (GIL); processes: all CPUs
                    cores = 1 if single else os.cpu_count() or 1
                    ceiling = (f'CPU-bound ceiling on {cores} CPU{"s" if cores > 1 else ""}: '
                               f'graph {_num(cores * 1e6 / g_cpu["total"])}, floor '
                               f'{_num(cores * 1e6 / f_cpu["total"])} ticks/s')
                report.row(f'{label}: CPU per tick, all processes', f'{_num(g_cpu["total"])} us',
                           f'floor {_num(f_cpu["total"])} us',
                           f'{_num(g_cpu["total"] / f_cpu["total"])} x', ceiling)
                if not single:
                    report.note('CPU us/tick by process, graph: ' + _cpu_text(g_cpu))
                    report.note('                        floor: ' + _cpu_text(f_cpu))
            for err in errors:
                report.note(f'{label}: failed run: {err}')
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return rates


def _min_cpu(runs: list[dict[str, Any]]) -> dict[str, float]:
    """The CPU breakdown of the run with the least total CPU per tick (the least disturbed)."""
    done = [r['cpu_us_per_tick'] for r in runs if r.get('cpu_us_per_tick', {}).get('total')]
    return min(done, key=lambda c: c['total']) if done else {}


def _relay_cpu(cpu: Mapping[str, float]) -> float:
    """CPU us per tick of the relay nodes: the processes ``--affinity auto`` pins to one CPU
    (all but the runner and ``experiment.SIDE_NODES``)."""
    return sum(v for k, v in cpu.items() if k not in ('self', 'total') and k not in SIDE_NODES)


def _cpu_text(cpu: Mapping[str, float]) -> str:
    names = {'self': 'runner', 'step_reference': 'reference', 'p_controller': 'p_ctrl',
             'lead_compensator': 'lead', 'friction_compensator': 'friction'}
    return ', '.join(f'{names.get(k, k)} {_num(v)}' for k, v in cpu.items() if k != 'total')


# -- 3. real-time mode ---------------------------------------------------------------------


def _percentiles(values_us: np.ndarray) -> dict[str, float]:
    if not len(values_us):
        return {'p50_us': float('nan'), 'p99_us': float('nan'), 'max_us': float('nan')}
    return {'p50_us': float(np.percentile(values_us, 50)),
            'p99_us': float(np.percentile(values_us, 99)), 'max_us': float(values_us.max())}


def deadline_loop(period_ns: int, duration_s: float) -> dict[str, float]:
    """Plain Python deadline-sleep loop (the plant's real-time loop without ROS or model).

    Sleeps to absolute deadlines; a late period is caught up, not skipped, and counts as a
    deadline miss when it starts more than one period late (the plant's definition).
    """
    clock = time.monotonic_ns
    n = max(1, round(duration_s * 1e9 / period_ns))
    periods = np.empty(n)
    lateness = np.empty(n)
    misses = 0
    last = clock()
    deadline = last + period_ns
    for k in range(n):
        delay = deadline - clock()
        if delay > 0:
            time.sleep(delay * 1e-9)
        now = clock()
        late = now - deadline
        if late > period_ns:
            misses += 1
        periods[k] = now - last
        lateness[k] = late
        last = now
        deadline += period_ns
    return {'ticks': n, 'deadline_misses': misses, 'miss_rate': misses / n,
            **{f'period_{k}': v for k, v in _percentiles(periods * 1e-3).items()},
            **{f'lateness_{k}': v for k, v in _percentiles(lateness * 1e-3).items()}}


def rcl_timer(period_ns: int, duration_s: float, domains: Domains) -> dict[str, float]:
    """An rcl wall timer at 1/period on the servo_sim executor: callbacks vs periods."""
    import rclpy

    from servo_sim.nodes.runtime import make_executor, release, Spinner
    with domains.fresh():
        rclpy.init(args=[])
        node = None
        executor = None
        try:
            node = rclpy.create_node('bench_timer')
            stamps: list[int] = []
            timer = node.create_timer(period_ns * 1e-9, lambda: stamps.append(
                time.monotonic_ns()))
            executor = make_executor()
            executor.add_node(node)
            spinner = Spinner(executor, node)
            start = time.monotonic_ns()
            end = start + int(duration_s * 1e9)
            while time.monotonic_ns() < end:
                spinner.spin()
            elapsed = time.monotonic_ns() - start
            timer.cancel()
        finally:
            release(executor, [node])
            rclpy.try_shutdown()
    expected = elapsed // period_ns
    got = len(stamps)
    periods = np.diff(np.array(stamps, dtype=np.int64)) * 1e-3 if got > 1 else np.array([])
    late = int(np.sum(periods > 2e-3 * period_ns)) if len(periods) else 0
    return {'expected': int(expected), 'callbacks': got,
            'skipped': int(max(0, expected - got)),
            'skipped_rate': max(0, expected - got) / expected if expected else float('nan'),
            'gaps_over_2_periods': late,
            **{f'period_{k}': v for k, v in _percentiles(periods).items()}}


def _diagnostics(bag: Path) -> dict[str, float]:
    """Values of the last plant diagnostics recorded in ``bag``."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    from servo_sim.bag.reader import BagReader
    last: dict[str, float] = {}
    with BagReader(bag) as reader:
        for msg in reader.messages():
            if not msg.topic.endswith('/diagnostics'):
                continue
            array = deserialize_message(msg.data, DiagnosticArray)
            for status in array.status:
                values: dict[str, float] = {}
                for kv in status.values:
                    with contextlib.suppress(ValueError):
                        values[kv.key] = float(kv.value)
                if 'tick' in values:
                    last = values
    return last


def _realtime_run(config: Config, preset: str, duration: float, domains: Domains,
                  workdir: Path, *, single_process: bool = False) -> dict[str, Any]:
    """The last plant diagnostics of a real-time run and its verdict (``verdict``: see
    :mod:`servo_sim.core.realtime`); a bag whose diagnostics hold no latency is kept for a
    look (its path under ``kept_bag``)."""
    from servo_sim.cli.experiment import Runner
    with domains.fresh() as (domain, namespace):
        out = workdir / f'realtime_{domain}'
        result = Runner(name=preset, config=config, out=out, duration=duration,
                        mode='realtime', namespace=namespace, progress=False,
                        single_process=single_process, drain_timeout=DRAIN_TIMEOUT_S).run()
    values: dict[str, Any] = dict(_diagnostics(out))
    if values and 'latency_p50_us' not in values:
        kept = Path(tempfile.mkdtemp(prefix='servo_bench_rt_no_latency_')) / out.name
        shutil.move(str(out), kept)
        values['kept_bag'] = str(kept)
    shutil.rmtree(out, ignore_errors=True)
    if not values:
        raise RuntimeError('no plant diagnostics in the real-time bag')
    if result.realtime is not None:
        values['verdict'] = result.realtime.to_dict()
    return values


#: (JSON key, row label, runner keyword arguments) of the real-time graph runs
REALTIME_PLACEMENTS = (('graph', 'separate processes', {}),
                       ('graph_single_process', '--single-process', {'single_process': True}))


def bench_realtime(report: Report, settings: Settings, config: Config, preset: str,
                   domains: Domains) -> None:
    """Section 3: real-time mode at the preset's rate, separate processes and one process,
    against a sleep loop and an rcl timer measured in the same run."""
    rate = config[PLANT]['rate_hz']
    period = tick_ns(rate)
    duration = settings.realtime_duration
    out = report.section('realtime', f'3. Real-time mode at {rate:g} Hz ({preset}, '
                         f'{duration:g} s each)')
    sleep = deadline_loop(period, duration)
    timer = rcl_timer(period, duration, domains)
    out.update(sleep_loop=sleep, rcl_timer=timer)
    sleep_p99_ticks = sleep['period_p99_us'] * 1e3 / period
    for key, label, kwargs in REALTIME_PLACEMENTS:
        workdir = Path(tempfile.mkdtemp(prefix='servo_bench_rt_'))
        try:
            graph = _retry(f'realtime run ({label})', lambda: _realtime_run(
                config, preset, duration, domains, workdir, **kwargs))
        except Exception as err:
            graph = {}
            report.failed(f'{label}: experiment --mode realtime', err)
            out[f'{key}_error'] = str(err)
        finally:
            shutil.rmtree(workdir, ignore_errors=True)
        out[key] = graph
        if not graph:
            continue
        if 'latency_p50_us' not in graph:
            report.note(f'{label}: no loop latency: no drive_command for a published tick '
                        f'came back before the plant\'s last diagnostics; the bag is kept: '
                        f'{graph.get("kept_bag")}')
        ticks = graph.get('tick', float('nan'))
        misses = graph.get('deadline_misses', float('nan'))
        graph['miss_rate'] = rate_g = misses / ticks if ticks else float('nan')
        ratio = rate_g / sleep['miss_rate'] if sleep['miss_rate'] else float('inf')
        report.row(f'{label}: deadline misses (> 1 period late)',
                   f'{misses:.0f}/{ticks:.0f} = {100 * rate_g:.2f} %',
                   f'sleep loop {100 * sleep["miss_rate"]:.2f} %',
                   f'{ratio:.1f}x' if math.isfinite(ratio) else ('-' if not rate_g else 'inf'),
                   'goal <= 2x the sleep loop')
        verdict = graph.get('verdict')
        if verdict:
            report.row(f'{label}: period p99', f'{verdict["period_p99"]:.2f} ticks',
                       f'sleep loop {sleep_p99_ticks:.2f} ticks', '',
                       f'limit {verdict["limits"]["period_ticks"]:g}')
            report.row(f'{label}: loop latency p99 (publish -> cmd)',
                       f'{_num(verdict["latency_p99"])} ticks', '', '',
                       f'limit {verdict["limits"]["latency_ticks"]:g} (goal)')
            report.row(f'{label}: real time held', 'yes' if verdict['held'] else 'NO', '', '',
                       '; '.join(verdict['reasons']))
        for what in ('period', 'latency'):
            report.note(f'{label}: {what} p50/p99/max {_num(graph.get(f"{what}_p50_us"))}/'
                        f'{_num(graph.get(f"{what}_p99_us"))}/'
                        f'{_num(graph.get(f"{what}_max_us"))} us (last 5,000 ticks)')
    report.note('a miss = a period starting > 1 period late (caught up, not skipped); the '
                'verdict and its p99s cover the whole run (servo_sim.core.realtime)')
    report.note(f'sleep loop: period p50/p99 {_num(sleep["period_p50_us"])}/'
                f'{_num(sleep["period_p99_us"])} us, wake-up lateness p50/p99 '
                f'{_num(sleep["lateness_p50_us"])}/{_num(sleep["lateness_p99_us"])} us; '
                f'rcl timer: {timer["callbacks"]} callbacks for {timer["expected"]} periods '
                f'({timer["skipped"]} skipped), period p50/p99 {_num(timer["period_p50_us"])}/'
                f'{_num(timer["period_p99_us"])} us, {timer["gaps_over_2_periods"]} gaps > 2 '
                f'periods')


# -- 4. recorder ---------------------------------------------------------------------------


def _loop_messages(trace: engine.Trace, ticks: int) -> list[tuple[int, bytes, int]]:
    """(topic index, CDR bytes, stamp) of ``ticks`` ticks of the 8 loop topics, realistic
    values from a simulated run (the bytes the graph's nodes publish)."""
    from servo_sim.core.cdr import encode_clock, encode_joint_state
    names = ('joint1',)
    s = trace.signals
    n = len(trace)
    out: list[tuple[int, bytes, int]] = []
    for k in range(ticks):
        j = k % n
        stamp = int(k * (trace.t_ns[1] - trace.t_ns[0]) if n > 1 else k)
        e = encode_joint_state
        msgs = (
            encode_clock(stamp),
            e(stamp_ns=stamp, names=names, position=(s['theta_s'][j],),
              velocity=(s['omega_s'][j],)),
            e(stamp_ns=stamp, names=names, position=(s['theta_m'][j],),
              velocity=(s['omega_m'][j],), effort=(s['current'][j],)),
            e(stamp_ns=stamp, names=names, position=(s['reference'][j],)),
            e(stamp_ns=stamp, names=names, position=(s['theta_meas'][j],),
              velocity=(s['omega_meas'][j],)),
            e(stamp_ns=stamp, names=names, position=(), effort=(s['u_controller'][j],)),
            e(stamp_ns=stamp, names=names, position=(), effort=(s['u_lead'][j],)),
            e(stamp_ns=stamp, names=names, position=(), effort=(s['u_drive'][j],)),
        )
        out.extend((index, data, stamp) for index, data in enumerate(msgs))
    return out


def bagwriter_rate(messages: list[tuple[int, bytes, int]], compression: str = 'zstd', *,
                   batched: bool = False) -> float:
    """Messages per second BagWriter.write sustains (bag creation excluded, finish included);
    ``batched``: BagWriter.write_many, each call what the open chunk still takes (the
    recorder's path)."""
    from servo_sim.bag.writer import BagWriter
    from servo_sim.nodes.recorder import LOOP_TOPICS
    workdir = Path(tempfile.mkdtemp(prefix='servo_bench_bag_'))
    try:
        writer = BagWriter(workdir / 'bag', compression=compression, overwrite=True)
        channels = [writer.add_topic(f'/bench{name}' if name.startswith('/')
                                     else f'/bench/{name}', type_name)
                    for name, _, type_name in LOOP_TOPICS]
        if batched:
            messages = [(channels[index], data, stamp, stamp)
                        for index, data, stamp in messages]
        write = writer.write
        start = time.perf_counter()
        if batched:
            done = 0
            while done < len(messages):
                room = writer.chunk_room
                writer.write_many(messages[done:done + room])
                done += room
        else:
            for index, data, stamp in messages:
                write(channels[index], data, stamp)
        writer.finish()
        return len(messages) / (time.perf_counter() - start)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def library_writer_rate(messages: list[tuple[int, bytes, int]]) -> float:
    """Messages per second of the mcap library's ``Writer`` configured as BagWriter's
    McapFileWriter (same bytes: zstd, 64 KiB chunks, flushed every 100 messages), written
    to a file and fsynced at the end like BagWriter.finish (file creation excluded)."""
    from mcap.writer import CompressionType, IndexType, Writer

    from servo_sim.bag.writer import DEFAULT_CHUNK_MESSAGES, DEFAULT_CHUNK_SIZE
    from servo_sim.nodes.recorder import LOOP_TOPICS
    with tempfile.TemporaryFile() as out:
        writer = Writer(out, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.ZSTD,
                        index_types=IndexType.ALL)
        writer.start(profile='ros2', library='bench')
        schema = writer.register_schema('sensor_msgs/msg/JointState', 'ros2msg', b'')
        channels = [writer.register_channel(name, 'cdr', schema, {})
                    for name, _, _ in LOOP_TOPICS]
        counts = [0] * len(channels)
        start = time.perf_counter()
        pending = 0
        for index, data, stamp in messages:
            counts[index] += 1
            writer.add_message(channels[index], stamp, data, stamp, counts[index])
            pending += 1
            if pending >= DEFAULT_CHUNK_MESSAGES:
                writer.flush()
                pending = 0
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
        return len(messages) / (time.perf_counter() - start)


def bench_recorder(report: Report, settings: Settings, trace: engine.Trace,
                   rates: Mapping[str, float]) -> None:
    """Section 4: the recorder's write path (BagWriter.write_many) in messages/s vs the
    graph's own message rate; BagWriter.write and the mcap library beside it."""
    from servo_sim.nodes.recorder import LOOP_TOPICS
    topics = len(LOOP_TOPICS)
    out = report.section('recorder', '4. Recorder: BagWriter (in-process, JointState/'
                         'Clock from a simulated run, zstd)')
    messages = _loop_messages(trace, settings.recorder_ticks)
    samples = [bagwriter_rate(messages, batched=True) for _ in range(settings.repeat)]
    batched = _best(samples)
    best = _best([bagwriter_rate(messages) for _ in range(settings.repeat)])
    out.update(bagwriter_batched_msgs_per_s=batched, bagwriter_msgs_per_s=best,
               samples=samples, messages=len(messages))
    for key, label in (('processes', 'separate processes'),
                       ('single_process', '--single-process')):
        graph = rates.get(key, float('nan')) * topics
        out[f'graph_{key}_msgs_per_s'] = graph
        report.row(f'BagWriter.write_many vs graph ({label})', f'{_num(batched)} msg/s',
                   f'graph {_num(graph)} msg/s', f'{_num(batched / graph)} x',
                   f'headroom; graph = ticks/s x {topics} loop topics')
    report.note(f'{len(messages)} messages ({settings.recorder_ticks} ticks x '
                f'{topics} topics), best of {settings.repeat}; per message '
                f'{1e6 / batched:.1f} us in batches of what the open chunk takes (the '
                f"recorder's path)")
    report.row('BagWriter.write (one call per message)', f'{_num(best)} msg/s',
               f'write_many {_num(batched)} msg/s', f'{_num(best / batched)} x',
               f'{1e6 / best:.1f} us per message')
    library = _best([library_writer_rate(messages) for _ in range(settings.repeat)])
    out.update(library_writer_msgs_per_s=library)
    report.row('MCAP writing: McapFileWriter (in BagWriter.write_many)',
               f'{_num(batched)} msg/s', f'mcap library Writer {_num(library)} msg/s',
               f'{_num(batched / library)} x',
               'same bytes (test/bag/test_mcap_file.py), both to a file, fsync at the end')
    stream, generic_decode, checked, theirs = codec_decode_us(messages)
    out.update(decode_us=stream, decode_generic_us=generic_decode,
               decode_generic_finite_us=checked, rclpy_deserialize_us=theirs)
    report.row('JointState decode (core.cdr.joint_state_decoder)', f'{_num(stream)} us',
               f'decode_joint_state {_num(generic_decode)} us (+ finite() '
               f'{_num(checked)} us), rclpy deserialize {_num(theirs)} us',
               f'{_num(theirs / stream)} x',
               "the nodes' path (nan/inf check included); why they subscribe raw")
    layout, generic, rclpy_us = codec_encode_us()
    out.update(encode_layout_us=layout, encode_generic_us=generic,
               rclpy_serialize_us=rclpy_us)
    report.row('JointState encode (core.cdr.joint_state_encoder)', f'{_num(layout)} us',
               f'encode_joint_state {_num(generic)} us, rclpy serialize {_num(rclpy_us)} us',
               f'{_num(generic / layout)} x', "the nodes' path: one layout built once")


def _mean_us(call: Callable[[int], Any], count: int) -> float:
    """Mean wall time [us] of ``call(k)`` over k = 0 .. count-1."""
    start = time.perf_counter()
    for k in range(count):
        call(k)
    return (time.perf_counter() - start) / count * 1e6


def _best_means_us(calls: tuple[Callable[[int], Any], ...], count: int,
                   rounds: int = 3) -> tuple[float, ...]:
    """The best of ``rounds`` :func:`_mean_us` of each call, the calls taking turns (so that
    the first one does not pay alone for a cold start)."""
    best = [math.inf] * len(calls)
    for _ in range(rounds):
        for i, call in enumerate(calls):
            best[i] = min(best[i], _mean_us(call, count))
    return tuple(best)


def codec_decode_us(messages: list[tuple[int, bytes, int]], count: int = 20000
                    ) -> tuple[float, float, float, float]:
    """Mean decode time [us] of a recorded JointState (best of 3 rounds): the stream decoder
    the nodes use (one per subscription, nan/inf refused), the generic decode_joint_state
    without and with ``finite()`` (the nodes' path before the stream decoder), rclpy's
    deserialize_message."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from servo_sim.core.cdr import decode_joint_state, joint_state_decoder
    data = next(d for _, d, _ in messages if len(d) > 40)
    decode = joint_state_decoder(finite=True)
    return _best_means_us(
        (lambda _: decode(data), lambda _: decode_joint_state(data),
         lambda _: decode_joint_state(data).finite(),
         lambda _: deserialize_message(data, JointState)), count)


def codec_encode_us(count: int = 20000) -> tuple[float, float, float]:
    """Mean encode time [us] of the plant's joint_states (1 joint, position and velocity;
    best of 3 rounds): the layout encoder the nodes use, the generic encode_joint_state,
    rclpy's serialize_message of a prebuilt message (same bytes, :mod:`test.core.test_cdr`)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from servo_sim.core.cdr import encode_joint_state, joint_state_encoder
    names = ('joint1',)
    encode = joint_state_encoder(names=names, position=1, velocity=1)
    position, velocity = (0.5,), (-1.25,)
    msg = JointState(name=list(names), position=list(position), velocity=list(velocity))
    return _best_means_us(
        (lambda k: encode(k, position, velocity),
         lambda k: encode_joint_state(stamp_ns=k, names=names, position=position,
                                      velocity=velocity),
         lambda _: serialize_message(msg)), count)


# -- main ----------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='servo_benchmark',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true',
                        help='short smoke run (about half a minute)')
    parser.add_argument('--json', type=Path, metavar='PATH', help='write the figures here')
    parser.add_argument('--preset', default='full_kp30', help='preset (default full_kp30)')
    parser.add_argument('--repeat', type=int, help='repetitions per measurement (best '
                        'reported; default 3, --quick 1)')
    parser.add_argument('--domain-base', type=int, help='first ROS_DOMAIN_ID to use (each '
                        'graph gets the next one; default random in 1..101)')
    parser.add_argument('--sections', default='model,graph,realtime,recorder',
                        help='comma-separated subset of model,graph,realtime,recorder')
    parser.add_argument('--markdown', type=Path, metavar='FILE',
                        help='write the figures as markdown tables between the SPEED markers '
                        'of FILE')
    parser.add_argument('--from-json', type=Path, metavar='PATH',
                        help='measure nothing: write --markdown from the figures of an '
                        'earlier --json')
    return parser


def _write_markdown(path: Path, data: Mapping[str, Any]) -> int:
    from servo_sim._docs import update_block
    from servo_sim.errors import ServoSimError
    try:
        update_block(path, MARKDOWN_BEGIN, MARKDOWN_END, markdown(data))
    except (OSError, ServoSimError) as err:
        print(f'servo_benchmark: {path}: cannot write the tables: {err}', file=sys.stderr)
        return 1
    print(f'tables written to {path}')
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``servo_benchmark``."""
    args = _parser().parse_args(argv)
    from servo_sim.errors import ServoSimError
    from servo_sim.presets import load
    if args.from_json:
        if not args.markdown:
            print('servo_benchmark: --from-json needs --markdown FILE', file=sys.stderr)
            return 2
        try:
            data = json.loads(args.from_json.read_text())
        except (OSError, ValueError) as err:
            print(f'servo_benchmark: {args.from_json}: {err}', file=sys.stderr)
            return 1
        return _write_markdown(args.markdown, data)
    settings = Settings.of(args.quick, args.repeat)
    sections = set(args.sections.split(','))
    try:
        preset, config = load(args.preset)
    except ServoSimError as err:
        print(f'servo_benchmark: {err}', file=sys.stderr)
        return 1
    report = Report()
    domains = Domains(args.domain_base)
    started = time.monotonic()
    report.data['machine'] = {'cpus': os.cpu_count(), 'cpu_model': _cpu_model(),
                              'load_avg_start': _load(), 'python': sys.version.split()[0],
                              'quick': settings.quick, 'preset': preset,
                              'date': time.strftime('%Y-%m-%d', time.gmtime())}
    kind = 'quick smoke run' if settings.quick else 'full run'
    print(f'servo_benchmark (pid {os.getpid()}): preset {preset}, {kind}, {os.cpu_count()} '
          f'CPUs, load average {_load()} at start', flush=True)
    failures = 0
    trace = None
    rates: dict[str, float] = {}
    for name, run in (
            ('model', lambda: bench_model(report, settings, config, preset)),
            ('graph', lambda: rates.update(bench_graph(report, settings, config, preset,
                                                       domains))),
            ('realtime', lambda: bench_realtime(report, settings, config, preset, domains))):
        if name not in sections:
            continue
        try:
            run()
        except Exception as err:  # one section failing must not hide the others
            failures += 1
            report.failed(f'section {name}', err)
    if 'recorder' in sections:
        try:
            trace = engine.simulate(config)
            bench_recorder(report, settings, trace, rates)
        except Exception as err:
            failures += 1
            report.failed('section recorder', err)
    for section in report.data.values():
        for value in section.values() if isinstance(section, dict) else ():
            if isinstance(value, dict) and value.get('errors'):
                failures += 1
    report.data['machine']['load_avg_end'] = _load()
    report.data['machine']['wall_s'] = time.monotonic() - started
    print(f'\nload average {_load()} at the end; {time.monotonic() - started:.0f} s in all. '
          f'Figures on a loaded machine are noisy: compare with the baselines of the same run.',
          flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report.data, indent=2, default=_json_default) + '\n')
        print(f'figures written to {args.json}')
    if args.markdown and _write_markdown(args.markdown, report.data):
        return 1
    return 1 if failures else 0


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return str(value)


if __name__ == '__main__':
    raise SystemExit(main())
