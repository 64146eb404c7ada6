"""The run plan: every process, file and environment of one run, decided before anything starts.

:func:`plan_run` writes nothing (``pvq run --dry-run`` prints its :class:`RunPlan`); the start order, the
processes' priorities and which deaths a run survives are decided here (docs/launcher.md, "A run").
"""

from __future__ import annotations

import dataclasses
import re
import sys
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Mapping, Sequence

from pvq_nodes.core.attacks import COVERT_KINDS, PHYSICS_PLANE_KINDS
from pvq_nodes.core.fault_events import NetworkAction, ProcessEvent
from pvq_nodes.core.names import (NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, NODE_RECORDER, NODE_SCENARIO_CLOCK,
                                  NODE_STATE_ESTIMATOR, NODE_AGENT_SUBSTATION)
from pvq_nodes.core.scenario import DispatchMode, Scenario
from pvq_nodes.process.contract import (LOCKSTEP_PROFILE_NAME, PROFILE_PATH, PROFILES_FILE_VAR, launch_environment,
                                        lockstep_heartbeat_ns, lockstep_profile_text, physics_domain_id)

from .netns import TestHosts
from .process_faults import EventSchedule, EventScheduleError
from .supervisor import ProcessSpec, default_domain_id

__all__ = [
    "RUN_KEYSTORE_NAME",
    "RunError",
    "RunPlan",
    "check_pace",
    "default_out_dir",
    "dispatch_mode",
    "event_schedule",
    "group_process_name",
    "node_module",
    "plan_run",
    "process_events",
    "process_nice",
    "process_rt_priority",
    "survivable_death",
]

#: The per-run keystore, in the run folder (when the scenario names no keystore).
RUN_KEYSTORE_NAME = "run.keys.json"

#: Parameter of scenario_clock: how many /clock subscriptions to wait for before time starts.
EXPECTED_SUBSCRIBERS_PARAM = "expected_subscribers"

_MODULES = {
    NODE_RECORDER: "recorder_node",
    NODE_SCENARIO_CLOCK: "scenario_clock_node",
    NODE_FEEDER_SOLVER: "feeder_solver_node",
    NODE_OPF_DISPATCHER: "opf_dispatcher_node",
    NODE_STATE_ESTIMATOR: "state_estimator_node",
    NODE_AGENT_SUBSTATION: "substation_agent_node",
}
_INVERTER_NAME = re.compile(r"^inverter_bus\d+$")
_AGENT_NAME = re.compile(r"^agent_bus\d+$")
_METER_NAME = re.compile(r"^meter_bus\d+$")
#: Scheduling niceness of the processes whose timing is the product's, the dispatcher and the clock; applied
#: where the launcher may (root). Why: docs/launcher.md, "Scheduling of the run's processes".
PROCESS_NICE = {NODE_OPF_DISPATCHER: -10, NODE_SCENARIO_CLOCK: -5}
#: Environment of single processes over the run's: the dispatcher publishes asynchronously, so that a reader
#: waiting for the CPU cannot stall the dispatch cycle (docs/launcher.md).
PROCESS_ENV = {NODE_OPF_DISPATCHER: {"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"}}
#: SCHED_FIFO priorities of the control path (the dispatcher above the inverters) where permitted and the
#: scenario's ``processes.realtime`` is on; every other process keeps the default policy (docs/launcher.md).
RT_PRIORITY_DISPATCHER = 20
RT_PRIORITY_INVERTER = 10
#: Niceness of each inverter process of its own, for where SCHED_FIFO is refused (a process with CAP_SYS_NICE
#: but under an RT bandwidth limit of zero, as in some containers).
NICE_INVERTER = -10


def process_nice(name: str) -> int:
    """The niceness the launcher gives process ``name`` (applied where permitted; 0: the default)."""
    if _INVERTER_NAME.match(name):
        return NICE_INVERTER
    return PROCESS_NICE.get(name, 0)


