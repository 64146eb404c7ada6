#!/usr/bin/env python
"""Compute time per dispatch of the shipped plug-in controllers (issue 18) at 6, 33 and 1,000 buses.

Run from the repository root::

    .venv/bin/python benchmarks/bench_controllers.py             # writes the "controllers" section
    .venv/bin/python benchmarks/bench_controllers.py --no-write  # prints only

For each feeder (the thesis' 6 buses with its 2 plants, the 33-bus case with 5, a 1,000-bus synthetic radial
feeder with 100) and controller (``ExactOpf``, ``LinDistFlow``, ``OptimisedVoltVar``, ``UnityPowerFactor``):
the median over ``--rounds`` rounds of ``--n`` ``dispatch`` calls on the same inputs (after one warm-up call),
and the excess of the controller's true losses (its commands put through the exact power flow) over the exact OPF's. The
distributed controller's agents (30 rounds, every message delivered, all agents in this process): the slowest
agent's compute per dispatch (they run side by side, each in its own process) and the messages one dispatch
sends; its DDS round trips are not in the figure (docs/controllers.md gives a run's wall time). The peer in
the same run is the exact OPF: the ratio says how much faster the approximation is on this machine now.
Results between ``<!-- controllers:start -->`` and ``<!-- controllers:end -->`` of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import sys
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "pvq_nodes") not in sys.path:
    sys.path.insert(0, str(ROOT / "pvq_nodes"))

from benchlib import load_average, machine_brief, micro_benchmark_main, per_call_us  # noqa: E402

SECTION_START = "<!-- controllers:start -->"
SECTION_END = "<!-- controllers:end -->"
CONTROLLERS = ("ExactOpf", "LinDistFlow", "OptimisedVoltVar", "UnityPowerFactor", "Distributed")
AGENT_ROUNDS = 30


def feeders():
    from pvq_nodes.core.casefile import read_case
    from pvq_nodes.core.network import radial_feeder

    thesis = read_case("thesis").with_inverters({3: 0.5, 5: 0.5})
    case33 = read_case("case33bw").with_inverters({b: 0.5 for b in (7, 13, 19, 25, 31)})
    synthetic = radial_feeder(1000, inverter_share=0.1, s_inverter_mva=0.05)
    return [("thesis (6 buses)", thesis, 0.3, {4: (3.0, 1.7), 6: (3.0, 1.7)}),
            ("case33bw (33 buses)", case33, 0.3, {}),
            ("synthetic:1000 (1,000 buses)", synthetic, 0.03, {})]


def measure(n: int, rounds: int) -> list[dict]:
    from pvq_nodes.core.controller import ControllerInputs, q_capability_mvar
    from pvq_nodes.core.controllers.lindistflow import LinDistFlow
    from pvq_nodes.core.controllers.distributed import (DistributedAgent, DistributedModel, SubstationAgent,
                                                        run_rounds)
    from pvq_nodes.core.controllers.opf import ExactOpf
    from pvq_nodes.core.controllers.unity import UnityPowerFactor
    from pvq_nodes.core.controllers.volt_var_opt import OptimisedVoltVar
    from pvq_nodes.core.powerflow import PowerFlowSolver

    rows = []
    for name, net, p_mw, loads in feeders():
        plants = [g.bus for g in net.inverters]
        ratings = {g.bus: g.s_rating_mva for g in net.inverters}
        inputs = ControllerInputs(
            t_s=0.0, plant_buses=tuple(plants), p_inv_mw={b: p_mw for b in plants}, s_rating_mva=ratings,
            q_max_mvar={b: q_capability_mvar(p_mw, ratings[b]) for b in plants},
            available={b: True for b in plants}, q_fixed_mvar={}, plant_v_pu={b: 1.0 for b in plants},
            load_buses=tuple(loads), loads=loads, last_q_mvar={b: 0.0 for b in plants}, last_v_substation_pu=1.0)
        flow = PowerFlowSolver(net)
        losses = {}
        for cls in (ExactOpf, LinDistFlow, OptimisedVoltVar, UnityPowerFactor):
            controller = cls(net, {})
            ms = per_call_us(lambda: controller.dispatch(inputs, 0.0), n, rounds) / 1e3
            commands = controller.dispatch(inputs, 0.0)
            v_sub = commands.v_substation_pu if commands.v_substation_pu is not None else net.slack_bus.v_pu
            result = flow.solve(p_inv_mw=inputs.p_inv_mw, q_inv_mvar=dict(commands.q_mvar), loads=loads or None,
                                v_slack_pu=v_sub)
            losses[cls.__name__] = result.losses_mw * 1e3
            curves = len(commands.volt_var or {}) if hasattr(commands, "volt_var") else 0
            rows.append({"feeder": name, "plants": len(plants), "controller": cls.__name__, "ms": ms,
                         "losses_kw": losses[cls.__name__], "messages": len(plants) + 1 + curves})
        model = DistributedModel.of(net)
        agent_ms = []
        for _ in range(rounds):
            agents = [DistributedAgent(model, b) for b in plants]
            result = run_rounds(agents, inputs.q_max_mvar, loads, AGENT_ROUNDS, p_mw=inputs.p_inv_mw,
                                substation=SubstationAgent(model))
            agent_ms.append(max(result.compute_s.values()) * 1e3)
        result = flow.solve(p_inv_mw=inputs.p_inv_mw, q_inv_mvar=result.q_mvar, loads=loads or None,
                            v_slack_pu=result.v_substation_pu)
        rows.append({"feeder": name, "plants": len(plants), "controller": "Distributed",
                     "ms": sorted(agent_ms)[len(agent_ms) // 2], "losses_kw": result.losses_mw * 1e3,
                     "messages": len(plants) * (AGENT_ROUNDS + 1) + len(plants) + 1})
        group = rows[-len(CONTROLLERS):]
        for row in group:
            row["excess_pct"] = (row["losses_kw"] / group[0]["losses_kw"] - 1.0) * 100
            row["speedup"] = group[0]["ms"] / row["ms"]
    return rows


def report(rows: list[dict], n: int, rounds: int) -> str:
    machine = machine_brief()
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [SECTION_START, "## Plug-in controllers: compute time per dispatch (issue 18)", "",
             f"{when}, {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, load average {load_average()}; "
             f"`benchmarks/bench_controllers.py`, median of {rounds} rounds of {n} `dispatch` calls on one set of "
             f"inputs (warm); losses: the controller's commands through the exact power flow.", "",
             "| feeder | plants | controller | ms per dispatch | x the exact OPF's speed | true losses kW | "
             "vs the OPF's optimum % | messages |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['feeder']} | {r['plants']} | {r['controller']} | {r['ms']:.3f} | {r['speedup']:.1f} | "
                     f"{r['losses_kw']:.2f} | {r['excess_pct']:+.4f} | {r['messages']:,} |")
    lines += ["", "OptimisedVoltVar: the exact OPF and each plant's Volt-VAR curve through its optimum (one more "
                  "message a plant). UnityPowerFactor does no optimisation (every Q 0): its row is the cost of the "
                  "plug-in call itself and the losses without reactive support. Distributed: the slowest agent's "
                  f"compute in {AGENT_ROUNDS} rounds (the agents compute side by side), the substation agent's "
                  "setpoint, and the messages one dispatch publishes (each plant agent one a round and its last, each heard by "
                  "every other agent, then its Qcmd; the setpoint; as `pvq experiment controllers` counts them); "
                  "the central controllers send one Qcmd per plant and a setpoint.", SECTION_END, ""]
    return "\n".join(lines)


def main() -> int:
    return micro_benchmark_main(__doc__, measure, report, SECTION_START, SECTION_END, default_n=20)


if __name__ == "__main__":
    sys.exit(main())
