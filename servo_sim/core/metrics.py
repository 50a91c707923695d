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


@dataclass(frozen=True)
class StepInfo:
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

    def as_dict(self) -> dict[str, float]:
        """Plain dict (JSON-ready; NaN stays NaN)."""
        return asdict(self)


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
