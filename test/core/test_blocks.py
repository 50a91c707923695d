"""Discrete blocks of the control path (servo_sim.core.blocks) against independent references."""
import math

import numpy as np
import pytest

from servo_sim.core.blocks import (Encoder, FrictionCompensator, LeadCompensator, PController,
                                   StepReference, sign)
from servo_sim.core.engine import Loop
from servo_sim.errors import ParameterError
from servo_sim.params import FRICTION_COMPENSATOR, build_config

TS = 1e-3


# --- encoder ---------------------------------------------------------------------------

def test_ideal_encoder_reports_true_state_exactly():
    enc = Encoder()
    rng = np.random.default_rng(1)
    for theta, omega in rng.normal(size=(50, 2)) * 3:
        assert enc.measure(theta, omega) == (theta, omega)


N = 4096
Q = 2 * math.pi / N


@pytest.mark.parametrize('theta, counts', [
    (0.0, 0), (0.3 * Q, 0), (0.49 * Q, 0), (0.51 * Q, 1), (0.7 * Q, 1), (-0.3 * Q, 0),
    (-0.7 * Q, -1), (10.4 * Q, 10), (10.6 * Q, 11), (-10.6 * Q, -11), (2 * math.pi, N),
    (1.0, 652),  # 1 rad = 651.9 counts
])
def test_encoder_quantization_table(theta, counts):
    enc = Encoder({'counts_per_revolution': N})
    measured, _ = enc.measure(theta, 123.0)
    np.testing.assert_allclose(measured, counts * Q, rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize('cpr', [16, 1000, 4096, 2 ** 20])
def test_encoder_error_bounded_by_half_count(cpr):
    enc = Encoder({'counts_per_revolution': cpr})
    q = 2 * math.pi / cpr
    for theta in np.random.default_rng(cpr).uniform(-10, 10, 200):
        measured, _ = enc.measure(theta, 0.0)
        assert abs(measured - theta) <= q / 2 * (1 + 1e-12)
        np.testing.assert_allclose(measured / q, round(measured / q), rtol=0, atol=1e-6)


def test_encoder_velocity_is_backward_difference_of_counts():
    cpr = 2000
    q = 2 * math.pi / cpr
    enc = Encoder({'counts_per_revolution': cpr})
    omega = 0.37  # rad/s, true (ignored by the quantized encoder)
    thetas = omega * TS * np.arange(400)
    meas = []
    vel = []
    for theta in thetas:
        m, v = enc.measure(theta, omega)
        meas.append(m)
        vel.append(v)
    meas, vel = np.array(meas), np.array(vel)
    counts = np.floor(thetas / q + 0.5)
    np.testing.assert_allclose(meas, counts * q, rtol=1e-15, atol=1e-15)
    assert vel[0] == 0.0                     # no previous sample at the first tick
    np.testing.assert_allclose(vel[1:], np.diff(counts) * q / TS, rtol=1e-12, atol=1e-9)
    # a count arrives every q / (omega Ts) = 8.5 ticks: the mean rate is the true speed
    np.testing.assert_allclose(vel[1:].mean(), omega, rtol=0.05)
    assert set(np.round(vel[1:] / (q / TS)).astype(int)) == {0, 1}


def test_encoder_rejects_negative_resolution():
    with pytest.raises(ParameterError):
        Encoder({'counts_per_revolution': -1})


# --- step reference --------------------------------------------------------------------

@pytest.mark.parametrize('step_time, t_ns, expected', [
    (0.5, 0, 0.0), (0.5, 499_999_999, 0.0), (0.5, 500_000_000, 2.0), (0.5, 501_000_000, 2.0),
    (0.0105, 10_000_000, 0.0), (0.0105, 10_499_999, 0.0), (0.0105, 10_500_000, 2.0),
    (0.0105, 11_000_000, 2.0), (0.0, 0, 2.0),
])
def test_step_reference_value(step_time, t_ns, expected):
    ref = StepReference({'step_time': step_time, 'amplitude': 2.0})
    assert ref.value(t_ns) == expected


@pytest.mark.parametrize('rate_hz, step_time, first_tick', [
    (1000.0, 0.5, 500),
    (1000.0, 0.0105, 11),     # not a multiple of Ts: the next tick (11 ms)
    (1000.0, 0.0109999, 11),
    (1000.0, 0.011, 11),
    (3000.0, 0.001, 4),       # Ts = 333333 ns: 3 Ts = 999999 ns < 1 ms, so the 4th tick
    (300.0, 0.01, 4),         # Ts = 3333333 ns: 3 Ts = 9999999 ns < 10 ms, so the 4th tick
])
def test_step_reference_at_first_tick_at_or_after_step_time(rate_hz, step_time, first_tick):
    ts_ns = round(1e9 / rate_hz)
    step_ns = round(step_time * 1e9)
    expected = next(k for k in range(10 ** 6) if k * ts_ns >= step_ns)  # integer definition
    assert expected == first_tick
    ref = StepReference({'rate_hz': rate_hz, 'step_time': step_time, 'amplitude': -1.5})
    values = [ref.value(k * ts_ns) for k in range(first_tick + 5)]
    assert values == [0.0] * first_tick + [-1.5] * 5


# --- P controller ----------------------------------------------------------------------

@pytest.mark.parametrize('kp, ki, kt, ref, meas, expected', [
    (10.0, 4.0, 4.0, 1.0, 0.0, 40.0),
    (10.0, 4.0, 4.0, 1.0, 1.0, 0.0),
    (10.0, 4.0, 4.0, 1.0, 0.95, 2.0),
    (30.0, 4.0, 4.0, 0.0, 0.1, -12.0),
    (2.0, 3.0, 5.0, 1.0, 0.5, 1.0),       # K_i != K_T: 2 * (3 - 2.5)
    (-1.0, 1.0, 1.0, 2.0, 0.0, -2.0),
])
def test_p_controller_table(kp, ki, kt, ref, meas, expected):
    ctrl = PController({'kp': kp, 'input_gain': ki, 'feedback_gain': kt})
    np.testing.assert_allclose(ctrl.command(ref, meas), expected, rtol=1e-14, atol=1e-14)


def test_p_controller_gain_change_takes_effect():
    ctrl = PController()
    ctrl.set('kp', 30.0)
    assert ctrl.command(1.0, 0.0) == 120.0


# --- reference signals -------------------------------------------------------------------

def _ref(**params):
    return StepReference({'step_time': 0.25, **params})


def _samples(ref, seconds=3.0, rate_hz=1000.0):
    t_ns = np.arange(int(seconds * rate_hz) + 1, dtype=np.int64) * round(1e9 / rate_hz)
    return t_ns, np.array([ref.value(int(t)) for t in t_ns])


def test_every_signal_is_zero_before_its_start_then_offset_plus_signal():
    for signal in ('step', 'ramp', 'sine', 'square', 'chirp'):
        t_ns, x = _samples(_ref(signal=signal, offset=0.1, amplitude=0.5))
        before = t_ns < 250_000_000
        assert np.all(x[before] == 0.0), signal
        assert x[~before][0] == pytest.approx(0.1 + (0.5 if signal in ('step', 'square')
                                                     else 0.0), abs=1e-15), signal


def test_ramp_rises_at_its_rate_to_the_amplitude():
    t_ns, x = _samples(_ref(signal='ramp', amplitude=-0.8, rate=0.5))
    t = t_ns * 1e-9 - 0.25
    expected = np.where(t < 0, 0.0, -np.minimum(0.8, 0.5 * np.maximum(t, 0)))
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-15)
    assert x[-1] == -0.8


