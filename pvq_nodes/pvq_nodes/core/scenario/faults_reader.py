"""Reader of the ``faults`` section: link impairments (outages, loss, latency, jitter per link and direction),
scheduled process kills and restarts, and network-namespace faults (docs/comm-loss.md).

``faults.links`` is expanded to one :class:`LinkImpairment` per link and direction; events are checked against
the run's nodes (the clock and the recorder cannot be killed, a node that is down cannot be killed again).
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from typing import Any, Mapping, Sequence

from ..fault_events import KILL_SIGNALS, LINK_ACTIONS, NetworkAction, NetworkFaults, ProcessEvent
from ..faults import DIRECTIONS, LinkFaultTable, LinkImpairment, Outage
from ..names import (NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, NODE_RECORDER, NODE_SCENARIO_CLOCK, SUBSTATION_LINK,
                     inverter_link_name, meter_link_name)
from ..profiles import short_repr
from .errors import format_number
from .fields import FieldReader, Segment
from .model import DispatchSpec, LoadSpec, PlantSpec, run_node_names

__all__ = ["FAULTS_KEYS", "NETWORK_FAULT_KEYS", "read_faults"]

UPLINK, DOWNLINK = DIRECTIONS
#: Keywords of ``faults.links``: every device link, and every direction a link has.
ALL_LINKS = "all"
BOTH_DIRECTIONS = "both"
_DEVICE_LINK_RE = re.compile(r"(inverter|meter)/bus(\d+)")
FAULTS_KEYS = ("seed", "links", "events", "network")
_LINK_KEYS = ("link", "direction", "outages", "loss_pct", "latency_s", "jitter_s", "from_s", "to_s")
_OUTAGE_KEYS = ("from_s", "to_s")
_EVENT_KEYS = ("at_s", "kill", "signal", "restart_after_s")
NETWORK_FAULT_KEYS = ("hosts", "actions")
_NETWORK_ACTION_KEYS = ("at_s", "host", "link", "loss_pct")
MAX_SEED = 2**63 - 1


def read_faults(value: Any, plants: Sequence[PlantSpec], loads: Sequence[LoadSpec], dispatch: DispatchSpec,
                duration_s: float, ctx: FieldReader
                ) -> tuple[LinkFaultTable, tuple[ProcessEvent, ...], NetworkFaults]:
    """The ``faults`` section: link impairments (expanded), process events, network-namespace faults."""
    at = ("faults",)
    raw = ctx.mapping(value if value is not None else {}, at, FAULTS_KEYS)
    seed = 0
    if raw.get("seed") is not None:
        seed = ctx.integer(raw["seed"], at + ("seed",))
        if not 0 <= seed <= MAX_SEED:
            raise ctx.error(at + ("seed",), f"must be within [0, 2**63 - 1], got {seed}")
    links = _read_links(raw.get("links"), plants, loads, duration_s, ctx)
    nodes = run_node_names([p.bus for p in plants], [ld.bus for ld in loads], dispatch.mode)
    events = _read_events(raw.get("events"), nodes, dispatch, duration_s, ctx)
    network = _read_network_faults(raw.get("network"), plants, loads, duration_s, ctx)
    return LinkFaultTable(seed=seed, links=links), events, network


def _read_links(value: Any, plants: Sequence[PlantSpec], loads: Sequence[LoadSpec], duration_s: float,
                ctx: FieldReader) -> tuple[LinkImpairment, ...]:
    """``faults.links`` expanded to one :class:`LinkImpairment` per link and direction.

    ``all`` is every inverter and meter link; ``both`` every direction the link has (meters have no
    downlink, the substation no uplink). Entries that reach the same link and direction are merged: their
    outages add up, and at most one of them may set loss, latency or jitter.
    """
    at = ("faults", "links")
    entries = ctx.sequence(value if value is not None else [], at, "link impairments {link, direction, ...}")
    plant_buses = [p.bus for p in plants]
    meter_buses = [ld.bus for ld in loads]
    merged: dict[tuple[str, str], tuple[LinkImpairment, int]] = {}
    for i, entry in enumerate(entries):
        where = at + (i,)
        raw = ctx.mapping(entry, where, _LINK_KEYS, required=("link",))
        targets = _link_targets(raw, where, plant_buses, meter_buses, ctx)
        outages = _read_outages(raw.get("outages"), where + ("outages",), duration_s, ctx)
        loss_pct = ctx.number(raw.get("loss_pct", 0.0), where + ("loss_pct",), ge=0.0, le=100.0, unit=" %")
        latency_s = ctx.number(raw.get("latency_s", 0.0), where + ("latency_s",), ge=0.0)
        jitter_s = ctx.number(raw.get("jitter_s", 0.0), where + ("jitter_s",), ge=0.0)
        from_s = ctx.number(raw.get("from_s", 0.0), where + ("from_s",), ge=0.0)
        if from_s > duration_s:
            raise ctx.error(where + ("from_s",), f"must be <= duration_s = {format_number(duration_s)}, "
                                                 f"got {format_number(from_s)}")
        to_s = None
        if raw.get("to_s") is not None:
            to_s = ctx.number(raw["to_s"], where + ("to_s",))
            if not to_s > from_s:
                raise ctx.error(where + ("to_s",), f"must be > from_s = {format_number(from_s)}, "
                                                   f"got {format_number(to_s)}")
        for link, direction in targets:
            new = LinkImpairment(link=link, direction=direction, outages=outages, loss_pct=loss_pct,
                                 latency_s=latency_s, jitter_s=jitter_s, from_s=from_s, to_s=to_s)
            key = (link, direction)
            if key not in merged:
                merged[key] = (new, i)
                continue
            old, j = merged[key]
            if _window_effects(old) and _window_effects(new):
                raise ctx.error(where, f"{link} {direction} already has loss/latency/jitter from faults.links[{j}]; "
                                       f"only one entry per link and direction may set them")
            window = new if _window_effects(new) else old
            both = tuple(sorted(old.outages + new.outages, key=lambda o: (o.from_s, o.to_s)))
            merged[key] = (replace(window, outages=both), j if window is old else i)
    return tuple(imp for imp, _ in merged.values())


def _window_effects(imp: LinkImpairment) -> bool:
    return imp.loss_pct > 0.0 or imp.latency_s > 0.0 or imp.jitter_s > 0.0


def _link_targets(raw: Mapping[str, Any], where: tuple[Segment, ...], plant_buses: Sequence[int],
                  meter_buses: Sequence[int], ctx: FieldReader) -> list[tuple[str, str]]:
    """The ``(link, direction)`` pairs one ``faults.links`` entry names."""
    link = ctx.string(raw["link"], where + ("link",))
    direction = ctx.string(raw.get("direction", BOTH_DIRECTIONS), where + ("direction",))
    if direction not in (*DIRECTIONS, BOTH_DIRECTIONS):
        raise ctx.error(where + ("direction",), f"must be one of {', '.join((*DIRECTIONS, BOTH_DIRECTIONS))}, "
                                                f"got {short_repr(direction)}")
    wanted = DIRECTIONS if direction == BOTH_DIRECTIONS else (direction,)
    if link == ALL_LINKS:
        links = [(inverter_link_name(b), DIRECTIONS) for b in plant_buses]
        links += [(meter_link_name(b), (UPLINK,)) for b in meter_buses]
        return [(name, d) for name, has in links for d in wanted if d in has]
    if link == SUBSTATION_LINK:
        has: tuple[str, ...] = (DOWNLINK,)
    else:
        match = _DEVICE_LINK_RE.fullmatch(link)
        if match is None:
            raise ctx.error(where + ("link",), f"must be inverter/bus<N>, meter/bus<N>, substation or all, "
                                               f"got {short_repr(link)}")
        kind, bus = match.group(1), int(match.group(2))
        if kind == "inverter" and bus not in plant_buses:
            raise ctx.error(where + ("link",), f"bus {bus} has no plant (plant buses: {list(plant_buses)})")
        if kind == "meter" and bus not in meter_buses:
            raise ctx.error(where + ("link",), f"bus {bus} has no load meter (meter buses: "
                                               f"{list(meter_buses) or 'none'})")
        link = inverter_link_name(bus) if kind == "inverter" else meter_link_name(bus)   # no leading zeros
        has = DIRECTIONS if kind == "inverter" else (UPLINK,)
    if direction != BOTH_DIRECTIONS and direction not in has:
        raise ctx.error(where + ("direction",), f"{link} has no {direction} (it has: {', '.join(has)})")
    return [(link, d) for d in wanted if d in has]


def _read_outages(value: Any, segments: tuple[Segment, ...], duration_s: float, ctx: FieldReader) -> tuple[Outage, ...]:
    entries = ctx.sequence(value if value is not None else [], segments, "outages {from_s, to_s}")
    outages: list[Outage] = []
    for k, entry in enumerate(entries):
        where = segments + (k,)
        raw = ctx.mapping(entry, where, _OUTAGE_KEYS, required=_OUTAGE_KEYS)
        from_s = ctx.number(raw["from_s"], where + ("from_s",))
        if not 0.0 <= from_s <= duration_s:
            raise ctx.error(where + ("from_s",), f"must be within [0, duration_s = {format_number(duration_s)}], "
                                                 f"got {format_number(from_s)}")
        to_s = ctx.number(raw["to_s"], where + ("to_s",))
        if not to_s > from_s:
            raise ctx.error(where + ("to_s",), f"must be > from_s = {format_number(from_s)}, got {format_number(to_s)}")
        outages.append(Outage(from_s=from_s, to_s=to_s))
    return tuple(sorted(outages, key=lambda o: (o.from_s, o.to_s)))


def _read_events(value: Any, nodes: Sequence[str], dispatch: DispatchSpec, duration_s: float,
                 ctx: FieldReader) -> tuple[ProcessEvent, ...]:
    """``faults.events``: process kills (and restarts) of the run's nodes, sorted by ``at_s``.

    A node cannot be killed again while it is down (before its restart, or at all after a kill without one).
    """
    at = ("faults", "events")
    entries = ctx.sequence(value if value is not None else [], at, "events {at_s, kill, signal, restart_after_s}")
    killable = [n for n in nodes if n not in (NODE_SCENARIO_CLOCK, NODE_RECORDER)]
    events: list[tuple[ProcessEvent, int]] = []
    for i, entry in enumerate(entries):
        where = at + (i,)
        raw = ctx.mapping(entry, where, _EVENT_KEYS, required=("at_s", "kill"))
        at_s = ctx.number(raw["at_s"], where + ("at_s",))
        if not 0.0 <= at_s <= duration_s:
            raise ctx.error(where + ("at_s",), f"must be within [0, duration_s = {format_number(duration_s)}], "
                                               f"got {format_number(at_s)}")
        node = ctx.string(raw["kill"], where + ("kill",))
        if node not in killable:
            if node in (NODE_SCENARIO_CLOCK, NODE_RECORDER):
                why = "the run's time base" if node == NODE_SCENARIO_CLOCK else "it writes the bag"
                raise ctx.error(where + ("kill",), f"{node} cannot be killed ({why}); nodes: {', '.join(killable)}")
            note = " (not started in dispatch.mode local)" if node == NODE_OPF_DISPATCHER else ""
            raise ctx.error(where + ("kill",), f"no node {short_repr(node)} in this run{note}; nodes: "
                                               f"{', '.join(killable)}")
        signal = ctx.string(raw.get("signal", KILL_SIGNALS[0]), where + ("signal",))
        if signal not in KILL_SIGNALS:
            raise ctx.error(where + ("signal",), f"must be one of {', '.join(KILL_SIGNALS)}, got {short_repr(signal)}")
        restart = None
        if raw.get("restart_after_s") is not None:
            restart = ctx.number(raw["restart_after_s"], where + ("restart_after_s",), gt=0.0)
        events.append((ProcessEvent(at_s=at_s, node=node, signal=signal, restart_after_s=restart), i))
    events.sort(key=lambda e: e[0].at_s)
    down_until: dict[str, tuple[float, int]] = {}
    for event, i in events:
        if event.node in down_until:
            until, j = down_until[event.node]
            if event.at_s <= until:
                end = "for good" if math.isinf(until) else f"until {format_number(until)} s"
                raise ctx.error(at + (i, "at_s"), f"{event.node} is down {end} (faults.events[{j}]); it cannot be "
                                                  f"killed at {format_number(event.at_s)} s")
        until = math.inf if event.restart_after_s is None else event.at_s + event.restart_after_s
        down_until[event.node] = (until, i)
    return tuple(e for e, _ in events)


def _read_network_faults(value: Any, plants: Sequence[PlantSpec], loads: Sequence[LoadSpec], duration_s: float,
                         ctx: FieldReader) -> NetworkFaults:
    """``faults.network``: the nodes run in their own network namespace, and the timed link actions."""
    at = ("faults", "network")
    raw = ctx.mapping(value if value is not None else {}, at, NETWORK_FAULT_KEYS)
    # any node but the clock and the recorder (the launcher's side of the run) may have a test host of its own:
    # field devices, and for a multi-host run also the dispatcher and the feeder solver
    devices = [p.node_name for p in plants] + [ld.node_name for ld in loads] + [NODE_FEEDER_SOLVER,
                                                                              NODE_OPF_DISPATCHER]
    hosts: list[str] = []
    for k, entry in enumerate(ctx.sequence(raw.get("hosts") or [], at + ("hosts",), "node names")):
        host = ctx.string(entry, at + ("hosts", k))
        if host not in devices:
            raise ctx.error(at + ("hosts", k), f"must be a node of this run other than scenario_clock and "
                                               f"recorder ({', '.join(devices)}), got {short_repr(host)}")
        if host in hosts:
            raise ctx.error(at + ("hosts", k), f"{host} listed twice")
        hosts.append(host)
    actions: list[NetworkAction] = []
    for k, entry in enumerate(ctx.sequence(raw.get("actions") or [], at + ("actions",),
                                           "actions {at_s, host, link, loss_pct}")):
        where = at + ("actions", k)
        act = ctx.mapping(entry, where, _NETWORK_ACTION_KEYS, required=("at_s", "host"))
        at_s = ctx.number(act["at_s"], where + ("at_s",))
        if not 0.0 <= at_s <= duration_s:
            raise ctx.error(where + ("at_s",), f"must be within [0, duration_s = {format_number(duration_s)}], "
                                               f"got {format_number(at_s)}")
        host = ctx.string(act["host"], where + ("host",))
        if host not in hosts:
            raise ctx.error(where + ("host",), f"{short_repr(host)} is not in faults.network.hosts "
                                               f"({', '.join(hosts) or 'none'})")
        link = None
        if act.get("link") is not None:
            link = ctx.string(act["link"], where + ("link",))
            if link not in LINK_ACTIONS:
                raise ctx.error(where + ("link",), f"must be one of {', '.join(LINK_ACTIONS)}, got {short_repr(link)}")
        loss_pct = None
        if act.get("loss_pct") is not None:
            loss_pct = ctx.number(act["loss_pct"], where + ("loss_pct",), ge=0.0, le=100.0, unit=" %")
        if link is None and loss_pct is None:
            raise ctx.error(where, "sets nothing: give link (down|up) and/or loss_pct")
        actions.append(NetworkAction(at_s=at_s, host=host, link=link, loss_pct=loss_pct))
    actions.sort(key=lambda a: a.at_s)
    return NetworkFaults(hosts=tuple(hosts), actions=tuple(actions))
