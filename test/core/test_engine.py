"""In-process lockstep engine (servo_sim.core.engine): tick semantics of SPEC §2.3 and accuracy.

The linear loop is checked against its exact discrete-time solution: the continuous plant
(x = [i, omega_m, theta_m], inputs u_a and M_r) discretised with a zero-order hold
(matrix exponential of the augmented matrix) and closed with the discrete P controller
(command of tick k from theta_s(t_k), held over [t_k, t_k+1)).
"""
import copy
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from servo_sim.core.engine import SIGNALS, Change, Trace, duration_ticks, simulate
from servo_sim.core.plant import Plant
from servo_sim.params import build_config, load_config

CONFIG_DIR = Path(__file__).resolve().parents[2] / 'config'
PRESETS = sorted(p.stem for p in CONFIG_DIR.glob('*.yaml'))


def exact_linear_loop(config, ticks):
    """theta_s at ticks 0..N of the linear loop, by exact ZOH discretisation."""
    p, c, s = config['plant'], config['p_controller'], config['step_reference']
    r, l_a, km, ke = (p['armature_resistance'], p['armature_inductance'],
                      p['torque_constant'], p['back_emf_constant'])
    gear = p['gear_ratio']
    j = p['rotor_inertia'] + p['load_inertia'] / gear ** 2
    b = p['rotor_damping'] + p['load_damping'] / gear ** 2
    ts_ns = round(1e9 / p['rate_hz'])
    ts = ts_ns * 1e-9
    if l_a > 0:      # x = [i, w, theta_m]; inputs [u_a, M_r]
        a = np.array([[-r / l_a, -ke / l_a, 0.0], [km / j, -b / j, 0.0], [0.0, 1.0, 0.0]])
        bm = np.array([[1 / l_a, 0.0], [0.0, -1 / j], [0.0, 0.0]])
    else:            # i = (u_a - K_e w) / R_a is algebraic: x = [w, theta_m]
        a = np.array([[-(b + km * ke / r) / j, 0.0], [1.0, 0.0]])
        bm = np.array([[km / (r * j), -1 / j], [0.0, 0.0]])
    n = a.shape[0]
    aug = np.zeros((n + 2, n + 2))
    aug[:n, :n] = a * ts
    aug[:n, n:] = bm * ts
    e = scipy.linalg.expm(aug)
    ad, bd = e[:n, :n], e[:n, n:]
    x = np.zeros(n)
    x[-1] = p['initial_position'] * gear
    step_ns = round(s['step_time'] * 1e9)
    out = np.empty(ticks + 1)
    for k in range(ticks + 1):
        theta_s = x[-1] / gear
        out[k] = theta_s
        ref = s['amplitude'] if k * ts_ns >= step_ns else 0.0
        u = c['kp'] * (c['input_gain'] * ref - c['feedback_gain'] * theta_s)
        x = ad @ x + bd @ np.array([u, p['load_torque']])
    return out


LINEAR_SETS = {
    'defaults': {},
    'no_inductance': {'plant': {'armature_inductance': 0.0}},
    'large_inductance': {'plant': {'armature_inductance': 5e-3}},
    'mixed': {'/**': {'rate_hz': 500.0},
              'plant': {'armature_inductance': 1e-3, 'gear_ratio': 20.0,
                        'back_emf_constant': 0.05, 'load_torque': 0.02,
                        'initial_position': 0.3},
              'p_controller': {'kp': 30.0, 'input_gain': 3.0, 'feedback_gain': 4.0},
              'step_reference': {'step_time': 0.0105, 'amplitude': -0.7}},
}


def linear_config(name, substeps=None):
    over = copy.deepcopy(LINEAR_SETS[name])
    if substeps is not None:
        over.setdefault('plant', {})['substeps'] = substeps
    config = build_config(over)
    p = config['plant']
    assert p['friction.model'] == 'none' and not p['backlash.enabled']
    assert not p['saturation.enabled'] and not p['dead_zone.enabled']
    assert config['encoder']['counts_per_revolution'] == 0
    assert not config['lead_compensator']['enabled']
    assert not config['friction_compensator']['enabled']
    return config