def test_square_has_its_period_and_duty_cycle():
    t_ns, x = _samples(_ref(signal='square', amplitude=0.3, frequency=2.0), seconds=2.25)
    on = x[t_ns >= 250_000_000]
    flips = np.flatnonzero(np.diff(np.sign(on)))
    np.testing.assert_array_equal(np.diff(flips), 250)          # half a period: 250 ticks
    assert set(np.round(on, 12)) == {0.3, -0.3} and abs(np.mean(on)) < 1e-3


def test_chirp_sweeps_its_frequency_linearly():
    """Half periods between the chirp's zero crossings (located by linear interpolation)
    give its frequency: linear from frequency to frequency_end over sweep_time, then held."""
    rate = 2000.0
    ref = StepReference({'step_time': 0.0, 'signal': 'chirp', 'frequency': 2.0,
                         'frequency_end': 20.0, 'sweep_time': 3.0, 'rate_hz': rate})
    t_ns, x = _samples(ref, seconds=4.0, rate_hz=rate)
    t = t_ns * 1e-9
    k = np.flatnonzero((x[:-1] < 0) != (x[1:] < 0))
    k = k[x[k] != 0.0]
    crossings = t[k] - x[k] * (t[k + 1] - t[k]) / (x[k + 1] - x[k])
    mid = 0.5 * (crossings[1:] + crossings[:-1])
    measured = 0.5 / np.diff(crossings)
    expected = np.where(mid <= 3.0, 2.0 + 6.0 * mid, 20.0)
    np.testing.assert_allclose(measured, expected, rtol=0.01)
    assert len(measured) > 60


