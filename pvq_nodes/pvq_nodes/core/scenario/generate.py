"""Scenarios generated from any case: plants and meters placed by rule, written as an ordinary scenario file.

The case is a shipped or user case or ``synthetic:N`` (a radial feeder, written as a MATPOWER file beside the
scenario). Placement rules over the non-slack buses in case-file order: ``all``, ``loads`` (buses with a load),
``inverters`` (the case's), ``every:K``, ``share:F`` and ``count:N`` (evenly spread), ``list:3,5,7``, ``none``.
Every plant gets ``s_inverter_mva`` (or its case rating) and the reduced model; every meter meters its bus's
case-file load; the dispatcher monitors every meter. A generated scenario runs in lock-step (``pace: lockstep``,
as fast as the CPUs allow) unless asked otherwise; ``real_time_factor`` is written only when one is given. More
field devices than ``devices_per_process`` are grouped, that many to a process.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import yaml

from ..casefile import CaseFileError, read_case, write_matpower
from ..network import Network, NetworkError, radial_feeder
from .errors import ScenarioError
from .model import MAX_DEVICES_PER_PROCESS, PACES
from .reader import load_scenario

__all__ = ["GenerateError", "GenerateSpec", "generate_scenario", "place_buses", "spread", "write_generated"]

_SYNTHETIC = re.compile(r"synthetic:(\d+)(?::seed=(\d+))?")
MAX_SYNTHETIC_BUSES = 20000


class GenerateError(ValueError):
    """A generation request that cannot be met; the message names the option and the value."""


@dataclass(frozen=True)
class GenerateSpec:
    """What to generate. Field names are the ``pvq scenario generate`` options."""

    network: str                        # shipped case, case file path, or synthetic:N[:seed=S]
    plants: str = "inverters"           # placement rule of the PV plants
    meters: str = "loads"               # placement rule of the load meters
    s_inverter_mva: float | None = None  # rating of each plant (None: the case's, else 0.5 MVA)
    irradiance_w_m2: float = 800.0
    duration_s: float = 10.0
    real_time_factor: float | None = None   # None: not written (realtime: 1; lockstep: no speed cap)
    telemetry_period_s: float = 0.1
    solver_period_s: float = 0.1
    dispatch_period_s: float = 0.25
    name: str | None = None
    description: str = ""
    pace: str = "lockstep"
    devices_per_process: int = 25       # more field devices than this: grouped, this many to a process


DEFAULT_S_INVERTER_MVA = 0.5

#: Longest /clock step of a generated scenario. Every node wakes up for every /clock sample; the shipped
#: scenarios' 5 ms step made the clock alone 200 wake-ups a second in each of a hundred-odd nodes, while a
#: generated scenario's periods (0.1 s telemetry and power flow, 0.25 s dispatch) need no finer grid than 50 ms.
MAX_GENERATED_CLOCK_STEP_S = 0.05


def generated_clock_step_s(spec: "GenerateSpec") -> float:
    """The longest clock step, at most :data:`MAX_GENERATED_CLOCK_STEP_S`, that divides the telemetry, power-flow
    and dispatch periods (in whole microseconds), so that every timer of the run falls on a clock sample."""
    periods_us = [int(round(p * 1e6)) for p in (spec.telemetry_period_s, spec.solver_period_s,
                                                 spec.dispatch_period_s)]
    common_us = math.gcd(*periods_us)
    limit_us = int(round(MAX_GENERATED_CLOCK_STEP_S * 1e6))
    k = 1
    while common_us // k > limit_us or common_us % k:
        k += 1
    return (common_us // k) / 1e6


def _candidates(case: Network) -> list[int]:
    slack = case.slack_bus.number
    return [b.number for b in case.buses if b.number != slack]


def spread(buses: Sequence[int], count: int) -> list[int]:
    """``count`` of ``buses`` evenly spread over the list (first and last included when count >= 2)."""
    if count <= 0:
        return []
    if count >= len(buses):
        return list(buses)
    if count == 1:
        return [buses[len(buses) // 2]]
    step = (len(buses) - 1) / (count - 1)
    return sorted({buses[int(round(k * step))] for k in range(count)})


def place_buses(rule: str, case: Network, *, option: str, among: Sequence[int] | None = None,
                among_what: str = "non-slack bus") -> list[int]:
    """The buses a placement rule selects in ``case`` (see the module docstring).

    :param option: the option name for error messages (``plants``/``meters``).
    :param among: the buses the rule chooses from, in order (None: every non-slack bus), which
        ``among_what`` names in errors.
    :raises GenerateError: an unknown rule, a bad number, or a listed bus that is not one of them.
    """
    buses = _candidates(case) if among is None else [int(b) for b in among]
    text = rule.strip()
    kind, _, arg = text.partition(":")
    try:
        if text == "all":
            return buses
        if text == "none":
            return []
        if text == "loads":
            loads = set(case.load_buses)
            return [b for b in buses if b in loads]
        if text == "inverters":
            return [b for b in buses if b in set(case.inverter_buses)]
        if kind == "every":
            k = int(arg)
            if k < 1:
                raise ValueError
            return buses[k - 1::k]
        if kind == "share":
            share = float(arg)
            if not 0.0 < share <= 1.0:
                raise ValueError
            return spread(buses, max(1, int(round(share * len(buses)))))
        if kind == "count":
            count = int(arg)
            if count < 1:
                raise ValueError
            if count > len(buses):
                raise GenerateError(f"{option}: count:{count} but {case.name!r} has only {len(buses)} "
                                    f"{among_what}es")
            return spread(buses, count)
        if kind == "list":
            listed = [int(part) for part in arg.split(",") if part.strip()]
            if not listed:
                raise ValueError
            for bus in listed:
                if bus not in buses:
                    raise GenerateError(f"{option}: bus {bus} is not a {among_what} of {case.name!r}")
            if len(set(listed)) != len(listed):
                raise GenerateError(f"{option}: list:{arg} names a bus twice")
            return listed
    except GenerateError:
        raise
    except ValueError:          # int()/float() of a bad number, or a range check above
        pass
    raise GenerateError(f"{option}: {rule!r} is not a placement rule (all, none, loads, inverters, every:K, "
                        f"share:F with 0 < F <= 1, count:N, list:B1,B2,...)")


def _network(spec: GenerateSpec, out_dir: Path, name: str) -> tuple[str, Network, Path | None]:
    """``(network entry for the YAML, the case, the case file to write or None)``."""
    match = _SYNTHETIC.fullmatch(spec.network.strip())
    if match:
        n_bus = int(match.group(1))
        if not 2 <= n_bus <= MAX_SYNTHETIC_BUSES:
            raise GenerateError(f"network: synthetic feeders have 2..{MAX_SYNTHETIC_BUSES} buses, got {n_bus}")
        seed = int(match.group(2) or 0)
        try:
            case = radial_feeder(n_bus, seed=seed)
        except NetworkError as exc:
            raise GenerateError(f"network: {exc}") from None
        case_path = out_dir / f"{name}.m"
        return case_path.name, case, case_path
    try:
        case = read_case(spec.network)
    except CaseFileError as exc:
        raise GenerateError(f"network: {exc}") from None
    entry = spec.network
    if os.sep in spec.network or spec.network.endswith((".m", ".cf", ".txt")):
        entry = str(Path(spec.network).expanduser().resolve())
    return entry, case, None


def _check_positive(spec: GenerateSpec) -> None:
    for field_name in ("irradiance_w_m2", "duration_s", "real_time_factor", "telemetry_period_s",
                       "solver_period_s", "dispatch_period_s"):
        value = getattr(spec, field_name)
        if value is None and field_name == "real_time_factor":
            continue
        low_ok = value >= 0.0 if field_name == "irradiance_w_m2" else value > 0.0
        if not (math.isfinite(value) and low_ok):
            raise GenerateError(f"{field_name}: must be a finite number {'>= 0' if field_name == 'irradiance_w_m2' else '> 0'}, "
                                f"got {value!r}")
    if spec.pace not in PACES:
        raise GenerateError(f"pace: must be one of {', '.join(PACES)}, got {spec.pace!r}")
    if spec.s_inverter_mva is not None and not (math.isfinite(spec.s_inverter_mva) and spec.s_inverter_mva > 0):
        raise GenerateError(f"s_inverter_mva: must be a finite number > 0, got {spec.s_inverter_mva!r}")
    if not 1 <= spec.devices_per_process <= MAX_DEVICES_PER_PROCESS:
        raise GenerateError(f"devices_per_process: must be within 1..{MAX_DEVICES_PER_PROCESS}, got "
                            f"{spec.devices_per_process!r}")


def generate_scenario(spec: GenerateSpec, out_path: str | os.PathLike[str]) -> tuple[dict[str, Any], Network | None]:
    """The scenario mapping for ``spec`` to be written at ``out_path``, and the synthetic case to write beside
    it (None for a case file that exists).

    :raises GenerateError: a bad option, naming it.
    """
    _check_positive(spec)
    out = Path(os.fspath(out_path))
    name = spec.name or out.stem
    entry, case, case_path = _network(spec, out.parent, name)
    plants = place_buses(spec.plants, case, option="plants")
    if not plants:
        raise GenerateError(f"plants: {spec.plants!r} selects no bus of {case.name!r}")
    meters = place_buses(spec.meters, case, option="meters")
    ratings = {g.bus: g.s_rating_mva for g in case.inverters}
    plant_entries = []
    for bus in plants:
        s_mva = spec.s_inverter_mva if spec.s_inverter_mva is not None else (ratings.get(bus) or DEFAULT_S_INVERTER_MVA)
        plant_entries.append({"bus": bus, "s_rating_mva": float(s_mva), "irradiance_w_m2": float(spec.irradiance_w_m2)})
    data: dict[str, Any] = {
        "name": name,
        "description": spec.description or (f"generated from {spec.network}: {len(plants)} plants ({spec.plants}), "
                                            f"{len(meters)} meters ({spec.meters})"),
        "network": entry,
        "duration_s": float(spec.duration_s),
        "pace": spec.pace,
        **({} if spec.real_time_factor is None else {"real_time_factor": float(spec.real_time_factor)}),
        "telemetry_period_s": float(spec.telemetry_period_s),
        "solver_period_s": float(spec.solver_period_s),
        "clock_step_s": generated_clock_step_s(spec),
        "dispatch": {"period_s": float(spec.dispatch_period_s), "read_telemetry": "at_tick"},
        "plants": plant_entries,
        "loads": [{"bus": bus} for bus in meters],
    }
    if len(plants) + len(meters) > spec.devices_per_process:    # a process per node would swamp the host
        data["processes"] = {"mode": "grouped", "devices_per_process": int(spec.devices_per_process)}
    if spec.solver_period_s > spec.dispatch_period_s:
        raise GenerateError(f"solver_period_s: must be <= dispatch_period_s = {spec.dispatch_period_s:g}, "
                            f"got {spec.solver_period_s:g}")
    return data, (case if case_path is not None else None)


def write_generated(spec: GenerateSpec, out_path: str | os.PathLike[str]) -> Path:
    """Generate, write the scenario (and a synthetic case file beside it), and check it loads.

    :returns: the scenario file.
    :raises GenerateError: a bad option; or the written scenario does not load (its ScenarioError text).
    """
    out = Path(os.fspath(out_path)).expanduser().resolve()
    if out.suffix not in (".yaml", ".yml"):
        raise GenerateError(f"out: the scenario file must end in .yaml or .yml, got {out.name!r}")
    data, synthetic = generate_scenario(spec, out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if synthetic is not None:
        write_matpower(synthetic, out.parent / data["network"])
    header = ("# Generated by `pvq scenario generate`; edit freely, it is an ordinary scenario file.\n")
    out.write_text(header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
    try:
        load_scenario(out)
    except ScenarioError as exc:
        raise GenerateError(f"the generated scenario does not load: {exc}") from None
    return out
