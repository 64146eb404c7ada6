"""Solver options of the OPF: IPOPT's defaults for cold and warm starts, pvq's own option keys, BLAS threads."""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

import casadi as ca

#: IPOPT options used unless ``OpfProblem(options=...)`` overrides them (why each: docs/models.md, OPF;
#: measured in benchmarks/RESULTS.md, Core variants): the adaptive barrier with ``mu_min`` 1e-9 (lowered
#: automatically below a tighter ``tol``); MUMPS with the QAMD ordering and without its scalings; ``max_iter``
#: so that an infeasible dispatch fails in bounded time; ``honor_original_bounds`` so that the result lies
#: within the true bounds (voltage band, inverter Q and capability), not IPOPT's relaxed ones.
DEFAULT_IPOPT_OPTIONS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-8,
    "max_iter": 150,
    "mu_strategy": "adaptive",
    "mu_min": 1e-9,
    "linear_solver": "mumps",
    "mumps_permuting_scaling": 0,
    "mumps_scaling": 0,
    "mumps_pivot_order": 6,
    "honor_original_bounds": "yes",
}

#: IPOPT options added for a warm start with the last solution's multipliers: ``warm_start_init_point`` with
#: the barrier and the bound pushes at 1e-9, the previous solution's complementarity, so that IPOPT stays near
#: that point instead of pushing it back towards the centre of the feasible region.
WARM_START_IPOPT_OPTIONS: dict[str, Any] = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-9,
    "warm_start_bound_push": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}

#: ``options`` keys interpreted by pvq itself; every other key is passed to IPOPT.
#:
#: * ``"symbolic"``: ``"auto"`` (default: SX below :data:`MX_FROM_N_BUS` buses, MX from there), ``"SX"`` or
#:   ``"MX"``: MX builds the exact Hessian much faster on large feeders, SX solves faster where its build
#:   stays short (benchmarks/RESULTS.md, Core notes and Scale notes).
#: * ``"expand"``: with ``"MX"``, expand the graph to SX inside nlpsol (default ``False``).
#: * ``"warm_start"``: ``"multipliers"`` (default: x, lam_x and lam_g of the last success with IPOPT's
#:   ``warm_start_init_point``), ``"primal"`` (x only) or ``"none"`` (always the flat start).
#: * ``"blas_threads"``: threads of casadi's bundled OpenBLAS (default 1, see
#:   :func:`limit_casadi_blas_threads`; ``0`` leaves it alone). Process-wide for casadi's BLAS.
#: * ``"objective_scale"``: ``"auto"`` (default, see docs/models.md) or a fixed positive factor.
PVQ_OPTION_KEYS = ("symbolic", "expand", "warm_start", "blas_threads", "objective_scale")

WARM_START_MODES = ("multipliers", "primal", "none")

#: With ``symbolic="auto"``, feeders of this many buses or more are built as casadi MX graphs, smaller ones as
#: SX graphs: SX wherever its build stays under about a second, MX where it grows to seconds.
MX_FROM_N_BUS = 1500

def limit_casadi_blas_threads(threads: int) -> bool:
    """Set the thread count of the OpenBLAS copy bundled with casadi (used by MUMPS inside IPOPT).

    The KKT systems of a feeder OPF factorise into tiny dense fronts, so BLAS threads only spin-wait and slow
    the solve (benchmarks/RESULTS.md, Core notes). Only casadi's private library is touched, not numpy's BLAS.
    Returns ``False`` if the library or its ``openblas_set_num_threads`` is not found.
    """
    path = Path(ca.__file__).with_name("libcasadi-tp-openblas.so.0")
    try:
        library = ctypes.CDLL(str(path))
        library.openblas_set_num_threads(ctypes.c_int(int(threads)))
    except (OSError, AttributeError):
        return False
    return True
