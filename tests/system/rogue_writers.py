"""A rogue participant on a run's SCADA domain that writes where only pvq's owners write (issue 16's rogue clock,
spoofed grid state and supervision switch-off), for tests/system/test_rogue_writers.py. A plain rclpy process:

- ``/clock`` at t = 1000 s, four packets (as in issue 16), then one every 0.2 s of wall time;
- ``/grid/state``: every bus at 1.10 pu, losses 0, every 5 ms of wall time;
- ``/meter/bus4/telemetry`` with the default QoS (no deadline, no lease), claiming Q = -2.5 Mvar: DDS cannot
  connect it to the dispatcher's supervised reader.

With ``--physics`` (started on the run's physics domain) it writes the world's time and state instead: ``/clock``
at t = 1000 s and time beacons at t = 1000 s with a made-up tag, both as above, and ``/grid/state`` at 1.10 pu
every 0.2 s.

Runs until SIGINT; prints ``sent <count>`` at the end.
"""

from __future__ import annotations

import sys

from pvq_msgs.msg import FeederState, LoadMeterTelemetry, TimeBeacon
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from tests.system.rogue_telemetry import run_rogue

ROGUE_TIME_S = 1000
ROGUE_V_PU = 1.10


class Rogue(Node):
    def __init__(self, physics: bool = False) -> None:
        super().__init__("rogue_writers")
        self.sent = 0
        self.clock = self.create_publisher(Clock, "/clock", QoSProfile(depth=1,
                                           reliability=ReliabilityPolicy.BEST_EFFORT))
        self.state = self.create_publisher(FeederState, "/grid/state", QoSProfile(depth=5,
                                           reliability=ReliabilityPolicy.RELIABLE))
        if physics:
            self.beacon = self.create_publisher(TimeBeacon, "/physics/time_beacon", QoSProfile(
                depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
            for _ in range(4):
                self.send_clock()
            self.create_timer(0.2, self.send_clock)
            self.create_timer(0.2, self.send_state)
            return
        self.beacon = None
        self.meter4 = self.create_publisher(LoadMeterTelemetry, "/meter/bus4/telemetry", QoSProfile(depth=10))
        for _ in range(4):
            self.send_clock()
        self.create_timer(0.2, self.send_clock)
        self.create_timer(0.005, self.send_fakes)

    def send_clock(self) -> None:
        msg = Clock()
        msg.clock.sec = ROGUE_TIME_S
        self.clock.publish(msg)
        self.sent += 1
        if self.beacon is not None:
            self.beacon.publish(TimeBeacon(clock=msg.clock, sequence=1_000_000 + self.sent, auth_tag=[7] * 32))
            self.sent += 1

    def send_state(self) -> None:
        state = FeederState(bus=[1, 2, 3, 4, 5, 6], v_pu=[ROGUE_V_PU] * 6, converged=True, losses_kw=0.0,
                            v_substation_pu=ROGUE_V_PU)
        state.header.stamp = self.get_clock().now().to_msg()
        self.state.publish(state)
        self.sent += 1

    def send_fakes(self) -> None:
        self.send_state()
        meter = LoadMeterTelemetry(bus=4, p_mw=3.0, q_mvar=-2.5, v_pu=1.0)
        self.meter4.publish(meter)
        self.sent += 1


def main() -> int:
    physics = "--physics" in sys.argv[1:]
    run_rogue(lambda: Rogue(physics), lambda node: f"sent {node.sent}")


if __name__ == "__main__":
    sys.exit(main())
