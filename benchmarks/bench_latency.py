#!/usr/bin/env python
"""Latency benchmark (issue 3): dispatch cycle and inverter command latency of a real multi-process run.

Run from the repository root::

    .venv/bin/python benchmarks/bench_latency.py                      # 2 x 3 runs of 30 s variable_load, writes RESULTS.md
    .venv/bin/python benchmarks/bench_latency.py --duration-s 10 --runs 1 --cpu-latency-us none --no-write
    .venv/bin/python benchmarks/bench_latency.py --analyse OUT_DIR    # the figures of an earlier run, again

It runs a thesis-feeder scenario through the real launcher, beside bare rclpy ping pairs, and reports p50 / p99 /
max of the dispatch cycle, newest input -> last Qcmd, the inverter command latency, Qcmd at the recorder, the
pings and the OPF solve, into ``benchmarks/RESULTS.md`` between ``<!-- latency:start -->`` and
``<!-- latency:end -->``. What each figure means and how it is measured: docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence
from benchlib import load_average, machine_info, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "pvq_nodes") not in sys.path:
    sys.path.insert(0, str(ROOT / "pvq_nodes"))

RESULTS = ROOT / "benchmarks" / "RESULTS.md"
SECTION_START = "<!-- latency:start -->"
SECTION_END = "<!-- latency:end -->"
TARGET_P99_MS = 10.0
PING_TOPIC = "/bench/ping"
PING_SAMPLES_FILE = "ping_samples_{index}.jsonl"
DEFAULT_PING_PERIODS = "0.25,0.005"
#: Configurations measured by default: without a CPU latency limit, and with 0 held (the thesis scenarios' own).
DEFAULT_CPU_LATENCY_US = "none,0"
DEFAULT_RUNS = 3
PING_SETTINGS_FILE = "bench_settings.json"
PING_MATCH_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
NS_PER_MS = 1e6


# ----- the bare rclpy ping (run as child processes of this script) ------------------------------------------
def ping_main(role: str, period_s: float, max_s: float, out_path: Path | None) -> int:
    """One side of the ping: ``publisher`` (timer on the steady clock) or ``subscriber`` (logs samples)."""
    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.node import Node

    from pvq_msgs.msg import ReactivePowerCommand
    from pvq_nodes.ros.qos import COMMAND_QOS

    rclpy.init()
    node = Node(f"bench_ping_{role}")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + max_s
    sink = out_path.open("a", encoding="utf-8") if out_path is not None else None
    state = {"sequence": 0}
    if role == "publisher":
        publisher = node.create_publisher(ReactivePowerCommand, PING_TOPIC, COMMAND_QOS)

        def on_timer() -> None:
            if publisher.get_subscription_count() < 1:
                return  # as a real link: only once matched
            state["sequence"] += 1
            msg = ReactivePowerCommand(target_bus=1, q_mvar=0.1, sequence=state["sequence"], valid_for_s=1.0)
            publisher.publish(msg)

        node.create_timer(period_s, on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
    else:
        def on_message(msg: Any, info: dict) -> None:
            callback_ns = time.time_ns()
            sink.write(json.dumps({"sequence": int(msg.sequence), "source_ns": int(info["source_timestamp"]),
                                   "received_ns": int(info["received_timestamp"]),
                                   "callback_ns": callback_ns}) + "\n")
            sink.flush()

        node.create_subscription(ReactivePowerCommand, PING_TOPIC, on_message, COMMAND_QOS)
    try:
        while rclpy.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if sink is not None:
            sink.close()
        executor.shutdown(timeout_sec=0)
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


class PingPair:
    """The two ping processes, started in their own ROS domain and always stopped (by their own pid)."""

    def __init__(self, out_dir: Path, index: int, domain_id: int, period_s: float, max_s: float) -> None:
        from pvq_nodes.process.contract import launch_environment

        self.samples_path = out_dir / PING_SAMPLES_FILE.format(index=index)
        env = launch_environment(domain_id)  # the DDS settings of the run's nodes
        self._logs: list[Any] = []
        self._procs: list[subprocess.Popen] = []
        for role in ("subscriber", "publisher"):
            log = (out_dir / f"ping_{index}_{role}.log").open("wb")
            self._logs.append(log)
            argv = [sys.executable, str(Path(__file__).resolve()), "--ping-role", role,
                    "--ping-period-s", repr(period_s), "--ping-max-s", repr(max_s)]
            if role == "subscriber":
                argv += ["--ping-out", str(self.samples_path)]
            self._procs.append(subprocess.Popen(argv, env=env, cwd=str(ROOT), stdout=log, stderr=log,
                                                stdin=subprocess.DEVNULL))

    def wait_for_samples(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.samples_path.exists() and self.samples_path.stat().st_size > 0:
                return True
            if any(p.poll() is not None for p in self._procs):
                return False
            time.sleep(0.1)
        return False

    def stop(self) -> None:
        for proc in reversed(self._procs):
            for send in (lambda: proc.send_signal(signal.SIGINT), proc.terminate, proc.kill):
                if proc.poll() is not None:
                    break
                send()
                try:
                    proc.wait(timeout=STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    continue
        for log in self._logs:
            log.close()


def read_ping_samples(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut by the stop
    return rows


# ----- statistics -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Stat:
    """p50 / p99 / max (ms) of ``n`` samples (linear-interpolated percentiles)."""

    n: int
    p50_ms: float
    p99_ms: float
    max_ms: float

    @staticmethod
    def of(values_ms: Sequence[float]) -> Stat:
        import numpy as np

        finite = np.array([v for v in values_ms if math.isfinite(v)], dtype=float)
        if finite.size == 0:
            return Stat(0, math.nan, math.nan, math.nan)
        return Stat(int(finite.size), float(np.percentile(finite, 50)), float(np.percentile(finite, 99)),
                    float(finite.max()))


@dataclass(frozen=True)
class Row:
    name: str
    measured: str
    stat: Stat
    target: bool  # the p99 <= 10 ms target applies to this row


# ----- the bag ----------------------------------------------------------------------------------------------
def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def analyse_bag(bag_dir: Path, plant_buses: Sequence[int], load_buses: Sequence[int]) -> dict[str, Any]:
    """Every latency figure the bag holds (see the module docstring); raw samples in ms."""
    from pvq_nodes.ros import topics
    from pvq_nodes.ros.bag import EmbeddedReader, embedded_typestore, read_bag_info, scan_mcap

    info = read_bag_info(bag_dir)
    files = [bag_dir / name for name in info.files]
    scans = [scan_mcap(path, collect=True) for path in files]
    reader = EmbeddedReader(embedded_typestore(c for s in scans for c in s.channels.values()))
    by_topic: dict[str, list[tuple[int, int, Any]]] = {}
    for scan in scans:
        for message in scan.messages:
            channel = scan.channels[message.channel_id]
            by_topic.setdefault(channel.topic, []).append(
                (message.log_time_ns, message.publish_time_ns, (channel.msgtype, message.data)))
    for rows in by_topic.values():
        rows.sort(key=lambda row: row[0])

    def decoded(topic: str) -> list[tuple[int, int, Any]]:
        return [(log, pub, reader.deserialize(data, msgtype)) for log, pub, (msgtype, data) in by_topic.get(topic, [])]

    has_source_stamps = any(pub != log for rows in by_topic.values() for log, pub, _ in rows)
    statuses = decoded(topics.DISPATCHER_STATUS)
    commands = {bus: decoded(topics.inverter_command(bus)) for bus in plant_buses}
    telemetry = {bus: decoded(topics.inverter_telemetry(bus)) for bus in plant_buses}
    meters = {bus: decoded(topics.meter_telemetry(bus)) for bus in load_buses}

    cycle_ms = [float(m.cycle_ms) for _, _, m in statuses]
    solve_ms = [float(m.solve_ms) for _, _, m in statuses]

    # inverter command latency: one sample per accepted command (the value repeats until the next one)
    latency_ms: list[float] = []
    for bus, rows in telemetry.items():
        previous = None
        for _, _, m in rows:
            value = float(getattr(m, "command_latency_ms", math.nan))
            if not math.isfinite(value) or value <= 0:
                previous = None
                continue
            if value != previous:
                latency_ms.append(value)
            previous = value
    recorder_cmd_ms = [(log - pub) / NS_PER_MS for rows in commands.values() for log, pub, _ in rows]

    # newest input used by each dispatch -> its last Qcmd published
    def by_stamp(rows: list[tuple[int, int, Any]]) -> dict[int, tuple[int, int]]:
        return {round(_stamp_ns(m.header.stamp) / 1000): (log, pub) for log, pub, m in rows}

    inverter_index = {bus: by_stamp(rows) for bus, rows in telemetry.items()}
    meter_index = {bus: by_stamp(rows) for bus, rows in meters.items()}
    last_cmd_pub: dict[int, int] = {}
    issue_ns: dict[int, int] = {}
    for rows in commands.values():
        for _, pub, m in rows:
            dispatch = int(m.dispatch_id)
            last_cmd_pub[dispatch] = max(pub, last_cmd_pub.get(dispatch, 0))
            issue_ns[dispatch] = _stamp_ns(m.issue_time)
    from_published_ms: list[float] = []
    from_received_ms: list[float] = []
    unmatched = 0
    for _, _, status in statuses:
        dispatch = int(status.dispatch_id)
        if dispatch not in last_cmd_pub:
            continue
        used: list[tuple[int, int]] = []
        for index, buses, ages in ((inverter_index, status.inverter_bus, status.inverter_input_age_s),
                                   (meter_index, status.load_bus, status.load_input_age_s)):
            for bus, age_s in zip(buses, ages):
                if age_s < 0 or int(bus) not in index:
                    continue
                key = round((issue_ns[dispatch] - age_s * 1e9) / 1000)
                found = index[int(bus)].get(key) or index[int(bus)].get(key - 1) or index[int(bus)].get(key + 1)
                if found is None:
                    unmatched += 1
                else:
                    used.append(found)
        if used:
            from_published_ms.append((last_cmd_pub[dispatch] - max(pub for _, pub in used)) / NS_PER_MS)
            from_received_ms.append((last_cmd_pub[dispatch] - max(log for log, _ in used)) / NS_PER_MS)
    return {
        "bag": str(bag_dir), "recovered": info.recovery, "dispatches": len(statuses),
        "has_source_stamps": has_source_stamps,
        "cycle_ms": cycle_ms, "solve_ms": solve_ms, "command_latency_ms": latency_ms, "recorder_cmd_ms": recorder_cmd_ms,
        "input_published_to_qcmd_ms": from_published_ms, "input_received_to_qcmd_ms": from_received_ms,
        "inputs_unmatched": unmatched,
        "commands": sum(len(rows) for rows in commands.values()),
        "first_cmd_pub_ns": min((pub for rows in commands.values() for _, pub, _ in rows), default=0),
        "last_cmd_pub_ns": max((pub for rows in commands.values() for _, pub, _ in rows), default=0),
    }


def build_rows(figures: dict[str, Any], pings: Sequence[tuple[float, list[dict]]]) -> tuple[list[Row], dict[str, Any]]:
    """The table's rows and the notes (ratios, where the command latency came from)."""
    notes: dict[str, Any] = {"ratios": []}
    rows = [Row("dispatch cycle", "DispatcherStatus.cycle_ms: tick callback start -> last command published "
                                  "(dispatcher's perf_counter)", Stat.of(figures["cycle_ms"]), True),
            Row("of which OPF solve", "DispatcherStatus.solve_ms (IPOPT)", Stat.of(figures["solve_ms"]), False)]
    if figures["has_source_stamps"]:
        rows.append(Row("newest input published -> last Qcmd published",
                        "DDS source timestamps of the newest input the dispatch used and of its last Qcmd",
                        Stat.of(figures["input_published_to_qcmd_ms"]), False))
        rows.append(Row("newest input received -> last Qcmd published",
                        "the recorder's receive time of that input (stand-in for the dispatcher's) -> Qcmd "
                        "source timestamp", Stat.of(figures["input_received_to_qcmd_ms"]), False))
    command = Stat.of(figures["command_latency_ms"])
    if command.n:
        command_row = Row("inverter command latency", "InverterTelemetry.command_latency_ms: inverter callback "
                                                      "wall time - command's DDS source timestamp", command, True)
        notes["command_source"] = "inverter"
    elif figures["has_source_stamps"]:
        command_row = Row("inverter command latency (fallback)", "command_latency_ms not filled: the recorder's "
                          "receive time - DDS source timestamp of each q_cmd", Stat.of(figures["recorder_cmd_ms"]),
                          True)
        notes["command_source"] = "recorder fallback"
    else:
        command_row = None
        notes["command_source"] = "none"
    if command_row is not None:
        rows.append(command_row)
    if figures["has_source_stamps"] and notes["command_source"] == "inverter":
        rows.append(Row("Qcmd at the recorder", "recorder's DDS receive time - source timestamp of each q_cmd",
                        Stat.of(figures["recorder_cmd_ms"]), False))
    lo, hi = figures["first_cmd_pub_ns"], figures["last_cmd_pub_ns"]
    notes["ping_samples_total"] = sum(len(samples) for _, samples in pings)
    for period_s, samples in pings:
        window = [p for p in samples if lo <= p["source_ns"] <= hi] if lo and hi else samples
        ping_cb = Stat.of([(p["callback_ns"] - p["source_ns"]) / NS_PER_MS for p in window])
        ping_dds = Stat.of([(p["received_ns"] - p["source_ns"]) / NS_PER_MS for p in window])
        rows.append(Row(f"bare rclpy ping every {period_s:g} s (callback)", "callback wall time - DDS source "
                        "timestamp, same type and QoS, two processes, single-threaded executor", ping_cb, False))
        rows.append(Row(f"bare rclpy ping every {period_s:g} s (DDS reception)",
                        "DDS reception timestamp - source timestamp", ping_dds, False))
        if command_row is not None and ping_cb.n and ping_cb.p50_ms > 0 and ping_cb.p99_ms > 0:
            notes["ratios"].append((period_s, command_row.stat.p50_ms / ping_cb.p50_ms,
                                    command_row.stat.p99_ms / ping_cb.p99_ms))
    return rows, notes


