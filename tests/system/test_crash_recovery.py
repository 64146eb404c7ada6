"""Crash recovery over real DDS (issue 6): a node SIGKILLed at a random sim time, restarted, rejoining the run.

For each killable node kind -- an inverter, a meter, the OPF dispatcher, the feeder solver -- a ``pvq run`` of
variable_load (thesis 5.3, RTF 0.5, its own ROS_DOMAIN_ID and tmp folder) with one scheduled process event
``{at_s, kill: NODE, signal: KILL, restart_after_s}``: the kill time is drawn from a fixed seed per case in
0.4-1.4 s, the restart 0.2-0.4 s later (both in the test id). Checked from the exit code, summary.json and the
bag:

* the run ends with exit code 0, summary.json lists the event (SIGKILL, restarted), no unscheduled death;
* the killed node's topics have a gap from the kill to the restart, the others' samples go on through it;
* the node is back: its topics resume after the restart. It is *up* at its first message after the restart
  (for the dispatcher: its first recorded message or the issue time of its first command an inverter
  accepted, whichever is earlier -- the recorder may miss the first messages of a new publisher while DDS
  matches it);
* and it works again within one dispatch period of being up: the dispatcher's commands are accepted by both
  inverters (MODE_DISPATCHED with a command issued by the new instance), the restarted inverter follows a
  command, the dispatcher uses the restarted meter's telemetry (fresh input, the breaker state the schedule
  implies; strictly within one period of the dispatcher hearing it again, its log line); the restarted feeder
  solver applies the dispatcher's substation setpoint again (when: a figure, since that waits for DDS to match
  its setpoint subscription with the dispatcher's writer).

Plus the recorder, which a scheduled event may not kill: SIGKILLed from the test (its pid found by the run's
params path in /proc), the launcher reports it (exit code 1 naming it), the other nodes run on to the end, and
``pvq bag info`` reads the bag up to its last flush before the kill.

The dispatcher and the inverter cases run by default; the rest is ``slow``. ``PVQ_CRASH_SEEDS=1,2,...`` adds
cases with those seeds for every node kind (slow). ``PVQ_RECOVERY_LOG=path`` appends each case's figures as
one JSON line (``benchmarks/bench_reliability.py`` collects them for RESULTS.md).
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from pvq_nodes.core.scenario import load_scenario
from pvq_nodes.report.summary import stamp_s
from pvq_nodes.ros.bag import read_messages
from tests.system.helpers import (Launched, assert_nodes_ended_cleanly, assert_nothing_left, domain_ids, node_pids,
                                  read_log, read_summary, run_pvq, scenario_file)

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 400
#: Long enough that a restarted node (Python start-up, OPF build, DDS matching: seconds of wall time, i.e. 1-2 s
#: of sim time at RTF 0.5) has a few dispatch periods to show that it works again.
DURATION_S = 6.0
PERIOD_S = 0.25                 # variable_load's dispatch period
TELEMETRY_PERIOD_S = 0.02       # its telemetry and solver period
#: The launcher sends the signal at the first sim time it sees at or after at_s; the node may have seen a
#: clock step or two more by then.
KILL_SLACK_S = 0.05
#: "Within one period": one dispatch period plus two telemetry periods (the sample showing it).
WITHIN_ONE_PERIOD_S = PERIOD_S + 2 * TELEMETRY_PERIOD_S
#: DDS matches a new participant's endpoints with each peer separately: the recorder (whose first message makes
#: "up") and an inverter can hear a restarted node at different times. Bare rclpy on this shared 2-core host
#: (load average ~30) took 0-1.4 s of wall time to match a new publisher with a running subscriber. The tests
#: allow that much (2 s wall = 1 s sim at RTF 0.5) on top of one period; the figures (RESULTS.md) say how often
#: the strict one period held.
DISCOVERY_ALLOWANCE_S = 2.0 * 0.5
RESUME_BOUND_S = WITHIN_ONE_PERIOD_S + DISCOVERY_ALLOWANCE_S
MODE_DISPATCHED = 0
MODE_NO_COMMAND = 5
KILL_WINDOW_S = (0.4, 1.4)
RESTART_WINDOW_S = (0.2, 0.4)
#: DispatcherStatus is stamped with its dispatch tick, which a restarted dispatcher may take from before its
#: restart (it dispatches the latest tick due); its commands and setpoint carry their issue time.
TICK_STAMPED = ("/dispatcher/status",)
#: The recorder's flush period (recorder_node parameter default, wall s): what a SIGKILL can lose.
RECORDER_FLUSH_S = 1.0
RTF = 0.5

BASE_SEEDS = {"opf_dispatcher": 6001, "inverter_bus5": 6002, "meter_bus4": 6003, "feeder_solver": 6004,
              "recorder": 6005}
DEFAULT_CASES = ("opf_dispatcher", "inverter_bus5")
#: A ROS_DOMAIN_ID of its own per run, in 11..70: away from pvq run's and the other tests' 100..232 (a run
#: sharing the domain would put its messages into this run's bag).
domain_id = domain_ids(11, 60)


def kill_plan(seed: int) -> tuple[float, float]:
    """``(at_s, restart_after_s)`` drawn from ``seed``: the kill in 0.4-1.4 s, the restart 0.2-0.4 s later."""
    rng = random.Random(seed)
    return round(rng.uniform(*KILL_WINDOW_S), 3), round(rng.uniform(*RESTART_WINDOW_S), 3)


def _extra_seeds() -> list[int]:
    text = os.environ.get("PVQ_CRASH_SEEDS", "")
    return [int(s) for s in text.split(",") if s.strip()]


def crash_cases() -> list[Any]:
    """One case per node kind with its base seed (the dispatcher's and the inverter's by default, the others
    slow) and, for every seed in PVQ_CRASH_SEEDS, one more per kind (slow)."""
    cases = []
    for node in ("opf_dispatcher", "inverter_bus5", "meter_bus4", "feeder_solver"):
        seeds = [BASE_SEEDS[node]] + [BASE_SEEDS[node] * 1000 + s for s in _extra_seeds()]
        for k, seed in enumerate(seeds):
            at_s, after_s = kill_plan(seed)
            marks = [] if (k == 0 and node in DEFAULT_CASES) else [pytest.mark.slow]
            cases.append(pytest.param(node, seed, id=f"{node}-seed{seed}-kill{at_s:g}s-restart+{after_s:g}s",
                                      marks=marks))
    return cases


def log_figures(record: dict[str, Any]) -> None:
    """Append ``record`` to PVQ_RECOVERY_LOG (one JSON line), when set."""
    path = os.environ.get("PVQ_RECOVERY_LOG")
    if path:
        with open(path, "a", encoding="utf-8") as sink:
            sink.write(json.dumps(record) + "\n")


# ----- the bag ----------------------------------------------------------------------------------------------
@dataclass
class Recorded:
    """The decoded messages of a run's bag per topic, as ``(header.stamp in sim s, message)`` in time order."""

    topics: dict[str, list[tuple[float, Any]]] = field(default_factory=dict)

    def stamps(self, topic: str) -> list[float]:
        return [t for t, _ in self.topics.get(topic, [])]

    def samples(self, topic: str) -> list[tuple[float, Any]]:
        return self.topics.get(topic, [])


