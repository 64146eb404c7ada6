"""``pvq foxglove``: serve the run's topics live to Foxglove over a WebSocket (foxglove-sdk's server, subprotocol
``foxglove.sdk.v1``).

Join the run's domain (``ROS_DOMAIN_ID``, the id ``pvq run`` printed) and open ``ws://HOST:PORT`` in the app
(Open connection, Foxglove WebSocket). Every topic of the domain is offered with its ROS 2 message definition,
so pvq's own messages decode; the log time is sim time (``--time receive`` for the wall clock).
"""

from __future__ import annotations

import argparse
import sys

from .ros_tool import RosToolError, add_command, positive_float, positive_int, spin_viewer, verb

__all__ = ["cmd_foxglove", "register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``foxglove`` command to the ``pvq`` parser."""
    p = subparsers.add_parser("foxglove", help="serve the run's topics live to Foxglove (WebSocket)",
                              description="Serve the run's topics live to Foxglove over a "
                                          "WebSocket (foxglove-sdk); join the run's ROS_DOMAIN_ID first.")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine)")
    p.add_argument("--port", type=positive_int, default=8765, help="port to listen on (default 8765)")
    p.add_argument("--time", choices=("sim", "receive"), default="sim",
                   help="log time of the messages: sim time from /clock (default) or the receive time")
    p.add_argument("--timeout", type=positive_float, default=None, help="stop after this many seconds")
    p.set_defaults(func=cmd_foxglove)


@verb
def cmd_foxglove(args: argparse.Namespace) -> int:
    """``pvq foxglove``: bridge until Ctrl-C (or ``--timeout``), saying what it serves."""
    from pvq_nodes.process.contract import end_with_launcher
    from pvq_nodes.ros.foxglove_bridge import FoxgloveBridge
    from pvq_nodes.ros.graph import query_node

    end_with_launcher()                # started by ``pvq run --foxglove``: end with it
    with query_node(use_sim_time=args.time == "sim", name=f"pvq_foxglove_{args.port}") as node:
        try:
            bridge = FoxgloveBridge(node, host=args.host, port=args.port, sim_time=args.time == "sim")
        except RuntimeError as exc:
            raise RosToolError(f"cannot serve on {args.host}:{args.port}: {exc}") from None
        sys.stderr.write(f"pvq foxglove: serving {bridge.url} (in Foxglove: Open connection, "
                         f"Foxglove WebSocket); Ctrl-C to stop\n")
        try:
            spin_viewer(node, bridge, args.timeout, prog="pvq foxglove",
                        topics_text=lambda t: f"{len(t)} topic(s): {', '.join(t)}", not_shown="not served")
        finally:
            bridge.stop()
    return 0
