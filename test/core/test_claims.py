"""The paper's claims (SPEC §4) on the presets, through the engine (servo_sim.core.claims).

Thresholds and their reasons are in servo_sim/core/claims.py; here the presets are run and
every claim must pass, and the claim functions are checked to fail when the effect is absent.
"""
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from servo_sim.core import claims as C
from servo_sim.core.engine import simulate
from servo_sim.core.metrics import StepInfo
from servo_sim.params import load_config

CONFIG_DIR = Path(__file__).resolve().parents[2] / 'config'


@pytest.fixture(scope='module')
def runs():
    return {name: simulate(load_config(CONFIG_DIR / f'{name}.yaml')) for name in C.PRESETS}


@pytest.fixture(scope='module')
def outcomes(runs):
    return {claim.name: claim for claim in C.check_claims(runs)}


CLAIM_NAMES = [
    'saturation: output delayed and decreased vs linear',
    'friction: considerable steady-state error',
    'friction_compensated: sse ~gone, overshoot appears, settling longer',
    'backlash: steady-state error',
    'backlash_compensated: error gone',
    'full: settling shorter at K_P = 30',
    'friction_dither: error mostly gone with a dither',
    'dead_zone: steady-state error',
    'dead_zone_compensated: error gone with the inverse',
    'encoder_limit_cycle: a coarse encoder makes the loop hunt',
]


def test_every_claim_is_evaluated(outcomes):
    assert sorted(outcomes) == sorted(CLAIM_NAMES)


@pytest.mark.parametrize('name', CLAIM_NAMES)
def test_paper_claim_holds_on_presets(name, outcomes):
    claim = outcomes[name]
    assert claim.passed, f'{claim.name}: {claim.numbers}'
    assert any(ch.isdigit() for ch in claim.numbers)


def test_claims_use_only_available_presets(runs):
    partial = C.check_claims({'friction': runs['friction']})
    assert [c.name for c in partial] == ['friction: considerable steady-state error']


def test_claims_accept_plain_mappings(runs):
    tr = runs['backlash']
    as_dict = {'t_ns': tr.t_ns, 'reference': tr['reference'], 'theta_s': tr['theta_s']}
    a = C.check_claims({'backlash': as_dict})
    b = C.check_claims({'backlash': tr})
    assert a == b


# --- the claim functions can fail ------------------------------------------------------

BASE = StepInfo(rise_time=0.2, settling_time=0.5, settling_min=0.9, settling_max=1.0,
                overshoot=0.0, undershoot=0.0, peak=1.0, peak_time=0.6,
                steady_state_value=1.0, steady_state_error=0.0, residual_error=0.0)


def test_the_limit_cycle_claim_fails_with_the_ideal_encoder(runs):
    outcome = C.coarse_encoder_limit_cycle(runs['backlash_compensated'],
                                           runs['backlash_compensated'])
    assert not outcome.passed, outcome.numbers


def test_the_dead_zone_claims_fail_where_their_effect_is_absent(runs):
    assert not C.dead_zone_error(C.metrics_of(runs['linear'])).passed
    assert not C.dead_zone_compensation(C.metrics_of(runs['dead_zone'])).passed


def test_the_dither_claim_fails_without_the_dither(runs):
    """The friction_dither preset with its amplitude at 0 is the friction loop: the claim
    then fails, on the same threshold."""
    config = load_config(CONFIG_DIR / 'friction_dither.yaml')
    config['friction_compensator']['dither.amplitude'] = 0.0
    off = simulate(config)
    np.testing.assert_array_equal(off['theta_s'], runs['friction']['theta_s'])
    outcome = C.check_claims({'friction': runs['friction'], 'friction_dither': off})
    assert [(c.name, c.passed) for c in outcome if 'dither' in c.name] == [
        ('friction_dither: error mostly gone with a dither', False)]


@pytest.mark.parametrize('func, infos, passed', [
    (C.dither_reduces_friction_error, [replace(BASE, steady_state_error=0.05),
                                       replace(BASE, residual_error=0.01)], True),
    (C.dither_reduces_friction_error, [replace(BASE, steady_state_error=0.05),
                                       replace(BASE, residual_error=0.02)], False),
    (C.friction_error, [replace(BASE, steady_state_error=0.05)], True),
    (C.friction_error, [replace(BASE, steady_state_error=-0.05)], True),
    (C.friction_error, [replace(BASE, steady_state_error=0.02)], False),
    (C.friction_compensation, [replace(BASE, steady_state_error=0.05),
                               replace(BASE, steady_state_error=0.01, overshoot=8.0,
                                       settling_time=1.0)], True),
    (C.friction_compensation, [replace(BASE, steady_state_error=0.05),     # sse not reduced
                               replace(BASE, steady_state_error=0.02, overshoot=8.0,
                                       settling_time=1.0)], False),
    (C.friction_compensation, [replace(BASE, steady_state_error=0.05),     # no overshoot
                               replace(BASE, steady_state_error=0.01, overshoot=4.0,
                                       settling_time=1.0)], False),
    (C.friction_compensation, [replace(BASE, steady_state_error=0.05),     # faster
                               replace(BASE, steady_state_error=0.01, overshoot=8.0,
                                       settling_time=0.4)], False),
    (C.backlash_error, [replace(BASE, residual_error=0.01)], True),
    (C.backlash_error, [replace(BASE, residual_error=0.004)], False),
    (C.backlash_compensation, [replace(BASE, residual_error=0.0005)], True),
    (C.backlash_compensation, [replace(BASE, residual_error=0.002)], False),
    (C.gain_shortens_settling, [replace(BASE, settling_time=0.8),
                                replace(BASE, settling_time=0.3)], True),
    (C.gain_shortens_settling, [replace(BASE, settling_time=0.3),
                                replace(BASE, settling_time=0.8)], False),
])
def test_claim_functions_pass_and_fail(func, infos, passed):
    claim = func(*infos)
    assert isinstance(claim, C.Claim) and claim.passed is passed


def _run(t50_index, n=1000, k0=100):
    """A ramp-like step response reaching half the step at tick t50_index."""
    t_ns = np.arange(n, dtype=np.int64) * 1_000_000
    reference = np.where(np.arange(n) >= k0, 1.0, 0.0)
    theta = np.clip((np.arange(n) - k0) / (2.0 * (t50_index - k0)), 0.0, 1.0)
    return {'t_ns': t_ns, 'reference': reference, 'theta_s': theta}


def test_midpoint_time():
    assert C.midpoint_time(_run(300)) == pytest.approx(0.3, abs=1e-12)
    flat = _run(300)
    flat['theta_s'] = np.zeros(1000)
    assert np.isnan(C.midpoint_time(flat))


@pytest.mark.parametrize('lin, sat, passed', [(200, 300, True), (200, 240, False),
                                              (300, 200, False)])
def test_saturation_claim_needs_a_real_delay(lin, sat, passed):
    assert C.saturation_delays(_run(lin), _run(sat)).passed is passed
