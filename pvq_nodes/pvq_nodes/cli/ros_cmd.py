"""``pvq topic``, ``pvq node`` and ``pvq bag``: the ``ros2 topic/node/bag`` verbs people use, without ros2cli.

* ``pvq topic list [-t] [-c] [--include-hidden-topics] [--spin-time S]``
* ``pvq topic echo TOPIC [TYPE] [--once] [-n N] [--csv] [--field a.b] [--filter EXPR] [-i] [--no-arr]
  [--no-str] [--full-length] [--truncate-length N] [--flow-style] [--timeout S] [--qos-profile P]
  [--qos-reliability R] [--qos-durability D] [--qos-depth N] [--discovery-timeout S]``: prints exactly what
  ``ros2 topic echo`` prints (see :mod:`pvq_nodes.ros.echo`); the QoS starts from ``sensor_data`` and adapts
  to the publishers unless a ``--qos-*`` option is given. ``--filter EXPR`` prints only the messages for which
  the Python expression over ``m`` is true (a bad expression is an error, exit 2, before or when it first
  fails); ``-i`` prints the message info (DDS source/received timestamps, sequence numbers) before each.
* ``pvq topic hz TOPIC [--window N] [--use-sim-time] [--timeout S]``: ``average rate: ...`` every second.
* ``pvq node list [-a] [-c] [--spin-time S]``
* ``pvq bag info BAG``, ``pvq bag echo BAG TOPIC [echo flags, --filter]``,
  ``pvq bag plot BAG --topic T [--field F ...] [--topic T2 ...] [--out PNG]``. A bag whose recorder was killed
  (MCAP data, no ``metadata.yaml``) is recovered (:func:`pvq_nodes.ros.bag.recover_bag`): a note on stderr
  says so, ``bag info`` adds a ``Recovered:`` line, and every complete message up to the kill is read.

Exit codes: 0 success (also Ctrl-C while echoing), 2 bad arguments (unknown type, bad field, missing bag),
1 runtime failure (topic not found within the discovery timeout, no message before ``--timeout``, unreadable
bag). Errors are one line ``pvq: error: ...`` on stderr. Deviations from ros2: ``--timeout`` that expires
before any message is an error (exit 1) rather than a silent exit 0, and QoS warnings go to stderr.

The ROS-dependent modules are imported inside the verbs, so ``pvq bag info`` works without rclpy.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pvq_nodes.cli import CliError

DEFAULT_DISCOVERY_TIMEOUT_S = 5.0
DEFAULT_SPIN_TIME_S = 0.5
DEFAULT_HZ_WINDOW = 10000
QOS_PROFILES = ("sensor_data", "system_default", "default", "services_default", "parameters",
                "parameter_events", "action_status_default", "best_available", "rosout_default")
RELIABILITY_CHOICES = ("system_default", "reliable", "best_effort", "best_available")
DURABILITY_CHOICES = ("system_default", "transient_local", "volatile", "best_available")


class RosToolError(Exception):
    """A runtime failure of a verb (exit code 1): nothing published, unreadable bag, ..."""


# ---- argument types ---------------------------------------------------------------------------------------

def _number_type(convert: Callable[[str], Any], valid: Callable[[Any], bool], what: str) -> Callable[[str], Any]:
    """An argparse ``type``: ``convert(text)`` if that works and is ``valid``, else the error "must be WHAT"."""
    def parse(text: str) -> Any:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if not valid(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value
    return parse


_positive_float = _number_type(float, lambda v: v > 0 and math.isfinite(v), "a positive number")
_non_negative_float = _number_type(float, lambda v: v >= 0 and math.isfinite(v), "a non-negative number")
_positive_int = _number_type(int, lambda v: v > 0, "a positive integer")
_non_negative_int = _number_type(int, lambda v: v >= 0, "a non-negative integer")


# ---- registration -----------------------------------------------------------------------------------------

def _add_format_arguments(parser: argparse.ArgumentParser) -> None:
    from pvq_nodes.ros.echo import DEFAULT_TRUNCATE_LENGTH

    parser.add_argument("--csv", action="store_true",
                        help="output all recursive fields separated by commas (e.g. for plotting)")
    parser.add_argument("--field", default=None,
                        help="echo a selected field of a message; use '.' to select sub-fields "
                             "(e.g. header.stamp)")
    parser.add_argument("--full-length", "-f", action="store_true",
                        help="output all elements of arrays and all characters of strings "
                             "(by default they are truncated after --truncate-length)")
    parser.add_argument("--truncate-length", "-l", type=_non_negative_int, default=DEFAULT_TRUNCATE_LENGTH,
                        help=f"length to truncate arrays, bytes and strings to (default {DEFAULT_TRUNCATE_LENGTH})")
    parser.add_argument("--no-arr", action="store_true", help="don't print array fields of messages")
    parser.add_argument("--no-str", action="store_true", help="don't print string fields of messages")
    parser.add_argument("--flow-style", action="store_true",
                        help="print sequences in flow style (not with --csv)")
    parser.add_argument("--filter", dest="filter_expr", default=None, metavar="EXPR",
                        help="Python expression to filter the messages printed; it can use Python builtins, "
                             "math and m (the message, or the --field selected)")
    parser.add_argument("-n", "--count", type=_positive_int, default=None,
                        help="exit after printing N messages (pvq extension)")


def _add_command(subparsers: argparse._SubParsersAction, name: str, help_text: str) -> argparse._SubParsersAction:
    """Command ``name`` (``pvq topic``, ...), which needs a verb; returns the action to add the verbs to."""
    command = subparsers.add_parser(name, help=help_text)
    verbs = command.add_subparsers(dest="verb", metavar="VERB", parser_class=type(command))
    verbs.required = True
    return verbs


def _add_spin_time(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--spin-time", type=_non_negative_float, default=DEFAULT_SPIN_TIME_S,
                        help=f"seconds to wait for discovery (default {DEFAULT_SPIN_TIME_S})")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``topic``, ``node`` and ``bag`` commands to the ``pvq`` parser."""
    topic_verbs = _add_command(subparsers, "topic", "list, echo and measure topics (like ros2 topic)")

    p = topic_verbs.add_parser("list", help="list the topics of the graph")
    p.add_argument("-t", "--show-types", action="store_true", help="add the type of each topic")
    p.add_argument("-c", "--count-topics", action="store_true", help="only print the number of topics")
    p.add_argument("--include-hidden-topics", action="store_true", help="also list hidden topics")
    _add_spin_time(p)
    p.set_defaults(func=cmd_topic_list)

    p = topic_verbs.add_parser("echo", help="print the messages of a topic (like ros2 topic echo)")
    p.add_argument("topic_name", help="topic to listen to, e.g. /grid/state")
    p.add_argument("message_type", nargs="?", default=None,
                   help="type of the messages, e.g. pvq_msgs/msg/FeederState (default: from the graph)")
    _add_format_arguments(p)
    p.add_argument("--once", action="store_true", help="print the first message received and exit")
    p.add_argument("-i", "--include-message-info", action="store_true",
                   help="also print the message info (source/received timestamps, sequence numbers)")
    p.add_argument("--timeout", type=_positive_float, default=None,
                   help="give up after this many seconds of listening")
    p.add_argument("--discovery-timeout", type=_non_negative_float, default=DEFAULT_DISCOVERY_TIMEOUT_S,
                   help=f"seconds to wait for the topic / its publishers (default {DEFAULT_DISCOVERY_TIMEOUT_S:g})")
    p.add_argument("--qos-profile", choices=QOS_PROFILES, default="sensor_data",
                   help="QoS preset to start from (default sensor_data)")
    p.add_argument("--qos-reliability", choices=RELIABILITY_CHOICES, default=None,
                   help="override the reliability (disables the adaptation to the publishers)")
    p.add_argument("--qos-durability", choices=DURABILITY_CHOICES, default=None,
                   help="override the durability (disables the adaptation to the publishers)")
    p.add_argument("--qos-depth", type=_positive_int, default=None, help="override the queue depth")
    p.set_defaults(func=cmd_topic_echo)

    p = topic_verbs.add_parser("hz", help="print the receive rate of a topic (like ros2 topic hz)")
    p.add_argument("topic_name", help="topic to measure")
    p.add_argument("--window", "-w", dest="window_size", type=_positive_int, default=DEFAULT_HZ_WINDOW,
                   help=f"number of messages the statistics are computed over (default {DEFAULT_HZ_WINDOW})")
    p.add_argument("--use-sim-time", action="store_true", help="measure with /clock instead of wall time")
    p.add_argument("--wall-time", action="store_true", help="measure with wall time (the default)")
    p.add_argument("--timeout", type=_positive_float, default=None,
                   help="stop after this many seconds (pvq extension)")
    p.add_argument("--discovery-timeout", type=_non_negative_float, default=DEFAULT_DISCOVERY_TIMEOUT_S,
                   help=f"seconds to wait for the topic (default {DEFAULT_DISCOVERY_TIMEOUT_S:g})")
    p.set_defaults(func=cmd_topic_hz)

    node_verbs = _add_command(subparsers, "node", "list the nodes of the graph (like ros2 node)")
    p = node_verbs.add_parser("list", help="list the nodes of the graph")
    p.add_argument("-a", "--all", action="store_true", help="also list hidden nodes")
    p.add_argument("-c", "--count-nodes", action="store_true", help="only print the number of nodes")
    _add_spin_time(p)
    p.set_defaults(func=cmd_node_list)

    bag_verbs = _add_command(subparsers, "bag", "inspect rosbag2 bags (like ros2 bag)")
    p = bag_verbs.add_parser("info", help="summary of a bag (like ros2 bag info)")
    p.add_argument("bag", help="bag folder")
    p.set_defaults(func=cmd_bag_info)

    p = bag_verbs.add_parser("echo", help="print the messages of one topic of a bag")
    p.add_argument("bag", help="bag folder")
    p.add_argument("topic_name", help="topic to print")
    _add_format_arguments(p)
    p.set_defaults(func=cmd_bag_echo)

    p = bag_verbs.add_parser("plot", help="time series of numeric fields of a bag (PNG)")
    p.add_argument("bag", help="bag folder")
    p.add_argument("--topic", action=_TopicAction, dest="series", default=None,
                   help="topic to plot (repeatable); the --field options after it belong to it")
    p.add_argument("--field", action=_FieldAction, dest="series", default=None,
                   help="numeric field of the last --topic, '.'-separated (repeatable; default: every "
                        "numeric field outside the header)")
    p.add_argument("--out", default=None, help="PNG file to write (default: <bag>.png next to the bag)")
    p.set_defaults(func=cmd_bag_plot)


