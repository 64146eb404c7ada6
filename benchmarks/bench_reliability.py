#!/usr/bin/env python
"""Reliability figures (issue 6): crash recovery, fuzzed inputs, authentication rejections, the soak.

Run from the repository root::

    .venv/bin/python benchmarks/bench_reliability.py --soak SOAK_DIR            # everything, writes RESULTS.md
    .venv/bin/python benchmarks/bench_reliability.py --seeds 1,2 --fuzz-scale 5  # more crash cases, deeper fuzzing
    .venv/bin/python benchmarks/bench_reliability.py --from OUT_DIR --soak SOAK_DIR   # rewrite from earlier output

It runs the crash-recovery, fuzzing and authentication tests as pytest sessions (output kept in ``--out``) and
reads a soak's ``soak.json``; the section goes to ``benchmarks/RESULTS.md`` between ``<!-- reliability:start -->``
and ``<!-- reliability:end -->`` (hand-written notes between ``<!-- reliability:notes:start -->`` and
``<!-- reliability:notes:end -->`` inside it are kept). What each part runs: docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import ast
import datetime
import json
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Sequence
from benchlib import load_average, machine_brief, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "RESULTS.md"
SECTION_START = "<!-- reliability:start -->"
SECTION_END = "<!-- reliability:end -->"
#: Hand-written notes inside the section, kept when the section is rewritten.
NOTES_START = "<!-- reliability:notes:start -->"
NOTES_END = "<!-- reliability:notes:end -->"
CRASH_TESTS = "tests/system/test_crash_recovery.py"
ROGUE_TESTS = "tests/ros/test_rogue_commands.py"
DEFAULT_FUZZ_FILES = "tests/core/test_fuzz_readers.py,tests/core/test_casefile.py,tests/core/test_scenario.py"
#: One dispatch period of variable_load plus two telemetry periods (the sample that shows it), sim s.
ONE_PERIOD_S = 0.25 + 2 * 0.02
STATS_HEADER = re.compile(r"^(\S+::\S+):$")
STATS_COUNTS = re.compile(r"(\d+) passing, (\d+) failing, and (\d+) invalid test cases")

#: What "working again" means per node kind, and the recovery.jsonl key that measures it from "up".
WORKING_AGAIN = {
    "opf_dispatcher": ("resume_after_up_s", "both inverters DISPATCHED by a command of the new instance"),
    "inverter_bus5": ("follow_after_up_s", "the inverter follows a command (DISPATCHED)"),
    "meter_bus4": ("used_by_dispatcher_after_up_s", "a dispatch uses its fresh telemetry"),
    "feeder_solver": ("setpoint_after_up_s", "the grid runs at the dispatcher's substation setpoint"),
}


# ----- running pytest ---------------------------------------------------------------------------------------
def run_pytest(args: Sequence[str], env: dict[str, str], log: Path, junit: Path | None = None) -> int:
    argv = [sys.executable, "-m", "pytest", *args, "-p", "no:cacheprovider"]
    if junit is not None:
        argv += ["--junitxml", str(junit)]
    print("bench_reliability: " + " ".join(argv[2:]), flush=True)
    with log.open("w", encoding="utf-8") as sink:
        done = subprocess.run(argv, cwd=str(ROOT), env=env, stdout=sink, stderr=subprocess.STDOUT)
    return done.returncode


def junit_outcomes(path: Path) -> list[dict[str, str]]:
    """``[{"name", "outcome"}]`` (passed / failed / error / skipped) of every test case in a JUnit XML file."""
    if not path.exists():
        return []
    rows = []
    for case in ET.parse(path).getroot().iter("testcase"):
        outcome = "passed"
        for child in case:
            if child.tag in ("failure", "error", "skipped"):
                outcome = {"failure": "failed", "error": "error", "skipped": "skipped"}[child.tag]
                message = (child.get("message") or "").splitlines()[0][:200] if child.get("message") else ""
                break
        else:
            message = ""
        rows.append({"name": case.get("name", ""), "outcome": outcome, "message": message})
    return rows


def hypothesis_counts(text: str) -> dict[str, dict[str, int]]:
    """Per test (``file::name``), the passing / failing / invalid examples over every phase of its statistics."""
    counts: dict[str, dict[str, int]] = {}
    current = None
    for line in text.splitlines():
        if header := STATS_HEADER.match(line.strip()):
            current = header.group(1)
            counts.setdefault(current, {"passing": 0, "failing": 0, "invalid": 0})
        elif current and (match := STATS_COUNTS.search(line)):
            for key, value in zip(("passing", "failing", "invalid"), match.groups()):
                counts[current][key] += int(value)
    return counts


def rogue_attacks() -> list[str]:
    """The names in ``ATTACKS`` of the rogue-node test (read from its source, not imported)."""
    path = ROOT / ROGUE_TESTS
    if not path.exists():
        return []
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "ATTACKS" for t in node.targets):
            return [elt.elts[0].value for elt in getattr(node.value, "elts", [])
                    if isinstance(elt, ast.Tuple) and isinstance(elt.elts[0], ast.Constant)]
    return []


def collect(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    """Run the pytest sessions (unless skipped) and gather their figures into ``reliability.json``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "pvq_nodes") + os.pathsep + env.get("PYTHONPATH", "")
    figures: dict[str, Any] = {"date": datetime.date.today().isoformat(), "machine": machine_brief(),
                               "load_start": load_average(), "seeds": args.seeds, "fuzz_scale": args.fuzz_scale}
    if not args.skip_crash:
        recovery = out / "recovery.jsonl"
        recovery.unlink(missing_ok=True)
        crash_env = {**env, "PVQ_CRASH_SEEDS": args.seeds, "PVQ_RECOVERY_LOG": str(recovery)}
        t0 = time.monotonic()
        figures["crash_exit"] = run_pytest([CRASH_TESTS, "-m", "slow or not slow", "-q", "-s"], crash_env,
                                           out / "crash.log", out / "crash.xml")
        figures["crash_wall_s"] = time.monotonic() - t0
    if not args.skip_fuzz:
        fuzz_env = {**env, "PVQ_FUZZ_SCALE": str(args.fuzz_scale)}
        files = [f for f in args.fuzz_files.split(",") if f.strip()]
        t0 = time.monotonic()
        figures["fuzz_exit"] = run_pytest([*files, "-q", "--hypothesis-show-statistics"], fuzz_env,
                                          out / "fuzz.log", out / "fuzz.xml")
        figures["fuzz_wall_s"] = time.monotonic() - t0
        figures["fuzz_files"] = files
    if not args.skip_auth and (ROOT / ROGUE_TESTS).exists():
        figures["auth_exit"] = run_pytest([ROGUE_TESTS, "-q"], env, out / "auth.log", out / "auth.xml")
    figures["load_end"] = load_average()
    (out / "reliability.json").write_text(json.dumps(figures, indent=2), encoding="utf-8")
    return figures


