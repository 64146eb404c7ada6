"""What the ``pvq topic``, ``node`` and ``bag`` verbs share: argument types, the verb wrapper, echo options.

A verb (:func:`verb`) turns a runtime failure into one line and exit code 1, a bad argument into
:class:`~pvq_nodes.cli.CliError` (exit 2), and Ctrl-C, SIGTERM or a closed stdout into exit code 0. ROS
modules are imported inside the functions, so ``pvq bag`` works without rclpy.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from typing import Any, Callable

from pvq_nodes.cli import CliError

__all__ = ["DEFAULT_DISCOVERY_TIMEOUT_S", "DEFAULT_SPIN_TIME_S", "RosToolError", "add_command",
           "add_format_arguments", "add_spin_time", "check_filter_on", "echo_filter", "echo_options",
           "non_negative_float", "non_negative_int", "note_recovered", "positive_float", "positive_int", "verb",
           "write"]

DEFAULT_DISCOVERY_TIMEOUT_S = 5.0
DEFAULT_SPIN_TIME_S = 0.5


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


positive_float = _number_type(float, lambda v: v > 0 and math.isfinite(v), "a positive number")
non_negative_float = _number_type(float, lambda v: v >= 0 and math.isfinite(v), "a non-negative number")
positive_int = _number_type(int, lambda v: v > 0, "a positive integer")
non_negative_int = _number_type(int, lambda v: v >= 0, "a non-negative integer")


# ---- arguments ------------------------------------------------------------------------------------------

def add_format_arguments(parser: argparse.ArgumentParser) -> None:
    from pvq_nodes.ros.echo import DEFAULT_TRUNCATE_LENGTH

    parser.add_argument("--csv", action="store_true",
                        help="output all recursive fields separated by commas (e.g. for plotting)")
    parser.add_argument("--field", default=None,
                        help="echo a selected field of a message; use '.' to select sub-fields "
                             "(e.g. header.stamp)")
    parser.add_argument("--full-length", "-f", action="store_true",
                        help="output all elements of arrays and all characters of strings "
                             "(by default they are truncated after --truncate-length)")
    parser.add_argument("--truncate-length", "-l", type=non_negative_int, default=DEFAULT_TRUNCATE_LENGTH,
                        help=f"length to truncate arrays, bytes and strings to (default {DEFAULT_TRUNCATE_LENGTH})")
    parser.add_argument("--no-arr", action="store_true", help="don't print array fields of messages")
    parser.add_argument("--no-str", action="store_true", help="don't print string fields of messages")
    parser.add_argument("--flow-style", action="store_true",
                        help="print sequences in flow style (not with --csv)")
    parser.add_argument("--filter", dest="filter_expr", default=None, metavar="EXPR",
                        help="Python expression to filter the messages printed; it can use Python builtins, "
                             "math and m (the message, or the --field selected)")
    parser.add_argument("-n", "--count", type=positive_int, default=None,
                        help="exit after printing N messages (pvq extension)")


def add_command(subparsers: argparse._SubParsersAction, name: str, help_text: str) -> argparse._SubParsersAction:
    """Command ``name`` (``pvq topic``, ...), which needs a verb; returns the action to add the verbs to."""
    command = subparsers.add_parser(name, help=help_text)
    verbs = command.add_subparsers(dest="verb", metavar="VERB", parser_class=type(command))
    verbs.required = True
    return verbs


def add_list_verb(verbs: argparse._SubParsersAction, things: str, func: Callable[[argparse.Namespace], int], *,
                  hidden_help: str) -> argparse.ArgumentParser:
    """The ``list`` verb of ``pvq topic`` / ``pvq service``, with ros2's options: ``-t/--show-types``,
    ``-c/--count-<things>``, ``--include-hidden-<things>`` and ``--spin-time``."""
    p = verbs.add_parser("list", help=f"list the {things} of the graph")
    p.add_argument("-t", "--show-types", action="store_true", help=f"add the type of each {things[:-1]}")
    p.add_argument("-c", f"--count-{things}", action="store_true", help=f"only print the number of {things}")
    p.add_argument(f"--include-hidden-{things}", action="store_true", help=hidden_help)
    add_spin_time(p)
    p.set_defaults(func=func)
    return p


def add_spin_time(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--spin-time", type=non_negative_float, default=DEFAULT_SPIN_TIME_S,
                        help=f"seconds to wait for discovery (default {DEFAULT_SPIN_TIME_S})")


# ---- running a verb ---------------------------------------------------------------------------------------

#: Signals :func:`_interrupt` was called for in this process (a verb ends with 0 after one).
_INTERRUPTS: list[int] = []


def _interrupt(signum: int, frame: object) -> None:
    _INTERRUPTS.append(signum)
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


def verb(func: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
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
        except RuntimeError:
            # the KeyboardInterrupt of a signal raised inside a pybind11 call of rclpy comes out as "Unable to
            # convert call argument ..." (seen in CI, in take_message, with SIGTERM): an interrupt too
            if _INTERRUPTS:
                return 0
            raise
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


def echo_options(args: argparse.Namespace) -> Any:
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


def echo_filter(args: argparse.Namespace) -> Callable[[Any], bool] | None:
    """The ``--filter`` predicate (None without one); a bad expression is a :class:`CliError`."""
    from pvq_nodes.ros.echo import FilterError, compile_filter
    if args.filter_expr is None:
        return None
    try:
        return compile_filter(args.filter_expr)
    except FilterError as exc:
        raise CliError(str(exc)) from None


def check_filter_on(predicate: Callable[[Any], bool] | None, msg_class: type, path: tuple[str, ...]) -> None:
    """Reject a filter naming an unknown name or field, on a default message, before listening."""
    from pvq_nodes.ros.echo import FilterError, check_filter, select_field
    if predicate is None:
        return
    sample = msg_class()
    try:
        check_filter(predicate, select_field(sample, path) if path else sample)
    except FilterError as exc:
        raise CliError(str(exc)) from None


def note_recovered(info: Any) -> None:
    """One line on stderr when the bag was not closed by its writer (see :func:`pvq_nodes.ros.bag.recover_bag`)."""
    if info.recovery:
        print(f"pvq: note: bag {info.path}: {info.recovery}", file=sys.stderr)


def write(text: str) -> None:
    sys.stdout.write(text)
    sys.stdout.flush()


def spin_viewer(node: Any, bridge: Any, timeout_s: float | None, *, prog: str,
                topics_text: Callable[[list[str]], str], not_shown: str) -> None:
    """Spin ``node`` until ``timeout_s`` (None: until Ctrl-C), with a line ``prog: <topics_text>`` each time the
    number of ``bridge.topics`` changes and, at the end, ``prog: <not_shown>: topic: reason`` for each of
    ``bridge.skipped`` (``pvq foxglove`` and ``pvq hmi``)."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    deadline = time.monotonic() + timeout_s if timeout_s else None
    said = 0
    try:
        while deadline is None or time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
            if len(bridge.topics) != said:
                said = len(bridge.topics)
                sys.stderr.write(f"{prog}: {topics_text(bridge.topics)}\n")
    finally:
        for topic, reason in sorted(bridge.skipped.items()):
            sys.stderr.write(f"{prog}: {not_shown}: {topic}: {reason}\n")
