"""Communication faults of the emulated SCADA links, without ROS: what to impair, and the per-message decision.

A *link* joins one field device and the dispatcher (``inverter/bus<N>``, ``meter/bus<N>``, ``substation``);
it has two *directions*: ``uplink`` (telemetry, device -> dispatcher) and ``downlink`` (commands and
setpoints, dispatcher -> device). The node that *receives* over a link applies its impairment to what DDS
delivered (kernel netem is not available on these machines), so the physics coupling (the feeder solver
reads the same telemetry topics) is never impaired.

INTERFACE (fixed by the lead; see docs/architecture.md "Communication faults"). The data types below are the
contract between the scenario loader, the fault layer (:mod:`pvq_nodes.ros.impaired`) and the nodes.

This module imports no ROS code; time is always an argument.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

__all__ = [
    "DIRECTIONS",
    "FaultSpecError",
    "LinkFaultTable",
    "LinkImpairment",
    "Outage",
]

#: The two directions of a link.
DIRECTIONS = ("uplink", "downlink")


class FaultSpecError(ValueError):
    """A fault description that cannot be used; the message names the field and the value."""


@dataclass(frozen=True)
class Outage:
    """The link carries nothing in ``[from_s, to_s)`` of sim time."""

    from_s: float
    to_s: float


@dataclass(frozen=True)
class LinkImpairment:
    """What one direction of one link suffers.

    :ivar link: ``inverter/bus<N>``, ``meter/bus<N>`` or ``substation``.
    :ivar direction: ``uplink`` or ``downlink``.
    :ivar outages: windows in which every message is dropped.
    :ivar loss_pct: share of messages dropped at random (0-100) while ``from_s <= t < to_s``.
    :ivar latency_s: delay added to every delivered message in that window.
    :ivar jitter_s: a further delay, uniform in ``[0, jitter_s]``, in that window.
    :ivar from_s: start of the window of loss, latency and jitter (sim time).
    :ivar to_s: its end (``None`` = to the end of the run).
    """

    link: str
    direction: str
    outages: tuple[Outage, ...] = ()
    loss_pct: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    from_s: float = 0.0
    to_s: float | None = None


@dataclass(frozen=True)
class LinkFaultTable:
    """Every impairment of a run (or the part of it one receiving node applies), and the seed.

    The JSON form (the ``link_faults`` node parameter) is
    ``{"seed": 1, "links": [{"link": "inverter/bus5", "direction": "downlink", "outages": [[0.6, 1.2]],
    "loss_pct": 0.0, "latency_s": 0.0, "jitter_s": 0.0, "from_s": 0.0, "to_s": null}, ...]}``.
    """

    seed: int = 0
    links: tuple[LinkImpairment, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError  # implemented by the fault-layer work

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "LinkFaultTable":
        raise NotImplementedError  # implemented by the fault-layer work
