"""Loss-minimising AC optimal power flow that dispatches PV inverter reactive power.

This is the formulation of thesis section 3.3 and appendix A (``Qctl`` / ``ObjFun`` / ``NonLinCon``), solved
with casadi and IPOPT using exact first and second derivatives (casadi algorithmic differentiation).

Formulation, per unit on ``Network.s_base_mva``, polar voltages ``V_i = vm_i * exp(j * va_i)``::

    variables   va_i   angle of every bus but the slack (slack angle = 0), -50 deg <= va_i <= 50 deg
                vm_i   magnitude of every bus (slack included),     Bus.v_min_pu <= vm_i <= Bus.v_max_pu
                p_sub, q_sub   substation injection, within the slack generator's limits (free if none)
                q_k    reactive injection of every inverter k,  Generator.q_min_mvar <= q_k <= q_max_mvar
    parameters  p_k    measured real power of every inverter (monitored, not controlled)
                pl_i, ql_i   measured load of every bus (load convention)
    minimise    losses = p_sub + sum_k p_k - sum_i pl_i
    subject to  P_i(gen) - pl_i - g_sh,i vm_i^2          = sum of branch P flows leaving bus i   (every bus)
                Q_i(gen) - ql_i + b_sh,i vm_i^2          = sum of branch Q flows leaving bus i   (every bus)
                P_from^2 + Q_from^2 <= rate^2,  P_to^2 + Q_to^2 <= rate^2   (branches with rate_mva > 0)
                p_k^2 + q_k^2 <= s_k^2                                       (inverter capability)

The capability circle (thesis equation 1.1, appendix A.5) involves only ``q_k`` once ``p_k`` is a measured
parameter, so it is the bound ``|q_k| <= sqrt(s_k^2 - p_k^2)``. It is imposed that way, intersected with the
generator's Q limits and recomputed at every solve from the measured P: IPOPT returns variables exactly within
their bounds, so the capability is never exceeded, also at ``p_k = s_k`` where the equivalent nonlinear row
``p_k^2 + q_k^2 <= s_k^2`` is degenerate (zero gradient at ``q_k = 0``; IPOPT's bound relaxation then let
``|q_k|`` reach 1e-4 pu). An unavailable inverter has ``lbx = ubx = q_fixed`` instead, with no capability
limit (it holds whatever it holds).

``losses`` therefore counts branch losses plus the power drawn by shunt conductances (zero in the shipped
cases); it is the objective IPOPT minimises, and for fixed parameters it differs from ``p_sub`` by a constant.

Branch flows are written per branch (pi model, taps and phase shift as in MATPOWER), and the bus balances
collect them through sparse incidence matrices, so the NLP stays sparse (no dense Ybus): a 5,000-bus
feeder builds in about 0.2 s and re-solves in about 60 ms (benchmarks/RESULTS.md).

The NLP is built once in :class:`OpfProblem`; every :meth:`OpfProblem.solve` only changes the parameter
vector ``p = [p_inv per inverter, p_load per bus, q_load per bus, objective scale]`` and the bounds
(availability, capability), and warm-starts from the last successful solution.

Objective scale: IPOPT minimises ``sigma * losses``. Losses are very flat in the inverters' Q, and an
interior-point method stops with every inactive bound pushing its variable away by about
``mu / (slack * curvature)``; on a large feeder with small inverters that cost 4e-4 (1,000 buses) to 4e-2
(5,000 buses) of the losses at ``tol=1e-8``. ``sigma`` multiplies the curvature: it is set before each warm
solve from the last losses, ``sigma = clip(0.01 pu / losses, 1, 1000)`` (1 on the small feeders, 20-100 on
the large ones), which brings the objective within ~1e-9 MW of a tol-1e-12 solution at no extra
iterations there. The multipliers of the warm start are rescaled with it. Sign conventions are those of :mod:`pvq_nodes.core.network`
(generator convention for injections, load convention for demand).

This module imports no ROS code.
"""

from .options import (DEFAULT_IPOPT_OPTIONS, MX_FROM_N_BUS, PVQ_OPTION_KEYS, WARM_START_IPOPT_OPTIONS,
                      limit_casadi_blas_threads)
from .problem import ANGLE_LIMIT_DEG, OpfProblem
from .result import OpfError, OpfFailed, OpfInputError, OpfResult

__all__ = [
    "ANGLE_LIMIT_DEG",
    "DEFAULT_IPOPT_OPTIONS",
    "MX_FROM_N_BUS",
    "OpfError",
    "OpfFailed",
    "OpfInputError",
    "OpfProblem",
    "OpfResult",
    "PVQ_OPTION_KEYS",
    "WARM_START_IPOPT_OPTIONS",
    "limit_casadi_blas_threads",
]
