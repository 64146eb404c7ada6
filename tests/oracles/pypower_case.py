"""PYPOWER as an independent oracle for :mod:`pvq_nodes.core.opf`.

:func:`to_ppc` writes a :class:`~pvq_nodes.core.network.Network` plus one set of OPF parameters (measured
inverter P, loads, availability) as a PYPOWER case; :func:`run_opf` solves it with PYPOWER's ``runopf`` (PIPS)
and reports losses, inverter Q and voltages in the same units as :class:`~pvq_nodes.core.opf.OpfResult`.

How the thesis' OPF is expressed in PYPOWER:

* every inverter is a generator with ``PMIN = PMAX = measured P``. PYPOWER has no circle constraint
  ``p^2 + q^2 <= s^2``; with P fixed it is the same as the box ``|q| <= sqrt(s^2 - p^2)``, so
  ``QMAX = min(q_max, sqrt(s^2 - p^2))`` and ``QMIN = max(q_min, -sqrt(s^2 - p^2))``. An unavailable inverter
  gets ``QMIN = QMAX = q_fixed``;
* the substation is a generator at the reference bus with a linear cost of 1e6 per MW (oracles.md pitfall 2);
  the inverters cost nothing, so minimising cost is minimising the substation's P, i.e. the losses;
* every branch gets a large, never-binding RATE_A unless it has its own rating (pitfall 1), and PIPS runs at
  tolerances of 1e-10 (pitfalls 2 and 7).

PYPOWER has no bus-angle bounds; the OPF's +-50 degree bounds never bind on a distribution feeder.

The module also builds the two test feeders independently of ``pvq_nodes.core.casefile``:
:func:`thesis_network` from the thesis' tables 4.1-4.3 and :func:`case33bw_network` from pandapower's copy of
the Baran-Wu case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np
from pypower import idx_brch, idx_bus, idx_cost, idx_gen
from pypower.ppoption import ppoption
from pypower.runopf import runopf

from pvq_nodes.core.network import Branch, Bus, BusKind, Generator, Network

#: RATE_A written on branches without their own rating: far above any flow on the test feeders.
NEVER_BINDING_RATE_MVA = 1e5
#: Cost of the substation's real power, per MW (oracles.md pitfall 2).
SUBSTATION_COST_PER_MW = 1e6
#: PIPS tolerances used for the oracle (oracles.md pitfalls 2 and 7).
ORACLE_TOLERANCE = 1e-10


@dataclass(frozen=True)
class OracleOpf:
    """PYPOWER's OPF solution in pvq units (MW / Mvar, generator convention, per unit voltages)."""

    success: bool
    losses_mw: float
    q_inv_mvar: Mapping[int, float]
    v_pu: Mapping[int, float]
    angle_deg: Mapping[int, float]
    p_substation_mw: float
    q_substation_mvar: float


def _inverter_q_box(gen: Generator, p_mw: float) -> tuple[float, float]:
    """The Q range of an inverter at fixed P: generator limits intersected with the capability circle."""
    if gen.s_rating_mva <= 0:
        return gen.q_min_mvar, gen.q_max_mvar
    q_circle = math.sqrt(max(gen.s_rating_mva ** 2 - p_mw ** 2, 0.0))
    return max(gen.q_min_mvar, -q_circle), min(gen.q_max_mvar, q_circle)


