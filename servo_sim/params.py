"""The one parameter schema of servo_sim.

Every parameter of every node is declared here exactly once (name, type, default, unit, range,
description).  The same declarations feed the ROS parameter descriptors of the nodes, the
validation of parameter files and of ``ros2 param set``, the in-process engine's configuration
and the parameter table of docs/parameters.md (``python -m servo_sim.params`` prints it).

Default motor values: maxon RE 40 (Ø40 mm, graphite brushes, 150 W), order number 148877,
48 V winding, from the maxon motor catalogue data sheet (see ``config/README.md``).
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from servo_sim.errors import ParameterError
from servo_sim import paramfile
from servo_sim.paramfile import format_value, ros_type, section_matches

Value = bool | int | float | str

#: Node names of the loop, in tick order (the order the engine computes them in).
PLANT = 'plant'
ENCODER = 'encoder'
STEP_REFERENCE = 'step_reference'
P_CONTROLLER = 'p_controller'
LEAD_COMPENSATOR = 'lead_compensator'
FRICTION_COMPENSATOR = 'friction_compensator'
EXPERIMENT = 'experiment'
RECORDER = 'recorder'
LOOP_NODES = (PLANT, ENCODER, STEP_REFERENCE, P_CONTROLLER, LEAD_COMPENSATOR,
              FRICTION_COMPENSATOR)

# maxon RE 40, 148877 (48 V): terminal resistance 1.16 ohm, terminal inductance 0.329 mH,
# torque constant 60.3 mNm/A, speed constant 158 rpm/V, rotor inertia 142 gcm^2,
# no-load current 69 mA at 7580 rpm (-> viscous equivalent 0.0603*0.069/793.8 rad/s).
_R_A = 1.16
_L_A = 0.329e-3
_K_M = 60.3e-3
_J_M = 142e-7
_B_M = 5.2e-6
_GEAR = 100.0
_J_S = 1.0
_B_S = 0.5
_J_TOTAL = _J_M + _J_S / _GEAR ** 2


@dataclass(frozen=True)
class Param:
    """Declaration of one parameter.

    ``low``/``high`` bound numeric values (inclusive unless ``low_open``/``high_open``);
    ``choices`` restricts strings; ``read_only`` parameters cannot change at run time.
    """

    name: str
    type: type
    default: Value
    unit: str
    description: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] = ()
    read_only: bool = False
    #: ``rclpy``: declared by rclpy itself on every node (use_sim_time); the schema only
    #: documents and validates it
    owner: str = 'servo_sim'
    #: the plant quantity a compensator's model constant stands for (a plant parameter name,
    #: or ``inertia``: J = J_m + J_s / I^2); the runner and the launch file give it the
    #: plant's value unless a file sets it for this node itself
    shares: str = ''

    @property
    def shown_default(self) -> str:
        """The default as a parameter file writes it (true, 'lugre', 0.001, 100.0): a double
        always with a point or an exponent, since ROS reads ``100`` as an integer."""
        if self.type is str:
            return repr(self.default)
        return format_value(self.default)

    @property
    def ros_type(self) -> str:
        """The ROS parameter type: ``double``, ``integer``, ``bool`` or ``string``."""
        return {float: 'double', int: 'integer', bool: 'bool', str: 'string'}[self.type]

    @property
    def unit_text(self) -> str:
        """The unit for people: ``dimensionless`` for ``1``, else the unit ('' for none)."""
        return 'dimensionless' if self.unit == '1' else self.unit

    @property
    def closed_range(self) -> tuple[float, float] | None:
        """(low, high) when the allowed numbers form a closed, finite interval (what a ROS
        ``floating_point_range`` / ``integer_range`` can state), else None."""
        if (self.type in (int, float) and self.low is not None and self.high is not None
                and not (self.low_open or self.high_open)):
            return self.low, self.high
        return None

    @property
    def allowed(self) -> str:
        """Human-readable statement of the allowed values."""
        if self.choices:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        if self.type is bool:
            return 'true or false'
        if self.type is str:
            return 'a string'
        kind = 'an integer' if self.type is int else 'a finite number'
        if self.low is None and self.high is None:
            return kind
        lo = '(' if self.low_open or self.low is None else '['
        hi = ')' if self.high_open or self.high is None else ']'
        low = '-inf' if self.low is None else _bound(self.low, self.type)
        high = 'inf' if self.high is None else _bound(self.high, self.type)
        return f'{kind} in {lo}{low}, {high}{hi}'

    def validate(self, value: Any, *, node: str = '', ros_typed: bool = False,
                 text: str | None = None) -> Value:
        """Return ``value`` coerced to the declared type, or raise ParameterError.

        ``ros_typed``: ``value`` comes from ROS (a parameter file as rcl reads it, a
        parameter set on a node) and must have the declared type exactly, as a node demands:
        an integer for a double is refused.  ``text``: the value as the user wrote it, shown
        in the message.
        """
        wrong_type = ros_typed and not _ros_type_matches(self.type, value)
        ok = None if wrong_type else self._coerce(value)
        if ok is None:
            raise ParameterError(self._refusal(value, node=node, text=text,
                                               wrong_type=wrong_type))
        return ok

    def _refusal(self, value: Any, *, node: str, text: str | None, wrong_type: bool) -> str:
        """The one line of a refused value: parameter, value (as written), what is allowed."""
        where = f'{node}.{self.name}' if node else self.name
        if text is None and wrong_type and value is not None:
            shown = format_value(value) if not isinstance(value, str) else value
        elif text is None:
            shown = 'nan' if isinstance(value, float) and math.isnan(value) else repr(value)
        else:
            shown = text
        shown = shown if len(shown) <= 60 else shown[:57] + '...'
        if wrong_type:
            kind = ros_type(value)
            canonical = format_value(value) if value is not None else ''
            if text is not None and canonical and text != canonical and kind != 'string':
                kind += f' {canonical}'
            shown += f' ({kind})'
        msg = f'parameter {where!r}: {shown} is not allowed; expected {self.allowed}'
        if self.unit_text:
            msg += f' [{self.unit_text}]'
        if wrong_type and self.type is float and type(value) is int:
            try:
                self.validate(float(value))
                msg += f' (write {value}.0: ROS reads {value} as an integer)'
            except ParameterError:
                msg += f' (and a double: ROS reads {value} as an integer)'
        return msg

    def _coerce(self, value: Any) -> Value | None:
        if self.type is bool:
            return value if isinstance(value, bool) else None
        if self.type is str:
            if not isinstance(value, str):
                return None
            return value if not self.choices or value in self.choices else None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return None
        if self.type is int:
            if isinstance(value, float):
                if not value.is_integer():
                    return None
                value = int(value)
        else:
            try:
                value = float(value)
            except OverflowError:  # an int beyond the double range
                return None
            if not math.isfinite(value):
                return None
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return None
        if self.high is not None and (value > self.high
                                      or (self.high_open and value == self.high)):
            return None
        return value


def _bound(value: float, kind: type) -> str:
    """A range bound for people: 2147483647 for an integer, 1e+05 -> 100000 for a double."""
    return str(int(value)) if kind is int else f'{value:.15g}'


def _ros_type_matches(declared: type, value: Any) -> bool:
    """True if ``value`` has the ROS type of ``declared`` (bool, integer, double, string)."""
    return type(value) is declared


def _f(name: str, default: float, unit: str, description: str, *, low: float | None = None,
       high: float | None = None, low_open: bool = False, read_only: bool = False) -> Param:
    return Param(name, float, float(default), unit, description, low=low, high=high,
                 low_open=low_open, read_only=read_only)


def _b(name: str, default: bool, description: str) -> Param:
    return Param(name, bool, default, '', description)


_COMMON = (
    _f('rate_hz', 1000.0, 'Hz', 'Fixed loop rate; the tick is Ts = round(1e9 / rate_hz) ns.',
       low=1.0, high=100000.0, read_only=True),
    Param('mode', str, 'lockstep', '', 'lockstep: the plant advances when the command of the '
          'tick has arrived (deterministic); realtime: wall-clock timer with the latest '
          'command (ZOH).', choices=('lockstep', 'realtime'), read_only=True),
    Param('joint_name', str, 'joint1', '', 'Joint name carried in every JointState message.',
          read_only=True),
)

#: Declared by rclpy on every node; in the schema for files, docs and the plant's check.
_USE_SIM_TIME = Param('use_sim_time', bool, False, '', 'ROS time of the node from /clock '
                      '(the plant publishes it in lockstep) instead of the system clock; the '
                      'loop itself runs on the stamps of its messages either way.  The plant '
                      'refuses true in realtime mode (nobody publishes /clock there).',
                      owner='rclpy')

_R = _f('armature_resistance', _R_A, 'ohm', 'Armature resistance R_a.', low=0.0, low_open=True)
_KM = _f('torque_constant', _K_M, 'N*m/A', 'Motor torque constant K_m.', low=0.0, low_open=True)
_KE = _f('back_emf_constant', _K_M, 'V*s/rad', 'Back-EMF constant K_e (= K_m for a PM motor).',
         low=0.0)
_GR = _f('gear_ratio', _GEAR, '1', 'Gear reduction I (motor angle / gear output angle).',
         low=1.0)

_PLANT = (
    _R,
    _f('armature_inductance', _L_A, 'H', 'Armature inductance L_a (0: current is algebraic).',
       low=0.0),
    _KM, _KE,
    _f('rotor_inertia', _J_M, 'kg*m^2', 'Rotor inertia J_m.', low=0.0, low_open=True),
    _f('load_inertia', _J_S, 'kg*m^2', 'Load inertia J_s on the gear output.', low=0.0),
    _f('rotor_damping', _B_M, 'N*m*s/rad', 'Rotor viscous damping B_m.', low=0.0),
    _f('load_damping', _B_S, 'N*m*s/rad', 'Load viscous damping B_s on the gear output.',
       low=0.0),
    _GR,
    _f('load_torque', 0.0, 'N*m', 'Constant resistant moment M_r on the rotor shaft.'),
    _f('initial_position', 0.0, 'rad', 'Initial load angle theta_s(0) = theta_g(0).',
       read_only=True),
    _b('saturation.enabled', False, 'Clip the drive voltage (and optionally the current).'),
    _f('saturation.voltage_limit', 48.0, 'V', 'Drive output voltage limit (|u_a| <= limit).',
       low=0.0, low_open=True),
    _f('saturation.current_limit', 0.0, 'A', 'Armature current limit (0: no current limit).',
       low=0.0),
    Param('friction.model', str, 'none', '', 'Friction moment on the rotor shaft.',
          choices=('none', 'lugre', 'coulomb_viscous')),
    _f('friction.coulomb', 0.1, 'N*m', 'Coulomb friction alpha_0.', low=0.0),
    _f('friction.stribeck', 0.05, 'N*m', 'Stribeck friction alpha_1 (static - Coulomb).',
       low=0.0),
    _f('friction.viscous', 1e-4, 'N*m*s/rad', 'Viscous friction alpha_2.', low=0.0),
    _f('friction.bristle_stiffness', 1e5, 'N*m/rad', 'LuGre bristle stiffness lambda_0.',
       low=0.0, low_open=True),
    _f('friction.bristle_damping', 3.0, 'N*m*s/rad', 'LuGre bristle damping lambda_1.',
       low=0.0),
    _f('friction.stribeck_velocity', 1.0, 'rad/s', 'Stribeck velocity omega_sk (rotor).',
       low=0.0, low_open=True),
    _b('backlash.enabled', False, 'Kinematic backlash (play) between gear and load.'),
    _f('backlash.half_width', 0.01, 'rad', 'Backlash half width D on the gear output (2D play).',
       low=0.0),
    _b('dead_zone.enabled', False, 'Dead zone of the drive input.'),
    _f('dead_zone.half_width', 0.5, 'V', 'Drive inputs within +-half_width give zero voltage.',
       low=0.0),
    Param('disturbance.signal', str, 'none', '', 'A generated resistant moment on the rotor '
          'shaft, added to load_torque and the disturbance topic, a function of the tick\'s '
          'sim time held over the tick (exact and deterministic in lockstep): none; step A '
          'from disturbance.time; impulse A for disturbance.width from then; sine A sin(2 pi '
          'f t\'); csv: the (time, moment) rows of disturbance.file, time from '
          'disturbance.time, interpolated linearly.',
          choices=('none', 'step', 'impulse', 'sine', 'csv')),
    _f('disturbance.amplitude', 0.0, 'N*m', 'Amplitude A of the generated moment (rotor '
       'shaft; positive resists positive motion).'),
    _f('disturbance.time', 1.0, 's', 'Start of the generated moment; 0 before.', low=0.0),
    _f('disturbance.width', 0.01, 's', 'Duration of the impulse.', low=0.0, low_open=True),
    _f('disturbance.frequency', 1.0, 'Hz', 'Frequency of the sine.', low=0.0),
    Param('disturbance.file', str, '', '', 'csv: a file of rows "time, moment" (time [s] '
          'from disturbance.time, increasing; moment [N*m]); a first row that is not numbers '
          'is a header.'),
    Param('substeps', int, 1, 'per tick', 'Integrator sub-steps per tick (equal parts of the '
          'tick Ts).', low=1, high=10000),
    _f('duration', 0.0, 's', 'Stop advancing after this much sim time (0: never); a change '
       'at run time counts from the next tick (a finished plant stays finished).', low=0.0),
    _b('autostart', True, 'Start as soon as drive_command has a publisher and joint_states a '
       'subscriber; false: wait for the ~/start service (std_srvs/Trigger).'),
    _f('stall_timeout', 5.0, 's', 'Lockstep: warn and report a stall when the command of a '
       'tick has not arrived after this wall time (and warn once when a tick has been held '
       'this long).', low=0.0, low_open=True),
    _f('command_timeout', 0.1, 's', 'Real time: when no drive_command has arrived for this '
       'wall time, apply the safe state of a servo drive (0 V) and report it in the '
       'diagnostics (WARN) until commands come again; 0: never.', low=0.0),
    Param('realtime.max_late_fraction', float, 0.01, '1', 'Real time held (the verdict '
          'in the diagnostics, the bag and the runner\'s exit code) allows at most this '
          'fraction of periods started more than one period late, of periods longer than '
          'realtime.max_period and of ticks answered later than realtime.max_latency.',
          low=0.0, high=1.0, high_open=True, read_only=True),
    _f('realtime.max_period', 2.0, 'tick', 'Real time held: the period between two starts '
       'of the plant\'s deadline loop, but for realtime.max_late_fraction of them.', low=0.0,
       low_open=True, read_only=True),
    _f('realtime.max_latency', 1.0, 'tick', 'Real time held: the loop latency (publishing a '
       'tick to receiving its drive_command), but for realtime.max_late_fraction of the '
       'ticks; a tick never answered counts as late.', low=0.0, low_open=True,
       read_only=True),
    Param('realtime.priority', int, 0, '1', 'Real time: run the plant\'s deadline loop '
          'thread at this SCHED_FIFO priority (1-99; needs CAP_SYS_NICE or an rtprio limit, '
          'else a warning and normal priority); 0: normal scheduling.', low=0, high=99,
          read_only=True),
    Param('hold_at_tick', int, 0, 'tick', 'Lockstep: after advancing to this tick, keep it '
          'unpublished (the loop waits) until this parameter is set again, so that '
          'parameters set meanwhile, on any node, apply exactly from this tick '
          '(experiment --set uses it); 0: never.', low=0),
)

_ENCODER = (
    Param('counts_per_revolution', int, 0, 'counts/rev', 'Encoder resolution on the load '
          'shaft (0: ideal encoder, true angle and velocity).', low=0, high=2 ** 31 - 1),
)

_STEP = (
    _f('amplitude', 1.0, 'rad', 'Step amplitude theta_i after step_time (0 before); the '
       'amplitude of the other signals.'),
    _f('step_time', 0.5, 's', 'Time of the step; taken at the first tick t_k >= step_time. '
       'Every signal starts there (t\' = t_k - step_time).', low=0.0),
    Param('signal', str, 'step', '', 'Reference signal from step_time on (0 before): step A; '
          'ramp A, reached at rate; sine A sin(2 pi f t\'); square A sign(sin(2 pi f t\')); '
          'chirp A sin(phase) with the frequency swept linearly from frequency to '
          'frequency_end over sweep_time, then held; csv: the (time, position) rows of '
          'trajectory_file, interpolated linearly; topic: the newest '
          'trajectory_msgs/JointTrajectory on joint_trajectory, its points interpolated '
          'linearly from its header stamp (0: from step_time). Plus offset.',
          choices=('step', 'ramp', 'sine', 'square', 'chirp', 'csv', 'topic')),
    _f('offset', 0.0, 'rad', 'Added to the signal from step_time on.'),
    _f('rate', 1.0, 'rad/s', 'Slope of the ramp (a rate-limited step to amplitude).', low=0.0,
       low_open=True),
    _f('frequency', 1.0, 'Hz', 'Frequency f of sine and square; start frequency of chirp.',
       low=0.0),
    _f('frequency_end', 10.0, 'Hz', 'End frequency of chirp.', low=0.0),
    _f('sweep_time', 5.0, 's', 'Duration of the chirp\'s sweep.', low=0.0, low_open=True),
    Param('trajectory_file', str, '', '', 'csv: a file of rows "time, position" (time [s] from '
          'step_time, increasing; position [rad]); a first row that is not numbers is a '
          'header. Before the first row the first position, after the last the last.'),
)

_P = (
    _f('kp', 10.0, 'V/V', 'Proportional gain K_P.'),
    _f('input_gain', 4.0, 'V/rad', 'Reference angle-to-voltage constant K_i.'),
    _f('feedback_gain', 4.0, 'V/rad', 'Measured angle-to-voltage constant K_T.'),
    _f('ki', 0.0, '1/s', 'Integral gain K_I: adds K_I times the integral of the error '
       'e = K_i theta_i - K_T theta_meas [V] (backward Euler at the tick rate). ki = kd = 0 '
       'and no output_limit is the paper\'s P controller.', low=0.0),
    _f('kd', 0.0, 's', 'Derivative gain K_D, on the measurement: adds -K_D K_T '
       'd(theta_meas)/dt, low-pass filtered (no kick at a step of the reference).', low=0.0),
    _f('derivative_filter', 0.0, 's', 'Time constant T_f of the first-order filter of the '
       'derivative term (backward Euler); 0 is the plain backward difference.', low=0.0),
    _f('output_limit', 0.0, 'V', '|u_c| <= this (0: no limit); while the output is at the '
       'limit the integral stops growing in that direction (anti-windup by clamping).',
       low=0.0),
)

_LEAD = (
    _b('enabled', False, 'Apply F(s) = (T1 s + 1)/(T2 s + 1); disabled passes the input.'),
    _f('t1', 0.036, 's', 'Lead time constant T1.', low=0.0),
    _f('t2', 0.01, 's', 'Lag time constant T2.', low=0.0, low_open=True),
)

_FRICTION_COMP = (
    _b('enabled', False, 'Add the adaptive Coulomb friction estimate M* (eqs. 9-11).'),
    _f('adaptation_gain', 50.0, '1/s', 'Adaptation gain K.', low=0.0),
    replace(_f('inertia', _J_TOTAL, 'kg*m^2', 'Inertia J referred to the rotor shaft the '
               "compensator assumes (experiment and the launch file: the plant's "
               'J_m + J_s/I^2, unless set here).', low=0.0, low_open=True), shares='inertia'),
    Param('torque_estimate', str, 'command', '', 'u_c of eq. (10): command = input volts * '
          'K_m/R_a; back_emf_corrected = (input volts - K_e*omega)*K_m/R_a, the torque the '
          'command actually applies (Friedland & Park).',
          choices=('command', 'back_emf_corrected')),
    _f('velocity_deadband', 0.01, 'rad/s', 'sign(omega) = 0 for |omega| <= this (rotor '
       'shaft velocity from the encoder estimate).', low=0.0),
    _f('dither.amplitude', 0.0, 'V', 'Amplitude A of a dither added to the drive command, '
       'A w(f t_k) at the tick\'s sim time t_k (0: none); added whether or not the '
       'compensation is enabled.', low=0.0),
    _f('dither.frequency', 50.0, 'Hz', 'Dither frequency f; with an amplitude, below the '
       'loop\'s Nyquist rate rate_hz / 2.', low=0.0, low_open=True),
    Param('dither.shape', str, 'sine', '', 'Dither waveform w: sine sin(2 pi x) or a '
          'triangle of the same phase and peak.', choices=('sine', 'triangle')),
    _f('dead_zone_inverse.half_width', 0.0, 'V', 'Inverse of a drive dead zone of this half '
       'width (0: none), the last stage of the drive command: u + half_width sign(u) (u = 0 '
       'stays 0).', low=0.0),
    _f('dead_zone_inverse.band', 0.0, 'V', 'Smoothing of the inverse: within +-band of 0 '
       'the jump is a straight line through 0 (0: the exact inverse, a jump at 0).',
       low=0.0),
    *(replace(p, shares=p.name, description=f'{p.description[:-1]} the compensator assumes '
              f'(experiment and the launch file: the plant\'s, unless set here).')
      for p in (_R, _KM, _KE, _GR)),
)

_EXPERIMENT = (
    _f('duration', 3.0, 's', 'Length of the step experiment in sim time.', low=0.0,
       low_open=True),
)

_RECORDER = (
    Param('output', str, '', '', 'Bag directory to write (empty: bags/recording_<UTC time>).',
          read_only=True),
    Param('overwrite', bool, False, '', 'Replace a bag already in output (and the metrics, '
          'figure and run file derived from it); false: refuse it in one line and exit 2.',
          read_only=True),
    Param('compression', str, 'zstd', '', 'MCAP chunk compression.',
          choices=('zstd', 'lz4', 'none'), read_only=True),
    Param('stop_after_ticks', int, 0, 'ticks', 'Close the bag and exit once every loop topic '
          'holds this many distinct ticks (0: record until Ctrl-C).', low=0, read_only=True),
    _b('stop_when_finished', False, 'Close the bag and exit once the plant reports finished '
       '(its duration is over) and no loop message has come for 1 s (real time, where '
       'ticks are not counted; the launch file sets it).'),
    Param('config_file', str, '', '', 'Parameter file of the run, embedded in the bag.',
          read_only=True),
    Param('preset', str, '', '', 'Preset name, embedded in the bag.', read_only=True),
)

#: node name -> its parameters (the common ones first).
SCHEMA: dict[str, tuple[Param, ...]] = {
    PLANT: _COMMON + _PLANT + (_USE_SIM_TIME,),
    ENCODER: _COMMON + _ENCODER + (_USE_SIM_TIME,),
    STEP_REFERENCE: _COMMON + _STEP + (_USE_SIM_TIME,),
    P_CONTROLLER: _COMMON + _P + (_USE_SIM_TIME,),
    LEAD_COMPENSATOR: _COMMON + _LEAD + (_USE_SIM_TIME,),
    FRICTION_COMPENSATOR: _COMMON + _FRICTION_COMP + (_USE_SIM_TIME,),
    EXPERIMENT: _EXPERIMENT,
    RECORDER: _RECORDER + (_USE_SIM_TIME,),
}

#: Parameters that a ``/**:`` section may set for every node.
SHARED_NAMES = frozenset(p.name for p in _COMMON)


def params_of(node: str) -> dict[str, Param]:
    """Return name -> Param for ``node`` (ParameterError for an unknown node)."""
    try:
        return {p.name: p for p in SCHEMA[node]}
    except KeyError as err:
        msg = f'unknown node {node!r}; expected one of {", ".join(SCHEMA)}'
        raise ParameterError(msg) from err


def defaults(node: str) -> dict[str, Value]:
    """Default values of ``node``'s parameters."""
    return {p.name: p.default for p in SCHEMA[node]}


