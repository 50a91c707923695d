"""The one place where servo_sim meets rclpy's executor, QoS and parameter machinery.

* :class:`Spinner` drives nodes with rclpy's ``EventsExecutor`` in slices: one
  ``spin_until_future_complete(wake, timeout_sec)`` call runs every callback in C++ until
  ``wake`` completes.  A timer completes it every ``slice_s`` (the call's own timeout is not
  honoured while messages keep arriving), a caller's future or :meth:`Spinner.poke` sooner.
  In the rclpy 7.1.6 wheels ``EventsExecutor.spin()`` busy-loops, ignores signals and drops
  inter-process messages; ``spin_once`` works but returns to Python after every callback
  (~7 us of loop overhead per message).  :func:`spin` is the node processes' loop.
* :class:`SchemaParameters` declares a node's parameters from :mod:`servo_sim.params` with
  descriptors, validates every change with the schema (a refused change keeps the old value)
  and queues accepted changes so they take effect at the node's next tick.
* :func:`main_for` is the shared ``main()``: a bad start-up parameter exits 2 with one line.
"""

from __future__ import annotations

import faulthandler
import gc
import re
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from servo_sim._startup import interrupted
from servo_sim.errors import one_line, ParameterError, ServiceTimeout, ServoSimError
from servo_sim.bag.qos import LOOP_QOS as _BAG_LOOP_QOS
from servo_sim.params import check_node, help_text, Param, Value, params_of

LOOP_DEPTH = _BAG_LOOP_QOS.depth

#: QoS of every loop topic: reliable, transient-local (late joiners get the start of the
#: run), keep-last 1000 (1 s at 1 kHz of slack for a slow subscriber); the rclpy form of
#: servo_sim.bag.qos.LOOP_QOS (what bags record as offered).
LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LOOP_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: QoS of the recorder's loop subscriptions: compatible with LOOP_QOS, with a reader history
#: deep enough (100 s at 1 kHz) that a recorder lagging behind the loop loses nothing (the
#: middleware acknowledges samples into this history before the recorder takes them).
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100_000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: QoS of latest-value inputs (disturbance) and diagnostics.
LATEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)

_ROS_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
              float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}

SPIN_TIMEOUT_S = 0.1
#: rclpy's InvalidParameterTypeException text: the value and the type it was given
_WRONG_TYPE = re.compile(r"to '(?P<value>.*)' of type '(?P<type>[A-Z_]+)'")


def descriptor(param: Param) -> ParameterDescriptor:
    """ROS parameter descriptor of a schema entry: unit in the description, what is allowed
    in ``additional_constraints``, and a closed numeric interval also as
    ``floating_point_range`` / ``integer_range`` (``ros2 param describe`` prints it,
    rqt_reconfigure draws a slider, rclpy refuses values outside it)."""
    unit = f' [{param.unit_text}]' if param.unit_text else ''
    out = ParameterDescriptor(
        name=param.name, type=_ROS_TYPES[param.type],
        description=param.description + unit,
        additional_constraints=f'{param.allowed}{unit}', read_only=param.read_only)
    bounds = param.closed_range
    if bounds is not None and param.type is float:
        out.floating_point_range = [FloatingPointRange(
            from_value=float(bounds[0]), to_value=float(bounds[1]), step=0.0)]
    elif bounds is not None:
        out.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]),
                                          step=1)]
    return out


