#!/usr/bin/env python
"""Time per WLS state estimate (issue 20) at 6, 33 and 1,000 buses, against pandapower's estimator.

Run from the repository root::

    .venv/bin/python benchmarks/bench_estimation.py             # writes the "estimation" section
    .venv/bin/python benchmarks/bench_estimation.py --no-write  # prints only

For each feeder: V, P and Q at every bus from a power flow with seeded noise (sigma 0.004 pu / 0.005 MW), the
median over ``--rounds`` rounds of ``--n`` estimates of pvq's :class:`StateEstimator` (without and with the
normalised residuals and voltage sigmas) and of ``pandapower.estimation.estimate(algorithm="wls")`` on the same
set (the peer, in the same run), and the largest voltage difference between the two estimates. Results between
``<!-- estimation:start -->`` and ``<!-- estimation:end -->`` of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import os
import sys
import warnings
from datetime import datetime, timezone
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
for _path in (ROOT / "pvq_nodes", ROOT / "tests"):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

from benchlib import load_average, machine_brief, micro_benchmark_main, per_call_us  # noqa: E402

SECTION_START = "<!-- estimation:start -->"
SECTION_END = "<!-- estimation:end -->"


def feeders():
    from pvq_nodes.core.casefile import read_case
    from pvq_nodes.core.network import radial_feeder

    return [("thesis (6 buses)", read_case("thesis")), ("case33bw (33 buses)", read_case("case33bw")),
            ("synthetic:1000 (1,000 buses)", radial_feeder(1000, inverter_share=0.1, s_inverter_mva=0.05))]


def measure(n: int, rounds: int) -> list[dict]:
    import numpy as np
    import pandapower as pp
    from pandapower.estimation import estimate as pp_estimate

    from oracles.pandapower_net import run_pandapower_pf, to_pandapower
    from pvq_nodes.core.powerflow import solve_power_flow
    from pvq_nodes.core.state_estimation import Measurement, StateEstimator

    warnings.simplefilter("ignore")
    rows = []
    for name, net in feeders():
        result = solve_power_flow(net)
        s = result.v * np.conj(net.ybus() @ result.v) * net.s_base_mva
        rng = np.random.default_rng(11)
        meas = []
        for k, bus in enumerate(net.bus_numbers):
            meas.append(Measurement("v", bus, float(abs(result.v[k])) + rng.normal(0, 0.004), 0.004))
            meas.append(Measurement("p", bus, float(s[k].real) + rng.normal(0, 0.005), 0.005))
            meas.append(Measurement("q", bus, float(s[k].imag) + rng.normal(0, 0.005), 0.005))
        estimator = StateEstimator(net)
        lean_ms = per_call_us(lambda: estimator.estimate(meas, drop_bad=False, uncertainty=False), n, rounds) / 1e3
        full_ms = per_call_us(lambda: estimator.estimate(meas, drop_bad=False), max(1, n // 4), rounds) / 1e3
        ours = estimator.estimate(meas, drop_bad=False, uncertainty=False)
        peer = to_pandapower(net)
        run_pandapower_pf(peer)
        for m in meas:
            pp.create_measurement(peer, m.kind, "bus", m.value if m.kind == "v" else -m.value, m.sigma,
                                  element=m.where)
        peer_ms = per_call_us(lambda: pp_estimate(peer, algorithm="wls", init="flat", tolerance=1e-10,
                                                  maximum_iterations=50), max(1, n // 4), rounds) / 1e3
        diff = max(abs(ours.v_pu[b] - float(peer.res_bus_est.vm_pu[b])) for b in net.bus_numbers)
        rows.append({"feeder": name, "measurements": len(meas), "lean_ms": lean_ms, "full_ms": full_ms,
                     "peer_ms": peer_ms, "diff_pu": diff, "iterations": ours.iterations})
    return rows


def report(rows: list[dict], n: int, rounds: int) -> str:
    machine = machine_brief()
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [SECTION_START, "## State estimation: time per estimate (issue 20)", "",
             f"{when}, {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, load average {load_average()}; "
             f"`benchmarks/bench_estimation.py`, median of {rounds} rounds of {n} estimates (a quarter of that "
             f"for the full estimate and for pandapower); V, P, Q at every bus with noise, flat start.", "",
             "| feeder | measurements | pvq ms (state only) | pvq ms (with residuals, sigmas) | pandapower ms | "
             "x pandapower's speed (state only) | max V difference pu | iterations |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['feeder']} | {r['measurements']} | {r['lean_ms']:.2f} | {r['full_ms']:.2f} | "
                     f"{r['peer_ms']:.2f} | {r['peer_ms'] / r['lean_ms']:.1f} | {r['diff_pu']:.1e} | "
                     f"{r['iterations']} |")
    lines += ["", "The dispatch period is 250 ms: the state-only estimate is what a dispatch would wait for; the "
                  "residuals and sigmas cost a gain solve per measurement.", SECTION_END, ""]
    return "\n".join(lines)


def main() -> int:
    return micro_benchmark_main(__doc__, measure, report, SECTION_START, SECTION_END, default_n=8)


if __name__ == "__main__":
    sys.exit(main())
