"""``pvq run`` with test hosts (issues 5 and 7): nodes in network namespaces of their own, and real link faults.

The scenario key ``faults.network`` makes the launcher run the named nodes each in a network namespace
(pvq_nodes.launch.netns, docs/multi-host.md) joined to the root namespace by a veth pair and a bridge, and
execute link down/up and packet loss at sim time. These tests run real ``pvq run`` subprocesses (own
ROS_DOMAIN_ID each) and check exit code, bag, summary, logs and -- while a run goes on -- the network namespace
of the node processes in /proc. After every run no namespace, link or state file of the run's tag is left.

Needs root, ``ip`` and ``nft`` (skipped with the reason otherwise), except the plan checks and the refusal
without root, which run everywhere.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

import pytest

from pvq_nodes.core.scenario import load_fault_preset, load_scenario
from pvq_nodes.launch import netns
from pvq_nodes.launch.plan import plan_run
from pvq_nodes.report import load_series
from pvq_nodes.report.summary import stamp_s
from pvq_nodes.ros.bag import read_messages
from tests.system.helpers import (Launched, assert_none_left, assert_nodes_ended_cleanly, command_lines, dispatch_at,
                                  domain_ids, injections, messages, pvq_command, read_log, read_summary, run_pvq,
                                  scenario_file)

UNAVAILABLE = netns.netns_unavailable_reason()
pytestmark = [pytest.mark.netns, pytest.mark.ros]
#: The runs with test hosts; the plan checks and the refusal without root run everywhere.
needs_netns = pytest.mark.skipif(UNAVAILABLE is not None, reason=f"netns test hosts unavailable: {UNAVAILABLE}")

RUN_TIMEOUT_S = 300
# thesis 5.3 at the dispatches (as tests/system/test_grouped_run.py): both at +0.5, then Bus5 less, then absorbing
EXPECTED = {0.5: (0.4999, 0.4999), 1.0: (0.4999, 0.2775), 1.5: (0.1851, -0.4999)}
MODE_DISPATCHED, MODE_HOLD_LAST = 0, 1
LINK_OK, LINK_LOST = 0, 2
#: Seconds of wall time within which DDS delivery resumed after link-up: ~0.3 s measured for a short cut by
#: tests/ros/test_netns.py, 0.44 s in a loaded run here. The bound is the 1 s (rtf 0.5: 2 s wall) of sim time
#: checked below, generous for CPU noise.
RESUME_BOUND_SIM_S = 1.0
#: Sim seconds after a link action's recorded time within which it may still not have taken effect: the action
#: is recorded when the launcher starts the ``ip`` command, and on a loaded host bus5 still got /clock and sent
#: telemetry stamped 0.055-0.065 s later (RTF 0.5: 0.13 s of wall time).
ACTION_EFFECT_SIM_S = 0.1
#: A ROS_DOMAIN_ID per run in 201..232 (as the other system tests; offset so that they rarely meet).
domain_id = domain_ids(201, 32, offset=24)


def node_processes(out: Path) -> dict[str, int]:
    """node name -> pid of this run's node processes that run Python already (``ip netns exec`` has exec'd)."""
    params = str(out / "params.yaml").encode()
    found = {}
    for pid, raw in command_lines():
        argv = raw.split(b"\0")
        if params in argv and Path(argv[0].decode(errors="replace")).name.startswith("python"):
            for arg in argv:
                if arg.startswith(b"__node:="):
                    found[arg.decode().split("=", 1)[1]] = pid
    return found


def run_tag(summary: dict) -> str:
    """The test hosts' tag of a run, from its namespace names (``pvq-<tag>-<k>``)."""
    [tag] = {info["namespace"].rsplit("-", 1)[0].removeprefix("pvq-") for info in summary["network_hosts"].values()}
    return tag