class SchemaParameters:
    """Declares ``schema_node``'s parameters on ``node`` and validates changes.

    ``values`` holds the current values (use_sim_time too, which rclpy declares itself);
    accepted run-time changes are queued and applied by :meth:`apply_pending` (call it at
    the start of every tick) through ``on_change``.  A start-up value the schema refuses
    (from ``--params-file`` or ``-p``, typed as rcl read it) raises ParameterError with the
    schema's one line; a refused run-time change is logged as a WARN (the node is fine)
    and answered with the same line as the reason.
    """

    def __init__(self, node: Node, schema_node: str,
                 on_change: Callable[[str, Value], None] | None = None) -> None:
        self._node = node
        self._schema_node = schema_node
        self._specs = params_of(schema_node)
        self.pending: deque[tuple[str, Value]] = deque()
        """Accepted changes not applied yet (empty: nothing to apply)."""
        self._on_change = on_change
        self._started = False
        self.values: dict[str, Value] = {}
        node.add_pre_set_parameters_callback(self._warn)
        node.add_on_set_parameters_callback(self._validate)
        # what --params-file and -p give this node (rclpy's own table; absent elsewhere)
        overrides = getattr(node, '_parameter_overrides', {})
        name = node.get_name()
        for spec in self._specs.values():
            if spec.name in overrides:
                spec.validate(overrides[spec.name].value, node=name, ros_typed=True)
            if spec.owner != 'servo_sim':
                continue  # declared by rclpy (use_sim_time)
            try:
                node.declare_parameter(spec.name, spec.default, descriptor(spec))
            except ParameterError:
                raise
            except Exception as err:  # rclpy's type/value exceptions carry a long text
                raise ParameterError(_first_line(err, spec, name)) from err
        self.values = {name: node.get_parameter(name).value for name in self._specs}
        check_node(schema_node, self.values)
        self.pending.clear()
        self._started = True

    def _refusal(self, parameters: Sequence[rclpy.Parameter]) -> str:
        """Why the schema refuses this change ('' if it accepts it), checked together with
        the changes accepted but not applied yet (they apply at the next tick)."""
        values = dict(self.values)
        values.update(self.pending)
        for parameter in parameters:
            spec = self._specs.get(parameter.name)
            if spec is None:
                continue  # another rclpy-owned parameter
            if spec.read_only and self._started:
                return (f'parameter {self._node.get_name()}.{spec.name!r} is read-only: set '
                        f'it at start-up (--params-file or -p)')
            try:
                values[spec.name] = spec.validate(parameter.value, node=self._node.get_name(),
                                                  ros_typed=True)
            except ParameterError as err:
                return str(err)
        try:
            check_node(self._schema_node, values)
        except ParameterError as err:
            return str(err)
        return ''

    def _warn(self, parameters: list[rclpy.Parameter]) -> list[rclpy.Parameter]:
        """Pre-set callback: log a refused run-time change as a WARN, whoever refuses it
        (rclpy's type and range checks run before :meth:`_validate`)."""
        if self._started:
            reason = self._refusal(parameters)
            if reason:
                self._node.get_logger().warning(f'refused: {reason}')
        return parameters

    def _validate(self, parameters: Sequence[rclpy.Parameter]) -> SetParametersResult:
        reason = self._refusal(parameters)
        if reason:
            if not self._started:
                raise ParameterError(reason)
            return SetParametersResult(successful=False, reason=reason)
        if self._started:
            self.pending.extend(
                (p.name, self._specs[p.name].validate(p.value, ros_typed=True))
                for p in parameters if p.name in self._specs)
        return SetParametersResult(successful=True)

    def apply_pending(self) -> bool:
        """Apply queued changes (at a tick boundary); True if any was applied."""
        applied = False
        while self.pending:
            name, value = self.pending.popleft()
            self.values[name] = value
            if self._on_change is not None:
                self._on_change(name, value)
            applied = True
        return applied


def _first_line(err: Exception, spec: Param, node: str) -> str:
    """rclpy's refusal of a start-up value as our one line: parameter, value, allowed."""
    where = f'{node}.{spec.name}'
    unit = f' [{spec.unit}]' if spec.unit else ''
    wrong_type = _WRONG_TYPE.search(str(err))
    if wrong_type:  # InvalidParameterTypeException: "... to '1' of type 'INTEGER', ..."
        value, kind = wrong_type['value'], wrong_type['type'].lower()
        hint = ''
        if kind == 'integer' and spec.type is float:
            # suggest the double only where it would be accepted (rate_hz:=0 is out of range)
            try:
                spec.validate(float(value))
                hint = f' (write {value}.0: ROS reads {value} as an integer)'
            except (ParameterError, ValueError):
                hint = f' (and a double: ROS reads {value} as an integer)'
        return (f'parameter {where!r}: {value} ({kind}) is not allowed; expected '
                f'{spec.allowed}{unit}{hint}')
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return f'parameter {where!r}: {text}; expected {spec.allowed}{unit}'


