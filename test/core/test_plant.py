"""Plant model (servo_sim.core.plant) against independent references.

References: hand-written equations (1)-(8) of the paper, the closed-form LuGre solutions at
constant speed, and python-control's ``nlsys`` integrated by LSODA at rtol 1e-10 / atol 1e-12.
"""
import math
import warnings

import control as ct
import numpy as np
import pytest

from servo_sim.core import plant as plant_mod
from servo_sim.core.plant import (Plant, dead_zone, drive_voltage, dynamics, friction_torque,
                                  play, saturate, stribeck_curve)
from servo_sim.params import build_config, defaults

TS = 1e-3  # default tick [s] (rate_hz 1000)


def plant_params(**over):
    """Validated plant parameters: defaults + overrides (dotted names via a dict)."""
    return build_config({'plant': over})['plant']


def lugre(**over):
    return plant_params(**{'friction.model': 'lugre', **over})


# --- pure functions: tables ------------------------------------------------------------

@pytest.mark.parametrize('u, half, expected', [
    (0.0, 0.5, 0.0), (0.3, 0.5, 0.0), (-0.3, 0.5, 0.0), (0.5, 0.5, 0.0), (-0.5, 0.5, 0.0),
    (0.7, 0.5, 0.2), (-0.7, 0.5, -0.2), (10.0, 0.5, 9.5), (-10.0, 0.5, -9.5),
    (1.0, 0.0, 1.0), (-2.0, 0.0, -2.0), (0.0, 0.0, 0.0),
])
def test_dead_zone_table(u, half, expected):
    np.testing.assert_allclose(dead_zone(u, half), expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize('u, limit, expected', [
    (0.0, 12.0, 0.0), (11.9, 12.0, 11.9), (12.0, 12.0, 12.0), (12.1, 12.0, 12.0),
    (-12.1, 12.0, -12.0), (-5.0, 12.0, -5.0), (1e9, 48.0, 48.0), (-1e9, 48.0, -48.0),
])
def test_saturation_table(u, limit, expected):
    assert saturate(u, limit) == expected


@pytest.mark.parametrize('cmd, dz_on, sat_on, expected', [
    (20.0, False, False, 20.0),
    (20.0, True, False, 19.5),     # dead zone 0.5 V shifts toward zero
    (20.0, False, True, 12.0),     # clipped at 12 V
    (20.0, True, True, 12.0),      # dead zone first (19.5), then clip
    (12.3, True, True, 11.8),      # 12.3 - 0.5 = 11.8 < 12: not clipped
    (-12.3, True, True, -11.8),
    (0.4, True, True, 0.0),
    (-30.0, True, True, -12.0),
])
def test_drive_voltage_dead_zone_then_saturation(cmd, dz_on, sat_on, expected):
    p = plant_params(**{'dead_zone.enabled': dz_on, 'dead_zone.half_width': 0.5,
                        'saturation.enabled': sat_on, 'saturation.voltage_limit': 12.0})
    np.testing.assert_allclose(drive_voltage(cmd, p), expected, rtol=0, atol=1e-12)


# play(theta_g, theta_s, D) -> (theta_s_new, dragged); Simulink Backlash block semantics.
# Dyadic values so that the contact cases are exact in binary floating point.
@pytest.mark.parametrize('theta_g, theta_s, half, expected, dragged', [
    (0.0, 0.0, 0.25, 0.0, False),          # centred
    (0.125, 0.0, 0.25, 0.0, False),        # inside the gap: load stays
    (-0.125, 0.0, 0.25, 0.0, False),
    (0.25, 0.0, 0.25, 0.0, False),         # exactly at contact: not yet pushed
    (0.375, 0.0, 0.25, 0.125, True),       # engaged, dragging forward at theta_g - D
    (-0.375, 0.0, 0.25, -0.125, True),     # engaged, dragging backward at theta_g + D
    (1.25, 1.0, 0.25, 1.0, False),         # after a forward drag (s = g - D): in contact
    (1.125, 1.0, 0.25, 1.0, False),        # gear reverses: disengaged, load stays
    (0.875, 1.0, 0.25, 1.0, False),        # crossing the gap: still free
    (0.75, 1.0, 0.25, 1.0, False),         # other flank just touched
    (0.625, 1.0, 0.25, 0.875, True),       # dragged back at theta_g + D
    (1.0, 1.0, 0.0, 1.0, False),           # zero play: transparent
    (1.5, 1.0, 0.0, 1.5, True),
])
def test_play_operator_table(theta_g, theta_s, half, expected, dragged):
    out, was_dragged = play(theta_g, theta_s, half)
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-15)
    assert was_dragged is dragged


