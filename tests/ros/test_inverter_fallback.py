"""inverter_node's command acceptance, fallbacks and link state, with a real node process over DDS.

The test drives sim time itself (a ``/clock`` publisher at real-time factor 1 in this process) and plays the
dispatcher: commands published from this process, or from a stand-in dispatcher process (so it can be
killed). Expected modes come from the contract in docs/architecture.md ("Communication faults, detection and
fallbacks"); times are compared with margins, as the host is shared.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from builtin_interfaces.msg import Time as TimeMsg
from pvq_msgs.msg import FeederState, InverterTelemetry, ReactivePowerCommand
from rosgraph_msgs.msg import Clock

from pvq_nodes.ros import topics
from pvq_nodes.ros.qos import CLOCK_QOS, COMMAND_QOS, STATE_QOS, TELEMETRY_QOS, with_deadline
from tests.ros.bench_node import BenchNode

pytestmark = pytest.mark.ros

BUS = 3
S_MVA = 0.5
NODE = topics.inverter_node_name(BUS)
PERIOD_S = 0.25                    # the dispatch period the test plays
CLOCK_STEP_S = 0.005
STARTUP_TIMEOUT_S = 40.0           # the node imports rclpy, pvlib, casadi on a shared 2-core host
DEADLINE_S = 1.0                   # the inverter's command deadline (wall): generous against host noise
LEASE_S = 1.0
WRITER_QOS = with_deadline(COMMAND_QOS, PERIOD_S, LEASE_S)   # offers <= what the inverter requests
NS = 1_000_000_000
T = InverterTelemetry


def stamp_s(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec / NS


def time_msg(t_s: float) -> TimeMsg:
    t_ns = int(round(t_s * NS))
    return TimeMsg(sec=t_ns // NS, nanosec=t_ns % NS)


def inverter_params(**fallback: Any) -> dict[str, Any]:
    return {"use_sim_time": True, "bus": BUS, "s_rating_mva": S_MVA, "p_rated_mw": 0.45, "model": "reduced",
            "response_time_s": 0.02, "telemetry_period_s": 0.02, "irradiance_w_m2": [200.0],
            "command_deadline_s": DEADLINE_S, "liveliness_lease_s": LEASE_S, **fallback}


class Bench(BenchNode):
    """This test's node: the sim clock, a command writer, a grid-state writer and a telemetry recorder."""

    FAIL_ON_CLEAN_EXIT = False      # only a failing process (code not 0) ends a wait

    def __init__(self, domain_id: int) -> None:
        super().__init__("fallback_bench", domain_id, start_parameter_services=False)
        self.telemetry: list[InverterTelemetry] = []
        self.node.create_subscription(InverterTelemetry, topics.inverter_telemetry(BUS), self.telemetry.append,
                                      TELEMETRY_QOS)
        self.clock_pub = self.node.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
        self.command_pub = self.node.create_publisher(ReactivePowerCommand, topics.inverter_command(BUS),
                                                      WRITER_QOS)
        self.grid_pub = self.node.create_publisher(FeederState, topics.GRID_STATE, STATE_QOS)
        self._t0_wall: float | None = None
        self.sim_s = 0.0
        self.node.create_timer(CLOCK_STEP_S, self._tick)

    # ----- sim time ----------------------------------------------------------------------------------
    def start_clock(self) -> None:
        self._t0_wall = time.monotonic()

    def _tick(self) -> None:
        if self._t0_wall is None:
            return
        steps = int((time.monotonic() - self._t0_wall) / CLOCK_STEP_S)
        self.sim_s = steps * CLOCK_STEP_S
        self.clock_pub.publish(Clock(clock=time_msg(self.sim_s)))

    def state(self) -> str:
        last = self.telemetry[-1] if self.telemetry else None
        return f" (sim {self.sim_s:.3f} s; last telemetry: {last})"

    def run_until_sim(self, t_s: float) -> None:
        self.spin_until(lambda: self.sim_s >= t_s, t_s - self.sim_s + 20.0, f"sim time {t_s:g} s")

    # ----- commands --------------------------------------------------------------------------------
    def command(self, q_mvar: float, sequence: int, issue_s: float | None = None, bus: int = BUS,
                valid_for_s: float = 4 * PERIOD_S) -> ReactivePowerCommand:
        issue = self.sim_s if issue_s is None else issue_s
        msg = ReactivePowerCommand(target_bus=bus, q_mvar=q_mvar, sequence=sequence, issue_time=time_msg(issue),
                                   valid_for_s=valid_for_s, dispatch_id=sequence)
        msg.header.stamp = time_msg(issue)
        msg.header.frame_id = "fallback_bench"
        self.command_pub.publish(msg)
        return msg

    def since(self, t_s: float) -> list[InverterTelemetry]:
        return [m for m in self.telemetry if stamp_s(m) >= t_s]


