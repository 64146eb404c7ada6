"""Analysing one scale point that ran: deadline misses, cycle times, CPU and memory, and whether it holds.

:func:`analyse_point` reads the run's dispatcher log and MCAP bag; :func:`summarise` turns that and
``measure.json`` into one row (``holds`` and its ``reasons``), the unit every table is made of.
"""

from __future__ import annotations

import json
import math
import re
import struct
from pathlib import Path
from typing import Any, Sequence

from .patches import PHASE_NAMES
from .points import DISPATCH_PERIOD_S, RTF, TELEMETRY_PERIOD_S, Point
from .run import clock_window_wall_s

CYCLE_TARGET_MS = DISPATCH_PERIOD_S * 1e3 / 10      # a tenth of the dispatch period
RTF_TOLERANCE = 0.98                                 # measured / requested at least this
GAP_PERIODS = 2.0                                    # a telemetry gap: stamps more than this many periods apart
LINK_LOST = 2
NS_PER_S = 1_000_000_000

_PHASES = re.compile(r"bench-phases (\{.*\})")


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def _percentile(values: Sequence[float], q: float) -> float:
    import numpy as np

    finite = [v for v in values if math.isfinite(v)]
    return float(np.percentile(finite, q)) if finite else math.nan


def _cdr_stamp_ns(data: bytes) -> int:
    """``header.stamp`` of a CDR message that starts with a ``std_msgs/Header`` (little- or big-endian)."""
    fmt = "<iI" if data[1] == 1 else ">iI"
    sec, nanosec = struct.unpack_from(fmt, data, 4)
    return sec * NS_PER_S + nanosec


