"""PNG figures of step experiments in the layout of the paper's Figs. 3, 6, 8 and 9.

Pure matplotlib object API (``matplotlib.figure.Figure``, rendered by the Agg canvas): no
pyplot, no display, no global state, so it runs headless and inside tests.  Times on the
x axis in s (sim time of the recording), angles in rad.
"""

from __future__ import annotations

import copy
import math
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from servo_sim.core.blocks import FrictionCompensator
from servo_sim.core.engine import Trace, simulate
from servo_sim.core.metrics import StepInfo
from servo_sim.core.plant import drive_voltage
from servo_sim.params import (FRICTION_COMPENSATOR, LEAD_COMPENSATOR, P_CONTROLLER, PLANT,
                              Config)

#: Figure size of one column [inch]: the response panel, and the row of signal panels
#: under it (drive voltage, current, friction estimate); resolution [dpi].
PANEL_SIZE = (6.4, 4.2)
SIGNALS_HEIGHT = 2.3
DPI = 110
#: comparison figure -> file name (written next to the bags, see servo_sim.cli.report).
COMPARISON_FILES = {
    'fig3': 'fig3_saturation.png',
    'fig6': 'fig6_friction.png',
    'fig8': 'fig8_backlash.png',
    'fig9': 'fig9_full.png',
    'dither': 'dither_friction.png',
    'dead_zone': 'dead_zone.png',
    'encoder': 'encoder_limit_cycle.png',
    'disturbance': 'disturbance.png',
}
#: Per-bag figure file name (inside the bag directory).
RESPONSE_FILE = 'response.png'

#: plant parameters switched off for the "linear (ideal) system" of Fig. 9.
_NONLINEAR_OFF = {'friction.model': 'none', 'backlash.enabled': False,
                  'dead_zone.enabled': False, 'saturation.enabled': False}


class Curve(NamedTuple):
    """One response to draw: its trace and a legend label."""

    trace: Trace
    label: str


def linear_ideal_config(config: Config) -> Config:
    """``config`` with every hard nonlinearity and both compensators switched off.

    Keeps K_P, the motor, gear, load, encoder and step: the paper's "linear (ideal)
    system" of Fig. 9 with the same proportional gain.
    """
    ideal = copy.deepcopy(config)
    ideal[PLANT].update(_NONLINEAR_OFF)
    ideal[LEAD_COMPENSATOR]['enabled'] = False
    ideal[FRICTION_COMPENSATOR]['enabled'] = False
    return ideal


def linear_ideal(trace: Trace) -> Trace | None:
    """Engine run of the linear ideal of a recording (same ticks); None without a config."""
    if not trace.config:
        return None
    return simulate(linear_ideal_config(trace.config), ticks=len(trace) - 1)


def _fmt(value: float, spec: str, unit: str) -> str:
    return 'n/a' if not math.isfinite(value) else f'{format(value, spec)} {unit}'


def metrics_text(info: StepInfo) -> str:
    """Short multi-line summary of step metrics for a figure's text box."""
    return '\n'.join((
        f'rise {_fmt(info.rise_time, ".3f", "s")}',
        f'settling {_fmt(info.settling_time, ".3f", "s")}',
        f'overshoot {_fmt(info.overshoot, ".1f", "%")}',
        f'ss error {_fmt(info.steady_state_error, "+.4f", "rad")}',
    ))


def _axes_response(ax: Any, curves: Sequence[Curve], *, title: str,
                   info: StepInfo | None = None, styles: Sequence[dict] = (),
                   box: str | None = None) -> None:
    """Draw the reference of the first curve and every curve's theta_s on ``ax``."""
    first = curves[0].trace
    ax.plot(first.t, first['reference'], color='black', linestyle='--', linewidth=1.0,
            label=r'reference $\theta_i$')
    for j, curve in enumerate(curves):
        style = dict(styles[j]) if j < len(styles) else {}
        style.setdefault('linewidth', 1.6)
        ax.plot(curve.trace.t, curve.trace['theta_s'], label=curve.label, **style)
    ax.set_xlabel('time t [s]')
    ax.set_ylabel(r'load angle $\theta_s$ [rad]')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.set_xlim(float(first.t[0]), float(first.t[-1]))
    ax.legend(loc='lower right', fontsize='small')
    if info is not None or box:
        # right half, between the settled response (top) and the legend (bottom)
        ax.text(0.97, 0.62, box or metrics_text(info), transform=ax.transAxes, va='top',
                ha='right', multialignment='left', fontsize='small', family='monospace',
                bbox={'boxstyle': 'round', 'facecolor': 'white', 'alpha': 0.8})