# ----- the section ------------------------------------------------------------------------------------------
def _stat(values: Sequence[float]) -> str:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return "-"
    return f"{statistics.median(finite):.3f} / {max(finite):.3f}"


def _fmt(value: Any, fmt: str = ".2f") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return format(value, fmt)


def crash_section(out: Path, figures: dict[str, Any]) -> list[str]:
    outcomes = junit_outcomes(out / "crash.xml")
    records = []
    path = out / "recovery.jsonl"
    if path.exists():
        records = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    if not outcomes:
        return ["Crash recovery: not run."]
    by_kind: dict[str, list[dict[str, str]]] = {}
    for row in outcomes:
        kind = "recorder" if "recorder" in row["name"] else row["name"].split("[", 1)[-1].split("-seed", 1)[0]
        by_kind.setdefault(kind, []).append(row)
    lines = [f"`{CRASH_TESTS}`, every case (`-m \"slow or not slow\"`, `PVQ_CRASH_SEEDS={figures['seeds']}`), "
             f"{_fmt(figures.get('crash_wall_s'), '.0f')} s of wall time. Each case is a `pvq run` of "
             "variable_load (6 s of sim time at RTF 0.5, every node its own process, its own ROS_DOMAIN_ID) with "
             "one SIGKILL at a sim time drawn from the case's seed in 0.4-1.4 s and, for the restart cases, a "
             "restart 0.2-0.4 s later (`faults.events`); the recorder is SIGKILLed from outside (no restart: it "
             "holds the bag).",
             "",
             "| fault injected | runs | passed | restart -> up, s sim (median / max) | up -> working again, s sim "
             "(median / max) | within one period (0.29 s) | working again means |",
             "|---|---|---|---|---|---|---|"]
    total_runs = sum(len(rows) for rows in by_kind.values())
    for kind in ("opf_dispatcher", "inverter_bus5", "meter_bus4", "feeder_solver", "recorder"):
        rows = by_kind.get(kind, [])
        if not rows:
            continue
        passed = sum(r["outcome"] == "passed" for r in rows)
        mine = [r for r in records if r.get("node") == kind]
        if kind == "recorder":
            lost = [r["lost_s"] for r in mine]
            lines.append(f"| SIGKILL of the recorder (unscheduled) | {len(rows)} | {passed} | - | - | - | the launcher "
                         f"reports it (exit 1), the others run on to the end; `pvq bag info` reads the bag, losing "
                         f"{_stat(lost)} s sim before the kill (median / max) |")
            continue
        key, meaning = WORKING_AGAIN[kind]
        up = [r.get("up_after_restart_s") for r in mine]
        working = [r.get(key) for r in mine]
        extra = ""
        if kind == "opf_dispatcher":
            first = sum(bool(r.get("first_dispatch_accepted")) for r in mine)
            extra = f"; the first dispatch of the new instance accepted by both in {first} of {len(mine)}"
        strict = sum(1 for v in working if v is not None and v <= ONE_PERIOD_S + 1e-9)
        lines.append(f"| SIGKILL + restart of {kind} | {len(rows)} | {passed} | {_stat(up)} | {_stat(working)} | "
                     f"{strict} of {len(working)} | {meaning}{extra} |")
    failed = [r for rows in by_kind.values() for r in rows if r["outcome"] != "passed"]
    lines += ["", f"{total_runs} faults injected, {total_runs - len(failed)} runs passed every check."]
    if failed:
        lines += ["", "Failed:", ""] + [f"* `{r['name']}`: {r['message']}" for r in failed]
    lines += ["", "*Up* is the node's first message in the bag after its restart (for the dispatcher: that or "
                  "the issue time of its first command an inverter accepted, if earlier: the recorder can miss "
                  "the first messages of a new publisher while DDS matches it). Restart -> up is mostly process "
                  "start-up (Python, rclpy, for the dispatcher the OPF build) and DDS discovery on a loaded host: "
                  "seconds of wall time, half that in sim time at RTF 0.5. In every passing restart case the other "
                  "nodes' topics went on through the outage and to the end, the killed node's topics had no sample "
                  "from the kill to the restart, and no inverter refused a command as a replay or out of order "
                  "(ordering by issue time accepts a new dispatcher's sequence 1).",
              "",
              "*Up -> working again* includes DDS matching the new instance's endpoints with each peer, which "
              "happens peer by peer: the recorder (whose first message makes *up*) may hear the new node a second "
              "of wall time before an inverter does. On this host a bare rclpy publisher took 0-1.4 s of wall time "
              "to match a running subscriber (load average ~30), so the tests assert one period plus 1 s of sim "
              "time for discovery; the 'within one period' column counts the cases that met the strict bound.",
              ]
    heard = [r for r in records if r.get("node") == "meter_bus4" and r.get("used_after_heard_s") is not None]
    if heard:
        used = [r["used_after_heard_s"] for r in heard]
        late = [r["heard_by_dispatcher_after_up_s"] for r in heard]
        strict = sum(1 for v in used if v <= ONE_PERIOD_S + 1e-9)
        lines += ["", f"The restarted meter measured from the dispatcher's side (its log line \"telemetry link "
                      f"meter/bus4 back at t = ...\"): the dispatcher heard it {_stat(late)} s sim after *up* "
                      f"(median / max; DDS matching the new writer with the dispatcher's reader) and used its "
                      f"telemetry {_stat(used)} s later, within one period in {strict} of {len(used)} cases."]
    setpoint = [r.get("setpoint_after_up_s") for r in records if r.get("node") == "feeder_solver"]
    if any(v is not None and v > 0.3 for v in setpoint):
        lines += ["", "The restarted feeder solver publishes `/grid/state` (the case file's substation voltage) as "
                      "soon as it runs; it applies the dispatcher's setpoint once DDS has matched its setpoint "
                      "subscription with the dispatcher's writer (the setpoint is TRANSIENT_LOCAL, so it arrives "
                      "at the match), which on this loaded host was up to "
                      + f"{max(v for v in setpoint if v is not None):.2f} s of sim time later."]
    return lines


