"""The RESULTS.md section of a scale run (between ``<!-- scale:start -->`` and ``<!-- scale:end -->``).

:func:`section` assembles the tables (:mod:`scale.tables`), the targets of issue 7, the peers (per node vs
grouped, pvq's executor vs rclpy's) and the variants, from the rows of one run.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from .analysis import CYCLE_TARGET_MS, GAP_PERIODS, RTF_TOLERANCE
from .patches import PATCHES, PHASE_NAMES
from .points import CASE_FILE_S_INVERTER_MVA, DISPATCH_PERIOD_S, GENERATED_CLOCK_STEP_S, RTF, SOLVER_PERIOD_S, \
    TELEMETRY_PERIOD_S
from .proc_sampler import SAMPLE_PERIOD_S
from .run import REFERENCE_SOLVES
from .tables import deadline_table, fmt, layout_cell, point_cell, resource_table

SECTION_START = "<!-- scale:start -->"
SECTION_END = "<!-- scale:end -->"


def _same_devices(a: dict[str, Any], b: dict[str, Any]) -> bool:
    return (a["case"], a["plants"], a["meters"]) == (b["case"], b["plants"], b["meters"])


def peer_ratios(rows: Sequence[dict[str, Any]]) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """(per-node row, grouped row) pairs of the same devices."""
    pairs = []
    for per_node in (r for r in rows if r["layout"] == "per_node"):
        grouped = [r for r in rows if r["layout"] == "grouped" and _same_devices(r, per_node)]
        if grouped:
            pairs.append((per_node, grouped[0]))
    return pairs


def diagnosis(row: dict[str, Any], cores: int) -> str:
    """Why a point does not hold, from its figures: saturation, who is busy, which deadlines went."""
    used = row["cpu_cores_run"] + max(0.0, row["other_cores"])
    parts = []
    if math.isfinite(used) and used >= 0.9 * cores:
        parts.append(f"the CPUs are saturated ({fmt(row['cpu_cores_run'], 2)} cores for the run's processes + "
                     f"{fmt(max(0.0, row['other_cores']), 2)} for other jobs, of {cores})")
    elif math.isfinite(used):
        parts.append(f"{fmt(used, 2)} of {cores} cores busy on average ({fmt(row['cpu_cores_run'], 2)} the run's)")
    busiest = sorted(row["by_process"].items(), key=lambda kv: -kv[1]["cores"])[:3]
    parts.append("busiest processes " + ", ".join(f"{name} {fmt(p['cores'], 2)}" for name, p in busiest))
    if row.get("telemetry_gaps"):
        parts.append(f"device processes fell behind their 0.1 s telemetry ({row['telemetry_gaps']} gaps, the largest "
                     f"{fmt(row['telemetry_max_gap_ms'], 0)} ms)")
    if row.get("late_ticks") or row.get("superseded_ticks"):
        parts.append(f"the dispatcher ran {row['late_ticks']} ticks late and superseded {row['superseded_ticks']} "
                     f"(cycle p99 {fmt(row['cycle_p99_ms'])} ms, solve p99 {fmt(row['solve_p99_ms'])} ms)")
    if math.isfinite(row.get("measured_rtf", math.nan)) and row["measured_rtf"] < RTF_TOLERANCE * RTF:
        parts.append(f"sim time fell behind (rtf {fmt(row['measured_rtf'], 3)})")
    return "; ".join(parts)


def targets(rows: Sequence[dict[str, Any]], ladder_rows: Sequence[dict[str, Any]],
            everything: Sequence[dict[str, Any]], cores: int) -> list[str]:
    """The "Targets" part: 100 devices at 1,000 buses without misses, cycle p99, the largest count that holds."""
    lines = ["### Targets", ""]
    at_1000 = [r for r in everything if r["buses"] >= 1000 and not r.get("patches")]
    first = [r for r in at_1000 if r["layout"] == "grouped" and r["plants"] >= 100 and r["devices"] <= 150]
    if first:
        t = first[0]
        verdict = "holds" if t["holds"] else "does not hold"
        why = "." if t["holds"] else f" ({'; '.join(t['reasons'])}). Why: {diagnosis(t, cores)}."
        lines.append(f"* No deadline misses with 100 inverters + meters at 1,000 buses ({t['plants']} + {t['meters']}, "
                     f"{layout_cell(t)}): **{verdict}**{why}")
    if at_1000:
        ok = [r for r in at_1000 if r["cycle_target_ok"]]
        each = "; ".join(f"{r['plants']} + {r['meters']} ({layout_cell(r)}): {fmt(r['cycle_p99_ms'])} ms"
                         f"{'' if r['cycle_target_ok'] else ' (missed)'}, "
                         f"{fmt(r.get('cycle_p99_warm_ms', math.nan))} ms without the first dispatch"
                         for r in at_1000)
        if len(ok) == len(at_1000):
            verdict = "holds at every point"
        elif ok:
            verdict = "holds at " + ", ".join(f"{r['devices']} devices ({layout_cell(r)})" for r in ok) + " only"
        else:
            verdict = "does not hold"
        lines.append(f"* Dispatch cycle p99 < {CYCLE_TARGET_MS:g} ms at 1,000 buses: **{verdict}** ({each}).")
    candidates = [r for r in list(ladder_rows) + [r for r in rows if r["buses"] >= 1000] if r["layout"] == "grouped"]
    if candidates:
        holding = [r for r in candidates if r["holds"]]
        largest = max(holding, key=lambda r: r["devices"]) if holding else None
        failing = [r for r in candidates if not r["holds"] and (largest is None or r["devices"] > largest["devices"])]
        if largest:
            text = (f"* Largest device count that holds at 1,000 buses: **{largest['devices']}** ({largest['plants']} "
                    f"plants + {largest['meters']} meters, {layout_cell(largest)})")
        else:
            text = "* Largest device count that holds at 1,000 buses: **none of the points run**"
        if failing:
            f = min(failing, key=lambda r: r["devices"])
            text += (f"; {'the next point, ' if largest else ''}{f['devices']} ({f['plants']} + {f['meters']}), does "
                     f"not: {'; '.join(f['reasons'])}. Why: {diagnosis(f, cores)}.")
        else:
            smaller = [r for r in candidates if not r["holds"] and largest is not None
                       and r["devices"] <= largest["devices"]]
            if smaller:   # the ladder stops at its first miss: a smaller point missed, no larger one was run
                f = min(smaller, key=lambda r: r["devices"])
                text += (f"; no larger point was run: the ladder stopped at {f['devices']} ({f['plants']} + "
                         f"{f['meters']}), which did not hold ({'; '.join(f['reasons'])}; why: "
                         f"{diagnosis(f, cores)}), so the count is not monotone in this run.")
            else:
                text += "; every ladder point held (the ladder ended there)."
        lines.append(text)
    lines.append("")
    return lines


def _variant_key(r: dict[str, Any]) -> tuple[Any, ...]:
    return r["case"], r["plants"], r["meters"], tuple(r.get("patches", [])), r.get("clock_step_s")


def fixes_part(sweep_rows: Sequence[dict[str, Any]], variant_rows: Sequence[dict[str, Any]], cores: int) -> list[str]:
    """The points run with the proposed fixes: their tables, the largest count that holds, the
    devices-per-process sweep."""
    fixed = list(sweep_rows) + list(variant_rows)
    if not fixed:
        return []
    lines = ["### Variants: experimental patches, rclpy's executor, devices per process", "",
             "Each `+name` patches the node processes at start-up (`bench_scale.py --as-node`, the `PATCHES` of the "
             "script): " + "; ".join(f"`{name}`: {' '.join((func.__doc__ or '').split()).rstrip('.')}"
                                     for name, func in PATCHES.items()) + ".", "",
             deadline_table(fixed), "", resource_table(fixed), ""]
    holding = [r for r in fixed if r["buses"] >= 1000 and r["holds"]]
    if holding:
        best = max(holding, key=lambda r: r["devices"])
        lines += [f"Of these points the largest device count that holds at 1,000 buses is **{best['devices']}** "
                  f"({best['plants']} + {best['meters']}, {layout_cell(best)}).", ""]
    else:
        lines += ["None of these points at 1,000 buses held in this run.", ""]
    for r in variant_rows:
        if not r["holds"]:
            lines += [f"{point_cell(r)} ({layout_cell(r)}) does not hold: {'; '.join(r['reasons'])}. Why: "
                      f"{diagnosis(r, cores)}.", ""]
    if sweep_rows:
        sweep = sorted((r for r in fixed if r["layout"] == "grouped"
                        and any(_variant_key(r) == _variant_key(s) for s in sweep_rows)),
                       key=lambda r: -r["devices_per_process"])
        lines += ["#### Devices per process", "",
                  f"{point_cell(sweep_rows[0])}, {layout_cell(sweep_rows[0]).split(', ', 1)[-1]}, grouped by different "
                  "`devices_per_process`:", "",
                  "| devices per process | processes | device CPU per device, ms/s | device PSS per device, MB | "
                  "telemetry gaps | ticks late | other load, cores | holds |",
                  "|---|---|---|---|---|---|---|---|"]
        seen = set()
        for r in sweep:
            if r["devices_per_process"] in seen:
                continue
            seen.add(r["devices_per_process"])
            lines.append(f"| {r['devices_per_process']} | {r['device_processes']} | "
                         f"{fmt(r['device_cpu_ms_per_s'], 2)} | {fmt(r['device_pss_mb'], 2)} | "
                         f"{r.get('telemetry_gaps', 'n/a')} | {r.get('late_ticks', 'n/a')} | "
                         f"{fmt(r['other_cores'], 2)} | {'yes' if r['holds'] else 'no'} |")
        lines.append("")
    return lines


def phases_part(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Where the dispatch cycle goes, for the points run with ``+phases``."""
    timed = [r for r in rows if r.get("phases")]
    if not timed:
        return []
    lines = ["### Where the dispatch cycle goes (`+phases`)", "",
             "Wall ms inside the dispatcher, p50 / p99 over the dispatches but the first: the telemetry read at the "
             "tick, building the OPF inputs, the OPF solve (`OpfProblem.solve`), the commands and setpoint (built, "
             "signed and published; of that, in `Publisher.publish`), and the cycle (`DispatcherStatus.cycle_ms`).",
             "", "| feeder (buses), plants + meters | device processes | "
             + " | ".join(("read", "inputs", "solve", "commands", "of which publish", "cycle")) + " |",
             "|---|---|" + "---|" * len(PHASE_NAMES)]
    for r in timed:
        lines.append(f"| {point_cell(r)} | {layout_cell(r)} | "
                     + " | ".join(f"{fmt(r['phases'][n][0], 2)} / {fmt(r['phases'][n][1], 2)}" for n in PHASE_NAMES)
                     + " |")
    return lines + [""]


