"""What the benchmark scripts share: the machine they ran on, the load, per-call timing, and their section of
RESULTS.md.

Each script owns one section of ``benchmarks/RESULTS.md`` between ``<!-- name:start -->`` and
``<!-- name:end -->``; :func:`write_section` replaces it (or appends it) and leaves the others alone,
:func:`publish` prints it first. :func:`micro_benchmark_main` is the command line of a per-call benchmark.
Imported by the scripts as ``benchlib`` (they run from this folder: ``python benchmarks/<script>.py``).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Callable

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"


def package_version(dist: str) -> str:
    """The installed version of distribution ``dist`` (``"not installed"``)."""
    try:
        return importlib_metadata.version(dist)
    except importlib_metadata.PackageNotFoundError:
        return "not installed"


def cpu_model() -> str:
    """The CPU model from /proc/cpuinfo (``"unknown"``)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def machine_info() -> dict[str, str]:
    """The machine and the ROS/solver versions of a run (uname, CPU, cores, Python, rclpy, rmw, casadi, rosbags)."""
    uname = platform.uname()
    return {"uname": f"{uname.system} {uname.node} {uname.release} {uname.version} {uname.machine}",
            "cpu": cpu_model(), "cores": str(os.cpu_count()), "python": platform.python_version(),
            "rclpy": package_version("ros-rclpy"),
            "rmw": os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)")
            + f" {package_version('ros-rmw-fastrtps-cpp')}",
            "casadi": package_version("casadi"), "rosbags": package_version("rosbags")}


def machine_brief() -> dict[str, str]:
    """The machine only: short uname, CPU, cores, Python."""
    uname = platform.uname()
    return {"uname": f"{uname.system} {uname.release} {uname.machine}", "cpu": cpu_model(),
            "cores": str(os.cpu_count()), "python": platform.python_version()}


def load_average(*, all_three: bool = True) -> str:
    """The 1/5/15-minute load averages as ``"a / b / c"`` (or only the 1-minute one); ``"n/a"`` if unknown."""
    try:
        loads = os.getloadavg()
    except OSError:
        return "n/a"
    return " / ".join(f"{v:.1f}" for v in loads) if all_three else f"{loads[0]:.1f}"


def write_section(text: str, start: str, end: str, results: Path = RESULTS) -> None:
    """Put ``text`` (which begins with ``start`` and ends with ``end``) in place of that section of ``results``,
    or append it when the file has no such section yet."""
    current = results.read_text(encoding="utf-8") if results.exists() else "# Benchmark results\n"
    if start in current and end in current:
        before = current[:current.index(start)]
        after = current[current.index(end) + len(end):].lstrip("\n")
        current = before + text + ("\n" + after if after else "")
    else:
        current = current.rstrip("\n") + "\n\n" + text
    results.write_text(current, encoding="utf-8")
    print(f"wrote {results}")


def publish(text: str, start: str, end: str, *, write: bool) -> None:
    """Print a script's section and, with ``write``, put it into RESULTS.md (:func:`write_section`)."""
    print(text)
    if write:
        write_section(text, start, end)


def micro_benchmark_main(doc: str, measure: Callable[[int, int], Any], report: Callable[[Any, int, int], str],
                         start: str, end: str, *, default_n: int) -> int:
    """The command line of a per-call benchmark (``--n`` calls per round, ``--rounds``, ``--no-write``):
    ``report(measure(n, rounds), n, rounds)``, published; ``doc``'s first line is its description."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--n", type=int, default=default_n, help=f"calls per round (default {default_n})")
    parser.add_argument("--rounds", type=int, default=5, help="rounds (default 5)")
    parser.add_argument("--no-write", action="store_true", help="print only; leave RESULTS.md alone")
    args = parser.parse_args()
    publish(report(measure(args.n, args.rounds), args.n, args.rounds), start, end, write=not args.no_write)
    return 0


def per_call_us(function: Callable[[], Any], n: int, rounds: int) -> float:
    """Median over ``rounds`` of the wall time of ``n`` calls of ``function`` (after one warm-up call), per call,
    in microseconds."""
    function()
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(n):
            function()
        times.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(times)
