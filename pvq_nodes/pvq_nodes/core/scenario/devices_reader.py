"""Readers of the ``plants`` and ``loads`` sections: the PV plants with their irradiance and temperature
profiles, and the metered load buses with their breaker branches and switching schedules.

Buses must exist in the scenario's case; a plant needs a rating (its own or the case's inverter's) and may not
sit on the slack bus; a load without ``branches`` meters its case-file load.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from typing import Any, Mapping

from ..breakers import BreakerAction, BreakerError, LoadBranch, ScheduledOperation
from ..network import Network
from ..profile_table import TableError, spec_from_mapping, table_profile
from ..profiles import Profile, ProfileError, short_repr
from ..weather import WeatherError, resolve_tmy, tmy_day
from .errors import format_number
from .fields import FieldReader, Segment, format_field
from .model import LoadSpec, PlantModel, PlantSpec
from .overrides import split_override_key

__all__ = ["read_loads", "read_plants", "read_weather"]

# Ranges that are physical plausibility limits rather than hard model limits.
IRRADIANCE_MAX_W_M2 = 2000.0
TEMPERATURE_RANGE_C = (-60.0, 100.0)
_BREAKER_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}")
_PLANT_KEYS = ("bus", "s_rating_mva", "p_rated_mw", "model", "response_time_s", "irradiance_w_m2",
               "temperature_c", "p_mw", "fallback")
#: what ``p_mw`` (the plant's AC output given directly) replaces
_ARRAY_KEYS = ("irradiance_w_m2", "temperature_c", "p_rated_mw")
_LOAD_KEYS = ("bus", "branches", "schedule", "interlocks", "profile", "pseudo", "telemetry_period_s")
#: the longest period a meter may report at (a day: an AMI meter read once a day)
MAX_METER_PERIOD_S = 86400.0
_WEATHER_KEYS = ("tmy", "day", "from_hour", "tilt_deg", "azimuth_deg")
#: the inline form of a load profile (the other form names a table file: profile_table)
_LOAD_PROFILE_KEYS = ("t_s", "p_mw", "q_mvar")
_BRANCH_KEYS = ("breaker", "p_mw", "q_mvar", "closed")
_OPERATION_KEYS = ("at_s", "breaker", "action")
DEFAULT_RESPONSE_TIME_S = 0.02
DEFAULT_TEMPERATURE_C = 25.0
P_RATED_SHARE = 0.9                     # default p_rated_mw = 0.9 * s_rating_mva


def _from_table(value: Mapping[str, Any], segments: tuple[Segment, ...], ctx: FieldReader,
                columns: tuple[str, ...]) -> list[Profile]:
    """The profiles of ``columns`` (keys of ``value`` naming table columns) of the table ``value`` names
    (``file`` relative to the scenario's folder; :mod:`pvq_nodes.core.profile_table`)."""
    try:
        spec = spec_from_mapping(value, ctx.path.resolve().parent, columns)
        missing = [key for key in columns if key not in value]
        if missing:
            raise TableError(f"missing key {missing[0]!r} (the table column to read)")
        return [table_profile(spec, str(value[key])) for key in columns]
    except (TableError, ValueError) as exc:
        raise ctx.error(segments, str(exc)) from None


def _read_profile(value: Any, segments: tuple[Segment, ...], ctx: FieldReader, lo: float, hi: float,
                  unit: str) -> Profile:
    try:
        if isinstance(value, Mapping) and "file" in value:
            [profile] = _from_table(value, segments, ctx, ("column",))
        else:
            profile = Profile.from_spec(value, format_field(segments))
    except ProfileError as exc:
        sub = split_override_key(exc.field) if exc.field else None
        raise ctx.error(sub if sub is not None else segments, exc.reason) from None
    for i, v in enumerate(profile.values):
        if not lo <= v <= hi:
            where = segments if len(profile.values) == 1 and not isinstance(value, Mapping) \
                else segments + ("value", i)
            raise ctx.error(where, f"must be within [{format_number(lo)}, {format_number(hi)}] {unit}, "
                                   f"got {format_number(v)}")
    return profile


def read_weather(value: Any, plants: tuple[PlantSpec, ...], ctx: FieldReader) -> tuple[tuple[PlantSpec, ...], str]:
    """``weather: {tmy: FILE, day: MM-DD, from_hour: H, tilt_deg: T, azimuth_deg: A}``: every plant's irradiance
    and temperature from a day of a TMY3 file (:mod:`pvq_nodes.core.weather`; a bare name is looked up in
    pvlib's data too). Returns the plants and a one-line description ("" without weather)."""
    if value is None:
        return plants, ""
    at = ("weather",)
    raw = ctx.mapping(value, at, _WEATHER_KEYS, required=("tmy",))
    try:
        path = resolve_tmy(ctx.string(raw["tmy"], at + ("tmy",)), ctx.path.resolve().parent)
        day = tmy_day(path, str(raw.get("day", "06-21")),
                      tilt_deg=None if raw.get("tilt_deg") is None else ctx.number(raw["tilt_deg"], at + ("tilt_deg",)),
                      azimuth_deg=ctx.number(raw.get("azimuth_deg", 180.0), at + ("azimuth_deg",)),
                      from_hour=ctx.number(raw.get("from_hour", 0.0), at + ("from_hour",)))
    except WeatherError as exc:
        raise ctx.error(at, str(exc)) from None
    for k, v in enumerate(day.temperature_c.values):
        if not TEMPERATURE_RANGE_C[0] <= v <= TEMPERATURE_RANGE_C[1]:
            raise ctx.error(at, f"hour {k}: cell temperature {v:.1f} C is outside the plant models' range")
    plants = tuple(p if p.p_mw is not None else replace(p, irradiance_w_m2=day.irradiance_w_m2,
                                                         temperature_c=day.temperature_c) for p in plants)
    return plants, f"{path.name}: {day.site}"


def read_plants(value: Any, case: Network, ctx: FieldReader, *, weather: bool = False) -> tuple[PlantSpec, ...]:
    entries = ctx.sequence(value, ("plants",), "plant mappings")
    if not entries:
        raise ctx.error(("plants",), "needs at least one plant (the dispatcher has nothing to command)")
    slack = case.slack_bus.number
    case_inverters = {g.bus: g for g in case.inverters}
    plants: list[PlantSpec] = []
    seen: dict[int, int] = {}
    for i, entry in enumerate(entries):
        at = ("plants", i)
        direct = isinstance(entry, Mapping) and "p_mw" in entry
        raw = ctx.mapping(entry, at, _PLANT_KEYS,
                          required=("bus",) if weather or direct else ("bus", "irradiance_w_m2"))
        if direct:
            clash = [key for key in _ARRAY_KEYS if key in raw]
            if clash:
                raise ctx.error(at + (clash[0],), "p_mw gives the plant's AC output directly, in place of the PV "
                                                  "array; give either p_mw or irradiance_w_m2/temperature_c/p_rated_mw")
        bus = _bus(raw["bus"], at + ("bus",), case, ctx)
        if bus == slack:
            raise ctx.error(at + ("bus",), f"bus {bus} is the slack (substation) bus; a plant must be elsewhere")
        if bus in seen:
            raise ctx.error(at + ("bus",), f"bus {bus} already has a plant (plants[{seen[bus]}])")
        seen[bus] = i
        if "s_rating_mva" in raw:
            s_rating = ctx.number(raw["s_rating_mva"], at + ("s_rating_mva",), gt=0.0)
        elif bus in case_inverters:
            s_rating = float(case_inverters[bus].s_rating_mva)
            if not s_rating > 0:
                raise ctx.error(at + ("s_rating_mva",), f"the case's generator at bus {bus} has no apparent-power "
                                                         f"rating; give s_rating_mva")
        else:
            raise ctx.error(at + ("bus",), f"bus {bus} has no inverter in the case (inverter buses: "
                                           f"{sorted(case_inverters) or 'none'}); give s_rating_mva to place one")
        if "p_rated_mw" in raw:
            p_rated = ctx.number(raw["p_rated_mw"], at + ("p_rated_mw",), gt=0.0)
            if p_rated > s_rating:
                raise ctx.error(at + ("p_rated_mw",), f"must be <= s_rating_mva = {format_number(s_rating)}, "
                                                      f"got {format_number(p_rated)}")
        else:
            p_rated = P_RATED_SHARE * s_rating
        model = PlantModel.REDUCED
        if "model" in raw:
            text = ctx.string(raw["model"], at + ("model",))
            try:
                model = PlantModel(text)
            except ValueError:
                raise ctx.error(at + ("model",), f"must be one of {', '.join(m.value for m in PlantModel)}, "
                                                 f"got {short_repr(text)}") from None
        response = ctx.number(raw.get("response_time_s", DEFAULT_RESPONSE_TIME_S), at + ("response_time_s",),
                              ge=0.0)
        irradiance = _read_profile(raw.get("irradiance_w_m2", 0.0), at + ("irradiance_w_m2",), ctx, 0.0,
                                   IRRADIANCE_MAX_W_M2, "W/m2")
        temperature = _read_profile(raw.get("temperature_c", DEFAULT_TEMPERATURE_C), at + ("temperature_c",),
                                    ctx, *TEMPERATURE_RANGE_C, "C")
        p_mw = None
        if direct:
            if model is not PlantModel.REDUCED:
                raise ctx.error(at + ("model",), f"p_mw needs the reduced model (the {model.value} model has a "
                                                 f"PV array and DC side to drive), got {model.value!r}")
            p_mw = _read_profile(raw["p_mw"], at + ("p_mw",), ctx, 0.0, math.inf, "MW")
            if p_mw.maximum > s_rating * (1.0 + 1e-9):
                raise ctx.error(at + ("p_mw",), f"must be <= s_rating_mva = {format_number(s_rating)} MW, got "
                                                f"{format_number(p_mw.maximum)}")
        plants.append(PlantSpec(bus=bus, s_rating_mva=s_rating, p_rated_mw=p_rated, irradiance_w_m2=irradiance,
                                temperature_c=temperature, model=model, response_time_s=response, p_mw=p_mw))
    return tuple(plants)


def _bus(value: Any, segments: tuple[Segment, ...], case: Network, ctx: FieldReader) -> int:
    bus = ctx.integer(value, segments)
    if not case.has_bus(bus):
        numbers = case.bus_numbers
        shown = ", ".join(map(str, numbers[:20])) + (", ..." if len(numbers) > 20 else "")
        raise ctx.error(segments, f"no bus {bus} in network {case.name!r} (buses: {shown})")
    return bus


def _meter_period(value: Any, at: tuple, base_s: float, ctx: FieldReader) -> float:
    period_s = ctx.number(value, at, gt=0.0, le=MAX_METER_PERIOD_S)
    ratio = period_s / base_s
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio:
        raise ctx.error(at, f"must be a whole multiple of the scenario's telemetry_period_s = "
                            f"{format_number(base_s)} (the meter reports every k-th period), got "
                            f"{format_number(period_s)}")
    return period_s


def read_loads(value: Any, case: Network, duration_s: float, ctx: FieldReader, *,
               telemetry_period_s: float) -> tuple[LoadSpec, ...]:
    """The ``loads`` section; a load's own ``telemetry_period_s`` (how often its meter reports to SCADA) must be
    a whole multiple of the scenario's ``telemetry_period_s``."""
    if value is None:
        return ()
    entries = ctx.sequence(value, ("loads",), "load mappings")
    loads: list[LoadSpec] = []
    seen: dict[int, int] = {}
    for i, entry in enumerate(entries):
        at = ("loads", i)
        raw = ctx.mapping(entry, at, _LOAD_KEYS, required=("bus",))
        bus = _bus(raw["bus"], at + ("bus",), case, ctx)
        if bus in seen:
            raise ctx.error(at + ("bus",), f"bus {bus} already has a load entry (loads[{seen[bus]}])")
        seen[bus] = i
        constant = (0.0, 0.0)
        if "branches" in raw:
            branches = _read_branches(raw["branches"], at + ("branches",), ctx)
        else:
            case_bus = case.buses[case.bus_index(bus)]
            branches = ()
            constant = (float(case_bus.p_load_mw), float(case_bus.q_load_mvar))
        names = [b.breaker for b in branches]
        schedule: list[ScheduledOperation] = []
        raw_schedule = raw.get("schedule")
        ops = ctx.sequence(raw_schedule if raw_schedule is not None else [], at + ("schedule",),
                           "operations {at_s, breaker, action}")
        if ops and not branches:
            raise ctx.error(at + ("schedule",), f"bus {bus} has no breakers (no branches list: it meters its "
                                                f"case-file load); a schedule needs branches")
        for k, op in enumerate(ops):
            where = at + ("schedule", k)
            raw_op = ctx.mapping(op, where, _OPERATION_KEYS, required=_OPERATION_KEYS)
            at_s = ctx.number(raw_op["at_s"], where + ("at_s",))
            if not 0.0 <= at_s <= duration_s:
                raise ctx.error(where + ("at_s",), f"must be within [0, duration_s = {format_number(duration_s)}], "
                                                   f"got {format_number(at_s)}")
            breaker = ctx.string(raw_op["breaker"], where + ("breaker",))
            if breaker not in names:
                raise ctx.error(where + ("breaker",), f"unknown breaker {short_repr(breaker)}; breakers at bus {bus}: "
                                                      f"{', '.join(names)}")
            action_text = raw_op["action"]
            try:
                action = BreakerAction.parse(action_text)
            except ValueError as exc:
                raise ctx.error(where + ("action",), str(exc)) from None
            schedule.append(ScheduledOperation(at_s, breaker, action))
        interlocks = _read_interlocks(raw.get("interlocks"), at + ("interlocks",), names, ctx)
        p_profile = q_profile = None
        if raw.get("profile") is not None:
            if branches:
                raise ctx.error(at + ("profile",), f"bus {bus} has breakers (branches): a profile is the load of a "
                                                   f"bus without them")
            p_profile, q_profile = _read_load_profile(raw["profile"], at + ("profile",), ctx)
        pseudo = None          # what a state estimator expects the load to be (docs/estimation.md)
        if raw.get("pseudo") is not None:
            pseudo = _read_load_profile(raw["pseudo"], at + ("pseudo",), ctx)
        period_s = None
        if raw.get("telemetry_period_s") is not None:
            period_s = _meter_period(raw["telemetry_period_s"], at + ("telemetry_period_s",), telemetry_period_s, ctx)
        spec = LoadSpec(bus=bus, branches=branches, schedule=tuple(schedule), constant_p_mw=constant[0],
                        constant_q_mvar=constant[1], interlocks=interlocks, p_profile=p_profile,
                        q_profile=q_profile, pseudo=pseudo, telemetry_period_s=period_s)
        if interlocks:
            try:
                spec.panel()
            except BreakerError as exc:
                raise ctx.error(at + ("interlocks",), str(exc)) from None
        loads.append(spec)
    return tuple(loads)


def _read_load_profile(value: Any, at: tuple[Segment, ...], ctx: FieldReader) -> tuple[Profile, Profile]:
    """``profile``: the bus's P and Q over time, load convention: ``{t_s: [...], p_mw: [...], q_mvar: [...]}``
    or a table ``{file: F.csv, p_column: ..., q_column: ..., [time_column, start, hold, scale]}``."""
    if not isinstance(value, Mapping):
        raise ctx.error(at, f"must be a mapping {{t_s, p_mw, q_mvar}} or {{file, p_column, q_column}}, got "
                            f"{short_repr(value)}")
    if "file" in value:
        p_profile, q_profile = _from_table(value, at, ctx, ("p_column", "q_column"))
        return p_profile, q_profile
    raw = ctx.mapping(value, at, _LOAD_PROFILE_KEYS, required=_LOAD_PROFILE_KEYS)
    profiles = []
    for key in ("p_mw", "q_mvar"):
        try:
            profiles.append(Profile.from_spec({"t_s": raw["t_s"], "value": raw[key]}, format_field(at + (key,))))
        except ProfileError as exc:
            raise ctx.error(at + (key,), exc.reason) from None
    return profiles[0], profiles[1]


def _read_interlocks(value: Any, segments: tuple[Segment, ...], names: list[str],
                     ctx: FieldReader) -> tuple[tuple[str, ...], ...]:
    """``interlocks``: groups of breakers of this bus of which at most one may be closed, e.g.
    ``[[BRK4a, BRK4b]]``."""
    if value is None:
        return ()
    groups = ctx.sequence(value, segments, "groups of breaker names, e.g. [[BRK4a, BRK4b]]")
    out = []
    for k, group in enumerate(groups):
        where = segments + (k,)
        members = ctx.sequence(group, where, "breaker names")
        names_k = tuple(ctx.string(name, where + (j,)) for j, name in enumerate(members))
        unknown = [name for name in names_k if name not in names]
        if unknown:
            raise ctx.error(where, f"unknown breaker(s) {', '.join(unknown)}; breakers: {', '.join(names) or 'none'}")
        if len(names_k) < 2 or len(set(names_k)) != len(names_k):
            raise ctx.error(where, f"needs two or more distinct breakers, got {list(names_k)}")
        out.append(names_k)
    return tuple(out)


def _read_branches(value: Any, segments: tuple[Segment, ...], ctx: FieldReader) -> tuple[LoadBranch, ...]:
    entries = ctx.sequence(value, segments, "branch mappings {breaker, p_mw, q_mvar, closed}")
    if not entries:
        raise ctx.error(segments, "needs at least one branch; leave the key out to meter the case-file load")
    branches: list[LoadBranch] = []
    seen: dict[str, int] = {}
    for j, entry in enumerate(entries):
        at = segments + (j,)
        raw = ctx.mapping(entry, at, _BRANCH_KEYS, required=("breaker", "p_mw", "q_mvar"))
        name = ctx.string(raw["breaker"], at + ("breaker",))
        if not _BREAKER_RE.fullmatch(name):
            raise ctx.error(at + ("breaker",), f"must be 1-64 letters, digits, '_', '.' or '-', got {short_repr(name)}")
        if name in seen:
            raise ctx.error(at + ("breaker",), f"duplicate breaker name {name!r} (also branches[{seen[name]}])")
        seen[name] = j
        p_mw = ctx.number(raw["p_mw"], at + ("p_mw",))
        q_mvar = ctx.number(raw["q_mvar"], at + ("q_mvar",))
        closed = ctx.boolean(raw.get("closed", True), at + ("closed",))
        branches.append(LoadBranch(name, p_mw, q_mvar, closed))
    return tuple(branches)
