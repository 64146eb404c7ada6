"""Unity power factor as a plug-in: every plant at Q = 0, the substation setpoint left where it is (the
no-support baseline, as ``dispatch.mode: zero`` gives it, but through the plug-in API). Options: none. No ROS.
"""

from __future__ import annotations

from typing import Any, Mapping

from ..controller import ControllerCommands, ControllerError, ControllerInputs
from ..network import Network

__all__ = ["UnityPowerFactor"]


class UnityPowerFactor:
    """Q = 0 for every plant."""

    def __init__(self, network: Network, options: Mapping[str, Any]) -> None:
        if options:
            raise ControllerError(f"UnityPowerFactor takes no options, got {', '.join(map(str, options))}")

    def dispatch(self, inputs: ControllerInputs, t_s: float) -> ControllerCommands:
        return ControllerCommands(q_mvar={bus: 0.0 for bus in inputs.plant_buses}, status="unity_pf")
