"""One scenario run, executed: the processes started in order, watched to the end, stopped, and the report.

:func:`execute` runs a :class:`~.plan.RunPlan` and never leaves a process running; :func:`run_scenario` plans
and executes; :func:`run_objective` runs a scenario with and without inverter support (docs/launcher.md,
"A run").
"""

from __future__ import annotations

import dataclasses
import re
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

from pvq_nodes.core.lockstep import SETTLE_LIMIT_S
from pvq_nodes.core.names import (NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, NODE_RECORDER, NODE_SCENARIO_CLOCK,
                                  inverter_node_name, meter_node_name)
from pvq_nodes.core.scenario import DispatchMode, Scenario
from pvq_nodes.process.contract import physics_domain_id
from pvq_nodes.process.shm import remove_dead_segments
from pvq_nodes.report.realtime_health import RESULT_DEGRADED, RESULT_OK
from pvq_nodes.ros.topics import GRID_STATE, inverter_telemetry, meter_telemetry, on_physics_plane

from .cpu_latency import CpuLatencyRequest
from .domain_lease import DomainBusy, DomainLease, claim
from .external_controller import wait_for_controller, write_contract
from .graph_watcher import GRAPH_WATCHER_NAME, RemoteGraphWatcher
from .netns import netns_unavailable_reason
from .network_actions import NetworkActions, TestHostError, close_test_hosts, host_table, open_test_hosts
from .plan import RunError, RunPlan, dispatch_mode, event_schedule, plan_run, survivable_death
from .process_faults import ProcessFaults
from .session import prepare
from .supervisor import (ProcessDied, StartupTimeout, StopRequested, Supervisor, default_domain_id,
                         describe_returncode)

__all__ = [
    "OBJECTIVE_SCENARIO",
    "RunResult",
    "execute",
    "run_objective",
    "run_scenario",
]

#: The scenario whose run is a comparison with and without inverter support (thesis 5.4).
OBJECTIVE_SCENARIO = "objective"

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

