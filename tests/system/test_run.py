"""The whole system as separate processes: ``pvq run`` over real DDS, checked from its bag, summary and exit code.

Each run goes into its own tmp folder with its own ROS_DOMAIN_ID. The thesis figures 5.9-5.12 are the
expectations (section 5.3 "Variable Load", 5.4 "Measurement of Objective Function"); the OPF oracle is the
``pvq opf`` command run as a separate process on the inputs each dispatch recorded.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal

import pytest

from pvq_nodes.launch.cpu_latency import CPU_LATENCY_DEVICE, limit_in_force_us
from pvq_nodes.report import load_series
from tests.system.helpers import (Launched, assert_nodes_ended_cleanly, assert_nothing_left, dispatch_at, domain_ids,
                                  node_pids, processes_mentioning, read_summary, run_pvq, scenario_file)

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 400
FINISH_TIMEOUT_S = 120          # after the stop: the launcher ends every node
NODES = ["recorder", "inverter_bus3", "inverter_bus5", "meter_bus2", "meter_bus4", "meter_bus6", "feeder_solver",
         "opf_dispatcher", "scenario_clock"]
#: A ROS_DOMAIN_ID of its own for every run of this session (201..232: away from pvq run's 100..200).
domain_id = domain_ids(201, 32)


# ----- variable load (thesis 5.3) -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def variable_load(tmp_path_factory):
    out = tmp_path_factory.mktemp("variable_load") / "run"
    done = run_pvq("run", "variable_load", "--rtf", "0.5", "--out", str(out), "--domain-id", str(domain_id()),
                   timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, f"pvq run failed ({done.returncode}):\n{done.stderr}"
    summary = read_summary(out)
    return out, summary, load_series(out / "bag"), done


def test_run_writes_bag_params_logs_summary_and_figures(variable_load):
    out, summary, series, done = variable_load
    assert (out / "bag" / "metadata.yaml").is_file() and list((out / "bag").glob("*.mcap"))
    assert (out / "params.yaml").is_file()
    for node in NODES:
        assert (out / "logs" / f"{node}.log").is_file()
    for figure in ("inverter_bus3.png", "inverter_bus5.png", "load_bus4.png", "load_bus6.png", "utility_q.png",
                   "bus_voltages.png"):
        assert (out / figure).read_bytes()[:4] == b"\x89PNG", figure
    text = (out / "summary.txt").read_text()
    assert "variable_load" in text and "dispatches:" in text
    assert summary["scenario"] == "variable_load" and summary["network"] == "thesis"
    assert summary["duration_s"] == 2.0 and summary["rtf"] == 0.5
    assert summary["nodes"] == {node: 0 for node in NODES}
    assert summary["energy_losses_kwh"] > 0
    q = summary["utility_q_mvar"]
    assert q["min"] <= q["mean"] <= q["max"]
    assert 0.8 < summary["v_min_pu"] <= summary["v_max_pu"] < 1.2
    assert [round(d["t_s"], 2) for d in summary["dispatches"]][:7] == [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75]
    assert "ROS_DOMAIN_ID=" in done.stderr
    phases = ["starting 9 processes, the recorder first", "8 nodes in the graph after", "starting the clock",
              "stopping the processes", "reading the bag", "drawing the figures"]     # start-up, teardown, report
    at = [done.stderr.find(f"pvq run: {phase}") for phase in phases]
    assert -1 not in at and at == sorted(at), done.stderr
    # the recorded series covers the run: grid states through to the end, telemetry of every device
    assert series.grid[0].t_s < 0.1 and series.grid[-1].t_s > 1.9
    assert sorted(series.inverters) == [3, 5] and sorted(series.meters) == [2, 4, 6]
    assert_nothing_left(out)


def test_the_opf_is_prepared_with_the_first_telemetry_before_the_first_dispatch(variable_load):
    out = variable_load[0]
    log = (out / "logs" / "opf_dispatcher.log").read_text()
    prepared = re.search(r"OPF prepared for the first dispatch at t = ([0-9.]+) s: (\w+), (\d+) iterations", log)
    assert prepared, log[-3000:]
    assert prepared.group(2) == "Solve_Succeeded" and 0.0 < float(prepared.group(1)) < 0.25
    assert prepared.start() < log.index("dispatch 1 at 0.25 s")


def test_both_inverters_at_maximum_before_the_bus6_change(variable_load):
    _, summary, series, _ = variable_load
    for t_s in (0.25, 0.5):
        d = dispatch_at(summary, t_s)
        assert d["q_cmd_mvar"]["3"] == pytest.approx(0.5, abs=0.02)
        assert d["q_cmd_mvar"]["5"] == pytest.approx(0.5, abs=0.02)
    for bus in (3, 5):
        window = [s for s in series.inverters[bus] if 0.4 <= s.t_s < 0.6]
        assert len(window) >= 5
        for s in window:
            assert s.q_cmd_mvar == pytest.approx(0.5, abs=0.02) and s.q_mvar == pytest.approx(0.5, abs=0.02)


def test_less_q_at_bus5_after_the_bus6_change(variable_load):
    _, summary, series, _ = variable_load
    before = dispatch_at(summary, 0.5)["q_cmd_mvar"]
    for t_s in (0.75, 1.0):
        d = dispatch_at(summary, t_s)
        assert d["q_cmd_mvar"]["5"] < before["5"] - 0.05
        assert d["q_cmd_mvar"]["3"] == pytest.approx(0.5, abs=0.02)  # Bus3 stays at its maximum
    q5 = [s.q_mvar for s in series.inverters[5] if 0.9 <= s.t_s < 1.1]
    assert q5 and max(q5) < before["5"] - 0.05


def test_bus3_minimal_and_bus5_absorbing_after_the_bus4_change(variable_load):
    _, summary, series, _ = variable_load
    late = [d for d in summary["dispatches"] if d["t_s"] >= 1.24]
    assert len(late) >= 3
    for d in late:
        assert d["q_cmd_mvar"]["3"] < 0.25, d
        assert d["q_cmd_mvar"]["5"] < 0.0, d
    measured3 = [s.q_mvar for s in series.inverters[3] if s.t_s >= 1.4]
    measured5 = [s.q_mvar for s in series.inverters[5] if s.t_s >= 1.4]
    assert measured3 and max(measured3) < 0.25
    assert measured5 and max(measured5) < 0.0


def test_inverter_q_never_outside_its_capability(variable_load):
    _, _, series, _ = variable_load
    checked = 0
    for bus, samples in series.inverters.items():
        for s in samples:
            limit = math.sqrt(max(0.0, s.s_rating_mva ** 2 - s.p_mw ** 2))
            assert abs(s.q_mvar) <= limit + 1e-6, (bus, s)
            checked += 1
    assert checked > 100


def test_every_dispatch_matches_the_opf_command_line(variable_load):
    _, summary, _, _ = variable_load
    dispatches = [d for d in summary["dispatches"] if d["success"]]
    assert len(dispatches) >= 7
    for d in dispatches:
        args = ["opf", "thesis", "--json"]
        for bus, p_mw in d["inputs"]["pv_p_mw"].items():
            args += ["--pv", f"{bus}={p_mw!r}"]
        for bus, (p_mw, q_mvar) in d["inputs"]["loads"].items():
            args += ["--load", f"{bus}={p_mw!r},{q_mvar!r}"]
        done = run_pvq(*args, timeout=120)
        assert done.returncode == 0, done.stderr
        oracle = json.loads(done.stdout)
        assert set(oracle["q_mvar"]) == set(d["q_cmd_mvar"])
        for bus, q in d["q_cmd_mvar"].items():
            assert q == pytest.approx(oracle["q_mvar"][bus], abs=1e-5), (d["t_s"], bus)


# ----- real-time health ----------------------------------------------------------------------------------------
#: An rtf this machine cannot hold for variable_load (its 5 ms clock to 8 processes; --dry-run warns from rtf 4;
#: at rtf 20 the run does not even end within its watchdog).
UNHOLDABLE_RTF = "8"


def test_a_calm_run_is_ok_with_its_realtime_health_recorded(variable_load):
    out, summary, _, done = variable_load
    assert summary["pace"] == "realtime"
    assert summary["result"] == "ok" and summary["degraded_reasons"] == [], (summary["degraded_reasons"],
                                                                             summary["realtime_health"])
    assert done.stdout.splitlines() == ["result: ok"]
    health = summary["realtime_health"]
    assert health["result"] == "ok" and health["reasons"] == []
    assert sorted(health["topics"]) == ["/grid/state", "/inverter/bus3/telemetry", "/inverter/bus5/telemetry",
                                        "/meter/bus2/telemetry", "/meter/bus4/telemetry", "/meter/bus6/telemetry"]
    for topic, record in health["topics"].items():
        assert record["expected"] == 100 and record["recorded"] == summary["messages"][topic], topic
        assert record["recorded"] >= 95, (topic, record)
    assert health["dispatch_ticks"]["superseded"] == 0 and health["dispatch_ticks"]["late"] == 0
    clock = health["clock"]
    assert clock["max_lag_s"] is not None and 0.0 <= clock["max_lag_s"] <= clock["lag_limit_s"]
    assert "real-time health (pace realtime): ok" in (out / "summary.txt").read_text()


def test_a_run_at_an_rtf_the_machine_cannot_hold_ends_degraded_naming_why(tmp_path):
    out = tmp_path / "too_fast"
    done = run_pvq("run", "variable_load", "--rtf", UNHOLDABLE_RTF, "--out", str(out), "--domain-id",
                   str(domain_id()), "--no-plots", timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr                 # degraded is not a failure
    assert "pvq run: warning: the run may fall behind real time: clock_deliveries_per_s" in done.stderr
    summary = read_summary(out)
    reasons = summary["degraded_reasons"]
    assert summary["result"] == "degraded" and summary["exit_code"] == 0 and reasons, summary["realtime_health"]
    assert summary["realtime_health"]["result"] == "degraded" and summary["realtime_health"]["reasons"] == reasons
    assert done.stdout.splitlines() == ["result: degraded"] + [f"  degraded: {reason}" for reason in reasons]
    assert "pvq run: result degraded (the run fell behind real time): " + "; ".join(reasons) in done.stderr
    assert all(re.match(r"(/\S+: \d+ of \d+ samples recorded|dispatcher: \d+ dispatch tick|clock: lagged)", r)
               for r in reasons), reasons
    text = (out / "summary.txt").read_text()
    assert "result: degraded\n" in text and f"  degraded: {reasons[0]}\n" in text


# ----- the objective (thesis 5.4) ---------------------------------------------------------------------------
def test_objective_utility_q_about_1_mvar_lower_with_support(tmp_path):
    out = tmp_path / "objective"
    done = run_pvq("run", "objective", "--rtf", "0.5", "--out", str(out), "--domain-id", str(domain_id()),
                   "--no-plots", timeout=2 * RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    summary = read_summary(out)
    with_s = read_summary(out / "with_support")
    without_s = read_summary(out / "without_support")
    assert summary["utility_q_mvar_with_support"] == pytest.approx(with_s["utility_q_mvar_second_half_mean"])
    assert summary["utility_q_mvar_without_support"] == pytest.approx(without_s["utility_q_mvar_second_half_mean"])
    difference = summary["utility_q_mvar_without_support"] - summary["utility_q_mvar_with_support"]
    assert summary["utility_q_mvar_difference"] == pytest.approx(difference)
    assert 0.8 <= difference <= 1.2
    assert without_s["dispatch_enabled"] is False and with_s["dispatch_enabled"] is True
    assert all(all(q == 0.0 for q in d["q_cmd_mvar"].values()) for d in without_s["dispatches"])
    assert (out / "with_support" / "bag" / "metadata.yaml").is_file()
    assert (out / "without_support" / "bag" / "metadata.yaml").is_file()
    assert_nothing_left(out / "with_support")


# ----- failures ----------------------------------------------------------------------------------------------
def test_killed_inverter_is_reported_and_the_bag_stays_readable(tmp_path):
    out = tmp_path / "killed"
    run = Launched("run", "variable_load", "--rtf", "0.5", "--out", str(out), "--domain-id", str(domain_id()))
    try:
        run.wait_for_sim_time(0.5, RUN_TIMEOUT_S)
        victims = node_pids(out, "inverter_bus3")
        assert len(victims) == 1
        os.kill(victims[0], signal.SIGKILL)
        code, stderr = run.finish(FINISH_TIMEOUT_S)
    finally:
        run.kill()
    assert code == 1, stderr
    assert "pvq run: node inverter_bus3 died (signal 9 (SIGKILL)); last log lines:" in stderr
    series = load_series(out / "bag")  # closed by the recorder: readable
    assert series.grid and series.inverters[3]
    summary = read_summary(out)
    assert summary["nodes"]["inverter_bus3"] == -9
    assert summary["exit_code"] == 1 and "inverter_bus3 died" in summary["result"]
    assert_nodes_ended_cleanly(summary, out, expected={"inverter_bus3": -9})
    assert_nothing_left(out)


@pytest.mark.parametrize("signum, expected_code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_stop_signal_to_the_launcher_stops_every_node_and_closes_the_bag(tmp_path, signum, expected_code):
    out = tmp_path / "interrupted"
    run = Launched("run", "variable_load", "--rtf", "0.5", "--out", str(out), "--domain-id", str(domain_id()),
                   "--no-plots")
    try:
        run.wait_for_sim_time(0.5, RUN_TIMEOUT_S)
        run.proc.send_signal(signum)
        code, stderr = run.finish(FINISH_TIMEOUT_S)
    finally:
        run.kill()
    assert code == expected_code, stderr
    assert f"interrupted ({signal.Signals(signum).name})" in stderr
    assert (out / "bag" / "metadata.yaml").is_file()
    series = load_series(out / "bag")
    assert series.grid and 0.4 < series.grid[-1].t_s < 2.0
    summary = read_summary(out)
    assert summary["nodes"]["recorder"] == 0 and summary["exit_code"] == expected_code
    assert_nothing_left(out)


@pytest.mark.skipif(not (CPU_LATENCY_DEVICE.exists() and os.access(CPU_LATENCY_DEVICE, os.W_OK)),
                    reason=f"{CPU_LATENCY_DEVICE} is missing or not writable here (needs root)")
def test_a_cpu_latency_limit_is_held_while_the_run_lasts_and_reported(tmp_path):
    before = limit_in_force_us()
    assert before > 0, "another process holds a CPU latency limit of 0: this test cannot tell"
    scenario = scenario_file(tmp_path, "latency_limit", processes={"cpu_latency_us": 0})
    out = tmp_path / "run"
    run = Launched("run", str(scenario), "--rtf", "0.5", "--out", str(out), "--domain-id", str(domain_id()),
                   "--no-plots")
    try:
        run.wait_for_sim_time(0.5, RUN_TIMEOUT_S)
        during = limit_in_force_us()
        code, stderr = run.finish(FINISH_TIMEOUT_S)
    finally:
        run.kill()
    assert code == 0, stderr
    assert during == 0
    assert limit_in_force_us() == before
    assert "CPU latency limit (processes.cpu_latency_us) held at 0 us" in stderr
    record = read_summary(out)["cpu_latency"]
    assert record["requested_us"] == 0 and record["held"] is True and record["in_force_us"] == 0


def test_bad_scenario_exits_2_naming_the_field_before_anything_starts(tmp_path):
    scenario = tmp_path / "bad_load.yaml"
    scenario.write_text(
        "network: thesis\n"
        "duration_s: 2.0\n"
        "plants:\n"
        "  - {bus: 3, irradiance_w_m2: 1}\n"
        "loads:\n"
        "  - bus: 4\n"
        "    branches:\n"
        "      - {breaker: BRK4a, p_mw: 3.0, q_mvar: 1.7, closed: true}\n"
        "    schedule:\n"
        "      - {at_s: -1, breaker: BRK4a, action: open}\n")
    out = tmp_path / "never"
    done = run_pvq("run", str(scenario), "--out", str(out), "--domain-id", str(domain_id()), timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("pvq: error: ") and "bad_load.yaml" in lines[0]
    assert "loads[0].schedule[0].at_s" in lines[0] and "-1" in lines[0]
    assert not out.exists()
    assert not processes_mentioning(str(out))
