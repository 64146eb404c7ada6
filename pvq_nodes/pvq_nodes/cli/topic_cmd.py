"""``pvq topic list``, ``info``, ``echo``, ``pub`` and ``hz``: the ``ros2 topic`` verbs, without ros2cli.

``echo`` prints exactly what ``ros2 topic echo`` prints (:mod:`pvq_nodes.ros.echo`); its QoS starts from
``sensor_data`` and adapts to the publishers unless a ``--qos-*`` option is given. Deviation from ros2: a
``--timeout`` that expires before any message is an error (exit 1), and QoS warnings go to stderr.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any

from pvq_nodes.cli import CliError

from .ros_tool import (DEFAULT_DISCOVERY_TIMEOUT_S, RosToolError, add_command, add_format_arguments, add_list_verb,
                       check_filter_on, echo_filter, echo_options, non_negative_float,
                       non_negative_int, positive_float, positive_int, verb, write)

__all__ = ["RateMonitor", "cmd_topic_echo", "cmd_topic_hz", "cmd_topic_info", "cmd_topic_list", "cmd_topic_pub",
           "register"]

DEFAULT_HZ_WINDOW = 10000
#: ``topic pub``: wall time between the subscriptions' match and the first message (see :func:`cmd_topic_pub`)
MATCH_GRACE_S = 0.5
QOS_PROFILES = ("sensor_data", "system_default", "default", "services_default", "parameters",
                "parameter_events", "action_status_default", "best_available", "rosout_default")
RELIABILITY_CHOICES = ("system_default", "reliable", "best_effort", "best_available")
DURABILITY_CHOICES = ("system_default", "transient_local", "volatile", "best_available")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``topic`` command to the ``pvq`` parser."""
    topic_verbs = add_command(subparsers, "topic", "list, echo and measure topics (like ros2 topic)")

    add_list_verb(topic_verbs, "topics", cmd_topic_list, hidden_help="also list hidden topics")

    p = topic_verbs.add_parser("echo", help="print the messages of a topic (like ros2 topic echo)")
    p.add_argument("topic_name", help="topic to listen to, e.g. /grid/state")
    p.add_argument("message_type", nargs="?", default=None,
                   help="type of the messages, e.g. pvq_msgs/msg/FeederState (default: from the graph)")
    add_format_arguments(p)
    p.add_argument("--once", action="store_true", help="print the first message received and exit")
    p.add_argument("-i", "--include-message-info", action="store_true",
                   help="also print the message info (source/received timestamps, sequence numbers)")
    p.add_argument("--timeout", type=positive_float, default=None,
                   help="give up after this many seconds of listening")
    p.add_argument("--discovery-timeout", type=non_negative_float, default=DEFAULT_DISCOVERY_TIMEOUT_S,
                   help=f"seconds to wait for the topic / its publishers (default {DEFAULT_DISCOVERY_TIMEOUT_S:g})")
    p.add_argument("--qos-profile", choices=QOS_PROFILES, default="sensor_data",
                   help="QoS preset to start from (default sensor_data)")
    p.add_argument("--qos-reliability", choices=RELIABILITY_CHOICES, default=None,
                   help="override the reliability (disables the adaptation to the publishers)")
    p.add_argument("--qos-durability", choices=DURABILITY_CHOICES, default=None,
                   help="override the durability (disables the adaptation to the publishers)")
    p.add_argument("--qos-depth", type=positive_int, default=None, help="override the queue depth")
    p.set_defaults(func=cmd_topic_echo)

    p = topic_verbs.add_parser("info", help="a topic's type and its publishers and subscriptions (like ros2 "
                                            "topic info)")
    p.add_argument("topic_name", help="topic to describe, e.g. /grid/state")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="each endpoint's node, GID and QoS profile (what a subscriber must match)")
    p.add_argument("--discovery-timeout", type=non_negative_float, default=DEFAULT_DISCOVERY_TIMEOUT_S,
                   help=f"seconds to wait for the topic (default {DEFAULT_DISCOVERY_TIMEOUT_S:g})")
    p.set_defaults(func=cmd_topic_info)

    p = topic_verbs.add_parser("pub", help="publish messages to a topic (like ros2 topic pub)")
    p.add_argument("topic_name", help="topic to publish to, e.g. /test/setpoint")
    p.add_argument("message_type", help="type of the messages, e.g. pvq_msgs/msg/VoltageSetpoint")
    p.add_argument("values", nargs="?", default="{}", help="the message's fields in YAML, e.g. '{v_pu: 1.02}' "
                                                            "(default: every field at its default)")
    p.add_argument("-r", "--rate", type=positive_float, default=1.0, help="publishing rate, Hz (default 1)")
    p.add_argument("-1", "--once", action="store_true", help="publish one message and exit")
    p.add_argument("-t", "--times", type=positive_int, default=None, help="publish this many messages and exit")
    p.add_argument("-w", "--wait-matching-subscriptions", type=non_negative_int, default=None,
                   help="wait for this many matching subscriptions before the first message (default 1 with "
                        "--once or --times, else 0)")
    p.add_argument("-p", "--print", dest="print_nth", type=non_negative_int, default=1,
                   help="print every N-th message published (0: none; default 1)")
    p.add_argument("--discovery-timeout", type=non_negative_float, default=DEFAULT_DISCOVERY_TIMEOUT_S,
                   help=f"seconds to wait for the subscriptions (default {DEFAULT_DISCOVERY_TIMEOUT_S:g})")
    p.add_argument("--qos-profile", choices=QOS_PROFILES, default="default",
                   help="QoS preset (default: default, reliable and volatile, as ros2 topic pub; with --once or "
                        "--times transient-local unless --qos-durability says otherwise)")
    p.add_argument("--qos-reliability", choices=RELIABILITY_CHOICES, default=None, help="override the reliability")
    p.add_argument("--qos-durability", choices=DURABILITY_CHOICES, default=None, help="override the durability")
    p.add_argument("--qos-depth", type=positive_int, default=None, help="override the queue depth")
    p.set_defaults(func=cmd_topic_pub)

    p = topic_verbs.add_parser("hz", help="print the receive rate of a topic (like ros2 topic hz)")
    p.add_argument("topic_name", help="topic to measure")
    p.add_argument("--window", "-w", dest="window_size", type=positive_int, default=DEFAULT_HZ_WINDOW,
                   help=f"number of messages the statistics are computed over (default {DEFAULT_HZ_WINDOW})")
    p.add_argument("--use-sim-time", action="store_true", help="measure with /clock instead of wall time")
    p.add_argument("--wall-time", action="store_true", help="measure with wall time (the default)")
    p.add_argument("--timeout", type=positive_float, default=None,
                   help="stop after this many seconds (pvq extension)")
    p.add_argument("--discovery-timeout", type=non_negative_float, default=DEFAULT_DISCOVERY_TIMEOUT_S,
                   help=f"seconds to wait for the topic (default {DEFAULT_DISCOVERY_TIMEOUT_S:g})")
    p.set_defaults(func=cmd_topic_hz)


