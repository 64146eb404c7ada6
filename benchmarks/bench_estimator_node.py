#!/usr/bin/env python
"""The state estimator node at 1,000 buses over DDS (issue 20): an estimate per dispatch, within its period?

Run from the repository root::

    .venv/bin/python benchmarks/bench_estimator_node.py              # writes the "estimator-node" section
    .venv/bin/python benchmarks/bench_estimator_node.py --no-write   # prints only

A generated 1,000-bus feeder (100 plants, 40 meters, every other load a pseudo-measurement) runs for
``--duration`` s of sim time with ``estimation.mode: wls`` and a dispatch every 0.25 s (:data:`RUNS`): in real
time with the state only (``uncertainty: false``), the same with the estimate made 0.2 s ahead of each tick, with
the voltage sigmas and normalised residuals, and lock-step (the estimate phase between the devices and the
dispatcher). From each run's bag: the estimates made, the estimator's solve time per estimate, and how many
dispatches took the estimate made for their own tick (``estimation.lead_s``, at least a clock step, before it)
rather than an older one; from the clock's log, lock-step, the estimate phase's wall time. The peer, in the same
run of the script: pandapower's WLS estimator (``pandapower.estimation.estimate``) on the measurement set the
node builds from one of the run's grid states, against pvq's estimator on the same set. Results between
``<!-- estimator-node:start -->`` and ``<!-- estimator-node:end -->`` of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import warnings
from datetime import datetime, timezone
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
for _path in (ROOT / "pvq_nodes", ROOT / "tests"):
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

from benchlib import load_average, machine_brief, per_call_us, publish  # noqa: E402

SECTION_START = "<!-- estimator-node:start -->"
SECTION_END = "<!-- estimator-node:end -->"
PVQ = Path(sys.executable).parent / "pvq"
DOMAIN_ID = 171
PERIOD_S = 0.25               # the dispatch (and estimate) period
CLOCK_STEP_S = 0.05           # the generated scenario's clock step: the least lead


def scenario(folder: Path, duration_s: float) -> Path:
    path = folder / "estimator1000.yaml"
    done = subprocess.run([str(PVQ), "scenario", "generate", "synthetic:1000", "--plants", "count:100", "--meters",
                           "count:40", "--s-inverter-mva", "0.05", "--duration", f"{duration_s:g}", "--pace",
                           "realtime", "--telemetry-period", "0.1", "--solver-period", "0.1", "--dispatch-period",
                           "0.25", "--devices-per-process", "70", "--out", str(path)],
                          capture_output=True, text=True, timeout=300)
    if done.returncode:
        raise SystemExit(f"pvq scenario generate failed: {done.stderr[-2000:]}")
    return path


#: the runs: (label, pace, estimation.uncertainty, estimation.lead_s)
RUNS = (("real time, state only", "realtime", False, 0.02),
        ("real time, state only, lead 0.2 s", "realtime", False, 0.2),
        ("real time, with sigmas, residuals", "realtime", True, 0.02),
        ("lock-step, state only", "lockstep", False, 0.02))
PHASES = re.compile(r"phase wall time: devices mean ([\d.]+) ms max ([\d.]+) ms, estimate mean ([\d.]+) ms max "
                    r"([\d.]+) ms")


def one_run(path: Path, out: Path, label: str, pace: str, uncertainty: bool, lead_s: float) -> dict:
    from pvq_nodes.ros.bag import read_messages

    done = subprocess.run([str(PVQ), "run", str(path), "--out", str(out), "--no-plots", "--domain-id",
                           str(DOMAIN_ID), "--pace", pace, "--set", "estimation.mode=wls", "--set",
                           f"estimation.uncertainty={'true' if uncertainty else 'false'}", "--set",
                           f"estimation.lead_s={lead_s:g}"],
                          capture_output=True, text=True, timeout=1800)
    if done.returncode:
        raise SystemExit(f"pvq run failed ({done.returncode}): {done.stdout[-1500:]}\n{done.stderr[-2000:]}")
    clock_log = out / "logs" / "scenario_clock.log"
    phases = PHASES.search(clock_log.read_text()) if clock_log.exists() else None

    def decoded(topic: str) -> list:
        return [reader.deserialize(meta.rawdata, meta.msgtype) for meta, reader in read_messages(out / "bag", [topic])]

    def t_s(stamp) -> float:
        return stamp.sec + stamp.nanosec * 1e-9

    estimates = decoded("/estimator/state")
    statuses = decoded("/dispatcher/status")
    made_s = {int(e.estimate_id): t_s(e.header.stamp) for e in estimates}
    own = older = none = 0
    ages = []
    for status in statuses:
        tick_s = t_s(status.header.stamp)
        if int(status.estimate_id) == 0 or int(status.estimate_id) not in made_s:
            none += 1
            continue
        age_s = tick_s - made_s[int(status.estimate_id)]
        ages.append(age_s)
        if age_s < max(lead_s, CLOCK_STEP_S) + 0.5 * PERIOD_S:    # made for this tick (its lead before it)
            own += 1
        else:
            older += 1
    solve = [float(e.solve_ms) for e in estimates if e.success]
    result = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else "?"
    return {"label": label, "phase_mean_ms": float(phases.group(3)) if phases else float("nan"),
            "phase_max_ms": float(phases.group(4)) if phases else float("nan"), "estimates": len(estimates),
            "failed": sum(not e.success for e in estimates),
            "measurements": int(estimates[-1].measurements) if estimates else 0, "dispatches": len(statuses),
            "own": own, "older": older, "none": none, "age_max_s": max(ages) if ages else float("nan"),
            "solve_median_ms": statistics.median(solve) if solve else float("nan"),
            "solve_p95_ms": sorted(solve)[int(0.95 * (len(solve) - 1))] if solve else float("nan"),
            "solve_max_ms": max(solve) if solve else float("nan"), "result": result, "out": out}


def peer(path: Path, out: Path, rounds: int) -> dict:
    """pvq's estimator and pandapower's on the set the node builds from the run's middle grid state."""
    import pandapower as pp
    from pandapower.estimation import estimate as pp_estimate

    from oracles.pandapower_net import run_pandapower_pf, to_pandapower
    from pvq_nodes.core.estimation import EstimationSpec, SubstationSample, measurement_set
    from pvq_nodes.core.scenario import load_scenario
    from pvq_nodes.core.state_estimation import StateEstimator
    from pvq_nodes.ros.bag import read_messages

    warnings.simplefilter("ignore")
    s = load_scenario(path)
    network = s.case.with_inverters([(p.bus, p.s_rating_mva) for p in s.plants])
    states = [reader.deserialize(meta.rawdata, meta.msgtype)
              for meta, reader in read_messages(out / "bag", ["/grid/state"])]
    state = states[len(states) // 2]
    index = {int(b): k for k, b in enumerate(state.bus)}
    v = {b: float(state.v_pu[k]) for b, k in index.items()}
    p_inj = {b: float(state.p_injection_mw[k]) for b, k in index.items()}
    q_inj = {b: float(state.q_injection_mvar[k]) for b, k in index.items()}
    loads = {b.number: (b.p_load_mw, b.q_load_mvar) for b in network.buses}
    meters = {b: (loads[b][0], loads[b][1]) for b in s.dispatch.monitored_loads}      # constant loads: exact
    plants = {b: (p_inj[b] + loads[b][0], q_inj[b] + loads[b][1], v[b]) for b in s.plant_buses}
    spec = EstimationSpec(mode="wls", seed=1)
    meas, _pseudo = measurement_set(network, spec, estimate_id=1,
                                    substation=SubstationSample(float(state.p_substation_mw),
                                                                float(state.q_substation_mvar),
                                                                float(state.v_substation_pu)),
                                    plants=plants, meters=meters, expected_loads={})
    estimator = StateEstimator(network)
    ours = estimator.estimate(meas, drop_bad=False, uncertainty=False)
    ours_ms = per_call_us(lambda: estimator.estimate(meas, drop_bad=False, uncertainty=False), 4, rounds) / 1e3
    net = to_pandapower(network)
    run_pandapower_pf(net)
    for m in meas:                          # pandapower's bus injections are in load convention
        pp.create_measurement(net, m.kind, "bus", m.value if m.kind == "v" else -m.value, m.sigma, element=m.where)
    peer_ms = per_call_us(lambda: pp_estimate(net, algorithm="wls", init="flat", tolerance=1e-10,
                                              maximum_iterations=50), 1, rounds) / 1e3
    ok = bool(pp_estimate(net, algorithm="wls", init="flat", tolerance=1e-10, maximum_iterations=50))
    diff = max(abs(ours.v_pu[b] - float(net.res_bus_est.vm_pu[b])) for b in index) if ok else float("nan")
    truth = max(abs(ours.v_pu[b] - v[b]) for b in index)
    return {"measurements": len(meas), "ours_ms": ours_ms, "peer_ms": peer_ms, "diff_pu": diff, "peer_ok": ok,
            "truth_pu": truth, "iterations": ours.iterations}


def report(runs: list[dict], oracle: dict, duration_s: float, rounds: int) -> str:
    machine = machine_brief()
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [SECTION_START, "## The state estimator node at 1,000 buses over DDS (issue 20)", "",
             f"`benchmarks/bench_estimator_node.py`, {when}, {machine.get('cpu', '?')}, {machine.get('cores', '?')} "
             f"cores, load average after {load_average()}; real time at 1x. A generated 1,000-bus feeder, 100 "
             f"plants and 40 meters "
             f"(960 loads pseudo-measurements), {duration_s:g} s of sim time, dispatch every 0.25 s, "
             f"`estimation.mode: wls`; every device, the estimator and the dispatcher are DDS nodes. own tick: the "
             f"dispatch took the estimate made for it (`estimation.lead_s`, at least the clock step of 0.05 s, "
             f"before it); older: it took an earlier one (the one for its tick came late); none: no estimate yet. "
             f"Lock-step: the estimate phase's wall time per step with an estimate (the clock's log).", "",
             "| run | estimates | failed | measurements | solve ms median | p95 | max | estimate phase ms mean / max "
             "| dispatches | own tick | older | none | oldest estimate used s | result |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        phase = (f"{r['phase_mean_ms']:.1f} / {r['phase_max_ms']:.1f}" if r["phase_mean_ms"] == r["phase_mean_ms"]
                 else "-")
        result = r["result"].strip().replace("|", "/")
        lines.append(f"| {r['label']} | {r['estimates']} | {r['failed']} | {r['measurements']} | "
                     f"{r['solve_median_ms']:.1f} | {r['solve_p95_ms']:.1f} | {r['solve_max_ms']:.1f} | {phase} | "
                     f"{r['dispatches']} | {r['own']} | {r['older']} | {r['none']} | {r['age_max_s']:.3f} | "
                     f"{result} |")
    ratio = oracle["peer_ms"] / oracle["ours_ms"]
    lines += ["", f"Peer, same run of the script, on the set the node builds from the run's middle grid state "
                  f"({oracle['measurements']} measurements, median of {rounds} rounds, flat start): pvq "
                  f"{oracle['ours_ms']:.1f} ms, pandapower {oracle['peer_ms']:.1f} ms ({ratio:.1f}x pvq's time); "
                  f"largest voltage difference between the two estimates "
                  + (f"{oracle['diff_pu']:.1e} pu" if oracle["peer_ok"] else "n/a (pandapower did not converge)")
                  + f"; pvq's estimate against that grid state: {oracle['truth_pu']:.4f} pu at most.",
              SECTION_END, ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="sim seconds per run (default 20)")
    parser.add_argument("--rounds", type=int, default=5, help="rounds of the peer timing (default 5)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave RESULTS.md alone")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="pvq_bench_se_") as tmp:
        folder = Path(tmp)
        path = scenario(folder, args.duration)
        runs = []
        for k, (label, pace, uncertainty, lead_s) in enumerate(RUNS):
            runs.append(one_run(path, folder / f"run_{k}", label, pace, uncertainty, lead_s))
            r = runs[-1]
            print(f"{label}: {r['estimates']} estimates, solve median {r['solve_median_ms']:.1f} ms; {r['own']} of "
                  f"{r['dispatches']} dispatches on their own tick's; {r['result'].strip()}", flush=True)
        oracle = peer(path, runs[0]["out"], args.rounds)
    publish(report(runs, oracle, args.duration, args.rounds), SECTION_START, SECTION_END, write=not args.no_write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