def test_csv_trajectory_is_interpolated(tmp_path):
    path = tmp_path / 'traj.csv'
    path.write_text('time, position\n0.0, 0.0\n1.0, 0.5\n# a comment\n2.0, 0.5\n3.0, -0.1\n')
    ref = _ref(signal='csv', trajectory_file=str(path))
    # times of the file count from step_time (0.25 s)
    table = [(0.0, 0.0), (0.25, 0.0), (0.75, 0.25), (1.25, 0.5), (2.25, 0.5), (2.75, 0.2),
             (3.75, -0.1), (9.0, -0.1)]
    for t, expected in table:
        assert ref.value(round(t * 1e9)) == pytest.approx(expected, abs=1e-12), t


@pytest.mark.parametrize('text, message', [
    ('', 'no "time, position" rows'),
    ('0, 0\n1\n', 'traj.csv:2'),
    ('0, 0\n1, 1\n1, 2\n', 'does not increase'),
    ('0, 0\n1, nan\n', 'not finite'),
    ('time, position\nx, y\n', 'traj.csv:2'),
])
def test_bad_trajectory_files_are_refused_naming_the_line(tmp_path, text, message):
    path = tmp_path / 'traj.csv'
    path.write_text(text)
    with pytest.raises(ParameterError, match=message):
        _ref(signal='csv', trajectory_file=str(path))


def test_a_refused_trajectory_keeps_the_old_signal(tmp_path):
    ref = _ref(signal='sine')
    with pytest.raises(ParameterError, match='cannot read'):
        ref.set('trajectory_file', str(tmp_path / 'missing.csv'))
    assert ref.params['trajectory_file'] == '' and ref.value(500_000_000) != 0.0
    with pytest.raises(ParameterError, match='needs a file in step_reference.trajectory_file'):
        ref.set('signal', 'csv')
    assert ref.params['signal'] == 'sine'


# --- PID (the P controller with ki, kd) ---------------------------------------------------

PID_SETS = [  # (kp, ki [1/s], kd [s], derivative_filter [s], rate_hz): not the presets'
    (10.0, 0.0, 0.0, 0.0, 1000.0), (7.5, 12.0, 0.0, 0.0, 1000.0),
    (3.0, 0.0, 0.02, 0.0, 500.0), (20.0, 35.0, 0.05, 0.004, 1000.0),
    (1.2, 250.0, 0.001, 0.0007, 2000.0),
]


def _pid(kp, ki, kd, tf, rate_hz, **extra):
    return PController({'kp': kp, 'ki': ki, 'kd': kd, 'derivative_filter': tf,
                        'rate_hz': rate_hz, 'input_gain': 3.0, 'feedback_gain': 5.0,
                        **extra})


def _lsim(tf_z, u):
    import control
    return control.forced_response(tf_z, U=u).outputs


@pytest.mark.parametrize('kp, ki, kd, tf, rate_hz', PID_SETS)
def test_pid_is_its_discrete_transfer_functions(kp, ki, kd, tf, rate_hz):
    """Against python-control's discrete transfer functions: from the measurement (reference
    0), kp + ki Ts z/(z-1) + kd/(T_f+Ts) (z-1)/(z - T_f/(T_f+Ts)) on -K_T theta_meas; from
    the reference (measurement 0), kp + ki Ts z/(z-1) on K_i theta_i (no derivative)."""
    import control
    ts = round(1e9 / rate_hz) * 1e-9
    z = control.tf([1, 0], [1], ts)
    a, b = tf / (tf + ts), kd / (tf + ts)
    meas = np.concatenate([[0.0], np.random.default_rng(3).normal(size=399)]) * 0.1
    ref = np.concatenate([[0.0], np.cumsum(np.random.default_rng(4).normal(size=399))]) * 0.01
    c_meas = kp + ki * ts * z / (z - 1) + b * (z - 1) / (z - a)
    c_ref = kp + ki * ts * z / (z - 1)
    pid = _pid(kp, ki, kd, tf, rate_hz)
    got = [pid.command(0.0, m) for m in meas]
    np.testing.assert_allclose(got, _lsim(c_meas, -5.0 * meas), rtol=1e-9, atol=1e-9)
    pid = _pid(kp, ki, kd, tf, rate_hz)
    got = [pid.command(r, 0.0) for r in ref]
    np.testing.assert_allclose(got, _lsim(c_ref, 3.0 * ref), rtol=1e-9, atol=1e-9)


