"""The controller plug-in API: what a dispatch algorithm is given and what it returns, and how one is loaded.

A controller is a class named ``package.module:Class`` in a scenario (``dispatch: {mode: plugin, controller:
..., options: {...}}``). pvq builds it once as ``Class(network, options)`` (the feeder as the dispatcher sees
it, with an inverter at every plant bus; the scenario's ``options`` mapping) and calls
``dispatch(inputs, t_s)`` at every dispatch tick with :class:`ControllerInputs`; it returns
:class:`ControllerCommands` (or a plain ``{bus: q_mvar}`` mapping). Everything else (supervised telemetry,
staleness, fallbacks, signing, QoS, the status topic, the summary) stays pvq's: the
:class:`~pvq_nodes.core.dispatch.Dispatcher` checks the commands (every plant, finite, within the plant's
capability, unavailable plants at the Q they are assumed to hold) and holds the last good ones when a
controller raises. Guide: docs/controllers.md. No ROS.
"""

from __future__ import annotations

import importlib
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Protocol, Sequence

from .local_control import FallbackSpec, q_capability_mvar
from .network import Network

__all__ = ["CheckedCommands", "Controller", "ControllerCommands", "ControllerError", "ControllerInputs",
           "V_SETPOINT_RANGE_PU", "check_commands", "load_controller",
           "q_capability_mvar"]


class ControllerError(ValueError):
    """A controller that cannot be loaded or built, or commands that cannot be used; the message says which."""


@dataclass(frozen=True)
class ControllerInputs:
    """What a controller is given at one dispatch (generator convention for plants, load convention for loads).

    :ivar t_s: the dispatch's sim time.
    :ivar plant_buses: the plants, in command order.
    :ivar p_inv_mw: each plant's real power (measured, clipped to its rating; the case file's before any sample).
    :ivar s_rating_mva: each plant's inverter rating.
    :ivar q_max_mvar: what each plant can give at its P: sqrt(S^2 - P^2); a command is clipped to +-this.
    :ivar available: False for a plant that does not follow commands now (stale, lost, gone, in a fallback);
        its command is replaced by ``q_fixed_mvar``.
    :ivar q_fixed_mvar: the Q an unavailable plant is assumed to hold, by bus.
    :ivar plant_v_pu: each plant's PCC voltage as it reported it (NaN when none).
    :ivar load_buses: the monitored loads; ``loads``: their ``(p_mw, q_mvar)`` (measured, or the case file's).
    :ivar last_q_mvar: the commands of the previous dispatch (0 before any); ``last_v_substation_pu``: the
        substation setpoint in force.
    :ivar input_age_s: each input's age (``inverter/bus<N>``, ``meter/bus<N>``; -1 = never received).
    """

    t_s: float
    plant_buses: tuple[int, ...]
    p_inv_mw: Mapping[int, float]
    s_rating_mva: Mapping[int, float]
    q_max_mvar: Mapping[int, float]
    available: Mapping[int, bool]
    q_fixed_mvar: Mapping[int, float]
    plant_v_pu: Mapping[int, float]
    load_buses: tuple[int, ...]
    loads: Mapping[int, tuple[float, float]]
    last_q_mvar: Mapping[int, float]
    last_v_substation_pu: float
    input_age_s: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ControllerCommands:
    """What a controller returns: a Q command (Mvar, generator convention) for every plant, and optionally a
    substation voltage setpoint (pu; None = keep the one in force), a status word, the losses it expects (kW)
    and how many iterations it took (for the status topic)."""

    q_mvar: Mapping[int, float]
    v_substation_pu: float | None = None
    status: str = "ok"
    losses_kw: float = math.nan
    iterations: int = 0
    #: optional Volt-VAR curves to send, ``{bus: (V1..V4 pu, Q1..Q4 percent of S)}``: what an inverter whose
    #: fallback is ``volt_var`` applies once commands go stale (:mod:`pvq_nodes.core.volt_var_curve`)
    volt_var: Mapping[int, tuple[Sequence[float], Sequence[float]]] | None = None


class Controller(Protocol):
    """The plug-in's shape: ``Class(network, options)``, then ``dispatch(inputs, t_s)`` at every tick."""

    def dispatch(self, inputs: ControllerInputs, t_s: float) -> ControllerCommands | Mapping[int, float]:
        ...


def load_controller(spec: str, network: Network, options: Mapping[str, Any] | None = None, *,
                    search_path: Iterable[str | Path] = ()) -> Controller:
    """Import ``package.module:Class`` (with ``search_path`` folders first on ``sys.path``) and build it as
    ``Class(network, options)``.

    :raises ControllerError: a malformed spec, a module that does not import, no such class, no ``dispatch``
        method, or a constructor that raises; the message names the spec and the cause.
    """
    module_name, sep, class_name = str(spec).partition(":")
    if not sep or not module_name or not class_name or not all(p.isidentifier() for p in module_name.split(".")) \
            or not class_name.isidentifier():
        raise ControllerError(f"{spec!r} is not 'package.module:Class'")
    for folder in reversed([str(Path(p)) for p in search_path]):
        if folder not in sys.path:
            sys.path.insert(0, folder)
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:   # noqa: BLE001 - any import-time failure is the plug-in's and is reported
        raise ControllerError(f"{spec}: module {module_name!r} does not import: {type(exc).__name__}: {exc}") \
            from None
    cls = getattr(module, class_name, None)
    if cls is None:
        raise ControllerError(f"{spec}: module {module_name!r} has no {class_name!r}")
    if not callable(getattr(cls, "dispatch", None)):
        raise ControllerError(f"{spec}: {class_name} has no dispatch(inputs, t_s) method")
    try:
        return cls(network, dict(options or {}))
    except Exception as exc:   # noqa: BLE001
        raise ControllerError(f"{spec}: {class_name}(network, options) raised {type(exc).__name__}: {exc}") \
            from None


