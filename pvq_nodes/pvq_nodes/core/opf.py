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

from __future__ import annotations

import ctypes
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .network import Network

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

#: Bound on every non-slack bus voltage angle (thesis 3.3.2, constraint 2).
ANGLE_LIMIT_DEG = 50.0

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

_WARM_START_MODES = ("multipliers", "primal", "none")

#: With ``symbolic="auto"``, feeders of this many buses or more are built as casadi MX graphs, smaller ones as
#: SX graphs (see :data:`PVQ_OPTION_KEYS`): SX for the faster solve wherever its build stays under about a
#: second (1,000 buses), MX where SX's build grows to seconds (2,000 buses and more).
MX_FROM_N_BUS = 1500

#: Automatic objective scale (see the module docstring): ``clip(target / losses, 1, max)``, losses in pu.
_OBJECTIVE_SCALE_TARGET_PU = 0.01
_OBJECTIVE_SCALE_MAX = 1000.0

#: Largest relative excess of a measured inverter P over its rating that is still accepted (rounding).
_P_RATING_TOLERANCE = 1e-9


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


@dataclass(frozen=True)
class _FeederData:
    """The numbers the formulation needs, looked up once from the :class:`Network` (per unit)."""

    n_bus: int
    slack: int                        # position of the slack bus
    bus_numbers: tuple[int, ...]
    f: np.ndarray                     # from-bus positions of the branches
    t: np.ndarray                     # to-bus positions
    y_ff: np.ndarray
    y_ft: np.ndarray
    y_tf: np.ndarray
    y_tt: np.ndarray
    rated: np.ndarray                 # positions of branches with a rating
    rate_pu: np.ndarray               # their ratings
    g_shunt_pu: np.ndarray
    b_shunt_pu: np.ndarray
    v_min_pu: np.ndarray
    v_max_pu: np.ndarray
    v_init_pu: np.ndarray
    p_load_pu: np.ndarray             # defaults when a solve does not give a bus's load
    q_load_pu: np.ndarray
    inv_buses: tuple[int, ...]        # bus numbers of the inverters, in network order
    inv_pos: np.ndarray               # their bus positions
    inv_s_pu: np.ndarray              # apparent-power ratings (0 = no capability limit)
    inv_p_limit_pu: np.ndarray        # largest accepted measured |P| (rating, or p_max if no rating)
    inv_q_min_pu: np.ndarray
    inv_q_max_pu: np.ndarray
    inv_p_default_pu: np.ndarray      # Generator.p_mw, used when a solve gives no measurement
    sub_p_min_pu: float
    sub_p_max_pu: float
    sub_q_min_pu: float
    sub_q_max_pu: float

    @classmethod
    def from_network(cls, net: Network) -> "_FeederData":
        base = net.s_base_mva
        f, t = net.branch_ends()
        y_ff, y_ft, y_tf, y_tt = net.branch_admittances()
        rate = np.array([br.rate_mva for br in net.branches], dtype=float) / base
        rated = np.flatnonzero(rate > 0)
        invs = net.inverters
        s_inv = np.array([g.s_rating_mva for g in invs], dtype=float) / base
        p_max = np.array([max(abs(g.p_max_mw), abs(g.p_min_mw)) for g in invs], dtype=float) / base
        slack_gens = [g for g in net.generators if g.bus == net.slack_bus.number]
        if slack_gens:
            sub = [sum(getattr(g, k) for g in slack_gens) / base
                   for k in ("p_min_mw", "p_max_mw", "q_min_mvar", "q_max_mvar")]
        else:
            sub = [-math.inf, math.inf, -math.inf, math.inf]
        v_min = np.array([b.v_min_pu for b in net.buses], dtype=float)
        v_max = np.array([b.v_max_pu for b in net.buses], dtype=float)
        return cls(
            n_bus=net.n_bus,
            slack=net.slack_index,
            bus_numbers=tuple(net.bus_numbers),
            f=f, t=t, y_ff=y_ff, y_ft=y_ft, y_tf=y_tf, y_tt=y_tt,
            rated=rated, rate_pu=rate[rated],
            g_shunt_pu=np.array([b.g_shunt_mw for b in net.buses], dtype=float) / base,
            b_shunt_pu=np.array([b.b_shunt_mvar for b in net.buses], dtype=float) / base,
            v_min_pu=v_min, v_max_pu=v_max,
            v_init_pu=np.clip(np.ones(net.n_bus), v_min, v_max),
            p_load_pu=net.p_load_mw() / base,
            q_load_pu=net.q_load_mvar() / base,
            inv_buses=tuple(g.bus for g in invs),
            inv_pos=np.array([net.bus_index(g.bus) for g in invs], dtype=int),
            inv_s_pu=s_inv,
            inv_p_limit_pu=np.where(s_inv > 0, s_inv, p_max),
            inv_q_min_pu=np.array([g.q_min_mvar for g in invs], dtype=float) / base,
            inv_q_max_pu=np.array([g.q_max_mvar for g in invs], dtype=float) / base,
            inv_p_default_pu=np.array([g.p_mw for g in invs], dtype=float) / base,
            sub_p_min_pu=sub[0], sub_p_max_pu=sub[1], sub_q_min_pu=sub[2], sub_q_max_pu=sub[3],
        )

    @property
    def n_inv(self) -> int:
        return len(self.inv_buses)