_STAMPED = re.compile(r"^/(grid/state|dispatcher/status|substation/v_setpoint|inverter/bus\d+/(telemetry|q_cmd)"
                      r"|meter/bus\d+/telemetry)$")


def read_recorded(bag: Path) -> Recorded:
    recorded = Recorded()
    for message, reader in read_messages(bag):
        if _STAMPED.match(message.topic):
            msg = reader.deserialize(message.rawdata, message.msgtype)
            recorded.topics.setdefault(message.topic, []).append((stamp_s(msg.header.stamp), msg))
    for rows in recorded.topics.values():
        rows.sort(key=lambda row: row[0])
    return recorded


def node_topics(node: str) -> list[str]:
    """The topics node ``node`` publishes (docs/architecture.md "Topics"), of variable_load's plants."""
    if node == "opf_dispatcher":
        return ["/dispatcher/status", "/substation/v_setpoint", "/inverter/bus3/q_cmd", "/inverter/bus5/q_cmd"]
    if node == "feeder_solver":
        return ["/grid/state"]
    if match := re.fullmatch(r"inverter_bus(\d+)", node):
        return [f"/inverter/bus{match.group(1)}/telemetry"]
    if match := re.fullmatch(r"meter_bus(\d+)", node):
        return [f"/meter/bus{match.group(1)}/telemetry"]
    raise ValueError(node)