@pytest.fixture
def bench(ros_domain):
    b = Bench(int(ros_domain["ROS_DOMAIN_ID"]))
    yield b
    b.close()


def start_inverter(processes, tmp_path: Path, name: str = "inverter", **params: Any):
    params_file = tmp_path / f"{name}.yaml"
    params_file.write_text(yaml.safe_dump({NODE: {"ros__parameters": inverter_params(**params)}}))
    return processes.python("-m", "pvq_nodes.nodes.inverter_node", "--ros-args", "--params-file", str(params_file),
                            "-r", f"__node:={NODE}", name=name)


def wait_for_inverter(bench: Bench, proc) -> None:
    """Until the node has subscribed to /clock and to its commands and its telemetry writer is matched."""
    def ready() -> bool:
        node = bench.node
        return (bench.clock_pub.get_subscription_count() >= 1
                and node.count_subscribers(topics.inverter_command(BUS)) >= 1
                and node.count_publishers(topics.inverter_telemetry(BUS)) >= 1)
    bench.spin_until(ready, STARTUP_TIMEOUT_S, "the inverter node to match", [proc])


def first_at_or_after(samples: list[InverterTelemetry], t_s: float) -> InverterTelemetry | None:
    return next((m for m in samples if stamp_s(m) >= t_s), None)


