"""One scenario run: the params file, every node in its own process in order, the wait for the end, the report.

What :func:`execute` does with a :class:`RunPlan` (see docs/architecture.md for the processes and topics)::

    <out>/params.yaml      node parameters of every node (pvq_nodes.launch.node_params.write_params_file)
    <out>/run.keys.json    the run's own keystore (mode 0600), when the scenario names none and does not turn
                           authentication off (security.authenticate: false)
    <out>/logs/<node>.log  stdout + stderr of each node process
    <out>/bag/             the recorder's MCAP rosbag2 bag
    <out>/summary.json     the numbers (pvq_nodes.report.summary), <out>/summary.txt the same for people
    <out>/*.png            figures like thesis 5.1-5.12 (pvq_nodes.report.plots)

Authentication (docs/architecture.md, "Authenticated commands"): every run gets a fresh random session id
(:func:`~pvq_nodes.core.auth.new_session_id`), given to the dispatcher, every inverter and the feeder solver as
``auth_session`` in the params file (so a restarted node has the same one), and tags are made with the session's
keys: a command recorded in another run fails as forged. A scenario without ``security.keystore`` (and without
``--keys``) runs with a keystore made for exactly its devices in the run folder, ``require_auth`` true.

Start order: the recorder (until it has joined the ROS graph), then the inverters and meters, the feeder
solver and the dispatcher (until they have joined the graph and the recorder subscribes to their topics),
then the scenario clock, which itself waits for ``expected_subscribers`` ``/clock`` subscriptions before time
starts. In ``dispatch.mode: local`` there is no dispatcher. The run ends when the clock exits 0 at
``duration_s``; the others are then stopped with SIGINT (escalating to SIGTERM, SIGKILL), the recorder last so
that its bag holds everything. SIGINT/SIGTERM to the launcher stops the run the same way (exit code 130/143).
Every child is reaped in all cases.

Process faults (``faults.events``, docs/architecture.md "Communication faults"): at each event's sim time the
launcher sends its signal to the node's process group and, ``restart_after_s`` later, starts the same command
again (its log appended, with marker lines); :class:`RunResult.process_events` and ``summary.json``
(``process_events``) record what was done when. A node that ends otherwise during the run:

* any node but the clock (a field device, ``opf_dispatcher``, ``feeder_solver``, ``recorder``): announced at
  once on stderr; the others keep running to the end, then the run fails (exit code 1, the message names it).
  Without the feeder solver the grid's state stops (devices keep their last measured voltage); without the
  recorder the bag ends at its last flush before the death, and the report is made from what it holds;
* ``scenario_clock`` (sim time stops for every node, so the run cannot go on): the run is stopped at once and
  fails naming it.

Every :class:`~.supervisor.ProcessSpec` may carry an ``argv_prefix`` and ``extra_env`` (a network namespace:
``ip netns exec NAME``): see :meth:`RunPlan.with_node_wrapper`.

Test hosts (``faults.network``, docs/multi-host.md): every node named in ``faults.network.hosts`` runs in a
network namespace of its own (:class:`~.netns.TestHosts`; its process is ``ip netns exec pvq-<tag>-<k> python
-m ...``, restarts too), and every process of the run gets :meth:`~.netns.TestHosts.environment` (DDS over
UDPv4, subnet discovery). :func:`execute` refuses such a run when :func:`~.netns.netns_unavailable_reason`
says so (:class:`RunError`), removes what crashed runs left (:func:`~.netns.remove_stale`), creates the hosts
before anything starts, executes ``faults.network.actions`` (link down/up, packet loss) at their sim time,
records each in :attr:`RunResult.network_actions` and ``summary.json`` (``network_actions``,
``network_hosts``), and removes the hosts again in every case (end, failure, SIGINT/SIGTERM).

A launcher-side rclpy node watches the graph during start-up, ``/scenario/progress`` for the progress line and,
when the run has process events or network actions, ``/clock`` to execute them at their sim time. It runs in a
child process of the launcher (:class:`_RemoteGraphWatcher`, log ``logs/launcher_graph_watcher.log``), for two
reasons. The launcher then holds no DDS participant, whose teardown can block for good inside Fast DDS: the
child is killed 5 s after it was asked to end, and the report is written either way. And Fast DDS takes the
network interfaces of a process once, at its first participant: the child, started after the test hosts exist,
reaches their bridge, where a participant of a launcher process that had run before (a second run of
:func:`run_objective`, an experiment's variants) would not.
"""

from __future__ import annotations

import dataclasses
import faulthandler
import json
import os
import re
import select
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence, TextIO

from pvq_nodes.core.fault_events import NetworkAction, ProcessEvent
from pvq_nodes.core.names import NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, NODE_RECORDER, NODE_SCENARIO_CLOCK
from pvq_nodes.core.scenario import DispatchMode, Scenario
from pvq_nodes.ros import topics
from pvq_nodes.ros.dds_profile import use_pvq_profile

from .cpu_latency import CpuLatencyRequest
from .netns import NetnsError, TestHosts, netns_unavailable_reason, remove_stale
from .node_params import node_parameters, write_params_file
from .supervisor import (STACK_DUMP_SIGNAL, STACK_DUMP_WAIT_S, TIME_SLACK_S, EventSchedule, EventScheduleError,
                         ProcessDied, ProcessFaults, ProcessSpec, StartupTimeout, StopRequested, Supervisor,
                         SupervisorError, default_domain_id, describe_returncode, launch_environment)

__all__ = [
    "NetworkActions",
    "RunError",
    "RunPlan",
    "RunResult",
    "TestHostError",
    "OBJECTIVE_SCENARIO",
    "RUN_KEYSTORE_NAME",
    "default_out_dir",
    "dispatch_mode",
    "event_schedule",
    "execute",
    "node_module",
    "plan_run",
    "prepare",
    "process_events",
    "run_objective",
    "run_scenario",
    "survivable_death",
]

#: The scenario whose run is a comparison with and without inverter support (thesis 5.4).
OBJECTIVE_SCENARIO = "objective"

#: The per-run keystore, in the run folder (when the scenario names no keystore).
RUN_KEYSTORE_NAME = "run.keys.json"

#: Parameter of scenario_clock: how many /clock subscriptions to wait for before time starts.
EXPECTED_SUBSCRIBERS_PARAM = "expected_subscribers"