def reject(node: Node, topic: str, err: Exception) -> None:
    """Log (throttled) and drop a message a node cannot use; the node keeps running.  A
    node with a ``dropped`` :class:`DropCounts` counts it there (its diagnostics)."""
    why = 'a value it needs is missing' if isinstance(err, IndexError) else str(err)
    node.get_logger().error(f'ignored a message on {topic}: {why}', throttle_duration_sec=1.0)
    counts = getattr(node, 'dropped', None)
    if isinstance(counts, DropCounts):
        counts.add(topic, why)


class DropCounts:
    """Messages a node dropped, per topic, reported on ``diagnostics``
    (``diagnostic_msgs/DiagnosticArray``, status ``<node>: <what>``, WARN, one value per
    topic and the last reason) at the first drop and then at most once a second while the
    counts grow.  A node that publishes its own diagnostics (the plant) passes
    ``publish=False`` and reports :meth:`values` in them."""

    def __init__(self, node: Node, what: str, *, publish: bool = True) -> None:
        self.node = node
        self.what = what
        self.counts: dict[str, int] = {}
        self.last = ''
        self._reported = 0
        self._pub = node.create_publisher(DiagnosticArray, 'diagnostics', LATEST_QOS) \
            if publish else None
        self._timer = steady_timer(node, 1.0, self.report) if publish else None

    @property
    def total(self) -> int:
        """Messages dropped so far."""
        return sum(self.counts.values())

    def add(self, topic: str, why: str) -> None:
        """Count one dropped message on ``topic`` and why; report the first at once."""
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.last = f'{topic}: {why}'
        if self._reported == 0 and self._pub is not None:
            self.report()

    def values(self) -> list[KeyValue]:
        """``dropped <topic>`` counts and ``last dropped`` (empty before the first drop)."""
        if not self.counts:
            return []
        return [KeyValue(key=f'dropped {topic}', value=str(n))
                for topic, n in sorted(self.counts.items())] + [
            KeyValue(key='last dropped', value=self.last)]

    def report(self) -> None:
        """Publish the counts if they grew since the last report."""
        total = self.total
        if self._pub is None or total == self._reported:
            return
        self._reported = total
        status = DiagnosticStatus(level=DiagnosticStatus.WARN,
                                  name=f'{self.node.get_name()}: {self.what}',
                                  message=f'dropped {total} message(s)',
                                  values=self.values())
        self._pub.publish(DiagnosticArray(status=[status]))


def _take(entity: Any, take: Callable[[Any], tuple]) -> tuple:
    """``take(handle)`` under ``entity``'s handle; (None, None) once it is destroyed."""
    try:
        handle = entity.handle
        with handle:
            return take(handle)
    except InvalidHandle:
        return (None, None)


def take_response(client: Any) -> bool:
    """Take one waiting response of ``client`` and complete its request's future, as the
    executor does for a response event; False if none waits (or the client is gone)."""
    header, response = _take(client, lambda h: h.take_response(client.srv_type.Response))
    if header is None:
        return False
    try:
        future = client.get_pending_request(header.request_id.sequence_number)
    except KeyError:   # cancelled meanwhile
        return True
    if not future.done():
        future.set_result(response)
    return True


def take_request(service: Any) -> bool:
    """Take one waiting request of ``service``, answer it with the service's callback, as the
    executor does for a request event; False if none waits (or the service is gone)."""
    request, header = _take(service,
                            lambda h: h.service_take_request(service.srv_type.Request))
    if header is None:
        return False
    service.send_response(service.callback(request, service.srv_type.Response()), header)
    return True