def analyse_point(measure: dict[str, Any]) -> dict[str, Any]:
    """Deadline misses, cycle times, CPU, memory and bag size of a point that ran (``measure.json``)."""
    from pvq_msgs.msg import InverterTelemetry

    from pvq_nodes.ros import topics
    from pvq_nodes.ros.bag import EmbeddedReader, embedded_typestore, scan_mcap
    from pvq_nodes.ros.cdr import CdrError, MessageCodec

    out = Path(measure["out_dir"])
    bag_dir = out / "bag"
    plants, meters = measure["plant_buses"], measure["meter_buses"]
    duration_s = float(measure["duration_s"])
    figures: dict[str, Any] = {"bag_mb": sum(f.stat().st_size for f in bag_dir.rglob("*") if f.is_file()) / 2**20
                               if bag_dir.exists() else math.nan}
    # --- the dispatcher's log
    log_path = out / "logs" / "opf_dispatcher.log"
    log = log_path.read_text(encoding="utf-8", errors="replace") if log_path.exists() else ""
    from pvq_nodes.report.realtime_health import dispatcher_ticks_from_log   # the run's own reading of it

    ticks = dispatcher_ticks_from_log(log)
    figures["superseded_ticks"] = ticks["superseded"]
    figures["late_ticks"] = ticks["late"]
    figures["late_max_ms"] = ticks["max_late_ms"] or 0
    phases = [json.loads(m.group(1)) for m in _PHASES.finditer(log)][1:]   # +phases; without the first dispatch
    if phases:
        figures["phases"] = {name: [_percentile([row[name] for row in phases if name in row], q) for q in (50, 99)]
                             for name in PHASE_NAMES}
    # --- the bag: its MCAP files record by record (metadata.yaml is not needed, and slow to parse when it lists
    # hundreds of topics)
    files = sorted(bag_dir.glob("*.mcap")) if bag_dir.is_dir() else []
    if not files:
        figures["bag_error"] = f"no MCAP file in {bag_dir}"
        return figures
    telemetry_topics = {topics.inverter_telemetry(b): ("inverter", b) for b in plants}
    telemetry_topics.update({topics.meter_telemetry(b): ("meter", b) for b in meters})
    command_topics = {topics.inverter_command(b): b for b in plants}
    wanted = set(telemetry_topics) | set(command_topics) | {topics.DISPATCHER_STATUS, topics.GRID_STATE}
    try:
        scans = [scan_mcap(path, topics=wanted, collect=True) for path in files]
    except Exception as exc:  # noqa: BLE001 - a point with an unreadable bag is reported, not fatal
        figures["bag_error"] = f"{type(exc).__name__}: {exc}"
        return figures
    reader = EmbeddedReader(embedded_typestore(c for s in scans for c in s.channels.values()))
    telemetry_codec = MessageCodec(InverterTelemetry)

    def link_state_of(data: bytes, msgtype: str) -> int:
        """``link_state`` of an ``InverterTelemetry``: pvq's CDR codec, or the bag's own decoder for what the
        codec does not read (big-endian CDR)."""
        try:
            return int(telemetry_codec.decode(data).link_state)
        except CdrError:
            return int(reader.deserialize(data, msgtype).link_state)

    stamps: dict[str, list[int]] = {t: [] for t in telemetry_topics}
    checked: set[str] = set()                  # topics whose raw reading was checked against the decoder
    telemetry_log: list[tuple[int, int]] = []  # (receive time, stamp) of every telemetry sample
    inverter_link_lost = 0
    statuses: list[tuple[int, Any]] = []
    commands: dict[int, int] = {}          # issue stamp (one per dispatch) -> Qcmd messages
    grid_log_ns: list[int] = []
    for scan in scans:
        for message in scan.messages:
            channel = scan.channels[message.channel_id]
            topic = channel.topic
            if topic == topics.GRID_STATE:
                grid_log_ns.append(message.log_time_ns)
                continue
            if topic in stamps:                # the bulk: the stamp by offset, the link state by pvq's codec
                inverter = telemetry_topics[topic][0] == "inverter"
                stamp_ns = _cdr_stamp_ns(message.data)
                link_state = link_state_of(message.data, channel.msgtype) if inverter else 0
                if topic not in checked:
                    checked.add(topic)
                    msg = reader.deserialize(message.data, channel.msgtype)
                    if _stamp_ns(msg.header.stamp) != stamp_ns or (inverter and int(msg.link_state) != link_state):
                        raise RuntimeError(f"{topic}: the raw CDR reading disagrees with the decoder; "
                                           f"{channel.msgtype} differs from the installed pvq_msgs?")
                stamps[topic].append(stamp_ns)
                telemetry_log.append((message.log_time_ns, stamp_ns))
                inverter_link_lost += link_state == LINK_LOST
                continue
            if topic in command_topics:        # every Qcmd of a dispatch has its issue time as stamp
                stamp_ns = _cdr_stamp_ns(message.data)
                commands[stamp_ns] = commands.get(stamp_ns, 0) + 1
                continue
            msg = reader.deserialize(message.data, channel.msgtype)
            if topic == topics.DISPATCHER_STATUS:
                statuses.append((message.log_time_ns, msg))
    period_ns = int(round(TELEMETRY_PERIOD_S * NS_PER_S))
    gap_ns = GAP_PERIODS * period_ns
    end_ns = int(duration_s * NS_PER_S)
    gaps, max_gap_ns, silent = 0, 0, []
    for topic, values in stamps.items():
        values.sort()
        if not values:
            silent.append(topic)
            continue
        edges = [values[0] - 0] + [b - a for a, b in zip(values, values[1:])] + [end_ns - values[-1]]
        gaps += sum(1 for d in edges if d > gap_ns)
        max_gap_ns = max(max_gap_ns, max(edges[1:-1], default=0))
    figures.update(telemetry_gaps=gaps, telemetry_max_gap_ms=max_gap_ns / 1e6, silent_devices=len(silent),
                   telemetry_samples=sum(len(v) for v in stamps.values()), inverter_link_lost=inverter_link_lost)
    statuses.sort(key=lambda row: _stamp_ns(row[1].header.stamp))
    ticks = [_stamp_ns(m.header.stamp) for _, m in statuses]
    dispatch_ns = int(round(DISPATCH_PERIOD_S * NS_PER_S))
    expected = int(math.floor(duration_s / DISPATCH_PERIOD_S + 1e-9))   # ticks at 0.25, 0.5, ... <= duration
    missing_ticks = sum(max(0, round((b - a) / dispatch_ns) - 1) for a, b in zip(ticks, ticks[1:]))
    figures.update(dispatches=len(statuses), dispatches_expected=expected, missing_ticks=missing_ticks)
    figures["short_dispatches"] = sum(1 for n in commands.values() if n < len(plants))
    figures["qcmd_dispatches"] = len(commands)
    figures["status_link_lost"] = sum(list(m.inverter_link_state).count(LINK_LOST)
                                      + list(m.load_link_state).count(LINK_LOST) for _, m in statuses)
    figures["unavailable_inputs"] = sum(len(m.unavailable_inputs) for _, m in statuses)
    figures["missing_inputs_after_first"] = sum(len(m.missing_inputs) for _, m in statuses[1:])
    figures["opf_failures"] = sum(1 for _, m in statuses if not m.success)
    cycle = [float(m.cycle_ms) for _, m in statuses]
    solve = [float(m.solve_ms) for _, m in statuses]
    figures["cycle_p99_warm_ms"] = _percentile(cycle[1:], 99)    # without the first (cold-start) dispatch
    figures.update(cycle_p50_ms=_percentile(cycle, 50), cycle_p99_ms=_percentile(cycle, 99),
                   cycle_max_ms=max(cycle, default=math.nan), solve_p50_ms=_percentile(solve, 50),
                   solve_p99_ms=_percentile(solve, 99))
    # real-time factor the clock achieved (its own log: t = 0 and duration_s in wall time), and how far behind
    # that wall-clock schedule each telemetry sample reached the recorder (stamp -> receive time)
    window = clock_window_wall_s(out / "logs" / "scenario_clock.log")
    figures["measured_rtf"] = duration_s / (window[1] - window[0]) if window else math.nan
    if window:
        t0_ns = int(window[0] * NS_PER_S)
        lag_ms = [(log_ns - t0_ns - stamp_ns / RTF) / 1e6 for log_ns, stamp_ns in telemetry_log]
        figures.update(telemetry_lag_p50_ms=_percentile(lag_ms, 50), telemetry_lag_p99_ms=_percentile(lag_ms, 99))
    else:
        figures.update(telemetry_lag_p50_ms=math.nan, telemetry_lag_p99_ms=math.nan)
    grid_log_ns.sort()
    grid_gaps = [(b - a) / 1e6 for a, b in zip(grid_log_ns, grid_log_ns[1:])]
    figures.update(grid_states=len(grid_log_ns), grid_max_gap_ms=max(grid_gaps, default=math.nan))
    return figures