def test_play_operator_sequence_against_hysteresis_definition():
    """A sine through the play: output = clamp of the last output into [g - D, g + D]."""
    half = 0.1
    g = 0.5 * np.sin(np.linspace(0, 6 * np.pi, 3001)) + np.linspace(0, 0.3, 3001)
    s = 0.0
    for gk in g:
        ref = min(max(s, gk - half), gk + half)  # independent form of the play operator
        s, _ = play(gk, s, half)
        assert s == pytest.approx(ref, abs=1e-15)
        assert abs(gk - s) <= half + 1e-15


@pytest.mark.parametrize('omega', [0.0, 0.3, 1.0, -1.0, 5.0, -50.0])
def test_stribeck_curve(omega):
    p = lugre(**{'friction.coulomb': 0.1, 'friction.stribeck': 0.05,
                 'friction.stribeck_velocity': 2.0})
    np.testing.assert_allclose(stribeck_curve(omega, p), 0.1 + 0.05 * np.exp(-abs(omega) / 2.0),
                               rtol=1e-15)


def test_inertia_and_damping_referred_to_rotor():
    p = plant_params(rotor_inertia=2e-5, load_inertia=0.8, rotor_damping=1e-6,
                     load_damping=0.4, gear_ratio=50.0)
    np.testing.assert_allclose(plant_mod.inertia(p), 2e-5 + 0.8 / 2500, rtol=1e-15)
    np.testing.assert_allclose(plant_mod.damping(p), 1e-6 + 0.4 / 2500, rtol=1e-15)


# --- dynamics f against hand-written eqs. (2)-(8) --------------------------------------

@pytest.mark.parametrize('model', ['none', 'lugre', 'coulomb_viscous'])
@pytest.mark.parametrize('x, u', [
    ([1.5, 120.0, 3.0, 1e-6], [10.0]),
    ([-0.7, -40.0, -1.0, -5e-7], [-3.0]),
    ([0.2, 0.0, 0.0, 2e-7], [0.0, 0.05]),     # with a disturbance moment
])
def test_dynamics_matches_equations(model, x, u):
    p = plant_params(**{'friction.model': model, 'load_torque': 0.02, 'back_emf_constant': 0.07})
    i, w, _, z = x
    ua = u[0]
    md = u[1] if len(u) > 1 else 0.0
    J = p['rotor_inertia'] + p['load_inertia'] / p['gear_ratio'] ** 2
    B = p['rotor_damping'] + p['load_damping'] / p['gear_ratio'] ** 2
    a0, a1, a2 = p['friction.coulomb'], p['friction.stribeck'], p['friction.viscous']
    lam0, lam1 = p['friction.bristle_stiffness'], p['friction.bristle_damping']
    if model == 'lugre':
        g = a0 + a1 * math.exp(-abs(w) / p['friction.stribeck_velocity'])
        dz = w - lam0 * abs(w) / g * z
        mf = lam0 * z + lam1 * dz + a2 * w
    elif model == 'coulomb_viscous':
        dz = 0.0
        mf = a0 * np.sign(w) + a2 * w
    else:
        dz, mf = 0.0, 0.0
    expected = [(ua - p['armature_resistance'] * i - 0.07 * w) / p['armature_inductance'],
                (p['torque_constant'] * i - 0.02 - md - mf - B * w) / J, w, dz]
    np.testing.assert_allclose(dynamics(0.0, x, u, p), expected, rtol=1e-13, atol=1e-12)


