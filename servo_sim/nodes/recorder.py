"""``recorder`` node: writes the loop's topics to a rosbag2 bag directory (MCAP, Jazzy layout).

Raw subscriptions: the serialized CDR bytes go to the bag as they arrived.  Log time = the
message's sim-time stamp (header stamp; ``/clock``'s clock); ``/parameter_events`` are logged
at the latest tick seen, so a parameter change is recorded with its tick.  The bag embeds the
run's full parameter file (custom_data ``servo_sim.config`` and MCAP metadata ``servo_sim``).
SIGINT/SIGTERM close the bag properly.
"""

from __future__ import annotations

import json
import struct
from struct import error as StructError
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterEvent
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import qos_profile_parameter_events
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from servo_sim.bag.qos import LOOP_QOS as BAG_LOOP_QOS
from servo_sim.bag.qos import QosProfile
from servo_sim.bag.writer import BagWriter
from servo_sim import paramfile
from servo_sim.core.realtime import CUSTOM_DATA_KEY, DIAGNOSTICS_PREFIX
from servo_sim.errors import BagError, ServoSimError
from servo_sim.nodes.runtime import (DropCounts, LATEST_QOS, LOOP_DEPTH, main_for, RECORD_QOS,
                                     reject, SchemaParameters, steady_timer, Unannounced)
from servo_sim.nodes.plant import FINISHED
from servo_sim.params import config_from_file, model_mismatches, RECORDER

#: Loop topics (relative names; /clock absolute) and their types: one message per tick each.
LOOP_TOPICS = (
    ('/clock', Clock, 'rosgraph_msgs/msg/Clock'),
    ('joint_states', JointState, 'sensor_msgs/msg/JointState'),
    ('motor_state', JointState, 'sensor_msgs/msg/JointState'),
    ('reference', JointState, 'sensor_msgs/msg/JointState'),
    ('measured_joint_states', JointState, 'sensor_msgs/msg/JointState'),
    ('controller_command', JointState, 'sensor_msgs/msg/JointState'),
    ('lead_command', JointState, 'sensor_msgs/msg/JointState'),
    ('drive_command', JointState, 'sensor_msgs/msg/JointState'),
)
#: Other recorded topics (not one per tick).
EVENT_TOPICS = (
    ('diagnostics', DiagnosticArray, 'diagnostic_msgs/msg/DiagnosticArray', LATEST_QOS),
    ('disturbance', JointState, 'sensor_msgs/msg/JointState', LATEST_QOS),
    ('/parameter_events', ParameterEvent, 'rcl_interfaces/msg/ParameterEvent',
     qos_profile_parameter_events),
)

_STAMP = struct.Struct('<iI')
_stamp_from = _STAMP.unpack_from
#: How often the recorder looks for a loop topic with a second publisher [s].
_CROWD_CHECK_S = 1.0
#: stop_when_finished: how long the loop must be quiet after the plant finished [s].
FINISH_QUIET_S = 1.0


def stamp_of(data: bytes) -> int:
    """Sim time [ns] of a serialized stamped message (header stamp / Clock, after the CDR
    encapsulation header)."""
    sec, nsec = _stamp_from(data, 4)
    return sec * 1_000_000_000 + nsec


def _plain(value: Any) -> Any:
    """A parameter value as JSON holds it: a byte array (a list of 1-byte ``bytes``) becomes
    a list of ints."""
    if isinstance(value, list) and value and isinstance(value[0], bytes):
        return list(b''.join(value))
    return value


def _mismatch(config_text: str) -> str:
    """The run's deliberate model mismatch (compensator constants that differ from the
    plant's, :func:`servo_sim.params.model_mismatches`), '' for none or no readable run
    file."""
    if not config_text:
        return ''
    try:
        config = config_from_file(paramfile.parse(config_text), where='config_file').config
    except ServoSimError:
        return ''
    return '; '.join(model_mismatches(config))


def _profile(qos: Any) -> QosProfile:
    return QosProfile(history=qos.history.name.lower(), depth=qos.depth,
                      reliability=qos.reliability.name.lower(),
                      durability=qos.durability.name.lower())