# ----- commands, replays, hold fallback, return -------------------------------------------------------
def test_follows_commands_holds_when_stale_and_returns(bench, processes, tmp_path):
    timeout_s = 0.5
    proc = start_inverter(processes, tmp_path, fallback_mode="hold", reversion_timeout_s=timeout_s,
                          ramp_time_s=0.1)
    wait_for_inverter(bench, proc)
    bench.start_clock()
    first = bench.spin_until(lambda: bench.telemetry, 10.0, "first telemetry", [proc])[0]
    assert (first.control_mode, first.command_age_s, first.link_state) == (T.MODE_NO_COMMAND, -1.0, T.LINK_OK)
    assert math.isnan(first.q_cmd_received_mvar) and first.command_latency_ms == -1.0

    # dispatched: 0.3 Mvar (P at 200 W/m2 leaves ~0.47 Mvar), then 0.6 Mvar > S (clipped)
    sequence = 0
    t_next = PERIOD_S
    last = None
    for q in (0.3, 0.3, 0.3, 0.6, 0.3, 0.3):
        bench.run_until_sim(t_next)
        sequence += 1
        last = bench.command(q, sequence)
        t_next += PERIOD_S
    bench.run_until_sim(t_next - 0.05)
    now = bench.telemetry[-1]
    assert now.control_mode == T.MODE_DISPATCHED and now.link_state == T.LINK_OK
    assert now.q_mvar == pytest.approx(0.3, abs=1e-3) and now.q_cmd_received_mvar == 0.3
    assert now.commands_clipped == 1 and now.commands_rejected == 0 and now.last_rejection == ""
    assert 0.0 <= now.command_latency_ms < 5000.0
    assert max(m.q_mvar ** 2 + m.p_mw ** 2 for m in bench.telemetry) <= S_MVA ** 2 + 1e-9

    # fresh commands stop; the link stays up: the last command is replayed, plus an older one and a wrong bus
    last_issue_s = last.issue_time.sec + last.issue_time.nanosec / NS
    bench.command(0.1, sequence - 1, issue_s=last_issue_s - PERIOD_S)          # out of order
    bench.command(0.1, sequence + 100, bus=BUS + 2)                              # another bus's
    while bench.sim_s < last_issue_s + timeout_s + 0.5:
        bench.command_pub.publish(last)                                          # replay
        bench.run_until_sim(bench.sim_s + PERIOD_S)
    stale = bench.telemetry[-1]
    assert stale.control_mode == T.MODE_HOLD_LAST and stale.link_state == T.LINK_STALE
    assert stale.q_cmd_mvar == pytest.approx(0.3, abs=1e-6)                      # held
    assert stale.commands_rejected >= 4 and "replay" in stale.last_rejection
    assert stale.command_age_s > timeout_s
    fallback = [m for m in bench.since(last_issue_s) if m.control_mode == T.MODE_HOLD_LAST]
    assert fallback and stamp_s(fallback[0]) > last_issue_s + timeout_s - 1e-6
    assert stamp_s(fallback[0]) <= last_issue_s + timeout_s + 0.5
    assert all(m.control_mode == T.MODE_DISPATCHED for m in bench.since(last_issue_s)
               if stamp_s(m) <= last_issue_s + timeout_s - 1e-6)

    # a fresh command: dispatched again within one dispatch period of its arrival, ramped toward it
    fresh = bench.command(-0.2, sequence + 1)
    fresh_wall_s = time.monotonic()
    t_fresh = stamp_s(fresh)
    bench.run_until_sim(t_fresh + PERIOD_S + 0.05)
    back = first_at_or_after(bench.telemetry, t_fresh + PERIOD_S)
    assert back is not None and back.control_mode == T.MODE_DISPATCHED and back.link_state == T.LINK_OK
    assert back.q_cmd_received_mvar == -0.2 and back.q_mvar == pytest.approx(-0.2, abs=5e-3)
    moving = bench.since(t_fresh - 0.05)
    for a, b in zip(moving, moving[1:]):                                          # ramp: S per 0.1 s of sim time
        assert abs(b.q_cmd_mvar - a.q_cmd_mvar) <= S_MVA / 0.1 * (stamp_s(b) - stamp_s(a)) + 1e-9
    assert any(-0.19 < m.q_cmd_mvar < 0.29 for m in moving)                      # passed through, not a step

    # the writer stays alive but sends nothing: the command deadline (1 s wall) is missed -> LINK_LOST
    bench.spin_until(lambda: bench.telemetry[-1].link_state == T.LINK_LOST, 10.0, "LINK_LOST on the deadline",
                     [proc])
    assert time.monotonic() - fresh_wall_s >= DEADLINE_S * 0.9


# ----- a real outage, a killed dispatcher, a restarted one; unity fallback ------------------------------------
STAND_IN = r'''
"""A stand-in dispatcher: every period_s of sim time, one command (issue_time = now) for the bus."""
import json, sys
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from pvq_msgs.msg import ReactivePowerCommand
from pvq_nodes.ros import topics
from pvq_nodes.ros.qos import COMMAND_QOS, with_deadline

spec = json.loads(sys.argv[1])
rclpy.init()
node = Node(spec["name"], parameter_overrides=[Parameter("use_sim_time", value=True)])
pub = node.create_publisher(ReactivePowerCommand, topics.inverter_command(spec["bus"]),
                            with_deadline(COMMAND_QOS, spec["deadline_s"], spec["lease_s"]))
state = {"sequence": spec["first_sequence"]}

def tick():
    now = node.get_clock().now()
    if now.nanoseconds == 0:
        return
    msg = ReactivePowerCommand(target_bus=spec["bus"], q_mvar=spec["q_mvar"], sequence=state["sequence"],
                               issue_time=now.to_msg(), valid_for_s=1.0, dispatch_id=state["sequence"])
    msg.header.stamp = now.to_msg()
    msg.header.frame_id = spec["name"]
    pub.publish(msg)
    print(f"SENT {state['sequence']} {now.nanoseconds}", flush=True)
    state["sequence"] += 1

node.create_timer(spec["period_s"], tick)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
'''


