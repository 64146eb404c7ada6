#!/usr/bin/env python
"""Attacks tried, refused and detected (issue 16): ``pvq experiment attacks`` on a scenario, as a table.

Run from the repository root::

    .venv/bin/python benchmarks/bench_attacks.py                 # every attack on variable_load
    .venv/bin/python benchmarks/bench_attacks.py --no-write      # prints only

Runs the experiment into a temporary folder and writes its table, with date and machine, between
``<!-- attacks:start -->`` and ``<!-- attacks:end -->`` of benchmarks/RESULTS.md. "refused" is a security
event of a refusal kind; "changed" means a dispatch's Qcmd moved by more than 2 kvar against the unattacked run
or the losses by more than 1 %.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
from benchlib import load_average, machine_brief, publish  # noqa: E402

SECTION_START = "<!-- attacks:start -->"
SECTION_END = "<!-- attacks:end -->"
#: said under the table: what authentication cannot do against a delay
DELAY_NOTE = (" A delay holds genuine samples back: no tag refuses it, and it changes the grid with authentication "
              "too; the lag of the held samples behind the other inputs' (`telemetry_delayed`) is what reports it.")
REFUSALS = ("telemetry_refused", "command_refused", "setpoint_refused", "breaker_refused", "clock_refused")


def changed(record: dict) -> bool:
    q = record.get("max_qcmd_change_mvar") or 0.0
    losses = abs(record.get("losses_vs_baseline_pct") or 0.0)
    return q > 2e-3 or losses > 1.0


def report(doc: dict, scenario: str) -> str:
    machine = machine_brief()
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [SECTION_START, "## Attacks tried, refused, detected (issue 16)", "",
             f"{when}, {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, load average {load_average()}; "
             f"`benchmarks/bench_attacks.py`: `pvq experiment attacks {scenario}` (real time, every attack from "
             f"0.2 s to the end). Unattacked run: losses {doc['baseline']['energy_losses_kwh']:.5f} kWh, "
             f"security events {(doc['baseline'].get('security_events') or {}).get('total', 0)}.", "",
             "| attack | target | authentication | refused | detected | detect s | events | changed the grid | "
             "max Qcmd change Mvar | losses vs unattacked % |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in doc["records"]:
        refused = sum(r["event_kinds"].get(k, 0) for k in REFUSALS)
        detect = "-" if r["detect_s"] is None else f"{r['detect_s']:.2f}"
        q = "-" if r["max_qcmd_change_mvar"] is None else f"{r['max_qcmd_change_mvar']:.3f}"
        loss = "-" if r["losses_vs_baseline_pct"] is None else f"{r['losses_vs_baseline_pct']:+.2f}"
        lines.append(f"| {r['attack']} | {r['target'] or '-'} | {'on' if r['authenticated'] else 'off'} | "
                     f"{refused} | {'yes' if r['detected'] else 'no'} | {detect} | {r['events']} | "
                     f"{'yes' if changed(r) else 'no'} | {q} | {loss} |")
    on = [r for r in doc["records"] if r["authenticated"]]
    off = [r for r in doc["records"] if not r["authenticated"]]
    lines += ["", f"With authentication {sum(r['detected'] for r in on)} of {len(on)} attacks were detected and "
                  f"{sum(changed(r) for r in on)} changed the grid; without, {sum(r['detected'] for r in off)} of "
                  f"{len(off)} were detected and {sum(changed(r) for r in off)} changed it." + DELAY_NOTE,
              SECTION_END, ""]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="variable_load")
    parser.add_argument("--attacks", default=None, help="attacks to run (default: all)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave RESULTS.md alone")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="pvq-attacks-") as tmp:
        out = Path(tmp) / "exp"
        argv = [str(ROOT / ".venv" / "bin" / "pvq"), "experiment", "attacks", args.scenario, "--out", str(out),
                "--no-plots"] + (["--attacks", args.attacks] if args.attacks else [])
        done = subprocess.run(argv, text=True, capture_output=True)
        if not (out / "experiment.json").exists():
            print(done.stderr[-4000:], file=sys.stderr)
            return 1
        doc = json.loads((out / "experiment.json").read_text())
    text = report(doc, args.scenario)
    publish(text, SECTION_START, SECTION_END, write=not args.no_write)
    return 0 if done.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
