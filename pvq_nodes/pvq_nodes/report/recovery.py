"""How long a run took to recover after each moment a fault cleared: back to the dispatched mode, and back to
the optimum.

Pure. Inverter samples are :class:`InverterState` (from ``/inverter/bus<N>/telemetry``), dispatches are
:class:`DispatchState` (from ``/dispatcher/status``). :func:`mode_recovery_s` is the time until every inverter
is in MODE_DISPATCHED for good; :func:`optimum_recovery_s` the time until every inverter is dispatched with the
command of a *full* dispatch in force (the OPF succeeded with every plant available and every input fresh: the
optimum, not a Q fixed at a fallback). Definitions: docs/bag.md (Reports).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

__all__ = ["DispatchState", "InverterState", "MODE_DISPATCHED", "RECOVERY_Q_TOL_FRACTION",
           "RECOVERY_Q_TOL_MIN_MVAR", "mode_recovery_s", "optimum_recovery_s"]

MODE_DISPATCHED = 0

#: A command in force within this fraction of the plant's rating of an optimal command counts as that command
#: (the inverter clips a command to its capability at its present P, which moves between dispatches).
RECOVERY_Q_TOL_FRACTION = 0.01
#: The tolerance when a plant reports no usable rating.
RECOVERY_Q_TOL_MIN_MVAR = 1e-3


@dataclass(frozen=True)
class InverterState:
    """One inverter telemetry sample: time, control mode, command age, command in force, rating."""

    t_s: float
    mode: int
    command_age_s: float
    q_cmd_mvar: float = math.nan
    s_rating_mva: float = math.nan


@dataclass(frozen=True)
class DispatchState:
    """One dispatch: time, whether it was full (see the module docstring) and the commands it issued."""

    t_s: float
    full: bool
    q_cmd_mvar: Mapping[int, float]


def mode_recovery_s(inverter: Mapping[int, Sequence[InverterState]], t_from: float, t_to: float
                    ) -> float | None:
    """Time from ``t_from`` until every inverter stays DISPATCHED up to ``t_to`` (0 when none was out at
    ``t_from``); None if that never happens. ``inverter``: each bus's samples in time order."""
    state: dict[int, int] = {}
    events: list[tuple[float, int, int]] = []
    for bus, samples in inverter.items():
        before = [s.mode for s in samples if s.t_s < t_from]
        state[bus] = before[-1] if before else MODE_DISPATCHED
        events.extend((s.t_s, bus, s.mode) for s in samples if t_from <= s.t_s < t_to)
    events.sort()
    since: float | None = t_from if all(m == MODE_DISPATCHED for m in state.values()) else None
    for t, bus, mode in events:
        state[bus] = mode
        if all(m == MODE_DISPATCHED for m in state.values()):
            if since is None:
                since = t
        else:
            since = None
    return None if since is None else since - t_from


def _tolerance_mvar(sample: InverterState) -> float:
    rating = sample.s_rating_mva
    if math.isfinite(rating) and rating > 0:
        return max(RECOVERY_Q_TOL_MIN_MVAR, RECOVERY_Q_TOL_FRACTION * rating)
    return RECOVERY_Q_TOL_MIN_MVAR


def optimum_recovery_s(inverter: Mapping[int, Sequence[InverterState]], dispatches: Sequence[DispatchState],
                       t_from: float, t_to: float) -> float | None:
    """Time from ``t_from`` until the first inverter sample (before ``t_to``) at which every inverter's latest
    sample is DISPATCHED with, in force, the command (within :data:`RECOVERY_Q_TOL_FRACTION` of its rating) that
    some full dispatch issued to it at or after ``t_from`` and no later than that sample; None if that never
    happens (no full dispatch, or its commands never all in force)."""
    full = sorted((d for d in dispatches if d.full and t_from <= d.t_s < t_to), key=lambda d: d.t_s)
    if not full or not inverter:
        return None
    latest: dict[int, InverterState | None] = {}
    events: list[tuple[float, int, InverterState]] = []
    for bus, samples in inverter.items():
        before = [s for s in samples if s.t_s < full[0].t_s]
        latest[bus] = before[-1] if before else None
        events.extend((s.t_s, bus, s) for s in samples if full[0].t_s <= s.t_s < t_to)
    events.sort(key=lambda e: (e[0], e[1]))
    for t, bus, sample in events:
        latest[bus] = sample
        issued = [d for d in full if d.t_s <= t]
        if all(_at_optimum(b, s, issued) for b, s in latest.items()):
            return t - t_from
    return None


def _at_optimum(bus: int, sample: InverterState | None, issued: Sequence[DispatchState]) -> bool:
    if sample is None or sample.mode != MODE_DISPATCHED or not math.isfinite(sample.q_cmd_mvar):
        return False
    tol = _tolerance_mvar(sample)
    return any(bus in d.q_cmd_mvar and abs(sample.q_cmd_mvar - d.q_cmd_mvar[bus]) <= tol for d in issued)