def validate(node: str, name: str, value: Any) -> Value:
    """Validate one value; ParameterError names the parameter, the value and what is allowed."""
    spec = params_of(node).get(name)
    if spec is None:
        raise ParameterError(f'parameter {node}.{name!r} does not exist')
    return spec.validate(value, node=node)


Config = dict[str, dict[str, Value]]


def default_config() -> Config:
    """Every node's default parameters."""
    return {node: defaults(node) for node in SCHEMA}


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Flatten nested YAML mappings to ROS dotted parameter names."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def node_key(key: str) -> str:
    """Schema node of a parameter-file section key (``plant``, ``/plant``, ``/**/plant``)."""
    return key.rstrip('/').rsplit('/', 1)[-1]


def build_config(overrides: Mapping[str, Mapping[str, Any]] | None = None, *,
                 strict: bool = True) -> Config:
    """Defaults updated by per-node ``overrides`` (node -> name -> value), validated.

    The Python form of a configuration (engine helpers, tests): ``'/**'`` applies to every
    node that declares the name; other keys name a node, also as ``/ns/node`` or
    ``/**/node``; an integer is taken for a double.  With ``strict``, names that no node
    declares raise ParameterError.  A compensator's model constants not set for it take the
    plant's values (see :func:`inherit_plant_constants`).  Parameter files go through
    :func:`load_config`, which reads them as ROS does.
    """
    config = default_config()
    explicit: set[tuple[str, str]] = set()
    for node, values in (overrides or {}).items():
        targets = list(SCHEMA) if node == '/**' else [node_key(node)]
        for name, value in flatten(values).items():
            hit = False
            for target in targets:
                spec = params_of(target).get(name)
                if spec is None:
                    continue
                config[target][name] = spec.validate(value, node=target)
                explicit.add((target, name))
                hit = True
            if strict and not hit:
                raise ParameterError(f'parameter {node}.{name!r} does not exist')
    return _finish(config, explicit)


