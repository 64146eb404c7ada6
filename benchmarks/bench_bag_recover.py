#!/usr/bin/env python
"""Crash recovery of MCAP bags: pvq's ``scan_mcap`` against the ``mcap`` package's ``StreamReader``.

Prints, for bags cut at arbitrary byte offsets (with and without a zero-filled tail) and for the bag of a
SIGKILLed writer, how many messages each reader recovers against what the file holds complete, and how long
each takes on a large bag. Writes only temporary files (figures go to benchmarks/RESULTS.md by hand)::

    .venv/bin/python benchmarks/bench_bag_recover.py                 # 2,000-message cuts, 100k-message timing
    .venv/bin/python benchmarks/bench_bag_recover.py --messages 20000 --cuts 100
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

T0_NS = 1_767_000_000_000_000_000
TELEMETRY = "/inverter/bus3/telemetry"
SETPOINT = "/substation/v_setpoint"
CHUNK_OP = 0x06
CHILD_MAX_S = 60.0


def _payloads(count: int) -> list[tuple[str, bytes]]:
    """``count`` CDR messages, alternating an InverterTelemetry and a VoltageSetpoint, each numbered."""
    from rclpy.serialization import serialize_message

    from pvq_msgs.msg import InverterTelemetry, VoltageSetpoint

    rows = []
    for k in range(count):
        if k % 2:
            rows.append((SETPOINT, serialize_message(VoltageSetpoint(v_pu=1.0 + k / 1e6, sequence=k))))
        else:
            rows.append((TELEMETRY, serialize_message(InverterTelemetry(
                bus=3, p_mw=0.5, q_mvar=0.1, q_cmd_mvar=0.1, s_rating_mva=1.0, v_pu=1.01,
                commands_rejected=k, last_rejection="", q_cmd_received_mvar=0.1))))
    return rows


@dataclass
class LiveFile:
    """The MCAP file of a bag whose writer was still open (as a SIGKILL leaves it), and its flush log."""

    data: bytes
    chunk_ends: list[tuple[int, int]]  # (byte offset where a flushed chunk record ends, messages by then)


def write_live_file(folder: Path, count: int, flush_every: int) -> LiveFile:
    """Write ``count`` messages with a flush every ``flush_every``; the file as it was before the close."""
    from pvq_nodes.ros.bag import BagWriter, make_typestore

    rows = _payloads(count)
    writer = BagWriter(folder, make_typestore()).open()
    mcap = next(folder.glob("*.mcap"))
    flushed_counts: list[int] = []
    try:
        writer.add_topic(TELEMETRY, "pvq_msgs/msg/InverterTelemetry")
        writer.add_topic(SETPOINT, "pvq_msgs/msg/VoltageSetpoint")
        for k, (topic, data) in enumerate(rows):
            stamp_ns = T0_NS + k * 1_000_000
            writer.write(topic, stamp_ns, data, publish_time_ns=stamp_ns - 1000)
            if (k + 1) % flush_every == 0 or k + 1 == count:
                writer.flush()
                flushed_counts.append(k + 1)
        data = mcap.read_bytes()
    finally:
        writer.close()
    chunk_ends = _chunk_ends(data)
    if len(chunk_ends) != len(flushed_counts):
        raise RuntimeError(f"{len(chunk_ends)} chunks for {len(flushed_counts)} flushes: chunks must close only "
                           f"at a flush (fewer or smaller messages per flush)")
    return LiveFile(data, list(zip(chunk_ends, flushed_counts)))


def _chunk_ends(data: bytes) -> list[int]:
    """The end offsets of the chunk records, from the records' op codes and lengths alone."""
    ends, pos = [], 8  # after the magic
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        pos += 9 + length
        if op == CHUNK_OP:
            ends.append(pos)
    return ends


def expected_count(live: LiveFile, cut: int) -> int:
    """Messages in the chunks that end at or before ``cut``: what a recovery can read at most and must read."""
    return max((n for end, n in live.chunk_ends if end <= cut), default=0)


