"""The paper's claims of SPEC §4 as pure, numeric checks on the presets' step responses.

Each claim is a pure function of the runs of the presets it compares and returns a
:class:`Claim` ``(name, passed, numbers)`` where ``numbers`` is a one-line text with the
measured values and the threshold, ready for a ``PASS``/``FAIL`` line of the CLI.

A *run* is anything with ``t_ns`` (integer sim time [ns], attribute or key) and the signals
``reference`` and ``theta_s`` by key: the engine's :class:`~servo_sim.core.engine.Trace`, or a
mapping of arrays decoded from a bag.  Metrics are those of
:func:`servo_sim.core.metrics.step_metrics`.

Thresholds (the reasons are with the constants below) are deliberately far from the values
the presets give, so a claim fails only when the effect is really gone, not on a
discretisation detail.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np

from servo_sim.core.metrics import StepInfo, step_metrics

# --- thresholds ------------------------------------------------------------------------
#: saturation (Fig. 3, "output delayed"): at 12 V the load speed is limited to about
#: 12 V / (K_e I) ~ 2 rad/s, so the 1 rad step cannot reach its midpoint before ~0.25 s
#: plus the acceleration, whereas the linear loop starts with 40 V.  0.05 s is 50 ticks,
#: far above the tick resolution (1 ms) and well below the expected ~0.15 s.
SATURATION_MIN_DELAY = 0.05
#: friction (Fig. 6a, "considerable steady-state error"): the loop stops where the motor
#: torque K_m * i no longer beats friction, alpha_0 = 0.1 N*m (static alpha_0 + alpha_1 =
#: 0.15 N*m), i.e. (0.1..0.15) R_a/K_m = 1.9..2.9 V of controller output, i.e. 0.05..0.07 rad
#: of error at K_P K_T = 40 V/rad.  0.03 rad (3 % of the step, beyond the 2 % settling band)
#: is "considerable" and well below that.
FRICTION_MIN_SSE = 0.03
#: friction_compensated (Fig. 6b, "approximately gone"): the error must drop to < 30 % of the
#: uncompensated one (a compensator that only shaves a little off does not qualify)...
COMPENSATED_MAX_SSE_RATIO = 0.3
#: ... while "overshoot appears": at least 5 percentage points more than without it
#: (the uncompensated friction loop has none; 5 points is far above rounding of the peak)...
COMPENSATED_MIN_EXTRA_OVERSHOOT = 5.0
#: backlash (Fig. 8a, "steady-state error"): the play 2D = 0.04 rad leaves the load anywhere
#: within +-D = 0.02 rad of the gear; a residual of more than 0.005 rad (a quarter of D) over
#: the last 10 % of the run is an error no encoder/tick artefact explains (ideal encoder).
BACKLASH_MIN_RESIDUAL = 0.005
#: backlash_compensated (Fig. 8b, "error gone"): below 0.001 rad = 5 % of D.
BACKLASH_COMPENSATED_MAX_RESIDUAL = 0.001

#: friction_dither (beyond the paper, which names dither as a remedy): the residual error
#: (which includes the ripple the dither leaves at the load) must drop below the same 30 %
#: of the uncompensated steady-state error that the adaptive compensator has to reach
DITHER_MAX_RESIDUAL_RATIO = 0.3

#: dead_zone (beyond the paper): a drive dead zone of +-2 V stops the P loop once
#: K_P K_T |error| < 2 V, i.e. 0.05 rad short at 40 V/rad; 0.03 rad is "considerable", as for
#: friction.  dead_zone_compensated: the exact inverse leaves the linear loop, below 0.001 rad
DEAD_ZONE_MIN_SSE = 0.03
DEAD_ZONE_COMPENSATED_MAX_RESIDUAL = 0.001
#: encoder_limit_cycle (beyond the paper): over the last third of the run the load swings by
#: more than 0.005 rad peak to peak (a fifth of the 0.0245 rad count, 25 times what the same
#: loop shows with the ideal encoder) and crosses its mean at least 8 times (4 periods)
LIMIT_CYCLE_MIN_PTP = 0.005
LIMIT_CYCLE_MIN_CROSSINGS = 8


class Claim(NamedTuple):
    """Outcome of one claim: ``name``, ``passed`` and the measured ``numbers`` (text)."""

    name: str
    passed: bool
    numbers: str


def _arrays(run: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t_ns = getattr(run, 't_ns', None)
    if t_ns is None:
        t_ns = run['t_ns']
    return (np.asarray(t_ns, dtype=np.int64), np.asarray(run['reference'], dtype=float),
            np.asarray(run['theta_s'], dtype=float))


def metrics_of(run: Any) -> StepInfo:
    """Step metrics of a run's load angle."""
    return step_metrics(*_arrays(run))


