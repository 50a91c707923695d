"""Base class of the control-path nodes: stamped inputs in, one block call, one message out.

Every loop message is a ``sensor_msgs/JointState`` stamped with its tick's sim time.  Nodes
subscribe with ``raw=True`` and use the hand-written codec of :mod:`servo_sim.core.cdr`
(no rclpy deserialization in the hot path).  In ``lockstep`` a node computes tick t_k once it
holds every input stamped t_k; in ``realtime`` it computes on each trigger message with the
latest value of the other inputs.  A message a node cannot use (not CDR, a missing field,
nan or inf in its arrays, another joint's name, arrays of the wrong length, a stamp far
past the newest tick) is logged, counted in the node's diagnostics and dropped; the node's
state stays as it was.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

from rclpy.node import Node
from sensor_msgs.msg import JointState

from servo_sim.core.cdr import joint_state_decoder, joint_state_encoder, JointStateData
from servo_sim.errors import MessageError
from servo_sim.nodes.runtime import (DropCounts, LOOP_DEPTH, LOOP_QOS, raw_publish,
                                     SchemaParameters, reject, Unannounced)
from servo_sim.params import tick_ns


class TickInputs:
    """Collects the inputs of each tick by stamp (lockstep) or keeps the latest (realtime)."""

    def __init__(self, names: Sequence[str], *, lockstep: bool, trigger: str,
                 horizon_ns: int = 0) -> None:
        self.names = tuple(names)
        self.lockstep = lockstep
        self.trigger = trigger
        self.horizon_ns = horizon_ns  # lockstep: how far past the newest tick a stamp may be
        self._by_stamp: dict[int, dict[str, Any]] = {}
        self._latest: dict[str, Any] = {}
        self.done_ns = -1  # lockstep: the newest tick returned [ns]
        self.restarted = False  # lockstep: tick 0 came again after later ticks (a new run)
        self._again: dict[str, Any] = {}  # lockstep: inputs stamped 0 again, by name
        self.was_old = False  # lockstep: the last put() dropped a tick already returned

    def put(self, name: str, stamp_ns: int, value: Any) -> tuple[Any, ...] | None:
        """Store one input; return all inputs of a tick when it is complete.

        Lockstep: each tick is returned once; a stamp more than ``horizon_ns`` after the
        newest tick returned (when both are set) raises MessageError: it is no tick of this
        run, and taking it would make every later tick look old.  An input stamped at or
        before the newest tick returned is dropped (a tick again: a restarted upstream
        node's transient-local history, a second graph), except tick 0 after later ticks
        once *every* input has brought it again: a new run (a restarted plant,
        ``replay --loop``), which sets ``restarted`` and starts afresh.  An upstream node
        restarted early in a run replays its history from tick 0 on one input only, so the
        run goes on.
        """
        if not self.lockstep:
            self._latest[name] = value
            if name != self.trigger or len(self._latest) < len(self.names):
                return None
            return tuple(map(self._latest.__getitem__, self.names))
        if self.horizon_ns and self.done_ns >= 0 and stamp_ns > self.done_ns + self.horizon_ns:
            raise MessageError(f'stamp {stamp_ns * 1e-9:.6f} s is more than '
                               f'{self.horizon_ns * 1e-9:g} s after the newest tick '
                               f'({self.done_ns * 1e-9:.6f} s): not a tick of this run')
        self.was_old = False
        if stamp_ns <= self.done_ns:
            if stamp_ns != 0 or self.done_ns == 0:
                self.was_old = True
                return None
            again = self._again
            again[name] = value
            if len(again) < len(self.names):
                return None
            self._again = {}
            self._by_stamp.clear()
            self.done_ns = 0
            self.restarted = True
            return tuple(map(again.__getitem__, self.names))
        if len(self.names) == 1:
            self.done_ns = stamp_ns
            return (value,)
        by_stamp = self._by_stamp
        slot = by_stamp.setdefault(stamp_ns, {})
        slot[name] = value
        if len(slot) < len(self.names):
            return None
        del by_stamp[stamp_ns]
        if by_stamp:  # incomplete older ticks (lockstep has one in flight): never complete
            for stamp in [s for s in by_stamp if s < stamp_ns]:
                del by_stamp[stamp]
        self.done_ns = stamp_ns
        if self._again:  # tick 0 again on some inputs only: not a new run
            self._again = {}
        return tuple(map(slot.__getitem__, self.names))


class BlockNode(Node):
    """A node around one block of :mod:`servo_sim.core.blocks`.

    Subclasses set ``schema_node``, ``block_class``, ``inputs`` (topic names, the first is the
    trigger in realtime mode), ``output`` and, unless it is a command (one effort),
    ``output_layout`` (its position, velocity and effort lengths), and implement
    :meth:`compute`; ``encode(stamp_ns, position, velocity, effort)`` serializes the output.
    """

    schema_node = ''
    block_class: type = object
    inputs: tuple[str, ...] = ()
    output = ''
    output_layout = (0, 0, 1)

    def __init__(self, node_name: str | None = None, **kwargs: Any) -> None:
        super().__init__(node_name or self.schema_node, **kwargs)
        self.params = SchemaParameters(self, self.schema_node, on_change=self._set)
        self.block = self.block_class(self.params.values)
        self.joint_names = (self.params.values['joint_name'],)
        n_pos, n_vel, n_eff = self.output_layout
        self.encode = joint_state_encoder(names=self.joint_names, position=n_pos,
                                          velocity=n_vel, effort=n_eff)
        lockstep = self.params.values['mode'] == 'lockstep'
        self.ticks = TickInputs(self.inputs, lockstep=lockstep, trigger=self.inputs[0],
                                horizon_ns=LOOP_DEPTH * tick_ns(self.params.values['rate_hz']))
        self.publisher = self.create_publisher(JointState, self.output, LOOP_QOS)
        self._publish = raw_publish(self.publisher)
        self.subscriptions_ = [
            self.create_subscription(
                JointState, topic,
                partial(self._on_message, topic,
                        joint_state_decoder(finite=True, names=self.joint_names)),
                LOOP_QOS, raw=True)
            for topic in self.inputs]
        self.dropped = DropCounts(self, 'inputs')
        self.received = 0   # input messages so far (Unannounced's sign of activity)
        self.unannounced = Unannounced(self, self.subscriptions_, lambda: self.received)

    def _set(self, name: str, value: Any) -> None:
        self.block.set(name, value)

    def _restart(self) -> None:
        """Tick 0 again (a new run): the block starts from its initial state."""
        self.ticks.restarted = False
        self.block = self.block_class(self.params.values)
        self.get_logger().info('tick 0 again: a new run, the block state starts afresh')

    def _on_message(self, topic: str, decode: Callable[[bytes], JointStateData],
                    data: bytes) -> None:
        """One input message: ``decode`` is the subscription's decoder (it refuses nan and
        inf)."""
        self.received += 1
        try:
            msg = decode(data)
            ready = self.ticks.put(topic, msg.stamp_ns, msg)
            if ready is None:
                if self.ticks.was_old:  # counted, not logged: a restarted node replays 1000
                    self.dropped.add(f'{topic} (old tick)', f'tick {msg.stamp_ns} ns again')
                return
            if self.ticks.restarted:
                self._restart()
            if self.params.pending:
                self.params.apply_pending()
            out = self.compute(msg.stamp_ns, *ready)
        except (MessageError, IndexError) as err:
            reject(self, topic, err)
            return
        if out is not None:   # None: the node answers this tick later itself
            self._publish(out)

    def compute(self, stamp_ns: int, *inputs: JointStateData) -> bytes | None:
        """Return the serialized output message of the tick stamped ``stamp_ns`` [ns] (None:
        the node publishes it later itself)."""
        raise NotImplementedError

    def command(self, stamp_ns: int, volts: float) -> bytes:
        """Serialized command message: effort[0] = ``volts`` [V]."""
        return self.encode(stamp_ns, (), (), (volts,))