# ----- output -----------------------------------------------------------------------------------------------
def _fmt(value: float) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.2f}"


def _verdict(row: Row) -> str:
    if not row.target:
        return ""
    if row.stat.n == 0:
        return "no data"
    return "ok" if row.stat.p99_ms <= TARGET_P99_MS else "MISSED"


def table(rows: Sequence[Row]) -> str:
    lines = ["| latency | n | p50 ms | p99 ms | max ms | p99 <= 10 ms |", "|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row.name} | {row.stat.n} | {_fmt(row.stat.p50_ms)} | {_fmt(row.stat.p99_ms)} | "
                     f"{_fmt(row.stat.max_ms)} | {_verdict(row)} |")
    return "\n".join(lines)


@dataclass
class RunFigures:
    """One run of one configuration, analysed."""

    config: str              # the configuration's label
    index: int               # 1, 2, ... within the configuration
    result: str
    load_end: str
    rows: list[Row]
    notes: dict[str, Any]
    figures: dict[str, Any]

    def stat(self, name_start: str) -> Stat | None:
        return next((r.stat for r in self.rows if r.name.startswith(name_start)), None)

    @property
    def holds(self) -> bool:
        targeted = [r for r in self.rows if r.target]
        return bool(targeted) and all(r.stat.n and r.stat.p99_ms <= TARGET_P99_MS for r in targeted)


