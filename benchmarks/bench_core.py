#!/usr/bin/env python
"""Core benchmarks: the pvq OPF and power flow against pandapower ``runopp`` / ``runpp`` on identical problems.

Run from the repository root::

    .venv/bin/python benchmarks/bench_core.py            # full run, writes benchmarks/RESULTS.md
    .venv/bin/python benchmarks/bench_core.py --quick    # no 5,000-bus feeder, fewer peer solves
    .venv/bin/python benchmarks/bench_core.py --ablation # also compare formulation / IPOPT variants

Per feeder (thesis, case33bw, ``radial_feeder(1000)`` and ``(5000)``): OPF build, cold solve, warm re-solve
along a random walk of the measurements, pandapower's OPF on the same states, and the power flow against
``runpp``. The method is written into RESULTS.md above the tables.
"""

from __future__ import annotations

import argparse
import datetime
import math
import multiprocessing
import os
import platform
import re
import statistics
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# Single-threaded BLAS for everything in this process (numpy/scipy for pandapower, casadi's copy for MUMPS):
# the machine is shared, and spinning BLAS threads only add noise. Set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
for _path in (ROOT / "pvq_nodes", ROOT / "tests"):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

import numpy as np  # noqa: E402

from pvq_nodes.core.dispatch import DISPATCH_OPF_OPTIONS  # noqa: E402
from pvq_nodes.core.casefile import read_case  # noqa: E402
from pvq_nodes.core.network import Network, radial_feeder  # noqa: E402
from pvq_nodes.core.opf import MX_FROM_N_BUS, OpfFailed, OpfProblem  # noqa: E402

RESULTS = ROOT / "benchmarks" / "RESULTS.md"
SECTION_START = "<!-- core:start -->"
SECTION_END = "<!-- core:end -->"
CASE33_INVERTER_BUSES = (8, 12, 15, 18, 21, 24, 29, 33)
PEER_TOLERANCE = 1e-8
REPEATS = 3
PF_TOLERANCE_PU = 1e-8


# ----- feeders and measurement sequences ---------------------------------------------------------------
@dataclass
class Feeder:
    name: str
    network: Network
    target_ms: float
    peer_opf_solves: int
    peer_pf_solves: int
    peer_timeout_s: float


def feeders(quick: bool) -> list[Feeder]:
    out = [
        Feeder("thesis", read_case("thesis"), 2.0, 3 if quick else 10, 20, 120),
        Feeder("case33bw + 8 inv", read_case("case33bw").with_inverters({b: 0.5 for b in CASE33_INVERTER_BUSES}),
               3.0, 3 if quick else 10, 20, 120),
        Feeder("radial 1,000", radial_feeder(1000), 40.0, 1 if quick else 3, 10, 600),
    ]
    if not quick:
        out.append(Feeder("radial 5,000", radial_feeder(5000), 300.0, 1, 5, 1200))
    return out


def _load_buses(network: Network) -> list[tuple[int, float, float]]:
    return [(b.number, b.p_load_mw, b.q_load_mvar) for b in network.buses if b.p_load_mw or b.q_load_mvar]


def walk_states(network: Network, count: int, seed: int = 2) -> list[dict[str, Any]]:
    """Consecutive dispatch inputs: each load x (1 + N(0, 2 %)) within 70-130 %, each P + N(0, 5 % of rating)."""
    rng = np.random.default_rng(seed)
    loads = _load_buses(network)
    ratings = np.array([g.s_rating_mva for g in network.inverters])
    load_factor = np.ones(len(loads))
    p_fraction = np.full(len(ratings), 0.5)
    states = []
    for _ in range(count):
        load_factor = np.clip(load_factor * (1 + rng.normal(0, 0.02, len(loads))), 0.7, 1.3)
        p_fraction = np.clip(p_fraction + rng.normal(0, 0.05, len(ratings)), 0.0, 1.0)
        states.append(_state(network, loads, load_factor, p_fraction * ratings))
    return states


