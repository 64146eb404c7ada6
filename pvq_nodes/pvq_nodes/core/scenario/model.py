"""The scenario data model: the validated, immutable description of one run, section by section.

:class:`Scenario` is what :func:`~pvq_nodes.core.scenario.load_scenario` returns; its fields mirror the YAML keys
(docs/architecture.md, "Scenario files"). Sign conventions are those of :mod:`pvq_nodes.core.network`: load
convention for loads and breaker branches (positive ``q_mvar`` inductive), generator convention for plants.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field as dc_field, replace
from pathlib import Path
from typing import Any, Sequence

from ..attacks import Attack
from ..breakers import BreakerPanel, LoadBranch, ScheduledOperation
from ..estimation import EstimationSpec
from ..local_control import FallbackSpec
from ..fault_events import NetworkFaults, ProcessEvent
from ..faults import DIRECTIONS, LinkFaultTable
from ..names import (NODE_AGENT_SUBSTATION, NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, NODE_RECORDER, NODE_SCENARIO_CLOCK,
                     NODE_STATE_ESTIMATOR, SUBSTATION_LINK, agent_node_bus, agent_node_name, inverter_link_name,
                     inverter_node_bus, inverter_node_name, meter_node_name)
from ..network import Network
from ..profiles import Profile

__all__ = ["CPU_LATENCY_MAX_US", "DEFAULT_DEVICES_PER_PROCESS", "MAX_DEVICES_PER_PROCESS", "PACES", "PROCESS_MODES",
           "READ_TELEMETRY_MODES", "SECURITY_MODES", "DispatchMode", "DispatchSpec", "LoadSpec", "Pace",
           "PlantModel", "PlantSpec", "ProcessLayout", "Scenario", "SecuritySpec", "run_node_names"]

UPLINK, DOWNLINK = DIRECTIONS


class PlantModel(str, enum.Enum):
    """Which inverter/PV model a plant node runs (compares equal to its string value)."""

    REDUCED = "reduced"       # first-order P and Q response with time constant response_time_s
    DETAILED = "detailed"     # the switching-free dq average model of thesis chapter 2


class DispatchMode(str, enum.Enum):
    """What commands the inverters (``dispatch.mode``; compares equal to its string value)."""

    OPF = "opf"        # the OPF dispatcher, every period_s
    ZERO = "zero"      # the dispatcher sends Qcmd 0 to every inverter and the case file's substation voltage:
                       # the no-support baseline at the case-file voltage (enabled: false)
    LOCAL = "local"    # no dispatcher process: every inverter runs its fallback from t = 0 (purely local control)
    ZERO_Q_OPF_VOLTAGE = "zero_q_opf_voltage"   # the OPF with every inverter's Q fixed at 0: Qcmd 0 and the
                                                # substation voltage that OPF chooses (no support, OPF voltage)
    PLUGIN = "plugin"  # the dispatcher runs dispatch.controller (module:Class) instead of the OPF
    EXTERNAL = "external"   # no pvq dispatcher: a controller node of the user's, dispatch.controller (its node
                            # name), commands the inverters over the ROS contract of docs/controllers.md
    DISTRIBUTED = "distributed"   # no dispatcher: an agent beside each plant; the agents exchange messages and
                                  # each commands its own plant (docs/controllers.md, "The distributed controller")


class Pace(str, enum.Enum):
    """How the scenario clock advances (``pace``; compares equal to its string value)."""

    REALTIME = "realtime"   # /clock follows the wall clock at real_time_factor
    LOCKSTEP = "lockstep"   # the next step is granted once every node has finished the current one


#: The values of ``pace``, in the order messages list them.
PACES = tuple(p.value for p in Pace)


#: ``dispatch.read_telemetry``: as it arrives (links supervised by QoS events), or at the dispatch ticks (the
#: dispatcher polls its readers and supervises the links itself; far less CPU with many devices).
READ_TELEMETRY_MODES = ("on_arrival", "at_tick")

#: ``dispatch.dead_plant``: what the dispatcher takes a plant to do once its telemetry writer is no longer alive
#: (its process died, or a partition cut its host off; SCADA cannot tell the two apart): it ceased to energise
#: (IEEE 1547; P 0, Q 0), or it runs its fallback at its last P.
DEAD_PLANT_MODES = ("cease_to_energise", "fallback")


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
    dead_plant: str = "cease_to_energise"  # or "fallback": a plant whose telemetry writer is gone (DEAD_PLANT_MODES)
    controller: str = ""                   # mode plugin: "package.module:Class"; external: the node's name
    options_json: str = "{}"               # mode plugin: the controller's options, as JSON
    controller_path: str = ""              # mode plugin: folders first on the import path (os.pathsep-joined)
    wait_for_controller_s: float = 60.0    # mode external: longest wall-time wait for the controller to join

    def __post_init__(self) -> None:
        mode = DispatchMode(self.mode)
        if not self.enabled and mode is DispatchMode.OPF:
            mode = DispatchMode.ZERO
        if not self.enabled and mode is not DispatchMode.ZERO:
            raise ValueError(f"dispatch enabled=False contradicts mode {mode.value!r} (enabled false = mode zero)")
        object.__setattr__(self, "mode", mode)
        object.__setattr__(self, "enabled", mode is not DispatchMode.ZERO)

    @property
    def q_support(self) -> bool:
        """False when the dispatcher commands every inverter 0 Mvar (modes ``zero`` and ``zero_q_opf_voltage``)."""
        return self.mode not in (DispatchMode.ZERO, DispatchMode.ZERO_Q_OPF_VOLTAGE)

    @property
    def runs_dispatcher(self) -> bool:
        """True when the run starts the ``opf_dispatcher`` node (every mode but ``local``, ``external`` and
        ``distributed``)."""
        return self.mode not in (DispatchMode.LOCAL, DispatchMode.EXTERNAL, DispatchMode.DISTRIBUTED)

    @property
    def distributed(self) -> bool:
        """True in mode ``distributed``: an ``agent_bus<N>`` node beside each plant commands it."""
        return self.mode is DispatchMode.DISTRIBUTED

    @property
    def external(self) -> str:
        """The external controller's node name in mode ``external``, else ``""``."""
        return self.controller if self.mode is DispatchMode.EXTERNAL else ""

    @property
    def commanded(self) -> bool:
        """True when something commands the inverters (every mode but ``local``)."""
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
    #: the plant's available AC real power, MW (``p_mw``: a measured output such as SimBench's), in place of the
    #: PV array driven by irradiance and temperature
    p_mw: Profile | None = None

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
    #: groups of breakers of which at most one may be closed (the meter refuses a close that breaks one)
    interlocks: tuple[tuple[str, ...], ...] = ()
    #: a bus without breakers may follow these instead of its constant load (``profile``: inline or a table)
    p_profile: Profile | None = None
    q_profile: Profile | None = None
    #: what a state estimator expects this load to be when no meter sample stands in (P and Q profiles, e.g. its
    #: class's typical day); None: its case-file load
    pseudo: tuple[Profile, Profile] | None = None
    #: how often its meter reports to SCADA (sim s, a whole multiple of the scenario's telemetry_period_s; the
    #: load it draws still follows every base period); None: the scenario's telemetry_period_s
    telemetry_period_s: float | None = None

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
        return BreakerPanel(self.branches, self.schedule, self.interlocks)

    @property
    def initial_p_mw(self) -> float:
        """The load at t = 0: closed branches, or the constant load."""
        if self.p_profile is not None:
            return float(self.p_profile.value(0.0))
        if self.from_case:
            return float(self.constant_p_mw)
        return float(sum(b.p_mw for b in self.branches if b.closed))

    @property
    def initial_q_mvar(self) -> float:
        if self.q_profile is not None:
            return float(self.q_profile.value(0.0))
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
    :ivar operators: ``security.operators``: ``(name, meter buses)`` of each operator, who may operate only those
        meters' breakers; None = every operator of the keystore may operate every breaker.
    """

    keystore: Path | None = None
    require_auth: bool = True
    authenticate: bool = True
    per_run: bool = False
    session: str = ""
    operators: tuple[tuple[str, tuple[int, ...]], ...] | None = None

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

    def operators_of(self, bus: int) -> list[str] | None:
        """The operators who may operate the breakers of the meter at ``bus`` (None: every operator)."""
        if self.operators is None:
            return None
        return [name for name, buses in self.operators if int(bus) in buses]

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

    ``device_services`` (default false): whether each grouped device node has the services and the ``/rosout``
    writer of an ordinary ROS node (parameters, type description). Without them a device node adds its own
    topics' endpoints to discovery and nothing more, some 15 fewer each; its parameters are in the run's
    ``params.yaml``, its log lines in its process' log. Per-node processes always have them.
    """

    mode: str = "per_node"
    devices_per_process: int = DEFAULT_DEVICES_PER_PROCESS
    realtime: bool = True
    cpu_latency_us: int | None = None
    device_services: bool = False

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
    pace: Pace = Pace.REALTIME             # ``pace`` (its default depends on duration_s: the reader's rule)
    real_time_factor_given: bool = False   # ``real_time_factor`` was set by an override (``--rtf``, ``--set``)
    attacks: tuple[Attack, ...] = ()       # ``attacks``: attacker processes of the run (docs/security.md)
    weather: str = ""                      # ``weather``: the TMY file and day the plants take ("" = none)
    #: ``report.profile_at_s``: sim times of the study figures' voltage profiles (() = the run's extremes)
    profile_at_s: tuple[float, ...] = ()
    #: ``report.bag_log_time``: the bag's log time, ``receive`` (wall) or ``sim`` (each message's header stamp)
    bag_log_time: str = "receive"
    #: ``estimation``: a state estimator and the metering's accuracy (mode none: no estimator)
    estimation: EstimationSpec = dc_field(default_factory=EstimationSpec)

    def __post_init__(self) -> None:
        object.__setattr__(self, "pace", Pace(self.pace))

    # ----- lookups ---------------------------------------------------------------------------------
    @property
    def node_names(self) -> list[str]:
        """The nodes this run starts, in the order of :func:`~pvq_nodes.launch.node_params.node_parameters`
        (no ``opf_dispatcher`` in mode local)."""
        return run_node_names(self.plant_buses, self.meter_buses, self.dispatch.mode,
                              estimator=self.estimation.enabled)

    @property
    def has_faults(self) -> bool:
        """True when the run has any link impairment, process event or network fault."""
        return bool(self.link_faults.links or self.events or self.network_faults.enabled)

    def link_faults_for(self, node: str) -> LinkFaultTable:
        """The part of :attr:`link_faults` that node ``node`` applies (docs/architecture.md): an inverter its
        own downlink, ``opf_dispatcher`` every uplink, ``feeder_solver`` the substation downlink; nothing for
        any other node. In mode distributed an agent applies every uplink (the senders') and its own link's
        downlink, and the inverters and the feeder solver none (their agents are beside them). The seed is
        kept."""
        agent_bus = agent_node_bus(node)
        if node in (NODE_OPF_DISPATCHER, NODE_STATE_ESTIMATOR):      # the control centre's SCADA front end
            keep = [imp for imp in self.link_faults.links if imp.direction == UPLINK]
        elif agent_bus is not None or node == NODE_AGENT_SUBSTATION:
            own = inverter_link_name(agent_bus) if agent_bus is not None else SUBSTATION_LINK
            keep = [imp for imp in self.link_faults.links
                    if imp.direction == UPLINK or (imp.link == own and imp.direction == DOWNLINK)]
        elif self.dispatch.distributed and (node == NODE_FEEDER_SOLVER or inverter_node_bus(node) is not None):
            keep = []
        elif node == NODE_FEEDER_SOLVER:
            keep = [imp for imp in self.link_faults.links if imp.link == SUBSTATION_LINK and imp.direction == DOWNLINK]
        else:
            bus = inverter_node_bus(node)
            own = inverter_link_name(bus) if bus is not None else None
            keep = [imp for imp in self.link_faults.links if imp.link == own and imp.direction == DOWNLINK]
        return LinkFaultTable(seed=self.link_faults.seed, links=tuple(keep))

    @property
    def plant_buses(self) -> list[int]:
        return [p.bus for p in self.plants]

    @property
    def meter_buses(self) -> list[int]:
        return [ld.bus for ld in self.loads]

    def meter_periods_s(self) -> dict[int, float]:
        """How often each meter reports to SCADA, by bus: its own ``telemetry_period_s``, else the scenario's."""
        return {ld.bus: self.telemetry_period_s if ld.telemetry_period_s is None else ld.telemetry_period_s
                for ld in self.loads}

    def meter_period_s(self, bus: int) -> float:
        """How often the meter at ``bus`` reports to SCADA (:meth:`meter_periods_s`; the scenario's period for a
        bus without a load entry)."""
        return self.meter_periods_s().get(bus, self.telemetry_period_s)

    def meter_allowance_s(self, buses: list[int] | tuple[int, ...]) -> dict[int, float]:
        """The meters of ``buses`` that report less often than the base period, each with how much longer
        (sim s) their samples stay fresh and their silence is not a loss: its period less the base one."""
        periods = self.meter_periods_s()
        return {int(b): periods[b] - self.telemetry_period_s for b in buses
                if periods.get(b, self.telemetry_period_s) > self.telemetry_period_s}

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
        """Expected wall-clock length of the run at :attr:`real_time_factor` (in lockstep the longest it
        takes when it is capped at that factor; uncapped it takes as long as the CPUs need)."""
        return self.duration_s / self.real_time_factor

    @property
    def lockstep(self) -> bool:
        """True when the clock steps only once every node has finished the step (``pace: lockstep``)."""
        return self.pace is Pace.LOCKSTEP

    @property
    def max_real_time_factor(self) -> float:
        """The lock-step clock's speed cap in sim seconds per wall second: :attr:`real_time_factor` when an
        override (``pvq run --rtf``) set it, else 0 (as fast as the CPUs allow; a scenario file's factor is its
        real-time pace). In lockstep the factor changes only
        the wall time of a run, never its results."""
        return float(self.real_time_factor) if self.real_time_factor_given else 0.0


def run_node_names(plant_buses: Sequence[int], meter_buses: Sequence[int],
                   mode: DispatchMode | str = "opf", *, estimator: bool = False) -> list[str]:
    """The nodes a run starts, in the order of
    :func:`~pvq_nodes.launch.node_params.node_parameters`: clock, solver, inverters, meters, the state
    estimator (``estimator``), dispatcher (not in modes ``local``, ``external`` and ``distributed``), the agents
    (mode ``distributed``), recorder."""
    names = [NODE_SCENARIO_CLOCK, NODE_FEEDER_SOLVER]
    names += [inverter_node_name(b) for b in plant_buses]
    names += [meter_node_name(b) for b in meter_buses]
    if estimator:
        names.append(NODE_STATE_ESTIMATOR)
    if DispatchMode(mode) is DispatchMode.DISTRIBUTED:
        names += [agent_node_name(b) for b in plant_buses] + [NODE_AGENT_SUBSTATION]
    elif DispatchMode(mode) not in (DispatchMode.LOCAL, DispatchMode.EXTERNAL):
        names.append(NODE_OPF_DISPATCHER)
    names.append(NODE_RECORDER)
    return names
