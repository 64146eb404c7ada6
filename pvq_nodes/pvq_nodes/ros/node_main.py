"""The one way every pvq node process starts and stops."""

from __future__ import annotations

import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


class NodeConfigError(ValueError):
    """A node parameter failed validation at start-up; the message names the parameter and the value."""


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Init rclpy, build the node, spin until Ctrl-C / SIGTERM / the node asks to stop, shut down cleanly.

    Returns the process exit code: 0 on a normal end, 2 on a configuration error (printed as one line).
    A node ends its own run by calling ``rclpy.shutdown()`` from a callback (e.g. the clock at the end).
    """
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        rclpy.spin(node)
    except NodeConfigError as exc:
        print(f"{getattr(node, 'get_name', lambda: 'node')()}: error: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code
