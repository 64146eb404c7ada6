"""Scenario files: one YAML file describes a whole run (network, timing, plants, loads, dispatch, fallbacks,
communication faults).

The format is the contract of ``docs/architecture.md`` ("Scenario files" and "Communication faults, detection
and fallbacks"); :func:`load_scenario` reads and validates a file *before anything starts*, and
:func:`node_parameters` turns the result into the parameters of every node ("Node parameters"), which
:func:`write_params_file` writes as one ROS 2 params file. Fault presets (``data/faults/<name>.yaml``, for
``pvq experiment comm-loss --faults``) are read by :func:`load_fault_preset` and merged over a scenario as an
override of its ``faults`` section.

Every problem raises :class:`ScenarioError`, whose message names the file and the field path, e.g.::

    variable_load.yaml: loads[1].schedule[0].at_s: must be within [0, duration_s = 2.0], got -1.0 (line 41)

Sign conventions are those of :mod:`pvq_nodes.core.network`: load convention for loads and breaker branches
(positive ``q_mvar`` inductive), generator convention for plants.

Notes on the YAML dialect: PyYAML reads YAML 1.1, where ``1e-3`` (no dot) would be a *string*; scenario files
are read with a loader that takes ``1e-3``, ``5E3`` and ``1.5e3`` as numbers. Duplicate keys in one mapping are
an error (PyYAML would silently keep the last).

This module imports no ROS code.
"""

from __future__ import annotations

import enum
import json
import math
import os
import re
from dataclasses import dataclass, field as dc_field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from .auth import KeystoreError, device_names, load_keystore
from .breakers import BreakerAction, BreakerPanel, LoadBranch, ScheduledOperation
from .casefile import CaseFileError, read_case, shipped_cases
from .fallback import (FALLBACK_MODES, VOLT_VAR_CATEGORY_B_Q_PCT, VOLT_VAR_CATEGORY_B_V_PU, VOLT_VAR_Q_MAX_PCT,
                       VOLT_VAR_V_MAX_PU, VOLT_VAR_V_MIN_PU, FallbackSpec, FallbackSpecError)
from .fault_events import KILL_SIGNALS, LINK_ACTIONS, NetworkAction, NetworkFaults, ProcessEvent
from .faults import DIRECTIONS, LinkFaultTable, LinkImpairment, Outage
from .network import Network, NetworkError
from .profiles import Profile, ProfileError, profile_points, short_repr

__all__ = [
    "DispatchMode",
    "DispatchSpec",
    "LoadSpec",
    "PlantModel",
    "PlantSpec",
    "ProcessLayout",
    "Scenario",
    "ScenarioError",
    "SECURITY_MODES",
    "SecuritySpec",
    "fault_preset_description",
    "fault_preset_min_duration_s",
    "load_fault_preset",
    "load_scenario",
    "node_parameters",
    "run_node_names",
    "shipped_fault_presets",
    "scenario_summary_text",
    "shipped_scenarios",
    "write_params_file",
    "NODE_SCENARIO_CLOCK",
    "NODE_FEEDER_SOLVER",
    "NODE_OPF_DISPATCHER",
    "NODE_RECORDER",
    "inverter_link_name",
    "inverter_node_name",
    "meter_link_name",
    "meter_node_name",
]

_SCENARIOS_DIR = Path(__file__).resolve().parents[1] / "data" / "scenarios"
_FAULT_PRESETS_DIR = Path(__file__).resolve().parents[1] / "data" / "faults"
_SCENARIO_SUFFIXES = (".yaml", ".yml")
_MAX_FILE_BYTES = 1024 * 1024

# Node names (docs/architecture.md "Processes"); the same as pvq_nodes.ros.topics, kept here so that the core
# does not import the ROS side.
NODE_SCENARIO_CLOCK = "scenario_clock"
NODE_FEEDER_SOLVER = "feeder_solver"
NODE_OPF_DISPATCHER = "opf_dispatcher"
NODE_RECORDER = "recorder"


def inverter_node_name(bus: int) -> str:
    """``inverter_bus<N>``, the node of the plant at bus ``N``."""
    return f"inverter_bus{int(bus)}"


def meter_node_name(bus: int) -> str:
    """``meter_bus<N>``, the node of the load meter at bus ``N``."""
    return f"meter_bus{int(bus)}"


_INVERTER_NODE_RE = re.compile(r"inverter_bus(\d+)")

# Link names and directions of ``faults.links`` (pvq_nodes.core.faults).
UPLINK, DOWNLINK = DIRECTIONS
SUBSTATION_LINK = "substation"
ALL_LINKS = "all"
BOTH_DIRECTIONS = "both"
_DEVICE_LINK_RE = re.compile(r"(inverter|meter)/bus(\d+)")


def inverter_link_name(bus: int) -> str:
    """``inverter/bus<N>``, the SCADA link of the plant at bus ``N``."""
    return f"inverter/bus{int(bus)}"


def meter_link_name(bus: int) -> str:
    """``meter/bus<N>``, the SCADA link of the load meter at bus ``N`` (uplink only)."""
    return f"meter/bus{int(bus)}"


def run_node_names(plant_buses: Sequence[int], meter_buses: Sequence[int],
                   mode: DispatchMode | str = "opf") -> list[str]:
    """The nodes a run starts, in :func:`node_parameters` order: clock, solver, inverters, meters, dispatcher
    (not in mode ``local``), recorder."""
    names = [NODE_SCENARIO_CLOCK, NODE_FEEDER_SOLVER]
    names += [inverter_node_name(b) for b in plant_buses]
    names += [meter_node_name(b) for b in meter_buses]
    if DispatchMode(mode) is not DispatchMode.LOCAL:
        names.append(NODE_OPF_DISPATCHER)
    names.append(NODE_RECORDER)
    return names


# Ranges that are physical plausibility limits rather than hard model limits.
IRRADIANCE_MAX_W_M2 = 2000.0
TEMPERATURE_RANGE_C = (-60.0, 100.0)
V_SUBSTATION_RANGE_PU = (0.8, 1.2)
VOLT_VAR_V_RANGE_PU = (VOLT_VAR_V_MIN_PU, VOLT_VAR_V_MAX_PU)   # open interval of the Volt-VAR voltages
VOLT_VAR_Q_LIMIT_PCT = VOLT_VAR_Q_MAX_PCT                    # |Q| of a Volt-VAR point, percent of S

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")
_IDENT_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
_BREAKER_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}")


# ================================================================================================
# errors
# ================================================================================================
class ScenarioError(ValueError):
    """A scenario file (or an override) that cannot be used.

    :ivar path: the scenario file (a :class:`~pathlib.Path`; for an unknown shipped name, that name).
    :ivar field: the field path, e.g. ``"loads[1].schedule[0].at_s"``; ``""`` for the file as a whole.
    :ivar message: what is wrong, naming the offending value.
    :ivar line: 1-based line of the field in the file when known, else ``None``.

    ``str()`` is ``"<file>: <field>: <message>"`` (``"<file>: <message>"`` without a field), followed by
    ``" (line N)"`` when the line is known.
    """

    def __init__(self, path: str | os.PathLike[str], field: str, message: str, line: int | None = None,
                 display: str | None = None) -> None:
        self.path = Path(os.fspath(path))
        self.field = field
        self.message = message
        self.line = line
        self.display = display if display is not None else os.fspath(path)
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [self.display]
        if self.field:
            parts.append(self.field)
        parts.append(self.message)
        text = ": ".join(parts)
        return f"{text} (line {self.line})" if self.line is not None else text

    def __reduce__(self):  # keep the attributes through pickling
        return (self.__class__, (self.path, self.field, self.message, self.line, self.display))


# ================================================================================================
# the data model
# ================================================================================================
class PlantModel(str, enum.Enum):
    """Which inverter/PV model a plant node runs (compares equal to its string value)."""

    REDUCED = "reduced"       # first-order P and Q response with time constant response_time_s
    DETAILED = "detailed"     # the switching-level model (the physics work package)


class DispatchMode(str, enum.Enum):
    """What commands the inverters (``dispatch.mode``; compares equal to its string value)."""

    OPF = "opf"        # the OPF dispatcher, every period_s
    ZERO = "zero"      # the dispatcher sends Qcmd 0 to every inverter: the no-support baseline (enabled: false)
    LOCAL = "local"    # no dispatcher process: every inverter runs its fallback from t = 0 (purely local control)


@dataclass(frozen=True)
class DispatchSpec:
    """The ``dispatch`` section: how and when the OPF dispatcher commands the inverters.

    ``enabled`` and ``mode`` say the same thing twice (``enabled`` is the older key): ``enabled`` is False
    exactly in mode ``zero``. Constructing with only one of them sets the other; ``DispatchSpec(enabled=False)``
    is mode ``zero``.
    """

    enabled: bool = True                   # False = no-support baseline: Qcmd 0 to every inverter
    period_s: float = 0.25                 # dispatch period in sim time (the thesis' 0.25 s)
    first_at_s: float = 0.25               # time of the first dispatch
    monitored_loads: tuple[int, ...] = ()  # meter buses whose telemetry the OPF uses
    command_valid_for_s: float = 1.0       # validity written into each Qcmd
    mode: DispatchMode = DispatchMode.OPF
    staleness_limit_s: float = 1.0         # an input older than this: its device is unavailable to the OPF
    telemetry_deadline_s: float = 0.1      # QoS deadline of the dispatcher's telemetry subscriptions
    read_telemetry: str = "on_arrival"     # or "at_tick": the dispatcher reads its inputs at the ticks (scale)

    def __post_init__(self) -> None:
        mode = DispatchMode(self.mode)
        if not self.enabled and mode is DispatchMode.OPF:
            mode = DispatchMode.ZERO
        if not self.enabled and mode is not DispatchMode.ZERO:
            raise ValueError(f"dispatch enabled=False contradicts mode {mode.value!r} (enabled false = mode zero)")
        object.__setattr__(self, "mode", mode)
        object.__setattr__(self, "enabled", mode is not DispatchMode.ZERO)

    @property
    def runs_dispatcher(self) -> bool:
        """True when the run starts the ``opf_dispatcher`` node (modes ``opf`` and ``zero``)."""
        return self.mode is not DispatchMode.LOCAL


@dataclass(frozen=True)
class PlantSpec:
    """One PV plant (one ``inverter_node``). Generator convention for its output."""

    bus: int
    s_rating_mva: float                    # inverter apparent-power rating
    p_rated_mw: float                      # array output at 1000 W/m2 and 25 C
    irradiance_w_m2: Profile
    temperature_c: Profile = dc_field(default_factory=lambda: Profile.constant(25.0))
    model: PlantModel = PlantModel.REDUCED
    response_time_s: float = 0.02          # first-order time constant of P and Q (reduced model)
    fallback: FallbackSpec = dc_field(default_factory=FallbackSpec)   # the top-level fallback + its overrides
    command_deadline_s: float = 0.375      # QoS deadline of the inverter's command subscription
    liveliness_lease_s: float = 1.0        # liveliness lease of its telemetry writer (the run's one value)

    @property
    def node_name(self) -> str:
        return inverter_node_name(self.bus)


@dataclass(frozen=True)
class LoadSpec:
    """One metered load bus (one ``load_meter_node``). Load convention for every power.

    With ``branches`` the bus load is the sum over the closed branches, switched by ``schedule`` and the
    breaker service. Without (the file's entry has no ``branches`` list) the bus has no breakers and meters
    the constant load ``constant_p_mw + j constant_q_mvar``, the bus's load in the case file.
    """

    bus: int
    branches: tuple[LoadBranch, ...] = ()
    schedule: tuple[ScheduledOperation, ...] = ()
    constant_p_mw: float = 0.0
    constant_q_mvar: float = 0.0

    @property
    def node_name(self) -> str:
        return meter_node_name(self.bus)

    @property
    def from_case(self) -> bool:
        """True for a constant (case-file) load without breakers."""
        return not self.branches

    def panel(self) -> BreakerPanel:
        """A fresh :class:`BreakerPanel` in the initial state with this bus's schedule (empty for a constant
        load: use :attr:`initial_p_mw` / :attr:`initial_q_mvar` then)."""
        return BreakerPanel(self.branches, self.schedule)

    @property
    def initial_p_mw(self) -> float:
        """The load at t = 0: closed branches, or the constant load."""
        if self.from_case:
            return float(self.constant_p_mw)
        return float(sum(b.p_mw for b in self.branches if b.closed))

    @property
    def initial_q_mvar(self) -> float:
        if self.from_case:
            return float(self.constant_q_mvar)
        return float(sum(b.q_mvar for b in self.branches if b.closed))