def fuzz_section(out: Path, figures: dict[str, Any]) -> list[str]:
    log = out / "fuzz.log"
    if not log.exists():
        return ["Fuzzing: not run."]
    counts = hypothesis_counts(log.read_text(encoding="utf-8", errors="replace"))
    outcomes = junit_outcomes(out / "fuzz.xml")
    failed = [r for r in outcomes if r["outcome"] in ("failed", "error")]
    total = {k: sum(c[k] for c in counts.values()) for k in ("passing", "failing", "invalid")}
    lines = [f"{', '.join(f'`{f}`' for f in figures.get('fuzz_files', []))} with `--hypothesis-show-statistics`, "
             f"`PVQ_FUZZ_SCALE={figures['fuzz_scale']}`, {_fmt(figures.get('fuzz_wall_s'), '.0f')} s: "
             f"**{total['passing'] + total['failing'] + total['invalid']} generated inputs** over {len(counts)} "
             f"property tests ({total['passing']} passing, {total['failing']} failing, {total['invalid']} "
             f"rejected by the strategies' filters); {len(outcomes)} tests in these files, "
             f"{len(failed)} failed.",
             "",
             "| property test | inputs passing | failing | invalid |", "|---|---|---|---|"]
    for name, c in counts.items():
        lines.append(f"| `{name}` | {c['passing']} | {c['failing']} | {c['invalid']} |")
    lines += ["", "Every input is a generated case file, scenario document, YAML text, fault preset or name; a "
                  "passing one was either read into a usable network / scenario or refused with a one-line error "
                  "naming the file and field, within the hang alarm."]
    return lines