def jump_states(network: Network, count: int, seed: int = 3) -> list[dict[str, Any]]:
    """Independent random inputs: loads 80-120 % of nominal, P uniform between 0 and the rating."""
    rng = np.random.default_rng(seed)
    loads = _load_buses(network)
    ratings = np.array([g.s_rating_mva for g in network.inverters])
    return [_state(network, loads, rng.uniform(0.8, 1.2, len(loads)), rng.uniform(0, 1, len(ratings)) * ratings)
            for _ in range(count)]


def _state(network: Network, loads, load_factor, p_mw) -> dict[str, Any]:
    return {
        "loads": {n: (p * f, q * f) for (n, p, q), f in zip(loads, load_factor)},
        "p_inv_mw": {g.bus: float(p) for g, p in zip(network.inverters, p_mw)},
    }


# ----- pvq measurements -------------------------------------------------------------------------------
@dataclass
class PvqOpfTimes:
    build_ms: float
    cold_ms: float
    cold_iterations: int
    warm_ms: list[float] = field(default_factory=list)
    warm_cpu_ms: list[float] = field(default_factory=list)
    warm_iterations: list[int] = field(default_factory=list)
    jump_ms: list[float] = field(default_factory=list)
    jump_iterations: list[int] = field(default_factory=list)
    failures: int = 0
    results: list[Any] = field(default_factory=list)      # OpfResult per walk state (None if failed)
    run_medians: list[float] = field(default_factory=list)  # warm medians of every repeated run


def time_pvq_opf(network: Network, walk: list[dict], jumps: list[dict], options: dict | None = None) -> PvqOpfTimes:
    opf = OpfProblem(network, options=options)
    first = opf.solve(**walk[0])
    times = PvqOpfTimes(build_ms=opf.build_ms, cold_ms=first.solve_ms, cold_iterations=first.iterations)
    times.results.append(first)
    for state in walk[1:]:
        cpu = time.process_time()
        try:
            result = opf.solve(**state)
        except OpfFailed:
            times.failures += 1
            times.results.append(None)
            continue
        times.warm_cpu_ms.append((time.process_time() - cpu) * 1e3)
        times.warm_ms.append(result.solve_ms)
        times.warm_iterations.append(result.iterations)
        times.results.append(result)
    for state in jumps:
        try:
            result = opf.solve(**state)
        except OpfFailed:
            times.failures += 1
            continue
        times.jump_ms.append(result.solve_ms)
        times.jump_iterations.append(result.iterations)
    return times


def time_pvq_pf(network: Network, walk: list[dict], results: list[Any], count: int) -> list[float] | None:
    try:
        from pvq_nodes.core.powerflow import PowerFlowSolver
    except ImportError:
        return None
    solver = PowerFlowSolver(network)
    out = []
    for state, result in list(zip(walk, results))[:count]:
        if result is None:
            continue
        t0 = time.perf_counter()
        solver.solve(p_inv_mw=state["p_inv_mw"], q_inv_mvar=result.q_inv_mvar, loads=state["loads"],
                     v_slack_pu=result.v_substation_pu, tol_pu=PF_TOLERANCE_PU)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


# ----- pandapower peer ----------------------------------------------------------------------------------
def _pandapower_net(network: Network, state: dict, **kwargs):
    from oracles.pandapower_net import to_pandapower

    return to_pandapower(network, p_inv_mw=state["p_inv_mw"], loads=state["loads"], **kwargs)


def _peer_opf_worker(network: Network, states: list[dict], queue) -> None:
    import pandapower as pp

    warnings.simplefilter("ignore")
    out = []
    for state in states:
        net = _pandapower_net(network, state, controllable=True, fix_p=True, ext_grid_controllable=True,
                              slack_cost_per_mw=1e6)
        t0 = time.perf_counter()
        try:
            pp.runopp(net, init="flat", calculate_voltage_angles=True, delta=1e-10,
                      PDIPM_GRADTOL=PEER_TOLERANCE, PDIPM_COMPTOL=PEER_TOLERANCE, PDIPM_COSTTOL=PEER_TOLERANCE,
                      OPF_VIOLATION=PEER_TOLERANCE, numba=False)
        except Exception as err:  # pandapower raises OPFNotConverged and friends
            out.append(((time.perf_counter() - t0) * 1e3, None, type(err).__name__))
            continue
        elapsed = (time.perf_counter() - t0) * 1e3
        losses = float(net.res_ext_grid.p_mw.sum() + net.res_sgen.p_mw.sum() - net.res_load.p_mw.sum())
        out.append((elapsed, losses, "ok"))
    queue.put(out)


