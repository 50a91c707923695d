"""``report``: step metrics, figures and the paper's claims for recorded experiments.

    report BAG_DIR... [--fig-dir DIR] [--no-figures]

For every bag: decode the per-tick trace, compute the step metrics, print them as a table,
write ``BAG_DIR/metrics.json`` and ``BAG_DIR/response.png``.  When the bags include the
presets a paper figure compares, write that comparison figure (fig3_saturation.png,
fig6_friction.png, fig8_backlash.png, fig9_full.png) next to the bags (the parent directory
of the first bag of the comparison, or ``--fig-dir``).  Then print PASS/FAIL for each of the
paper's claims (servo_sim.core.claims) the bags allow to check.

Exit codes: 0 every checked claim passes (or none applies); 1 a bag cannot be read or an
output cannot be written (one line naming the file, nothing written); 3 a claim fails.

This module also holds the metrics table and the ``metrics.json`` writer the ``experiment``
runner uses, so both write the same file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from servo_sim.core.engine import Trace
from servo_sim.core.metrics import StepInfo, step_metrics
from servo_sim.core.realtime import CUSTOM_DATA_KEY, Verdict
from servo_sim.errors import one_line, ReportError, ServoSimError
from servo_sim.params import PLANT
from servo_sim.presets import PRESETS

#: (StepInfo field, column title with unit, format) of the metrics table.
METRIC_COLUMNS = (('rise_time', 'rise s', '.3f'), ('settling_time', 'settle s', '.3f'),
                  ('overshoot', 'overshoot %', '.2f'), ('undershoot', 'undershoot %', '.2f'),
                  ('peak', 'peak rad', '.4f'), ('peak_time', 'peak t s', '.3f'),
                  ('steady_state_value', 'final rad', '.4f'),
                  ('steady_state_error', 'ss error rad', '+.4f'),
                  ('residual_error', 'residual rad', '.4f'))
METRICS_FILE = 'metrics.json'
#: exit code when a claim fails (1 is kept for unreadable bags / unwritable outputs)
EXIT_CLAIM_FAILED = 3

#: comparison figure -> presets it needs, in panel order
COMPARISONS = {
    'fig3': ('linear', 'saturation'),
    'fig6': ('friction', 'friction_compensated'),
    'fig8': ('backlash', 'backlash_compensated'),
    'fig9': ('full_kp10', 'full_kp30'),
}
#: subtitle of a preset's panel in a side-by-side comparison
PANEL_TITLES = {
    'friction': 'LuGre, uncompensated',
    'friction_compensated': 'adaptive friction compensation',
    'backlash': 'P controller only',
    'backlash_compensated': 'with the lead compensator',
}


# --- shared with the experiment runner ------------------------------------------------------
def metrics_table(rows: Iterable[tuple[str, StepInfo]]) -> str:
    """Text table of ``(label, metrics)`` rows, one column per :data:`METRIC_COLUMNS`."""
    rows = list(rows)
    width = max([22] + [len(label) + 2 for label, _ in rows])
    head = f'{"experiment":{width}s}' + ''.join(f'{t:>14s}' for _, t, _ in METRIC_COLUMNS)
    lines = [head]
    for label, info in rows:
        values = info.as_dict()
        lines.append(f'{label:{width}s}' + ''.join(
            f'{format(values[key], fmt):>14s}' for key, _, fmt in METRIC_COLUMNS))
    return '\n'.join(lines)


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def metrics_record(preset: str, ticks: int, info: StepInfo,
                   wall_s: float | None = None,
                   realtime: Verdict | None = None) -> dict[str, Any]:
    """The content of ``metrics.json``: preset, ticks, optional wall_s [s], metrics, and for
    a real-time run its verdict (``realtime``: held, figures, limits; see
    :mod:`servo_sim.core.realtime`).

    Metric values in SI (times s, angles rad, overshoot/undershoot %); a metric that is not
    defined (e.g. no settling within the run) is ``null`` so the file is strict JSON.
    """
    record: dict[str, Any] = {'preset': preset, 'ticks': ticks}
    if wall_s is not None:
        record['wall_s'] = wall_s
    record['metrics'] = {k: _finite_or_none(v) for k, v in info.as_dict().items()}
    if realtime is not None:
        record['realtime'] = json.loads(realtime.to_json())
    return record


def write_metrics(bag: Path, preset: str, ticks: int, info: StepInfo,
                  wall_s: float | None = None, realtime: Verdict | None = None) -> Path:
    """Write ``bag/metrics.json`` (atomically); keep a recorded ``wall_s`` if none is given."""
    path = Path(bag) / METRICS_FILE
    if wall_s is None:
        try:
            old = json.loads(path.read_text())
            if old.get('ticks') == ticks and isinstance(old.get('wall_s'), (int, float)):
                wall_s = float(old['wall_s'])
        except (OSError, ValueError, AttributeError):
            pass
    text = json.dumps(metrics_record(preset, ticks, info, wall_s, realtime), indent=2,
                      allow_nan=False) + '\n'
    tmp = path.with_name(f'.{METRICS_FILE}.tmp')
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


# --- reading ---------------------------------------------------------------------------
@dataclass
class Recording:
    """One bag: its directory (where outputs go), preset name, trace and step metrics."""

    bag: Path
    preset: str
    trace: Trace
    metrics: StepInfo
    #: a real-time recording's verdict (the bag's custom_data), None for lockstep
    realtime: Verdict | None = None

    @property
    def label(self) -> str:
        """Row label: the preset, plus the directory name when it differs."""
        return self.preset if self.bag.name == self.preset else f'{self.preset} [{self.bag}]'


#: what decoding a damaged bag can raise besides BagError
_READ_ERRORS = (ServoSimError, OSError, ValueError, struct.error, KeyError, IndexError,
                TypeError, EOFError)


def _one_line(bag: Path, err: BaseException) -> str:
    text = one_line(err)
    return text if str(bag) in text else f'{bag}: {text}'


def load_recording(bag: str | Path) -> Recording:
    """Read one bag directory (or .mcap file); ReportError with one line naming it."""
    from servo_sim.bag.reader import BagReader
    from servo_sim.bag.trace import embedded_config, read_trace
    bag = Path(bag)
    try:
        with BagReader(bag) as reader:
            custom = reader.custom_data
        config = embedded_config(custom)
        lockstep = not config or config[PLANT]['mode'] == 'lockstep'
        trace = read_trace(bag, strict=lockstep)
    except _READ_ERRORS as err:
        raise ReportError(_one_line(bag, err)) from err
    if len(trace) < 2:
        raise ReportError(f'{bag}: only {len(trace)} tick(s) recorded, need 2 or more')
    for name in ('reference', 'theta_s'):
        if not all(math.isfinite(v) for v in trace[name]):
            raise ReportError(f'{bag}: signal {name} is missing or not finite')
    directory = bag if bag.is_dir() else bag.parent   # an .mcap file: outputs beside it
    preset = custom.get('servo_sim.preset') or directory.name
    info = step_metrics(trace.t_ns, trace['reference'], trace['theta_s'])
    return Recording(directory, preset, trace, info, recorded_verdict(custom, bag))


def recorded_verdict(custom_data: dict[str, str], bag: Path) -> Verdict | None:
    """The real-time verdict a bag's custom_data holds (None if none, or if it is unreadable:
    then with a note)."""
    text = custom_data.get(CUSTOM_DATA_KEY)
    if not text:
        return None
    try:
        return Verdict.from_dict(json.loads(text))
    except ValueError as err:
        print(f'report: note: {bag}: {CUSTOM_DATA_KEY} is not a verdict ({one_line(err)}); '
              f'left out', file=sys.stderr)
        return None


# --- figures and claims ------------------------------------------------------------------
def _by_preset(recordings: Sequence[Recording]) -> dict[str, Recording]:
    """First recording of each preset (later ones with the same preset are noted)."""
    out: dict[str, Recording] = {}
    for rec in recordings:
        if rec.preset in out:
            print(f'report: note: {rec.bag} repeats preset {rec.preset!r}; comparisons use '
                  f'{out[rec.preset].bag}', file=sys.stderr)
            continue
        out[rec.preset] = rec
    return out


def write_figures(recordings: Sequence[Recording], presets: dict[str, Recording],
                  fig_dir: Path | None = None) -> list[Path]:
    """Per-bag response.png and the comparison figures ``presets`` allow; their paths.

    ``presets``: preset name -> the recording compared (see :func:`_by_preset`).
    """
    from servo_sim import figures
    written = []
    for rec in recordings:
        verdict = rec.realtime
        written.append(figures.response_figure(
            rec.trace, rec.metrics, name=rec.label, path=rec.bag / figures.RESPONSE_FILE,
            note=verdict.summary() if verdict else '', warn=bool(verdict and not verdict.held)))
    for key, needed in COMPARISONS.items():
        if not all(p in presets for p in needed):
            continue
        a, b = (presets[p] for p in needed)
        parent = a.bag.parent if a.bag.name else a.bag.resolve().parent
        path = (fig_dir or parent) / figures.COMPARISON_FILES[key]
        if key == 'fig3':
            written.append(figures.fig3_saturation(a.trace, b.trace, path=path))
        elif key == 'fig9':
            written.append(figures.fig9_full(a.trace, b.trace, (a.metrics, b.metrics),
                                             path=path))
        else:
            title = {'fig6': 'Fig. 6 - effect of friction (a) and friction compensation (b)',
                     'fig8': 'Fig. 8 - effect of backlash (a) and compensation of '
                             'backlash (b)'}[key]
            panels = [(f'{rec.preset}: {PANEL_TITLES[rec.preset]}',
                       [figures.Curve(rec.trace, r'response $\theta_s$')], rec.metrics)
                      for rec in (a, b)]
            written.append(figures.side_by_side(panels, title=title, path=path))
    return written


def claims_of(presets: dict[str, Recording]) -> list[Any]:
    """The paper's claims (servo_sim.core.claims.Claim) the recorded presets allow."""
    from servo_sim.core.claims import check_claims
    return check_claims({p: rec.trace for p, rec in presets.items()})


