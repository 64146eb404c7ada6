"""What the HMI shows: the feeder's drawing, and the run's latest state as JSON, from the run's messages.

:class:`HmiView` takes ``(topic, message)`` pairs as a live subscriber or a bag replay hands them over (it reads
fields by name, so rclpy messages and decoded bag messages alike) and keeps the latest of everything: grid
state and the branch flows it implies, each plant's P, Q, Qcmd and capability, each meter's load and breakers,
link states, the dispatcher's status and alarm, security events, sim time and progress. It logs the changes an
operator must notice (a breaker, a link, a plant's fallback mode, an alarm, a security event) as events in sim
time, and keeps a bounded history for the time-series panels. :meth:`feeder` is the static drawing (bus
positions from :func:`pvq_nodes.core.one_line.tree_layout`); :meth:`snapshot` the live part.
"""

from __future__ import annotations

import math
import re
from collections import deque
from typing import Any

import numpy as np

from pvq_nodes.core.network import Network
from pvq_nodes.core.one_line import branch_flows, tree_layout

from .. import topics

__all__ = ["HISTORY_POINTS", "HmiView", "shown"]

#: points kept per time series; when full, every other one is dropped (the whole run stays, coarser)
HISTORY_POINTS = 4000
#: events kept (the newest)
EVENTS_KEPT = 500

MODES = ("dispatched", "hold_last", "unity_pf", "volt_var", "fixed_pf", "no_command")
INPUT_LINKS = ("ok", "stale", "lost")
LINK_STATES = ("up", "down", "degraded")
ALARMS = ("none", "opf_failed", "inputs_missing", "bad_input")

_INVERTER = re.compile(r"^/inverter/bus(\d+)/(telemetry|q_cmd)$")
_METER = re.compile(r"^/meter/bus(\d+)/telemetry$")


def shown(topic: str) -> bool:
    """Whether the HMI reads ``topic``."""
    return (topic in (topics.CLOCK, topics.SCENARIO_PROGRESS, topics.GRID_STATE, topics.FAULTS_LINK_STATE,
                      topics.DISPATCHER_STATUS, topics.SECURITY_EVENTS)
            or _INVERTER.match(topic) is not None or _METER.match(topic) is not None)


def _s(stamp: Any) -> float:
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def _name(names: tuple[str, ...], value: int) -> str:
    return names[value] if 0 <= value < len(names) else f"unknown ({value})"


def _num(value: float) -> float | None:
    """JSON has no NaN: a missing number is null."""
    value = float(value)
    return value if math.isfinite(value) else None