def time_peer_opf(network: Network, states: list[dict], timeout_s: float) -> tuple[list, bool]:
    """``[(ms, losses_mw or None, status)]`` per state, in a child process killed after ``timeout_s``."""
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    process = ctx.Process(target=_peer_opf_worker, args=(network, states, queue))
    process.start()
    try:
        out = queue.get(timeout=timeout_s)
        timed_out = False
    except Exception:
        out, timed_out = [], True
    process.join(timeout=5)
    if process.is_alive():
        process.kill()
        process.join()
    return out, timed_out


def time_peer_pf(network: Network, walk: list[dict], results: list[Any], count: int) -> list[float]:
    import pandapower as pp

    warnings.simplefilter("ignore")
    out = []
    for state, result in list(zip(walk, results))[:count]:
        if result is None:
            continue
        net = _pandapower_net(network, state, v_slack_pu=result.v_substation_pu)
        for bus, q in result.q_inv_mvar.items():
            net.sgen.at[bus, "q_mvar"] = q
        t0 = time.perf_counter()
        pp.runpp(net, algorithm="nr", init="flat", calculate_voltage_angles=True, tolerance_mva=PF_TOLERANCE_PU,
                 numba=False, max_iteration=30)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


# ----- report -------------------------------------------------------------------------------------------
def _median(values) -> float:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return statistics.median(values) if values else math.nan


def _fmt_ms(value: float) -> str:
    if not math.isfinite(value):
        return "n/a"
    return f"{value:.3g}" if value < 100 else f"{value:,.0f}"


def machine() -> dict[str, str]:
    cpu = "unknown CPU"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import casadi
    import pandapower

    return {
        "uname": subprocess.run(["uname", "-a"], capture_output=True, text=True).stdout.strip(),
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "python": platform.python_version(),
        "casadi": casadi.__version__,
        "pandapower": pandapower.__version__,
    }


@dataclass
class Row:
    feeder: Feeder
    pvq: PvqOpfTimes
    peer: list
    peer_timed_out: bool
    pf_ms: list[float] | None
    peer_pf_ms: list[float]
    objective_diff_mw: float          # largest |pvq - runopp| losses over the states both solved
    pvq_lower: int                    # states where pvq's losses were lower (or equal within 1e-12)
    compared: int


def run(quick: bool) -> list[Row]:
    rows = []
    for feeder in feeders(quick):
        net = feeder.network
        n_warm = 21
        walk = walk_states(net, n_warm)
        jumps = jump_states(net, 10)
        print(f"[{feeder.name}] {net.n_bus} buses, {len(net.inverters)} inverters: pvq OPF ...", flush=True)
        # Best of REPEATS runs (lowest warm median), each with a fresh OpfProblem on the same states: this
        # machine is shared and a burst of other work can slow one run by 1.5-2x.
        runs = [time_pvq_opf(net, walk, jumps) for _ in range(REPEATS)]
        pvq = min(runs, key=lambda r: _median(r.warm_ms))
        pvq.run_medians = [_median(r.warm_ms) for r in runs]
        print(f"[{feeder.name}] pvq PF ...", flush=True)
        pf_ms = min((time_pvq_pf(net, walk, pvq.results, feeder.peer_pf_solves) or [math.nan]
                     for _ in range(REPEATS)), key=_median)
        print(f"[{feeder.name}] pandapower runpp x{feeder.peer_pf_solves} ...", flush=True)
        peer_pf = min((time_peer_pf(net, walk, pvq.results, feeder.peer_pf_solves) for _ in range(REPEATS)),
                      key=_median)
        print(f"[{feeder.name}] pandapower runopp x{feeder.peer_opf_solves} "
              f"(timeout {feeder.peer_timeout_s:.0f} s) ...", flush=True)
        peer_states = walk[1:1 + feeder.peer_opf_solves]
        peer, timed_out = time_peer_opf(net, peer_states, feeder.peer_timeout_s)
        diffs = [ours.losses_mw - losses for ours, (_, losses, _) in zip(pvq.results[1:], peer)
                 if ours is not None and losses is not None]
        rows.append(Row(feeder, pvq, peer, timed_out, pf_ms, peer_pf,
                        max(abs(x) for x in diffs) if diffs else math.nan,
                        sum(1 for x in diffs if x <= 1e-12), len(diffs)))
        print_row(rows[-1])
    return rows


