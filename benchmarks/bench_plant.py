"""Real-time factor of the plant models: simulated seconds per wall-clock second, on one core.

    cd /work/main && .venv/bin/python benchmarks/bench_plant.py [--seconds S] [--json] [--write-results]

Cases: one detailed inverter at ``dt_s`` 0.01 and 0.1 s (constant and changing irradiance), and 100 reduced
inverters as :class:`ReducedPlant` objects and as one :class:`ReducedPlantBank`. ``--write-results`` replaces
the section between ``<!-- plant:start -->`` and ``<!-- plant:end -->`` of ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "pvq_nodes"))

from pvq_nodes.core.inverter_model import DetailedPlant  # noqa: E402
from pvq_nodes.core.inverter_reduced import ReducedPlant, ReducedPlantBank  # noqa: E402
from pvq_nodes.core.pv_array import thesis_array  # noqa: E402

RESULTS = ROOT / "benchmarks" / "RESULTS.md"
START, END = "<!-- plant:start -->", "<!-- plant:end -->"
DETAILED_TARGET, REDUCED_TARGET = 5.0, 10.0


def _irradiance(k: int, varying: bool) -> float:
    return 800.0 + 150.0 * ((k * 37) % 11) / 10.0 if varying else 1000.0


class Timer:
    """Wall-clock and process CPU time of a block."""

    def __enter__(self) -> "Timer":
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall_s = time.perf_counter() - self._wall
        self.cpu_s = time.process_time() - self._cpu


def bench_detailed(seconds: float, dt_s: float, varying: bool) -> Timer:
    plant = DetailedPlant()
    plant.initialize(irradiance_w_m2=1000.0, temperature_c=25.0, v_pcc_pu=1.0, q_cmd_mvar=0.0)
    n = int(round(seconds / dt_s))
    with Timer() as timer:
        for k in range(n):
            plant.step(dt_s, irradiance_w_m2=_irradiance(k, varying), temperature_c=25.0, v_pcc_pu=1.0,
                       q_cmd_mvar=0.1 if (k // 10) % 2 else -0.1)
    return timer


def bench_reduced_objects(seconds: float, dt_s: float, count: int = 100) -> Timer:
    array = thesis_array()
    plants = [ReducedPlant(array=array) for _ in range(count)]
    n = int(round(seconds / dt_s))
    with Timer() as timer:
        for k in range(n):
            g = _irradiance(k, True)
            for j, plant in enumerate(plants):
                plant.step(dt_s, irradiance_w_m2=g - j, temperature_c=25.0 + 0.1 * j, v_pcc_pu=1.0,
                           q_cmd_mvar=0.1 if (k // 10) % 2 else -0.1)
    return timer


def bench_reduced_bank(seconds: float, dt_s: float, count: int = 100) -> Timer:
    import numpy as np
    bank = ReducedPlantBank(count)
    offsets = np.arange(count, dtype=float)
    n = int(round(seconds / dt_s))
    with Timer() as timer:
        for k in range(n):
            bank.step(dt_s, irradiance_w_m2=_irradiance(k, True) - offsets, temperature_c=25.0 + 0.1 * offsets,
                      v_pcc_pu=1.0, q_cmd_mvar=0.1 if (k // 10) % 2 else -0.1)
    return timer


def _row(case: str, dt_s: float, irradiance: str, simulated_s: float, timer: Timer, target: float) -> dict:
    return {"case": case, "dt_s": dt_s, "irradiance": irradiance, "simulated_s": simulated_s,
            "rtf_wall": simulated_s / timer.wall_s, "rtf_cpu": simulated_s / timer.cpu_s, "target": target}


def run(seconds: float) -> list[dict]:
    rows = []
    for dt_s in (0.01, 0.1):
        for varying in (False, True):
            rows.append(_row("1 detailed", dt_s, "changes every call" if varying else "constant", seconds,
                             bench_detailed(seconds, dt_s, varying), DETAILED_TARGET))
    for dt_s in (0.1, 0.01):
        sim = max(seconds, 20 * dt_s)
        rows.append(_row("100 reduced (objects)", dt_s, "changes every call", sim,
                         bench_reduced_objects(sim, dt_s), REDUCED_TARGET))
        rows.append(_row("100 reduced (bank)", dt_s, "changes every call", 10 * sim,
                         bench_reduced_bank(10 * sim, dt_s), REDUCED_TARGET))
    return rows


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}, {platform.system()}"


def markdown(rows: list[dict], seconds: float) -> str:
    lines = [START, "## Plant models", "",
             f"`benchmarks/bench_plant.py --seconds {seconds:g}`, {datetime.date.today().isoformat()}, "
             f"{machine()}; pinned to one core; load average {os.getloadavg()[0]:.1f} at the end. "
             "RTF = simulated s / elapsed s, on the wall clock and on the process's CPU time (the CPU figure "
             "is what one dedicated core gives; the wall figure drops when other jobs share the core).", "",
             "| case | dt_s per call | irradiance | RTF (wall) | RTF (CPU) | target |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        ok = "ok" if r["rtf_cpu"] >= r["target"] else "MISSED"
        lines.append(f"| {r['case']} | {r['dt_s']:g} | {r['irradiance']} | {r['rtf_wall']:.1f} | "
                     f"{r['rtf_cpu']:.1f} | >= {r['target']:g} ({ok}) |")
    lines += ["", "The detailed model advances internally at 100 us whatever `dt_s` is; a changing irradiance "
              "rebuilds the array's I-V table (pvlib, about 0.2 ms) once per call.", END]
    return "\n".join(lines)


def write_results(section: str) -> None:
    text = RESULTS.read_text() if RESULTS.exists() else "# Benchmark results\n"
    if START in text and END in text:
        head, rest = text.split(START, 1)
        _, tail = rest.split(END, 1)
        text = head + section + tail
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    RESULTS.write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per case (default 5)")
    parser.add_argument("--json", action="store_true", help="print JSON rows")
    parser.add_argument("--write-results", action="store_true", help="update benchmarks/RESULTS.md")
    args = parser.parse_args(argv)
    if not (args.seconds > 0.0):
        parser.error(f"--seconds {args.seconds!r} must be > 0")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    thesis_array().mpp_table()          # build shared tables outside the timed loops
    rows = run(args.seconds)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for r in rows:
            print(f"{r['case']:24s} dt {r['dt_s']:5g} s  {r['irradiance']:20s} RTF wall {r['rtf_wall']:7.1f}"
                  f"  cpu {r['rtf_cpu']:7.1f}  (target >= {r['target']:g})")
    section = markdown(rows, args.seconds)
    if args.write_results:
        write_results(section)
        print(f"wrote {RESULTS.relative_to(ROOT)}")
    return 0 if all(r["rtf_cpu"] >= r["target"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