RECORDER_UP_TIMEOUT_S = 30.0
#: The recorder's log line once its bag is open and it searches for topics (recorder_node.py).
RECORDER_UP_LOG = re.compile(r"\[recorder\]: recording .* to ")
NODES_UP_TIMEOUT_S = 90.0
RECORDER_TOPICS_TIMEOUT_S = 20.0
#: The recorder's log line once DDS matched its subscription of a topic (recorder_node.py on_matched).
RECORDER_MATCHED_LOG = re.compile(r"\[recorder\]: matched (\S+): ")
#: The run must end within this many times its expected wall time, plus the margin below.
WATCHDOG_FACTOR = 3.0
WATCHDOG_MARGIN_S = 60.0

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_SIGINT = 130
EXIT_SIGTERM = 143

_MODULES = {
    NODE_RECORDER: "recorder_node",
    NODE_SCENARIO_CLOCK: "scenario_clock_node",
    NODE_FEEDER_SOLVER: "feeder_solver_node",
    NODE_OPF_DISPATCHER: "opf_dispatcher_node",
}
_INVERTER_NAME = re.compile(r"^inverter_bus\d+$")
_METER_NAME = re.compile(r"^meter_bus\d+$")
#: Scheduling niceness of the processes whose timing is the product's: the dispatcher (its cycle latency is what
#: a SCADA controller is judged by) and the clock (its pacing is every node's time). On a 2-core host running a
#: dozen node processes, a dispatch that needs 1-2 ms of CPU took 10-15 ms of wall time at the default priority.
#: Applied when the launcher may (root); otherwise everything runs at the default priority.
PROCESS_NICE = {NODE_OPF_DISPATCHER: -10, NODE_SCENARIO_CLOCK: -5}
#: Environment of single processes over the run's: the dispatcher publishes asynchronously (Fast DDS hands each
#: sample to its own send thread), so that a reader process that holds a shared-memory port while it waits for
#: the CPU cannot stall the dispatch cycle (synchronous writes, the default, took up to 10 ms on a busy host).
#: The samples' source timestamps are still taken at the write, so the inverters' command latency includes the
#: hand-over (benchmarks/RESULTS.md, latency).
PROCESS_ENV = {NODE_OPF_DISPATCHER: {"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"}}
#: Real-time (SCHED_FIFO) priorities of the control path, which each node takes once it is built
#: (launch/realtime.py) and leaves when it stops spinning, before its teardown, where permitted (root or
#: CAP_SYS_NICE; scenario ``processes.realtime``, default on): the dispatcher above the inverters, so that a
#: dispatch runs and its commands are taken up as soon as they are due instead of waiting for the CPU behind the
#: solver, the recorder and the meters (benchmarks/RESULTS.md, latency). Each of them wakes briefly per message;
#: the rest of the run keeps the default policy, and so do group processes (many devices each).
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
                or name in (NODE_OPF_DISPATCHER, NODE_FEEDER_SOLVER, NODE_RECORDER))


def dispatch_mode(scenario: Scenario) -> str:
    """``dispatch.mode`` as a string: ``opf``, ``zero`` or ``local``."""
    return DispatchMode(scenario.dispatch.mode).value


def process_events(scenario: Scenario) -> tuple[ProcessEvent, ...]:
    """The scenario's ``faults.events``, in time order."""
    return tuple(sorted(scenario.events, key=lambda e: float(e.at_s)))


class RunError(Exception):
    """A run could not be prepared (output folder exists, params file not writable, unknown node name, test
    hosts needed but network namespaces unavailable)."""


class TestHostError(SupervisorError):
    """The test hosts of a run could not be made, or a network action failed (the run stops)."""

    __test__ = False  # not a pytest test class despite its name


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