def recover_with_scan_mcap(path: Path) -> list[tuple[int, int]]:
    """pvq's reader: ``(channel id, log time)`` of every message recovered."""
    from pvq_nodes.ros.bag import BagError, scan_mcap

    try:
        scan = scan_mcap(path, collect=True)
    except BagError:
        return []
    return [(m.channel_id, m.log_time_ns) for m in scan.messages]


def recover_with_stream_reader(path: Path) -> list[tuple[int, int]]:
    """The ``mcap`` package read as far as it goes: every message before its first error or DataEnd."""
    from mcap.records import DataEnd, Message
    from mcap.stream_reader import StreamReader

    rows: list[tuple[int, int]] = []
    with path.open("rb") as bio:
        reader = StreamReader(bio, validate_crcs=True, record_size_limit=os.fstat(bio.fileno()).st_size)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    rows.append((record.channel_id, record.log_time))
                elif isinstance(record, DataEnd):
                    break
        except Exception:  # noqa: BLE001 - any error ends the readable prefix
            pass
    return rows


METHODS: dict[str, Callable[[Path], list[tuple[int, int]]]] = {
    "pvq scan_mcap": recover_with_scan_mcap,
    "mcap StreamReader": recover_with_stream_reader,
}


def cut_offsets(live: LiveFile, cuts: int, seed: int) -> list[int]:
    """Every chunk end and its neighbours, the file's end minus 3 bytes, and ``cuts`` random offsets."""
    size = len(live.data)
    offsets = {size, size - 3}
    for end, _ in live.chunk_ends:
        offsets |= {end - 1, end, end + 1}
    rng = random.Random(seed)
    offsets |= {rng.randrange(0, size) for _ in range(cuts)}
    return sorted(o for o in offsets if 0 <= o <= size)


def bench_cuts(work: Path, count: int, flush_every: int, cuts: int, seed: int) -> None:
    live = write_live_file(work / "cuts_bag", count, flush_every)
    offsets = cut_offsets(live, cuts, seed)
    print(f"\n## Cuts: {count} messages, a flush every {flush_every} ({len(live.chunk_ends)} chunks, "
          f"{len(live.data)} bytes), {len(offsets)} cut offsets")
    for tail_name, tail in (("no tail", b""), ("4 KiB of zeros appended", bytes(4096))):
        outcomes = {name: {"fewer": 0, "exact": 0, "more": 0, "messages": 0} for name in METHODS}
        differing: list[int] = []
        expected_total = 0
        path = work / "cut.mcap"
        for cut in offsets:
            path.write_bytes(live.data[:cut] + tail)
            expected = expected_count(live, cut)
            expected_total += expected
            results = {name: method(path) for name, method in METHODS.items()}
            for name, rows in results.items():
                outcome = outcomes[name]
                outcome["messages"] += len(rows)
                outcome["exact" if len(rows) == expected else "fewer" if len(rows) < expected else "more"] += 1
            first, *others = results.values()
            if any(rows != first for rows in others):
                differing.append(cut)
        print(f"{tail_name}: the complete chunks hold {expected_total} messages over all cuts; cuts where the "
              f"methods recover different messages: {len(differing)} {differing[:10]}")
        for name, outcome in outcomes.items():
            print(f"  {name:<18} recovered {outcome['messages']:>8}; cuts with fewer / exactly / more messages "
                  f"than the complete chunks hold: {outcome['fewer']} / {outcome['exact']} / {outcome['more']}")