def test_pid_with_ki_kd_zero_is_the_p_law_bit_for_bit():
    rng = np.random.default_rng(5)
    p_only = PController({'kp': 13.7, 'input_gain': 3.3, 'feedback_gain': 4.1})
    pid = PController({'kp': 13.7, 'input_gain': 3.3, 'feedback_gain': 4.1, 'ki': 0.0,
                       'kd': 0.0, 'derivative_filter': 0.01})
    for ref, meas in rng.normal(size=(200, 2)):
        expected = 13.7 * (3.3 * ref - 4.1 * meas)
        assert p_only.command(ref, meas) == expected
        assert pid.command(ref, meas) == expected


def test_pid_derivative_does_not_kick_at_a_reference_step():
    pid = _pid(5.0, 0.0, 0.1, 0.0, 1000.0)
    out = [pid.command(0.0 if k < 10 else 1.0, 0.0) for k in range(20)]
    assert out[10] == pytest.approx(5.0 * 3.0, abs=1e-12)   # K_P K_i: no derivative term
    assert pid.derivative == 0.0


def test_pid_anti_windup_leaves_the_limit_at_once():
    """A constant error against the output limit: with clamping the integral stays where it
    was when the output reached the limit, so the output leaves the limit as soon as the
    error changes sign; without a limit the integral grows all the while."""
    clamped = _pid(0.5, 100.0, 0.0, 0.0, 1000.0, output_limit=2.0)
    free = _pid(0.5, 100.0, 0.0, 0.0, 1000.0)
    refs = [1.0] * 200 + [-1.0] * 5       # e = K_i ref = +-3 V; K_P e = +-1.5 V
    out_c = [clamped.command(r, 0.0) for r in refs[:200]]
    out_f = [free.command(r, 0.0) for r in refs[:200]]
    # one step of K_I Ts e = 0.3 V is taken (1.8 V), the second would pass 2 V: held there
    assert max(out_c) <= 2.0 and clamped.integral == pytest.approx(0.3, abs=1e-15)
    assert out_c[-1] == pytest.approx(1.8, abs=1e-12)
    assert free.integral == pytest.approx(60.0, abs=1e-9)
    after_c = clamped.command(-1.0, 0.0)
    after_f = free.command(-1.0, 0.0)
    assert after_c == pytest.approx(-1.5, abs=1e-12)        # leaves at once: -1.5 + 0.3 - 0.3
    assert after_f == pytest.approx(-1.5 + 59.7, abs=1e-9)   # the wound-up integral holds on
    assert out_f[-1] > 50.0


@pytest.mark.parametrize('name, value', [('ki', -1.0), ('kd', -0.1),
                                         ('derivative_filter', -0.001),
                                         ('output_limit', -5.0)])
def test_pid_rejects_negative_gains(name, value):
    with pytest.raises(ParameterError, match=name):
        PController({name: value})


# --- lead compensator ------------------------------------------------------------------

LEAD_SETS = [(0.036, 0.005, 1000.0), (0.036, 0.01, 1000.0), (0.01, 0.05, 1000.0),
             (0.036, 0.01, 500.0), (0.2, 0.002, 2000.0)]


def lead(t1, t2, rate_hz, enabled=True):
    return LeadCompensator({'t1': t1, 't2': t2, 'rate_hz': rate_hz, 'enabled': enabled})


def f_analog(w, t1, t2):
    return (t1 * 1j * w + 1) / (t2 * 1j * w + 1)


def h_discrete(block, w, ts):
    zi = np.exp(-1j * w * ts)
    return (block.b0 + block.b1 * zi) / (1 + block.a1 * zi)


@pytest.mark.parametrize('t1, t2, rate_hz', LEAD_SETS)
def test_lead_coefficients_are_tustin(t1, t2, rate_hz):
    """Tustin maps s = (2/Ts)(z-1)/(z+1): H(e^{jwTs}) = F(j (2/Ts) tan(w Ts / 2)) exactly."""
    ts = 1 / rate_hz
    block = lead(t1, t2, rate_hz)
    w = np.linspace(0.01, 0.99, 200) * math.pi / ts
    warped = 2 / ts * np.tan(w * ts / 2)
    np.testing.assert_allclose(h_discrete(block, w, ts), f_analog(warped, t1, t2), rtol=1e-10)


