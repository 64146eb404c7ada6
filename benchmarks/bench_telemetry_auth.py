#!/usr/bin/env python
"""Cost of authenticated telemetry (issue 16): signing a sample at the device, verifying it at the dispatcher.

Run from the repository root::

    .venv/bin/python benchmarks/bench_telemetry_auth.py             # writes the "telemetry-auth" section
    .venv/bin/python benchmarks/bench_telemetry_auth.py --no-write  # prints only

Per sample (median of ``--rounds`` rounds of ``--n`` calls, microseconds): the inverter's signing of its
``InverterTelemetry`` (``sign_inverter_msg``), the dispatcher's check of a received sample (``check_inverter_msg``
on a pvq CDR record, as its sampled readers hand them over) and, as the peer in the same run, the CDR decode of
that sample the dispatcher does anyway. Per dispatch cycle: the checks of one sample from each of 140 devices
(100 inverters and 40 meters, the scale benchmark's 1,000-bus point). Results between ``<!-- telemetry-auth:start
-->`` and ``<!-- telemetry-auth:end -->`` of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import os
import sys
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "pvq_nodes") not in sys.path:
    sys.path.insert(0, str(ROOT / "pvq_nodes"))

from benchlib import load_average, machine_brief, micro_benchmark_main, per_call_us  # noqa: E402

SECTION_START = "<!-- telemetry-auth:start -->"
#: what the scale benchmark (bench_scale.py) measured of the dispatch cycle with this in place
SCALE_NOTE = "the scale benchmark, run with it in place since 2026-12-24, has the cycle figures (\"scale\")."
SECTION_END = "<!-- telemetry-auth:end -->"
INVERTERS, METERS = 100, 40


def measure(n: int, rounds: int) -> dict[str, float]:
    from builtin_interfaces.msg import Time
    from pvq_msgs.msg import InverterTelemetry, LoadMeterTelemetry
    from rclpy.serialization import serialize_message

    from pvq_nodes.core.auth import TelemetrySigner, TelemetryVerifier
    from pvq_nodes.ros.cdr import codec_for
    from pvq_nodes.ros.telemetry_wire import check_inverter_msg, check_meter_msg, sign_inverter_msg, sign_meter_msg

    key = os.urandom(32)
    signer = TelemetrySigner(key)
    devices = {f"inverter/bus{b}": key for b in range(INVERTERS)} | {f"meter/bus{b}": key for b in range(METERS)}
    verifier = TelemetryVerifier(devices)
    inverter = InverterTelemetry(bus=17, sequence=4711, p_mw=0.0812, q_mvar=-0.0123, v_pu=1.0213, s_rating_mva=0.1,
                                 control_mode=0)
    inverter.header.stamp = Time(sec=1234, nanosec=567_000_000)
    meter = LoadMeterTelemetry(bus=17, sequence=4711, p_mw=0.03, q_mvar=0.01, v_pu=0.99)
    meter.header.stamp = Time(sec=1234, nanosec=567_000_000)
    sign_inverter_msg(signer, inverter)
    sign_meter_msg(signer, meter)
    inverter_codec, meter_codec = codec_for(InverterTelemetry), codec_for(LoadMeterTelemetry)
    inverter_raw, meter_raw = serialize_message(inverter), serialize_message(meter)
    inverter_record, meter_record = inverter_codec.decode(inverter_raw), meter_codec.decode(meter_raw)
    assert check_inverter_msg(verifier, "inverter/bus17", inverter_record) is None
    assert check_meter_msg(verifier, "meter/bus17", meter_record) is None
    figures = {
        "sign_inverter_us": per_call_us(lambda: sign_inverter_msg(signer, inverter), n, rounds),
        "verify_inverter_us": per_call_us(lambda: check_inverter_msg(verifier, "inverter/bus17", inverter_record),
                                          n, rounds),
        "verify_meter_us": per_call_us(lambda: check_meter_msg(verifier, "meter/bus17", meter_record), n, rounds),
        "decode_inverter_us": per_call_us(lambda: inverter_codec.decode(inverter_raw), n, rounds),
    }
    records = ([("inverter/bus17", inverter_record)] * INVERTERS, [("meter/bus17", meter_record)] * METERS)

    def one_cycle() -> None:
        for name, record in records[0]:
            check_inverter_msg(verifier, name, record)
        for name, record in records[1]:
            check_meter_msg(verifier, name, record)
    figures["verify_cycle_ms"] = per_call_us(one_cycle, max(1, n // 140), rounds) / 1e3
    return figures


def report(figures: dict[str, float], n: int, rounds: int) -> str:
    machine = machine_brief()
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    ratio = figures["verify_inverter_us"] / figures["decode_inverter_us"]
    return "\n".join([
        SECTION_START,
        "## Authenticated telemetry: signing and verifying (issue 16)",
        "",
        f"{when}, {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, load average {load_average()}; "
        f"`benchmarks/bench_telemetry_auth.py`, median of {rounds} rounds of {n} calls.",
        "",
        "| step | where | us per sample |",
        "| --- | --- | --- |",
        f"| sign an InverterTelemetry (HMAC-SHA256 of 71 bytes, key derived once) | inverter, per sample | "
        f"{figures['sign_inverter_us']:.1f} |",
        f"| verify an inverter sample (record fields, HMAC, compare_digest) | dispatcher, per sample | "
        f"{figures['verify_inverter_us']:.1f} |",
        f"| verify a meter sample | dispatcher, per sample | {figures['verify_meter_us']:.1f} |",
        f"| peer: CDR decode of the same inverter sample (pvq codec) | dispatcher, per sample | "
        f"{figures['decode_inverter_us']:.1f} |",
        "",
        f"Verifying costs {ratio:.2f}x the decode the dispatcher does for each sample anyway. One sample from each "
        f"of {INVERTERS} inverters and {METERS} meters (the 1,000-bus point): **{figures['verify_cycle_ms']:.2f} ms** "
        f"of checks per dispatch period. They run where the samples are booked: in the telemetry callbacks as "
        f"samples arrive (real time), or when the sampled readers are read (`read_telemetry_at_tick`, lock-step): "
        f"`pre_read_lead_s` before the tick for most, at the tick, inside `cycle_ms`, for those that came since. "
        f"At most this much is added to a cycle; {SCALE_NOTE}",
        SECTION_END,
        "",
    ])


def main() -> int:
    return micro_benchmark_main(__doc__, measure, report, SECTION_START, SECTION_END, default_n=20000)


if __name__ == "__main__":
    sys.exit(main())
