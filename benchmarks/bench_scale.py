#!/usr/bin/env python
"""Scale benchmark (issue 7): many inverters and meters on large feeders, real processes, real DDS.

Run from the repository root::

    .venv/bin/python benchmarks/bench_scale.py                  # the default set (~20 min), writes RESULTS.md
    .venv/bin/python benchmarks/bench_scale.py --quick --no-write   # two short points (~3 min)
    .venv/bin/python benchmarks/bench_scale.py --points synthetic:1000/100/40 --sweep '' --ladder ''
    .venv/bin/python benchmarks/bench_scale.py --variants synthetic:1000/200/50/grouped+nodefault+noparamsvc
    .venv/bin/python benchmarks/bench_scale.py --analyse OUT_DIR  # the figures of an earlier run, again

The results go to ``benchmarks/RESULTS.md`` between ``<!-- scale:start -->`` and ``<!-- scale:end -->``. Points,
patches, what "holds" means and how the processes are sampled: docs/benchmarks.md; the parts: ``scale/``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

from benchlib import machine_info, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "pvq_nodes") not in sys.path:
    sys.path.insert(0, str(ROOT / "pvq_nodes"))

from scale.analysis import analyse_point, summarise  # noqa: E402
from scale.patches import as_node  # noqa: E402
from scale.points import Point, parse_points  # noqa: E402
from scale.proc_sampler import wait_for_quiet  # noqa: E402
from scale.run import run_point  # noqa: E402
from scale.section import SECTION_END, SECTION_START, diagnosis, section  # noqa: E402
from scale.tables import deadline_table, fmt, process_table, resource_table  # noqa: E402

RESULTS = ROOT / "benchmarks" / "RESULTS.md"

DEFAULT_DEVICES_PER_PROCESS = 15                  # measured best: 10-15 (RESULTS.md "Devices per process")
DEFAULT_DURATION_S = 20.0
DEFAULT_POINTS = ("case33bw/8/8/per_node,case33bw/8/8,case33bw/32/32,synthetic:200/100/40,"
                  "synthetic:1000/100/40")
DEFAULT_SWEEP = ",".join(f"synthetic:1000/60/15/grouped:{n}" for n in (75, 35, 15))
DEFAULT_LADDER = ",".join(f"synthetic:1000/{p}/{m}" for p, m in ((12, 4), (24, 6), (40, 10), (60, 15), (80, 20),
                                                                 (120, 30), (160, 40), (200, 50), (300, 75)))
#: The variants, each run: experimental patches at the 1,000-bus point, the executor's peers (rclpy's
#: SingleThreadedExecutor, ``+rclpyexec``, and its EventsExecutor, ``+eventsexec``, in every node process), the
#: dispatcher reading its telemetry at the ticks only (``+nopreread``), and the dispatch cycle by phase
#: (``+phases``) with pvq's CDR codec and with its peers, rclpy's conversion (``+rclpyconv``) and rosbags'
#: serialiser (``+rosbagsconv``), back to back.
DEFAULT_VARIANTS = ("synthetic:1000/100/40/grouped+nodefault+noparamsvc,"
                    "synthetic:1000/100/40/grouped+rclpyexec,"
                    "synthetic:1000/100/40/grouped+eventsexec,"
                    "synthetic:1000/100/40/grouped+nopreread,"
                    "synthetic:1000/100/40/grouped+phases,"
                    "synthetic:1000/100/40/grouped+phases+rclpyconv,"
                    "synthetic:1000/100/40/grouped+phases+rosbagsconv")
QUICK_POINTS = "case33bw/8/8/per_node,synthetic:1000/100/40"
QUICK_DURATION_S = 10.0


# ----- main -------------------------------------------------------------------------------------------------
def _measure_and_row(point: Point, folder: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Run (or with ``--analyse`` read) one point and summarise it. A point that does not hold while other jobs
    used more than ``--noisy-cores`` is run again (at most ``--retries`` times); the last attempt counts and
    the row records the attempts."""
    attempts: list[dict[str, Any]] = []
    while True:
        measure_path = folder / "measure.json"
        if args.analyse:
            measure = json.loads(measure_path.read_text(encoding="utf-8"))
        else:
            if folder.exists():
                shutil.rmtree(folder)
            busy = wait_for_quiet(args.quiet_below, args.quiet_wait_s) if args.quiet_wait_s > 0 else math.nan
            measure = run_point(point, folder, duration_s=args.duration_s,
                                devices_per_process=args.devices_per_process, domain_id=args.domain_id,
                                clock_step_s=args.clock_step_s, python=args.python, busy_before=busy)
        t0 = time.monotonic()
        row = summarise(measure, analyse_point(measure))
        row["analysis_s"] = time.monotonic() - t0
        status = "holds" if row["holds"] else "does not hold: " + "; ".join(row["reasons"])
        print(f"bench_scale: {point.label}: {status}; cycle p99 {fmt(row.get('cycle_p99_ms', math.nan))} ms; CPU "
              f"{fmt(row['cpu_cores_run'], 2)} cores (+ {fmt(row['other_cores'], 2)} other)", flush=True)
        noisy = math.isfinite(row["other_cores"]) and row["other_cores"] > args.noisy_cores
        if args.analyse or row["holds"] or not noisy or len(attempts) >= args.retries:
            break
        attempts.append({"reasons": row["reasons"], "other_cores": row["other_cores"],
                         "cpu_cores_run": row["cpu_cores_run"]})
        print(f"bench_scale: {point.label}: other jobs used {fmt(row['other_cores'], 2)} cores; running it again",
              flush=True)
    if not args.analyse:
        row["earlier_attempts"] = attempts
    elif (folder / "row.json").exists():
        row["earlier_attempts"] = json.loads((folder / "row.json").read_text(encoding="utf-8")).get(
            "earlier_attempts", [])
    (folder / "row.json").write_text(json.dumps(row, indent=2), encoding="utf-8")
    return row


