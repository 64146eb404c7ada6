"""The five SCADA emulation nodes as real processes over DDS, on the thesis feeder.

One run (module fixture) starts feeder_solver, two inverters, three meters and the dispatcher, waits until the
test's own subscriptions are matched to all their publishers, and only then starts scenario_clock (which itself
waits for every /clock subscriber), so nothing published from t = 0 on is missed. The loads are the thesis'
heavy case (section 5.3 before the breaker operations): 3 + j1.7 at Bus4 and Bus6, 5 + j1.7 at Bus2 (case file),
irradiance practically zero. Oracles: the thesis (both inverters at +0.5 Mvar), an OpfProblem solved here on the
inputs the dispatcher's status reports, and a PowerFlowSolver run here on the injections /grid/state reports.

Every wait has a timeout; no fixed sleep synchronises anything. Each test run uses its own ROS_DOMAIN_ID.
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from pvq_msgs.msg import (DispatcherStatus, FeederState, InverterTelemetry, LoadMeterTelemetry,  # noqa: E402
                          PowerInjection, ReactivePowerCommand)
from pvq_msgs.srv import OperateBreaker  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile  # noqa: E402
from rclpy.time import Time as RosTime  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64, Header  # noqa: E402

from pvq_nodes.core.casefile import read_case  # noqa: E402
from pvq_nodes.core.dispatch import DISPATCH_OPF_OPTIONS  # noqa: E402
from pvq_nodes.core.opf import OpfProblem  # noqa: E402
from pvq_nodes.core.powerflow import PowerFlowSolver  # noqa: E402
from pvq_nodes.ros import topics  # noqa: E402
from pvq_nodes.process.contract import PROFILES_FILE_VAR  # noqa: E402
from pvq_nodes.launch.domain_lease import DomainLease, claim_first  # noqa: E402
from pvq_nodes.ros.qos import CLOCK_QOS, COMMAND_QOS, STATE_QOS, STATUS_QOS, TELEMETRY_QOS  # noqa: E402

pytestmark = pytest.mark.ros

PYTHON = sys.executable
PLANTS = (3, 5)
METERS = (2, 4, 6)
MONITORED = (4, 6)
DURATION_S = 1.5
CLOCK_STEP_S = 0.005
PERIOD_S = 0.25
STARTUP_TIMEOUT_S = 60.0          # 8 Python processes importing rclpy, casadi, pvlib on a shared 2-core host
RUN_TIMEOUT_S = 30.0
INJECT_AT_S = 0.6                 # sim time at which the probe sends the bus-3 inverter two bad commands
INJECTED_FRAME_ID = "test_probe"


@functools.cache
def domain_id() -> int:
    """The module run's ROS_DOMAIN_ID: 215..232 (safe on Linux, and apart from tests/ros/conftest.py's
    100..200, whose ``ros_domain`` fixture is per test and cannot serve a module-scoped run), leased for the
    rest of this pytest process (docs/launcher.md, "Domain leases")."""
    lease = claim_first(215 + (os.getpid() + step) % 18 for step in range(18))
    if lease is not None:
        _LEASES.append(lease)
        return lease.domain_ids[0]
    pytest.fail("every ROS domain id in 215..232 is leased by other runs on this host")


_LEASES: list[DomainLease] = []


# ----- parameters: written by hand from docs/architecture.md ---------------------------------------------
def system_params(expected_subscribers: int) -> dict[str, Any]:
    common = {"use_sim_time": True}
    plants = {
        topics.inverter_node_name(bus): {"ros__parameters": {
            **common, "bus": bus, "s_rating_mva": 0.5, "p_rated_mw": 0.45, "model": "reduced",
            "response_time_s": 0.02, "telemetry_period_s": 0.02, "irradiance_t_s": [0.0, 2.0],
            "irradiance_w_m2": [1.0, 1.0], "temperature_t_s": [0.0], "temperature_c": [25.0]}}
        for bus in PLANTS}
    meters = {
        topics.meter_node_name(bus): {"ros__parameters": {
            **common, "bus": bus, "telemetry_period_s": 0.02,
            "breaker_names": [f"BRK{bus}a", f"BRK{bus}b"], "breaker_p_mw": [3.0, 1.0],
            "breaker_q_mvar": [1.7, 0.0], "breaker_closed": [True, False]}}
        for bus in MONITORED}
    meters[topics.meter_node_name(2)] = {"ros__parameters": {
        **common, "bus": 2, "telemetry_period_s": 0.02, "network": "thesis"}}   # constant case-file load
    return {
        "scenario_clock": {"ros__parameters": {
            **common, "duration_s": DURATION_S, "real_time_factor": 1.0, "clock_step_s": CLOCK_STEP_S,
            "expected_subscribers": expected_subscribers, "wait_for_subscribers_s": 20.0}},
        "feeder_solver": {"ros__parameters": {
            **common, "network": "thesis", "solve_period_s": 0.02, "plant_buses": list(PLANTS),
            "meter_buses": list(METERS), "plant_s_rating_mva": [0.5, 0.5]}},
        **plants, **meters,
        "opf_dispatcher": {"ros__parameters": {
            **common, "network": "thesis", "enabled": True, "period_s": PERIOD_S, "first_at_s": PERIOD_S,
            "plant_buses": list(PLANTS), "plant_s_rating_mva": [0.5, 0.5], "monitored_loads": list(MONITORED),
            "command_valid_for_s": 1.0}},
    }


# ----- processes ---------------------------------------------------------------------------------------
@dataclass
class NodeProcess:
    name: str
    popen: subprocess.Popen
    log: Path

    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


def start_node(executable: str, params_file: Path, node_name: str, log_dir: Path, env: dict[str, str],
               extra: tuple[str, ...] = ()) -> NodeProcess:
    log = log_dir / f"{node_name}.log"
    cmd = [PYTHON, "-m", f"pvq_nodes.nodes.{executable}", "--ros-args", "--params-file", str(params_file),
           "-r", f"__node:={node_name}", *extra]
    with open(log, "wb") as out:
        popen = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
    return NodeProcess(node_name, popen, log)


def stop_all(processes: list[NodeProcess], timeout_s: float = 10.0) -> None:
    for proc in processes:
        if proc.popen.poll() is None:
            proc.popen.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    for proc in processes:
        try:
            proc.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.popen.kill()
            proc.popen.wait(timeout=5)


def ros_env() -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id())
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


# ----- the test's own node ---------------------------------------------------------------------------------
@dataclass
class Recorded:
    status: list[DispatcherStatus] = field(default_factory=list)
    commands: dict[int, list[ReactivePowerCommand]] = field(default_factory=dict)
    inverter: dict[int, list[InverterTelemetry]] = field(default_factory=dict)
    meter: dict[int, list[LoadMeterTelemetry]] = field(default_factory=dict)
    grid: list[FeederState] = field(default_factory=list)
    progress: list[float] = field(default_factory=list)
    clock_ns: list[int] = field(default_factory=list)


#: The probe's status reader: STATUS_QOS with a history deep enough for every dispatch of the run.
STATUS_LOG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=STATUS_QOS.reliability,
                            durability=STATUS_QOS.durability)


class Probe:
    """An rclpy node in its own context on the test's domain that records every topic of the run."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id())
        self.node = rclpy.create_node("test_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.data = Recorded()
        n = self.node
        self.subscriptions = [
            # every status, not only the newest: a reader of depth 1 (STATUS_QOS) loses one whenever the next
            # arrives before this process takes it (seen once in a clean-clone CI run: dispatch 5 of 6 missing)
            n.create_subscription(DispatcherStatus, topics.DISPATCHER_STATUS, self.data.status.append,
                                  STATUS_LOG_QOS),
            n.create_subscription(FeederState, topics.GRID_STATE, self.data.grid.append, STATE_QOS),
            n.create_subscription(Float64, topics.SCENARIO_PROGRESS, lambda m: self.data.progress.append(m.data),
                                  STATUS_QOS),
        ]
        for bus in PLANTS:
            self.data.commands[bus] = []
            self.data.inverter[bus] = []
            self.subscriptions.append(n.create_subscription(
                ReactivePowerCommand, topics.inverter_command(bus), self.data.commands[bus].append
                if bus != 3 else self.on_bus3_command, COMMAND_QOS))
            self.subscriptions.append(n.create_subscription(
                InverterTelemetry, topics.inverter_telemetry(bus), self.data.inverter[bus].append, TELEMETRY_QOS))
        for bus in METERS:
            self.data.meter[bus] = []
            self.subscriptions.append(n.create_subscription(
                LoadMeterTelemetry, topics.meter_telemetry(bus), self.data.meter[bus].append, TELEMETRY_QOS))
        # For injecting bad commands at the bus-3 inverter during the run.
        self.command_pub = n.create_publisher(ReactivePowerCommand, topics.inverter_command(3), COMMAND_QOS)
        self.clock_subscription = n.create_subscription(
            Clock, topics.CLOCK, lambda m: self.data.clock_ns.append(m.clock.sec * 10**9 + m.clock.nanosec),
            CLOCK_QOS)

    def spin_until(self, condition: Callable[[], bool], timeout_s: float, what: str,
                   processes: list[NodeProcess] = ()) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                logs = "\n".join(f"--- {p.name} (rc={p.popen.poll()}):\n{p.output()[-1500:]}" for p in processes)
                raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}\n{logs}")
            for proc in processes:
                if proc.popen.poll() not in (None, 0):
                    raise AssertionError(f"{proc.name} exited with {proc.popen.returncode} while waiting for "
                                         f"{what}:\n{proc.output()[-3000:]}")
            self.executor.spin_once(timeout_sec=0.05)

    def all_matched(self) -> bool:
        return (all(sub.get_publisher_count() >= 1 for sub in self.subscriptions[:2] + self.subscriptions[3:])
                and self.command_pub.get_subscription_count() >= 1)

    def on_bus3_command(self, msg: ReactivePowerCommand) -> None:
        if msg.header.frame_id != INJECTED_FRAME_ID:       # the probe hears its own injected commands too
            self.data.commands[3].append(msg)

    def inject_bad_commands(self) -> None:
        """Two commands the bus-3 inverter must refuse: another bus's, and an out-of-order one (sequence 1,
        issued at 0.1 s: older than the dispatched commands it has accepted since 0.25 s)."""
        now = self.data.clock_ns[-1] if self.data.clock_ns else 0
        stamp = RosTime(nanoseconds=now).to_msg()
        old_issue = RosTime(nanoseconds=100_000_000).to_msg()
        for target, sequence, issued in ((5, 10**6, stamp), (3, 1, old_issue)):
            self.command_pub.publish(ReactivePowerCommand(
                header=Header(stamp=stamp, frame_id=INJECTED_FRAME_ID), target_bus=target, q_mvar=-0.5,
                sequence=sequence, issue_time=issued, valid_for_s=1.0, dispatch_id=sequence))

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@dataclass
class Run:
    probe: Probe
    processes: dict[str, NodeProcess]
    clock_rc: int | None
    clock_log: str
    threads: dict[str, list[str]]       # each node process' thread names, taken once all had matched