@pytest.mark.parametrize('t1, t2, rate_hz', LEAD_SETS)
def test_lead_frequency_response_below_nyquist_over_10(t1, t2, rate_hz):
    """|H(e^{jwTs}) - F(jw)| <= |T1 - T2| / (1 + T2^2 w^2) (w_a - w) for w <= w_N / 10.

    Bound (the Tustin warping error): H(e^{jwTs}) = F(j w_a), w_a = (2/Ts) tan(w Ts/2) >= w,
    and |dF/dv| = |T1 - T2| / (1 + T2^2 v^2), decreasing in v, so by the mean-value theorem
    |F(j w_a) - F(j w)| <= |T1 - T2| / (1 + T2^2 w^2) (w_a - w); w_a - w ~ w^3 Ts^2 / 12
    (2.6 rad/s at w = 314 rad/s, Ts = 1 ms).
    """
    ts = 1 / rate_hz
    block = lead(t1, t2, rate_hz)
    w = np.linspace(0.1, math.pi / ts / 10, 300)
    bound = abs(t1 - t2) / (1 + (t2 * w) ** 2) * (2 / ts * np.tan(w * ts / 2) - w)
    err = np.abs(h_discrete(block, w, ts) - f_analog(w, t1, t2))
    assert np.all(err <= bound * (1 + 1e-9) + 1e-14)
    # and the bound itself is small against |F| there (the discretisation is faithful)
    assert np.all(bound / np.abs(f_analog(w, t1, t2)) < 0.02)


@pytest.mark.parametrize('t1, t2, rate_hz', LEAD_SETS)
@pytest.mark.parametrize('fraction', [0.002, 0.02, 0.1])
def test_lead_filters_sinusoids_like_tustin_of_f(t1, t2, rate_hz, fraction):
    """Feeding cos(w k Ts): after the transient, y_k = Re(F(j w_a) e^{j w k Ts})."""
    ts = 1 / rate_hz
    w = fraction * math.pi / ts
    block = lead(t1, t2, rate_hz)
    k = np.arange(6000)
    x = np.cos(w * k * ts)
    y = np.array([block.update(v) for v in x])
    gain = f_analog(2 / ts * math.tan(w * ts / 2), t1, t2)
    expected = np.real(gain * np.exp(1j * w * k * ts))
    # transient decays as |a1|^k = |(1 - 2T2/Ts)/(1 + 2T2/Ts)|^k (<= 0.95^k here)
    np.testing.assert_allclose(y[-1000:], expected[-1000:], rtol=0, atol=1e-9)


@pytest.mark.parametrize('t1, t2, rate_hz', LEAD_SETS)
def test_lead_dc_gain_is_one(t1, t2, rate_hz):
    block = lead(t1, t2, rate_hz)
    # exact in real arithmetic (b0 + b1 = 1 + a1 = 2 / (2 T2/Ts + 1)); in floating point the
    # sum b0 + b1 cancels, so allow a few ulps of |b0| + |b1| relative to 1 + a1
    ulps = 4 * np.finfo(float).eps * (abs(block.b0) + abs(block.b1)) / abs(1 + block.a1)
    np.testing.assert_allclose((block.b0 + block.b1) / (1 + block.a1), 1.0, rtol=0, atol=ulps)
    for _ in range(5000):
        y = block.update(2.5)
    np.testing.assert_allclose(y, 2.5, rtol=1e-13)


def test_lead_step_response_first_sample_is_tustin_b0():
    """From rest, a unit step gives y_0 = b0 = (2T1/Ts + 1)/(2T2/Ts + 1)."""
    block = lead(0.036, 0.01, 1000.0)
    np.testing.assert_allclose(block.update(1.0), (72 + 1) / (20 + 1), rtol=1e-14)


def test_disabled_lead_passes_input_unchanged():
    block = lead(0.036, 0.01, 1000.0, enabled=False)
    xs = np.random.default_rng(3).normal(size=500) * 10
    assert [block.update(x) for x in xs] == list(xs)