def process_rt_priority(name: str) -> int:
    """The SCHED_FIFO priority the launcher gives process ``name`` (0: the default policy)."""
    if name == NODE_OPF_DISPATCHER:
        return RT_PRIORITY_DISPATCHER
    if _INVERTER_NAME.match(name):
        return RT_PRIORITY_INVERTER
    return 0


#: Process name of the k-th group of field devices (scenario ``processes.mode: grouped``).
_GROUP_NAME = re.compile(r"^devices\d+$")
GROUP_MODULE = "pvq_nodes.nodes.group_node"


def group_process_name(k: int) -> str:
    """``devices<k>``: the k-th (from 1) process of grouped field devices."""
    return f"devices{int(k)}"


#: Nodes a process event may not kill, and why.
UNKILLABLE_NODES = {
    NODE_SCENARIO_CLOCK: "it is the run's time (a restart would start sim time again at 0)",
    NODE_RECORDER: "it writes the run's bag (a restart would lose it)",
}


def survivable_death(name: str) -> bool:
    """True for the nodes whose unscheduled death the run survives: every node but the scenario clock (the run's
    time: without it sim time stops for every node)."""
    return bool(_INVERTER_NAME.match(name) or _METER_NAME.match(name) or _GROUP_NAME.match(name)
                or _AGENT_NAME.match(name) or name == NODE_AGENT_SUBSTATION
                or name in (NODE_OPF_DISPATCHER, NODE_FEEDER_SOLVER, NODE_RECORDER, NODE_STATE_ESTIMATOR))


def dispatch_mode(scenario: Scenario) -> str:
    """``dispatch.mode`` as a string: ``opf``, ``zero`` or ``local``."""
    return DispatchMode(scenario.dispatch.mode).value


def process_events(scenario: Scenario) -> tuple[ProcessEvent, ...]:
    """The scenario's ``faults.events``, in time order."""
    return tuple(sorted(scenario.events, key=lambda e: float(e.at_s)))


class RunError(Exception):
    """A run could not be prepared (output folder exists, params file not writable, unknown node name, test
    hosts needed but network namespaces unavailable)."""


def check_pace(scenario: Scenario) -> None:
    """Refuse a lock-step scenario with launcher actions at sim times (``faults.events``, ``faults.network``):
    the launcher executes them by the wall clock, which a lock-step clock does not wait for.

    :raises RunError: naming the scenario file and the sections.
    """
    if not scenario.lockstep:
        return
    sections = [name for name, present in (("faults.events", bool(scenario.events)),
                                           ("faults.network", scenario.network_faults.enabled)) if present]
    if sections:
        source = scenario.source if scenario.source is not None else scenario.name
        raise RunError(f"{source}: {' and '.join(sections)} needs pace: realtime; lock-step pacing does not "
                       f"yet pause the clock for launcher actions")


def node_module(name: str) -> str:
    """The ``pvq_nodes.nodes`` module that runs the node called ``name``.

    :raises RunError: a name the architecture does not know.
    """
    if name in _MODULES:
        return f"pvq_nodes.nodes.{_MODULES[name]}"
    if _INVERTER_NAME.match(name):
        return "pvq_nodes.nodes.inverter_node"
    if _METER_NAME.match(name):
        return "pvq_nodes.nodes.load_meter_node"
    if _AGENT_NAME.match(name):
        return "pvq_nodes.nodes.distributed_agent_node"
    raise RunError(f"no node executable for node name {name!r}")


def default_out_dir(scenario_name: str, *, root: str | Path = "runs", now: datetime | None = None) -> Path:
    """``runs/<scenario>-<YYYYmmdd-HHMMSS>`` (a ``-2``, ``-3``, ... suffix if that exists already)."""
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{scenario_name}-{stamp}"
    candidate, k = base, 2
    while candidate.exists():
        candidate = base.with_name(f"{base.name}-{k}")
        k += 1
    return candidate


