"""Optimised local Volt-VAR as a plug-in: curves set centrally from the exact OPF, applied by the inverters.

Every dispatch solves the thesis' exact AC OPF (:class:`~pvq_nodes.core.controllers.opf.ExactOpf`) and, besides
its Qcmds, sends each available plant the droop curve through the operating point the OPF chose for it, its
``(V*, Q*)`` (:func:`pvq_nodes.core.volt_var_curve.curve_through`). While the link holds the inverters follow the
commands; once they go stale an inverter whose fallback is ``volt_var`` regulates on its own PCC voltage along
the last curve: it starts from the OPF's Q instead of the fixed IEEE 1547 curve's, and moves with the voltage.
Use it with ``fallback: {mode: volt_var}`` (``pvq experiment controllers`` sets it). Options:
``slope_pct_per_pu`` (the droop, percent of S per pu; default IEEE 1547 category B's, 733). No ROS.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from ..controller import ControllerCommands, ControllerError, ControllerInputs
from ..local_control import FallbackSpecError
from ..network import Network
from ..volt_var_curve import DEFAULT_SLOPE_PCT_PER_PU, curve_through
from .opf import ExactOpf

__all__ = ["OptimisedVoltVar"]


class OptimisedVoltVar:
    """The exact OPF's commands, and each available plant's curve through its optimal ``(V, Q)``."""

    def __init__(self, network: Network, options: Mapping[str, Any]) -> None:
        unknown = sorted(set(options) - {"slope_pct_per_pu"})
        if unknown:
            raise ControllerError(f"OptimisedVoltVar: unknown options {', '.join(unknown)} (slope_pct_per_pu)")
        try:
            self.slope_pct_per_pu = float(options.get("slope_pct_per_pu", DEFAULT_SLOPE_PCT_PER_PU))
        except (TypeError, ValueError):
            self.slope_pct_per_pu = math.nan
        if not (math.isfinite(self.slope_pct_per_pu) and self.slope_pct_per_pu >= 0.0):
            raise ControllerError(f"OptimisedVoltVar: slope_pct_per_pu must be a number >= 0, got "
                                  f"{options.get('slope_pct_per_pu')!r}")
        self.opf = ExactOpf(network, {})

    def dispatch(self, inputs: ControllerInputs, t_s: float) -> ControllerCommands:
        result = self.opf.problem.solve(p_inv_mw=inputs.p_inv_mw, loads=inputs.loads, available=inputs.available,
                                        q_fixed_mvar=inputs.q_fixed_mvar)
        curves = {}
        for bus in inputs.plant_buses:
            if not inputs.available.get(bus, True):
                continue                       # its fallback runs already; its curve stays as it was
            q_pct = 100.0 * float(result.q_inv_mvar[bus]) / float(inputs.s_rating_mva[bus])
            try:
                curves[bus] = curve_through(float(result.v_pu[bus]), max(-100.0, min(100.0, q_pct)),
                                            self.slope_pct_per_pu)
            except FallbackSpecError as exc:
                raise ControllerError(f"OptimisedVoltVar: no curve for bus {bus}: {exc}") from None
        return ControllerCommands(q_mvar=dict(result.q_inv_mvar), v_substation_pu=float(result.v_substation_pu),
                                  status=result.status, losses_kw=result.losses_mw * 1e3,
                                  iterations=result.iterations, volt_var=curves)