@verb
def cmd_topic_list(args: argparse.Namespace) -> int:
    """``pvq topic list``: sorted topic names, ``-t`` adds `` [pkg/msg/Type]``."""
    from pvq_nodes.ros.graph import collect_topics, query_node
    with query_node() as node:
        topics = collect_topics(node, args.spin_time, include_hidden=args.include_hidden_topics)
    if args.count_topics:
        write(f"{len(topics)}\n")
        return 0
    lines = [f"{name} [{', '.join(types)}]" if args.show_types else name for name, types in topics]
    write("".join(f"{line}\n" for line in lines))
    return 0


@verb
def cmd_topic_info(args: argparse.Namespace) -> int:
    """``pvq topic info``: the type and the endpoint counts, as ``ros2 topic info`` prints them; ``-v`` adds
    every endpoint (node, GID, QoS)."""
    from pvq_nodes.ros.graph import (TopicNotFoundError, expand_topic, query_node, settled, topic_types,
                                     wait_for_topic_type)
    with query_node() as node:
        topic = expand_topic(node, args.topic_name)
        try:
            wait_for_topic_type(node, topic, args.discovery_timeout)
        except TopicNotFoundError as exc:
            raise RosToolError(f"{exc}; {missing_topic_hint()}") from None
        publishers, subscriptions = settled(
            lambda: (list(node.get_publishers_info_by_topic(topic)),
                     [s for s in node.get_subscriptions_info_by_topic(topic)
                      if s.node_name != node.get_name()]), 0.0)
        types = topic_types(node, topic)
    lines = [f"Type: {', '.join(types)}"]
    if args.verbose:
        lines += ["", f"Publisher count: {len(publishers)}", ""]
        lines += [f"{info}\n" for info in publishers]
        lines += [f"Subscription count: {len(subscriptions)}", ""]
        lines += [f"{info}\n" for info in subscriptions]
    else:
        lines += [f"Publisher count: {len(publishers)}", f"Subscription count: {len(subscriptions)}"]
    write("\n".join(lines).rstrip("\n") + "\n")
    return 0


