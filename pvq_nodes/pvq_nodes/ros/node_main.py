"""The one way every pvq node process starts and stops."""

from __future__ import annotations

import gc
import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from pvq_nodes.launch.realtime import apply_from_environment, leave_realtime
from pvq_nodes.ros.dds_profile import use_pvq_profile


def enter_running_state(name: str) -> None:
    """What a node process does once its node(s) are built, before spinning.

    Moves every object alive after start-up (modules, the OPF, the node) out of the garbage collector's view:
    they live as long as the process, yet every full collection would walk them again -- with casadi, numpy,
    scipy and rclpy loaded, a pause of milliseconds inside whichever callback allocates at the wrong moment
    (``gc.freeze``). Then takes the real-time priority the launcher asked for, if any
    (:func:`pvq_nodes.launch.realtime.apply_from_environment`)."""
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


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Init rclpy (with pvq's DDS profile, :mod:`pvq_nodes.ros.dds_profile`), build the node, spin until Ctrl-C
    / SIGTERM / the node asks to stop, leave real-time priority, shut down cleanly.

    Returns the process exit code: 0 on a normal end, 2 on a configuration error (printed as one line),
    including a command line or params file that rcl cannot parse.
    A node ends its own run by calling ``rclpy.shutdown()`` from a callback (e.g. the clock at the end).
    """
    use_pvq_profile()
    try:
        rclpy.init(args=args)
    except RuntimeError as exc:          # rclpy's RCLError: e.g. "Couldn't parse params file"
        print(f"error: {str(exc).splitlines()[0] if str(exc) else exc!r}", file=sys.stderr)
        return 2
    node = None
    code = 0
    try:
        node = factory()
        enter_running_state(node.get_name())
        rclpy.spin(node)
    except NodeConfigError as exc:
        name = node.get_name() if node is not None else (exc.node_name or "node")
        print(f"{name}: error: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        if not ended_by_shutdown():
            raise
    finally:
        leave_realtime()
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code
