"""Did a real-time run keep the wall clock?  Timing figures and their verdict.

The plant's deadline thread reports the start of every period, its executor the loop
latency of every tick (publishing tick k to receiving the command stamped t_k); this module
keeps whole-run counters and log-binned histograms of both (constant memory, however long
the run) and judges them against :class:`Limits`.  Pure: no rclpy.  Times are integer
nanoseconds; figures in ticks are multiples of the tick Ts.

Real time held means, over the whole run:

- at most ``late_fraction`` of the periods started more than one period after their
  deadline (the plant then integrated a tick with a command one tick staler than the
  servo at that rate would have had);
- the period between starts was at most ``period_ticks`` in all but ``late_fraction`` of
  the periods (its p99 for the default 1 %);
- the loop latency was at most ``latency_ticks`` in all but ``late_fraction`` of the ticks
  (p99), counting a tick whose command never came back as late: a command that comes back
  later than one tick misses the period it was computed for.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

from servo_sim.errors import ParameterError

#: the keys of a verdict in the plant's diagnostics (prefix) and the bag's custom_data
DIAGNOSTICS_PREFIX = 'realtime '
CUSTOM_DATA_KEY = 'servo_sim.realtime'


@dataclass(frozen=True)
class Limits:
    """What real time held means (see the module docstring)."""

    #: periods started late, periods longer than ``period_ticks`` and ticks answered later
    #: than ``latency_ticks``, each at most this fraction of the run
    late_fraction: float = 0.01
    #: the longest period between starts, but for ``late_fraction`` of them [ticks]
    period_ticks: float = 2.0
    #: the longest loop latency, but for ``late_fraction`` of the ticks [ticks]
    latency_ticks: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.late_fraction < 1.0:
            raise ParameterError(f'late_fraction {self.late_fraction!r} is not allowed; '
                                 f'expected 0 <= fraction < 1')
        for name in ('period_ticks', 'latency_ticks'):
            value = getattr(self, name)
            if not 0.0 < value < math.inf:
                raise ParameterError(f'{name} {value!r} is not allowed; expected a finite '
                                     f'number of ticks > 0')

    @classmethod
    def from_params(cls, values: Mapping[str, Any]) -> 'Limits':
        """The limits a plant's parameters set (``realtime.*``)."""
        return cls(late_fraction=float(values['realtime.max_late_fraction']),
                   period_ticks=float(values['realtime.max_period']),
                   latency_ticks=float(values['realtime.max_latency']))


class Histogram:
    """Counts of durations [ns] in log-spaced bins (``per_decade`` a decade from ``low_ns``),
    for quantiles in constant memory; a quantile is the upper edge of its bin (relative
    resolution 10**(1/per_decade) - 1: 2.3 % at 100 a decade)."""

    def __init__(self, *, low_ns: int = 1_000, decades: int = 8, per_decade: int = 100) -> None:
        self.low_ns = low_ns
        self.per_decade = per_decade
        self.counts = [0] * (decades * per_decade + 2)  # [0]: below low_ns, [-1]: above
        self.total = 0
        self.max_ns = 0

    def add(self, ns: int) -> None:
        """Count one duration [ns]."""
        if ns < self.low_ns:
            index = 0
        else:
            index = min(len(self.counts) - 1,
                        1 + int(math.log10(ns / self.low_ns) * self.per_decade))
        self.counts[index] += 1
        self.total += 1
        if ns > self.max_ns:
            self.max_ns = ns

    def quantile(self, q: float) -> float:
        """The q-quantile [ns] (upper bin edge, at most the largest value); nan if empty."""
        if not self.total:
            return math.nan
        rank = q * self.total
        seen = 0
        for index, count in enumerate(self.counts):
            seen += count
            if seen >= rank and count:
                if index == len(self.counts) - 1:
                    break   # beyond the last bin: only the largest value is known
                edge = self.low_ns * 10.0 ** (index / self.per_decade)
                return float(min(edge, self.max_ns))
        return float(self.max_ns)


