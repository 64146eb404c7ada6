"""``pvq param list`` and ``pvq param get``: a node's parameters, as ``ros2 param`` prints them, without ros2cli.

Every pvq node declares its configuration as ROS parameters (docs/architecture.md, "Node parameters"); these
verbs ask the node's own parameter services (``/<node>/list_parameters``, ``/<node>/get_parameters``).
"""

from __future__ import annotations

import argparse

from .ros_tool import (DEFAULT_DISCOVERY_TIMEOUT_S, RosToolError, add_command, add_spin_time, non_negative_float,
                       verb, write)

__all__ = ["cmd_param_get", "cmd_param_list", "format_parameter_value", "register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``param`` command to the ``pvq`` parser."""
    verbs = add_command(subparsers, "param", "list and get the parameters of a running node (like ros2 param)")
    p = verbs.add_parser("list", help="the parameter names of a node (every node's without one)")
    p.add_argument("node_name", nargs="?", default=None, help="node, e.g. /opf_dispatcher (default: every node)")
    p.add_argument("--param-prefixes", nargs="*", default=[], help="only names with these prefixes")
    add_spin_time(p)
    _timeout(p)
    p.set_defaults(func=cmd_param_list)
    p = verbs.add_parser("get", help="the value of one parameter of a node")
    p.add_argument("node_name", help="node, e.g. /opf_dispatcher")
    p.add_argument("parameter_name", help="parameter, e.g. period_s")
    p.add_argument("--hide-type", action="store_true", help="print the value only")
    _timeout(p)
    p.set_defaults(func=cmd_param_get)


def _timeout(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--timeout", type=non_negative_float, default=DEFAULT_DISCOVERY_TIMEOUT_S,
                        help=f"seconds to wait for the node's parameter service (default "
                             f"{DEFAULT_DISCOVERY_TIMEOUT_S:g})")


def _full_name(name: str) -> str:
    return name if name.startswith("/") else f"/{name}"


#: ros2 param get's wording per ParameterType: (label, field of ParameterValue)
_KINDS = {1: ("Boolean value is", "bool_value"), 2: ("Integer value is", "integer_value"),
          3: ("Double value is", "double_value"), 4: ("String value is", "string_value"),
          5: ("Byte values are", "byte_array_value"), 6: ("Boolean values are", "bool_array_value"),
          7: ("Integer values are", "integer_array_value"), 8: ("Double values are", "double_array_value"),
          9: ("String values are", "string_array_value")}


def format_parameter_value(value: object, hide_type: bool = False) -> str:
    """One ``rcl_interfaces/ParameterValue`` as ``ros2 param get`` words it (``Parameter not set.``)."""
    kind = _KINDS.get(int(getattr(value, "type", 0)))
    if kind is None:
        return "Parameter not set."
    label, field = kind
    shown = getattr(value, field)
    shown = list(shown) if field.endswith("_array_value") else shown
    return f"{shown}" if hide_type else f"{label}: {shown}"


def _list_of(node: object, name: str, prefixes: list[str], timeout_s: float) -> list[str]:
    from rcl_interfaces.srv import ListParameters

    from pvq_nodes.ros.graph import call_service
    response = call_service(node, ListParameters, f"{name}/list_parameters",
                            ListParameters.Request(prefixes=list(prefixes), depth=0), timeout_s)
    return sorted(response.result.names)


def _why_no_service(node: object, name: str, exc: Exception) -> str:
    """``exc``'s text, and when the node ``name`` is in the graph all the same, that it has no parameter services
    (a grouped device node, built lean by the launcher)."""
    present = {f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()}
    if name not in present:
        return str(exc)
    return (f"{exc}: node {name} runs without parameter services (a grouped device node; its parameters are in "
            f"the run folder's params.yaml, or give the scenario processes.device_services: true)")


@verb
def cmd_param_list(args: argparse.Namespace) -> int:
    """``pvq param list [NODE]``: each node's name, then its parameter names, indented."""
    from pvq_nodes.ros.graph import ServiceError, collect_nodes, query_node
    with query_node() as node:
        names = [_full_name(args.node_name)] if args.node_name else collect_nodes(node, args.spin_time)
        out = []
        for name in names:
            try:
                params = _list_of(node, name, args.param_prefixes, args.timeout)
            except ServiceError as exc:
                if args.node_name:
                    raise RosToolError(_why_no_service(node, name, exc)) from None
                continue                      # a node without parameter services (the tools' own)
            out.append(f"{name}:\n" + "".join(f"  {p}\n" for p in params))
    write("".join(out))
    return 0


@verb
def cmd_param_get(args: argparse.Namespace) -> int:
    """``pvq param get NODE NAME``: the value with its type's wording; exit 1 when it is not set."""
    from rcl_interfaces.srv import GetParameters

    from pvq_nodes.ros.graph import ServiceError, call_service, query_node
    name = _full_name(args.node_name)
    with query_node() as node:
        try:
            response = call_service(node, GetParameters, f"{name}/get_parameters",
                                    GetParameters.Request(names=[args.parameter_name]), args.timeout)
        except ServiceError as exc:
            raise RosToolError(_why_no_service(node, name, exc)) from None
    value = response.values[0] if response.values else None
    text = format_parameter_value(value, args.hide_type) if value is not None else "Parameter not set."
    write(text + "\n")
    return 1 if text == "Parameter not set." else 0