#: ``SecuritySpec.mode``: a keystore made by the launcher for each run, the scenario's (or ``--keys``) keystore,
#: or no authentication (``security.authenticate: false``)
SECURITY_MODES = ("per_run", "keystore", "off")


@dataclass(frozen=True)
class SecuritySpec:
    """The ``security`` section: authenticated commands (docs/architecture.md, "Authenticated commands").

    Authentication is on unless a scenario turns it off: a scenario that names no keystore runs with one that
    the launcher makes for exactly the run's devices in the run's folder (:attr:`per_run`).

    :ivar authenticate: False (``security.authenticate: false``) = nothing is authenticated; True (the default)
        = the dispatcher signs and the devices verify.
    :ivar keystore: the keystore file (absolute): the scenario's, read and checked at load time to hold a key
        for every device of the run (each plant's ``inverter/bus<N>`` and ``substation``); or, after
        :meth:`for_run`, the per-run keystore's path. None: off, or a per-run keystore not made yet.
    :ivar require_auth: the devices refuse untagged commands (false = transition mode: a tag that is present must
        verify, untagged commands are accepted; only with a keystore of the scenario's). False when off.
    :ivar per_run: the keystore is (to be) made by the launcher for this run.
    :ivar session: the run's session id (:func:`pvq_nodes.core.auth.new_session_id`), set by :meth:`for_run`;
        ``""`` = none yet (the nodes would use the long-term keys).
    """

    keystore: Path | None = None
    require_auth: bool = True
    authenticate: bool = True
    per_run: bool = False
    session: str = ""

    def __post_init__(self) -> None:
        if self.authenticate and self.keystore is None:
            object.__setattr__(self, "per_run", True)
        if not self.authenticate:
            object.__setattr__(self, "require_auth", False)

    @property
    def enabled(self) -> bool:
        """True when the dispatcher signs and the devices verify (a keystore of the scenario's or a per-run one)."""
        return self.authenticate

    @property
    def mode(self) -> str:
        """One of :data:`SECURITY_MODES`."""
        if not self.authenticate:
            return "off"
        return "per_run" if self.per_run else "keystore"

    def for_run(self, run_keystore: Path, session: str) -> "SecuritySpec":
        """This section as one run uses it: the per-run keystore at ``run_keystore`` (when the scenario names
        none) and the run's ``session`` id. Unchanged when authentication is off."""
        if not self.authenticate:
            return self
        keystore = Path(run_keystore) if self.per_run else self.keystore
        return replace(self, keystore=keystore, session=str(session))

    def record(self) -> dict[str, Any]:
        """The run's authentication for ``summary.json``: ``mode``, ``keystore``, ``require_auth``, ``session``."""
        return {"mode": self.mode, "keystore": None if self.keystore is None else str(self.keystore),
                "require_auth": bool(self.require_auth), "session": self.session}


PROCESS_MODES = ("per_node", "grouped")
DEFAULT_DEVICES_PER_PROCESS = 25
MAX_DEVICES_PER_PROCESS = 10000
#: Largest ``processes.cpu_latency_us`` (1 s; the kernel's own default, no limit, is 2,000 s).
CPU_LATENCY_MAX_US = 1_000_000


@dataclass(frozen=True)
class ProcessLayout:
    """The ``processes`` section: how the launcher maps nodes to processes (issue 7).

    ``per_node`` (default): every node its own process. ``grouped``: the field devices (inverters and meters)
    share processes of at most ``devices_per_process`` nodes each (:mod:`pvq_nodes.nodes.group_node`: one
    executor, one ``/clock`` subscription), with the same topics and behaviour; the clock, feeder solver,
    dispatcher and recorder keep their own processes, and so does a device that runs on a test host of its
    own (``faults.network.hosts``).

    ``realtime`` (default true): the launcher runs the dispatcher and each inverter process of its own under
    SCHED_FIFO (dispatcher above inverters) where it may (root or CAP_SYS_NICE), so that the control path is not
    queued behind the other processes on a busy host; false keeps every process at the default policy.

    ``cpu_latency_us`` (default none): a CPU wake-up latency limit in microseconds the launcher holds for the
    length of the run (Linux PM QoS, ``/dev/cpu_dma_latency``; :mod:`pvq_nodes.launch.cpu_latency`). 0 makes idle
    CPUs poll instead of halting, which removes the wake-up delay of a halted (virtual) CPU from the command path
    at the price of the idle CPUs spinning while the run lasts.
    """

    mode: str = "per_node"
    devices_per_process: int = DEFAULT_DEVICES_PER_PROCESS
    realtime: bool = True
    cpu_latency_us: int | None = None

    @property
    def grouped(self) -> bool:
        return self.mode == "grouped"

    def groups(self, device_nodes: Sequence[str]) -> list[list[str]]:
        """``device_nodes`` cut into as few consecutive groups of at most ``devices_per_process`` as possible,
        of balanced sizes (one per node when not grouped): 100 devices at 40 per process are 34 + 33 + 33, not
        40 + 40 + 20, so that no process carries more of the load than it must."""
        if not self.grouped:
            return [[name] for name in device_nodes]
        n = len(device_nodes)
        count = -(-n // self.devices_per_process)
        groups, start = [], 0
        for k in range(count):
            size = n // count + (1 if k < n % count else 0)
            groups.append(list(device_nodes[start:start + size]))
            start += size
        return groups


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build it with :func:`load_scenario`; the fields mirror the YAML keys.

    ``network`` is the spec as written in the file (a shipped case name or a path); ``network_path`` the
    absolute path of the case file it names and ``case`` the network read from it, unchanged.
    """

    name: str
    description: str
    network: str
    network_path: Path
    case: Network
    duration_s: float
    real_time_factor: float
    clock_step_s: float
    telemetry_period_s: float
    solver_period_s: float
    v_substation_pu: float
    dispatch: DispatchSpec
    plants: tuple[PlantSpec, ...]
    loads: tuple[LoadSpec, ...] = ()
    source: Path | None = None             # the scenario file, absolute
    fallback: FallbackSpec = dc_field(default_factory=FallbackSpec)   # the top-level ``fallback`` section
    liveliness_lease_s: float = 1.0        # liveliness lease of every command and telemetry writer
    link_faults: LinkFaultTable = dc_field(default_factory=LinkFaultTable)   # ``faults.links``, expanded
    events: tuple[ProcessEvent, ...] = ()  # ``faults.events``, sorted by at_s
    network_faults: NetworkFaults = dc_field(default_factory=NetworkFaults)  # ``faults.network``
    processes: ProcessLayout = dc_field(default_factory=ProcessLayout)       # ``processes``
    security: SecuritySpec = dc_field(default_factory=SecuritySpec)          # ``security``

    # ----- lookups ---------------------------------------------------------------------------------
    @property
    def node_names(self) -> list[str]:
        """The nodes this run starts, in :func:`node_parameters` order (no ``opf_dispatcher`` in mode local)."""
        return run_node_names(self.plant_buses, self.meter_buses, self.dispatch.mode)

    @property
    def has_faults(self) -> bool:
        """True when the run has any link impairment, process event or network fault."""
        return bool(self.link_faults.links or self.events or self.network_faults.enabled)

    def link_faults_for(self, node: str) -> LinkFaultTable:
        """The part of :attr:`link_faults` that node ``node`` applies (docs/architecture.md): an inverter its
        own downlink, ``opf_dispatcher`` every uplink, ``feeder_solver`` the substation downlink; nothing for
        any other node. The seed is kept."""
        if node == NODE_OPF_DISPATCHER:
            keep = [imp for imp in self.link_faults.links if imp.direction == UPLINK]
        elif node == NODE_FEEDER_SOLVER:
            keep = [imp for imp in self.link_faults.links if imp.link == SUBSTATION_LINK and imp.direction == DOWNLINK]
        else:
            match = _INVERTER_NODE_RE.fullmatch(node)
            own = inverter_link_name(int(match.group(1))) if match else None
            keep = [imp for imp in self.link_faults.links if imp.link == own and imp.direction == DOWNLINK]
        return LinkFaultTable(seed=self.link_faults.seed, links=tuple(keep))

    @property
    def plant_buses(self) -> list[int]:
        return [p.bus for p in self.plants]

    @property
    def meter_buses(self) -> list[int]:
        return [ld.bus for ld in self.loads]

    def plant(self, bus: int) -> PlantSpec:
        """The plant at ``bus``; :class:`KeyError` naming the plant buses otherwise."""
        for plant in self.plants:
            if plant.bus == bus:
                return plant
        raise KeyError(f"no plant at bus {bus}; plant buses: {self.plant_buses}")

    def load(self, bus: int) -> LoadSpec:
        """The load entry at ``bus``; :class:`KeyError` naming the meter buses otherwise."""
        for entry in self.loads:
            if entry.bus == bus:
                return entry
        raise KeyError(f"no load entry at bus {bus}; meter buses: {self.meter_buses}")

    # ----- derived ---------------------------------------------------------------------------------
    def network_model(self, *, initial_loads: bool = False) -> Network:
        """The case with exactly the scenario's plants as inverters (``Network.with_inverters`` with
        ``replace_existing=True``: case-file inverters at other buses are dropped, as no node drives them).

        :param initial_loads: also set every metered bus's load to its initial closed-branch sum.
        """
        network = self.case.with_inverters({p.bus: p.s_rating_mva for p in self.plants}, replace_existing=True)
        if initial_loads and self.loads:
            network = network.with_loads({ld.bus: (ld.initial_p_mw, ld.initial_q_mvar) for ld in self.loads})
        return network

    @property
    def wall_time_s(self) -> float:
        """Expected wall-clock length of the run at :attr:`real_time_factor`."""
        return self.duration_s / self.real_time_factor


# ================================================================================================
# YAML reading: numbers like 1e-3, duplicate keys, line numbers
# ================================================================================================
class _Loader(yaml.SafeLoader):
    """SafeLoader that reads ``1e-3`` / ``1.5e3`` as floats and rejects duplicate mapping keys."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        if isinstance(node, yaml.MappingNode):
            seen: set = set()
            for key_node, _ in node.value:
                if isinstance(key_node, yaml.ScalarNode):
                    key = (key_node.tag, key_node.value)
                    if key in seen:
                        raise yaml.constructor.ConstructorError(
                            "while constructing a mapping", node.start_mark,
                            f"found duplicate key {key_node.value!r}", key_node.start_mark)
                    seen.add(key)
        return super().construct_mapping(node, deep=deep)


_EXP_FLOAT_RE = re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _EXP_FLOAT_RE, list("-+0123456789"))


class _Quoted(str):
    """A string value written double-quoted, so that rcl never reads ``"1e3"`` or ``"nan"`` as a number."""


class _JsonText(str):
    """A JSON string parameter, written single-quoted (its double quotes need no escaping)."""


class _Dumper(yaml.SafeDumper):
    """SafeDumper that quotes :class:`_Quoted` values and knows the same floats as :class:`_Loader`."""


_Dumper.add_implicit_resolver("tag:yaml.org,2002:float", _EXP_FLOAT_RE, list("-+0123456789"))
_Dumper.add_representer(_Quoted, lambda d, s: d.represent_scalar("tag:yaml.org,2002:str", str(s), style='"'))
_Dumper.add_representer(_JsonText, lambda d, s: d.represent_scalar("tag:yaml.org,2002:str", str(s), style="'"))
_Dumper.add_representer(tuple, lambda d, t: d.represent_list(list(t)))

_Segment = str | int


