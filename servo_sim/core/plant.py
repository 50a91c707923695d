"""PM DC motor + gear + load with the paper's hard nonlinearities (eqs. 1-8, SPEC §2.1).

State on the rotor shaft: ``x = [i, omega_m, theta_m, z]`` (armature current [A], rotor speed
[rad/s], rotor angle [rad], LuGre bristle deflection [rad]).  The backlash is a kinematic play
operator on the gear output ``theta_g = theta_m / I`` giving the load angle ``theta_s``.

Integration between ticks (docs/model.md, "The integrator"): ``substeps``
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
from bisect import bisect_right
from collections.abc import Mapping
from typing import Any

import numpy as np

from servo_sim.params import PLANT, Value, defaults, tick_ns, validate

_NO_FRICTION, _LUGRE, _COULOMB = 'none', 'lugre', 'coulomb_viscous'
_TOL_THETA = 1e-10   # local error bound of a LuGre sub-step on theta_m [rad]
_MAX_DEPTH = 12      # at most 2**12 refinements of one sub-step
_PASSES = (0, 1, 2)  # midpoint passes: two, and a third (Aitken) while sliding
_FP_TOL = 1e-12       # a LuGre midpoint's rate is consistent when h*|dw_m| <= this [rad]
_SLOW_SLIDING = 1e-3  # |omega| / omega_sk above which it is made consistent (sliding)
_FAST_SLIDING = 20.0  # |omega| / omega_sk above which LuGre is Coulomb + viscous
_MAX_SWITCHES = 64    # located mode switches inside one sub-step (a Zeno guard)
_LOCATE_TOL = 1e-11   # a switch's time is located to this fraction of the sub-step
_LOCATE_ITERATIONS = 80  # regula falsi, then bisection for the second half
_PROBES = 8           # a current switch inside a piece is probed at eighths of it
_REVERSAL_TOL = 1e-10  # load-angle moves [rad] below which a reversal is not looked for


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


def hermite_extremum(theta0: float, theta1: float, omega0: float, omega1: float,
                     h: float) -> float:
    """Extremum of the cubic Hermite interpolant of theta over a step where omega changes sign.

    ``theta0``/``theta1`` [rad] and ``omega0``/``omega1`` [rad/s] at the ends of a step of
    ``h`` [s]; the cubic is exact for motion up to third order in time.
    """
    # theta(s) = theta0 + h*omega0*s + c2*s^2 + c3*s^3, s in [0, 1]
    d = theta1 - theta0
    c2 = 3.0 * d - h * (2.0 * omega0 + omega1)
    c3 = -2.0 * d + h * (omega0 + omega1)
    # theta'(s) = h*omega0 + 2*c2*s + 3*c3*s^2 = 0
    qa, qb, qc = 3.0 * c3, 2.0 * c2, h * omega0
    if abs(qa) < 1e-300:
        s = -qc / qb if qb else 0.5
    else:
        disc = max(qb * qb - 4.0 * qa * qc, 0.0)
        root = math.sqrt(disc)
        s = min((r for r in ((-qb - root) / (2.0 * qa), (-qb + root) / (2.0 * qa))
                 if 0.0 <= r <= 1.0), default=0.5)
    return theta0 + s * (h * omega0 + s * (c2 + s * c3))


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


def expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (pure numpy)."""
    norm = float(np.abs(m).sum(axis=1).max())
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    a = m / 2.0 ** squarings
    term = np.eye(len(m))
    out = term.copy()
    for k in range(1, 20):
        term = term @ a / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


_Map = tuple[tuple[float, ...], tuple[float, ...]]


class Propagators:
    """Exact zero-order-hold maps of the friction-free (or static-friction) plant.

    Without LuGre bristles the plant is linear in ``x = [i, omega_m, theta_m, z]`` with
    inputs ``v = [u_a, M]`` (armature voltage [V], resistant moment [N*m]); over a step ``h``
    [s], ``x1 = Phi x0 + Gamma v`` with ``Phi``, ``Gamma`` from the exponential of the
    augmented matrix, cached per mode (mode 1 holds the current constant: current limiter
    active).  :meth:`at` gives the map for any other step length (uncached).
    """

    def __init__(self, plant: 'Plant', h: float) -> None:
        self.h = h
        self._plant = plant
        self._cache: dict[int, _Map] = {}
        self._probes: dict[tuple[int, float], _Map] = {}

    def get(self, mode: int) -> _Map:
        """(Phi row-major 4x4, Gamma row-major 4x2) of ``mode`` over ``h``."""
        hit = self._cache.get(mode)
        if hit is None:
            hit = self._cache[mode] = self.at(mode, self.h)
        return hit

    def probe(self, mode: int, k: int) -> _Map:
        """The map of ``mode`` over ``k`` / _PROBES of the step (kept: probes repeat)."""
        key = (mode, k)
        hit = self._probes.get(key)
        if hit is None:
            hit = self._probes[key] = self.at(mode, k * self.h / _PROBES)
        return hit

    def at(self, mode: int, h: float) -> _Map:
        """The map of ``mode`` over a step of ``h`` [s]."""
        p = self._plant
        r, l_a, km, ke, j = p._r, p._l, p._km, p._ke, p._j
        m = np.zeros((6, 6))
        # rows: i, omega, theta, z | columns: i, omega, theta, z, u, M
        m[1] = [km / j, -p._c / j, 0.0, 0.0, 0.0, -1.0 / j]
        if mode == 0 and l_a > 0.0:
            m[0, :5] = [-r / l_a, -ke / l_a, 0.0, 0.0, 1.0 / l_a]
        elif mode == 0:  # L_a = 0: i = (u - K_e omega) / R is algebraic
            m[1, 0] = 0.0
            m[1, 1] -= km * ke / (r * j)
            m[1, 4] = km / (r * j)
        m[2, 1] = 1.0
        e = expm(m * h)
        return tuple(e[:4, :4].ravel().tolist()), tuple(e[:4, 4:].ravel().tolist())