def _finish(config: Config, explicit: set[tuple[str, str]]) -> Config:
    inherit_plant_constants(config, explicit)
    check_shared(config)
    check_combinations(config)
    return config


def plant_quantity(plant: Mapping[str, Value], quantity: str) -> float:
    """The plant's value of a shared model constant: a plant parameter, or ``inertia``
    J = J_m + J_s / I^2 [kg*m^2] (eq. 1)."""
    if quantity == 'inertia':
        return plant['rotor_inertia'] + plant['load_inertia'] / plant['gear_ratio'] ** 2
    return plant[quantity]


def inherit_plant_constants(config: Config, explicit: Collection[tuple[str, str]]) -> None:
    """Give every model constant of a compensator (``Param.shares``) the plant's value,
    unless ``explicit`` holds (node, name): set for that node itself (in place)."""
    for node, specs in SCHEMA.items():
        for spec in specs:
            if spec.shares and (node, spec.name) not in explicit:
                config[node][spec.name] = float(plant_quantity(config[PLANT], spec.shares))


def model_mismatches(config: Config) -> list[str]:
    """The compensators' model constants that differ from the plant's (a deliberate model
    mismatch: set for the compensator itself), as ``node.name = value (plant: value)``."""
    out = []
    for node, specs in SCHEMA.items():
        for spec in specs:
            if not spec.shares:
                continue
            mine, plants = config[node][spec.name], plant_quantity(config[PLANT], spec.shares)
            if not math.isclose(mine, plants, rel_tol=1e-12, abs_tol=0.0):
                out.append(f'{node}.{spec.name} = {mine:.6g} (plant: {plants:.6g})')
    return out