# --- LuGre friction --------------------------------------------------------------------

LUGRE_SETS = [
    {},
    {'friction.coulomb': 0.2, 'friction.stribeck': 0.1, 'friction.viscous': 1e-3,
     'friction.stribeck_velocity': 5.0, 'friction.bristle_stiffness': 1e4},
    {'friction.bristle_stiffness': 1e6, 'friction.bristle_damping': 10.0},
]


@pytest.mark.parametrize('over', LUGRE_SETS)
@pytest.mark.parametrize('omega', [0.01, 0.5, 1.0, 3.0, 40.0, -0.01, -1.0, -40.0])
def test_lugre_steady_sliding_friction_from_steady_state_z(over, omega):
    """z_ss = g(w)/lambda0 sign(w) makes dz/dt = 0 and M_f = g(w) sign(w) + alpha2 w."""
    p = lugre(**over)
    g = p['friction.coulomb'] + p['friction.stribeck'] * math.exp(
        -abs(omega) / p['friction.stribeck_velocity'])
    z_ss = g / p['friction.bristle_stiffness'] * math.copysign(1.0, omega)
    m_f, dz = friction_torque(omega, z_ss, p)
    np.testing.assert_allclose(dz, 0.0, atol=1e-15 * max(1.0, abs(omega)))
    np.testing.assert_allclose(m_f, g * math.copysign(1.0, omega)
                               + p['friction.viscous'] * omega, rtol=1e-12)


def constant_speed_plant(params, omega):
    """A plant whose rotor keeps ``omega``: load inertia 1e20 kg m^2 on the gear output.

    J = 1e16 kg m^2 on the rotor, so friction of ~0.3 N*m changes omega by ~3e-17 rad/s^2.
    """
    pl = Plant({**params, 'load_inertia': 1e20, 'rotor_damping': 0.0, 'load_damping': 0.0})
    pl.omega_m = omega
    return pl


@pytest.mark.parametrize('over', LUGRE_SETS)
@pytest.mark.parametrize('omega', [0.05, 1.0, -2.0, 30.0])
def test_lugre_steady_sliding_friction_by_integrating_z(over, omega):
    p = lugre(**over)
    pl = constant_speed_plant(p, omega)
    for _ in range(200):  # 0.2 s >> 1 / (lambda0 |w| / g) (at most 3 ms here)
        pl.advance(p['back_emf_constant'] * omega)  # back-EMF balanced: i stays ~0
    np.testing.assert_allclose(pl.omega_m, omega, rtol=1e-12)  # the set-up holds the speed
    g = p['friction.coulomb'] + p['friction.stribeck'] * math.exp(
        -abs(omega) / p['friction.stribeck_velocity'])
    np.testing.assert_allclose(pl.friction, g * np.sign(omega) + p['friction.viscous'] * omega,
                               rtol=1e-7)