def midpoint_time(run: Any) -> float:
    """First sim time [s] from the step on at which theta_s has covered half the step.

    Half the step is measured from theta_s at the step tick; NaN if it never gets there.
    """
    t_ns, reference, theta = _arrays(run)
    moved = np.nonzero(reference != reference[0])[0]
    if not moved.size:
        return float('nan')
    k0 = int(moved[0])
    amplitude = reference[-1] - reference[0]
    level = theta[k0] + 0.5 * amplitude
    reached = np.nonzero(np.sign(amplitude) * (theta[k0:] - level) >= 0.0)[0]
    return float(t_ns[k0 + reached[0]] * 1e-9) if reached.size else float('nan')


def saturation_delays(linear: Any, saturation: Any) -> Claim:
    """Fig. 3: the saturated response is delayed and decreased against the linear one."""
    t_lin, t_sat = midpoint_time(linear), midpoint_time(saturation)
    delay = t_sat - t_lin
    t_ns, _, theta_lin = _arrays(linear)
    k = int(np.argmin(np.abs(t_ns * 1e-9 - t_lin))) if np.isfinite(t_lin) else 0
    theta_sat = _arrays(saturation)[2]   # same rate and step time as the linear run
    y_lin, y_sat = float(theta_lin[k]), float(theta_sat[min(k, len(theta_sat) - 1)])
    passed = bool(delay > SATURATION_MIN_DELAY and y_sat < y_lin)
    return Claim('saturation: output delayed and decreased vs linear', passed,
                 f't50 linear {t_lin:.3f} s, saturation {t_sat:.3f} s, delay {delay:.3f} s '
                 f'(> {SATURATION_MIN_DELAY} s); at t={t_lin:.3f} s theta_s {y_sat:.4f} rad '
                 f'< linear {y_lin:.4f} rad')


def _error_above(name: str, info: StepInfo, minimum: float) -> Claim:
    """|steady-state error| > ``minimum`` [rad]."""
    sse = abs(info.steady_state_error)
    return Claim(name, bool(sse > minimum), f'|sse| {sse:.4f} rad (> {minimum} rad)')


def _residual_below(name: str, info: StepInfo, maximum: float) -> Claim:
    """Residual error < ``maximum`` [rad]."""
    res = info.residual_error
    return Claim(name, bool(res < maximum), f'residual {res:.5f} rad (< {maximum} rad)')


def friction_error(friction: StepInfo) -> Claim:
    """Fig. 6a: friction leaves a considerable steady-state error."""
    return _error_above('friction: considerable steady-state error', friction,
                        FRICTION_MIN_SSE)


def friction_compensation(friction: StepInfo, compensated: StepInfo) -> Claim:
    """Fig. 6b: error approximately gone, overshoot appears, settling time increases."""
    sse0, sse1 = abs(friction.steady_state_error), abs(compensated.steady_state_error)
    limit = COMPENSATED_MAX_SSE_RATIO * sse0
    os_min = friction.overshoot + COMPENSATED_MIN_EXTRA_OVERSHOOT
    ts0, ts1 = friction.settling_time, compensated.settling_time
    passed = bool(sse1 < limit and compensated.overshoot > os_min and ts1 > ts0)
    return Claim('friction_compensated: sse ~gone, overshoot appears, settling longer', passed,
                 f'|sse| {sse1:.4f} rad (< {limit:.4f} = {COMPENSATED_MAX_SSE_RATIO} x '
                 f'{sse0:.4f}); overshoot {compensated.overshoot:.2f} % (> {os_min:.2f} %); '
                 f'settling {ts1:.3f} s (> {ts0:.3f} s)')


def backlash_error(backlash: StepInfo) -> Claim:
    """Fig. 8a: backlash leaves an error."""
    res = backlash.residual_error
    return Claim('backlash: steady-state error', bool(res > BACKLASH_MIN_RESIDUAL),
                 f'residual {res:.5f} rad (> {BACKLASH_MIN_RESIDUAL} rad)')


def backlash_compensation(compensated: StepInfo) -> Claim:
    """Fig. 8b: the lead compensator removes the backlash error."""
    return _residual_below('backlash_compensated: error gone', compensated,
                           BACKLASH_COMPENSATED_MAX_RESIDUAL)


