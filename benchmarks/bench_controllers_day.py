#!/usr/bin/env python
"""The controllers compared on a SimBench day (issue 18): ``pvq experiment controllers`` in lock-step.

Run from the repository root::

    .venv/bin/python benchmarks/bench_controllers_day.py                   # LV rural1, 21 June, a day at 60 s
    .venv/bin/python benchmarks/bench_controllers_day.py --hours 3 --no-write

The scenario is ``pvq scenario generate simbench:1-LV-rural1--0-sw`` from midnight of 2016-06-21 at one-minute
dispatch; each controller (``--controllers``) runs it without faults and under ``--faults`` (``loss30``: 30 %
of every link's messages lost). The figures are the experiment's own (``experiment.json``): energy losses,
voltage violation, utility Q, compute per dispatch, messages sent, and each run's wall time. Results go between
``<!-- controllers-day:start -->`` and ``<!-- controllers-day:end -->`` of RESULTS.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import load_average, machine_info, publish

PVQ = Path(sys.executable).parent / "pvq"
SECTION_START = "<!-- controllers-day:start -->"
SECTION_END = "<!-- controllers-day:end -->"
CODE = "1-LV-rural1--0-sw"
START = "2016-06-21T00:00"
DOMAIN = 62


def run(hours: float, controllers: str, faults: str, folder: Path) -> tuple[list[dict], float]:
    scenario = folder / "day.yaml"
    made = subprocess.run([str(PVQ), "scenario", "generate", f"simbench:{CODE}", "--start", START, "--duration",
                           str(int(hours * 3600)), "--dispatch-period", "60", "--out", str(scenario)],
                          capture_output=True, text=True, timeout=600)
    if made.returncode != 0:
        raise RuntimeError(made.stderr[-2000:])
    out = folder / "experiment"
    started = time.monotonic()
    done = subprocess.run([str(PVQ), "experiment", "controllers", str(scenario), "--controllers", controllers,
                           "--faults", faults, "--out", str(out), "--no-plots"], capture_output=True, text=True,
                          timeout=6 * 3600, env={**__import__("os").environ, "ROS_DOMAIN_ID": str(DOMAIN)})
    wall_s = time.monotonic() - started
    if not (out / "experiment.json").exists():
        raise RuntimeError(done.stderr[-3000:])
    records = json.loads((out / "experiment.json").read_text())["records"]
    for r in records:
        summary = Path(r["run_dir"]) / "summary.json"
        r["wall_s"] = json.loads(summary.read_text()).get("wall_time_s") if summary.exists() else None
    return records, wall_s


def cell(value, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def report(records: list[dict], hours: float, wall_s: float, before: str) -> str:
    info = machine_info()
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    base = {r["fault"]: r["energy_loss_kwh"] for r in records if r["controller"] == "opf"}
    lines = [SECTION_START, "## Controllers on a SimBench day (issue 18)", "",
             f"`benchmarks/bench_controllers_day.py`, {when}, {info.get('cpu', '?')}, {info.get('cores', '?')} "
             f"cores; load average before {before}, after {load_average()}. `pvq experiment controllers` on "
             f"`simbench:{CODE}` from {START} for {hours:g} h at one-minute dispatch, lock-step (the figures do not "
             f"depend on the host's speed; the wall times do). {len(records)} runs in {wall_s:.0f} s.", "",
             "| controller | fault | losses kWh | vs opf % | V viol pu.s | utility Q Mvarh | compute ms mean | "
             "messages | wall s | result |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        loss = r.get("energy_loss_kwh")
        ref = base.get(r["fault"])
        vs = (loss / ref - 1.0) * 100 if loss is not None and ref else None
        result = "failed" if r.get("failed") else "degraded" if r.get("degraded") else "ok"
        lines.append(f"| {r['controller']} | {r['fault']} | {cell(loss, '.4f')} | {cell(vs, '+.2f')} | "
                     f"{cell(r.get('voltage_violation_pu_s'), '.4f')} | {cell(r.get('utility_q_mvarh'), '.4f')} | "
                     f"{cell(r.get('solve_ms_mean'), '.2f')} | {cell(r.get('messages_sent'), ',d')} | "
                     f"{cell(r.get('wall_s'), '.0f')} | {result} |")
    lines += ["", "compute: the dispatcher's `solve_ms` per dispatch (the distributed controller's: its slowest "
                  "agent's per dispatch); messages: the Qcmds, curves, setpoints and agent messages in the bag.", ""]
    lines += findings(records, base) + [SECTION_END, ""]
    return "\n".join(lines)


def findings(records: list[dict], base: dict[str, float]) -> list[str]:
    """A line per fault: how far each controller's losses are from the OPF's, and who violated the band."""
    out = []
    for fault, ref in base.items():
        rows = [r for r in records if r["fault"] == fault and r["controller"] != "opf"
                and r.get("energy_loss_kwh") is not None]
        parts = [f"{r['controller']} {(r['energy_loss_kwh'] / ref - 1.0) * 100:+.2f} %" for r in rows]
        violating = [f"{r['controller']} ({r['voltage_violation_pu_s']:.2f} pu.s)" for r in rows
                     if (r.get("voltage_violation_pu_s") or 0.0) > 0.0]
        out.append(f"- {fault}: against the OPF's {ref:.4f} kWh, " + ", ".join(parts) + "; outside 0.95-1.05 pu: "
                   + (", ".join(violating) if violating else "none") + ".")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=24.0, help="length of the window from midnight [24]")
    parser.add_argument("--controllers", default="opf,lindistflow,distributed,volt_var_opt,zero,volt_var")
    parser.add_argument("--faults", default="loss30", help="fault presets besides none [loss30]")
    parser.add_argument("--no-write", action="store_true", help="print only; do not touch RESULTS.md")
    args = parser.parse_args()
    before = load_average()
    with tempfile.TemporaryDirectory(prefix="pvq-ctl-day-") as tmp:
        records, wall_s = run(args.hours, args.controllers, args.faults, Path(tmp))
    publish(report(records, args.hours, wall_s, before), SECTION_START, SECTION_END, write=not args.no_write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