@verb
def cmd_topic_pub(args: argparse.Namespace) -> int:
    """``pvq topic pub``: build the message from the YAML values and publish it at ``--rate``, printing each
    as ``ros2 topic pub`` does; ``--once`` / ``--times`` wait for a subscription first and for the reliable
    ones' acknowledgements at the end."""
    from rclpy.duration import Duration

    from pvq_nodes.ros.graph import TopicTypeError, expand_topic, message_class, poll_until, query_node
    from pvq_nodes.ros.msg_fields import MessageFieldError, message_from_yaml

    try:
        msg = message_from_yaml(message_class(args.message_type), args.values)
    except (TopicTypeError, MessageFieldError) as exc:
        raise CliError(str(exc)) from None
    times = 1 if args.once else args.times
    wait_for = args.wait_matching_subscriptions
    if wait_for is None:
        wait_for = 1 if times is not None else 0
    qos = pub_qos(args, counted=times is not None)
    with query_node() as node:
        topic = expand_topic(node, args.topic_name)
        publisher = node.create_publisher(type(msg), topic, qos)
        if wait_for and not poll_until(lambda: publisher.get_subscription_count() >= wait_for,
                                       args.discovery_timeout):
            raise RosToolError(f"{topic}: {publisher.get_subscription_count()} of {wait_for} matching "
                               f"subscription(s) within {args.discovery_timeout:g} s; {missing_topic_hint()}")
        if wait_for:
            # the count is this writer's side of each match; a best-effort reader drops what comes before its
            # own side matches (a few hundred ms at most here), so the first message waits that long
            time.sleep(MATCH_GRACE_S)
        write("publisher: beginning loop\n")
        count = 0
        period_s = 1.0 / args.rate
        next_s = time.monotonic()
        while times is None or count < times:
            count += 1
            publisher.publish(msg)
            if args.print_nth and count % args.print_nth == 0:
                write(f"publishing #{count}: {msg}\n\n")
            if times is not None and count >= times:
                break
            next_s += period_s
            time.sleep(max(0.0, next_s - time.monotonic()))
        publisher.wait_for_all_acked(Duration(seconds=max(1.0, args.discovery_timeout)))
    return 0


# ---- topic echo -------------------------------------------------------------------------------------------

