"""Step metrics (servo_sim.core.metrics) against python-control's step_info on the same arrays."""
import math

import control as ct
import numpy as np
import pytest

from servo_sim.core.metrics import StepInfo, step_info, step_metrics

KEYS = {'RiseTime': 'rise_time', 'SettlingTime': 'settling_time',
        'SettlingMin': 'settling_min', 'SettlingMax': 'settling_max',
        'Overshoot': 'overshoot', 'Undershoot': 'undershoot', 'Peak': 'peak',
        'PeakTime': 'peak_time', 'SteadyStateValue': 'steady_state_value'}

T = np.linspace(0.0, 12.0, 1201)


def _response(sys, t=T):
    return ct.step_response(sys, T=t).outputs


def _cases():
    over = 1.0 - 2.0 * np.exp(-T) + np.exp(-2.0 * T)                 # poles -1, -2
    under = _response(ct.tf([9.0], [1.0, 1.2, 9.0]))                   # zeta 0.2, w 3
    nmp = _response(ct.tf([-1.0, 1.0], [1.0, 1.0, 1.0]))               # undershoot 28 %
    noisy = over + np.random.default_rng(42).normal(scale=0.01, size=T.size)
    slow = 1.0 - np.exp(-T / 5.0)                                      # not settled at 12 s
    K = np.arange(3001)                                                # 1 ms ticks
    return {
        'overdamped': (T, over, {}),
        'underdamped': (T, under, {}),
        'negative_step': (T, -2.5 * under, {}),
        'nonminimum_phase': (T, nmp, {}),
        'noisy': (T, noisy, {}),
        'noisy_negative': (T, -0.3 * noisy, {}),
        'unsettled': (T, slow, {}),
        'yfinal_given': (T, under, {'yfinal': 1.0}),
        'ms_times': (K * 1e-3, 0.7 * (1.0 - np.exp(-K / 150.0))
                     * (1 + 0.3 * np.sin(K / 40.0) * np.exp(-K / 400.0)), {}),
    }


CASES = _cases()


@pytest.mark.parametrize('name', sorted(CASES))
def test_step_info_equals_python_control(name):
    t, y, kw = CASES[name]
    ours = step_info(t, y, **kw)
    ref = ct.step_info(y, T=t, yfinal=kw.get('yfinal'))
    for key, attr in KEYS.items():
        np.testing.assert_allclose(getattr(ours, attr), ref[key], rtol=1e-12, atol=1e-15,
                                   err_msg=f'{name}: {attr}')


@pytest.mark.parametrize('threshold, limits', [(0.05, (0.1, 0.9)), (0.01, (0.05, 0.95))])
def test_step_info_options_equal_python_control(threshold, limits):
    t, y, _ = CASES['underdamped']
    ours = step_info(t, y, settling_threshold=threshold, rise_limits=limits)
    ref = ct.step_info(y, T=t, SettlingTimeThreshold=threshold, RiseTimeLimits=limits)
    for key, attr in KEYS.items():
        np.testing.assert_allclose(getattr(ours, attr), ref[key], rtol=1e-12, atol=1e-15)


def test_step_info_known_values_of_second_order_system():
    """Independent of python-control's code: textbook values for zeta = 0.2, w_n = 3."""
    t = np.linspace(0, 20, 200001)
    zeta, wn = 0.2, 3.0
    wd = wn * math.sqrt(1 - zeta ** 2)
    phi = math.acos(zeta)
    y = 1 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta ** 2) * np.sin(wd * t + phi)
    info = step_info(t, y, yfinal=1.0)
    np.testing.assert_allclose(info.overshoot, 100 * math.exp(-zeta * math.pi
                                                              / math.sqrt(1 - zeta ** 2)),
                               rtol=1e-6)
    np.testing.assert_allclose(info.peak_time, math.pi / wd, atol=2e-4)
    np.testing.assert_allclose(info.peak, 1 + info.overshoot / 100, rtol=1e-9)
    assert info.undershoot < 1e-12   # y(0) = 0 up to rounding


