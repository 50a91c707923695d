"""Step-response metrics with python-control's ``step_info`` definitions.

Rise time 10-90 %, settling time 2 % (of the final value), overshoot and undershoot [%],
peak, peak time and steady-state value (the last sample), computed on the samples from the
step on (times relative to the step), plus the steady-state error against the reference
amplitude and the largest error over the final 10 % of the run (residual error).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


class _Record:
    """A metrics record: ``as_dict`` gives field name -> value (JSON-ready; NaN stays)."""

    def as_dict(self) -> dict[str, float]:
        """Field name -> value."""
        return asdict(self)   # type: ignore[call-overload]


@dataclass(frozen=True)
class StepInfo(_Record):
    """Step metrics (times [s], angles [rad], overshoot/undershoot [%])."""

    rise_time: float
    settling_time: float
    settling_min: float
    settling_max: float
    overshoot: float
    undershoot: float
    peak: float
    peak_time: float
    steady_state_value: float
    steady_state_error: float = math.nan
    residual_error: float = math.nan


def step_info(t: np.ndarray, y: np.ndarray, *, yfinal: float | None = None,
              settling_threshold: float = 0.02,
              rise_limits: tuple[float, float] = (0.1, 0.9)) -> StepInfo:
    """Metrics of the response ``y`` at times ``t`` [s], as ``control.step_info`` computes them.

    Times are returned on the scale of ``t`` (as python-control does); ``yfinal`` defaults
    to the last sample.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    inf_value = float(y[-1]) if yfinal is None else float(yfinal)
    sgn = np.sign(inf_value)
    nan = math.nan
    if inf_value == 0.0 or not math.isfinite(inf_value):
        return StepInfo(nan, nan, nan, nan, nan, nan, float(np.abs(y).max()),
                        float(t[np.abs(y).argmax()]), inf_value)
    lower = np.nonzero(sgn * (y - rise_limits[0] * inf_value) >= 0)[0]
    upper = np.nonzero(sgn * (y - rise_limits[1] * inf_value) >= 0)[0]
    tr_lower = int(lower[0]) if lower.size else 0
    tr_upper = int(upper[0]) if upper.size else 0
    rise_time = float(t[tr_upper] - t[tr_lower])
    outside = np.nonzero(np.abs(y / inf_value - 1) >= settling_threshold)[0]
    settled = int(outside[-1]) + 1 if outside.size else 0
    settling_time = float(t[settled]) if settled < len(t) else nan
    settling_min = float(min(y[tr_upper:].min(), inf_value))
    settling_max = float(max(y[tr_upper:].max(), inf_value))
    y_os = float((sgn * y).max())
    dy_os = abs(y_os) - abs(inf_value)
    overshoot = abs(100.0 * dy_os / inf_value) if dy_os > 0 else 0.0
    y_us = float(y[(sgn * y).argmin()])
    undershoot = -100.0 * y_us / inf_value if sgn * y_us < 0 else 0.0
    peak_index = int(np.abs(y).argmax())
    return StepInfo(rise_time=rise_time, settling_time=settling_time,
                    settling_min=settling_min, settling_max=settling_max,
                    overshoot=overshoot, undershoot=undershoot,
                    peak=float(abs(y[peak_index])), peak_time=float(t[peak_index]),
                    steady_state_value=inf_value)


