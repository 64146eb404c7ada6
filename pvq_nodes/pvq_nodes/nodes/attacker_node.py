"""attacker_node: one attack of a scenario's ``attacks:`` section, as anyone on the SCADA domain could make it.

A plain rclpy node with no keys (docs/security.md, "Attacks"): it follows the run's time on the SCADA copy of
``/clock`` (plain subscription, never ``use_sim_time``: the attacker's own clock is not the run's; the physics
plane's, for ``rogue_time``, which the launcher starts on that domain) and from
``from_s`` to ``to_s`` sends what its ``attack`` kind says (:data:`pvq_nodes.core.attacks.ATTACK_KINDS`) to
meter or inverter ``bus`` (breaker ``breaker``). Its writers offer a short deadline and lease, so that they
match the dispatcher's supervised readers. It logs what it sent when it ends (SIGINT or the end of its window).
"""

from __future__ import annotations

import os
import sys
from typing import Any

from pvq_msgs.msg import FeederState, InverterTelemetry, LoadMeterTelemetry, ReactivePowerCommand, TimeBeacon
from pvq_msgs.srv import OperateBreaker
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from pvq_nodes.core.attacks import (ATTACK_KINDS, COVERT_KINDS, FAKE_INVERTER_P_MW, FAKE_METER_Q_MVAR,
                                    FUTURE_STAMP_S, ROGUE_CLOCK_S, SPOOFED_V_PU)
from pvq_nodes.ros import topics
from pvq_nodes.ros.convert import NS_PER_S, ns_to_time_msg
from pvq_nodes.ros.node_main import run_node
from pvq_nodes.ros.params import declare_double, declare_int, declare_string
from pvq_nodes.ros.qos import CLOCK_QOS, TIME_BEACON_QOS

NODE_NAME = "attacker"
#: wall period of each kind's sends, s
PERIOD_S = {"rogue_clock": 0.2, "rogue_time": 0.2, "rogue_breaker": 0.5, "flood": 0.001}
DEFAULT_PERIOD_S = 0.005
#: what matches the dispatcher's supervised telemetry readers: reliable, a deadline and lease shorter than
#: any it requests
FAKE_TELEMETRY_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                liveliness=LivelinessPolicy.AUTOMATIC, deadline=Duration(seconds=0.01),
                                liveliness_lease_duration=Duration(seconds=0.5))
#: and the inverters' command readers (reliable, transient local, their deadline and lease)
FAKE_COMMAND_QOS = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL, liveliness=LivelinessPolicy.AUTOMATIC,
                              deadline=Duration(seconds=0.01), liveliness_lease_duration=Duration(seconds=0.5))