class RecorderNode(Node):
    """Records every loop topic; optionally stops after ``stop_after_ticks`` per topic."""

    schema_node = RECORDER

    def __init__(self, node_name: str = RECORDER, *,
                 on_complete: Callable[[], None] | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.on_complete = on_complete or self.context.try_shutdown
        self.params = SchemaParameters(self, RECORDER)
        values = self.params.values
        output = values['output'] or time.strftime('bags/recording_%Y%m%d_%H%M%S',
                                                   time.gmtime())
        config_text = ''
        if values['config_file']:
            try:
                config_text = Path(values['config_file']).read_text()
            except (OSError, UnicodeDecodeError) as err:
                why = err.strerror if isinstance(err, OSError) else f'not UTF-8 text ({err})'
                raise BagError(f'{values["config_file"]}: cannot read config_file: '
                               f'{why}') from err
        info = {'servo_sim.preset': values['preset'], 'servo_sim.config': config_text,
                'servo_sim.model_mismatch': _mismatch(config_text)}
        keep = [values['config_file']] if values['config_file'] else []
        self.writer = BagWriter(Path(output), compression=values['compression'],
                                custom_data=info, metadata={'servo_sim': info},
                                overwrite=values['overwrite'], keep=keep)
        # loop messages not yet written: _drain() runs when _drain_at are queued
        self._queue: list[tuple[int, bytes]] = []
        self._drain_at = 1
        self.stop_after = values['stop_after_ticks']
        self._stop_at = self.stop_after or 2 ** 63  # 0 = record until stopped
        self.last_stamp = 0
        self.changes: list[dict[str, Any]] = []
        #: the newest real-time verdict of the plant's diagnostics (JSON; '' for none)
        self.realtime_verdict = ''
        self._loop_counts: dict[int, int] = {}  # distinct ticks per loop channel
        self._newest: dict[int, int] = {}  # newest counted stamp [ns] per loop channel
        self.repeated: dict[int, int] = {}  # loop messages dropped per channel: a tick again
        self._steps: dict[int, int] = {}  # the tick [ns] of each loop channel, once seen
        self.dropped = DropCounts(self, 'recording')
        self._subs_by_channel: dict[int, Any] = {}
        self._need_publisher: set[int] = set()
        for topic, msg_type, type_name in LOOP_TOPICS:
            channel = self._subscribe(topic, msg_type, type_name, RECORD_QOS, loop=True)
            if topic != '/clock' or self.stop_after:
                self._need_publisher.add(channel)
        for topic, msg_type, type_name, qos in EVENT_TOPICS:
            self._subscribe(topic, msg_type, type_name, qos, loop=False)
        self.unannounced = Unannounced(self, self._subs_by_channel.values(), self._loop_total)
        self.writer.flush()  # the topics reach the file now: a recorder killed early keeps them
        ready_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.ready_pub = self.create_publisher(Bool, '~/ready', ready_qos)
        self._ready_timer = steady_timer(self, 0.02, self._check_ready)
        self._crowded: set[int] = set()
        self._crowd_timer = steady_timer(self, _CROWD_CHECK_S, self._check_crowded)
        self._finished_at = self._quiet_since = 0.0  # monotonic [s]; 0: not finished
        self._loop_seen = 0
        if values['stop_when_finished']:
            self._finish_timer = steady_timer(self, 0.1, self._check_finished)
        self.get_logger().info(f'recording to {self.writer.path}')

    def _check_crowded(self) -> None:
        """Log once per loop topic that has more than one publisher: another graph in this
        ROS domain and namespace, whose messages end up in the bag too."""
        for channel in self._loop_counts:
            sub = self._subs_by_channel[channel]
            count = sub.get_publisher_count()
            if count > 1 and channel not in self._crowded:
                self._crowded.add(channel)
                self.get_logger().error(
                    f'{sub.topic_name} has {count} publishers: another graph runs in this ROS '
                    f'domain and namespace, and its ticks mix into the bag (start one '
                    f'under another namespace or ROS_DOMAIN_ID), or a node was restarted and '
                    f'its old publisher has not expired yet')

    def _check_ready(self) -> None:
        """Publish ``~/ready`` once every loop topic has a matched publisher and every
        publisher the graph shows is matched with us (the runner starts the plant only then,
        so not even tick 0 can be missed).  ``/clock`` needs a publisher only with
        ``stop_after_ticks`` > 0 (the runner's lockstep runs): in real time nobody publishes it.

        Counting only the publishers our graph view shows is not enough: it can lag the
        runner's, and a writer matched after the start may not hand over its backlog.
        """
        for channel in self._loop_counts:
            sub = self._subs_by_channel[channel]
            known = self.count_publishers(sub.topic_name)
            matched = sub.get_publisher_count()
            if matched < known or (matched == 0 and channel in self._need_publisher):
                return
        self._ready_timer.cancel()
        self.ready_pub.publish(Bool(data=True))

    def _subscribe(self, topic: str, msg_type: type, type_name: str, qos: Any, *,
                   loop: bool) -> int:
        """Subscribe raw to ``topic`` and register it in the bag; returns its channel id."""
        name = self.resolve_topic_name(topic)
        # record what the publishers offer (the loop QoS), not the recorder's deeper history
        offered = BAG_LOOP_QOS if qos is RECORD_QOS else _profile(qos)
        channel = self.writer.add_topic(name, type_name, offered_qos_profiles=[offered])
        if loop:
            self._loop_counts[channel] = 0
            self._newest[channel] = -1
            callback = partial(self._on_loop, channel)
        elif msg_type is ParameterEvent:
            callback = partial(self._on_parameter_event, channel)
        elif msg_type is DiagnosticArray:
            callback = partial(self._on_diagnostics, channel)
        else:
            callback = partial(self._on_stamped, channel)
        self._subs_by_channel[channel] = self.create_subscription(msg_type, topic, callback,
                                                                  qos, raw=True)
        return channel

    def _on_loop(self, channel: int, data: bytes) -> None:
        """Queue one loop message; the queue is written and counted in :meth:`_drain`."""
        queue = self._queue
        queue.append((channel, data))
        if len(queue) >= self._drain_at:
            self._drain()

    def _drain(self) -> None:
        """Write the queued loop messages (log time = stamp) and count their ticks.

        The queue is drained before it outgrows the writer's open chunk (a SIGKILL still
        loses at most that chunk) and, with ``stop_after_ticks``, at the first message that
        could complete the run, so the bag closes on exactly that message.
        """
        queue = self._queue
        if self.writer.finished:  # closed: callbacks already queued in the executor arrive
            queue.clear()
            self._drain_at = 1
            return
        if not queue:
            return
        batch = []
        keep = batch.append
        unpack, newest, counts, steps = _stamp_from, self._newest, self._loop_counts, self._steps
        last = self.last_stamp
        for channel, data in queue:
            try:
                sec, nsec = unpack(data, 4)  # stamp_of(data), inlined
            except StructError as err:
                self._reject(channel, err)
                continue
            stamp = sec * 1_000_000_000 + nsec
            if stamp < 0:
                self._reject(channel, BagError(f'negative log time {stamp} ns'))
                continue
            before = newest[channel]
            if stamp <= before:
                # a tick again (a restarted publisher's transient-local history, a second
                # graph): the bag keeps one message per tick and topic, the first
                self._repeated_tick(channel, stamp)
                continue
            step = steps.get(channel)
            if step is not None and stamp - before > LOOP_DEPTH * step:
                self._reject(channel, BagError(
                    f'stamp {stamp * 1e-9:.6f} s is more than {LOOP_DEPTH} ticks after the '
                    f'newest ({before * 1e-9:.6f} s): not a tick of this run'))
                continue
            if step is None and before >= 0:
                steps[channel] = stamp - before   # the tick, from the first two ticks
            keep((channel, data, stamp, stamp))
            if stamp > last:
                last = stamp
            newest[channel] = stamp
            counts[channel] += 1
        queue.clear()
        self.last_stamp = last
        try:
            self.writer.write_many(batch)
        except BagError as err:
            self._write_failed(batch[0][0], err)
        most = max(counts.values())
        if most >= self._stop_at and self.complete():
            self.get_logger().info(f'recorded {self.stop_after} ticks on every loop topic')
            self.close()
            self.on_complete()
            return
        # no loop topic can reach stop_after_ticks in fewer messages than this
        self._drain_at = max(1, min(self.writer.chunk_room, self._stop_at - most))

    def _repeated_tick(self, channel: int, stamp: int) -> None:
        """Count a loop message whose tick the bag already holds (logged once per topic)."""
        count = self.repeated.get(channel, 0)
        self.repeated[channel] = count + 1
        if not count:
            self.get_logger().warning(
                f'{self._subs_by_channel[channel].topic_name}: tick {stamp} ns again (the '
                f'bag holds tick {self._newest[channel]} ns already): a restarted publisher '
                f'replays its history, or a second graph publishes; the bag keeps the first '
                f'message of each tick')

    def repeated_ticks(self) -> dict[str, int]:
        """Loop messages dropped because their tick was recorded already, per topic."""
        return {self._subs_by_channel[c].topic_name: n for c, n in self.repeated.items()}

    def _on_stamped(self, channel: int, data: bytes) -> None:
        self._write_other(channel, data, lambda: stamp_of(data))

    def _on_diagnostics(self, channel: int, data: bytes) -> None:
        """Record a diagnostics message; with ``stop_when_finished`` note when the plant
        reports its run finished."""
        if not self._write_other(channel, data, lambda: stamp_of(data)):
            return
        try:
            statuses = deserialize_message(data, DiagnosticArray).status
        except RuntimeError:  # not CDR: recorded as it came, nothing to learn from it
            return
        loops = [s for s in statuses if s.name.endswith(': servo loop')]
        for status in loops:   # a real-time plant's verdict so far: the bag keeps the last
            verdict = next((v.value for v in status.values
                            if v.key == f'{DIAGNOSTICS_PREFIX}verdict'), None)
            if verdict is not None:
                self.realtime_verdict = verdict
        if not self.params.values['stop_when_finished'] or self._finished_at:
            return
        if any(s.message.startswith(FINISHED) for s in loops):
            self._finished_at = time.monotonic()
            self._loop_seen = self._loop_total()
            self._quiet_since = self._finished_at

    def _loop_total(self) -> int:
        return sum(self._loop_counts.values()) + len(self._queue)

    @property
    def loop_messages(self) -> int:
        """Loop messages received so far (written or queued; a repeated tick not counted)."""
        return self._loop_total()

    def _check_finished(self) -> None:
        """``stop_when_finished``: close once the plant has finished and the loop has been
        quiet for FINISH_QUIET_S (its last outputs trail the plant's last tick)."""
        if not self._finished_at or self.writer.finished:
            return
        now, seen = time.monotonic(), self._loop_total()
        if seen != self._loop_seen:
            self._loop_seen, self._quiet_since = seen, now
        elif now - self._quiet_since >= FINISH_QUIET_S:
            self.get_logger().info('the plant has finished and the loop is quiet: closing the '
                                   'bag')
            self.close()
            self.on_complete()

    def _write_other(self, channel: int, data: bytes, log_time: Callable[[], int]) -> bool:
        """Write a message of a topic that is not a loop topic, after the queued loop
        messages (the bag keeps the order of arrival); False if it was dropped."""
        self._drain()
        if self.writer.finished:
            return False
        try:
            self.writer.write(channel, data, log_time())
        except StructError as err:
            self._reject(channel, err)
            return False
        except BagError as err:
            self._write_failed(channel, err)
            return False
        self._drain_at = 1  # it took room in the open chunk: recount at the next loop message
        return True

    def _write_failed(self, channel: int, err: BagError) -> None:
        """A message the writer refused: dropped (a bad time); if the disk failed (the
        writer ended the bag, see BagWriter), the recorder stops: ``err`` is raised out of
        the executor and the node exits with it (one line, exit 2)."""
        if self.writer.finished:
            raise err
        self._reject(channel, err)

    def _reject(self, channel: int, err: Exception) -> None:
        """A message without a usable stamp (truncated, negative time): log it, drop it."""
        topic = self._subs_by_channel[channel].topic_name
        why = 'too short for a header stamp' if isinstance(err, StructError) else str(err)
        reject(self, topic, ValueError(why))

    def _on_parameter_event(self, channel: int, data: bytes) -> None:
        """Record the event as it came; list its changed parameters for the bag's
        ``servo_sim.parameter_changes`` (an event rclpy cannot decode is recorded, logged
        and left out of that list)."""
        # logged at last_stamp: the newest tick received before the event
        if not self._write_other(channel, data, lambda: self.last_stamp):
            return
        try:
            event = deserialize_message(data, ParameterEvent)
            changes = [{'stamp_ns': self.last_stamp, 'node': event.node,
                        'name': parameter.name,
                        'value': _plain(parameter_value_to_python(parameter.value))}
                       for parameter in event.changed_parameters]
        except RuntimeError as err:  # rclpy's RMWError (not CDR), an unknown value type
            self._reject(channel, ValueError(f'not a usable ParameterEvent: {err}'))
            return
        self.changes.extend(changes)

    def complete(self) -> bool:
        """True once every published loop topic holds ``stop_after_ticks`` distinct ticks.

        A loop topic nobody publishes (``/clock`` in real-time mode) does not count.
        """
        short = [c for c, n in self._loop_counts.items() if n < self.stop_after]
        return all(self._subs_by_channel[c].get_publisher_count() == 0 for c in short)

    def close(self) -> None:
        """Write the queued messages and finish the bag (idempotent)."""
        if not self.writer.finished:
            self._drain()
        if not self.writer.finished:
            if self.changes:
                text = json.dumps(self.changes)
                self.writer.set_custom_data('servo_sim.parameter_changes', text)
                self.writer.add_metadata('servo_sim.parameter_changes', {'changes': text})
            if self.realtime_verdict:
                self.writer.set_custom_data(CUSTOM_DATA_KEY, self.realtime_verdict)
                self.writer.add_metadata(CUSTOM_DATA_KEY, {'verdict': self.realtime_verdict})
            repeated = self.repeated_ticks()
            if repeated:
                text = json.dumps(repeated)
                self.writer.set_custom_data('servo_sim.repeated_ticks', text)
                self.writer.add_metadata('servo_sim.repeated_ticks', {'topics': text})
                self.get_logger().info(f'dropped {sum(repeated.values())} repeated loop '
                                       f'messages: {text}')
            self.writer.finish()

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run servo_sim recorder``."""
    return main_for(RecorderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
