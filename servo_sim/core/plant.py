"""PM DC motor + gear + load with the paper's hard nonlinearities (eqs. 1-8, SPEC §2.1).

State on the rotor shaft: ``x = [i, omega_m, theta_m, z]`` (armature current [A], rotor speed
[rad/s], rotor angle [rad], LuGre bristle deflection [rad]).  The backlash is a kinematic play
operator on the gear output ``theta_g = theta_m / I`` giving the load angle ``theta_s``.

Integration between ticks (the developers' choice, see README "Integrator"): ``substeps``
equal sub-steps per tick, each an implicit midpoint step on (i, omega_m) in which the bristle
state z is integrated *exactly* for a frozen relaxation rate ``a = lambda_0 |omega| / g(omega)``
(exponential integrator) and the rate is re-evaluated at the midpoint (two passes).  The
sub-step reduces to one scalar linear equation, so it costs about as much as an explicit Euler
step while staying stable for any bristle stiffness (the stiff mode is integrated exactly, the
mechanical presliding spring implicitly).  Coulomb friction of the static model is treated as
a set-valued (implicit) force at the end-of-step velocity, so sticking is exact.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from servo_sim.params import PLANT, Value, defaults, tick_ns, validate

_NO_FRICTION, _LUGRE, _COULOMB = 'none', 'lugre', 'coulomb_viscous'


def stribeck_curve(omega: float, params: Mapping[str, Any]) -> float:
    """g(omega) = alpha_0 + alpha_1 exp(-|omega| / omega_sk) [N*m] (eq. 8)."""
    return (params['friction.coulomb'] + params['friction.stribeck']
            * math.exp(-abs(omega) / params['friction.stribeck_velocity']))


def dead_zone(u: float, half_width: float) -> float:
    """Drive dead zone: 0 within +-half_width, else shifted toward zero by it [V]."""
    if u > half_width:
        return u - half_width
    if u < -half_width:
        return u + half_width
    return 0.0


def saturate(u: float, limit: float) -> float:
    """Clip ``u`` to +-limit."""
    return limit if u > limit else -limit if u < -limit else u


def play(theta_g: float, theta_s: float, half_width: float) -> tuple[float, bool]:
    """Kinematic backlash (Simulink Backlash block): new load angle and whether it was dragged.

    The load stays put while |theta_g - theta_s| < D and is dragged at theta_g -+ D once the
    gap closes.
    """
    if theta_g - theta_s > half_width:
        return theta_g - half_width, True
    if theta_s - theta_g > half_width:
        return theta_g + half_width, True
    return theta_s, False


def drive_voltage(u_cmd: float, params: Mapping[str, Any]) -> float:
    """Drive command [V] -> armature voltage u_a [V]: dead zone, then voltage saturation."""
    u = u_cmd
    if params['dead_zone.enabled']:
        u = dead_zone(u, params['dead_zone.half_width'])
    if params['saturation.enabled']:
        u = saturate(u, params['saturation.voltage_limit'])
    return u


def inertia(params: Mapping[str, Any]) -> float:
    """J = J_m + J_s / I^2 [kg*m^2] (eq. 1)."""
    return params['rotor_inertia'] + params['load_inertia'] / params['gear_ratio'] ** 2


def damping(params: Mapping[str, Any]) -> float:
    """B = B_m + B_s / I^2 [N*m*s/rad] (eq. 1)."""
    return params['rotor_damping'] + params['load_damping'] / params['gear_ratio'] ** 2


def friction_torque(omega: float, z: float, params: Mapping[str, Any]) -> tuple[float, float]:
    """Friction moment M_f [N*m] and dz/dt [rad/s] of the configured model (eqs. 6-8).

    The static ``coulomb_viscous`` model uses sign(0) = 0.
    """
    model = params['friction.model']
    if model == _LUGRE:
        lam0 = params['friction.bristle_stiffness']
        g = stribeck_curve(omega, params)
        dz = omega - lam0 * abs(omega) * z / g if g > 0.0 else omega
        return (lam0 * z + params['friction.bristle_damping'] * dz
                + params['friction.viscous'] * omega), dz
    if model == _COULOMB:
        sign = (omega > 0.0) - (omega < 0.0)
        return params['friction.coulomb'] * sign + params['friction.viscous'] * omega, 0.0
    return 0.0, 0.0


def dynamics(t: float, x: Any, u: Any, params: Mapping[str, Any]) -> np.ndarray:
    """Continuous plant dynamics dx/dt = f(t, x, u, params) (python-control ``nlsys`` form).

    ``x = [i, omega_m, theta_m, z]``; ``u = [u_a]`` or ``[u_a, M_d]`` with u_a the armature
    voltage [V] (after dead zone and saturation) and M_d an extra resistant moment [N*m].
    ``params`` holds the plant parameters by schema name.  The current limit (a state
    constraint) and the backlash (a play operator on the output) are not part of f.
    """
    i, omega, _theta, z = (float(v) for v in x)
    u = np.atleast_1d(u)
    m_d = float(u[1]) if u.size > 1 else 0.0
    m_f, dz = friction_torque(omega, z, params)
    di = ((float(u[0]) - params['armature_resistance'] * i
           - params['back_emf_constant'] * omega) / params['armature_inductance'])
    domega = (params['torque_constant'] * i - params['load_torque'] - m_d - m_f
              - damping(params) * omega) / inertia(params)
    return np.array([di, domega, omega, dz])


def _psi(x: float) -> float:
    """(x - 1 + e^-x) / x^2, accurate for small x."""
    if x < 1e-3:
        return 0.5 - x / 6.0 + x * x / 24.0
    return (x + math.expm1(-x)) / (x * x)


class Plant:
    """The servo plant integrated between ticks; state is exposed as attributes.

    ``i`` [A], ``omega_m`` [rad/s], ``theta_m`` [rad], ``z`` [rad], ``theta_s`` [rad] (load),
    ``omega_s`` [rad/s] (load velocity: the gear output's while dragging, 0 in the gap).
    """

    def __init__(self, params: Mapping[str, Value] | None = None) -> None:
        self.params: dict[str, Value] = defaults(PLANT)
        for name, value in (params or {}).items():
            self.params[name] = validate(PLANT, name, value)
        self._derive()
        gear = self.params['gear_ratio']
        self.i = 0.0
        self.omega_m = 0.0
        self.z = 0.0
        self.theta_s = float(self.params['initial_position'])
        self.theta_m = self.theta_s * gear
        self.omega_s = 0.0
        self.u_a = 0.0

    def set(self, name: str, value: Value) -> None:
        """Change one parameter (validated); takes effect at the next ``advance``."""
        self.params[name] = validate(PLANT, name, value)
        self._derive()

    def _derive(self) -> None:
        p = self.params
        self._ts_ns = tick_ns(p['rate_hz'])
        self._r = p['armature_resistance']
        self._l = p['armature_inductance']
        self._km = p['torque_constant']
        self._ke = p['back_emf_constant']
        self._j = inertia(p)
        self._gear = p['gear_ratio']
        model = p['friction.model']
        self._model = model
        self._c = damping(p) + (p['friction.viscous'] if model != _NO_FRICTION else 0.0)
        self._a0 = p['friction.coulomb']
        self._a1 = p['friction.stribeck']
        self._wsk = p['friction.stribeck_velocity']
        self._lam0 = p['friction.bristle_stiffness']
        self._lam1 = p['friction.bristle_damping']
        self._imax = p['saturation.current_limit'] if p['saturation.enabled'] else 0.0
        self._backlash = p['backlash.half_width'] if p['backlash.enabled'] else -1.0
        self._substeps = p['substeps']

    @property
    def friction(self) -> float:
        """Friction moment M_f at the current state [N*m]."""
        return friction_torque(self.omega_m, self.z, self.params)[0]

    def advance(self, u_cmd: float, dt_ns: int | None = None, disturbance: float = 0.0) -> None:
        """Hold the drive command ``u_cmd`` [V] over ``dt_ns`` (default one tick) [ns].

        ``disturbance`` is an extra resistant moment [N*m] on the rotor shaft.
        """
        dt_ns = self._ts_ns if dt_ns is None else dt_ns
        u = drive_voltage(u_cmd, self.params)
        self.u_a = u
        n = self._substeps
        h = dt_ns * 1e-9 / n
        m_r = self.params['load_torque'] + disturbance
        i, w, th, z = self.i, self.omega_m, self.theta_m, self.z
        th_s, w_s = self.theta_s, self.omega_s
        gear, half = self._gear, self._backlash
        for _ in range(n):
            i, w, th, z = self._substep(i, w, th, z, u, m_r, h)
            th_g = th / gear
            if half < 0.0:
                th_s, w_s = th_g, w / gear
            else:
                th_s, dragged = play(th_g, th_s, half)
                w_s = w / gear if dragged else 0.0
        self.i, self.omega_m, self.theta_m, self.z = i, w, th, z
        self.theta_s, self.omega_s = th_s, w_s

    def _substep(self, i0: float, w0: float, th0: float, z0: float, u: float, m_r: float,
                 h: float) -> tuple[float, float, float, float]:
        """One implicit-midpoint sub-step of length ``h`` [s]."""
        r, l_a, km, ke = self._r, self._l, self._km, self._ke
        jh = 2.0 * self._j / h
        # electrical: im = (p1 - ke*wm) / d1  (implicit midpoint; algebraic when L = 0)
        d1 = 2.0 * l_a / h + r
        p1 = u + 2.0 * l_a / h * i0
        wm, z1 = self._mechanical(jh + self._c + km * ke / d1, jh * w0 - m_r + km * p1 / d1,
                                  w0, z0, h)
        im = (p1 - ke * wm) / d1
        i1 = 2.0 * im - i0 if l_a > 0.0 else (u - ke * (2.0 * wm - w0)) / r
        imax = self._imax
        if imax > 0.0 and abs(i1) > imax:
            # current limiter: the current state cannot pass the limit
            i1 = math.copysign(imax, i1)
            im = 0.5 * (i0 + i1) if l_a > 0.0 else i1
            wm, z1 = self._mechanical(jh + self._c, jh * w0 - m_r + km * im, w0, z0, h)
        return i1, 2.0 * wm - w0, th0 + h * wm, z1

    def _mechanical(self, d2: float, p2: float, w0: float, z0: float,
                    h: float) -> tuple[float, float]:
        """Solve d2*wm + friction(wm) = p2 for the midpoint speed wm; return (wm, z1)."""
        model = self._model
        if model == _LUGRE:
            lam0, lam1 = self._lam0, self._lam1
            wa = w0
            for _ in range(2):  # relaxation rate frozen at w0, then at the midpoint
                g = self._a0 + self._a1 * math.exp(-abs(wa) / self._wsk)
                x = (lam0 * abs(wa) / g if g > 0.0 else 0.0) * h
                e = math.exp(-x)
                phi = -math.expm1(-x) / x if x > 1e-12 else 1.0 - 0.5 * x
                # exact z for frozen rate: z_avg = h*psi*wm + z0*phi, z1 = h*phi*wm + z0*e
                wa = ((p2 - lam0 * z0 * phi - lam1 * z0 * (e - 1.0) / h)
                      / (d2 + lam0 * h * _psi(x) + lam1 * phi))
            return wa, h * phi * wa + z0 * e
        if model == _COULOMB:
            a0 = self._a0
            w1_free = 2.0 * p2 / d2 - w0
            slip = 2.0 * a0 / d2
            if w1_free > slip:
                return (p2 - a0) / d2, z0
            if w1_free < -slip:
                return (p2 + a0) / d2, z0
            return 0.5 * w0, z0  # sticks: end-of-step speed 0
        return p2 / d2, z0