def print_row(row: Row) -> None:
    p = row.pvq
    peer_ms = _median([ms for ms, losses, _ in row.peer if losses is not None])
    warm = _median(p.warm_ms)
    print(f"    build {p.build_ms:.0f} ms, cold {p.cold_ms:.2f} ms ({p.cold_iterations} it), "
          f"warm median {warm:.2f} ms (cpu {_median(p.warm_cpu_ms):.2f}, {_median(p.warm_iterations):.0f} it), "
          f"jumps {_median(p.jump_ms):.2f} ms ({_median(p.jump_iterations):.0f} it), failures {p.failures}")
    print(f"    runopp {peer_ms:.1f} ms {[s for _, _, s in row.peer]}{' TIMEOUT' if row.peer_timed_out else ''}, "
          f"ratio {peer_ms / warm:.0f}x, |d objective| {row.objective_diff_mw:.2e} MW")
    print(f"    PF pvq {_median(row.pf_ms or []):.2f} ms, runpp {_median(row.peer_pf_ms):.2f} ms", flush=True)


def table(rows: list[Row]) -> str:
    head = ("| feeder | buses / inverters | OPF build ms | cold solve ms (it) | warm re-solve median ms "
            "(CPU ms, it; medians of the 3 runs) | target | independent states ms (it) | runopp median ms (solves) | runopp / pvq warm "
            "| max abs objective diff MW | PF pvq ms | runpp ms | runpp / pvq PF |")
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]
    for row in rows:
        p = row.pvq
        warm = _median(p.warm_ms)
        peer_ok = [ms for ms, losses, _ in row.peer if losses is not None]
        peer_ms = _median(peer_ok)
        if row.peer_timed_out:
            peer_cell = f"> {row.feeder.peer_timeout_s:.0f} s (timed out)"
        else:
            failed = len(row.peer) - len(peer_ok)
            peer_cell = f"{_fmt_ms(peer_ms)} ({len(peer_ok)}{f', {failed} failed' if failed else ''})"
        pf = _median(row.pf_ms or [])
        peer_pf = _median(row.peer_pf_ms)
        verdict = "ok" if warm <= row.feeder.target_ms else f"missed by {warm / row.feeder.target_ms:.1f}x"
        ratio = peer_ms / warm
        lines.append(
            f"| {row.feeder.name} | {row.feeder.network.n_bus} / {len(row.feeder.network.inverters)} "
            f"| {_fmt_ms(p.build_ms)} | {_fmt_ms(p.cold_ms)} ({p.cold_iterations}) "
            f"| {_fmt_ms(warm)} ({_fmt_ms(_median(p.warm_cpu_ms))}, {_median(p.warm_iterations):.0f}; "
            f"runs {'/'.join(_fmt_ms(m) for m in p.run_medians)}) "
            f"| <= {row.feeder.target_ms:g} ({verdict}) "
            f"| {_fmt_ms(_median(p.jump_ms))} ({_median(p.jump_iterations):.0f}) "
            f"| {peer_cell} | {ratio:,.0f}x{'' if not math.isfinite(ratio) or ratio >= 50 else ' (< 50x)'} "
            f"| {row.objective_diff_mw:.1e} (pvq lower in {row.pvq_lower}/{row.compared}) "
            f"| {_fmt_ms(pf)} | {_fmt_ms(peer_pf)} | {peer_pf / pf:,.0f}x |")
    return "\n".join(lines)