def _fmt_field(segments: Sequence[_Segment]) -> str:
    """``("loads", 1, "schedule", 0, "at_s")`` -> ``"loads[1].schedule[0].at_s"``."""
    out = ""
    for seg in segments:
        if isinstance(seg, int):
            out += f"[{seg}]"
        else:
            out += f".{seg}" if out else str(seg)
    return out


_short = short_repr


class _Ctx:
    """The file being validated: raises :class:`ScenarioError` with the field path and its line."""

    def __init__(self, path: Path, display: str, root: yaml.Node | None,
                 overridden: Sequence[tuple[_Segment, ...]] = ()) -> None:
        self.path = path
        self.display = display
        self.root = root
        self.overridden = tuple(overridden)

    def is_overridden(self, segments: Sequence[_Segment]) -> bool:
        """True when the value at ``segments`` was set by an override."""
        segments = tuple(segments)
        return any(segments[: len(over)] == over for over in self.overridden)

    def error(self, segments: Sequence[_Segment], message: str) -> ScenarioError:
        segments = tuple(segments)
        for over in self.overridden:
            if segments[: len(over)] == over:
                return ScenarioError(self.path, _fmt_field(segments), f"{message} (set by an override)",
                                     display=self.display)
        return ScenarioError(self.path, _fmt_field(segments), message, self._line(segments), self.display)

    def _line(self, segments: Sequence[_Segment]) -> int | None:
        node = self.root
        if node is None:
            return None
        line = node.start_mark.line + 1
        for seg in segments:
            nxt = None
            if isinstance(node, yaml.MappingNode) and isinstance(seg, str):
                for key_node, value_node in node.value:
                    if isinstance(key_node, yaml.ScalarNode) and key_node.value == seg:
                        nxt = value_node
                        break
            elif isinstance(node, yaml.SequenceNode) and isinstance(seg, int) and 0 <= seg < len(node.value):
                nxt = node.value[seg]
            if nxt is None:
                break
            node = nxt
            line = node.start_mark.line + 1
        return line

    # ----- typed getters ---------------------------------------------------------------------------
    def mapping(self, value: Any, segments: Sequence[_Segment], allowed: Sequence[str],
                required: Sequence[str] = ()) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.error(segments, f"must be a mapping with keys {', '.join(allowed)}; got {_short(value)}")
        for key in value:
            if not isinstance(key, str) or key not in allowed:
                simple = isinstance(key, str) and _IDENT_RE.fullmatch(key) is not None
                where = tuple(segments) + (key,) if simple else segments
                raise self.error(where, f"unknown key {_short(key)}; allowed keys: {', '.join(allowed)}")
        for key in required:
            if key not in value:
                raise self.error(tuple(segments) + (key,), "required key missing")
        return value

    def sequence(self, value: Any, segments: Sequence[_Segment], what: str) -> list:
        if not isinstance(value, list):
            raise self.error(segments, f"must be a list of {what}, got {_short(value)}")
        return value

    def number(self, value: Any, segments: Sequence[_Segment], *, gt: float | None = None,
               ge: float | None = None, le: float | None = None, unit: str = "") -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(segments, f"must be a number, got {_short(value)}")
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise self.error(segments, f"must be a finite number, got {_short(value)}")
        if gt is not None and not number > gt:
            raise self.error(segments, f"must be > {_num(gt)}{unit}, got {_num(number)}")
        if ge is not None and not number >= ge:
            raise self.error(segments, f"must be >= {_num(ge)}{unit}, got {_num(number)}")
        if le is not None and not number <= le:
            raise self.error(segments, f"must be <= {_num(le)}{unit}, got {_num(number)}")
        return number

    def integer(self, value: Any, segments: Sequence[_Segment]) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(segments, f"must be an integer, got {_short(value)}")
        return int(value)

    def boolean(self, value: Any, segments: Sequence[_Segment]) -> bool:
        if not isinstance(value, bool):
            raise self.error(segments, f"must be true or false, got {_short(value)}")
        return value

    def string(self, value: Any, segments: Sequence[_Segment]) -> str:
        if not isinstance(value, str):
            raise self.error(segments, f"must be a string, got {_short(value)}")
        return value


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line (a case name may hold a newline; a ScenarioError never does)."""
    return " ".join(str(exc).split())


def _num(value: float) -> str:
    """A number for a message, as the float the loader uses (``-1`` in the file reads ``-1.0``)."""
    return repr(float(value))


# ================================================================================================
# finding and reading files
# ================================================================================================
def shipped_scenarios() -> dict[str, Path]:
    """The scenario files shipped with the package, by name (file name without extension), sorted."""
    found: dict[str, Path] = {}
    if _SCENARIOS_DIR.is_dir():
        for path in sorted(_SCENARIOS_DIR.iterdir()):
            if path.is_file() and path.suffix.lower() in _SCENARIO_SUFFIXES:
                found.setdefault(path.stem, path)
    return found


def _is_bare_name(text: str) -> bool:
    return os.sep not in text and "/" not in text and not Path(text).suffix


def _locate(path_or_name: str | os.PathLike[str]) -> tuple[Path, str]:
    """The scenario file for a shipped name or a path, and how messages should name it."""
    if isinstance(path_or_name, str) and _is_bare_name(path_or_name):
        shipped = shipped_scenarios()
        if path_or_name in shipped:
            return shipped[path_or_name], shipped[path_or_name].name
        if not _is_file(path_or_name, "scenario", shipped):
            names = ", ".join(shipped) or "(none)"
            raise ScenarioError(path_or_name, "", f"not a shipped scenario name and no such file; "
                                                  f"shipped scenarios: {names}")
    try:
        path = Path(os.fspath(path_or_name))
    except TypeError:
        raise ScenarioError("<scenario>", "", f"expected a scenario name or path, got {_short(path_or_name)}") \
            from None
    return path, os.fspath(path)


def _is_file(name: str, what: str, shipped: Mapping[str, Path]) -> bool:
    """``Path(name).is_file()``, with an OS error (a name too long for the file system) as a ScenarioError."""
    try:
        return Path(name).is_file()
    except OSError as exc:
        raise ScenarioError(name, "", f"not a shipped {what} name, and not a usable file name "
                                      f"({exc.strerror or exc}); shipped {what}s: {', '.join(shipped) or '(none)'}"
                            ) from None


def _read_text(path: Path, display: str) -> str:
    try:
        if not path.is_file():
            what = "not a regular file" if path.exists() else "no such file"
            raise ScenarioError(path, "", what, display=display)
        size = path.stat().st_size
        if size > _MAX_FILE_BYTES:
            raise ScenarioError(path, "", f"file too large for a scenario ({size} bytes, limit "
                                          f"{_MAX_FILE_BYTES})", display=display)
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(path, "", f"not UTF-8 text ({exc.reason} at byte {exc.start})", display=display) \
            from None
    except OSError as exc:
        raise ScenarioError(path, "", f"cannot read: {exc.strerror or exc}", display=display) from None


def _parse_yaml(text: str, path: Path, display: str) -> tuple[Any, yaml.Node | None]:
    """The document and its node tree (for line numbers). YAML errors become :class:`ScenarioError`."""
    try:
        loader = _Loader(text)
        try:
            root = loader.get_single_node()
            data = loader.construct_document(root) if root is not None else None
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = " ".join(str(exc.problem or exc.context or "invalid YAML").split())
        line = mark.line + 1 if mark is not None else None
        raise ScenarioError(path, "", f"invalid YAML: {problem}", line, display) from None
    except yaml.YAMLError as exc:
        raise ScenarioError(path, "", f"invalid YAML: {' '.join(str(exc).split())}", display=display) from None
    except RecursionError:
        raise ScenarioError(path, "", "invalid YAML: nested too deeply", display=display) from None
    except (AttributeError, TypeError, ValueError) as exc:
        # PyYAML's constructors fail outside YAMLError on explicit tags they cannot apply: ``!!timestamp`` on a
        # mapping raises AttributeError inside the timestamp constructor
        raise ScenarioError(path, "", f"invalid YAML: a tag or value PyYAML cannot construct "
                            f"({type(exc).__name__}: {' '.join(str(exc).split())})", display=display) from None
    return data, root


# ================================================================================================
# fault presets (``pvq experiment comm-loss --faults NAME,...``)
# ================================================================================================
_PRESET_KEYS = ("description", "faults", "min_duration_s")


def shipped_fault_presets() -> dict[str, Path]:
    """The fault presets shipped with the package (``data/faults/<name>.yaml``), by name, sorted."""
    found: dict[str, Path] = {}
    if _FAULT_PRESETS_DIR.is_dir():
        for path in sorted(_FAULT_PRESETS_DIR.iterdir()):
            if path.is_file() and path.suffix.lower() in _SCENARIO_SUFFIXES:
                found.setdefault(path.stem, path)
    return found


def _read_fault_preset(name_or_path: str | os.PathLike[str]) -> tuple[str, dict[str, Any], float | None]:
    """``(description, faults, min_duration_s)`` of a preset file, the ``faults`` section with every key filled
    in (``min_duration_s`` ``None`` when the preset does not ask for one)."""
    if isinstance(name_or_path, str) and _is_bare_name(name_or_path):
        shipped = shipped_fault_presets()
        if name_or_path in shipped:
            path, display = shipped[name_or_path], shipped[name_or_path].name
        elif _is_file(name_or_path, "fault preset", shipped):
            path, display = Path(name_or_path), name_or_path
        else:
            raise ScenarioError(name_or_path, "", f"not a shipped fault preset name and no such file; shipped "
                                                  f"fault presets: {', '.join(shipped) or '(none)'}")
    else:
        try:
            path = Path(os.fspath(name_or_path))
        except TypeError:
            raise ScenarioError("<fault preset>", "", f"expected a fault preset name or path, got "
                                                      f"{_short(name_or_path)}") from None
        display = os.fspath(path)
    data, root = _parse_yaml(_read_text(path, display), path, display)
    ctx = _Ctx(path, display, root)
    if data is None:
        raise ScenarioError(path, "", "empty file; a fault preset is a mapping with keys description, faults",
                            display=display)
    top = ctx.mapping(data, (), _PRESET_KEYS, required=("faults",))
    description = ctx.string(top["description"], ("description",)) if top.get("description") is not None else ""
    min_duration_s = None
    if top.get("min_duration_s") is not None:
        min_duration_s = ctx.number(top["min_duration_s"], ("min_duration_s",), gt=0.0)
    faults = ctx.mapping(top["faults"] if top["faults"] is not None else {}, ("faults",), _FAULTS_KEYS)
    seed = faults.get("seed")
    if seed is not None:
        seed = ctx.integer(seed, ("faults", "seed"))
    section = {"seed": 0 if seed is None else seed,
               "links": ctx.sequence(faults.get("links") or [], ("faults", "links"), "link impairments"),
               "events": ctx.sequence(faults.get("events") or [], ("faults", "events"), "events"),
               "network": ctx.mapping(faults.get("network") or {}, ("faults", "network"), _NETWORK_FAULT_KEYS)}
    return description, _copy_plain(section), min_duration_s


def load_fault_preset(name_or_path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``faults`` section of a fault preset (a shipped name, see :func:`shipped_fault_presets`, or a path),
    with every key (``seed``, ``links``, ``events``, ``network``) filled in, so that
    ``load_scenario(scenario, overrides={"faults": load_fault_preset(name)})`` gives the run exactly the
    preset's faults (whatever faults the scenario file had are replaced). The preset's fields are checked
    against the scenario there (buses, node names, duration).

    :raises ScenarioError: unknown name, unreadable file, or a preset that is not ``{description, faults}``.
    """
    return _read_fault_preset(name_or_path)[1]


def fault_preset_min_duration_s(name_or_path: str | os.PathLike[str]) -> float | None:
    """The ``min_duration_s`` of a fault preset: the shortest run in which its faults and the recovery from them
    fit (e.g. a restarted process has to start, be discovered and act before the run ends); ``None`` = any.
    ``pvq experiment comm-loss`` runs every variant at least that long, baselines included, so that the
    records integrate over the same time."""
    return _read_fault_preset(name_or_path)[2]