TICKS = 1500


@pytest.mark.parametrize('name', sorted(LINEAR_SETS))
def test_linear_loop_matches_exact_zoh_solution(name):
    """Every tick within 1e-9 rad of the exact discrete-time solution (default substeps)."""
    config = linear_config(name)
    trace = simulate(config, ticks=TICKS)
    exact = exact_linear_loop(config, TICKS)
    assert np.ptp(exact) > 0.2                     # it is a real step response
    np.testing.assert_allclose(trace['theta_s'], exact, rtol=0, atol=1e-9)


@pytest.mark.parametrize('name', sorted(LINEAR_SETS))
@pytest.mark.parametrize('substeps', [1, 3, 16])
def test_linear_loop_is_exact_for_any_substeps(name, substeps):
    """Without friction the plant propagates the exact ZOH map: the sub-step count does not
    matter (round-off only)."""
    exact = exact_linear_loop(linear_config(name), TICKS)
    trace = simulate(linear_config(name, substeps), ticks=TICKS)
    np.testing.assert_allclose(trace['theta_s'], exact, rtol=0, atol=1e-11)


# --- integrator convergence on the presets ---------------------------------------------

@pytest.fixture(scope='module')
def preset_runs():
    return {name: simulate(load_config(CONFIG_DIR / f'{name}.yaml')) for name in PRESETS}


def robust(config):
    """friction_compensated runs the paper's sign(omega) without a dead band: at rest it
    switches on micro-rad/s presliding creep, a discontinuity of the control law that no
    integrator resolves; its convergence is checked with the default 0.01 rad/s dead band."""
    config['friction_compensator']['velocity_deadband'] = 0.01
    return config


@pytest.mark.parametrize('preset', PRESETS)
def test_doubling_substeps_changes_preset_by_less_than_1e7(preset, preset_runs):
    config = load_config(CONFIG_DIR / f'{preset}.yaml')
    if preset == 'friction_compensated':
        config = robust(config)
        preset_runs = {preset: simulate(robust(load_config(CONFIG_DIR / f'{preset}.yaml')))}
    config['plant']['substeps'] *= 2
    fine = simulate(config)['theta_s']
    diff = np.abs(fine - preset_runs[preset]['theta_s']).max()
    assert diff < 1e-7, f'{preset}: max |theta_s(2 substeps) - theta_s| = {diff:.3e} rad'


# --- tick semantics --------------------------------------------------------------------

def test_trace_layout_and_integer_time():
    trace = simulate(ticks=250)
    assert isinstance(trace, Trace) and len(trace) == 251
    assert trace.t_ns.dtype == np.int64
    np.testing.assert_array_equal(trace.t_ns, np.arange(251) * 1_000_000)
    assert set(trace.signals) == set(SIGNALS)
    assert all(trace[name].shape == (251,) for name in SIGNALS)
    np.testing.assert_allclose(trace.t, np.arange(251) * 1e-3, rtol=0, atol=1e-15)


@pytest.mark.parametrize('rate_hz, duration, ticks', [
    (1000.0, 0.25, 250), (3000.0, 0.1, 300), (300.0, 1.0, 300), (1000.0, None, 3000)])
def test_duration_to_ticks(rate_hz, duration, ticks):
    config = build_config({'/**': {'rate_hz': rate_hz}})
    assert duration_ticks(config, duration) == ticks
    trace = simulate(config, duration=duration if duration else 0.01)
    assert trace.t_ns[1] == round(1e9 / rate_hz)


