"""Solver options of the OPF: IPOPT's defaults for cold and warm starts, pvq's own option keys, BLAS threads."""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

import casadi as ca

#: IPOPT options used unless ``OpfProblem(options=...)`` overrides them. Measured choices (benchmarks/RESULTS.md):
#:
#: * ``mu_strategy="adaptive"``: far fewer iterations than the monotone barrier from a warm start at mu 1e-6
#:   (20 consecutive dispatches of the 1,000-bus feeder: 42 iterations in all against 223; from the warm start
#:   at 1e-9 used now both need 2-3 per dispatch along that walk; the flat start was not compared again), with
#:   ``mu_min=1e-9`` instead of 1e-11: from a warm start the adaptive oracle otherwise jumps straight to
#:   1e-11, overshoots, and spends 5-10 short steps recovering (worst case 13 -> 6 iterations). ``mu_min``
#:   is lowered automatically below a tighter ``tol``;
#: * MUMPS, the only linear solver shipped with casadi's IPOPT here (HSL's MA27 is not installed; SPRAL is,
#:   but was 1.5-3x slower), without its MC64 permuting scaling and row/column scaling (the KKT matrix of a
#:   per-unit OPF is well scaled) and with the QAMD ordering: IPOPT redoes MUMPS's symbolic analysis on
#:   every call, and on a 5,000-bus feeder that took 58 ms with the default (METIS) ordering, 3-5 ms with
#:   QAMD or AMD, for the same factorisation work;
#: * ``max_iter``: an infeasible dispatch fails within a bounded time instead of wandering;
#: * ``honor_original_bounds``: IPOPT relaxes bounds by ``bound_relax_factor`` (1e-8) while iterating; this
#:   projects the result back into the true bounds (voltage band, inverter Q and capability). IPOPT 3.14's
#:   default is "no".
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

#: IPOPT options added for a warm start with the last solution's multipliers: IPOPT's
#: ``warm_start_init_point`` and a small initial barrier parameter keep it near the previous (complementary)
#: point instead of pushing it back towards the centre of the feasible region. The barrier starts at
#: ``mu_min``'s default (1e-9) and the pushes off the bounds are as small: the previous solution ends with
#: complementarity of that order, and with pushes of 1e-6 every re-solve of an unchanged 1,000-bus dispatch took
#: 3 iterations (12 plants; 2.3 with 100), with 1e-9 1.3 (1.4), about half the CPU time per dispatch
#: (benchmarks/RESULTS.md, Core variants).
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
#:   ``"MX"``. The formulation is written as vector operations over all branches and buses: casadi's MX
#:   virtual machine builds the exact Hessian 12-18x faster than the scalar SX graph (1,000 buses: 0.03-0.05 s
#:   against 0.45-0.65 s; 2,000: 0.12 against 2.3 s; 5,000: 0.15 against 2.6-3.2 s) and evaluates it as fast
#:   in a hot loop (bench_core: equal to 8 % faster at 1,000 and 5,000 buses), but in a dispatcher sharing
#:   the machine's caches with a hundred device processes its larger working set costs: at 1,000 buses, one
#:   warm solve with SX took 0.86-0.88 of the MX one (paired solves interleaved in one process, which evict
#:   each other's caches); on small feeders MX's per-operation overhead shows as well (case33bw: 0.3 ms of
#:   function evaluations per solve against 0.12 ms with SX, 2.15 against 1.88 ms in all).
#: * ``"expand"``: with ``"MX"``, expand the graph to SX inside nlpsol (default ``False``).
#: * ``"warm_start"``: ``"multipliers"`` (default: x, lam_x and lam_g of the last success with IPOPT's
#:   ``warm_start_init_point``), ``"primal"`` (x only) or ``"none"`` (always the flat start).
#: * ``"blas_threads"``: threads of casadi's bundled OpenBLAS (default 1, see
#:   :func:`limit_casadi_blas_threads`; ``0`` leaves it alone). Process-wide for casadi's BLAS.
#: * ``"objective_scale"``: ``"auto"`` (default, see the module docstring) or a fixed positive factor.
PVQ_OPTION_KEYS = ("symbolic", "expand", "warm_start", "blas_threads", "objective_scale")

WARM_START_MODES = ("multipliers", "primal", "none")

#: With ``symbolic="auto"``, feeders of this many buses or more are built as casadi MX graphs, smaller ones as
#: SX graphs (see :data:`PVQ_OPTION_KEYS`): SX for the faster solve wherever its build stays under about a
#: second (1,000 buses), MX where SX's build grows to seconds (2,000 buses and more).
MX_FROM_N_BUS = 1500

def limit_casadi_blas_threads(threads: int) -> bool:
    """Set the thread count of the OpenBLAS copy bundled with casadi (used by MUMPS inside IPOPT).

    The KKT systems of a feeder OPF factorise into tiny dense fronts, so BLAS threads only spin-wait: with
    the default (one per core) a 5,000-bus solve burnt about 1.6 CPU-seconds per wall second and took
    1.3-1.8x longer on a shared machine. Only casadi's private library is touched, not numpy's BLAS.
    Returns ``False`` if the library or its ``openblas_set_num_threads`` is not found.
    """
    path = Path(ca.__file__).with_name("libcasadi-tp-openblas.so.0")
    try:
        library = ctypes.CDLL(str(path))
        library.openblas_set_num_threads(ctypes.c_int(int(threads)))
    except (OSError, AttributeError):
        return False
    return True
