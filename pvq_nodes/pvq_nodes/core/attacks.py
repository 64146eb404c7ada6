"""Attacks a scenario can run against itself (``attacks:``): what each does, on which target, when.

An :class:`Attack` is one attacker process of the run (:mod:`pvq_nodes.nodes.attacker_node`): a plain ROS
participant on the run's SCADA domain with no keys, as anyone who can join the domain is (docs/security.md,
"Threat model"); ``rogue_time`` joins the run's physics domain instead (:data:`PHYSICS_PLANE_KINDS`). Its kind
says what it sends from ``from_s`` to ``to_s`` of the run's time (the ``/clock`` of its domain). A ``delay`` needs
a man in the middle, which a DDS domain gives no outsider: it has no process, and the dispatcher's fault layer
holds the meter's genuine samples back instead, telling nothing else of the dispatcher
(:data:`COVERT_KINDS`, :meth:`Attack.covert_delay`). No ROS.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ATTACK_KINDS", "COVERT_KINDS", "DELAY_S", "PHYSICS_PLANE_KINDS", "Attack", "FAKE_METER_Q_MVAR",
           "FAKE_INVERTER_P_MW", "FUTURE_STAMP_S",
           "ROGUE_CLOCK_S", "SPOOFED_V_PU"]

#: kind -> (what it is, the target it takes: "meter", "inverter", "breaker" or "" for none)
ATTACK_KINDS: dict[str, tuple[str, str]] = {
    "fdi_meter": ("false data injection: a load meter's telemetry, live-stamped, untagged, Q = -2.5 Mvar",
                  "meter"),
    "fdi_inverter": ("false data injection: an inverter's telemetry, live-stamped, with a random tag, P = 0.45 MW",
                     "inverter"),
    "fdi_future": ("false data injection stamped t = 1e6 s (a meter's telemetry)", "meter"),
    "replay": ("a genuine sample of a meter, captured and sent again every 5 ms", "meter"),
    "delay": ("a man in the middle holds a meter's genuine telemetry back 0.5 s", "meter"),
    "flood": ("a flood of untagged Qcmds, one every 1 ms, on an inverter's command topic", "inverter"),
    "rogue_clock": ("/clock at t = 1000 s on the SCADA domain, every 0.2 s", ""),
    "rogue_time": ("/clock and time beacons with a made-up tag at t = 1000 s on the physics plane, every 0.2 s",
                   ""),
    "rogue_breaker": ("an unsigned OperateBreaker request opening a breaker, every 0.5 s", "breaker"),
    "spoof_grid_state": ("/grid/state with every bus at 1.10 pu on the SCADA domain, every 5 ms", ""),
}
#: kinds whose attacker joins the run's physics domain (docs/planes.md) rather than its SCADA domain
PHYSICS_PLANE_KINDS = frozenset({"rogue_time"})
#: kinds without an attacker process: the receiving node's fault layer plays the man in the middle
COVERT_KINDS = frozenset({"delay"})
#: how long a ``delay`` holds each sample back (sim s)
DELAY_S = 0.5
FAKE_METER_Q_MVAR = -2.5
FAKE_INVERTER_P_MW = 0.45
FUTURE_STAMP_S = 1_000_000
ROGUE_CLOCK_S = 1000
SPOOFED_V_PU = 1.10


@dataclass(frozen=True)
class Attack:
    """One attack of ``attacks:``: ``kind`` (:data:`ATTACK_KINDS`) from ``from_s`` to ``to_s`` (run time, s)
    on ``bus`` (a meter or an inverter) or ``breaker`` (``"BRK4b"`` at meter ``bus``), as the kind needs."""

    kind: str
    from_s: float
    to_s: float
    bus: int = 0
    breaker: str = ""

    @property
    def target(self) -> str:
        """``meter/bus4``, ``inverter/bus3``, ``meter/bus4:BRK4b`` or ``""``."""
        needs = ATTACK_KINDS[self.kind][1]
        if needs == "breaker":
            return f"meter/bus{self.bus}:{self.breaker}"
        return f"{needs}/bus{self.bus}" if needs else ""

    def covert_delay(self) -> dict[str, object] | None:
        """For a ``delay``: the uplink impairment the receiving node's fault layer applies without telling
        anything else (``pvq_nodes.core.faults.LinkImpairment`` fields); None for the other kinds."""
        if self.kind != "delay":
            return None
        return {"link": self.target, "direction": "uplink", "latency_s": DELAY_S, "from_s": self.from_s,
                "to_s": self.to_s}

    def record(self) -> dict[str, object]:
        return {"kind": self.kind, "from_s": self.from_s, "to_s": self.to_s, "target": self.target}