def main(argv: list[str] | None = None) -> int:
    given = list(sys.argv[1:] if argv is None else argv)
    if given[:1] == ["--as-node"] and len(given) >= 2:
        return as_node(given[1], given[2:])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", default=None, help=f"fixed points, comma-separated (default {DEFAULT_POINTS})")
    parser.add_argument("--sweep", default=None,
                        help=f"devices-per-process points (default {DEFAULT_SWEEP}; '' = none)")
    parser.add_argument("--ladder", default=None,
                        help=f"points run in order until one does not hold (default {DEFAULT_LADDER}; '' = none)")
    parser.add_argument("--variants", default=None,
                        help=f"points with patches (+PATCH, @STEP), each run, last (default {DEFAULT_VARIANTS}; "
                             f"'' = none)")
    parser.add_argument("--duration-s", type=float, default=None,
                        help=f"sim seconds per point (default {DEFAULT_DURATION_S:g}; --quick {QUICK_DURATION_S:g})")
    parser.add_argument("--devices-per-process", type=int, default=DEFAULT_DEVICES_PER_PROCESS,
                        help=f"processes.devices_per_process of grouped points without :N (default "
                             f"{DEFAULT_DEVICES_PER_PROCESS})")
    parser.add_argument("--clock-step-s", type=float, default=None, help="clock_step_s of the scenarios "
                                                                        "(default: the scenario default, 0.005)")
    parser.add_argument("--quick", action="store_true", help=f"points {QUICK_POINTS}, no sweep, no ladder, "
                                                             f"{QUICK_DURATION_S:g} s each")
    parser.add_argument("--quiet-below", type=float, default=0.3,
                        help="before each point wait until the machine is less busy than this share of all CPUs "
                             "(default 0.3) ...")
    parser.add_argument("--quiet-wait-s", type=float, default=60.0, help="... for at most this long (default 60; "
                                                                         "0 = do not wait)")
    parser.add_argument("--retries", type=int, default=1,
                        help="run a point that does not hold again, at most this often, when other jobs used more "
                             "than --noisy-cores during it (default 1)")
    parser.add_argument("--noisy-cores", type=float, default=0.3, help="see --retries (default 0.3)")
    parser.add_argument("--python", default=None,
                        help="interpreter command of the node processes (experiments, e.g. a shim that patches "
                             "rclpy; default: this interpreter)")
    parser.add_argument("--notes", default=None, metavar="FILE.md", help="markdown appended to the section")
    parser.add_argument("--out", default=None, help="folder of the runs (default: a new temporary folder)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the runs")
    parser.add_argument("--analyse", default=None, metavar="OUT_DIR", help="only analyse an earlier --out folder")
    parser.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md alone")
    args = parser.parse_args(argv)
    if args.analyse:
        out = Path(args.analyse).resolve()
        settings = json.loads((out / "settings.json").read_text(encoding="utf-8"))
        args.duration_s = settings["duration_s"]
        args.devices_per_process = settings["devices_per_process"]
        points, sweep, ladder = (parse_points(settings[k]) for k in ("points", "sweep", "ladder"))
        variants = parse_points(settings.get("variants", ""))
    else:
        points_text = args.points if args.points is not None else (QUICK_POINTS if args.quick else DEFAULT_POINTS)
        sweep_text = args.sweep if args.sweep is not None else ("" if args.quick else DEFAULT_SWEEP)
        ladder_text = args.ladder if args.ladder is not None else ("" if args.quick else DEFAULT_LADDER)
        if args.duration_s is None:
            args.duration_s = QUICK_DURATION_S if args.quick else DEFAULT_DURATION_S
        points, sweep, ladder = parse_points(points_text), parse_points(sweep_text), parse_points(ladder_text)
        variants_text = args.variants if args.variants is not None else ("" if args.quick else DEFAULT_VARIANTS)
        variants = parse_points(variants_text)
        out = Path(args.out).resolve() if args.out else Path(tempfile.mkdtemp(prefix="pvq-scale-"))
        out.mkdir(parents=True, exist_ok=True)
        given = list(argv if argv is not None else sys.argv[1:])
        for option in ("--out", "--notes"):        # local files: not settings of the benchmark
            if option in given:
                index = given.index(option)
                del given[index:index + 2]
        given = [g for g in given if g != "--no-write"]
        settings = {"argv": " ".join(given) or "(defaults)", "date": datetime.date.today().isoformat(),
                    "points": points_text, "sweep": sweep_text, "ladder": ladder_text, "variants": variants_text,
                    "duration_s": args.duration_s,
                    "devices_per_process": args.devices_per_process, "machine": machine_info()}
        (out / "settings.json").write_text(json.dumps(settings, indent=2), encoding="utf-8")
    if args.notes:
        settings["notes_md"] = Path(args.notes).read_text(encoding="utf-8").strip()
    print(f"bench_scale: runs in {out}", flush=True)
    t_start = time.monotonic()
    rows = [_measure_and_row(p, out / p.slug, args) for p in points]
    sweep_rows = [_measure_and_row(p, out / p.slug, args) for p in sweep
                  if not args.analyse or (out / p.slug / "measure.json").exists()]
    def climb(ladder_points: Sequence[Point]) -> list[dict[str, Any]]:
        climbed = []
        for point in ladder_points:
            if args.analyse:                   # every point that was run
                if (out / point.slug / "measure.json").exists():
                    climbed.append(_measure_and_row(point, out / point.slug, args))
                continue
            climbed.append(_measure_and_row(point, out / point.slug, args))
            if not climbed[-1]["holds"]:
                break
        return climbed

    ladder_rows = climb(ladder)
    variant_rows = [_measure_and_row(p, out / p.slug, args) for p in variants      # every one, unlike the ladder
                    if not args.analyse or (out / p.slug / "measure.json").exists()]
    if not args.analyse:
        settings["bench_wall_s"] = time.monotonic() - t_start
    (out / "settings.json").write_text(json.dumps({k: v for k, v in settings.items() if k != "notes_md"}, indent=2),
                                       encoding="utf-8")
    everything = rows + sweep_rows + ladder_rows + variant_rows
    print(deadline_table(everything))
    print()
    print(resource_table(everything))
    for row in everything:
        print(f"\n{row['label']}:\n{process_table(row)}")
        if not row["holds"]:
            print(f"why: {diagnosis(row, int(settings['machine']['cores']))}")
    if not args.no_write:
        write_section(section(rows, ladder_rows, sweep_rows, variant_rows, settings), SECTION_START, SECTION_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
