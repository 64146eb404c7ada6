"""A rogue participant on a run's SCADA domain that injects telemetry (issue 16's false data injection), for
tests/system/test_rogue_telemetry.py. A plain rclpy process with no keys:

Its writers are reliable and offer a 50 ms deadline and a 0.5 s lease, so that they match the dispatcher's
supervised telemetry readers.

- ``live``: every 5 ms of wall time, once the run's sim time is past 0.2 s, fake samples stamped with the
  current sim time: meter bus4 claiming Q = -2.5 Mvar (untagged), inverter bus3 claiming P = 0.45 MW with 32
  random bytes as its tag; and, after 1.0 s, bus6's first genuine sample (tag and all) replayed.
- ``future``: the same fakes, untagged, stamped t = 1e6 s.

Runs until SIGINT or ``--until`` s of sim time; prints ``sent <fakes> replayed <replays>`` at the end.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from typing import Any, Callable, NoReturn

import rclpy
from pvq_msgs.msg import InverterTelemetry, LoadMeterTelemetry
from rclpy.node import Node
from rclpy.duration import Duration
from rclpy.qos import LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

START_S = 0.2
REPLAY_AFTER_S = 1.0
FUTURE_S = 1_000_000


class Rogue(Node):
    def __init__(self, mode: str, until_s: float) -> None:
        super().__init__("rogue_telemetry")
        self.mode, self.until_s = mode, until_s
        self.sim_s = -1.0
        self.sent = self.replayed = 0
        self.captured: LoadMeterTelemetry | None = None
        # offered deadline and lease shorter than any the dispatcher asks for: matched on its supervised readers
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, liveliness=LivelinessPolicy.AUTOMATIC,
                         deadline=Duration(seconds=0.05), liveliness_lease_duration=Duration(seconds=0.5))
        self.meter4 = self.create_publisher(LoadMeterTelemetry, "/meter/bus4/telemetry", qos)
        self.meter6 = self.create_publisher(LoadMeterTelemetry, "/meter/bus6/telemetry", qos)
        self.inverter3 = self.create_publisher(InverterTelemetry, "/inverter/bus3/telemetry", qos)
        self.create_subscription(Clock, "/clock", self.on_clock, QoSProfile(depth=10,
                                 reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_subscription(LoadMeterTelemetry, "/meter/bus6/telemetry", self.on_meter6,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_timer(0.005, self.on_timer)

    def on_clock(self, msg: Clock) -> None:
        self.sim_s = msg.clock.sec + msg.clock.nanosec * 1e-9

    def on_meter6(self, msg: LoadMeterTelemetry) -> None:
        if self.captured is None and len(msg.auth_tag) > 0:
            self.captured = msg

    def on_timer(self) -> None:
        if self.sim_s < START_S:
            return
        if self.sim_s >= self.until_s:
            raise SystemExit(0)
        stamp_s = FUTURE_S if self.mode == "future" else self.sim_s
        sec, nanosec = int(stamp_s), int(round((stamp_s - int(stamp_s)) * 1e9)) % 1_000_000_000
        meter = LoadMeterTelemetry(bus=4, p_mw=3.0, q_mvar=-2.5, v_pu=1.0, sequence=10_000 + self.sent)
        meter.header.stamp.sec, meter.header.stamp.nanosec = sec, nanosec
        self.meter4.publish(meter)
        inverter = InverterTelemetry(bus=3, p_mw=0.45, q_mvar=0.0, v_pu=1.0, s_rating_mva=0.5, control_mode=0,
                                     sequence=10_000 + self.sent)
        inverter.header.stamp.sec, inverter.header.stamp.nanosec = sec, nanosec
        if self.mode == "live":
            inverter.auth_tag = list(os.urandom(32))
        self.inverter3.publish(inverter)
        self.sent += 1
        if self.mode == "live" and self.captured is not None and self.sim_s > REPLAY_AFTER_S:
            self.meter6.publish(self.captured)
            self.replayed += 1


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--mode", choices=("live", "future"), required=True)
    parser.add_argument("--until", type=float, default=1e9)
    args = parser.parse_args()
    run_rogue(lambda: Rogue(args.mode, args.until), lambda node: f"sent {node.sent} replayed {node.replayed}")


def run_rogue(make: Callable[[], Node], said: Callable[[Any], str]) -> NoReturn:
    """Spin the rogue node ``make()`` until SIGINT (or it raises SystemExit), print ``said(node)`` and leave
    without DDS teardown (docs/launcher.md, "Leaving without DDS teardown"); the rogues of tests/system share it."""
    rclpy.init()
    node = make()
    signal.signal(signal.SIGINT, lambda *_: (_ for _ in ()).throw(SystemExit(0)))
    try:
        rclpy.spin(node)
    except SystemExit:
        pass
    print(said(node), flush=True)
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