def fault_preset_description(name_or_path: str | os.PathLike[str]) -> str:
    """The ``description`` of a fault preset (``""`` without one)."""
    return _read_fault_preset(name_or_path)[0]


# ================================================================================================
# overrides
# ================================================================================================
_OVERRIDE_TOKEN_RE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def _split_override_key(key: str) -> tuple[_Segment, ...] | None:
    """``"plants[0].bus"`` / ``"dispatch.enabled"`` -> segments, or ``None`` if malformed."""
    segments: list[_Segment] = []
    pos = 0
    while pos < len(key):
        if segments and key[pos] == ".":
            pos += 1
            match = _OVERRIDE_TOKEN_RE.match(key, pos)
            if match is None or match.group(1) is None:
                return None
        else:
            match = _OVERRIDE_TOKEN_RE.match(key, pos)
            # the first token is a name; later ones without a dot must be indices
            if match is None or (match.group(1) is None) != bool(segments):
                return None
        segments.append(match.group(1) if match.group(1) is not None else int(match.group(2)))
        pos = match.end()
    return tuple(segments) if segments else None


def _flatten_overrides(overrides: Mapping[Any, Any], prefix: tuple[_Segment, ...] = ()
                       ) -> list[tuple[tuple[_Segment, ...], Any]]:
    """Nested dicts and dotted keys to ``(segments, value)`` leaves. Dicts merge; everything else replaces."""
    leaves: list[tuple[tuple[_Segment, ...], Any]] = []
    for key, value in overrides.items():
        segments = _split_override_key(key) if isinstance(key, str) else None
        if segments is None:
            raise ValueError(f"override key {_short(key)} is not a field path such as 'dispatch.enabled' "
                             f"or 'plants[0].irradiance_w_m2'")
        path = prefix + segments
        if isinstance(value, Mapping) and value and not _looks_like_profile(value):
            leaves.extend(_flatten_overrides(value, path))
        else:
            leaves.append((path, value))
    return leaves


def _looks_like_profile(value: Mapping[Any, Any]) -> bool:
    return set(value) <= {"t_s", "value"}


def _apply_overrides(data: Any, overrides: Mapping[Any, Any], ctx: _Ctx) -> tuple[Any, list[tuple[_Segment, ...]]]:
    """A deep copy of ``data`` with the overrides set; the overridden paths (for messages)."""
    if not isinstance(overrides, Mapping):
        raise ScenarioError(ctx.path, "", f"overrides must be a mapping, got {_short(overrides)}",
                            display=ctx.display)
    try:
        leaves = _flatten_overrides(overrides)
    except ValueError as exc:
        raise ScenarioError(ctx.path, "", str(exc), display=ctx.display) from None
    data = _copy_plain(data)
    if data is None:
        data = {}
    paths = []
    for segments, value in leaves:
        node = data
        for depth, seg in enumerate(segments[:-1]):
            nxt_seg = segments[depth + 1]
            if isinstance(seg, str):
                if not isinstance(node, dict):
                    raise ctx.error(segments[:depth], "cannot apply the override: not a mapping here")
                if seg not in node or node[seg] is None:
                    node[seg] = [] if isinstance(nxt_seg, int) else {}
                node = node[seg]
            else:
                if not isinstance(node, list) or not 0 <= seg < len(node):
                    raise ScenarioError(ctx.path, _fmt_field(segments[: depth + 1]),
                                        "cannot apply the override: no such list entry", display=ctx.display)
                node = node[seg]
        last = segments[-1]
        if isinstance(last, str):
            if not isinstance(node, dict):
                raise ScenarioError(ctx.path, _fmt_field(segments[:-1]),
                                    "cannot apply the override: not a mapping here", display=ctx.display)
            node[last] = _copy_plain(value)
        else:
            if not isinstance(node, list) or not 0 <= last < len(node):
                raise ScenarioError(ctx.path, _fmt_field(segments), "cannot apply the override: no such list "
                                    "entry", display=ctx.display)
            node[last] = _copy_plain(value)
        paths.append(segments)
    return data, paths


def _copy_plain(value: Any, _memo: dict[int, Any] | None = None) -> Any:
    """A copy of nested dicts/lists (tuples become lists); leaves are shared.

    Shared sub-structures (YAML aliases) stay shared and cycles stay cycles, so copying is linear in the
    size of the document as written, never in its expanded size.
    """
    memo: dict[int, Any] = {} if _memo is None else _memo
    if not isinstance(value, (Mapping, list, tuple)):
        return value
    key = id(value)
    if key in memo:
        return memo[key]
    if isinstance(value, Mapping):
        out_map: dict[Any, Any] = {}
        memo[key] = out_map
        for k, v in value.items():
            out_map[k] = _copy_plain(v, memo)
        return out_map
    out_list: list[Any] = []
    memo[key] = out_list
    out_list.extend(_copy_plain(v, memo) for v in value)
    return out_list


# ================================================================================================
# validation
# ================================================================================================
_TOP_KEYS = ("name", "description", "network", "duration_s", "real_time_factor", "clock_step_s",
             "telemetry_period_s", "solver_period_s", "v_substation_pu", "dispatch", "plants", "loads",
             "fallback", "faults", "processes", "security")
_PROCESSES_KEYS = ("mode", "devices_per_process", "realtime", "cpu_latency_us")
_SECURITY_KEYS = ("keystore", "require_auth", "authenticate")
_DISPATCH_KEYS = ("enabled", "mode", "period_s", "first_at_s", "monitored_loads", "command_valid_for_s",
                  "staleness_limit_s", "telemetry_deadline_s", "read_telemetry")
#: ``dispatch.read_telemetry``: as it arrives (links supervised by QoS events), or at the dispatch ticks (the
#: dispatcher polls its readers and supervises the links itself; far less CPU with many devices).
READ_TELEMETRY_MODES = ("on_arrival", "at_tick")
_PLANT_KEYS = ("bus", "s_rating_mva", "p_rated_mw", "model", "response_time_s", "irradiance_w_m2",
               "temperature_c", "fallback")
_FALLBACK_KEYS = ("mode", "reversion_timeout_s", "ramp_time_s", "power_factor", "pf_absorbing", "volt_var",
                  "command_deadline_s", "liveliness_lease_s")
_VOLT_VAR_KEYS = ("v_pu", "q_pct")
_FAULTS_KEYS = ("seed", "links", "events", "network")
_LINK_KEYS = ("link", "direction", "outages", "loss_pct", "latency_s", "jitter_s", "from_s", "to_s")
_OUTAGE_KEYS = ("from_s", "to_s")
_EVENT_KEYS = ("at_s", "kill", "signal", "restart_after_s")
_NETWORK_FAULT_KEYS = ("hosts", "actions")
_NETWORK_ACTION_KEYS = ("at_s", "host", "link", "loss_pct")
_LOAD_KEYS = ("bus", "branches", "schedule")
_BRANCH_KEYS = ("breaker", "p_mw", "q_mvar", "closed")
_OPERATION_KEYS = ("at_s", "breaker", "action")

DEFAULT_CLOCK_STEP_S = 0.005
DEFAULT_TELEMETRY_PERIOD_S = 0.02
DEFAULT_SOLVER_PERIOD_S = 0.02
DEFAULT_REAL_TIME_FACTOR = 1.0
DEFAULT_DISPATCH_PERIOD_S = 0.25
DEFAULT_RESPONSE_TIME_S = 0.02
DEFAULT_TEMPERATURE_C = 25.0
P_RATED_SHARE = 0.9                     # default p_rated_mw = 0.9 * s_rating_mva
VALID_FOR_PERIODS = 4.0                 # default command_valid_for_s = 4 * period_s
THESIS_MONITORED_LOADS = (4, 6)
STALENESS_PERIODS = 4.0                 # default dispatch.staleness_limit_s = 4 * period_s
TELEMETRY_DEADLINE_PERIODS = 5.0        # default dispatch.telemetry_deadline_s = 5 * telemetry_period_s
REVERSION_PERIODS = 3.0                 # default fallback.reversion_timeout_s = 3 * dispatch.period_s
COMMAND_DEADLINE_PERIODS = 1.5          # default fallback.command_deadline_s = 1.5 * dispatch.period_s
DEFAULT_RAMP_TIME_S = 0.1
DEFAULT_POWER_FACTOR = 0.95
DEFAULT_LIVELINESS_LEASE_S = 1.0
MAX_SEED = 2**63 - 1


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
    path, display = _locate(path_or_name)
    text = _read_text(path, display)
    data, root = _parse_yaml(text, path, display)
    ctx = _Ctx(path, display, root)
    if overrides:
        data, over_paths = _apply_overrides(data, overrides, ctx)
        ctx = _Ctx(path, display, root, over_paths)
    if data is None:
        raise ScenarioError(path, "", "empty file; a scenario is a mapping with keys " + ", ".join(_TOP_KEYS),
                            display=display)
    return _build_scenario(data, path, ctx, read_keystore=read_keystore)


def _build_scenario(data: Any, path: Path, ctx: _Ctx, *, read_keystore: bool = True) -> Scenario:
    top = ctx.mapping(data, (), _TOP_KEYS, required=("network", "duration_s", "plants"))

    name = path.stem
    if "name" in top:
        name = ctx.string(top["name"], ("name",))
        if not _NAME_RE.fullmatch(name):
            raise ctx.error(("name",), f"must be 1-64 letters, digits, '_', '.' or '-' starting with a letter "
                                       f"or digit, got {_short(name)}")
    description = ""
    if top.get("description") is not None:
        description = ctx.string(top["description"], ("description",))

    network_spec, network_path, case = _read_network(top["network"], path, ctx)

    duration_s = ctx.number(top["duration_s"], ("duration_s",), gt=0.0)
    rtf = ctx.number(top.get("real_time_factor", DEFAULT_REAL_TIME_FACTOR), ("real_time_factor",), gt=0.0)
    clock_step_s = ctx.number(top.get("clock_step_s", DEFAULT_CLOCK_STEP_S), ("clock_step_s",), gt=0.0)
    if clock_step_s > duration_s:
        raise ctx.error(("clock_step_s",), f"must be <= duration_s = {_num(duration_s)}, got {_num(clock_step_s)}")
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

    plants = _read_plants(top["plants"], case, ctx)
    loads = _read_loads(top.get("loads", []), case, duration_s, ctx)
    dispatch = _read_dispatch(top.get("dispatch", {}), case, loads, duration_s, solver_period_s,
                              telemetry_period_s, ctx)
    fallback = _read_fallback(top.get("fallback"), ("fallback",), _default_fallback(dispatch), dispatch, ctx)
    plants = tuple(_plant_with_fallback(plant, i, top["plants"][i], fallback, dispatch, ctx)
                   for i, plant in enumerate(plants))
    link_faults, events, network_faults = _read_faults(top.get("faults"), plants, loads, dispatch, duration_s,
                                                       ctx)

    return Scenario(name=name, description=description, network=network_spec, network_path=network_path,
                    case=case, duration_s=duration_s, real_time_factor=rtf, clock_step_s=clock_step_s,
                    telemetry_period_s=telemetry_period_s, solver_period_s=solver_period_s,
                    v_substation_pu=v_substation_pu, dispatch=dispatch, plants=plants, loads=loads,
                    source=path.resolve(), fallback=fallback.spec, liveliness_lease_s=fallback.liveliness_lease_s,
                    link_faults=link_faults, events=events, network_faults=network_faults,
                    processes=_read_processes(top.get("processes"), events, ctx),
                    security=_read_security(top.get("security"), path, name, plants, ctx, read_keystore))


