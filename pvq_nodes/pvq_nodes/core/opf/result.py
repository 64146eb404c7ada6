"""What an OPF solve returns (:class:`OpfResult`) and the errors it raises instead."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

class OpfError(Exception):
    """Base class of the OPF's own errors."""


class OpfInputError(OpfError, ValueError):
    """A solve request the OPF cannot accept (unknown bus, non-finite value, P above an inverter rating)."""


class OpfFailed(OpfError, RuntimeError):
    """IPOPT did not report success. No result is returned, and the warm start keeps the last good solution.

    :ivar status: IPOPT's ``return_status`` string, e.g. ``"Infeasible_Problem_Detected"``.
    :ivar iterations: IPOPT iterations of the failed attempt.
    """

    def __init__(self, message: str, *, status: str, iterations: int) -> None:
        super().__init__(message)
        self.status = status
        self.iterations = iterations


@dataclass(frozen=True)
class OpfResult:
    """One successful OPF solution. Powers in MW / Mvar (generator convention), voltages in per unit.

    :ivar status: IPOPT ``return_status`` (``"Solve_Succeeded"`` or ``"Solved_To_Acceptable_Level"``).
    :ivar success: always ``True`` (failures raise :class:`OpfFailed`); kept for logging.
    :ivar iterations: IPOPT iterations of the successful attempt.
    :ivar losses_mw: the objective, ``p_substation_mw + sum(p_inv_mw) - sum(p_load_mw)``.
    :ivar v: complex bus voltages (per unit) in :attr:`Network.buses` order.
    :ivar v_pu: voltage magnitude by bus number.
    :ivar angle_deg: voltage angle by bus number (slack = 0).
    :ivar q_inv_mvar: reactive power of every inverter by bus number (the fixed value if unavailable).
    :ivar p_inv_mw: the measured real power used for every inverter, by bus number.
    :ivar v_substation_pu: slack bus voltage magnitude, the set point for the substation regulator.
    :ivar p_substation_mw: real power delivered by the substation.
    :ivar q_substation_mvar: reactive power delivered by the substation.
    :ivar solve_ms: wall time of the :meth:`OpfProblem.solve` call.
    :ivar warm_started: whether the solution started from a previous one.
    """

    status: str
    success: bool
    iterations: int
    losses_mw: float
    v: np.ndarray
    v_pu: Mapping[int, float]
    angle_deg: Mapping[int, float]
    q_inv_mvar: Mapping[int, float]
    p_inv_mw: Mapping[int, float]
    v_substation_pu: float
    p_substation_mw: float
    q_substation_mvar: float
    solve_ms: float
    warm_started: bool
