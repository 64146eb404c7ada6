"""The numbers the OPF formulation needs, looked up once from a :class:`~pvq_nodes.core.network.Network`.

Data lookup kept apart from the algebra: everything in per unit on the network's MVA base, in bus and
branch order of the network.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..network import Network

@dataclass(frozen=True)
class FeederData:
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
    def from_network(cls, net: Network) -> "FeederData":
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