class Unannounced:
    """Takes what waits in a node's readers with no executor event for it.

    rclpy's EventsExecutor takes, per new-data event of the middleware, as many messages
    (requests, responses) as that event counted.  Now and then (several graphs at once, a
    loaded machine) a message stays in a reader with no event left for it: seen as a
    lockstep stall, the plant waiting for a ``drive_command`` that the recorder of the same
    graph had received, and as a parameter service that never answers.  In lockstep
    nothing else arrives until that message is used, so nothing would ever take it.  Once
    ``idle_s`` [s] have passed with ``activity()`` unchanged (the node's own count of what it
    received or did: no wrapper in the per-message path), this takes what waits in
    ``subscriptions`` and hands it to the subscription's own callback, in the reader's order,
    and answers the requests and completes the responses that wait for the node's services
    and clients.  ``taken`` counts them per topic or service (a WARN line for each poll that
    found some).
    """

    def __init__(self, node: Node, subscriptions: Iterable[Any], activity: Callable[[], Any],
                 *, idle_s: float = 0.05) -> None:
        self._node = node
        self._subs = list(subscriptions)
        self._activity = activity
        self.taken: dict[str, int] = {}
        self._seen: Any = object()   # activity() at the last poll (never equal at first)
        self._idle_s = idle_s
        self._timer = steady_timer(node, idle_s, self._poll)

    @property
    def total(self) -> int:
        """Messages, requests and responses taken by the poll so far."""
        return sum(self.taken.values())

    def _poll(self) -> None:
        seen = self._activity()
        idle = seen == self._seen
        self._seen = seen
        if not idle:
            return
        for sub in self._subs:
            found = 0
            while True:
                try:
                    with sub.handle:
                        taken = sub.handle.take_message(sub.msg_type, sub.raw)
                except InvalidHandle:  # destroyed meanwhile
                    return
                if taken is None:
                    break
                found += 1
                sub.callback(taken[0])
            self._count(sub, found)
        for service in list(self._node.services):
            found = 0
            while take_request(service):
                found += 1
            self._count(service, found)
        for client in list(self._node.clients):
            found = 0
            while take_response(client):
                found += 1
            self._count(client, found)

    def _count(self, entity: Any, found: int) -> None:
        if not found:
            return
        try:
            name = entity.topic_name if hasattr(entity, 'topic_name') else entity.srv_name
        except InvalidHandle:
            return
        self.taken[name] = self.taken.get(name, 0) + found
        self._node.get_logger().warning(
            f'{name}: took {found} message(s) that waited {self._idle_s:g} s or more with no '
            f'callback (executor event missed or late; {self.taken[name]} so far); the loop '
            f'goes on')


def raw_publish(publisher: Any) -> Callable[[bytes], None]:
    """``publish(data: bytes)`` of ``publisher`` without rclpy's per-call wrapper.

    ``Publisher.publish`` takes the handle's lock and checks the message type on every call
    (~3 us of the ~4.5 us a raw publish costs here); the loop nodes publish serialized bytes
    from the executor thread only, before their node is destroyed, so they call the
    underlying ``publish_raw`` directly.  Falls back to ``publisher.publish`` when this rclpy
    has no such attribute.  Not for other threads (the real-time loop keeps ``publish``).
    """
    inner = getattr(publisher, '_Publisher__publisher', None)
    fast = getattr(inner, 'publish_raw', None)
    return fast if callable(fast) else publisher.publish