#: a substation setpoint outside this band is no setpoint a controller meant (pu)
V_SETPOINT_RANGE_PU = (0.9, 1.1)


@dataclass(frozen=True)
class CheckedCommands:
    """A controller's commands as the dispatcher issues them, and what it changed (one line per change)."""

    q_mvar: dict[int, float]
    v_substation_pu: float
    status: str
    losses_kw: float
    iterations: int
    notes: tuple[str, ...]
    volt_var: dict[int, tuple[tuple[float, ...], tuple[float, ...]]] = field(default_factory=dict)


def check_commands(raw: Any, inputs: ControllerInputs, *, name: str = "controller") -> CheckedCommands:
    """Turn what ``dispatch`` returned into the commands to issue: every plant's Q finite, within
    +-``q_max_mvar`` (clipped, with a note), an unavailable plant's replaced by its ``q_fixed_mvar``; the
    substation setpoint ``inputs.last_v_substation_pu`` when the controller gave none.

    :raises ControllerError: not commands or a mapping, a plant without a command or with one that is no
        finite number, a setpoint that is no finite number in :data:`V_SETPOINT_RANGE_PU`.
    """
    if isinstance(raw, ControllerCommands):
        commands = raw
    elif isinstance(raw, Mapping):
        commands = ControllerCommands(q_mvar=raw)
    else:
        raise ControllerError(f"{name}.dispatch returned {type(raw).__name__}, not ControllerCommands or a "
                              f"{{bus: q_mvar}} mapping")
    given = {}
    for key, value in dict(commands.q_mvar).items():
        try:
            given[int(key)] = value
        except (TypeError, ValueError):
            raise ControllerError(f"{name}: command key {key!r} is not a bus number") from None
    missing = [bus for bus in inputs.plant_buses if bus not in given]
    if missing:
        raise ControllerError(f"{name}: no command for plant bus(es) {missing}")
    q_out: dict[int, float] = {}
    notes: list[str] = []
    for bus in inputs.plant_buses:
        try:
            q = float(given[bus])
        except (TypeError, ValueError):
            q = math.nan
        if not math.isfinite(q):
            raise ControllerError(f"{name}: the command for bus {bus} is {given[bus]!r}, not a finite number")
        if not inputs.available.get(bus, True):
            q_out[bus] = float(inputs.q_fixed_mvar.get(bus, 0.0))
            continue
        limit = float(inputs.q_max_mvar[bus])
        if abs(q) > limit + 1e-9:
            notes.append(f"{name}: bus {bus} command {q:+.6g} Mvar clipped to its capability +-{limit:.6g} Mvar")
            q = math.copysign(limit, q)
        q_out[bus] = q
    v = commands.v_substation_pu
    if v is None:
        v_out = float(inputs.last_v_substation_pu)
    else:
        try:
            v_out = float(v)
        except (TypeError, ValueError):
            v_out = math.nan
        lo, hi = V_SETPOINT_RANGE_PU
        if not (math.isfinite(v_out) and lo <= v_out <= hi):
            raise ControllerError(f"{name}: substation setpoint {v!r} pu is not a finite number in [{lo}, {hi}]")
    try:
        losses = float(commands.losses_kw)
    except (TypeError, ValueError):
        losses = math.nan
    curves: dict[int, tuple[tuple[float, ...], tuple[float, ...]]] = {}
    for key, value in dict(commands.volt_var or {}).items():
        try:
            bus = int(key)
            v_pts, q_pts = value
            spec = FallbackSpec(mode="volt_var", volt_var_v_pu=tuple(v_pts), volt_var_q_pct=tuple(q_pts))
        except (TypeError, ValueError) as exc:      # FallbackSpecError is a ValueError
            raise ControllerError(f"{name}: the Volt-VAR curve for bus {key!r} is not (V1..V4, Q1..Q4): {exc}") \
                from None
        if bus not in inputs.plant_buses:
            raise ControllerError(f"{name}: a Volt-VAR curve for bus {bus}, which is not a plant")
        curves[bus] = (spec.volt_var_v_pu, spec.volt_var_q_pct)
    return CheckedCommands(q_mvar=q_out, v_substation_pu=v_out, status=str(commands.status)[:64] or "ok",
                           losses_kw=losses, iterations=max(0, int(commands.iterations or 0)), notes=tuple(notes),
                           volt_var=curves)