def config_label(cpu_latency_us: int | None) -> str:
    return "no CPU latency limit" if cpu_latency_us is None else f"processes.cpu_latency_us: {cpu_latency_us}"


def _p(stat: Stat | None, *fields: str) -> str:
    return "n/a" if stat is None or not stat.n else " / ".join(_fmt(getattr(stat, f)) for f in fields)


def runs_table(runs: Sequence[RunFigures], ping_periods_s: Sequence[float]) -> str:
    head = ("| configuration | run | result | dispatch cycle p50 / p99 ms | inverter command latency p50 / p99 / max ms"
            + "".join(f" | bare ping every {p:g} s, callback p99 ms" for p in ping_periods_s)
            + " | load average at the end | p99 <= 10 ms |")
    lines = [head, "|" + "---|" * (7 + len(ping_periods_s))]
    for run in runs:
        pings = "".join(f" | {_p(run.stat(f'bare rclpy ping every {p:g} s (callback)'), 'p99_ms')}"
                        for p in ping_periods_s)
        lines.append(f"| {run.config} | {run.index} | {run.result} | {_p(run.stat('dispatch cycle'), 'p50_ms', 'p99_ms')} "
                     f"| {_p(run.stat('inverter command latency'), 'p50_ms', 'p99_ms', 'max_ms')}{pings} "
                     f"| {run.load_end} | {'ok' if run.holds else 'MISSED'} |")
    return "\n".join(lines)