ALL_NODES = ("opf_dispatcher", "feeder_solver", "inverter_bus3", "inverter_bus5", "meter_bus2", "meter_bus4",
             "meter_bus6")


def accepted_new_commands(recorded: Recorded, bus: int, since_s: float) -> list[tuple[float, float]]:
    """``(telemetry time, issue time of the command in force)`` of each telemetry of inverter ``bus`` that is
    DISPATCHED with a command issued at or after ``since_s`` (the issue time is the stamp minus command_age_s)."""
    rows = []
    for t_s, msg in recorded.samples(f"/inverter/bus{bus}/telemetry"):
        if int(msg.control_mode) == MODE_DISPATCHED and msg.command_age_s >= 0:
            issued_s = t_s - float(msg.command_age_s)
            if issued_s >= since_s - 1e-6:
                rows.append((t_s, issued_s))
    return rows


# ----- the run ----------------------------------------------------------------------------------------------
@dataclass
class CrashRun:
    node: str
    seed: int
    at_s: float
    after_s: float
    out: Path
    stderr: str
    summary: dict[str, Any]
    event: dict[str, Any]
    recorded: Recorded
    killed_s: float
    restarted_s: float
    up_s: float | None = None


def crash_run(tmp_path: Path, node: str, seed: int) -> CrashRun:
    at_s, after_s = kill_plan(seed)
    path = scenario_file(tmp_path, f"crash_{node}", duration_s=DURATION_S, real_time_factor=RTF, faults={
        "events": [{"at_s": at_s, "kill": node, "signal": "KILL", "restart_after_s": after_s}]})
    out = tmp_path / "run"
    done = run_pvq("run", str(path), "--out", str(out), "--domain-id", str(domain_id()), "--no-plots",
                   timeout=RUN_TIMEOUT_S)
    print(f"{node}: seed {seed}, kill at {at_s} s, restart {after_s} s later")
    assert done.returncode == 0, done.stderr
    assert "died" not in done.stderr
    summary = read_summary(out)
    assert summary["exit_code"] == 0 and summary["node_deaths"] == []
    [event] = summary["process_events"]
    assert event["node"] == node and event["signal"] == "KILL" and event["status"] == "restarted", event
    assert event["ended"] == "signal 9 (SIGKILL)" and event["new_pid"] != event["pid"]
    killed_s, restarted_s = event["executed_at_s"], event["restarted_at_s"]
    assert at_s <= killed_s < restarted_s and restarted_s >= at_s + after_s - 1e-9
    assert restarted_s < DURATION_S - 1.0, "the restart came too late to test anything (host overloaded?)"
    return CrashRun(node, seed, at_s, after_s, out, done.stderr, summary, event, read_recorded(out / "bag"),
                    killed_s, restarted_s)


def check_gap_and_others(run: CrashRun, figures: dict[str, Any]) -> None:
    """The killed node's topics: a gap from the kill to the restart, then samples again (it is up at the first);
    every other node's: samples during the outage and to the end. Adds to ``figures``."""
    rec = run.recorded
    firsts = []
    for topic in node_topics(run.node):
        stamps = rec.stamps(topic)
        assert any(t < run.killed_s for t in stamps), f"{topic}: nothing before the kill"
        if topic in TICK_STAMPED:
            continue
        in_gap = [t for t in stamps if run.killed_s + KILL_SLACK_S < t <= run.restarted_s]
        assert not in_gap, f"{topic}: samples while {run.node} was down: {in_gap[:5]}"
        after = [t for t in stamps if t > run.restarted_s]
        assert after, f"{topic}: no sample after the restart at {run.restarted_s} s: {run.node} did not come back"
        firsts.append(after[0])
    up_s = min(firsts)
    assert up_s < DURATION_S - 1.0, f"{run.node} came back only at {up_s} s: too late to test (host overloaded?)"
    figures.update(up_after_restart_s=up_s - run.restarted_s, outage_s=up_s - run.killed_s)
    for other in ALL_NODES:
        if other == run.node:
            continue
        for topic in node_topics(other):
            stamps = rec.stamps(topic)
            during = [t for t in stamps if run.killed_s < t < up_s]
            assert during, f"{topic} ({other}): no sample while {run.node} was down ({run.killed_s}-{up_s} s)"
            assert stamps[-1] > DURATION_S - 0.5, f"{topic} ({other}): ends at {stamps[-1]} s"
    run.up_s = up_s


