"""What the grid pays for a communication fault: the metrics of one run and the comparison table.

Pure: no ROS, no files. :func:`run_metrics` reduces the decoded messages of one run to the numbers of one
``experiment.json`` record; :func:`compare` adds the comparisons with the full-communication OPF and the
no-support baselines, :func:`saving_split` splits the OPF's saving between the substation setpoint and the
inverters; :func:`format_table` prints the records as a table. The metrics are defined in
docs/bag.md (Reports) and summarised in docs/comm-loss.md.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from .integrals import SECONDS_PER_HOUR, energy_kwh, held_window, integral_over
from .recovery import DispatchState, InverterState, mode_recovery_s, optimum_recovery_s

__all__ = ["METRIC_KEYS", "RunMetrics", "V_HIGH_PU", "V_LOW_PU", "compare", "comparison_keys", "format_table",
           "run_metrics", "saving_split"]

V_LOW_PU = 0.95
V_HIGH_PU = 1.05

MODE_DISPATCHED = 0
FALLBACK_MODES = (1, 2, 3, 4)          # HOLD_LAST, UNITY_PF, VOLT_VAR, FIXED_PF (pvq_msgs/InverterTelemetry)
MODE_NAMES = {0: "dispatched", 1: "hold_last", 2: "unity_pf", 3: "volt_var", 4: "fixed_pf", 5: "no_command"}

_INVERTER_TELEMETRY = re.compile(r"^/inverter/bus(\d+)/telemetry$")
GRID_STATE = "/grid/state"
LINK_STATE = "/faults/link_state"
DISPATCHER_STATUS = "/dispatcher/status"
#: The topics :func:`run_metrics` reads (the inverters' ``/inverter/bus<N>/telemetry`` besides).
METRIC_TOPICS = (GRID_STATE, LINK_STATE, DISPATCHER_STATUS)


def _stamp_s(msg: Any) -> float:
    stamp = msg.header.stamp
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


@dataclass
class _Samples:
    grid_t: list[float] = field(default_factory=list)
    losses_kw: list[float] = field(default_factory=list)
    q_sub_mvar: list[float] = field(default_factory=list)
    v_pu: list[tuple[float, ...]] = field(default_factory=list)
    inverter: dict[int, list[InverterState]] = field(default_factory=dict)
    dispatches: list[DispatchState] = field(default_factory=list)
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
    recovery_mode_s: float | None
    link_state_messages: int
    dropped_messages: int
    modes_seen: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        """The record's metrics (:data:`METRIC_KEYS` and the counts and modes)."""
        return {
            "energy_loss_kwh": self.energy_loss_kwh,
            "voltage_violation_pu_s": self.voltage_violation_pu_s,
            "utility_q_mvarh": self.utility_q_mvarh,
            "max_command_age_s": self.max_command_age_s,
            "fallback_s": self.fallback_s,
            "recovery_s": self.recovery_s,
            "recovered": self.recovered,
            "recovery_mode_s": self.recovery_mode_s,
            "link_state_messages": self.link_state_messages,
            "dropped_messages": self.dropped_messages,
            "modes_seen": list(self.modes_seen),
        }


#: The numeric metrics of a record (averaged over repeats).
METRIC_KEYS = ["energy_loss_kwh", "voltage_violation_pu_s", "utility_q_mvarh", "max_command_age_s", "fallback_s",
               "recovery_s", "recovery_mode_s", "dropped_messages"]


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
        elif topic == DISPATCHER_STATUS:
            s.dispatches.append(_dispatch_state(msg))
        elif match := _INVERTER_TELEMETRY.match(topic):
            s.inverter.setdefault(int(match.group(1)), []).append(InverterState(
                _stamp_s(msg), int(msg.control_mode), float(msg.command_age_s),
                float(getattr(msg, "q_cmd_mvar", math.nan)), float(getattr(msg, "s_rating_mva", math.nan))))
    order = sorted(range(len(s.grid_t)), key=lambda k: s.grid_t[k])
    s.grid_t = [s.grid_t[k] for k in order]
    s.losses_kw = [s.losses_kw[k] for k in order]
    s.q_sub_mvar = [s.q_sub_mvar[k] for k in order]
    s.v_pu = [s.v_pu[k] for k in order]
    for samples in s.inverter.values():
        samples.sort(key=lambda x: x.t_s)
    s.dispatches.sort(key=lambda d: d.t_s)
    return s


