"""``pvq hmi``: the web HMI of a running run (join its ROS_DOMAIN_ID) or of a recorded one (``--bag RUN``).

Serves a page on ``http://HOST:PORT/`` (``--listen``, default 127.0.0.1:8080): the feeder's one-line diagram
(buses coloured by voltage, branch flows, plants, breakers), the plants against their capability, meters,
links, the dispatcher's status and alarms, security events, time series and the run's progress. Live, the
case is the feeder solver's ``network`` parameter (or ``--network``); replayed, the run's params.yaml.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
import time
from pathlib import Path

from .ros_tool import RosToolError, non_negative_float, positive_float, spin_viewer, verb

__all__ = ["cmd_hmi", "listen_address", "register"]

DEFAULT_LISTEN = "127.0.0.1:8080"


def listen_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> ``(host, port)``; argparse's type for ``--listen`` and ``pvq run --hmi``."""
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"expected [HOST:]PORT with a port 0-65535, got {text!r}")
    return host or "127.0.0.1", number


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``hmi`` command to the ``pvq`` parser."""
    p = subparsers.add_parser("hmi", help="web HMI of a running run (this ROS_DOMAIN_ID) or of a run's bag",
                              description="Serve the web HMI: live from the run on this ROS_DOMAIN_ID, or "
                                          "replayed from a run folder's bag with --bag.")
    p.add_argument("--listen", type=listen_address, default=DEFAULT_LISTEN, metavar="[HOST:]PORT",
                   help=f"address to serve on (default {DEFAULT_LISTEN}: this machine only)")
    p.add_argument("--bag", type=Path, default=None, metavar="RUN",
                   help="replay this run folder (or its bag folder) instead of joining a live run")
    p.add_argument("--speed", type=non_negative_float, default=1.0,
                   help="replay: sim seconds per wall second (default 1; 0 = all at once)")
    p.add_argument("--until", type=non_negative_float, default=None, metavar="S",
                   help="replay: stop at this sim time (the page then shows the run as it was then)")
    p.add_argument("--network", default=None, metavar="CASE",
                   help="the case to draw (default: the feeder solver's, or the run folder's)")
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="live: the run's duration in sim seconds, for the progress bar (default: the scenario "
                        "clock's)")
    p.add_argument("--timeout", type=positive_float, default=None, help="stop after this many seconds")
    p.set_defaults(func=cmd_hmi)


def _read_network(case: str, where: str) -> object:
    """The case ``where`` names, or a one-line error naming it."""
    from pvq_nodes.core.casefile.cases import read_case
    from pvq_nodes.core.casefile.errors import CaseFileError
    try:
        return read_case(case)
    except (CaseFileError, OSError) as exc:
        raise RosToolError(f"{where}: {exc}") from None


def _serve(view: object, lock: threading.Lock, args: argparse.Namespace) -> object:
    from pvq_nodes.ros.hmi.server import HmiServer, HmiServerError
    host, port = args.listen
    try:
        server = HmiServer(view, lock, host=host, port=port).start()
    except HmiServerError as exc:
        raise RosToolError(str(exc)) from None
    sys.stderr.write(f"pvq hmi: serving {server.url} (read-only); Ctrl-C to stop\n")
    return server


@verb
def cmd_hmi(args: argparse.Namespace) -> int:
    """``pvq hmi``: serve until Ctrl-C (or ``--timeout``)."""
    from pvq_nodes.process.contract import end_with_launcher
    end_with_launcher()                # started by ``pvq run --hmi``: end with it
    return _replay(args) if args.bag is not None else _live(args)


def _replay(args: argparse.Namespace) -> int:
    from pvq_nodes.ros.bag import BagError, bag_folder, read_bag_info
    from pvq_nodes.ros.hmi.replay import run_network, shown_messages
    from pvq_nodes.ros.hmi.view import HmiView

    run_dir = args.bag if (args.bag / "bag").is_dir() else args.bag.parent
    bag = bag_folder(run_dir / "bag" if run_dir == args.bag else args.bag)
    read_bag_info(bag)                 # a folder that holds no bag is named before anything starts
    if args.network:
        network, duration_s, name = _read_network(args.network, "--network"), None, run_dir.name
        with contextlib.suppress(BagError):
            _, duration_s, _ = run_network(run_dir)
    else:
        network, duration_s, name = run_network(run_dir)
    rows = shown_messages(bag, args.until)   # decoded first: a bag with nothing to show is an error, exit 1
    view, lock, stop = HmiView(network, title=f"{name} (replay)", duration_s=duration_s), threading.Lock(), \
        threading.Event()
    server = _serve(view, lock, args)
    deadline = time.monotonic() + args.timeout if args.timeout else None
    try:
        worker = threading.Thread(target=lambda: _replay_and_say(rows, bag, view, lock, args.speed, stop),
                                  daemon=True)
        worker.start()
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        stop.set()
        server.stop()
    return 0


def _replay_and_say(rows: list, bag: Path, view: object, lock: threading.Lock, speed: float,
                    stop: threading.Event) -> None:
    from pvq_nodes.ros.hmi.replay import replay_rows
    count = replay_rows(rows, view, lock, speed=speed, stop=stop)
    if not stop.is_set():
        sys.stderr.write(f"pvq hmi: replayed {count} messages of {bag}; the last state stays on the page\n")


def _live_duration_s(node: object) -> float | None:
    """The run's duration from the scenario clock's parameter (None when it does not answer)."""
    from rcl_interfaces.srv import GetParameters

    from pvq_nodes.ros.graph import ServiceError, call_service
    try:
        response = call_service(node, GetParameters, "/scenario_clock/get_parameters",
                                GetParameters.Request(names=["duration_s"]), 5.0)
    except ServiceError:
        return None
    value = response.values[0].double_value if response.values else 0.0
    return value if value > 0 else None


def _live_network(node: object, args: argparse.Namespace) -> object:
    from rcl_interfaces.srv import GetParameters

    from pvq_nodes.ros.graph import ServiceError, call_service
    if args.network:
        return _read_network(args.network, "--network")
    try:
        response = call_service(node, GetParameters, "/feeder_solver/get_parameters",
                                GetParameters.Request(names=["network"]), 30.0)
    except ServiceError as exc:
        raise RosToolError(f"{exc}: is a run on this ROS_DOMAIN_ID? (or give the case with --network)") from None
    value = response.values[0].string_value if response.values else ""
    if not value:
        raise RosToolError("the feeder solver has no 'network' parameter; give the case with --network")
    return _read_network(value, "the feeder solver's network parameter")


def _live(args: argparse.Namespace) -> int:
    from pvq_nodes.ros.graph import query_node
    from pvq_nodes.ros.hmi.bridge import HmiBridge
    from pvq_nodes.ros.hmi.view import HmiView

    with query_node(name=f"pvq_hmi_{args.listen[1]}") as node:
        network = _live_network(node, args)
        view = HmiView(network, title=f"{network.name} (live)",
                       duration_s=args.duration or _live_duration_s(node))
        lock = threading.Lock()
        bridge = HmiBridge(node, view, lock)
        server = _serve(view, lock, args)
        try:
            spin_viewer(node, bridge, args.timeout, prog="pvq hmi", topics_text=lambda t: f"{len(t)} topic(s) shown",
                        not_shown="not shown")
        finally:
            server.stop()
    return 0
