"""Reader of the ``estimation`` section: whether a state estimator runs and the dispatcher takes its loads from
it, the metering's accuracy and the branch-flow meters (:class:`~pvq_nodes.core.estimation.EstimationSpec`;
docs/estimation.md). The meters that reach SCADA are ``dispatch.monitored_loads``; every other load is a
pseudo-measurement.
"""

from __future__ import annotations

from typing import Any

from ..estimation import (ESTIMATION_MODES, LOST_METER_MODES, NOISE_SOURCES, BranchMeterError, EstimationSpec,
                          branch_meter_positions)
from ..network import Network
from ..profiles import short_repr
from .fields import FieldReader

__all__ = ["read_estimation"]

_ESTIMATION_KEYS = ("mode", "v_sigma_pu", "power_sigma_pct", "power_sigma_floor_mw", "pseudo_sigma_pct", "noise",
                    "seed", "noise_at", "lost_meter", "bad_data", "uncertainty", "branch_meters", "lead_s")


def read_estimation(value: Any, ctx: FieldReader, case: Network) -> EstimationSpec:
    """The ``estimation`` section (absent: mode none); ``branch_meters`` are checked against ``case``."""
    if value is None:
        return EstimationSpec()
    at = ("estimation",)
    raw = ctx.mapping(value, at, _ESTIMATION_KEYS)
    base = EstimationSpec()
    changes: dict[str, Any] = {}
    for key, allowed in (("mode", ESTIMATION_MODES), ("lost_meter", LOST_METER_MODES), ("noise_at", NOISE_SOURCES)):
        if key in raw:
            text = ctx.string(raw[key], at + (key,))
            if text not in allowed:
                raise ctx.error(at + (key,), f"must be one of {', '.join(allowed)}, got {short_repr(text)}")
            changes[key] = text
    for key, limit in (("v_sigma_pu", 0.1), ("power_sigma_pct", 100.0), ("power_sigma_floor_mw", 10.0),
                       ("pseudo_sigma_pct", 1000.0)):
        if key in raw:
            changes[key] = ctx.number(raw[key], at + (key,), gt=0.0, le=limit)
    for key in ("noise", "bad_data", "uncertainty"):
        if key in raw:
            changes[key] = ctx.boolean(raw[key], at + (key,))
    if "seed" in raw:
        seed = ctx.integer(raw["seed"], at + ("seed",))
        if seed < 0:
            raise ctx.error(at + ("seed",), f"must be >= 0, got {seed}")
        changes["seed"] = seed
    if "lead_s" in raw:
        changes["lead_s"] = ctx.number(raw["lead_s"], at + ("lead_s",), ge=0.0)
    if "branch_meters" in raw:
        changes["branch_meters"] = _branch_meters(raw["branch_meters"], ctx, case)
    return EstimationSpec(**{**base.to_dict(), **changes})


def _branch_meters(value: Any, ctx: FieldReader, case: Network) -> tuple[tuple[int, int], ...]:
    at = ("estimation", "branch_meters")
    pairs = []
    for k, entry in enumerate(ctx.sequence(value, at, "a list of [from_bus, to_bus] pairs")):
        if not isinstance(entry, (list, tuple)) or len(entry) != 2:
            raise ctx.error(at + (k,), f"must be a [from_bus, to_bus] pair, got {short_repr(entry)}")
        pairs.append((ctx.integer(entry[0], at + (k, 0)), ctx.integer(entry[1], at + (k, 1))))
    try:
        branch_meter_positions(case, pairs)
    except BranchMeterError as exc:
        raise ctx.error(at + (exc.index,), exc.detail) from None
    return tuple(pairs)