def to_ppc(network: Network, *, p_inv_mw: Mapping[int, float] | None = None,
           loads: Mapping[int, tuple[float, float]] | None = None,
           available: Mapping[int, bool] | None = None,
           q_fixed_mvar: Mapping[int, float] | None = None) -> dict:
    """A PYPOWER case for the OPF of ``network`` with the given parameters (same meaning as ``OpfProblem.solve``)."""
    p_inv_mw = dict(p_inv_mw or {})
    loads = dict(loads or {})
    available = dict(available or {})
    q_fixed_mvar = dict(q_fixed_mvar or {})
    slack = network.slack_bus.number
    inverter_buses = set(network.inverter_buses)

    bus = np.zeros((network.n_bus, 13))
    for i, b in enumerate(network.buses):
        p_load, q_load = loads.get(b.number, (b.p_load_mw, b.q_load_mvar))
        kind = BusKind.SLACK if b.number == slack else (BusKind.PV if b.number in inverter_buses else BusKind.PQ)
        bus[i, [idx_bus.BUS_I, idx_bus.BUS_TYPE, idx_bus.PD, idx_bus.QD, idx_bus.GS, idx_bus.BS]] = [
            b.number, int(kind), p_load, q_load, b.g_shunt_mw, b.b_shunt_mvar]
        bus[i, [idx_bus.BUS_AREA, idx_bus.VM, idx_bus.VA, idx_bus.BASE_KV, idx_bus.ZONE]] = [1, 1.0, 0.0, b.base_kv, 1]
        bus[i, [idx_bus.VMAX, idx_bus.VMIN]] = [b.v_max_pu, b.v_min_pu]

    gens = []
    costs = []
    substation = [g for g in network.generators if g.bus == slack]
    if not substation:
        substation = [Generator(slack, 1e4, -1e4, 1e4, -1e4)]
    for g in substation:
        gens.append((g.bus, g.p_min_mw, g.p_max_mw, g.q_min_mvar, g.q_max_mvar))
        costs.append(SUBSTATION_COST_PER_MW)
    for g in network.inverters:
        p = float(p_inv_mw.get(g.bus, g.p_mw))
        if available.get(g.bus, True):
            q_min, q_max = _inverter_q_box(g, p)
        else:
            q_min = q_max = float(q_fixed_mvar.get(g.bus, 0.0))
        gens.append((g.bus, p, p, q_min, q_max))
        costs.append(0.0)
    gen = np.zeros((len(gens), 21))
    gencost = np.zeros((len(gens), 6))
    for k, (number, p_min, p_max, q_min, q_max) in enumerate(gens):
        gen[k, [idx_gen.GEN_BUS, idx_gen.PG, idx_gen.QG, idx_gen.QMAX, idx_gen.QMIN, idx_gen.VG]] = [
            number, 0.5 * (p_min + p_max), 0.5 * (q_min + q_max), q_max, q_min, 1.0]
        gen[k, [idx_gen.MBASE, idx_gen.GEN_STATUS, idx_gen.PMAX, idx_gen.PMIN]] = [
            network.s_base_mva, 1, p_max, p_min]
        gencost[k, [idx_cost.MODEL, idx_cost.NCOST]] = [idx_cost.POLYNOMIAL, 2]
        gencost[k, idx_cost.COST] = costs[k]

    branch = np.zeros((len(network.branches), 13))
    for k, br in enumerate(network.branches):
        rate = br.rate_mva if br.rate_mva > 0 else NEVER_BINDING_RATE_MVA
        branch[k, [idx_brch.F_BUS, idx_brch.T_BUS, idx_brch.BR_R, idx_brch.BR_X, idx_brch.BR_B]] = [
            br.from_bus, br.to_bus, br.r_pu, br.x_pu, br.b_pu]
        branch[k, [idx_brch.RATE_A, idx_brch.RATE_B, idx_brch.RATE_C]] = [rate, rate, rate]
        branch[k, [idx_brch.TAP, idx_brch.SHIFT, idx_brch.BR_STATUS]] = [
            0.0 if br.tap_ratio == 1.0 else br.tap_ratio, br.shift_deg, 1]
        branch[k, [idx_brch.ANGMIN, idx_brch.ANGMAX]] = [-360.0, 360.0]
    return {"version": "2", "baseMVA": float(network.s_base_mva), "bus": bus, "gen": gen,
            "branch": branch, "gencost": gencost}


