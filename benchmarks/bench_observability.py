#!/usr/bin/env python
"""What less than perfect knowledge costs (issue 20): ``pvq experiment observability`` on the thesis feeder and
on a SimBench window, lock-step, every device on DDS.

Run from the repository root::

    .venv/bin/python benchmarks/bench_observability.py --hours 24        # thesis + SimBench LV rural1, a day
    .venv/bin/python benchmarks/bench_observability.py --hours 1 --no-write

The thesis point is variable_load at metering 0 % (the substation only) and 50 %, and under ``meter_outage``.
The SimBench point is 1-LV-rural1--0-sw from 10:00 on 2016-06-21 at one-minute dispatch, metering 0, 20 and
50 % of its load buses: the unmetered loads' pseudo-measurements are their typical day (the generator's), the
meters' values the day's own. Each record is printed as the experiment writes it (losses against perfect,
voltage violation, estimation error). Results go between ``<!-- observability:start -->`` and
``<!-- observability:end -->`` of RESULTS.md.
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
SECTION_START = "<!-- observability:start -->"
SECTION_END = "<!-- observability:end -->"
LV = "1-LV-rural1--0-sw"
DOMAIN = 63


def pvq(*args: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([str(PVQ), *args], capture_output=True, text=True, timeout=timeout)


def experiment(scenario: str, metering: str, faults: str, out: Path) -> tuple[list[dict], float]:
    started = time.monotonic()
    args = ["experiment", "observability", scenario, "--metering", metering, "--out", str(out), "--domain-id",
            str(DOMAIN), "--no-plots"] + (["--faults", faults] if faults else [])
    done = pvq(*args, timeout=7200)
    if done.returncode not in (0, 1):
        raise RuntimeError(done.stderr[-3000:])
    return json.loads((out / "experiment.json").read_text())["records"], time.monotonic() - started


def cell(value, fmt: str) -> str:
    return format(value, fmt) if isinstance(value, (int, float)) and not isinstance(value, bool) else "-"


def rows(point: str, records: list[dict]) -> list[str]:
    return [f"| {point} | {r['knowledge']} | {r['fault']} | {r['meters']} | {cell(r.get('energy_loss_kwh'), '.6f')} | "
            f"{cell(r.get('loss_vs_perfect_pct'), '+.3f')} | {cell(r.get('voltage_violation_pu_s'), '.5f')} | "
            f"{cell(r.get('v_error_mean_pu'), '.5f')} | {cell(r.get('v_error_max_pu'), '.5f')} | "
            f"{cell(r.get('load_error_mean_mw'), '.5f')} | "
            f"{'failed' if r.get('failed') else 'degraded' if r.get('degraded') else 'ok'} |" for r in records]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=24.0, help="SimBench window length (default 24 h: a day)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave RESULTS.md alone")
    args = parser.parse_args()
    machine = machine_info()
    before = load_average()
    lines: list[str] = []
    walls = []
    with tempfile.TemporaryDirectory(prefix="pvq-bench-obs-") as tmp:
        folder = Path(tmp)
        records, wall = experiment("variable_load", "0,50", "meter_outage", folder / "thesis")
        lines += rows("thesis variable_load", records)
        walls.append(("thesis", wall, len(records)))
        scenario = folder / "lv.yaml"
        made = pvq("scenario", "generate", f"simbench:{LV}", "--start", "2016-06-21T10:00", "--duration",
                   str(args.hours * 3600.0), "--dispatch-period", "60", "--out", str(scenario), timeout=600)
        if made.returncode != 0:
            raise RuntimeError(made.stderr[-2000:])
        records, wall = experiment(str(scenario), "0,20,50", "", folder / "lv")
        lines += rows(f"{LV}, {args.hours:g} h at 60 s", records)
        walls.append((LV, wall, len(records)))
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    text = "\n".join([
        SECTION_START,
        "## Observability: what the dispatcher knows of the loads (issue 20)",
        "",
        f"`benchmarks/bench_observability.py`, {stamp}, {machine['cpu']}, {machine['cores']} cores; load average "
        f"before {before}, after {load_average()}. `pvq experiment observability`, lock-step (results do not "
        f"depend on the host's speed): `perfect` = every meter, `telemetry_L` = L % of the meters and the "
        f"case file's loads for the others, `se_L` = the same meters with the WLS estimator (`se_hold_L`: a lost "
        f"meter's last sample held). V error: each estimate against the last /grid/state solved before it (the one "
        f"its substation measurement came from); P error: each load bus's estimate against its physical draw.",
        "",
        "| point | knowledge | fault | meters | losses kWh | vs perfect % | V viol pu.s | V err mean pu | "
        "V err max pu | P err mean MW | result |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *lines,
        "",
        "Wall time: " + "; ".join(f"{name} {wall:.0f} s for {n} runs" for name, wall, n in walls) + ".",
        SECTION_END,
    ])
    publish(text, SECTION_START, SECTION_END, write=not args.no_write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