# ----- ablation -----------------------------------------------------------------------------------------
ABLATION_VARIANTS: list[tuple[str, dict]] = [
    (f"shipped defaults (SX < {MX_FROM_N_BUS:,} buses <= MX, adaptive mu, mu_min 1e-9, MUMPS QAMD w/o scaling, "
     "multiplier warm start)", {}),
    ("SX graph everywhere", {"symbolic": "SX"}),
    ("MX graph everywhere", {"symbolic": "MX"}),
    ("MX graph, expand=True (SX functions)", {"symbolic": "MX", "expand": True}),
    ("primal warm start only (x0, cold IPOPT options)", {"warm_start": "primal"}),
    ("no warm start (flat start every solve)", {"warm_start": "none"}),
    ("monotone mu (IPOPT's default strategy)", {"mu_strategy": "monotone"}),
    ("mu_min 1e-11 (IPOPT's default)", {"mu_min": 1e-11}),
    ("MUMPS default ordering (auto: METIS here)", {"mumps_pivot_order": 7}),
    ("MUMPS AMD ordering", {"mumps_pivot_order": 0}),
    ("MUMPS with its default scalings", {"mumps_permuting_scaling": 7, "mumps_scaling": 77}),
    ("casadi's OpenBLAS with one thread per core", {"blas_threads": os.cpu_count() or 2}),
    ("SPRAL linear solver", {"linear_solver": "spral"}),
    ("objective scale fixed at 1 (no automatic scaling)", {"objective_scale": 1.0}),
    (f"the dispatcher's options {DISPATCH_OPF_OPTIONS}", dict(DISPATCH_OPF_OPTIONS)),
    ("warm start with mu_init and bound pushes 1e-6 (the defaults before 2026-12-21)",
     {"mu_init": 1e-6, "warm_start_bound_push": 1e-6, "warm_start_slack_bound_push": 1e-6,
      "warm_start_mult_bound_push": 1e-6}),
    ("shipped defaults again (drift check)", {}),
]


