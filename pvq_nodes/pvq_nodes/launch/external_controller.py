"""The launcher's side of ``dispatch.mode: external``: the run's contract file, and the wait for the controller.

Before any node starts, :func:`write_contract` writes ``<run>/controller.json``: what a controller of the
user's needs to join this run (domain id, its node name, the keystore, the run's session id, the topics, the
timing; schema in docs/controllers.md, "External controllers"). :func:`wait_for_controller` then holds the
clock until the controller's node publishes every inverter's Qcmd topic: the run fails, naming what is
missing, when the node never joins, and goes on with a warning when it joined but leaves some inverters
uncommanded. No ROS (the graph comes through the launcher's graph watcher).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Protocol

from pvq_nodes.core.auth import controller_device
from pvq_nodes.core.scenario import Scenario
from pvq_nodes.ros import topics

from .supervisor import StartupTimeout

__all__ = ["CONTRACT_FILE", "CONTRACT_FORMAT", "CONTRACT_VERSION", "contract", "wait_for_controller",
           "write_contract"]

CONTRACT_FILE = "controller.json"
CONTRACT_FORMAT = "pvq-controller-contract"
CONTRACT_VERSION = 1


class _Graph(Protocol):
    def node_names(self) -> set[str]: ...

    def published_topics(self, node_name: str) -> set[str]: ...

    def spin(self, timeout_s: float) -> None: ...


def contract(scenario: Scenario, domain_id: int) -> dict[str, Any]:
    """The contract of one external-controller run (``scenario`` as the run uses it: its keystore and session
    set by :meth:`~pvq_nodes.core.scenario.model.SecuritySpec.for_run`)."""
    name = scenario.dispatch.external
    if not name:
        raise ValueError(f"scenario {scenario.name!r} is not in dispatch mode external")
    security = scenario.security
    d = scenario.dispatch
    return {
        "format": CONTRACT_FORMAT, "version": CONTRACT_VERSION, "controller": name, "domain_id": int(domain_id),
        "scenario": scenario.name, "network": str(scenario.network_path), "duration_s": scenario.duration_s,
        "real_time_factor": scenario.real_time_factor,
        "authentication": {
            "enabled": bool(security.enabled), "require_auth": bool(security.require_auth),
            "keystore": str(security.keystore) if security.enabled and security.keystore else None,
            "key": controller_device(name) if security.enabled else None, "session": security.session},
        "timing": {"period_s": d.period_s, "first_at_s": d.first_at_s, "command_valid_for_s": d.command_valid_for_s,
                   "clock": topics.CLOCK},
        "qos": _writer_qos(scenario),
        "plants": [{"bus": p.bus, "s_rating_mva": p.s_rating_mva, "command": topics.inverter_command(p.bus),
                    "telemetry": topics.inverter_telemetry(p.bus)} for p in scenario.plants],
        "meters": [{"bus": ld.bus, "telemetry": topics.meter_telemetry(ld.bus)} for ld in scenario.loads],
        "setpoint": topics.SUBSTATION_SETPOINT,
        "security_events": topics.SECURITY_EVENTS,
    }


def _writer_qos(scenario: Scenario) -> dict[str, Any]:
    """What the controller's writers must offer on top of ``COMMAND_WRITER_QOS`` (reliable, transient local,
    keep last 1): a deadline and a liveliness lease (wall s) no longer than any device requests; the
    deadline is one dispatch period, as pvq's own dispatcher offers (0 = none)."""
    leases = [p.liveliness_lease_s for p in scenario.plants if p.liveliness_lease_s > 0.0]
    return {"reliability": "reliable", "durability": "transient_local", "history": "keep_last", "depth": 1,
            "liveliness": "automatic",
            "deadline_s": scenario.dispatch.period_s / scenario.real_time_factor,
            "liveliness_lease_s": min(leases) if leases else 0.0}


def write_contract(scenario: Scenario, domain_id: int, out_dir: Path) -> Path:
    """Write :func:`contract` to ``out_dir/controller.json`` (mode 0600: it names the keystore and the session,
    never a key) and return its path."""
    path = Path(out_dir) / CONTRACT_FILE
    text = json.dumps(contract(scenario, domain_id), indent=2) + "\n"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    return path


def wait_for_controller(scenario: Scenario, graph: _Graph, *, say: Callable[[str], None],
                        timeout_s: float | None = None) -> None:
    """Wait (wall time, at most ``dispatch.wait_for_controller_s``) until the controller's node publishes every
    plant's Qcmd topic.

    :raises StartupTimeout: the node did not join the ROS graph, or joined and publishes no Qcmd topic.
    """
    name = scenario.dispatch.external
    wanted = {topics.inverter_command(p.bus) for p in scenario.plants}
    limit_s = scenario.dispatch.wait_for_controller_s if timeout_s is None else float(timeout_s)
    deadline = time.monotonic() + limit_s
    while True:
        have = graph.published_topics(name) & wanted
        if have == wanted:
            return
        if time.monotonic() > deadline:
            break
        graph.spin(0.1)
    if name not in graph.node_names():
        raise StartupTimeout(f"the external controller {name!r} (dispatch.controller) did not join the ROS graph "
                             f"within {limit_s:g} s: start it with the run's controller.json (docs/controllers.md, "
                             f"\"External controllers\")")
    missing = sorted(wanted - have)
    if not have:
        raise StartupTimeout(f"the external controller {name!r} joined but publishes no Qcmd topic after "
                             f"{limit_s:g} s (expected {', '.join(sorted(wanted))})")
    say(f"pvq run: warning: the external controller {name!r} does not publish {', '.join(missing)}: those "
        f"inverters get no command")
