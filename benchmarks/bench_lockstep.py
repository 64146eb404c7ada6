#!/usr/bin/env python
"""Lock-step benchmark (issue 15): how fast a lock-step run goes, and what its barrier costs per step.

Run from the repository root::

    .venv/bin/python benchmarks/bench_lockstep.py                 # 3 runs per point, writes RESULTS.md
    .venv/bin/python benchmarks/bench_lockstep.py --runs 1 --points thesis --no-write

Points: the thesis feeder (``variable_load``, 2 s) and a generated 1,000-bus feeder with 100 plants and 40 meters
in two device processes (2 s). Each run is a real ``pvq run --pace lockstep``; its figures come from the clock's
closing log line (steps, wall time, mean and max wall time of each phase). Beside them, a bare DDS round trip:
two rclpy processes with pvq's DDS profile echoing a reliable message, whose median is what one phase of the
barrier (a grant out, an answer back) could cost at best. Results go between ``<!-- lockstep:start -->`` and
``<!-- lockstep:end -->`` of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import datetime
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import load_average, machine_info, publish

ROOT = Path(__file__).resolve().parents[1]
PVQ = Path(sys.executable).parent / "pvq"
SECTION_START = "<!-- lockstep:start -->"
SECTION_END = "<!-- lockstep:end -->"
CLOSING = re.compile(r"lock-step: (\d+) steps in ([\d.]+) s wall .*?phase wall time: devices mean ([\d.]+) ms max "
                     r"([\d.]+) ms, grid mean ([\d.]+) ms max ([\d.]+) ms")
ROUND_TRIPS = 500
DOMAIN_BASE = 40


# ----- the bare round trip ---------------------------------------------------------------------------------
def echo_main(domain: int) -> int:
    """The echo side: every message on /bench/ping goes back on /bench/pong."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Int64

    from pvq_nodes.process.contract import use_pvq_profile
    use_pvq_profile()
    rclpy.init(domain_id=domain)
    node = rclpy.create_node("bench_echo")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Int64, "/bench/pong", qos)
    node.create_subscription(Int64, "/bench/ping", pub.publish, qos)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, Exception):      # noqa: BLE001 - SIGTERM ends the child
        pass
    return 0