@dataclass(frozen=True)
class RunPlan:
    """Everything one run needs, decided before anything starts.

    :ivar specs: every process in start order: recorder, field devices, solver, dispatcher, clock.
    :ivar expected_subscribers: /clock subscriptions the clock waits for (one per sim-time node, plus the
        launcher's own when it has process events to execute).
    :ivar recorder_topics: topics the recorder must subscribe to before the clock starts.
    :ivar events: the process events (``faults.events``), in time order; checked by :func:`prepare`.
    :ivar test_hosts: the network namespaces of ``faults.network.hosts`` (not created yet; :func:`execute`
        opens and closes them), ``None`` for a run without test hosts.
    :ivar network_actions: ``faults.network.actions``, in time order.
    :ivar attackers: one process per ``attacks:`` entry (``attacker_<k>``), started once the clock runs.
    :ivar dds_profile: a lock-step run's DDS profile (heartbeat period for its size), written by
        :func:`~pvq_nodes.launch.session.prepare` to the file ``env`` names; "" = none to write.
    """

    scenario: Scenario
    out_dir: Path
    params_path: Path
    bag_dir: Path
    logs_dir: Path
    domain_id: int
    specs: tuple[ProcessSpec, ...]
    expected_subscribers: int
    recorder_topics: tuple[str, ...]
    env: Mapping[str, str] = field(default_factory=dict, repr=False)
    events: tuple[ProcessEvent, ...] = ()
    test_hosts: TestHosts | None = field(default=None, repr=False, compare=False)
    network_actions: tuple[NetworkAction, ...] = ()
    attackers: tuple[ProcessSpec, ...] = ()
    dds_profile: str = field(default="", repr=False)   # the lock-step profile to write where env names it

    @property
    def node_names(self) -> list[str]:
        """The processes of the run, by name (a group of field devices is one: ``devices<k>``)."""
        return [spec.name for spec in self.specs]

    @property
    def ros_node_names(self) -> list[str]:
        """Every ROS node of the run (the nodes of group processes one by one)."""
        return [node for spec in self.specs for node in spec.ros_nodes]

    @property
    def watches_clock(self) -> bool:
        """True when the launcher subscribes to /clock (to execute process events or network actions at their
        sim time)."""
        return _watches_clock(self.events, self.network_actions)

    @property
    def hosts(self) -> tuple[str, ...]:
        """The nodes that run on a test host (a network namespace) of their own."""
        return tuple(self.test_hosts.hosts) if self.test_hosts is not None else ()

    def command_lines(self) -> list[str]:
        """The command of every process, for ``--dry-run`` and the logs."""
        return [" ".join(spec.command) for spec in self.specs + self.attackers]

    def spec(self, name: str) -> ProcessSpec:
        """The process of node ``name``; :class:`KeyError` naming the nodes otherwise."""
        for spec in self.specs:
            if spec.name == name:
                return spec
        raise KeyError(f"no node {name!r} in this run; nodes: {', '.join(self.node_names)}")

    def with_node_wrapper(self, name: str, argv_prefix: tuple[str, ...] = (),
                          extra_env: Mapping[str, str] | None = None) -> "RunPlan":
        """This plan with node ``name`` started as ``argv_prefix + argv`` and ``extra_env`` over its environment
        (e.g. ``("ip", "netns", "exec", ns)`` and the namespace's DDS settings); also kept for restarts."""
        self.spec(name)
        specs = tuple(dataclasses.replace(spec, argv_prefix=tuple(argv_prefix),
                                          extra_env={**(spec.extra_env or {}), **(extra_env or {})})
                      if spec.name == name else spec for spec in self.specs)
        return dataclasses.replace(self, specs=specs)


def _watches_clock(events: Sequence[ProcessEvent], actions: Sequence[NetworkAction]) -> bool:
    return bool(events or actions)


def _start_rank(name: str) -> int:
    if name == NODE_RECORDER:
        return 0
    if _INVERTER_NAME.match(name) or _METER_NAME.match(name) or _GROUP_NAME.match(name):
        return 1
    if name == NODE_FEEDER_SOLVER:
        return 2
    if name in (NODE_OPF_DISPATCHER, NODE_AGENT_SUBSTATION) or _AGENT_NAME.match(name):
        return 3
    if name == NODE_SCENARIO_CLOCK:
        return 5
    return 4


