#!/usr/bin/env python
"""Day-study benchmark (issue 17): SimBench grids over real days, every device on DDS, lock-step.

Run from the repository root::

    .venv/bin/python benchmarks/bench_day.py                        # the day, the week, the growth series
    .venv/bin/python benchmarks/bench_day.py --points day --hours 2 --no-write

Points:

* ``day``: 1-MV-rural--0-sw on 2016-06-21 at one-minute dispatch (1,440 OPF steps), ``pvq run --pace lockstep``;
  the issue's target is 60 s of wall time on this 2-core machine.
* ``week``: the same grid from 2016-06-20 for seven days at 15-minute dispatch (672 steps).
* ``growth``: the wall time per step as the grid grows (LV rural1, MV rural, MV semiurb, MV urban), one hour at
  one-minute dispatch each.

Each run is timed as a whole (``summary.json``'s ``wall_time_s``: start-up to the last message) and per step (the
clock's closing log line). The peer, in the same run of this script: pandapower's ``run_timeseries`` over the
same profile steps (power flow only, no control; ConstControl on loads and generators), per step. Both runs'
energy losses are printed side by side (pvq at Qcmd 0, ``dispatch.mode=zero``, is the like-for-like figure;
the OPF run's is lower). Results go between ``<!-- day:start -->`` and ``<!-- day:end -->`` of RESULTS.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import re
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

from benchlib import load_average, machine_info, publish

from pvq_nodes.core.scenario.from_simbench import SIMBENCH_DEVICES_PER_PROCESS

ROOT = Path(__file__).resolve().parents[1]
PVQ = Path(sys.executable).parent / "pvq"
SECTION_START = "<!-- day:start -->"
SECTION_END = "<!-- day:end -->"
CLOSING = re.compile(r"lock-step: (\d+) steps in ([\d.]+) s wall .*?phase wall time: devices mean ([\d.]+) ms max "
                     r"([\d.]+) ms, grid mean ([\d.]+) ms max ([\d.]+) ms")
MV = "1-MV-rural--0-sw"
GROWTH = ("1-LV-rural1--0-sw", "1-MV-rural--0-sw", "1-MV-semiurb--0-sw", "1-MV-urban--0-sw")
DOMAIN = 61


def pvq(*args: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([str(PVQ), *args], capture_output=True, text=True, timeout=timeout)


def pvq_run(code: str, start: str, duration_s: float, period_s: float, folder: Path, mode: str) -> dict:
    scenario = folder / f"{code}_{int(duration_s)}_{int(period_s)}.yaml"
    if not scenario.exists():
        made = pvq("scenario", "generate", f"simbench:{code}", "--start", start, "--duration", str(duration_s),
                   "--dispatch-period", str(period_s), "--out", str(scenario), timeout=600)
        if made.returncode != 0:
            raise RuntimeError(made.stderr[-2000:])
    out = folder / f"run_{scenario.stem}_{mode}"
    t0 = time.perf_counter()
    done = pvq("run", str(scenario), "--pace", "lockstep", "--set", f"dispatch.mode={mode}", "--out", str(out),
               "--domain-id", str(DOMAIN), "--no-plots", timeout=6 * 3600)
    wall_s = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(done.stdout[-2000:] + done.stderr[-2000:])
    summary = json.loads((out / "summary.json").read_text())
    clock_log = next((out / "logs").glob("scenario_clock*.log")).read_text()
    match = CLOSING.search(clock_log)
    steps, stepped_s = (int(match.group(1)), float(match.group(2))) if match else (0, float("nan"))
    return {"code": code, "mode": mode, "steps": steps, "stepped_s": stepped_s, "command_s": wall_s,
            "wall_time_s": summary["wall_time_s"], "energy_losses_kwh": summary["energy_losses_kwh"],
            "result": summary["result"],
            "device_ms": float(match.group(3)) if match else float("nan"),
            "grid_ms": float(match.group(5)) if match else float("nan"),
            "n_devices": len(summary.get("inverters", {})) + len(summary.get("meters", {}))}


def peer_run(code: str, start_label: str, n_rows: int) -> dict:
    """pandapower's run_timeseries over ``n_rows`` quarter-hours from the row labelled ``start_label``."""
    warnings.simplefilter("ignore")
    import pandapower as pp
    import pandapower.control as control
    import pandapower.timeseries as ts
    import simbench as sb
    from pandapower.timeseries.data_sources.frame_data import DFData

    net = sb.get_simbench_net(code)
    absolute = sb.get_absolute_values(net, profiles_instead_of_study_cases=True)
    row0 = list(net.profiles["load"]["time"]).index(start_label)
    rows = range(row0, row0 + n_rows)
    for (element, column), frame in absolute.items():
        if frame.shape[1] == 0 or element not in ("load", "sgen"):
            continue
        source = DFData(frame.loc[rows].reset_index(drop=True))
        control.ConstControl(net, element=element, variable=column, element_index=frame.columns,
                             data_source=source, profile_name=frame.columns)
    net.sgen["q_mvar"] = 0.0
    writer = ts.OutputWriter(net, output_path=None)
    writer.log_variable("res_line", "pl_mw")
    writer.log_variable("res_trafo", "pl_mw")
    t0 = time.perf_counter()
    ts.run_timeseries(net, time_steps=range(n_rows), verbose=False, calculate_voltage_angles=True)
    wall_s = time.perf_counter() - t0
    losses = writer.output["res_line.pl_mw"].sum(axis=1) + writer.output["res_trafo.pl_mw"].sum(axis=1)
    return {"steps": n_rows, "wall_s": wall_s, "energy_losses_kwh": float(losses.sum()) * 1e3 * 0.25}


