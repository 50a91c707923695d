"""``python -m servo_sim.cli.soak``: a long lockstep run of the node graph with the recorder.

Runs one preset through :class:`~servo_sim.cli.experiment.Runner` (separate processes) for
``--ticks`` ticks, samples the resident memory (``VmRSS``) of every node process once a
second, and afterwards reads the bag with the mcap library (not servo_sim's reader) to
check that every loop topic holds every tick once.  Prints one table: per process the RSS
at 10 % and at 95 % of the run, its growth, and the verdict; exit 0 when nothing was lost
and no process grew by more than ``--max-growth`` (MiB) between the two samples, else 1.

    python -m servo_sim.cli.soak --ticks 200000 --out /tmp/soak
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from servo_sim.errors import ServoSimError

#: growth of a process's RSS between 10 % and 95 % of the run that still counts as flat [MiB]
MAX_GROWTH_MIB = 8.0


def tick_topics() -> tuple[str, ...]:
    """The loop topics the recorder writes once per tick, as a graph without namespace
    names them (from the recorder's own LOOP_TOPICS)."""
    from servo_sim.nodes.recorder import LOOP_TOPICS
    return tuple(t if t.startswith('/') else f'/{t}' for t, _, _ in LOOP_TOPICS)


def rss_kib(pid: int) -> int | None:
    """Resident set size of process ``pid`` [KiB] (``/proc/PID/status``), None if gone."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except OSError:
        return None
    return None


@dataclass
class SoakReport:
    """What one soak run measured; RSS samples as (tick, KiB) per process name."""

    ticks: int
    wall_s: float
    samples: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    #: loop topic -> messages in the bag, and the ticks missing or repeated on it
    counts: dict[str, int] = field(default_factory=dict)
    bad_ticks: dict[str, int] = field(default_factory=dict)

    def at(self, name: str, fraction: float) -> int | None:
        """RSS [KiB] of ``name`` at the first sample at or after ``fraction`` of the run."""
        for tick, kib in self.samples.get(name, []):
            if tick >= fraction * self.ticks:
                return kib
        return None

    def growth_mib(self, name: str) -> float | None:
        """RSS growth of ``name`` from 10 % to 95 % of the run [MiB]."""
        start, end = self.at(name, 0.10), self.at(name, 0.95)
        return None if start is None or end is None else (end - start) / 1024.0

    @property
    def lost(self) -> int:
        """Ticks missing or repeated on the loop topics, in all."""
        return sum(self.bad_ticks.values())

    def flat(self, max_growth_mib: float = MAX_GROWTH_MIB) -> bool:
        """True if every process was sampled at 10 % and 95 % and grew by at most
        ``max_growth_mib`` in between."""
        growths = [self.growth_mib(name) for name in self.samples]
        return bool(growths) and all(g is not None and g <= max_growth_mib for g in growths)

    def table(self, max_growth_mib: float = MAX_GROWTH_MIB) -> str:
        """The report as a markdown table and a summary line."""
        rows = ['| process | RSS at 10 % [MiB] | RSS at 95 % [MiB] | growth [MiB] |',
                '|---|---:|---:|---:|']
        for name in self.samples:
            start, end, growth = self.at(name, 0.10), self.at(name, 0.95), \
                self.growth_mib(name)
            rows.append(f'| {name} | {_mib(start)} | {_mib(end)} | '
                        f'{"-" if growth is None else f"{growth:+.1f}"} |')
        messages = sum(self.counts.values())
        rows.append('')
        rows.append(f'{self.ticks} ticks in {self.wall_s:.0f} s; {messages} loop messages '
                    f'checked on {len(self.counts)} topics, {self.lost} ticks missing or '
                    f'repeated; memory {"flat" if self.flat(max_growth_mib) else "GROWS"} '
                    f'(limit {max_growth_mib:g} MiB per process)')
        return '\n'.join(rows)


def _mib(kib: int | None) -> str:
    return '-' if kib is None else f'{kib / 1024:.1f}'


def check_bag(bag: Path, ts_ns: int, ticks: int) -> tuple[dict[str, int], dict[str, int]]:
    """(messages per loop topic, ticks missing or repeated per loop topic) of ``bag``, read
    with the mcap library: ticks 0..``ticks`` once each."""
    from mcap.reader import make_reader
    topics = tick_topics()
    stamps: dict[str, list[int]] = {topic: [] for topic in topics}
    (mcap,) = bag.glob('*.mcap')
    with open(mcap, 'rb') as fh:
        for _, channel, message in make_reader(fh).iter_messages(topics=list(topics),
                                                                 log_time_order=False):
            stamps[channel.topic].append(message.log_time)
    expected = set(range(0, (ticks + 1) * ts_ns, ts_ns))
    counts = {topic: len(values) for topic, values in stamps.items()}
    bad = {topic: len(expected.symmetric_difference(values)) + len(values) - len(set(values))
           for topic, values in stamps.items()}
    return counts, bad


def soak(*, ticks: int, out: Path, preset: str = 'linear', sample_s: float = 1.0
         ) -> SoakReport:
    """Run ``preset`` for ``ticks`` ticks in lockstep, separate processes, recording into
    ``out`` (replaced); sample every node's RSS each ``sample_s`` [s]; check the bag."""
    from servo_sim.cli.experiment import Runner
    from servo_sim.presets import load
    name, config = load(preset)
    rate = config['plant']['rate_hz']
    runner = Runner(name=name, config=config, out=out, duration=ticks / rate,
                    progress=False, overwrite=True)
    report = SoakReport(ticks=ticks, wall_s=0.0)
    stop = threading.Event()

    def sample() -> None:
        while not stop.wait(sample_s):
            tick = max(runner.last_stamp, 0) // runner.ts_ns
            for node, proc in list(runner.procs.items()):
                kib = rss_kib(proc.pid)
                if kib is not None and proc.poll() is None:
                    report.samples.setdefault(node, []).append((tick, kib))
    sampler = threading.Thread(target=sample, daemon=True)
    start = time.monotonic()
    sampler.start()
    try:
        runner.run()
    finally:
        stop.set()
        sampler.join()
    report.wall_s = time.monotonic() - start
    report.counts, report.bad_ticks = check_bag(out, runner.ts_ns, ticks)
    return report


def main(argv: list[str] | None = None) -> int:
    """Command line; see the module docstring."""
    parser = argparse.ArgumentParser(prog='python -m servo_sim.cli.soak',
                                     description=__doc__.split('\n\n')[0])
    parser.add_argument('--ticks', type=int, default=200_000, help='ticks to run (200000)')
    parser.add_argument('--preset', default='linear', help='preset or parameter file')
    parser.add_argument('--out', type=Path, default=Path('/tmp/servo_sim_soak'),
                        help='bag directory (replaced)')
    parser.add_argument('--max-growth', type=float, default=MAX_GROWTH_MIB,
                        help=f'RSS growth per process that counts as flat [MiB] '
                             f'({MAX_GROWTH_MIB:g})')
    args = parser.parse_args(argv)
    if args.ticks < 100:
        parser.error(f'--ticks {args.ticks}: at least 100')
    try:
        report = soak(ticks=args.ticks, out=args.out, preset=args.preset)
    except ServoSimError as err:
        print(f'soak: error: {err}', file=sys.stderr)
        return 1
    print(report.table(args.max_growth))
    return 0 if report.lost == 0 and report.flat(args.max_growth) else 1


if __name__ == '__main__':
    sys.exit(main())