def _read_security(value: Any, path: Path, name: str, plants: Sequence[PlantSpec], ctx: _Ctx,
                   read_keystore: bool) -> SecuritySpec:
    """The ``security`` section (see :class:`SecuritySpec`): the keystore path is relative to the scenario
    file unless absolute; the file must hold a key for every device of the run. Without a keystore the run
    authenticates with a per-run one unless ``authenticate: false``."""
    at = ("security",)
    raw = ctx.mapping(value if value is not None else {}, at, _SECURITY_KEYS)
    authenticate = True
    if "authenticate" in raw:
        authenticate = ctx.boolean(raw["authenticate"], at + ("authenticate",))
    keystore: Path | None = None
    if raw.get("keystore") is not None:
        spec = ctx.string(raw["keystore"], at + ("keystore",))
        if not spec.strip():
            raise ctx.error(at + ("keystore",), "must name a keystore file (omit it for a keystore made for each "
                                                "run; security.authenticate: false for no authentication)")
        if spec.strip().lower() in ("none", "off", "false", "no"):
            raise ctx.error(at + ("keystore",), f"{spec!r} is taken as a file name; for no authentication write "
                                                "security.authenticate: false")
        if not authenticate:
            raise ctx.error(at + ("authenticate",), "false, but security.keystore names a keystore: remove one of "
                                                    "the two")
        candidate = Path(os.path.expanduser(spec))
        keystore = (candidate if candidate.is_absolute() else path.resolve().parent / candidate).resolve()
    if "require_auth" in raw:
        require_auth = ctx.boolean(raw["require_auth"], at + ("require_auth",))
        if require_auth and not authenticate:
            raise ctx.error(at + ("require_auth",), "true, but security.authenticate is false: nothing would sign "
                                                    "the commands")
        if not require_auth and authenticate and keystore is None:
            raise ctx.error(at + ("require_auth",), "false (transition mode) needs security.keystore (or pvq run "
                                                    "--keys FILE): the keystore made for each run always requires "
                                                    "tags; for no authentication write security.authenticate: false")
    else:
        require_auth = authenticate
    if keystore is not None and read_keystore:
        try:
            store = load_keystore(keystore)
        except KeystoreError as exc:
            raise ctx.error(at + ("keystore",), _one_line(exc)) from None
        devices = device_names(p.bus for p in plants)
        missing = store.missing(devices)
        if missing:
            raise ctx.error(at + ("keystore",), f"{keystore} has no key for {', '.join(missing)} (the run needs "
                                                f"{', '.join(devices)}); create one with `pvq keys create {name} "
                                                f"--out {keystore}`")
    return SecuritySpec(keystore=keystore, require_auth=require_auth, authenticate=authenticate)


def _read_processes(value: Any, events: Sequence[ProcessEvent], ctx: _Ctx) -> ProcessLayout:
    """The ``processes`` section (see :class:`ProcessLayout`); a scheduled kill of a grouped device is refused,
    since it would take the other devices of its process down with it."""
    at = ("processes",)
    raw = ctx.mapping(value if value is not None else {}, at, _PROCESSES_KEYS)
    mode = ctx.string(raw.get("mode", "per_node"), at + ("mode",))
    if mode not in PROCESS_MODES:
        raise ctx.error(at + ("mode",), f"must be one of {', '.join(PROCESS_MODES)}, got {_short(mode)}")
    size = ctx.integer(raw.get("devices_per_process", DEFAULT_DEVICES_PER_PROCESS), at + ("devices_per_process",))
    if not 1 <= size <= MAX_DEVICES_PER_PROCESS:
        raise ctx.error(at + ("devices_per_process",), f"must be within 1..{MAX_DEVICES_PER_PROCESS}, got {size}")
    realtime = ctx.boolean(raw.get("realtime", True), at + ("realtime",))
    cpu_latency_us = raw.get("cpu_latency_us")
    if cpu_latency_us is not None:
        cpu_latency_us = ctx.integer(cpu_latency_us, at + ("cpu_latency_us",))
        if not 0 <= cpu_latency_us <= CPU_LATENCY_MAX_US:
            raise ctx.error(at + ("cpu_latency_us",), f"must be within 0..{CPU_LATENCY_MAX_US} microseconds "
                                                      f"(or left out: no limit), got {cpu_latency_us}")
    layout = ProcessLayout(mode=mode, devices_per_process=size, realtime=realtime, cpu_latency_us=cpu_latency_us)
    if layout.grouped:
        for k, event in enumerate(events):
            if _INVERTER_NODE_RE.fullmatch(event.node) or event.node.startswith("meter_bus"):
                raise ctx.error(("faults", "events", k, "node"),
                                f"{event.node} shares a process with other devices (processes.mode grouped); "
                                f"kill it in a per_node run, or kill the dispatcher/solver instead")
    return layout


def _read_network(value: Any, path: Path, ctx: _Ctx) -> tuple[str, Path, Network]:
    """Resolve ``network`` (a shipped case name, or a path relative to the scenario file) and read it."""
    spec = ctx.string(value, ("network",))
    if not spec.strip():
        raise ctx.error(("network",), f"must name a case; shipped cases: {', '.join(shipped_cases())}")
    shipped = shipped_cases()
    if _is_bare_name(spec) and spec in shipped:
        target: str | Path = spec
    else:
        candidate = Path(os.path.expanduser(spec))
        target = candidate if candidate.is_absolute() else path.resolve().parent / candidate
    try:
        case = read_case(target)
    except CaseFileError as exc:
        raise ctx.error(("network",), f"cannot read case {spec!r}: {_one_line(exc)}") from None
    except (NetworkError, OSError, ValueError) as exc:
        raise ctx.error(("network",), f"cannot read case {spec!r}: {_one_line(exc)}") from None
    case_path = Path(case.source) if case.source else None
    if case_path is None or not case_path.is_file():
        case_path = shipped[spec] if isinstance(target, str) else Path(target)
    return spec, case_path.resolve(), case


def _read_profile(value: Any, segments: tuple[_Segment, ...], ctx: _Ctx, lo: float, hi: float,
                  unit: str) -> Profile:
    try:
        profile = Profile.from_spec(value, _fmt_field(segments))
    except ProfileError as exc:
        sub = _split_override_key(exc.field) if exc.field else None
        raise ctx.error(sub if sub is not None else segments, exc.reason) from None
    for i, v in enumerate(profile.values):
        if not lo <= v <= hi:
            where = segments if len(profile.values) == 1 and not isinstance(value, Mapping) \
                else segments + ("value", i)
            raise ctx.error(where, f"must be within [{_num(lo)}, {_num(hi)}] {unit}, got {_num(v)}")
    return profile


def _read_plants(value: Any, case: Network, ctx: _Ctx) -> tuple[PlantSpec, ...]:
    entries = ctx.sequence(value, ("plants",), "plant mappings")
    if not entries:
        raise ctx.error(("plants",), "needs at least one plant (the dispatcher has nothing to command)")
    slack = case.slack_bus.number
    case_inverters = {g.bus: g for g in case.inverters}
    plants: list[PlantSpec] = []
    seen: dict[int, int] = {}
    for i, entry in enumerate(entries):
        at = ("plants", i)
        raw = ctx.mapping(entry, at, _PLANT_KEYS, required=("bus", "irradiance_w_m2"))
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
                raise ctx.error(at + ("p_rated_mw",), f"must be <= s_rating_mva = {_num(s_rating)}, "
                                                      f"got {_num(p_rated)}")
        else:
            p_rated = P_RATED_SHARE * s_rating
        model = PlantModel.REDUCED
        if "model" in raw:
            text = ctx.string(raw["model"], at + ("model",))
            try:
                model = PlantModel(text)
            except ValueError:
                raise ctx.error(at + ("model",), f"must be one of {', '.join(m.value for m in PlantModel)}, "
                                                 f"got {_short(text)}") from None
        response = ctx.number(raw.get("response_time_s", DEFAULT_RESPONSE_TIME_S), at + ("response_time_s",),
                              ge=0.0)
        irradiance = _read_profile(raw["irradiance_w_m2"], at + ("irradiance_w_m2",), ctx, 0.0,
                                   IRRADIANCE_MAX_W_M2, "W/m2")
        temperature = _read_profile(raw.get("temperature_c", DEFAULT_TEMPERATURE_C), at + ("temperature_c",),
                                    ctx, *TEMPERATURE_RANGE_C, "C")
        plants.append(PlantSpec(bus=bus, s_rating_mva=s_rating, p_rated_mw=p_rated, irradiance_w_m2=irradiance,
                                temperature_c=temperature, model=model, response_time_s=response))
    return tuple(plants)


def _bus(value: Any, segments: tuple[_Segment, ...], case: Network, ctx: _Ctx) -> int:
    bus = ctx.integer(value, segments)
    if not case.has_bus(bus):
        numbers = case.bus_numbers
        shown = ", ".join(map(str, numbers[:20])) + (", ..." if len(numbers) > 20 else "")
        raise ctx.error(segments, f"no bus {bus} in network {case.name!r} (buses: {shown})")
    return bus


def _read_loads(value: Any, case: Network, duration_s: float, ctx: _Ctx) -> tuple[LoadSpec, ...]:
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
                raise ctx.error(where + ("at_s",), f"must be within [0, duration_s = {_num(duration_s)}], "
                                                   f"got {_num(at_s)}")
            breaker = ctx.string(raw_op["breaker"], where + ("breaker",))
            if breaker not in names:
                raise ctx.error(where + ("breaker",), f"unknown breaker {_short(breaker)}; breakers at bus {bus}: "
                                                      f"{', '.join(names)}")
            action_text = raw_op["action"]
            try:
                action = BreakerAction.parse(action_text)
            except ValueError as exc:
                raise ctx.error(where + ("action",), str(exc)) from None
            schedule.append(ScheduledOperation(at_s, breaker, action))
        loads.append(LoadSpec(bus=bus, branches=branches, schedule=tuple(schedule), constant_p_mw=constant[0],
                              constant_q_mvar=constant[1]))
    return tuple(loads)


def _read_branches(value: Any, segments: tuple[_Segment, ...], ctx: _Ctx) -> tuple[LoadBranch, ...]:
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
            raise ctx.error(at + ("breaker",), f"must be 1-64 letters, digits, '_', '.' or '-', got {_short(name)}")
        if name in seen:
            raise ctx.error(at + ("breaker",), f"duplicate breaker name {name!r} (also branches[{seen[name]}])")
        seen[name] = j
        p_mw = ctx.number(raw["p_mw"], at + ("p_mw",))
        q_mvar = ctx.number(raw["q_mvar"], at + ("q_mvar",))
        closed = ctx.boolean(raw.get("closed", True), at + ("closed",))
        branches.append(LoadBranch(name, p_mw, q_mvar, closed))
    return tuple(branches)


def _read_dispatch(value: Any, case: Network, loads: Sequence[LoadSpec], duration_s: float,
                   solver_period_s: float, telemetry_period_s: float, ctx: _Ctx) -> DispatchSpec:
    at = ("dispatch",)
    raw = ctx.mapping(value if value is not None else {}, at, _DISPATCH_KEYS)
    mode = _read_dispatch_mode(raw, ctx)
    period_s = ctx.number(raw.get("period_s", DEFAULT_DISPATCH_PERIOD_S), at + ("period_s",), gt=0.0)
    if period_s < solver_period_s:
        raise ctx.error(at + ("period_s",), f"must be >= solver_period_s = {_num(solver_period_s)}, "
                                            f"got {_num(period_s)}")
    first_at_s = ctx.number(raw.get("first_at_s", period_s), at + ("first_at_s",), ge=0.0)
    if first_at_s > duration_s:
        raise ctx.error(at + ("first_at_s",), f"must be <= duration_s = {_num(duration_s)}, got {_num(first_at_s)}")
    valid_for = ctx.number(raw.get("command_valid_for_s", VALID_FOR_PERIODS * period_s),
                           at + ("command_valid_for_s",), gt=0.0)
    meter_buses = [ld.bus for ld in loads]
    if "monitored_loads" in raw and raw["monitored_loads"] is not None:
        entries = ctx.sequence(raw["monitored_loads"], at + ("monitored_loads",), "meter bus numbers")
        if not entries and meter_buses:
            raise ctx.error(at + ("monitored_loads",), f"must name at least one meter bus ({meter_buses}); "
                                                       f"leave the key out for the default")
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
        raise ctx.error(at + ("staleness_limit_s",), f"must be > telemetry_period_s = {_num(telemetry_period_s)} "
                                                     f"(else inputs go stale between two telemetry messages), "
                                                     f"got {_num(staleness_s)}")
    deadline_s = ctx.number(raw.get("telemetry_deadline_s", TELEMETRY_DEADLINE_PERIODS * telemetry_period_s),
                            at + ("telemetry_deadline_s",), gt=0.0)
    if not deadline_s > telemetry_period_s:
        raise ctx.error(at + ("telemetry_deadline_s",), f"must be > telemetry_period_s = "
                                                        f"{_num(telemetry_period_s)} (else every period misses "
                                                        f"it), got {_num(deadline_s)}")
    read = ctx.string(raw.get("read_telemetry", READ_TELEMETRY_MODES[0]), at + ("read_telemetry",))
    if read not in READ_TELEMETRY_MODES:
        raise ctx.error(at + ("read_telemetry",), f"must be one of {', '.join(READ_TELEMETRY_MODES)}, "
                                                  f"got {_short(read)}")
    return DispatchSpec(enabled=mode is not DispatchMode.ZERO, period_s=period_s, first_at_s=first_at_s,
                        monitored_loads=tuple(monitored), command_valid_for_s=valid_for, mode=mode,
                        staleness_limit_s=staleness_s, telemetry_deadline_s=deadline_s, read_telemetry=read)