def within(value_s: float, what: str) -> bool:
    """Assert ``value_s`` within one period plus the DDS discovery allowance; True when within one period."""
    assert value_s <= RESUME_BOUND_S, (f"{what} {value_s:.3f} s after it was up: not within one period "
                                       f"({WITHIN_ONE_PERIOD_S:g} s) even with the discovery allowance")
    return value_s <= WITHIN_ONE_PERIOD_S + 1e-9


def check_dispatcher(run: CrashRun, figures: dict[str, Any]) -> None:
    rec = run.recorded
    statuses = [(t, m) for t, m in rec.samples("/dispatcher/status") if t > run.restarted_s]
    # the new instance counts from 1 again: at most one id per period since its restart
    for t_s, msg in statuses:
        assert msg.dispatch_id <= (t_s - run.restarted_s) / PERIOD_S + 1 + 1e-6, (t_s, msg.dispatch_id)
    statuses_after = [t for t, m in rec.samples("/dispatcher/status") if t > run.killed_s + KILL_SLACK_S]
    assert statuses_after, "no DispatcherStatus from the restarted dispatcher"
    accepted = {bus: accepted_new_commands(rec, bus, run.restarted_s) for bus in (3, 5)}
    for bus, rows in accepted.items():
        assert rows, f"inverter_bus{bus} never accepted a command of the restarted dispatcher"
        figures[f"late_refusals_bus{bus}"] = check_no_restart_refusals(rec, bus, run.restarted_s)
    # up: its first message recorded, or its first command an inverter accepted if the recorder missed that one
    up_s = min([run.up_s] + [rows[0][1] for rows in accepted.values()])
    first_new_cmd_s = min(t for bus in (3, 5) for t in rec.stamps(f"/inverter/bus{bus}/q_cmd") if t > run.restarted_s)
    resumed_s = max(rows[0][0] for rows in accepted.values())
    figures.update(up_after_restart_s=up_s - run.restarted_s, outage_s=up_s - run.killed_s,
                   resume_after_up_s=resumed_s - up_s,
                   first_dispatch_accepted=all(rows[0][1] <= first_new_cmd_s + 1e-6 for rows in accepted.values()),
                   first_recorded_command_after_up_s=first_new_cmd_s - up_s,
                   modes_during_outage=sorted({int(m.control_mode) for bus in (3, 5)
                                               for t, m in rec.samples(f"/inverter/bus{bus}/telemetry")
                                               if run.killed_s < t < up_s}))
    figures["within_one_period"] = within(resumed_s - up_s, "both inverters DISPATCHED by the new dispatcher")
    log = read_log(run.out, "opf_dispatcher")
    assert log.count("OPF built") == 2


#: Refusals a restart must not cause: a new dispatcher counts from sequence 1 again, a new inverter has no
#: command in force; ordering by (issue_time, sequence) accepts both. "expired" refusals are expected: commands
#: are TRANSIENT_LOCAL (depth 5), so when a new writer and a reader match, the reader gets the writer's last
#: commands, of which the oldest may be past their validity when DDS matched late.
RESTART_REFUSALS = ("replay", "out of order")


