#!/usr/bin/env python
"""Per-message CDR decode and encode time of rclpy, rosbags and pvq's codec (``pvq_nodes.ros.cdr``).

Run from the repository root::

    .venv/bin/python benchmarks/bench_codecs.py            # InverterTelemetry and ReactivePowerCommand
    .venv/bin/python benchmarks/bench_codecs.py --n 20000   # more messages per round

Prints a markdown table (median of ``--rounds`` rounds of ``--n`` messages, microseconds per message) and writes
nothing: the peers of the codec in the whole dispatch cycle are bench_scale's ``+rclpyconv`` / ``+rosbagsconv``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "pvq_nodes") not in sys.path:
    sys.path.insert(0, str(ROOT / "pvq_nodes"))

from benchlib import machine_info, per_call_us  # noqa: E402


def sample_messages() -> list[Any]:
    """An InverterTelemetry and a ReactivePowerCommand with every field set, as the devices and dispatcher send."""
    from builtin_interfaces.msg import Time
    from pvq_msgs.msg import InverterTelemetry, ReactivePowerCommand

    stamp = Time(sec=1234, nanosec=567_000_000)
    telemetry = InverterTelemetry(bus=17, p_mw=0.0812, q_mvar=-0.0123, q_cmd_mvar=-0.0125, s_rating_mva=0.1,
                                  q_available_mvar=math.sqrt(0.1 ** 2 - 0.0812 ** 2), v_pu=1.0213,
                                  irradiance_w_m2=812.5, temperature_c=41.2, control_mode=0, command_age_s=0.12,
                                  link_state=0, commands_rejected=1, commands_clipped=2,
                                  last_rejection="stale command", q_cmd_received_mvar=-0.013,
                                  command_latency_ms=1.7)
    telemetry.header.stamp = stamp
    telemetry.header.frame_id = "bus17"
    command = ReactivePowerCommand(target_bus=17, q_mvar=-0.0125, sequence=4711, issue_time=stamp, valid_for_s=0.75,
                                   dispatch_id=4711, auth_tag=bytes(range(32)))
    command.header.stamp = stamp
    return [telemetry, command]


def measure(msg: Any, n: int, rounds: int) -> dict[str, tuple[float, float]]:
    """``{implementation: (decode us, encode us)}`` for one message."""
    from rclpy.serialization import deserialize_message, serialize_message

    from pvq_nodes.ros.cdr import MessageCodec
    from scale.rosbags_codec import RosbagsCodec

    msg_type = type(msg)
    data = serialize_message(msg)
    codec, rosbags = MessageCodec(msg_type), RosbagsCodec(msg_type)
    record, rosbags_msg = codec.decode(data), rosbags.decode(data)
    for name, encoded in (("pvq codec", codec.encode(record)), ("rosbags", rosbags.encode(rosbags_msg))):
        if deserialize_message(encoded, msg_type) != msg:
            raise RuntimeError(f"{name} does not round-trip {msg_type.__name__}")
    return {
        "rclpy": (per_call_us(lambda: deserialize_message(data, msg_type), n, rounds),
                  per_call_us(lambda: serialize_message(msg), n, rounds)),
        "rosbags": (per_call_us(lambda: rosbags.decode(data), n, rounds),
                    per_call_us(lambda: rosbags.encode(rosbags_msg), n, rounds)),
        "pvq codec": (per_call_us(lambda: codec.decode(data), n, rounds),
                      per_call_us(lambda: codec.encode(record), n, rounds)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=5000, help="messages per round (default 5000)")
    parser.add_argument("--rounds", type=int, default=7, help="rounds; the median counts (default 7)")
    args = parser.parse_args(argv)
    machine = machine_info()
    print(f"{machine['cpu']}, Python {machine['python']}, rclpy {machine['rclpy']}, rosbags {machine['rosbags']}; "
          f"median of {args.rounds} rounds of {args.n} messages")
    print()
    print("| message | bytes | rclpy decode / encode, us | rosbags decode / encode, us | "
          "pvq codec decode / encode, us |")
    print("|---|---|---|---|---|")
    from rclpy.serialization import serialize_message

    for msg in sample_messages():
        figures = measure(msg, args.n, args.rounds)
        cells = " | ".join(f"{figures[k][0]:.1f} / {figures[k][1]:.1f}" for k in ("rclpy", "rosbags", "pvq codec"))
        print(f"| {type(msg).__name__} | {len(serialize_message(msg))} | {cells} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
