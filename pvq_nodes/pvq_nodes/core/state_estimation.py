"""Weighted-least-squares state estimation over the AC network model, with bad-data detection.

:class:`StateEstimator` is built once per network; :meth:`StateEstimator.estimate` takes a list of
:class:`Measurement` (bus voltage magnitudes, bus P/Q injections, branch P/Q flows at the from end; generator
convention, MW / Mvar / pu) and returns the state that minimises ``sum(((z - h(x)) / sigma)^2)`` by Gauss-Newton
from a flat start: voltage magnitude and angle of every bus (the slack's angle fixed at the case file's), the
injections and the loads they imply. Pseudo-measurements (an unmetered load's profile value, large sigma) and
virtual zero injections (tiny sigma) are measurements like the others.

Bad data (:meth:`StateEstimator.estimate` with ``drop_bad``): while the objective exceeds the chi-square bound of
its degrees of freedom, the measurement with the largest normalised residual above :data:`BAD_DATA_LNR` is
dropped and the state re-estimated. No ROS; a network and measurements in, an :class:`Estimate` out.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .network import Network

__all__ = ["BAD_DATA_LNR", "CHI2_CONFIDENCE", "KINDS", "Estimate", "EstimationError", "Measurement",
           "StateEstimator"]

#: measurement kinds: bus voltage magnitude, bus injections, branch flows at the from end
KINDS = ("v", "p", "q", "p_flow", "q_flow")
#: a measurement whose normalised residual exceeds this is bad data (the usual 3-sigma threshold)
BAD_DATA_LNR = 3.0
#: confidence of the chi-square test that triggers the search for bad data
CHI2_CONFIDENCE = 0.99
MAX_ITERATIONS = 30
TOLERANCE = 1e-10          # largest state update (pu, rad) at convergence


def _chi2_quantile(dof: int) -> float:
    """The chi-square test's threshold for ``dof`` degrees of freedom: ``chi2.ppf(CHI2_CONFIDENCE, dof)`` from
    scipy.special's inverse survival function. Not scipy.stats: its import took 0.59 s, and where it first came
    during an estimate the real-time bad-data budget (0.5 s) was spent before the search began, so the first
    estimate after an attack kept the fake (docs/estimation.md, "Bad data"). scipy.special is imported on first
    use (0.05 s): every device process imports this module for its measurement noise."""
    from scipy.special import chdtri

    return float(chdtri(dof, 1.0 - CHI2_CONFIDENCE))


class EstimationError(ValueError):
    """Measurements the estimator cannot use (unknown bus or branch, a bad sigma, too few to observe the
    state) or an estimate that did not converge; the message names the measurement."""


@dataclass(frozen=True)
class Measurement:
    """One scalar measurement.

    :ivar kind: one of :data:`KINDS`.
    :ivar where: the bus number (``v``, ``p``, ``q``) or the branch's position in ``network.branches``
        (``p_flow``, ``q_flow``, at its from end, leaving the bus).
    :ivar value: pu for ``v``; MW / Mvar for the others, generator convention (a load's P is negative).
    :ivar sigma: its standard deviation, in the unit of ``value``, > 0.
    :ivar name: how messages and results name it (default ``"<kind>@<where>"``).
    """

    kind: str
    where: int
    value: float
    sigma: float
    name: str = ""

    @property
    def label(self) -> str:
        return self.name or f"{self.kind}@{self.where}"


@dataclass(frozen=True)
class Estimate:
    """An estimated state.

    :ivar v_pu: / :ivar angle_deg: each bus's voltage magnitude and angle, by bus number.
    :ivar p_inj_mw: / :ivar q_inj_mvar: each bus's net injection (generator convention) at that state.
    :ivar objective: the weighted sum of squared residuals of the measurements kept.
    :ivar iterations: Gauss-Newton iterations of the last estimate.
    :ivar dropped: labels of the measurements dropped as bad data, in the order they were found.
    :ivar residuals: each kept measurement's normalised residual (its label -> value; NaN where the
        residual's variance is nil, a critical measurement).
    :ivar v_sigma_pu: each bus's voltage-magnitude standard deviation from the gain matrix.
    :ivar p_inj_sigma_mw: / :ivar q_inj_sigma_mvar: the standard deviation of each estimated injection that has
        a measurement (``sqrt(H G^-1 H^T)`` of its row, MW / Mvar); empty without ``uncertainty``.
    """

    v_pu: dict[int, float]
    angle_deg: dict[int, float]
    p_inj_mw: dict[int, float]
    q_inj_mvar: dict[int, float]
    objective: float
    iterations: int
    dropped: tuple[str, ...] = ()
    residuals: dict[str, float] = field(default_factory=dict)
    v_sigma_pu: dict[int, float] = field(default_factory=dict)
    p_inj_sigma_mw: dict[int, float] = field(default_factory=dict)
    q_inj_sigma_mvar: dict[int, float] = field(default_factory=dict)
    #: the search for bad data was cut short by ``budget_s`` with the chi-square test still failing
    search_cut: bool = False


class StateEstimator:
    """WLS state estimation for one network (see the module docstring)."""

    def __init__(self, network: Network) -> None:
        self.network = network
        self._n = network.n_bus
        self._base = float(network.s_base_mva)
        self._ybus = network.ybus().tocsr()
        self._f, self._t = network.branch_ends()
        y_ff, y_ft, _y_tf, _y_tt = network.branch_admittances()
        self._y_ff, self._y_ft = np.asarray(y_ff), np.asarray(y_ft)
        self._slack = network.slack_index
        self._slack_angle = math.radians(network.slack_bus.angle_deg)
        self._angle_cols = np.array([k for k in range(self._n) if k != self._slack], dtype=int)
        n_br = self._f.size
        k = np.arange(n_br)
        self._cf = sp.csr_matrix((np.ones(n_br), (k, self._f)), shape=(n_br, self._n))
        ct = sp.csr_matrix((np.ones(n_br), (k, self._t)), shape=(n_br, self._n))
        self._yf = (sp.diags(self._y_ff) @ self._cf + sp.diags(self._y_ft) @ ct).tocsr()   # I_from = Yf V
        _chi2_quantile(1)       # the import now, not in the first estimate that tests for bad data

    # ----- measurement model ---------------------------------------------------------------------
    def _rows(self, measurements: Sequence[Measurement]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(kind code, position, z in pu, sigma in pu) of every measurement, checked."""
        kinds, where, z, sigma = [], [], [], []
        n_branch = len(self.network.branches)
        for m in measurements:
            if m.kind not in KINDS:
                raise EstimationError(f"measurement {m.label}: kind must be one of {', '.join(KINDS)}")
            if not (math.isfinite(m.value) and math.isfinite(m.sigma) and m.sigma > 0.0):
                raise EstimationError(f"measurement {m.label}: value and sigma must be finite, sigma > 0 "
                                      f"(got {m.value!r}, {m.sigma!r})")
            if m.kind in ("p_flow", "q_flow"):
                if not 0 <= int(m.where) < n_branch:
                    raise EstimationError(f"measurement {m.label}: branch {m.where} is not one of the "
                                          f"{n_branch} branches")
                pos = int(m.where)
            else:
                try:
                    pos = self.network.bus_index(int(m.where))
                except Exception:  # noqa: BLE001 - the network's own error names the bus; ours names the measurement
                    raise EstimationError(f"measurement {m.label}: bus {m.where} is not in the network") from None
            scale = 1.0 if m.kind == "v" else self._base
            kinds.append(KINDS.index(m.kind))
            where.append(pos)
            z.append(m.value / scale)
            sigma.append(m.sigma / scale)
        return np.array(kinds, dtype=int), np.array(where, dtype=int), np.array(z), np.array(sigma)

    def _h_and_jacobian(self, v: np.ndarray, kinds: np.ndarray, where: np.ndarray
                        ) -> tuple[np.ndarray, sp.csr_matrix]:
        """h(x) and dh/dx (columns: the non-slack angles, then every magnitude) at complex voltages ``v``; the
        injection and flow derivatives are formed only when such measurements are given."""
        n = self._n
        vm = np.abs(v)
        v_norm = v / vm
        has = {code: np.flatnonzero(kinds == code) for code in range(len(KINDS))}
        h = np.empty(kinds.size)
        parts: list[tuple[np.ndarray, sp.csr_matrix, sp.csr_matrix]] = []
        if has[0].size:
            rows = has[0]
            h[rows] = vm[where[rows]]
            picks = sp.csr_matrix((np.ones(rows.size), (np.arange(rows.size), where[rows])), shape=(rows.size, n))
            parts.append((rows, sp.csr_matrix((rows.size, n)), picks))
        if has[1].size or has[2].size:
            y = self._ybus
            current = y @ v
            diag_v = sp.diags(v, format="csr")
            ds_dva = (1j * diag_v @ (sp.diags(current, format="csr") - y @ diag_v).conj()).tocsr()
            ds_dvm = (diag_v @ (y @ sp.diags(v_norm, format="csr")).conj()
                      + sp.diags(current.conj() * v_norm, format="csr")).tocsr()
            s_bus = v * current.conj()
            for code, part in ((1, "real"), (2, "imag")):
                rows = has[code]
                if rows.size:
                    h[rows] = getattr(s_bus, part)[where[rows]]
                    parts.append((rows, getattr(ds_dva[where[rows]], part), getattr(ds_dvm[where[rows]], part)))
        if has[3].size or has[4].size:
            f, t = self._f, self._t
            i_f = self._y_ff * v[f] + self._y_ft * v[t]
            s_flow = v[f] * i_f.conj()
            cf, yf = self._cf, self._yf
            d_if_va = yf @ sp.diags(1j * v, format="csr")
            d_if_vm = yf @ sp.diags(v_norm, format="csr")
            vf, i_f_c = sp.diags(v[f], format="csr"), sp.diags(i_f.conj(), format="csr")
            dsf_dva = (i_f_c @ cf @ sp.diags(1j * v, format="csr") + vf @ d_if_va.conj()).tocsr()
            dsf_dvm = (i_f_c @ cf @ sp.diags(v_norm, format="csr") + vf @ d_if_vm.conj()).tocsr()
            for code, part in ((3, "real"), (4, "imag")):
                rows = has[code]
                if rows.size:
                    h[rows] = getattr(s_flow, part)[where[rows]]
                    parts.append((rows, getattr(dsf_dva[where[rows]], part), getattr(dsf_dvm[where[rows]], part)))
        order = np.concatenate([rows for rows, _a, _m in parts])
        jac_a = sp.vstack([a for _r, a, _m in parts], format="csc")[:, self._angle_cols]
        jac_m = sp.vstack([m for _r, _a, m in parts], format="csc")
        stacked = sp.hstack([jac_a, jac_m], format="csr")
        inverse = np.empty_like(order)
        inverse[order] = np.arange(order.size)
        return h, stacked[inverse]

    # ----- estimation ----------------------------------------------------------------------------
    def _solve(self, kinds: np.ndarray, where: np.ndarray, z: np.ndarray, sigma: np.ndarray,
               labels: Sequence[str]) -> tuple[np.ndarray, int, sp.csr_matrix, np.ndarray]:
        n_state = 2 * self._n - 1
        if z.size < n_state:
            raise EstimationError(f"{z.size} measurements cannot observe {n_state} state variables "
                                  f"({self._n} buses): add measurements or pseudo-measurements")
        weights = sp.diags(1.0 / sigma ** 2)
        va = np.full(self._n, self._slack_angle)
        vm = np.ones(self._n)
        for iteration in range(1, MAX_ITERATIONS + 1):
            v = vm * np.exp(1j * va)
            h, jac = self._h_and_jacobian(v, kinds, where)
            gain = (jac.T @ weights @ jac).tocsc()
            rhs = jac.T @ (weights @ (z - h))
            try:
                dx = spla.spsolve(gain, rhs)
            except RuntimeError as exc:
                raise EstimationError(f"the gain matrix is singular: the measurements do not observe the "
                                      f"whole network ({exc})") from None
            if not np.all(np.isfinite(dx)):
                raise EstimationError("the gain matrix is singular: the measurements do not observe the whole "
                                      "network (add measurements or pseudo-measurements)")
            va[self._angle_cols] += dx[: self._n - 1]
            vm += dx[self._n - 1:]
            if np.max(np.abs(dx)) < TOLERANCE:
                v = vm * np.exp(1j * va)
                h, jac = self._h_and_jacobian(v, kinds, where)
                return v, iteration, jac, h
        raise EstimationError(f"the estimate did not converge in {MAX_ITERATIONS} iterations (measurements: "
                              f"{len(labels)}; gross errors or an unobservable network)")

    def estimate(self, measurements: Sequence[Measurement], *, drop_bad: bool = True, max_drops: int = 5,
                 uncertainty: bool = True, budget_s: float | None = None) -> Estimate:
        """The WLS state for ``measurements``; with ``drop_bad`` up to ``max_drops`` bad data dropped in turn.
        ``uncertainty`` False leaves ``residuals`` and ``v_sigma_pu`` empty (they cost a solve with the gain per
        measurement; the bad-data search computes the residuals anyway when the chi-square test fails).
        ``budget_s``: no further bad-data search once this much wall time has passed (a real-time estimator's
        bound on its latency; the estimate so far is returned with ``search_cut``). None: no bound, the same
        result on any host.

        :raises EstimationError: see the class; also when dropping would leave the state unobservable.
        """
        kept = list(measurements)
        dropped: list[str] = []
        started_s = time.perf_counter()
        cut = False
        while True:
            kinds, where, z, sigma = self._rows(kept)
            labels = [m.label for m in kept]
            v, iterations, jac, h = self._solve(kinds, where, z, sigma, labels)
            r = z - h
            objective = float(np.sum((r / sigma) ** 2))
            dof = z.size - (2 * self._n - 1)
            bad = drop_bad and dof > 0 and objective > _chi2_quantile(dof)
            if bad and budget_s is not None and time.perf_counter() - started_s > budget_s:
                bad, cut = False, True
            normalised, v_sigma, h_var = (self._normalised(jac, sigma, r) if bad or uncertainty
                                          else (np.full(z.size, np.nan), None, None))
            worst = int(np.nanargmax(np.abs(normalised))) if bad and np.any(np.isfinite(normalised)) else -1
            if worst < 0 or abs(normalised[worst]) <= BAD_DATA_LNR or len(dropped) >= max_drops:
                break
            dropped.append(labels[worst])
            kept.pop(worst)
        if not uncertainty:
            normalised, v_sigma, h_var = np.full(0, np.nan), None, None
        s_bus = v * (self._ybus @ v).conj() * self._base
        numbers = self.network.bus_numbers
        inj_sigma: dict[int, dict[int, float]] = {1: {}, 2: {}}         # the p and q rows' estimated sigma
        if h_var is not None:
            for i in np.flatnonzero((kinds == 1) | (kinds == 2)):
                inj_sigma[int(kinds[i])][numbers[int(where[i])]] = float(np.sqrt(max(h_var[i], 0.0))) * self._base
        return Estimate(v_pu={b: float(abs(v[k])) for k, b in enumerate(numbers)},
                        angle_deg={b: math.degrees(float(np.angle(v[k]))) for k, b in enumerate(numbers)},
                        p_inj_mw={b: float(s_bus[k].real) for k, b in enumerate(numbers)},
                        q_inj_mvar={b: float(s_bus[k].imag) for k, b in enumerate(numbers)},
                        objective=objective, iterations=iterations, dropped=tuple(dropped),
                        residuals={label: float(x) for label, x in zip(labels, normalised)},
                        v_sigma_pu={} if v_sigma is None else {b: float(v_sigma[k]) for k, b in enumerate(numbers)},
                        p_inj_sigma_mw=inj_sigma[1], q_inj_sigma_mvar=inj_sigma[2], search_cut=cut)

    def _normalised(self, jac: sp.csr_matrix, sigma: np.ndarray, r: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Normalised residuals ``r_i / sqrt(Omega_ii)``, ``Omega = R - H G^-1 H^T``, each bus's voltage
        magnitude sigma ``sqrt((G^-1)_kk)`` and each estimated measurement's variance ``(H G^-1 H^T)_ii`` (pu),
        from one sparse LU of the gain ``G`` solved for ``H^T``."""
        weights = sp.diags(1.0 / sigma ** 2)
        lu = spla.splu((jac.T @ weights @ jac).tocsc())
        solved = lu.solve(jac.T.toarray())                       # G^-1 H^T, states x measurements
        h_g_h = np.asarray(jac.multiply(solved.T).sum(axis=1)).ravel()
        omega = sigma ** 2 - h_g_h
        with np.errstate(invalid="ignore", divide="ignore"):
            normalised = np.where(omega > 1e-12 * sigma ** 2, r / np.sqrt(np.abs(omega)), np.nan)
        n_state = 2 * self._n - 1
        unit = np.zeros((n_state, self._n))
        unit[np.arange(self._n - 1, n_state), np.arange(self._n)] = 1.0
        g_inv_vm = lu.solve(unit)[self._n - 1:, :]
        v_sigma = np.sqrt(np.clip(np.diag(g_inv_vm), 0.0, None))
        return normalised, v_sigma, h_g_h