# ----- the plan ---------------------------------------------------------------------------------------------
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
        return [" ".join(spec.command) for spec in self.specs]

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
    if name == NODE_OPF_DISPATCHER:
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

    :raises RunError: a node name without an executable.
    :raises ValueError: a domain id outside 0..232.
    """
    from pvq_nodes.core.auth import new_session_id

    out = Path(out_dir).expanduser().resolve()
    scenario = dataclasses.replace(scenario, security=scenario.security.for_run(out / RUN_KEYSTORE_NAME,
                                                                                new_session_id()))
    domain = default_domain_id() if domain_id is None else int(domain_id)
    env = launch_environment(domain, base_env)
    env.setdefault("ROS_LOG_DIR", str(out / "logs" / "ros"))
    params_path = out / "params.yaml"
    bag_dir = out / "bag"
    logs_dir = out / "logs"
    params = node_parameters(scenario, output_dir=bag_dir)
    local = not scenario.dispatch.runs_dispatcher
    names = sorted((n for n in params if not (local and n == NODE_OPF_DISPATCHER)),  # (node_parameters omits it)
                   key=lambda n: (_start_rank(n), n))
    exe = python or sys.executable
    # grouped field devices (processes.mode grouped): one group_node process per group, one /clock subscription
    # each; a device on a test host of its own (faults.network.hosts) keeps its own process
    hosts = set(scenario.network_faults.hosts)
    devices = [n for n in names if (_INVERTER_NAME.match(n) or _METER_NAME.match(n)) and n not in hosts]
    groups = scenario.processes.groups(devices) if scenario.processes.grouped else []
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
    specs = []
    for name, hosted in processes:
        if hosted:
            argv = [exe, "-m", GROUP_MODULE, "--nodes", ",".join(hosted), "--ros-args", "--params-file",
                    str(params_path)]
        else:
            argv = [exe, "-m", node_module(name), "--ros-args", "-r", f"__node:={name}", "--params-file",
                    str(params_path)]
        if name == NODE_SCENARIO_CLOCK:
            argv += ["-p", f"{EXPECTED_SUBSCRIBERS_PARAM}:={expected}"]
        specs.append(ProcessSpec(name, tuple(argv), logs_dir / f"{name}.log", nodes=hosted,
                                 nice=process_nice(name), extra_env=PROCESS_ENV.get(name),
                                 rt_priority=process_rt_priority(name) if scenario.processes.realtime else 0,
                                 dumps_stacks=True))
    # topics whose publishers start before the clock (in mode local nobody publishes the dispatcher's)
    recorded = [topics.GRID_STATE] + ([] if local else [topics.SUBSTATION_SETPOINT, topics.DISPATCHER_STATUS])
    for plant in scenario.plants:
        recorded += [topics.inverter_telemetry(plant.bus)] + ([] if local else [topics.inverter_command(plant.bus)])
    for load in scenario.loads:
        recorded.append(topics.meter_telemetry(load.bus))
    # test hosts (faults.network.hosts): a namespace for each of them that runs (in mode local the dispatcher
    # does not; its actions are then skipped), and the namespaces' DDS settings for every process
    own_processes = {name for name, hosted in processes if not hosted}
    run_hosts = [host for host in scenario.network_faults.hosts if host in own_processes]
    test_hosts = TestHosts(None, run_hosts) if run_hosts else None
    if test_hosts is not None:
        env = test_hosts.environment(env)
        specs = [dataclasses.replace(spec, argv_prefix=tuple(test_hosts.argv_prefix(spec.name)))
                 if spec.name in run_hosts else spec for spec in specs]
    return RunPlan(scenario=scenario, out_dir=out, params_path=params_path, bag_dir=bag_dir, logs_dir=logs_dir,
                   domain_id=domain, specs=tuple(specs), expected_subscribers=expected,
                   recorder_topics=tuple(recorded), env=env, events=events, test_hosts=test_hosts,
                   network_actions=actions)


def event_schedule(plan: RunPlan) -> EventSchedule:
    """The plan's process events as an :class:`EventSchedule` (checked against the plan's nodes).

    :raises RunError: an event that cannot be executed (the message names ``faults.events[i]``).
    """
    try:
        return EventSchedule(plan.events, nodes=plan.node_names, protected=UNKILLABLE_NODES)
    except EventScheduleError as exc:
        source = plan.scenario.source.name if plan.scenario.source is not None else plan.scenario.name
        raise RunError(f"{source}: {exc}") from None


def prepare(plan: RunPlan) -> None:
    """Create the output folder, the logs folder, the per-run keystore (when the run has one) and the params file.

    :raises RunError: the bag folder exists already (the recorder never overwrites), a file cannot be written,
        or a process event cannot be executed.
    """
    event_schedule(plan)
    if plan.bag_dir.exists():
        raise RunError(f"output folder {plan.out_dir} already holds a bag; choose another --out")
    try:
        plan.logs_dir.mkdir(parents=True, exist_ok=True)
        make_run_keystore(plan)
        write_params_file(plan.scenario, plan.params_path, output_dir=plan.bag_dir)
    except OSError as exc:
        raise RunError(f"cannot write the run folder {plan.out_dir}: {exc}") from None


def make_run_keystore(plan: RunPlan) -> Path | None:
    """Write the per-run keystore of ``plan`` (a fresh key for exactly the run's devices, mode 0600; replacing
    the file a failed start of the same folder may have left: its keys were never used by a finished run);
    None when the run uses the scenario's keystore or none.

    :raises RunError: the keystore cannot be written (the message names the file).
    """
    from pvq_nodes.core.auth import KeystoreError, create_keystore, device_names

    security = plan.scenario.security
    if not (security.enabled and security.per_run) or security.keystore is None:
        return None
    try:
        create_keystore(security.keystore, device_names(p.bus for p in plan.scenario.plants), overwrite=True)
    except KeystoreError as exc:
        raise RunError(f"cannot write the run's keystore: {exc}") from None
    return security.keystore


# ----- the result -------------------------------------------------------------------------------------------
@dataclass
class RunResult:
    """How a run ended.

    :ivar exit_code: 0 success, 1 a node died / the run failed, 130/143 stopped by SIGINT/SIGTERM.
    :ivar message: one line saying why the run failed ('' on success).
    :ivar failed_node: the node that died, if that is why.
    :ivar nodes: exit code of every node (negative = ended by that signal; of its last instance if restarted).
    :ivar summary: the content of summary.json (None if the bag could not be read).
    :ivar process_events: one record per scheduled process event: ``node``, ``signal``, ``at_s`` (scheduled),
        ``executed_at_s`` / ``wall_s`` (sim and wall time, since the launcher started, when the signal was
        sent), ``pid``, ``ended`` (how it ended), ``restarted_at_s`` / ``restart_wall_s``, ``new_pid``,
        ``status`` (``restarted``, ``down``, ``not reached``, ``restart not reached``, ``skipped: ...``).
    :ivar node_deaths: every unscheduled death seen during the run: ``node``, ``how``, ``exit_code``, ``at_s``,
        ``wall_s``, ``pid``, ``tolerated`` (the run went on).
    :ivar network_actions: one record per ``faults.network.actions`` entry (see :class:`NetworkActions`).
    :ivar network_hosts: the test hosts: ``{node: {"namespace", "address"}}`` (empty without test hosts).
    :ivar cpu_latency: the CPU latency limit of ``processes.cpu_latency_us``, as
        :meth:`~pvq_nodes.launch.cpu_latency.CpuLatencyRequest.record` gives it (None: not asked for).
    """

    out_dir: Path
    exit_code: int
    message: str = ""
    failed_node: str | None = None
    nodes: dict[str, int | None] = field(default_factory=dict)
    summary: dict[str, Any] | None = None
    figures: list[Path] = field(default_factory=list)
    wall_time_s: float = 0.0
    series: Any = field(default=None, repr=False)  # the decoded RunSeries (pvq_nodes.report.summary)
    process_events: list[dict[str, Any]] = field(default_factory=list)
    node_deaths: list[dict[str, Any]] = field(default_factory=list)
    network_actions: list[dict[str, Any]] = field(default_factory=list)
    network_hosts: dict[str, dict[str, str]] = field(default_factory=dict)
    cpu_latency: dict[str, Any] | None = None

    @property
    def ok(self) -> bool:
        return self.exit_code == EXIT_OK


# ----- the launcher's own ROS node --------------------------------------------------------------------------
class _WatchedTime:
    """The sim time and progress a graph watcher has seen (shared by the in-process and the child watcher)."""

    def __init__(self) -> None:
        self.progress_s: float | None = None
        self._progress_wall_s = 0.0
        self.first_progress: tuple[float, float] | None = None  # (sim s, monotonic s)
        self.clock_s: float | None = None

    def _book_progress(self, t_s: float, wall_s: float) -> None:
        self.progress_s = t_s
        self._progress_wall_s = wall_s
        if self.first_progress is None:
            self.first_progress = (t_s, wall_s)

    def _book_clock(self, t_s: float) -> None:
        self.clock_s = t_s if self.clock_s is None else max(self.clock_s, t_s)

    @property
    def sim_time_s(self) -> float | None:
        """The latest sim time seen on /clock or /scenario/progress (``None`` before either)."""
        seen = [t for t in (self.clock_s, self.progress_s) if t is not None]
        return max(seen) if seen else None

    def measured_rtf(self) -> float | None:
        """Sim seconds per wall second between the first and the latest progress message (None: too early)."""
        if self.first_progress is None or self.progress_s is None:
            return None
        sim0, wall0 = self.first_progress
        wall = self._progress_wall_s - wall0
        return (self.progress_s - sim0) / wall if wall > 0.5 else None


class _GraphWatcher(_WatchedTime):
    """A hidden rclpy node in a context of its own: graph checks, ``/scenario/progress`` and, with
    ``watch_clock``, ``/clock`` (sim time to the clock step). Not a sim-time node itself."""

    #: At most this many further ready callbacks are taken per :meth:`spin` (``/clock`` comes at 1 / clock_step).
    SPIN_BATCH = 50

    def __init__(self, domain_id: int, *, watch_clock: bool = False) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64

        super().__init__()
        use_pvq_profile()
        self._context = Context()
        rclpy.init(args=[], context=self._context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(f"_pvq_launcher_{os.getpid()}", context=self._context, start_parameter_services=False,
                         enable_rosout=False)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)  # compatible with any publisher
        self.node.create_subscription(Float64, topics.SCENARIO_PROGRESS, self.on_progress, qos)
        self._messages = 0
        if watch_clock:
            from rosgraph_msgs.msg import Clock

            from pvq_nodes.ros.qos import CLOCK_QOS
            self.node.create_subscription(Clock, topics.CLOCK, self.on_clock, CLOCK_QOS)

    def on_progress(self, msg: Any) -> None:
        self._messages += 1
        self._book_progress(float(msg.data), time.monotonic())

    def on_clock(self, msg: Any) -> None:
        self._messages += 1
        self._book_clock(float(msg.clock.sec) + float(msg.clock.nanosec) * 1e-9)

    def spin(self, timeout_s: float) -> None:
        """Take the callbacks that are ready (waiting up to ``timeout_s`` for the first)."""
        self._executor.spin_once(timeout_sec=timeout_s)
        for _ in range(self.SPIN_BATCH):
            before = self._messages
            self._executor.spin_once(timeout_sec=0.0)
            if self._messages == before:
                return

    def node_names(self) -> set[str]:
        return {name for name, _ns in self.node.get_node_names_and_namespaces()}

    def subscribed_topics(self, node_name: str) -> set[str]:
        try:
            return {t for t, _types in self.node.get_subscriber_names_and_types_by_node(node_name, "/")}
        except Exception:  # noqa: BLE001 - the node left the graph between the two calls
            return set()

    def close(self) -> None:
        try:
            self._executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self._context.try_shutdown()


#: Name of the child process of :class:`_RemoteGraphWatcher` in messages, and its log file ``logs/<name>.log``.
GRAPH_WATCHER_NAME = "launcher_graph_watcher"
#: How often the child watcher looks at the ROS graph (node names, the recorder's subscriptions).
GRAPH_POLL_S = 0.1
#: How long the child watcher has to end after its pipe closed before its stacks are asked and it is killed.
GRAPH_WATCHER_CLOSE_S = 5.0


class _RemoteGraphWatcher(_WatchedTime):
    """:class:`_GraphWatcher` in a child process, read through a pipe of JSON lines. Every run watches through
    one, so that the launcher itself holds no DDS participant: a participant's teardown can block for good
    inside Fast DDS (seen in node processes, see ``node_main.TEARDOWN_LIMIT_S``), and the child's is bounded
    by :meth:`close`'s SIGKILL. It is also a fresh interpreter whose participant is its first, made after the
    test hosts exist, so it reaches their bridge.

    Same interface as :class:`_GraphWatcher` as far as the run uses it; :meth:`subscribed_topics` knows the
    nodes named in ``subscriptions_of`` only. The child ends when its stdin closes (:meth:`close`, or the
    launcher's death) and ignores SIGINT (it is in a process group of its own anyway).
    """

    def __init__(self, domain_id: int, *, watch_clock: bool, env: Mapping[str, str], log_path: Path,
                 subscriptions_of: Sequence[str] = (NODE_RECORDER,), python: str | None = None) -> None:
        super().__init__()
        code = (f"import sys; from pvq_nodes.launch.runner import graph_watcher_main; "
                f"sys.exit(graph_watcher_main({int(domain_id)}, {bool(watch_clock)}, {list(subscriptions_of)!r}))")
        self._log_path = Path(log_path)
        self._log_path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with open(self._log_path, "ab") as log:
                self._proc = subprocess.Popen([python or sys.executable, "-c", code], stdin=subprocess.PIPE,
                                              stdout=subprocess.PIPE, stderr=log, env=dict(env), process_group=0,
                                              close_fds=True)
        except OSError as exc:
            raise TestHostError(f"cannot start the launcher's graph watcher ({self._log_path}): {exc}") from None
        self._lock = threading.Lock()
        self._news = threading.Event()
        self._nodes: set[str] = set()
        self._subscriptions: dict[str, set[str]] = {}
        self._closing = False
        self._reader = threading.Thread(target=self._read, name="pvq-graph-watcher", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self._proc.stdout is not None
        for raw in self._proc.stdout:
            try:
                update = json.loads(raw)
            except ValueError:
                continue
            with self._lock:
                if "clock" in update:
                    self._book_clock(float(update["clock"]))
                if "progress" in update:
                    self._book_progress(float(update["progress"]), float(update["progress_wall_s"]))
                if "nodes" in update:
                    self._nodes = set(update["nodes"])
                if "subscriptions" in update:
                    self._subscriptions = {k: set(v) for k, v in update["subscriptions"].items()}
            self._news.set()
        self._news.set()

    def spin(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for news from the child.

        :raises ProcessDied: the child has ended (its log's last lines are quoted).
        """
        self._news.wait(timeout_s)
        self._news.clear()
        code = self._proc.poll()
        if code is not None and not self._closing:
            try:
                tail = [ln for ln in self._log_path.read_text(errors="replace").splitlines() if ln.strip()][-8:]
            except OSError:
                tail = []
            raise ProcessDied(GRAPH_WATCHER_NAME, code, tail)

    def node_names(self) -> set[str]:
        with self._lock:
            return set(self._nodes)

    def subscribed_topics(self, node_name: str) -> set[str]:
        with self._lock:
            return set(self._subscriptions.get(node_name, ()))

    def close(self) -> None:
        """End the child (stdin closed; SIGKILL after 5 s) and reap it."""
        self._closing = True
        try:
            if self._proc.stdin is not None:
                self._proc.stdin.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout=GRAPH_WATCHER_CLOSE_S)
        except subprocess.TimeoutExpired:  # its DDS teardown hangs: its stacks to its log, then SIGKILL
            try:
                with open(self._log_path, "ab") as log:
                    log.write(f"---- pvq run: the graph watcher did not end {GRAPH_WATCHER_CLOSE_S:g} s after "
                              f"its pipe closed; its threads follow, then SIGKILL ----\n".encode())
                self._proc.send_signal(STACK_DUMP_SIGNAL)
                self._proc.wait(timeout=STACK_DUMP_WAIT_S)
            except (OSError, subprocess.TimeoutExpired):
                pass
            self._proc.kill()
            self._proc.wait(timeout=30.0)
        self._reader.join(timeout=5.0)


