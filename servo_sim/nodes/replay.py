"""``replay`` node: publish a recorded bag's messages again, with their recorded timing.

    replay BAG_DIR [--rate R] [--topics T ...] [--loop] [--clock] [--remap FROM:=TO ...]
           [--wait-for-subscribers N] [--wait-timeout S] [--start-paused] [--ros-args ...]

* Payloads are the recorded CDR bytes, published raw (byte-identical); each publisher has
  the message class named by the bag (``pkg/msg/Type`` -> ``pkg.msg.Type``) and the QoS the
  recording's publishers offered (metadata ``offered_qos_profiles``), else the loop QoS.
  A reliable keep-last publisher keeps the whole topic in its history (depth >= the topic's
  message count, at most MAX_HISTORY): a subscriber that falls behind or matches late is
  repaired from it instead of losing the oldest messages (with ``--loop``: one pass).
  Between processes Fast DDS pads a payload to a multiple of 4 bytes (RTPS alignment), so a
  recorded payload of another length arrives with up to 3 zero bytes appended.
* Timing: message i is due at ``t0 + (log_i - log_0) / R`` on the monotonic clock (``t0`` =
  when playing starts).  The main thread sleeps until each due time and publishes late
  messages at once (the schedule catches up; it never drifts).  The node has no callbacks
  but ``~/resume``, so without ``--start-paused`` nothing spins.  ``--loop`` restarts the
  schedule right after the last message.
* Topics: every recorded topic with messages except ``/clock`` and ``/parameter_events``
  (``--topics`` selects exactly the named ones; names with or without the leading ``/``).
  Recorded names are published relative to the node namespace (``-r __ns:=/x`` moves
  ``/reference`` to ``/x/reference``) except the global ``/clock``, ``/parameter_events``,
  ``/rosout``, ``/tf``, ``/tf_static``; ``--remap FROM:=TO`` renames a recorded topic.
* ``--clock`` publishes ``rosgraph_msgs/Clock`` on ``/clock`` at every distinct recorded log
  time (of the whole bag, before that time's messages); the recorded ``/clock`` is then
  never republished.
* ``--wait-for-subscribers N`` polls ``get_subscription_count()`` (matched subscriptions)
  of every publisher, /clock included, before the first message.  That is the writer's side
  of discovery only; a volatile subscriber whose own side matches later misses the first
  messages.  ``--start-paused`` then serves ``~/resume`` (std_srvs/srv/Trigger, from a
  thread of its own) and plays once it is called, by a subscriber that sees its publisher
  matched (``get_publisher_count()``).  At the end replay waits (at most ACK_TIMEOUT_S)
  until reliable subscribers acknowledged everything: destroying a publisher drops
  undelivered samples.
* The bag is read once before anything is published: a missing, foreign, corrupt or empty
  bag exits 1 with one line on stderr naming the file.  An unfinished file (a killed
  recorder) replays the messages it holds after a one-line warning.
* Only the ``--ros-args ... [--]`` sections go to rclpy (see :func:`split_ros_args`).

Exit codes: 0 at the end (``--loop``: on Ctrl-C/SIGTERM, also 0); 1 bag or topic error;
2 bad command line.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import importlib.util
import math
import re
import sys
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from servo_sim.bag.metadata import TopicInfo
from servo_sim.bag.qos import QosProfile, parse_qos_profiles
from servo_sim.bag.reader import BagReader
from servo_sim.core.cdr import encode_clock
from servo_sim.errors import one_line, ReplayError, ServoSimError
from servo_sim.nodes.runtime import LOOP_QOS

#: Topics that stay absolute when the node is pushed into a namespace.
GLOBAL_TOPICS = frozenset({'/clock', '/parameter_events', '/rosout', '/tf', '/tf_static'})
#: Recorded topics replayed only when ``--topics`` names them.
NOT_BY_DEFAULT = frozenset({'/clock', '/parameter_events'})
CLOCK_TOPIC = '/clock'
#: Longest single sleep [s]: shutdown (Ctrl-C, SIGTERM) is noticed at least this often.
MAX_SLEEP_S = 0.1
#: Poll period [s] while waiting for subscribers to match.
MATCH_POLL_S = 0.01
NS_PER_S = 1_000_000_000
#: Longest wait [s] at the end for reliable subscribers to acknowledge the last messages.
ACK_TIMEOUT_S = 5.0
#: Deepest publisher history [messages] replay gives a reliable keep-last topic.
MAX_HISTORY = 100_000


# --- pure planning (no rclpy) --------------------------------------------------------------

@dataclass(frozen=True)
class ReplayTopic:
    """One replayed topic: recorded name, name to publish under, type, offered QoS."""

    recorded: str
    publish_as: str
    msgtype: str
    qos: QosProfile | None
    count: int


@dataclass
class ReplayPlan:
    """What to replay: topics, timing and the bag's facts found by reading it once."""

    path: Path
    topics: dict[str, ReplayTopic]
    rate: float = 1.0
    clock: bool = False
    clock_qos: QosProfile | None = None
    loop: bool = False
    messages: int = 0
    times: int = 0
    first_ns: int = 0
    last_ns: int = 0
    warnings: list[str] = field(default_factory=list)

    @property
    def read_topics(self) -> set[str] | None:
        """Topics to read from the bag (all of them with ``--clock``: it ticks on every time)."""
        return None if self.clock else set(self.topics)

    @property
    def span_s(self) -> float:
        """Recorded time from the first to the last replayed message [s]."""
        return (self.last_ns - self.first_ns) / NS_PER_S


