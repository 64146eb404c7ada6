"""A linearised OPF as a plug-in: LinDistFlow (Baran and Wu's DistFlow without the loss terms) solved as a convex
QP, fast and approximate.

On a radial feeder, with ``P_j``, ``Q_j`` the flows into bus ``j``'s subtree over its parent branch (r, x) and
``w_j`` its squared voltage magnitude (per unit):

    P_j = sum of children's P + p_load_j - p_inv_j          (real power balance, losses dropped)
    Q_j = sum of children's Q + q_load_j - q_inv_j - b_j    (b_j: bus shunt susceptance at 1 pu)
    w_j = w_parent - 2 (r P_j + x Q_j)
    v_min^2 <= w <= v_max^2 at every bus (the substation's bounds too),  -q_max <= q_inv <= q_max

minimising sum r (P_j^2 + Q_j^2) / w_0, the losses, with 1 / w_0 linearised about the first solution's losses
(so that the substation voltage is raised as the exact OPF raises it). With shunt conductance G (a transformer's
magnetising losses, G w_0) the voltage is then set to minimise both (``radial.loss_minimising_w0``) and the Q
solved once more at it. The flows and voltages are eliminated
(affine in the injections on a tree), so the QP is over the plants' Q and ``w_0`` only; its matrices are built
once for the network, each dispatch changes the linear term, the bounds and the voltage rows' limits (an
unavailable plant is held at its fixed Q), and qpOASES (through casadi's ``conic``) solves it twice. Dropping the losses from the
balance and the voltage equation moves the commands off the exact OPF's; put through the exact power flow,
they lose at most 0.002 % more than its optimum on the thesis feeder and the 33-bus case
(tests/core/test_shipped_controllers.py). Options: none. Needs a radial network (a tree rooted at the slack
bus) of lines (tap ratio 1). No ROS.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import sys
from typing import Any, Iterator, Mapping

import casadi as ca
import numpy as np

from ..controller import ControllerCommands, ControllerError, ControllerInputs
from ..network import Network
from .radial import RadialTree, loss_minimising_w0, shunt_conductance_pu

__all__ = ["LinDistFlow"]

#: the dense QP over the plants' Q and the squared substation voltage (qpOASES: an active-set method, exact)
SOLVER_OPTIONS = {"printLevel": "none", "error_on_fail": False}


class LinDistFlow:
    """The LinDistFlow QP over every plant's Q and the substation voltage.

    The tree's flows and voltages are affine in the injections, so the QP is posed over the plants' Q and the
    squared substation voltage ``w0`` alone: ``Q_flow = T (q_const - S q)`` (``T``: which buses each branch
    feeds), ``w = w0 + c + 2 K q`` with ``K = Pth diag(x) T S`` (``Pth``: which branches lead to each bus).
    That keeps it small (plants + 1 variables, one voltage row per bus) and dense, for qpOASES.
    """

    def __init__(self, network: Network, options: Mapping[str, Any]) -> None:
        if options:
            raise ControllerError(f"LinDistFlow takes no options, got {', '.join(map(str, options))}")
        self.network = network
        n = network.n_bus
        tree = RadialTree.of(network, "LinDistFlow")
        root, path, r, x = tree.root, tree.path, tree.r_pu, tree.x_pu
        feeds = path.T
        self._plants = [g.bus for g in network.inverters]
        plant_idx = [network.bus_index(b) for b in self._plants]
        select = np.zeros((n, len(self._plants)))
        select[plant_idx, range(len(self._plants))] = 1.0
        self._feeds, self._r = feeds, r
        self._m = feeds @ select                               # Q_flow = T q_const - m q
        self._a_r, self._a_x = path @ (r[:, None] * feeds), path @ (x[:, None] * feeds)   # w - w0 = -2 (a_r p + a_x q)
        rows = [k for k in range(n) if k != root]
        self._rows = np.array(rows, dtype=int)
        k_q = 2.0 * (self._a_x @ select)[self._rows]            # d w / d q, plants' Q entering with minus
        self._a = ca.DM(np.hstack([k_q, np.ones((len(rows), 1))]))
        self._h = ca.DM(np.block([[2.0 * self._m.T @ (r[:, None] * self._m), np.zeros((len(self._plants), 1))],
                                  [np.zeros((1, len(self._plants) + 1))]]))
        with _banner_silenced():
            self._solver = ca.conic("lindistflow", "qpoases", {"h": self._h.sparsity(), "a": self._a.sparsity()},
                                    SOLVER_OPTIONS)
        self._s_base = float(network.s_base_mva)
        self._root = root
        self._v_min = np.array([b.v_min_pu for b in network.buses])
        self._v_max = np.array([b.v_max_pu for b in network.buses])
        self._base_p_load, self._base_q_load = network.p_load_mw(), network.q_load_mvar()
        self._b_shunt = np.array([b.b_shunt_mvar for b in network.buses])
        self._shunt_g_pu = shunt_conductance_pu(network)

    def dispatch(self, inputs: ControllerInputs, t_s: float) -> ControllerCommands:
        net, base, m = self.network, self._s_base, len(self._plants)
        p_net, q_const = self._base_p_load.copy(), self._base_q_load - self._b_shunt
        for bus, (p, q) in inputs.loads.items():
            idx = net.bus_index(bus)
            p_net[idx], q_const[idx] = p, q - self._b_shunt[idx]
        for bus in self._plants:
            p_net[net.bus_index(bus)] -= inputs.p_inv_mw.get(bus, 0.0)
        p_net, q_const = p_net / base, q_const / base
        p_flow, q_flow0 = self._feeds @ p_net, self._feeds @ q_const
        # w_k = w0 - 2 (a_r p_net + a_x q_const)_k + 2 (a_x S q)_k
        c = -2.0 * (self._a_r @ p_net + self._a_x @ q_const)[self._rows]
        lba, uba = self._v_min[self._rows] ** 2 - c, self._v_max[self._rows] ** 2 - c
        lbx, ubx = np.zeros(m + 1), np.zeros(m + 1)
        for k, bus in enumerate(self._plants):
            if inputs.available.get(bus, True):
                q_max = inputs.q_max_mvar.get(bus, 0.0) / base
                lbx[k], ubx[k] = -q_max, q_max
            else:
                lbx[k] = ubx[k] = inputs.q_fixed_mvar.get(bus, 0.0) / base
        lbx[m], ubx[m] = self._v_min[self._root] ** 2, self._v_max[self._root] ** 2
        g = np.zeros(m + 1)
        g[:m] = -2.0 * self._m.T @ (self._r * q_flow0)
        # losses at 1 pu first; then their first-order fall with the substation voltage, L / w0 ~ L (2 - w0),
        # which the 1-pu objective lacks (it would leave the setpoint anywhere in its band)
        for _ in range(2):
            sol = self._solver(h=self._h, g=g, a=self._a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
            stats = self._solver.stats()
            if not stats.get("success", False):
                raise ControllerError(f"LinDistFlow QP: {stats.get('return_status', 'failed')}")
            z = np.asarray(sol["x"]).ravel()
            q_flow = q_flow0 - self._m @ z[:m]
            losses_pu = float(np.sum(self._r * (p_flow ** 2 + q_flow ** 2)))
            g[m] = -losses_pu
        solves = 2
        if self._shunt_g_pu > 0.0:
            # shunt losses G w0 rise with the voltage: the voltage that minimises L / w0 + G w0 within what the
            # rows allow at these Q, then the Q once more at that voltage
            rows_w0 = np.asarray(lba).ravel() - (np.asarray(self._a)[:, :m] @ z[:m])
            low = max(float(lbx[m]), float(np.max(rows_w0)) if rows_w0.size else float(lbx[m]))
            w_best = loss_minimising_w0(losses_pu, self._shunt_g_pu, low, float(z[m]))
            lbx[m] = ubx[m] = w_best
            sol = self._solver(h=self._h, g=g, a=self._a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
            if not self._solver.stats().get("success", False):
                raise ControllerError(f"LinDistFlow QP: {self._solver.stats().get('return_status', 'failed')}")
            z = np.asarray(sol["x"]).ravel()
            q_flow = q_flow0 - self._m @ z[:m]
            losses_pu = float(np.sum(self._r * (p_flow ** 2 + q_flow ** 2)))
            solves += 1
        q = {bus: float(z[k] * base) for k, bus in enumerate(self._plants)}
        w0 = max(float(z[m]), 1e-6)
        losses_kw = (losses_pu / w0 + self._shunt_g_pu * w0) * base * 1e3
        return ControllerCommands(q_mvar=q, v_substation_pu=math.sqrt(w0), status="lindistflow_optimal",
                                  losses_kw=losses_kw, iterations=solves)     # QP solves


@contextlib.contextmanager
def _banner_silenced() -> Iterator[None]:
    """qpOASES prints its licence banner on the C stdout when a solver is built, whatever its print level: keep
    it out of pvq's output (``pvq run --dry-run``, the CLI's tables) by pointing file descriptor 1 at /dev/null
    meanwhile, flushing the C buffer before it is pointed back."""
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        libc.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