def _ratio_text(notes: dict[str, Any]) -> str:
    if not notes["ratios"]:
        return "No ratio: a figure is missing."
    return ("pvq's inverter command latency / bare rclpy ping latency (both callback wall time - source "
            "timestamp): " + "; ".join(f"**{p50:.2f}x at p50, {p99:.2f}x at p99** against the ping every "
                                       f"{period:g} s" for period, p50, p99 in notes["ratios"]) + ".")


def section(runs: Sequence[RunFigures], settings: dict[str, Any], machine: dict[str, str]) -> str:
    command = ("`benchmarks/bench_latency.py`, default settings" if settings["argv"] == "(defaults)"
               else f"`benchmarks/bench_latency.py {settings['argv']}`")
    configs = list(dict.fromkeys(run.config for run in runs))
    verdicts = []
    for config in configs:
        mine = [run for run in runs if run.config == config]
        verdicts.append(f"{config}: **{'holds' if all(r.holds for r in mine) else 'does not hold'}** "
                        f"({sum(r.holds for r in mine)} of {len(mine)} runs)")
    lines = [
        SECTION_START,
        "## Latency: dispatch cycle and inverter commands (issue 3)",
        "",
        f"{command}, {settings['date']}. Machine: `{machine['uname']}`; "
        f"{machine['cpu']}, {machine['cores']} logical CPUs, cpuidle driver {settings.get('cpuidle_driver')}; "
        f"Python {machine['python']}, rclpy {machine['rclpy']}, {machine['rmw']}, rosbags {machine['rosbags']}, "
        f"casadi {machine['casadi']}. Load average {settings['load_start']} at the start (the run's own processes "
        f"count in it at the end; the machine is also shared with other jobs).",
        "",
        f"Each run: scenario `{settings['scenario']}` (thesis feeder), {settings['duration_s']:g} s of sim time at "
        f"RTF {settings['rtf']:g}, dispatch every {settings['period_s']:g} s, every node its own process through "
        f"`pvq_nodes.launch.execution.run_scenario`, the dispatcher and inverters under SCHED_FIFO (the default). "
        f"Configurations, {settings['runs']} run{'s' if settings['runs'] != 1 else ''} each, one after the other: "
        + ", ".join(f"`{c}`" for c in configs) + " (`cpu_latency_us` holds a CPU wake-up latency limit for the "
        "run, docs/architecture.md \"Scheduling\"; the shipped thesis scenarios ask for 0). Peers: bare rclpy pings (`ReactivePowerCommand`, "
        f"`COMMAND_QOS`, one publisher process with a timer every "
        f"{' s / '.join(f'{p:g}' for p in settings['ping_periods_s'])} s, one subscriber process spinning a "
        "single-threaded executor; each pair in a ROS domain of its own) at the same time as each run, at the "
        "default scheduling policy. The limit is machine-wide: the pings of a run that holds it get it too.",
        "",
        runs_table(runs, settings["ping_periods_s"]),
        "",
        f"Target p99 <= {TARGET_P99_MS:g} ms (dispatch cycle and inverter command latency, every run): "
        + "; ".join(verdicts) + ".",
        "",
    ]
    for config in configs:
        mine = [run for run in runs if run.config == config]
        worst = max(mine, key=lambda r: (r.stat("inverter command latency") or Stat(0, 0, 0, 0)).p99_ms)
        lines += [f"### `{config}`: all figures of run {worst.index} (its largest command-latency p99)", "",
                  f"{worst.figures['dispatches']} dispatches, {worst.figures['commands']} Qcmd messages in the bag; "
                  f"{worst.notes.get('ping_samples_total', 0)} pings, of which those sent while the run dispatched "
                  "count.", "", table(worst.rows), "", _ratio_text(worst.notes), ""]
        if worst.notes.get("command_source") == "recorder fallback":
            lines += ["`InverterTelemetry.command_latency_ms` was not filled in this run, so the command latency "
                      "row is the recorder's receive time minus each q_cmd's DDS source timestamp.", ""]
    measured: dict[str, list[str]] = {}
    for row in runs[0].rows if runs else []:
        measured.setdefault(row.measured, []).append(row.name)
    lines += [
        "### How the figures came down",
        "",
        "Scheduling (docs/architecture.md, \"Scheduling\"; each step measured with this script on 2026-12-17, "
        "load average 3-9; p99 of dispatch cycle / inverter command latency): at the default priority, 23-34 / "
        "37-47 ms. SCHED_FIFO for the dispatcher (20) and the inverters (10): 12-15 / 5-8 ms; the rest of the "
        "cycle's tail was its synchronous DDS writes, blocked up to 10 ms by reader processes waiting for the CPU. "
        "Asynchronous writes in the dispatcher: 5.5 / 6.7 ms. Warm-started first dispatch, no garbage collection "
        "inside the cycle, one thread for OpenMP/OpenBLAS: cycle 5.5-8 ms, command latency 7.0-12.8 ms. Real-time "
        "inverters stay the default since every node leaves real-time priority before its teardown and Fast DDS "
        "runs without type propagation; five runs on 2026-12-17: command latency p99 6.4-10.4 ms, cycle "
        "4.5-6.1 ms.",
        "",
        "The rest of the command latency's tail: its largest values came in pairs, both inverters' commands of one "
        "dispatch arriving 9-12 ms after their writes while that dispatch's cycle was normal, and the recorder "
        "often got its copy as late. Tried on 2026-12-17 without removing them: DDS threads above the executor "
        "thread, the dispatcher on UDPv4, the recorder's and solver's DDS threads under SCHED_FIFO, synchronous "
        "writes. Found on 2026-12-21: they are wake-ups of idle virtual CPUs. These VMs' cpuidle driver is "
        "`haltpoll` with host-side polling off (`guest_halt_poll_ns=0`), so an idle vCPU halts and its wake-up "
        "goes through the host. Two runs each, same machine and hour: default 8.6 and 8.0 ms command-latency p99 "
        "(cycle 7.9, 9.2 ms); with two SCHED_IDLE busy loops keeping both vCPUs awake 4.7 and 3.9 ms (cycle 5.2, "
        "6.0 ms); with `/dev/cpu_dma_latency` held at 0 (idle CPUs poll: the launcher's "
        "`processes.cpu_latency_us: 0`) 4.0, 4.1 and 5.3 ms (cycle 5.3-7.7 ms), and the bare pings' callback p99 "
        "fell from 15-16 ms to 9 ms too.",
        "",
        "What the rows measure:",
        "",
        *[f"* {', '.join(names)}: {what}." for what, names in measured.items()],
        "",
        "All times are wall clock on one machine (DDS timestamps are the system clock, so publisher and receiver "
        "agree). The dispatcher does not report when it received its inputs, so the 'newest input' rows use the "
        "inputs' source timestamps and the recorder's reception of the same samples; they include the wait from "
        "the input's arrival to the next dispatch tick (telemetry every 20 ms of sim time), not only processing. "
        "The ping every 0.25 s goes to a process that sleeps between messages, so it includes waking an idle "
        "process on a loaded machine; the inverter gets `/clock` every 5 ms and its telemetry timer, like the "
        "ping every 0.005 s.",
        SECTION_END,
    ]
    return "\n".join(lines) + "\n"