def absolute(name: str) -> str:
    """``name`` with a leading ``/`` (bags store fully qualified names)."""
    return name if name.startswith('/') else '/' + name


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    """``FROM:=TO`` items -> {absolute recorded name: name to publish under}."""
    out = {}
    for item in items:
        source, sep, target = item.partition(':=')
        if not sep or not source.strip('/') or not target.strip('/'):
            raise ReplayError(f'--remap {item!r}: expected FROM:=TO')
        out[absolute(source)] = target
    return out


def publish_name(recorded: str, remaps: Mapping[str, str]) -> str:
    """Name a recorded topic is published under (relative unless global or remapped so)."""
    if recorded in remaps:
        return remaps[recorded]
    return recorded if recorded in GLOBAL_TOPICS else recorded.lstrip('/')


def message_class(msgtype: str) -> type:
    """The Python message class of ``pkg/msg/Type`` (ReplayError if it is not installed).

    The type name comes from the bag, so nothing is imported unless it is a message that
    rosidl generated: the package's ``msg/__init__.py`` (found without importing anything)
    must import ``Type`` as rosidl writes it; a bag cannot make replay run other code.
    """
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg' or not all(p.isidentifier() for p in parts):
        raise ReplayError(f'message type {msgtype!r} is not pkg/msg/Type')
    package, _, name = parts
    module_name = f'{package}.msg'
    if not _rosidl_message(package, name):
        raise ReplayError(f'message type {msgtype} is not installed (no rosidl-generated '
                          f'{module_name}.{name})')
    try:
        module = importlib.import_module(module_name)
        return getattr(module, name)
    except (ImportError, AttributeError) as err:
        raise ReplayError(f'message type {msgtype} is not installed '
                          f'(cannot import {module_name}.{name})') from err


def _rosidl_message(package: str, name: str) -> bool:
    """True if ``package`` (a top-level package, located without being imported) has the
    ``msg/__init__.py`` of a rosidl interface package that exports message ``name``."""
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        return False
    for location in (spec.submodule_search_locations or []) if spec else []:
        try:
            text = (Path(location) / 'msg' / '__init__.py').read_text(encoding='utf-8')
        except (OSError, UnicodeDecodeError):
            continue
        if re.search(rf'^from {package}\.msg\._\w+ import {name}\b', text, re.MULTILINE):
            return True
    return False


def offered_qos(serialized: str) -> QosProfile | None:
    """The QoS the recorded publishers offered (all equal), else None (use the loop QoS)."""
    try:
        profiles = parse_qos_profiles(serialized)
    except ServoSimError:
        return None
    if not profiles or any(p != profiles[0] for p in profiles):
        return None
    return profiles[0]


