"""What the grid pays for a communication fault: the metrics of one run and the comparison table.

Pure: no ROS, no files. :func:`run_metrics` reduces the decoded messages of one run to the numbers of one
``experiment.json`` record; :func:`compare` adds the comparisons with the full-communication OPF and the
no-support baselines; :func:`format_table` prints the records as a table. The metrics are defined in
docs/bag.md (Reports) and summarised in docs/comm-loss.md.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

__all__ = ["RunMetrics", "V_HIGH_PU", "V_LOW_PU", "compare", "format_table", "run_metrics"]

V_LOW_PU = 0.95
V_HIGH_PU = 1.05

MODE_DISPATCHED = 0
FALLBACK_MODES = (1, 2, 3, 4)          # HOLD_LAST, UNITY_PF, VOLT_VAR, FIXED_PF (pvq_msgs/InverterTelemetry)
MODE_NAMES = {0: "dispatched", 1: "hold_last", 2: "unity_pf", 3: "volt_var", 4: "fixed_pf", 5: "no_command"}

_INVERTER_TELEMETRY = re.compile(r"^/inverter/bus(\d+)/telemetry$")
GRID_STATE = "/grid/state"
LINK_STATE = "/faults/link_state"


def _stamp_s(msg: Any) -> float:
    stamp = msg.header.stamp
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


@dataclass
class _Samples:
    grid_t: list[float] = field(default_factory=list)
    losses_kw: list[float] = field(default_factory=list)
    q_sub_mvar: list[float] = field(default_factory=list)
    v_pu: list[tuple[float, ...]] = field(default_factory=list)
    inverter: dict[int, list[tuple[float, int, float]]] = field(default_factory=dict)   # (t, mode, age)
    link_states: int = 0
    link_dropped: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class RunMetrics:
    """The numbers of one run (defined in docs/bag.md, Reports)."""

    energy_loss_kwh: float | None
    voltage_violation_pu_s: float | None
    utility_q_mvarh: float | None
    max_command_age_s: float | None
    fallback_s: float
    recovery_s: float | None
    recovered: bool
    link_state_messages: int
    dropped_messages: int
    modes_seen: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        return {
            "energy_loss_kwh": self.energy_loss_kwh,
            "voltage_violation_pu_s": self.voltage_violation_pu_s,
            "utility_q_mvarh": self.utility_q_mvarh,
            "max_command_age_s": self.max_command_age_s,
            "fallback_s": self.fallback_s,
            "recovery_s": self.recovery_s,
            "recovered": self.recovered,
            "link_state_messages": self.link_state_messages,
            "dropped_messages": self.dropped_messages,
            "modes_seen": list(self.modes_seen),
        }


def _collect(messages: Iterable[tuple[str, Any]]) -> _Samples:
    s = _Samples()
    for topic, msg in messages:
        if topic == GRID_STATE:
            s.grid_t.append(_stamp_s(msg))
            s.losses_kw.append(float(msg.losses_kw))
            s.q_sub_mvar.append(float(msg.q_substation_mvar))
            s.v_pu.append(tuple(float(v) for v in msg.v_pu))
        elif topic == LINK_STATE:
            s.link_states += 1
            key = f"{msg.link}/{msg.direction}"
            s.link_dropped[key] = max(s.link_dropped.get(key, 0), int(msg.dropped))
        elif match := _INVERTER_TELEMETRY.match(topic):
            s.inverter.setdefault(int(match.group(1)), []).append(
                (_stamp_s(msg), int(msg.control_mode), float(msg.command_age_s)))
    order = sorted(range(len(s.grid_t)), key=lambda k: s.grid_t[k])
    s.grid_t = [s.grid_t[k] for k in order]
    s.losses_kw = [s.losses_kw[k] for k in order]
    s.q_sub_mvar = [s.q_sub_mvar[k] for k in order]
    s.v_pu = [s.v_pu[k] for k in order]
    for samples in s.inverter.values():
        samples.sort(key=lambda x: x[0])
    return s


def _window(t: Sequence[float], y: Sequence[Any], t_from: float | None, t_to: float | None
            ) -> tuple[list[float], list[Any]]:
    """The samples inside ``[t_from, t_to]`` with the first and last held out to the edges."""
    a = t[0] if t_from is None else t_from
    b = t[-1] if t_to is None else t_to
    inside = [(tk, yk) for tk, yk in zip(t, y) if a <= tk <= b]
    before = [(tk, yk) for tk, yk in zip(t, y) if tk < a]
    after = [(tk, yk) for tk, yk in zip(t, y) if tk > b]
    first = before[-1][1] if before else (inside[0][1] if inside else after[0][1])
    last = after[0][1] if after else (inside[-1][1] if inside else before[-1][1])
    times = [a] + [tk for tk, _ in inside] + [b]
    values = [first] + [yk for _, yk in inside] + [last]
    return times, values


def _trapezoid(t: Sequence[float], y: Sequence[float]) -> float:
    return sum(0.5 * (y[k] + y[k + 1]) * (t[k + 1] - t[k]) for k in range(len(t) - 1))


def _violation_pu_s(t: Sequence[float], v: Sequence[tuple[float, ...]]) -> float:
    total = 0.0
    for k in range(len(t) - 1):
        outside = sum(max(0.0, x - V_HIGH_PU) + max(0.0, V_LOW_PU - x) for x in v[k] if math.isfinite(x))
        total += outside * (t[k + 1] - t[k])
    return total


def _fallback_s(samples: Sequence[tuple[float, int, float]]) -> float:
    return sum(samples[k + 1][0] - samples[k][0] for k in range(len(samples) - 1)
               if samples[k][1] in FALLBACK_MODES)


def _all_dispatched_from(inverter: Mapping[int, Sequence[tuple[float, int, float]]], t_from: float,
                         t_to: float) -> tuple[float | None, bool]:
    """``(time from which every inverter stays DISPATCHED up to t_to, whether any was out at t_from)``.

    The merged timeline of samples in ``[t_from, t_to)`` is walked; the state of each inverter is its latest
    sample (its sample just before ``t_from`` to begin with).
    """
    state: dict[int, int] = {}
    events: list[tuple[float, int, int]] = []
    for bus, samples in inverter.items():
        before = [m for (t, m, _a) in samples if t < t_from]
        state[bus] = before[-1] if before else MODE_DISPATCHED
        events.extend((t, bus, m) for (t, m, _a) in samples if t_from <= t < t_to)
    events.sort()
    out_at_start = any(m != MODE_DISPATCHED for m in state.values())
    since: float | None = t_from if not out_at_start else None
    for t, bus, mode in events:
        state[bus] = mode
        if all(m == MODE_DISPATCHED for m in state.values()):
            if since is None:
                since = t
        else:
            since = None
    return since, out_at_start


def run_metrics(messages: Iterable[tuple[str, Any]], *, clear_times_s: Sequence[float] = (),
                end_s: float | None = None, start_s: float | None = None) -> RunMetrics:
    """The metrics of one run from its decoded ``(topic, message)`` pairs (any order).

    :param clear_times_s: sim times at which a fault cleared (see ``recovery_s`` in docs/bag.md).
    :param start_s: start of the integration window (default: the first grid sample).
    :param end_s: end of the run and of the window (default: the last grid sample).
    """
    s = _collect(messages)
    has_grid = len(s.grid_t) >= 1 and (len(s.grid_t) >= 2 or (start_s is not None and end_s is not None))
    end = end_s if end_s is not None else (s.grid_t[-1] if s.grid_t else 0.0)
    if has_grid:
        t_loss, losses = _window(s.grid_t, s.losses_kw, start_s, end_s)
        t_q, q_sub = _window(s.grid_t, s.q_sub_mvar, start_s, end_s)
        t_v, v_pu = _window(s.grid_t, s.v_pu, start_s, end_s)
    ages = [a for samples in s.inverter.values() for (_t, _m, a) in samples if a >= 0 and math.isfinite(a)]
    modes = sorted({m for samples in s.inverter.values() for (_t, m, _a) in samples})
    recovery: float | None = None
    recovered = True
    clears = sorted(c for c in clear_times_s if c < end)
    for k, clear in enumerate(clears):
        until = clears[k + 1] if k + 1 < len(clears) else end + 1e-9
        since, _out = _all_dispatched_from(s.inverter, clear, until)
        if since is None:
            recovered = False
            recovery = None
            break
        recovery = max(recovery or 0.0, since - clear)
    return RunMetrics(
        energy_loss_kwh=_trapezoid(t_loss, losses) / 3600.0 if has_grid else None,
        voltage_violation_pu_s=_violation_pu_s(t_v, v_pu) if has_grid else None,
        utility_q_mvarh=_trapezoid(t_q, q_sub) / 3600.0 if has_grid else None,
        max_command_age_s=max(ages) if ages else None,
        fallback_s=sum(_fallback_s(samples) for samples in s.inverter.values()),
        recovery_s=recovery if clears else None,
        recovered=recovered if clears else True,
        link_state_messages=s.link_states,
        dropped_messages=sum(s.link_dropped.values()),
        modes_seen=tuple(MODE_NAMES.get(m, str(m)) for m in modes),
    )


def _pct(value: float | None, reference: float | None) -> float | None:
    if value is None or reference is None or reference == 0:
        return None
    return 100.0 * (value - reference) / reference


def compare(record: Mapping[str, Any], *, opf: Mapping[str, Any] | None,
            no_support: Mapping[str, Any] | None) -> dict[str, Any]:
    """``record`` plus the change of its energy losses against both baselines (percent and kWh).

    ``loss_vs_opf_pct`` > 0: the fault costs that much more loss than full communication;
    ``loss_recovered_pct``: how much of the OPF's saving over no support the run kept (100 = all of it,
    0 = none, < 0 = worse than no support).
    """
    out = dict(record)
    loss = record.get("energy_loss_kwh")
    opf_loss = opf.get("energy_loss_kwh") if opf else None
    base_loss = no_support.get("energy_loss_kwh") if no_support else None
    out["loss_vs_opf_pct"] = _pct(loss, opf_loss)
    out["loss_vs_no_support_pct"] = _pct(loss, base_loss)
    saving = (base_loss - opf_loss) if (base_loss is not None and opf_loss is not None) else None
    out["loss_recovered_pct"] = (100.0 * (base_loss - loss) / saving
                                 if saving and loss is not None and base_loss is not None else None)
    return out


def _cell(value: Any, fmt: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return format(value, fmt)
    return str(value)


_COLUMNS = (
    ("fault", "fault", "s"), ("fallback", "fallback", "s"), ("energy_loss_kwh", "loss kWh", ".5f"),
    ("loss_vs_opf_pct", "vs OPF %", "+.2f"), ("loss_recovered_pct", "saving kept %", ".1f"),
    ("voltage_violation_pu_s", "V viol pu*s", ".4f"), ("utility_q_mvarh", "utility Mvarh", ".5f"),
    ("max_command_age_s", "max cmd age s", ".3f"), ("fallback_s", "fallback s", ".2f"),
    ("recovery_s", "recovery s", ".3f"),
)


def format_table(records: Sequence[Mapping[str, Any]]) -> str:
    """The records as a fixed-width text table (one line per record, ``-`` for no value)."""
    rows = [[header for _key, header, _fmt in _COLUMNS]]
    for record in records:
        rows.append([_cell(record.get(key), fmt) for key, _header, fmt in _COLUMNS])
    widths = [max(len(row[k]) for row in rows) for k in range(len(_COLUMNS))]
    lines = ["  ".join(cell.ljust(widths[k]) if k < 2 else cell.rjust(widths[k]) for k, cell in enumerate(row))
             for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines) + "\n"