def steady_timer(node: Node, period_s: float, callback: Callable[[], Any]) -> Any:
    """A timer of ``node`` on the steady (monotonic) clock, every ``period_s`` [s].

    Housekeeping must not run on the node's ROS clock: with ``use_sim_time`` that clock
    stands still until /clock arrives, and in lockstep the plant publishes /clock only
    once it has started, which its housekeeping decides.
    """
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def make_executor() -> Any:
    """The executor every servo_sim process uses."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor()


class Spinner:
    """Runs ``executor`` in slices of at most ``slice_s`` [s] (a timer on ``node`` ends each).

    Between slices the caller checks its stop conditions: a signal flag, a deadline, a
    finished run.  Idle, the thread sleeps in the executor.
    """

    def __init__(self, executor: Any, node: Node, slice_s: float = SPIN_TIMEOUT_S) -> None:
        self.executor = executor
        self.slice_s = slice_s
        self._node = node
        self._wake = Future()
        self._timer = steady_timer(node, slice_s, self.poke)

    def poke(self) -> None:
        """End the current slice (from a callback; a no-op between slices)."""
        if not self._wake.done():
            self._wake.set_result(True)

    def spin(self, wake: Future | None = None) -> None:
        """Run callbacks for one slice, or until ``wake`` (if given) is done."""
        if self._wake.done():
            self._wake = Future()
        if wake is not None:
            wake.add_done_callback(lambda _: self.poke())
        self.executor.spin_until_future_complete(self._wake, timeout_sec=self.slice_s)


def call_service(client: Any, request: Any, *, spin: Callable[[Future | None], None],
                 timeout: float, check: Callable[[], None] = lambda: None) -> Any:
    """Wait for ``client``'s service, call it, wait for the answer; return the response.

    ``spin(wake)`` runs the caller's executor for one slice (returning early once the future
    ``wake`` is done, when given); ``check()`` runs before every slice (e.g. to fail when a
    child process died).  ServiceTimeout after ``timeout`` [s] in all.
    """
    deadline = time.monotonic() + timeout
    while not client.service_is_ready():
        check()
        if time.monotonic() > deadline:
            raise ServiceTimeout(f'{client.srv_name} is not available')
        spin(None)
    future = client.call_async(request)
    while not future.done():
        check()
        if time.monotonic() > deadline:
            raise ServiceTimeout(f'{client.srv_name} did not answer')
        spin(future)
        if not future.done():   # a response with no executor event for it (Unannounced)
            take_response(client)
    return future.result()


def release(executor: Any, nodes: Iterable[Node | None]) -> None:
    """Tear an in-process graph down: shut ``executor`` down, destroy ``nodes`` (None
    entries, as for a node or executor never made, are skipped).

    The EventsExecutor keeps the DDS endpoints of every node it has spun until it is shut
    down, even after ``destroy_node`` and ``rclpy.try_shutdown``: in a process that goes on
    (a test, the benchmark) the graph's publishers, with their transient-local history,
    would stay in the ROS domain, and a later graph there would receive that history.
    """
    if executor is not None:
        executor.shutdown()
    for node in nodes:
        if node is not None:
            node.destroy_node()


@contextmanager
def frozen_heap() -> Iterator[None]:
    """Leave every object alive now out of the garbage collector's passes while the block
    runs (``gc.collect()`` then ``gc.freeze()``; ``gc.unfreeze()`` at the end).

    The loop's own short-lived objects are still collected, but a full collection no longer
    walks the long-lived heap of rclpy, numpy and the nodes built before the loop: in a
    ``--single-process`` run such a pass took 26-33 ms, 26-33 periods at 1 kHz.  Enter it
    where nobody waits yet (a node process: before its node exists; the runner: before the
    plant starts): the first ``gc.collect()`` takes a while in a fresh process.
    """
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


#: longest a node process may take to hand its node back to rclpy at exit [s]
TEARDOWN_TIMEOUT_S = 10.0


def bounded_destroy(node: Node) -> None:
    """Destroy ``node`` at process exit, bounded in time.

    The node's own data goes first (``close()``, e.g. the recorder's bag).  rclpy's
    ``destroy_node`` was seen (rarely: one friction_compensator of a full test run; rclpy's
    EventsExecutor, Fast DDS) to spin forever in ``destroy_when_not_in_use`` holding the GIL
    at full CPU after SIGINT; no Python thread can run then, so a C-level watchdog
    (faulthandler) ends the process after :data:`TEARDOWN_TIMEOUT_S`: the thread dump on
    stderr, exit code 1, instead of a process that never ends.
    """
    close = getattr(node, 'close', None)
    if callable(close):
        close()
    faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT_S, exit=True)
    node.destroy_node()


def spin(nodes: Iterable[Node], *, until: Callable[[], bool] | None = None,
         executor: Any = None) -> None:
    """Run callbacks of ``nodes`` until shutdown (or ``until()`` is true).

    Checks both between :class:`Spinner` slices (<= 0.1 s apart, also under full load).  An
    executor made here is shut down at the end (see :func:`release`); the caller destroys
    the nodes.
    """
    nodes = list(nodes)
    if not nodes:
        return
    own = executor is None
    executor = executor or make_executor()
    for node in nodes:
        executor.add_node(node)
    spinner = Spinner(executor, nodes[0])
    try:
        while nodes[0].context.ok() and not (until and until()):
            spinner.spin()
    finally:
        if own:
            release(executor, ())
        else:
            for node in nodes:
                executor.remove_node(node)


class StopRequest:
    """Set by SIGINT/SIGTERM; the spin loop leaves at its next wake-up (<= 0.1 s).

    rclpy's own handler is disabled so that a signal never raises inside a callback (a
    recorder interrupted half-way through writing a chunk would tear the bag).
    """

    def __init__(self) -> None:
        self.requested = False

    def __call__(self) -> bool:
        return self.requested

    def install(self) -> None:
        """Route SIGINT and SIGTERM to this flag."""
        def handler(signum: int, frame: Any) -> None:
            self.requested = True
        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)


def init(args: list[str] | None = None) -> StopRequest:
    """``rclpy.init`` without rclpy's signal handlers; returns the stop flag it installs
    (already set if a Ctrl-C came while the executable was starting up)."""
    early = signal.getsignal(signal.SIGINT)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopRequest()
    stop.install()
    stop.requested = interrupted(early)
    return stop


def node_help(factory: Any, program: str) -> str:
    """``PROGRAM --help``: usage, what the node does, its parameters (from the schema)."""
    doc = (sys.modules[factory.__module__].__doc__ or '').strip().splitlines()
    about = doc[0].replace('``', '') if doc else factory.schema_node
    return (f'usage: {program} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] '
            f'[-r FROM:=TO ...]]\n\n{about}\n\n'
            f'parameters (ros2 param describe shows the same):\n'
            f'{help_text(factory.schema_node)}')


def check_params_files(argv: Sequence[str]) -> None:
    """ParameterError (one line: the file, the line, what is wrong) for a ``--params-file``
    of ``argv``'s ROS arguments that rcl would refuse too, read as rcl reads it
    (:mod:`servo_sim.paramfile`); rcl's own refusal is a log line plus a long text."""
    from servo_sim import paramfile
    ros = False
    for k, arg in enumerate(argv):
        if arg == '--ros-args':
            ros = True
        elif arg == '--':
            ros = False
        elif ros and arg == '--params-file' and k + 1 < len(argv):
            try:
                paramfile.read(argv[k + 1])
            except ParameterError as err:
                if not getattr(err, 'rcl_takes', False):
                    raise
                # rcl takes it: the node starts as with any file rcl accepts