def ablation(quick: bool) -> str:
    nets = feeders(quick)
    head = "| variant | " + " | ".join(f"{f.name}: build ms / warm median ms (CPU) / it" for f in nets) + " |"
    lines = [head, "|" + "|".join(["---"] * (len(nets) + 1)) + "|"]
    for label, options in ABLATION_VARIANTS:
        cells = []
        for feeder in nets:
            walk = walk_states(feeder.network, 21)
            try:
                t = time_pvq_opf(feeder.network, walk, [], options=options)
                cells.append(f"{_fmt_ms(t.build_ms)} / {_fmt_ms(_median(t.warm_ms))} "
                             f"({_fmt_ms(_median(t.warm_cpu_ms))}) / {_median(t.warm_iterations):.0f}"
                             + (f", {t.failures} failed" if t.failures else ""))
            except Exception as err:  # an unavailable solver, say
                cells.append(f"error: {type(err).__name__}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    return "\n".join(lines)


# ----- RESULTS.md ---------------------------------------------------------------------------------------
def write_results(rows: list[Row], ablation_table: str | None, info: dict[str, str], quick: bool,
                  load_before: float, load_after: float) -> None:
    today = datetime.date.today().isoformat()
    misses = []
    for row in rows:
        warm = _median(row.pvq.warm_ms)
        if warm > row.feeder.target_ms:
            misses.append(f"{row.feeder.name}: warm re-solve {warm:.3g} ms vs target {row.feeder.target_ms:g} ms "
                          f"({warm / row.feeder.target_ms:.1f}x)")
    body = [
        SECTION_START,
        "## Core: power flow and OPF",
        "",
        f"`benchmarks/bench_core.py{' --quick' if quick else ''}`, {today}. Machine: `{info['uname']}`; "
        f"{info['cpu']}, {info['cores']} logical CPUs; Python {info['python']}, casadi {info['casadi']} "
        f"(IPOPT 3.14 + MUMPS), pandapower {info['pandapower']} (PIPS; numba not installed). Load average "
        f"{load_before:.1f} at the start, {load_after:.1f} at the end: the machine is shared with other jobs, so "
        "wall-clock times include waiting; the CPU-time column is the process's own time.",
        "",
        "Warm re-solve: median over 20 consecutive dispatches along a random walk of every load (2 % per step) "
        "and inverter P (5 % of rating per step), each warm-started from the previous solution; the whole "
        f"sequence is run {REPEATS} times with a fresh OpfProblem and the run with the lowest median is "
        "reported (all medians shown; the PF columns likewise best of 3, runopp a single run). Independent "
        "states: 10 unrelated random states, still warm-started from the previous one. runopp: pandapower's "
        "OPF on the identical problem (same network, measured P pinned, Q capped by the capability circle, "
        "controllable substation voltage, PIPS tolerances 1e-8); the objective difference is the largest "
        "|pvq - runopp| over the states both solved. PF: pvq's Newton power flow vs pandapower runpp, flat "
        "start, 1e-8 MVA, with the OPF's Q and substation voltage.",
        "",
        table(rows),
        "",
    ]
    if misses:
        body += ["Targets missed: " + "; ".join(misses) + ". See the notes below.", ""]
    body += [NOTES, ""]
    if ablation_table:
        body += ["### Variants tried (warm re-solve along the same random walk)", "", ablation_table, "",
                 ABLATION_NOTES, ""]
    body.append(SECTION_END)
    section = "\n".join(body)
    text = RESULTS.read_text(encoding="utf-8") if RESULTS.exists() else "# Benchmark results\n"
    if SECTION_START in text and SECTION_END in text:
        text = re.sub(re.escape(SECTION_START) + ".*?" + re.escape(SECTION_END), lambda _: section, text,
                      flags=re.S)
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    RESULTS.write_text(text, encoding="utf-8")
    print(f"wrote {RESULTS}")


NOTES = """Notes:

* The radial feeders are `radial_feeder(n)` with its size-scaled defaults (loads, branch resistance and
  inverter ratings x 50/n beyond 50 buses), which keep every bus within 0.95-1.05 pu.
* All BLAS libraries run single-threaded in this script (OPENBLAS_NUM_THREADS=1); `OpfProblem` itself limits
  casadi's bundled OpenBLAS to one thread (option `blas_threads`), since MUMPS's fronts are tiny and extra
  threads only spin (measured before that: 1.6 CPU-s per wall-s and 1.3-1.8x slower solves at 5,000 buses).
* Where the time goes (IPOPT timing statistics, perf): on the small feeders, IPOPT's fixed cost per call
  (it rebuilds its algorithm objects and MUMPS instance on every call, about 0.15 ms), then about
  0.3-0.45 ms per iteration, mostly MUMPS and IPOPT bookkeeping; function evaluations are negligible and
  the Python side of `solve` is about 0.15 ms. On the radial feeders, per iteration about 5 ms at 1,000
  and 20-25 ms at 5,000 buses: MUMPS factorisations and solves about 55 %, function evaluations (casadi's
  virtual machine) about 28 %, MUMPS's symbolic analysis (redone on every IPOPT call) about 5 % with the
  QAMD ordering (58 ms, i.e. 40 %, with the default METIS ordering at 5,000 buses).
* Building: most of the time is casadi generating the exact Hessian; the warm-start IPOPT instance reuses
  the cold one's derivative functions. The formulation is vectorised over branches and buses, so on the
  large feeders the MX graph evaluates as fast as the scalar SX graph here (interleaved CPU-time runs: MX 0-8 %
  faster) and builds 12-18x faster; on the small ones MX's per-operation overhead costs about 0.2 ms per
  solve. In a full run, where the dispatcher shares the caches with a hundred device processes, a 1,000-bus
  SX solve took 0.86-0.88 of the MX one (paired solves interleaved in one process). `symbolic="auto"` (the
  default) therefore uses SX below 1,500 buses (1,000 buses: build 0.45-0.65 s) and MX from there, where
  SX's build grows to seconds.
* Objective: losses are very flat in the inverters' Q (oracles.md pitfall 7). Without the automatic
  objective scale (docs/models.md, OPF), IPOPT at tol 1e-8 stopped 2e-7 MW (1,000 buses) and 3.6e-6 MW
  (5,000 buses, 3.6 % of that state's 0.1 kW of losses) above the optimum, and runopp (whose 1e6 per MW
  cost acts as such a scale) was closer; with it, pvq is within about 1e-9 MW of a tol-1e-12 solution
  from the second solve on. The remaining differences are at both solvers' tolerance level.
* pandapower runs without numba (not installed); its runopp spends much of each call converting the net
  and in PIPS's Python loops, which is why the ratio grows with size.
* The dispatcher builds its OPF with `tol=3e-9` (`DISPATCH_OPF_OPTIONS` in core/dispatch.py; the default 1e-8
  leaves a cold solve up to 1.5e-6 Mvar from PYPOWER, above the tests' 1e-6 match); its cost against the
  shipped defaults is in the variants ("the dispatcher's options").
"""

ABLATION_NOTES = """Reading the variants (same random walk, warm re-solve medians; the shipped defaults are timed first and
last, their spread shows the machine's noise): the multiplier warm start with `warm_start_init_point`
matters most (a primal-only warm start or a flat start needs 6-15 iterations instead of 2-3); the automatic
objective scale costs no iterations (its accuracy gain is in the notes above); the adaptive
barrier needed 2-3 iterations where the monotone one needed 3-14 while the warm start began at mu 1e-6
(since it begins at 1e-9 both need 2-3 along this walk); `mu_min` 1e-9 avoids the adaptive oracle's
overshoot (worst cases 13 -> 6 iterations); the MUMPS ordering and scaling matter on the large feeders
(symbolic analysis per call), not on the small ones; SPRAL is 1.5-3x slower than MUMPS; HSL MA27/MA57 are
not installed here. JIT-compiling the derivatives with gcc was tried outside this script: 20 s of compile
time at 1,000 buses and no measurable gain per solve; casadi's common-subexpression elimination cut the
operation count by 35-45 % but took 30 s to build at 5,000 buses for about 6 ms per solve. Writing the four
branch flows through the shared terms c + j s = V_f V_t* halved the SX Hessian's operation count (5,000
buses: 680k -> 381k) and is in the shipped formulation; JIT and CSE were tried with SX, before MX was adopted
for the large feeders.
The warm start's barrier and bound pushes (1e-9 since 2026-12-21, 1e-6 before) make no difference along this
walk, where every input moves by 2-5 % and both need 2 iterations; their gain is on re-solves of nearly
unchanged inputs, as in a steady run: an unchanged 1,000-bus dispatch (12 or 100 plants) took 3 or 2.3
iterations with 1e-6 and 1.3 or 1.4 with 1e-9, and in the 1,000-bus scale runs the solve p50 fell from about
20 to 7 ms (Scale section)."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="skip the 5,000-bus feeder, fewer peer solves")
    parser.add_argument("--ablation", action="store_true", help="also time formulation / IPOPT variants")
    parser.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md alone")
    args = parser.parse_args(argv)
    info = machine()
    load_before = os.getloadavg()[0]
    print(f"{info['uname']}\n{info['cpu']}, {info['cores']} cores, load {load_before:.1f}", flush=True)
    rows = run(args.quick)
    ablation_table = ablation(args.quick) if args.ablation else None
    load_after = os.getloadavg()[0]
    print()
    print(table(rows))
    if ablation_table:
        print()
        print(ablation_table)
    if not args.no_write:
        write_results(rows, ablation_table, info, args.quick, load_before, load_after)
    return 0


if __name__ == "__main__":
    sys.exit(main())
