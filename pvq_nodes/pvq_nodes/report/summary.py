"""The numbers of one run, from its recorded messages: losses, utility Q, voltages, every dispatch.

Pure: no ROS, no files. :func:`series_from_messages` turns decoded messages (anything with the fields of the
pvq_msgs types: rosbags-decoded objects, rclpy messages, ``SimpleNamespace``) into a :class:`RunSeries` of
plain samples; :func:`summarize` turns a series into the JSON-ready summary; :func:`format_summary` into text.
Times are simulation seconds from each ``header.stamp``; sign conventions are those of
:mod:`pvq_nodes.core.network`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from pvq_nodes.core.security_events import tally

from .integrals import energy_kwh, trapezoid
from .realtime_health import realtime_health_lines

__all__ = [
    "CommandSample",
    "DispatchSample",
    "GridSample",
    "InverterSample",
    "MeterSample",
    "RunSeries",
    "SeriesError",
    "capability_excess_mvar",
    "dispatch_record",
    "energy_losses_kwh",
    "format_summary",
    "objective_comparison",
    "series_from_messages",
    "stamp_s",
    "summarize",
    "time_mean",
    "utility_q_stats",
    "voltage_range",
]

_INVERTER_TELEMETRY = re.compile(r"^/inverter/bus(\d+)/telemetry$")
_INVERTER_COMMAND = re.compile(r"^/inverter/bus(\d+)/q_cmd$")
_METER_TELEMETRY = re.compile(r"^/meter/bus(\d+)/telemetry$")
_AGENT_EXCHANGE = re.compile(r"^/agent/bus(\d+)/exchange$")
GRID_STATE = "/grid/state"
DISPATCHER_STATUS = "/dispatcher/status"
SECURITY_EVENTS = "/security/events"
SCENARIO_PROGRESS = "/scenario/progress"


class SeriesError(ValueError):
    """A message could not be read as the type its topic carries (the message names topic and field)."""


# ----- samples ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GridSample:
    """One ``/grid/state`` (FeederState): bus voltages and the substation's injection (generator convention)."""

    t_s: float
    converged: bool
    bus: tuple[int, ...]
    v_pu: tuple[float, ...]
    v_substation_pu: float
    p_substation_mw: float
    q_substation_mvar: float
    losses_kw: float
    setpoints_rejected: int = 0      # substation setpoints the feeder solver refused so far
    last_rejection: str = ""         # the latest refusal's reason


@dataclass(frozen=True)
class InverterSample:
    """One ``/inverter/bus<N>/telemetry``: actual P, Q and the command in force (generator convention)."""

    t_s: float
    bus: int
    p_mw: float
    q_mvar: float
    q_cmd_mvar: float
    s_rating_mva: float
    q_available_mvar: float
    v_pu: float
    irradiance_w_m2: float
    control_mode: int


@dataclass(frozen=True)
class MeterSample:
    """One ``/meter/bus<N>/telemetry`` (load convention)."""

    t_s: float
    bus: int
    p_mw: float
    q_mvar: float
    v_pu: float


@dataclass(frozen=True)
class CommandSample:
    """One ``/inverter/bus<N>/q_cmd`` as issued by the dispatcher."""

    t_s: float
    bus: int
    q_mvar: float
    dispatch_id: int


@dataclass(frozen=True)
class DispatchSample:
    """One ``/dispatcher/status``: the inputs a dispatch used and the commands it issued."""

    t_s: float
    dispatch_id: int
    enabled: bool
    status: str
    success: bool
    solve_ms: float
    v_substation_pu: float
    inverter_bus: tuple[int, ...]
    inverter_p_mw: tuple[float, ...]
    q_cmd_mvar: tuple[float, ...]
    load_bus: tuple[int, ...]
    load_p_mw: tuple[float, ...]
    load_q_mvar: tuple[float, ...]
    alarm: int = 0
    alarm_text: str = ""
    objective_losses_kw: float = math.nan  # the losses the dispatch's OPF found (NaN: none reported)
    #: telemetry refused by the dispatcher so far, by input and kind (DispatcherStatus.refusal_*)
    refusals: dict[str, dict[str, int]] = field(default_factory=dict)
    estimate_id: int = 0                   # the state estimate whose loads the dispatch used (0: none)