def _apply(phi: tuple[float, ...], gam: tuple[float, ...], x: tuple[float, float, float, float],
           u: float, m: float) -> tuple[float, float, float, float]:
    """x1 = Phi x + Gamma [u, m]."""
    i, o, t, z = x
    return (phi[0] * i + phi[1] * o + phi[2] * t + phi[3] * z + gam[0] * u + gam[1] * m,
            phi[4] * i + phi[5] * o + phi[6] * t + phi[7] * z + gam[2] * u + gam[3] * m,
            phi[8] * i + phi[9] * o + phi[10] * t + phi[11] * z + gam[4] * u + gam[5] * m,
            phi[12] * i + phi[13] * o + phi[14] * t + phi[15] * z + gam[6] * u + gam[7] * m)


#: An event of the hybrid modes: g(x) = c_i * i + c_omega * omega + c_0 becomes > 0 at the
#: switch; ``action`` names the switch (see :meth:`Plant._switch`).
_Event = tuple[float, float, float, str]
_State = tuple[float, float, float, float]
#: A refined LuGre piece: its start state, u [V], M_r [N*m], limiter mode, length [s] and its
#: accepted steps (length [s], end state), in time order.
_Dense = tuple[_State, float, float, int, float, list[tuple[float, _State]]]


def _bounded(z: float, zmax: float) -> float:
    """The bristle deflection z [rad] inside |z| <= zmax = (alpha_0 + alpha_1) / lambda_0,
    the bound the exact LuGre flow never leaves."""
    return z if -zmax <= z <= zmax else (zmax if z > 0.0 else -zmax)


def _sign(v: float) -> int:
    return (v > 0.0) - (v < 0.0)