def _dispatch_state(msg: Any) -> DispatchState:
    """A ``/dispatcher/status`` message: full = the OPF succeeded with every plant available, every link OK and
    no input missing."""
    links_ok = all(int(x) == 0 for x in list(msg.inverter_link_state) + list(msg.load_link_state))
    full = (bool(msg.success) and bool(msg.enabled) and all(bool(a) for a in msg.inverter_available)
            and links_ok and not list(msg.missing_inputs))
    return DispatchState(_stamp_s(msg), full, {int(b): float(q) for b, q in zip(msg.inverter_bus, msg.q_cmd_mvar)})


def _violation_pu_s(t: Sequence[float], v: Sequence[tuple[float, ...]]) -> float:
    total = 0.0
    for k in range(len(t) - 1):
        outside = sum(max(0.0, x - V_HIGH_PU) + max(0.0, V_LOW_PU - x) for x in v[k] if math.isfinite(x))
        total += outside * (t[k + 1] - t[k])
    return total


def _fallback_s(samples: Sequence[InverterState]) -> float:
    return sum(samples[k + 1].t_s - samples[k].t_s for k in range(len(samples) - 1)
               if samples[k].mode in FALLBACK_MODES)


def _clears(clear_times_s: Sequence[float], end: float) -> list[float]:
    return sorted(c for c in clear_times_s if c < end)


def _worst_recovery(s: _Samples, clear_times_s: Sequence[float], end: float) -> tuple[float | None, float | None]:
    """``(recovery_s, recovery_mode_s)``: the largest over the clear times; None when there is none, or when
    one of them never recovered."""
    clears = _clears(clear_times_s, end)
    worst: list[float | None] = [None, None]
    never = [False, False]
    for k, clear in enumerate(clears):
        until = clears[k + 1] if k + 1 < len(clears) else end + 1e-9
        found = (optimum_recovery_s(s.inverter, s.dispatches, clear, until),
                 mode_recovery_s(s.inverter, clear, until))
        for j, value in enumerate(found):
            if value is None:
                never[j] = True
            else:
                worst[j] = max(worst[j] or 0.0, value)
    return (None if never[0] else worst[0]), (None if never[1] else worst[1])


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
        t_v, v_pu = held_window(s.grid_t, s.v_pu, start_s, end_s)
    ages = [x.command_age_s for samples in s.inverter.values() for x in samples
            if x.command_age_s >= 0 and math.isfinite(x.command_age_s)]
    modes = sorted({x.mode for samples in s.inverter.values() for x in samples})
    recovery, recovery_mode = _worst_recovery(s, clear_times_s, end)
    return RunMetrics(
        energy_loss_kwh=energy_kwh(s.grid_t, s.losses_kw, start_s, end_s) if has_grid else None,
        voltage_violation_pu_s=_violation_pu_s(t_v, v_pu) if has_grid else None,
        utility_q_mvarh=(integral_over(s.grid_t, s.q_sub_mvar, start_s, end_s) / SECONDS_PER_HOUR
                         if has_grid else None),
        max_command_age_s=max(ages) if ages else None,
        fallback_s=sum(_fallback_s(samples) for samples in s.inverter.values()),
        recovery_s=recovery,
        recovered=recovery is not None or not _clears(clear_times_s, end),
        recovery_mode_s=recovery_mode,
        link_state_messages=s.link_states,
        dropped_messages=sum(s.link_dropped.values()),
        modes_seen=tuple(MODE_NAMES.get(m, str(m)) for m in modes),
    )


def _pct(value: float | None, reference: float | None) -> float | None:
    if value is None or reference is None or reference == 0:
        return None
    return 100.0 * (value - reference) / reference


def compare(record: Mapping[str, Any], *, opf: Mapping[str, Any] | None,
            no_support: Mapping[str, Mapping[str, Any] | None]) -> dict[str, Any]:
    """``record`` plus the change of its energy losses against the baselines (percent).

    ``no_support`` maps a label (e.g. ``opf_voltage``, ``case_voltage``) to a no-support baseline's record.
    ``loss_vs_opf_pct`` > 0: the fault costs that much more loss than full communication; for each label,
    ``loss_vs_no_support_<label>_pct`` and ``saving_kept_<label>_pct``: how much of the OPF's saving over that
    baseline the run kept (100 = all of it, 0 = none, < 0 = worse than no support).
    """
    out = dict(record)
    loss = record.get("energy_loss_kwh")
    opf_loss = opf.get("energy_loss_kwh") if opf else None
    out["loss_vs_opf_pct"] = _pct(loss, opf_loss)
    for label, base in no_support.items():
        base_loss = base.get("energy_loss_kwh") if base else None
        out[f"loss_vs_no_support_{label}_pct"] = _pct(loss, base_loss)
        out[f"saving_kept_{label}_pct"] = _kept_pct(loss, opf_loss, base_loss)
    return out


