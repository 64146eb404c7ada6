"""``pvq breaker BUS BREAKER open|close``: operate a load meter's breaker, signed with an operator's key.

The request (``OperateBreaker`` on ``/meter/bus<N>/operate_breaker``) is signed with the session key of
``operator/<name>`` (:mod:`pvq_nodes.core.auth.operators`): the keystore and the session come from a run's
folder (``--run``, its ``params.yaml``) or are given (``--keystore``, ``--session``); without either the request
goes out unsigned (a run with ``security.authenticate: false``). The issue time is the run's ``/clock`` (the
wall clock, with a warning, when none is heard within 10 s), the sequence the wall clock in nanoseconds. Exit
codes: 0 done, 1 refused or not answered, 2 bad arguments (docs/security.md, "Breaker operations").
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from pvq_nodes.cli import CliError

from pvq_nodes.core.auth.operators import DEFAULT_OPERATOR

from .ros_tool import RosToolError, non_negative_float, positive_float, verb, write

__all__ = ["cmd_breaker", "register"]

#: how long the run's /clock is waited for once the service is there (wall s): the clock's SCADA copy can match
#: seconds after the service on a loaded host (2 s were too short in CI), and a request stamped with the wall
#: clock is from the future to a meter on sim time
CLOCK_WAIT_S = 10.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("breaker", help="open or close a load meter's breaker, signed by an operator",
                              description="Call /meter/bus<BUS>/operate_breaker on the run's ROS_DOMAIN_ID, "
                                          "signed with the operator's key of the run's keystore.")
    p.add_argument("bus", type=int, metavar="BUS", help="bus of the load meter, e.g. 4")
    p.add_argument("breaker", metavar="BREAKER", help="breaker name, e.g. BRK4a")
    p.add_argument("action", choices=("open", "close"), help="what to do")
    p.add_argument("--run", type=Path, default=None, metavar="DIR",
                   help="the run's folder (pvq run --out): its keystore and session")
    p.add_argument("--keystore", type=Path, default=None, metavar="PATH", help="keystore file (instead of --run)")
    p.add_argument("--session", default="", metavar="ID", help="the run's session id (with --keystore)")
    p.add_argument("--operator", default=DEFAULT_OPERATOR, metavar="NAME",
                   help=f"operator whose key signs (keystore entry operator/NAME; default {DEFAULT_OPERATOR})")
    p.add_argument("--timeout", type=positive_float, default=10.0,
                   help="seconds to wait for the service and its answer (default 10)")
    p.add_argument("--issued-ago", type=non_negative_float, default=0.0, metavar="S", help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_breaker)


def _keys(args: argparse.Namespace) -> tuple[Any, str]:
    """The keystore bound to the run's session (None: sign nothing) and a line saying which."""
    from pvq_nodes.core.auth import KeystoreError, load_keystore

    keystore_path, session = args.keystore, args.session
    if args.run is not None:
        if args.keystore is not None:
            raise CliError("give --run or --keystore, not both")
        from pvq_nodes.launch.node_params import read_params_file
        params_path = args.run / "params.yaml"
        try:
            params = read_params_file(params_path)
        except OSError as exc:
            raise CliError(f"--run {args.run}: cannot read {params_path}: {exc.strerror or exc}") from None
        node = (params or {}).get(f"meter_bus{args.bus}", {}).get("ros__parameters")
        if node is None:
            raise CliError(f"--run {args.run}: the run has no meter at bus {args.bus} ({params_path})")
        keystore_path = Path(node["keystore"]) if node.get("keystore") else None
        session = str(node.get("auth_session") or "")
    if keystore_path is None:
        return None, "unsigned (no keystore)"
    try:
        keystore = load_keystore(keystore_path).for_session(session)
    except (KeystoreError, ValueError) as exc:
        raise CliError(str(exc)) from None
    return keystore, f"signed by operator {args.operator} ({keystore_path}, session {session or '-'})"


@verb
def cmd_breaker(args: argparse.Namespace) -> int:
    from pvq_msgs.srv import OperateBreaker
    from rclpy.executors import SingleThreadedExecutor

    from pvq_nodes.core.auth import UnknownDeviceError
    from pvq_nodes.core.auth.operators import BreakerRequest, operator_device, sign_request
    from pvq_nodes.ros import topics
    from pvq_nodes.ros.convert import NS_PER_S, ns_to_time_msg
    from pvq_nodes.ros.graph import poll_until, query_node

    keystore, how = _keys(args)
    try:
        operator_device(args.operator)
    except ValueError as exc:
        raise CliError(f"--operator: {exc}") from None
    service = topics.breaker_service(args.bus)
    with query_node(use_sim_time=True) as node:
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        client = node.create_client(OperateBreaker, service)
        deadline = time.monotonic() + args.timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                raise RosToolError(f"no {service} service within {args.timeout:g} s (is the run on this "
                                   f"ROS_DOMAIN_ID?)")
            executor.spin_once(timeout_sec=0.05)
        clock_deadline = time.monotonic() + CLOCK_WAIT_S
        while node.get_clock().now().nanoseconds == 0 and time.monotonic() < clock_deadline:
            executor.spin_once(timeout_sec=0.05)
        now_ns = node.get_clock().now().nanoseconds
        if now_ns == 0:
            sys.stderr.write(f"pvq breaker: warning: no /clock heard within {CLOCK_WAIT_S:g} s: the request is "
                             f"stamped with the wall clock (a meter on the run's sim time refuses it as from the "
                             f"future)\n")
            now_ns = time.time_ns()
        deadline = time.monotonic() + args.timeout        # the answer gets its own --timeout
        request = BreakerRequest(bus=args.bus, breaker=args.breaker, action=1 if args.action == "close" else 0,
                                 operator=args.operator if keystore is not None else "",
                                 sequence=time.time_ns(), issue_time_ns=max(0, now_ns - int(args.issued_ago
                                                                                             * NS_PER_S)))
        if keystore is not None:
            try:
                request = sign_request(keystore, request)
            except UnknownDeviceError as exc:
                raise CliError(f"{exc} (make one with `pvq keys create SCENARIO --operator {args.operator}`)") \
                    from None
        msg = OperateBreaker.Request(breaker=request.breaker, action=request.action, operator_name=request.operator,
                                     sequence=request.sequence, issue_time=ns_to_time_msg(request.issue_time_ns),
                                     auth_tag=list(request.auth_tag))
        future = client.call_async(msg)
        done = poll_until(lambda: (executor.spin_once(timeout_sec=0.05), future.done())[1],
                          max(0.0, deadline - time.monotonic()))
        if not done:
            raise RosToolError(f"{service} did not answer within {args.timeout:g} s")
        answer = future.result()
    state = "closed" if answer.closed else "open"
    write(f"{service} {args.breaker} {args.action}, {how}: {'done' if answer.success else 'not done'}: "
          f"{answer.reason} (now {state})\n")
    return 0 if answer.success else 1