def assert_nothing_left(out: Path, tag: str | None) -> None:
    """No process of the run, and no namespace, link or state file of its tag."""
    assert_none_left(lambda: node_processes(out))
    if tag is None:
        return
    namespaces = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    links = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True, check=True).stdout
    assert f"pvq-{tag}" not in namespaces, namespaces
    assert f"pvq-{tag}" not in links, links
    assert not list(netns.STATE_DIR.glob(f"pvq-{tag}*"))


# ----- the plan (no root needed) ------------------------------------------------------------------------------
def test_plan_runs_only_the_hosts_in_namespaces_and_changes_nothing_without_hosts(tmp_path):
    plain = plan_run(load_scenario("variable_load"), tmp_path / "plain", domain_id=210)
    assert plain.test_hosts is None and plain.hosts == () and not plain.watches_clock
    assert all(spec.argv_prefix == () for spec in plain.specs)
    assert "FASTDDS_BUILTIN_TRANSPORTS" not in plain.env
    assert plain.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

    plan = plan_run(load_scenario("multi_host"), tmp_path / "multi", domain_id=210)
    assert plan.hosts == ("opf_dispatcher", "inverter_bus3", "inverter_bus5")
    for name in plan.node_names:
        prefix = plan.spec(name).argv_prefix
        if name in plan.hosts:
            assert prefix[1:3] == ("netns", "exec") and prefix[3] == plan.test_hosts.namespace(name), prefix
        else:
            assert prefix == (), name
    assert plan.env["FASTDDS_BUILTIN_TRANSPORTS"] == "UDPv4"
    assert plan.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert plan.expected_subscribers == plain.expected_subscribers  # no network actions: no launcher /clock
    cut = load_scenario("variable_load", overrides={"faults": load_fault_preset("bus5_link_cut")})
    cut_plan = plan_run(cut, tmp_path / "cut", domain_id=210)
    assert cut_plan.watches_clock and cut_plan.expected_subscribers == plain.expected_subscribers + 1
    assert [(a.at_s, a.link) for a in cut_plan.network_actions] == [(0.6, "down"), (1.4, "up")]


def test_grouped_devices_keep_a_host_node_in_a_process_of_its_own(tmp_path):
    scenario = load_scenario("variable_load", overrides={
        "processes": {"mode": "grouped", "devices_per_process": 5},
        "faults": {"network": {"hosts": ["inverter_bus5", "meter_bus4"]}}})
    plan = plan_run(scenario, tmp_path / "run", domain_id=210)
    groups = [spec for spec in plan.specs if spec.name.startswith("devices")]
    assert groups and all("inverter_bus5" not in g.ros_nodes and "meter_bus4" not in g.ros_nodes for g in groups)
    assert all(g.argv_prefix == () for g in groups)
    assert plan.spec("inverter_bus5").argv_prefix and plan.spec("meter_bus4").argv_prefix
    assert sorted(n for g in groups for n in g.ros_nodes) == ["inverter_bus3", "meter_bus2", "meter_bus6"]


def test_a_dispatcher_host_in_local_mode_is_no_host(tmp_path):
    scenario = load_scenario("multi_host", overrides={"dispatch": {"mode": "local"}})
    plan = plan_run(scenario, tmp_path / "run", domain_id=210)
    assert plan.hosts == ("inverter_bus3", "inverter_bus5") and "opf_dispatcher" not in plan.node_names


def _without_root() -> list[str]:
    """A prefix that runs a command as a user other than root, whatever the folder the clone sits in: a new
    user namespace (``unshare --user``: uid 65534 inside, no capabilities, files still opened as their owner),
    so a clone in a 0700 home folder stays readable; [] when not root. Skips when neither works."""
    if os.geteuid() != 0:
        return []
    if shutil.which("unshare") is not None:
        probe = subprocess.run(["unshare", "--user", "id", "-u"], capture_output=True, text=True, timeout=30)
        if probe.returncode == 0 and probe.stdout.strip() != "0":
            return ["unshare", "--user"]
    pytest.skip("root, and no user namespace (unshare --user) to drop root for this check")


