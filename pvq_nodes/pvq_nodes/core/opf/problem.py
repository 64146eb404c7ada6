"""The OPF solver object: the NLP built once per feeder (thesis 3.3), re-solved with new measurements.

:class:`OpfProblem` builds the casadi/IPOPT NLP in its constructor; each :meth:`OpfProblem.solve` sets the
parameters (measured inverter P, loads, objective scale) and bounds (availability, capability), warm-starts
from the last success, and returns an :class:`OpfResult` or raises :class:`OpfFailed` / :class:`OpfInputError`.
"""

from __future__ import annotations

import math
import time
from typing import Any, Mapping

import casadi as ca
import numpy as np

from ..network import Network
from .feeder_data import FeederData
from .nlp_builder import NlpBuilder, sparse_dm
from .options import (DEFAULT_IPOPT_OPTIONS, MX_FROM_N_BUS, WARM_START_IPOPT_OPTIONS, WARM_START_MODES,
                      limit_casadi_blas_threads)
from .result import OpfFailed, OpfInputError, OpfResult

#: Bound on every non-slack bus voltage angle (thesis 3.3.2, constraint 2).
ANGLE_LIMIT_DEG = 50.0

#: Automatic objective scale (docs/models.md): ``clip(target / losses, 1, max)``, losses in pu.
_OBJECTIVE_SCALE_TARGET_PU = 0.01
_OBJECTIVE_SCALE_MAX = 1000.0

#: Largest relative excess of a measured inverter P over its rating that is still accepted (rounding).
_P_RATING_TOLERANCE = 1e-9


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
        if self.warm_start_mode not in WARM_START_MODES:
            raise OpfInputError(f"OPF option 'warm_start' must be one of {WARM_START_MODES}, "
                                f"got {self.warm_start_mode!r}")
        self._data = FeederData.from_network(network)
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
        nlp = NlpBuilder(sym)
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

    def _add_variables(self, nlp: NlpBuilder) -> tuple[Any, Any, Any, Any, Any]:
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

    def _add_parameters(self, nlp: NlpBuilder) -> tuple[Any, Any, Any, Any]:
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

    def _add_power_balance_constraints(self, nlp: NlpBuilder, vm: Any, p_sub: Any, q_sub: Any, q_inv: Any,
                                       p_inv: Any, p_load: Any, q_load: Any,
                                       p_from: Any, q_from: Any, p_to: Any, q_to: Any) -> None:
        """Injection = load + shunt + flows leaving the bus, for P and Q at every bus."""
        d = self._data
        n, n_br = d.n_bus, len(d.f)
        branch = np.arange(n_br)
        at_from = sparse_dm(d.f, branch, n, n_br)
        at_to = sparse_dm(d.t, branch, n, n_br)
        at_slack = sparse_dm(np.array([d.slack]), np.array([0]), n, 1)
        inv = np.arange(d.n_inv)
        at_inv = sparse_dm(d.inv_pos, inv, n, d.n_inv)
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

    def _add_branch_rating_constraints(self, nlp: NlpBuilder, p_from: Any, q_from: Any,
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