def summarise(measure: dict[str, Any], figures: dict[str, Any]) -> dict[str, Any]:
    """One row: the point, the misses, whether it holds (and why not), CPU and memory per device."""
    point = Point(**{**measure["point"], "patches": tuple(measure["point"].get("patches", ()))})
    procs = [p for p in measure["processes"] if not p["name"].startswith("other: ")]
    window = measure["run_window_s"] or math.nan
    device_procs = [p for p in procs if p["devices"] > 0]

    def cores(ps: Sequence[dict[str, Any]]) -> float:
        return sum(p["cpu_run_s"] for p in ps if math.isfinite(p["cpu_run_s"])) / window

    run_cores = cores(procs)
    n = max(1, point.devices)
    row = {
        "label": point.label, "case": point.case, "buses": measure["n_buses"], "plants": point.plants,
        "meters": point.meters, "devices": point.devices, "layout": point.layout,
        "device_processes": len(device_procs), "devices_per_process": measure["devices_per_process"],
        "processes": len(procs), "exit_code": measure["exit_code"], "message": measure["message"],
        "clock_step_s": measure.get("clock_step_s"), "python": measure.get("python", ""),
        "patches": measure.get("patches", []),
        "cpu_cores_run": run_cores, "machine_busy_share": measure["machine_busy_share"],
        "other_cores": measure["machine_busy_share"] * measure["cores"] - run_cores,
        "busy_before": measure.get("machine_busy_before", math.nan),
        "reference_solve_ms": measure.get("reference_solve_ms", [math.nan, math.nan]),
        "device_cores": cores(device_procs),
        "device_cpu_ms_per_s": 1e3 * cores(device_procs) / n,
        "device_rss_mb": sum(p["peak_rss_mb"] for p in device_procs) / n,
        "device_pss_mb": sum(p["peak_pss_mb"] for p in device_procs) / n,
        "total_pss_mb": sum(p["peak_pss_mb"] for p in procs),
        "by_process": {p["name"]: {"cores": p["cpu_run_s"] / window, "cpu_s": p["cpu_s"],
                                   "peak_rss_mb": p["peak_rss_mb"], "peak_pss_mb": p["peak_pss_mb"],
                                   "devices": p["devices"]} for p in procs},
        "load_start": measure["load_start"], "load_end": measure["load_end"], "wall_s": measure["wall_s"],
        **figures,
    }
    reasons = []
    if measure["exit_code"] != 0:
        reasons.append(f"run failed: {measure['message'] or measure['exit_code']}")
    if "bag_error" in figures:
        reasons.append(f"bag unreadable: {figures['bag_error']}")
    else:
        for key, what in (("superseded_ticks", "ticks superseded"), ("late_ticks", "ticks late"),
                          ("missing_ticks", "ticks missing in the bag"),
                          ("short_dispatches", "dispatches short of Qcmd"),
                          ("status_link_lost", "LINK_LOST in the status"),
                          ("unavailable_inputs", "inputs unavailable"),
                          ("missing_inputs_after_first", "inputs missing"), ("telemetry_gaps", "telemetry gaps"),
                          ("silent_devices", "devices without telemetry"),
                          ("inverter_link_lost", "inverter samples with the command link lost")):
            if figures.get(key, 0):
                reasons.append(f"{figures[key]} {what}")
        if figures["dispatches"] < figures["dispatches_expected"] - 1:
            reasons.append(f"{figures['dispatches']} of {figures['dispatches_expected']} dispatches")
        rtf = figures.get("measured_rtf", math.nan)
        if not (math.isfinite(rtf) and rtf >= RTF_TOLERANCE * RTF):
            reasons.append(f"rtf {rtf:.3f}")
    row["holds"] = not reasons
    row["reasons"] = reasons
    row["cycle_target_ok"] = (math.isfinite(figures.get("cycle_p99_ms", math.nan))
                              and figures["cycle_p99_ms"] < CYCLE_TARGET_MS)
    return row