def _figure(panels: int) -> tuple[Any, list[Any], list[list[Any]]]:
    """A figure of ``panels`` columns: a response panel on top of each (one shared y axis)
    and under it a row of three signal panels (:func:`_axes_signals`)."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(PANEL_SIZE[0] * panels, PANEL_SIZE[1] + SIGNALS_HEIGHT), dpi=DPI,
                 layout='constrained')
    grid = fig.add_gridspec(2, panels, height_ratios=(PANEL_SIZE[1], SIGNALS_HEIGHT))
    tops: list[Any] = []
    rows: list[list[Any]] = []
    for j in range(panels):
        tops.append(fig.add_subplot(grid[0, j], sharey=tops[0] if tops else None))
        row = grid[1, j].subgridspec(1, 3)
        rows.append([fig.add_subplot(row[0, m], sharex=tops[j]) for m in range(3)])
    return fig, tops, rows


class Signals(NamedTuple):
    """What an engineer looks at next to theta_s, per tick of a trace: the drive command
    and the armature voltage after dead zone and saturation [V], the armature current [A],
    and the adaptive compensator's friction estimate M* [N*m] (None when it is off)."""

    command: np.ndarray
    voltage: np.ndarray
    current: np.ndarray
    estimate: np.ndarray | None


def signals(trace: Trace) -> Signals:
    """:class:`Signals` of a trace.  The voltage is the plant's own drive map
    (:func:`servo_sim.core.plant.drive_voltage`) of the recorded command; M* is what the
    compensator added, (u_drive - u_lead) K_m / R_a with its own motor constants."""
    command = np.asarray(trace['u_drive'], dtype=float)
    plant = trace.config.get(PLANT)
    voltage = (np.array([drive_voltage(float(u), plant) for u in command]) if plant
               else command)
    comp = trace.config.get(FRICTION_COMPENSATOR, {})
    added = command - np.asarray(trace['u_lead'], dtype=float)
    if comp and (comp.get('dither.amplitude') or comp.get('dead_zone_inverse.half_width')):
        block = FrictionCompensator(comp)
        w, band = comp['dead_zone_inverse.half_width'], comp['dead_zone_inverse.band']
        before = command   # the command before the dead-zone inverse
        if w:
            before = np.where(np.abs(command) < band + w, command * band / (band + w),
                              command - w * np.sign(command))
        added = before - np.asarray(trace['u_lead'], dtype=float) - np.array(
            [block.dither(int(t)) for t in trace.t_ns])
    estimate = None
    if comp and (comp.get('enabled') or np.any(np.abs(added) > 1e-12)):
        estimate = added * comp['torque_constant'] / comp['armature_resistance']
    return Signals(command, voltage, np.asarray(trace['current'], dtype=float), estimate)


def _axes_signals(axes: Sequence[Any], curves: Sequence[Curve],
                  styles: Sequence[dict] = ()) -> None:
    """Drive voltage and friction estimate M* of each curve, held over each tick as the
    plant holds them, and the armature current (sampled), on the three ``axes``; the
    drive command before dead zone and saturation in grey where it differs."""
    ax_u, ax_i, ax_m = axes
    drawn_estimate = False
    for j, curve in enumerate(curves):
        style = {'linewidth': 1.0, **(dict(styles[j]) if j < len(styles) else {})}
        style.pop('zorder', None)
        sig = signals(curve.trace)
        t = curve.trace.t
        if j == len(curves) - 1 and np.any(sig.command != sig.voltage):
            ax_u.step(t, sig.command, where='post', color='0.6', linewidth=0.8,
                      label='command')
        ax_u.step(t, sig.voltage, where='post', **style)
        ax_i.plot(t, sig.current, **style)   # a state: sampled, not held
        if sig.estimate is not None:
            ax_m.step(t, sig.estimate, where='post', **style)
            drawn_estimate = True
    plant = curves[-1].trace.config.get(PLANT, {})
    if plant.get('saturation.enabled'):
        limit = plant['saturation.voltage_limit']
        for level in (-limit, limit):
            ax_u.axhline(level, color='tab:red', linestyle=':', linewidth=0.8)
    if not drawn_estimate:
        ax_m.text(0.5, 0.5, 'friction compensator off', transform=ax_m.transAxes,
                  ha='center', va='center', fontsize='small', color='0.4')
    for ax, label in ((ax_u, r'armature $u_a$ [V]'), (ax_i, 'current $i$ [A]'),
                      (ax_m, r'estimate $M^*$ [N$\cdot$m]')):
        ax.set_title(label, fontsize='small')
        ax.set_xlabel('t [s]', fontsize='small')
        ax.tick_params(labelsize='x-small')
        ax.grid(True, alpha=0.3)
    if ax_u.get_legend_handles_labels()[0]:
        ax_u.legend(loc='best', fontsize='x-small')


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format='png')
    return path


