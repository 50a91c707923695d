"""Convergence of the plant integrator for any valid parameter set (issue 15 item 4).

The in-process engine (``servo_sim.core.engine.simulate``) runs the closed loop at the
default sub-step count; its load angle theta_s at every tick is compared with the
independent reference :mod:`servo_sim.core.reference` (scipy ``solve_ivp`` on the pure right-
hand side ``plant.dynamics``, hybrid modes at located events; it never calls ``Plant``) to
<= 1e-6 rad.

The reference is driven open loop by the engine's own recorded drive command
(``trace['u_drive']``, held constant over each tick: ZOH).  Closing the loop around the
reference instead would let a quantized encoder, a sign(omega) switch of the friction
compensator or the lead's memory turn a 1e-9 rad difference into a different encoder count
and then into a different trajectory, which would measure the control law's sensitivity,
not the integrator; the closed-loop engine run only supplies realistic excitation.

Draws (hypothesis, derandomized; ``SERVO_SIM_HYPOTHESIS_EXAMPLES`` sets how many, default
``DEFAULT_EXAMPLES``): see ``parameter_sets`` for the ranges.  The hardest draws found by
longer explorations are kept as fixed cases in ``HARD_CASES``.
"""
from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from servo_sim.core.engine import simulate
from servo_sim.core.reference import Reference, reference_theta_s
from servo_sim.params import build_config, tick_ns

#: theta_s converged to this against the tight-tolerance reference [rad]
BOUND = 1e-6


def engine_vs_reference(overrides: Mapping[str, Mapping[str, Any]], duration: float,
                        **kwargs: Any) -> tuple[float, Any, Reference, np.ndarray]:
    """max |theta_s(engine) - theta_s(reference)| [rad] over the run, the trace, the
    reference and its theta_s."""
    config = build_config(overrides)
    trace = simulate(config, duration=duration)
    theta, ref = reference_theta_s(config['plant'], trace['u_drive'],
                                   tick_ns(config['plant']['rate_hz']), **kwargs)
    return float(np.max(np.abs(trace['theta_s'] - theta))), trace, ref, theta


# -- draws -------------------------------------------------------------------------------

#: examples drawn per run (``SERVO_SIM_HYPOTHESIS_EXAMPLES`` for a longer exploration)
DEFAULT_EXAMPLES = 5


def _examples() -> int:
    return int(os.environ.get('SERVO_SIM_HYPOTHESIS_EXAMPLES', DEFAULT_EXAMPLES))


def _log_uniform(low: float, high: float) -> st.SearchStrategy[float]:
    return st.floats(math.log(low), math.log(high)).map(math.exp)


