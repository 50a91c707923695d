"""Discrete-time blocks of the control path (SPEC §2.2), evaluated once per tick.

Each block holds its parameters by schema name, validates changes with :meth:`Block.set`
(they take effect at the next tick) and keeps its own state.  The in-process engine and the
ROS nodes call exactly these classes, so both compute the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from servo_sim.errors import ParameterError
from servo_sim.params import (ENCODER, FRICTION_COMPENSATOR, LEAD_COMPENSATOR, P_CONTROLLER,
                              PLANT, STEP_REFERENCE, Value, defaults, seconds_to_ns, tick_ns,
                              validate)


def sign(x: float) -> float:
    """sign(x) with sign(0) = 0."""
    return float((x > 0.0) - (x < 0.0))


class Block:
    """Parameters of one node by schema name; subclasses derive their coefficients."""

    node = ''

    def __init__(self, params: Mapping[str, Value] | None = None) -> None:
        self.params: dict[str, Value] = defaults(self.node)
        for name, value in (params or {}).items():
            self.params[name] = validate(self.node, name, value)
        self.ts_ns = tick_ns(self.params['rate_hz'])
        self._derive()

    def set(self, name: str, value: Value) -> None:
        """Change one parameter (ParameterError if invalid; the old value stays)."""
        old = self.params[name]
        self.params[name] = validate(self.node, name, value)
        try:
            self._derive()
        except ParameterError:
            self.params[name] = old
            self._derive()
            raise

    def _derive(self) -> None:
        """Recompute derived coefficients after a parameter change."""


class Encoder(Block):
    """Encoder on the load shaft: quantized angle and a velocity estimate.

    ``counts_per_revolution`` = 0 is the ideal encoder (true angle and velocity); otherwise the
    angle is rounded to the nearest count and the velocity is the backward difference of the
    quantized angle over one tick (0 at the first tick).
    """

    node = ENCODER

    def __init__(self, params: Mapping[str, Value] | None = None) -> None:
        super().__init__(params)
        self._last: float | None = None

    def _derive(self) -> None:
        n = self.params['counts_per_revolution']
        self._quantum = 2.0 * math.pi / n if n else 0.0
        self._ts = self.ts_ns * 1e-9

    def measure(self, theta_s: float, omega_s: float) -> tuple[float, float]:
        """Measured angle [rad] and velocity estimate [rad/s] from the true load state."""
        q = self._quantum
        if not q:
            self._last = theta_s
            return theta_s, omega_s
        theta = q * math.floor(theta_s / q + 0.5)
        last = self._last
        self._last = theta
        return theta, 0.0 if last is None else (theta - last) / self._ts


class StepReference(Block):
    """theta_i [rad] at tick t_k: 0 before ``step_time``, from the first tick t_k >=
    step_time on ``offset`` + the ``signal`` at t' = t_k - step_time [s] (see the parameter
    table: step, ramp, sine, square, chirp, csv).  A pure function of the stamp, so lockstep
    stays exact and deterministic."""

    node = STEP_REFERENCE

    def __init__(self, params: Mapping[str, Value] | None = None) -> None:
        #: ``signal: topic``: (times [s], positions [rad], start [ns]) of the newest
        #: trajectory (:meth:`follow`), None before one arrives
        self.received: tuple[np.ndarray, np.ndarray, int] | None = None
        super().__init__(params)

    def follow(self, times: np.ndarray, positions: np.ndarray, start_ns: int) -> None:
        """Follow a received trajectory: ``positions`` [rad] at ``times`` [s] from
        ``start_ns`` [ns] (0: from step_time); it replaces the one before."""
        self.received = (np.asarray(times, dtype=float), np.asarray(positions, dtype=float),
                         int(start_ns))

    def _derive(self) -> None:
        p = self.params
        self._step_ns = seconds_to_ns(p['step_time'])
        self._amplitude = p['amplitude']
        self._signal = p['signal']
        self._offset = p['offset']
        self._trajectory = None
        if self._signal == 'csv' or p['trajectory_file']:
            self._trajectory = read_trajectory(p['trajectory_file'])

    def value(self, t_ns: int) -> float:
        """Reference angle [rad] at sim time ``t_ns`` [ns]."""
        if self._signal == 'topic':
            if self.received is None:
                return 0.0
            times, positions, start_ns = self.received
            start_ns = start_ns or self._step_ns
            if t_ns < start_ns:
                return 0.0
            return self._offset + float(np.interp((t_ns - start_ns) * 1e-9, times, positions))
        if t_ns < self._step_ns:
            return 0.0
        if self._signal == 'step':
            return self._amplitude + self._offset
        return self._offset + self.shape((t_ns - self._step_ns) * 1e-9)

    def shape(self, t: float) -> float:
        """The signal without offset at ``t`` [s] after step_time."""
        p, a = self.params, self._amplitude
        kind = self._signal
        if kind == 'step':
            return a
        if kind == 'ramp':
            return math.copysign(min(abs(a), p['rate'] * t), a)
        if kind == 'sine':
            return a * math.sin(2.0 * math.pi * p['frequency'] * t)
        if kind == 'square':
            return a if (p['frequency'] * t) % 1.0 < 0.5 else -a
        if kind == 'chirp':
            f0, f1, sweep = p['frequency'], p['frequency_end'], p['sweep_time']
            if t <= sweep:
                cycles = f0 * t + 0.5 * (f1 - f0) * t * t / sweep
            else:
                cycles = 0.5 * (f0 + f1) * sweep + f1 * (t - sweep)
            return a * math.sin(2.0 * math.pi * cycles)
        times, positions = self._trajectory
        return float(np.interp(t, times, positions))


def trajectory_points(joint_names: list[str], joint: str,
                      points: list[tuple[float, list[float]]]) -> tuple[np.ndarray, np.ndarray]:
    """(times [s], positions [rad]) of ``joint`` in a joint trajectory: ``joint_names`` and
    its points as (time_from_start [s], positions); a trajectory of one unnamed joint is
    taken as it is.  MessageError naming what is wrong."""
    from servo_sim.errors import MessageError
    if joint in joint_names:
        index = joint_names.index(joint)
    elif not joint_names:
        index = 0
    else:
        raise MessageError(f'joint {joint!r} is not among its joint_names {joint_names}')
    if not points:
        raise MessageError('no points')
    times, positions = [], []
    for k, (t, values) in enumerate(points):
        if index >= len(values):
            raise MessageError(f'point {k} has no position for joint {joint!r}')
        x = float(values[index])
        if not (math.isfinite(t) and math.isfinite(x)):
            raise MessageError(f'point {k}: time {t!r} or position {x!r} is not finite')
        if times and t <= times[-1]:
            raise MessageError(f'point {k}: time_from_start {t:g} s does not increase')
        times.append(float(t))
        positions.append(x)
    return np.array(times), np.array(positions)


def read_trajectory(path: str, *, parameter: str = 'step_reference.trajectory_file',
                    signal: str = 'step_reference.signal') -> tuple[np.ndarray, np.ndarray]:
    """(times [s], values) of a CSV file of ``time, value`` rows (a first row that is not
    numbers is a header; ``#`` comments); ParameterError naming the file and line, or the
    ``parameter`` the file comes from."""
    if not path:
        raise ParameterError(f"parameter '{signal}': 'csv' needs a file in {parameter}")
    rows = []
    try:
        lines = Path(path).read_text().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise ParameterError(f"parameter '{parameter}': {path!r}: cannot "
                             f"read it ({getattr(err, 'strerror', None) or err})") from err
    for number, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith('#'):
            continue
        cells = [c.strip() for c in line.replace(';', ',').split(',')]
        try:
            t, x = (float(c) for c in cells[:2]) if len(cells) >= 2 else (None, None)
        except ValueError:
            t = x = None
        if t is None:
            if not rows and number == 1:
                continue   # a header
            raise ParameterError(f'{path}:{number}: {line.strip()!r} is not "time, position" '
                                 f'(two numbers)')
        if not (math.isfinite(t) and math.isfinite(x)):
            raise ParameterError(f'{path}:{number}: {line.strip()!r}: not finite')
        if rows and t <= rows[-1][0]:
            raise ParameterError(f'{path}:{number}: time {t:g} s does not increase (the row '
                                 f'before: {rows[-1][0]:g} s)')
        rows.append((t, x))
    if not rows:
        raise ParameterError(f'{path}: no "time, position" rows')
    data = np.array(rows)
    return data[:, 0].copy(), data[:, 1].copy()


class DisturbanceGenerator(Block):
    """The plant's generated resistant moment [N*m] at tick t_k (``disturbance.*``): 0
    before ``disturbance.time``, then a step, an impulse of ``disturbance.width``, a sine or
    a CSV series at t' = t_k - disturbance.time.  Held over the tick like the drive command,
    a pure function of the stamp."""

    node = PLANT

    def _derive(self) -> None:
        p = self.params
        self._signal = p['disturbance.signal']
        self._amplitude = p['disturbance.amplitude']
        self._start_ns = seconds_to_ns(p['disturbance.time'])
        self._width_ns = seconds_to_ns(p['disturbance.width'])
        self._series = None
        if self._signal == 'csv' or p['disturbance.file']:
            self._series = read_trajectory(p['disturbance.file'],
                                           parameter='plant.disturbance.file',
                                           signal='plant.disturbance.signal')

    @property
    def active(self) -> bool:
        """Whether there is a generated moment at all."""
        return self._signal != 'none'

    def value(self, t_ns: int) -> float:
        """The moment [N*m] over the tick that starts at ``t_ns`` [ns]."""
        if self._signal == 'none' or t_ns < self._start_ns:
            return 0.0
        if self._signal == 'step':
            return self._amplitude
        if self._signal == 'impulse':
            return self._amplitude if t_ns < self._start_ns + self._width_ns else 0.0
        t = (t_ns - self._start_ns) * 1e-9
        if self._signal == 'sine':
            return self._amplitude * math.sin(2.0 * math.pi * self.params['disturbance.frequency']
                                              * t)
        times, values = self._series
        return float(np.interp(t, times, values))


class PController(Block):
    """The paper's P controller u_c = K_P e, e = K_i theta_i - K_T theta_meas [V], with
    optional integral and derivative terms (a PID; ``ki = kd = 0`` and no ``output_limit``
    computes exactly the P law):

        I_k = I_{k-1} + K_I Ts e_k                                  (backward Euler)
        D_k = T_f/(T_f + Ts) D_{k-1} + K_D/(T_f + Ts) (y_k - y_{k-1}),  y = -K_T theta_meas
        u_k = K_P e_k + I_k + D_k,  clamped to +-output_limit

    The derivative acts on the measurement (a step of the reference does not kick it) and
    starts at 0 (y_{-1} = y_0).  Anti-windup by clamping: when the unclamped output is past
    the limit and the error drives it further out, I_k stays at I_{k-1}.
    """

    node = P_CONTROLLER

    def __init__(self, params: Mapping[str, Value] | None = None) -> None:
        super().__init__(params)
        self.integral = 0.0     #: I_k [V]
        self.derivative = 0.0   #: D_k [V]
        self._last: float | None = None   #: theta_meas of the tick before [rad]

    def _derive(self) -> None:
        p = self.params
        self._kp, self._ki, self._kt = p['kp'], p['input_gain'], p['feedback_gain']
        ts = self.ts_ns * 1e-9
        tf = p['derivative_filter']
        self._i_step = p['ki'] * ts
        self._d_keep = tf / (tf + ts)
        self._d_gain = p['kd'] / (tf + ts)
        self._limit = p['output_limit']
        self._pid = bool(p['ki'] or p['kd'] or self._limit)

    def command(self, reference: float, measured: float) -> float:
        """Controller output [V] from reference and measured angle [rad]; call once per
        tick (the integral and derivative terms step with it)."""
        last, self._last = self._last, measured
        if not self._pid:
            return self._kp * (self._ki * reference - self._kt * measured)
        error = self._ki * reference - self._kt * measured
        # y - y_{k-1} with y = -K_T theta_meas (0 at the first tick)
        step = 0.0 if last is None else self._kt * (last - measured)
        self.derivative = self._d_keep * self.derivative + self._d_gain * step
        integral = self.integral + self._i_step * error
        u = self._kp * error + integral + self.derivative
        limit = self._limit
        if limit and abs(u) > limit:
            if error * u > 0.0:          # integrating would push further out: hold it
                integral = self.integral
                u = self._kp * error + integral + self.derivative
            u = max(-limit, min(limit, u))
        self.integral = integral
        return u


class LeadCompensator(Block):
    """F(s) = (T1 s + 1) / (T2 s + 1) discretized with Tustin (s = 2/Ts (z-1)/(z+1)).

    y_k = b0 x_k + b1 x_{k-1} - a1 y_{k-1}.  Disabled it passes its input and tracks it
    (x_{k-1} = y_{k-1} = x_k, the filter's DC steady state), so enabling is bumpless.
    """

    node = LEAD_COMPENSATOR

    def __init__(self, params: Mapping[str, Value] | None = None) -> None:
        super().__init__(params)
        self._x = 0.0
        self._y = 0.0

    def _derive(self) -> None:
        p = self.params
        c = 2.0 / (self.ts_ns * 1e-9)
        den = p['t2'] * c + 1.0
        self.b0 = (p['t1'] * c + 1.0) / den
        self.b1 = (1.0 - p['t1'] * c) / den
        self.a1 = (1.0 - p['t2'] * c) / den
        self._on = p['enabled']

    def update(self, x: float) -> float:
        """Output [V] for input ``x`` [V] at this tick."""
        y = self.b0 * x + self.b1 * self._x - self.a1 * self._y if self._on else x
        self._x = x
        self._y = y
        return y


class FrictionCompensator(Block):
    """Adaptive Coulomb friction compensation (eqs. 9-11), forward Euler at the tick rate.

    Inputs: the upstream command ``u_in`` [V] and the encoder's load velocity estimate
    [rad/s].  With omega = I * load velocity (rotor shaft) and u_c the controller torque
    [N*m] (``torque_estimate``: ``command`` -> u_in K_m/R_a; ``back_emf_corrected`` ->
    (u_in - K_e omega) K_m/R_a):

        a* = z - K J |omega|,  M* = a* sign(omega),  z <- z + Ts K u_c sign(omega)

    and the output is u_in + M* R_a/K_m [V].  sign(omega) is 0 within
    +-``velocity_deadband`` (rotor shaft), so a resting joint (LuGre presliding creep of
    micro-rad/s) does not chatter the estimate.  Disabled it passes u_in and freezes z.
    A dither (``dither.*``, :meth:`dither`) is added to the output either way, and a dead-zone
    inverse (``dead_zone_inverse.*``, :meth:`dead_zone_inverse`) is the last stage.
    """

    node = FRICTION_COMPENSATOR

    def __init__(self, params: Mapping[str, Value] | None = None) -> None:
        super().__init__(params)
        self.z = 0.0
        self.estimate = 0.0

    def _derive(self) -> None:
        p = self.params
        self._on = p['enabled']
        self._k = p['adaptation_gain']
        self._kj = p['adaptation_gain'] * p['inertia']
        self._v2t = p['torque_constant'] / p['armature_resistance']
        self._gear = p['gear_ratio']
        self._ke = p['back_emf_constant'] if p['torque_estimate'] == 'back_emf_corrected' \
            else 0.0
        self._ts = self.ts_ns * 1e-9
        self._deadband = p['velocity_deadband']
        self._dither = p['dither.amplitude']
        self._dither_f = p['dither.frequency']
        self._triangle = p['dither.shape'] == 'triangle'
        self._dz = p['dead_zone_inverse.half_width']
        self._dz_band = p['dead_zone_inverse.band']

    def dead_zone_inverse(self, u: float) -> float:
        """u + w sign(u) [V] for a dead zone of half width w; within +-band of 0 the line
        u (band + w) / band instead of the jump; u unchanged without one."""
        w, band = self._dz, self._dz_band
        if not w or u == 0.0:
            return u
        if abs(u) < band:
            return u * (band + w) / band
        return u + w if u > 0.0 else u - w

    def dither(self, t_ns: int) -> float:
        """The dither at sim time ``t_ns`` [ns]: A sin(2 pi f t), or the triangle of the same
        phase and peak [V]; 0 without one."""
        if not self._dither:
            return 0.0
        x = self._dither_f * (t_ns * 1e-9)
        if self._triangle:
            return self._dither * (4.0 * abs((x - 0.25) % 1.0 - 0.5) - 1.0)
        return self._dither * math.sin(2.0 * math.pi * x)

    def update(self, u_in: float, omega_load: float, t_ns: int = 0) -> float:
        """Drive command [V]: compensated (when enabled), plus the dither at ``t_ns`` [ns],
        through the dead-zone inverse."""
        u = self._compensate(u_in, omega_load)
        if self._dither:
            u += self.dither(t_ns)
        return self.dead_zone_inverse(u) if self._dz else u

    def _compensate(self, u_in: float, omega_load: float) -> float:
        if not self._on:
            return u_in
        omega = omega_load * self._gear
        s = sign(omega) if abs(omega) > self._deadband else 0.0
        a_est = self.z - self._kj * abs(omega)
        self.estimate = a_est
        u_c = (u_in - self._ke * omega) * self._v2t
        self.z += self._ts * self._k * u_c * s
        return u_in + a_est * s / self._v2t