#: A lock-step run takes as long as the CPUs need, so its watchdog judges progress instead: it fails a run whose
#: /scenario/progress has not advanced for this long (wall s); before t = 0 it gives the clock's settling
#: (core.lockstep.SETTLE_LIMIT_S, after which the clock fails the run itself) this long on top.
LOCKSTEP_STALL_LIMIT_S = 60.0

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_SIGINT = 130
EXIT_SIGTERM = 143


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
    :ivar degraded_reasons: why a run that ended well did not keep up with real time, or (lockstep) lost
        samples (empty: it did not; else the summary's ``result`` is ``degraded``; docs/realtime-health.md).
        The exit code stays 0.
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
    degraded_reasons: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.exit_code == EXIT_OK

    @property
    def degraded(self) -> bool:
        """True for a run that ended well but fell behind real time (see ``degraded_reasons``)."""
        return self.ok and bool(self.degraded_reasons)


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
        self._started: float | None = None      # wall time of the first sim time seen

    def line(self, t_s: float, rtf: float | None, wall_s: float | None = None) -> str:
        """``t = 0.50 / 2.00 s sim  (rtf 0.85, 3.1 s wall, about 9 s to go)``: the sim time reached, the pace, the
        wall time since the clock started and the time left at the pace so far."""
        text = f"  t = {t_s:.2f} / {self._duration_s:.2f} s sim  (rtf {self._rtf if rtf is None else rtf:.2f}"
        if wall_s is None:
            if self._started is None:
                self._started = time.monotonic()
            wall_s = time.monotonic() - self._started
        text += f", {_duration_text(wall_s)} wall"
        if 0.05 * self._duration_s <= t_s < self._duration_s and wall_s >= 1.0:     # a pace worth projecting
            text += f", about {_duration_text(wall_s * (self._duration_s - t_s) / t_s)} to go"
        return text + ")"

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


def _duration_text(seconds: float) -> str:
    """``4.2 s``, ``12 min``, ``1.5 h``."""
    if seconds < 60.0:
        return f"{seconds:.1f} s" if seconds < 10.0 else f"{seconds:.0f} s"
    if seconds < 5400.0:
        return f"{seconds / 60.0:.0f} min"
    return f"{seconds / 3600.0:.1f} h"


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
    :raises RunError: the run folder cannot be prepared, a process event cannot be executed, another run on
        this host leases the run's domain ids, or the run has test hosts and network namespaces cannot be made
        here (nothing was started).
    """
    hosts = plan.test_hosts
    if hosts is not None:
        reason = netns_unavailable_reason()
        if reason is not None:
            source = plan.scenario.source.name if plan.scenario.source is not None else plan.scenario.name
            raise RunError(f"{source}: faults.network.hosts ({', '.join(hosts.hosts)}) need network namespaces, "
                           f"which cannot be made here: {reason}")
    lease = _lease_domains(plan)
    try:
        return _execute(plan, lease, plots=plots, stream=stream, interrupt_timeout_s=interrupt_timeout_s,
                        terminate_timeout_s=terminate_timeout_s, on_tick=on_tick)
    finally:
        lease.close()


def _lease_domains(plan: RunPlan) -> DomainLease:
    """The run's leases on its SCADA and physics domains (docs/launcher.md, "Domain leases").

    :raises RunError: another run on this host holds one, or a lease cannot be made (nothing was started)."""
    domains = (plan.domain_id, physics_domain_id(plan.domain_id))
    try:
        return claim(domains)
    except DomainBusy as exc:
        plane = "SCADA" if exc.domain_id == plan.domain_id else "physics"
        raise RunError(f"{exc}: it is this run's {plane} domain (ROS_DOMAIN_ID={plan.domain_id}, physics plane "
                       f"{domains[1]}); give another --domain-id, or leave it out to have a free one "
                       f"chosen") from None
    except OSError as exc:
        raise RunError(f"cannot lease ROS domain ids {domains[0]} and {domains[1]} for the run "
                       f"(docs/launcher.md, \"Domain leases\"): {exc}") from None


def _execute(plan: RunPlan, lease: DomainLease, *, plots: bool, stream: TextIO | None, interrupt_timeout_s: float,
             terminate_timeout_s: float, on_tick: Callable[[Supervisor, float | None], None] | None) -> RunResult:
    hosts = plan.test_hosts
    prepare(plan)
    remove_dead_segments()     # shared-memory files of earlier processes, which leave without DDS teardown
    schedule = event_schedule(plan)
    scenario = plan.scenario
    t_wall0 = time.monotonic()
    supervisor = Supervisor(env=plan.env, interrupt_timeout_s=interrupt_timeout_s,
                            terminate_timeout_s=terminate_timeout_s, pass_fds=lease.fds())
    if threading.current_thread() is threading.main_thread():
        supervisor.install_signal_handlers()
    progress = _Progress(stream, scenario.duration_s, scenario.real_time_factor)
    faults = ProcessFaults(supervisor, schedule, tolerate=survivable_death, ignore=(NODE_SCENARIO_CLOCK,),
                           say=lambda text: (progress.finish(), _say(stream, text)), t0_monotonic_s=t_wall0)
    network = None if hosts is None else NetworkActions(hosts, plan.network_actions, log=supervisor.append_to_log,
                                                        t0_monotonic_s=t_wall0)
    exit_code, message, failed_node = EXIT_OK, "", None
    watcher: RemoteGraphWatcher | None = None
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
            open_test_hosts(plan, hosts, lambda text: _say(stream, text))
            supervisor.raise_if_stop_requested()
        external = scenario.dispatch.external
        if external:
            path = write_contract(scenario, plan.domain_id, plan.out_dir)
            _say(stream, f"pvq run: dispatch external: waiting up to {scenario.dispatch.wait_for_controller_s:g} s "
                         f"for controller {external!r}; its contract: {path}")
        watcher = RemoteGraphWatcher(plan.domain_id, watch_clock=plan.watches_clock, env=plan.env,
                                      log_path=plan.logs_dir / f"{GRAPH_WATCHER_NAME}.log",
                                      publications_of=(external,) if external else ())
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
                _say(stream, "pvq run: stopping the processes (the recorder last, closing the bag)")
                codes = supervisor.stop_all(last=(NODE_RECORDER,))
            finally:
                supervisor.close()
                if watcher is not None:
                    watcher.close()
                remove_dead_segments()
        finally:
            if cpu_latency is not None:
                cpu_latency.close()
            if hosts is not None:
                note = close_test_hosts(hosts)
                if note:
                    _say(stream, note)
                    if exit_code == EXIT_OK:
                        exit_code, message = EXIT_FAILED, note
    nodes = {name: codes.get(name) for name in plan.node_names if name in codes}
    result = RunResult(out_dir=plan.out_dir, exit_code=exit_code, message=message, failed_node=failed_node,
                       nodes=nodes, wall_time_s=time.monotonic() - t_wall0, process_events=faults.finish(),
                       node_deaths=[dict(d) for d in faults.deaths],
                       network_actions=network.finish() if network is not None else [],
                       network_hosts=host_table(hosts) if hosts is not None else {},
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


def _deaths_message(deaths: list[dict[str, Any]]) -> str:
    """The failure line of a run that went on after field devices or the dispatcher died."""
    def one(death: dict[str, Any]) -> str:
        when = "" if death["at_s"] is None else f" at t = {death['at_s']:.2f} s sim"
        return f"{death['node']} died during the run ({death['how']}{when})"
    if len(deaths) == 1:
        return f"pvq run: node {one(deaths[0])}; the run went on to its end without it"
    return "pvq run: nodes " + "; ".join(one(d) for d in deaths) + "; the run went on to its end without them"


def _run_processes(plan: RunPlan, supervisor: Supervisor, watcher: RemoteGraphWatcher,
                   progress: _Progress, stream: TextIO | None,
                   on_tick: Callable[[Supervisor, float | None], None] | None, faults: ProcessFaults,
                   network: NetworkActions | None = None) -> None:
    specs = {spec.name: spec for spec in plan.specs}
    t_start = time.monotonic()
    _say(stream, f"pvq run: starting {len(plan.specs)} processes, the recorder first")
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
    _say(stream, f"pvq run: {len(middle_nodes) + 1} nodes in the graph after {time.monotonic() - t_start:.1f} s; "
                 f"waiting for the recorder to match {len(plan.recorder_topics)} topics")
    if plan.scenario.dispatch.external:
        wait_for_controller(plan.scenario, watcher, say=lambda text: _say(stream, text))
    wanted = set(plan.recorder_topics)
    # the watcher sees the SCADA domain's graph; the recorder's physics-plane readers are another domain's
    in_graph = {topic for topic in wanted if not on_physics_plane(topic)}

    def matched() -> set[str]:
        """Topics whose recorder subscription DDS has matched to a publisher (the recorder's log lines): a
        subscription in the graph is not enough, a volatile message published before the match is lost."""
        return set(RECORDER_MATCHED_LOG.findall(recorder.log_text()))

    try:
        supervisor.wait_until(lambda: in_graph <= watcher.subscribed_topics(NODE_RECORDER) and wanted <= matched(),
                              RECORDER_TOPICS_TIMEOUT_S, "the recorder to be matched on every topic",
                              between=watcher.spin)
    except StartupTimeout:
        missing = sorted((in_graph - watcher.subscribed_topics(NODE_RECORDER)) | (wanted - matched()))
        _say(stream, f"pvq run: warning: the recorder does not record {', '.join(missing)} yet; starting anyway")
    _say(stream, f"pvq run: starting the clock ({time.monotonic() - t_start:.1f} s after the first process)")
    supervisor.start(specs[NODE_SCENARIO_CLOCK])
    clock = supervisor.process(NODE_SCENARIO_CLOCK)
    for spec in plan.attackers:        # the scenario's attacks (docs/security.md, "Attacks")
        supervisor.start(spec)
    lockstep = plan.scenario.lockstep
    deadline = time.monotonic() + (SETTLE_LIMIT_S + LOCKSTEP_STALL_LIMIT_S if lockstep else
                                   WATCHDOG_FACTOR * plan.scenario.wall_time_s + WATCHDOG_MARGIN_S)
    last_progress_s = None
    while True:
        watcher.spin(0.05)
        now_s = watcher.sim_time_s
        if lockstep and watcher.progress_s != last_progress_s:
            last_progress_s = watcher.progress_s
            deadline = time.monotonic() + LOCKSTEP_STALL_LIMIT_S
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
        if time.monotonic() > deadline and lockstep:
            said = " | ".join(line.strip() for line in clock.log_tail(3) if line.strip()) or "(log empty)"
            raise StartupTimeout(f"the lock-step run stalled: sim time has not advanced for "
                                 f"{LOCKSTEP_STALL_LIMIT_S:g} s (last sim time {watcher.progress_s}); the clock's "
                                 f"last lines: {said}")
        if time.monotonic() > deadline:
            raise StartupTimeout(f"the run did not end: the scenario clock still runs "
                                 f"{WATCHDOG_FACTOR:g} x {plan.scenario.wall_time_s:.1f} s + {WATCHDOG_MARGIN_S:g} s "
                                 f"after it started (last sim time {watcher.progress_s})")


def _result_text(result: RunResult) -> str:
    if result.exit_code == EXIT_OK:
        return RESULT_DEGRADED if result.degraded_reasons else RESULT_OK
    return result.message.removeprefix("pvq run: ") or f"failed (exit code {result.exit_code})"


def _report(plan: RunPlan, result: RunResult, *, plots: bool, stream: TextIO | None) -> None:
    """Read the bag, write summary.json / summary.txt and the figures; a bag problem fails the run."""
    from pvq_nodes.report import load_series, summarize, write_summary
    from pvq_nodes.ros.bag import BagError

    scenario = plan.scenario
    t_report = time.monotonic()
    _say(stream, f"pvq run: reading the bag {plan.bag_dir}")
    try:
        series = load_series(plan.bag_dir)
    except (BagError, ValueError) as exc:
        note = f"pvq run: cannot read the bag {plan.bag_dir}: {exc}"
        _say(stream, note)
        if result.exit_code == EXIT_OK:
            result.exit_code, result.message = EXIT_FAILED, note
        return
    substation = scenario.case.slack_bus.number
    health, result.degraded_reasons = _realtime_health(plan, result, series.message_counts)
    if series.security_events:          # an attacked run says so (docs/security.md, "Security events")
        from pvq_nodes.core.security_events import tally
        from pvq_nodes.report.summary import security_events_text
        result.degraded_reasons.append("security events " + security_events_text(tally(series.security_events)))
    external: dict[str, Any] = {}
    unheard: list[str] = []
    if scenario.dispatch.external:      # a controller nobody hears is never a silent run (docs/controllers.md)
        from pvq_nodes.report.external import external_record
        record, unheard = external_record(series, scenario.plant_buses, scenario.dispatch.external)
        external = {"external_controller": record}
        result.degraded_reasons.extend(unheard)
    if result.degraded:
        why = "" if scenario.lockstep or series.security_events or unheard else " (the run fell behind real time)"
        _say(stream, f"pvq run: result degraded{why}: " + "; ".join(result.degraded_reasons))
    result.summary = summarize(
        series, scenario=scenario.name, network=scenario.network, duration_s=scenario.duration_s,
        rtf=scenario.real_time_factor, nodes=result.nodes, substation_bus=substation,
        extra={"result": _result_text(result), "degraded_reasons": list(result.degraded_reasons),
               "pace": scenario.pace.value, **_pace_record(scenario), "realtime_health": health,
               "exit_code": result.exit_code, "dispatch_enabled":
               scenario.dispatch.enabled, "dispatch_mode": dispatch_mode(scenario), "domain_id": plan.domain_id,
               "wall_time_s": round(result.wall_time_s, 3), "out_dir": str(plan.out_dir),
               "process_events": result.process_events, "node_deaths": result.node_deaths,
               "cpu_latency": result.cpu_latency, "security": scenario.security.record(),
               "estimation": scenario.estimation.to_dict(),
               "attacks": [attack.record() for attack in scenario.attacks], **external,
               **({"network_hosts": result.network_hosts, "network_actions": result.network_actions}
                  if plan.test_hosts is not None else {})})
    write_summary(result.summary, plan.out_dir)
    if plots:
        _say(stream, f"pvq run: drawing the figures ({time.monotonic() - t_report:.1f} s into the report)")
        from pvq_nodes.report.day_plots import is_study, plot_study
        from pvq_nodes.report.plots import plot_run
        if is_study(series):        # hundreds of devices: the grid as a whole, not a figure per device
            result.figures = plot_study(series, scenario.case, plan.out_dir, title=scenario.name,
                                        duration_s=scenario.duration_s, profile_at_s=scenario.profile_at_s)
        else:
            result.figures = plot_run(series, plan.out_dir, title=scenario.name, duration_s=scenario.duration_s,
                                      substation_bus=substation, marks=run_marks(scenario, series))
    result.series = series


def run_marks(scenario: Scenario, series: Any) -> Any:
    """What a run's figures mark (:class:`pvq_nodes.report.plots.RunMarks`): the scenario's breaker operations,
    the dispatches in the bag, the link faults' windows (links sharing a window are named together) and the
    case's voltage band."""
    from pvq_nodes.report.plots import RunMarks

    at: dict[float, list[str]] = {}
    for op in sorted((op for ld in scenario.loads for op in ld.schedule), key=lambda op: float(op.at_s)):
        at.setdefault(float(op.at_s), []).append(f"{op.breaker} {op.action.value}")
    breakers = [(t, ", ".join(labels)) for t, labels in at.items()]
    dispatch_s = sorted({c.t_s for samples in series.commands.values() for c in samples})
    windows: dict[tuple[float, float, str], list[str]] = {}
    for imp in scenario.link_faults.links:
        for outage in imp.outages:
            windows.setdefault((float(outage.from_s), float(outage.to_s), "cut"), []).append(imp.link)
        if imp.loss_pct > 0.0 or imp.latency_s > 0.0:
            what = f"{imp.loss_pct:g} % lost" if imp.loss_pct > 0.0 else f"+{imp.latency_s:g} s"
            end = float(imp.to_s) if imp.to_s is not None else float(scenario.duration_s)
            windows.setdefault((float(imp.from_s), end, what), []).append(imp.link)
    faults = tuple((t0, t1, f"{', '.join(dict.fromkeys(links)) if len(set(links)) <= 2 else f'{len(set(links))} links'}"
                    f" {what}") for (t0, t1, what), links in sorted(windows.items()))
    buses = [b for b in scenario.case.buses if b.number != scenario.case.slack_bus.number] or list(scenario.case.buses)
    band = (min(b.v_min_pu for b in buses), max(b.v_max_pu for b in buses))
    return RunMarks(breaker_events=tuple(breakers), dispatch_s=tuple(dispatch_s), fault_windows=faults,
                    v_band_pu=band)


def _pace_record(scenario: Scenario) -> dict[str, Any]:
    """``summary.json``'s lock-step speed cap, ``max_real_time_factor`` (0 = none; only in lockstep)."""
    return {"max_real_time_factor": scenario.max_real_time_factor} if scenario.lockstep else {}


def _health_exemptions(plan: RunPlan, result: RunResult) -> dict[str, str]:
    """The ROS nodes whose samples the run's own faults cut (scheduled events, network actions, deaths), with
    why: their missing samples are the experiment, not the host falling behind."""
    why: dict[str, str] = {}
    hosted = {spec.name: spec.ros_nodes for spec in plan.specs}
    for event in plan.events:
        why.setdefault(event.node, f"faults.events: SIG{event.signal} at {event.at_s:g} s")
    for action in plan.network_actions:
        why.setdefault(action.host, f"faults.network.actions on its host from {float(action.at_s):g} s")
    for death in result.node_deaths:
        why.setdefault(death["node"], f"died during the run ({death['how']})")
    return {node: reason for name, reason in why.items() for node in (hosted.get(name) or (name,))}


def _realtime_health(plan: RunPlan, result: RunResult,
                     counts: dict[str, int]) -> tuple[dict[str, Any], list[str]]:
    """The ``realtime_health`` record of the run and its degraded reasons (docs/realtime-health.md)."""
    from pvq_nodes.report.realtime_health import (TopicExpectation, clock_lag_from_log, dispatcher_ticks_from_log,
                                                  realtime_health)

    scenario = plan.scenario
    exempt = _health_exemptions(plan, result)
    everything = exempt.get(NODE_RECORDER, "")
    if everything:
        everything = f"the recorder: {everything}"
    topics = [TopicExpectation(GRID_STATE, scenario.solver_period_s,
                               everything or exempt.get(NODE_FEEDER_SOLVER, ""))]
    topics += [TopicExpectation(inverter_telemetry(bus), scenario.telemetry_period_s,
                                everything or exempt.get(inverter_node_name(bus), "")) for bus in scenario.plant_buses]
    periods = scenario.meter_periods_s()
    topics += [TopicExpectation(meter_telemetry(bus), periods[bus],
                                everything or exempt.get(meter_node_name(bus), "")) for bus in scenario.meter_buses]
    dispatcher = None
    if scenario.dispatch.runs_dispatcher:
        dispatcher = dispatcher_ticks_from_log(_log_text(plan.logs_dir / f"{NODE_OPF_DISPATCHER}.log"))
    clock = clock_lag_from_log(_log_text(plan.logs_dir / f"{NODE_SCENARIO_CLOCK}.log"))
    return realtime_health(counts, topics, duration_s=scenario.duration_s, clock_step_s=scenario.clock_step_s,
                           dispatch_period_s=scenario.dispatch.period_s, dispatcher=dispatcher, clock=clock,
                           dispatcher_exempt=exempt.get(NODE_OPF_DISPATCHER, ""), lockstep=scenario.lockstep)


def _log_text(path: Path) -> str:
    """A node's log ('' when it has none)."""
    try:
        return path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""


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
    # either run falling behind real time degrades the comparison (each run's own health is in its summary)
    reasons = [f"{key.replace('_', ' ')}: {reason}" for key, r in results.items() for reason in r.degraded_reasons]
    summary["degraded_reasons"] = reasons
    summary["result"] = RESULT_DEGRADED if reasons else RESULT_OK
    write_summary(summary, out)
    figures: list[Path] = []
    if plots:
        from pvq_nodes.report.plots import plot_objective
        figures.append(plot_objective(with_r.series, without_r.series, out, duration_s=scenario.duration_s,
                                      substation_bus=summary.get("substation_bus")))
    return RunResult(out_dir=out, exit_code=EXIT_OK, nodes=with_r.nodes, summary=summary, figures=figures,
                     wall_time_s=summary["wall_time_s"], degraded_reasons=reasons)
