"""servo_sim.core.realtime: quantiles against numpy, the verdict on made-up timings."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from servo_sim.core.realtime import Histogram, Limits, Timing, Verdict
from servo_sim.errors import ParameterError

TS = 1_000_000  # a 1 kHz tick [ns]


@pytest.mark.parametrize('q', [0.5, 0.9, 0.99, 0.999])
@pytest.mark.parametrize('seed', [1, 2])
def test_histogram_quantile_is_numpy_within_a_bin(q, seed):
    rng = np.random.default_rng(seed)
    data = np.exp(rng.normal(math.log(5e5), 1.0, 20_000)).astype(np.int64)  # ~0.5 ms
    hist = Histogram()
    for value in data:
        hist.add(int(value))
    exact = float(np.quantile(data, q, method='inverted_cdf'))
    # the upper edge of the bin holding the exact quantile: at most one bin (2.3 %) above
    assert exact <= hist.quantile(q) <= exact * 10 ** (1 / hist.per_decade) * (1 + 1e-12)
    assert hist.total == len(data) and hist.max_ns == data.max()


def test_histogram_edges():
    hist = Histogram()
    assert math.isnan(hist.quantile(0.99))
    for ns in (0, 5, 999):          # below the first bin
        hist.add(ns)
    hist.add(10 ** 18)              # beyond the last bin
    assert hist.counts[0] == 3 and hist.counts[-1] == 1
    assert hist.quantile(1.0) == 10 ** 18
    assert hist.quantile(0.5) == 1_000.0


def _timing(periods, latencies, *, limits=None, start_late=()):
    """Feed a Timing: period lengths [ticks] (each starting on its deadline unless its index
    is in ``start_late``: then 1.5 ticks after it) and latencies [ticks]."""
    timing = Timing(TS, limits)
    t = 0
    for j, length in enumerate(periods):
        start = t + round(length * TS)
        deadline = start - round(1.5 * TS) if j in start_late else start
        timing.period(start, deadline, t)
        t = start
    for value in latencies:
        timing.latency(round(value * TS))
    return timing


#: (periods [ticks], latencies [ticks], late starts, held, the reasons' beginnings)
CASES = {
    'on time': ([1.0] * 1000, [0.3] * 1000, (), True, ()),
    '1 % late starts is allowed': ([1.0] * 1000, [0.3] * 1000, range(10), True, ()),
    '1.1 % late starts is not': ([1.0] * 1000, [0.3] * 1000, range(11), False,
                                 ('11 periods started late',)),
    'a few long periods': ([1.0] * 990 + [2.5] * 10, [0.3] * 1000, (), True, ()),
    'many long periods': ([1.0] * 980 + [2.5] * 20, [0.3] * 1000, (), False,
                          ('20 periods longer than 2 ticks',)),
    'latency over a tick': ([1.0] * 1000, [0.3] * 980 + [1.2] * 20, (), False,
                            ('20 of 999 ticks answered later',)),
    'ticks never answered': ([1.0] * 1000, [0.3] * 950, (), False,
                             ('49 of 999 ticks answered later',)),
}


@pytest.mark.parametrize('name', sorted(CASES))
def test_verdict(name):
    periods, latencies, late, held, reasons = CASES[name]
    verdict = _timing(periods, latencies, start_late=set(late)).verdict(len(periods) + 1)
    assert verdict.held is held, verdict.summary()
    assert len(verdict.reasons) == len(reasons)
    for reason, start in zip(verdict.reasons, reasons):
        assert reason.startswith(start), verdict.reasons
    assert verdict.late_periods == len(late)
    assert verdict.periods == len(periods)
    assert verdict.summary().startswith('real time held:' if held else 'real time NOT held:')


def test_verdict_figures_are_the_data_quantiles():
    rng = np.random.default_rng(3)
    periods = rng.uniform(0.8, 1.3, 2000)
    latencies = rng.uniform(0.1, 0.6, 2000)
    verdict = _timing(periods, latencies).verdict(2001)
    for got, data in ((verdict.period_p99, periods), (verdict.latency_p99, latencies)):
        exact = float(np.quantile(np.round(data * TS), 0.99, method='inverted_cdf')) / TS
        assert exact <= got <= exact * 1.024


def test_the_last_answers_are_not_yet_due():
    """Right after the last tick, the answers of the ticks within the latency limit of the
    end are still on their way: not counted as missing."""
    timing = _timing([1.0] * 100, [0.5] * 99)   # ticks 0..98 answered, 99 and 100 not yet
    assert timing.verdict(101).unanswered == 0
    assert timing.verdict(103).unanswered == 2


def test_limits_from_the_plant_parameters_change_the_verdict():
    limits = Limits.from_params({'realtime.max_late_fraction': 0.05,
                                 'realtime.max_period': 3.0, 'realtime.max_latency': 2.0})
    periods, latencies = [1.0] * 960 + [2.5] * 40, [0.3] * 960 + [1.5] * 40
    assert not _timing(periods, latencies).verdict(1001).held
    assert _timing(periods, latencies, limits=limits).verdict(1001).held


@pytest.mark.parametrize('kwargs, match', [
    ({'late_fraction': 1.0}, 'late_fraction 1.0 is not allowed'),
    ({'late_fraction': -0.1}, 'late_fraction -0.1 is not allowed'),
    ({'period_ticks': 0.0}, 'period_ticks 0.0 is not allowed'),
    ({'latency_ticks': math.inf}, 'latency_ticks inf is not allowed'),
])
def test_bad_limits(kwargs, match):
    with pytest.raises(ParameterError, match=match) as info:
        Limits(**kwargs)
    assert isinstance(info.value, ValueError)


def test_verdict_round_trip_through_json():
    verdict = _timing([1.0] * 50 + [3.0] * 5, [0.2] * 40).verdict(56)
    again = Verdict.from_dict(json.loads(verdict.to_json()))
    assert again == verdict
    empty = Timing(TS).verdict(0)   # no period yet: nan quantiles become null and back
    assert math.isnan(Verdict.from_dict(json.loads(empty.to_json())).latency_p99)
    with pytest.raises(ValueError, match='not a real-time verdict'):
        Verdict.from_dict({'held': True})
