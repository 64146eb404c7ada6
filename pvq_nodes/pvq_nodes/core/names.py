"""Names of the nodes of a run and of their SCADA links, in one place.

A node is ``scenario_clock``, ``feeder_solver``, ``opf_dispatcher``, ``recorder``, ``inverter_bus<N>`` or
``meter_bus<N>`` (and ``agent_bus<N>``, a plant's agent of the distributed controller); a link (of the fault layer and the keystore) is ``inverter/bus<N>``, ``meter/bus<N>`` or
``substation``. Topic names are in :mod:`pvq_nodes.ros.topics`. This module imports nothing of pvq or ROS.
"""

from __future__ import annotations

import re

__all__ = [
    "NODE_AGENT_SUBSTATION",
    "NODE_FEEDER_SOLVER",
    "NODE_OPF_DISPATCHER",
    "NODE_RECORDER",
    "NODE_STATE_ESTIMATOR",
    "NODE_SCENARIO_CLOCK",
    "SUBSTATION_LINK",
    "agent_node_bus",
    "agent_node_name",
    "inverter_link_name",
    "inverter_node_bus",
    "inverter_node_name",
    "meter_link_name",
    "meter_node_name",
]

NODE_SCENARIO_CLOCK = "scenario_clock"
NODE_FEEDER_SOLVER = "feeder_solver"
NODE_OPF_DISPATCHER = "opf_dispatcher"
NODE_RECORDER = "recorder"
NODE_STATE_ESTIMATOR = "state_estimator"
NODE_AGENT_SUBSTATION = "agent_substation"     # the distributed controller's agent at the substation

#: The link of the feeder solver's voltage setpoint (downlink only).
SUBSTATION_LINK = "substation"

_INVERTER_NODE_RE = re.compile(r"inverter_bus(\d+)")
_AGENT_NODE_RE = re.compile(r"agent_bus(\d+)")


def inverter_node_name(bus: int) -> str:
    """``inverter_bus<N>``, the node of the plant at bus ``N``."""
    return f"inverter_bus{int(bus)}"


def meter_node_name(bus: int) -> str:
    """``meter_bus<N>``, the node of the load meter at bus ``N``."""
    return f"meter_bus{int(bus)}"


def inverter_node_bus(node: str) -> int | None:
    """The bus of an ``inverter_bus<N>`` node name, ``None`` for any other name."""
    match = _INVERTER_NODE_RE.fullmatch(node)
    return int(match.group(1)) if match else None


def agent_node_name(bus: int) -> str:
    """``agent_bus<N>``, the distributed controller's agent of the plant at bus ``N``."""
    return f"agent_bus{int(bus)}"


def agent_node_bus(node: str) -> int | None:
    """The bus of an ``agent_bus<N>`` node name, ``None`` for any other name."""
    match = _AGENT_NODE_RE.fullmatch(node)
    return int(match.group(1)) if match else None


def inverter_link_name(bus: int) -> str:
    """``inverter/bus<N>``, the SCADA link of the plant at bus ``N``."""
    return f"inverter/bus{int(bus)}"


def meter_link_name(bus: int) -> str:
    """``meter/bus<N>``, the SCADA link of the load meter at bus ``N`` (uplink only)."""
    return f"meter/bus{int(bus)}"
