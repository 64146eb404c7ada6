#!/usr/bin/env python
"""Cost of the writer guard (issue 16): a process looking for other writers on the topics it owns or supervises.

Run from the repository root::

    .venv/bin/python benchmarks/bench_security_guard.py             # writes the "security-guard" section
    .venv/bin/python benchmarks/bench_security_guard.py --no-write  # prints only

A guard node (the dispatcher's place) guards 140 telemetry topics (100 inverters, 40 meters: the scale
benchmark's 1,000-bus point) written by a second participant in this process. Measured (median of ``--rounds``
rounds of ``--n`` calls): one look of the guard (``WriterGuard.look``, ``GUARD_BATCH`` topics), and, as the peer
in the same run, as many calls of the cheapest graph query rclpy has (``count_publishers``). The guard looks every
``GUARD_PERIOD_S``, so its share of a core is ``look / GUARD_PERIOD_S``. Results between ``<!-- security-guard:start -->`` and
``<!-- security-guard:end -->`` of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "pvq_nodes") not in sys.path:
    sys.path.insert(0, str(ROOT / "pvq_nodes"))

from benchlib import load_average, machine_brief, micro_benchmark_main, per_call_us  # noqa: E402

SECTION_START = "<!-- security-guard:start -->"
#: what the scale benchmark (bench_scale.py) measured of the dispatch cycle with this in place
SCALE_NOTE = "the scale benchmark, run with it in place since 2026-12-24, has the cycle figures (\"scale\")."
SECTION_END = "<!-- security-guard:end -->"
INVERTERS, METERS = 100, 40
DISCOVERY_TIMEOUT_S = 60.0


def measure(n: int, rounds: int) -> dict[str, float]:
    import rclpy
    from pvq_msgs.msg import InverterTelemetry, LoadMeterTelemetry
    from rclpy.context import Context
    from rclpy.node import Node

    from pvq_nodes.ros import topics
    from pvq_nodes.ros.qos import TELEMETRY_QOS
    from pvq_nodes.ros.security_events import GUARD_BATCH, GUARD_PERIOD_S, security_reporter

    domain = 150 + os.getpid() % 50
    contexts = [Context(), Context()]
    for context in contexts:
        rclpy.init(context=context, domain_id=domain)
    guard_node = Node("bench_guard", context=contexts[0])
    devices = Node("bench_devices", context=contexts[1])
    guarded = ([(topics.inverter_telemetry(b), InverterTelemetry) for b in range(INVERTERS)]
               + [(topics.meter_telemetry(b), LoadMeterTelemetry) for b in range(METERS)])
    writers = [devices.create_publisher(kind, topic, TELEMETRY_QOS) for topic, kind in guarded]
    reporter = security_reporter(guard_node)
    for topic, _ in guarded:
        reporter.guard(topic, ["bench_devices"])
    deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
    while any(guard_node.count_publishers(topic) < 1 for topic, _ in guarded):
        if time.monotonic() > deadline:
            raise SystemExit(f"the guard node did not discover the {len(writers)} writers in "
                             f"{DISCOVERY_TIMEOUT_S:g} s")
        time.sleep(0.05)
    guard = reporter._shared.guard                 # the process' guard (a benchmark may look inside)
    batch = [topic for topic, _ in guarded[:GUARD_BATCH]]

    def peer() -> None:
        for topic in batch:
            guard_node.count_publishers(topic)
    figures = {"look_ms": per_call_us(guard.look, n, rounds) / 1e3,
               "peer_ms": per_call_us(peer, n, rounds) / 1e3,
               "events": float(sum(reporter.book.counts().values())), "batch": float(GUARD_BATCH),
               "period_s": GUARD_PERIOD_S}
    for context in contexts:
        rclpy.try_shutdown(context=context)
    return figures


def report(figures: dict[str, float], n: int, rounds: int) -> str:
    machine = machine_brief()
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    share = figures["look_ms"] / 1e3 / figures["period_s"] * 100
    batch = int(figures["batch"])
    return "\n".join([
        SECTION_START,
        "## Writer guard: looking for other writers (issue 16)",
        "",
        f"{when}, {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, load average {load_average()}; "
        f"`benchmarks/bench_security_guard.py`, median of {rounds} rounds of {n} calls; {INVERTERS + METERS} "
        f"guarded topics, each with one writer of the expected node ({int(figures['events'])} events).",
        "",
        "| call | ms |",
        "| --- | --- |",
        f"| one look of the guard ({batch} topics: writers' infos, names checked) | {figures['look_ms']:.3f} |",
        f"| peer: {batch} `count_publishers` calls | {figures['peer_ms']:.3f} |",
        "",
        f"A look costs {figures['look_ms'] / figures['peer_ms']:.1f}x the cheapest graph query on the same topics. "
        f"A look every {figures['period_s']:g} s takes {share:.2f} % of one core, on a wall-time timer of its "
        f"own between the callbacks of the dispatch cycle, which it can hold up by one look at most; "
        f"{SCALE_NOTE}",
        SECTION_END,
        "",
    ])


def main() -> int:
    return micro_benchmark_main(__doc__, measure, report, SECTION_START, SECTION_END, default_n=200)


if __name__ == "__main__":
    sys.exit(main())