def graph_watcher_main(domain_id: int, watch_clock: bool, subscriptions_of: Sequence[str]) -> int:
    """The child of :class:`_RemoteGraphWatcher`: a :class:`_GraphWatcher`, its news as JSON lines on stdout
    (``clock``; ``progress`` with ``progress_wall_s``, the monotonic time it arrived, a clock shared by the
    processes of one machine; ``nodes``; ``subscriptions``), each only when it changed; ends at EOF on stdin."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    faulthandler.register(STACK_DUMP_SIGNAL, file=sys.stderr, all_threads=True)  # asked by close() if it hangs
    watcher = _GraphWatcher(domain_id, watch_clock=watch_clock)
    sent: dict[str, Any] = {}
    next_graph_s = 0.0
    try:
        while True:
            watcher.spin(0.01)
            news: dict[str, Any] = {}
            if watcher.clock_s is not None and watcher.clock_s != sent.get("clock"):
                news["clock"] = watcher.clock_s
            if watcher.progress_s is not None and watcher.progress_s != sent.get("progress"):
                news["progress"], news["progress_wall_s"] = watcher.progress_s, watcher._progress_wall_s
            if time.monotonic() >= next_graph_s:
                next_graph_s = time.monotonic() + GRAPH_POLL_S
                nodes = sorted(watcher.node_names())
                if nodes != sent.get("nodes"):
                    news["nodes"] = nodes
                subscriptions = {name: sorted(watcher.subscribed_topics(name)) for name in subscriptions_of}
                if subscriptions != sent.get("subscriptions"):
                    news["subscriptions"] = subscriptions
            if news:
                sent.update(news)
                sys.stdout.write(json.dumps(news) + "\n")
                sys.stdout.flush()
            readable, _, _ = select.select([sys.stdin], [], [], 0.0)
            if readable and not os.read(sys.stdin.fileno(), 4096):
                return 0  # EOF: the launcher closed the pipe or ended
    except BrokenPipeError:
        return 0
    finally:
        watcher.close()


# ----- network actions at sim time --------------------------------------------------------------------------
class NetworkActions:
    """Executes ``faults.network.actions`` on the run's :class:`~.netns.TestHosts` at their sim time.

    :attr:`records` holds one JSON-ready record per action: ``index`` (in ``faults.network.actions``, sorted by
    time), ``at_s``, ``host``, ``link``, ``loss_pct`` (as scheduled), ``status`` (``done``, ``not reached``,
    ``skipped: ...`` for a host that does not run, ``failed: ...``), ``executed_at_s`` (the sim time the
    launcher had seen when it executed it) and ``wall_s`` (wall seconds since the launcher started).

    :param log: ``log(node, line)`` appends a marker line to a node's log.
    """

    def __init__(self, hosts: TestHosts, actions: Sequence[NetworkAction], *,
                 log: Callable[[str, str], None] = lambda _node, _line: None,
                 t0_monotonic_s: float | None = None) -> None:
        self._hosts = hosts
        self._actions = tuple(actions)
        self._log = log
        self._t0 = time.monotonic() if t0_monotonic_s is None else t0_monotonic_s
        self.records: list[dict[str, Any]] = []
        self._pending: list[int] = []
        for index, action in enumerate(self._actions):
            runs = action.host in hosts.hosts
            self.records.append({
                "index": index, "at_s": float(action.at_s), "host": action.host, "link": action.link,
                "loss_pct": None if action.loss_pct is None else float(action.loss_pct),
                "status": "not reached" if runs else f"skipped: {action.host} does not run in this run",
                "executed_at_s": None, "wall_s": None})
            if runs:
                self._pending.append(index)

    @staticmethod
    def describe(action: NetworkAction) -> str:
        """``link down``, ``loss 30 %``, ``link up, loss 0 %``."""
        parts = [f"link {action.link}"] if action.link is not None else []
        parts += [f"loss {action.loss_pct:g} %"] if action.loss_pct is not None else []
        return ", ".join(parts)

    def step(self, now_s: float | None) -> None:
        """Execute every action due at ``now_s`` (sim seconds; ``None``: time not known yet), in time order.

        :raises TestHostError: an ``ip``/``nft`` command failed (the record says ``failed: ...``).
        """
        if now_s is None:
            return
        while self._pending and self._actions[self._pending[0]].at_s <= now_s + TIME_SLACK_S:
            index = self._pending.pop(0)
            self._execute(index, now_s)

    def _execute(self, index: int, now_s: float) -> None:
        action, record = self._actions[index], self.records[index]
        record.update(executed_at_s=round(now_s, 6), wall_s=round(time.monotonic() - self._t0, 3))
        try:
            if action.link is not None:
                self._hosts.set_link(action.host, action.link == "up")
            if action.loss_pct is not None:
                self._hosts.set_loss(action.host, action.loss_pct)
        except (NetnsError, ValueError, KeyError) as exc:
            record["status"] = f"failed: {exc}"
            raise TestHostError(f"faults.network.actions[{index}] ({action.host}: {self.describe(action)} at "
                                f"{action.at_s:g} s) failed: {exc}") from None
        record["status"] = "done"
        self._log(action.host, f"---- pvq run: {self.describe(action)} on this test host at t = {now_s:.3f} s sim "
                               f"(faults.network.actions[{index}]) ----")

    def finish(self) -> list[dict[str, Any]]:
        """The records at the end of the run."""
        return [dict(record) for record in self.records]


class _Progress:
    """The progress line on stderr: rewritten in place on a terminal, one line per quarter otherwise."""

    def __init__(self, stream: TextIO | None, duration_s: float, rtf: float) -> None:
        self._stream = stream
        self._duration_s = duration_s
        self._rtf = rtf
        self._tty = bool(stream is not None and hasattr(stream, "isatty") and stream.isatty())
        self._last_print = 0.0
        self._quarter = 0
        self._shown = False

    def line(self, t_s: float, rtf: float | None) -> str:
        return f"  t = {t_s:.2f} / {self._duration_s:.2f} s sim  (rtf {self._rtf if rtf is None else rtf:.2f})"

    def update(self, t_s: float | None, rtf: float | None, *, force: bool = False) -> None:
        if self._stream is None or t_s is None:
            return
        if self._tty:
            now = time.monotonic()
            if force or now - self._last_print >= 0.1:
                self._stream.write("\r" + self.line(t_s, rtf))
                self._stream.flush()
                self._last_print = now
                self._shown = True
        else:
            quarter = int(4 * t_s / self._duration_s + 1e-9) if self._duration_s > 0 else 0
            if quarter > self._quarter:
                self._quarter = quarter
                self._stream.write(self.line(t_s, rtf) + "\n")
                self._stream.flush()

    def finish(self) -> None:
        if self._stream is not None and self._tty and self._shown:
            self._stream.write("\n")
            self._stream.flush()
            self._shown = False


# ----- running ----------------------------------------------------------------------------------------------
def _say(stream: TextIO | None, text: str) -> None:
    if stream is not None:
        stream.write(text + "\n")
        stream.flush()


def execute(plan: RunPlan, *, plots: bool = True, stream: TextIO | None = sys.stderr,
            interrupt_timeout_s: float = 10.0, terminate_timeout_s: float = 5.0,
            on_tick: Callable[[Supervisor, float | None], None] | None = None) -> RunResult:
    """Run ``plan`` to its end and write the report. Never leaves a process running.

    :param stream: where the progress line and notes go (``None`` = quiet).
    :param on_tick: called about every 50 ms during the run with the supervisor and the last sim time seen
        (for tests and tools that act on the running processes).
    :raises RunError: the run folder cannot be prepared, a process event cannot be executed, or the run has
        test hosts and network namespaces cannot be made here (nothing was started).
    """
    hosts = plan.test_hosts
    if hosts is not None:
        reason = netns_unavailable_reason()
        if reason is not None:
            source = plan.scenario.source.name if plan.scenario.source is not None else plan.scenario.name
            raise RunError(f"{source}: faults.network.hosts ({', '.join(hosts.hosts)}) need network namespaces, "
                           f"which cannot be made here: {reason}")
    prepare(plan)
    schedule = event_schedule(plan)
    scenario = plan.scenario
    t_wall0 = time.monotonic()
    supervisor = Supervisor(env=plan.env, interrupt_timeout_s=interrupt_timeout_s,
                            terminate_timeout_s=terminate_timeout_s)
    if threading.current_thread() is threading.main_thread():
        supervisor.install_signal_handlers()
    progress = _Progress(stream, scenario.duration_s, scenario.real_time_factor)
    faults = ProcessFaults(supervisor, schedule, tolerate=survivable_death, ignore=(NODE_SCENARIO_CLOCK,),
                           say=lambda text: (progress.finish(), _say(stream, text)), t0_monotonic_s=t_wall0)
    network = None if hosts is None else NetworkActions(hosts, plan.network_actions, log=supervisor.append_to_log,
                                                        t0_monotonic_s=t_wall0)
    exit_code, message, failed_node = EXIT_OK, "", None
    watcher: _RemoteGraphWatcher | None = None
    _say(stream, f"pvq run: {scenario.name} -> {plan.out_dir}  (ROS_DOMAIN_ID={plan.domain_id}; "
                 f"e.g. ROS_DOMAIN_ID={plan.domain_id} pvq topic echo /grid/state)")
    from pvq_nodes.report.summary import security_text
    _say(stream, f"pvq run: authentication {security_text(scenario.security.record())}")
    cpu_latency = None
    if scenario.processes.cpu_latency_us is not None:
        cpu_latency = CpuLatencyRequest(scenario.processes.cpu_latency_us).open()
        _say(stream, f"pvq run: CPU latency limit (processes.cpu_latency_us) {cpu_latency.note}")
    try:
        if hosts is not None:
            _open_test_hosts(plan, hosts, stream)
            supervisor.raise_if_stop_requested()
        watcher = _RemoteGraphWatcher(plan.domain_id, watch_clock=plan.watches_clock, env=plan.env,
                                      log_path=plan.logs_dir / f"{GRAPH_WATCHER_NAME}.log")
        _run_processes(plan, supervisor, watcher, progress, stream, on_tick, faults, network)
        if faults.tolerated_deaths:
            exit_code, message, failed_node = EXIT_FAILED, _deaths_message(faults.tolerated_deaths), \
                faults.tolerated_deaths[0]["node"]
    except ProcessDied as exc:
        exit_code, message, failed_node = EXIT_FAILED, f"pvq run: {exc}", exc.name
    except StopRequested as exc:
        exit_code = EXIT_SIGTERM if exc.signum == signal.SIGTERM else EXIT_SIGINT
        message = f"pvq run: interrupted ({signal.Signals(exc.signum).name}); stopping the nodes"
    except (StartupTimeout, TestHostError) as exc:
        exit_code, message = EXIT_FAILED, f"pvq run: {exc}"
    finally:
        progress.finish()
        if message:
            _say(stream, message)
        try:
            try:
                codes = supervisor.stop_all(last=(NODE_RECORDER,))
            finally:
                supervisor.close()
                if watcher is not None:
                    watcher.close()
        finally:
            if cpu_latency is not None:
                cpu_latency.close()
            if hosts is not None:
                note = _close_test_hosts(hosts)
                if note:
                    _say(stream, note)
                    if exit_code == EXIT_OK:
                        exit_code, message = EXIT_FAILED, note
    nodes = {name: codes.get(name) for name in plan.node_names if name in codes}
    result = RunResult(out_dir=plan.out_dir, exit_code=exit_code, message=message, failed_node=failed_node,
                       nodes=nodes, wall_time_s=time.monotonic() - t_wall0, process_events=faults.finish(),
                       node_deaths=[dict(d) for d in faults.deaths],
                       network_actions=network.finish() if network is not None else [],
                       network_hosts=_host_table(hosts) if hosts is not None else {},
                       cpu_latency=cpu_latency.record() if cpu_latency is not None else None)
    # nodes whose end was seen during the run are reported already (a death, a scheduled kill)
    seen = {d["node"] for d in faults.deaths} | {r["node"] for r in result.process_events
                                                 if r["ended"] is not None and r["status"] != "restarted"}
    late = {n: c for n, c in nodes.items() if c not in (0, None) and n != failed_node and n not in seen}
    if late and exit_code == EXIT_OK:
        _say(stream, "pvq run: warning: nodes ended with an error while stopping: "
                     + ", ".join(f"{n} ({describe_returncode(c)})" for n, c in late.items()))
    _report(plan, result, plots=plots, stream=stream)
    return result


def _open_test_hosts(plan: RunPlan, hosts: TestHosts, stream: TextIO | None) -> None:
    """Remove what crashed runs left, create the run's test hosts and mark each host's log with its address.

    :raises TestHostError: an ``ip`` command failed (whatever was made is removed by ``hosts.close()``).
    """
    try:
        remove_stale()
    except NetnsError as exc:  # another run's leftovers do not stop this run
        _say(stream, f"pvq run: warning: {exc}")
    try:
        hosts.open()
    except NetnsError as exc:
        raise TestHostError(f"cannot make the test hosts: {exc}") from None
    table = _host_table(hosts)
    _say(stream, f"pvq run: test hosts on bridge {hosts.bridge} {hosts.address()}/{hosts.subnet.prefixlen}: "
                 + ", ".join(f"{node} {info['address']} ({info['namespace']})" for node, info in table.items()))
    for spec in plan.specs:
        if spec.name in table:
            info = table[spec.name]
            with open(spec.log_path, "ab") as log:
                log.write(f"---- pvq run: test host: network namespace {info['namespace']}, address "
                          f"{info['address']}/{hosts.subnet.prefixlen}, bridge {hosts.address()} ----\n".encode())


def _close_test_hosts(hosts: TestHosts) -> str:
    """Remove the test hosts; '' when nothing is left, else the one-line failure."""
    try:
        hosts.close()
        left = hosts.remaining()
    except NetnsError as exc:
        return f"pvq run: {exc}"
    return f"pvq run: test hosts not removed: {', '.join(left)}" if left else ""


def _host_table(hosts: TestHosts) -> dict[str, dict[str, str]]:
    """``{node: {"namespace", "address"}}`` of open test hosts ({} before they are open)."""
    if hosts.subnet is None:
        return {}
    return {node: {"namespace": hosts.namespace(node), "address": hosts.address(node)} for node in hosts.hosts}


def _deaths_message(deaths: list[dict[str, Any]]) -> str:
    """The failure line of a run that went on after field devices or the dispatcher died."""
    def one(death: dict[str, Any]) -> str:
        when = "" if death["at_s"] is None else f" at t = {death['at_s']:.2f} s sim"
        return f"{death['node']} died during the run ({death['how']}{when})"
    if len(deaths) == 1:
        return f"pvq run: node {one(deaths[0])}; the run went on to its end without it"
    return "pvq run: nodes " + "; ".join(one(d) for d in deaths) + "; the run went on to its end without them"


def _run_processes(plan: RunPlan, supervisor: Supervisor, watcher: _RemoteGraphWatcher,
                   progress: _Progress, stream: TextIO | None,
                   on_tick: Callable[[Supervisor, float | None], None] | None, faults: ProcessFaults,
                   network: NetworkActions | None = None) -> None:
    specs = {spec.name: spec for spec in plan.specs}
    recorder = supervisor.start(specs[NODE_RECORDER])
    supervisor.wait_until(lambda: bool(RECORDER_UP_LOG.search(recorder.log_text()))
                          or NODE_RECORDER in watcher.node_names(), RECORDER_UP_TIMEOUT_S,
                          "the recorder to start (its log line or its node in the ROS graph)", between=watcher.spin)
    middle = [name for name in plan.node_names if name not in (NODE_RECORDER, NODE_SCENARIO_CLOCK)]
    for name in middle:
        supervisor.start(specs[name])
    middle_nodes = [node for name in middle for node in specs[name].ros_nodes]

    def joined() -> bool:
        return set(middle_nodes) <= watcher.node_names()

    supervisor.wait_until(joined, NODES_UP_TIMEOUT_S,
                          "the nodes to join the ROS graph (" + ", ".join(middle_nodes) + ")", between=watcher.spin)
    wanted = set(plan.recorder_topics)

    def matched() -> set[str]:
        """Topics whose recorder subscription DDS has matched to a publisher (the recorder's log lines): a
        subscription in the graph is not enough, a volatile message published before the match is lost."""
        return set(RECORDER_MATCHED_LOG.findall(recorder.log_text()))

    try:
        supervisor.wait_until(lambda: wanted <= watcher.subscribed_topics(NODE_RECORDER) and wanted <= matched(),
                              RECORDER_TOPICS_TIMEOUT_S, "the recorder to be matched on every topic",
                              between=watcher.spin)
    except StartupTimeout:
        missing = sorted(wanted - (watcher.subscribed_topics(NODE_RECORDER) & matched()))
        _say(stream, f"pvq run: warning: the recorder does not record {', '.join(missing)} yet; starting anyway")
    supervisor.start(specs[NODE_SCENARIO_CLOCK])
    clock = supervisor.process(NODE_SCENARIO_CLOCK)
    deadline = time.monotonic() + WATCHDOG_FACTOR * plan.scenario.wall_time_s + WATCHDOG_MARGIN_S
    while True:
        watcher.spin(0.05)
        now_s = watcher.sim_time_s
        progress.update(watcher.progress_s, watcher.measured_rtf())
        faults.step(now_s)  # scheduled kills and restarts; raises ProcessDied for a death the run cannot survive
        if network is not None:
            network.step(now_s)  # link down/up and packet loss on the test hosts
        if on_tick is not None:
            on_tick(supervisor, now_s)
        supervisor.raise_if_stop_requested()
        code = clock.returncode
        if code is not None:
            if code != 0:
                raise ProcessDied(NODE_SCENARIO_CLOCK, code, clock.log_tail())
            faults.check_deaths(watcher.sim_time_s)
            progress.update(plan.scenario.duration_s, watcher.measured_rtf(), force=True)
            return
        if time.monotonic() > deadline:
            raise StartupTimeout(f"the run did not end: the scenario clock still runs "
                                 f"{WATCHDOG_FACTOR:g} x {plan.scenario.wall_time_s:.1f} s + {WATCHDOG_MARGIN_S:g} s "
                                 f"after it started (last sim time {watcher.progress_s})")


def _result_text(result: RunResult) -> str:
    if result.exit_code == EXIT_OK:
        return "ok"
    return result.message.removeprefix("pvq run: ") or f"failed (exit code {result.exit_code})"


def _report(plan: RunPlan, result: RunResult, *, plots: bool, stream: TextIO | None) -> None:
    """Read the bag, write summary.json / summary.txt and the figures; a bag problem fails the run."""
    from pvq_nodes.report import load_series, summarize, write_summary
    from pvq_nodes.ros.bag import BagError

    scenario = plan.scenario
    try:
        series = load_series(plan.bag_dir)
    except (BagError, ValueError) as exc:
        note = f"pvq run: cannot read the bag {plan.bag_dir}: {exc}"
        _say(stream, note)
        if result.exit_code == EXIT_OK:
            result.exit_code, result.message = EXIT_FAILED, note
        return
    substation = scenario.case.slack_bus.number
    result.summary = summarize(
        series, scenario=scenario.name, network=scenario.network, duration_s=scenario.duration_s,
        rtf=scenario.real_time_factor, nodes=result.nodes, substation_bus=substation,
        extra={"result": _result_text(result), "exit_code": result.exit_code, "dispatch_enabled":
               scenario.dispatch.enabled, "dispatch_mode": dispatch_mode(scenario), "domain_id": plan.domain_id,
               "wall_time_s": round(result.wall_time_s, 3), "out_dir": str(plan.out_dir),
               "process_events": result.process_events, "node_deaths": result.node_deaths,
               "cpu_latency": result.cpu_latency, "security": scenario.security.record(),
               **({"network_hosts": result.network_hosts, "network_actions": result.network_actions}
                  if plan.test_hosts is not None else {})})
    write_summary(result.summary, plan.out_dir)
    if plots:
        from pvq_nodes.report.plots import plot_run
        result.figures = plot_run(series, plan.out_dir, title=scenario.name, duration_s=scenario.duration_s,
                                  substation_bus=substation)
    result.series = series


def run_scenario(scenario: Scenario, out_dir: str | Path, *, domain_id: int | None = None, plots: bool = True,
                 stream: TextIO | None = sys.stderr, **kw: Any) -> RunResult:
    """Plan and :func:`execute` one run of ``scenario`` into ``out_dir``."""
    return execute(plan_run(scenario, out_dir, domain_id=domain_id), plots=plots, stream=stream, **kw)


def _with_dispatch(scenario: Scenario, *, enabled: bool) -> Scenario:
    """``scenario`` with the OPF dispatcher on (mode ``opf``) or sending Qcmd 0 (mode ``zero``)."""
    mode = DispatchMode.OPF if enabled else DispatchMode.ZERO
    return dataclasses.replace(scenario, dispatch=dataclasses.replace(scenario.dispatch, enabled=enabled, mode=mode))


def run_objective(scenario: Scenario, out_dir: str | Path, *, domain_id: int | None = None, plots: bool = True,
                  stream: TextIO | None = sys.stderr, **kw: Any) -> RunResult:
    """Thesis 5.4: run ``scenario`` with dispatch enabled and disabled (``<out>/with_support``,
    ``<out>/without_support``) and write the comparison to ``<out>/summary.json``.

    The top-level summary is the with-support run's, plus ``utility_q_mvar_with_support``,
    ``utility_q_mvar_without_support`` (mean substation Q over the second half of each run) and
    ``utility_q_mvar_difference`` (without - with). The first failing run ends it (its result is returned).
    """
    from pvq_nodes.report import objective_comparison, write_summary

    out = Path(out_dir).expanduser().resolve()
    with_support = _with_dispatch(scenario, enabled=True)
    without_support = _with_dispatch(scenario, enabled=False)
    domain = default_domain_id() if domain_id is None else domain_id
    results = {}
    for key, variant in (("without_support", without_support), ("with_support", with_support)):
        _say(stream, f"pvq run: {scenario.name}, {key.replace('_', ' ')}")
        result = run_scenario(variant, out / key, domain_id=domain, plots=plots, stream=stream, **kw)
        results[key] = result
        if not result.ok:
            return result
    with_r, without_r = results["with_support"], results["without_support"]
    if with_r.summary is None or without_r.summary is None:  # pragma: no cover - a bag problem fails the run
        return with_r if with_r.summary is None else without_r
    summary = dict(with_r.summary)
    summary.update(objective_comparison(with_r.summary, without_r.summary))
    summary["runs"] = {"with_support": str(out / "with_support"), "without_support": str(out / "without_support")}
    summary["nodes_without_support"] = dict(without_r.nodes)
    summary["out_dir"] = str(out)
    summary["wall_time_s"] = round(with_r.wall_time_s + without_r.wall_time_s, 3)
    write_summary(summary, out)
    figures: list[Path] = []
    if plots:
        from pvq_nodes.report.plots import plot_objective
        figures.append(plot_objective(with_r.series, without_r.series, out, duration_s=scenario.duration_s, substation_bus=summary.get("substation_bus")))
    return RunResult(out_dir=out, exit_code=EXIT_OK, nodes=with_r.nodes, summary=summary, figures=figures,
                     wall_time_s=summary["wall_time_s"])