def _sparse_dm(rows: np.ndarray, cols: np.ndarray, n_rows: int, n_cols: int) -> ca.DM:
    """A 0/1 casadi sparse matrix with ones at ``(rows[k], cols[k])`` (duplicates add up)."""
    mat = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_rows, n_cols))
    mat.sum_duplicates()
    sparsity = ca.Sparsity(n_rows, n_cols, mat.indptr.tolist(), mat.indices.tolist())
    return ca.DM(sparsity, mat.data.tolist())


class _NlpBuilder:
    """Accumulates variables, parameters and constraint rows of the NLP in a fixed order."""

    def __init__(self, sym: type) -> None:
        self.sym = sym
        self._x: list[Any] = []
        self._p: list[Any] = []
        self._g: list[Any] = []
        self._n_x = 0
        self._n_p = 0
        self._n_g = 0
        self.lbx: list[np.ndarray] = []
        self.ubx: list[np.ndarray] = []
        self.x0: list[np.ndarray] = []
        self.lbg: list[np.ndarray] = []
        self.ubg: list[np.ndarray] = []

    def variable(self, name: str, lower: np.ndarray, upper: np.ndarray, init: np.ndarray) -> tuple[Any, slice]:
        size = len(lower)
        x = self.sym.sym(name, size)
        self._x.append(x)
        self.lbx.append(np.asarray(lower, dtype=float))
        self.ubx.append(np.asarray(upper, dtype=float))
        self.x0.append(np.asarray(init, dtype=float))
        where = slice(self._n_x, self._n_x + size)
        self._n_x += size
        return x, where

    def parameter(self, name: str, size: int) -> tuple[Any, slice]:
        p = self.sym.sym(name, size)
        self._p.append(p)
        where = slice(self._n_p, self._n_p + size)
        self._n_p += size
        return p, where

    def constraint(self, expr: Any, lower: np.ndarray, upper: np.ndarray) -> slice:
        size = expr.shape[0]
        self._g.append(expr)
        self.lbg.append(np.broadcast_to(np.asarray(lower, dtype=float), (size,)).copy())
        self.ubg.append(np.broadcast_to(np.asarray(upper, dtype=float), (size,)).copy())
        where = slice(self._n_g, self._n_g + size)
        self._n_g += size
        return where

    def nlp(self, objective: Any) -> dict[str, Any]:
        return {"x": ca.vertcat(*self._x), "p": ca.vertcat(*self._p), "f": objective, "g": ca.vertcat(*self._g)}