class _TopicAction(argparse.Action):
    def __call__(self, parser: Any, namespace: Any, values: Any, option_string: Any = None) -> None:
        series = list(getattr(namespace, self.dest) or [])
        series.append((values, []))
        setattr(namespace, self.dest, series)


class _FieldAction(argparse.Action):
    def __call__(self, parser: Any, namespace: Any, values: Any, option_string: Any = None) -> None:
        series = list(getattr(namespace, self.dest) or [])
        if not series:
            raise CliError(f"--field {values}: give the --topic it belongs to first")
        series[-1][1].append(values)
        setattr(namespace, self.dest, series)


# ---- shared helpers ---------------------------------------------------------------------------------------

def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _install_interrupt_handlers() -> dict[int, Any]:
    """SIGINT and SIGTERM raise KeyboardInterrupt in the verb, even when started with SIGINT ignored.

    A shell starts background jobs (``pvq topic echo ... &``) with SIGINT ignored, and rclpy installs no
    signal handler for the verbs' own contexts; without this, ``kill -INT`` would not end an echo.
    """
    previous: dict[int, Any] = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[signum] = signal.signal(signum, _interrupt)
        except ValueError:  # not the main thread (e.g. called from a test harness thread)
            pass
    return previous


def _verb(func: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Run a verb: runtime errors -> one line and exit 1; Ctrl-C, SIGTERM or a closed stdout -> exit 0."""

    def run(args: argparse.Namespace) -> int:
        from pvq_nodes.ros.bag import BagError, BagNotFoundError
        try:
            from rclpy.executors import ExternalShutdownException
        except ImportError:  # pragma: no cover - only without ROS
            ExternalShutdownException = KeyboardInterrupt  # noqa: N806
        previous = _install_interrupt_handlers()
        try:
            return func(args)
        except BagNotFoundError as exc:
            raise CliError(str(exc)) from None
        except (RosToolError, BagError) as exc:
            print(f"pvq: error: {exc}", file=sys.stderr)
            return 1
        except (KeyboardInterrupt, ExternalShutdownException):
            return 0
        except BrokenPipeError:
            # the reader went away (``| head``): point stdout at /dev/null so the exit flush cannot fail
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            return 0
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)

    run.__name__ = func.__name__
    run.__doc__ = func.__doc__
    return run


def _echo_options(args: argparse.Namespace) -> Any:
    from pvq_nodes.ros.echo import EchoOptions, FieldPathError, parse_field_path
    if args.csv and args.flow_style:
        raise CliError("--flow-style is not available with --csv")
    try:
        path = parse_field_path(args.field)
    except FieldPathError as exc:
        raise CliError(str(exc)) from None
    return EchoOptions(csv=args.csv, field=path,
                       truncate_length=None if args.full_length else args.truncate_length,
                       no_arr=args.no_arr, no_str=args.no_str, flow_style=args.flow_style,
                       include_message_info=bool(getattr(args, "include_message_info", False)))


def _echo_filter(args: argparse.Namespace) -> Callable[[Any], bool] | None:
    """The ``--filter`` predicate (None without one); a bad expression is a :class:`CliError`."""
    from pvq_nodes.ros.echo import FilterError, compile_filter
    if args.filter_expr is None:
        return None
    try:
        return compile_filter(args.filter_expr)
    except FilterError as exc:
        raise CliError(str(exc)) from None


def _check_filter_on(predicate: Callable[[Any], bool] | None, msg_class: type, path: tuple[str, ...]) -> None:
    """Reject a filter naming an unknown name or field, on a default message, before listening."""
    from pvq_nodes.ros.echo import FilterError, check_filter, select_field
    if predicate is None:
        return
    sample = msg_class()
    try:
        check_filter(predicate, select_field(sample, path) if path else sample)
    except FilterError as exc:
        raise CliError(str(exc)) from None


def _note_recovered(info: Any) -> None:
    """One line on stderr when the bag was not closed by its writer (see :func:`pvq_nodes.ros.bag.recover_bag`)."""
    if info.recovery:
        print(f"pvq: note: bag {info.path}: {info.recovery}", file=sys.stderr)


def _write(text: str) -> None:
    sys.stdout.write(text)
    sys.stdout.flush()


# ---- topic list / node list -------------------------------------------------------------------------------

@_verb
def cmd_topic_list(args: argparse.Namespace) -> int:
    """``pvq topic list``: sorted topic names, ``-t`` adds `` [pkg/msg/Type]``."""
    from pvq_nodes.ros.graph import collect_topics, query_node
    with query_node() as node:
        topics = collect_topics(node, args.spin_time, include_hidden=args.include_hidden_topics)
    if args.count_topics:
        _write(f"{len(topics)}\n")
        return 0
    lines = [f"{name} [{', '.join(types)}]" if args.show_types else name for name, types in topics]
    _write("".join(f"{line}\n" for line in lines))
    return 0


@_verb
def cmd_node_list(args: argparse.Namespace) -> int:
    """``pvq node list``: sorted fully-qualified node names (hidden ones with ``-a``)."""
    from pvq_nodes.ros.graph import collect_nodes, query_node
    with query_node() as node:
        names = collect_nodes(node, args.spin_time, include_hidden=args.all)
    if args.count_nodes:
        _write(f"{len(names)}\n")
    else:
        _write("".join(f"{name}\n" for name in names))
    return 0


# ---- topic echo -------------------------------------------------------------------------------------------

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


@_verb
def cmd_topic_echo(args: argparse.Namespace) -> int:
    """``pvq topic echo``: subscribe and print every message as ``ros2 topic echo`` does."""
    from rclpy.executors import SingleThreadedExecutor

    from pvq_nodes.ros.echo import FieldPathError, FilterError, format_echo, select_field, validate_field_path
    from pvq_nodes.ros.graph import (GraphError, TopicTypeError, adapt_qos, expand_topic, message_class,
                                     query_node, wait_for_publishers, wait_for_topic_type)

    options = _echo_options(args)
    predicate = _echo_filter(args)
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
            except GraphError as exc:
                raise RosToolError(str(exc)) from None
        try:
            validate_field_path(msg_class, options.field)
        except FieldPathError as exc:
            raise CliError(str(exc)) from None
        _check_filter_on(predicate, msg_class, options.field)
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
            _write(format_echo(msg, options, info=info))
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


@_verb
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
                    _write(text)
        finally:
            executor.shutdown(timeout_sec=0)
    if received["count"] == 0 and args.timeout is not None:
        raise RosToolError(f"no message received on {topic} within {args.timeout:g} s")
    return 0


# ---- bag info / echo / plot -------------------------------------------------------------------------------

@_verb
def cmd_bag_info(args: argparse.Namespace) -> int:
    """``pvq bag info``: what ``ros2 bag info`` prints."""
    from pvq_nodes.ros.bag import format_bag_info, read_bag_info
    info = read_bag_info(args.bag)
    _note_recovered(info)
    _write(format_bag_info(info))
    return 0


def _rclpy_class_or_none(msgtype: str) -> type | None:
    try:
        from pvq_nodes.ros.graph import GraphError, message_class
    except ImportError:  # pragma: no cover - no rclpy: rosbags' own classes are used
        return None
    try:
        return message_class(msgtype)
    except GraphError:
        return None


@_verb
def cmd_bag_echo(args: argparse.Namespace) -> int:
    """``pvq bag echo``: the messages of one topic of a bag, formatted like ``pvq topic echo``.

    Messages are decoded into the rclpy class when it imports (identical output to a live echo), otherwise
    with the definitions embedded in the bag.
    """
    from pvq_nodes.ros.bag import read_bag_info, read_messages
    from pvq_nodes.ros.echo import FieldPathError, FilterError, format_echo, select_field, validate_field_path

    options = _echo_options(args)
    predicate = _echo_filter(args)
    info = read_bag_info(args.bag)
    _note_recovered(info)
    try:
        summary = info.topic(args.topic_name)
    except KeyError:
        raise CliError(f"bag {info.path} has no topic {args.topic_name} "
                       f"(topics: {', '.join(t.name for t in info.topics) or 'none'})") from None
    msg_class = _rclpy_class_or_none(summary.msgtype)
    if msg_class is not None:
        try:
            validate_field_path(msg_class, options.field)
        except FieldPathError as exc:
            raise CliError(str(exc)) from None
        _check_filter_on(predicate, msg_class, options.field)
        from rclpy.serialization import deserialize_message
    printed = 0
    for message, reader in read_messages(info.path, [args.topic_name]):
        if msg_class is not None:
            msg = deserialize_message(message.rawdata, msg_class)
            typestore = None
        else:
            msg = reader.deserialize(message.rawdata, message.msgtype)
            typestore = reader.typestore
        try:
            if predicate is not None and not predicate(select_field(msg, options.field) if options.field else msg):
                continue
            _write(format_echo(msg, options, typestore=typestore))
        except (FieldPathError, FilterError) as exc:
            raise CliError(str(exc)) from None
        printed += 1
        if args.count is not None and printed >= args.count:
            break
    return 0


def _numeric_leaves(value: Any, prefix: str) -> list[str]:
    """Dotted paths of the numeric fields (scalars or numeric arrays) of a rosbags message."""
    import numpy
    from dataclasses import fields as dataclass_fields, is_dataclass

    paths: list[str] = []
    for f in dataclass_fields(value):
        if f.name.startswith("__") or f.name.isupper():  # rosbags' __msgtype__ and the constants
            continue
        item = getattr(value, f.name)
        path = f"{prefix}{f.name}"
        if is_dataclass(item):
            paths += _numeric_leaves(item, f"{path}.")
        elif isinstance(item, (bool, int, float, numpy.number, numpy.bool_)):
            paths.append(path)
        elif isinstance(item, numpy.ndarray) and item.dtype.kind in "biuf":
            paths.append(path)
    return paths


def _field_value(msg: Any, path: str) -> Any:
    value = msg
    for name in path.split("."):
        value = getattr(value, name)
    return value


@_verb
def cmd_bag_plot(args: argparse.Namespace) -> int:
    """``pvq bag plot``: one panel per (topic, field), x = receive time since the start of the bag."""
    import numpy

    from pvq_nodes.ros.bag import read_bag_info, read_messages
    from pvq_nodes.ros.echo import FieldPathError, select_field

    if not args.series:
        raise CliError("bag plot: give at least one --topic (with optional --field options after it)")
    info = read_bag_info(args.bag)
    _note_recovered(info)
    known = {t.name: t for t in info.topics}
    for topic, _ in args.series:
        if topic not in known:
            raise CliError(f"bag {info.path} has no topic {topic} (topics: {', '.join(known) or 'none'})")
    topics = list(dict.fromkeys(topic for topic, _ in args.series))
    samples: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
    for message, reader in read_messages(info.path, topics):
        samples[message.topic].append((message.timestamp_ns, reader.deserialize(message.rawdata, message.msgtype)))

    panels: list[tuple[str, str, numpy.ndarray, numpy.ndarray, list[str]]] = []
    for topic, fields in args.series:
        rows = samples[topic]
        if not rows:
            raise RosToolError(f"bag {info.path}: topic {topic} has no messages to plot")
        wanted = fields or [p for p in _numeric_leaves(rows[0][1], "") if not p.startswith("header.")]
        if not wanted:
            raise CliError(f"topic {topic} has no numeric field to plot")
        for path in wanted:
            try:
                select_field(rows[0][1], [p for p in path.split(".") if p])
            except FieldPathError as exc:
                raise CliError(f"topic {topic}: {exc}") from None
            values = [_field_value(msg, path) for _, msg in rows]
            times_s = numpy.array([(t - info.start_ns) * 1e-9 for t, _ in rows])
            first = values[0]
            if isinstance(first, numpy.ndarray):
                if first.dtype.kind not in "biuf":
                    raise CliError(f"topic {topic}: field {path} is not numeric ({first.dtype})")
                width = max(len(v) for v in values)
                data = numpy.full((len(values), width), numpy.nan)
                for k, v in enumerate(values):
                    data[k, :len(v)] = v
                labels = [f"{path}[{i}]" for i in range(width)]
            elif isinstance(first, (bool, int, float, numpy.number, numpy.bool_)):
                data = numpy.array(values, dtype=float).reshape(-1, 1)
                labels = [path]
            else:
                raise CliError(f"topic {topic}: field {path} is not numeric ({type(first).__name__})")
            panels.append((topic, path, times_s, data, labels))

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(args.out) if args.out else info.path.parent / f"{info.path.name}.png"
    fig, axes = plt.subplots(len(panels), 1, sharex=True, squeeze=False, figsize=(9, 2.2 * len(panels) + 0.8))
    for ax, (topic, path, times_s, data, labels) in zip(axes[:, 0], panels):
        for column, label in enumerate(labels):
            ax.plot(times_s, data[:, column], label=label, linewidth=1.0)
        ax.set_title(f"{topic}  {path}", fontsize=9)
        ax.grid(True, alpha=0.3)
        if 1 < len(labels) <= 12:
            ax.legend(fontsize=7, loc="best")
    axes[-1, 0].set_xlabel("receive time since the start of the bag (s)")
    fig.tight_layout()
    try:
        fig.savefig(out, dpi=110)
    except OSError as exc:
        raise RosToolError(f"cannot write {out}: {exc}") from None
    finally:
        plt.close(fig)
    _write(f"wrote {out}\n")
    return 0


__all__ = ["RateMonitor", "RosToolError", "register", "cmd_topic_list", "cmd_topic_echo", "cmd_topic_hz",
           "cmd_node_list", "cmd_bag_info", "cmd_bag_echo", "cmd_bag_plot"]

