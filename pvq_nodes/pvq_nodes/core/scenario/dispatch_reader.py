"""Reader of the ``dispatch`` section: the dispatch mode (``opf``, ``zero``, ``zero_q_opf_voltage``, ``local``,
``plugin`` with its ``controller`` and ``options``, ``external`` with its controller's node name), its period, the monitored loads, and the staleness and
deadline limits of the dispatcher's inputs. A plug-in controller is imported and built once here (with the
scenario's folder and the working directory first on the import path), so that a bad one is an error naming
``dispatch.controller``.

Defaults follow from the periods (e.g. ``command_valid_for_s`` = 4 dispatch periods); on the thesis case the
dispatcher monitors Bus4 and Bus6 by default, elsewhere every meter.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..auth.keystore import controller_device
from ..controller import ControllerError, load_controller
from ..controllers.distributed import AgentOptions, DistributedModel
from ..network import Network
from ..profiles import short_repr
from .errors import format_number
from .fields import FieldReader
from .model import DEAD_PLANT_MODES, READ_TELEMETRY_MODES, DispatchMode, DispatchSpec, LoadSpec, PlantSpec

__all__ = ["read_dispatch"]

_DISPATCH_KEYS = ("enabled", "mode", "period_s", "first_at_s", "monitored_loads", "command_valid_for_s",
                  "staleness_limit_s", "telemetry_deadline_s", "read_telemetry", "dead_plant", "controller",
                  "options", "wait_for_controller_s")
DEFAULT_DISPATCH_PERIOD_S = 0.25
VALID_FOR_PERIODS = 4.0                 # default command_valid_for_s = 4 * period_s
THESIS_MONITORED_LOADS = (4, 6)
STALENESS_PERIODS = 4.0                 # default dispatch.staleness_limit_s = 4 * period_s
TELEMETRY_DEADLINE_PERIODS = 5.0        # default dispatch.telemetry_deadline_s = 5 * telemetry_period_s


def read_dispatch(value: Any, case: Network, loads: Sequence[LoadSpec], duration_s: float,
                  solver_period_s: float, telemetry_period_s: float, ctx: FieldReader, *,
                  plants: Sequence[PlantSpec] = (), folder: Path | None = None) -> DispatchSpec:
    at = ("dispatch",)
    raw = ctx.mapping(value if value is not None else {}, at, _DISPATCH_KEYS)
    mode = _read_dispatch_mode(raw, ctx)
    period_s = ctx.number(raw.get("period_s", DEFAULT_DISPATCH_PERIOD_S), at + ("period_s",), gt=0.0)
    if period_s < solver_period_s:
        raise ctx.error(at + ("period_s",), f"must be >= solver_period_s = {format_number(solver_period_s)}, "
                                            f"got {format_number(period_s)}")
    first_at_s = ctx.number(raw.get("first_at_s", period_s), at + ("first_at_s",), ge=0.0)
    if first_at_s > duration_s:
        raise ctx.error(at + ("first_at_s",), f"must be <= duration_s = {format_number(duration_s)}, "
                                              f"got {format_number(first_at_s)}")
    valid_for = ctx.number(raw.get("command_valid_for_s", VALID_FOR_PERIODS * period_s),
                           at + ("command_valid_for_s",), gt=0.0)
    meter_buses = [ld.bus for ld in loads]
    if "monitored_loads" in raw and raw["monitored_loads"] is not None:
        # [] is no meter at all: the substation's measurements only (with a state estimator, docs/estimation.md)
        entries = ctx.sequence(raw["monitored_loads"], at + ("monitored_loads",), "meter bus numbers")
        monitored: list[int] = []
        for k, entry in enumerate(entries):
            bus = ctx.integer(entry, at + ("monitored_loads", k))
            if bus not in meter_buses:
                raise ctx.error(at + ("monitored_loads", k), f"bus {bus} has no loads entry (meter buses: "
                                                              f"{meter_buses or 'none'})")
            if bus in monitored:
                raise ctx.error(at + ("monitored_loads", k), f"bus {bus} listed twice")
            monitored.append(bus)
    else:
        monitored = _default_monitored(case, meter_buses)
    staleness_s = ctx.number(raw.get("staleness_limit_s", STALENESS_PERIODS * period_s),
                             at + ("staleness_limit_s",), gt=0.0)
    if not staleness_s > telemetry_period_s:
        raise ctx.error(at + ("staleness_limit_s",), f"must be > telemetry_period_s = "
                                                     f"{format_number(telemetry_period_s)} (else inputs go stale "
                                                     f"between two telemetry messages), "
                                                     f"got {format_number(staleness_s)}")
    deadline_s = ctx.number(raw.get("telemetry_deadline_s", TELEMETRY_DEADLINE_PERIODS * telemetry_period_s),
                            at + ("telemetry_deadline_s",), gt=0.0)
    if not deadline_s > telemetry_period_s:
        raise ctx.error(at + ("telemetry_deadline_s",), f"must be > telemetry_period_s = "
                                                        f"{format_number(telemetry_period_s)} (else every period "
                                                        f"misses it), got {format_number(deadline_s)}")
    read = ctx.string(raw.get("read_telemetry", READ_TELEMETRY_MODES[0]), at + ("read_telemetry",))
    if read not in READ_TELEMETRY_MODES:
        raise ctx.error(at + ("read_telemetry",), f"must be one of {', '.join(READ_TELEMETRY_MODES)}, "
                                                  f"got {short_repr(read)}")
    dead = ctx.string(raw.get("dead_plant", DEAD_PLANT_MODES[0]), at + ("dead_plant",))
    if dead not in DEAD_PLANT_MODES:
        raise ctx.error(at + ("dead_plant",), f"must be one of {', '.join(DEAD_PLANT_MODES)}, got {short_repr(dead)}")
    search = [str(folder)] if folder is not None else []
    search += [os.getcwd()] if os.getcwd() not in search else []
    if mode is DispatchMode.EXTERNAL:
        controller, options_json = _read_external(raw, ctx), "{}"
    elif mode is DispatchMode.DISTRIBUTED:
        controller, options_json = "", _read_agent_options(raw, case, plants, ctx)
    else:
        controller, options_json = _read_controller(raw, mode, case, plants, search, ctx)
    wait_s = DispatchSpec.wait_for_controller_s
    if "wait_for_controller_s" in raw:
        if mode is not DispatchMode.EXTERNAL:
            raise ctx.error(at + ("wait_for_controller_s",), f"only for dispatch.mode external (the mode is "
                                                             f"{mode.value!r})")
        wait_s = ctx.number(raw["wait_for_controller_s"], at + ("wait_for_controller_s",), gt=0.0)
    return DispatchSpec(enabled=mode is not DispatchMode.ZERO, period_s=period_s, first_at_s=first_at_s,
                        monitored_loads=tuple(monitored), command_valid_for_s=valid_for, mode=mode,
                        staleness_limit_s=staleness_s, telemetry_deadline_s=deadline_s, read_telemetry=read,
                        dead_plant=dead, controller=controller, options_json=options_json,
                        controller_path=os.pathsep.join(search) if mode is DispatchMode.PLUGIN else "",
                        wait_for_controller_s=wait_s)


def _read_external(raw: Mapping[str, Any], ctx: FieldReader) -> str:
    """``dispatch.controller`` of mode external: the node name of the user's controller (and of its key,
    ``controller/<name>``); ``options`` belong to plug-ins."""
    at = ("dispatch",)
    if "options" in raw:
        raise ctx.error(at + ("options",), "only for dispatch.mode plugin: an external controller takes its options "
                                           "itself")
    if "controller" not in raw:
        raise ctx.error(at, "mode external needs controller: the ROS node name of your controller "
                            "(docs/controllers.md, \"External controllers\")")
    name = ctx.string(raw["controller"], at + ("controller",))
    try:
        controller_device(name)
    except ValueError as exc:
        raise ctx.error(at + ("controller",), str(exc)) from None
    return name


def _read_agent_options(raw: Mapping[str, Any], case: Network, plants: Sequence[PlantSpec],
                        ctx: FieldReader) -> str:
    """``dispatch.options`` of mode distributed (rounds, round_timeout_s), as JSON; the feeder's model is built
    once, so that a network the agents cannot model is named here."""
    at = ("dispatch",)
    if "controller" in raw:
        raise ctx.error(at + ("controller",), "not for dispatch.mode distributed: its agents are pvq's")
    options = raw.get("options") or {}
    if not isinstance(options, Mapping):
        raise ctx.error(at + ("options",), f"must be a mapping (rounds, round_timeout_s), got {short_repr(options)}")
    try:
        parsed = AgentOptions.from_mapping(options, "dispatch.options")
        DistributedModel.of(case.with_inverters([(p.bus, p.s_rating_mva) for p in plants]))
    except ControllerError as exc:
        raise ctx.error(at + ("options",) if "options" in str(exc) else at + ("mode",), str(exc)) from None
    return json.dumps(parsed.to_dict(), sort_keys=True)


def _read_controller(raw: Mapping[str, Any], mode: DispatchMode, case: Network, plants: Sequence[PlantSpec],
                     search: Sequence[str], ctx: FieldReader) -> tuple[str, str]:
    """``dispatch.controller`` and ``dispatch.options`` of mode plugin, the controller built once to check it
    (imported with the ``search`` folders first on the path); ``("", "{}")`` in the other modes."""
    at = ("dispatch",)
    if mode is not DispatchMode.PLUGIN:
        for key in ("controller", "options"):
            if key in raw:
                raise ctx.error(at + (key,), f"only for dispatch.mode plugin (the mode is {mode.value!r})")
        return "", "{}"
    if "controller" not in raw:
        raise ctx.error(at, "mode plugin needs controller: package.module:Class (docs/controllers.md)")
    spec = ctx.string(raw["controller"], at + ("controller",))
    options = raw.get("options") or {}
    if not isinstance(options, Mapping):
        raise ctx.error(at + ("options",), f"must be a mapping of the controller's options, got {short_repr(options)}")
    try:
        options_json = json.dumps(options, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ctx.error(at + ("options",), f"must be plain data (numbers, strings, lists, mappings): {exc}") from None
    feeder = case.with_inverters([(p.bus, p.s_rating_mva) for p in plants])
    try:
        load_controller(spec, feeder, json.loads(options_json), search_path=search)
    except ControllerError as exc:
        raise ctx.error(at + ("controller",), str(exc)) from None
    return spec, options_json


def _read_dispatch_mode(raw: Mapping[str, Any], ctx: FieldReader) -> DispatchMode:
    """``dispatch.mode`` and the older ``dispatch.enabled`` (false = mode zero), which must agree.

    When they contradict and exactly one of them was set by an override, the override wins (so that
    ``overrides={"dispatch.mode": "local"}`` works on a file that says ``enabled: true``).
    """
    at = ("dispatch",)
    enabled = ctx.boolean(raw["enabled"], at + ("enabled",)) if "enabled" in raw else None
    mode = None
    if "mode" in raw:
        text = ctx.string(raw["mode"], at + ("mode",))
        try:
            mode = DispatchMode(text)
        except ValueError:
            raise ctx.error(at + ("mode",), f"must be one of {', '.join(m.value for m in DispatchMode)}, "
                                            f"got {short_repr(text)}") from None
    if mode is None:
        return DispatchMode.ZERO if enabled is False else DispatchMode.OPF
    if enabled is None or enabled == (mode is not DispatchMode.ZERO):
        return mode
    mode_over, enabled_over = ctx.is_overridden(at + ("mode",)), ctx.is_overridden(at + ("enabled",))
    if mode_over and not enabled_over:
        return mode
    if enabled_over and not mode_over:
        return DispatchMode.ZERO if not enabled else DispatchMode.OPF
    raise ctx.error(at + ("enabled",), f"{str(enabled).lower()} contradicts dispatch.mode {mode.value!r} "
                                       f"(enabled: false is mode zero); give only mode")


def _default_monitored(case: Network, meter_buses: Sequence[int]) -> list[int]:
    """The thesis' Bus4 and Bus6 (those of them that are metered) on the thesis case; else every meter bus."""
    if case.name == "thesis":
        thesis = [b for b in THESIS_MONITORED_LOADS if b in meter_buses]
        if thesis:
            return thesis
    return list(meter_buses)