def check_shared(config: Config) -> None:
    """ParameterError unless every node that declares a shared parameter (``rate_hz``,
    ``mode``, ``joint_name``) has the same value: a plant at 500 Hz with blocks that
    compute for 1 kHz would run, silently wrong."""
    for name in sorted(SHARED_NAMES):
        by_value: dict[Value, list[str]] = {}
        for node, values in config.items():
            if name in values:
                by_value.setdefault(values[name], []).append(node)
        if len(by_value) > 1:
            groups = '; '.join(f'{value!r} for {", ".join(nodes)}'
                               for value, nodes in by_value.items())
            raise ParameterError(f'parameter {name!r} differs between nodes ({groups}); it '
                                 f"must be the same for every node: set it under '/**'")


def check_combinations(config: Config) -> None:
    """ParameterError for values that are each allowed but make no sense together."""
    for node, values in config.items():
        check_node(node, values)


def check_node(node: str, values: Mapping[str, Value]) -> None:
    """ParameterError if one node's values make no sense together (each node checks its own
    at start-up and on every change)."""
    if node == PLANT and values.get('use_sim_time') and values.get('mode') == 'realtime':
        raise ParameterError(PLANT_SIM_TIME_REALTIME)
    if (node == FRICTION_COMPENSATOR and 'dither.frequency' in values and 'rate_hz' in values
            and values.get('dither.amplitude', 1.0)
            and values['dither.frequency'] >= values['rate_hz'] / 2):
        raise ParameterError(
            f"parameter 'friction_compensator.dither.frequency': "
            f"{format_value(values['dither.frequency'])} is not allowed with rate_hz "
            f"{format_value(values['rate_hz'])}; expected below the Nyquist rate "
            f"{format_value(values['rate_hz'] / 2)} [Hz]")
    if node == PLANT and 'disturbance.file' in values and (
            values.get('disturbance.signal') == 'csv' or values['disturbance.file']):
        from servo_sim.core.blocks import read_trajectory   # blocks imports this module
        read_trajectory(str(values['disturbance.file']), parameter='plant.disturbance.file',
                        signal='plant.disturbance.signal')
    if node == STEP_REFERENCE and 'trajectory_file' in values and (
            values.get('signal') == 'csv' or values['trajectory_file']):
        from servo_sim.core.blocks import read_trajectory   # blocks imports this module
        read_trajectory(str(values.get('trajectory_file', '')))