#: The executor peers (a variant with only this patch): the heading's name and the text's.
EXECUTOR_PEERS = {"rclpyexec": ("rclpy's executor", "rclpy's own SingleThreadedExecutor (`PVQ_EXECUTOR=rclpy`)"),
                  "eventsexec": ("rclpy's EventsExecutor",
                                 "rclpy's experimental EventsExecutor (`PVQ_EXECUTOR=events`)")}


def executor_part(rows: Sequence[dict[str, Any]], variant_rows: Sequence[dict[str, Any]]) -> list[str]:
    """pvq's LeanExecutor against each of rclpy's executors (:data:`EXECUTOR_PEERS`) at the same point, measured
    in this run."""
    lines: list[str] = []
    for peer in variant_rows:
        patches = list(peer.get("patches", []))
        if len(patches) != 1 or patches[0] not in EXECUTOR_PEERS:
            continue
        heading, what = EXECUTOR_PEERS[patches[0]]
        ours = [r for r in rows if not r.get("patches") and (r["case"], r["plants"], r["meters"], r["layout"],
                r["devices_per_process"]) == (peer["case"], peer["plants"], peer["meters"], peer["layout"],
                                              peer["devices_per_process"])]
        if not ours:
            continue
        lean = ours[-1]
        if peer["exit_code"] != 0:
            lines += [f"### pvq's LeanExecutor vs {heading} (the peer)", "",
                      f"{point_cell(lean)} ({layout_cell(lean)}), every node process on {what}: **did not run** "
                      f"({'; '.join(peer['reasons'])}).", ""]
            continue
        by = {name: (lean["by_process"].get(name, {}).get("cores"), peer["by_process"].get(name, {}).get("cores"))
              for name in ("opf_dispatcher", "feeder_solver", "recorder")}
        lines += [f"### pvq's LeanExecutor vs {heading} (the peer)", "",
                  f"{point_cell(lean)} ({layout_cell(lean)}), every node process on {what} against pvq's "
                  f"LeanExecutor: device CPU per device "
                  f"{fmt(peer['device_cpu_ms_per_s'], 2)} vs {fmt(lean['device_cpu_ms_per_s'], 2)} ms/s "
                  f"(**{fmt(peer['device_cpu_ms_per_s'] / lean['device_cpu_ms_per_s'], 2)}x**), the run's CPU "
                  f"{fmt(peer['cpu_cores_run'], 2)} vs {fmt(lean['cpu_cores_run'], 2)} cores; "
                  + ", ".join(f"{name} {fmt(b, 2)} vs {fmt(a, 2)}" for name, (a, b) in by.items()
                              if a is not None and b is not None)
                  + f" cores; holds: {'yes' if peer['holds'] else 'no'} vs {'yes' if lean['holds'] else 'no'}"
                  + (f" ({'; '.join(peer['reasons'])})" if not peer["holds"] else "") + ".", ""]
    return lines


