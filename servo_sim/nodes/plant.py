"""``plant`` node: owns sim time, integrates the servo plant between ticks.

lockstep (default): publishes ``/clock``, ``joint_states`` and ``motor_state`` for tick k and
advances to k+1 only when ``drive_command`` stamped t_k has arrived (deterministic).  A
command that does not arrive within ``stall_timeout`` is reported (log + diagnostics).
``hold_at_tick`` = T: advance to T but keep it unpublished until the parameter is set again,
so that changes set meanwhile on any node apply exactly from T (``experiment --set``).

realtime: a deadline-sleep loop in its own thread advances every Ts of wall time with the
latest command (ZOH); late periods are caught up, not skipped, and counted as deadline
misses.  When no command has arrived for ``command_timeout`` the drive's safe state (0 V)
is applied until commands come again (diagnostics WARN meanwhile).  Loop latency = wall
time from publishing tick k to receiving the command stamped t_k.  Both modes publish
``diagnostics`` once a second, and at once when the run ends or a tick is held.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque, OrderedDict
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from servo_sim.core.blocks import DisturbanceGenerator
from servo_sim.core.cdr import (decode_joint_state, encode_clock, joint_state_decoder,
                                joint_state_encoder)
from servo_sim.core.plant import Plant
from servo_sim.core.realtime import DIAGNOSTICS_PREFIX, Limits, Timing, Verdict
from servo_sim.errors import MessageError
from servo_sim.nodes.runtime import (DropCounts, LATEST_QOS, LOOP_QOS, main_for, raw_publish,
                                     SchemaParameters, reject, steady_timer, Unannounced)
from servo_sim.params import PLANT, seconds_to_ns, tick_ns

_HOUSEKEEPING_S = 0.05
#: The diagnostics message of a real-time plant in the drive's safe state (0 V applied).
SAFE_STATE = 'safe state: no drive_command within command_timeout, 0 V applied'
#: The diagnostics message of a plant holding a tick (``hold_at_tick``; value ``tick``).
HELD = 'held: waiting for hold_at_tick to change'
#: The diagnostics message of a plant whose run is over (``duration`` reached).
FINISHED = 'finished'
#: What a real-time plant's diagnostics message adds while real time does not hold (WARN).
NOT_HELD = 'real time not held'
_MATCH_TIMEOUT_S = 5.0
_WINDOW = 5000


class PlantNode(Node):
    """The plant of one joint; see the module docstring for the two modes."""

    schema_node = PLANT

    def __init__(self, node_name: str = PLANT, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.params = SchemaParameters(self, PLANT, on_change=self._set)
        values = self.params.values
        self.plant = Plant(values)
        self.generator = DisturbanceGenerator(values)   # disturbance.* (exact per tick)
        self.ts_ns = tick_ns(values['rate_hz'])
        self.total_ticks = self._ticks_of(values['duration'])
        self.lockstep = values['mode'] == 'lockstep'
        self.names = (values['joint_name'],)
        self._state = joint_state_encoder(names=self.names, position=1, velocity=1)
        self._motor = joint_state_encoder(names=self.names, position=1, velocity=1, effort=1)
        self._decode_command = joint_state_decoder(names=self.names)
        self.k = 0
        self.started = False
        self._start_requested = False
        self._requested_at = 0.0
        self.done = False
        self.held = False  # lockstep: tick k advanced to but kept back (hold_at_tick)
        self._hold_at = values['hold_at_tick']
        self._held_since = 0.0
        self.disturbance = 0.0
        self.latest_command = 0.0
        self.stalled = False
        # whole-run timing of real time and its verdict (servo_sim.core.realtime)
        self.timing = Timing(self.ts_ns, Limits.from_params(values))
        self._final: Verdict | None = None  # the verdict at the run's end (kept)
        # real time: wall time [ns] of the newest command, the safe state (0 V) and how often
        # it was entered; _safe_changed asks the executor thread for diagnostics at once
        self._command_at = 0
        self.safe_state = False
        self.safe_state_entries = 0
        self._safe_changed = False
        # tick -> wall time [ns] of its publish, oldest first
        self._published_at: OrderedDict[int, int] = OrderedDict()
        self._latency_ns: deque[int] = deque(maxlen=_WINDOW)
        self._period_ns: deque[int] = deque(maxlen=_WINDOW)
        self._last_progress = time.monotonic()
        self._last_diag = time.monotonic()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

        # sim time exists only in lockstep; in real time ROS time is wall time
        self.clock_pub = (self.create_publisher(Clock, '/clock', LOOP_QOS) if self.lockstep
                          else None)
        self.state_pub = self.create_publisher(JointState, 'joint_states', LOOP_QOS)
        self.motor_pub = self.create_publisher(JointState, 'motor_state', LOOP_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, 'diagnostics', LATEST_QOS)
        # lockstep publishes from executor callbacks: the raw path; the real-time thread
        # keeps rclpy's checked publish (it may still run while the node is destroyed)
        fast = raw_publish if self.lockstep else (lambda pub: pub.publish)
        self._clock_publish = fast(self.clock_pub) if self.clock_pub is not None else None
        self._state_publish = fast(self.state_pub)
        self._motor_publish = fast(self.motor_pub)
        self.command_sub = self.create_subscription(
            JointState, 'drive_command', self._on_command, LOOP_QOS, raw=True)
        self.disturbance_sub = self.create_subscription(
            JointState, 'disturbance', self._on_disturbance, LATEST_QOS, raw=True)
        self.start_srv = self.create_service(Trigger, '~/start', self._on_start)
        self.dropped = DropCounts(self, 'servo loop', publish=False)  # in our diagnostics
        self._dropped_reported = 0
        # activity: a tick advanced (lockstep) or a command taken (real time)
        self.unannounced = Unannounced(self, [self.command_sub],
                                       lambda: (self.k, self._command_at))
        self.timer = steady_timer(self, _HOUSEKEEPING_S, self._housekeeping)
        self.add_post_set_parameters_callback(self._after_set)
        how = ('once drive_command has a publisher and joint_states a subscriber, or on '
               '~/start' if values['autostart'] else 'on ~/start (autostart false)')
        self.get_logger().info(f'ready: {values["mode"]} at {1e9 / self.ts_ns:g} Hz, '
                               f'starts {how}')

    # -- parameters ----------------------------------------------------------------------
    def _set(self, name: str, value: Any) -> None:
        if name == 'duration':
            self.total_ticks = self._ticks_of(value)
        elif name == 'hold_at_tick':
            self._hold_at = value
            if value and not self.held and (not self.lockstep or value <= self.k):
                why = ('real time holds no tick' if not self.lockstep
                       else f'the plant is at tick {self.k} already')
                self.get_logger().warning(f'hold_at_tick {value} will not hold: {why}')
            if self.held:
                self.held = False
                self.get_logger().info(f'released tick {self.k}')
                self._emit()
        else:
            self.plant.set(name, value)
            if name.startswith('disturbance.'):
                self.generator.set(name, value)

    def _moment(self) -> float:
        """The extra resistant moment over tick k [N*m]: the disturbance topic's latest value
        plus the generated one (disturbance.*) at t_k."""
        if self.generator.active:
            return self.disturbance + self.generator.value(self.k * self.ts_ns)
        return self.disturbance

    def _ticks_of(self, duration: float) -> int:
        """Ticks in ``duration`` [s] of sim time (0: run until stopped)."""
        duration_ns = seconds_to_ns(duration)
        return round(duration_ns / self.ts_ns) if duration_ns else 0

    # -- publishing ----------------------------------------------------------------------
    def _publish_state(self) -> None:
        """Publish tick k: ``/clock`` (lockstep), ``joint_states``, ``motor_state``."""
        stamp = self.k * self.ts_ns
        p = self.plant
        if self._clock_publish is not None:
            self._clock_publish(encode_clock(stamp))
        self._state_publish(self._state(stamp, (p.theta_s,), (p.omega_s,)))
        self._motor_publish(self._motor(stamp, (p.theta_m,), (p.omega_m,), (p.i,)))

    def start(self) -> bool:
        """Publish tick 0 (lockstep) or start the real-time loop; False if already started."""
        if self.started:
            return False
        self.started = True
        self._last_progress = time.monotonic()
        self.get_logger().info(
            f'starting {"lockstep" if self.lockstep else "realtime"} at '
            f'{1e9 / self.ts_ns:g} Hz'
            + (f' for {self.total_ticks} ticks' if self.total_ticks else ''))
        if self.lockstep:
            self._published_at[0] = time.monotonic_ns()
            self._publish_state()
        else:
            self._thread = threading.Thread(target=self._realtime_loop, daemon=True)
            self._thread.start()
        return True

    # -- callbacks -----------------------------------------------------------------------
    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        response.success = not self.started and not self._start_requested
        response.message = 'starting' if response.success else 'already started'
        self.request_start()
        return response

    def request_start(self) -> None:
        """Start once every subscriber the graph shows is matched with our publishers.

        Lockstep does not need this (the loop waits and late joiners get the transient-local
        history), but in real time the plant does not wait for anyone.  After
        ``_MATCH_TIMEOUT_S`` it starts anyway.
        """
        if not self._start_requested:
            self._start_requested = True
            self._requested_at = time.monotonic()
        if self.started:
            return
        unmatched = [pub.topic_name for pub in self._publishers_to_match()
                     if pub.get_subscription_count() < self.count_subscribers(pub.topic_name)]
        if not unmatched:
            self.start()
        elif time.monotonic() - self._requested_at > _MATCH_TIMEOUT_S:
            self.get_logger().warning(f'starting with unmatched subscribers on {unmatched}')
            self.start()

    def _publishers_to_match(self) -> list[Any]:
        pubs = [self.state_pub, self.motor_pub]
        return pubs + [self.clock_pub] if self.clock_pub is not None else pubs

    def _on_disturbance(self, data: bytes) -> None:
        try:
            moment = decode_joint_state(data).effort[0]
            if not math.isfinite(moment):
                raise MessageError(f'effort[0] is {moment}, not a finite moment [N*m]')
        except (MessageError, IndexError) as err:
            reject(self, 'disturbance', err)
            return
        self.disturbance = moment

    def _on_command(self, data: bytes) -> None:
        try:
            msg = self._decode_command(data)
            volts = msg.effort[0]
            if not math.isfinite(volts):
                raise MessageError(f'effort[0] is {volts}, not a finite voltage [V]')
        except (MessageError, IndexError) as err:
            reject(self, 'drive_command', err)
            return
        stamp = msg.stamp_ns
        sent = self._published_at.pop(stamp // self.ts_ns, None)
        if sent is not None:
            latency = time.monotonic_ns() - sent
            self._latency_ns.append(latency)
            if not self.lockstep:
                self.timing.latency(latency)
        if not self.lockstep:
            self.latest_command = volts
            self._command_at = time.monotonic_ns()
            return
        if stamp != self.k * self.ts_ns:
            if self.started:   # counted, not logged: a restarted node replays its history
                if stamp < self.k * self.ts_ns:
                    self.dropped.add('drive_command (old tick)', f'tick {stamp} ns again')
                else:
                    self.dropped.add('drive_command', f'stamp {stamp} ns is not tick {self.k}')
            return
        if not self.started or self.done or self.held:
            return
        if self.stalled:
            self.stalled = False
            self.get_logger().info(f'resumed at tick {self.k}')
        if self.params.pending:  # accepted, not yet applied
            self.params.apply_pending()
        if self._past_end():
            return  # a shorter duration, set at run time: no tick past it
        self.plant.advance(volts, self.ts_ns, self._moment())
        self.k += 1
        if self.k == self._hold_at:
            self._hold()
        else:
            self._emit()

    def _emit(self) -> None:
        """Publish tick k (just advanced to) and account for it (lockstep)."""
        self._published_at[self.k] = time.monotonic_ns()
        self._publish_state()
        self._last_progress = time.monotonic()
        self._past_end()

    def _past_end(self) -> bool:
        """True once tick k is the last of ``duration``; finishes the run (once)."""
        if not (self.total_ticks and self.k >= self.total_ticks):
            return False
        if not self.done:
            self._finish()
        return True

    def _hold(self) -> None:
        """Keep tick k unpublished until ``hold_at_tick`` is set again: parameters set
        meanwhile, on any node, apply exactly from tick k (the loop computes nothing
        without it)."""
        self.held = True
        self._held_since = time.monotonic()
        self.get_logger().info(f'holding tick {self.k} until hold_at_tick is set again')
        self._publish_diagnostics()

    def _after_set(self, parameters: list[Any]) -> None:
        """Between ticks, a change counts at once: before the start (``autostart`` too) and
        while a tick is held (a new ``hold_at_tick`` releases it)."""
        if not self.started or self.held:  # held: lockstep only (no real-time thread)
            self.params.apply_pending()

    def _finish(self) -> None:
        """Log and publish the final diagnostics, right after the last tick's state (so a
        recorder that closes on the last loop message still gets them)."""
        self.done = True
        self.get_logger().info(f'finished {self.k} ticks ({self.k * self.ts_ns * 1e-9:g} s)')
        if not self.lockstep:
            verdict = self._final = self.verdict()
            log = self.get_logger()
            (log.info if verdict.held else log.warning)(verdict.summary())
        self._publish_diagnostics()

    def _housekeeping(self) -> None:
        now = time.monotonic()
        if not self.started:
            if self._start_requested:
                self.request_start()
            elif (self.params.values['autostart']
                    and self.command_sub.get_publisher_count() > 0
                    and self.state_pub.get_subscription_count() > 0):
                self.request_start()
            return
        if self.held:
            if now - self._held_since > self.params.values['stall_timeout']:
                self._held_since = math.inf  # warn once per hold
                self.get_logger().warning(
                    f'holding tick {self.k} for more than {self.params.values["stall_timeout"]:g}'
                    f' s: set hold_at_tick again (0: never hold) to release it')
        elif (self.lockstep and not self.done and not self.stalled
                and now - self._last_progress > self.params.values['stall_timeout']):
            self.stalled = True
            publishers = self.command_sub.get_publisher_count()
            self.get_logger().error(
                f'stalled at tick {self.k}: no drive_command stamped '
                f'{self.k * self.ts_ns * 1e-9:.6f} s for '
                f'{now - self._last_progress:.1f} s (drive_command has {publishers} '
                f'publisher(s))')
        if (now - self._last_diag >= 1.0 or self._safe_changed
                or (self.dropped.total and not self._dropped_reported)):
            self._safe_changed = False
            self._publish_diagnostics()

    # -- real time -----------------------------------------------------------------------
    def _realtime_loop(self) -> None:
        self._raise_priority()
        period = self.ts_ns
        clock = time.monotonic_ns
        next_deadline = clock() + period
        last = clock()
        self._command_at = max(self._command_at, last)  # the graph has a timeout from now
        self._publish_state()
        while not self._stop.is_set():
            delay = next_deadline - clock()
            if delay > 0:
                time.sleep(delay * 1e-9)
            now = clock()
            self.timing.period(now, next_deadline, last)
            self._period_ns.append(now - last)
            last = now
            self.params.apply_pending()
            if self._past_end():
                break  # a shorter duration, set at run time
            self.plant.advance(self._command(now), period, self._moment())
            self.k += 1
            self._published_at[self.k] = clock()
            if len(self._published_at) > _WINDOW:
                # one C call: the executor thread pops answered ticks meanwhile
                self._published_at.popitem(last=False)
            self._publish_state()
            next_deadline += period
            if self._past_end():
                break  # finished from this thread: before the loop's last outputs arrive

    def _raise_priority(self) -> bool:
        """``realtime.priority`` > 0: this (the deadline loop's) thread to SCHED_FIFO at that
        priority; refused (no capability): one warning, normal scheduling.  True if raised."""
        priority = self.params.values['realtime.priority']
        if not priority:
            return False
        try:   # pid 0: the calling thread (Linux)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as err:
            why = getattr(err, 'strerror', None) or str(err)
            self.get_logger().warning(
                f'realtime.priority {priority}: SCHED_FIFO refused ({why}); the deadline loop '
                f'runs at normal priority (it needs CAP_SYS_NICE or an rtprio limit)')
            return False
        self.get_logger().info(f'deadline loop at SCHED_FIFO priority {priority}')
        return True

    def _command(self, now_ns: int) -> float:
        """The command [V] of this period: the latest, or the safe state's 0 V once none has
        arrived for ``command_timeout`` (entering and leaving it is logged once each)."""
        timeout = self.params.values['command_timeout']
        silent_s = (now_ns - self._command_at) * 1e-9
        if timeout > 0.0 and silent_s > timeout:
            if not self.safe_state:
                self.safe_state = True
                self.safe_state_entries += 1
                self._safe_changed = True
                self.get_logger().warning(
                    f'safe state at tick {self.k}: no drive_command for {silent_s:.3f} s '
                    f'(command_timeout {timeout:g} s): applying 0 V until commands come again')
            return 0.0
        if self.safe_state:
            self.safe_state = False
            self._safe_changed = True
            self.get_logger().info(f'commands are back at tick {self.k}: safe state left')
        return self.latest_command

    @property
    def deadline_misses(self) -> int:
        """Periods started more than one period after their deadline (real time)."""
        return self.timing.late_periods

    def verdict(self) -> Verdict:
        """Real time held so far (the whole run once it has finished)?  See
        :mod:`servo_sim.core.realtime`."""
        if self._final is not None:
            return self._final
        return self.timing.verdict(self.k + 1 if self.started else 0)

    def statistics(self) -> dict[str, float]:
        """Real-time figures: deadline misses, period and latency percentiles [us] (of the
        last 5,000 periods and ticks)."""
        out: dict[str, float] = {'tick': float(self.k),
                                 'deadline_misses': float(self.deadline_misses)}
        if not self.lockstep:
            out['safe_state'] = float(self.safe_state)
            out['safe_state_entries'] = float(self.safe_state_entries)
        for name, data in (('period', self._period_ns), ('latency', self._latency_ns)):
            if data:
                # one C-level copy: the other thread may append meanwhile
                arr = np.array(tuple(data), dtype=float) * 1e-3
                out[f'{name}_p50_us'] = float(np.percentile(arr, 50))
                out[f'{name}_p99_us'] = float(np.percentile(arr, 99))
                out[f'{name}_max_us'] = float(arr.max())
        return out

    def _publish_diagnostics(self) -> None:
        self._last_diag = time.monotonic()
        stats = self.statistics()
        verdict = self.verdict() if not self.lockstep and self.started else None
        late = verdict is not None and not verdict.held
        level = (DiagnosticStatus.ERROR if self.stalled else
                 DiagnosticStatus.WARN if self.safe_state or late else DiagnosticStatus.OK)
        message = (HELD if self.held else 'stalled: waiting for drive_command' if self.stalled
                   else FINISHED if self.done else SAFE_STATE if self.safe_state
                   else 'running' if self.started else 'waiting to start')
        status = DiagnosticStatus(
            level=level, name=f'{self.get_name()}: servo loop', hardware_id=self.names[0],
            message=f'{message}; {NOT_HELD}: {"; ".join(verdict.reasons)}'
            if late and message in ('running', FINISHED) else message)
        realtime = [] if verdict is None else [
            KeyValue(key=f'{DIAGNOSTICS_PREFIX}held', value=str(verdict.held).lower()),
            KeyValue(key=f'{DIAGNOSTICS_PREFIX}summary', value=verdict.summary()),
            KeyValue(key=f'{DIAGNOSTICS_PREFIX}verdict', value=verdict.to_json())]
        status.values = [KeyValue(key='mode', value=self.params.values['mode'])] + [
            KeyValue(key=key, value=f'{value:g}') for key, value in stats.items()] + \
            realtime + self.dropped.values() + [
            KeyValue(key=f'unannounced {topic}', value=str(n))
            for topic, n in sorted(self.unannounced.taken.items())]
        self._dropped_reported = self.dropped.total
        msg = DiagnosticArray(status=[status])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.k * self.ts_ns, 10 ** 9)
        self.diag_pub.publish(msg)

    def destroy_node(self) -> None:
        """Stop the real-time thread, then destroy the node."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run servo_sim plant``."""
    return main_for(PlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
