"""Running one scale point through the real launcher while :class:`ProcSampler` watches it.

:func:`run_point` writes ``<folder>/measure.json`` (what :func:`scale.analysis.analyse_point` reads);
:func:`reference_solve_ms` measures the shared host's speed before and after; :func:`clock_window_wall_s`
finds the scenario clock's t = 0 .. duration window in its log.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from .points import Point, write_point_scenario
from .proc_sampler import ProcSampler

#: The script the node processes of a patched point run through (``--as-node``).
BENCH_SCALE = Path(__file__).resolve().parents[1] / "bench_scale.py"


_LOG_STAMP = re.compile(r"^\[\w+\] \[(\d+\.\d+)\] \[scenario_clock\]: (.*)$", re.MULTILINE)


def clock_window_wall_s(clock_log: Path) -> tuple[float, float] | None:
    """Wall time (``time.time()``) at which the scenario clock started t = 0 and reached ``duration_s``."""
    if not clock_log.exists():
        return None
    start = end = None
    for match in _LOG_STAMP.finditer(clock_log.read_text(encoding="utf-8", errors="replace")):
        if "starting at t = 0" in match.group(2):
            start = float(match.group(1))
        elif "reached duration" in match.group(2):
            end = float(match.group(1))
    return (start, end) if start is not None and end is not None and end > start else None


# ----- the host's speed -------------------------------------------------------------------------------------
_REFERENCE: dict[str, Any] = {}
REFERENCE_SOLVES = 15


def reference_solve_ms() -> float:
    """The host's speed at this moment: the median of :data:`REFERENCE_SOLVES` warm OPF solves of the 1,000-bus
    synthetic feeder with the dispatcher's options and 100 inverters, every input moved by 0.1 % between solves
    (one IPOPT iteration each, as in a steady dispatch), in this process. The same work every time: on these
    shared VMs the same solves took 2-3.5 times longer at some hours of a day than at others, and a run's
    cycle times move with it."""
    import numpy as np

    from pvq_nodes.core.dispatch import DISPATCH_OPF_OPTIONS
    from pvq_nodes.core.network import radial_feeder
    from pvq_nodes.core.opf import OpfProblem

    if not _REFERENCE:
        network = radial_feeder(1000)
        rng = np.random.default_rng(7)
        loads = {b.number: (b.p_load_mw, b.q_load_mvar) for b in network.buses if b.p_load_mw}
        p_inv = {g.bus: 0.8 * g.s_rating_mva for g in network.inverters}
        states = [({b: (p * (1 + 1e-3 * rng.normal()), q) for b, (p, q) in loads.items()},
                   {b: p * (1 + 1e-3 * rng.normal()) for b, p in p_inv.items()}) for _ in range(REFERENCE_SOLVES)]
        problem = OpfProblem(network, options=DISPATCH_OPF_OPTIONS)
        for _ in range(3):
            problem.solve(loads=states[0][0], p_inv_mw=states[0][1])
        _REFERENCE.update(problem=problem, states=states)
    problem = _REFERENCE["problem"]
    times = [problem.solve(loads=loads, p_inv_mw=p_inv).solve_ms for loads, p_inv in _REFERENCE["states"]]
    return float(sorted(times)[len(times) // 2])


# ----- one point: run ---------------------------------------------------------------------------------------
def node_python_wrapper(folder: Path, python: str) -> str:
    """An executable that runs ``python ARGS`` (for ``--python``: e.g. an interpreter with a shim)."""
    path = folder / "node_python"
    path.write_text(f"#!/bin/sh\nexec {python} \"$@\"\n", encoding="utf-8")
    path.chmod(0o755)
    return str(path)


def run_point(point: Point, folder: Path, *, duration_s: float, devices_per_process: int, domain_id: int | None,
              clock_step_s: float | None = None, python: str | None = None, busy_before: float = math.nan
              ) -> dict[str, Any]:
    """Generate, run and sample one point; write ``<folder>/measure.json``; return it."""
    from pvq_nodes.core.names import NODE_SCENARIO_CLOCK
    from pvq_nodes.core.scenario import load_scenario
    from pvq_nodes.launch.execution import execute
    from pvq_nodes.launch.plan import plan_run

    folder.mkdir(parents=True, exist_ok=True)
    per_process = point.devices_per_process or devices_per_process
    scenario_path = write_point_scenario(point, folder, duration_s=duration_s, devices_per_process=per_process,
                                         clock_step_s=point.clock_step_s or clock_step_s)
    scenario = load_scenario(scenario_path)
    if point.patches:
        python = f"{python or sys.executable} {BENCH_SCALE} --as-node {','.join(point.patches)}"
    plan = plan_run(scenario, folder / "run", domain_id=domain_id,
                    python=node_python_wrapper(folder, python) if python else None)
    names: dict[tuple[str, ...], tuple[str, int, int]] = {}
    for spec in plan.specs:
        hosted = spec.ros_nodes
        devices = sum(1 for n in hosted if n.startswith(("inverter_bus", "meter_bus")))
        names[tuple(spec.command[1:])] = (spec.name, len(hosted), devices)
    sampler = ProcSampler(str(plan.params_path), names)
    reference_before_ms = reference_solve_ms()
    load_start = os.getloadavg()[0]
    print(f"bench_scale: {point.label}: {len(plan.specs)} processes, {point.devices} devices -> {folder}",
          flush=True)
    t0 = time.monotonic()
    sampler.start()
    try:
        result = execute(plan, plots=False, stream=sys.stderr)
    finally:
        sampler.stop()
    wall_s = time.monotonic() - t0
    reference_after_ms = reference_solve_ms()
    clock_wall = clock_window_wall_s(plan.logs_dir / f"{NODE_SCENARIO_CLOCK}.log")
    clock = [t for t in sampler.tracks.values() if t.name == NODE_SCENARIO_CLOCK]
    if clock_wall is not None:
        window = (clock_wall[0] - sampler.wall_minus_monotonic_s, clock_wall[1] - sampler.wall_minus_monotonic_s)
    elif clock and clock[0].samples:
        window = (clock[0].samples[0][0], clock[0].samples[-1][0])
    else:
        window = (t0, t0 + wall_s)
    processes = []
    for track in sorted(sampler.tracks.values(), key=lambda t: (t.name, t.pid)):
        c0, c1 = track.cpu_at(window[0]), track.cpu_at(window[1])
        processes.append({
            "name": track.name, "pid": track.pid, "nodes": track.nodes, "devices": track.devices,
            "cpu_s": track.samples[-1][1] if track.samples else math.nan,
            "cpu_run_s": (c1 - c0) if c0 is not None and c1 is not None else math.nan,
            "peak_rss_mb": track.peak_rss_kb / 1024, "peak_pss_mb": track.peak_pss_kb / 1024,
            "samples": len(track.samples),
        })
    busy = sampler.machine_busy_share(*window)
    measure = {
        "point": asdict(point), "label": point.label, "duration_s": duration_s, "clock_step_s":
        scenario.clock_step_s, "devices_per_process": per_process if point.layout == "grouped" else 1,
        "scenario": str(scenario_path), "out_dir": str(plan.out_dir), "exit_code": result.exit_code,
        "message": result.message, "wall_s": wall_s, "run_window_s": window[1] - window[0],
        "window_from": "clock log" if clock_wall is not None else "clock process", "machine_busy_share": busy,
        "machine_busy_before": busy_before, "cores": os.cpu_count(), "load_start": load_start,
        "load_end": os.getloadavg()[0], "processes": processes, "n_processes": len(plan.specs),
        "plant_buses": [p.bus for p in scenario.plants], "meter_buses": [m.bus for m in scenario.loads],
        "n_buses": len(scenario.case.buses), "python": python or "", "patches": list(point.patches),
        "reference_solve_ms": [reference_before_ms, reference_after_ms],
    }
    (folder / "measure.json").write_text(json.dumps(measure, indent=2), encoding="utf-8")
    return measure