def _cat(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(0)


class OpfProblem:
    """The thesis' loss-minimising OPF for one feeder, built once and re-solved with new measurements.

    :param network: the feeder; its loads and inverter ``p_mw`` are the defaults of every solve.
    :param options: IPOPT options overriding :data:`DEFAULT_IPOPT_OPTIONS`, plus the pvq keys listed in
        :data:`PVQ_OPTION_KEYS`.
    :raises OpfInputError: an unknown pvq option value, or IPOPT rejecting an option.

    :ivar build_ms: wall time spent building the NLP and the IPOPT instances.
    """

    def __init__(self, network: Network, *, options: Mapping[str, Any] | None = None) -> None:
        t_start = time.perf_counter()
        self.network = network
        opts = dict(options or {})
        symbolic = str(opts.pop("symbolic", "auto")).upper()
        if symbolic == "AUTO":
            symbolic = "SX" if network.n_bus < MX_FROM_N_BUS else "MX"
        expand = bool(opts.pop("expand", False))
        self.warm_start_mode = str(opts.pop("warm_start", "multipliers"))
        objective_scale = opts.pop("objective_scale", "auto")
        if objective_scale != "auto" and not (isinstance(objective_scale, (int, float))
                                              and not isinstance(objective_scale, bool)
                                              and math.isfinite(objective_scale) and objective_scale > 0):
            raise OpfInputError(f"OPF option 'objective_scale' must be 'auto' or a positive number, "
                                f"got {objective_scale!r}")
        self._fixed_objective_scale = None if objective_scale == "auto" else float(objective_scale)
        self._objective_scale = self._fixed_objective_scale or 1.0
        blas_threads = opts.pop("blas_threads", 1)
        if not isinstance(blas_threads, int) or isinstance(blas_threads, bool) or blas_threads < 0:
            raise OpfInputError(f"OPF option 'blas_threads' must be a non-negative integer, got {blas_threads!r}")
        if blas_threads:
            limit_casadi_blas_threads(blas_threads)
        if symbolic not in ("SX", "MX"):
            raise OpfInputError(f"OPF option 'symbolic' must be 'auto', 'SX' or 'MX', got {symbolic!r}")
        if self.warm_start_mode not in _WARM_START_MODES:
            raise OpfInputError(f"OPF option 'warm_start' must be one of {_WARM_START_MODES}, "
                                f"got {self.warm_start_mode!r}")
        self._data = _FeederData.from_network(network)
        self._inv_pos_by_bus = {bus: k for k, bus in enumerate(self._data.inv_buses)}
        self._bus_pos_by_number = {number: i for i, number in enumerate(self._data.bus_numbers)}
        self._build(ca.SX if symbolic == "SX" else ca.MX)
        ipopt_cold = {**DEFAULT_IPOPT_OPTIONS, **opts}
        if "mu_min" not in opts and isinstance(ipopt_cold["tol"], (int, float)):
            # The barrier parameter must be able to fall below the requested tolerance.
            ipopt_cold["mu_min"] = min(float(DEFAULT_IPOPT_OPTIONS["mu_min"]), 0.1 * float(ipopt_cold["tol"]))
        ipopt_warm = {**ipopt_cold, **WARM_START_IPOPT_OPTIONS,
                      **{k: v for k, v in opts.items() if k in WARM_START_IPOPT_OPTIONS}}
        if "mu_init" not in opts and isinstance(ipopt_cold.get("mu_min"), (int, float)):
            # a barrier starting below the floor asked for would be lifted to it at the first update anyway
            ipopt_warm["mu_init"] = max(float(ipopt_warm["mu_init"]), float(ipopt_cold["mu_min"]))
        self.ipopt_options = ipopt_cold
        self._solver_cold = self._make_solver("opf_cold", ipopt_cold, expand)
        self._solver_warm = (self._make_solver("opf_warm", ipopt_warm, expand, share_with=self._solver_cold)
                             if self.warm_start_mode == "multipliers" else self._solver_cold)
        # Last successful solution: casadi DMs x, lam_x, lam_g (passed back unconverted on a warm start) and
        # the objective scale they belong to.
        self._last: dict[str, Any] | None = None
        self.build_ms = (time.perf_counter() - t_start) * 1e3

    # ----- construction: variables, constraints, objective (thesis 3.3) ---------------------------
    def _build(self, sym: type) -> None:
        d = self._data
        nlp = _NlpBuilder(sym)
        va, vm, p_sub, q_sub, q_inv = self._add_variables(nlp)
        p_inv, p_load, q_load, objective_scale = self._add_parameters(nlp)
        p_from, q_from, p_to, q_to = self._branch_flows(va, vm)
        self._add_power_balance_constraints(nlp, vm, p_sub, q_sub, q_inv, p_inv, p_load, q_load,
                                            p_from, q_from, p_to, q_to)
        self._add_branch_rating_constraints(nlp, p_from, q_from, p_to, q_to)
        losses = p_sub + ca.sum1(p_inv) - ca.sum1(p_load) if d.n_inv else p_sub - ca.sum1(p_load)
        self._nlp = nlp.nlp(objective_scale * losses)
        self._lbx = _cat(nlp.lbx)
        self._ubx = _cat(nlp.ubx)
        self._x_flat = _cat(nlp.x0)
        self._lbg = _cat(nlp.lbg)
        self._ubg = _cat(nlp.ubg)
        # Constant solver inputs converted once (numpy -> DM costs ~20 us per array and call).
        self._x_flat_dm = ca.DM(self._x_flat)
        self._lbg_dm = ca.DM(self._lbg)
        self._ubg_dm = ca.DM(self._ubg)
        self._free_buses = np.flatnonzero(np.arange(d.n_bus) != d.slack)

    def _add_variables(self, nlp: _NlpBuilder) -> tuple[Any, Any, Any, Any, Any]:
        d = self._data
        n_free = d.n_bus - 1
        ang = math.radians(ANGLE_LIMIT_DEG)
        va_free, self._i_va = nlp.variable("va", -ang * np.ones(n_free), ang * np.ones(n_free), np.zeros(n_free))
        vm, self._i_vm = nlp.variable("vm", d.v_min_pu, d.v_max_pu, d.v_init_pu)
        p_sub_init = float(np.clip(d.p_load_pu.sum() - d.inv_p_default_pu.sum(), d.sub_p_min_pu, d.sub_p_max_pu))
        q_sub_init = float(np.clip(d.q_load_pu.sum(), d.sub_q_min_pu, d.sub_q_max_pu))
        p_sub, self._i_p_sub = nlp.variable("p_sub", [d.sub_p_min_pu], [d.sub_p_max_pu], [p_sub_init])
        q_sub, self._i_q_sub = nlp.variable("q_sub", [d.sub_q_min_pu], [d.sub_q_max_pu], [q_sub_init])
        q_init = np.clip(np.zeros(d.n_inv), d.inv_q_min_pu, d.inv_q_max_pu)
        q_inv, self._i_q_inv = nlp.variable("q_inv", d.inv_q_min_pu, d.inv_q_max_pu, q_init)
        # Slack angle is the reference, 0: insert it among the free angles.
        s = d.slack
        va = ca.vertcat(va_free[:s], nlp.sym.zeros(1, 1), va_free[s:]) if n_free else nlp.sym.zeros(1, 1)
        return va, vm, p_sub, q_sub, q_inv

    def _add_parameters(self, nlp: _NlpBuilder) -> tuple[Any, Any, Any, Any]:
        d = self._data
        p_inv, self._ip_inv = nlp.parameter("p_inv", d.n_inv)
        p_load, self._ip_pl = nlp.parameter("p_load", d.n_bus)
        q_load, self._ip_ql = nlp.parameter("q_load", d.n_bus)
        objective_scale, self._ip_scale = nlp.parameter("objective_scale", 1)
        return p_inv, p_load, q_load, objective_scale

    def _branch_flows(self, va: Any, vm: Any) -> tuple[Any, Any, Any, Any]:
        """Pi-model flows into each branch at its from and to end (per unit), one expression per branch."""
        d = self._data
        f, t = d.f.tolist(), d.t.tolist()
        vf, vt = vm[f], vm[t]
        delta = va[f] - va[t]
        cos_d, sin_d = ca.cos(delta), ca.sin(delta)
        # V_f V_t* = c + j s: every flow is linear in vf^2, vt^2, c and s. Sharing c and s between the four
        # flows halves the exact Hessian's expression graph (SX, 5,000 buses: 680k -> 381k operations).
        c = vf * vt * cos_d
        s = vf * vt * sin_d
        g_ff, b_ff, g_ft, b_ft, g_tf, b_tf, g_tt, b_tt = self._branch_admittance_dm()
        p_from = g_ff * vf ** 2 + g_ft * c + b_ft * s
        q_from = -b_ff * vf ** 2 + g_ft * s - b_ft * c
        p_to = g_tt * vt ** 2 + g_tf * c - b_tf * s
        q_to = -b_tt * vt ** 2 - g_tf * s - b_tf * c
        return p_from, q_from, p_to, q_to

    def _branch_admittance_dm(self) -> tuple[ca.DM, ...]:
        """``g_ff, b_ff, g_ft, b_ft, g_tf, b_tf, g_tt, b_tt`` per branch as casadi column vectors."""
        d = self._data
        return tuple(ca.DM(part) for y in (d.y_ff, d.y_ft, d.y_tf, d.y_tt) for part in (y.real, y.imag))

    def _add_power_balance_constraints(self, nlp: _NlpBuilder, vm: Any, p_sub: Any, q_sub: Any, q_inv: Any,
                                       p_inv: Any, p_load: Any, q_load: Any,
                                       p_from: Any, q_from: Any, p_to: Any, q_to: Any) -> None:
        """Injection = load + shunt + flows leaving the bus, for P and Q at every bus."""
        d = self._data
        n, n_br = d.n_bus, len(d.f)
        branch = np.arange(n_br)
        at_from = _sparse_dm(d.f, branch, n, n_br)
        at_to = _sparse_dm(d.t, branch, n, n_br)
        at_slack = _sparse_dm(np.array([d.slack]), np.array([0]), n, 1)
        inv = np.arange(d.n_inv)
        at_inv = _sparse_dm(d.inv_pos, inv, n, d.n_inv)
        p_gen = ca.mtimes(at_slack, p_sub)
        q_gen = ca.mtimes(at_slack, q_sub)
        if d.n_inv:
            p_gen = p_gen + ca.mtimes(at_inv, p_inv)
            q_gen = q_gen + ca.mtimes(at_inv, q_inv)
        vm2 = vm ** 2
        p_out = ca.mtimes(at_from, p_from) + ca.mtimes(at_to, p_to)
        q_out = ca.mtimes(at_from, q_from) + ca.mtimes(at_to, q_to)
        g_p = p_gen - p_load - ca.DM(d.g_shunt_pu) * vm2 - p_out
        g_q = q_gen - q_load + ca.DM(d.b_shunt_pu) * vm2 - q_out
        self._ig_p = nlp.constraint(g_p, 0.0, 0.0)
        self._ig_q = nlp.constraint(g_q, 0.0, 0.0)

    def _add_branch_rating_constraints(self, nlp: _NlpBuilder, p_from: Any, q_from: Any,
                                       p_to: Any, q_to: Any) -> None:
        """|S| <= rate at both ends of every rated branch, squared to stay smooth."""
        d = self._data
        if len(d.rated) == 0:
            return
        rows = d.rated.tolist()
        limit = d.rate_pu ** 2
        nlp.constraint(p_from[rows] ** 2 + q_from[rows] ** 2, -np.inf, limit)
        nlp.constraint(p_to[rows] ** 2 + q_to[rows] ** 2, -np.inf, limit)

    def _make_solver(self, name: str, ipopt_options: Mapping[str, Any], expand: bool,
                     share_with: ca.Function | None = None) -> ca.Function:
        """An IPOPT instance for the NLP; with ``share_with``, reuse that instance's derivative functions
        (gradient, constraint Jacobian, exact Lagrangian Hessian) instead of generating them again, which is
        most of the build time (a 5,000-bus build: about 3 s per instance, 1 s when shared)."""
        nlp_options: dict[str, Any] = {"ipopt": dict(ipopt_options), "print_time": False, "error_on_fail": False}
        if expand:
            nlp_options["expand"] = True
        if share_with is not None:
            try:
                nlp_options.update(hess_lag=share_with.get_function("nlp_hess_l"),
                                   jac_g=share_with.get_function("nlp_jac_g"),
                                   grad_f=share_with.get_function("nlp_grad_f"))
            except RuntimeError:  # a casadi without these names: let nlpsol generate them
                pass
        try:
            return ca.nlpsol(name, "ipopt", self._nlp, nlp_options)
        except RuntimeError as err:
            raise OpfInputError(f"IPOPT rejected the OPF options {dict(ipopt_options)}: {err}") from None

    # ----- solving --------------------------------------------------------------------------------
    @property
    def n_variables(self) -> int:
        return int(self._lbx.size)

    @property
    def n_constraints(self) -> int:
        return int(self._lbg.size)

    @property
    def inverter_buses(self) -> tuple[int, ...]:
        return self._data.inv_buses

    def reset_warm_start(self) -> None:
        """Forget the last solution: the next solve starts flat."""
        self._last = None

    def solve(self, *, p_inv_mw: Mapping[int, float] | None = None,
              loads: Mapping[int, tuple[float, float]] | None = None,
              available: Mapping[int, bool] | None = None,
              q_fixed_mvar: Mapping[int, float] | None = None) -> OpfResult:
        """Dispatch inverter Q for one set of measurements.

        Anything not given takes the network's value (loads, ``Generator.p_mw``); every inverter is
        available unless ``available[bus]`` is ``False``.

        :param p_inv_mw: measured real power by inverter bus (generator convention).
        :param loads: measured ``(p_mw, q_mvar)`` by bus (load convention).
        :param available: inverters that cannot take a command (link lost, tripped) map to ``False``.
        :param q_fixed_mvar: the Q an unavailable inverter is assumed to hold (default 0); ignored for
            available inverters.
        :raises OpfInputError: unknown bus, non-finite value, or a measured P above an inverter's rating.
        :raises OpfFailed: IPOPT did not succeed (e.g. the loads cannot be served within the voltage band).
        """
        t_start = time.perf_counter()
        d = self._data
        p_inv_mw_used = self._inverter_p(p_inv_mw)
        p_inv = p_inv_mw_used / self.network.s_base_mva
        p_load, q_load = self._load_vectors(loads)
        param = np.concatenate([p_inv, p_load, q_load, [self._objective_scale]])
        lbx, ubx = self._bounds_for(p_inv, available, q_fixed_mvar)
        warm = self._last is not None and self.warm_start_mode != "none"
        try:
            sol, stats = self._run(warm, param, lbx, ubx)
        except OpfFailed:
            if not warm:
                raise
            # A warm start far from the new optimum can fail where the flat start succeeds.
            warm = False
            sol, stats = self._run(False, param, lbx, ubx)
        x = np.asarray(sol["x"]).ravel()
        self._last = {"x": sol["x"], "lam_x": sol["lam_x"], "lam_g": sol["lam_g"],
                      "scale": float(param[-1])}
        losses_pu = float(x[self._i_p_sub.start]) + float(p_inv.sum()) - float(p_load.sum())
        if self._fixed_objective_scale is None:
            self._objective_scale = float(np.clip(_OBJECTIVE_SCALE_TARGET_PU / max(abs(losses_pu), 1e-12),
                                                  1.0, _OBJECTIVE_SCALE_MAX))

        base = self.network.s_base_mva
        va = np.zeros(d.n_bus)
        va[self._free_buses] = x[self._i_va]
        vm = x[self._i_vm]
        q_inv = x[self._i_q_inv] * base
        numbers = d.bus_numbers
        return OpfResult(
            status=str(stats["return_status"]),
            success=True,
            iterations=int(stats.get("iter_count", -1)),
            losses_mw=losses_pu * base,
            v=vm * np.exp(1j * va),
            v_pu=dict(zip(numbers, vm.tolist())),
            angle_deg=dict(zip(numbers, np.degrees(va).tolist())),
            q_inv_mvar=dict(zip(d.inv_buses, q_inv.tolist())),
            p_inv_mw=dict(zip(d.inv_buses, p_inv_mw_used.tolist())),
            v_substation_pu=float(vm[d.slack]),
            p_substation_mw=float(x[self._i_p_sub.start]) * base,
            q_substation_mvar=float(x[self._i_q_sub.start]) * base,
            solve_ms=(time.perf_counter() - t_start) * 1e3,
            warm_started=warm,
        )

    def _run(self, warm: bool, param: np.ndarray, lbx: np.ndarray,
             ubx: np.ndarray) -> tuple[dict[str, ca.DM], dict[str, Any]]:
        args: dict[str, Any] = {"p": ca.DM(param), "lbx": ca.DM(lbx), "ubx": ca.DM(ubx),
                                "lbg": self._lbg_dm, "ubg": self._ubg_dm}
        if warm and self._last is not None:
            args["x0"] = self._last["x"]
            if self.warm_start_mode == "multipliers":
                # Multipliers scale with the objective: carry them over to this solve's scale.
                ratio = float(param[-1]) / self._last["scale"]
                args["lam_x0"] = self._last["lam_x"] * ratio if ratio != 1.0 else self._last["lam_x"]
                args["lam_g0"] = self._last["lam_g"] * ratio if ratio != 1.0 else self._last["lam_g"]
            solver = self._solver_warm
        else:
            args["x0"] = self._x_flat_dm
            solver = self._solver_cold
        sol = solver(**args)
        stats = solver.stats()
        if not stats.get("success", False):
            status = str(stats.get("return_status", "unknown"))
            iterations = int(stats.get("iter_count", -1))
            hint = (f" (IPOPT rejected an option value; options: {self.ipopt_options})"
                    if status == "Invalid_Option" else "")
            raise OpfFailed(f"OPF on {self.network.name!r} failed: IPOPT status {status} after {iterations} "
                            f"iterations ({'warm' if warm else 'flat'} start){hint}",
                            status=status, iterations=iterations)
        return sol, stats

    # ----- measurement handling -------------------------------------------------------------------
    def _inverter_index(self, bus: object, what: str) -> int:
        try:
            return self._inv_pos_by_bus[bus]  # type: ignore[index]
        except (KeyError, TypeError, ValueError):
            raise OpfInputError(f"{what}: bus {bus!r} has no inverter in network {self.network.name!r} "
                                f"(inverter buses: {list(self._data.inv_buses)})") from None

    def _bus_position(self, bus: object, what: str) -> int:
        try:
            return self._bus_pos_by_number[bus]  # type: ignore[index]
        except (KeyError, TypeError, ValueError):
            raise OpfInputError(f"{what}: no bus {bus!r} in network {self.network.name!r}") from None

    @staticmethod
    def _finite(value: object, what: str) -> float:
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise OpfInputError(f"{what}: {value!r} is not a number") from None
        if not math.isfinite(number):
            raise OpfInputError(f"{what}: {number} is not finite")
        return number

    def _values(self, values: Mapping[int, object], what: str, width: int) -> np.ndarray:
        """``values.values()`` as a float array of shape (len, width), each row checked; errors name the bus."""
        try:
            array = np.array(list(values.values()), dtype=float)
            if array.shape != ((len(values), width) if width > 1 else (len(values),)):
                raise ValueError
        except (TypeError, ValueError):
            for bus, value in values.items():
                if width > 1:
                    try:
                        parts = list(value)  # type: ignore[call-overload]
                    except TypeError:
                        parts = []
                    if len(parts) != width:
                        raise OpfInputError(f"{what}[{bus}]: expected (p_mw, q_mvar), got {value!r}") from None
                    for part in parts:
                        self._finite(part, f"{what}[{bus}]")
                else:
                    self._finite(value, f"{what}[{bus}]")
            raise OpfInputError(f"{what}: values are not numbers") from None
        bad = ~np.isfinite(array.reshape(len(values), -1)).all(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            bus = list(values)[k]
            raise OpfInputError(f"{what}[{bus}]: {values[bus]!r} is not finite")
        return array

    def _inverter_p(self, p_inv_mw: Mapping[int, float] | None) -> np.ndarray:
        """Measured inverter P in MW (network order), checked against the ratings."""
        d = self._data
        base = self.network.s_base_mva
        p_mw = d.inv_p_default_pu * base
        if p_inv_mw:
            idx = np.array([self._inverter_index(bus, "p_inv_mw") for bus in p_inv_mw], dtype=np.intp)
            p_mw[idx] = self._values(p_inv_mw, "p_inv_mw", 1)
        limit_mw = d.inv_p_limit_pu * base
        over = np.abs(p_mw) > limit_mw * (1 + _P_RATING_TOLERANCE) + 1e-12
        if over.any():
            k = int(np.flatnonzero(over)[0])
            raise OpfInputError(f"measured P of the inverter at bus {d.inv_buses[k]} is {p_mw[k]:.6g} MW, "
                                f"above its rating {limit_mw[k]:.6g} MVA")
        return p_mw

    def _load_vectors(self, loads: Mapping[int, tuple[float, float]] | None) -> tuple[np.ndarray, np.ndarray]:
        d = self._data
        p_load = d.p_load_pu.copy()
        q_load = d.q_load_pu.copy()
        if loads:
            base = self.network.s_base_mva
            idx = np.array([self._bus_position(bus, "loads") for bus in loads], dtype=np.intp)
            pq = self._values(loads, "loads", 2) / base
            p_load[idx] = pq[:, 0]
            q_load[idx] = pq[:, 1]
        return p_load, q_load

    def _bounds_for(self, p_inv: np.ndarray, available: Mapping[int, bool] | None,
                    q_fixed_mvar: Mapping[int, float] | None) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds for this solve: inverter Q within its limits and its capability at the measured P;
        an unavailable inverter's Q fixed at ``q_fixed_mvar`` (default 0)."""
        d = self._data
        for bus in q_fixed_mvar or {}:
            self._inverter_index(bus, "q_fixed_mvar")
        q_circle = np.sqrt(np.maximum(d.inv_s_pu ** 2 - p_inv ** 2, 0.0))
        rated = d.inv_s_pu > 0
        q_low = np.where(rated, np.maximum(d.inv_q_min_pu, -q_circle), d.inv_q_min_pu)
        q_high = np.where(rated, np.minimum(d.inv_q_max_pu, q_circle), d.inv_q_max_pu)
        base = self.network.s_base_mva
        for bus, is_available in (available or {}).items():
            k = self._inverter_index(bus, "available")
            if not is_available:
                q_low[k] = q_high[k] = self._finite((q_fixed_mvar or {}).get(bus, 0.0),
                                                    f"q_fixed_mvar[{bus}]") / base
        empty = q_low > q_high
        if empty.any():
            k = int(np.flatnonzero(empty)[0])
            raise OpfInputError(
                f"inverter at bus {d.inv_buses[k]}: no feasible Q at measured P {p_inv[k] * base:.6g} MW "
                f"(Q limits {d.inv_q_min_pu[k] * base:.6g}..{d.inv_q_max_pu[k] * base:.6g} Mvar, "
                f"rating {d.inv_s_pu[k] * base:.6g} MVA)")
        lbx = self._lbx.copy()
        ubx = self._ubx.copy()
        lbx[self._i_q_inv] = q_low
        ubx[self._i_q_inv] = q_high
        return lbx, ubx