def _read_dispatch_mode(raw: Mapping[str, Any], ctx: _Ctx) -> DispatchMode:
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
                                            f"got {_short(text)}") from None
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


@dataclass(frozen=True)
class _FallbackSection:
    """One ``fallback`` mapping resolved: the spec and the two QoS values that are not part of it."""

    spec: FallbackSpec
    command_deadline_s: float
    liveliness_lease_s: float


def _default_fallback(dispatch: DispatchSpec) -> _FallbackSection:
    """The documented defaults, derived from the dispatch period; mode local starts every plant in fallback."""
    spec = FallbackSpec(mode="hold", reversion_timeout_s=REVERSION_PERIODS * dispatch.period_s,
                        ramp_time_s=DEFAULT_RAMP_TIME_S, power_factor=DEFAULT_POWER_FACTOR, pf_absorbing=False,
                        volt_var_v_pu=VOLT_VAR_CATEGORY_B_V_PU, volt_var_q_pct=VOLT_VAR_CATEGORY_B_Q_PCT,
                        start_in_fallback=dispatch.mode is DispatchMode.LOCAL)
    return _FallbackSection(spec, COMMAND_DEADLINE_PERIODS * dispatch.period_s, DEFAULT_LIVELINESS_LEASE_S)


def _read_fallback(value: Any, at: tuple[_Segment, ...], base: _FallbackSection, dispatch: DispatchSpec,
                   ctx: _Ctx, *, per_plant: bool = False) -> _FallbackSection:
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
            raise ctx.error(at + ("mode",), f"must be one of {', '.join(FALLBACK_MODES)}, got {_short(mode)}")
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
    return _FallbackSection(spec, command_deadline_s, lease_s)


def _period_bound(value: Any, segments: tuple[_Segment, ...], dispatch: DispatchSpec, ctx: _Ctx,
                  why: str) -> float:
    """A time that must exceed ``dispatch.period_s`` (the command refresh interval)."""
    number = ctx.number(value, segments, gt=0.0)
    if not number > dispatch.period_s:
        raise ctx.error(segments, f"must be > dispatch.period_s = {_num(dispatch.period_s)} (else {why}), "
                                  f"got {_num(number)}")
    return number


def _volt_var_points(value: Any, segments: tuple[_Segment, ...], ctx: _Ctx, *, voltage: bool) -> tuple[float, ...]:
    """Four Volt-VAR points: voltages strictly increasing within (0.5, 1.5) pu, or Q within [-100, 100] %."""
    n_points = len(VOLT_VAR_CATEGORY_B_V_PU)
    entries = ctx.sequence(value, segments, f"{n_points} numbers")
    if len(entries) != n_points:
        raise ctx.error(segments, f"must have {n_points} points, got {len(entries)}: {_short(entries)}")
    points: list[float] = []
    for k, entry in enumerate(entries):
        if voltage:
            v = ctx.number(entry, segments + (k,), gt=VOLT_VAR_V_RANGE_PU[0], unit=" pu")
            if not v < VOLT_VAR_V_RANGE_PU[1]:
                raise ctx.error(segments + (k,), f"must be < {_num(VOLT_VAR_V_RANGE_PU[1])} pu, got {_num(v)}")
            if points and not v > points[-1]:
                raise ctx.error(segments + (k,), f"voltages must increase: {_num(v)} after {_num(points[-1])}")
        else:
            v = ctx.number(entry, segments + (k,), ge=-VOLT_VAR_Q_LIMIT_PCT, le=VOLT_VAR_Q_LIMIT_PCT, unit=" %")
        points.append(v)
    return tuple(points)


def _plant_with_fallback(plant: PlantSpec, index: int, raw_plant: Mapping[str, Any], top: _FallbackSection,
                         dispatch: DispatchSpec, ctx: _Ctx) -> PlantSpec:
    """``plants[index]`` with its fallback: the top-level section with the keys of ``plants[index].fallback``."""
    section = _read_fallback(raw_plant.get("fallback"), ("plants", index, "fallback"), top, dispatch, ctx,
                             per_plant=True)
    return replace(plant, fallback=section.spec, command_deadline_s=section.command_deadline_s,
                   liveliness_lease_s=section.liveliness_lease_s)


def _read_faults(value: Any, plants: Sequence[PlantSpec], loads: Sequence[LoadSpec], dispatch: DispatchSpec,
                 duration_s: float, ctx: _Ctx) -> tuple[LinkFaultTable, tuple[ProcessEvent, ...], NetworkFaults]:
    """The ``faults`` section: link impairments (expanded), process events, network-namespace faults."""
    at = ("faults",)
    raw = ctx.mapping(value if value is not None else {}, at, _FAULTS_KEYS)
    seed = 0
    if raw.get("seed") is not None:
        seed = ctx.integer(raw["seed"], at + ("seed",))
        if not 0 <= seed <= MAX_SEED:
            raise ctx.error(at + ("seed",), f"must be within [0, 2**63 - 1], got {seed}")
    links = _read_links(raw.get("links"), plants, loads, duration_s, ctx)
    nodes = run_node_names([p.bus for p in plants], [ld.bus for ld in loads], dispatch.mode)
    events = _read_events(raw.get("events"), nodes, dispatch, duration_s, ctx)
    network = _read_network_faults(raw.get("network"), plants, loads, duration_s, ctx)
    return LinkFaultTable(seed=seed, links=links), events, network


def _read_links(value: Any, plants: Sequence[PlantSpec], loads: Sequence[LoadSpec], duration_s: float,
                ctx: _Ctx) -> tuple[LinkImpairment, ...]:
    """``faults.links`` expanded to one :class:`LinkImpairment` per link and direction.

    ``all`` is every inverter and meter link; ``both`` every direction the link has (meters have no
    downlink, the substation no uplink). Entries that reach the same link and direction are merged: their
    outages add up, and at most one of them may set loss, latency or jitter.
    """
    at = ("faults", "links")
    entries = ctx.sequence(value if value is not None else [], at, "link impairments {link, direction, ...}")
    plant_buses = [p.bus for p in plants]
    meter_buses = [ld.bus for ld in loads]
    merged: dict[tuple[str, str], tuple[LinkImpairment, int]] = {}
    for i, entry in enumerate(entries):
        where = at + (i,)
        raw = ctx.mapping(entry, where, _LINK_KEYS, required=("link",))
        targets = _link_targets(raw, where, plant_buses, meter_buses, ctx)
        outages = _read_outages(raw.get("outages"), where + ("outages",), duration_s, ctx)
        loss_pct = ctx.number(raw.get("loss_pct", 0.0), where + ("loss_pct",), ge=0.0, le=100.0, unit=" %")
        latency_s = ctx.number(raw.get("latency_s", 0.0), where + ("latency_s",), ge=0.0)
        jitter_s = ctx.number(raw.get("jitter_s", 0.0), where + ("jitter_s",), ge=0.0)
        from_s = ctx.number(raw.get("from_s", 0.0), where + ("from_s",), ge=0.0)
        if from_s > duration_s:
            raise ctx.error(where + ("from_s",), f"must be <= duration_s = {_num(duration_s)}, got {_num(from_s)}")
        to_s = None
        if raw.get("to_s") is not None:
            to_s = ctx.number(raw["to_s"], where + ("to_s",))
            if not to_s > from_s:
                raise ctx.error(where + ("to_s",), f"must be > from_s = {_num(from_s)}, got {_num(to_s)}")
        for link, direction in targets:
            new = LinkImpairment(link=link, direction=direction, outages=outages, loss_pct=loss_pct,
                                 latency_s=latency_s, jitter_s=jitter_s, from_s=from_s, to_s=to_s)
            key = (link, direction)
            if key not in merged:
                merged[key] = (new, i)
                continue
            old, j = merged[key]
            if _window_effects(old) and _window_effects(new):
                raise ctx.error(where, f"{link} {direction} already has loss/latency/jitter from faults.links[{j}]; "
                                       f"only one entry per link and direction may set them")
            window = new if _window_effects(new) else old
            both = tuple(sorted(old.outages + new.outages, key=lambda o: (o.from_s, o.to_s)))
            merged[key] = (replace(window, outages=both), j if window is old else i)
    return tuple(imp for imp, _ in merged.values())


def _window_effects(imp: LinkImpairment) -> bool:
    return imp.loss_pct > 0.0 or imp.latency_s > 0.0 or imp.jitter_s > 0.0


def _link_targets(raw: Mapping[str, Any], where: tuple[_Segment, ...], plant_buses: Sequence[int],
                  meter_buses: Sequence[int], ctx: _Ctx) -> list[tuple[str, str]]:
    """The ``(link, direction)`` pairs one ``faults.links`` entry names."""
    link = ctx.string(raw["link"], where + ("link",))
    direction = ctx.string(raw.get("direction", BOTH_DIRECTIONS), where + ("direction",))
    if direction not in (*DIRECTIONS, BOTH_DIRECTIONS):
        raise ctx.error(where + ("direction",), f"must be one of {', '.join((*DIRECTIONS, BOTH_DIRECTIONS))}, "
                                                f"got {_short(direction)}")
    wanted = DIRECTIONS if direction == BOTH_DIRECTIONS else (direction,)
    if link == ALL_LINKS:
        links = [(inverter_link_name(b), DIRECTIONS) for b in plant_buses]
        links += [(meter_link_name(b), (UPLINK,)) for b in meter_buses]
        return [(name, d) for name, has in links for d in wanted if d in has]
    if link == SUBSTATION_LINK:
        has: tuple[str, ...] = (DOWNLINK,)
    else:
        match = _DEVICE_LINK_RE.fullmatch(link)
        if match is None:
            raise ctx.error(where + ("link",), f"must be inverter/bus<N>, meter/bus<N>, substation or all, "
                                               f"got {_short(link)}")
        kind, bus = match.group(1), int(match.group(2))
        if kind == "inverter" and bus not in plant_buses:
            raise ctx.error(where + ("link",), f"bus {bus} has no plant (plant buses: {list(plant_buses)})")
        if kind == "meter" and bus not in meter_buses:
            raise ctx.error(where + ("link",), f"bus {bus} has no load meter (meter buses: "
                                               f"{list(meter_buses) or 'none'})")
        link = inverter_link_name(bus) if kind == "inverter" else meter_link_name(bus)   # no leading zeros
        has = DIRECTIONS if kind == "inverter" else (UPLINK,)
    if direction != BOTH_DIRECTIONS and direction not in has:
        raise ctx.error(where + ("direction",), f"{link} has no {direction} (it has: {', '.join(has)})")
    return [(link, d) for d in wanted if d in has]