@dataclass
class RunSeries:
    """Every recorded sample of one run, each list in time order."""

    grid: list[GridSample] = field(default_factory=list)
    inverters: dict[int, list[InverterSample]] = field(default_factory=dict)
    meters: dict[int, list[MeterSample]] = field(default_factory=dict)
    commands: dict[int, list[CommandSample]] = field(default_factory=dict)
    dispatches: list[DispatchSample] = field(default_factory=list)
    progress_s: list[float] = field(default_factory=list)
    #: the ``/security/events`` messages in receive order, each as a dict of its fields
    security_events: list[dict[str, Any]] = field(default_factory=list)
    message_counts: dict[str, int] = field(default_factory=dict)
    #: mode distributed: each dispatch's compute of each agent, ms (``{dispatch_id: {bus: ms}}``)
    agent_compute_ms: dict[int, dict[int, float]] = field(default_factory=dict)

    def sort(self) -> "RunSeries":
        """Put every list in time order (stable); returns ``self``."""
        self.grid.sort(key=lambda s: s.t_s)
        self.dispatches.sort(key=lambda s: s.t_s)
        for group in (self.inverters, self.meters, self.commands):
            for samples in group.values():
                samples.sort(key=lambda s: s.t_s)
        return self


# ----- decoding ---------------------------------------------------------------------------------------------
def stamp_s(stamp: Any) -> float:
    """A ``builtin_interfaces/Time`` as seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def _get(msg: Any, name: str, topic: str) -> Any:
    try:
        return getattr(msg, name)
    except AttributeError:
        raise SeriesError(f"{topic}: message of type {type(msg).__name__} has no field {name!r}") from None


def _floats(msg: Any, name: str, topic: str) -> tuple[float, ...]:
    return tuple(float(v) for v in _get(msg, name, topic))


def _ints(msg: Any, name: str, topic: str) -> tuple[int, ...]:
    return tuple(int(v) for v in _get(msg, name, topic))


def _refusals(msg: Any) -> dict[str, dict[str, int]]:
    """DispatcherStatus' refusal arrays as ``{input: {kind: count}}`` (bags recorded before them: none)."""
    refused: dict[str, dict[str, int]] = {}
    for name, kind, count in zip(getattr(msg, "refusal_input", ()), getattr(msg, "refusal_kind", ()),
                                 getattr(msg, "refusal_count", ())):
        refused.setdefault(str(name), {})[str(kind)] = int(count)
    return refused


def _t(msg: Any, topic: str) -> float:
    return stamp_s(_get(_get(msg, "header", topic), "stamp", topic))


def is_series_topic(topic: str) -> bool:
    """True for a topic whose messages :func:`series_from_messages` reads (the others it only counts)."""
    return (topic in (GRID_STATE, DISPATCHER_STATUS, SCENARIO_PROGRESS, SECURITY_EVENTS)
            or any(r.match(topic) for r in (_INVERTER_TELEMETRY, _INVERTER_COMMAND, _METER_TELEMETRY,
                                            _AGENT_EXCHANGE)))