def step_metrics(t_ns: np.ndarray, reference: np.ndarray, response: np.ndarray) -> StepInfo:
    """Metrics of a recorded step: from the first tick where the reference changes.

    Adds ``steady_state_error`` = amplitude - final value and ``residual_error`` = the largest
    |reference - response| over the last 10 % of the samples [rad].
    """
    reference = np.asarray(reference, dtype=float)
    response = np.asarray(response, dtype=float)
    moved = np.nonzero(reference != reference[0])[0]
    k0 = int(moved[0]) if moved.size else 0
    t = (np.asarray(t_ns[k0:], dtype=np.int64) - int(t_ns[k0])) * 1e-9
    y0 = response[k0] if moved.size else 0.0
    base = reference[k0 - 1] if k0 > 0 else 0.0
    amplitude = float(reference[-1] - base)
    info = step_info(t, response[k0:] - y0)
    tail = max(1, len(response) // 10)
    residual = float(np.abs(reference[-tail:] - response[-tail:]).max())
    values = info.as_dict()
    values.update(steady_state_value=info.steady_state_value + y0,
                  peak=float(response[k0:][np.abs(response[k0:] - y0).argmax()]),
                  settling_min=info.settling_min + y0, settling_max=info.settling_max + y0,
                  steady_state_error=amplitude + base - float(response[-1]),
                  residual_error=residual)
    return StepInfo(**values)


@dataclass(frozen=True)
class Tracking(_Record):
    """How a response follows a reference that is not a step, from the reference's start:
    RMS and largest |theta_i - theta_s| [rad]; for a sine, the gain |theta_s|/|theta_i| [1]
    and phase [deg] (negative: theta_s lags) of the fundamental over whole periods after
    ``settle`` [s]; nan where not defined."""

    rms_error: float
    max_error: float
    gain: float = math.nan
    phase_deg: float = math.nan


def _phasor(t: np.ndarray, x: np.ndarray, omega: float) -> complex:
    """Least-squares a + b sin(omega t) + c cos(omega t) of ``x``: the phasor b + jc."""
    basis = np.column_stack([np.ones_like(t), np.sin(omega * t), np.cos(omega * t)])
    (_, b, c), *_ = np.linalg.lstsq(basis, x, rcond=None)
    return complex(b, c)


def tracking_metrics(t_ns: np.ndarray, reference: np.ndarray, response: np.ndarray, *,
                     start_ns: int, frequency: float | None = None,
                     settle: float = 0.0) -> Tracking:
    """:class:`Tracking` of ``response`` against ``reference`` (per tick, times [ns]) from
    ``start_ns`` on; with ``frequency`` [Hz] also the sine's gain and phase, fitted over the
    whole periods that follow ``start_ns + settle`` [s]."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    on = t_ns >= start_ns
    error = np.asarray(reference, dtype=float)[on] - np.asarray(response, dtype=float)[on]
    if not error.size:
        return Tracking(math.nan, math.nan)
    rms, peak = float(np.sqrt(np.mean(error ** 2))), float(np.max(np.abs(error)))
    if not frequency:
        return Tracking(rms, peak)
    t = (t_ns - start_ns) * 1e-9
    periods = math.floor((t[-1] - settle) * frequency)
    if periods < 1:
        return Tracking(rms, peak)
    window = (t >= t[-1] - periods / frequency - 1e-12) & on
    omega = 2.0 * math.pi * frequency
    ref = _phasor(t[window], np.asarray(reference, dtype=float)[window], omega)
    out = _phasor(t[window], np.asarray(response, dtype=float)[window], omega)
    if abs(ref) == 0.0:
        return Tracking(rms, peak)
    ratio = out / ref
    phase = math.degrees(math.atan2(ratio.imag, ratio.real))
    return Tracking(rms, peak, float(abs(ratio)), phase)


@dataclass(frozen=True)
class Rejection(_Record):
    """How the load angle answers a disturbance that starts at t_d: the largest deviation
    |theta_s - theta_s(t_d)| after it [rad] and when [s after t_d], the deviation at the last
    tick [rad], and the recovery time [s after t_d]: from when on theta_s stays within
    ``band`` [rad] of its last value (nan if it never does)."""

    peak_deviation: float
    peak_time: float
    final_deviation: float
    recovery_time: float


def rejection_metrics(t_ns: np.ndarray, response: np.ndarray, *, start_ns: int,
                      band: float) -> Rejection:
    """:class:`Rejection` of ``response`` (per tick, times [ns]) to a disturbance starting
    at ``start_ns``; ``band`` [rad] is the recovery band around the final value."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    y = np.asarray(response, dtype=float)
    after = np.flatnonzero(t_ns >= start_ns)
    if not after.size:
        return Rejection(math.nan, math.nan, math.nan, math.nan)
    k0 = int(after[0])
    deviation = y[k0:] - y[k0]
    j = int(np.argmax(np.abs(deviation)))
    t = (t_ns[k0:] - t_ns[k0]) * 1e-9
    outside = np.flatnonzero(np.abs(y[k0:] - y[-1]) > band)
    recovery = 0.0 if not outside.size else (
        float(t[outside[-1] + 1]) if outside[-1] + 1 < len(t) else math.nan)
    return Rejection(float(abs(deviation[j])), float(t[j]), float(deviation[-1]), recovery)
