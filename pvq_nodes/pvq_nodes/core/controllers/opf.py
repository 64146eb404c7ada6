"""The thesis' exact AC OPF as a plug-in: the same problem the built-in dispatcher solves (casadi/IPOPT,
:func:`pvq_nodes.core.dispatch.build_opf`), so ``mode: plugin`` with it issues what ``mode: opf`` issues.
Options: none. No ROS.
"""

from __future__ import annotations

from typing import Any, Mapping

from ..controller import ControllerCommands, ControllerError, ControllerInputs
from ..dispatch import build_opf
from ..network import Network

__all__ = ["ExactOpf"]


class ExactOpf:
    """Minimise the feeder's losses over every available plant's Q and the substation voltage."""

    def __init__(self, network: Network, options: Mapping[str, Any]) -> None:
        if options:
            raise ControllerError(f"ExactOpf takes no options, got {', '.join(map(str, options))}")
        self.problem = build_opf(network, warm_up=True)

    def dispatch(self, inputs: ControllerInputs, t_s: float) -> ControllerCommands:
        result = self.problem.solve(p_inv_mw=inputs.p_inv_mw, loads=inputs.loads, available=inputs.available,
                                    q_fixed_mvar=inputs.q_fixed_mvar)
        return ControllerCommands(q_mvar=dict(result.q_inv_mvar), v_substation_pu=float(result.v_substation_pu),
                                  status=result.status, losses_kw=result.losses_mw * 1e3,
                                  iterations=result.iterations)