#: Why the plant refuses use_sim_time true in real time (its start-up error and the runner's).
PLANT_SIM_TIME_REALTIME = (
    "parameter 'plant.use_sim_time': true is not allowed with mode 'realtime': the plant "
    'then runs on the wall clock and nobody publishes /clock; use mode lockstep (the plant '
    'publishes /clock) or use_sim_time false')


@dataclass(frozen=True)
class FileConfig:
    """A parameter file read for the graph's nodes: the validated ``config``, the ``notes``
    about entries no node of the graph uses (a node ignores them too) and the ``explicit``
    (node, name) pairs the file sets."""

    config: Config
    notes: tuple[str, ...]
    explicit: frozenset[tuple[str, str]]


def read_config(path: str | Path, *, namespace: str = '') -> FileConfig:
    """Validated configuration of the graph's nodes (``/namespace/node``) from a ROS 2
    parameter file, read exactly as a node started with ``--params-file`` reads it
    (:mod:`servo_sim.paramfile`): the same spellings, the same types (an integer for a
    double is refused, as the node refuses it), the same sections.  ParameterError names
    the file, the line and the value as written."""
    return config_from_file(paramfile.read(path), where=str(path), namespace=namespace)


def config_from_file(pfile: paramfile.ParamsFile, *, where: str,
                     namespace: str = '') -> FileConfig:
    """:func:`read_config` of a parsed file (``where`` names it in messages)."""
    path = where
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    config = default_config()
    explicit: set[tuple[str, str]] = set()
    used: set[tuple[str, str]] = set()
    for node in SCHEMA:
        specs = params_of(node)
        for section in pfile.matches(f'{ns}/{node}'):
            for name, entry in pfile.sections[section].items():
                spec = specs.get(name)
                if spec is None:
                    continue
                used.add((section, name))
                try:
                    config[node][name] = spec.validate(entry.value, node=node, ros_typed=True,
                                                       text=entry.text)
                except ParameterError as err:
                    raise ParameterError(f'{path}:{entry.line}: {err}') from err
                explicit.add((node, name))
    notes = []
    for section, values in pfile.sections.items():
        if not any(section_matches(section, f'{ns}/{node}') for node in SCHEMA):
            if values:
                notes.append(f'{path}: section {section!r} matches no node of the graph '
                             f'(namespace {ns or "/"}; ignored)')
            continue
        notes.extend(f'{path}:{entry.line}: no node of the graph declares {name!r} '
                     f'(section {section!r}; ignored, as a node ignores it)'
                     for name, entry in values.items() if (section, name) not in used)
    try:
        config = _finish(config, explicit)
    except ParameterError as err:
        raise ParameterError(f'{path}: {err}') from err
    return FileConfig(config, tuple(notes), frozenset(explicit))