class Plant:
    """The servo plant integrated between ticks; state is exposed as attributes.

    ``i`` [A], ``omega_m`` [rad/s], ``theta_m`` [rad], ``z`` [rad], ``theta_s`` [rad] (load),
    ``omega_s`` [rad/s] (load velocity: the gear output's while dragging, 0 in the gap).

    Integration: ``substeps`` equal sub-steps per tick, each the exact solution of the plant
    with the LuGre relaxation rate frozen at the sub-step's midpoint speed (an exponential
    midpoint step, :class:`Propagators`).  The electrical, mechanical and presliding-spring
    dynamics are therefore integrated exactly whatever the bristle stiffness; only the
    variation of the rate within a sub-step is approximated (second order).  The linear
    plant (no friction) is exact.

    The current limiter and the static Coulomb model are hybrid: their modes (current held
    at -limit / free / +limit; rotor stuck / sliding forward / backward) switch at *located*
    events inside a sub-step -- the time where |i| reaches the limit, where the free
    L di/dt = u - R i_lim - K_e omega changes sign (release), where omega reaches 0 while
    sliding (stop: stick or reverse) and where the driving torque |K_m i - M_r| passes
    alpha_0 while stuck (breakaway) -- each found by a bracketed root search on the mode's
    own flow (:meth:`_locate`), then integrated in the new mode for the rest of the step.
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
        self._lim = 0    # current limiter: 0 free, +-1 held at +-limit
        self._slip = 0   # static Coulomb model: 0 stuck, +-1 sliding that way
        # the accepted LuGre steps of the last refined piece (see :meth:`_lugre`)
        self._leaves: list[tuple[float, _State]] | None = None
        self._dense: _Dense | None = None
        self._dense_times: list[float] | None = None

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
        # modes with located switches: the current limiter, the static Coulomb model
        self._hybrid = self._imax > 0.0 or model == _COULOMB
        # partial LuGre flows are asked for (reversals, located switches): keep the steps
        self._dense_wanted = self._hybrid or self._backlash >= 0.0
        self._dense = None
        self._maps: dict[int, Propagators] = {}
        self._level_cache: dict[tuple[float, bool], list[tuple[float, ...]]] = {}
        self._node_maps: dict[tuple[float, bool], _Map] = {}
        # sliding fast path threshold [rad/s] (0: off, e.g. without a Stribeck curve scale)
        self._w_fast = _FAST_SLIDING * self._wsk if self._a0 + self._a1 > 0.0 else 0.0

    def propagators(self, dt_ns: int) -> Propagators:
        """The cached exact maps for a tick of ``dt_ns`` [ns]."""
        maps = self._maps.get(dt_ns)
        if maps is None:
            maps = self._maps[dt_ns] = Propagators(self, dt_ns * 1e-9 / self._substeps)
        return maps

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
        maps = self.propagators(dt_ns)
        m_r = self.params['load_torque'] + disturbance
        x = (self.i, self.omega_m, self.theta_m, self.z)
        th_s, w_s = self.theta_s, self.omega_s
        gear, half = self._gear, self._backlash
        if self._hybrid:
            x = self._settle(x, u, m_r)
            for _ in range(self._substeps):
                x, passed = self._hybrid_substep(maps, x, u, m_r, th_s)
                if half < 0.0:
                    th_s, w_s = x[2] / gear, x[1] / gear
                    continue
                for theta in passed:   # extrema and switch points inside the sub-step
                    th_s, _ = play(theta / gear, th_s, half)
                th_s, dragged = play(x[2] / gear, th_s, half)
                w_s = x[1] / gear if dragged else 0.0
        else:
            for _ in range(self._substeps):
                x0 = x
                x = self._substep(maps, x, u, m_r)
                th_g = x[2] / gear
                if half < 0.0:
                    th_s, w_s = th_g, x[1] / gear
                    continue
                for theta in self._reversals(maps, x0, x, u, m_r, maps.h, th_s):
                    # the gear reversed inside the sub-step: its extremum drags the load too
                    th_s, _ = play(theta / gear, th_s, half)
                th_s, dragged = play(th_g, th_s, half)
                w_s = x[1] / gear if dragged else 0.0
        self.i, self.omega_m, self.theta_m, self.z = x
        self.theta_s, self.omega_s = th_s, w_s

    def _substep(self, maps: Propagators, x: _State, u: float, m_r: float) -> _State:
        """One sub-step without hybrid modes (no current limit, friction none or LuGre)."""
        if self._model == _LUGRE:
            x1 = self._lugre(maps, 0, x, u, m_r)
        else:
            phi, gam = maps.get(0)
            x1 = _apply(phi, gam, x, u, m_r)
        if self._l == 0.0:
            x1 = ((u - self._ke * x1[1]) / self._r,) + x1[1:]
        return x1

    # -- hybrid modes: current limiter, static Coulomb friction ----------------------------

    def _current(self, x: _State, u: float) -> float:
        """Armature current of the present mode at x [A] (held, state, or algebraic)."""
        if self._lim:
            return self._lim * self._imax
        if self._l > 0.0:
            return x[0]
        return (u - self._ke * x[1]) / self._r

    def _settle(self, x: _State, u: float, m_r: float) -> _State:
        """Decide the modes for a tick held at ``u`` [V] (the command, or a parameter, changed).

        Limiter: held while L di/dt = u - R i - K_e omega would push |i| beyond the limit;
        with L_a = 0 while |u - K_e omega| / R exceeds it.  Coulomb: sliding with omega's sign,
        or at omega = 0 stuck while |K_m i - M_r| <= alpha_0, else sliding the torque's way.
        """
        i, w = x[0], x[1]
        imax, r, ke = self._imax, self._r, self._ke
        lim = self._lim
        if imax <= 0.0:
            lim = 0
        elif self._l > 0.0:
            if lim and (i != lim * imax or lim * (u - r * i - ke * w) < 0.0):
                lim = 0
            if not lim and abs(i) >= imax:
                s = 1 if i > 0.0 else -1
                i = s * imax
                if s * (u - r * i - ke * w) > 0.0:
                    lim = s
        else:
            v = u - ke * w
            lim = (1 if v > 0.0 else -1) if abs(v) > r * imax else 0
            i = lim * imax if lim else v / r
        self._lim = lim
        if self._model == _COULOMB:
            self._slip = _sign(w) if w != 0.0 else self._rest_slip((i,) + x[1:], u, m_r)
        return (i,) + x[1:]

    def _rest_slip(self, x: _State, u: float, m_r: float) -> int:
        """At omega = 0: 0 (stuck) if alpha_0 holds the driving torque, else its sign."""
        td = self._km * self._current(x, u) - m_r
        return 0 if abs(td) <= self._a0 else _sign(td)

    def _events(self, u: float, m_r: float) -> list[_Event]:
        """The switches possible from the present modes (each an affine g(i, omega))."""
        events: list[_Event] = []
        imax, r, ke = self._imax, self._r, self._ke
        stuck = self._model == _COULOMB and self._slip == 0
        if imax > 0.0:
            s = self._lim
            if s:   # release: the free L di/dt turns inward
                events.append((0.0, s * ke, r * imax - s * u, 'release'))
            elif self._l > 0.0:
                events.append((1.0, 0.0, -imax, 'engage+'))
                events.append((-1.0, 0.0, -imax, 'engage-'))
            elif not stuck:   # L_a = 0: the algebraic current (u - K_e omega)/R reaches it
                events.append((0.0, -ke, u - r * imax, 'engage+'))
                events.append((0.0, ke, -u - r * imax, 'engage-'))
        if self._model == _COULOMB:
            s = self._slip
            if s:
                events.append((0.0, -float(s), 0.0, 'stop'))
            elif self._l > 0.0 and not self._lim:   # else the current is constant
                km, a0 = self._km, self._a0
                events.append((km, 0.0, -m_r - a0, 'break+'))
                events.append((-km, 0.0, m_r - a0, 'break-'))
        return events

    def _flow(self, maps: Propagators, x: _State, u: float, m_r: float, tau: float,
              span: float = 0.0) -> _State:
        """The state after ``tau`` [s] in the present modes (cached maps for a whole step and,
        within a whole-step piece ``span`` [s], for its probes at k / _PROBES)."""
        mode = 1 if self._lim else 0
        whole = tau == maps.h
        if self._model == _LUGRE:
            dense = self._dense
            if (not whole and dense is not None and dense[0] == x and dense[1] == u
                    and dense[2] == m_r and dense[3] == mode and tau <= dense[4]):
                return self._inside(maps, dense, tau)
            return self._lugre(maps, mode, x, u, m_r, None if whole else tau)
        if self._model == _COULOMB:
            slip = self._slip
            if slip == 0:   # stuck: omega = 0, only the free current moves (L di = u - R i)
                i = x[0]
                if not self._lim and self._l > 0.0:
                    i_ss = u / self._r
                    i = i_ss + (i - i_ss) * math.exp(-self._r / self._l * tau)
                return i, 0.0, x[2], x[3]
            m_r = m_r + self._a0 * slip
        if whole:
            phi, gam = maps.get(mode)
        elif span == maps.h and tau * _PROBES / span == round(tau * _PROBES / span):
            phi, gam = maps.probe(mode, round(tau * _PROBES / span))
        else:
            phi, gam = maps.at(mode, tau)
        return _apply(phi, gam, x, u, m_r)

    def _inside(self, maps: Propagators, dense: _Dense, tau: float) -> _State:
        """The LuGre state ``tau`` [s] into a refined piece: integrated from the last of its
        accepted steps that ends before tau (their end times are summed once, when needed)."""
        times = self._dense_times
        if times is None:
            times, t = [0.0], 0.0
            for step, _ in dense[5][:-1]:
                t += step
                times.append(t)
            self._dense_times = times
        k = bisect_right(times, tau) - 1
        x0 = dense[0] if k == 0 else dense[5][k - 1][1]
        if times[k] == tau:
            return x0
        return self._lugre(maps, dense[3], x0, dense[1], dense[2], tau - times[k], False)

    def _rates(self, x: _State, u: float, m_r: float) -> tuple[float, float]:
        """(di/dt [A/s], domega/dt [rad/s^2]) of the present modes at x."""
        i, w = self._current(x, u), x[1]
        di = (u - self._r * i - self._ke * w) / self._l if self._l > 0.0 and not self._lim \
            else 0.0
        if self._model == _COULOMB:
            if self._slip == 0:
                return di, 0.0
            m_f = self._a0 * self._slip
        elif self._model == _LUGRE:
            lam0, speed = self._lam0, abs(w)
            g = self._a0 + self._a1 * math.exp(-speed / self._wsk)
            dz = w - lam0 * speed * x[3] / g if g > 0.0 else w
            m_f = lam0 * x[3] + self._lam1 * dz
        else:
            m_f = 0.0
        return di, (self._km * i - m_r - m_f - self._c * w) / self._j

    def _hybrid_substep(self, maps: Propagators, x: _State, u: float, m_r: float,
                        th_s: float) -> tuple[_State, list[float]]:
        """One sub-step with located mode switches: the end state and the rotor angles
        [rad] to pass through the backlash before it (switch points, omega's zeros)."""
        rest = maps.h
        passed: list[float] = []
        for _ in range(_MAX_SWITCHES):
            x1 = self._flow(maps, x, u, m_r, rest)
            hit = self._first_event(maps, x, x1, u, m_r, rest)
            if hit is None:
                if self._backlash >= 0.0:
                    passed += self._reversals(maps, x, x1, u, m_r, rest, th_s)
                x = x1
                break
            tau, xt, action = hit
            if self._backlash >= 0.0 and action != 'stop' and tau > 0.0:
                passed += self._reversals(maps, x, xt, u, m_r, tau, th_s)
            x = self._switch(action, xt, u, m_r)
            passed.append(x[2])
            rest -= tau
            if rest <= 0.0:
                break
        else:   # a Zeno guard: the rest of the step in the last mode
            x = self._flow(maps, x, u, m_r, rest)
        if self._l == 0.0:
            x = (self._current(x, u),) + x[1:]
        return x, passed

    def _first_event(self, maps: Propagators, x: _State, x1: _State, u: float, m_r: float,
                     span: float) -> tuple[float, _State, str] | None:
        """The earliest switch inside a piece of ``span`` [s] from x (flow end x1): its time
        [s], the state just past it, its action; None without one.

        A switch is due where its g turns > 0 at the end; inside, where the cubic Hermite
        interpolant of g (from i, omega and their rates at both ends) rises above 0 and the
        flow confirms it there (probes at eighths of the piece for current events).
        """
        best: tuple[float, _State, str] | None = None
        rates: tuple[tuple[float, float], tuple[float, float]] | None = None
        for ci, cw, c0, action in self._events(u, m_r):
            g0 = ci * x[0] + cw * x[1] + c0
            if g0 > 0.0:
                return 0.0, x, action   # due at once (e.g. after a parameter change)
            g1 = ci * x1[0] + cw * x1[1] + c0
            hi, g_hi, x_hi = span, g1, x1
            if best is not None:   # an earlier switch is known: look before it only
                hi, x_hi = best[0], best[1]
                g_hi = ci * x_hi[0] + cw * x_hi[1] + c0
            if g_hi <= 0.0:
                if rates is None:
                    rates = self._rates(x, u, m_r), self._rates(x1, u, m_r)
                (di0, dw0), (di1, dw1) = rates
                found = self._interior(maps, x, u, m_r, span, (ci, cw, c0), g0, g1,
                                       ci * di0 + cw * dw0, ci * di1 + cw * dw1)
                if found is None or found[0] >= hi:
                    continue
                hi, x_hi = found
                g_hi = ci * x_hi[0] + cw * x_hi[1] + c0
            tau, xt = self._locate(maps, x, u, m_r, (ci, cw, c0), g0, hi, g_hi, x_hi)
            best = (tau, xt, action)
        return best

    def _interior(self, maps: Propagators, x: _State, u: float, m_r: float, span: float,
                  coef: tuple[float, float, float], g0: float, g1: float, dg0: float,
                  dg1: float, probe: bool = False) -> tuple[float, _State] | None:
        """A time [s] and state inside the piece where g > 0 although g <= 0 at both ends
        (``probe``: also look at eighths of the piece, whatever the interpolant says)."""
        # g(s) = g0 + span*dg0*s + c2 s^2 + c3 s^3 on s in [0, 1] (cubic Hermite)
        d = g1 - g0
        c2 = 3.0 * d - span * (2.0 * dg0 + dg1)
        c3 = -2.0 * d + span * (dg0 + dg1)
        qa, qb, qc = 3.0 * c3, 2.0 * c2, span * dg0
        roots: tuple[float, ...] = ()
        if abs(qa) < 1e-300:
            roots = (-qc / qb,) if qb else ()
        elif qb * qb - 4.0 * qa * qc >= 0.0:
            root = math.sqrt(qb * qb - 4.0 * qa * qc)
            roots = ((-qb - root) / (2.0 * qa), (-qb + root) / (2.0 * qa))
        peaks = [s for s in roots if 0.0 < s < 1.0
                 and g0 + s * (span * dg0 + s * (c2 + s * c3)) > 0.0]
        if not peaks and not probe:
            return None
        ci, cw, c0 = coef
        probes = [s * span for s in peaks]
        if ci or probe:   # the Hermite can be far off (fast electrics, LuGre stops)
            probes += [k * span / _PROBES for k in range(1, _PROBES)]
        for tau in probes:
            xt = self._flow(maps, x, u, m_r, tau, span)
            if ci * xt[0] + cw * xt[1] + c0 > 0.0:
                return tau, xt
        return None

    def _locate(self, maps: Propagators, x: _State, u: float, m_r: float,
                coef: tuple[float, float, float], g_lo: float, hi: float, g_hi: float,
                x_hi: _State) -> tuple[float, _State]:
        """The first time [s] in (0, hi] where g > 0 (g(0) = g_lo <= 0 < g_hi = g(hi)), to
        ``_LOCATE_TOL`` of a sub-step: Illinois (regula falsi) on the piece's own flow."""
        ci, cw, c0 = coef
        lo, side = 0.0, 0
        tol = _LOCATE_TOL * maps.h
        for k in range(_LOCATE_ITERATIONS):
            if hi - lo <= tol:
                break
            tau = lo + g_lo / (g_lo - g_hi) * (hi - lo) if k < _LOCATE_ITERATIONS // 2 else lo
            if not lo < tau < hi:
                tau = 0.5 * (lo + hi)
            xt = self._flow(maps, x, u, m_r, tau)
            g = ci * xt[0] + cw * xt[1] + c0
            if g > 0.0:
                hi, g_hi, x_hi = tau, g, xt
                if side > 0:
                    g_lo *= 0.5
                side = 1
            else:
                lo, g_lo = tau, g
                if side < 0:
                    g_hi *= 0.5
                side = -1
        return hi, x_hi

    def _switch(self, action: str, x: _State, u: float, m_r: float) -> _State:
        """Enter the mode ``action`` leads to at x (just past the located switch)."""
        if action == 'release':
            if self._l > 0.0:
                x = (self._lim * self._imax,) + x[1:]
            self._lim = 0
        elif action.startswith('engage'):
            self._lim = 1 if action == 'engage+' else -1
            x = (self._lim * self._imax,) + x[1:]
        elif action == 'stop':   # omega reached 0: stick, or reverse if alpha_0 cannot hold
            x = (x[0], 0.0) + x[2:]
            self._slip = self._rest_slip(x, u, m_r)
        else:   # breakaway
            self._slip = 1 if action == 'break+' else -1
        return x

    def _reversals(self, maps: Propagators, x0: _State, x1: _State, u: float, m_r: float,
                   span: float, th_s: float) -> list[float]:
        """theta_m [rad] at the zeros of omega_m inside a piece of ``span`` [s] from x0 (flow
        end x1), in time order, where they can move the load (at ``th_s`` [rad] before the
        sub-step) by more than ``_REVERSAL_TOL``: one where omega's sign differs at the ends;
        two where it is the same but omega dips through zero between (the cubic Hermite
        interpolant of omega from its rates at both ends crosses zero, or, near a stop, the
        flow at eighths of the piece does)."""
        w0, w1 = x0[1], x1[1]
        reach = span * (abs(w0) + abs(w1)) + abs(x1[2] - x0[2])   # gear travel bound [rad]
        gear, half = self._gear, self._backlash
        if (reach <= _REVERSAL_TOL * gear
                or (max(x0[2], x1[2]) + reach < (th_s + half) * gear
                    and min(x0[2], x1[2]) - reach > (th_s - half) * gear)):
            # inside the play, or too small to matter: the Hermite extremum at most
            if w0 * w1 < 0.0:
                return [hermite_extremum(x0[2], x1[2], w0, w1, span)]
            return []
        if w0 * w1 < 0.0:
            return [self._extremum(maps, x0, x1, u, m_r, span)]
        if w0 == 0.0 or w1 == 0.0:
            return []
        s = -1.0 if w0 > 0.0 else 1.0   # g = s * omega turns > 0 at a reversal
        dw0, dw1 = self._rates(x0, u, m_r)[1], self._rates(x1, u, m_r)[1]
        # near a stop (omega within one piece's acceleration of zero) the interpolant is not
        # trusted (LuGre sticking): probe the flow
        near = abs(w0) < span * abs(dw0) or abs(w1) < span * abs(dw1)
        if not near and s * dw0 <= 0.0 and s * dw1 >= 0.0:
            return []   # omega moves away from zero at the start or toward it at the end
        found = self._interior(maps, x0, u, m_r, span, (0.0, s, 0.0), s * w0, s * w1,
                               s * dw0, s * dw1, probe=near)
        if found is None:
            return []
        tau, xt = found
        return [self._extremum(maps, x0, xt, u, m_r, tau),
                self._extremum(maps, xt, x1, u, m_r, span - tau)]

    def _extremum(self, maps: Propagators, x0: _State, x1: _State, u: float, m_r: float,
                  span: float) -> float:
        """theta_m [rad] where omega_m changes sign inside a piece of ``span`` [s] from x0
        (flow end x1): the zero of omega_m by Illinois regula falsi on the piece's own flow
        (the exact map, or the LuGre step over the partial span)."""
        sign0 = x0[1] > 0.0
        lo, hi, w_lo, w_hi = 0.0, span, x0[1], x1[1]
        small = 1e-12 * (abs(x0[1]) + abs(x1[1]))
        close = 1e-15 if self._model != _LUGRE else 1e-9 * span
        x, side = x1, 0
        for _ in range(60):
            tau = lo - w_lo * (hi - lo) / (w_hi - w_lo)
            if not lo < tau < hi:
                tau = 0.5 * (lo + hi)
            x = self._flow(maps, x0, u, m_r, tau)
            if abs(x[1]) < small or hi - lo < close:
                break
            if (x[1] > 0.0) == sign0:
                lo, w_lo = tau, x[1]
                if side < 0 and self._model == _LUGRE:
                    w_hi *= 0.5
                side = -1
            else:
                hi, w_hi = tau, x[1]
                if side > 0 and self._model == _LUGRE:
                    w_lo *= 0.5
                side = 1
        return x[2]

    # -- LuGre -------------------------------------------------------------------------------

    def _lugre(self, maps: Propagators, mode: int, x: _State, u: float, m_r: float,
               span: float | None = None, record: bool = True) -> _State:
        """LuGre sub-step (over ``span`` [s] instead when given: a piece between switches).

        Fast sliding (|omega| >= 20 omega_sk on both ends, same sign): the bristles sit at
        their steady state z = g(omega)/lambda_0 sign(omega) (relaxation rate a*h >= 30) and
        g(omega) = alpha_0 within alpha_1 e^-20, so M_f = alpha_0 sign(omega) + alpha_2 omega
        and the exact linear map integrates the step.  Otherwise: implicit midpoint with exact
        bristle relaxation, refined by step doubling until the local error on theta_m is
        below ``_TOL_THETA`` [rad].  The accepted steps are kept (``record``) so that a state
        inside the piece (a reversal, a switch) is integrated from the last of them before it,
        not from x again (:meth:`_flow`).
        """
        h = maps.h if span is None else span
        w0 = x[1]
        fast = self._w_fast
        if fast > 0.0 and abs(w0) >= fast:
            s = 1.0 if w0 > 0.0 else -1.0
            phi, gam = maps.get(mode) if span is None else maps.at(mode, span)
            x1 = _apply(phi, gam, x, u, m_r + s * self._a0)
            if s * x1[1] >= fast and self._lam0 * fast / (self._a0 + self._a1) * h >= 30.0:
                w1 = x1[1]
                g = self._a0 + self._a1 * math.exp(-abs(w1) / self._wsk)
                return x1[0], w1, x1[2], s * g / self._lam0
        limited = mode == 1
        levels = self._levels(h, limited, cache=span is None)
        if not (record and self._dense_wanted):
            return self._refine(x, u, m_r, levels, 0, limited)
        leaves: list[tuple[float, _State]] = []
        self._leaves = leaves
        try:
            x1 = self._refine(x, u, m_r, levels, 0, limited)
        finally:
            self._leaves = None
        self._dense = (x, u, m_r, mode, h, leaves)
        self._dense_times = None
        return x1

    def _levels(self, h: float, limited: bool, cache: bool = True) -> list[tuple[float, ...]]:
        """The constants of :meth:`_midpoint` for steps h / 2**depth, depth 0 .. _MAX_DEPTH + 1
        (computed once per sub-step length and limiter state; not kept for a piece between
        switches, ``cache`` False): (h [s], 2J/h, 2L/h, 2L/h + R, d2, lambda_0 h, K_m, K_e,
        lambda_0, lambda_1, alpha_0, alpha_1, omega_sk, L > 0, fixed-point tolerance,
        slow-sliding threshold squared, bristle bound (alpha_0 + alpha_1) / lambda_0, the speed
        [rad/s] from which a step of h takes the fast-sliding map (inf unless its relaxation
        a*h >= 30 and ``cache``))."""
        key = (h, limited)
        levels = self._level_cache.get(key) if cache else None
        if levels is None:
            levels = []
            j, l_a, r, c, km, ke, lam0 = (self._j, self._l, self._r, self._c, self._km,
                                          self._ke, self._lam0)
            slow2 = (_SLOW_SLIDING * self._wsk) ** 2
            zmax = (self._a0 + self._a1) / lam0
            for _ in range(_MAX_DEPTH + 2):
                jh = 2.0 * j / h
                q = 2.0 * l_a / h
                d1 = q + r
                d2 = jh + c if limited else jh + c + km * ke / d1
                fast = (self._w_fast if cache and self._w_fast > 0.0
                        and lam0 * self._w_fast / (self._a0 + self._a1) * h >= 30.0
                        else math.inf)
                levels.append((h, jh, q, d1, d2, lam0 * h, km, ke, lam0, self._lam1,
                               self._a0, self._a1, self._wsk, l_a > 0.0, _FP_TOL / h,
                               slow2, zmax, fast))
                h = 0.5 * h
            if cache:
                self._level_cache[key] = levels
        return levels

    def _fast_step(self, x: _State, u: float, m_r: float, h: float,
                   limited: bool) -> _State | None:
        """A step of h [s] (a cached level's) in fast sliding (:meth:`_lugre`), or None if
        |omega| falls below 20 omega_sk by its end."""
        key = (h, limited)
        hit = self._node_maps.get(key)
        if hit is None:
            hit = self._node_maps[key] = Propagators(self, h).at(1 if limited else 0, h)
        fast, w0 = self._w_fast, x[1]
        s = 1.0 if w0 > 0.0 else -1.0
        x1 = _apply(hit[0], hit[1], x, u, m_r + s * self._a0)
        w1 = x1[1]
        if s * w1 < fast:
            return None
        g = self._a0 + self._a1 * math.exp(-abs(w1) / self._wsk)
        return x1[0], w1, x1[2], s * g / self._lam0

    def _refine(self, x: tuple[float, float, float, float], u: float, m_r: float,
                levels: list[tuple[float, ...]], depth: int, limited: bool,
                full: tuple[float, float, float, float] | None = None
                ) -> tuple[float, float, float, float]:
        """Step ``levels[depth]`` from ``x``: one step against two half steps; accept
        (extrapolated) if they agree on theta_m within _TOL_THETA, else refine each half.
        Below the sub-step, a step that slides fast throughout takes the exact map
        (:meth:`_fast_step`)."""
        step, halves = levels[depth], levels[depth + 1]
        if depth and abs(x[1]) >= step[17]:
            x1 = self._fast_step(x, u, m_r, step[0], limited)
            if x1 is not None:   # sliding fast over the whole step: the exact map
                if self._leaves is not None:
                    self._leaves.append((step[0], x1))
                return x1
        if full is None:
            full = self._midpoint(x, u, m_r, step, limited)
        first = self._midpoint(x, u, m_r, halves, limited)
        half = self._midpoint(first, u, m_r, halves, limited)
        if depth >= _MAX_DEPTH or abs(full[2] - half[2]) < _TOL_THETA:
            z = _bounded((4.0 * half[3] - full[3]) / 3.0, step[16])   # extrapolated too
            out = ((4.0 * half[0] - full[0]) / 3.0, (4.0 * half[1] - full[1]) / 3.0,
                   (4.0 * half[2] - full[2]) / 3.0, z)
            if self._leaves is not None:
                self._leaves.append((step[0], out))
            return out
        mid = self._refine(x, u, m_r, levels, depth + 1, limited, first)
        return self._refine(mid, u, m_r, levels, depth + 1, limited)

    def _midpoint(self, x: tuple[float, float, float, float], u: float, m_r: float,
                  step: tuple[float, ...], limited: bool) -> tuple[float, float, float, float]:
        """One implicit-midpoint LuGre step from ``x`` (exact bristle relaxation at a frozen
        rate); ``step`` holds its length h [s] and the constants (:meth:`_levels`); the
        armature current is held at the limit when ``limited``."""
        i0, w0, th0, z0 = x
        (h, jh, q, d1, d2, lam0_h, km, ke, lam0, lam1, a0, a1, wsk, inductive, fp_tol,
         slow2, zmax, _fast) = step
        if limited:
            p2 = jh * w0 - m_r + km * i0
        else:
            p1 = u + q * i0
            p2 = jh * w0 - m_r + km * p1 / d1
        # solve d2*wm + friction(wm) = p2 for the midpoint speed wm
        exp, expm1 = math.exp, math.expm1
        wm = wa = w0
        for k in _PASSES:  # relaxation rate frozen at w0, then at the midpoint
            if k < 2:
                wa = wm
            elif abs(wm - wa) > fp_tol and w0 * wa > slow2 and wa * wm > slow2:
                # sliding and the rate not yet consistent with wm (the iteration w -> F(w)
                # alternates): one more pass from the Aitken extrapolate of w0, wa, wm
                den = wm - 2.0 * wa + w0
                if den != 0.0:
                    wm = wm - (wm - wa) ** 2 / den
            else:
                break
            speed = abs(wm)
            g = a0 + a1 * exp(-speed / wsk)
            y = (lam0 * speed / g if g > 0.0 else 0.0) * h
            e = exp(-y)
            m1 = expm1(-y) if y > 1e-12 else 0.0
            phi = -m1 / y if y > 1e-12 else 1.0 - 0.5 * y
            # psi(y) = (y - 1 + e^-y) / y^2, by its series for small y
            psi = 0.5 - y / 6.0 + y * y / 24.0 if y < 1e-3 else (y + m1) / (y * y)
            # exact z for frozen rate: z_avg = h*psi*wm + z0*phi, z1 = h*phi*wm + z0*e
            wm = ((p2 - lam0 * z0 * phi - lam1 * z0 * (e - 1.0) / h)
                  / (d2 + lam0_h * psi + lam1 * phi))
        z1 = h * phi * wm + z0 * e
        # a rate frozen at the previous iterate can carry z past the LuGre bound
        z1 = _bounded(z1, zmax)
        if limited:
            return i0, 2.0 * wm - w0, th0 + h * wm, z1
        im = (p1 - ke * wm) / d1
        i1 = 2.0 * im - i0 if inductive else im
        return i1, 2.0 * wm - w0, th0 + h * wm, z1