def test_step_info_zero_final_value_is_nan():
    t = np.linspace(0, 1, 11)
    info = step_info(t, t * (1 - t))   # ends at exactly 0
    assert math.isnan(info.rise_time) and math.isnan(info.overshoot)


def _recorded_step(k0=500, y0=0.2, base=0.2, amplitude=1.0, n=3001, ts_ns=1_000_000,
                   final_offset=-0.03):
    t_ns = np.arange(n, dtype=np.int64) * ts_ns
    reference = np.where(np.arange(n) >= k0, base + amplitude, base)
    tau = (np.arange(n) - k0) * ts_ns * 1e-9
    resp = np.where(tau >= 0, 1 - np.exp(-np.maximum(tau, 0) / 0.1)
                    * (1 + 0.5 * np.sin(np.maximum(tau, 0) * 20)), 0.0)
    response = y0 + (amplitude + final_offset) * resp
    return t_ns, reference, response


@pytest.mark.parametrize('k0, base, amplitude, final_offset', [
    (500, 0.0, 1.0, -0.05), (500, 0.2, 1.0, 0.01), (123, -0.4, -0.8, 0.02), (0, 0.0, 1.0, 0.0),
])
def test_step_metrics_from_recorded_step(k0, base, amplitude, final_offset):
    t_ns, reference, response = _recorded_step(k0=k0, y0=base, base=base, amplitude=amplitude,
                                               final_offset=final_offset)
    m = step_metrics(t_ns, reference, response)
    assert isinstance(m, StepInfo)
    if k0 == 0:  # reference never changes within the record: the whole record is the step
        ref = ct.step_info(response, T=t_ns * 1e-9)
        y0, start = 0.0, 0
    else:
        start, y0 = k0, response[k0]
        ref = ct.step_info(response[k0:] - y0, T=(t_ns[k0:] - t_ns[k0]) * 1e-9)
    for key in ('RiseTime', 'SettlingTime', 'Overshoot', 'Undershoot', 'PeakTime'):
        np.testing.assert_allclose(getattr(m, KEYS[key]), ref[key], rtol=1e-12, atol=1e-15)
    # levels are absolute angles (the step's offset added back)
    np.testing.assert_allclose(m.steady_state_value, response[-1], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(m.settling_min, ref['SettlingMin'] + y0, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(m.settling_max, ref['SettlingMax'] + y0, rtol=1e-12, atol=1e-15)
    seg = response[start:]
    np.testing.assert_allclose(m.peak, seg[np.abs(seg - y0).argmax()], rtol=1e-14)
    np.testing.assert_allclose(m.steady_state_error, base + amplitude - response[-1],
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(m.steady_state_error, -final_offset, rtol=1e-6, atol=1e-9)
    tail = len(response) // 10
    np.testing.assert_allclose(m.residual_error,
                               np.max(np.abs(reference[-tail:] - response[-tail:])), rtol=1e-14)


def test_residual_error_sees_a_limit_cycle_that_sse_misses():
    n = 2001
    t_ns = np.arange(n, dtype=np.int64) * 1_000_000
    reference = np.where(np.arange(n) >= 100, 1.0, 0.0)
    response = np.where(np.arange(n) >= 200, 1.0 + 0.01 * np.sin(np.arange(n) * 0.3), 0.0)
    response[-1] = 1.0
    m = step_metrics(t_ns, reference, response)
    assert m.steady_state_error == 0.0
    np.testing.assert_allclose(m.residual_error, 0.01, rtol=1e-3)


def test_as_dict_round_trip():
    info = step_info(T, CASES['underdamped'][1])
    assert StepInfo(**info.as_dict()) == info
    assert set(info.as_dict()) == set(KEYS.values()) | {'steady_state_error', 'residual_error'}


# --- tracking metrics ----------------------------------------------------------------------

@pytest.mark.parametrize('gain, phase_deg, frequency', [(1.0, 0.0, 1.0), (0.8, -35.0, 2.5),
                                                        (1.3, 12.0, 0.7)])
def test_tracking_recovers_a_known_gain_and_phase(gain, phase_deg, frequency):
    from servo_sim.core.metrics import tracking_metrics
    t_ns = np.arange(6001, dtype=np.int64) * 1_000_000
    t = t_ns * 1e-9 - 0.5
    on = t >= 0
    ref = np.where(on, 0.2 * np.sin(2 * np.pi * frequency * t), 0.0)
    out = np.where(on, 0.2 * gain * np.sin(2 * np.pi * frequency * t + np.radians(phase_deg))
                   + 0.01 * np.exp(-t * 3) * on, 0.0)    # a decaying transient
    got = tracking_metrics(t_ns, ref, out, start_ns=500_000_000, frequency=frequency,
                           settle=2.5)
    assert got.gain == pytest.approx(gain, abs=1e-4)
    assert got.phase_deg == pytest.approx(phase_deg, abs=0.01)
    error = (ref - out)[on]
    assert got.rms_error == pytest.approx(float(np.sqrt(np.mean(error ** 2))), rel=1e-12)
    assert got.max_error == pytest.approx(float(np.max(np.abs(error))), rel=1e-12)


@pytest.mark.parametrize('frequency', [0.5, 1.0, 3.0])
def test_sine_gain_and_phase_of_the_linear_loop_are_python_controls(frequency):
    """The linear ideal of full_kp30_sine, simulated by the engine, against python-control's
    closed loop of the same parameters: ZOH plant (c2d) under the P law, at e^{j w Ts}."""
    import cmath
    import control
    from servo_sim.cli.report import tracking_of
    from servo_sim.core.engine import simulate
    from servo_sim.figures import linear_ideal_config
    from servo_sim.presets import load
    config = linear_ideal_config(load('full_kp30_sine')[1])
    config['step_reference']['frequency'] = frequency
    p, c = config['plant'], config['p_controller']
    inertia = p['rotor_inertia'] + p['load_inertia'] / p['gear_ratio'] ** 2
    damping = p['rotor_damping'] + p['load_damping'] / p['gear_ratio'] ** 2
    km, ke = p['torque_constant'], p['back_emf_constant']
    motor = np.polyadd(np.polymul([p['armature_inductance'], p['armature_resistance']],
                                  [inertia, damping]), [km * ke])
    plant = control.tf([km / p['gear_ratio']], np.polymul([1, 0], motor))
    ts = 1e-3
    g = control.c2d(plant, ts, 'zoh')
    loop = c['kp'] * c['input_gain'] * g / (1 + c['kp'] * c['feedback_gain'] * g)
    h = complex(loop(cmath.exp(2j * np.pi * frequency * ts)))
    got = tracking_of(simulate(config))
    assert got.gain == pytest.approx(abs(h), abs=1e-6)
    assert got.phase_deg == pytest.approx(np.degrees(cmath.phase(h)), abs=1e-4)


def test_rejection_metrics_of_a_known_response():
    """theta = 1 until 2 s, then 1 - 0.05 (1 - exp(-(t-2)/0.1)) + a 0.01 overshoot bump."""
    from servo_sim.core.metrics import rejection_metrics
    t_ns = np.arange(5001, dtype=np.int64) * 1_000_000
    t = t_ns * 1e-9
    d = np.clip(t - 2.0, 0.0, None)
    y = 1.0 - 0.05 * (1 - np.exp(-d / 0.1)) - 0.02 * np.sin(np.pi * np.clip(d / 0.4, 0, 1))
    got = rejection_metrics(t_ns, y, start_ns=2_000_000_000, band=0.02)
    k = int(np.argmax(np.abs(y - 1.0)))
    assert got.peak_deviation == pytest.approx(abs(y[k] - 1.0), abs=1e-15)
    assert got.peak_time == pytest.approx(t[k] - 2.0, abs=1e-12)
    assert got.final_deviation == pytest.approx(y[-1] - 1.0, abs=1e-15)
    outside = np.flatnonzero(np.abs(y - y[-1]) > 0.02)
    assert got.recovery_time == pytest.approx(t[outside[-1] + 1] - 2.0, abs=1e-12)
    assert 0.05 < got.recovery_time < 0.5
