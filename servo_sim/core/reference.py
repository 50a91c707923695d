"""An independent reference of the plant: scipy ``solve_ivp`` on :func:`plant.dynamics`.

It never calls :class:`servo_sim.core.plant.Plant`: the pure right-hand side of eqs. 2-8 is
integrated tick by tick by an automatic stiff/non-stiff solver (LSODA, handing a segment to
Radau when it crawls) at tight tolerances, with the hybrid parts as explicit modes switched at
terminal events -- current-limit engagement (|i|
reaches the limit while L di/dt pushes it out) and release (L di/dt = u - R i_lim - K_e omega
changes sign), the algebraic current's clip points when L_a = 0, and the static Coulomb
model's stick/slip (Filippov: the rotor sticks at omega = 0 while |K_m i - M_r| <= alpha_0 and
breaks away when it passes alpha_0).  The backlash play operator is applied to the gear angle
at every located event, including each zero of omega (the gear's extrema inside a tick), and
at every tick end; dead zone and voltage saturation come from :func:`plant.drive_voltage`.

Used by the convergence tests (test/core/test_convergence.py) and by ``servo_benchmark`` as
the model core's baseline: what a user would write instead of the engine.
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from servo_sim.core.plant import damping, drive_voltage, dynamics, inertia, play
from servo_sim.errors import SolverError

#: default relative tolerance and absolute tolerances per state [A, rad/s, rad, rad]
RTOL = 1e-10
ATOL = (1e-10, 1e-9, 1e-10, 1e-15)
#: right-hand-side evaluations of one segment after which LSODA gives way to Radau (LSODA
#: can crawl on stiff LuGre bristles while the current is near its limit)
MAX_EVALUATIONS = 5_000


class _TooSlow(Exception):
    """Raised inside the right-hand side when a segment exceeds MAX_EVALUATIONS."""


_MAX_SEGMENTS = 10_000   # events located inside one tick (a Zeno guard)


def _sgn(v: float) -> int:
    v = float(v)
    return (v > 0.0) - (v < 0.0)


class Reference:
    """Event-located solve_ivp of ``dynamics`` with the hybrid modes as explicit state.

    Modes: ``lim`` in {-1, 0, +1} (current held at lim * i_max), and for the static Coulomb
    model ``stick`` (omega = 0 held) or the sliding direction ``slip`` (the Coulomb moment
    alpha_0 * slip enters ``dynamics`` as the extra resistant moment M_d).
    """

    def __init__(self, params: Mapping[str, Any], *, method: str = 'LSODA',
                 rtol: float = RTOL, atol: tuple[float, ...] = ATOL) -> None:
        p = dict(params)
        self.method, self.rtol, self.atol = method, rtol, atol
        self.r, self.l_a = p['armature_resistance'], p['armature_inductance']
        self.km, self.ke = p['torque_constant'], p['back_emf_constant']
        self.m_r = p['load_torque']
        self.gear = p['gear_ratio']
        self.imax = p['saturation.current_limit'] if p['saturation.enabled'] else 0.0
        self.model = p['friction.model']
        self.a0 = p['friction.coulomb'] if self.model == 'coulomb_viscous' else 0.0
        self.half = p['backlash.half_width'] if p['backlash.enabled'] else -1.0
        self.p = p
        # dynamics() divides by L_a: with L_a = 0 the current is algebraic and di is unused;
        # the static Coulomb part enters as the moment input (so sign(0) never matters)
        self.fp = {**p, 'armature_inductance': self.l_a if self.l_a > 0.0 else 1.0,
                   'friction.coulomb': 0.0 if self.model == 'coulomb_viscous'
                   else p['friction.coulomb']}
        self.x = np.array([0.0, 0.0, p['initial_position'] * self.gear, 0.0])
        self.theta_s = float(p['initial_position'])
        self.lim = 0
        self.stick = False
        self.slip = 0.0
        self.fallbacks = 0   # segments LSODA handed to Radau
        self.events = 0   # located events (for the tests' excitation checks)
        self.limited_ticks = 0
        self.stuck_ticks = 0

    # -- modes ---------------------------------------------------------------------------

    def current(self, x: np.ndarray, u: float) -> float:
        """The armature current of the mode [A]."""
        if self.lim:
            return self.lim * self.imax
        if self.l_a > 0.0:
            return float(x[0])
        return (u - self.ke * float(x[1])) / self.r

    def settle(self, u: float) -> None:
        """Decide the modes from the state (tick start: the command has changed)."""
        x = self.x
        if self.imax > 0.0:
            if self.l_a > 0.0:
                if self.lim and self.lim * (u - self.r * self.lim * self.imax
                                            - self.ke * x[1]) < 0.0:
                    self.lim = 0
                if not self.lim and abs(x[0]) >= self.imax:
                    s = _sgn(x[0])
                    x[0] = s * self.imax
                    if s * (u - self.r * x[0] - self.ke * x[1]) > 0.0:
                        self.lim = s
            else:
                free = (u - self.ke * x[1]) / self.r
                self.lim = _sgn(free) if abs(free) > self.imax else 0
        if self.model == 'coulomb_viscous':
            if x[1] != 0.0:
                self.stick, self.slip = False, _sgn(x[1])
            else:
                self._at_rest(u)

    def _at_rest(self, u: float) -> None:
        """omega = 0: stick if alpha_0 can hold the driving torque, else slide its way."""
        td = self.km * self.current(self.x, u) - self.m_r
        self.x[1] = 0.0
        if abs(td) <= self.a0:
            self.stick, self.slip = True, 0.0
        else:
            self.stick, self.slip = False, _sgn(td)

    def rhs(self, u: float, budget: float = math.inf):
        """dx/dt of the present mode (``dynamics`` with the mode's current / moment); raises
        _TooSlow after ``budget`` evaluations."""
        inductive = self.l_a > 0.0 and not self.lim
        md = self.a0 * self.slip
        fp, lim, imax, ke, r = self.fp, self.lim, self.imax, self.ke, self.r
        stick = self.stick
        calls = [0]

        def f(t: float, y: np.ndarray) -> np.ndarray:
            calls[0] += 1
            if calls[0] > budget:
                raise _TooSlow
            x = y.copy()
            if lim:
                x[0] = lim * imax
            elif not inductive:
                x[0] = (u - ke * x[1]) / r
            d = dynamics(t, x, (u, md), fp)
            if not inductive:
                d[0] = 0.0
            if stick:
                d[1:] = 0.0
            return d
        return f

    def jac(self, u: float):
        """The Jacobian of :meth:`rhs` (re-derived from eqs. 2-8, for the stiff solvers)."""
        p = self.p
        inductive = self.l_a > 0.0 and not self.lim
        j, c = inertia(p), damping(p)
        km, ke, r, l_a = self.km, self.ke, self.r, self.l_a
        lugre = self.model == 'lugre'
        lam0, lam1 = p['friction.bristle_stiffness'], p['friction.bristle_damping']
        a0, a1 = p['friction.coulomb'], p['friction.stribeck']
        wsk = p['friction.stribeck_velocity']
        a2 = p['friction.viscous'] if self.model != 'none' else 0.0
        stick = self.stick

        def jacobian(t: float, y: np.ndarray) -> np.ndarray:
            m = np.zeros((4, 4))
            if inductive:
                m[0, :2] = (-r / l_a, -ke / l_a)
            if stick:
                return m
            w, z = float(y[1]), float(y[3])
            dmf_dw, dmf_dz = a2, 0.0
            if lugre:
                speed, sg = abs(w), _sgn(w)
                ex = math.exp(-speed / wsk)
                g = a0 + a1 * ex
                ddz_dw = 1.0 - lam0 * z * sg * (g + speed * a1 / wsk * ex) / g ** 2
                ddz_dz = -lam0 * speed / g
                dmf_dw += lam1 * ddz_dw
                dmf_dz = lam0 + lam1 * ddz_dz
                m[3, 1], m[3, 3] = ddz_dw, ddz_dz
            m[1, 1] = -(dmf_dw + c) / j
            m[1, 3] = -dmf_dz / j
            if inductive:
                m[1, 0] = km / j
            elif not self.lim:   # L_a = 0: i = (u - K_e omega) / R
                m[1, 1] -= km * ke / (r * j)
            m[2, 1] = 1.0
            return m
        return jacobian

    def event_list(self, u: float) -> list[tuple[Any, str]]:
        """(event function, action) of the present mode."""
        evs: list[tuple[Any, str]] = []
        imax, r, ke, km = self.imax, self.r, self.ke, self.km

        def ev(fun, direction: float, terminal: bool, action: str) -> None:
            fun.direction, fun.terminal = direction, terminal
            evs.append((fun, action))

        if imax > 0.0:
            if self.lim:
                s = self.lim
                ev(lambda t, y: s * (u - r * s * imax - ke * y[1]), -1.0, True, 'release')
            elif self.l_a > 0.0:
                ev(lambda t, y: y[0] - imax, 1.0, True, 'engage+')
                ev(lambda t, y: y[0] + imax, -1.0, True, 'engage-')
            else:
                ev(lambda t, y: u - ke * y[1] - r * imax, 1.0, True, 'engage+')
                ev(lambda t, y: u - ke * y[1] + r * imax, -1.0, True, 'engage-')
        if self.model == 'coulomb_viscous':
            if self.stick:
                if self.l_a > 0.0 and not self.lim:   # else the current is constant
                    ev(lambda t, y: km * y[0] - self.m_r - self.a0, 1.0, True, 'break+')
                    ev(lambda t, y: km * y[0] - self.m_r + self.a0, -1.0, True, 'break-')
            else:
                ev(lambda t, y: y[1], -self.slip, True, 'stop')
        else:
            ev(lambda t, y: y[1], 0.0, False, 'extremum')
        return evs

    def act(self, action: str, u: float) -> None:
        """Switch the mode at a located event."""
        x = self.x
        if action.startswith('engage'):
            self.lim = 1 if action == 'engage+' else -1
            if self.l_a > 0.0:
                x[0] = self.lim * self.imax
        elif action == 'release':
            if self.l_a > 0.0:
                x[0] = self.lim * self.imax
            self.lim = 0
        elif action == 'stop':
            self._at_rest(u)
        elif action.startswith('break'):
            self.stick, self.slip = False, (1.0 if action == 'break+' else -1.0)

    # -- integration ---------------------------------------------------------------------

    def _drag(self, theta_m: float) -> None:
        if self.half < 0.0:
            self.theta_s = theta_m / self.gear
        else:
            self.theta_s, _ = play(theta_m / self.gear, self.theta_s, self.half)

    def _segment(self, u: float, t: float, ts: float, events: list[Any]) -> Any:
        """solve_ivp from t to ts [s] in the present mode (LSODA falls back to Radau)."""
        budget = MAX_EVALUATIONS if self.method == 'LSODA' else math.inf
        for method in (self.method, 'Radau'):
            try:
                sol = solve_ivp(self.rhs(u, budget), (t, ts), self.x, method=method,
                                rtol=self.rtol, atol=self.atol, jac=self.jac(u), events=events)
            except _TooSlow:
                self.fallbacks += 1
                budget = math.inf
                continue
            if sol.status < 0:
                raise SolverError(f'{method} failed at t = {t:g} s of a tick: {sol.message}')
            return sol
        raise AssertionError('unreachable')

    def advance(self, u_cmd: float, ts: float) -> None:
        """Hold the drive command ``u_cmd`` [V] over one tick of ``ts`` [s]."""
        u = drive_voltage(u_cmd, self.p)
        self.settle(u)
        t = 0.0
        limited = stuck = False
        for _ in range(_MAX_SEGMENTS):
            limited |= bool(self.lim)
            stuck |= self.stick
            evs = self.event_list(u)
            sol = self._segment(u, t, ts, [e for e, _ in evs])
            hits = sorted((float(te), k, ye) for k, (tes, yes) in
                          enumerate(zip(sol.t_events, sol.y_events)) for te, ye in zip(tes, yes))
            for te, k, ye in hits:   # non-terminal ones first (time order), then the terminal
                self._drag(float(ye[2]))
                self.events += 1
            self.x = sol.y[:, -1].copy()
            self._drag(float(self.x[2]))
            if sol.status == 0:
                break
            t = float(sol.t[-1])
            action = next(a for (e, a), tes in zip(evs, sol.t_events)
                          if e.terminal and len(tes) and tes[-1] == t)
            self.act(action, u)
        else:
            raise SolverError(f'more than {_MAX_SEGMENTS} mode switches in one tick')
        self.limited_ticks += limited
        self.stuck_ticks += stuck


def reference_theta_s(plant_params: Mapping[str, Any], u_drive: np.ndarray, ts_ns: int,
                      **kwargs: Any) -> tuple[np.ndarray, Reference]:
    """theta_s [rad] at ticks 0..N of the reference driven by the per-tick drive commands
    ``u_drive`` [V] held over ``ts_ns`` [ns] each (ZOH); keyword arguments go to Reference."""
    ref = Reference(plant_params, **kwargs)
    ts = ts_ns * 1e-9
    out = np.empty(len(u_drive))
    out[0] = ref.theta_s
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        for k, u in enumerate(u_drive[:-1]):
            ref.advance(float(u), ts)
            out[k + 1] = ref.theta_s
    return out, ref