def start_stand_in(processes, name: str, q_mvar: float, first_sequence: int):
    spec = {"name": name, "bus": BUS, "q_mvar": q_mvar, "first_sequence": first_sequence, "period_s": PERIOD_S,
            "deadline_s": PERIOD_S, "lease_s": LEASE_S}
    return processes.python("-c", STAND_IN, json.dumps(spec), name=name)


def wait_for_stand_in(bench: Bench, name: str, procs) -> None:
    """Until the stand-in's command writer is in the graph and it follows /clock."""
    def ready() -> bool:
        writers = [i.node_name for i in bench.node.get_publishers_info_by_topic(topics.inverter_command(BUS))]
        return name in writers and bench.clock_pub.get_subscription_count() >= 2
    bench.spin_until(ready, STARTUP_TIMEOUT_S, f"the stand-in dispatcher {name}", procs)


def test_outage_kill_and_restarted_dispatcher_unity(bench, processes, tmp_path):
    outage = (1.0, 2.0)
    faults = {"seed": 1, "links": [{"link": f"inverter/bus{BUS}", "direction": "downlink",
                                    "outages": [list(outage)]}]}
    # deadline longer than the lease: LINK_LOST after the kill comes from the liveliness event
    proc = start_inverter(processes, tmp_path, fallback_mode="unity", reversion_timeout_s=0.5, ramp_time_s=0.0,
                          link_faults=json.dumps(faults), command_deadline_s=5.0)
    bench.node.destroy_publisher(bench.command_pub)    # the stand-in is the only command writer (alive_count)
    # the first dispatcher's sequence numbers are far above those of the restarted one
    first = start_stand_in(processes, "dispatcher_a", q_mvar=0.25, first_sequence=1000)
    wait_for_inverter(bench, proc)
    wait_for_stand_in(bench, "dispatcher_a", [proc, first])
    bench.start_clock()

    # dispatched before the outage
    bench.run_until_sim(outage[0] - 0.05)
    before = bench.telemetry[-1]
    assert (before.control_mode, before.link_state) == (T.MODE_DISPATCHED, T.LINK_OK), before
    assert before.q_cmd_mvar == pytest.approx(0.25)

    # the outage drops every command (DDS still delivers them: no deadline miss): stale -> unity
    bench.run_until_sim(outage[1] - 0.05)
    late = bench.telemetry[-1]
    assert (late.control_mode, late.link_state) == (T.MODE_UNITY_PF, T.LINK_STALE), late
    assert late.q_cmd_mvar == 0.0
    unity = [m for m in bench.since(outage[0]) if m.control_mode == T.MODE_UNITY_PF]
    assert stamp_s(unity[0]) > outage[0] - PERIOD_S + 0.5 - 1e-6                 # not before the timeout

    # after the outage the next command brings it back, within one dispatch period (the stand-in's commands
    # are at k * 0.25 s, the link may return just after one) plus one telemetry period (0.02 s) until the
    # node reports it, plus 0.05 s for the stand-in's timer running late on a loaded host (measured: the first
    # DISPATCHED sample 0.00-0.02 s after the outage's end, which falls on a command)
    bench.spin_until(lambda: (bench.telemetry[-1].control_mode, bench.telemetry[-1].link_state)
                     == (T.MODE_DISPATCHED, T.LINK_OK), 10.0, "dispatched after the outage", [proc, first])
    assert stamp_s(bench.telemetry[-1]) >= outage[1]
    back = next(m for m in bench.since(outage[1]) if m.control_mode == T.MODE_DISPATCHED)
    assert stamp_s(back) - outage[1] <= PERIOD_S + 0.02 + 0.05, stamp_s(back) - outage[1]

    # the dispatcher is killed: the link is lost (deadline or liveliness), and the command goes stale
    first.signal(signal.SIGKILL)
    first.wait(10.0)
    killed_at_s = bench.sim_s
    bench.spin_until(lambda: bench.telemetry[-1].link_state == T.LINK_LOST, 4.0, "LINK_LOST after the kill",
                     [proc])
    bench.spin_until(lambda: bench.telemetry[-1].control_mode == T.MODE_UNITY_PF, 5.0, "unity after the kill",
                     [proc])
    assert bench.telemetry[-1].link_state == T.LINK_LOST
    assert bench.sim_s > killed_at_s

    # a restarted dispatcher: sequence back at 1 (< 1000) with a later issue time is accepted. Matching
    # after a SIGKILLed participant can take seconds; the commands it sent meanwhile arrive as its
    # transient-local history and may have expired by then: those (and only those) are refused.
    rejected_before = bench.telemetry[-1].commands_rejected
    second = start_stand_in(processes, "dispatcher_b", q_mvar=-0.15, first_sequence=1)
    ok = bench.spin_until(
        lambda: next((m for m in reversed(bench.telemetry[-3:]) if m.control_mode == T.MODE_DISPATCHED
                      and m.link_state == T.LINK_OK), None), 20.0, "the restarted dispatcher's command", [proc])
    assert ok.q_cmd_received_mvar == -0.15 and ok.q_cmd_mvar == pytest.approx(-0.15)
    sent = [int(line.split()[1]) for line in second.stdout.splitlines() if line.startswith("SENT")]
    assert sent and max(sent) < 1000
    if ok.commands_rejected != rejected_before:
        assert ok.last_rejection.startswith("expired"), ok.last_rejection