def series_from_messages(messages: Iterable[tuple[str, Any]]) -> RunSeries:
    """Sort decoded ``(topic, message)`` pairs of a run into a :class:`RunSeries` (unknown topics are counted only).

    :raises SeriesError: a message on a known topic lacks a field of its type.
    """
    series = RunSeries()
    for topic, msg in messages:
        series.message_counts[topic] = series.message_counts.get(topic, 0) + 1
        if topic == GRID_STATE:
            series.grid.append(GridSample(
                t_s=_t(msg, topic), converged=bool(_get(msg, "converged", topic)),
                bus=_ints(msg, "bus", topic), v_pu=_floats(msg, "v_pu", topic),
                v_substation_pu=float(_get(msg, "v_substation_pu", topic)),
                p_substation_mw=float(_get(msg, "p_substation_mw", topic)),
                q_substation_mvar=float(_get(msg, "q_substation_mvar", topic)),
                losses_kw=float(_get(msg, "losses_kw", topic)),
                # bags recorded before FeederState had the refusal fields: none counted
                setpoints_rejected=int(getattr(msg, "setpoints_rejected", 0)),
                last_rejection=str(getattr(msg, "last_rejection", ""))))
        elif topic == DISPATCHER_STATUS:
            series.dispatches.append(DispatchSample(
                t_s=_t(msg, topic), dispatch_id=int(_get(msg, "dispatch_id", topic)),
                enabled=bool(_get(msg, "enabled", topic)), status=str(_get(msg, "solver_status", topic)),
                success=bool(_get(msg, "success", topic)), solve_ms=float(_get(msg, "solve_ms", topic)),
                v_substation_pu=float(_get(msg, "v_substation_pu", topic)),
                inverter_bus=_ints(msg, "inverter_bus", topic), inverter_p_mw=_floats(msg, "inverter_p_mw", topic),
                q_cmd_mvar=_floats(msg, "q_cmd_mvar", topic), load_bus=_ints(msg, "load_bus", topic),
                load_p_mw=_floats(msg, "load_p_mw", topic), load_q_mvar=_floats(msg, "load_q_mvar", topic),
                alarm=int(_get(msg, "alarm", topic)), alarm_text=str(_get(msg, "alarm_text", topic)),
                objective_losses_kw=float(getattr(msg, "objective_losses_kw", math.nan)),
                refusals=_refusals(msg), estimate_id=int(getattr(msg, "estimate_id", 0))))
        elif topic == SCENARIO_PROGRESS:
            series.progress_s.append(float(_get(msg, "data", topic)))
        elif match := _AGENT_EXCHANGE.match(topic):
            per_agent = series.agent_compute_ms.setdefault(int(_get(msg, "dispatch_id", topic)), {})
            bus = int(match.group(1))
            per_agent[bus] = max(per_agent.get(bus, 0.0), float(_get(msg, "compute_ms", topic)))
        elif topic == SECURITY_EVENTS:
            series.security_events.append({name: _get(msg, name, topic) for name in
                                           ("reporter", "kind", "source", "detail", "count", "first_s")})
        elif match := _INVERTER_TELEMETRY.match(topic):
            bus = int(match.group(1))
            series.inverters.setdefault(bus, []).append(InverterSample(
                t_s=_t(msg, topic), bus=bus, p_mw=float(_get(msg, "p_mw", topic)),
                q_mvar=float(_get(msg, "q_mvar", topic)), q_cmd_mvar=float(_get(msg, "q_cmd_mvar", topic)),
                s_rating_mva=float(_get(msg, "s_rating_mva", topic)),
                q_available_mvar=float(_get(msg, "q_available_mvar", topic)),
                v_pu=float(_get(msg, "v_pu", topic)), irradiance_w_m2=float(_get(msg, "irradiance_w_m2", topic)),
                control_mode=int(_get(msg, "control_mode", topic))))
        elif match := _INVERTER_COMMAND.match(topic):
            bus = int(match.group(1))
            series.commands.setdefault(bus, []).append(CommandSample(
                t_s=_t(msg, topic), bus=bus, q_mvar=float(_get(msg, "q_mvar", topic)),
                dispatch_id=int(_get(msg, "dispatch_id", topic))))
        elif match := _METER_TELEMETRY.match(topic):
            bus = int(match.group(1))
            series.meters.setdefault(bus, []).append(MeterSample(
                t_s=_t(msg, topic), bus=bus, p_mw=float(_get(msg, "p_mw", topic)),
                q_mvar=float(_get(msg, "q_mvar", topic)), v_pu=float(_get(msg, "v_pu", topic))))
    return series.sort()


# ----- computations -----------------------------------------------------------------------------------------
def time_mean(t_s: Sequence[float], values: Sequence[float], *, t_from_s: float | None = None,
              t_to_s: float | None = None) -> float | None:
    """Time-weighted mean of samples (trapezoid rule) over the samples with ``t_from_s <= t <= t_to_s``.

    One sample in the window: its value. None: ``None``. Samples at equal times are averaged by the rule.
    """
    if len(t_s) != len(values):
        raise ValueError(f"time_mean: {len(t_s)} times but {len(values)} values")
    pairs = [(t, v) for t, v in zip(t_s, values)
             if (t_from_s is None or t >= t_from_s) and (t_to_s is None or t <= t_to_s)]
    if not pairs:
        return None
    times = [t for t, _ in pairs]
    vals = [v for _, v in pairs]
    span = times[-1] - times[0]
    if span <= 0:
        return sum(vals) / len(vals)
    return trapezoid(times, vals) / span