@st.composite
def parameter_sets(draw: st.DrawFn) -> tuple[dict[str, dict[str, Any]], float]:
    """A valid configuration (per-node overrides) and a run length [s].

    Ranges (SI; small PM DC servomotors and their drives):
      motor: R_a 0.3-20 ohm, L_a 0 (1 in 5) or 0.03-5 mH, K_m 0.01-0.5 N*m/A, K_e = K_m
        +-5 %, J_m 1e-6-3e-4 kg*m^2, J_s = (0-5) J_m I^2, B_m 0-5e-5, B_s 0-0.05 N*m*s/rad,
        I 20-200, M_r 0 or +-0.2 of the available torque;
      drive: saturation on/off (voltage limit 6-48 V or 1 kV), current limit 0 or 0.05-1 of
        the largest current V/R (at least 0.2 A), dead zone on/off (0.05-2 V);
      friction none / LuGre / Coulomb + viscous: alpha_0 0.005-0.5 of the available torque,
        alpha_1 0-1 alpha_0, alpha_2 0-2e-4 N*m*s/rad, omega_sk 0.1-10 rad/s, lambda_0
        1e4-1e6 N*m/rad, lambda_1 = 2 zeta sqrt(lambda_0 J) with zeta 0.1-2;
      backlash on/off (D 1e-4-0.05 rad); encoder ideal or 2^10-2^18 counts/rev;
      loop: rate 500/1000/2000 Hz, K_P 2-50 V/V, step of +-0.05-1.5 rad at 0-0.1 s from
        theta_s(0) = -1..1 rad; lead on/off (T2 1-30 ms, T1 = 1-6 T2); adaptive friction
        compensation on/off (K 1-100 1/s, J within 20 %, either torque estimate, dead band
        0 or 0.01 rad/s); run 0.5-1.5 s.
    """
    gear = draw(st.floats(20.0, 200.0))
    r_a = draw(_log_uniform(0.3, 20.0))
    l_a = draw(st.one_of(st.just(0.0), _log_uniform(0.03e-3, 5e-3), _log_uniform(0.03e-3, 5e-3),
                         _log_uniform(0.03e-3, 5e-3), _log_uniform(0.03e-3, 5e-3)))
    k_m = draw(_log_uniform(0.01, 0.5))
    k_e = k_m * draw(st.floats(0.95, 1.05))
    j_m = draw(_log_uniform(1e-6, 3e-4))
    j_s = j_m * gear ** 2 * draw(st.floats(0.0, 5.0))
    kp = draw(_log_uniform(2.0, 50.0))
    amplitude = draw(st.floats(0.05, 1.5)) * draw(st.sampled_from((1.0, -1.0)))
    sat = draw(st.booleans())
    v_lim = draw(st.one_of(st.floats(6.0, 48.0), st.just(1000.0)))
    v_peak = min(v_lim if sat else math.inf, 4.0 * kp * (abs(amplitude) + 1.0))
    i_lim = 0.0
    if sat and draw(st.booleans()):
        i_lim = max(0.2, draw(st.floats(0.05, 1.0)) * v_peak / r_a)
    torque = k_m * min(v_peak / r_a, i_lim or math.inf)   # the largest drive torque [N*m]
    model = draw(st.sampled_from(('none', 'lugre', 'coulomb_viscous')))
    plant: dict[str, Any] = {
        'armature_inductance': l_a, 'rotor_inertia': j_m, 'load_inertia': j_s,
        'rotor_damping': draw(st.floats(0.0, 5e-5)), 'load_damping': draw(st.floats(0.0, 0.05)),
        'load_torque': draw(st.one_of(st.just(0.0), st.floats(-0.2, 0.2))) * torque,
        'initial_position': draw(st.floats(-1.0, 1.0)),
        'saturation.enabled': sat, 'saturation.voltage_limit': v_lim,
        'saturation.current_limit': i_lim, 'friction.model': model,
        'friction.coulomb': draw(st.floats(0.005, 0.5)) * torque,
        'friction.viscous': draw(st.floats(0.0, 2e-4)),
        'backlash.enabled': draw(st.booleans()),
        'backlash.half_width': draw(_log_uniform(1e-4, 0.05)),
        'dead_zone.enabled': draw(st.booleans()),
        'dead_zone.half_width': draw(st.floats(0.05, 2.0)),
    }
    plant['friction.stribeck'] = draw(st.floats(0.0, 1.0)) * plant['friction.coulomb']
    plant['friction.stribeck_velocity'] = draw(_log_uniform(0.1, 10.0))
    lam0 = plant['friction.bristle_stiffness'] = draw(_log_uniform(1e4, 1e6))
    j = j_m + j_s / gear ** 2
    plant['friction.bristle_damping'] = 2.0 * draw(st.floats(0.1, 2.0)) * math.sqrt(lam0 * j)
    t2 = draw(_log_uniform(1e-3, 0.03))
    overrides = {
        '/**': {'rate_hz': draw(st.sampled_from((1000.0, 1000.0, 500.0, 2000.0))),
                'armature_resistance': r_a, 'torque_constant': k_m, 'back_emf_constant': k_e,
                'gear_ratio': gear},
        'plant': plant,
        'encoder': {'counts_per_revolution': draw(st.one_of(
            st.just(0), st.integers(10, 18).map(lambda b: 2 ** b)))},
        'step_reference': {'amplitude': amplitude, 'step_time': draw(st.floats(0.0, 0.1))},
        'p_controller': {'kp': kp},
        'lead_compensator': {'enabled': draw(st.booleans()), 't2': t2,
                             't1': t2 * draw(st.floats(1.0, 6.0))},
        'friction_compensator': {
            'enabled': draw(st.booleans()), 'adaptation_gain': draw(_log_uniform(1.0, 100.0)),
            'inertia': j * draw(st.floats(0.8, 1.2)),
            'torque_estimate': draw(st.sampled_from(('command', 'back_emf_corrected'))),
            'velocity_deadband': draw(st.sampled_from((0.0, 0.01)))},
    }
    return overrides, draw(st.floats(0.5, 1.5))


