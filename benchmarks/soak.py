#!/usr/bin/env python
"""Soak benchmark (issue 6): a long run of the thesis feeder, watched for growth of memory and latency.

Run from the repository root::

    .venv/bin/python benchmarks/soak.py --find-rtf 1,2,4 --probe-duration-s 60   # which RTF holds, then 1800 s
    .venv/bin/python benchmarks/soak.py --rtf 2                                   # 1800 s of sim time at RTF 2
    .venv/bin/python benchmarks/soak.py --rtf 2 --duration-s 120                  # a quick check
    .venv/bin/python benchmarks/soak.py --analyse OUT_DIR                          # the figures again

It finds the highest real-time factor that holds (``--find-rtf``), runs ``variable_load`` for ``--duration-s``
through the real launcher while sampling every node process from /proc, and reports the growth of memory, CPU
and latency per process to ``<out>/soak.json`` (read by ``benchmarks/bench_reliability.py``) and stdout. The
method: docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence
from benchlib import load_average, machine_brief  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "pvq_nodes") not in sys.path:
    sys.path.insert(0, str(ROOT / "pvq_nodes"))

SCENARIO = "variable_load"
SAMPLES_FILE = "samples.jsonl"
RESULT_FILE = "soak.json"
RTF_TOLERANCE = 0.03
LAUNCHER = "launcher"
#: Exit codes of a run stopped by SIGINT / SIGTERM (the soak stops then too).
INTERRUPTED = (130, 143)
MACHINE = "_machine"
SUPERSEDED_LOG = re.compile(r"(\d+) dispatch tick\(s\) before .* superseded")
LATE_LOG = re.compile(r"dispatch due at .* runs (\d+) ms of sim time late")
#: Outside the launcher's and the tests' ROS_DOMAIN_IDs (100..232): a soak runs long beside other runs.
DEFAULT_DOMAIN_ID = 77
#: A process "grows" when its RSS slope after the warm-up exceeds this (MB per hour).
RSS_GROWTH_LIMIT_MB_H = 5.0
#: Latency "grows" when the median of the last tenth exceeds the first tenth's by this factor plus 1 ms.
LATENCY_GROWTH_FACTOR = 1.25


# ----- /proc ------------------------------------------------------------------------------------------------
_CLK_TCK = os.sysconf("SC_CLK_TCK")


def proc_usage(pid: int) -> tuple[float, float] | None:
    """``(RSS MB, CPU s)`` of process ``pid`` from /proc (``None``: it has ended)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rss_kb = next((int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:")), None)
    if rss_kb is None:  # a zombie
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "; field 14 utime is index 11 here
    cpu_s = (int(fields[11]) + int(fields[12])) / _CLK_TCK
    return rss_kb / 1024.0, cpu_s


def machine_busy() -> tuple[float, float]:
    """``(busy, total)`` jiffies of all CPUs since boot (/proc/stat; idle and iowait count as not busy)."""
    values = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    total = sum(values[:8])  # user nice system idle iowait irq softirq steal (guest is inside user)
    return total - values[3] - values[4], total


class Sampler:
    """Called by the launcher about every 50 ms (``on_tick``); writes one row per process every ``period_s``,
    and a row ``_machine`` with the load average and the share of all CPUs busy since the last sample."""

    def __init__(self, path: Path, period_s: float) -> None:
        self._sink = path.open("a", encoding="utf-8")
        self._period_s = period_s
        self._t0 = time.monotonic()
        self._next = 0.0
        self._busy = machine_busy()
        self.rows = 0

    def __call__(self, supervisor: Any, now_s: float | None) -> None:
        wall_s = time.monotonic() - self._t0
        if wall_s < self._next:
            return
        self._next = wall_s + self._period_s
        procs = [(LAUNCHER, os.getpid())] + [(name, proc.pid) for name, proc in supervisor.processes.items()
                                             if proc.running]
        for name, pid in procs:
            usage = proc_usage(pid)
            if usage is None:
                continue
            self._sink.write(json.dumps({"wall_s": round(wall_s, 3), "sim_s": now_s, "name": name, "pid": pid,
                                         "rss_mb": round(usage[0], 3), "cpu_s": usage[1]}) + "\n")
            self.rows += 1
        busy = machine_busy()
        delta = busy[1] - self._busy[1]
        self._sink.write(json.dumps({"wall_s": round(wall_s, 3), "sim_s": now_s, "name": MACHINE,
                                     "load1": os.getloadavg()[0],
                                     "busy_pct": 100.0 * (busy[0] - self._busy[0]) / delta if delta > 0 else None})
                         + "\n")
        self._busy = busy
        self._sink.flush()

    def close(self) -> None:
        self._sink.close()


# ----- statistics -------------------------------------------------------------------------------------------
def slope_per_hour(t_s: Sequence[float], y: Sequence[float]) -> float:
    """Least-squares slope of ``y`` against ``t_s`` (seconds), per hour; NaN with fewer than 3 points."""
    import numpy as np

    if len(t_s) < 3 or max(t_s) - min(t_s) <= 0:
        return math.nan
    return float(np.polyfit(np.asarray(t_s, float), np.asarray(y, float), 1)[0]) * 3600.0


def tenths(t_s: Sequence[float], y: Sequence[float]) -> tuple[list[float], list[float]]:
    """The values in the first and in the last tenth of the time span."""
    if not t_s:
        return [], []
    lo, hi = min(t_s), max(t_s)
    span = hi - lo
    first = [v for t, v in zip(t_s, y) if t <= lo + span / 10]
    last = [v for t, v in zip(t_s, y) if t >= hi - span / 10]
    return first, last


def _median(values: Sequence[float]) -> float:
    import numpy as np
    return float(np.median(values)) if len(values) else math.nan


def _p99(values: Sequence[float]) -> float:
    import numpy as np
    return float(np.percentile(values, 99)) if len(values) else math.nan


def _mean(values: Sequence[float]) -> float:
    return sum(values) / len(values) if values else math.nan


def process_trends(rows: Sequence[dict]) -> dict[str, dict[str, Any]]:
    """Per process name: RSS first/last tenth, slopes, CPU share (percent of one core) first/last tenth.

    A restarted process (new pid) would start a new series; a soak has none, so rows are grouped by name and
    the figures use the pid seen most.
    """
    by_name: dict[str, list[dict]] = {}
    for row in rows:
        if row["name"] != MACHINE:
            by_name.setdefault(row["name"], []).append(row)
    out: dict[str, dict[str, Any]] = {}
    for name, samples in sorted(by_name.items()):
        pids = [s["pid"] for s in samples]
        pid = max(set(pids), key=pids.count)
        samples = sorted((s for s in samples if s["pid"] == pid), key=lambda s: s["wall_s"])
        t = [s["wall_s"] for s in samples]
        rss = [s["rss_mb"] for s in samples]
        cpu_pct_t, cpu_pct = [], []
        for a, b in zip(samples, samples[1:]):
            if b["wall_s"] > a["wall_s"]:
                cpu_pct_t.append(b["wall_s"])
                cpu_pct.append(100.0 * (b["cpu_s"] - a["cpu_s"]) / (b["wall_s"] - a["wall_s"]))
        first, last = tenths(t, rss)
        after_warmup = [(tk, v) for tk, v in zip(t, rss) if tk >= t[0] + (t[-1] - t[0]) / 10] if t else []
        steps = [(b - a, tb) for a, b, tb in zip(rss, rss[1:], t[1:])]
        step_mb, step_at_s = max(steps, default=(math.nan, math.nan))
        second_half = [(tk, v) for tk, v in zip(t, rss) if tk >= t[0] + (t[-1] - t[0]) / 2] if t else []
        cpu_first, cpu_last = tenths(cpu_pct_t, cpu_pct)
        out[name] = {
            "samples": len(samples), "pid": pid,
            "rss_first_mb": _mean(first), "rss_last_mb": _mean(last), "rss_max_mb": max(rss) if rss else math.nan,
            "rss_slope_mb_h": slope_per_hour(t, rss),
            "rss_slope_after_warmup_mb_h": slope_per_hour([a for a, _ in after_warmup], [b for _, b in after_warmup]),
            "rss_max_step_mb": step_mb, "rss_max_step_at_s": step_at_s, "rss_span_s": t[-1] - t[0] if t else 0.0,
            "rss_slope_second_half_mb_h": slope_per_hour([a for a, _ in second_half], [b for _, b in second_half]),
            "cpu_first_pct": _mean(cpu_first), "cpu_last_pct": _mean(cpu_last),
            "cpu_mean_pct": (100.0 * (samples[-1]["cpu_s"] - samples[0]["cpu_s"]) / (t[-1] - t[0])
                             if len(samples) > 1 and t[-1] > t[0] else math.nan),
        }
    return out


def latency_trend(t_s: Sequence[float], values_ms: Sequence[float]) -> dict[str, Any]:
    """First/last tenth medians and p99 and the least-squares slope (ms per hour of sim time)."""
    pairs = [(t, v) for t, v in zip(t_s, values_ms) if math.isfinite(v)]
    t = [a for a, _ in pairs]
    v = [b for _, b in pairs]
    first, last = tenths(t, v)
    return {"n": len(v), "first_median_ms": _median(first), "last_median_ms": _median(last),
            "first_p99_ms": _p99(first), "last_p99_ms": _p99(last), "median_ms": _median(v), "p99_ms": _p99(v),
            "slope_ms_h": slope_per_hour(t, v)}


# ----- the bag and the logs ---------------------------------------------------------------------------------
def bag_figures(run_dir: Path, plant_buses: Sequence[int]) -> dict[str, Any]:
    """Achieved RTF, dispatches, and the latency series (sim time, ms) from the bag; the dispatcher's warnings."""
    from pvq_nodes.ros import topics
    from pvq_nodes.ros.bag import read_bag_info, read_messages

    bag = run_dir / "bag"
    info = read_bag_info(bag)
    progress: list[tuple[int, float]] = []
    cycle: list[tuple[float, float, float]] = []
    latency: list[tuple[float, float]] = []
    previous: dict[str, float] = {}
    wanted = [topics.SCENARIO_PROGRESS, topics.DISPATCHER_STATUS] + [topics.inverter_telemetry(b) for b in plant_buses]
    known = {t.name for t in info.topics}
    for message, reader in read_messages(bag, [t for t in wanted if t in known]):
        msg = reader.deserialize(message.rawdata, message.msgtype)
        if message.topic == topics.SCENARIO_PROGRESS:
            progress.append((message.timestamp_ns, float(msg.data)))
            continue
        t_s = float(msg.header.stamp.sec) + float(msg.header.stamp.nanosec) * 1e-9
        if message.topic == topics.DISPATCHER_STATUS:
            cycle.append((t_s, float(msg.cycle_ms), float(msg.solve_ms)))
        else:
            value = float(msg.command_latency_ms)
            if math.isfinite(value) and value > 0 and value != previous.get(message.topic):
                latency.append((t_s, value))  # one sample per accepted command (the value repeats until the next)
            previous[message.topic] = value
    progress.sort()
    rtf = math.nan
    if len(progress) >= 2 and progress[-1][0] > progress[0][0]:
        rtf = (progress[-1][1] - progress[0][1]) / ((progress[-1][0] - progress[0][0]) * 1e-9)
    log = run_dir / "logs" / "opf_dispatcher.log"
    text = log.read_text(errors="replace") if log.exists() else ""
    superseded = sum(int(m.group(1)) for m in SUPERSEDED_LOG.finditer(text))
    late = [int(m.group(1)) for m in LATE_LOG.finditer(text)]
    cycle.sort()
    latency.sort()
    return {
        "bag_messages": info.message_count, "bag_size_mb": info.size_bytes / 1e6, "bag_recovered": info.recovered,
        "bag_duration_s": info.duration_ns * 1e-9, "achieved_rtf": rtf, "dispatches": len(cycle),
        "superseded_ticks": superseded, "late_dispatches": len(late), "max_late_ms": max(late, default=0),
        "cycle_ms": latency_trend([c[0] for c in cycle], [c[1] for c in cycle]),
        "solve_ms": latency_trend([c[0] for c in cycle], [c[2] for c in cycle]),
        "command_latency_ms": latency_trend([x[0] for x in latency], [x[1] for x in latency]),
    }


def expected_dispatches(scenario: Any) -> int:
    d = scenario.dispatch
    if scenario.duration_s < d.first_at_s:
        return 0
    return int(math.floor((scenario.duration_s - d.first_at_s) / d.period_s + 1e-9)) + 1


def holds(figures: dict[str, Any], scenario: Any, rtf: float) -> tuple[bool, str]:
    """Whether a run kept its RTF: the clock within RTF_TOLERANCE, every tick dispatched, none superseded."""
    expected = expected_dispatches(scenario)
    reasons = []
    achieved = figures["achieved_rtf"]
    if not (math.isfinite(achieved) and abs(achieved - rtf) <= RTF_TOLERANCE * rtf):
        reasons.append(f"clock at RTF {achieved:.3f}")
    if figures["superseded_ticks"]:
        reasons.append(f"{figures['superseded_ticks']} ticks superseded")
    if figures["dispatches"] < expected:
        reasons.append(f"{figures['dispatches']} of {expected} dispatches")
    return not reasons, "; ".join(reasons) or "holds"


# ----- running ----------------------------------------------------------------------------------------------
def soak_scenario(duration_s: float, rtf: float, telemetry_period_s: float, clock_step_s: float | None) -> Any:
    from pvq_nodes.core.scenario import load_scenario

    overrides: dict[str, Any] = {"duration_s": duration_s, "real_time_factor": rtf, "pace": "realtime",
                                 "telemetry_period_s": telemetry_period_s, "solver_period_s": telemetry_period_s}
    if clock_step_s is not None:
        overrides["clock_step_s"] = clock_step_s
    return load_scenario(SCENARIO, overrides=overrides)


def one_run(scenario: Any, run_dir: Path, domain_id: int, sample_period_s: float | None) -> tuple[Any, int]:
    """Run ``scenario`` into ``run_dir``; with ``sample_period_s``, sample /proc into ``samples.jsonl``."""
    from pvq_nodes.launch.execution import run_scenario

    sampler = Sampler(run_dir.parent / SAMPLES_FILE, sample_period_s) if sample_period_s else None
    try:
        result = run_scenario(scenario, run_dir, domain_id=domain_id, plots=False, on_tick=sampler)
    finally:
        if sampler is not None:
            sampler.close()
    return result, sampler.rows if sampler is not None else 0


def analyse(out: Path) -> dict[str, Any]:
    """The figures of a finished soak folder (``settings`` from its soak.json, samples, bag) into soak.json."""
    path = out / RESULT_FILE
    result = json.loads(path.read_text(encoding="utf-8"))
    settings = result["settings"]
    scenario = soak_scenario(settings["duration_s"], settings["rtf"], settings["telemetry_period_s"],
                             settings.get("clock_step_s"))
    rows = []
    samples = out / SAMPLES_FILE
    if samples.exists():
        for line in samples.read_text(encoding="utf-8").splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    running = [row for row in rows if row.get("sim_s") is not None]  # from the clock's start on
    result["processes"] = process_trends(running)
    machine_rows = [row for row in running if row["name"] == MACHINE]
    load_first, load_last = tenths([r["wall_s"] for r in machine_rows], [r["load1"] for r in machine_rows])
    busy = [(r["wall_s"], r["busy_pct"]) for r in machine_rows if r.get("busy_pct") is not None]
    busy_first, busy_last = tenths([t for t, _ in busy], [b for _, b in busy])
    result["machine_load"] = {"load1_first": _mean(load_first), "load1_last": _mean(load_last),
                              "load1_max": max((r["load1"] for r in machine_rows), default=math.nan),
                              "busy_first_pct": _mean(busy_first), "busy_last_pct": _mean(busy_last),
                              "busy_mean_pct": _mean([b for _, b in busy])}
    result["bag"] = bag_figures(out / "run", [p.bus for p in scenario.plants])
    result["expected_dispatches"] = expected_dispatches(scenario)
    result["holds"], result["holds_text"] = holds(result["bag"], scenario, settings["rtf"])
    growth = [name for name, p in result["processes"].items()
              if math.isfinite(p["rss_slope_after_warmup_mb_h"]) and p["rss_slope_after_warmup_mb_h"] > RSS_GROWTH_LIMIT_MB_H]
    result["rss_growth"] = growth
    lat_growth = []
    for key in ("cycle_ms", "command_latency_ms"):
        trend = result["bag"][key]
        if trend["n"] and trend["last_median_ms"] > LATENCY_GROWTH_FACTOR * trend["first_median_ms"] + 1.0:
            lat_growth.append(key)
    result["latency_growth"] = lat_growth
    path.write_text(json.dumps(result, indent=2, allow_nan=True), encoding="utf-8")
    return result


def _f(value: Any, fmt: str = ".1f") -> str:
    return "n/a" if value is None or (isinstance(value, float) and not math.isfinite(value)) else format(value, fmt)


def report(result: dict[str, Any]) -> str:
    """A text report of soak.json (the tables bench_reliability.py puts into RESULTS.md)."""
    s = result["settings"]
    b = result["bag"]
    lines = [f"soak: {s['scenario']} {s['duration_s']:g} s sim at RTF {s['rtf']:g} (telemetry and solver every "
             f"{s['telemetry_period_s']:g} s), result {s['result']}, wall {s['wall_s']:.0f} s; load average "
             f"{s['load_start']} at the start, {s['load_end']} at the end",
             f"clock: achieved RTF {_f(b['achieved_rtf'], '.3f')}; dispatches {b['dispatches']} of "
             f"{result['expected_dispatches']} due, {b['superseded_ticks']} superseded, {b['late_dispatches']} late "
             f"(> period/10, max {b['max_late_ms']} ms sim); bag {b['bag_messages']} messages, "
             f"{b['bag_size_mb']:.1f} MB",
             f"machine (all {result['settings']['machine']['cores']} CPUs): load average (1 min) "
             f"{_f(result['machine_load']['load1_first'])} in the first tenth, "
             f"{_f(result['machine_load']['load1_last'])} in the last, max {_f(result['machine_load']['load1_max'])}; "
             f"CPUs busy {_f(result['machine_load']['busy_first_pct'])} % / {_f(result['machine_load']['busy_last_pct'])} %"
             f" (mean {_f(result['machine_load']['busy_mean_pct'])} %)",
             "",
             "| process | samples | RSS first 10 % MB | RSS last 10 % MB | RSS max MB | slope MB/h | slope after "
             "warm-up MB/h | slope 2nd half MB/h | CPU first 10 % | CPU last 10 % | CPU mean |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, p in result["processes"].items():
        lines.append(f"| {name} | {p['samples']} | {_f(p['rss_first_mb'])} | {_f(p['rss_last_mb'])} | "
                     f"{_f(p['rss_max_mb'])} | {_f(p['rss_slope_mb_h'], '+.2f')} | "
                     f"{_f(p['rss_slope_after_warmup_mb_h'], '+.2f')} | "
                     f"{_f(p.get('rss_slope_second_half_mb_h'), '+.2f')} | {_f(p['cpu_first_pct'])} % | "
                     f"{_f(p['cpu_last_pct'])} % | {_f(p['cpu_mean_pct'])} % |")
    lines += ["", "| latency | n | median first 10 % ms | median last 10 % ms | p99 first 10 % ms | "
                  "p99 last 10 % ms | slope ms/h |", "|---|---|---|---|---|---|---|"]
    for key, label in (("cycle_ms", "dispatch cycle"), ("solve_ms", "of which OPF solve"),
                       ("command_latency_ms", "inverter command latency")):
        t = b[key]
        lines.append(f"| {label} | {t['n']} | {_f(t['first_median_ms'], '.2f')} | {_f(t['last_median_ms'], '.2f')} | "
                     f"{_f(t['first_p99_ms'], '.2f')} | {_f(t['last_p99_ms'], '.2f')} | {_f(t['slope_ms_h'], '+.3f')} |")
    lines += ["", f"RSS growth (slope after warm-up > {RSS_GROWTH_LIMIT_MB_H:g} MB/h): "
                  f"{', '.join(result['rss_growth']) or 'none'}; latency growth (last-tenth median > "
                  f"{LATENCY_GROWTH_FACTOR:g} x first + 1 ms): {', '.join(result['latency_growth']) or 'none'}"]
    if result.get("probes"):
        lines += ["", "RTF probes: " + "; ".join(
            f"RTF {p['rtf']:g}: {p['holds_text']} (achieved {_f(p['achieved_rtf'], '.3f')}, {p['dispatches']}/"
            f"{p['expected']} dispatches, {p['late']} late)" for p in result["probes"])]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=1800.0, help="sim seconds of the soak (default 1800)")
    parser.add_argument("--rtf", type=float, default=None, help="real-time factor of the soak (default 1, or the "
                                                                "highest of --find-rtf that holds)")
    parser.add_argument("--find-rtf", default=None, metavar="R1,R2,...",
                        help="probe these RTFs first (short runs) and soak at the highest that holds")
    parser.add_argument("--probe-duration-s", type=float, default=60.0, help="sim seconds of each probe (60)")
    parser.add_argument("--telemetry-period-s", type=float, default=0.1,
                        help="telemetry and feeder-solver period, sim s (default 0.1)")
    parser.add_argument("--clock-step-s", type=float, default=None, help="clock step (default: the scenario's)")
    parser.add_argument("--sample-period-s", type=float, default=5.0, help="/proc sampling period, wall s (5)")
    parser.add_argument("--out", default=None, help="folder (default: a new temporary folder)")
    parser.add_argument("--domain-id", type=int, default=None, help=f"ROS_DOMAIN_ID of the runs (default {DEFAULT_DOMAIN_ID})")
    parser.add_argument("--analyse", default=None, metavar="OUT_DIR", help="only analyse an earlier soak folder")
    args = parser.parse_args(argv)

    if args.analyse:
        print(report(analyse(Path(args.analyse).resolve())))
        return 0

    out = Path(args.out).resolve() if args.out else Path(tempfile.mkdtemp(prefix="pvq-soak-"))
    out.mkdir(parents=True, exist_ok=True)
    domain = args.domain_id if args.domain_id is not None else DEFAULT_DOMAIN_ID
    print(f"soak: folder {out}; ROS_DOMAIN_ID {domain}", flush=True)
    probes: list[dict[str, Any]] = []
    rtf = args.rtf if args.rtf is not None else 1.0
    if args.find_rtf:
        held = []
        for candidate in sorted(float(r) for r in args.find_rtf.split(",") if r.strip()):
            scenario = soak_scenario(args.probe_duration_s, candidate, args.telemetry_period_s, args.clock_step_s)
            run_dir = out / f"probe_rtf{candidate:g}"
            result, _rows = one_run(scenario, run_dir, domain, None)
            if result.exit_code in INTERRUPTED:
                return result.exit_code
            figures = bag_figures(run_dir, [p.bus for p in scenario.plants])
            ok, why = holds(figures, scenario, candidate)
            ok = ok and result.ok
            probes.append({"rtf": candidate, "holds": ok, "holds_text": why if result.ok else result.message,
                           "achieved_rtf": figures["achieved_rtf"], "dispatches": figures["dispatches"],
                           "expected": expected_dispatches(scenario), "late": figures["late_dispatches"],
                           "superseded": figures["superseded_ticks"], "load": load_average(),
                           "duration_s": args.probe_duration_s})
            print(f"soak: probe RTF {candidate:g}: {probes[-1]['holds_text']} (achieved "
                  f"{figures['achieved_rtf']:.3f}, {figures['dispatches']}/{probes[-1]['expected']} dispatches, "
                  f"{figures['late_dispatches']} late; load {probes[-1]['load']})", flush=True)
            if ok:
                held.append(candidate)
            else:
                break
        if not held:
            print("soak: no RTF held; soaking at the lowest one probed", file=sys.stderr)
        rtf = max(held) if held else min(p["rtf"] for p in probes)
        if args.rtf is not None:
            rtf = args.rtf
    scenario = soak_scenario(args.duration_s, rtf, args.telemetry_period_s, args.clock_step_s)
    settings = {"date": datetime.date.today().isoformat(), "scenario": SCENARIO, "duration_s": args.duration_s,
                "rtf": rtf, "telemetry_period_s": args.telemetry_period_s, "clock_step_s": args.clock_step_s,
                "effective_clock_step_s": scenario.clock_step_s, "sample_period_s": args.sample_period_s,
                "load_start": load_average(), "machine": machine_brief()}
    print(f"soak: {args.duration_s:g} s of sim time at RTF {rtf:g} (about {scenario.wall_time_s / 60:.1f} min)",
          flush=True)
    t0 = time.monotonic()
    result, rows = one_run(scenario, out / "run", domain, args.sample_period_s)
    if result.exit_code in INTERRUPTED:
        return result.exit_code
    settings.update(result="ok" if result.ok else result.message, wall_s=time.monotonic() - t0,
                    load_end=load_average(), sample_rows=rows)
    (out / RESULT_FILE).write_text(json.dumps({"settings": settings, "probes": probes}, indent=2), encoding="utf-8")
    print(report(analyse(out)))
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