def energy_losses_kwh(grid: Sequence[GridSample], *, start_s: float | None = None,
                      end_s: float | None = None) -> float:
    """Integral of the feeder's active losses (``losses_kw``) over ``[start_s, end_s]`` in kWh, the first and
    last samples held to the edges (:func:`pvq_nodes.report.integrals.energy_kwh`, as ``experiment.json``);
    ``None``: from the first or to the last sample."""
    return energy_kwh([s.t_s for s in grid], [s.losses_kw for s in grid], start_s, end_s)


def utility_q_stats(grid: Sequence[GridSample], *, t_from_s: float | None = None) -> dict[str, float | None]:
    """``{mean, min, max}`` of the substation's reactive power (Mvar, generator convention) from ``t_from_s``.

    ``mean`` is time-weighted (see :func:`time_mean`); all ``None`` without samples.
    """
    window = [s for s in grid if t_from_s is None or s.t_s >= t_from_s]
    if not window:
        return {"mean": None, "min": None, "max": None}
    q = [s.q_substation_mvar for s in window]
    return {"mean": time_mean([s.t_s for s in window], q), "min": min(q), "max": max(q)}


def voltage_range(grid: Sequence[GridSample]) -> tuple[float | None, float | None]:
    """Lowest and highest bus voltage (pu) over every bus and every sample; ``(None, None)`` without samples."""
    values = [v for s in grid for v in s.v_pu]
    if not values:
        return None, None
    return min(values), max(values)


def capability_excess_mvar(samples: Sequence[InverterSample]) -> float | None:
    """Largest ``|q| - sqrt(S^2 - P^2)`` over the samples: positive = Q outside the inverter's capability."""
    worst = None
    for s in samples:
        limit = math.sqrt(max(0.0, s.s_rating_mva ** 2 - s.p_mw ** 2))
        excess = abs(s.q_mvar) - limit
        worst = excess if worst is None else max(worst, excess)
    return worst


def agents_record(series: RunSeries) -> dict[str, Any]:
    """Mode distributed: the agents' dispatches and the slowest agent's compute per dispatch (ms), from their
    messages in the bag."""
    slowest = [max(per_agent.values()) for per_agent in series.agent_compute_ms.values()]
    return {"dispatches": len(slowest), "compute_ms_mean": sum(slowest) / len(slowest),
            "compute_ms_max": max(slowest)}


def dispatch_record(d: DispatchSample) -> dict[str, Any]:
    """The JSON record of one dispatch: its inputs, commands, setpoint and status (bus keys as strings)."""
    return {
        "t_s": d.t_s,
        "dispatch_id": d.dispatch_id,
        "inputs": {
            "pv_p_mw": {str(bus): p for bus, p in zip(d.inverter_bus, d.inverter_p_mw)},
            "loads": {str(bus): [p, q] for bus, p, q in zip(d.load_bus, d.load_p_mw, d.load_q_mvar)},
        },
        "q_cmd_mvar": {str(bus): q for bus, q in zip(d.inverter_bus, d.q_cmd_mvar)},
        "v_substation_pu": d.v_substation_pu,
        "status": d.status,
        "success": d.success,
        "enabled": d.enabled,
        "solve_ms": d.solve_ms,
        "objective_losses_kw": d.objective_losses_kw if math.isfinite(d.objective_losses_kw) else None,
        "alarm": d.alarm,
        "alarm_text": d.alarm_text,
        "estimate_id": d.estimate_id,
    }


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "min": None, "max": None}
    return {"mean": sum(values) / len(values), "min": min(values), "max": max(values)}