def thread_names(pid: int) -> list[str]:
    task = Path(f"/proc/{pid}/task")
    names = []
    for tid in task.iterdir():
        try:
            names.append((tid / "comm").read_text().strip())
        except OSError:                 # the thread ended meanwhile
            pass
    return sorted(names)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The whole graph for the thesis feeder, run to the end of the clock."""
    tmp = tmp_path_factory.mktemp("nodes")
    params_file = tmp / "params.yaml"
    # Every node's time source plus the probe subscribe to /clock.
    params_file.write_text(yaml.safe_dump(system_params(expected_subscribers=1 + 2 + 3 + 1 + 1)))
    env = ros_env()
    env.pop(PROFILES_FILE_VAR, None)    # the nodes must take pvq's DDS profile by themselves
    specs = [("feeder_solver_node", "feeder_solver"), ("opf_dispatcher_node", "opf_dispatcher")]
    specs += [("inverter_node", topics.inverter_node_name(b)) for b in PLANTS]
    specs += [("load_meter_node", topics.meter_node_name(b)) for b in METERS]
    processes = {name: start_node(exe, params_file, name, tmp, env) for exe, name in specs}
    probe = Probe()
    clock = None
    try:
        probe.spin_until(probe.all_matched, STARTUP_TIMEOUT_S, "every node's publishers to match the probe",
                         list(processes.values()))
        threads = {name: thread_names(proc.popen.pid) for name, proc in processes.items()}
        clock = start_node("scenario_clock_node", params_file, "scenario_clock", tmp, env)
        processes["scenario_clock"] = clock
        injected = []

        def clock_ended() -> bool:
            if not injected and probe.data.progress and probe.data.progress[-1] >= INJECT_AT_S:
                probe.inject_bad_commands()
                injected.append(probe.data.progress[-1])
            return clock.popen.poll() is not None

        probe.spin_until(clock_ended, RUN_TIMEOUT_S + 20.0, "the clock to reach duration_s and exit",
                         list(processes.values()))
        # The last samples may still be on their way: wait for the final progress value, then (without
        # failing here: the tests below say what is missing) for the last dispatch's commands.
        probe.spin_until(lambda: bool(probe.data.progress) and probe.data.progress[-1] >= DURATION_S, 5.0,
                         "the final /scenario/progress")
        try:
            probe.spin_until(lambda: all(len(probe.data.commands[b]) >= len(probe.data.status) for b in PLANTS),
                             5.0, "the last dispatch's commands")
        except AssertionError:
            pass
        yield Run(probe, processes, clock.popen.returncode, clock.output(), threads)
    finally:
        stop_all(list(processes.values()))
        probe.close()


# ----- the run's results -------------------------------------------------------------------------------
def test_nodes_run_without_the_type_lookup_service(run):
    """pvq's DDS profile (type propagation off) is in force in every node although none was named in the
    environment: no TypeLookup threads (``dds.tls.*``), whose reply handler crashed nodes in libfastdds 3.2.
    With Fast DDS's default every participant has two. That the nodes matched each other and the probe (the
    fixture waited for it) shows that they match on type names alone."""
    for name, threads in run.threads.items():
        assert threads, f"{name}: no threads read"
        assert any(t.startswith("dds.") for t in threads), f"{name}: no DDS threads among {threads}"
        assert not [t for t in threads if t.startswith("dds.tls")], f"{name}: {threads}"


def test_clock_ends_with_exit_0_at_duration(run):
    assert run.clock_rc == 0, run.clock_log
    assert run.probe.data.progress[-1] == pytest.approx(DURATION_S, abs=1e-12)
    # /clock is best effort: under load the probe may lose its last ticks, but none goes past the end, every
    # tick is on the step grid, and the probe heard one within the last dispatch period.
    step_ns, end_ns = round(CLOCK_STEP_S * 1e9), round(DURATION_S * 1e9)
    assert max(run.probe.data.clock_ns) <= end_ns
    assert max(run.probe.data.clock_ns) > end_ns - round(PERIOD_S * 1e9)
    assert all(t % step_ns == 0 for t in run.probe.data.clock_ns)


def stamp_ns(stamp) -> int:
    return stamp.sec * 10**9 + stamp.nanosec


def test_dispatch_ticks_on_the_period_grid(run):
    """One dispatch per tick at exactly k * 0.25 s (status stamp = the tick); commands issued at or after it."""
    data = run.probe.data
    status = data.status
    assert [s.dispatch_id for s in status] == list(range(1, len(status) + 1))
    period_ns = round(PERIOD_S * 1e9)
    expected = [period_ns * k for k in range(1, int(round(DURATION_S / PERIOD_S)) + 1)]
    assert [stamp_ns(s.header.stamp) for s in status] == expected
    lateness_ns = []
    for bus in PLANTS:
        for s, c in zip(status, data.commands[bus]):
            assert c.dispatch_id == s.dispatch_id
            late = stamp_ns(c.issue_time) - stamp_ns(s.header.stamp)
            assert 0 <= late < period_ns, (s.dispatch_id, late)
            lateness_ns.append(late)
    # Lateness is the scheduling latency of the dispatcher process: on an idle host 0 or one clock step.
    print(f"dispatch issue lateness (sim ms): {[n / 1e6 for n in lateness_ns]}")


def test_heavy_load_commands_full_support(run):
    data = run.probe.data
    n_dispatch = len(data.status)
    for bus in PLANTS:
        cmds = data.commands[bus]
        assert [c.sequence for c in cmds] == list(range(1, n_dispatch + 1))
        assert all(c.target_bus == bus and c.valid_for_s == 1.0 for c in cmds)
        # P is about -0.011 MW (the plant's losses at ~zero irradiance), so Qmax = sqrt(0.5^2 - P^2) ~ 0.4999.
        for c in cmds:
            assert c.q_mvar == pytest.approx(0.5, abs=1e-3), (bus, c.q_mvar)
        assert all(c.issue_time == c.header.stamp for c in cmds)


def test_inverter_q_follows_its_command(run):
    data = run.probe.data
    for bus in PLANTS:
        last_cmd = data.commands[bus][-1]
        telemetry = data.inverter[bus][-1]
        assert telemetry.header.frame_id == topics.inverter_node_name(bus)
        assert telemetry.control_mode == InverterTelemetry.MODE_DISPATCHED
        assert telemetry.link_state == InverterTelemetry.LINK_OK
        # bus 3 got a command for bus 5 and one with an old sequence number from the probe (both refused)
        assert telemetry.commands_rejected == (2 if bus == 3 else 0)
        assert telemetry.q_cmd_mvar == pytest.approx(last_cmd.q_mvar, abs=1e-6)
        assert telemetry.q_mvar == pytest.approx(last_cmd.q_mvar, abs=1e-4)
        assert telemetry.q_mvar ** 2 + telemetry.p_mw ** 2 <= telemetry.s_rating_mva ** 2 + 1e-9
        assert 0.0 <= telemetry.command_age_s <= PERIOD_S + CLOCK_STEP_S + 1e-9
        assert telemetry.v_pu > 1.0                # the support lifts the PCC above 1.0 pu at V_sub = 1.05
        first = data.inverter[bus][0]
        assert first.control_mode == InverterTelemetry.MODE_NO_COMMAND and first.command_age_s == -1.0


def test_dispatcher_commands_equal_an_opf_on_the_reported_inputs(run):
    network = read_case("thesis").with_inverters({bus: 0.5 for bus in PLANTS})
    problem = OpfProblem(network, options=DISPATCH_OPF_OPTIONS)
    status = run.probe.data.status
    assert status
    for s in status:
        assert s.success and s.enabled and s.alarm == DispatcherStatus.ALARM_NONE, s.alarm_text
        assert list(s.inverter_bus) == list(PLANTS) and list(s.load_bus) == list(MONITORED)
        assert list(s.load_p_mw) == [3.0, 3.0] and list(s.load_q_mvar) == [1.7, 1.7]
        # Telemetry comes every 0.02 s; under host load a best-effort sample may be late or lost, so only
        # "fresher than one dispatch period" is asserted.
        ages = list(s.inverter_input_age_s) + list(s.load_input_age_s)
        assert all(0.0 <= a < PERIOD_S for a in ages), ages
        problem.reset_warm_start()
        oracle = problem.solve(p_inv_mw=dict(zip(s.inverter_bus, s.inverter_p_mw)),
                               loads={b: (p, q) for b, p, q in zip(s.load_bus, s.load_p_mw, s.load_q_mvar)})
        assert list(s.q_cmd_mvar) == pytest.approx([oracle.q_inv_mvar[b] for b in PLANTS], abs=1e-6)
        assert s.objective_losses_kw == pytest.approx(oracle.losses_mw * 1e3, abs=1e-3)
        assert s.v_substation_pu == pytest.approx(oracle.v_substation_pu, abs=1e-6)
        assert s.solver_status == oracle.status and s.iterations > 0
        assert 0.0 < s.solve_ms <= s.cycle_ms


def test_feeder_state_losses_equal_a_power_flow_of_the_reported_injections(run):
    case = read_case("thesis")
    solver = PowerFlowSolver(case)
    grid = [g for g in run.probe.data.grid if g.converged]
    assert len(grid) >= 0.5 * DURATION_S / 0.02
    slack = case.slack_bus.number
    for g in (grid[len(grid) // 3], grid[-1]):
        assert list(g.bus) == case.bus_numbers
        loads = {b: (-p, -q) for b, p, q in zip(g.bus, g.p_injection_mw, g.q_injection_mvar) if b != slack}
        oracle = solver.solve(loads=loads, v_slack_pu=g.v_substation_pu)
        assert g.losses_kw == pytest.approx(oracle.losses_mw * 1e3, abs=1e-6)
        assert g.losses_kvar == pytest.approx(oracle.losses_mvar * 1e3, abs=1e-6)
        assert list(g.v_pu) == pytest.approx(list(oracle.v_mag_pu), abs=1e-9)
        assert g.p_substation_mw == pytest.approx(oracle.p_substation_mw, abs=1e-9)
        # Energy balance: substation + net injections elsewhere = losses.
        assert sum(g.p_injection_mw) * 1e3 == pytest.approx(g.losses_kw, abs=1e-6)
    # The substation follows the dispatcher's setpoint.
    assert grid[-1].v_substation_pu == pytest.approx(run.probe.data.status[-1].v_substation_pu, abs=1e-12)


def test_breaker_service_toggles_and_meter_reports_it(run):
    probe = run.probe
    client = probe.node.create_client(OperateBreaker, topics.breaker_service(4))
    try:
        probe.spin_until(client.service_is_ready, 10.0, "the operate_breaker service of meter_bus4")

        def call(breaker: str, action: int) -> OperateBreaker.Response:
            future = client.call_async(OperateBreaker.Request(breaker=breaker, action=action))
            probe.spin_until(future.done, 10.0, f"the reply to operate {breaker}")
            return future.result()

        seen = len(probe.data.meter[4])
        reply = call("BRK4a", OperateBreaker.Request.ACTION_OPEN)
        assert reply.success and not reply.closed, reply.reason
        probe.spin_until(lambda: any(m.p_mw == 0.0 for m in probe.data.meter[4][seen:]), 10.0,
                         "meter_bus4 telemetry after opening BRK4a")
        opened = next(m for m in probe.data.meter[4][seen:] if m.p_mw == 0.0)
        assert opened.q_mvar == 0.0 and list(opened.breaker_closed) == [False, False]
        assert list(opened.breaker_names) == ["BRK4a", "BRK4b"]

        seen = len(probe.data.meter[4])
        reply = call("BRK4b", OperateBreaker.Request.ACTION_CLOSE)
        assert reply.success and reply.closed, reply.reason
        probe.spin_until(lambda: any(m.p_mw == 1.0 for m in probe.data.meter[4][seen:]), 10.0,
                         "meter_bus4 telemetry after closing BRK4b")
        closed = next(m for m in probe.data.meter[4][seen:] if m.p_mw == 1.0)
        assert closed.q_mvar == 0.0 and list(closed.breaker_closed) == [False, True]

        reply = call("BRK9z", OperateBreaker.Request.ACTION_OPEN)
        assert not reply.success and "BRK9z" in reply.reason
        reply = call("BRK4a", 7)
        assert not reply.success and "ACTION_OPEN" in reply.reason
    finally:
        probe.node.destroy_client(client)


# ----- start-up validation -------------------------------------------------------------------------------
BAD_PARAMETERS = [
    ("inverter_node", "inverter_bus3", {"bus": 3, "s_rating_mva": -1.0}, "s_rating_mva"),
    ("inverter_node", "inverter_bus3", {"bus": 3, "irradiance_t_s": [0.0, 1.0], "irradiance_w_m2": [5.0]},
     "irradiance"),
    ("load_meter_node", "meter_bus4", {"bus": 4, "breaker_names": ["A"], "breaker_p_mw": [1.0, 2.0],
                                       "breaker_q_mvar": [0.0], "breaker_closed": [True]}, "breaker_p_mw"),
    ("feeder_solver_node", "feeder_solver", {"network": "no_such_case"}, "network"),
    ("opf_dispatcher_node", "opf_dispatcher", {"network": "thesis", "plant_buses": [3, 5],
                                               "plant_s_rating_mva": [0.5, 0.5], "monitored_loads": [4, 9]},
     "monitored_loads"),
    ("scenario_clock_node", "scenario_clock", {"real_time_factor": 0.0}, "real_time_factor"),
]


def test_bad_parameter_exits_2_naming_it(processes, tmp_path):
    """Each node refuses a bad value at start-up: exit code 2 and one line naming the node and parameter."""
    started = []
    for k, (exe, name, values, _) in enumerate(BAD_PARAMETERS):
        params_file = tmp_path / f"bad{k}.yaml"
        params_file.write_text(yaml.safe_dump({name: {"ros__parameters": {"use_sim_time": True, **values}}}))
        started.append(processes.python("-m", f"pvq_nodes.nodes.{exe}", "--ros-args", "--params-file",
                                        str(params_file), "-r", f"__node:={name}", name=f"bad{k}"))
    for proc, (exe, name, _, parameter) in zip(started, BAD_PARAMETERS):
        rc = proc.wait(STARTUP_TIMEOUT_S)
        text = proc.stderr
        assert rc == 2, f"{exe}: exit code {rc}\n{text}"
        error_lines = [line for line in text.splitlines() if ": error: " in line]
        assert len(error_lines) == 1, text
        assert error_lines[0].startswith(f"{name}: error: parameter '{parameter}"), error_lines[0]
        assert "Traceback" not in text, text


def test_tick_grid_puts_first_tick_and_period_on_one_grid():
    from pvq_nodes.nodes.opf_dispatcher_node import tick_grid_ns

    ms = 1_000_000
    assert tick_grid_ns(250 * ms, 250 * ms, 0) == 250 * ms           # the thesis: first at one period
    assert tick_grid_ns(500 * ms, 250 * ms, 0) == 250 * ms
    assert tick_grid_ns(100 * ms, 250 * ms, 0) == 50 * ms            # 0.1, 0.35, 0.6, ... on a 50 ms grid
    assert tick_grid_ns(300 * ms, 250 * ms, 100 * ms) == 50 * ms     # timer started at 0.1 s
    assert tick_grid_ns(250 * ms, 250 * ms, 1_234_567) == 0          # no common grid >= 1 ms: fallback


# ----- the scenario loader's parameters fit the nodes' declarations (in-process nodes) -----------------------
def test_scenario_node_parameters_are_accepted_by_the_nodes(ros_domain):
    """Every shipped scenario's node_parameters() builds every node, and every key is a declared parameter."""
    scenario_mod = pytest.importorskip("pvq_nodes.core.scenario")
    node_params = pytest.importorskip("pvq_nodes.launch.node_params")
    from rclpy.parameter import Parameter

    from pvq_nodes.nodes.feeder_solver_node import FeederSolverNode
    from pvq_nodes.nodes.inverter_node import InverterNode
    from pvq_nodes.nodes.load_meter_node import LoadMeterNode
    from pvq_nodes.nodes.opf_dispatcher_node import OpfDispatcherNode
    from pvq_nodes.nodes.scenario_clock_node import ScenarioClockNode

    def node_class(name: str):
        if name.startswith("inverter_bus"):
            return InverterNode
        if name.startswith("meter_bus"):
            return LoadMeterNode
        return {"scenario_clock": ScenarioClockNode, "feeder_solver": FeederSolverNode,
                "opf_dispatcher": OpfDispatcherNode}.get(name)

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_domain["ROS_DOMAIN_ID"]))   # not the module run's
    try:
        names = sorted(scenario_mod.shipped_scenarios()) if hasattr(scenario_mod, "shipped_scenarios") \
            else ["variable_load"]
        assert names
        checked = 0
        for scenario_name in names:
            params = node_params.node_parameters(scenario_mod.load_scenario(scenario_name))
            for node_name, entry in params.items():
                cls = node_class(node_name)
                if cls is None:
                    continue                      # the recorder belongs to another package part
                values = entry["ros__parameters"]
                overrides = [Parameter(key, value=value) for key, value in values.items()]
                node = cls(context=context, parameter_overrides=overrides)
                try:
                    undeclared = [key for key in values if not node.has_parameter(key)]
                    assert undeclared == [], f"{scenario_name}/{node_name}: not declared: {undeclared}"
                    for key, value in values.items():
                        got = node.get_parameter(key).value
                        got = list(got) if isinstance(value, list) else got
                        assert got == value, (scenario_name, node_name, key)
                finally:
                    node.destroy_node()
                checked += 1
        assert checked >= 4 * len(names)
    finally:
        rclpy.try_shutdown(context=context)


