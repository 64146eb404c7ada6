"""The one way every pvq node process starts and stops.

A node process ends without tearing its DDS entities down (:func:`~pvq_nodes.process.leave.leave_process`): its
nodes' ``close()`` (the recorder's bag) runs, then the process exits. Why: docs/launcher.md, "Leaving without DDS
teardown".
"""

from __future__ import annotations

import faulthandler
import gc
import signal
import sys
import traceback
from pathlib import Path
from typing import Callable, NoReturn, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from pvq_nodes.process.contract import STACK_DUMP_SIGNAL, end_with_launcher, use_pvq_profile
from pvq_nodes.process.leave import leave_process
from pvq_nodes.process.realtime import apply_batch_from_environment, apply_from_environment, leave_realtime
from pvq_nodes.ros.lean_executor import make_executor


def enter_running_state(name: str) -> None:
    """What a node process does once its node(s) are built, before spinning.

    Moves every object alive after start-up (modules, the OPF, the node) out of the garbage collector's view:
    they live as long as the process, yet every full collection would walk them again -- with casadi, numpy,
    scipy and rclpy loaded, a pause of milliseconds inside whichever callback allocates at the wrong moment
    (``gc.freeze``). Then takes the real-time priority the launcher asked for, if any
    (:func:`pvq_nodes.process.realtime.apply_from_environment`)."""
    gc.collect()
    gc.freeze()
    apply_from_environment(name)


def ended_by_shutdown() -> bool:
    """Whether an ``RCLError`` out of a spin only says that the context was shut down meanwhile.

    rclpy's SIGINT/SIGTERM handler (or a node ending its run) shuts the context down at once; when that falls
    between the executor's check of the context and its next wait set, the spin raises "failed to initialize
    wait set: the given context is not valid" instead of ``ExternalShutdownException`` (seen with a recorder
    stopped by SIGTERM). That is the normal end of the process, not a failure."""
    return not rclpy.ok()


class NodeConfigError(ValueError):
    """A node parameter failed validation at start-up; the message names the parameter and the value.

    :param node_name: the node that refused it (optional; ``run_node`` prints it before the message,
        since the node object itself does not exist when its constructor fails).
    """

    def __init__(self, message: str, *, node_name: str | None = None) -> None:
        super().__init__(message)
        self.node_name = node_name


def close_nodes(nodes: Sequence[Node]) -> None:
    """Call ``close()`` of every node that has one, last built first (the work a node must finish: a bag)."""
    for node in reversed(nodes):
        close = getattr(node, "close", None)
        if callable(close):
            close()


def destroy_nodes(nodes: Sequence[Node], *, closed: bool = False) -> None:
    """Close (unless ``closed``: :func:`close_nodes` ran already) and destroy every node, last built first."""
    if not closed:
        close_nodes(nodes)
    for node in reversed(nodes):
        node.destroy_node()


def serve(build: Callable[[], list[Node]], *, process_name: str | None = None, what: str = "node") -> NoReturn:
    """Build the process' nodes (rclpy initialised), spin them in one executor until Ctrl-C / SIGTERM / a node
    asks to stop, leave real-time priority, let the executor go, close the nodes and :func:`leave_process`.

    The executor is :func:`pvq_nodes.ros.lean_executor.make_executor`'s; it spins the nodes of the process'
    physics planes (:mod:`pvq_nodes.ros.physics_plane`) too. ``process_name`` names the process to
    :func:`enter_running_state` (default: the first node's name); ``what`` names it in an error printed before
    any node exists. Exit code: 0 on a normal end, 2 on a configuration error (printed as one line
    ``<node>: error: ...``), 1 on any other exception (its traceback on stderr).
    """
    from pvq_nodes.ros.physics_plane import open_planes   # (it imports params, which imports this)

    nodes: list[Node] = []
    code = 0
    executor = None
    # a launcher whose SIGINT this process does not answer in time asks where it is (STACK_DUMP_SIGNAL)
    faulthandler.register(STACK_DUMP_SIGNAL, file=sys.stderr, all_threads=True)
    end_with_launcher()
    try:
        try:
            executor = make_executor()
            nodes = build()
            for node in nodes + [plane.node for plane in open_planes()]:
                executor.add_node(node)
            enter_running_state(process_name or (nodes[0].get_name() if nodes else what))
            executor.spin()
        except NodeConfigError as exc:
            print(f"{exc.node_name or what}: error: {exc}", file=sys.stderr)
            code = 2
        except ValueError as exc:           # make_executor: PVQ_EXECUTOR has no such executor
            if executor is not None:
                raise
            print(f"{what}: error: {exc}", file=sys.stderr)
            code = 2
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except RuntimeError:
            if not ended_by_shutdown():
                raise
        finally:
            try:
                signal.signal(signal.SIGINT, signal.SIG_IGN)   # a second Ctrl-C must not cut close() short
            except ValueError:                                 # not the main thread: nothing to ignore here
                pass
            leave_realtime()
            if executor is not None:
                executor.shutdown()
            close_nodes(nodes)
    except SystemExit as exc:               # sys.exit() from a callback: its code (None = 0, a message = 1)
        code = 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 1
    except BaseException:                   # noqa: BLE001 - a bug: its traceback, then exit code 1
        traceback.print_exc()
        code = 1
    leave_process(code)


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Init rclpy (with pvq's DDS profile, :func:`~pvq_nodes.process.contract.use_pvq_profile`, under the
    SCHED_BATCH policy where the launcher asks for it), build the node and :func:`serve` it.

    Returns only when rclpy cannot start (exit code 2: a command line or params file that rcl cannot parse,
    printed as one line); otherwise the process ends in :func:`serve` (0 on a normal end, 2 on a configuration
    error).
    A node ends its own run by calling ``rclpy.shutdown()`` from a callback (e.g. the clock at the end).
    """
    apply_batch_from_environment(Path(sys.argv[0]).stem)
    use_pvq_profile()
    try:
        rclpy.init(args=args)
    except RuntimeError as exc:          # rclpy's RCLError: e.g. "Couldn't parse params file"
        print(f"error: {str(exc).splitlines()[0] if str(exc) else exc!r}", file=sys.stderr)
        return 2
    return serve(lambda: [factory()])