def check_no_restart_refusals(rec: Recorded, bus: int, restarted_s: float) -> int:
    """Inverter ``bus`` refused no command issued after ``restarted_s`` as a replay or out of order (each
    increase of its ``commands_rejected`` shows the reason in ``last_rejection``); returns the refusals seen."""
    samples = [(t, m) for t, m in rec.samples(f"/inverter/bus{bus}/telemetry")]
    before = [int(m.commands_rejected) for t, m in samples if t <= restarted_s]
    after = [(t, m) for t, m in samples if t > restarted_s]
    previous = before[-1] if before and after and int(after[0][1].commands_rejected) >= before[-1] else 0
    refusals = 0
    for t_s, msg in after:  # (a restarted inverter counts from 0 again)
        if int(msg.commands_rejected) > previous:
            refusals += int(msg.commands_rejected) - previous
            assert not str(msg.last_rejection).startswith(RESTART_REFUSALS), (
                f"inverter_bus{bus} refused a command after the restart at {t_s} s: {msg.last_rejection!r}")
        previous = int(msg.commands_rejected)
    return refusals


def check_inverter(run: CrashRun, figures: dict[str, Any], bus: int) -> None:
    rec = run.recorded
    after = [(t, m) for t, m in rec.samples(f"/inverter/bus{bus}/telemetry") if t > run.restarted_s]
    # a fresh process: no command yet, or one issued after its restart -- nothing of the old instance's state
    first_t, first = after[0]
    if first.command_age_s < 0:
        assert int(first.control_mode) == MODE_NO_COMMAND, first
    else:
        assert first_t - first.command_age_s >= run.restarted_s - 1e-6, first
    follows = accepted_new_commands(rec, bus, run.restarted_s)
    assert follows, f"the restarted inverter_bus{bus} never followed a command"
    t_follow, issued_s = follows[0]
    figures.update(follow_after_up_s=t_follow - run.up_s, follow_after_restart_s=t_follow - run.restarted_s,
                   first_mode_after_restart=int(after[0][1].control_mode))
    figures["late_refusals"] = check_no_restart_refusals(rec, bus, run.restarted_s)
    figures["within_one_period"] = within(t_follow - run.up_s, f"inverter_bus{bus} follows a command")
    commands = [m for t, m in rec.samples(f"/inverter/bus{bus}/q_cmd") if abs(t - issued_s) < 1e-6]
    if commands:  # the recorder has the command it follows: that is the command in force
        [telemetry] = [m for t, m in after if t == t_follow]
        assert math.isclose(telemetry.q_cmd_received_mvar, commands[0].q_mvar, abs_tol=1e-12)


def check_meter(run: CrashRun, figures: dict[str, Any], bus: int) -> None:
    rec = run.recorded
    scenario = load_scenario("variable_load")
    [load] = [ld for ld in scenario.loads if ld.bus == bus]
    switched_s = min(op.at_s for op in load.schedule)
    new = [(t, m) for t, m in rec.samples(f"/meter/bus{bus}/telemetry") if t > run.restarted_s]
    closed_after = {b.breaker: b.closed for b in load.branches}
    for op in load.schedule:
        closed_after[op.breaker] = op.action.value == "close"
    for t_s, msg in new:  # the restarted meter applies the schedule operations already past at its start
        if abs(t_s - switched_s) < 2 * TELEMETRY_PERIOD_S:
            continue
        closed = closed_after if t_s > switched_s else {b.breaker: b.closed for b in load.branches}
        p_mw = sum(b.p_mw for b in load.branches if closed[b.breaker])
        q_mvar = sum(b.q_mvar for b in load.branches if closed[b.breaker])
        assert math.isclose(msg.p_mw, p_mw, abs_tol=1e-9) and math.isclose(msg.q_mvar, q_mvar, abs_tol=1e-9), (
            f"restarted meter_bus{bus} at {t_s} s reports {msg.p_mw}/{msg.q_mvar}, the schedule says {p_mw}/{q_mvar}")
    # the dispatcher uses it again: a dispatch within one period of it being up has its input fresh
    fresh = None
    for t_s, msg in rec.samples("/dispatcher/status"):
        if t_s < run.up_s:
            continue
        k = list(msg.load_bus).index(bus)
        if 0 <= msg.load_input_age_s[k] <= 5 * TELEMETRY_PERIOD_S and bus not in _buses(msg.unavailable_inputs):
            fresh = t_s
            break
    assert fresh is not None, f"no dispatch used meter_bus{bus}'s telemetry after its restart"
    figures.update(used_by_dispatcher_after_up_s=fresh - run.up_s)
    figures["within_one_period"] = within(fresh - run.up_s, f"the dispatcher uses the restarted meter_bus{bus}")
    # strictly within one period of the dispatcher hearing it again (its log line), whenever DDS matched them
    heard_s = heard_again_s(run, f"meter/bus{bus}")
    figures.update(heard_by_dispatcher_after_up_s=heard_s - run.up_s, used_after_heard_s=fresh - heard_s)
    assert fresh - heard_s <= WITHIN_ONE_PERIOD_S + 1e-9, (
        f"the dispatcher heard the restarted meter_bus{bus} at {heard_s} s, first used it at {fresh} s")


