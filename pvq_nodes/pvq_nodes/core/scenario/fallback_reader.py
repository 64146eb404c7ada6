"""Reader of the ``fallback`` sections: what an inverter does when its commands stop (hold, unity, fixed_pf,
volt_var), after which timeout, and the QoS deadline and liveliness lease of the command path.

The top-level ``fallback`` applies to every plant; ``plants[i].fallback`` replaces single keys of it for one
plant. Defaults follow from ``dispatch.period_s``; in ``dispatch.mode: local`` every plant starts in fallback.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Mapping

from ..local_control import (FALLBACK_MODES, VOLT_VAR_CATEGORY_B_Q_PCT, VOLT_VAR_CATEGORY_B_V_PU, VOLT_VAR_Q_MAX_PCT,
                            VOLT_VAR_V_MAX_PU, VOLT_VAR_V_MIN_PU, FallbackSpec, FallbackSpecError)
from ..profiles import short_repr
from .errors import format_number
from .fields import FieldReader, Segment
from .model import DispatchMode, DispatchSpec, PlantSpec

__all__ = ["FallbackSection", "default_fallback", "plant_with_fallback", "read_fallback"]

VOLT_VAR_V_RANGE_PU = (VOLT_VAR_V_MIN_PU, VOLT_VAR_V_MAX_PU)   # open interval of the Volt-VAR voltages
VOLT_VAR_Q_LIMIT_PCT = VOLT_VAR_Q_MAX_PCT                    # |Q| of a Volt-VAR point, percent of S
_FALLBACK_KEYS = ("mode", "reversion_timeout_s", "ramp_time_s", "power_factor", "pf_absorbing", "volt_var",
                  "command_deadline_s", "liveliness_lease_s")
_VOLT_VAR_KEYS = ("v_pu", "q_pct")
REVERSION_PERIODS = 3.0                 # default fallback.reversion_timeout_s = 3 * dispatch.period_s
COMMAND_DEADLINE_PERIODS = 1.5          # default fallback.command_deadline_s = 1.5 * dispatch.period_s
DEFAULT_RAMP_TIME_S = 0.1
DEFAULT_POWER_FACTOR = 0.95
DEFAULT_LIVELINESS_LEASE_S = 1.0


@dataclass(frozen=True)
class FallbackSection:
    """One ``fallback`` mapping resolved: the spec and the two QoS values that are not part of it."""

    spec: FallbackSpec
    command_deadline_s: float
    liveliness_lease_s: float


def default_fallback(dispatch: DispatchSpec) -> FallbackSection:
    """The documented defaults, derived from the dispatch period; mode local starts every plant in fallback."""
    spec = FallbackSpec(mode="hold", reversion_timeout_s=REVERSION_PERIODS * dispatch.period_s,
                        ramp_time_s=DEFAULT_RAMP_TIME_S, power_factor=DEFAULT_POWER_FACTOR, pf_absorbing=False,
                        volt_var_v_pu=VOLT_VAR_CATEGORY_B_V_PU, volt_var_q_pct=VOLT_VAR_CATEGORY_B_Q_PCT,
                        start_in_fallback=dispatch.mode is DispatchMode.LOCAL)
    return FallbackSection(spec, COMMAND_DEADLINE_PERIODS * dispatch.period_s, DEFAULT_LIVELINESS_LEASE_S)


def read_fallback(value: Any, at: tuple[Segment, ...], base: FallbackSection, dispatch: DispatchSpec,
                  ctx: FieldReader, *, per_plant: bool = False) -> FallbackSection:
    """A ``fallback`` mapping over ``base`` (the defaults, or the top-level section for ``plants[i].fallback``):
    keys given replace the base's, ``volt_var.v_pu`` and ``volt_var.q_pct`` each on its own."""
    if value is None:
        return base
    raw = ctx.mapping(value, at, _FALLBACK_KEYS)
    if per_plant and "liveliness_lease_s" in raw:
        raise ctx.error(at + ("liveliness_lease_s",), "set it in the top-level fallback section only: the "
                                                      "dispatcher's and every inverter's writers share one lease "
                                                      "(DDS refuses a reader whose lease is shorter than the "
                                                      "writer's)")
    spec = base.spec
    changes: dict[str, Any] = {}
    if "mode" in raw:
        mode = ctx.string(raw["mode"], at + ("mode",))
        if mode not in FALLBACK_MODES:
            raise ctx.error(at + ("mode",), f"must be one of {', '.join(FALLBACK_MODES)}, got {short_repr(mode)}")
        changes["mode"] = mode
    if "reversion_timeout_s" in raw:
        changes["reversion_timeout_s"] = _period_bound(raw["reversion_timeout_s"], at + ("reversion_timeout_s",),
                                                       dispatch, ctx, "commands go stale between dispatches")
    if "ramp_time_s" in raw:
        changes["ramp_time_s"] = ctx.number(raw["ramp_time_s"], at + ("ramp_time_s",), ge=0.0)
    if "power_factor" in raw:
        pf = ctx.number(raw["power_factor"], at + ("power_factor",), gt=0.0, le=1.0)
        changes["power_factor"] = pf
    if "pf_absorbing" in raw:
        changes["pf_absorbing"] = ctx.boolean(raw["pf_absorbing"], at + ("pf_absorbing",))
    if "volt_var" in raw:
        curve_at = at + ("volt_var",)
        curve = ctx.mapping(raw["volt_var"], curve_at, _VOLT_VAR_KEYS)
        if "v_pu" in curve:
            changes["volt_var_v_pu"] = _volt_var_points(curve["v_pu"], curve_at + ("v_pu",), ctx, voltage=True)
        if "q_pct" in curve:
            changes["volt_var_q_pct"] = _volt_var_points(curve["q_pct"], curve_at + ("q_pct",), ctx, voltage=False)
    command_deadline_s = base.command_deadline_s
    if "command_deadline_s" in raw:
        command_deadline_s = _period_bound(raw["command_deadline_s"], at + ("command_deadline_s",), dispatch, ctx,
                                           "every dispatch period misses it")
    lease_s = base.liveliness_lease_s
    if "liveliness_lease_s" in raw:
        lease_s = ctx.number(raw["liveliness_lease_s"], at + ("liveliness_lease_s",), gt=0.0)
    try:
        spec = replace(spec, **changes)
    except FallbackSpecError as exc:      # a limit of FallbackSpec that the checks above do not know
        raise ctx.error(at, str(exc)) from None
    return FallbackSection(spec, command_deadline_s, lease_s)