def test_command_of_tick_k_uses_state_at_t_k_and_is_held_over_the_tick():
    """Replaying the recorded drive commands through a fresh plant (ZOH, one advance per
    tick) reproduces the recorded states bit for bit, and the P controller output of tick k
    is computed from theta_s of tick k (no extra delay)."""
    config = build_config({'plant': {'friction.model': 'lugre', 'backlash.enabled': True},
                           'step_reference': {'step_time': 0.01},
                           'lead_compensator': {'enabled': True},
                           'friction_compensator': {'enabled': True}})
    trace = simulate(config, ticks=400)
    c = config['p_controller']
    np.testing.assert_allclose(trace['u_controller'],
                               c['kp'] * (c['input_gain'] * trace['reference']
                                          - c['feedback_gain'] * trace['theta_s']),
                               rtol=1e-14, atol=1e-14)
    plant = Plant(config['plant'])
    for k in range(400):
        assert plant.theta_s == trace['theta_s'][k] and plant.omega_m == trace['omega_m'][k]
        assert plant.i == trace['current'][k] and plant.omega_s == trace['omega_s'][k]
        plant.advance(trace['u_drive'][k])
    assert plant.theta_s == trace['theta_s'][400]


def test_initial_state_is_centred_at_initial_position():
    config = build_config({'plant': {'initial_position': 0.4, 'backlash.enabled': True}})
    trace = simulate(config, ticks=3)
    assert trace['theta_s'][0] == 0.4
    np.testing.assert_allclose(trace['theta_m'][0], 0.4 * 100.0, rtol=1e-15)
    assert trace['omega_s'][0] == 0.0


def test_run_is_deterministic():
    config = load_config(CONFIG_DIR / 'full_kp30.yaml')
    a, b = simulate(config, ticks=800), simulate(config, ticks=800)
    for name in SIGNALS:
        np.testing.assert_array_equal(a[name], b[name])


def test_parameter_change_takes_effect_at_its_tick():
    base = simulate(ticks=700)
    changed = simulate(ticks=700, changes=[Change(600, 'p_controller', 'kp', 20.0)])
    np.testing.assert_array_equal(changed['theta_s'][:601], base['theta_s'][:601])
    np.testing.assert_array_equal(changed['u_controller'][:600], base['u_controller'][:600])
    ref, meas = changed['reference'][600], changed['theta_meas'][600]
    np.testing.assert_allclose(changed['u_controller'][600], 20.0 * 4.0 * (ref - meas),
                               rtol=1e-14)
    assert abs(changed['u_controller'][600] - base['u_controller'][600]) > 1e-3


def test_enabling_lead_in_run_is_bumpless_in_the_loop():
    """Enabling the lead in the settled linear loop: the lead's state is the DC steady state
    of its (tracked) input, so its first output is x_k + (b0 - 1)(x_k - x_{k-1}) -- the
    input itself when it is constant -- and the response does not jump."""
    base = simulate(ticks=3000)
    changed = simulate(ticks=3000, changes=[Change(2500, 'lead_compensator', 'enabled', True)])
    lead = changed.config['lead_compensator']
    c = 2.0 / 1e-3   # 2 / Ts
    b0 = (lead['t1'] * c + 1) / (lead['t2'] * c + 1)
    x = changed['u_controller']
    np.testing.assert_allclose(changed['u_lead'][2500], x[2500] + (b0 - 1) * (x[2500] - x[2499]),
                               rtol=1e-12, atol=1e-18)
    np.testing.assert_array_equal(changed['u_lead'][:2500], x[:2500])
    # the settled input still drifts by ~1e-9 V per tick: the 'bump' is nano-volts (40 V step)
    assert abs(changed['u_lead'][2500] - x[2500]) < 1e-7
    # the remaining error (~2e-9 rad) now decays through the lead: no jump of the load
    np.testing.assert_allclose(changed['theta_s'], base['theta_s'], rtol=0, atol=1e-9)


def test_signals_are_consistent_with_the_blocks():
    trace = simulate({'encoder': {'counts_per_revolution': 4096}}, ticks=900)
    q = 2 * np.pi / 4096
    np.testing.assert_allclose(trace['theta_meas'], q * np.floor(trace['theta_s'] / q + 0.5),
                               rtol=0, atol=1e-15)
    np.testing.assert_array_equal(trace['u_lead'], trace['u_controller'])   # lead disabled
    np.testing.assert_array_equal(trace['u_drive'], trace['u_lead'])        # comp disabled
    assert trace['reference'][499] == 0.0 and trace['reference'][500] == 1.0
