"""Decode a recorded servo loop back into an engine :class:`~servo_sim.core.engine.Trace`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from servo_sim import paramfile
from servo_sim.bag.reader import BagReader
from servo_sim.core.cdr import decode_joint_state
from servo_sim.core.engine import SIGNALS, Trace
from servo_sim.errors import BagError, ParameterError
from servo_sim.params import Config, config_from_file

#: signal -> (topic basename, field, index): where each engine signal is in the bag.
SIGNAL_SOURCES = {
    'reference': ('reference', 'position'),
    'theta_s': ('joint_states', 'position'),
    'omega_s': ('joint_states', 'velocity'),
    'theta_m': ('motor_state', 'position'),
    'omega_m': ('motor_state', 'velocity'),
    'current': ('motor_state', 'effort'),
    'theta_meas': ('measured_joint_states', 'position'),
    'omega_meas': ('measured_joint_states', 'velocity'),
    'u_controller': ('controller_command', 'effort'),
    'u_lead': ('lead_command', 'effort'),
    'u_drive': ('drive_command', 'effort'),
}
LOOP_TOPIC_NAMES = frozenset(topic for topic, _ in SIGNAL_SOURCES.values())
#: the type of every loop topic
JOINT_STATE = 'sensor_msgs/msg/JointState'


def read_trace(path: str | Path, *, namespace: str | None = None,
               strict: bool = True) -> Trace:
    """Per-tick samples of a recorded loop (one row per ``joint_states`` stamp).

    Topics are matched by base name (``/ns/joint_states`` -> ``joint_states``), or under
    ``namespace`` only.  A signal whose topic is missing is NaN.  A tick missing on a
    recorded topic raises BagError (``strict``) or drops that tick (a real-time recording
    whose last commands were not recorded).  Strict or not, the ticks after the last one
    that every recorded loop topic holds are dropped: a recorder stopped mid-tick (killed,
    or interrupted) has the first topics of its last tick only.
    """
    columns: dict[str, dict[int, tuple[float, ...]]] = {}
    with BagReader(path) as reader:
        config = embedded_config(reader.custom_data)
        for msg in reader.messages():
            prefix, _, base = msg.topic.rpartition('/')
            if base not in LOOP_TOPIC_NAMES or (namespace is not None
                                                and prefix != namespace.rstrip('/')):
                continue
            if msg.msgtype != JOINT_STATE:
                raise BagError(f'{path}: topic {msg.topic} holds {msg.msgtype} messages, not '
                               f'{JOINT_STATE}')
            data = decode_joint_state(msg.data)
            row = (data.position, data.velocity, data.effort)
            columns.setdefault(base, {})[data.stamp_ns] = row
    if 'joint_states' not in columns:
        raise BagError(f'{path}: no joint_states topic recorded')
    stamps = set(columns['joint_states'])
    complete = set(stamps)
    for rows in columns.values():
        complete &= set(rows)
    if not strict:
        stamps = complete
    elif complete:
        last = max(complete)
        stamps = {t for t in stamps if t <= last}
    t_ns = np.array(sorted(stamps), dtype=np.int64)
    signals = {}
    fields = {'position': 0, 'velocity': 1, 'effort': 2}
    for name in SIGNALS:
        topic, field = SIGNAL_SOURCES[name]
        rows = columns.get(topic)
        if rows is None:
            signals[name] = np.full(len(t_ns), np.nan)
            continue
        missing = [int(t) for t in t_ns if int(t) not in rows]
        if missing:
            raise BagError(f'{path}: topic {topic} lacks {len(missing)} tick(s), first at '
                           f'{missing[0]} ns')
        index = fields[field]
        try:
            signals[name] = np.array([rows[int(t)][index][0] for t in t_ns])
        except IndexError as err:  # a message without the value (an empty array)
            bad = next(int(t) for t in t_ns if not rows[int(t)][index])
            raise BagError(f'{path}: topic {topic} has no {field} value at {bad} ns') from err
    return Trace(t_ns=t_ns, signals=signals, config=config or {})


def tick_summary(path: str | Path, *, ts_ns: int) -> str:
    """Per loop topic of a bag: messages, distinct stamps and their tick range (for errors).

    ``ts_ns`` is the tick period [ns].  E.g. ``joint_states 1001 messages, 1000 ticks
    0..999`` names a topic that holds a tick twice and lacks tick 1000.
    """
    stamps: dict[str, list[int]] = {}
    with BagReader(path) as reader:
        for msg in reader.messages():
            base = msg.topic.rpartition('/')[2]
            if base in LOOP_TOPIC_NAMES:
                stamps.setdefault(base, []).append(decode_joint_state(msg.data).stamp_ns)
    parts = []
    for topic, values in sorted(stamps.items()):
        ticks = sorted({stamp // ts_ns for stamp in values})
        parts.append(f'{topic} {len(values)} messages, {len(ticks)} ticks '
                     f'{ticks[0]}..{ticks[-1]}')
    return '; '.join(parts) or 'no loop topic'


def embedded_config(custom_data: dict[str, str]) -> Config | None:
    """The full configuration a bag embeds (custom_data ``servo_sim.config``), if any."""
    text = custom_data.get('servo_sim.config', '')
    if not text:
        return None
    try:
        return config_from_file(paramfile.parse(text, source='servo_sim.config'),
                                where='servo_sim.config').config
    except ParameterError as err:
        raise BagError(f'embedded configuration is not a parameter file: {err}') from err