# --- command line ------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='report', description=__doc__.split('\n')[0])
    parser.add_argument('bags', nargs='+', type=Path, metavar='BAG_DIR',
                        help='bag directories recorded by experiment/recorder')
    parser.add_argument('--fig-dir', type=Path,
                        help='directory of the comparison figures (default: next to the bags)')
    parser.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``report``; see the module docstring for the exit codes."""
    args = _parser().parse_args(argv)
    recordings: list[Recording] = []
    failed = False
    for bag in args.bags:
        try:
            recordings.append(load_recording(bag))
        except ReportError as err:
            print(f'report: {err}', file=sys.stderr)
            failed = True
    if failed:
        return 1
    presets = _by_preset(recordings)
    try:
        for rec in recordings:
            write_metrics(rec.bag, rec.preset, len(rec.trace), rec.metrics,
                          realtime=rec.realtime)
        print(metrics_table((rec.label, rec.metrics) for rec in recordings))
        for rec in recordings:
            if rec.realtime is not None:
                print(f'{rec.label}: {rec.realtime.summary()}')
        if not args.no_figures:
            for path in write_figures(recordings, presets, args.fig_dir):
                print(f'figure: {path}')
    except OSError as err:
        print(f'report: {err.filename or ""}: cannot write: {err.strerror or err}',
              file=sys.stderr)
        return 1
    claims = claims_of(presets)
    for claim in claims:
        print(f'{"PASS" if claim.passed else "FAIL"}  {claim.name}: {claim.numbers}')
    failures = sum(not c.passed for c in claims)
    if not claims:
        print(f'claims: none apply to these bags (they compare bags of the paper\'s presets: '
              f'{", ".join(PRESETS)})')
    elif failures:
        print(f'report: {failures} of {len(claims)} claims FAIL', file=sys.stderr)
        return EXIT_CLAIM_FAILED
    else:
        print(f'claims: all {len(claims)} PASS')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