# ----- purely local control: volt_var from the start -------------------------------------------------------
def test_volt_var_from_the_start(bench, processes, tmp_path):
    proc = start_inverter(processes, tmp_path, fallback_mode="volt_var", start_in_fallback=True,
                          ramp_time_s=0.1)
    wait_for_inverter(bench, proc)
    bench.spin_until(lambda: bench.grid_pub.get_subscription_count() >= 1, STARTUP_TIMEOUT_S, "grid subscription")
    bench.start_clock()
    state = FeederState(bus=[1, BUS], v_pu=[1.05, 0.95], converged=True)
    bench.grid_pub.publish(state)
    bench.run_until_sim(0.6)
    samples = list(bench.telemetry)
    assert {m.control_mode for m in samples} == {T.MODE_VOLT_VAR}
    assert {m.link_state for m in samples} == {T.LINK_OK}
    final = samples[-1]
    assert final.v_pu == pytest.approx(0.95)
    assert final.q_cmd_mvar == pytest.approx(0.22 * S_MVA, abs=1e-9)       # 0.95 pu: half-way 44 % -> 0 %
    assert final.q_mvar == pytest.approx(0.22 * S_MVA, abs=1e-3)
    assert final.command_age_s == -1.0 and math.isnan(final.q_cmd_received_mvar)
    # the plant answers a rise in voltage: 1.05 pu -> -22 %
    bench.grid_pub.publish(FeederState(bus=[1, BUS], v_pu=[1.05, 1.05], converged=True))
    bench.spin_until(lambda: bench.telemetry[-1].q_cmd_mvar == pytest.approx(-0.22 * S_MVA, abs=1e-9), 10.0,
                     "the curve at 1.05 pu", [proc])


# ----- reversion fallbacks on a real node: volt_var after a downlink outage, fixed_pf at P > 0 ------------
def assert_ramp_limited(samples: list[InverterTelemetry], ramp_time_s: float, start_mvar: float,
                        end_mvar: float) -> None:
    """Q setpoint moves by at most S per ``ramp_time_s`` of sim time between samples, and passes through the
    middle of the transition (it is a ramp, not a step)."""
    for a, b in zip(samples, samples[1:]):
        assert abs(b.q_cmd_mvar - a.q_cmd_mvar) <= S_MVA / ramp_time_s * (stamp_s(b) - stamp_s(a)) + 1e-9, (a, b)
    low, high = sorted((start_mvar, end_mvar))
    margin = 0.25 * (high - low)
    assert any(low + margin < m.q_cmd_mvar < high - margin for m in samples), [m.q_cmd_mvar for m in samples]


