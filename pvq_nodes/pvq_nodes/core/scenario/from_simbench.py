"""Scenarios of SimBench grids over real days: the grid, its profiles for the window, and a scenario file.

:func:`write_simbench_scenario` reads SimBench grid ``code`` with the ``simbench`` package, converts it
(:func:`~pvq_nodes.core.casefile.from_pandapower.import_pandapower`) and writes three files side by side:
``NAME.m`` (the case), ``NAME_profiles.csv`` (the window's 15-minute values, step-held: ``t_s`` from the
scenario's start, a P and Q column per metered bus and a P column per plant, and each metered bus's typical day,
its pseudo-measurement for a state estimator: :func:`typical_day`) and ``NAME.yaml``. Every bus with
loads gets a meter following their summed P and Q less its non-PV generators (wind, biomass, hydro: fixed
injections following their own profiles); every bus with PV generators an inverter plant rated at their summed
``sn_mva`` whose AC output follows their summed profile (``p_mw``). ``plants`` (a placement rule of
:mod:`~pvq_nodes.core.scenario.generate` over the PV buses) chooses fewer: the PV of the others is a fixed
injection like wind. The run is lock-step, devices grouped per
process, with dispatch, power-flow and telemetry periods of ``dispatch_period_s`` (one minute by default).
Needs ``simbench`` and ``pandapower``.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..casefile import CaseFileError, write_matpower
from .errors import ScenarioError
from .generate import GenerateError, place_buses
from .reader import load_scenario

__all__ = ["PROFILE_STEP_S", "SIMBENCH_DEVICES_PER_PROCESS", "SIMBENCH_PREFIX", "SimbenchSpec", "simbench_codes",
           "write_simbench_scenario"]

SIMBENCH_PREFIX = "simbench:"
#: SimBench's profile resolution: one value per quarter-hour
PROFILE_STEP_S = 900.0
#: Devices per group process of a generated SimBench scenario. Lock-step on two cores, few large groups beat many
#: small ones: 1-MV-rural's 184 devices, 3 h at one-minute dispatch, took 20.9 s of wall time in two processes of
#: 92 against 28.1 s in eight of 23 (six rounds; benchmarks/RESULTS.md, "Where a lock-step step's CPU goes").
SIMBENCH_DEVICES_PER_PROCESS = 100
_SIMBENCH_TIME_FORMAT = "%d.%m.%Y %H:%M"


class SimbenchError(ValueError):
    """A SimBench request that cannot be met; the message names the option and the value."""


@dataclass(frozen=True)
class SimbenchSpec:
    """What to generate. Field names are the ``pvq scenario generate simbench:CODE`` options."""

    code: str                           # a SimBench code, e.g. 1-MV-rural--0-sw
    start: str                          # ISO time of the window's start, within the profile year
    duration_s: float = 86400.0
    dispatch_period_s: float = 60.0
    telemetry_period_s: float | None = None     # None: the dispatch period
    solver_period_s: float | None = None        # None: the dispatch period
    devices_per_process: int = SIMBENCH_DEVICES_PER_PROCESS
    name: str | None = None
    plants: str = "inverters"           # placement rule over the PV buses: which become inverter plants


def simbench_codes() -> list[str]:
    """Every grid code the installed ``simbench`` package knows."""
    import simbench

    return list(simbench.collect_all_simbench_codes())


def _check(spec: SimbenchSpec) -> tuple[float, float, float]:
    periods = []
    for field_name in ("duration_s", "dispatch_period_s", "telemetry_period_s", "solver_period_s"):
        value = getattr(spec, field_name)
        if value is None:
            value = spec.dispatch_period_s
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise SimbenchError(f"{field_name}: must be a finite number > 0, got {value!r}")
        periods.append(float(value))
    _, dispatch, telemetry, solver = periods
    if solver > dispatch:
        raise SimbenchError(f"solver_period_s: must be <= dispatch_period_s = {dispatch:g}, got {solver:g}")
    return dispatch, telemetry, solver


def _clock_step_s(*periods_s: float) -> float:
    """The longest clock step that divides every period (in whole milliseconds)."""
    ms = [int(round(p * 1e3)) for p in periods_s]
    if any(m <= 0 or abs(m - p * 1e3) > 1e-6 for m, p in zip(ms, periods_s)):
        raise SimbenchError(f"periods must be whole milliseconds, got {', '.join(f'{p:g}' for p in periods_s)}")
    return math.gcd(*ms) / 1e3


def _window(times: list[str], start: str, duration_s: float) -> tuple[int, int, float, _dt.datetime]:
    """Rows ``[first, last]`` of the profile table that cover ``[start, start + duration_s]``, how far into the
    first row ``start`` lies (s), and ``start``. SimBench labels its rows in local time (CET/CEST: an hour is
    skipped in March and repeated in October) while the rows are 15 minutes of real time apart; ``start`` is a
    label's time, the duration real time."""
    labels = [_dt.datetime.strptime(t, _SIMBENCH_TIME_FORMAT) for t in times]
    try:
        t0 = _dt.datetime.fromisoformat(start)
    except ValueError:
        raise SimbenchError(f"start: {start!r} is not an ISO time (e.g. 2016-06-21T00:00)") from None
    t0 = t0.replace(tzinfo=None)
    end_label = labels[-1] + _dt.timedelta(seconds=PROFILE_STEP_S)
    span = f"{labels[0].isoformat()} .. {end_label.isoformat()} (SimBench's year of quarter-hours, local time)"
    if not labels[0] <= t0 < end_label:
        raise SimbenchError(f"start: {t0.isoformat()} is outside the profiles' range {span}")
    row0 = next((k for k, label in enumerate(labels) if label > t0), len(labels)) - 1
    offset_s = (t0 - labels[row0]).total_seconds()
    if offset_s >= PROFILE_STEP_S:
        raise SimbenchError(f"start: {t0.isoformat()} is in the hour daylight saving time skips (SimBench's times "
                            f"are local, CET/CEST)")
    n_rows = int(math.ceil((offset_s + duration_s) / PROFILE_STEP_S - 1e-9))
    if row0 + n_rows > len(labels):
        last_s = (len(labels) - row0) * PROFILE_STEP_S - offset_s
        raise SimbenchError(f"duration_s: {duration_s:g} s from {t0.isoformat()} runs past the profiles' end "
                            f"({span}); at most {last_s:g} s from this start")
    return row0, row0 + max(n_rows, 1) - 1, offset_s, t0