def load_config(path: str | Path, *, namespace: str = '') -> Config:
    """Validated configuration from a ROS 2 parameter file (see :func:`read_config`;
    unset parameters: defaults)."""
    return read_config(path, namespace=namespace).config


def tick_ns(rate_hz: float) -> int:
    """Tick period Ts = round(1e9 / rate_hz) [ns]."""
    return round(1e9 / rate_hz)


def seconds_to_ns(seconds: float) -> int:
    """Seconds to integer nanoseconds (rounded)."""
    return round(seconds * 1e9)


def markdown_table(nodes: Iterable[str] = tuple(SCHEMA)) -> str:
    """The parameter table of docs/parameters.md, generated from the schema."""
    lines = ['| node | parameter | type | default | unit | allowed | description |',
             '|---|---|---|---|---|---|---|']
    seen: set[str] = set()
    for node in nodes:
        for p in SCHEMA[node]:
            where = node
            if p.name in SHARED_NAMES or p.owner == 'rclpy':
                if p.name in seen:
                    continue
                seen.add(p.name)
                where = 'all' if p.owner != 'rclpy' else 'all (rclpy)'
            ro = ' (read-only)' if p.read_only else ''
            lines.append(f'| {where} | `{p.name}` | {p.ros_type} | {p.shown_default} | '
                         f'{p.unit_text} | {p.allowed}{ro} | {p.description} |')
    return '\n'.join(lines)


