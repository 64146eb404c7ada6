"""AC power flow of a feeder: sparse Newton-Raphson in polar coordinates.

:class:`PowerFlowSolver` is built once per :class:`~pvq_nodes.core.network.Network` and re-solved with the
measured inverter outputs and loads (optionally warm-started). The slack is the only voltage-controlled bus,
every other bus is PQ. Sign conventions of :mod:`pvq_nodes.core.network`; a branch flow is the power entering
the branch at that end. Bus model and numerics: docs/models.md. Imports no ROS code.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Mapping

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from .network import Network, NetworkError

__all__ = [
    "PowerFlowNotConverged",
    "PowerFlowResult",
    "PowerFlowSolver",
    "solve_power_flow",
]


class PowerFlowNotConverged(RuntimeError):
    """Newton-Raphson did not reach the mismatch tolerance within ``max_iter`` iterations, or diverged.

    :ivar iterations: Newton updates performed before giving up.
    :ivar max_mismatch_pu: largest absolute P or Q mismatch (per unit) at the last iterate (``nan`` if the
        iterate diverged to non-finite values).
    """

    def __init__(self, message: str, *, iterations: int, max_mismatch_pu: float) -> None:
        super().__init__(message)
        self.iterations = iterations
        self.max_mismatch_pu = max_mismatch_pu


@dataclass(frozen=True, eq=False)
class PowerFlowResult:
    """A converged power-flow solution.

    Arrays are in :attr:`Network.buses` order (``v``) or :attr:`Network.branches` order (branch flows).

    :ivar converged: always ``True`` for a returned result (failures raise :class:`PowerFlowNotConverged`).
    :ivar iterations: Newton updates needed (0 if the start point already met the tolerance).
    :ivar max_mismatch_pu: largest absolute P or Q bus mismatch at the solution, per unit.
    :ivar v: complex bus voltages, per unit.
    :ivar bus_numbers: bus number of each entry of ``v``.
    :ivar s_from_mva: complex power entering each branch at its from end, MVA.
    :ivar s_to_mva: complex power entering each branch at its to end, MVA.
    :ivar losses_mw: total branch real-power loss, MW: series I^2 R and the branches' shunt conductance (a
        transformer's magnetising losses); bus shunt conductances are not included.
    :ivar losses_mvar: total branch reactive loss, Mvar (series I^2 X minus line-charging vars).
    :ivar p_substation_mw: real power the substation injects at the slack bus, generator convention.
    :ivar q_substation_mvar: reactive power the substation injects at the slack bus, generator convention.
    :ivar solve_ms: wall-clock time of :meth:`PowerFlowSolver.solve`, milliseconds.
    """

    converged: bool
    iterations: int
    max_mismatch_pu: float
    v: np.ndarray
    bus_numbers: tuple[int, ...]
    s_from_mva: np.ndarray
    s_to_mva: np.ndarray
    losses_mw: float
    losses_mvar: float
    p_substation_mw: float
    q_substation_mvar: float
    solve_ms: float

    @property
    def v_mag_pu(self) -> np.ndarray:
        """Bus voltage magnitudes (per unit) in bus order."""
        return np.abs(self.v)

    @property
    def v_pu(self) -> dict[int, float]:
        """Voltage magnitude (per unit) by bus number."""
        return dict(zip(self.bus_numbers, np.abs(self.v).tolist()))

    @property
    def angle_deg(self) -> dict[int, float]:
        """Voltage angle (degrees) by bus number."""
        return dict(zip(self.bus_numbers, np.rad2deg(np.angle(self.v)).tolist()))


class PowerFlowSolver:
    """Newton-Raphson power flow for one network, built once and re-solved with new injections.

    :param network: the feeder. Every bus must be connected to the slack bus through branches.
    :raises NetworkError: if some buses form an island without the slack bus.
    """

    def __init__(self, network: Network) -> None:
        self._network = network
        n = network.n_bus
        self._n_bus = n
        self._s_base_mva = float(network.s_base_mva)
        self._bus_numbers = tuple(network.bus_numbers)
        self._slack = network.slack_index
        slack_bus = network.slack_bus
        self._v_slack_default_pu = float(slack_bus.v_pu)
        self._slack_angle_rad = math.radians(slack_bus.angle_deg)

        # --- admittance matrix with every diagonal entry stored explicitly, rows sorted -------------------
        y_coo = network.ybus().tocoo()
        rows = np.concatenate([y_coo.row, np.arange(n)])
        cols = np.concatenate([y_coo.col, np.arange(n)])
        vals = np.concatenate([y_coo.data, np.zeros(n, dtype=complex)])
        y_csr = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
        y_csr.sum_duplicates()
        y_csr.sort_indices()
        self._ybus = y_csr
        self._y_row = np.repeat(np.arange(n), np.diff(y_csr.indptr))
        self._y_col = y_csr.indices.copy()
        self._y_data = y_csr.data.copy()
        self._diag_pos = np.flatnonzero(self._y_row == self._y_col)   # rows sorted: position k is bus k
        if self._diag_pos.size != n:     # cannot happen: every diagonal entry was stored above
            raise RuntimeError(f"internal error: admittance matrix of {network.name!r} lost diagonal entries")

        self._check_connected()
        # Rounding floor of the mismatch: the voltages themselves are only known to ~eps, and a bus's
        # mismatch moves by about |Y_ik| * eps per ulp of a neighbour's voltage.
        row_sum = np.bincount(self._y_row, weights=np.abs(self._y_data), minlength=n)
        self._mismatch_floor_pu = float(2.0 * np.finfo(float).eps * row_sum.max())

        # --- unknowns: angle and magnitude of every non-slack bus, interleaved per bus ---------------------
        # Buses are numbered leaves-first (reverse breadth-first order from the slack), and each bus's
        # (angle, magnitude) pair sits next to its (P, Q) equations. On a radial feeder this ordering
        # eliminates every bus after all its children, so the LU factors have no fill-in at all; weakly
        # meshed feeders get little. The factorisation then uses this order as it is (no re-ordering).
        graph = sp.csr_matrix((np.ones(self._y_row.size), (self._y_row, self._y_col)), shape=(n, n))
        breadth_first = csgraph.breadth_first_order(graph, self._slack, directed=False,
                                                    return_predecessors=False)
        order = breadth_first[::-1]
        self._pq = order[order != self._slack]           # bus positions in elimination order
        m = self._pq.size
        self._m = m
        rank = np.full(n, -1, dtype=int)
        rank[self._pq] = np.arange(m)

        # --- Jacobian pattern: the admittance pattern restricted to non-slack rows and columns -------------
        # Equation 2r is P and 2r+1 is Q of the bus of rank r; unknown 2c is its angle, 2c+1 its magnitude.
        keep = (self._y_row != self._slack) & (self._y_col != self._slack)
        self._sub_pos = np.flatnonzero(keep)
        r = rank[self._y_row[keep]]
        c = rank[self._y_col[keep]]
        j_rows = np.concatenate([2 * r, 2 * r, 2 * r + 1, 2 * r + 1])   # dP/dA, dP/dVm, dQ/dA, dQ/dVm
        j_cols = np.concatenate([2 * c, 2 * c + 1, 2 * c, 2 * c + 1])
        tags = np.arange(j_rows.size, dtype=float) + 1.0      # tag each stacked entry, then read the tags back
        pattern = sp.csc_matrix((tags, (j_rows, j_cols)), shape=(2 * m, 2 * m))
        pattern.sort_indices()
        self._j_perm = pattern.data.astype(np.int64) - 1
        self._j_indices = pattern.indices.copy()
        self._j_indptr = pattern.indptr.copy()

        # --- branch terms for the mismatch and the flows ---------------------------------------------------
        # Bus currents are summed from branch currents written with the voltage *difference* across each
        # series admittance, ``I_from = (y_s / conj(t)) (V_f / t - V_t) + (j b / 2) V_f / |t|^2`` and
        # ``I_to = y_s (V_t - V_f / t) + (j b / 2) V_t``, rather than as ``Y V``, whose row sums cancel
        # almost completely on short lines (|Y| ~ 1e5 pu) and add rounding error on top of the voltages' own;
        # the difference of two close voltages is exact in floating point.
        self._setup_branch_terms(network)

        # --- base injections: loads of the network, inverters at zero -----------------------------------
        self._p_load_mw = network.p_load_mw()
        self._q_load_mvar = network.q_load_mvar()
        self._inverter_pos = {g.bus: network.bus_index(g.bus) for g in network.inverters}

    # ----- public --------------------------------------------------------------------------------------
    @property
    def network(self) -> Network:
        """The network this solver was built for."""
        return self._network

    @property
    def mismatch_floor_pu(self) -> float:
        """Smallest mismatch (per unit) double precision resolves here: ``2 eps max_i sum_k |Y_ik|``.

        On feeders with very short lines (``|Y|`` ~ 1e5 pu) it exceeds 1e-10 pu; :meth:`solve` never asks
        for a tolerance below it (the voltage error at such a mismatch is of order ``eps`` per unit).
        """
        return self._mismatch_floor_pu

    def solve(self, *, p_inv_mw: Mapping[int, float] | None = None,
              q_inv_mvar: Mapping[int, float] | None = None,
              loads: Mapping[int, tuple[float, float]] | None = None,
              v_slack_pu: float | None = None,
              v0: np.ndarray | None = None,
              tol_pu: float = 1e-10,
              max_iter: int = 30) -> PowerFlowResult:
        """Solve the power flow for the given injections.

        :param p_inv_mw: real power of each inverter by bus number, MW, generator convention. Inverters not
            named inject 0 MW.
        :param q_inv_mvar: reactive power of each inverter by bus number, Mvar, generator convention
            (positive = supplying vars). Inverters not named inject 0 Mvar.
        :param loads: ``{bus: (p_mw, q_mvar)}`` replacing those buses' loads, load convention (positive Q =
            inductive). Other buses keep the network's loads.
        :param v_slack_pu: substation voltage magnitude; default the slack bus's ``v_pu``.
        :param v0: complex per-unit start voltages in bus order (e.g. a previous result's ``v``); the slack
            entry is replaced by the slack set-point. Default: flat start at the slack voltage.
        :param tol_pu: convergence tolerance on the largest P or Q mismatch, per unit of ``s_base_mva``;
            raised to :attr:`mismatch_floor_pu` if below it (the achieved value is ``max_mismatch_pu``).
        :param max_iter: most Newton updates allowed.
        :returns: the converged solution.
        :raises ValueError: for an unknown bus, a key that is not an inverter bus, or a non-finite value
            (the message names the argument, bus and value).
        :raises PowerFlowNotConverged: if the mismatch is not below ``tol_pu`` after ``max_iter`` updates,
            the Jacobian is singular, or the iterate becomes non-finite.
        """
        t_start = time.perf_counter()
        if not (isinstance(tol_pu, (int, float)) and math.isfinite(tol_pu) and tol_pu > 0):
            raise ValueError(f"tol_pu must be a positive finite number, got {tol_pu!r}")
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
            raise ValueError(f"max_iter must be a non-negative integer, got {max_iter!r}")

        s_spec = self._specified_injections_pu(p_inv_mw, q_inv_mvar, loads)
        p_load_slack_mw, q_load_slack_mvar = self._slack_load(loads)
        v_slack = self._slack_voltage(v_slack_pu)
        vm, va = self._start_point(v0, v_slack)

        pq = self._pq
        tol_pu = max(float(tol_pu), self._mismatch_floor_pu)
        iterations = 0
        # Non-finite iterates are detected and reported below; numpy's warnings about them would only add noise.
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            v = vm * np.exp(1j * va)
            mismatch, current = self._mismatch(v, s_spec)
            max_mis = float(np.max(np.abs(mismatch))) if self._m else 0.0
            while not max_mis <= tol_pu:
                if not math.isfinite(max_mis):
                    raise PowerFlowNotConverged(
                        f"power flow of {self._network.name!r} diverged (non-finite mismatch) after "
                        f"{iterations} iterations", iterations=iterations, max_mismatch_pu=float("nan"))
                if iterations >= max_iter:
                    raise PowerFlowNotConverged(
                        f"power flow of {self._network.name!r} did not converge in {max_iter} iterations: "
                        f"largest mismatch {max_mis:.3e} pu > tol {tol_pu:.1e} pu",
                        iterations=iterations, max_mismatch_pu=max_mis)
                step = self._newton_step(v, vm, current, mismatch, iterations, max_mis)
                va[pq] += step[0::2]
                vm[pq] += step[1::2]
                iterations += 1
                v = vm * np.exp(1j * va)
                mismatch, current = self._mismatch(v, s_spec)
                max_mis = float(np.max(np.abs(mismatch)))

        return self._result(v, iterations, max_mis, p_load_slack_mw, q_load_slack_mvar, t_start)

    def _setup_branch_terms(self, network: Network) -> None:
        """Per-branch pi-model terms in voltage-difference form and the bus-branch incidence matrices."""
        n = self._n_bus
        n_br = len(network.branches)
        self._br_f, self._br_t = network.branch_ends()
        r = np.array([br.r_pu for br in network.branches], dtype=float)
        x = np.array([br.x_pu for br in network.branches], dtype=float)
        y_sh = np.array([br.g_pu + 1j * br.b_pu for br in network.branches], dtype=complex)
        tap = np.array([br.tap_ratio if br.tap_ratio else 1.0 for br in network.branches], dtype=float)
        shift = np.deg2rad(np.array([br.shift_deg for br in network.branches], dtype=float))
        y_s = 1.0 / (r + 1j * x)
        t = tap * np.exp(1j * shift)
        self._has_taps = bool(np.any(t != 1.0))
        self._br_inv_t = 1.0 / t
        self._br_a_from = y_s / np.conj(t)
        self._br_c_from = 0.5 * y_sh / (t * np.conj(t))
        self._br_y_s = y_s
        self._br_c_to = 0.5 * y_sh
        self._y_shunt = np.array([bus.g_shunt_mw + 1j * bus.b_shunt_mvar for bus in network.buses]) \
            / self._s_base_mva
        k = np.arange(n_br)
        self._c_from = sp.csr_matrix((np.ones(n_br), (self._br_f, k)), shape=(n, n_br))
        self._c_to = sp.csr_matrix((np.ones(n_br), (self._br_t, k)), shape=(n, n_br))
        # The same pi model as Network.branch_admittances(), term by term (guards against drift).
        y_ff, y_ft, y_tf, y_tt = network.branch_admittances()
        mine = (self._br_a_from * self._br_inv_t + self._br_c_from, -self._br_a_from,
                -y_s * self._br_inv_t, y_s + self._br_c_to)
        for name, ref, val in zip(("y_ff", "y_ft", "y_tf", "y_tt"), (y_ff, y_ft, y_tf, y_tt), mine):
            if not np.allclose(val, ref, rtol=1e-12, atol=0.0):
                raise RuntimeError(f"internal error: branch term {name} of {network.name!r} differs from "
                                   "Network.branch_admittances()")

    def _branch_currents(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Currents (per unit) entering every branch at its from and to end."""
        v_f = v[self._br_f]
        v_t = v[self._br_t]
        v_f_ratio = v_f * self._br_inv_t if self._has_taps else v_f
        dv = v_f_ratio - v_t
        i_from = self._br_a_from * dv + self._br_c_from * v_f
        i_to = self._br_c_to * v_t - self._br_y_s * dv
        return i_from, i_to

    def _bus_currents(self, v: np.ndarray) -> np.ndarray:
        """Current (per unit) each bus injects into the network, ``Y V`` computed from branch currents."""
        i_from, i_to = self._branch_currents(v)
        return self._c_from @ i_from + self._c_to @ i_to + self._y_shunt * v

    # ----- Newton-Raphson pieces -----------------------------------------------------------------------
    def _mismatch(self, v: np.ndarray, s_spec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interleaved ``[dP, dQ]`` (per unit) per non-slack bus in elimination order (computed minus
        specified injection), and the bus current injections ``I = Y V`` it was computed from."""
        pq = self._pq
        current = self._bus_currents(v)
        d_s = v[pq] * np.conj(current[pq]) - s_spec[pq]
        out = np.empty(2 * self._m)
        out[0::2] = d_s.real
        out[1::2] = d_s.imag
        return out, current

    def _newton_step(self, v: np.ndarray, vm: np.ndarray, current: np.ndarray, mismatch: np.ndarray,
                     iterations: int, max_mis: float) -> np.ndarray:
        """Solve ``J dx = -mismatch``; ``dx`` interleaves (d angle, d magnitude) per bus like the mismatch."""
        jac = self._jacobian(v, vm, current)
        try:
            lu = spla.splu(jac, permc_spec="NATURAL", diag_pivot_thresh=0.1,
                           options=dict(SymmetricMode=True))
            step = lu.solve(-mismatch)
        except RuntimeError as exc:          # SuperLU: "Factor is exactly singular"
            raise PowerFlowNotConverged(
                f"power flow of {self._network.name!r}: singular Jacobian at iteration {iterations + 1} "
                f"({exc})", iterations=iterations, max_mismatch_pu=max_mis) from None
        if not np.all(np.isfinite(step)):
            raise PowerFlowNotConverged(
                f"power flow of {self._network.name!r} diverged (non-finite Newton step) at iteration "
                f"{iterations + 1}", iterations=iterations, max_mismatch_pu=max_mis)
        return step

    def _jacobian(self, v: np.ndarray, vm: np.ndarray, current: np.ndarray) -> sp.csc_matrix:
        """Polar Jacobian over the non-slack buses, CSC, in the interleaved elimination order.

        With ``I = Y V`` and entries ``Y_ik`` of the stored pattern (MATPOWER's ``dSbus_dV``)::

            dS_i/dVm_k = V_i conj(Y_ik V_k / |V_k|)  (+ conj(I_i) V_i / |V_i|  if i = k)
            dS_i/dA_k  = -j V_i conj(Y_ik V_k)        (+ j V_i conj(I_i)        if i = k)
        """
        row, col, y = self._y_row, self._y_col, self._y_data
        v_unit = v / vm
        v_row = v[row]
        ds_dvm = v_row * np.conj(y * v_unit[col])
        ds_dva = -1j * v_row * np.conj(y * v[col])
        ds_dvm[self._diag_pos] += np.conj(current) * v_unit
        ds_dva[self._diag_pos] += 1j * v * np.conj(current)
        dvm = ds_dvm[self._sub_pos]
        dva = ds_dva[self._sub_pos]
        stacked = np.concatenate([dva.real, dvm.real, dva.imag, dvm.imag])
        size = 2 * self._m
        return sp.csc_matrix((stacked[self._j_perm], self._j_indices, self._j_indptr), shape=(size, size))

    # ----- inputs --------------------------------------------------------------------------------------
    def _specified_injections_pu(self, p_inv_mw: Mapping[int, float] | None,
                                 q_inv_mvar: Mapping[int, float] | None,
                                 loads: Mapping[int, tuple[float, float]] | None) -> np.ndarray:
        """Net specified injection at every bus, per unit, generator convention."""
        p_mw = -self._p_load_mw.copy()
        q_mvar = -self._q_load_mvar.copy()
        if loads is not None:
            for bus, value in self._items(loads, "loads"):
                pos = self._bus_position(bus, "loads")
                p_load, q_load = self._load_pair(bus, value)
                p_mw[pos] = -p_load
                q_mvar[pos] = -q_load
        for name, target, values in (("p_inv_mw", p_mw, p_inv_mw), ("q_inv_mvar", q_mvar, q_inv_mvar)):
            if values is None:
                continue
            for bus, value in self._items(values, name):
                pos = self._inverter_position(bus, name)
                target[pos] += self._finite(value, f"{name}[{bus}]")
        return (p_mw + 1j * q_mvar) / self._s_base_mva

    def _slack_load(self, loads: Mapping[int, tuple[float, float]] | None) -> tuple[float, float]:
        """Load (MW, Mvar) at the slack bus in force for this solve."""
        slack_number = self._bus_numbers[self._slack]
        if loads is not None and slack_number in loads:
            return self._load_pair(slack_number, loads[slack_number])
        return float(self._p_load_mw[self._slack]), float(self._q_load_mvar[self._slack])

    def _slack_voltage(self, v_slack_pu: float | None) -> float:
        if v_slack_pu is None:
            return self._v_slack_default_pu
        value = self._finite(v_slack_pu, f"v_slack_pu (slack bus {self._bus_numbers[self._slack]})")
        if value <= 0:
            raise ValueError(f"v_slack_pu (slack bus {self._bus_numbers[self._slack]}) must be positive, "
                             f"got {value}")
        return value

    def _start_point(self, v0: np.ndarray | None, v_slack: float) -> tuple[np.ndarray, np.ndarray]:
        """Start magnitudes and angles (radians); the slack entry always holds the set-point."""
        n = self._n_bus
        if v0 is None:
            vm = np.full(n, v_slack)
            va = np.full(n, self._slack_angle_rad)
        else:
            try:
                start = np.asarray(v0, dtype=complex)
            except (TypeError, ValueError):
                raise ValueError(f"v0 must be an array of complex per-unit voltages, got {type(v0).__name__}") \
                    from None
            if start.shape != (n,):
                raise ValueError(f"v0 must have shape ({n},) (one voltage per bus), got {start.shape}")
            bad = np.flatnonzero(~np.isfinite(start) | (np.abs(start) == 0))
            bad = bad[bad != self._slack]
            if bad.size:
                k = int(bad[0])
                raise ValueError(f"v0 at bus {self._bus_numbers[k]} must be finite and non-zero, got {start[k]}")
            vm = np.abs(start)
            va = np.angle(start)
        vm[self._slack] = v_slack
        va[self._slack] = self._slack_angle_rad
        return vm, va

    def _items(self, values: Mapping, name: str):
        if not isinstance(values, Mapping):
            raise ValueError(f"{name} must be a mapping from bus number to value, got {type(values).__name__}")
        return values.items()

    def _bus_position(self, bus: object, name: str) -> int:
        if not self._network.has_bus(bus):  # type: ignore[arg-type]
            raise ValueError(f"{name}: no bus {bus!r} in network {self._network.name!r}")
        return self._network.bus_index(bus)  # type: ignore[arg-type]

    def _inverter_position(self, bus: object, name: str) -> int:
        self._bus_position(bus, name)
        try:
            return self._inverter_pos[bus]  # type: ignore[index]
        except KeyError:
            raise ValueError(f"{name}: bus {bus!r} has no inverter (inverter buses: "
                             f"{sorted(self._inverter_pos)})") from None

    def _load_pair(self, bus: int, value: object) -> tuple[float, float]:
        try:
            p_load, q_load = value  # type: ignore[misc]
        except (TypeError, ValueError):
            raise ValueError(f"loads[{bus}] must be a (p_mw, q_mvar) pair, got {value!r}") from None
        return (self._finite(p_load, f"loads[{bus}] p_mw"), self._finite(q_load, f"loads[{bus}] q_mvar"))

    @staticmethod
    def _finite(value: object, what: str) -> float:
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ValueError(f"{what} must be a number, got {value!r}") from None
        if not math.isfinite(number):
            raise ValueError(f"{what} must be finite, got {value!r}")
        return number

    def _check_connected(self) -> None:
        problem = self._network.island_error()
        if problem:
            raise NetworkError(problem)

    # ----- output --------------------------------------------------------------------------------------
    def _result(self, v: np.ndarray, iterations: int, max_mis: float, p_load_slack_mw: float,
                q_load_slack_mvar: float, t_start: float) -> PowerFlowResult:
        i_from, i_to = self._branch_currents(v)
        s_from = v[self._br_f] * np.conj(i_from) * self._s_base_mva
        s_to = v[self._br_t] * np.conj(i_to) * self._s_base_mva
        losses = complex(np.sum(s_from + s_to))
        i_slack = self._bus_currents(v)[self._slack]
        s_slack_mva = complex(v[self._slack] * np.conj(i_slack)) * self._s_base_mva
        v_out = v.copy()
        v_out.setflags(write=False)
        s_from.setflags(write=False)
        s_to.setflags(write=False)
        return PowerFlowResult(
            converged=True,
            iterations=iterations,
            max_mismatch_pu=max_mis,
            v=v_out,
            bus_numbers=self._bus_numbers,
            s_from_mva=s_from,
            s_to_mva=s_to,
            losses_mw=losses.real,
            losses_mvar=losses.imag,
            p_substation_mw=s_slack_mva.real + p_load_slack_mw,
            q_substation_mvar=s_slack_mva.imag + q_load_slack_mvar,
            solve_ms=(time.perf_counter() - t_start) * 1e3,
        )


def solve_power_flow(network: Network, **kwargs) -> PowerFlowResult:
    """Build a :class:`PowerFlowSolver` for ``network`` and solve once.

    :param network: the feeder.
    :param kwargs: passed to :meth:`PowerFlowSolver.solve`.
    """
    return PowerFlowSolver(network).solve(**kwargs)