class HmiView:
    """The latest state of one run on ``network`` (see the module docstring)."""

    def __init__(self, network: Network, *, title: str = "", duration_s: float | None = None) -> None:
        self.network = network
        self.title = title or network.name
        self.duration_s = duration_s
        self._positions = tree_layout(network)
        self.t_s = 0.0
        self.grid: dict[str, Any] | None = None
        self._flows: dict[str, list[float | None]] | None = None     # of the grid state in _flows_of
        self._flows_of: dict[str, Any] | None = None
        self.inverters: dict[int, dict[str, Any]] = {}
        self.meters: dict[int, dict[str, Any]] = {}
        self.links: dict[str, dict[str, Any]] = {}
        self.dispatcher: dict[str, Any] | None = None
        self.security: dict[str, dict[str, Any]] = {}
        self.events: deque[dict[str, Any]] = deque(maxlen=EVENTS_KEPT)
        self.history: dict[str, list[float | None]] = {"t_s": [], "v_min_pu": [], "v_max_pu": [],
                                                       "p_substation_mw": [], "q_substation_mvar": [],
                                                       "losses_kw": []}
        self.messages = 0
        self.refused: dict[str, str] = {}

    # ---- the static drawing ------------------------------------------------------------------------------
    def feeder(self) -> dict[str, Any]:
        """Buses (number, name, position, voltage limits, kind) and branches (ends, rating) of the drawing."""
        net = self.network
        plants = set(net.inverter_buses)
        loads = set(net.load_buses)
        return {
            "title": self.title, "name": net.name, "duration_s": self.duration_s,
            "substation_bus": net.slack_bus.number,
            "buses": [{"bus": b.number, "name": b.name or str(b.number), "x": self._positions[b.number][0],
                       "y": self._positions[b.number][1], "v_min_pu": b.v_min_pu, "v_max_pu": b.v_max_pu,
                       "base_kv": b.base_kv, "plant": b.number in plants, "load": b.number in loads}
                      for b in net.buses],
            "branches": [{"from": br.from_bus, "to": br.to_bus, "rate_mva": br.rate_mva,
                          "transformer": bool(br.tap_ratio and br.tap_ratio != 1.0)} for br in net.branches],
        }

    # ---- messages ----------------------------------------------------------------------------------------
    def take(self, topic: str, msg: Any) -> None:
        """Take one message; topics the HMI does not show are ignored, and a message that lacks a field the
        HMI reads (a bag of an older pvq) is counted in :attr:`refused` with the reason, the others go on. The
        sim time shown is the latest of ``/clock``, ``/scenario/progress`` and the messages' stamps."""
        try:
            self._take(topic, msg)
        except (AttributeError, TypeError, ValueError) as exc:
            self.refused.setdefault(topic, f"{type(exc).__name__}: {exc}")

    def _take(self, topic: str, msg: Any) -> None:
        self.messages += 1
        header = getattr(msg, "header", None)
        if header is not None and shown(topic):
            self.t_s = max(self.t_s, _s(header.stamp))
        if topic == topics.CLOCK:
            self.t_s = max(self.t_s, _s(msg.clock))
        elif topic == topics.SCENARIO_PROGRESS:
            self.t_s = max(self.t_s, float(msg.data))
        elif topic == topics.GRID_STATE:
            self._take_grid(msg)
        elif match := _INVERTER.match(topic):
            if match.group(2) == "telemetry":
                self._take_inverter(int(match.group(1)), msg)
            else:
                plant = self.inverters.setdefault(int(match.group(1)), {"bus": int(match.group(1))})
                plant["q_cmd_sent_mvar"] = float(msg.q_mvar)
                plant["dispatch_id"] = int(msg.dispatch_id)
        elif match := _METER.match(topic):
            self._take_meter(int(match.group(1)), msg)
        elif topic == topics.FAULTS_LINK_STATE:
            self._take_link(msg)
        elif topic == topics.DISPATCHER_STATUS:
            self._take_dispatcher(msg)
        elif topic == topics.SECURITY_EVENTS:
            self._take_security(msg)

    def _event(self, t_s: float, kind: str, text: str) -> None:
        self.events.append({"t_s": t_s, "kind": kind, "text": text})

    def _take_grid(self, msg: Any) -> None:
        t_s = _s(msg.header.stamp)
        buses = [int(b) for b in msg.bus]
        v = [float(x) for x in msg.v_pu]
        angle = [float(x) for x in msg.angle_deg]
        converged = bool(msg.converged)
        if self.grid is not None and self.grid["converged"] and not converged:
            self._event(t_s, "grid", "power flow did not converge; voltages repeat the last solution")
        self.grid = {"t_s": t_s, "converged": converged, "bus": buses, "v_pu": v, "angle_deg": angle,
                     "v_substation_pu": float(msg.v_substation_pu), "p_substation_mw": float(msg.p_substation_mw),
                     "q_substation_mvar": float(msg.q_substation_mvar), "losses_kw": float(msg.losses_kw),
                     "losses_kvar": float(msg.losses_kvar), "setpoints_rejected": int(msg.setpoints_rejected)}
        self._record(t_s, min(v) if v else math.nan, max(v) if v else math.nan)

    def _record(self, t_s: float, v_min: float, v_max: float) -> None:
        grid = self.grid
        row = {"t_s": t_s, "v_min_pu": v_min, "v_max_pu": v_max, "p_substation_mw": grid["p_substation_mw"],
               "q_substation_mvar": grid["q_substation_mvar"], "losses_kw": grid["losses_kw"]}
        for bus, plant in self.inverters.items():
            row[f"q_mvar {bus}"] = plant.get("q_mvar", math.nan)
            row[f"q_cmd_mvar {bus}"] = plant.get("q_cmd_mvar", math.nan)
        n = len(self.history["t_s"])
        for key, value in row.items():
            self.history.setdefault(key, [None] * n).append(_num(value))
        for key, column in self.history.items():         # a plant first heard of later: pad its column
            if len(column) < n + 1:
                column.append(None)
        if n + 1 > HISTORY_POINTS:
            for key in self.history:
                self.history[key] = self.history[key][::2]

    def _take_inverter(self, bus: int, msg: Any) -> None:
        t_s = _s(msg.header.stamp)
        plant = self.inverters.setdefault(bus, {"bus": bus})
        mode, link = _name(MODES, int(msg.control_mode)), _name(INPUT_LINKS, int(msg.link_state))
        if plant.get("mode") not in (None, mode):
            self._event(t_s, "mode", f"plant at bus {bus}: {plant['mode']} -> {mode}")
        if plant.get("link") not in (None, link):
            self._event(t_s, "link", f"plant at bus {bus}: command link {plant['link']} -> {link}")
        plant.update({"t_s": t_s, "p_mw": float(msg.p_mw), "q_mvar": float(msg.q_mvar),
                      "q_cmd_mvar": float(msg.q_cmd_mvar), "s_rating_mva": float(msg.s_rating_mva),
                      "q_available_mvar": float(msg.q_available_mvar), "v_pu": float(msg.v_pu),
                      "irradiance_w_m2": float(msg.irradiance_w_m2), "mode": mode, "link": link,
                      "command_age_s": float(msg.command_age_s), "commands_rejected": int(msg.commands_rejected)})

    def _take_meter(self, bus: int, msg: Any) -> None:
        t_s = _s(msg.header.stamp)
        meter = self.meters.setdefault(bus, {"bus": bus})
        breakers = {str(n): bool(c) for n, c in zip(msg.breaker_names, msg.breaker_closed)}
        for name, closed in breakers.items():
            before = meter.get("breakers", {}).get(name)
            if before is not None and before != closed:
                self._event(t_s, "breaker", f"{name} at bus {bus} {'closed' if closed else 'opened'}")
        meter.update({"t_s": t_s, "p_mw": float(msg.p_mw), "q_mvar": float(msg.q_mvar), "v_pu": float(msg.v_pu),
                      "breakers": breakers})

    def _take_link(self, msg: Any) -> None:
        t_s = _s(msg.header.stamp)
        key = f"{msg.link} {msg.direction}"
        state = _name(LINK_STATES, int(msg.state))
        before = self.links.get(key, {}).get("state")
        if state != (before or "up"):
            self._event(t_s, "link", f"{key}: {before or 'up'} -> {state}")
        self.links[key] = {"link": str(msg.link), "direction": str(msg.direction), "state": state, "t_s": t_s,
                           "loss_pct": float(msg.loss_pct), "latency_s": float(msg.latency_s),
                           "delivered": int(msg.delivered), "dropped": int(msg.dropped)}

    def _take_dispatcher(self, msg: Any) -> None:
        t_s = _s(msg.header.stamp)
        alarm = _name(ALARMS, int(msg.alarm))
        before = self.dispatcher["alarm"] if self.dispatcher else "none"
        if alarm != before:
            text = f": {msg.alarm_text}" if alarm != "none" and msg.alarm_text else ""
            self._event(t_s, "alarm", f"dispatcher alarm {before} -> {alarm}{text}")
        self.dispatcher = {
            "t_s": t_s, "dispatch_id": int(msg.dispatch_id), "enabled": bool(msg.enabled),
            "solver_status": str(msg.solver_status), "success": bool(msg.success), "solve_ms": float(msg.solve_ms),
            "objective_losses_kw": _num(msg.objective_losses_kw), "v_substation_pu": float(msg.v_substation_pu),
            "alarm": alarm, "alarm_text": str(msg.alarm_text),
            "missing_inputs": [str(x) for x in msg.missing_inputs],
            "unavailable_inputs": [str(x) for x in msg.unavailable_inputs]}

    def _take_security(self, msg: Any) -> None:
        key = f"{msg.reporter} {msg.kind} {msg.source}"
        if key not in self.security:
            self._event(_s(msg.header.stamp), "security", f"{msg.reporter}: {msg.kind} from {msg.source}: "
                                                          f"{msg.detail}")
        self.security[key] = {"reporter": str(msg.reporter), "kind": str(msg.kind), "source": str(msg.source),
                              "detail": str(msg.detail), "count": int(msg.count), "first_s": float(msg.first_s)}

    # ---- the live part -----------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """Everything the page shows now (JSON-ready; NaN as null)."""
        progress = (min(1.0, self.t_s / self.duration_s) if self.duration_s else None)
        return {
            "t_s": self.t_s, "progress": progress, "messages": self.messages, "grid": self.grid,
            "flows": self.flows(), "inverters": [self._plant_json(p) for _, p in sorted(self.inverters.items())],
            "meters": [m for _, m in sorted(self.meters.items())],
            "links": [v for _, v in sorted(self.links.items())], "dispatcher": self.dispatcher,
            "security": list(self.security.values()), "events": list(self.events), "refused": self.refused,
        }

    def flows(self) -> dict[str, list[float | None]] | None:
        """The branch flows of the latest grid state that has every bus of the case (computed when a snapshot
        asks, not at every grid state: the page is pushed far less often than the grid is solved)."""
        grid = self.grid
        if grid is not None and grid is not self._flows_of and grid["bus"] == self.network.bus_numbers:
            flows = branch_flows(self.network, np.array(grid["v_pu"]), np.array(grid["angle_deg"]))
            self._flows_of = grid
            self._flows = {"p_from_mw": [_num(x) for x in flows.p_from_mw],
                           "q_from_mvar": [_num(x) for x in flows.q_from_mvar],
                           "loading_pct": [_num(x) for x in flows.loading_pct]}
        return self._flows

    def history_json(self) -> dict[str, list[float | None]]:
        """The time series so far (``t_s`` and one list per series, equally long)."""
        return {key: list(column) for key, column in self.history.items()}

    @staticmethod
    def _plant_json(plant: dict[str, Any]) -> dict[str, Any]:
        return {k: (_num(v) if isinstance(v, float) else v) for k, v in plant.items()}
