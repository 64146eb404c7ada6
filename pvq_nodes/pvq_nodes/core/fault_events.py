"""Scheduled process and network faults of a run (the ``faults.events`` and ``faults.network`` scenario keys).

The launcher executes them at sim time: :class:`ProcessEvent` kills (and optionally restarts) a node
process; :class:`NetworkAction` cuts or restores the link of a test host (a network namespace the run made),
or sets a random packet loss on it with nftables. See docs/architecture.md "Communication faults".

This module imports no ROS code.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["KILL_SIGNALS", "LINK_ACTIONS", "NetworkAction", "NetworkFaults", "ProcessEvent"]

#: Signals a process event may send, by name.
KILL_SIGNALS = ("KILL", "TERM", "INT")

#: What a network action may do to a host's link.
LINK_ACTIONS = ("down", "up")


@dataclass(frozen=True)
class ProcessEvent:
    """Send ``signal`` to the process of node ``node`` at sim time ``at_s``; restart it ``restart_after_s``
    of sim time later (``None``: it stays down, and the run does not fail because of it)."""

    at_s: float
    node: str
    signal: str = "KILL"
    restart_after_s: float | None = None


@dataclass(frozen=True)
class NetworkAction:
    """At sim time ``at_s``, on test host ``host`` (a node name listed in :attr:`NetworkFaults.hosts`): set its
    link ``"down"`` or ``"up"`` (``link``), and/or set its random packet loss to ``loss_pct`` percent (0 removes
    it). At least one of the two is given."""

    at_s: float
    host: str
    link: str | None = None
    loss_pct: float | None = None


@dataclass(frozen=True)
class NetworkFaults:
    """Nodes that run in their own network namespace, and what happens to their links."""

    hosts: tuple[str, ...] = ()
    actions: tuple[NetworkAction, ...] = ()

    @property
    def enabled(self) -> bool:
        return bool(self.hosts)