def child_writer(folder: Path, flush_period_s: float) -> None:
    """The writer the SIGKILL benchmark kills: writes, flushes as the recorder does; ends after a minute."""
    from pvq_nodes.ros.bag import BagWriter, make_typestore

    rows = _payloads(200)
    writer = BagWriter(folder, make_typestore()).open()
    writer.add_topic(TELEMETRY, "pvq_msgs/msg/InverterTelemetry")
    writer.add_topic(SETPOINT, "pvq_msgs/msg/VoltageSetpoint")
    written = 0
    next_flush = time.monotonic() + flush_period_s
    give_up = time.monotonic() + CHILD_MAX_S  # if the benchmark died before killing it
    while time.monotonic() < give_up:
        topic, data = rows[written % len(rows)]
        stamp_ns = T0_NS + written * 1_000_000
        writer.write(topic, stamp_ns, data, publish_time_ns=stamp_ns - 1000)
        written += 1
        if written % 20 == 0:
            time.sleep(0.001)  # about the pace of a busy recorder, not a tight loop
        if time.monotonic() >= next_flush:
            writer.flush()
            print(f"flushed {written}", flush=True)
            next_flush += flush_period_s
    writer.close()


def bench_sigkill(work: Path, flushes: int, flush_period_s: float) -> None:
    folder = work / "killed_bag"
    child = subprocess.Popen([sys.executable, __file__, "--child-writer", str(folder),
                              "--flush-period-s", str(flush_period_s)], stdout=subprocess.PIPE, text=True)
    flushed = 0
    try:
        for _ in range(flushes):
            line = child.stdout.readline()
            if not line:
                raise RuntimeError("the writer ended before it was killed")
            flushed = int(line.split()[1])
        time.sleep(flush_period_s / 2)  # killed between two flushes, with messages in memory
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    extra = child.stdout.read().split()
    if extra:
        flushed = int(extra[-1])
    mcap = next(folder.glob("*.mcap"))
    print(f"\n## SIGKILLed writer: killed after {flushes} flushes ({flush_period_s} s apart), "
          f"{flushed} messages flushed by the last flush it reported, {mcap.stat().st_size} bytes, "
          f"metadata.yaml: {(folder / 'metadata.yaml').exists()}")
    for name, method in METHODS.items():
        rows = method(mcap)
        print(f"  {name:<18} recovered {len(rows):>8}")


def bench_time(work: Path, count: int, repeats: int) -> None:
    live = write_live_file(work / "large_bag", count, flush_every=1000)
    path = work / "large.mcap"
    path.write_bytes(live.data)
    print(f"\n## Time: {count} messages in a killed writer's file ({len(live.data) / 2**20:.1f} MiB), "
          f"best and median of {repeats}, the methods interleaved")
    times: dict[str, list[float]] = {name: [] for name in METHODS}
    recovered: dict[str, int] = {}
    for _ in range(repeats):
        for name, method in METHODS.items():
            start = time.perf_counter()
            recovered[name] = len(method(path))
            times[name].append(time.perf_counter() - start)
    for name, samples in times.items():
        samples.sort()
        print(f"  {name:<18} {recovered[name]:>8} messages  best {samples[0] * 1e3:8.1f} ms  "
              f"median {samples[len(samples) // 2] * 1e3:8.1f} ms  ({samples[0] / count * 1e6:.2f} us/message)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--messages", type=int, default=100_000, help="messages of the timed bag")
    parser.add_argument("--cut-messages", type=int, default=2_000, help="messages of the bag that is cut")
    parser.add_argument("--flush-every", type=int, default=100, help="messages between flushes of the cut bag")
    parser.add_argument("--cuts", type=int, default=400, help="random cut offsets (besides every chunk end)")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--seed", type=int, default=14)
    parser.add_argument("--flushes", type=int, default=5, help="flushes of the killed writer before the kill")
    parser.add_argument("--flush-period-s", type=float, default=0.2)
    parser.add_argument("--child-writer", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child_writer is not None:
        child_writer(args.child_writer, args.flush_period_s)
        return 0
    import mcap

    print(f"# Bag recovery: pvq scan_mcap vs mcap {getattr(mcap, '__version__', '?')} StreamReader")
    with tempfile.TemporaryDirectory(prefix="pvq_bag_recover_") as tmp:
        work = Path(tmp)
        bench_cuts(work, args.cut_messages, args.flush_every, args.cuts, args.seed)
        bench_sigkill(work, args.flushes, args.flush_period_s)
        bench_time(work, args.messages, args.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