def _period_bound(value: Any, segments: tuple[Segment, ...], dispatch: DispatchSpec, ctx: FieldReader,
                  why: str) -> float:
    """A time that must exceed ``dispatch.period_s`` (the command refresh interval)."""
    number = ctx.number(value, segments, gt=0.0)
    if not number > dispatch.period_s:
        raise ctx.error(segments, f"must be > dispatch.period_s = {format_number(dispatch.period_s)} (else {why}), "
                                  f"got {format_number(number)}")
    return number


def _volt_var_points(value: Any, segments: tuple[Segment, ...], ctx: FieldReader, *,
                     voltage: bool) -> tuple[float, ...]:
    """Four Volt-VAR points: voltages strictly increasing within (0.5, 1.5) pu, or Q within [-100, 100] %."""
    n_points = len(VOLT_VAR_CATEGORY_B_V_PU)
    entries = ctx.sequence(value, segments, f"{n_points} numbers")
    if len(entries) != n_points:
        raise ctx.error(segments, f"must have {n_points} points, got {len(entries)}: {short_repr(entries)}")
    points: list[float] = []
    for k, entry in enumerate(entries):
        if voltage:
            v = ctx.number(entry, segments + (k,), gt=VOLT_VAR_V_RANGE_PU[0], unit=" pu")
            if not v < VOLT_VAR_V_RANGE_PU[1]:
                raise ctx.error(segments + (k,), f"must be < {format_number(VOLT_VAR_V_RANGE_PU[1])} pu, "
                                                 f"got {format_number(v)}")
            if points and not v > points[-1]:
                raise ctx.error(segments + (k,), f"voltages must increase: {format_number(v)} after "
                                                 f"{format_number(points[-1])}")
        else:
            v = ctx.number(entry, segments + (k,), ge=-VOLT_VAR_Q_LIMIT_PCT, le=VOLT_VAR_Q_LIMIT_PCT, unit=" %")
        points.append(v)
    return tuple(points)


def plant_with_fallback(plant: PlantSpec, index: int, raw_plant: Mapping[str, Any], top: FallbackSection,
                        dispatch: DispatchSpec, ctx: FieldReader) -> PlantSpec:
    """``plants[index]`` with its fallback: the top-level section with the keys of ``plants[index].fallback``."""
    section = read_fallback(raw_plant.get("fallback"), ("plants", index, "fallback"), top, dispatch, ctx,
                            per_plant=True)
    return replace(plant, fallback=section.spec, command_deadline_s=section.command_deadline_s,
                   liveliness_lease_s=section.liveliness_lease_s)
