"""The dispatcher's plug-in parameters (``controller``, ``controller_options``, ``controller_path``), declared
and turned into a built controller (:func:`pvq_nodes.core.controller.load_controller`); a bad one is a
:class:`~pvq_nodes.ros.node_main.NodeConfigError` naming the parameter. Guide: docs/controllers.md.
"""

from __future__ import annotations

import json
import os
from typing import Any

from rclpy.node import Node

from pvq_nodes.core.controller import ControllerError, load_controller
from pvq_nodes.core.network import Network

from .params import config_error, declare_string

__all__ = ["declare_controller"]


def declare_controller(node: Node, feeder: Network, *, build: bool = True) -> tuple[str, Any]:
    """Declare the three parameters; return ``(spec, controller)``: the plug-in built for ``feeder``, or
    ``("", None)`` when ``controller`` is empty (the OPF) or not ``build`` (a disabled dispatcher).

    :raises NodeConfigError: options that are not a JSON mapping, or a controller that does not load.
    """
    spec = declare_string(node, "controller", "", "plug-in controller package.module:Class run instead of the "
                          "OPF ('' = the OPF; docs/controllers.md)")
    options_text = declare_string(node, "controller_options", "{}", "JSON mapping of the plug-in's options")
    folder = declare_string(node, "controller_path", "", "folders (os.pathsep-separated) put first on the import "
                            "path for the plug-in ('' = none)")
    if not spec or not build:
        return "", None
    try:
        options = json.loads(options_text or "{}")
    except ValueError as exc:
        raise config_error(node, "controller_options", f"is not JSON: {exc}") from None
    if not isinstance(options, dict):
        raise config_error(node, "controller_options", f"must be a JSON mapping, got {options_text!r}")
    try:
        return spec, load_controller(spec, feeder, options, search_path=[f for f in folder.split(os.pathsep) if f])
    except ControllerError as exc:
        raise config_error(node, "controller", str(exc)) from None