def _read_outages(value: Any, segments: tuple[_Segment, ...], duration_s: float, ctx: _Ctx) -> tuple[Outage, ...]:
    entries = ctx.sequence(value if value is not None else [], segments, "outages {from_s, to_s}")
    outages: list[Outage] = []
    for k, entry in enumerate(entries):
        where = segments + (k,)
        raw = ctx.mapping(entry, where, _OUTAGE_KEYS, required=_OUTAGE_KEYS)
        from_s = ctx.number(raw["from_s"], where + ("from_s",))
        if not 0.0 <= from_s <= duration_s:
            raise ctx.error(where + ("from_s",), f"must be within [0, duration_s = {_num(duration_s)}], "
                                                 f"got {_num(from_s)}")
        to_s = ctx.number(raw["to_s"], where + ("to_s",))
        if not to_s > from_s:
            raise ctx.error(where + ("to_s",), f"must be > from_s = {_num(from_s)}, got {_num(to_s)}")
        outages.append(Outage(from_s=from_s, to_s=to_s))
    return tuple(sorted(outages, key=lambda o: (o.from_s, o.to_s)))


def _read_events(value: Any, nodes: Sequence[str], dispatch: DispatchSpec, duration_s: float,
                 ctx: _Ctx) -> tuple[ProcessEvent, ...]:
    """``faults.events``: process kills (and restarts) of the run's nodes, sorted by ``at_s``.

    A node cannot be killed again while it is down (before its restart, or at all after a kill without one).
    """
    at = ("faults", "events")
    entries = ctx.sequence(value if value is not None else [], at, "events {at_s, kill, signal, restart_after_s}")
    killable = [n for n in nodes if n not in (NODE_SCENARIO_CLOCK, NODE_RECORDER)]
    events: list[tuple[ProcessEvent, int]] = []
    for i, entry in enumerate(entries):
        where = at + (i,)
        raw = ctx.mapping(entry, where, _EVENT_KEYS, required=("at_s", "kill"))
        at_s = ctx.number(raw["at_s"], where + ("at_s",))
        if not 0.0 <= at_s <= duration_s:
            raise ctx.error(where + ("at_s",), f"must be within [0, duration_s = {_num(duration_s)}], "
                                               f"got {_num(at_s)}")
        node = ctx.string(raw["kill"], where + ("kill",))
        if node not in killable:
            if node in (NODE_SCENARIO_CLOCK, NODE_RECORDER):
                why = "the run's time base" if node == NODE_SCENARIO_CLOCK else "it writes the bag"
                raise ctx.error(where + ("kill",), f"{node} cannot be killed ({why}); nodes: {', '.join(killable)}")
            note = " (not started in dispatch.mode local)" if node == NODE_OPF_DISPATCHER else ""
            raise ctx.error(where + ("kill",), f"no node {_short(node)} in this run{note}; nodes: "
                                               f"{', '.join(killable)}")
        signal = ctx.string(raw.get("signal", KILL_SIGNALS[0]), where + ("signal",))
        if signal not in KILL_SIGNALS:
            raise ctx.error(where + ("signal",), f"must be one of {', '.join(KILL_SIGNALS)}, got {_short(signal)}")
        restart = None
        if raw.get("restart_after_s") is not None:
            restart = ctx.number(raw["restart_after_s"], where + ("restart_after_s",), gt=0.0)
        events.append((ProcessEvent(at_s=at_s, node=node, signal=signal, restart_after_s=restart), i))
    events.sort(key=lambda e: e[0].at_s)
    down_until: dict[str, tuple[float, int]] = {}
    for event, i in events:
        if event.node in down_until:
            until, j = down_until[event.node]
            if event.at_s <= until:
                end = "for good" if math.isinf(until) else f"until {_num(until)} s"
                raise ctx.error(at + (i, "at_s"), f"{event.node} is down {end} (faults.events[{j}]); it cannot be "
                                                  f"killed at {_num(event.at_s)} s")
        until = math.inf if event.restart_after_s is None else event.at_s + event.restart_after_s
        down_until[event.node] = (until, i)
    return tuple(e for e, _ in events)


def _read_network_faults(value: Any, plants: Sequence[PlantSpec], loads: Sequence[LoadSpec], duration_s: float,
                         ctx: _Ctx) -> NetworkFaults:
    """``faults.network``: the nodes run in their own network namespace, and the timed link actions."""
    at = ("faults", "network")
    raw = ctx.mapping(value if value is not None else {}, at, _NETWORK_FAULT_KEYS)
    # any node but the clock and the recorder (the launcher's side of the run) may have a test host of its own:
    # field devices, and for a multi-host run also the dispatcher and the feeder solver
    devices = [p.node_name for p in plants] + [ld.node_name for ld in loads] + [NODE_FEEDER_SOLVER,
                                                                              NODE_OPF_DISPATCHER]
    hosts: list[str] = []
    for k, entry in enumerate(ctx.sequence(raw.get("hosts") or [], at + ("hosts",), "node names")):
        host = ctx.string(entry, at + ("hosts", k))
        if host not in devices:
            raise ctx.error(at + ("hosts", k), f"must be a node of this run other than scenario_clock and "
                                               f"recorder ({', '.join(devices)}), got {_short(host)}")
        if host in hosts:
            raise ctx.error(at + ("hosts", k), f"{host} listed twice")
        hosts.append(host)
    actions: list[NetworkAction] = []
    for k, entry in enumerate(ctx.sequence(raw.get("actions") or [], at + ("actions",),
                                           "actions {at_s, host, link, loss_pct}")):
        where = at + ("actions", k)
        act = ctx.mapping(entry, where, _NETWORK_ACTION_KEYS, required=("at_s", "host"))
        at_s = ctx.number(act["at_s"], where + ("at_s",))
        if not 0.0 <= at_s <= duration_s:
            raise ctx.error(where + ("at_s",), f"must be within [0, duration_s = {_num(duration_s)}], "
                                               f"got {_num(at_s)}")
        host = ctx.string(act["host"], where + ("host",))
        if host not in hosts:
            raise ctx.error(where + ("host",), f"{_short(host)} is not in faults.network.hosts "
                                               f"({', '.join(hosts) or 'none'})")
        link = None
        if act.get("link") is not None:
            link = ctx.string(act["link"], where + ("link",))
            if link not in LINK_ACTIONS:
                raise ctx.error(where + ("link",), f"must be one of {', '.join(LINK_ACTIONS)}, got {_short(link)}")
        loss_pct = None
        if act.get("loss_pct") is not None:
            loss_pct = ctx.number(act["loss_pct"], where + ("loss_pct",), ge=0.0, le=100.0, unit=" %")
        if link is None and loss_pct is None:
            raise ctx.error(where, "sets nothing: give link (down|up) and/or loss_pct")
        actions.append(NetworkAction(at_s=at_s, host=host, link=link, loss_pct=loss_pct))
    actions.sort(key=lambda a: a.at_s)
    return NetworkFaults(hosts=tuple(hosts), actions=tuple(actions))


def _default_monitored(case: Network, meter_buses: Sequence[int]) -> list[int]:
    """The thesis' Bus4 and Bus6 (those of them that are metered) on the thesis case; else every meter bus."""
    if case.name == "thesis":
        thesis = [b for b in THESIS_MONITORED_LOADS if b in meter_buses]
        if thesis:
            return thesis
    return list(meter_buses)


# ================================================================================================
# node parameters
# ================================================================================================
def node_parameters(scenario: Scenario, *, output_dir: str | os.PathLike[str] | None = None
                    ) -> dict[str, dict[str, dict[str, Any]]]:
    """The parameters of every node of a run: ``{node_name: {"ros__parameters": {...}}}``.

    Follows docs/architecture.md "Node parameters": doubles are Python floats, integers ints, lists are
    lists with one element type. ``network`` is the case file's absolute path.

    Empty lists are never emitted: rcl's YAML parser cannot give ``[]`` a type (rclpy would take it as a
    byte array), so a list parameter that would be empty is *left out* and the node uses its declared
    empty default of the right type. This happens for ``schedule_*`` of a meter without a schedule,
    ``meter_buses`` and ``monitored_loads`` when no bus is metered, and ``recorder.topics`` (always left
    out: every topic is recorded). ``recorder.output_dir`` is left out when ``output_dir`` is None.

    A metered bus without ``branches`` gets no ``breaker_*`` / ``schedule_*`` keys but ``p_mw`` and
    ``q_mvar`` (its case-file load): the meter node's constant-load mode.

    Authentication: with a keystore (the scenario's, or the per-run one once the launcher set it with
    :meth:`SecuritySpec.for_run`), every inverter, the feeder solver and the dispatcher get ``keystore`` (the
    absolute path), ``require_auth`` (``security.require_auth``) and, when the run has one, ``auth_session``
    (the run's session id, the same for every node and for restarts). Without a keystore (off, or a per-run
    keystore not made yet: outside ``pvq run``) they are *left out* (the nodes' defaults ``""`` and false:
    nothing authenticated), like ``link_faults``.

    Communication faults ("Communication faults, detection and fallbacks"): every inverter gets its fallback
    parameters; ``link_faults`` (compact JSON of :meth:`LinkFaultTable.to_dict`) is emitted only for a node
    that has an impairment to apply (its own downlink for an inverter, every uplink for the dispatcher, the
    substation downlink for the feeder solver) and *left out* otherwise (the nodes' default ``""`` = none).
    ``opf_dispatcher`` gets ``plant_fallbacks`` (JSON list of :meth:`FallbackSpec.to_dict`, plant order).
    In ``dispatch.mode: local`` there is no ``opf_dispatcher`` entry (the node is not started) and every
    inverter has ``start_in_fallback: true``; in mode ``zero`` the dispatcher has ``enabled: false``.

    QoS deadlines are counted by DDS in wall time: ``command_deadline_s`` and ``telemetry_deadline_s`` are
    given to the nodes as the scenario's sim-time values divided by ``real_time_factor``, and the inverters,
    meters and dispatcher get ``real_time_factor`` to turn the deadlines they offer (their sim-time periods)
    into wall time the same way; so a run's supervision is the same at any real-time factor.

    :param output_dir: the bag folder the recorder creates (made absolute).
    """
    common = {"use_sim_time": True}
    rtf = float(scenario.real_time_factor)
    network = str(scenario.network_path)
    plant_buses = [int(p.bus) for p in scenario.plants]
    plant_ratings = [float(p.s_rating_mva) for p in scenario.plants]
    meter_buses = [int(ld.bus) for ld in scenario.loads]
    security = scenario.security
    auth: dict[str, Any] = {}
    if security.authenticate and security.keystore is not None:
        auth = {"keystore": str(security.keystore), "require_auth": bool(security.require_auth)}
        if security.session:
            auth["auth_session"] = str(security.session)

    params: dict[str, dict[str, Any]] = {}
    params[NODE_SCENARIO_CLOCK] = {**common, "duration_s": float(scenario.duration_s),
                                   "real_time_factor": float(scenario.real_time_factor),
                                   "clock_step_s": float(scenario.clock_step_s)}
    solver = {**common, "network": network, "solve_period_s": float(scenario.solver_period_s),
              "plant_buses": plant_buses, "meter_buses": meter_buses, "plant_s_rating_mva": plant_ratings,
              "v_substation_pu": float(scenario.v_substation_pu), **auth}
    _add_link_faults(solver, scenario.link_faults_for(NODE_FEEDER_SOLVER))
    params[NODE_FEEDER_SOLVER] = solver
    for plant in scenario.plants:
        irr_t, irr_v = profile_points(plant.irradiance_w_m2)
        tmp_t, tmp_v = profile_points(plant.temperature_c)
        fallback = plant.fallback
        inverter = {**common, "bus": int(plant.bus), "s_rating_mva": float(plant.s_rating_mva),
                    "p_rated_mw": float(plant.p_rated_mw), "model": plant.model.value,
                    "response_time_s": float(plant.response_time_s),
                    "telemetry_period_s": float(scenario.telemetry_period_s),
                    "irradiance_t_s": irr_t, "irradiance_w_m2": irr_v,
                    "temperature_t_s": tmp_t, "temperature_c": tmp_v,
                    "fallback_mode": str(fallback.mode),
                    "reversion_timeout_s": float(fallback.reversion_timeout_s),
                    "ramp_time_s": float(fallback.ramp_time_s),
                    "fallback_power_factor": float(fallback.power_factor),
                    "fallback_pf_absorbing": bool(fallback.pf_absorbing),
                    "volt_var_v_pu": [float(v) for v in fallback.volt_var_v_pu],
                    "volt_var_q_pct": [float(q) for q in fallback.volt_var_q_pct],
                    "start_in_fallback": bool(fallback.start_in_fallback),
                    "command_deadline_s": float(plant.command_deadline_s) / rtf,
                    "liveliness_lease_s": float(plant.liveliness_lease_s),
                    "real_time_factor": rtf, **auth}
        _add_link_faults(inverter, scenario.link_faults_for(plant.node_name))
        params[plant.node_name] = inverter
    for load in scenario.loads:
        meter: dict[str, Any] = {**common, "bus": int(load.bus),
                                 "telemetry_period_s": float(scenario.telemetry_period_s),
                                 "liveliness_lease_s": float(scenario.liveliness_lease_s),
                                 "real_time_factor": rtf}
        if load.from_case:
            # no breakers: the meter's constant-load mode, given the case-file load directly
            meter.update({"p_mw": float(load.constant_p_mw), "q_mvar": float(load.constant_q_mvar)})
        else:
            meter.update({"breaker_names": [b.breaker for b in load.branches],
                          "breaker_p_mw": [float(b.p_mw) for b in load.branches],
                          "breaker_q_mvar": [float(b.q_mvar) for b in load.branches],
                          "breaker_closed": [bool(b.closed) for b in load.branches],
                          "schedule_at_s": [float(op.at_s) for op in load.schedule],
                          "schedule_breaker": [op.breaker for op in load.schedule],
                          "schedule_action": [op.action.value for op in load.schedule]})
        params[load.node_name] = meter
    dispatch = scenario.dispatch
    if dispatch.runs_dispatcher:
        dispatcher = {**common, "network": network, "enabled": bool(dispatch.enabled),
                      "period_s": float(dispatch.period_s), "first_at_s": float(dispatch.first_at_s),
                      "plant_buses": list(plant_buses), "plant_s_rating_mva": list(plant_ratings),
                      "monitored_loads": [int(b) for b in dispatch.monitored_loads],
                      "command_valid_for_s": float(dispatch.command_valid_for_s),
                      "staleness_limit_s": float(dispatch.staleness_limit_s),
                      "telemetry_deadline_s": float(dispatch.telemetry_deadline_s) / rtf,
                      "read_telemetry_at_tick": dispatch.read_telemetry == "at_tick",
                      "liveliness_lease_s": float(scenario.liveliness_lease_s),
                      "real_time_factor": rtf,
                      "plant_fallbacks": _json([p.fallback.to_dict() for p in scenario.plants]), **auth}
        _add_link_faults(dispatcher, scenario.link_faults_for(NODE_OPF_DISPATCHER))
        params[NODE_OPF_DISPATCHER] = dispatcher
    recorder: dict[str, Any] = {**common}
    if output_dir is not None:
        recorder["output_dir"] = str(Path(os.fspath(output_dir)).expanduser().resolve())
    params[NODE_RECORDER] = recorder

    for node in params.values():
        for key in [k for k, v in node.items() if isinstance(v, list) and not v]:
            del node[key]
    return {name: {"ros__parameters": values} for name, values in params.items()}