def select_topics(topics: Mapping[str, TopicInfo], wanted: Sequence[str] | None, *,
                  clock: bool) -> list[str]:
    """Recorded topics to replay (see the module docstring); ReplayError for unknown names."""
    if wanted is None:
        chosen = [n for n, t in topics.items() if t.message_count and n not in NOT_BY_DEFAULT]
    else:
        chosen = []
        for name in wanted:
            full = absolute(name)
            if full not in topics:
                raise ReplayError(f'no topic {full} in the bag (it has: '
                                  f'{", ".join(sorted(topics)) or "none"})')
            if full not in chosen:
                chosen.append(full)
    if clock:
        if wanted is not None and chosen == [CLOCK_TOPIC]:
            raise ReplayError(f'--topics {CLOCK_TOPIC} with --clock: --clock replaces the '
                              f'recorded {CLOCK_TOPIC}, so nothing is left to play; drop '
                              f'--clock to replay the recorded one')
        chosen = [n for n in chosen if n != CLOCK_TOPIC]
    return chosen


def plan_replay(reader: BagReader, *, topics: Sequence[str] | None = None,
                remaps: Mapping[str, str] | None = None, rate: float = 1.0,
                clock: bool = False, loop: bool = False) -> ReplayPlan:
    """Check the bag and the request; read every message once (corruption shows up here)."""
    remaps = dict(remaps or {})
    recorded = reader.topics
    unknown = sorted(set(remaps) - set(recorded))
    if unknown:
        raise ReplayError(f'{reader.path}: --remap: no topic {unknown[0]} in the bag')
    warnings = []
    if not reader.complete:
        warnings.append(f'{reader.path}: unfinished MCAP file (was the recorder killed?); '
                        f'replaying the messages it holds')
    chosen: dict[str, ReplayTopic] = {}
    try:
        selected = select_topics(recorded, topics, clock=clock)
    except ReplayError as err:
        raise ReplayError(f'{reader.path}: {err}') from err
    for name in selected:
        info = recorded[name]
        try:
            message_class(info.msgtype)
        except ReplayError as err:
            if topics is not None:
                raise ReplayError(f'topic {name}: {err}') from err
            warnings.append(f'skipping topic {name}: {err}')
            continue
        chosen[name] = ReplayTopic(name, publish_name(name, remaps), info.msgtype,
                                   offered_qos(info.offered_qos_profiles), info.message_count)
    clock_info = recorded.get(CLOCK_TOPIC)
    plan = ReplayPlan(path=reader.path, topics=chosen, rate=rate, clock=clock, loop=loop,
                      clock_qos=offered_qos(clock_info.offered_qos_profiles)
                      if clock_info is not None else None, warnings=warnings)
    first = last = seen = None
    count = times = 0
    for message in reader.messages(plan.read_topics):
        if message.log_time_ns != seen:
            seen = message.log_time_ns
            times += 1  # distinct log times (--clock reads every topic)
        if message.topic not in chosen:
            continue
        count += 1
        if first is None:
            first = message.log_time_ns
        last = message.log_time_ns
    if not count or first is None or last is None:
        what = 'unfinished MCAP file holds' if not reader.complete else 'bag has'
        raise ReplayError(f'{reader.path}: {what} no messages to replay on '
                          f'{", ".join(chosen) or "any topic"}')
    plan.messages, plan.times, plan.first_ns, plan.last_ns = count, times, first, last
    return plan


class Schedule:
    """Deadlines on the monotonic clock [ns] for recorded log times [ns] played at ``rate``."""

    def __init__(self, rate: float, start_wall_ns: int, start_log_ns: int) -> None:
        self.scale = 1.0 / rate
        self.start_wall_ns = start_wall_ns
        self.start_log_ns = start_log_ns

    def due_ns(self, log_time_ns: int) -> int:
        """Monotonic time at which the message logged at ``log_time_ns`` is due."""
        return self.start_wall_ns + round((log_time_ns - self.start_log_ns) * self.scale)


# --- the node ------------------------------------------------------------------------------