def comparison_keys(no_support: Mapping[str, Any]) -> list[str]:
    """The keys :func:`compare` adds for the no-support baselines labelled as in ``no_support``."""
    keys = ["loss_vs_opf_pct"]
    for label in no_support:
        keys += [f"loss_vs_no_support_{label}_pct", f"saving_kept_{label}_pct"]
    return keys


def _kept_pct(loss: float | None, opf_loss: float | None, base_loss: float | None) -> float | None:
    """Share (percent) of the OPF's saving over a baseline that a run with losses ``loss`` kept."""
    if loss is None or opf_loss is None or base_loss is None or base_loss == opf_loss:
        return None
    return 100.0 * (base_loss - loss) / (base_loss - opf_loss)


def saving_split(opf: Mapping[str, Any] | None, no_q_opf_voltage: Mapping[str, Any] | None,
                 no_q_case_voltage: Mapping[str, Any] | None) -> dict[str, float | None]:
    """How the OPF's saving over no support at the case-file voltage splits between the substation setpoint
    (no support at the OPF's voltage against the case-file voltage) and the inverters' Q (the OPF against
    no support at its voltage): each in kWh, and the setpoint's share in percent."""
    losses = [b.get("energy_loss_kwh") if b else None for b in (opf, no_q_opf_voltage, no_q_case_voltage)]
    if any(x is None for x in losses):
        return {"total_saving_kwh": None, "voltage_setpoint_saving_kwh": None, "inverter_q_saving_kwh": None,
                "voltage_setpoint_share_pct": None}
    opf_loss, opf_v_loss, case_v_loss = losses
    total = case_v_loss - opf_loss
    return {"total_saving_kwh": total, "voltage_setpoint_saving_kwh": case_v_loss - opf_v_loss,
            "inverter_q_saving_kwh": opf_v_loss - opf_loss,
            "voltage_setpoint_share_pct": 100.0 * (case_v_loss - opf_v_loss) / total if total else None}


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
    ("loss_vs_opf_pct", "vs OPF %", "+.2f"), ("saving_kept_opf_voltage_pct", "kept vs noQ@OPF-V %", ".1f"),
    ("saving_kept_case_voltage_pct", "kept vs noQ@case-V %", ".1f"),
    ("voltage_violation_pu_s", "V viol pu*s", ".4f"), ("utility_q_mvarh", "utility Mvarh", ".5f"),
    ("max_command_age_s", "max cmd age s", ".3f"), ("fallback_s", "fallback s", ".2f"),
    ("recovery_s", "recovery s", ".3f"), ("recovery_mode_s", "mode back s", ".3f"),
)


#: Inserted after the column of the same key when some record has several repeats: the 95 % CI half-width.
_CI_COLUMNS = {"energy_loss_kwh": ("energy_loss_kwh_ci95", "+-95% kWh", ".5f"),
               "saving_kept_opf_voltage_pct": ("saving_kept_opf_voltage_pct_ci95", "+-95% %", ".1f"),
               "recovery_s": ("recovery_s_ci95", "+-95% s", ".3f")}


def format_table(records: Sequence[Mapping[str, Any]]) -> str:
    """The records as a fixed-width text table (one line per record, ``-`` for no value); with repeats, the
    95 % confidence half-widths of the loss, the saving kept (against no support at the OPF's voltage) and the
    recovery time beside their means, and the number of repeats."""
    columns = list(_COLUMNS)
    if any(int(r.get("repeats") or 1) > 1 for r in records):
        columns = [c for col in _COLUMNS for c in ((col, _CI_COLUMNS[col[0]]) if col[0] in _CI_COLUMNS else (col,))]
        columns.append(("repeats", "repeats", "d"))
    rows = [[header for _key, header, _fmt in columns]]
    for record in records:
        rows.append([_cell(record.get(key), fmt) for key, _header, fmt in columns])
    widths = [max(len(row[k]) for row in rows) for k in range(len(columns))]
    lines = ["  ".join(cell.ljust(widths[k]) if k < 2 else cell.rjust(widths[k]) for k, cell in enumerate(row))
             for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines) + "\n"