def command_every_period(bench: Bench, q_mvar: float, until_s: float, sequence: int) -> int:
    """Play the dispatcher: one fresh command at each ``k * PERIOD_S`` of sim time up to ``until_s``."""
    t_next = (math.floor(bench.sim_s / PERIOD_S) + 1) * PERIOD_S
    while t_next <= until_s + 1e-9:
        bench.run_until_sim(t_next)
        sequence += 1
        bench.command(q_mvar, sequence)
        t_next += PERIOD_S
    return sequence


def test_volt_var_reversion_after_a_downlink_outage_and_link_lost(bench, processes, tmp_path):
    """The fault layer drops every command of the outage after DDS delivered it (no QoS deadline is missed):
    the inverter must still report LINK_LOST once no command was *handed over* for longer than its deadline,
    revert to Volt-VAR on its PCC voltage (1.05 pu: -22 % of S on the Category B curve), ramp-limited, and
    come back to LINK_OK and the dispatched command after the outage."""
    outage, timeout_s, ramp_s, deadline_s = (1.0, 2.5), 0.5, 0.5, 0.6
    faults = {"seed": 1, "links": [{"link": f"inverter/bus{BUS}", "direction": "downlink",
                                    "outages": [list(outage)]}]}
    proc = start_inverter(processes, tmp_path, fallback_mode="volt_var", reversion_timeout_s=timeout_s,
                          ramp_time_s=ramp_s, command_deadline_s=deadline_s, link_faults=json.dumps(faults))
    wait_for_inverter(bench, proc)
    bench.spin_until(lambda: bench.grid_pub.get_subscription_count() >= 1, STARTUP_TIMEOUT_S, "grid subscription")
    bench.start_clock()
    bench.grid_pub.publish(FeederState(bus=[1, BUS], v_pu=[1.05, 1.05], converged=True))
    dispatched_mvar, curve_mvar = 0.25, -0.22 * S_MVA
    sequence = command_every_period(bench, dispatched_mvar, outage[0] - PERIOD_S, 0)    # last heard at 0.75 s
    last_heard_s = bench.sim_s
    sequence = command_every_period(bench, dispatched_mvar, outage[1] - 0.1, sequence)  # all dropped
    during = [m for m in bench.since(last_heard_s) if stamp_s(m) < outage[1]]
    assert all(m.control_mode == T.MODE_DISPATCHED for m in during if stamp_s(m) < last_heard_s + timeout_s - 1e-6)
    volt_var = [m for m in during if m.control_mode == T.MODE_VOLT_VAR]
    assert volt_var and stamp_s(volt_var[0]) >= last_heard_s + timeout_s - 1e-6
    assert stamp_s(volt_var[0]) <= last_heard_s + timeout_s + 0.1
    # LINK_LOST within the deadline (0.6 s wall ~ sim here, longer than a stall of this process plus the
    # 0.25 s period) plus a margin for a loaded host, held to the end of the outage
    lost = [m for m in during if m.link_state == T.LINK_LOST]
    assert lost, [m.link_state for m in during]
    assert stamp_s(lost[0]) <= last_heard_s + deadline_s + 0.4
    assert all(m.link_state == T.LINK_LOST for m in during if stamp_s(m) >= stamp_s(lost[0]))
    assert "no command delivered over the impaired downlink" in proc.stderr
    settled = during[-1]
    assert settled.q_cmd_mvar == pytest.approx(curve_mvar, abs=1e-9)
    assert settled.q_mvar == pytest.approx(curve_mvar, abs=2e-3)
    assert_ramp_limited(volt_var, ramp_s, dispatched_mvar, curve_mvar)
    # the link returns: the first command after it brings back the dispatched value, ramped, and LINK_OK
    command_every_period(bench, dispatched_mvar, outage[1] + 3 * PERIOD_S, sequence)
    after = bench.since(outage[1])
    back = next((m for m in after if m.control_mode == T.MODE_DISPATCHED), None)
    assert back is not None and stamp_s(back) < outage[1] + PERIOD_S + 0.1
    assert back.link_state == T.LINK_OK and after[-1].link_state == T.LINK_OK
    assert after[-1].q_cmd_mvar == pytest.approx(dispatched_mvar, abs=1e-9)
    assert_ramp_limited(after, ramp_s, curve_mvar, dispatched_mvar)