def response_figure(trace: Trace, info: StepInfo, *, name: str, path: Path,
                    note: str = '', warn: bool = False, box: str | None = None) -> Path:
    """One experiment: reference and theta_s overlaid, metrics in a text box (``box``
    instead of the step metrics: a tracking run's); ``note`` (the real-time verdict) under
    the plot, in red when ``warn``."""
    fig, (ax,), (row,) = _figure(1)
    curves = [Curve(trace, r'response $\theta_s$')]
    _axes_response(ax, curves, title=f'{name}: {"step response" if box is None else "tracking"}',
                   info=info, box=box)
    _axes_signals(row, curves, ({'color': 'tab:blue'},))
    if note:
        fig.text(0.01, 0.005, textwrap.fill(note, 110), fontsize='x-small', va='bottom',
                 ha='left', color='tab:red' if warn else 'black')
        fig.get_layout_engine().set(rect=(0, 0.08, 1, 0.92))
    return _save(fig, path)


def fig3_saturation(linear: Trace, saturation: Trace, *, path: Path) -> Path:
    """Fig. 3: the saturated response against the linear one, overlaid."""
    limit = saturation.config.get(PLANT, {}).get('saturation.voltage_limit')
    sat_label = 'with saturation' + (rf' ($|u_a| \leq$ {limit:g} V)' if limit else '')
    fig, (ax,), (row,) = _figure(1)
    curves = [Curve(linear, 'linear'), Curve(saturation, sat_label)]
    styles = ({'color': 'tab:blue'}, {'color': 'tab:red'})
    _axes_response(ax, curves, title='Fig. 3 - the effects of saturation', styles=styles)
    _axes_signals(row, curves, styles)
    return _save(fig, path)


def side_by_side(panels: Sequence[tuple[str, Sequence[Curve], StepInfo]], *, title: str,
                 path: Path) -> Path:
    """Compared cases side by side, (a), (b), ...: one panel per (title, curves, metrics).

    The last curve of a panel is the recorded response (solid blue); earlier ones are drawn
    dash-dotted on top of it (e.g. the linear ideal).
    """
    fig, axes, rows = _figure(len(panels))
    for j, (ax, row, (panel_title, curves, info)) in enumerate(zip(axes, rows, panels)):
        styles = [{'color': 'tab:orange', 'linestyle': '-.', 'linewidth': 1.5, 'zorder': 3}
                  for _ in curves[:-1]] + [{'color': 'tab:blue'}]
        _axes_response(ax, curves, title=f'({chr(ord("a") + j)}) {panel_title}', info=info,
                       styles=styles)
        _axes_signals(row, curves, styles)
        if j:
            ax.set_ylabel('')
    fig.suptitle(title)
    return _save(fig, path)


def fig9_full(kp10: Trace, kp30: Trace, infos: tuple[StepInfo, StepInfo], *,
              path: Path) -> Path:
    """Fig. 9 a/b: friction + backlash, both compensated, with the linear ideal overlaid.

    The ideal of each panel is the engine run of that bag's configuration with the
    nonlinearities and compensators off (:func:`linear_ideal`), so it has the same K_P.
    """
    panels = []
    for trace, info in zip((kp10, kp30), infos):
        kp = trace.config.get(P_CONTROLLER, {}).get('kp', float('nan'))
        curves = []
        ideal = linear_ideal(trace)
        if ideal is not None:
            curves.append(Curve(ideal, 'linear (ideal)'))
        curves.append(Curve(trace, 'nonlinear, compensated'))
        panels.append((f'$K_P$ = {kp:g}', curves, info))
    return side_by_side(panels, title='Fig. 9 - linear (ideal) and nonlinear compensated '
                        'system', path=path)