def section(rows: Sequence[dict[str, Any]], ladder_rows: Sequence[dict[str, Any]], sweep_rows: Sequence[dict[str, Any]],
            variant_rows: Sequence[dict[str, Any]], settings: dict[str, Any]) -> str:
    machine = settings["machine"]
    cores = int(machine["cores"])
    everything = list(rows) + list(ladder_rows)           # pvq as it is; the fixes' rows have a part of their own
    command = ("`benchmarks/bench_scale.py`, default settings" if settings["argv"] == "(defaults)"
               else f"`benchmarks/bench_scale.py {settings['argv']}`")
    lines = [
        SECTION_START,
        "## Scale: hundreds of inverters and meters, large feeders (issue 7)",
        "",
        f"{command}, {settings['date']}, {fmt(settings.get('bench_wall_s', math.nan) / 60, 1)} min in all. Machine: "
        f"`{machine['uname']}`; {machine['cpu']}, {cores} logical CPUs; Python {machine['python']}, rclpy "
        f"{machine['rclpy']}, {machine['rmw']}, casadi {machine['casadi']}, rosbags {machine['rosbags']}.",
        "",
        f"Every point is a scenario generated by `pvq_nodes.core.scenario.generate` (plants and meters evenly spread; "
        f"on the synthetic feeders the feeder's own inverter capacity shared out among the plants, on case files "
        f"{CASE_FILE_S_INVERTER_MVA:g} MVA each), run by the real launcher for {settings['duration_s']:g} s of "
        f"sim time at RTF {RTF:g}: telemetry every {TELEMETRY_PERIOD_S:g} s (10 Hz), power flow every "
        f"{SOLVER_PERIOD_S:g} s, OPF dispatch every {DISPATCH_PERIOD_S:g} s (4 Hz), /clock every "
        f"{fmt(everything[0].get('clock_step_s') or GENERATED_CLOCK_STEP_S, 3)} s (the generated scenarios' step), "
        f"the dispatcher reading its telemetry at the ticks (`dispatch.read_telemetry: at_tick`), the recorder "
        f"writing every topic. "
        f"Field devices in `processes: {{mode: grouped, devices_per_process: "
        f"{settings['devices_per_process']}}}` unless the row says otherwise. CPU and memory come from "
        f"`/proc/<pid>/stat` and `status`/`smaps_rollup` of the run's processes (found by the run's params path "
        f"in their command line), sampled every {SAMPLE_PERIOD_S:g} s; CPU over the clock's t = 0 .. duration "
        f"window. PSS splits shared pages (libraries) between the processes that map them, so it adds up; RSS "
        f"counts them in every process. 'Other load' = the machine's busy CPU (`/proc/stat`) minus the run's: "
        f"other jobs on this shared machine. 'Host: reference solve' = the median of {REFERENCE_SOLVES} warm OPF "
        f"solves of the 1,000-bus feeder (one IPOPT iteration each) in the benchmark's own process just before "
        f"and after the point: the same work each time, so it shows how fast the shared host was then (the "
        f"VM's CPUs report almost no steal time, yet the same solves took 2-3.5 times longer at some hours of a "
        f"day than at others).",
        "",
        "### Deadlines",
        "",
        deadline_table(everything),
        "",
        "### CPU and memory",
        "",
        resource_table(everything),
        "",
    ]
    lines += targets(rows, ladder_rows, everything, cores)
    pairs = peer_ratios(everything)
    if pairs:
        lines.append("### One process per device vs grouped (the peer)")
        lines.append("")
        for per_node, grouped in pairs:
            lines.append(
                f"{per_node['case']}, {per_node['plants']} + {per_node['meters']} devices: per device "
                f"{fmt(per_node['device_cpu_ms_per_s'], 1)} vs {fmt(grouped['device_cpu_ms_per_s'], 1)} ms of CPU per "
                f"second (**{fmt(per_node['device_cpu_ms_per_s'] / grouped['device_cpu_ms_per_s'], 1)}x** less "
                f"grouped), PSS {fmt(per_node['device_pss_mb'], 1)} vs {fmt(grouped['device_pss_mb'], 1)} MB "
                f"(**{fmt(per_node['device_pss_mb'] / grouped['device_pss_mb'], 1)}x**), RSS "
                f"{fmt(per_node['device_rss_mb'], 0)} vs {fmt(grouped['device_rss_mb'], 1)} MB "
                f"({fmt(per_node['device_rss_mb'] / grouped['device_rss_mb'], 1)}x); {per_node['device_processes']} "
                f"processes vs {grouped['device_processes']}.")
        lines.append("")
    lines += executor_part(everything, variant_rows)
    lines += fixes_part(sweep_rows, variant_rows, cores)
    lines += phases_part(list(everything) + list(variant_rows))
    notes = settings.get("notes_md", "")
    if notes:
        lines += [notes, ""]
    lines.append(
        "A point holds when the run exits 0 and there is none of: a tick the dispatcher logged superseded or more "
        f"than {DISPATCH_PERIOD_S * 100:g} ms late, a tick missing from the recorded status sequence, a dispatch "
        "with fewer Qcmd than plants, LINK_LOST (telemetry deadline) or an unavailable input in a status, a "
        f"telemetry gap over {GAP_PERIODS:g} periods, an inverter reporting its command link lost, a clock RTF "
        f"under {RTF_TOLERANCE:g}. Clock RTF: `duration_s` over the wall time between the clock's 'starting at "
        "t = 0' and 'reached duration' log lines. Telemetry lag: the recorder's receive time of each telemetry "
        "sample minus the wall time its stamp stands for (clock start + stamp / RTF): how far behind real time "
        "the devices' view of sim time plus the transport are.")
    lines.append(SECTION_END)
    return "\n".join(lines) + "\n"

