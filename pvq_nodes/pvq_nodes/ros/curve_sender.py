"""The dispatcher's writers of Volt-VAR curves (``pvq_msgs/VoltVarCurve``), one per plant.

A plug-in that sets curves (:attr:`pvq_nodes.core.controller.ControllerCommands.volt_var`) has them sent after
each dispatch's commands, signed with the target inverter's key like its Qcmds. The writers of ``buses`` (the
plants whose fallback is ``volt_var``) are made at once, so that a recorder matches them before t = 0; any other
plant's at its first curve (a run with neither has no curve writer at all). Reliable, transient local, keep last
1: a late-joining inverter gets the curve in force.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

from pvq_msgs.msg import VoltVarCurve
from rclpy.node import Node

from pvq_nodes.core.volt_var_curve import CurveUpdate

from . import topics
from .command_wire import curve_msg
from .qos import COMMAND_WRITER_QOS

__all__ = ["CurveSender"]


class CurveSender:
    """Sends the curves of a dispatch (``{bus: (V1..V4, Q1..Q4 %)}``); ``signer`` None = unauthenticated."""

    def __init__(self, node: Node, signer: Any = None, buses: Iterable[int] = ()) -> None:
        self._node = node
        self._signer = signer
        self._pubs: dict[int, Any] = {}
        for bus in buses:
            self._writer(int(bus))
        self.sent = 0

    def _writer(self, bus: int) -> Any:
        pub = self._pubs.get(bus)
        if pub is None:
            pub = self._pubs[bus] = self._node.create_publisher(
                VoltVarCurve, topics.inverter_volt_var_curve(bus), COMMAND_WRITER_QOS)
        return pub

    def send(self, curves: Mapping[int, tuple[tuple[float, ...], tuple[float, ...]]], *, dispatch_id: int,
             now_ns: int) -> None:
        for bus, (v_pu, q_pct) in curves.items():
            pub = self._writer(int(bus))
            curve = CurveUpdate(target_bus=int(bus), sequence=int(dispatch_id), issue_time_ns=int(now_ns),
                                dispatch_id=int(dispatch_id), v_pu=tuple(v_pu), q_pct=tuple(q_pct))
            if self._signer is not None:
                curve = self._signer.sign_curve(curve)
            pub.publish(curve_msg(curve))
            self.sent += 1