def auth_section(out: Path) -> list[str]:
    outcomes = junit_outcomes(out / "auth.xml")
    if not outcomes:
        return ["Authentication: the rogue-node test was not run here (figures to be added)."]
    attacks = rogue_attacks()
    passed = {r["name"]: r["outcome"] == "passed" for r in outcomes}
    rogue_ok = any(ok for name, ok in passed.items() if name.startswith("test_rogue_commands"))
    lines = [f"`{ROGUE_TESTS}`: {sum(passed.values())} of {len(outcomes)} tests passed."]
    if attacks:
        lines.append(f"A rogue process on the real `/inverter/bus3/q_cmd` topic sent {len(attacks)} commands "
                     f"({', '.join(attacks)}) to an inverter with `require_auth`: "
                     + (f"**{len(attacks)} of {len(attacks)} rejected**, each with its reason, while the "
                        "legitimate signed commands went on being followed." if rogue_ok else
                        "the test did not pass (see auth.log)."))
    lines += ["", "| test | result |", "|---|---|"] + [f"| `{name}` | {'passed' if ok else 'FAILED'} |"
                                                      for name, ok in passed.items()]
    return lines


def soak_section(soak_dir: Path | None) -> list[str]:
    if soak_dir is None or not (soak_dir / "soak.json").exists():
        return ["Soak: not run (see `benchmarks/soak.py`)."]
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import soak  # the same tables as its own report

    result = json.loads((soak_dir / "soak.json").read_text(encoding="utf-8"))
    s = result["settings"]
    text = soak.report(result)
    lines = [f"`benchmarks/soak.py`, {s['date']}: {s['duration_s']:g} s of sim time "
             f"({s['duration_s'] / 60:g} minutes) at RTF {s['rtf']:g}, i.e. {s['wall_s'] / 60:.1f} minutes of "
             f"wall time including start and stop; telemetry and feeder solver every {s['telemetry_period_s']:g} s, "
             f"/proc sampled every {s['sample_period_s']:g} s. RSS / CPU figures are over the time the clock ran; "
             "'after warm-up' leaves out the first tenth." + _probe_sentence(result), "", "```"] + text.splitlines()[:3] + ["```", ""]
    lines += text.splitlines()[4:]
    lines += [""] + soak_reading(result)
    return lines


def _probe_sentence(result: dict[str, Any]) -> str:
    probes = result.get("probes") or []
    if not probes:
        return ""
    held = [p for p in probes if p["holds"]]
    tried = "; ".join(f"RTF {p['rtf']:g}: {p['holds_text']}" for p in probes)
    if held:
        return f" The RTF is the highest that held in short probe runs ({tried})."
    return (f" No probed RTF held on this host ({tried}; a probe holds when the clock keeps the RTF within 3 %, "
            "every tick is dispatched and none is superseded), so the soak ran at RTF "
            f"{result['settings']['rtf']:g}.")