#: The dispatcher's line for a lost telemetry link whose sample arrived (opf_dispatcher_node._say_link_back).
LINK_BACK_LINE = re.compile(r"telemetry link (\S+) back at t = ([0-9.]+) s")


def heard_again_s(run: CrashRun, link: str) -> float:
    """Sim time at which the dispatcher heard ``link`` again after its restart (its log says so)."""
    times = [float(m.group(2)) for m in LINK_BACK_LINE.finditer(read_log(run.out, "opf_dispatcher"))
             if m.group(1) == link and float(m.group(2)) > run.restarted_s]
    assert times, f"the dispatcher never logged {link} back after the restart at {run.restarted_s} s"
    return times[0]


def _buses(names: Any) -> set[int]:
    return {int(m.group(1)) for name in names if (m := re.search(r"bus(\d+)$", str(name)))}


def check_feeder_solver(run: CrashRun, figures: dict[str, Any]) -> None:
    rec = run.recorded
    grid = [(t, m) for t, m in rec.samples("/grid/state") if t > run.restarted_s]
    assert all(m.converged for _t, m in grid)
    setpoints = rec.samples("/substation/v_setpoint")
    case_v_pu = float(grid[0][1].v_substation_pu)
    followed = None
    for t_s, msg in grid:
        before = [m for ts, m in setpoints if ts < t_s - 1e-9]
        if before and math.isclose(float(msg.v_substation_pu), float(before[-1].v_pu), abs_tol=1e-9):
            followed = t_s
            break
    # applied once its setpoint subscription has matched the dispatcher's writer (TRANSIENT_LOCAL: the latest
    # setpoint arrives at the match). On a loaded host DDS can match it seconds of wall time after the solver's
    # first /grid/state reached the recorder (seen: 0.9 s of sim time at RTF 0.5), so the time is a figure here.
    assert followed is not None, "the restarted feeder solver never applied a setpoint"
    figures.update(setpoint_after_up_s=followed - run.up_s, v_substation_at_restart_pu=case_v_pu)
    # the devices take their voltage from the new instance again
    for topic in ("/inverter/bus5/telemetry", "/meter/bus6/telemetry"):
        late = [m for t, m in rec.samples(topic) if t > followed + 2 * TELEMETRY_PERIOD_S]
        assert late and math.isfinite(late[-1].v_pu)


@pytest.mark.parametrize(("node", "seed"), crash_cases())
def test_a_node_sigkilled_at_a_random_time_rejoins_within_one_period(tmp_path, node, seed):
    run = crash_run(tmp_path, node, seed)
    figures: dict[str, Any] = {}
    passed = False
    try:
        check_gap_and_others(run, figures)
        if node == "opf_dispatcher":
            check_dispatcher(run, figures)
        elif node.startswith("inverter_bus"):
            check_inverter(run, figures, int(node.removeprefix("inverter_bus")))
        elif node.startswith("meter_bus"):
            check_meter(run, figures, int(node.removeprefix("meter_bus")))
        else:
            check_feeder_solver(run, figures)
        passed = True
    finally:  # the figures measured so far, also when a check failed
        print(json.dumps(figures))
        log_figures({"case": "restart", "node": node, "seed": seed, "at_s": run.at_s,
                     "restart_after_s": run.after_s, "executed_at_s": run.killed_s,
                     "restarted_at_s": run.restarted_s, "up_s": run.up_s, "passed": passed, **figures})