@dataclass(frozen=True)
class Verdict:
    """The verdict on a real-time run and the figures it rests on."""

    held: bool
    #: periods (ticks) the plant advanced
    periods: int
    #: periods started more than one period after their deadline
    late_periods: int
    #: periods longer than the period limit
    long_periods: int
    #: ticks answered later than the latency limit, and ticks never answered
    late_answers: int
    unanswered: int
    #: p99 of the period and of the loop latency [ticks] (histogram bin edges)
    period_p99: float
    latency_p99: float
    limits: Limits = field(default_factory=Limits)
    #: what failed, one phrase each (empty when held)
    reasons: tuple[str, ...] = ()

    @property
    def late_fraction(self) -> float:
        """late_periods / periods (0 for no periods)."""
        return self.late_periods / self.periods if self.periods else 0.0

    def summary(self) -> str:
        """One line: the verdict and its figures against the limits."""
        lim = self.limits
        head = 'real time held' if self.held else 'real time NOT held'
        return (f'{head}: {100 * self.late_fraction:.2f} % of {self.periods} periods '
                f'started late (limit {100 * lim.late_fraction:g} %), period p99 '
                f'{_ticks(self.period_p99)} (limit {lim.period_ticks:g}), loop latency p99 '
                f'{_ticks(self.latency_p99)} (limit {lim.latency_ticks:g})'
                + (f', {self.unanswered} ticks never answered' if self.unanswered else '')
                + (f' -- {"; ".join(self.reasons)}' if self.reasons else ''))

    def to_dict(self) -> dict[str, Any]:
        """Plain values (JSON): the verdict, its figures and limits."""
        out = asdict(self)
        out['reasons'] = list(self.reasons)
        out['late_fraction'] = self.late_fraction
        return out

    def to_json(self) -> str:
        """:meth:`to_dict` as JSON (nan as null)."""
        return json.dumps(_no_nan(self.to_dict()), sort_keys=True)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> 'Verdict':
        """Inverse of :meth:`to_dict` (ValueError naming what is missing or wrong)."""
        try:
            limits = Limits(**{k: float(v) for k, v in data['limits'].items()})
            return cls(held=bool(data['held']), periods=int(data['periods']),
                       late_periods=int(data['late_periods']),
                       long_periods=int(data['long_periods']),
                       late_answers=int(data['late_answers']),
                       unanswered=int(data['unanswered']),
                       period_p99=_float(data['period_p99']),
                       latency_p99=_float(data['latency_p99']), limits=limits,
                       reasons=tuple(str(r) for r in data.get('reasons', ())))
        except (KeyError, TypeError, AttributeError) as err:
            raise ValueError(f'not a real-time verdict: {err!r} missing or wrong') from err


def _float(value: Any) -> float:
    return math.nan if value is None else float(value)


def _no_nan(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _no_nan(v) for k, v in value.items()}
    return value


def _ticks(value: float) -> str:
    return 'n/a' if math.isnan(value) else f'{value:.2f} ticks'


class Timing:
    """Whole-run timing of a real-time plant at tick ``ts_ns`` [ns].

    :meth:`period` is called by the deadline thread, :meth:`latency` by the executor; each
    only adds to its own counters (no lock needed for the figures' purpose).
    """

    def __init__(self, ts_ns: int, limits: Limits | None = None) -> None:
        self.ts_ns = ts_ns
        self.limits = limits or Limits()
        self.periods = 0
        self.late_periods = 0
        self.long_periods = 0
        self.answers = 0
        self.late_answers = 0
        self.period_hist = Histogram()
        self.latency_hist = Histogram()

    def period(self, start_ns: int, deadline_ns: int, previous_ns: int) -> None:
        """A period started at ``start_ns`` for ``deadline_ns``; the previous one started at
        ``previous_ns`` [ns, monotonic]."""
        self.periods += 1
        if start_ns - deadline_ns > self.ts_ns:
            self.late_periods += 1
        length = start_ns - previous_ns
        if length > self.limits.period_ticks * self.ts_ns:
            self.long_periods += 1
        self.period_hist.add(length)

    def latency(self, ns: int) -> None:
        """The command of a tick came back ``ns`` [ns] after the tick was published."""
        self.answers += 1
        if ns > self.limits.latency_ticks * self.ts_ns:
            self.late_answers += 1
        self.latency_hist.add(ns)

    def verdict(self, published: int) -> Verdict:
        """The verdict after ``published`` ticks were published (tick 0 included); the
        answers of the last ticks, within the latency limit of the end, are not yet due."""
        lim = self.limits
        due = max(0, published - 1 - math.ceil(lim.latency_ticks))
        unanswered = max(0, due - self.answers)
        allowed = lim.late_fraction
        reasons = []
        n = max(self.periods, 1)
        if self.late_periods > allowed * n:
            reasons.append(f'{self.late_periods} periods started late')
        if self.long_periods > allowed * n:
            reasons.append(f'{self.long_periods} periods longer than {lim.period_ticks:g} '
                           f'ticks')
        late = self.late_answers + unanswered
        if late > allowed * max(due, 1):
            reasons.append(f'{late} of {due} ticks answered later than '
                           f'{lim.latency_ticks:g} tick(s) or not at all')
        return Verdict(held=not reasons, periods=self.periods, late_periods=self.late_periods,
                       long_periods=self.long_periods, late_answers=self.late_answers,
                       unanswered=unanswered,
                       period_p99=self.period_hist.quantile(0.99) / self.ts_ns,
                       latency_p99=self.latency_hist.quantile(0.99) / self.ts_ns,
                       limits=lim, reasons=tuple(reasons))