def soak_reading(result: dict[str, Any]) -> list[str]:
    """Sentences computed from soak.json: the largest RSS changes and steps, CPU, ticks superseded."""
    procs = {name: p for name, p in result["processes"].items() if name != "launcher"}
    if not procs:
        return []
    change = {name: p["rss_last_mb"] - p["rss_first_mb"] for name, p in procs.items()}
    grew = max(change, key=lambda n: change[n])
    slope2 = {name: p.get("rss_slope_second_half_mb_h", math.nan) for name, p in procs.items()}
    fastest = max(slope2, key=lambda n: slope2[n] if math.isfinite(slope2[n]) else -math.inf)
    cpu = sum(p["cpu_mean_pct"] for p in procs.values() if math.isfinite(p["cpu_mean_pct"]))
    b = result["bag"]
    step = procs[grew].get("rss_max_step_mb", math.nan)
    lines = [f"Reading it: the largest RSS change from the first to the last tenth is {change[grew]:+.2f} MB "
             f"({grew}; its largest step between two samples {_fmt(step)} MB at "
             f"{_fmt(procs[grew].get('rss_max_step_at_s'), '.0f')} s, its second-half slope "
             f"{_fmt(slope2[grew], '+.2f')} MB/h); the steepest second-half slope is {fastest}'s, "
             f"{_fmt(slope2[fastest], '+.2f')} MB/h. The dispatch cycle's and the command latency's medians in the "
             f"last tenth are {_fmt(b['cycle_ms']['last_median_ms'])} and "
             f"{_fmt(b['command_latency_ms']['last_median_ms'])} ms against {_fmt(b['cycle_ms']['first_median_ms'])} "
             f"and {_fmt(b['command_latency_ms']['first_median_ms'])} ms in the first. The pvq processes used "
             f"{cpu:.0f} % of one CPU together (mean). {b['superseded_ticks']} of {result['expected_dispatches']} "
             f"dispatch ticks ({100.0 * b['superseded_ticks'] / max(1, result['expected_dispatches']):.1f} %) were "
             f"superseded (the dispatcher did not run within the period) on a host whose load average was "
             f"{_fmt(result['machine_load']['load1_first'], '.1f')} in the first tenth and "
             f"{_fmt(result['machine_load']['load1_last'], '.1f')} in the last."]
    return lines


def section(out: Path, figures: dict[str, Any], soak_dir: Path | None) -> str:
    m = figures["machine"]
    lines = [SECTION_START, "## Reliability: crashes, fuzzed inputs, authentication, soak (issue 6)", "",
             f"`benchmarks/bench_reliability.py`, {figures['date']}. Machine: `{m['uname']}`, {m['cpu']}, "
             f"{m['cores']} logical CPUs, Python {m['python']}. Load average {figures['load_start']} at the start, "
             f"{figures['load_end']} at the end (shared with other jobs: the times below include waiting for a "
             "CPU).", "", "### Crashes: faults injected and recovery times", ""]
    lines += crash_section(out, figures)
    lines += ["", "### Fuzzed inputs", ""] + fuzz_section(out, figures)
    lines += ["", "### Authentication rejections", ""] + auth_section(out)
    lines += ["", "### Soak", ""] + soak_section(soak_dir)
    lines.append(SECTION_END)
    return "\n".join(lines) + "\n"


def write_results(text: str) -> None:
    current = RESULTS.read_text(encoding="utf-8") if RESULTS.exists() else "# Benchmark results\n"
    if NOTES_START in current and NOTES_END in current:  # keep the hand-written notes, at the section's end
        notes = current[current.index(NOTES_START):current.index(NOTES_END) + len(NOTES_END)]
        text = text.replace(SECTION_END, notes + "\n" + SECTION_END)
    write_section(text, SECTION_START, SECTION_END, RESULTS)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="1,2", help="PVQ_CRASH_SEEDS: extra crash cases per node kind (1,2)")
    parser.add_argument("--fuzz-scale", type=int, default=1, help="PVQ_FUZZ_SCALE (default 1)")
    parser.add_argument("--fuzz-files", default=DEFAULT_FUZZ_FILES, help="comma-separated hypothesis test files")
    parser.add_argument("--soak", default=None, metavar="SOAK_DIR", help="folder of a benchmarks/soak.py run")
    parser.add_argument("--out", default=None, help="output folder (default: a new temporary folder)")
    parser.add_argument("--from", dest="from_dir", default=None, metavar="OUT_DIR",
                        help="only rewrite the section from an earlier run's folder")
    parser.add_argument("--skip-crash", action="store_true")
    parser.add_argument("--skip-fuzz", action="store_true")
    parser.add_argument("--skip-auth", action="store_true")
    parser.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md alone")
    args = parser.parse_args(argv)
    if args.from_dir:
        out = Path(args.from_dir).resolve()
        figures = json.loads((out / "reliability.json").read_text(encoding="utf-8"))
    else:
        out = Path(args.out).resolve() if args.out else Path(tempfile.mkdtemp(prefix="pvq-reliability-"))
        out.mkdir(parents=True, exist_ok=True)
        print(f"bench_reliability: folder {out}", flush=True)
        figures = collect(args, out)
    text = section(out, figures, Path(args.soak).resolve() if args.soak else None)
    print(text)
    if not args.no_write:
        write_results(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