#: String parameters that hold JSON (written single-quoted: no escapes, and never folded, as they hold no spaces).
JSON_PARAMETERS = ("link_faults", "plant_fallbacks")


def _json(value: Any) -> str:
    """Compact JSON (no spaces), the form of the JSON string parameters."""
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


def _add_link_faults(params: dict[str, Any], table: LinkFaultTable) -> None:
    """Set ``link_faults`` when ``table`` has an impairment; leave it out otherwise."""
    if table.links:
        params["link_faults"] = _json(table.to_dict())


def write_params_file(scenario: Scenario, path: str | os.PathLike[str], **kw: Any) -> Path:
    """Write :func:`node_parameters` (``kw`` passed on) as a ROS 2 params YAML file; returns the path.

    String values are written double-quoted, so that rcl never mistakes a name such as ``"1e3"`` for a
    number; floats keep a decimal point (``2.0``) so that rcl reads them as doubles.
    """
    params = node_parameters(scenario, **kw)
    out = Path(os.fspath(path))
    header = (f"# ROS 2 parameters of scenario {scenario.name!r}, generated by pvq_nodes.core.scenario\n"
              f"# from {scenario.source or '(no file)'}; edit the scenario, not this file.\n")
    text = yaml.dump(_quote_strings(params), Dumper=_Dumper, default_flow_style=None, sort_keys=False,
                     width=110, allow_unicode=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(header + text, encoding="utf-8")
    return out


def _quote_strings(value: Any) -> Any:
    """Mark every string *value* (not mapping keys) for double-quoting; JSON parameters for single-quoting."""
    if isinstance(value, Mapping):
        return {k: _JsonText(v) if k in JSON_PARAMETERS and isinstance(v, str) else _quote_strings(v)
                for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_quote_strings(v) for v in value]
    if isinstance(value, str):
        return _Quoted(value)
    return value


def read_params_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a params file written by :func:`write_params_file` back (with the same YAML dialect)."""
    with open(os.fspath(path), encoding="utf-8") as stream:
        return yaml.load(stream, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader


# ================================================================================================
# --dry-run summary
# ================================================================================================
def _profile_text(profile: Profile, unit: str) -> str:
    if len(profile.t_s) == 1:
        return f"{profile.values[0]:g} {unit}"
    points = ", ".join(f"{v:g}@{t:g}s" for t, v in zip(profile.t_s, profile.values))
    return f"{points} {unit} (linear, held outside)"


def scenario_summary_text(scenario: Scenario) -> str:
    """A human-readable description of a validated scenario, for ``pvq run --dry-run``."""
    case = scenario.case
    lines = [f"scenario {scenario.name}" + (f" ({scenario.source})" if scenario.source else "")]
    if scenario.description:
        for text_line in scenario.description.strip().splitlines():
            lines.append(f"  {text_line.strip()}")
    lines.append(f"network   {scenario.network} -> {scenario.network_path}: {case.n_bus} buses, "
                 f"{len(case.branches)} branches, slack bus {case.slack_bus.number}, "
                 f"V setpoint {scenario.v_substation_pu:.4f} pu")
    lines.append(f"timing    {scenario.duration_s:g} s sim at real-time factor {scenario.real_time_factor:g} "
                 f"(about {scenario.wall_time_s:.1f} s wall); clock step {scenario.clock_step_s:g} s, "
                 f"telemetry {scenario.telemetry_period_s:g} s, power flow {scenario.solver_period_s:g} s")
    d = scenario.dispatch
    if d.mode is DispatchMode.OPF:
        lines.append(f"dispatch  OPF every {d.period_s:g} s from {d.first_at_s:g} s, monitored loads "
                     f"{list(d.monitored_loads) or 'none'}, commands valid {d.command_valid_for_s:g} s; inputs "
                     f"stale after {d.staleness_limit_s:g} s, telemetry deadline {d.telemetry_deadline_s:g} s, "
                     f"telemetry read {d.read_telemetry.replace('_', ' ')}")
    elif d.mode is DispatchMode.ZERO:
        lines.append("dispatch  disabled (no-support baseline: Qcmd 0 to every inverter)")
    else:
        lines.append("dispatch  local (no dispatcher: every inverter runs its fallback from t = 0)")
    lines.append(f"fallback  {_fallback_text(scenario.fallback)}; liveliness lease {scenario.liveliness_lease_s:g} s")
    lines.append(f"plants    {len(scenario.plants)}")
    for p in scenario.plants:
        lines.append(f"  bus {p.bus}: S {p.s_rating_mva:g} MVA, P rated {p.p_rated_mw:g} MW, {p.model.value} model "
                     f"(tau {p.response_time_s:g} s); irradiance {_profile_text(p.irradiance_w_m2, 'W/m2')}; "
                     f"temperature {_profile_text(p.temperature_c, 'C')}")
        if p.fallback != scenario.fallback or p.command_deadline_s != scenario.plants[0].command_deadline_s:
            lines.append(f"    fallback {_fallback_text(p.fallback)}; command deadline {p.command_deadline_s:g} s")
    lines.append(f"loads     {len(scenario.loads)} metered")
    for ld in scenario.loads:
        power = f"{ld.initial_p_mw:g} MW {ld.initial_q_mvar:+g} Mvar"
        lines.append(f"  bus {ld.bus}: {power} constant (case-file load, no breakers)" if ld.from_case
                     else f"  bus {ld.bus}: initially {power}")
        for b in ld.branches:
            lines.append(f"    {b.breaker}: {b.p_mw:g} MW {b.q_mvar:+g} Mvar, {'closed' if b.closed else 'open'}")
        for op in sorted(ld.schedule, key=lambda o: o.at_s):
            lines.append(f"    at {op.at_s:g} s: {op.action.value} {op.breaker}")
    unmetered = [b for b in case.load_buses if b not in scenario.meter_buses]
    if unmetered:
        lines.append(f"unmetered case-file loads at buses {unmetered} (fixed in the feeder solver)")
    lines.extend(_faults_text(scenario))
    sec = scenario.security
    if sec.enabled:
        mode = "untagged commands refused" if sec.require_auth else "transition mode: untagged commands accepted"
        keys = (f"per-run keystore {sec.keystore}" if sec.per_run and sec.keystore is not None else
                "a keystore made for each run in its output folder (no security.keystore)" if sec.per_run else
                f"keystore {sec.keystore}")
        session = f"session {sec.session}" if sec.session else "keys of a fresh session id per run"
        lines.append(f"security  commands and setpoint signed (HMAC-SHA256), {keys}, {session}; {mode}")
    else:
        lines.append("security  OFF (security.authenticate: false): commands and setpoint not authenticated")
    nodes = list(node_parameters(scenario))
    lines.append(f"nodes     {len(nodes)}: {', '.join(nodes)}")
    return "\n".join(lines)


def _fallback_text(spec: FallbackSpec) -> str:
    what = {"hold": "hold the last command", "unity": "unity power factor",
            "volt_var": "Volt-VAR " + ", ".join(f"{q:g}%@{v:g}" for v, q in zip(spec.volt_var_v_pu,
                                                                                  spec.volt_var_q_pct)),
            "fixed_pf": f"fixed pf {spec.power_factor:g} {'absorbing' if spec.pf_absorbing else 'supplying'}"}
    text = f"{what.get(spec.mode, spec.mode)} after {spec.reversion_timeout_s:g} s, ramp {spec.ramp_time_s:g} s"
    return text + (", from t = 0" if spec.start_in_fallback else "")


def _faults_text(scenario: Scenario) -> list[str]:
    if not scenario.has_faults:
        return ["faults    none"]
    lines = [f"faults    seed {scenario.link_faults.seed}"]
    for imp in scenario.link_faults.links:
        parts = [f"out {o.from_s:g}-{o.to_s:g} s" for o in imp.outages]
        effects = ([f"loss {imp.loss_pct:g}%"] if imp.loss_pct else []) + \
            ([f"latency {imp.latency_s:g} s"] if imp.latency_s else []) + \
            ([f"jitter {imp.jitter_s:g} s"] if imp.jitter_s else [])
        if effects:
            window = f"{imp.from_s:g} s to {'the end' if imp.to_s is None else format(imp.to_s, 'g') + ' s'}"
            parts.append(f"{', '.join(effects)} from {window}")
        lines.append(f"  {imp.link} {imp.direction}: {'; '.join(parts) or 'no effect'}")
    for ev in scenario.events:
        restart = "stays down" if ev.restart_after_s is None else f"restart after {ev.restart_after_s:g} s"
        lines.append(f"  at {ev.at_s:g} s: {ev.signal} {ev.node}, {restart}")
    net = scenario.network_faults
    if net.enabled:
        lines.append(f"  network namespaces (root): {', '.join(net.hosts)}")
        for act in net.actions:
            what = [f"link {act.link}"] if act.link else []
            what += [f"loss {act.loss_pct:g}%"] if act.loss_pct is not None else []
            lines.append(f"    at {act.at_s:g} s: {act.host} {', '.join(what)}")
    return lines
