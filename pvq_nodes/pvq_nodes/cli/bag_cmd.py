"""``pvq bag info``, ``pvq bag echo`` and ``pvq bag plot``: the recorded bags, read without rclpy if need be.

A bag whose recorder was killed (MCAP data, no ``metadata.yaml``) is recovered
(:func:`pvq_nodes.ros.bag.recover_bag`): a note on stderr says so, ``bag info`` adds a ``Recovered:`` line,
and every complete message up to the kill is read.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pvq_nodes.cli import CliError

from .ros_tool import (RosToolError, add_command, add_format_arguments, check_filter_on, echo_filter,
                       echo_options, note_recovered, verb, write)

__all__ = ["cmd_bag_echo", "cmd_bag_info", "cmd_bag_plot", "register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``bag`` command to the ``pvq`` parser."""
    bag_verbs = add_command(subparsers, "bag", "inspect rosbag2 bags (like ros2 bag)")
    p = bag_verbs.add_parser("info", help="summary of a bag (like ros2 bag info)")
    p.add_argument("bag", help="bag folder")
    p.set_defaults(func=cmd_bag_info)

    p = bag_verbs.add_parser("echo", help="print the messages of one topic of a bag")
    p.add_argument("bag", help="bag folder")
    p.add_argument("topic_name", help="topic to print")
    add_format_arguments(p)
    p.set_defaults(func=cmd_bag_echo)

    p = bag_verbs.add_parser("plot", help="time series of numeric fields of a bag (PNG)")
    p.add_argument("bag", help="bag folder")
    p.add_argument("--topic", action=_TopicAction, dest="series", default=None,
                   help="topic to plot (repeatable); the --field options after it belong to it")
    p.add_argument("--field", action=_FieldAction, dest="series", default=None,
                   help="numeric field of the last --topic, '.'-separated (repeatable; default: every "
                        "numeric field outside the header)")
    p.add_argument("--out", default=None, help="PNG file to write (default: <bag>.png next to the bag)")
    p.add_argument("--time", choices=("stamp", "receive"), default="stamp",
                   help="x axis: the messages' header stamps, sim time (default; receive time for a topic without "
                        "stamps), or the receive time since the start of the bag")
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


@verb
def cmd_bag_info(args: argparse.Namespace) -> int:
    """``pvq bag info``: what ``ros2 bag info`` prints."""
    from pvq_nodes.ros.bag import format_bag_info, read_bag_info
    info = read_bag_info(args.bag)
    note_recovered(info)
    write(format_bag_info(info))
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


@verb
def cmd_bag_echo(args: argparse.Namespace) -> int:
    """``pvq bag echo``: the messages of one topic of a bag, formatted like ``pvq topic echo``.

    Messages are decoded into the rclpy class when it imports (identical output to a live echo), otherwise
    with the definitions embedded in the bag; so is a bag recorded with another version of the message (one
    from before a field was added), whose bytes the current class cannot read.
    """
    from pvq_nodes.ros.bag import read_bag_info, read_messages
    from pvq_nodes.ros.echo import FieldPathError, FilterError, format_echo, select_field, validate_field_path

    options = echo_options(args)
    predicate = echo_filter(args)
    info = read_bag_info(args.bag)
    note_recovered(info)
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
        check_filter_on(predicate, msg_class, options.field)
        from rclpy.serialization import deserialize_message
    printed = 0
    for message, reader in read_messages(info.path, [args.topic_name]):
        if msg_class is not None:
            try:
                msg = deserialize_message(message.rawdata, msg_class)
                typestore = None
            except RuntimeError:           # rclpy's RMWError: not this version of the message
                msg_class = None
        if msg_class is None:
            msg = reader.deserialize(message.rawdata, message.msgtype)
            typestore = reader.typestore
        try:
            if predicate is not None and not predicate(select_field(msg, options.field) if options.field else msg):
                continue
            write(format_echo(msg, options, typestore=typestore))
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


@verb
def cmd_bag_plot(args: argparse.Namespace) -> int:
    """``pvq bag plot``: one panel per (topic, field), x = sim time (the header stamps) or receive time."""
    from pvq_nodes.report.bag_plot import PanelError, draw_panels, field_panel
    from pvq_nodes.ros.bag import read_bag_info, read_messages
    from pvq_nodes.ros.echo import FieldPathError, select_field

    if not args.series:
        raise CliError("bag plot: give at least one --topic (with optional --field options after it)")
    info = read_bag_info(args.bag)
    note_recovered(info)
    known = {t.name: t for t in info.topics}
    for topic, _ in args.series:
        if topic not in known:
            raise CliError(f"bag {info.path} has no topic {topic} (topics: {', '.join(known) or 'none'})")
    topics = list(dict.fromkeys(topic for topic, _ in args.series))
    samples: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
    for message, reader in read_messages(info.path, topics):
        samples[message.topic].append((message.timestamp_ns, reader.deserialize(message.rawdata, message.msgtype)))

    panels = []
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
                panels.append(field_panel(topic, path, rows, info.start_ns, time=args.time))
            except (FieldPathError, PanelError) as exc:
                raise CliError(f"topic {topic}: {exc}" if isinstance(exc, FieldPathError) else str(exc)) from None

    out = Path(args.out) if args.out else info.path.parent / f"{info.path.name}.png"
    try:
        draw_panels(panels, out)
    except OSError as exc:
        raise RosToolError(f"cannot write {out}: {exc}") from None
    write(f"wrote {out}\n")
    return 0