# ----- main -------------------------------------------------------------------------------------------------
def _parse_limits(text: str) -> list[int | None]:
    """``--cpu-latency-us``: comma-separated limits in microseconds, ``none`` for the default (no limit)."""
    limits: list[int | None] = []
    for part in (p.strip() for p in text.split(",")):
        if part.lower() == "none":
            limits.append(None)
            continue
        try:
            value = int(part)
        except ValueError:
            raise SystemExit(f"bench_latency: --cpu-latency-us: {part!r} is neither 'none' nor an integer") from None
        if value < 0:
            raise SystemExit(f"bench_latency: --cpu-latency-us: {value} must be >= 0")
        limits.append(value)
    if not limits:
        raise SystemExit("bench_latency: --cpu-latency-us: give at least one configuration")
    return limits


def _run_once(run_dir: Path, scenario: Any, settings: dict[str, Any], run_domain: int, ping_domain: int) -> str:
    """One run with its pings, into ``run_dir``; returns the launcher's result."""
    from pvq_nodes.launch.execution import run_scenario

    run_dir.mkdir(parents=True, exist_ok=True)
    pairs: list[PingPair] = []
    try:
        for index, period_s in enumerate(settings["ping_periods_s"]):
            pairs.append(PingPair(run_dir, index, 201 + (ping_domain - 201 + index) % 31, period_s,
                                  max_s=3 * scenario.wall_time_s + 300))
        for pair in pairs:
            if not pair.wait_for_samples(PING_MATCH_TIMEOUT_S):
                print("bench_latency: warning: no ping sample yet; going on", file=sys.stderr)
        result = run_scenario(scenario, run_dir / "run", domain_id=run_domain, plots=False)
    finally:
        for pair in pairs:
            pair.stop()
    return "ok" if result.ok else f"failed: {result.message}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="variable_load", help="shipped scenario name or path")
    parser.add_argument("--duration-s", type=float, default=30.0, help="sim seconds to run (default 30)")
    parser.add_argument("--rtf", type=float, default=1.0, help="real-time factor (default 1)")
    parser.add_argument("--runs", type=int, default=DEFAULT_RUNS,
                        help=f"runs of each configuration (default {DEFAULT_RUNS})")
    parser.add_argument("--cpu-latency-us", default=DEFAULT_CPU_LATENCY_US,
                        help=f"configurations: comma-separated processes.cpu_latency_us values, 'none' = no "
                             f"limit (default {DEFAULT_CPU_LATENCY_US})")
    parser.add_argument("--ping-periods", default=DEFAULT_PING_PERIODS,
                        help=f"comma-separated periods (s) of the bare pings, one pair each (default "
                             f"{DEFAULT_PING_PERIODS})")
    parser.add_argument("--ping-period-s", type=float, default=0.1, help=argparse.SUPPRESS)
    parser.add_argument("--out", default=None, help="run folder (default: a new temporary folder)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the run")
    parser.add_argument("--analyse", default=None, metavar="OUT_DIR", help="only analyse an earlier run's folder")
    parser.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md alone")
    parser.add_argument("--ping-role", choices=("publisher", "subscriber"), help=argparse.SUPPRESS)
    parser.add_argument("--ping-max-s", type=float, default=600.0, help=argparse.SUPPRESS)
    parser.add_argument("--ping-out", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.ping_role:
        return ping_main(args.ping_role, args.ping_period_s, args.ping_max_s,
                         Path(args.ping_out) if args.ping_out else None)
    if args.runs < 1:
        parser.error(f"--runs {args.runs}: must be at least 1")

    from pvq_nodes.core.scenario import load_scenario
    from pvq_nodes.launch.cpu_latency import cpuidle_driver
    from pvq_nodes.launch.supervisor import default_domain_id

    if args.analyse:
        out = Path(args.analyse).resolve()
        settings = json.loads((out / PING_SETTINGS_FILE).read_text(encoding="utf-8"))
        if "done" not in settings:
            raise SystemExit(f"bench_latency: {out / PING_SETTINGS_FILE} has no list of runs ('done'): it was "
                             f"written by the single-run version of this script; run the benchmark again")
    else:
        out = Path(args.out).resolve() if args.out else Path(tempfile.mkdtemp(prefix="pvq-latency-"))
        out.mkdir(parents=True, exist_ok=True)
        given = list(argv if argv is not None else sys.argv[1:])
        if "--out" in given:  # the folder is local to this machine: not part of the settings
            index = given.index("--out")
            del given[index:index + 2]
        settings = {
            "argv": " ".join(given) or "(defaults)",
            "date": datetime.date.today().isoformat(), "scenario": args.scenario, "duration_s": args.duration_s,
            "rtf": args.rtf, "ping_periods_s": [float(p) for p in args.ping_periods.split(",") if p.strip()],
            "load_start": load_average(all_three=False), "runs": args.runs,
            "cpu_latency_us": _parse_limits(args.cpu_latency_us), "cpuidle_driver": cpuidle_driver(),
            "done": [],
        }

    def scenario_for(limit: int | None) -> Any:
        return load_scenario(settings["scenario"], overrides={
            "duration_s": settings["duration_s"], "real_time_factor": settings["rtf"],
            "processes.cpu_latency_us": limit})

    settings["period_s"] = scenario_for(None).dispatch.period_s
    if not args.analyse:
        run_domain = args.domain_id if args.domain_id is not None else default_domain_id()
        ping_domain = 201 + os.getpid() % 31  # 201..231: outside the launcher's and the tests' 100..200
        print(f"bench_latency: runs in {out}; run domain {run_domain}, ping domain {ping_domain}", flush=True)
        for limit in settings["cpu_latency_us"]:
            for index in range(1, settings["runs"] + 1):
                folder = f"{'no_limit' if limit is None else f'cpu_latency_{limit}'}_run{index}"
                result = _run_once(out / folder, scenario_for(limit), settings, run_domain, ping_domain)
                settings["done"].append({"cpu_latency_us": limit, "index": index, "folder": folder,
                                         "result": result, "load_end": load_average(all_three=False)})
                (out / PING_SETTINGS_FILE).write_text(json.dumps(settings, indent=2), encoding="utf-8")
                print(f"bench_latency: {config_label(limit)}, run {index}: {result}", flush=True)

    scenario = scenario_for(None)
    plants = [p.bus for p in scenario.plants]
    loads = list(scenario.dispatch.monitored_loads)
    runs: list[RunFigures] = []
    for done in settings["done"]:
        run_dir = out / done["folder"]
        figures = analyse_bag(run_dir / "run" / "bag", plants, loads)
        pings = [(period_s, read_ping_samples(run_dir / PING_SAMPLES_FILE.format(index=index)))
                 for index, period_s in enumerate(settings["ping_periods_s"])]
        rows, notes = build_rows(figures, pings)
        runs.append(RunFigures(config_label(done["cpu_latency_us"]), done["index"], done["result"], done["load_end"],
                               rows, notes, figures))
        print(f"\n{runs[-1].config}, run {done['index']} ({done['result']}; dispatches {figures['dispatches']}, "
              f"inputs not found by stamp {figures['inputs_unmatched']}, command latency from "
              f"{notes['command_source']}):\n{table(rows)}")
    print()
    print(runs_table(runs, settings["ping_periods_s"]))
    if not args.no_write and runs:
        write_section(section(runs, settings, machine_info()), SECTION_START, SECTION_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
