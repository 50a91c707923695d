"""In-process lockstep loop: the block diagram of Fig. 2 with SPEC §2.3's tick semantics.

At tick k (t_k = k*Ts [ns]) the blocks compute the drive command from the plant state
x(t_k); the plant holds it over [t_k, t_{k+1}).  Samples k = 0..N are recorded (N ticks of
integration, N+1 rows), which is what the node graph publishes on every loop topic.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from servo_sim.core.blocks import (DisturbanceGenerator, Encoder, FrictionCompensator,
                                   LeadCompensator, PController, StepReference)
from servo_sim.core.plant import Plant
from servo_sim.params import (ENCODER, EXPERIMENT, FRICTION_COMPENSATOR, LEAD_COMPENSATOR,
                              P_CONTROLLER, PLANT, STEP_REFERENCE, Config, Value, build_config,
                              seconds_to_ns, tick_ns)

#: Recorded signals, one value per tick (units in the topic table of docs/ros-interface.md).
SIGNALS = ('reference', 'theta_s', 'omega_s', 'theta_m', 'omega_m', 'current', 'theta_meas',
           'omega_meas', 'u_controller', 'u_lead', 'u_drive')


@dataclass(frozen=True)
class Change:
    """Set ``node.name = value`` before tick ``tick`` is computed."""

    tick: int
    node: str
    name: str
    value: Value


@dataclass
class Trace:
    """Per-tick samples: ``t_ns`` [ns] and one array per name of :data:`SIGNALS`."""

    t_ns: np.ndarray
    signals: dict[str, np.ndarray]
    config: Config = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    @property
    def t(self) -> np.ndarray:
        """Sample times [s]."""
        return self.t_ns * 1e-9

    def __len__(self) -> int:
        return len(self.t_ns)


class Loop:
    """The blocks of one servo loop, stepped tick by tick."""

    def __init__(self, config: Config) -> None:
        self.config = config
        self.plant = Plant(config[PLANT])
        self.blocks = {
            ENCODER: Encoder(config[ENCODER]),
            STEP_REFERENCE: StepReference(config[STEP_REFERENCE]),
            P_CONTROLLER: PController(config[P_CONTROLLER]),
            LEAD_COMPENSATOR: LeadCompensator(config[LEAD_COMPENSATOR]),
            FRICTION_COMPENSATOR: FrictionCompensator(config[FRICTION_COMPENSATOR]),
        }
        self.ts_ns = tick_ns(config[PLANT]['rate_hz'])
        #: the plant's generated disturbance moment (plant parameters disturbance.*)
        self.disturbance = DisturbanceGenerator(config[PLANT])

    def set(self, node: str, name: str, value: Value) -> None:
        """Change a parameter of one node (validated)."""
        (self.plant if node == PLANT else self.blocks[node]).set(name, value)
        if node == PLANT and name.startswith('disturbance.'):
            self.disturbance.set(name, value)

    def tick(self, t_ns: int) -> tuple[float, ...]:
        """Compute tick t_ns from the plant's current state; returns one row of SIGNALS."""
        p, b = self.plant, self.blocks
        meas, vel = b[ENCODER].measure(p.theta_s, p.omega_s)
        ref = b[STEP_REFERENCE].value(t_ns)
        u_c = b[P_CONTROLLER].command(ref, meas)
        u_l = b[LEAD_COMPENSATOR].update(u_c)
        u_d = b[FRICTION_COMPENSATOR].update(u_l, vel, t_ns)
        return (ref, p.theta_s, p.omega_s, p.theta_m, p.omega_m, p.i, meas, vel, u_c, u_l, u_d)


def duration_ticks(config: Config, duration: float | None = None) -> int:
    """Number of ticks N for ``duration`` [s] (default: the experiment's duration)."""
    seconds = config[EXPERIMENT]['duration'] if duration is None else duration
    return round(seconds_to_ns(seconds) / tick_ns(config[PLANT]['rate_hz']))


def simulate(config: Config | Mapping[str, Mapping[str, Any]] | None = None, *,
             ticks: int | None = None, duration: float | None = None,
             changes: Iterable[Change] = ()) -> Trace:
    """Run the loop for N ticks (``ticks``, or ``duration`` [s], or the experiment's).

    ``config`` is a full configuration or per-node overrides of the defaults (validated).
    """
    config = build_config(config)
    n = duration_ticks(config, duration) if ticks is None else ticks
    loop = Loop(config)
    pending: dict[int, list[Change]] = {}
    for change in changes:
        pending.setdefault(change.tick, []).append(change)
    ts = loop.ts_ns
    rows = np.empty((n + 1, len(SIGNALS)))
    t_ns = np.arange(n + 1, dtype=np.int64) * ts
    plant = loop.plant
    for k in range(n + 1):
        for change in pending.get(k, ()):
            loop.set(change.node, change.name, change.value)
        row = loop.tick(k * ts)
        rows[k] = row
        if k < n:
            if loop.disturbance.active:
                plant.advance(row[-1], ts, loop.disturbance.value(k * ts))
            else:
                plant.advance(row[-1], ts)
    signals = {name: rows[:, j].copy() for j, name in enumerate(SIGNALS)}
    return Trace(t_ns=t_ns, signals=signals, config=config)