def run_opf(network: Network, *, tolerance: float = ORACLE_TOLERANCE, **parameters) -> OracleOpf:
    """Solve the OPF of ``network`` with PYPOWER ``runopf``; ``parameters`` as for :func:`to_ppc`."""
    ppc = to_ppc(network, **parameters)
    options = ppoption(VERBOSE=0, OUT_ALL=0, OPF_VIOLATION=tolerance, PDIPM_FEASTOL=tolerance,
                       PDIPM_GRADTOL=tolerance, PDIPM_COMPTOL=tolerance, PDIPM_COSTTOL=tolerance,
                       PDIPM_MAX_IT=500)
    result = runopf(ppc, options)
    gen = result["gen"]
    bus = result["bus"]
    n_sub = max(1, sum(1 for g in network.generators if g.bus == network.slack_bus.number))
    inverter_buses = network.inverter_buses
    losses = float(gen[:, idx_gen.PG].sum() - bus[:, idx_bus.PD].sum())
    return OracleOpf(
        success=bool(result["success"]),
        losses_mw=losses,
        q_inv_mvar={b: float(gen[n_sub + k, idx_gen.QG]) for k, b in enumerate(inverter_buses)},
        v_pu={int(row[idx_bus.BUS_I]): float(row[idx_bus.VM]) for row in bus},
        angle_deg={int(row[idx_bus.BUS_I]): float(row[idx_bus.VA]) for row in bus},
        p_substation_mw=float(gen[:n_sub, idx_gen.PG].sum()),
        q_substation_mvar=float(gen[:n_sub, idx_gen.QG].sum()),
    )


# ----- independent test feeders -------------------------------------------------------------------
THESIS_BASE_KV = 12.47
THESIS_LOADS = {2: (5.0, 1.7), 4: (3.0, 1.0), 6: (3.0, 1.7)}


def thesis_network(v_min_pu: float = 0.95, v_max_pu: float = 1.05) -> Network:
    """The thesis feeder from tables 4.1-4.3: six buses in series, 0.1 + j0.05 ohm per branch, 1 MVA base."""
    z_base_ohm = THESIS_BASE_KV ** 2 / 1.0
    buses = []
    for number in range(1, 7):
        kind = BusKind.SLACK if number == 1 else (BusKind.PV if number in (3, 5) else BusKind.PQ)
        p_mw, q_mvar = THESIS_LOADS.get(number, (0.0, 0.0))
        buses.append(Bus(number, f"Bus{number}", kind, THESIS_BASE_KV, p_load_mw=p_mw, q_load_mvar=q_mvar,
                         v_min_pu=v_min_pu, v_max_pu=v_max_pu))
    branches = [Branch(k, k + 1, 0.1 / z_base_ohm, 0.05 / z_base_ohm) for k in range(1, 6)]
    generators = [Generator(1, 20.0, -20.0, 20.0, -20.0),
                  Generator(3, 0.5, -0.5, 0.5, -0.5, s_rating_mva=0.5),
                  Generator(5, 0.5, -0.5, 0.5, -0.5, s_rating_mva=0.5)]
    return Network("thesis", 1.0, tuple(buses), tuple(branches), tuple(generators), source="thesis tables 4.1-4.3")


def case33bw_network(v_min_pu: float = 0.95, v_max_pu: float = 1.05) -> Network:
    """Baran-Wu 33-bus feeder from pandapower's copy, buses numbered 1..33, substation limits +-100."""
    import pandapower.networks as pn

    net = pn.case33bw()
    s_base_mva = 1.0
    number = {int(b): k + 1 for k, b in enumerate(net.bus.index)}
    slack = number[int(net.ext_grid.bus.iloc[0])]
    load = {number[int(r.bus)]: (float(r.p_mw), float(r.q_mvar)) for r in net.load.itertuples()}
    buses = []
    for idx, row in net.bus.iterrows():
        n = number[int(idx)]
        p_mw, q_mvar = load.get(n, (0.0, 0.0))
        buses.append(Bus(n, f"Bus{n}", BusKind.SLACK if n == slack else BusKind.PQ, float(row.vn_kv),
                         p_load_mw=p_mw, q_load_mvar=q_mvar, v_min_pu=v_min_pu, v_max_pu=v_max_pu))
    branches = []
    for row in net.line[net.line.in_service].itertuples():
        z_base = float(net.bus.vn_kv.at[row.from_bus]) ** 2 / s_base_mva
        branches.append(Branch(number[int(row.from_bus)], number[int(row.to_bus)],
                               row.r_ohm_per_km * row.length_km / z_base, row.x_ohm_per_km * row.length_km / z_base))
    generators = [Generator(slack, 100.0, -100.0, 100.0, -100.0)]
    return Network("case33bw", s_base_mva, tuple(buses), tuple(branches), tuple(generators),
                   source="pandapower.networks.case33bw()")
