"""``pvq node list``: the nodes of the ROS graph, as ``ros2 node list`` prints them, without ros2cli."""

from __future__ import annotations

import argparse

from .ros_tool import add_command, add_spin_time, verb, write

__all__ = ["cmd_node_list", "register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``node`` command to the ``pvq`` parser."""
    node_verbs = add_command(subparsers, "node", "list the nodes of the graph (like ros2 node)")
    p = node_verbs.add_parser("list", help="list the nodes of the graph")
    p.add_argument("-a", "--all", action="store_true", help="also list hidden nodes")
    p.add_argument("-c", "--count-nodes", action="store_true", help="only print the number of nodes")
    add_spin_time(p)
    p.set_defaults(func=cmd_node_list)


@verb
def cmd_node_list(args: argparse.Namespace) -> int:
    """``pvq node list``: sorted fully-qualified node names (hidden ones with ``-a``)."""
    from pvq_nodes.ros.graph import collect_nodes, query_node
    with query_node() as node:
        names = collect_nodes(node, args.spin_time, include_hidden=args.all)
    if args.count_nodes:
        write(f"{len(names)}\n")
    else:
        write("".join(f"{name}\n" for name in names))
    return 0