def _finite_or_none(value: Any) -> Any:
    """JSON has no NaN/inf: map them to ``None`` (recursively)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


def summarize(series: RunSeries, *, scenario: str, network: str, duration_s: float, rtf: float,
              nodes: Mapping[str, int | None] | None = None, substation_bus: int | None = None,
              extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The summary of one run (the content of ``summary.json``).

    Keys: ``scenario``, ``network``, ``duration_s``, ``rtf``, ``energy_losses_kwh`` (over ``energy_interval_s``,
    ``[0, duration_s]``, as the experiments integrate), ``utility_q_mvar``
    ``{mean, min, max}``, ``utility_q_mvar_second_half_mean`` (from ``duration_s / 2`` on), ``v_min_pu``,
    ``v_max_pu``, ``dispatches`` (one :func:`dispatch_record` each, in time order, those of a restarted
    dispatcher too; empty without a dispatcher), ``inverters`` and ``meters`` (per bus: P/Q statistics),
    ``nodes`` ``{name: exit code}``, ``messages`` (count per topic), plus ``extra``.
    """
    v_min, v_max = voltage_range(series.grid)
    inverters = {}
    for bus, samples in sorted(series.inverters.items()):
        inverters[str(bus)] = {
            "p_mw": _stats([s.p_mw for s in samples]),
            "q_mvar": _stats([s.q_mvar for s in samples]),
            "s_rating_mva": samples[-1].s_rating_mva if samples else None,
            "max_capability_excess_mvar": capability_excess_mvar(samples),
            "samples": len(samples),
        }
    meters = {str(bus): {"p_mw": _stats([s.p_mw for s in samples]), "q_mvar": _stats([s.q_mvar for s in samples]),
                         "samples": len(samples)}
              for bus, samples in sorted(series.meters.items())}
    summary: dict[str, Any] = {
        "scenario": scenario,
        "network": network,
        "duration_s": float(duration_s),
        "rtf": float(rtf),
        "substation_bus": substation_bus,
        "energy_losses_kwh": energy_losses_kwh(series.grid, start_s=0.0, end_s=float(duration_s))
        if series.grid else None,
        "energy_interval_s": [0.0, float(duration_s)],
        "utility_q_mvar": utility_q_stats(series.grid),
        "utility_q_mvar_second_half_mean": utility_q_stats(series.grid, t_from_s=duration_s / 2)["mean"],
        "v_min_pu": v_min,
        "v_max_pu": v_max,
        "grid_states": len(series.grid),
        "grid_states_not_converged": sum(1 for s in series.grid if not s.converged),
        "setpoints_rejected": max((s.setpoints_rejected for s in series.grid), default=0),
        "telemetry_refused": series.dispatches[-1].refusals if series.dispatches else {},
        "security_events": tally(series.security_events),
        "setpoint_last_rejection": series.grid[-1].last_rejection if series.grid else "",
        "dispatches": [dispatch_record(d) for d in series.dispatches],
        **({"agents": agents_record(series)} if series.agent_compute_ms else {}),
        "inverters": inverters,
        "meters": meters,
        "nodes": dict(nodes or {}),
        "messages": dict(sorted(series.message_counts.items())),
    }
    summary.update(extra or {})
    return _finite_or_none(summary)


def objective_comparison(with_support: Mapping[str, Any], without_support: Mapping[str, Any]) -> dict[str, Any]:
    """The thesis section 5.4 numbers from the two runs' summaries (mean substation Q, second half of each run).

    ``utility_q_mvar_difference`` = without - with support: how much less reactive power the utility supplies
    when the inverters support the feeder (the thesis: roughly 1 Mvar).
    """
    q_with = with_support.get("utility_q_mvar_second_half_mean")
    q_without = without_support.get("utility_q_mvar_second_half_mean")
    difference = None if q_with is None or q_without is None else q_without - q_with
    return {
        "utility_q_mvar_with_support": q_with,
        "utility_q_mvar_without_support": q_without,
        "utility_q_mvar_difference": difference,
        "energy_losses_kwh_with_support": with_support.get("energy_losses_kwh"),
        "energy_losses_kwh_without_support": without_support.get("energy_losses_kwh"),
    }


# ----- text -------------------------------------------------------------------------------------------------
def security_text(security: Mapping[str, Any]) -> str:
    """One line for the ``security`` record of a run (``SecuritySpec.record()``, kept by launch.execution)."""
    mode = security.get("mode")
    if mode == "off":
        return "off (security.authenticate: false): commands, setpoint and telemetry not authenticated"
    where = ("per-run keystore " if mode == "per_run" else "keystore ") + str(security.get("keystore"))
    require = "untagged refused" if security.get("require_auth") else "transition mode: untagged accepted"
    session = security.get("session") or ""
    return f"HMAC-SHA256, {where}, session {session or '- (long-term keys)'}; {require}"