def plan_run(scenario: Scenario, out_dir: str | Path, *, domain_id: int | None = None,
             python: str | None = None, base_env: Mapping[str, str] | None = None) -> RunPlan:
    """The processes, files and environment of a run of ``scenario`` into ``out_dir`` (nothing is written).

    The plan's scenario is ``scenario`` with the run's authentication (:meth:`SecuritySpec.for_run`): a fresh
    session id and, when the scenario names no keystore, the per-run keystore's path (:data:`RUN_KEYSTORE_NAME`,
    made by :func:`prepare`).

    :raises RunError: a node name without an executable; a lock-step run with launcher actions
        (:func:`check_pace`).
    :raises ValueError: a domain id outside 0..232.
    """
    from pvq_nodes.core.auth import new_session_id
    from .node_params import device_processes, node_parameters, recorded_topics

    check_pace(scenario)
    out = Path(out_dir).expanduser().resolve()
    dds_profile = ""
    scenario = dataclasses.replace(scenario, security=scenario.security.for_run(out / RUN_KEYSTORE_NAME,
                                                                                new_session_id()))
    domain = default_domain_id() if domain_id is None else int(domain_id)
    env = launch_environment(domain, base_env)
    if scenario.lockstep:
        # the fast acknowledgement timing in lock-step (docs/lockstep.md, "Transport"), unless the caller's
        # environment names its own profile
        if env.get(PROFILES_FILE_VAR) == str(PROFILE_PATH):
            env[PROFILES_FILE_VAR] = str(out / LOCKSTEP_PROFILE_NAME)
            dds_profile = lockstep_profile_text(lockstep_heartbeat_ns(len(scenario.plants) + len(scenario.loads)))
    env.setdefault("ROS_LOG_DIR", str(out / "logs" / "ros"))
    params_path = out / "params.yaml"
    bag_dir = out / "bag"
    logs_dir = out / "logs"
    params = node_parameters(scenario, output_dir=bag_dir, domain_id=domain)
    local = not scenario.dispatch.runs_dispatcher
    names = sorted((n for n in params if not (local and n == NODE_OPF_DISPATCHER)),  # (node_parameters omits it)
                   key=lambda n: (_start_rank(n), n))
    exe = python or sys.executable
    # grouped field devices (processes.mode grouped): one group_node process per group, one /clock subscription
    # each; a device on a test host of its own (faults.network.hosts) keeps its own process
    groups, _ = device_processes(scenario, [n for n in names if _INVERTER_NAME.match(n) or _METER_NAME.match(n)])
    grouped = {n for group in groups for n in group}
    group_of_first = {group[0]: k for k, group in enumerate(groups, 1)}
    processes: list[tuple[str, tuple[str, ...]]] = []          # (process name, ROS nodes hosted)
    for name in names:
        if name in group_of_first:                               # a group starts where its first device would
            k = group_of_first[name]
            processes.append((group_process_name(k), tuple(groups[k - 1])))
        elif name not in grouped:
            processes.append((name, ()))
    sim_time_processes = [p for p, hosted in processes if p != NODE_SCENARIO_CLOCK
                          and all(params[n]["ros__parameters"].get("use_sim_time", False) for n in hosted or (p,))]
    events = process_events(scenario)
    actions = tuple(sorted(scenario.network_faults.actions, key=lambda a: float(a.at_s)))
    # + the launcher's own /clock subscription
    expected = len(sim_time_processes) + (1 if _watches_clock(events, actions) else 0)
    # in lock-step no wall-clock deadline is the product's: no member takes SCHED_FIFO (it could starve the others
    # it waits for); every one runs under SCHED_BATCH, which preempts less on a wake-up (docs/launcher.md)
    timed = not scenario.lockstep
    specs = []
    for name, hosted in processes:
        if hosted:
            argv = [exe, "-m", GROUP_MODULE, "--nodes", ",".join(hosted),
                    *(() if scenario.processes.device_services else ("--lean",)), "--ros-args", "--params-file",
                    str(params_path)]
        else:
            argv = [exe, "-m", node_module(name), "--ros-args", "-r", f"__node:={name}", "--params-file",
                    str(params_path)]
        if name == NODE_SCENARIO_CLOCK:
            argv += ["-p", f"{EXPECTED_SUBSCRIBERS_PARAM}:={expected}"]
        specs.append(ProcessSpec(name, tuple(argv), logs_dir / f"{name}.log", nodes=hosted,
                                 nice=process_nice(name) if timed else 0, extra_env=PROCESS_ENV.get(name),
                                 rt_priority=process_rt_priority(name) if timed and scenario.processes.realtime
                                 else 0,
                                 batch=not timed, dumps_stacks=True))
    recorded = recorded_topics(scenario)
    # test hosts (faults.network.hosts): a namespace for each of them that runs (in mode local the dispatcher
    # does not; its actions are then skipped), and the namespaces' DDS settings for every process
    own_processes = {name for name, hosted in processes if not hosted}
    run_hosts = [host for host in scenario.network_faults.hosts if host in own_processes]
    test_hosts = TestHosts(None, run_hosts, scada_domain_id=domain) if run_hosts else None
    if test_hosts is not None:
        env = test_hosts.environment(env)
        specs = [dataclasses.replace(spec, argv_prefix=tuple(test_hosts.argv_prefix(spec.name)))
                 if spec.name in run_hosts else spec for spec in specs]
    return RunPlan(scenario=scenario, out_dir=out, params_path=params_path, bag_dir=bag_dir, logs_dir=logs_dir,
                   domain_id=domain, specs=tuple(specs), expected_subscribers=expected,
                   recorder_topics=tuple(recorded), env=env, events=events, test_hosts=test_hosts,
                   network_actions=actions, attackers=_attacker_specs(scenario, exe, logs_dir, domain),
                   dds_profile=dds_profile)