def test_fixed_pf_reversion_at_real_power(bench, processes, tmp_path):
    """fixed_pf at P > 0 (800 W/m2, P ~0.36 MW): the stale command hands over to Q = -P tan(acos 0.9)
    (absorbing), clearly not unity, reached by a ramp; a fresh command brings the dispatched value back."""
    timeout_s, ramp_s, pf = 0.5, 0.4, 0.9
    proc = start_inverter(processes, tmp_path, fallback_mode="fixed_pf", reversion_timeout_s=timeout_s,
                          ramp_time_s=ramp_s, fallback_power_factor=pf, fallback_pf_absorbing=True,
                          irradiance_w_m2=[800.0])
    wait_for_inverter(bench, proc)
    bench.start_clock()
    dispatched_mvar = 0.2
    sequence = command_every_period(bench, dispatched_mvar, 1.0, 0)
    last_issue_s = bench.sim_s
    bench.run_until_sim(last_issue_s + timeout_s + 0.8)
    stale = bench.since(last_issue_s)
    fixed = [m for m in stale if m.control_mode == T.MODE_FIXED_PF]
    assert fixed and stamp_s(fixed[0]) >= last_issue_s + timeout_s - 1e-6
    settled = fixed[-1]
    assert settled.p_mw > 0.3
    expected_mvar = -settled.p_mw * math.tan(math.acos(pf))
    assert expected_mvar < -0.14                                           # far from unity's 0
    assert settled.q_cmd_mvar == pytest.approx(expected_mvar, abs=2e-3)    # P moves a little between samples
    assert settled.q_mvar == pytest.approx(expected_mvar, abs=3e-3)
    assert_ramp_limited(fixed, ramp_s, dispatched_mvar, expected_mvar)
    back_from_s = bench.sim_s
    # the ramp back covers |0.2 - Q| <= 0.4 Mvar at S / 0.4 s = 1.25 Mvar/s: 0.32 s; four periods of commands
    command_every_period(bench, dispatched_mvar, back_from_s + 4 * PERIOD_S, sequence)
    back = bench.since(back_from_s)
    assert back[-1].control_mode == T.MODE_DISPATCHED
    assert back[-1].q_cmd_mvar == pytest.approx(dispatched_mvar, abs=1e-9)
    assert_ramp_limited(back, ramp_s, expected_mvar, dispatched_mvar)


# ----- bad fallback parameters --------------------------------------------------------------------------
BAD = [
    ({"volt_var_v_pu": [0.92, 1.02, 0.98, 1.08]}, "volt_var_v_pu"),
    ({"fallback_power_factor": 0.0}, "fallback_power_factor"),
    ({"link_faults": "{not json"}, "link_faults"),
]


def test_bad_fallback_parameter_exits_2_naming_it(processes, tmp_path):
    started = [start_inverter(processes, tmp_path, name=f"bad{k}", **values) for k, (values, _) in enumerate(BAD)]
    for proc, (_, parameter) in zip(started, BAD):
        rc = proc.wait(STARTUP_TIMEOUT_S)
        errors = [line for line in proc.stderr.splitlines() if ": error: " in line]
        assert rc == 2 and len(errors) == 1, proc.stderr
        assert errors[0].startswith(f"{NODE}: error: parameter '{parameter}'"), errors[0]