def rclpy_qos(profile: QosProfile | None, *, keep: int = 0) -> Any:
    """rclpy QoSProfile of a recorded offered profile (None: the loop QoS); a reliable
    keep-last history is made at least ``keep`` deep (at most MAX_HISTORY) [messages]."""
    qos = _offered_rclpy_qos(profile)
    if (qos.history == HistoryPolicy.KEEP_LAST and qos.reliability == ReliabilityPolicy.RELIABLE
            and qos.depth < keep):
        qos = copy.copy(qos)  # never change the shared LOOP_QOS
        qos.depth = max(qos.depth, min(keep, MAX_HISTORY))
    return qos


def _offered_rclpy_qos(profile: QosProfile | None) -> Any:
    if profile is None:
        return LOOP_QOS

    def policy(enum: Any, name: str, fallback: Any) -> Any:
        value = enum.__members__.get(name.upper(), enum.UNKNOWN)  # rclpy lacks manual_by_node
        return fallback if value == enum.UNKNOWN else value

    history = policy(HistoryPolicy, profile.history, LOOP_QOS.history)
    qos = QoSProfile(
        history=history,
        depth=max(profile.depth, 1) if history != HistoryPolicy.KEEP_ALL else profile.depth,
        reliability=policy(ReliabilityPolicy, profile.reliability, LOOP_QOS.reliability),
        durability=policy(DurabilityPolicy, profile.durability, LOOP_QOS.durability),
        liveliness=policy(LivelinessPolicy, profile.liveliness, LOOP_QOS.liveliness),
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)
    for attr, ns in (('deadline', profile.deadline_ns), ('lifespan', profile.lifespan_ns),
                     ('liveliness_lease_duration', profile.liveliness_lease_duration_ns)):
        if ns is not None and ns > 0:
            setattr(qos, attr, Duration(nanoseconds=ns))
    return qos