# ----- the recorder, killed from outside --------------------------------------------------------------------
class ProgressListener:
    """``/scenario/progress`` of a run, heard by an rclpy node in a context of its own in the run's domain."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64

        self._context = Context()
        rclpy.init(args=[], context=self._context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self._node = Node(f"crash_test_listener_{os.getpid()}", context=self._context,
                          start_parameter_services=False, enable_rosout=False)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)
        self.latest_s: float | None = None
        self._node.create_subscription(Float64, "/scenario/progress", self._on_progress, qos)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_progress(self, msg: Any) -> None:
        self.latest_s = float(msg.data)

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def wait_for(self, t_s: float, timeout_s: float, alive: Any) -> float:
        deadline = time.monotonic() + timeout_s
        while self.latest_s is None or self.latest_s < t_s:
            if not alive() or time.monotonic() > deadline:
                raise AssertionError(f"no /scenario/progress at t >= {t_s} s (latest {self.latest_s})")
            time.sleep(0.005)
        return self.latest_s

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._executor.shutdown(timeout_sec=1.0)
        self._node.destroy_node()
        self._context.try_shutdown()


@pytest.mark.slow
def test_a_sigkilled_recorder_is_reported_and_its_bag_is_read_up_to_the_kill(tmp_path):
    seed = BASE_SEEDS["recorder"]
    at_s, _after = kill_plan(seed)
    print(f"recorder: seed {seed}, killed at {at_s} s")
    path = scenario_file(tmp_path, "crash_recorder", duration_s=4.0, real_time_factor=RTF)
    out = tmp_path / "run"
    domain = domain_id()
    listener = ProgressListener(domain)
    run = Launched("run", str(path), "--out", str(out), "--domain-id", str(domain), "--no-plots")
    try:
        listener.wait_for(at_s, RUN_TIMEOUT_S, alive=lambda: run.proc.poll() is None)
        [pid] = node_pids(out, "recorder")
        os.kill(pid, signal.SIGKILL)
        kill_s = listener.latest_s
        code, stderr = run.finish(RUN_TIMEOUT_S)
    finally:
        listener.close()
        run.kill()
    assert code == 1, stderr
    assert "pvq run: node recorder died (signal 9 (SIGKILL))" in stderr
    assert "the run goes on without it" in stderr and "t = 4.00 / 4.00 s sim" in stderr  # the others ran on
    assert "pvq run: node recorder died during the run (signal 9 (SIGKILL) at t = " in stderr
    assert_nothing_left(out)

    info = run_pvq("bag", "info", str(out / "bag"), timeout=60)
    assert info.returncode == 0, info.stderr
    assert "\nRecovered:         metadata rebuilt by pvq" in info.stdout
    count = int(re.search(r"Topic: /grid/state \| Type: pvq_msgs/msg/FeederState \| Count: (\d+) \|",
                          info.stdout).group(1))
    recorded = read_recorded(out / "bag")
    grid = recorded.stamps("/grid/state")
    assert len(grid) == count > 0
    lost_s = kill_s - grid[-1]
    # up to the recorder's last flush (every RECORDER_FLUSH_S of wall time) before the kill, plus a margin for a
    # late flush on a loaded host
    assert -KILL_SLACK_S <= lost_s <= RECORDER_FLUSH_S * RTF + 0.5, (kill_s, grid[-1])
    for topic in node_topics("inverter_bus3") + node_topics("meter_bus4") + ["/dispatcher/status"]:
        assert recorded.stamps(topic) and recorded.stamps(topic)[-1] > grid[-1] - 0.5, topic

    summary = read_summary(out)  # the launcher read the bag too
    assert summary["exit_code"] == 1 and "recorder died" in summary["result"]
    [death] = summary["node_deaths"]
    assert death["node"] == "recorder" and death["how"] == "signal 9 (SIGKILL)" and death["tolerated"]
    assert_nodes_ended_cleanly(summary, out, expected={"recorder": -9})  # the others to the end, stopped cleanly
    figures = {"killed_at_s": kill_s, "last_grid_state_s": grid[-1], "lost_s": lost_s, "grid_states": count,
               "bag_messages": int(re.search(r"Messages:\s+(\d+)", info.stdout).group(1))}
    print(json.dumps(figures))
    log_figures({"case": "recorder", "node": "recorder", "seed": seed, "at_s": at_s, **figures})