def measure(points: list[str], hours: float) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="pvq_bench_day_") as tmp:
        folder = Path(tmp)
        if "day" in points:
            duration = hours * 3600.0
            n_rows = int(round(duration / 900.0))
            peer = peer_run(MV, "21.06.2016 00:00", n_rows)
            for mode in ("opf", "zero"):
                run = pvq_run(MV, "2016-06-21T00:00", duration, 60.0, folder, mode)
                rows.append({"point": f"{MV}, {hours:g} h at 60 s", **run, "peer": peer})
                print(rows[-1], flush=True)
        if "week" in points:
            peer = peer_run(MV, "20.06.2016 00:00", 7 * 96)
            run = pvq_run(MV, "2016-06-20T00:00", 7 * 86400.0, 900.0, folder, "opf")
            rows.append({"point": f"{MV}, a week at 900 s", **run, "peer": peer})
            print(rows[-1], flush=True)
        if "growth" in points:
            for code in GROWTH:
                peer = peer_run(code, "21.06.2016 12:00", 4)
                run = pvq_run(code, "2016-06-21T12:00", 3600.0, 60.0, folder, "opf")
                rows.append({"point": f"{code}, 1 h at 60 s", **run, "peer": peer})
                print(rows[-1], flush=True)
    return rows


def report(rows: list[dict], before: str) -> str:
    info = machine_info()
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [SECTION_START, "## Real days on SimBench grids (issue 17)", "",
             f"`benchmarks/bench_day.py`, {now}, {info['cpu']}, {info['cores']} cores; load average before "
             f"{before}, after {load_average()}. pvq: `pvq run --pace lockstep`, every device its own DDS node "
             f"(grouped at most {SIMBENCH_DEVICES_PER_PROCESS} to a process, in groups of balanced size); wall = "
             f"start-up to the last message. Peer: pandapower `run_timeseries` (power flow only) over the same "
             f"quarter-hour rows, in the same run of the script.", "",
             "| point | dispatch | devices | steps | pvq wall s | stepped s | ms / step (devices, grid phase) | "
             "peer steps | peer s | peer ms / step | losses pvq kWh | losses peer kWh | result |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        peer = r["peer"]
        per_step = 1e3 * r["stepped_s"] / r["steps"] if r["steps"] else float("nan")
        lines.append(f"| {r['point']} | {r['mode']} | {r['n_devices']} | {r['steps']} | {r['wall_time_s']:.1f} | "
                     f"{r['stepped_s']:.1f} | {per_step:.0f} ({r['device_ms']:.0f}, {r['grid_ms']:.0f}) | "
                     f"{peer['steps']} | {peer['wall_s']:.2f} | {1e3 * peer['wall_s'] / peer['steps']:.1f} | "
                     f"{r['energy_losses_kwh']:.3f} | {peer['energy_losses_kwh']:.3f} | {r['result']} |")
    lines += [""] + findings(rows) + ["", SECTION_END]
    return "\n".join(lines) + "\n"


def findings(rows: list[dict]) -> list[str]:
    """The day point's figures against the issue's target and the peer, as sentences."""
    day = {r["mode"]: r for r in rows if "24 h" in r["point"]}
    out = []
    if "opf" in day:
        r = day["opf"]
        peer_ms = 1e3 * r["peer"]["wall_s"] / r["peer"]["steps"]
        out.append(f"- The day at one-minute dispatch took {r['wall_time_s']:.0f} s of wall time, "
                   f"{r['wall_time_s'] / 60.0:.1f}x the issue's 60 s target; a step costs "
                   f"{1e3 * r['stepped_s'] / r['steps']:.0f} ms (every device on DDS, the OPF, the recorder), "
                   f"{1e3 * r['stepped_s'] / r['steps'] / peer_ms:.1f}x pandapower's power flow alone "
                   f"({peer_ms:.1f} ms; {r['steps']} of them would take {r['steps'] * peer_ms / 1e3:.0f} s).")
    if "opf" in day and "zero" in day:
        saved = 1.0 - day["opf"]["energy_losses_kwh"] / day["zero"]["energy_losses_kwh"]
        out.append(f"- The OPF (the plants' Q and the substation voltage) saved {100 * saved:.1f} % of the day's "
                   f"losses against Qcmd 0 with the substation at its setpoint "
                   f"({day['opf']['energy_losses_kwh']:.1f} against {day['zero']['energy_losses_kwh']:.1f} kWh).")
    if "zero" in day:
        r = day["zero"]
        diff = r["energy_losses_kwh"] / r["peer"]["energy_losses_kwh"] - 1.0
        out.append(f"- At Qcmd 0, pvq's day losses differ from pandapower's quarter-hour sum by {100 * diff:+.3f} % "
                   f"(pvq integrates its one-minute samples by the trapezoid rule; over the same samples the two "
                   f"agree exactly, tests/system/test_simbench_window.py).")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", default="day,week,growth", help="comma list of day, week, growth")
    parser.add_argument("--hours", type=float, default=24.0, help="length of the day point (default 24)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave RESULTS.md alone")
    args = parser.parse_args()
    before = load_average()
    rows = measure([p.strip() for p in args.points.split(",") if p.strip()], args.hours)
    publish(report(rows, before), SECTION_START, SECTION_END, write=not args.no_write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