def gain_shortens_settling(kp10: StepInfo, kp30: StepInfo) -> Claim:
    """Fig. 9: with both compensators, K_P = 30 settles faster than K_P = 10."""
    ts10, ts30 = kp10.settling_time, kp30.settling_time
    return Claim('full: settling shorter at K_P = 30', bool(ts30 < ts10),
                 f'settling K_P=30 {ts30:.3f} s (< K_P=10 {ts10:.3f} s)')


def dither_reduces_friction_error(friction: StepInfo, dithered: StepInfo) -> Claim:
    """Beyond the paper: a dither on the drive command breaks the stiction band, so the
    friction's error is mostly gone and the load does not hunt (residual, ripple
    included)."""
    sse0, res = abs(friction.steady_state_error), dithered.residual_error
    limit = DITHER_MAX_RESIDUAL_RATIO * sse0
    return Claim('friction_dither: error mostly gone with a dither', bool(res < limit),
                 f'residual {res:.4f} rad (< {limit:.4f} = {DITHER_MAX_RESIDUAL_RATIO} x '
                 f'|sse| of friction {sse0:.4f})')


def dead_zone_error(dead_zone: StepInfo) -> Claim:
    """Beyond the paper: a drive dead zone leaves a steady-state error."""
    return _error_above('dead_zone: steady-state error', dead_zone, DEAD_ZONE_MIN_SSE)


def dead_zone_compensation(compensated: StepInfo) -> Claim:
    """Beyond the paper: the dead-zone inverse removes that error."""
    return _residual_below('dead_zone_compensated: error gone with the inverse', compensated,
                           DEAD_ZONE_COMPENSATED_MAX_RESIDUAL)


def _swing(run: Any) -> tuple[float, int]:
    """Peak-to-peak [rad] and crossings of its mean of theta_s over the last third."""
    _, _, theta = _arrays(run)
    tail = theta[-max(len(theta) // 3, 2):]
    x = tail - tail.mean()
    return float(np.ptp(tail)), int(np.count_nonzero((x[:-1] < 0) != (x[1:] < 0)))


def coarse_encoder_limit_cycle(ideal: Any, coarse: Any) -> Claim:
    """Beyond the paper: the Fig. 8b loop hunts in a limit cycle with a coarse encoder, not
    with the ideal one."""
    ptp0, _ = _swing(ideal)
    ptp, crossings = _swing(coarse)
    passed = bool(ptp > LIMIT_CYCLE_MIN_PTP and crossings >= LIMIT_CYCLE_MIN_CROSSINGS
                  and ptp0 < LIMIT_CYCLE_MIN_PTP)
    return Claim('encoder_limit_cycle: a coarse encoder makes the loop hunt', passed,
                 f'last third: {ptp:.4f} rad peak to peak (> {LIMIT_CYCLE_MIN_PTP}), '
                 f'{crossings} mean crossings (>= {LIMIT_CYCLE_MIN_CROSSINGS}); ideal encoder '
                 f'{ptp0:.5f} rad (< {LIMIT_CYCLE_MIN_PTP})')


#: claim -> (presets it needs, whether it takes runs (True) or StepInfo (False), function)
CLAIMS: tuple[tuple[tuple[str, ...], bool, Callable[..., Claim]], ...] = (
    (('linear', 'saturation'), True, saturation_delays),
    (('friction',), False, friction_error),
    (('friction', 'friction_compensated'), False, friction_compensation),
    (('backlash',), False, backlash_error),
    (('backlash_compensated',), False, backlash_compensation),
    (('full_kp10', 'full_kp30'), False, gain_shortens_settling),
    (('friction', 'friction_dither'), False, dither_reduces_friction_error),
    (('dead_zone',), False, dead_zone_error),
    (('dead_zone_compensated',), False, dead_zone_compensation),
    (('backlash_compensated', 'encoder_limit_cycle'), True, coarse_encoder_limit_cycle),
)


#: Presets the claims read (in the order of CLAIMS).
PRESETS = tuple(dict.fromkeys(p for presets, _, _ in CLAIMS for p in presets))


def check_claims(runs: Mapping[str, Any]) -> list[Claim]:
    """Evaluate every claim whose presets are all in ``runs`` (preset name -> run)."""
    infos: dict[str, StepInfo] = {}
    out = []
    for presets, takes_runs, func in CLAIMS:
        if not all(p in runs for p in presets):
            continue
        if takes_runs:
            out.append(func(*(runs[p] for p in presets)))
            continue
        for p in presets:
            if p not in infos:
                infos[p] = metrics_of(runs[p])
        out.append(func(*(infos[p] for p in presets)))
    return out
