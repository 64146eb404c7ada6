"""Process faults over real DDS: ``pvq run`` with a scheduled dispatcher kill and restart, unscheduled deaths of
an inverter and of the feeder solver, and a run without dispatcher (``dispatch.mode: local``). Checked from exit
code, stderr, bag and summary.json.

Each run has its own tmp folder and ROS_DOMAIN_ID. The scenarios are variable_load (thesis 5.3) at its own
real-time factor (0.5), with the fault keys added in a copy written to tmp.
"""

from __future__ import annotations

import os
import signal

import pytest

from pvq_nodes.report import load_series
from tests.system.helpers import (Launched, assert_nodes_ended_cleanly, assert_nothing_left, domain_ids, node_pids,
                                  read_log, read_summary, run_pvq, scenario_file)

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 400
#: A ROS_DOMAIN_ID of its own per run (201..232, as tests/system/test_run.py; offset so they rarely meet).
domain_id = domain_ids(201, 32, offset=16)


def test_dispatcher_killed_and_restarted_on_schedule_is_no_failure(tmp_path):
    # 4 s of sim time, so that the restarted dispatcher (start-up and DDS matching take seconds of wall time)
    # dispatches well before the end
    path = scenario_file(tmp_path, "dispatcher_restart", duration_s=4.0, faults={"events": [
        {"at_s": 0.9, "kill": "opf_dispatcher", "signal": "KILL", "restart_after_s": 0.3}]})
    out = tmp_path / "run"
    done = run_pvq("run", str(path), "--out", str(out), "--domain-id", str(domain_id()), "--no-plots",
                   timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    assert "died" not in done.stderr

    summary = read_summary(out)
    [event] = summary["process_events"]
    assert event["node"] == "opf_dispatcher" and event["signal"] == "KILL" and event["status"] == "restarted"
    # executed at the first sim time the launcher sees at or after the scheduled one (late on a loaded machine)
    assert 0.9 <= event["executed_at_s"] <= event["restarted_at_s"] < 3.0 and event["restarted_at_s"] >= 1.2
    assert event["ended"] == "signal 9 (SIGKILL)" and event["new_pid"] != event["pid"]
    assert 0 < event["wall_s"] < event["restart_wall_s"]
    assert summary["node_deaths"] == [] and summary["exit_code"] == 0
    assert summary["nodes"]["opf_dispatcher"] == 0  # the restarted instance, stopped at the end

    series = load_series(out / "bag")
    killed_s, restarted_s = event["executed_at_s"], event["restarted_at_s"]
    before = [d for d in series.dispatches if d.t_s < killed_s]
    after = [d for d in series.dispatches if d.t_s > restarted_s]
    assert [round(d.t_s, 2) for d in before][:3] == [0.25, 0.5, 0.75]
    assert after, "no DispatcherStatus from the restarted dispatcher"
    assert not [d for d in series.dispatches if killed_s < d.t_s <= restarted_s]  # the gap
    # the new instance counts from 1 again: at most one id per period since its restart (the first ones may be
    # missed by the recorder while DDS matches the new publisher)
    for d in after:
        assert d.dispatch_id <= (d.t_s - restarted_s) / 0.25 + 1 + 1e-6, (d.t_s, d.dispatch_id)
    assert len(summary["dispatches"]) == len(series.dispatches)
    assert [d["t_s"] for d in summary["dispatches"]] == sorted(d["t_s"] for d in summary["dispatches"])
    assert series.grid[-1].t_s > 3.9  # the rest of the system ran on throughout

    log = read_log(out, "opf_dispatcher")
    assert log.count("OPF built") == 2
    assert log.index("---- pvq run: SIGKILL sent") < log.index("---- pvq run: restarted at t = ") \
        < log.rindex("OPF built")
    assert "restarted at" in (out / "summary.txt").read_text()
    assert_nothing_left(out)


def sigkill_mid_run(out, node: str, *extra: str) -> tuple[int, str]:
    """``pvq run variable_load`` (with ``extra`` arguments) with ``node`` SIGKILLed from outside at t >= 0.5 s
    sim; its exit code and stderr once it has ended (the death must be announced at once, with the run still
    going)."""
    run = Launched("run", "variable_load", "--out", str(out), "--domain-id", str(domain_id()), "--no-plots", *extra)
    try:
        killed_after_s = run.wait_for_sim_time(0.5, RUN_TIMEOUT_S)
        assert killed_after_s < 1.4, "the run went too far before the kill to test anything"
        [victim] = node_pids(out, node)
        os.kill(victim, signal.SIGKILL)
        run.wait_for_line(f"pvq run: node {node} died (signal 9 (SIGKILL)); last log lines:", 60)
        assert run.proc.poll() is None  # announced at once, and the run goes on
        return run.finish(RUN_TIMEOUT_S)
    finally:
        run.kill()


def test_unscheduled_inverter_death_is_reported_and_the_run_goes_on_to_its_end(tmp_path):
    """... and the dead inverter ceases to energise: from its last injection plus the feeder's
    ``injection_timeout_s`` (1 s) on, the grid has nothing of it (before, its last Q stayed to the end), and the
    dispatcher holds it unavailable at P 0, Q 0 (before, at its last P and the Q of its fallback)."""
    out = tmp_path / "killed"
    code, stderr = sigkill_mid_run(out, "inverter_bus5", "--set", "duration_s=4")
    assert code == 1, stderr
    assert "the run goes on without it" in stderr
    assert "t = 4.00 / 4.00 s sim" in stderr  # to its end
    assert "pvq run: node inverter_bus5 died during the run (signal 9 (SIGKILL) at t = " in stderr

    series = load_series(out / "bag")  # closed by the recorder: readable
    assert series.grid[-1].t_s > 3.9
    assert series.inverters[3][-1].t_s > 3.9
    assert all(series.meters[bus][-1].t_s > 3.9 for bus in (2, 4, 6))
    last_s = series.inverters[5][-1].t_s
    assert 0.5 <= last_s < 1.5  # bus 5 telemetry ends at the kill
    assert [d for d in series.dispatches if d.t_s > 1.5]  # the dispatcher went on too
    from pvq_nodes.ros.bag import read_messages
    states = [reader.deserialize(m.rawdata, m.msgtype) for m, reader in read_messages(out / "bag", ["/grid/state"])]
    bus5 = [(s.header.stamp.sec + s.header.stamp.nanosec * 1e-9, list(s.bus).index(5), s) for s in states]
    before = [s.q_injection_mvar[k] for t, k, s in bus5 if t < last_s]
    after = [(t, s.q_injection_mvar[k], s.p_injection_mw[k]) for t, k, s in bus5 if t > last_s + 1.1]
    assert before and max(before) > 0.4, before          # it supplied Q while alive
    assert after and all(q == 0.0 and p == 0.0 for _, q, p in after), after[:5]
    assert "the plant at bus 5 has injected nothing for" in read_log(out, "feeder_solver")
    # the dispatcher, once the writer's liveliness lease (1 s wall = 0.5 s sim at rtf 0.5) is over, holds it
    # unavailable at P 0 and Q 0 (dispatch.dead_plant: cease_to_energise), and the OPF dispatches the rest
    late = [d for d in series.dispatches if d.t_s > last_s + 1.5]
    assert late, "no dispatch after the death"
    for d in late:
        k = d.inverter_bus.index(5)
        assert d.inverter_p_mw[k] == 0.0 and abs(d.q_cmd_mvar[k]) < 1e-9 and d.success, d
        assert "inverter/bus5" in d.alarm_text and "ceased to energise" in d.alarm_text
    assert "the plant is taken to have ceased to energise" in read_log(out, "opf_dispatcher")

    summary = read_summary(out)
    assert summary["exit_code"] == 1 and "inverter_bus5 died during the run" in summary["result"]
    [death] = summary["node_deaths"]
    assert death["node"] == "inverter_bus5" and death["how"] == "signal 9 (SIGKILL)" and death["tolerated"]
    assert 0.5 <= death["at_s"] < 1.5
    assert_nodes_ended_cleanly(summary, out, expected={"inverter_bus5": -9})
    assert_nothing_left(out)


def test_unscheduled_feeder_solver_death_is_reported_and_the_others_run_on_to_the_end(tmp_path):
    out = tmp_path / "killed"
    code, stderr = sigkill_mid_run(out, "feeder_solver")
    assert code == 1, stderr
    assert "the run goes on without it" in stderr and "t = 2.00 / 2.00 s sim" in stderr
    assert "pvq run: node feeder_solver died during the run (signal 9 (SIGKILL) at t = " in stderr

    series = load_series(out / "bag")
    assert 0.5 <= series.grid[-1].t_s < 1.5  # the grid's state ends at the kill
    assert all(series.inverters[bus][-1].t_s > 1.9 for bus in (3, 5))  # the field devices and the dispatcher
    assert all(series.meters[bus][-1].t_s > 1.9 for bus in (2, 4, 6))  # ran on without it
    assert [d for d in series.dispatches if d.t_s > 1.5]
    summary = read_summary(out)
    assert summary["exit_code"] == 1 and "feeder_solver died during the run" in summary["result"]
    [death] = summary["node_deaths"]
    assert death["node"] == "feeder_solver" and death["tolerated"] and 0.5 <= death["at_s"] < 1.5
    assert_nodes_ended_cleanly(summary, out, expected={"feeder_solver": -9})
    assert_nothing_left(out)


def test_local_mode_runs_without_dispatcher(tmp_path):
    path = scenario_file(tmp_path, "local_only", duration_s=1.2, dispatch={"mode": "local"})
    out = tmp_path / "local"
    done = run_pvq("run", str(path), "--out", str(out), "--domain-id", str(domain_id()), "--no-plots",
                   timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    assert "does not record" not in done.stderr  # no wait for the dispatcher's topics
    summary = read_summary(out)
    assert "opf_dispatcher" not in summary["nodes"]
    assert_nodes_ended_cleanly(summary, out)
    assert not (out / "logs" / "opf_dispatcher.log").exists()
    assert summary["dispatch_mode"] == "local" and summary["dispatches"] == []
    assert summary["energy_losses_kwh"] > 0 and summary["utility_q_mvar"]["mean"] is not None
    series = load_series(out / "bag")
    assert not series.dispatches and "/dispatcher/status" not in series.message_counts
    assert series.grid[-1].t_s > 1.1 and sorted(series.inverters) == [3, 5]
    assert "dispatch mode local" in (out / "summary.txt").read_text()
    assert_nothing_left(out)