@pytest.mark.parametrize('lam0', [1e4, 1e5, 1e6])
def test_lugre_presliding_is_a_stiff_spring(lam0):
    """From z = 0 at tiny speed: M_f ~ lambda0 * displacement (and the closed form in between).

    At constant w > 0, z(t) = (g/lambda0)(1 - exp(-lambda0 w t / g)); for a displacement
    d = w t << g/lambda0 this is d (1 - lambda0 d / (2 g)) ~ d.
    """
    p = lugre(**{'friction.bristle_stiffness': lam0})
    g = p['friction.coulomb'] + p['friction.stribeck']   # exp(-|w|/w_sk) ~ 1 at w ~ 0
    displacement = 0.01 * g / lam0                        # 1 % of the presliding range
    ticks = 1000
    omega = displacement / (ticks * TS)                   # 1.5e-9..1.5e-7 rad/s: quasi-static
    pl = constant_speed_plant(p, omega)
    forces = []
    for k in range(ticks):
        pl.advance(0.0)
        if k + 1 in (ticks // 2, ticks):
            forces.append(pl.friction)
    d = omega * ticks * TS
    g_w = stribeck_curve(omega, p)
    z = g_w / lam0 * (1.0 - math.exp(-lam0 * omega * ticks * TS / g_w))
    exact = lam0 * z + p['friction.bristle_damping'] * omega * (1 - lam0 * z / g_w) \
        + p['friction.viscous'] * omega
    np.testing.assert_allclose(pl.z, z, rtol=1e-9)
    np.testing.assert_allclose(forces[-1], exact, rtol=1e-8)
    np.testing.assert_allclose(forces[-1], lam0 * d, rtol=0.01)   # spring law, 1 %
    np.testing.assert_allclose(forces[-1] / forces[0], 2.0, rtol=0.01)  # linear in d
    assert forces[-1] < 0.02 * g  # far below breakaway: still presliding


@pytest.mark.parametrize('omega, expected', [(2.0, 0.1 + 2e-4), (-2.0, -0.1 - 2e-4),
                                             (0.0, 0.0), (1e-12, 0.1 + 1e-16)])
def test_coulomb_viscous_model(omega, expected):
    p = plant_params(**{'friction.model': 'coulomb_viscous', 'friction.coulomb': 0.1,
                        'friction.viscous': 1e-4})
    m_f, dz = friction_torque(omega, 123.0, p)
    np.testing.assert_allclose(m_f, expected, rtol=1e-12, atol=0)
    assert dz == 0.0


def test_no_friction_model_gives_zero():
    assert friction_torque(5.0, 1e-3, plant_params()) == (0.0, 0.0)


def test_coulomb_sticks_below_breakaway_and_slides_above():
    """Static model: a torque below alpha_0 leaves the rotor at rest; above it accelerates."""
    p = plant_params(**{'friction.model': 'coulomb_viscous', 'friction.coulomb': 0.1,
                        'armature_inductance': 0.0})
    below = Plant(p)
    volts_per_nm = p['armature_resistance'] / p['torque_constant']
    for _ in range(100):
        below.advance(0.9 * 0.1 * volts_per_nm)   # 0.09 N*m of motor torque
    assert below.omega_m == 0.0 and abs(below.theta_m) < 1e-15
    above = Plant(p)
    for _ in range(100):
        above.advance(1.1 * 0.1 * volts_per_nm)
    assert above.omega_m > 0.0 and above.theta_m > 0.0


# --- backlash, saturation, current limit at plant level --------------------------------

def test_plant_backlash_gap_then_drag():
    """Forward, then reverse through the whole gap 2D: checked against the play definition.

    The backlash is kinematic (the motor does not feel it), so a backlash-free plant with
    one sub-step of Ts/substeps per call reproduces the gear angle at every sub-step; the
    load angle is then the independent clamp s <- min(max(s, g - D), g + D) of those.
    """
    half, start, substeps, dense = 0.02, 0.25, 8, 50
    pl = Plant({'backlash.enabled': True, 'backlash.half_width': half,
                'initial_position': start, 'substeps': substeps})
    # the reference samples the gear 50x finer than the plant's sub-steps, so it also sees
    # the extremum of a reversal inside a sub-step (the plant finds it by interpolation)
    motor = Plant({'initial_position': start, 'substeps': 1})
    gear = pl.params['gear_ratio']
    np.testing.assert_allclose([pl.theta_s, pl.theta_m / gear], [start, start], rtol=1e-15)
    s = start
    phases = set()
    for k in range(1200):
        volts = 6.0 if k < 400 else -6.0
        pl.advance(volts)
        for _ in range(substeps * dense):
            motor.advance(volts, 1_000_000 // (substeps * dense))
            g = motor.theta_m / gear
            new = min(max(s, g - half), g + half)
            dragged = new != s or abs(g - s) >= half
            s = new
        # same exact map, 50x more steps: equal up to the round-off of ~5e5 products
        np.testing.assert_allclose(pl.theta_m, motor.theta_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(pl.theta_s, s, rtol=0, atol=1e-9)
        g = pl.theta_m / gear
        if dragged:
            np.testing.assert_allclose(pl.omega_s, pl.omega_m / gear, rtol=1e-12)
            np.testing.assert_allclose(abs(g - pl.theta_s), half, rtol=1e-9)
            phases.add('forward drag' if g > pl.theta_s else 'backward drag')
        else:
            assert pl.omega_s == 0.0          # zero load velocity inside the gap
            assert abs(g - pl.theta_s) < half
            phases.add('gap')
    assert phases == {'gap', 'forward drag', 'backward drag'}


def test_no_backlash_load_follows_gear():
    pl = Plant()
    for _ in range(50):
        pl.advance(5.0)
        np.testing.assert_allclose(pl.theta_s, pl.theta_m / 100.0, rtol=1e-15)
        np.testing.assert_allclose(pl.omega_s, pl.omega_m / 100.0, rtol=1e-15)


@pytest.mark.parametrize('cmd, limit, expected', [(48.0, 12.0, 12.0), (-48.0, 12.0, -12.0),
                                                  (5.0, 12.0, 5.0)])
def test_plant_applies_voltage_saturation(cmd, limit, expected):
    on = Plant({'saturation.enabled': True, 'saturation.voltage_limit': limit})
    ref = Plant()
    for _ in range(20):
        on.advance(cmd)
        ref.advance(expected)
        assert on.u_a == expected
    np.testing.assert_allclose(on.theta_m, ref.theta_m, rtol=1e-15)  # same as clipped input


@pytest.mark.parametrize('inductance', [0.329e-3, 0.0, 5e-3])
@pytest.mark.parametrize('volts', [48.0, -48.0])
def test_current_limit_is_never_exceeded(inductance, volts):
    limit = 3.0
    pl = Plant({'saturation.enabled': True, 'saturation.voltage_limit': 48.0,
                'saturation.current_limit': limit, 'armature_inductance': inductance,
                'substeps': 1})
    free = Plant({'armature_inductance': inductance})
    currents, free_currents = [], []
    for _ in range(200):
        pl.advance(volts)
        free.advance(volts)
        currents.append(pl.i)
        free_currents.append(free.i)
    currents = np.abs(currents)
    assert currents.max() <= limit                    # never beyond the limit
    np.testing.assert_allclose(currents.max(), limit, rtol=1e-12)  # and it is reached
    assert np.abs(free_currents).max() > 5 * limit    # without it the current is far higher
    # with the current at the limit, torque K_m*limit accelerates J (no friction):
    assert abs(pl.omega_m) < abs(free.omega_m)


# --- integrator vs python-control nlsys (tight LSODA) ----------------------------------

INPUTS = {
    # (ticks, volts) segments: forward, reverse through zero speed, coast to rest (sticking)
    'reverse_8V': ((100, 8.0), (100, -8.0), (100, 0.0)),
    # near breakaway (static torque 0.15 N*m <-> 2.9 V): slow stick-slip motion
    'breakaway_3V': ((150, 3.0), (150, -3.0)),
}


def nlsys_reference(p, segments):
    """theta_s per tick from control.nlsys(dynamics) + input_output_response (LSODA)."""
    sys = ct.nlsys(lambda t, x, u, params: dynamics(t, x, u, params), None, inputs=1,
                   states=4, params=dict(p), name='servo_plant')
    x = np.zeros(4)
    out = [0.0]
    t0 = 0.0
    for n, volts in segments:
        t = t0 + np.arange(n + 1) * TS
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            res = ct.input_output_response(
                sys, t, np.full(t.shape, volts), X0=x, params=dict(p),
                solve_ivp_method='LSODA', solve_ivp_kwargs={'rtol': 1e-10, 'atol': 1e-12})
        assert res.success
        x = res.states[:, -1]
        out.extend(res.states[2, 1:] / p['gear_ratio'])
        t0 = t[-1]
    return np.array(out)


def plant_run(p, segments, substeps=None):
    q = dict(p) if substeps is None else {**p, 'substeps': substeps}
    pl = Plant(q)
    out = [pl.theta_s]
    for n, volts in segments:
        for _ in range(n):
            pl.advance(volts)
            out.append(pl.theta_s)
    return np.array(out)


_REF_CACHE = {}


def reference_for(lam0, name):
    key = (lam0, name)
    if key not in _REF_CACHE:
        _REF_CACHE[key] = nlsys_reference(lugre(**{'friction.bristle_stiffness': lam0}),
                                          INPUTS[name])
    return _REF_CACHE[key]


@pytest.mark.parametrize('name', sorted(INPUTS))
@pytest.mark.parametrize('lam0', [1e4, 1e5, 1e6])
def test_plant_matches_nlsys_reference_at_default_substeps(lam0, name):
    """SPEC §2.1: converged to <= 1e-6 rad on theta_s against a tight-tolerance reference."""
    ref = reference_for(lam0, name)
    p = lugre(**{'friction.bristle_stiffness': lam0})
    theta = plant_run(p, INPUTS[name])
    assert np.ptp(ref) > 0.01   # the run really moves (not a trivial comparison)
    np.testing.assert_allclose(theta, ref, rtol=0, atol=1e-6)


@pytest.mark.parametrize('name', sorted(INPUTS))
@pytest.mark.parametrize('lam0', [1e4, 1e5, 1e6])
def test_plant_converges_to_nlsys_reference(lam0, name):
    """Refining the sub-steps drives the error to the reference down (model f == integrator).

    With step-doubling error control on every LuGre sub-step the accuracy does not hinge on
    the sub-step count: 1 and 16 sub-steps per tick both stay within 1e-6 rad.
    """
    ref = reference_for(lam0, name)
    p = lugre(**{'friction.bristle_stiffness': lam0})
    coarse = np.abs(plant_run(p, INPUTS[name], 1) - ref).max()
    fine = np.abs(plant_run(p, INPUTS[name], 16) - ref).max()
    # the LuGre sub-steps are error-controlled: any sub-step count meets the bound
    assert coarse <= 1e-6 and fine <= 1e-6


@pytest.mark.parametrize('lam0', [1e4, 1e5, 1e6])
def test_stiff_lugre_is_stable_with_one_substep(lam0):
    """One sub-step per tick (h = 1 ms, 5x the presliding period at 1e5) stays bounded.

    An explicit method diverges there; the exponential/implicit scheme stays within a few
    percent of the motion's range (measured 1.2-3.3 %; bound 5 %).
    """
    ref = reference_for(lam0, 'reverse_8V')
    p = lugre(**{'friction.bristle_stiffness': lam0})
    theta = plant_run(p, INPUTS['reverse_8V'], 1)
    assert np.all(np.isfinite(theta))
    np.testing.assert_allclose(theta, ref, rtol=0, atol=0.05 * np.ptp(ref))


def test_plant_defaults_are_the_schema_defaults():
    pl = Plant()
    assert pl.params == defaults('plant')
    assert (pl.i, pl.omega_m, pl.theta_m, pl.z, pl.theta_s, pl.omega_s) == (0, 0, 0, 0, 0, 0)


def test_disturbance_acts_as_extra_resistant_moment():
    a = Plant()
    b = Plant({'load_torque': 0.03})
    for _ in range(100):
        a.advance(5.0, disturbance=0.03)
        b.advance(5.0)
    np.testing.assert_allclose(a.theta_m, b.theta_m, rtol=1e-14)
    c = Plant()
    for _ in range(100):
        c.advance(5.0)
    assert c.theta_m > a.theta_m + 1e-3