def test_refused_with_one_line_and_exit_2_without_root(tmp_path):
    out = tmp_path / "never"
    argv = [*_without_root(), *pvq_command("run", "multi_host", "--out", str(out), "--domain-id", str(domain_id()))]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd="/")
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("pvq: error: multi_host.yaml: faults.network.hosts (opf_dispatcher, "
                               "inverter_bus3, inverter_bus5) need network namespaces"), lines[0]
    assert "need root" in lines[0]
    assert not out.exists()


# ----- multi_host: the parts on different (emulated) machines --------------------------------------------------
@needs_netns
def test_dispatcher_and_inverters_on_hosts_of_their_own_give_the_thesis_dispatches(tmp_path):
    out = tmp_path / "run"
    run = Launched("run", "multi_host", "--out", str(out), "--domain-id", str(domain_id()), "--no-plots")
    hosts = ("opf_dispatcher", "inverter_bus3", "inverter_bus5")
    try:
        # while it runs: the host nodes' processes are in network namespaces of their own, the others in ours
        pids = run.wait_for(lambda: (found := node_processes(out)) and {*hosts, "feeder_solver"} <= set(found)
                            and found, RUN_TIMEOUT_S, "node processes")
        own = os.readlink("/proc/self/ns/net")
        spaces = {name: os.readlink(f"/proc/{pids[name]}/ns/net") for name in (*hosts, "feeder_solver")}
        interfaces = {name: {ln.split(":")[0].strip() for ln in Path(f"/proc/{pids[name]}/net/dev").read_text()
                             .splitlines()[2:]} for name in (*hosts, "feeder_solver")}
        code, stderr = run.finish(RUN_TIMEOUT_S)
    finally:
        run.kill()
    assert code == 0, stderr[-3000:]
    assert spaces["feeder_solver"] == own
    assert len({spaces[h] for h in hosts} | {own}) == 4, spaces  # three namespaces, none the root one
    summary = read_summary(out)
    table = summary["network_hosts"]
    assert list(table) == list(hosts)
    for host in hosts:  # a host sees its loopback and its end of the veth only
        assert interfaces[host] == {"lo", f"{table[host]['namespace']}h"}, interfaces[host]
        log = read_log(out, host)
        assert f"network namespace {table[host]['namespace']}, address {table[host]['address']}/24" in log
    assert any(name.endswith("-br") for name in interfaces["feeder_solver"])
    assert len({info["address"] for info in table.values()}) == 3
    assert summary["network_actions"] == []
    assert len(summary["nodes"]) == 9
    assert_nodes_ended_cleanly(summary, out)
    for t_s, (q3, q5) in EXPECTED.items():
        d = dispatch_at(summary, t_s)
        assert d["q_cmd_mvar"]["3"] == pytest.approx(q3, abs=2e-3)
        assert d["q_cmd_mvar"]["5"] == pytest.approx(q5, abs=2e-3)
    series = load_series(out / "bag")  # the recorder (root) got the hosts' telemetry and commands
    for bus in (3, 5):
        assert len(series.inverters[bus]) > 30 and series.inverters[bus][-1].t_s > 1.9
        assert series.inverters[bus][-1].control_mode == MODE_DISPATCHED
    assert "test hosts on bridge" in stderr
    assert_nothing_left(out, run_tag(summary))