class ReplayNode(Node):
    """Publishes the messages of a :class:`ReplayPlan` with their recorded timing."""

    def __init__(self, plan: ReplayPlan, reader: BagReader, node_name: str = 'replay',
                 **kwargs: Any) -> None:
        # No parameter services: the node spins only with --start-paused.
        kwargs.setdefault('start_parameter_services', False)
        super().__init__(node_name, **kwargs)
        self.plan = plan
        self.reader = reader
        self.published = 0
        self.loops = 0
        self.started = time.monotonic()
        self.played_s: float | None = None
        self._spinner: SingleThreadedExecutor | None = None
        self._spin_thread: threading.Thread | None = None
        self.pubs = {name: self.create_publisher(message_class(topic.msgtype),
                                                 topic.publish_as,
                                                 rclpy_qos(topic.qos, keep=topic.count))
                     for name, topic in plan.topics.items()}
        self.clock_pub = None
        if plan.clock:
            self.clock_pub = self.create_publisher(Clock, CLOCK_TOPIC,
                                                   rclpy_qos(plan.clock_qos, keep=plan.times))

    def _check_ok(self) -> None:
        if not self.context.ok():
            raise ExternalShutdownException()

    def _sleep_until(self, deadline_ns: int) -> None:
        """Sleep until ``deadline_ns`` (monotonic), noticing shutdown every MAX_SLEEP_S."""
        while True:
            remaining = deadline_ns - time.monotonic_ns()
            if remaining <= 0:
                return
            time.sleep(min(remaining / NS_PER_S, MAX_SLEEP_S))
            self._check_ok()

    def wait_for_subscribers(self, count: int, timeout_s: float = 0.0) -> None:
        """Wait until every replayed topic's publisher has matched ``count`` subscriptions.

        ``timeout_s`` > 0 bounds the wait [s] (ReplayError); with ``--clock`` /clock counts.
        """
        if count <= 0:
            return
        deadline = time.monotonic() + timeout_s if timeout_s > 0 else math.inf
        pubs = self.all_publishers()
        while True:
            missing = [(pub.topic_name, pub.get_subscription_count()) for pub in pubs
                       if pub.get_subscription_count() < count]
            if not missing:
                return
            if time.monotonic() > deadline:
                name, have = missing[0]
                raise ReplayError(f'timed out after {timeout_s:g} s waiting for {count} '
                                  f'subscriber(s) on {name} (matched {have})')
            time.sleep(MATCH_POLL_S)
            self._check_ok()

    def wait_for_resume(self) -> None:
        """Serve ``~/resume`` (std_srvs/srv/Trigger) and return once it is called.

        A thread of its own spins the node from then on (the main thread sleeps between
        messages), so later calls are answered too: success False, "already playing".
        """
        resumed = threading.Event()

        def resume(request: Any, response: Any) -> Any:
            response.success = not resumed.is_set()
            response.message = 'playing' if response.success else 'already playing'
            resumed.set()
            return response
        service = self.create_service(Trigger, '~/resume', resume)
        self._spinner = SingleThreadedExecutor(context=self.context)
        self._spinner.add_node(self)
        self._spin_thread = threading.Thread(target=self._serve, args=(self._spinner,),
                                             name='replay-resume', daemon=True)
        self._spin_thread.start()
        print(f'replay: paused; call {self.resolve_service_name(service.srv_name)} '
              f'(std_srvs/srv/Trigger) to play', flush=True)
        while not resumed.wait(MAX_SLEEP_S):
            self._check_ok()

    @staticmethod
    def _serve(executor: SingleThreadedExecutor) -> None:
        try:
            executor.spin()
        except ExternalShutdownException:
            pass  # Ctrl-C/SIGTERM: the main thread ends the replay
        except Exception:
            # Ctrl-C/SIGTERM shut the context down between two waits: rcl's RCLError
            # ("the given context is not valid"); the main thread ends the replay
            if executor.context.ok():
                raise

    def destroy_node(self) -> None:
        """Stop the ``~/resume`` thread (if any), then destroy the node."""
        if self._spinner is not None:
            self._spinner.shutdown(timeout_sec=MAX_SLEEP_S)
            self._spin_thread.join(MAX_SLEEP_S)
            self._spinner = None
        super().destroy_node()

    def play_once(self) -> int:
        """Publish the selected messages once, on schedule; return how many were published."""
        pubs = self.pubs
        clock_pub = self.clock_pub
        schedule: Schedule | None = None
        last_clock: int | None = None
        published = 0
        monotonic_ns = time.monotonic_ns
        ok = self.context.ok
        for message in self.reader.messages(self.plan.read_topics):
            t = message.log_time_ns
            if schedule is None:
                schedule = Schedule(self.plan.rate, monotonic_ns(), t)
            if monotonic_ns() < schedule.due_ns(t):
                self._sleep_until(schedule.due_ns(t))
            elif not ok():
                self._check_ok()
            if clock_pub is not None and t != last_clock:
                clock_pub.publish(encode_clock(t))
                last_clock = t
            pub = pubs.get(message.topic)
            if pub is not None:
                pub.publish(message.data)
                published += 1
                self.published += 1
        self.loops += 1
        return published

    def all_publishers(self) -> list[Any]:
        """The topic publishers (and the /clock publisher with ``--clock``)."""
        return list(self.pubs.values()) + ([self.clock_pub] if self.clock_pub else [])

    def wait_for_acks(self, timeout_s: float = ACK_TIMEOUT_S) -> bool:
        """Wait until reliable subscribers acknowledged every message (at most ``timeout_s``).

        Destroying a publisher drops what is not yet delivered: without this the last
        messages of a fast replay can be lost.
        """
        deadline = time.monotonic_ns() + round(timeout_s * NS_PER_S)
        acked = True
        for pub in self.all_publishers():
            left = Duration(nanoseconds=max(0, deadline - time.monotonic_ns()))
            acked = pub.wait_for_all_acked(left) and acked
        return acked

    def run(self) -> None:
        """Play once, or forever with ``loop``; then wait for the acknowledgements."""
        self.play_once()
        while self.plan.loop:
            self.play_once()
        self.played_s = time.monotonic() - self.started
        if not self.wait_for_acks():
            print(f'replay: warning: not every message was acknowledged within '
                  f'{ACK_TIMEOUT_S:g} s', file=sys.stderr)


# --- command line --------------------------------------------------------------------------

def _positive_rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f'{text!r} is not a finite number > 0')
    return value