def help_text(node: str) -> str:
    """``node``'s parameters for its ``--help``: name, type, default, unit, allowed values,
    description (the parameter table's rows of that node)."""
    lines = []
    for p in SCHEMA[node]:
        unit = f' {p.unit_text}' if p.unit_text else ''
        ro = ', read-only' if p.read_only else ''
        lines.append(f'  {p.name} ({p.ros_type}, default {p.shown_default}{unit}; '
                     f'{p.allowed}{ro})')
        lines.extend(textwrap.wrap(p.description, 95, initial_indent=' ' * 6,
                                   subsequent_indent=' ' * 6))
    return '\n'.join(lines)


README_BEGIN = ('<!-- PARAMETERS:BEGIN (generated by: python -m servo_sim.params --readme '
                'docs/parameters.md) -->')
README_END = '<!-- PARAMETERS:END -->'


def update_readme(path: str | Path) -> bool:
    """Rewrite the parameter table between its markers in ``path`` (docs/parameters.md);
    True if it changed."""
    from servo_sim._docs import update_block
    return update_block(path, README_BEGIN, README_END, markdown_table())


if __name__ == '__main__':  # pragma: no cover
    import sys
    if len(sys.argv) == 3 and sys.argv[1] == '--readme':
        update_readme(sys.argv[2])
    else:
        print(markdown_table())