def test_enabling_lead_mid_run_is_bumpless():
    block = lead(0.036, 0.01, 1000.0, enabled=False)
    for x in np.linspace(-3, 4.2, 100):
        block.update(x)
    block.set('enabled', True)
    outputs = [block.update(4.2) for _ in range(50)]
    assert outputs[0] == pytest.approx(4.2, rel=0, abs=1e-14)   # first enabled output = input
    np.testing.assert_allclose(outputs, 4.2, rtol=0, atol=1e-13)
    # the filter then acts on changes only: a step of 1 V gives b0 V at once
    np.testing.assert_allclose(block.update(5.2) - 4.2, block.b0, rtol=1e-13)


def test_disabling_lead_mid_run_passes_input_at_once():
    block = lead(0.036, 0.01, 1000.0)
    for x in np.sin(np.arange(100)):
        block.update(x)
    block.set('enabled', False)
    assert block.update(0.123) == 0.123


@pytest.mark.parametrize('value', [0.0, -0.01, float('nan')])
def test_lead_rejects_non_positive_t2(value):
    block = lead(0.036, 0.01, 1000.0)
    with pytest.raises(ParameterError, match='t2'):
        block.set('t2', value)
    assert block.params['t2'] == 0.01      # the old value stays


# --- friction compensator: one-step arithmetic -----------------------------------------

def test_sign_with_zero():
    assert (sign(2.0), sign(-1e-300), sign(0.0), sign(-0.0)) == (1.0, -1.0, 0.0, 0.0)


R_A, K_M, K_E, GEAR = 1.16, 60.3e-3, 60.3e-3, 100.0


