"""The load a run plan puts on the machine, per wall second, against what the machine held in the benchmarks.

:func:`plan_load` computes the figures of a :class:`~.plan.RunPlan` (devices x rates x rtf);
:func:`load_capacity` reads the measured limits (``data/capacity/measured.yaml``); :func:`capacity_warnings`
says, with the numbers, which figures exceed them; :func:`plan_capacity` is both for a plan, and checks only a
real-time run (a lock-step run has no wall-time target to fall behind). Why these figures:
docs/realtime-health.md ("Capacity").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

from .plan import RunPlan

__all__ = [
    "CAPACITY_PATH",
    "CapacityError",
    "CapacityLimit",
    "MachineCapacity",
    "PlanLoad",
    "capacity_warnings",
    "load_capacity",
    "plan_capacity",
    "plan_load",
]

CAPACITY_PATH = Path(__file__).resolve().parents[1] / "data" / "capacity" / "measured.yaml"

#: The figures of :class:`PlanLoad`, with what each counts (per second of wall time).
LOAD_FIGURES = {
    "telemetry_msgs_per_s": "device telemetry messages (plants + meters) x telemetry rate x rtf",
    "clock_deliveries_per_s": "/clock samples x rtf x the processes that subscribe to /clock",
    "bus_solves_per_s": "power flows x rtf x buses",
    "opf_bus_solves_per_s": "OPF dispatches x rtf x buses",
}


class CapacityError(ValueError):
    """The capacity file is missing a field or holds a bad value (the message names file, field and value)."""


@dataclass(frozen=True)
class CapacityLimit:
    """The largest value of one load figure a benchmark run held, and which run that was."""

    per_wall_s: float
    held: str


@dataclass(frozen=True)
class MachineCapacity:
    """What the machine held (``measured`` is the date of the benchmarks, ``source`` where their figures are)."""

    measured: str
    machine: str
    source: str
    limits: Mapping[str, CapacityLimit]
    path: Path


@dataclass(frozen=True)
class PlanLoad:
    """The load of a plan per wall second (:data:`LOAD_FIGURES`)."""

    telemetry_msgs_per_s: float
    clock_deliveries_per_s: float
    bus_solves_per_s: float
    opf_bus_solves_per_s: float

    def figures(self) -> dict[str, float]:
        return {name: float(getattr(self, name)) for name in LOAD_FIGURES}

    def text(self) -> str:
        """One line: ``telemetry 250 msg/s, clock 1,600 deliveries/s, ...``."""
        return (f"telemetry {self.telemetry_msgs_per_s:,.0f} msg/s, clock {self.clock_deliveries_per_s:,.0f} "
                f"deliveries/s, power flow {self.bus_solves_per_s:,.0f} bus-solves/s, OPF "
                f"{self.opf_bus_solves_per_s:,.0f} bus-solves/s (per wall second)")


def plan_load(plan: RunPlan, *, rtf: float | None = None) -> PlanLoad:
    """The load figures of ``plan`` at ``rtf`` (default: its scenario's real-time factor)."""
    scenario = plan.scenario
    rtf = scenario.real_time_factor if rtf is None else float(rtf)
    devices = len(scenario.plants) + len(scenario.loads)
    buses = scenario.case.n_bus
    dispatch_hz = 1.0 / scenario.dispatch.period_s if scenario.dispatch.runs_dispatcher else 0.0
    return PlanLoad(
        telemetry_msgs_per_s=devices / scenario.telemetry_period_s * rtf,
        clock_deliveries_per_s=plan.expected_subscribers / scenario.clock_step_s * rtf,
        bus_solves_per_s=buses / scenario.solver_period_s * rtf,
        opf_bus_solves_per_s=buses * dispatch_hz * rtf)


def _field(raw: Mapping[str, Any], name: str, path: Path, where: str = "") -> Any:
    if name not in raw:
        raise CapacityError(f"{path}: {where}{name}: missing")
    return raw[name]


def load_capacity(path: str | Path = CAPACITY_PATH) -> MachineCapacity:
    """The measured capacity in ``path``.

    :raises CapacityError: the file cannot be read, or a field is missing or bad (named with its value).
    """
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise CapacityError(f"{path}: cannot be read: {exc}") from None
    if not isinstance(raw, Mapping):
        raise CapacityError(f"{path}: must be a mapping with measured, machine, source, limits")
    limits_raw = _field(raw, "limits", path)
    if not isinstance(limits_raw, Mapping):
        raise CapacityError(f"{path}: limits: must be a mapping of load figures, not {limits_raw!r}")
    limits = {}
    for name, entry in limits_raw.items():
        if name not in LOAD_FIGURES:
            raise CapacityError(f"{path}: limits.{name}: unknown load figure (known: {', '.join(LOAD_FIGURES)})")
        if not isinstance(entry, Mapping):
            raise CapacityError(f"{path}: limits.{name}: must be a mapping with value and held, not {entry!r}")
        value = _field(entry, "value", path, f"limits.{name}.")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise CapacityError(f"{path}: limits.{name}.value: {value!r} must be a positive number")
        limits[name] = CapacityLimit(float(value), str(_field(entry, "held", path, f"limits.{name}.")).strip())
    return MachineCapacity(measured=str(_field(raw, "measured", path)), machine=str(_field(raw, "machine", path)),
                           source=str(_field(raw, "source", path)), limits=limits, path=path)


def capacity_warnings(load: PlanLoad, capacity: MachineCapacity) -> list[str]:
    """One warning per load figure above what the machine held (empty: within every measured limit)."""
    warnings = []
    for name, value in load.figures().items():
        limit = capacity.limits.get(name)
        if limit is not None and value > limit.per_wall_s:
            warnings.append(f"{name} {value:,.0f} is {value / limit.per_wall_s:.1f} x the {limit.per_wall_s:,.0f} "
                            f"this machine held ({limit.held}; {capacity.source}, {capacity.measured})")
    return warnings


def plan_capacity(plan: RunPlan, path: str | Path = CAPACITY_PATH) -> tuple[str, list[str]]:
    """The load line of ``plan`` and its warnings against the capacity in ``path`` (a capacity file that cannot
    be read is one warning). A lock-step plan gets its load per sim second and no warnings: it cannot fall
    behind real time, only take longer."""
    if plan.scenario.lockstep:
        return (f"lockstep: no real-time target, no capacity check (at rtf 1: "
                f"{plan_load(plan, rtf=1.0).text()})"), []
    load = plan_load(plan)
    try:
        capacity = load_capacity(path)
    except CapacityError as exc:
        return load.text(), [f"cannot check: {exc}"]
    return load.text(), capacity_warnings(load, capacity)
