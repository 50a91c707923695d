"""The signal row of the figures (servo_sim.figures.signals): drive voltage, current and the
friction estimate M*, each against a computation that does not go through it."""

import numpy as np
import pytest

from servo_sim.core.blocks import FrictionCompensator, sign
from servo_sim.core.engine import simulate
from servo_sim.figures import signals
from servo_sim.params import FRICTION_COMPENSATOR, PLANT
from servo_sim.presets import load


def test_voltage_is_the_command_clipped_at_the_saturation_limit():
    config = load('saturation')[1]
    trace = simulate(config, ticks=1500)
    limit = config[PLANT]['saturation.voltage_limit']
    sig = signals(trace)
    np.testing.assert_array_equal(sig.voltage, np.clip(trace['u_drive'], -limit, limit))
    assert np.max(np.abs(sig.command)) > 2 * limit     # the figure has saturation to show
    np.testing.assert_array_equal(sig.current, trace['current'])
    assert sig.estimate is None                         # the compensator is off


def test_voltage_has_the_dead_zone_then_the_saturation():
    config = load('linear')[1]
    config[PLANT].update({'dead_zone.enabled': True, 'dead_zone.half_width': 0.5,
                          'saturation.enabled': True, 'saturation.voltage_limit': 3.0})
    trace = simulate(config, ticks=800)
    u = trace['u_drive']
    expected = np.clip(np.where(np.abs(u) <= 0.5, 0.0, u - 0.5 * np.sign(u)), -3.0, 3.0)
    np.testing.assert_allclose(signals(trace).voltage, expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize('preset', ['friction_compensated', 'full_kp30'])
def test_estimate_is_the_compensators_own_m_star(preset):
    """M* rebuilt from u_drive - u_lead equals a* sign(omega) of a compensator block stepped
    on the trace's own inputs."""
    config = load(preset)[1]
    trace = simulate(config, ticks=3000)
    block = FrictionCompensator(config[FRICTION_COMPENSATOR])
    p = config[FRICTION_COMPENSATOR]
    expected = []
    for u_lead, omega in zip(trace['u_lead'], trace['omega_meas']):
        block.update(float(u_lead), float(omega))
        w = float(omega) * p['gear_ratio']
        s = sign(w) if abs(w) > p['velocity_deadband'] else 0.0
        expected.append(block.estimate * s)
    estimate = signals(trace).estimate
    assert estimate is not None
    np.testing.assert_allclose(estimate, expected, rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(estimate)) > 1e-3             # it is not all zero