def main_for(factory: type[Node], args: list[str] | None = None) -> int:
    """Shared ``main()``: init, build the node, spin, shut down cleanly.

    A ParameterError (or another ServoSimError) at start-up prints one line and exits 2;
    SIGINT/SIGTERM end the spin loop between callbacks, then the node is destroyed.
    """
    argv = list(sys.argv if args is None else args)
    own = argv[1:argv.index('--ros-args')] if '--ros-args' in argv else argv[1:]
    if '-h' in own or '--help' in own:
        print(node_help(factory, Path(argv[0]).name if argv else factory.schema_node))
        return 0
    try:
        check_params_files(argv)
    except ParameterError as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    try:
        stop = init(args)
    except KeyboardInterrupt:  # Ctrl-C before our handler was in place: a quiet stop
        rclpy.try_shutdown()
        return 0
    except RuntimeError as err:  # rcl's RCLError: bad --ros-args, in a multi-line text
        print(f'error: bad ROS arguments: {one_line(err)}', file=sys.stderr)
        return 2
    node = None
    try:
        with frozen_heap():  # before the node exists: no one waits for it yet
            node = factory()
            spin([node], until=stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ServoSimError as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    finally:
        if node is not None:
            bounded_destroy(node)
        rclpy.try_shutdown()
        faulthandler.cancel_dump_traceback_later()
    return 0