def security_events_text(events: Mapping[str, Any]) -> str:
    """``12: extra_writer 2 (/clock, /grid/state), telemetry_refused 10 (meter/bus4)`` for a run's tally."""
    sources: dict[str, list[str]] = {}
    for row in events.get("events") or []:
        names = sources.setdefault(str(row["kind"]), [])
        if row["source"] not in names:
            names.append(str(row["source"]))
    parts = []
    for kind, count in (events.get("by_kind") or {}).items():
        names = sources.get(kind, [])
        shown = ", ".join(names[:4]) + (f" +{len(names) - 4}" if len(names) > 4 else "")
        parts.append(f"{kind} {count}" + (f" ({shown})" if shown else ""))
    return f"{events.get('total', 0)}: " + ", ".join(parts)


def _num(value: Any, fmt: str = ".4f") -> str:
    return "-" if value is None else format(value, fmt)


def _pace_text(summary: Mapping[str, Any]) -> str:
    """How the run was paced: ``at real-time factor 0.5`` (realtime; a summary without ``pace`` is one), or
    ``in lock-step, as fast as the CPUs allow`` / ``in lock-step, at most real-time factor 2``."""
    if summary.get("pace") != "lockstep":
        return f"at real-time factor {_num(summary.get('rtf'), 'g')}"
    cap = summary.get("max_real_time_factor")
    return ("in lock-step, as fast as the CPUs allow" if not cap else
            f"in lock-step, at most real-time factor {_num(cap, 'g')}")


