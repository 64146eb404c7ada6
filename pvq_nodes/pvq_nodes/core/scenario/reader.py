"""Reading a whole scenario: :func:`load_scenario` finds the file, applies overrides, and validates it section
by section (the ``*_reader`` modules) into a :class:`Scenario`, before anything starts.

The top-level keys, the timing and the ``network`` section are read here. Every problem raises
:class:`ScenarioError` naming the file, the field path and the line.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Mapping

from ..casefile import CaseFileError, read_case, shipped_cases
from ..network import Network, NetworkError
from ..profiles import short_repr
from .attacks_reader import read_attacks
from .devices_reader import read_loads, read_plants, read_weather
from .dispatch_reader import read_dispatch
from .errors import ScenarioError, format_number, one_line
from .fallback_reader import default_fallback, plant_with_fallback, read_fallback
from .faults_reader import read_faults
from .fields import FieldReader
from .files import is_bare_name, locate_scenario, read_text
from .model import PACES, Pace, Scenario
from .overrides import apply_overrides
from .estimation_reader import read_estimation
from .processes_reader import read_processes
from .security_reader import read_security
from .yaml_dialect import parse_yaml

__all__ = ["load_scenario"]

V_SUBSTATION_RANGE_PU = (0.8, 1.2)            # a plausibility limit rather than a hard model limit
#: longest run: a leap year of sim time (SimBench's profiles are one year; sim time counts in int64 ns)
MAX_DURATION_S = 366 * 86400.0
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")
_TOP_KEYS = ("name", "description", "network", "duration_s", "real_time_factor", "clock_step_s",
             "telemetry_period_s", "solver_period_s", "v_substation_pu", "dispatch", "plants", "loads",
             "fallback", "faults", "processes", "security", "pace", "attacks", "weather",
             "report", "estimation")

DEFAULT_CLOCK_STEP_S = 0.005
DEFAULT_TELEMETRY_PERIOD_S = 0.02
DEFAULT_SOLVER_PERIOD_S = 0.02
DEFAULT_REAL_TIME_FACTOR = 1.0
#: Without a ``pace`` key, a scenario of at most this much sim time runs in real time (the thesis scenarios and
#: the latency benchmark), a longer one in lock-step.
REALTIME_DEFAULT_MAX_DURATION_S = 60.0


def load_scenario(path_or_name: str | os.PathLike[str], *, overrides: Mapping[str, Any] | None = None,
                  read_keystore: bool = True) -> Scenario:
    """Read and validate a scenario: a shipped name (see :func:`shipped_scenarios`) or a YAML file path.

    :param overrides: values set on top of the file before validation, as nested mappings
        (``{"dispatch": {"enabled": False}}``) or field paths (``{"dispatch.enabled": False,
        "plants[0].irradiance_w_m2": 500, "real_time_factor": 2.0}``). Mappings merge; other values replace.
    :param read_keystore: read ``security.keystore`` and check it has a key for every device (the default);
        False only resolves its path (for ``pvq keys create``, which makes that file).
    :raises ScenarioError: anything wrong, naming the file and the field path.
    """
    path, display = locate_scenario(path_or_name)
    text = read_text(path, display)
    data, root = parse_yaml(text, path, display)
    ctx = FieldReader(path, display, root)
    if overrides:
        data, over_paths = apply_overrides(data, overrides, ctx)
        ctx = FieldReader(path, display, root, over_paths)
    if data is None:
        raise ScenarioError(path, "", "empty file; a scenario is a mapping with keys " + ", ".join(_TOP_KEYS),
                            display=display)
    return _build_scenario(data, path, ctx, read_keystore=read_keystore)


def _build_scenario(data: Any, path: Path, ctx: FieldReader, *, read_keystore: bool = True) -> Scenario:
    top = ctx.mapping(data, (), _TOP_KEYS, required=("network", "duration_s", "plants"))

    name = path.stem
    if "name" in top:
        name = ctx.string(top["name"], ("name",))
        if not _NAME_RE.fullmatch(name):
            raise ctx.error(("name",), f"must be 1-64 letters, digits, '_', '.' or '-' starting with a letter "
                                       f"or digit, got {short_repr(name)}")
    description = ""
    if top.get("description") is not None:
        description = ctx.string(top["description"], ("description",))

    network_spec, network_path, case = _read_network(top["network"], path, ctx)

    duration_s = ctx.number(top["duration_s"], ("duration_s",), gt=0.0, le=MAX_DURATION_S)
    rtf = ctx.number(top.get("real_time_factor", DEFAULT_REAL_TIME_FACTOR), ("real_time_factor",), gt=0.0)
    pace = _read_pace(top.get("pace"), duration_s, ctx)
    clock_step_s = ctx.number(top.get("clock_step_s", DEFAULT_CLOCK_STEP_S), ("clock_step_s",), gt=0.0, le=3600.0)
    if clock_step_s > duration_s:
        raise ctx.error(("clock_step_s",), f"must be <= duration_s = {format_number(duration_s)}, "
                                           f"got {format_number(clock_step_s)}")
    telemetry_period_s = ctx.number(top.get("telemetry_period_s", DEFAULT_TELEMETRY_PERIOD_S),
                                    ("telemetry_period_s",), gt=0.0)
    solver_period_s = ctx.number(top.get("solver_period_s", DEFAULT_SOLVER_PERIOD_S), ("solver_period_s",),
                                 gt=0.0)

    slack = case.slack_bus
    if "v_substation_pu" in top:
        lo, hi = V_SUBSTATION_RANGE_PU
        v_substation_pu = ctx.number(top["v_substation_pu"], ("v_substation_pu",), ge=lo, le=hi)
    else:
        v_substation_pu = float(slack.v_pu)

    plants = read_plants(top["plants"], case, ctx, weather=top.get("weather") is not None)
    plants, weather = read_weather(top.get("weather"), plants, ctx)
    loads = read_loads(top.get("loads", []), case, duration_s, ctx, telemetry_period_s=telemetry_period_s)
    dispatch = read_dispatch(top.get("dispatch", {}), case, loads, duration_s, solver_period_s,
                             telemetry_period_s, ctx, plants=plants, folder=path.resolve().parent)
    if dispatch.external and pace is Pace.LOCKSTEP:
        if top.get("pace") is not None:
            raise ctx.error(("pace",), "lockstep, but dispatch.mode is external: the clock cannot grant steps to a "
                                       "controller it does not run; use pace: realtime")
        pace = Pace.REALTIME           # a long external run is paced by the wall clock too
    estimation = read_estimation(top.get("estimation"), ctx, case)
    if estimation.enabled and not estimation.lead_s < dispatch.period_s:
        raise ctx.error(("estimation", "lead_s"), f"must be < dispatch.period_s = {format_number(dispatch.period_s)} "
                                                  f"(an estimate per dispatch), got {format_number(estimation.lead_s)}")
    fallback = read_fallback(top.get("fallback"), ("fallback",), default_fallback(dispatch), dispatch, ctx)
    plants = tuple(plant_with_fallback(plant, i, top["plants"][i], fallback, dispatch, ctx)
                   for i, plant in enumerate(plants))
    link_faults, events, network_faults = read_faults(top.get("faults"), plants, loads, dispatch, duration_s,
                                                      ctx)

    return Scenario(name=name, description=description, network=network_spec, network_path=network_path,
                    case=case, duration_s=duration_s, real_time_factor=rtf, clock_step_s=clock_step_s,
                    telemetry_period_s=telemetry_period_s, solver_period_s=solver_period_s,
                    v_substation_pu=v_substation_pu, dispatch=dispatch, plants=plants, loads=loads,
                    source=path.resolve(), fallback=fallback.spec, liveliness_lease_s=fallback.liveliness_lease_s,
                    link_faults=link_faults, events=events, network_faults=network_faults,
                    processes=read_processes(top.get("processes"), events, ctx),
                    security=read_security(top.get("security"), path, name, plants, ctx, read_keystore,
                                           meter_buses=[ld.bus for ld in loads], controller=dispatch.external),
                    profile_at_s=_read_report(top.get("report"), duration_s, ctx),
                    bag_log_time=_read_bag_log_time(top.get("report"), ctx),
                    estimation=estimation,
                    pace=pace, real_time_factor_given=ctx.is_overridden(["real_time_factor"]), weather=weather,
                    attacks=read_attacks(top.get("attacks"), plants, loads, duration_s, ctx,
                                         monitored=dispatch.monitored_loads, link_faults=link_faults))


def _read_report(value: Any, duration_s: float, ctx: FieldReader) -> tuple[float, ...]:
    """``report``: ``profile_at_s``, the sim times (0..duration_s, s) at which a study run's
    ``voltage_profile.png`` shows the feeder; absent, the samples of its lowest and highest voltage and its
    middle."""
    if value is None:
        return ()
    report = ctx.mapping(value, ("report",), ("profile_at_s", "bag_log_time"))
    if report.get("profile_at_s") is None:
        return ()
    at = ("report", "profile_at_s")
    times = ctx.sequence(report["profile_at_s"], at, "sim times (s)")
    return tuple(ctx.number(t, at + (k,), ge=0.0, le=duration_s) for k, t in enumerate(times))


#: ``report.bag_log_time``: the bag's MCAP log time is each message's receive time (wall) or its sim time (its
#: header stamp; the recorder's sim time for a message without one), so a replay in Foxglove lines up with the run
BAG_LOG_TIMES = ("receive", "sim")


def _read_bag_log_time(value: Any, ctx: FieldReader) -> str:
    """``report.bag_log_time``: ``receive`` (the default) or ``sim``."""
    if value is None:
        return BAG_LOG_TIMES[0]
    report = ctx.mapping(value, ("report",), ("profile_at_s", "bag_log_time"))
    chosen = report.get("bag_log_time", BAG_LOG_TIMES[0])
    if chosen not in BAG_LOG_TIMES:
        raise ctx.error(("report", "bag_log_time"), f"must be one of {', '.join(BAG_LOG_TIMES)}, "
                                                    f"got {short_repr(chosen)}")
    return str(chosen)


def _read_pace(value: Any, duration_s: float, ctx: FieldReader) -> Pace:
    """``pace``: ``realtime`` or ``lockstep``; absent (or null), realtime up to
    :data:`REALTIME_DEFAULT_MAX_DURATION_S` of sim time and lockstep beyond."""
    if value is None:
        return Pace.REALTIME if duration_s <= REALTIME_DEFAULT_MAX_DURATION_S else Pace.LOCKSTEP
    if not isinstance(value, str) or value not in PACES:
        raise ctx.error(("pace",), f"must be one of {', '.join(PACES)}, got {short_repr(value)}")
    return Pace(value)


def _read_network(value: Any, path: Path, ctx: FieldReader) -> tuple[str, Path, Network]:
    """Resolve ``network`` (a shipped case name, or a path relative to the scenario file) and read it."""
    spec = ctx.string(value, ("network",))
    if not spec.strip():
        raise ctx.error(("network",), f"must name a case; shipped cases: {', '.join(shipped_cases())}")
    shipped = shipped_cases()
    if is_bare_name(spec) and spec in shipped:
        target: str | Path = spec
    else:
        candidate = Path(os.path.expanduser(spec))
        target = candidate if candidate.is_absolute() else path.resolve().parent / candidate
    try:
        case = read_case(target)
    except CaseFileError as exc:
        raise ctx.error(("network",), f"cannot read case {spec!r}: {one_line(exc)}") from None
    except (NetworkError, OSError, ValueError) as exc:
        raise ctx.error(("network",), f"cannot read case {spec!r}: {one_line(exc)}") from None
    if case.island_error():           # the power flow would refuse it at start: say so now
        raise ctx.error(("network",), f"cannot run on case {spec!r}: {case.island_error()}")
    case_path = Path(case.source) if case.source else None
    if case_path is None or not case_path.is_file():
        case_path = shipped[spec] if isinstance(target, str) else Path(target)
    return spec, case_path.resolve(), case