def _net(code: str) -> Any:
    import simbench

    codes = simbench_codes()
    if code not in codes:
        raise SimbenchError(f"network: {SIMBENCH_PREFIX}{code} is not a SimBench code; the codes are: "
                            f"{', '.join(codes)}")
    return simbench.get_simbench_net(code)


#: a load's pseudo-measurement: the mean of its value at the same quarter-hour over this many days either side
TYPICAL_DAY_HALF_WIDTH_DAYS = 14
_ROWS_PER_DAY = int(86400 / PROFILE_STEP_S)


def typical_day(series: np.ndarray, rows: range) -> list[float]:
    """At each of ``rows``: the mean of ``series`` at the same quarter-hour over the
    :data:`TYPICAL_DAY_HALF_WIDTH_DAYS` days before and after (those within the year), the day itself included:
    what a distribution operator knows of a load without its meter, its typical day for the season."""
    out = []
    for r in rows:
        k = np.arange(-TYPICAL_DAY_HALF_WIDTH_DAYS, TYPICAL_DAY_HALF_WIDTH_DAYS + 1) * _ROWS_PER_DAY + r
        k = k[(k >= 0) & (k < series.size)]
        out.append(float(series[k].mean()))
    return out


def write_simbench_scenario(spec: SimbenchSpec, out_path: str | os.PathLike[str]) -> Path:
    """Write the case, the profile table and the scenario for ``spec`` (see the module docstring).

    :returns: the scenario file.
    :raises SimbenchError: an unknown code (the message lists the codes), a window outside the profile year
        (the message gives the range), a bad period, or a written scenario that does not load.
    """
    import simbench

    from ..casefile.from_pandapower import import_pandapower

    out = Path(os.fspath(out_path)).expanduser().resolve()
    if out.suffix not in (".yaml", ".yml"):
        raise SimbenchError(f"out: the scenario file must end in .yaml or .yml, got {out.name!r}")
    dispatch_s, telemetry_s, solver_s = _check(spec)
    net = _net(spec.code)
    times = [str(t) for t in net.profiles["load"]["time"]]
    row0, row1, offset_s, t0 = _window(times, spec.start, spec.duration_s)
    try:
        case = import_pandapower(net, name=spec.code)
        chosen = place_buses(spec.plants, case.network, option="plants", among=sorted(case.pv), among_what="PV bus")
        if chosen != sorted(case.pv):
            case = import_pandapower(net, name=spec.code, plant_buses=chosen)
    except CaseFileError as exc:
        raise SimbenchError(f"network: {exc}") from None
    except GenerateError as exc:
        raise SimbenchError(str(exc)) from None
    absolute = simbench.get_absolute_values(net, profiles_instead_of_study_cases=True)
    load_p, load_q = absolute[("load", "p_mw")], absolute[("load", "q_mvar")]
    sgen_p = absolute[("sgen", "p_mw")]
    storage_p = absolute.get(("storage", "p_mw"))

    name = spec.name or out.stem
    case_file = out.parent / f"{name}.m"
    table_file = out.parent / f"{name}_profiles.csv"
    rows = range(row0, row1 + 1)
    t_s = [max(0.0, (r - row0) * PROFILE_STEP_S - offset_s) for r in rows]
    columns: dict[str, list[float]] = {}
    pseudo: dict[str, list[float]] = {}
    metered = sorted(set(case.loads) | set(case.fixed) | set(case.storage))

    def year(table: Any, elements: tuple[int, ...]) -> np.ndarray:
        if table is None or not elements or not len(table.columns):
            return np.zeros(len(times))
        return table[list(elements)].to_numpy(dtype=float).sum(axis=1)

    for bus in metered:
        p = (year(load_p, case.loads.get(bus, ())) - year(sgen_p, case.fixed.get(bus, ()))
             + year(storage_p, case.storage.get(bus, ())))
        q = year(load_q, case.loads.get(bus, ()))
        columns[f"load_bus{bus}_p_mw"] = [float(p[r]) for r in rows]
        columns[f"load_bus{bus}_q_mvar"] = [float(q[r]) for r in rows]
        pseudo[f"pseudo_bus{bus}_p_mw"] = typical_day(p, rows)
        pseudo[f"pseudo_bus{bus}_q_mvar"] = typical_day(q, rows)
    ratings = {g.bus: g.s_rating_mva for g in case.network.inverters}
    for bus in sorted(case.pv):
        pv = year(sgen_p, case.pv[bus])
        columns[f"plant_bus{bus}_p_mw"] = [min(max(float(pv[r]), 0.0), ratings[bus]) for r in rows]
    columns.update(pseudo)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_matpower(case.network, case_file)
    with open(table_file, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["t_s", *columns])
        for k, t in enumerate(t_s):
            writer.writerow([repr(t), *(repr(values[k]) for values in columns.values())])

    table = {"file": table_file.name, "hold": "step"}
    data: dict[str, Any] = {
        "name": name,
        "description": (f"SimBench {spec.code} from {t0.isoformat()} for {spec.duration_s:g} s: {len(case.pv)} PV "
                        f"plants, {len(metered)} metered buses, {len(case.fixed)} with fixed injections"),
        "network": case_file.name,
        "duration_s": float(spec.duration_s),
        "pace": "lockstep",
        "telemetry_period_s": telemetry_s,
        "solver_period_s": solver_s,
        "clock_step_s": _clock_step_s(dispatch_s, telemetry_s, solver_s),
        "v_substation_pu": float(case.network.slack_bus.v_pu),
        "dispatch": {"period_s": dispatch_s, "first_at_s": dispatch_s, "read_telemetry": "at_tick"},
        "processes": {"mode": "grouped", "devices_per_process": int(spec.devices_per_process)},
        "plants": [{"bus": bus, "s_rating_mva": float(ratings[bus]),
                    "p_mw": {**table, "column": f"plant_bus{bus}_p_mw"}} for bus in sorted(case.pv)],
        "loads": [{"bus": bus, "profile": {**table, "p_column": f"load_bus{bus}_p_mw",
                                           "q_column": f"load_bus{bus}_q_mvar"},
                   "pseudo": {**table, "p_column": f"pseudo_bus{bus}_p_mw", "q_column": f"pseudo_bus{bus}_q_mvar"}}
                  for bus in metered],
    }
    notes = "".join(f"# note: {note}\n" for note in case.notes)
    header = (f"# Generated by `pvq scenario generate {SIMBENCH_PREFIX}{spec.code}`; edit freely, it is an ordinary "
              f"scenario file.\n# SimBench (simbench.de, ODbL) grid and profiles; rows {row0}..{row1} of its year.\n")
    out.write_text(header + notes + yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
    try:
        load_scenario(out)
    except ScenarioError as exc:
        raise SimbenchError(f"the generated scenario does not load: {exc}") from None
    return out