@pytest.mark.parametrize('variant', ['command', 'back_emf_corrected'])
@pytest.mark.parametrize('u_in, omega_load, z0', [
    (5.0, 2.0, 0.08), (5.0, -2.0, 0.08), (-3.0, 0.5, 0.2), (1.0, 0.0, 0.1), (0.0, 1e-3, 0.0),
])
def test_friction_compensator_one_tick(variant, u_in, omega_load, z0):
    """Eqs. (9)-(11) with omega = I * load velocity, u_c in N*m, output in V."""
    k_gain, inertia = 50.0, 2e-4
    fc = FrictionCompensator({'enabled': True, 'adaptation_gain': k_gain, 'inertia': inertia,
                              'torque_estimate': variant})
    fc.z = z0
    omega = GEAR * omega_load
    s = np.sign(omega)
    a_est = z0 - k_gain * inertia * abs(omega)
    volts = u_in - (K_E * omega if variant == 'back_emf_corrected' else 0.0)
    u_c = volts * K_M / R_A
    out = fc.update(u_in, omega_load)
    np.testing.assert_allclose(out, u_in + a_est * s * R_A / K_M, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(fc.estimate, a_est, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(fc.z, z0 + TS * k_gain * u_c * s, rtol=1e-13, atol=1e-15)


def test_disabled_friction_compensator_passes_and_freezes():
    fc = FrictionCompensator({'enabled': False})
    fc.z = 0.05
    for u, w in np.random.default_rng(5).normal(size=(100, 2)):
        assert fc.update(u, w) == u
    assert fc.z == 0.05


# --- friction compensator in the loop: Friedland & Park --------------------------------

A_COULOMB = 0.1   # N*m, the only friction of the plant


def friedland_park_run(variant, inductance, seconds=1.0):
    """Closed loop (P, K_P K_i = 40 V/rad, 1 rad step at t = 0) on a plant whose only
    friction is Coulomb a = 0.1 N*m (no viscous friction, no damping).

    Returns per tick: estimate a*, rotor speed estimate omega = I * encoder velocity, config.
    """
    config = build_config({
        'plant': {'friction.model': 'coulomb_viscous', 'friction.coulomb': A_COULOMB,
                  'friction.viscous': 0.0, 'rotor_damping': 0.0, 'load_damping': 0.0,
                  'armature_inductance': inductance},
        'step_reference': {'step_time': 0.0, 'amplitude': 1.0},
        'friction_compensator': {'enabled': True, 'adaptation_gain': 50.0,
                                 'torque_estimate': variant}})
    # the compensator's J must be the plant's (default schema value is computed so)
    p = config['plant']
    np.testing.assert_allclose(config[FRICTION_COMPENSATOR]['inertia'],
                               p['rotor_inertia'] + p['load_inertia'] / p['gear_ratio'] ** 2,
                               rtol=1e-15)
    loop = Loop(config)
    comp = loop.blocks[FRICTION_COMPENSATOR]
    n = round(seconds / TS)
    est, omega = np.empty(n + 1), np.empty(n + 1)
    for k in range(n + 1):
        row = loop.tick(k * loop.ts_ns)
        est[k] = comp.estimate
        omega[k] = row[7] * p['gear_ratio']
        if k < n:
            loop.plant.advance(row[-1])
    return est, omega, config


@pytest.mark.parametrize('inductance', [0.0, 0.329e-3])
def test_back_emf_corrected_estimate_converges_to_coulomb_friction(inductance):
    """F&P: with u_c the torque the motor really applies, e = a - a* obeys de/dt = -K e
    while sign(omega) != 0, so a* -> a (K = 50/s: time constant 20 ms)."""
    est, omega, _ = friedland_park_run('back_emf_corrected', inductance)
    assert np.all(omega[1:] > 0)            # the rotor moves forward the whole run
    err = np.abs(est - A_COULOMB)
    assert err[100:].max() < 0.005          # within 5 % of a from 0.1 s on (measured 3.5 %)
    assert err[-1] < 1e-5                   # and 1e-4 of a after 1 s (measured ~1.2e-6)


@pytest.mark.parametrize('inductance', [0.0, 0.329e-3])
def test_command_estimate_is_biased_by_back_emf(inductance):
    """F&P with u_c = command * K_m/R_a: the motor applies (u - K_e w) K_m/R_a, so the
    estimator attributes the back-EMF torque to friction.  Discretely, while sign(w) is
    constant, e = a* - a follows e_{k+1} = e_k + Ts K (c |w_k| - e_k), c = K_m K_e / R_a:
    a* -> a + c |w| instead of a."""
    est, omega, config = friedland_park_run('command', inductance)
    p = config['plant']
    c = p['torque_constant'] * p['back_emf_constant'] / p['armature_resistance']
    err = est - A_COULOMB
    assert np.abs(err).max() > 1.0          # 10 x a: grossly biased (measured 3.2 N*m)
    # predicted bias over the first stretch of constant sign (from the second tick on)
    s = np.sign(omega)
    end = 2 + int(np.argmax(s[2:] != s[2]))
    assert end > 100
    pred = [err[2]]
    for k in range(2, end - 1):
        pred.append(pred[-1] + TS * 50.0 * (c * abs(omega[k]) - pred[-1]))
    np.testing.assert_allclose(err[2:end], pred, rtol=0, atol=0.02 * np.abs(err).max())
    # and against the corrected variant over the same first 0.2 s
    good, _, _ = friedland_park_run('back_emf_corrected', inductance, seconds=0.2)
    assert np.abs(good[100:] - A_COULOMB).max() < 0.005 < 0.3 < np.abs(err[100:200]).min()


# --- dither -----------------------------------------------------------------------------

@pytest.mark.parametrize('shape, t_ms, expected', [
    ('sine', 0, 0.0), ('sine', 5, 2.0), ('sine', 10, 0.0), ('sine', 15, -2.0),
    ('sine', 2.5, 2.0 * math.sin(math.pi / 4)),
    ('triangle', 0, 0.0), ('triangle', 2.5, 1.0), ('triangle', 5, 2.0),
    ('triangle', 10, 0.0), ('triangle', 15, -2.0), ('triangle', 17.5, -1.0),
    ('triangle', 20, 0.0),
])
def test_dither_waveforms(shape, t_ms, expected):
    """50 Hz: peak at a quarter period (5 ms); the triangle is linear between."""
    comp = FrictionCompensator({'dither.amplitude': 2.0, 'dither.frequency': 50.0,
                                'dither.shape': shape})
    assert comp.dither(round(t_ms * 1e6)) == pytest.approx(expected, abs=1e-12)
    # added to the output whether the compensation is enabled or not
    assert comp.update(1.5, 0.0, round(t_ms * 1e6)) == pytest.approx(1.5 + expected, abs=1e-12)


def test_no_dither_leaves_the_output_bit_for_bit():
    rng = np.random.default_rng(8)
    plain = FrictionCompensator({'enabled': True})
    zero = FrictionCompensator({'enabled': True, 'dither.amplitude': 0.0,
                                'dither.frequency': 123.0})
    for k, (u, w) in enumerate(rng.normal(size=(300, 2)).tolist()):
        assert plain.update(u, w) == zero.update(u, w, k * 1_000_000)


@pytest.mark.parametrize('rate_hz, frequency, amplitude, ok', [
    (1000.0, 499.0, 1.0, True), (1000.0, 500.0, 1.0, False), (500.0, 300.0, 1.0, False),
    (50.0, 50.0, 0.0, True)])   # no dither: its frequency does not matter
def test_dither_frequency_must_stay_below_nyquist(rate_hz, frequency, amplitude, ok):
    from servo_sim.params import check_node, defaults
    values = {**defaults(FRICTION_COMPENSATOR), 'rate_hz': rate_hz,
              'dither.frequency': frequency, 'dither.amplitude': amplitude}
    if ok:
        check_node(FRICTION_COMPENSATOR, values)
    else:
        with pytest.raises(ParameterError, match='Nyquist'):
            check_node(FRICTION_COMPENSATOR, values)


# --- dead-zone inverse ------------------------------------------------------------------

@pytest.mark.parametrize('w, band, u, expected', [
    (2.0, 0.0, 0.0, 0.0), (2.0, 0.0, 1e-9, 2.0 + 1e-9), (2.0, 0.0, -3.0, -5.0),
    (2.0, 0.5, 0.25, 1.25), (2.0, 0.5, -0.5, -2.5), (2.0, 0.5, 1.0, 3.0),
    (0.0, 0.0, 1.5, 1.5),
])
def test_dead_zone_inverse_table(w, band, u, expected):
    comp = FrictionCompensator({'dead_zone_inverse.half_width': w,
                                'dead_zone_inverse.band': band})
    assert comp.update(u, 0.0) == pytest.approx(expected, abs=1e-15)


@pytest.mark.parametrize('w', [0.3, 2.0, 7.5])
def test_dead_zone_inverse_undoes_the_plants_dead_zone(w):
    """Through the plant's own dead zone (servo_sim.core.plant.dead_zone) the exact inverse
    gives back every command."""
    from servo_sim.core.plant import dead_zone
    comp = FrictionCompensator({'dead_zone_inverse.half_width': w})
    for u in np.linspace(-10, 10, 401).tolist():
        assert dead_zone(comp.update(u, 0.0), w) == pytest.approx(u, abs=1e-12)


# --- generated disturbance ---------------------------------------------------------------

def _gen(**params):
    from servo_sim.core.blocks import DisturbanceGenerator
    return DisturbanceGenerator({'disturbance.time': 1.0, 'disturbance.amplitude': 0.3,
                                 **params})


@pytest.mark.parametrize('signal, t, expected', [
    ('none', 2.0, 0.0), ('step', 0.999, 0.0), ('step', 1.0, 0.3), ('step', 9.0, 0.3),
    ('impulse', 0.999, 0.0), ('impulse', 1.0, 0.3), ('impulse', 1.009, 0.3),
    ('impulse', 1.010, 0.0), ('sine', 1.125, 0.3), ('sine', 1.375, -0.3), ('sine', 0.5, 0.0),
])
def test_disturbance_signals(signal, t, expected):
    gen = _gen(**{'disturbance.signal': signal, 'disturbance.width': 0.01,
                  'disturbance.frequency': 2.0})
    assert gen.value(round(t * 1e9)) == pytest.approx(expected, abs=1e-12)


def test_disturbance_from_a_file(tmp_path):
    path = tmp_path / 'moment.csv'
    path.write_text('0, 0\n0.5, 0.2\n1.0, -0.1\n')
    gen = _gen(**{'disturbance.signal': 'csv', 'disturbance.file': str(path)})
    for t, expected in ((0.5, 0.0), (1.0, 0.0), (1.25, 0.1), (1.75, 0.05), (3.0, -0.1)):
        assert gen.value(round(t * 1e9)) == pytest.approx(expected, abs=1e-12), t
    with pytest.raises(ParameterError, match='needs a file in plant.disturbance.file'):
        _gen(**{'disturbance.signal': 'csv'})


def test_a_generated_step_is_a_load_torque_change_at_its_tick():
    """The engine with disturbance.signal step at 1.5 s = the same loop with load_torque set
    at tick 1500 (Change): the moment is held over the tick that starts at t_k."""
    from servo_sim.core.engine import Change, simulate
    from servo_sim.presets import load
    config = load('disturbance_compensated')[1]
    generated = simulate(config, ticks=2000)
    config['plant']['disturbance.signal'] = 'none'
    changed = simulate(config, ticks=2000, changes=[Change(1500, 'plant', 'load_torque', 0.4)])
    np.testing.assert_array_equal(generated['theta_s'], changed['theta_s'])
    assert np.max(np.abs(generated['theta_s'][1500:] - generated['theta_s'][1500])) > 0.01