def test_a_dispatch_log_line_lists_a_few_commands_and_sums_many():
    from pvq_nodes.nodes.opf_dispatcher_node import LOGGED_QCMDS, qcmd_text

    assert qcmd_text({3: 0.5, 5: -0.49991}) == "Qcmd [bus3 +0.5000, bus5 -0.4999]"
    many = {bus: 0.01 * bus for bus in range(2, 3 + LOGGED_QCMDS)}
    many[7] = -0.2
    assert qcmd_text(many) == f"Qcmd of {LOGGED_QCMDS + 1} plants: sum {sum(many.values()):+.4f}, bus7 -0.2000 to " \
                              f"bus{2 + LOGGED_QCMDS} +{0.01 * (2 + LOGGED_QCMDS):.4f}"


def test_core_alarm_codes_are_the_message_constants():
    from pvq_nodes.core.dispatch import DispatchAlarm

    for alarm in DispatchAlarm:
        assert getattr(DispatcherStatus, f"ALARM_{alarm.name}") == alarm.value


def test_feeder_solver_reports_non_convergence_and_keeps_last_voltages(ros_domain):
    """In-process: an impossible load makes the power flow fail; /grid/state says so, repeats the last good
    voltages, and the next feasible solve converges again."""
    from rclpy.parameter import Parameter

    from pvq_nodes.nodes.feeder_solver_node import FeederSolverNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_domain["ROS_DOMAIN_ID"]))   # not the module run's
    try:
        # use_sim_time without a /clock: the solve timer never fires, the test calls it.
        overrides = [Parameter("use_sim_time", value=True), Parameter("network", value="thesis"),
                     Parameter("plant_buses", value=[3, 5]),
                     Parameter("plant_s_rating_mva", value=[0.5, 0.5]), Parameter("meter_buses", value=[6])]
        feeder = FeederSolverNode(context=context, parameter_overrides=overrides)
        listener = rclpy.create_node("grid_listener", context=context)
        received: list[FeederState] = []
        listener.create_subscription(FeederState, topics.GRID_STATE, received.append, STATE_QOS)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(feeder)
        executor.add_node(listener)

        def spin_for(count: int) -> None:
            deadline = time.monotonic() + 10.0
            while len(received) < count:
                assert time.monotonic() < deadline, f"only {len(received)} /grid/state messages"
                executor.spin_once(timeout_sec=0.05)

        deadline = time.monotonic() + 10.0
        while feeder.count_subscribers(topics.GRID_STATE) < 1 or not listener.get_publishers_info_by_topic(
                topics.GRID_STATE):
            assert time.monotonic() < deadline, "listener never matched"
            executor.spin_once(timeout_sec=0.05)
        feeder.on_solve_timer()
        spin_for(1)
        good = received[-1]
        assert good.converged
        feeder.on_load_injection(6, PowerInjection(bus=6, p_mw=500.0, q_mvar=300.0))
        feeder.on_solve_timer()
        spin_for(2)
        bad = received[-1]
        assert not bad.converged
        assert list(bad.v_pu) == list(good.v_pu) and bad.losses_kw == good.losses_kw
        feeder.on_load_injection(6, PowerInjection(bus=6, p_mw=3.0, q_mvar=1.7))
        feeder.on_solve_timer()
        spin_for(3)
        assert received[-1].converged
        executor.shutdown(timeout_sec=1.0)
        feeder.destroy_node()
        listener.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_dispatcher_started_late_dispatches_each_due_tick_once(ros_domain):
    """In-process: /clock jumps (as when the clock ran before the node was up, or the node stalled); each
    call dispatches the latest tick due, stamped with that tick, and no tick twice."""
    from rclpy.parameter import Parameter

    from pvq_nodes.nodes.opf_dispatcher_node import OpfDispatcherNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_domain["ROS_DOMAIN_ID"]))   # not the module run's
    try:
        overrides = [Parameter("use_sim_time", value=True), Parameter("network", value="thesis"),
                     Parameter("plant_buses", value=[3, 5]), Parameter("plant_s_rating_mva", value=[0.5, 0.5]),
                     Parameter("monitored_loads", value=[4, 6]), Parameter("period_s", value=0.25),
                     Parameter("first_at_s", value=0.1)]
        dispatcher = OpfDispatcherNode(context=context, parameter_overrides=overrides)
        driver = rclpy.create_node("clock_driver", context=context)
        clock_pub = driver.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
        stamps: list[int] = []
        driver.create_subscription(DispatcherStatus, topics.DISPATCHER_STATUS,
                                   lambda m: stamps.append(stamp_ns(m.header.stamp)), STATUS_QOS)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(dispatcher)
        executor.add_node(driver)

        def spin_until(condition: Callable[[], bool], what: str) -> None:
            deadline = time.monotonic() + 10.0
            while not condition():
                assert time.monotonic() < deadline, what
                executor.spin_once(timeout_sec=0.05)

        spin_until(lambda: clock_pub.get_subscription_count() >= 1, "the dispatcher's /clock subscription")
        ms = 1_000_000
        # 0.37 s: ticks 0.1 and 0.35 are due, 0.35 is the latest -> one dispatch stamped 0.35.
        for now_ms, expected in ((370, [350]), (380, [350]), (600, [350, 600]), (1400, [350, 600, 1350])):
            clock_pub.publish(Clock(clock=RosTime(nanoseconds=now_ms * ms).to_msg()))
            spin_until(lambda: len(stamps) >= len(expected) and dispatcher.get_clock().now().nanoseconds
                       == now_ms * ms, f"dispatches {expected} after the clock reached {now_ms} ms")
            for _ in range(5):                  # nothing more may come at this time
                executor.spin_once(timeout_sec=0.02)
            assert stamps == [t * ms for t in expected]
        executor.shutdown(timeout_sec=1.0)
        dispatcher.destroy_node()
        driver.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
