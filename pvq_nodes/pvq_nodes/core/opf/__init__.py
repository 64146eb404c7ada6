"""Loss-minimising AC optimal power flow that dispatches PV inverter reactive power (thesis 3.3, appendix A).

Built once per feeder with casadi and solved by IPOPT with exact derivatives; the formulation is in
docs/models.md. Sign conventions are those of :mod:`pvq_nodes.core.network`. Imports no ROS code.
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
