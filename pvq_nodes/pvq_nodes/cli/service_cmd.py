"""``pvq service list`` and ``pvq service call``: the ``ros2 service`` verbs, without ros2cli.

``call`` builds the request from YAML (:mod:`pvq_nodes.ros.msg_fields`) and prints request and response as
``ros2 service call`` does. A meter's breaker service takes only signed requests: ``pvq breaker`` signs them;
an unsigned call is answered with the refusal, which is what it is for (seeing what the service says).
"""

from __future__ import annotations

import argparse
import importlib

from pvq_nodes.cli import CliError

from .ros_tool import (DEFAULT_DISCOVERY_TIMEOUT_S, RosToolError, add_command, add_list_verb, non_negative_float,
                       verb, write)

__all__ = ["cmd_service_call", "cmd_service_list", "register", "service_class"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``service`` command to the ``pvq`` parser."""
    verbs = add_command(subparsers, "service", "list and call services (like ros2 service)")
    add_list_verb(verbs, "services", cmd_service_list, hidden_help="also the nodes' parameter services")
    p = verbs.add_parser("call", help="call a service once and print its response")
    p.add_argument("service_name", help="service, e.g. /meter/bus4/operate_breaker")
    p.add_argument("service_type", help="its type, e.g. pvq_msgs/srv/OperateBreaker")
    p.add_argument("values", nargs="?", default="{}", help="the request's fields in YAML (default: defaults)")
    p.add_argument("--timeout", type=non_negative_float, default=DEFAULT_DISCOVERY_TIMEOUT_S,
                   help=f"seconds to wait for the service, and again for its answer (default "
                        f"{DEFAULT_DISCOVERY_TIMEOUT_S:g})")
    p.set_defaults(func=cmd_service_call)


#: the parameter services every rclpy node offers (hidden from ``list`` unless asked, as ros2 does not hide
#: them but they drown a run's own services)
_PARAMETER_SERVICES = ("/describe_parameters", "/get_parameter_types", "/get_parameters", "/get_type_description",
                       "/list_parameters", "/set_parameters", "/set_parameters_atomically")


def service_class(srvtype: str) -> type:
    """The rclpy class of ``'pkg/srv/Type'`` (``'pkg/Type'`` accepted).

    :raises CliError: a malformed or unknown type."""
    parts = srvtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "srv", parts[1]]
    if len(parts) != 3 or not all(parts) or parts[1] != "srv":
        raise CliError(f"invalid service type {srvtype!r}: expected 'package/srv/Type'")
    try:
        cls = getattr(importlib.import_module(f"{parts[0]}.srv"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise CliError(f"service type {srvtype} cannot be imported: {exc}") from None
    if not hasattr(cls, "Request"):
        raise CliError(f"{srvtype} is not a service type")
    return cls


@verb
def cmd_service_list(args: argparse.Namespace) -> int:
    """``pvq service list``: sorted service names (``-t``: with their types)."""
    from pvq_nodes.ros.graph import query_node, settled
    with query_node() as node:
        found = settled(lambda: sorted((n, list(t)) for n, t in node.get_service_names_and_types()), args.spin_time)
    shown = [(n, t) for n, t in found
             if args.include_hidden_services or not n.endswith(_PARAMETER_SERVICES)]
    if args.count_services:
        write(f"{len(shown)}\n")
        return 0
    write("".join(f"{n} [{', '.join(t)}]\n" if args.show_types else f"{n}\n" for n, t in shown))
    return 0


@verb
def cmd_service_call(args: argparse.Namespace) -> int:
    """``pvq service call``: one request, printed, then the response."""
    from pvq_nodes.ros.graph import ServiceError, call_service, query_node
    from pvq_nodes.ros.msg_fields import MessageFieldError, message_from_yaml

    srv = service_class(args.service_type)
    try:
        request = message_from_yaml(srv.Request, args.values)
    except MessageFieldError as exc:
        raise CliError(str(exc)) from None
    name = args.service_name if args.service_name.startswith("/") else f"/{args.service_name}"
    with query_node(use_sim_time=True) as node:
        write(f"requester: making request: {request}\n\n")
        try:
            response = call_service(node, srv, name, request, args.timeout)
        except ServiceError as exc:
            raise RosToolError(str(exc)) from None
    write(f"response:\n{response}\n\n")
    return 0