def event_schedule(plan: RunPlan) -> EventSchedule:
    """The plan's process events as an :class:`EventSchedule` (checked against the plan's nodes).

    :raises RunError: an event that cannot be executed (the message names ``faults.events[i]``).
    """
    try:
        return EventSchedule(plan.events, nodes=plan.node_names, protected=UNKILLABLE_NODES)
    except EventScheduleError as exc:
        source = plan.scenario.source.name if plan.scenario.source is not None else plan.scenario.name
        raise RunError(f"{source}: {exc}") from None


ATTACKER_MODULE = "pvq_nodes.nodes.attacker_node"


def _attacker_specs(scenario: Scenario, exe: str, logs_dir: Path, domain: int) -> tuple[ProcessSpec, ...]:
    """The processes of ``attacks:``: ``attacker_<k>``, each a plain node of the SCADA domain (of the physics
    domain for :data:`~pvq_nodes.core.attacks.PHYSICS_PLANE_KINDS`) with its attack's parameters on the command
    line (docs/security.md, "Attacks")."""
    specs = []
    for k, attack in enumerate(scenario.attacks, 1):
        if attack.kind in COVERT_KINDS:          # no process: the dispatcher's fault layer is the man in the middle
            continue
        name = f"attacker_{k}"
        argv = [exe, "-m", ATTACKER_MODULE, "--ros-args", "-r", f"__node:={name}", "-p", f"attack:={attack.kind}",
                "-p", f"from_s:={float(attack.from_s)!r}", "-p", f"to_s:={float(attack.to_s)!r}",
                "-p", f"bus:={int(attack.bus)}"]
        if attack.breaker:
            argv += ["-p", f"breaker:={attack.breaker}"]
        extra_env = ({"ROS_DOMAIN_ID": str(physics_domain_id(domain))} if attack.kind in PHYSICS_PLANE_KINDS
                     else None)
        specs.append(ProcessSpec(name, tuple(argv), logs_dir / f"{name}.log", dumps_stacks=True,
                                 extra_env=extra_env))
    return tuple(specs)