def pub_qos(args: argparse.Namespace, *, counted: bool) -> Any:
    """``topic pub``'s writer profile: the preset with the ``--qos-*`` overrides. A ``counted`` run (``--once``,
    ``--times``) of a reliable writer offers transient-local durability unless ``--qos-durability`` says
    otherwise: the writer counts its side of a match first, so a reader whose own side comes after the message
    would miss it, while a transient-local reader (``topic echo`` takes the publishers' durability on) asks
    the writer's history for it, and the writer waits for its acknowledgement before it exits."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    qos = _requested_qos(args)[1]
    if counted and args.qos_durability is None and qos.reliability == ReliabilityPolicy.RELIABLE:
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
    return qos


def _requested_qos(args: argparse.Namespace) -> Any:
    """``(fixed profile or None, base profile)``: fixed when a ``--qos-*`` override is given (no adaptation)."""
    from rclpy.qos import DurabilityPolicy, QoSPresetProfiles, ReliabilityPolicy

    from pvq_nodes.ros.graph import copy_qos
    base = copy_qos(QoSPresetProfiles.get_from_short_key(args.qos_profile))
    if args.qos_reliability is None and args.qos_durability is None and args.qos_depth is None:
        return None, base
    if args.qos_reliability is not None:
        base.reliability = ReliabilityPolicy.get_from_short_key(args.qos_reliability)
    if args.qos_durability is not None:
        base.durability = DurabilityPolicy.get_from_short_key(args.qos_durability)
    if args.qos_depth is not None:
        base.depth = args.qos_depth
    return base, base


def missing_topic_hint(root: str | Path = "runs") -> str:
    """What to try when a topic is not there: ``pvq topic list``, and the domain of the newest run under
    ``root`` (its summary.json) when that is another domain."""
    import json
    import os

    hint = "`pvq topic list` shows the topics on this domain"
    summaries = sorted(Path(root).glob("*/summary.json"), key=lambda p: p.stat().st_mtime)
    for path in reversed(summaries):
        try:
            domain = int(json.loads(path.read_text()).get("domain_id"))
        except (OSError, ValueError, TypeError):
            continue
        if str(domain) != os.environ.get("ROS_DOMAIN_ID", "0"):
            hint += f"; the last run here, {path.parent}, was on ROS_DOMAIN_ID={domain}"
        break
    return hint


@verb
def cmd_topic_echo(args: argparse.Namespace) -> int:
    """``pvq topic echo``: subscribe and print every message as ``ros2 topic echo`` does."""
    from rclpy.executors import SingleThreadedExecutor

    from pvq_nodes.ros.echo import FieldPathError, FilterError, format_echo, select_field, validate_field_path
    from pvq_nodes.ros.graph import (GraphError, TopicNotFoundError, TopicTypeError, adapt_qos, expand_topic,
                                     message_class, query_node, wait_for_publishers, wait_for_topic_type)

    options = echo_options(args)
    predicate = echo_filter(args)
    msg_class = None
    if args.message_type is not None:
        try:
            msg_class = message_class(args.message_type)
        except TopicTypeError as exc:
            raise CliError(str(exc)) from None
    fixed_qos, base_qos = _requested_qos(args)

    with query_node() as node:
        try:
            topic = expand_topic(node, args.topic_name)
        except GraphError as exc:
            raise CliError(str(exc)) from None
        started = time.monotonic()
        if msg_class is None:
            try:
                msg_class = message_class(wait_for_topic_type(node, topic, args.discovery_timeout))
            except TopicNotFoundError as exc:
                raise RosToolError(f"{exc}; {missing_topic_hint()}") from None
            except GraphError as exc:
                raise RosToolError(str(exc)) from None
        try:
            validate_field_path(msg_class, options.field)
        except FieldPathError as exc:
            raise CliError(str(exc)) from None
        check_filter_on(predicate, msg_class, options.field)
        if fixed_qos is not None:
            qos = fixed_qos
        else:
            remaining = max(0.0, args.discovery_timeout - (time.monotonic() - started))
            qos, warnings = adapt_qos(base_qos, wait_for_publishers(node, topic, remaining))
            for warning in warnings:
                print(warning, file=sys.stderr)

        limit = 1 if args.once else args.count
        state: dict[str, Any] = {"printed": 0, "error": None}

        def on_message(msg: Any, info: dict) -> None:
            if (limit is not None and state["printed"] >= limit) or state["error"] is not None:
                return
            if predicate is not None:
                try:
                    if not predicate(select_field(msg, options.field) if options.field else msg):
                        return
                except FilterError as exc:
                    state["error"] = exc
                    return
            write(format_echo(msg, options, info=info))
            state["printed"] += 1

        node.create_subscription(msg_class, topic, on_message, qos)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        try:
            while (limit is None or state["printed"] < limit) and state["error"] is None:
                if deadline is not None:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    executor.spin_once(timeout_sec=min(0.1, left))
                else:
                    executor.spin_once(timeout_sec=0.1)
        finally:
            executor.shutdown(timeout_sec=0)
    if state["error"] is not None:
        raise CliError(f"{state['error']} (on a message of {topic})")
    if state["printed"] == 0 and deadline is not None:
        what = "no message matching --filter" if predicate is not None else "no message"
        raise RosToolError(f"{what} received on {topic} within {args.timeout:g} s")
    return 0


# ---- topic hz ---------------------------------------------------------------------------------------------

@dataclass
class RateMonitor:
    """ros2 topic hz's statistics: intervals between receive times over a sliding window of messages.

    ``on_message(now_ns)`` records a receive time; ``report()`` returns the text to print once at least one
    second of message time has passed since the last report (None otherwise). A jump back in time resets.
    """

    window_size: int = DEFAULT_HZ_WINDOW
    _t0_ns: int = -1
    _tn_ns: int = 0
    _last_printed_ns: int = 0
    _intervals_ns: list[int] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def on_message(self, now_ns: int) -> None:
        with self._lock:
            if now_ns == 0:  # ROS time not started yet (sim time before /clock)
                self._intervals_ns.clear()
                return
            if self._t0_ns < 0 or self._t0_ns > now_ns:
                self._t0_ns = now_ns
                self._tn_ns = now_ns
                self._intervals_ns.clear()
            else:
                self._intervals_ns.append(now_ns - self._tn_ns)
                self._tn_ns = now_ns
            if len(self._intervals_ns) > self.window_size:
                del self._intervals_ns[0]

    def statistics(self) -> tuple[float, float, float, float, int] | None:
        """(rate_hz, min_s, max_s, std_dev_s, window) of the current window, None before two messages."""
        with self._lock:
            intervals = list(self._intervals_ns)
        if not intervals:
            return None
        n = len(intervals)
        mean = sum(intervals) / n
        rate = 1e9 / mean if mean > 0 else 0.0
        std_dev = math.sqrt(sum((x - mean) ** 2 for x in intervals) / n)
        return rate, min(intervals) * 1e-9, max(intervals) * 1e-9, std_dev * 1e-9, n

    def report(self) -> str | None:
        with self._lock:
            if not self._intervals_ns:
                return None
            if self._last_printed_ns == 0:
                self._last_printed_ns = self._tn_ns
                return None
            if self._tn_ns < self._last_printed_ns + 1_000_000_000:
                return None
            self._last_printed_ns = self._tn_ns
        stats = self.statistics()
        if stats is None:
            return None
        rate, min_s, max_s, std_s, window = stats
        return f"average rate: {rate:.3f}\n\tmin: {min_s:.3f}s max: {max_s:.3f}s std dev: {std_s:.5f}s window: {window}\n"


@verb
def cmd_topic_hz(args: argparse.Namespace) -> int:
    """``pvq topic hz``: the receive rate, printed every second of (wall or ROS) time."""
    from rclpy.executors import SingleThreadedExecutor

    from pvq_nodes.ros.graph import (GraphError, adapt_qos, expand_topic, message_class, query_node,
                                     sensor_data_qos, wait_for_publishers, wait_for_topic_type)

    with query_node(use_sim_time=args.use_sim_time) as node:
        try:
            topic = expand_topic(node, args.topic_name)
        except GraphError as exc:
            raise CliError(str(exc)) from None
        try:
            msg_class = message_class(wait_for_topic_type(node, topic, args.discovery_timeout))
        except GraphError as exc:
            raise RosToolError(str(exc)) from None
        qos, warnings = adapt_qos(sensor_data_qos(), wait_for_publishers(node, topic, args.discovery_timeout))
        for warning in warnings:
            print(warning, file=sys.stderr)
        monitor = RateMonitor(window_size=args.window_size)
        clock = node.get_clock()
        received = {"count": 0}

        def on_message(_raw: bytes) -> None:
            received["count"] += 1
            monitor.on_message(clock.now().nanoseconds)

        node.create_subscription(msg_class, topic, on_message, qos, raw=True)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        try:
            while deadline is None or time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)
                text = monitor.report()
                if text is not None:
                    write(text)
        finally:
            executor.shutdown(timeout_sec=0)
    if received["count"] == 0 and args.timeout is not None:
        raise RosToolError(f"no message received on {topic} within {args.timeout:g} s")
    return 0