# ----- a real link cut --------------------------------------------------------------------------------------------
@needs_netns
def test_link_cut_of_bus5_is_seen_by_both_ends_and_commands_are_followed_after_it(tmp_path, record_property):
    # 3 s instead of 2: 1.6 s of sim time (3.2 s wall) after link-up to see the recovery on a loaded machine
    path = scenario_file(tmp_path, "bus5_link_cut", duration_s=3.0, faults=load_fault_preset("bus5_link_cut"))
    out = tmp_path / "run"
    domain = domain_id()
    done = run_pvq("run", str(path), "--out", str(out), "--domain-id", str(domain), "--no-plots",
                   timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = read_summary(out)
    down, up = summary["network_actions"]
    assert (down["host"], down["link"], down["status"]) == ("inverter_bus5", "down", "done")
    assert (up["host"], up["link"], up["status"]) == ("inverter_bus5", "up", "done")
    # executed at the first sim time the launcher saw at or after the scheduled one
    assert 0.6 <= down["executed_at_s"] < 0.7 and 1.4 <= up["executed_at_s"] < 1.5
    assert 0 < down["wall_s"] < up["wall_s"]
    down_s, up_s = down["executed_at_s"], up["executed_at_s"]

    # the recorder (root namespace) receives nothing of bus5's telemetry while the link is down; bus3's goes on.
    # Judged by the recorder's receive times against its /clock: with the veth taken down (before issue 15) the
    # root side's kernel queued the packets addressed to the cut host (neighbour resolution) and delivered them
    # when the link returned, so bus5 could get a late /clock sample from inside the cut and stamp one sample
    # with that time -- after the link was back. The nftables cut of the SCADA domain drops them instead.
    bag = out / "bag"
    tel5 = messages(bag, "/inverter/bus5/telemetry")
    t5 = [stamp_s(m.header.stamp) for m in tel5]
    received5 = [meta.timestamp_ns for meta, _ in read_messages(bag, ["/inverter/bus5/telemetry"])]
    clock = [(meta.timestamp_ns, stamp_s(reader.deserialize(meta.rawdata, meta.msgtype).clock))
             for meta, reader in read_messages(bag, ["/clock"])]
    wall_down_ns = next(wall for wall, t in clock if t >= down_s + ACTION_EFFECT_SIM_S)
    wall_up_ns = next(wall for wall, t in clock if t >= up_s)
    assert [t for t in t5 if t < down_s]
    assert not [w for w in received5 if wall_down_ns < w < wall_up_ns], "bus5 telemetry received during the cut"
    late = [t for t, w in zip(t5, received5) if down_s + ACTION_EFFECT_SIM_S < t < up_s]
    assert len(late) <= 2 and all(w >= wall_up_ns for t, w in zip(t5, received5)
                                  if down_s + ACTION_EFFECT_SIM_S < t < up_s)
    t3 = [stamp_s(m.header.stamp) for m in messages(bag, "/inverter/bus3/telemetry")]
    assert len([t for t in t3 if down_s + ACTION_EFFECT_SIM_S < t < up_s]) >= 5
    resumed = [m for m in tel5 if stamp_s(m.header.stamp) >= up_s]
    assert resumed, "no bus5 telemetry after the link came back"
    resume_s = stamp_s(resumed[0].header.stamp) - up_s
    record_property("telemetry_resumed_after_link_up_sim_s", round(resume_s, 3))
    print(f"bus5 telemetry resumed {resume_s:.3f} s sim ({resume_s / 0.5:.3f} s wall) after link up")
    assert resume_s <= RESUME_BOUND_SIM_S

    # the dispatcher (root) marks bus5's telemetry link lost during the cut, bus3's not, and OK again after it
    statuses = messages(bag, "/dispatcher/status")
    def link5(status):
        return int(status.inverter_link_state[list(status.inverter_bus).index(5)])
    during = [s for s in statuses if down_s + 0.1 < stamp_s(s.header.stamp) < up_s]
    assert len(during) >= 2 and all(link5(s) == LINK_LOST for s in during), [link5(s) for s in during]
    assert all(int(s.inverter_link_state[list(s.inverter_bus).index(3)]) == LINK_OK for s in during)
    late = [s for s in statuses if stamp_s(s.header.stamp) > up_s + RESUME_BOUND_SIM_S]
    assert late and all(link5(s) == LINK_OK and all(s.inverter_available) for s in late)
    assert "telemetry link inverter/bus5 lost" in read_log(out, "opf_dispatcher")

    # the physics plane is not the SCADA link (issue 15): bus5 kept its clock and its coupling into the feeder
    # throughout the cut -- every one of its steps is in the bag, recorded from the physics domain -- and the
    # feeder solved with them
    phys5 = [stamp_s(m.header.stamp) for m in injections(bag, 5, load=False)]
    in_cut = [t for t in phys5 if down_s + ACTION_EFFECT_SIM_S < t < up_s]
    expected_steps = (up_s - down_s - ACTION_EFFECT_SIM_S) / 0.02
    assert len(in_cut) >= 0.9 * expected_steps, (len(in_cut), expected_steps)
    # ... so its reversion timer ran on: the last command before the cut went stale 0.75 s after its issue and
    # the inverter reverted to its fallback inside the cut
    log5 = read_log(out, "inverter_bus5")
    reverted = [float(t) for t in re.findall(r"t = ([\d.]+) s: control mode dispatched -> (?!dispatched)", log5)]
    assert any(down_s < t < up_s for t in reverted), log5[-3000:]

    # the inverter (in its namespace) lost the command link, and follows the commands again after it
    assert re.search(r"command deadline missed .*: link lost|the command writer is no longer alive", log5)
    assert log5.index("link down on this test host at t = ") < log5.index("link lost") \
        < log5.index("link up on this test host at t = ")
    first, last = netns.dds_port_range(domain)  # the cut is of the SCADA domain's ports, and says so
    assert f"(faults.network.actions[0]; SCADA domain {domain}: UDP {first}-{last} only) ----" in log5
    last = statuses[-1]
    q5_last = float(last.q_cmd_mvar[list(last.inverter_bus).index(5)])
    after = [m for m in resumed if stamp_s(m.header.stamp) > up_s + RESUME_BOUND_SIM_S]
    assert after and all(m.control_mode == MODE_DISPATCHED and m.link_state == LINK_OK for m in after)
    assert after[-1].q_cmd_mvar == pytest.approx(q5_last, abs=2e-3)
    assert after[-1].q_cmd_mvar == pytest.approx(-0.4999, abs=2e-3)  # thesis 5.3: Bus5 absorbing at the end
    assert_nodes_ended_cleanly(summary, out)
    assert_nothing_left(out, run_tag(summary))


# ----- real packet loss ----------------------------------------------------------------------------------------------
@needs_netns
def test_packet_loss_on_bus5_drops_telemetry_but_commands_arrive(tmp_path, record_property):
    # the bus5_packet_loss preset (30 % each way) from 0.3 s, after the first command, to the end (3 s): with the
    # loss from t = 0 the DDS matching of the command link itself can take seconds (once the first command
    # arrived 3.5 s wall late), which would leave too little of a short run to look at the commands
    faults = load_fault_preset("bus5_packet_loss")
    assert [a["loss_pct"] for a in faults["network"]["actions"]] == [30]
    faults["network"]["actions"][0]["at_s"] = 0.3
    path = scenario_file(tmp_path, "bus5_packet_loss", duration_s=3.0, faults=faults)
    out = tmp_path / "run"
    run = Launched("run", str(path), "--out", str(out), "--domain-id", str(domain_id()), "--no-plots")
    try:
        # while it runs: the nftables table is in bus5's namespace
        namespace = run.wait_for(lambda: next((m.group(1) for ln in run.lines if (m := re.search(
            r"inverter_bus5 [\d.]+ \((pvq-[a-z0-9]+-0)\)", ln))), None), RUN_TIMEOUT_S, "the test hosts line")
        rules = run.wait_for(lambda: subprocess.run(
            ["ip", "netns", "exec", namespace, "nft", "list", "table", "inet", netns.LOSS_TABLE],
            capture_output=True, text=True).stdout, RUN_TIMEOUT_S, "the loss table")
        code, stderr = run.finish(RUN_TIMEOUT_S)
    finally:
        run.kill()
    assert code == 0, stderr[-3000:]
    assert "numgen random mod 10000 < 3000 drop" in rules
    summary = read_summary(out)
    [action] = summary["network_actions"]
    assert action["loss_pct"] == 30.0 and action["status"] == "done" and 0.3 <= action["executed_at_s"] < 0.5
    lossy_from_s = action["executed_at_s"]

    # best-effort telemetry from bus5 arrives with gaps: fewer samples than from bus3 (same period, root)
    bag = out / "bag"
    tel5 = messages(bag, "/inverter/bus5/telemetry")
    n3 = len([m for m in messages(bag, "/inverter/bus3/telemetry") if stamp_s(m.header.stamp) > lossy_from_s])
    share = len([m for m in tel5 if stamp_s(m.header.stamp) > lossy_from_s]) / n3
    record_property("bus5_over_bus3_telemetry", round(share, 3))
    print(f"bus5 telemetry after the loss began: {share:.2f} of bus3's {n3} samples (30 % loss: expected 0.7)")
    assert 0.3 < share < 0.9
    # the first dispatches, before any command could be late (the later ones may differ: a command held up
    # behind a lost one can make bus5 revert to its fallback, which the OPF then takes into account)
    d = dispatch_at(summary, 0.5)
    assert d["q_cmd_mvar"]["3"] == pytest.approx(EXPECTED[0.5][0], abs=2e-3)
    assert d["q_cmd_mvar"]["5"] == pytest.approx(EXPECTED[0.5][1], abs=2e-3)
    assert all(d["success"] for d in summary["dispatches"])
    # reliable commands crossed the lossy link: commands issued after the loss began were in force at bus5, in
    # the order issued (issue time = stamp - command_age_s); a command refused was refused only for being late
    issued = [round(stamp_s(m.header.stamp) - m.command_age_s, 3) for m in tel5 if m.command_age_s >= 0]
    assert issued == sorted(issued)
    after_loss = sorted({t for t in issued if t > lossy_from_s})
    assert len(after_loss) >= 3 and after_loss[-1] >= 1.0, sorted(set(issued))
    assert all(m.last_rejection == "" or m.last_rejection.startswith("expired") for m in tel5), \
        {m.last_rejection for m in tel5}
    commands = [stamp_s(m.issue_time) for m in messages(bag, "/inverter/bus5/q_cmd")]
    lag_s = max(commands) - issued[-1]
    record_property("commands_in_force_of_issued", f"{len(set(issued))}/{len(commands)}")
    print(f"bus5: {len(set(issued))} of {len(commands)} commands seen in force; at the end the one in force was "
          f"issued {lag_s:.3f} s sim before the last one; {tel5[-1].commands_rejected} refused as late")
    assert_nodes_ended_cleanly(summary, out)
    assert_nothing_left(out, run_tag(summary))


# ----- stopped by SIGINT: the hosts are removed too ------------------------------------------------------------
@needs_netns
def test_sigint_during_start_up_removes_the_test_hosts(tmp_path):
    out = tmp_path / "run"
    run = Launched("run", "multi_host", "--out", str(out), "--domain-id", str(domain_id()), "--no-plots")
    try:
        namespace = run.wait_for(lambda: next((m.group(1) for ln in run.lines if (m := re.search(
            r"opf_dispatcher [\d.]+ \((pvq-[a-z0-9]+)-0\)", ln))), None), RUN_TIMEOUT_S, "the test hosts line")
        assert namespace in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        run.wait_for(lambda: node_processes(out), RUN_TIMEOUT_S, "a node process")
        run.proc.send_signal(signal.SIGINT)
        code, stderr = run.finish(RUN_TIMEOUT_S)
    finally:
        run.kill()
    assert code == 130, stderr
    assert "interrupted (SIGINT)" in stderr
    assert_nothing_left(out, namespace.removeprefix("pvq-"))