def round_trip_ms(domain: int) -> list[float]:
    """``ROUND_TRIPS`` reliable ping -> pong round trips to an echo process, ms."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Int64

    from pvq_nodes.process.contract import use_pvq_profile
    use_pvq_profile()
    echo = subprocess.Popen([sys.executable, __file__, "--echo", str(domain)])
    rclpy.init(domain_id=domain)
    node = rclpy.create_node("bench_ping")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Int64, "/bench/ping", qos)
    got: list[int] = []
    node.create_subscription(Int64, "/bench/pong", lambda m: got.append(m.data), qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    samples = []
    try:
        deadline = time.monotonic() + 30
        while (pub.get_subscription_count() < 1 or node.count_publishers("/bench/pong") < 1) \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for k in range(ROUND_TRIPS + 20):
            t0 = time.perf_counter()
            pub.publish(Int64(data=k))
            while k not in got and time.perf_counter() - t0 < 2.0:
                executor.spin_once(timeout_sec=0.01)
            if k >= 20 and k in got:
                samples.append((time.perf_counter() - t0) * 1e3)
    finally:
        echo.terminate()
        echo.wait(10)
        node.destroy_node()
        rclpy.shutdown()
    return samples


# ----- the runs ----------------------------------------------------------------------------------------------
def thesis_scenario(folder: Path) -> str:
    return "variable_load"


def large_scenario(folder: Path) -> str:
    import yaml
    path = folder / "lockstep1000.yaml"
    done = subprocess.run([str(PVQ), "scenario", "generate", "synthetic:1000", "--plants", "count:100", "--meters",
                           "count:40", "--duration", "2", "--telemetry-period", "0.1", "--solver-period", "0.1",
                           "--dispatch-period", "0.5", "--out", str(path)], capture_output=True, text=True,
                          timeout=300)
    if done.returncode:
        raise SystemExit(f"pvq scenario generate failed: {done.stderr[-2000:]}")
    data = yaml.safe_load(path.read_text())
    data["processes"] = {"mode": "grouped", "devices_per_process": 70}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(path)


POINTS = {"thesis": ("thesis feeder, 6 buses, 2 plants + 3 meters, 9 processes", thesis_scenario),
          "1000": ("1,000 buses, 100 plants + 40 meters in 2 device processes", large_scenario)}


def one_run(scenario: str, out: Path, domain: int) -> dict[str, float]:
    done = subprocess.run([str(PVQ), "run", scenario, "--pace", "lockstep", "--out", str(out), "--no-plots",
                           "--domain-id", str(domain)], capture_output=True, text=True, timeout=1800)
    log_path = out / "logs" / "scenario_clock.log"
    log = log_path.read_text() if log_path.exists() else ""
    match = CLOSING.search(log)
    if done.returncode or match is None:
        raise SystemExit(f"run {out} failed ({done.returncode}): {done.stdout[-1500:]}\n{done.stderr[-2000:]}\n"
                         f"{log[-2000:]}")
    steps, wall = int(match.group(1)), float(match.group(2))
    return {"steps": steps, "wall_s": wall, "steps_per_s": steps / wall, "sim_per_wall": 2.0 / wall,
            "devices_ms": float(match.group(3)), "devices_max_ms": float(match.group(4)),
            "grid_ms": float(match.group(5)), "grid_max_ms": float(match.group(6)),
            "result": done.stdout.strip().splitlines()[-1] if done.stdout.strip() else "?"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--points", default="thesis,1000")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--echo", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo is not None:
        return echo_main(args.echo)
    points = [p.strip() for p in args.points.split(",") if p.strip()]
    unknown = [p for p in points if p not in POINTS]
    if unknown:
        parser.error(f"--points: unknown {unknown}; choose from {', '.join(POINTS)}")
    started = datetime.datetime.now(datetime.timezone.utc)
    load_before = load_average()
    rtt = sorted(round_trip_ms(DOMAIN_BASE + os.getpid() % 20))
    rtt_p50 = statistics.median(rtt)
    rtt_p99 = rtt[int(0.99 * (len(rtt) - 1))]
    print(f"bare DDS round trip: p50 {rtt_p50:.3f} ms, p99 {rtt_p99:.3f} ms ({len(rtt)} samples)")
    rows = []
    tmp = tempfile.mkdtemp(prefix="bench_lockstep_")          # kept: a failed run's folder is evidence
    print(f"runs in {tmp}")
    if True:
        for point in points:
            label, make = POINTS[point]
            scenario = make(Path(tmp))
            for k in range(args.runs):
                fig = one_run(scenario, Path(tmp) / f"{point}_{k}", DOMAIN_BASE + 20 + k)
                print(f"{label}, run {k + 1}: {fig['steps']} steps in {fig['wall_s']:.2f} s wall = "
                      f"{fig['steps_per_s']:.1f} steps/s, {fig['sim_per_wall']:.2f} sim s per wall s; phases "
                      f"devices {fig['devices_ms']:.2f} ms, grid {fig['grid_ms']:.2f} ms; {fig['result']}")
                rows.append((label, k + 1, fig))
    machine = machine_info()
    lines = [SECTION_START, "## Lock-step pacing (issue 15)", "",
             f"`benchmarks/bench_lockstep.py`, {started:%Y-%m-%d %H:%M} UTC, {machine.get('cpu', '?')}, "
             f"{machine.get('cores', '?')} cores; load average before {load_before}, after {load_average()}. "
             "Each run is `pvq run SCENARIO --pace lockstep` of 2 s of sim time; figures from the clock's closing "
             "log line. A phase is one grant out and every member's answer back (work and acknowledgement waits "
             "included).", "",
             f"Bare DDS round trip (reliable, pvq's DDS profile, two processes): p50 {rtt_p50:.3f} ms, "
             f"p99 {rtt_p99:.3f} ms.", "",
             "| point | run | steps | wall s | steps / wall s | sim s / wall s | device phase mean (max) ms | "
             "grid phase mean (max) ms | barrier per step / round trip |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label, k, fig in rows:
        ratio = (fig["devices_ms"] + fig["grid_ms"]) / rtt_p50
        lines.append(f"| {label} | {k} | {fig['steps']} | {fig['wall_s']:.2f} | {fig['steps_per_s']:.1f} | "
                     f"{fig['sim_per_wall']:.2f} | {fig['devices_ms']:.2f} ({fig['devices_max_ms']:.1f}) | "
                     f"{fig['grid_ms']:.2f} ({fig['grid_max_ms']:.1f}) | {ratio:.0f}x |")
    lines += ["", SECTION_END]
    text = "\n".join(lines) + "\n"
    publish(text, SECTION_START, SECTION_END, write=not args.no_write)
    return 0


if __name__ == "__main__":
    sys.exit(main())