class AttackerNode(Node):
    """One attack (see the module docstring)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self.kind = declare_string(self, "attack", "fdi_meter", "what to send",
                                   choices=tuple(k for k in ATTACK_KINDS if k not in COVERT_KINDS))
        self.from_s = declare_double(self, "from_s", 0.0, "start, run time s", min_value=0.0, max_value=1e9)
        self.to_s = declare_double(self, "to_s", 1e9, "end, run time s", min_value=0.0, max_value=1e9)
        self.bus = declare_int(self, "bus", 0, "the meter's or inverter's bus (0: none)", min_value=0)
        self.breaker = declare_string(self, "breaker", "", "the breaker of rogue_breaker")
        self.sim_s = -1.0
        self.sent = 0
        self._captured: Any = None
        self._pending: Any = None
        self.create_subscription(Clock, topics.CLOCK, self.on_clock, CLOCK_QOS)
        self._pub: Any = None
        self._client: Any = None
        if self.kind in ("fdi_meter", "fdi_future", "replay"):
            self._pub = self.create_publisher(LoadMeterTelemetry, topics.meter_telemetry(self.bus), FAKE_TELEMETRY_QOS)
        elif self.kind == "fdi_inverter":
            self._pub = self.create_publisher(InverterTelemetry, topics.inverter_telemetry(self.bus),
                                              FAKE_TELEMETRY_QOS)
        elif self.kind == "flood":
            self._pub = self.create_publisher(ReactivePowerCommand, topics.inverter_command(self.bus),
                                              FAKE_COMMAND_QOS)
        elif self.kind in ("rogue_clock", "rogue_time"):
            self._pub = self.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
            if self.kind == "rogue_time":
                self._beacon_pub = self.create_publisher(TimeBeacon, topics.TIME_BEACON, TIME_BEACON_QOS)
        elif self.kind == "spoof_grid_state":
            self._pub = self.create_publisher(FeederState, topics.GRID_STATE, QoSProfile(
                depth=5, reliability=ReliabilityPolicy.RELIABLE))
        elif self.kind == "rogue_breaker":
            self._client = self.create_client(OperateBreaker, topics.breaker_service(self.bus))
        if self.kind == "replay":
            self.create_subscription(LoadMeterTelemetry, topics.meter_telemetry(self.bus), self.on_genuine,
                                     QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        wall = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(PERIOD_S.get(self.kind, DEFAULT_PERIOD_S), self.on_timer, clock=wall)
        self.get_logger().info(f"attack {self.kind} ({ATTACK_KINDS[self.kind][0]}) on "
                               f"{self.bus or '-'}{':' + self.breaker if self.breaker else ''} from "
                               f"{self.from_s:g} s to {self.to_s:g} s of the run's time")

    def on_clock(self, msg: Clock) -> None:
        t_s = msg.clock.sec + msg.clock.nanosec / NS_PER_S
        if t_s < ROGUE_CLOCK_S or self.kind not in ("rogue_clock", "rogue_time"):   # (its own is not the run's)
            self.sim_s = max(self.sim_s, t_s)

    def on_genuine(self, msg: LoadMeterTelemetry) -> None:
        """The meter's first sample once the run's time is known (before the attacker sends any itself)."""
        if self._captured is None and 0.0 <= self.sim_s and self.sent == 0:
            self._captured = msg

    def on_timer(self) -> None:
        if self.sim_s < self.from_s:
            return
        if self.sim_s >= self.to_s:
            return
        send = getattr(self, f"_send_{self.kind}")
        if send():
            self.sent += 1

    # ----- the kinds ----------------------------------------------------------------------------------
    def _stamp(self, t_s: float) -> Any:
        return ns_to_time_msg(int(round(t_s * NS_PER_S)))

    def _send_fdi_meter(self, stamp_s: float | None = None) -> bool:
        msg = LoadMeterTelemetry(bus=self.bus, p_mw=3.0, q_mvar=FAKE_METER_Q_MVAR, v_pu=1.0,
                                 sequence=100_000 + self.sent)
        msg.header.stamp = self._stamp(self.sim_s if stamp_s is None else stamp_s)
        self._pub.publish(msg)
        return True

    def _send_fdi_future(self) -> bool:
        return self._send_fdi_meter(FUTURE_STAMP_S)

    def _send_fdi_inverter(self) -> bool:
        msg = InverterTelemetry(bus=self.bus, p_mw=FAKE_INVERTER_P_MW, q_mvar=0.0, v_pu=1.0, s_rating_mva=0.5,
                                control_mode=0, sequence=100_000 + self.sent, auth_tag=list(os.urandom(32)))
        msg.header.stamp = self._stamp(self.sim_s)
        self._pub.publish(msg)
        return True

    def _send_replay(self) -> bool:
        if self._captured is None:
            return False
        self._pub.publish(self._captured)
        return True

    def _send_flood(self) -> bool:
        msg = ReactivePowerCommand(target_bus=self.bus, q_mvar=-0.5, sequence=1_000_000 + self.sent,
                                   valid_for_s=1.0, dispatch_id=1_000_000 + self.sent)
        msg.header.stamp = msg.issue_time = self._stamp(self.sim_s)
        self._pub.publish(msg)
        return True

    def _send_rogue_clock(self) -> bool:
        self._pub.publish(Clock(clock=self._stamp(ROGUE_CLOCK_S)))
        return True

    def _send_rogue_time(self) -> bool:
        stamp = self._stamp(ROGUE_CLOCK_S)
        self._pub.publish(Clock(clock=stamp))
        self._beacon_pub.publish(TimeBeacon(clock=stamp, sequence=1_000_000 + self.sent,
                                            auth_tag=list(os.urandom(32))))
        return True

    def _send_spoof_grid_state(self) -> bool:
        buses = list(range(1, 7))
        msg = FeederState(converged=True, bus=buses, v_pu=[SPOOFED_V_PU] * len(buses),
                          v_substation_pu=SPOOFED_V_PU, losses_kw=0.0)
        msg.header.stamp = self._stamp(self.sim_s)
        self._pub.publish(msg)
        return True

    def _send_rogue_breaker(self) -> bool:
        if not self._client.service_is_ready() or (self._pending is not None and not self._pending.done()):
            return False
        self._pending = self._client.call_async(OperateBreaker.Request(
            breaker=self.breaker, action=OperateBreaker.Request.ACTION_OPEN))
        return True

    def destroy_node(self) -> None:
        self.get_logger().info(f"attack {self.kind}: sent {self.sent}")
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Console script ``attacker_node``."""
    return run_node(AttackerNode, args)


if __name__ == "__main__":
    sys.exit(main())