def _describe(overrides: Mapping[str, Mapping[str, Any]]) -> str:
    p = build_config(overrides)['plant']
    return (f"R={p['armature_resistance']:.3g} L={p['armature_inductance']:.3g} "
            f"I={p['gear_ratio']:.3g} friction={p['friction.model']} "
            f"limit={p['saturation.current_limit'] if p['saturation.enabled'] else 0:.3g}")


@settings(max_examples=_examples(), derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(case=parameter_sets())
def test_engine_converged_for_drawn_parameter_sets(case):
    """Any valid parameter set: theta_s of the engine (default sub-steps) within BOUND of
    the reference at every tick."""
    overrides, duration = case
    err, trace, _, _ = engine_vs_reference(overrides, duration)
    assert np.all(np.isfinite(trace['theta_s']))
    # a draw whose gain and lead lie beyond the loop's stability margin grows without
    # bound (seen: 1e18 rad); an absolute bound in rad means nothing there
    assume(float(np.max(np.abs(trace['theta_s']))) < 10.0)
    assert err <= BOUND, f'max |dtheta_s| = {err:.3e} rad: {_describe(overrides)}'


def _hard(motor: dict[str, Any], plant: dict[str, Any], loop: dict[str, dict[str, Any]]
          ) -> dict[str, dict[str, Any]]:
    return {'/**': motor, 'plant': plant, **loop}


#: the hardest draws of longer explorations (values rounded to 4 digits), each with what
#: made it hard, its run length [s] and what the engine reached on it when it was added
HARD_CASES = {
    # LuGre + backlash: the gear reverses inside a tick (omega -14 -> +9 rad/s in 1 ms
    # against a 5 N*m Coulomb level), then dips through zero and back within one tick;
    # before the extremum search on the LuGre flow: 4.9e-6 rad
    'lugre_reversal_in_tick': (_hard(
        {'rate_hz': 1000.0, 'armature_resistance': 1.0, 'torque_constant': 0.1496,
         'back_emf_constant': 0.1488, 'gear_ratio': 20.0},
        {'armature_inductance': 0.00272, 'rotor_inertia': 0.0002642, 'load_inertia': 0.08072,
         'load_damping': 0.04477, 'friction.model': 'lugre', 'friction.coulomb': 5.263,
         'friction.viscous': 0.0, 'backlash.enabled': True, 'backlash.half_width': 0.003007,
         'dead_zone.enabled': True, 'dead_zone.half_width': 0.2447, 'friction.stribeck': 1.236,
         'friction.stribeck_velocity': 1.163, 'friction.bristle_stiffness': 55630.0,
         'friction.bristle_damping': 2.353},
        {'step_reference': {'amplitude': -0.5, 'step_time': 0.0}, 'p_controller': {'kp': 36.78},
         'lead_compensator': {'enabled': True, 't2': 0.01018, 't1': 0.05368}}), 0.3),
    # LuGre + backlash at 500 Hz, lightly damped bristles (lambda_0 1e4) and a tiny rotor:
    # many reversals in the play; 3.8e-7 rad (the closest to the bound found)
    'lugre_backlash_500hz': (_hard(
        {'rate_hz': 500.0, 'armature_resistance': 13.46, 'torque_constant': 0.4039,
         'back_emf_constant': 0.4017, 'gear_ratio': 190.5},
        {'armature_inductance': 8.353e-05, 'rotor_inertia': 1.138e-06, 'load_inertia': 0.0,
         'rotor_damping': 4.845e-05, 'load_damping': 0.03888, 'initial_position': 0.01,
         'friction.model': 'lugre', 'friction.coulomb': 0.2546, 'friction.viscous': 0.0002,
         'backlash.enabled': True, 'backlash.half_width': 0.03161, 'dead_zone.enabled': True,
         'dead_zone.half_width': 1.223, 'friction.stribeck': 0.03871,
         'friction.stribeck_velocity': 0.449, 'friction.bristle_stiffness': 10000.0,
         'friction.bristle_damping': 0.267},
        {'encoder': {'counts_per_revolution': 2048},
         'step_reference': {'amplitude': -1.16, 'step_time': 0.0785},
         'p_controller': {'kp': 7.008},
         'lead_compensator': {'enabled': True, 't2': 0.02151, 't1': 0.07296},
         'friction_compensator': {'enabled': True, 'adaptation_gain': 19.84,
                                  'inertia': 1.217e-06, 'torque_estimate': 'back_emf_corrected',
                                  'velocity_deadband': 0.0}}), 0.4),
    # LuGre + backlash, a load torque near the Coulomb level: 2,000 reversals in 0.5 s;
    # before the extremum search: 3.2e-5 rad
    'lugre_backlash_chatter': (_hard(
        {'rate_hz': 1000.0, 'armature_resistance': 1.0, 'torque_constant': 0.3758,
         'back_emf_constant': 0.3758, 'gear_ratio': 48.95},
        {'armature_inductance': 0.0001878, 'rotor_inertia': 1.045e-05, 'load_inertia': 0.0,
         'rotor_damping': 2.041e-05, 'load_damping': 0.04927, 'load_torque': 14.87,
         'initial_position': 0.08991, 'friction.model': 'lugre', 'friction.coulomb': 16.87,
         'friction.viscous': 7.927e-05, 'backlash.enabled': True,
         'backlash.half_width': 0.0001706, 'friction.stribeck': 1.687,
         'friction.stribeck_velocity': 0.1598, 'friction.bristle_stiffness': 94810.0,
         'friction.bristle_damping': 0.9955},
        {'encoder': {'counts_per_revolution': 8192},
         'step_reference': {'amplitude': 0.6184, 'step_time': 0.0337},
         'p_controller': {'kp': 31.61},
         'friction_compensator': {'enabled': True, 'adaptation_gain': 6.632,
                                  'inertia': 9.091e-06, 'torque_estimate': 'back_emf_corrected',
                                  'velocity_deadband': 0.01}}), 0.5),
    # LuGre (lambda_0 7.8e5) + current limit + backlash at 2 kHz: LSODA crawls, the
    # reference hands segments to Radau
    'stiff_lugre_current_limit': (_hard(
        {'rate_hz': 2000.0, 'armature_resistance': 1.84, 'torque_constant': 0.02046,
         'back_emf_constant': 0.02046, 'gear_ratio': 61.86},
        {'armature_inductance': 3.452e-05, 'rotor_inertia': 0.0001185, 'load_inertia': 0.1707,
         'rotor_damping': 3.502e-05, 'load_damping': 0.03723, 'load_torque': -0.01877,
         'initial_position': 0.5929, 'saturation.enabled': True,
         'saturation.voltage_limit': 20.11, 'saturation.current_limit': 10.93,
         'friction.model': 'lugre', 'friction.coulomb': 0.03722, 'friction.viscous': 0.0001064,
         'backlash.enabled': True, 'backlash.half_width': 0.0008119, 'friction.stribeck': 0.01232,
         'friction.stribeck_velocity': 1.0, 'friction.bristle_stiffness': 777800.0,
         'friction.bristle_damping': 27.85},
        {'step_reference': {'amplitude': -0.7872, 'step_time': 0.0},
         'p_controller': {'kp': 13.59}}), 0.2),
}

#: the measured set of the issue: the default motor with R_a = 1 ohm, L_a = 1 mH and a 3 A
#: limit, LuGre, backlash, both compensators (full_kp30 with a drive that limits, the step
#: at t = 0); before the limiter's switches were located: 1.1e-4 rad over 0.5 s at 1, 2 and
#: 4 sub-steps
CURRENT_LIMIT_SET = {
    '/**': {'armature_resistance': 1.0},
    'plant': {'armature_inductance': 1e-3, 'saturation.enabled': True,
              'saturation.current_limit': 3.0, 'friction.model': 'lugre',
              'backlash.enabled': True, 'backlash.half_width': 0.01},
    'step_reference': {'step_time': 0.0},
    'p_controller': {'kp': 30.0},
    'lead_compensator': {'enabled': True, 't1': 0.036, 't2': 0.01},
    'friction_compensator': {'enabled': True, 'adaptation_gain': 10.0,
                             'torque_estimate': 'back_emf_corrected'},
}


@pytest.mark.parametrize('name', sorted(HARD_CASES))
def test_engine_converged_on_the_hardest_draws(name):
    overrides, duration = HARD_CASES[name]
    err, _, ref, _ = engine_vs_reference(overrides, duration)
    assert ref.events > 0   # the reference located what made the case hard
    assert err <= BOUND, f'{name}: max |dtheta_s| = {err:.3e} rad'


@pytest.mark.parametrize('substeps', [1, 4])
def test_current_limit_located_inside_the_substep(substeps):
    overrides = {node: dict(values) for node, values in CURRENT_LIMIT_SET.items()}
    overrides['plant']['substeps'] = substeps
    err, _, ref, _ = engine_vs_reference(overrides, 0.5)
    assert ref.limited_ticks > 100   # the limit is engaged for a good part of the run
    assert err <= BOUND, f'max |dtheta_s| = {err:.3e} rad at {substeps} sub-step(s)'


#: the known limit (docs/model.md): a LuGre breakaway out of a slow creep on a Stribeck
#: curve, where friction falls with speed and the creep grows exponentially; the error
#: control watches theta_m, which hardly shows the speed and bristle errors that move the
#: breakaway.  Each with its run length [s].
KNOWN_LIMIT = {
    # creep at |omega| ~ 1e-4 rad/s for 0.1 s, presliding at sqrt(lambda_0/J) = 1.1e5 rad/s
    # against a 1 kHz tick: 2.3e-5 rad
    'stribeck_creep_breakaway': (_hard(
        {'rate_hz': 1000.0, 'armature_resistance': 2.236, 'torque_constant': 0.05843,
         'back_emf_constant': 0.05985, 'gear_ratio': 144.8},
        {'armature_inductance': 0.001935, 'rotor_inertia': 9.74e-06, 'load_inertia': 0.4988,
         'rotor_damping': 1.511e-05, 'load_damping': 0.04788, 'initial_position': -0.1212,
         'saturation.enabled': True, 'saturation.voltage_limit': 21.5,
         'friction.model': 'lugre', 'friction.coulomb': 0.1945, 'friction.viscous': 0.0,
         'friction.stribeck': 0.1222, 'friction.stribeck_velocity': 0.1543,
         'friction.bristle_stiffness': 384700.0, 'friction.bristle_damping': 6.144},
        {'step_reference': {'amplitude': -1.126, 'step_time': 0.0}, 'p_controller': {'kp': 2.2},
         'friction_compensator': {'enabled': True, 'adaptation_gain': 3.773,
                                  'inertia': 4.023e-05, 'torque_estimate': 'back_emf_corrected',
                                  'velocity_deadband': 0.0}}), 0.3),
    # found by a 150-draw exploration: K_m i ramps through g(0) = alpha_0 + alpha_1 =
    # 1.4e-3 N*m at 0.15 A; 2.3e-4 rad over 0.4 s (7.4e-3 over the 1.1 s of the draw,
    # before the bristle bound was kept: the joint stayed stuck)
    'marginal_breakaway': (_hard(
        {'rate_hz': 2000.0, 'armature_resistance': 0.5804, 'torque_constant': 0.01,
         'back_emf_constant': 0.01021, 'gear_ratio': 24.0},
        {'armature_inductance': 0.00141, 'rotor_inertia': 1e-06, 'load_inertia': 3.473e-05,
         'rotor_damping': 1.183e-05, 'load_damping': 0.0, 'load_torque': 1.901e-06,
         'initial_position': -0.2896,
         'saturation.enabled': True, 'saturation.voltage_limit': 15.92,
         'saturation.current_limit': 19.01, 'friction.model': 'lugre',
         'friction.coulomb': 0.0009506, 'friction.viscous': 5.048e-05,
         'backlash.enabled': True, 'backlash.half_width': 0.000957, 'dead_zone.enabled': True,
         'dead_zone.half_width': 0.6344, 'friction.stribeck': 0.0004575,
         'friction.stribeck_velocity': 1.0, 'friction.bristle_stiffness': 332100.0,
         'friction.bristle_damping': 2.208},
        {'encoder': {'counts_per_revolution': 4096},
         'step_reference': {'amplitude': 0.3795, 'step_time': 0.0}, 'p_controller': {'kp': 2.0},
         'lead_compensator': {'enabled': True, 't2': 0.005685, 't1': 0.02764}}), 0.4),
}


#: draws outside the bound, found by 150-draw explorations, that are not the creep of
#: KNOWN_LIMIT and whose cause is not analysed yet: both have the armature current limit
#: engaged with an electrical time constant L_a/R_a of 17-56 us against a 1 ms tick
#: (values rounded; the error each gave when it was added)
NOT_ANALYSED = {
    # friction none: 9.2e-6 rad
    'current_limit_fast_armature': (_hard(
        {'rate_hz': 1000.0, 'armature_resistance': 1.8, 'torque_constant': 0.2167,
         'back_emf_constant': 0.2167, 'gear_ratio': 68.82},
        {'armature_inductance': 3e-05, 'rotor_inertia': 3.302e-06, 'load_inertia': 0.06622,
         'rotor_damping': 2.205e-05, 'load_damping': 0.0, 'initial_position': 0.7477,
         'saturation.enabled': True, 'saturation.voltage_limit': 1000.0,
         'saturation.current_limit': 58.69},
        {'encoder': {'counts_per_revolution': 1024},
         'step_reference': {'amplitude': 0.5844, 'step_time': 0.07259},
         'p_controller': {'kp': 50.0}}), 0.567),
    # LuGre, a dead zone and the lead: 6.7e-6 rad (6 digits: rounded to 4 it is within)
    'current_limit_fast_armature_lugre': (_hard(
        {'rate_hz': 1000.0, 'armature_resistance': 1.39956, 'torque_constant': 0.01,
         'back_emf_constant': 0.0104587, 'gear_ratio': 30.0},
        {'armature_inductance': 7.87608e-05, 'rotor_inertia': 8.29865e-05,
         'load_inertia': 0.162377, 'rotor_damping': 0.0, 'load_damping': 0.0461982,
         'initial_position': -0.202102, 'saturation.enabled': True,
         'saturation.voltage_limit': 1000.0, 'saturation.current_limit': 70.203,
         'friction.model': 'lugre', 'friction.coulomb': 0.00351015, 'friction.viscous': 0.0,
         'dead_zone.enabled': True, 'dead_zone.half_width': 0.437728,
         'friction.stribeck': 0.000491326, 'friction.bristle_stiffness': 198427.0,
         'friction.bristle_damping': 25.2767},
        {'encoder': {'counts_per_revolution': 16384},
         'step_reference': {'amplitude': 0.473365, 'step_time': 0.00478948},
         'p_controller': {'kp': 45.0376},
         'lead_compensator': {'enabled': True, 't2': 0.00112884, 't1': 0.00417394},
         'friction_compensator': {'adaptation_gain': 1.0, 'inertia': 0.000271576,
                                  'torque_estimate': 'back_emf_corrected'}}), 0.6805),
}


_CREEP = pytest.mark.xfail(strict=True, reason='known limit: a LuGre breakaway out of a slow '
                           'creep on a Stribeck curve is off by 2e-5 to 2e-4 rad (docs/model.md, '
                           '"Known limit")')
_FAST_ARMATURE = pytest.mark.xfail(strict=True, reason='outside the bound, not analysed yet: the '
                                   'current limit with L_a/R_a far below the tick '
                                   '(docs/model.md, "Known limit")')


@pytest.mark.parametrize('cases, name', [
    *(pytest.param(KNOWN_LIMIT, name, marks=_CREEP, id=name) for name in sorted(KNOWN_LIMIT)),
    *(pytest.param(NOT_ANALYSED, name, marks=_FAST_ARMATURE, id=name)
      for name in sorted(NOT_ANALYSED))])
def test_known_limits(cases, name):
    """Each case of KNOWN_LIMIT and NOT_ANALYSED is outside the bound today (strict: the
    suite fails once one is within it, so its mark goes with the fix)."""
    overrides, duration = cases[name]
    err, _, _, _ = engine_vs_reference(overrides, duration)
    assert err <= BOUND, f'{name}: max |dtheta_s| = {err:.3e} rad'


def test_bristle_deflection_stays_inside_its_bound():
    """The exact LuGre flow keeps |z| <= (alpha_0 + alpha_1) / lambda_0; so does the plant on
    the draw that first left it (by 5e-4 of the bound at tick 635)."""
    from servo_sim.core.plant import Plant
    overrides = {'/**': {'rate_hz': 2000.0, 'armature_resistance': 0.5804,
                         'torque_constant': 0.01, 'back_emf_constant': 0.01021,
                         'gear_ratio': 24.0},
                 'plant': {'armature_inductance': 0.00141, 'rotor_inertia': 1e-06,
                           'load_inertia': 3.473e-05, 'friction.model': 'lugre',
                           'friction.coulomb': 0.0009506, 'friction.stribeck': 0.0004575,
                           'friction.stribeck_velocity': 1.0,
                           'friction.bristle_stiffness': 332100.0,
                           'friction.bristle_damping': 2.208}}
    params = build_config(overrides)['plant']
    bound = (params['friction.coulomb'] + params['friction.stribeck']) / 332100.0
    plant = Plant(params)
    # the drive torque K_m i ramps slowly through the breakaway level: creep at the bound
    worst = 0.0
    for k in range(1500):
        plant.advance(0.0815 + 1e-6 * k)
        worst = max(worst, abs(plant.z))
    assert worst <= bound
    assert worst > 0.999 * bound   # it did reach the bound (the case is not vacuous)


def test_reference_equals_python_control_on_the_linear_plant():
    """The reference itself, against python-control's input_output_response of the same
    right-hand side on a plant without hybrid parts (no events: both integrate the same
    smooth ODE), driven by a varied command."""
    import control
    from servo_sim.core.plant import dynamics
    params = build_config({'plant': {'armature_inductance': 5e-4}})['plant']
    ts = tick_ns(params['rate_hz'])
    u = 4.0 * np.sin(np.arange(80) * 0.1) + np.where(np.arange(80) > 20, 2.0, 0.0)
    theta, _ = reference_theta_s(params, u, ts)
    system = control.nlsys(lambda t, x, v, q: dynamics(t, x, v, q), None, inputs=2, states=4,
                           params=dict(params))
    x = np.array([0.0, 0.0, params['initial_position'] * params['gear_ratio'], 0.0])
    expected = [x[2] / params['gear_ratio']]
    for value in u[:-1]:
        resp = control.input_output_response(
            system, [0.0, ts * 1e-9], [[value, value], [0.0, 0.0]], x,
            solve_ivp_method='LSODA', solve_ivp_kwargs={'rtol': 1e-11, 'atol': 1e-13})
        x = resp.states[:, -1]
        expected.append(x[2] / params['gear_ratio'])
    np.testing.assert_allclose(theta, expected, rtol=0, atol=1e-9)


def test_reference_solvers_agree_on_a_hybrid_case():
    """LSODA (with its Radau fallback) and Radau alone give the same theta_s on the
    current-limit set: the reference does not depend on the solver."""
    config = build_config(CURRENT_LIMIT_SET)
    trace = simulate(config, duration=0.3)
    ts = tick_ns(config['plant']['rate_hz'])
    lsoda, _ = reference_theta_s(config['plant'], trace['u_drive'], ts, method='LSODA')
    radau, _ = reference_theta_s(config['plant'], trace['u_drive'], ts, method='Radau')
    np.testing.assert_allclose(lsoda, radau, rtol=0, atol=1e-8)