def _timeout(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f'{text!r} is not a finite number >= 0 (seconds)')
    return value


def parser() -> argparse.ArgumentParser:
    """Command-line parser of ``replay`` (ROS arguments are removed before parsing)."""
    p = argparse.ArgumentParser(
        prog='replay', description='Publish a recorded bag with its recorded timing.',
        epilog='ROS arguments follow --ros-args (e.g. -r __ns:=/x, -r reference:=other).')
    p.add_argument('bag', type=Path, metavar='BAG_DIR', help='bag directory or .mcap file')
    p.add_argument('--rate', type=_positive_rate, default=1.0, metavar='R',
                   help='rate factor: R=2 plays twice as fast (default 1)')
    p.add_argument('--topics', nargs='+', metavar='T', help='replay only these recorded '
                   'topics (default: all but /clock and /parameter_events)')
    p.add_argument('--loop', action='store_true', help='play again and again until Ctrl-C')
    p.add_argument('--clock', action='store_true', help='publish /clock from the recorded '
                   'log times (the recorded /clock is not republished)')
    p.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO',
                   help='publish recorded topic FROM as TO')
    p.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                   help='before playing, wait until every replayed topic has N matched '
                   'subscriptions (default 0: start at once)')
    p.add_argument('--wait-timeout', type=_timeout, default=0.0, metavar='S',
                   help='give up waiting for subscribers after S s (default 0: no limit)')
    p.add_argument('--start-paused', action='store_true', help='before playing, wait '
                   'until ~/resume (std_srvs/srv/Trigger) is called')
    return p


def split_ros_args(args: Sequence[str]) -> tuple[list[str], list[str]]:
    """Split into (replay's own arguments, ``--ros-args ... [--]`` sections).

    Only the sections go to rclpy: rcl would also take a bare ``FROM:=TO`` outside them as a
    (deprecated) remap rule, and ``--remap FROM:=TO`` is replay's own option.
    """
    own: list[str] = []
    ros: list[str] = []
    inside = False
    for arg in args:
        if arg == '--ros-args':
            inside = True
            ros.append(arg)
        elif inside and arg == '--':
            inside = False
            ros.append(arg)
        else:
            (ros if inside else own).append(arg)
    return own, ros


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run servo_sim replay``; ``args`` like ``sys.argv``."""
    argv = list(sys.argv if args is None else args)
    own, ros = split_ros_args(argv[1:])
    options = parser().parse_args(own)
    if options.wait_for_subscribers < 0:
        parser().error('--wait-for-subscribers must be >= 0')
    try:
        with BagReader(options.bag) as reader:
            plan = plan_replay(reader, topics=options.topics, rate=options.rate,
                               remaps=parse_remaps(options.remap), clock=options.clock,
                               loop=options.loop)
            for warning in plan.warnings:
                print(f'replay: warning: {warning}', file=sys.stderr)
            return _replay(plan, reader, argv[:1] + ros, options)
    except KeyboardInterrupt:
        return 0
    except ServoSimError as err:
        print(f'replay: {err}', file=sys.stderr)
        return 1


def _replay(plan: ReplayPlan, reader: BagReader, ros_argv: list[str],
            options: argparse.Namespace) -> int:
    """Init rclpy, play, shut down (the demos' main pattern); ServoSimError propagates."""
    try:
        rclpy.init(args=ros_argv)
    except Exception as err:  # rcl's argument errors carry a multi-line text
        print(f'replay: bad ROS arguments: {one_line(err)}', file=sys.stderr)
        return 2
    node = None
    try:
        node = ReplayNode(plan, reader)
        node.wait_for_subscribers(options.wait_for_subscribers, options.wait_timeout)
        if options.start_paused:
            node.wait_for_resume()
        node.started = time.monotonic()
        node.run()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            played = node.played_s if node.played_s is not None else \
                time.monotonic() - node.started
            print(f'replay: published {node.published} messages of {len(plan.topics)} '
                  f'topic(s) in {played:.3f} s ({node.loops} complete pass(es); recorded '
                  f'span {plan.span_s:.3f} s, rate {plan.rate:g})', flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