def format_summary(summary: Mapping[str, Any]) -> str:
    """``summary.txt``: the summary for people, one topic per block."""
    lines = [f"pvq run of scenario {summary.get('scenario')} on network {summary.get('network')}: "
             f"{_num(summary.get('duration_s'), '.2f')} s simulated {_pace_text(summary)}"]
    if summary.get("result"):
        lines.append(f"result: {summary['result']}")
        lines += [f"  degraded: {reason}" for reason in summary.get("degraded_reasons") or []]
    if "utility_q_mvar_with_support" in summary:  # the objective comparison (thesis 5.4)
        lines += ["",
                  "utility reactive power at the substation, mean over the second half of each run:",
                  f"  without inverter support  {_num(summary.get('utility_q_mvar_without_support'))} Mvar",
                  f"  with inverter support     {_num(summary.get('utility_q_mvar_with_support'))} Mvar",
                  f"  difference                {_num(summary.get('utility_q_mvar_difference'))} Mvar",
                  "", "the run with inverter support:"]
    q = summary.get("utility_q_mvar") or {}
    bus = summary.get("substation_bus")
    lines += [
        "",
        f"energy losses              {_num(summary.get('energy_losses_kwh'), '.6f')} kWh",
        f"utility Q{'' if bus is None else f' at Bus{bus}':<8}          mean {_num(q.get('mean'))}  "
        f"min {_num(q.get('min'))}  max {_num(q.get('max'))} Mvar  "
        f"(second half: {_num(summary.get('utility_q_mvar_second_half_mean'))})",
        f"bus voltages               min {_num(summary.get('v_min_pu'))}  max {_num(summary.get('v_max_pu'))} pu",
        f"grid states                {summary.get('grid_states', 0)} "
        f"({summary.get('grid_states_not_converged', 0)} not converged)",
    ]
    health = summary.get("realtime_health")
    if isinstance(health, Mapping):
        lines += [""] + realtime_health_lines(health, summary.get("pace"))
    security = summary.get("security")
    if isinstance(security, Mapping):
        lines.append(f"authentication             {security_text(security)}")
    refused = summary.get("telemetry_refused") or {}
    if refused:
        lines.append("telemetry refused          " + "; ".join(
            f"{name}: " + ", ".join(f"{count} {kind}" for kind, count in kinds.items())
            for name, kinds in refused.items()))
    events = summary.get("security_events") or {}
    if events.get("total"):
        lines.append(f"security events            {security_events_text(events)}")
    if summary.get("setpoints_rejected"):
        lines.append(f"substation setpoints       {summary['setpoints_rejected']} refused "
                     f"(last: {summary.get('setpoint_last_rejection') or '-'})")
    inverters = summary.get("inverters") or {}
    if inverters:
        lines += ["", "inverters (generator convention)        P mean     Q min     Q max   |Q| over capability"]
        for bus_key, inv in inverters.items():
            lines.append(f"  Bus{bus_key:<6} S = {_num(inv.get('s_rating_mva'), '.3f')} MVA        "
                         f"{_num(inv['p_mw']['mean']):>8}  {_num(inv['q_mvar']['min']):>8}  "
                         f"{_num(inv['q_mvar']['max']):>8}   {_num(inv.get('max_capability_excess_mvar'), '+.5f')}")
    meters = summary.get("meters") or {}
    if meters:
        lines += ["", "meters (load convention)      P min     P max     Q min     Q max"]
        for bus_key, met in meters.items():
            lines.append(f"  Bus{bus_key:<6}               {_num(met['p_mw']['min']):>8}  {_num(met['p_mw']['max']):>8}  "
                         f"{_num(met['q_mvar']['min']):>8}  {_num(met['q_mvar']['max']):>8}")
    dispatches = summary.get("dispatches") or []
    note = ""
    if summary.get("dispatch_mode") == "local":
        note = " (dispatch mode local: no dispatcher, every inverter on its local fallback)"
    elif summary.get("dispatch_mode") == "external":
        note = " (dispatch mode external: no pvq dispatcher; the controller's Qcmds are in the bag)"
    elif summary.get("agents"):
        agents = summary["agents"]
        note = (f" (dispatch mode distributed: no dispatcher; {agents['dispatches']} agent dispatches, the slowest "
                f"agent's compute {_num(agents['compute_ms_mean'], '.2f')} ms mean, "
                f"{_num(agents['compute_ms_max'], '.2f')} max; their messages and Qcmds are in the bag)")
    elif any(e.get("node") == "opf_dispatcher" and e.get("restarted_at_s") is not None
             for e in summary.get("process_events") or []):
        note = " (the dispatcher was restarted: its dispatch ids start again at 1)"
    lines += ["", f"dispatches: {len(dispatches)}{note}"]
    if dispatches:
        inv_buses = list(dispatches[0]["q_cmd_mvar"])
        load_buses = list(dispatches[0]["inputs"]["loads"])
        header = f"  {'t (s)':>6}  {'status':<26} {'ms':>6}  {'Vsub':>6}"
        header += "".join(f"  {'Qcmd' + b:>8}" for b in inv_buses)
        header += "".join(f"  {'Ppv' + b:>7}" for b in inv_buses)
        header += "".join(f"  {'P,Q load' + b:>14}" for b in load_buses)
        lines.append(header)
        for d in dispatches:
            row = (f"  {_num(d['t_s'], '6.2f')}  {str(d['status'])[:26]:<26} {_num(d['solve_ms'], '6.1f')}  "
                   f"{_num(d['v_substation_pu'], '6.4f')}")
            row += "".join(f"  {_num(d['q_cmd_mvar'].get(b), '8.4f')}" for b in inv_buses)
            row += "".join(f"  {_num(d['inputs']['pv_p_mw'].get(b), '7.4f')}" for b in inv_buses)
            for b in load_buses:
                p, q_load = d["inputs"]["loads"].get(b, [None, None])
                row += f"  {_num(p, '6.3f')},{_num(q_load, '7.3f')}"
            lines.append(row)
    events = summary.get("process_events") or []
    if events:
        lines += ["", "process events (sim s; wall s since the launcher started)"]
        for e in events:
            done = "" if e.get("executed_at_s") is None else (f" sent at {_num(e['executed_at_s'], '.3f')} "
                                                              f"(wall {_num(e.get('wall_s'), '.2f')})")
            ended = "" if e.get("ended") is None else f", ended by {e['ended']}"
            back = "" if e.get("restarted_at_s") is None else (f", restarted at {_num(e['restarted_at_s'], '.3f')} "
                                                               f"(wall {_num(e.get('restart_wall_s'), '.2f')})")
            lines.append(f"  {e.get('node')}: SIG{e.get('signal')} at {_num(e.get('at_s'), 'g')}{done}{ended}{back}"
                         f" -- {e.get('status')}")
    deaths = summary.get("node_deaths") or []
    if deaths:
        lines += ["", "unscheduled deaths"]
        for d in deaths:
            lines.append(f"  {d.get('node')}: {d.get('how')} at t = {_num(d.get('at_s'), '.2f')} s sim"
                         f"{' (the run went on)' if d.get('tolerated') else ' (the run stopped)'}")
    nodes = summary.get("nodes") or {}
    if nodes:
        lines += ["", "nodes (exit code): " + ", ".join(f"{name} {code}" for name, code in nodes.items())]
    return "\n".join(lines) + "\n"
