"""The markdown tables of scale rows (:func:`scale.analysis.summarise`): deadlines, resources, processes."""

from __future__ import annotations

import math
from typing import Any, Sequence

from .points import GENERATED_CLOCK_STEP_S


def fmt(value: Any, digits: int = 1) -> str:
    if isinstance(value, float):
        return "n/a" if not math.isfinite(value) else f"{value:.{digits}f}"
    return str(value)


def layout_cell(r: dict[str, Any]) -> str:
    patches = "".join(f" +{p}" for p in r.get("patches", []))
    if r.get("clock_step_s") and abs(r["clock_step_s"] - GENERATED_CLOCK_STEP_S) > 1e-12:
        patches = f", clock step {r['clock_step_s']:g} s" + patches
    if r["layout"] == "grouped":
        return f"{r['device_processes']} x <= {r['devices_per_process']}{patches}"
    return f"per node ({r['device_processes']}){patches}"


def point_cell(r: dict[str, Any]) -> str:
    return f"{r['case']} ({r['buses']}), {r['plants']} + {r['meters']}"


def deadline_table(rows: Sequence[dict[str, Any]]) -> str:
    lines = ["| feeder (buses), plants + meters | device processes | result | ticks superseded / late / missing | "
             "status LINK_LOST / unavailable | inverter command link lost | telemetry gaps (largest, ms) | "
             "clock rtf | telemetry lag p50 / p99 ms | cycle p50 / p99 / max ms | solve p50 / p99 ms | holds |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        result = "ok" if r["exit_code"] == 0 else f"exit {r['exit_code']}"
        if r.get("earlier_attempts"):
            result += f" (run {len(r['earlier_attempts']) + 1} times: other load)"
        if "bag_error" in r:
            lines.append(f"| {point_cell(r)} | {layout_cell(r)} | {result} | bag unreadable | | | | | | | | no |")
            continue
        lines.append(
            f"| {point_cell(r)} | {layout_cell(r)} | {result} | {r['superseded_ticks']} / {r['late_ticks']} / "
            f"{r['missing_ticks']} | {r['status_link_lost']} / {r['unavailable_inputs']} | "
            f"{r['inverter_link_lost']} | {r['telemetry_gaps']} ({fmt(r['telemetry_max_gap_ms'], 0)}) | "
            f"{fmt(r['measured_rtf'], 3)} | {fmt(r['telemetry_lag_p50_ms'])} / {fmt(r['telemetry_lag_p99_ms'])} | "
            f"{fmt(r['cycle_p50_ms'])} / {fmt(r['cycle_p99_ms'])} / "
            f"{fmt(r['cycle_max_ms'])} | {fmt(r['solve_p50_ms'])} / {fmt(r['solve_p99_ms'])} | "
            f"{'**yes**' if r['holds'] else 'no'} |")
    return "\n".join(lines)


def resource_table(rows: Sequence[dict[str, Any]]) -> str:
    lines = ["| feeder (buses), plants + meters | device processes | run's CPU, cores | other load, cores | "
             "device CPU per device, ms/s | device PSS per device, MB | device RSS per device, MB | "
             "clock / solver / dispatcher / recorder, cores | all processes PSS, MB | bag MB | wall s | "
             "host: reference solve ms, before / after |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        central = " / ".join(fmt(r["by_process"].get(n, {}).get("cores", math.nan), 2)
                             for n in ("scenario_clock", "feeder_solver", "opf_dispatcher", "recorder"))
        lines.append(
            f"| {point_cell(r)} | {layout_cell(r)} | {fmt(r['cpu_cores_run'], 2)} | {fmt(r['other_cores'], 2)} | "
            f"{fmt(r['device_cpu_ms_per_s'], 2)} | {fmt(r['device_pss_mb'], 2)} | {fmt(r['device_rss_mb'], 1)} | "
            f"{central} | {fmt(r['total_pss_mb'], 0)} | {fmt(r.get('bag_mb', math.nan))} | {fmt(r['wall_s'], 0)} | "
            f"{' / '.join(fmt(v, 1) for v in r.get('reference_solve_ms', [math.nan, math.nan]))} |")
    return "\n".join(lines)


def process_table(row: dict[str, Any]) -> str:
    lines = ["| process | devices | CPU cores over the run | CPU s in all | peak PSS MB | peak RSS MB |",
             "|---|---|---|---|---|---|"]
    groups = [(n, p) for n, p in row["by_process"].items() if p["devices"] > 0]
    others = [(n, p) for n, p in row["by_process"].items() if p["devices"] == 0]
    for name, p in others:
        lines.append(f"| {name} | 0 | {fmt(p['cores'], 3)} | {fmt(p['cpu_s'])} | {fmt(p['peak_pss_mb'])} | "
                     f"{fmt(p['peak_rss_mb'])} |")
    if groups:
        cores = [p["cores"] for _, p in groups]
        pss = [p["peak_pss_mb"] for _, p in groups]
        rss = [p["peak_rss_mb"] for _, p in groups]
        devices = [p["devices"] for _, p in groups]
        lines.append(f"| {len(groups)} device processes | {min(devices)}-{max(devices)} each | "
                     f"{fmt(min(cores), 3)}-{fmt(max(cores), 3)} each ({fmt(sum(cores), 2)} in all) | "
                     f"{fmt(sum(p['cpu_s'] for _, p in groups))} in all | {fmt(min(pss))}-{fmt(max(pss))} each | "
                     f"{fmt(min(rss))}-{fmt(max(rss))} each |")
    return "\n".join(lines)

