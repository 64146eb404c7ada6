"""The ``pace`` choice above the nodes: the scenario key and its defaults, ``pvq run --pace`` / ``--set`` /
``--faults``, the parameters every node gets in each pace, the planner's refusal, and the results' ``pace``
and lock-step health verdict. ROS-free; nothing runs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import yaml

from pvq_nodes.cli import main as pvq_main
from pvq_nodes.core.scenario import Pace, ScenarioError, load_scenario, scenario_summary_text
from pvq_nodes.core.scenario.generate import GenerateError, GenerateSpec, write_generated
from pvq_nodes.launch.capacity import plan_capacity
from pvq_nodes.launch.execution import RunResult, _realtime_health
from pvq_nodes.launch.experiment import ExperimentError, plan_experiment
from pvq_nodes.launch.node_params import node_parameters, read_params_file
from pvq_nodes.launch.plan import RunError, plan_run
from pvq_nodes.launch.session import prepare
from pvq_nodes.process.contract import physics_domain_id
from pvq_nodes.report.realtime_health import (LOCKSTEP_LOST_REASON, TopicExpectation, realtime_health,
                                              realtime_health_lines)
from pvq_nodes.report.summary import format_summary

from scenario_helpers import shipped_dict, write_scenario

WALL_TIME = {"inverter": ("command_deadline_s", "liveliness_lease_s"), "meter": ("liveliness_lease_s",),
             "dispatcher": ("telemetry_deadline_s", "liveliness_lease_s")}


def variable_load_file(tmp_path: Path, name: str = "vl.yaml", **changes) -> Path:
    """variable_load as a file of its own, with top-level keys changed (a value None deletes the key)."""
    doc = shipped_dict("variable_load")
    for key, value in changes.items():
        if value is None:
            doc.pop(key, None)
        else:
            doc[key] = value
    return write_scenario(tmp_path, doc, name)


def ros_params(scenario, **kw) -> dict[str, dict]:
    return {node: entry["ros__parameters"] for node, entry in node_parameters(scenario, **kw).items()}


def kind(node: str) -> str | None:
    if node.startswith("inverter_bus"):
        return "inverter"
    if node.startswith("meter_bus"):
        return "meter"
    return "dispatcher" if node == "opf_dispatcher" else None


# ----- the scenario key -------------------------------------------------------------------------------------
def test_pace_defaults_to_realtime_up_to_60_s_and_lockstep_beyond(tmp_path):
    assert load_scenario("variable_load").pace is Pace.REALTIME
    assert load_scenario("variable_load", overrides={"duration_s": 60.0}).pace == "realtime"
    long = load_scenario(variable_load_file(tmp_path, duration_s=60.5))
    assert long.pace is Pace.LOCKSTEP and long.lockstep


def test_an_explicit_pace_wins_over_the_default(tmp_path):
    assert load_scenario(variable_load_file(tmp_path, pace="lockstep")).lockstep
    assert not load_scenario(variable_load_file(tmp_path, "long.yaml", pace="realtime", duration_s=120.0)).lockstep
    # --set pace=lockstep is the dotted override of the key
    assert load_scenario("variable_load", overrides={"pace": "lockstep"}).pace is Pace.LOCKSTEP


@pytest.mark.parametrize("value, shown", [("fast", "'fast'"), (3, "3"), (["lockstep"], "['lockstep']")])
def test_a_bad_pace_is_refused_naming_file_key_value_and_the_choices(tmp_path, value, shown):
    path = variable_load_file(tmp_path, pace=value)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    text = str(info.value)
    assert text.startswith(str(path)) or "vl.yaml" in text
    assert "pace: must be one of realtime, lockstep, got " + shown in text and "(line " in text


def test_the_rtf_is_a_lockstep_cap_only_when_set(tmp_path):
    # the file's rtf 0.5 is its real-time pace, not a lock-step cap
    given = load_scenario(variable_load_file(tmp_path, pace="lockstep"))
    assert not given.real_time_factor_given and given.max_real_time_factor == 0.0
    unset = load_scenario(variable_load_file(tmp_path, "unset.yaml", pace="lockstep", real_time_factor=None))
    assert not unset.real_time_factor_given and unset.max_real_time_factor == 0.0
    assert unset.real_time_factor == 1.0                                          # the realtime default kept
    capped = load_scenario(variable_load_file(tmp_path, "unset.yaml", pace="lockstep", real_time_factor=None),
                           overrides={"real_time_factor": 3.0})                  # as --rtf 3
    assert capped.max_real_time_factor == 3.0
    assert "pace lockstep (as fast as the CPUs allow" in scenario_summary_text(unset)
    assert "pace lockstep (at most real-time factor 3" in scenario_summary_text(capped)
    assert "pace realtime at real-time factor 0.5 (about 4.0 s wall)" in scenario_summary_text(
        load_scenario("variable_load"))


def test_generated_scenarios_say_lockstep_and_write_an_rtf_only_when_given(tmp_path):
    path = write_generated(GenerateSpec(network="thesis"), tmp_path / "g.yaml")
    doc = yaml.safe_load(path.read_text())
    assert doc["pace"] == "lockstep" and "real_time_factor" not in doc
    scenario = load_scenario(path)
    assert scenario.lockstep and scenario.max_real_time_factor == 0.0
    capped = write_generated(GenerateSpec(network="thesis", real_time_factor=2.0, pace="realtime"),
                             tmp_path / "r.yaml")
    assert yaml.safe_load(capped.read_text())["real_time_factor"] == 2.0
    assert load_scenario(capped).pace is Pace.REALTIME
    with pytest.raises(GenerateError, match="pace: must be one of realtime, lockstep, got 'fast'"):
        write_generated(GenerateSpec(network="thesis", pace="fast"), tmp_path / "f.yaml")


# ----- the command line -------------------------------------------------------------------------------------
def dry_run(capsys, *args: str) -> tuple[int, str, str]:
    code = pvq_main(["run", *args, "--dry-run"])
    out, err = capsys.readouterr()
    return code, out, err


def test_run_pace_flag_and_its_error(tmp_path, capsys):
    code, out, _ = dry_run(capsys, "variable_load", "--pace", "lockstep", "--out", str(tmp_path / "r"))
    assert code == 0
    assert ("pace      lockstep: each step waits for 7 stepped nodes and 1 observer (the recorder); as fast as the "
            "CPUs allow" in out)
    code, out, _ = dry_run(capsys, "variable_load", "--pace", "lockstep", "--rtf", "2", "--out", str(tmp_path / "r"))
    assert code == 0 and "1 observer (the recorder); at most rtf 2" in out
    assert "load      lockstep: no real-time target, no capacity check" in out and "warning" not in out
    code, out, _ = dry_run(capsys, "variable_load", "--out", str(tmp_path / "r"))
    assert code == 0 and "pace      realtime: /clock paced by the wall clock at rtf 0.5" in out
    code, out, err = dry_run(capsys, "variable_load", "--pace", "fast")
    assert code == 2 and out == ""
    assert err.strip() == "pvq: error: --pace 'fast': must be one of realtime, lockstep"
    assert not (tmp_path / "r").exists()


def test_run_set_and_faults_options(tmp_path, capsys):
    code, out, _ = dry_run(capsys, "variable_load", "--set", "pace=lockstep", "--set", "dispatch.mode=zero",
                           "--rtf", "3", "--out", str(tmp_path / "r"))
    assert code == 0 and "pace      lockstep: each step waits for 7 stepped nodes" in out and "at most rtf 3" in out
    assert "dispatch  disabled (no-support baseline" in out
    code, out, _ = dry_run(capsys, "variable_load", "--faults", "loss30", "--out", str(tmp_path / "r"))
    assert code == 0 and "faults    seed 1" in out and "loss 30%" in out
    code, _, err = dry_run(capsys, "variable_load", "--set", "pace")
    assert code == 2 and "--set 'pace': must be KEY=VALUE" in err
    code, _, err = dry_run(capsys, "variable_load", "--set", "pace=fast")
    assert code == 2 and "pace: must be one of realtime, lockstep, got 'fast' (set by an override)" in err
    code, _, err = dry_run(capsys, "variable_load", "--faults", "nope")
    assert code == 2 and "--faults nope: " in err and "loss30" in err


def test_run_refuses_lockstep_with_launcher_actions_before_showing_a_plan(capsys):
    code, out, err = dry_run(capsys, "variable_load", "--pace", "lockstep", "--faults", "dispatcher_restart")
    assert code == 2 and out == ""
    assert "variable_load.yaml: faults.events needs pace: realtime; lock-step pacing does not yet pause the " \
           "clock for launcher actions" in err


def test_experiment_pace_flag(capsys):
    code = pvq_main(["experiment", "comm-loss", "variable_load", "--pace", "lockstep", "--faults", "loss30",
                     "--fallbacks", "hold", "--no-local", "--dry-run"])
    out, _ = capsys.readouterr()
    assert code == 0 and "loss30__hold" in out and all("lockstep" in line and "at most" not in line
                                                       for line in out.strip().splitlines())
    assert pvq_main(["experiment", "comm-loss", "variable_load", "--pace", "slow", "--dry-run"]) == 2
    assert "--pace 'slow': must be one of realtime, lockstep" in capsys.readouterr().err


# ----- node parameters --------------------------------------------------------------------------------------
def test_realtime_parameters_gain_only_pace_and_physics_domain(tmp_path):
    scenario = load_scenario("variable_load")
    plain = ros_params(scenario)
    run = ros_params(scenario, domain_id=150)
    for node, values in run.items():
        assert values["pace"] == "realtime" and values["physics_domain_id"] == physics_domain_id(150) == 0
        assert plain[node]["physics_domain_id"] == -1
        assert {k: v for k, v in values.items() if k != "physics_domain_id"} == \
               {k: v for k, v in plain[node].items() if k != "physics_domain_id"}
    assert not any(k.startswith("lockstep_") or k == "max_real_time_factor" for k in run["scenario_clock"])
    assert run["inverter_bus3"]["command_deadline_s"] == 0.75 and run["opf_dispatcher"]["telemetry_deadline_s"] == 0.2
    assert run["meter_bus4"]["liveliness_lease_s"] == 1.0 and run["recorder"]["pace"] == "realtime"


def test_lockstep_parameters_zero_the_wall_time_supervision(tmp_path):
    scenario = load_scenario("variable_load", overrides={"pace": "lockstep"})
    params = ros_params(scenario, domain_id=200)
    assert all(v["pace"] == "lockstep" and v["physics_domain_id"] == (200 + 50) % 100 for v in params.values())
    for node, values in params.items():
        for key in WALL_TIME.get(kind(node) or "", ()):
            assert values[key] == 0.0, (node, key)
    assert params["inverter_bus5"]["real_time_factor"] == 0.5     # the offered periods keep their factor
    clock = params["scenario_clock"]
    assert clock["lockstep_members"] == 7                           # 2 inverters + 3 meters + solver + dispatcher
    assert clock["lockstep_observers"] == 1
    assert clock["max_real_time_factor"] == 0.0 and isinstance(clock["max_real_time_factor"], float)
    local = ros_params(load_scenario("variable_load", overrides={"pace": "lockstep", "dispatch.mode": "local"}))
    assert local["scenario_clock"]["lockstep_members"] == 6 and "opf_dispatcher" not in local


def test_lockstep_members_count_ros_nodes_of_grouped_processes(tmp_path):
    path = write_generated(GenerateSpec(network="synthetic:60", plants="count:9", meters="count:4",
                                        s_inverter_mva=0.05), tmp_path / "g.yaml")
    scenario = load_scenario(path, overrides={"processes": {"mode": "grouped", "devices_per_process": 5}})
    plan = plan_run(scenario, tmp_path / "run", domain_id=120)
    groups = [s for s in plan.specs if s.name.startswith("devices")]
    assert len(groups) == 3 and sum(len(s.ros_nodes) for s in groups) == 13
    prepare(plan)                                                   # the params file the nodes read
    params = {n: e["ros__parameters"] for n, e in read_params_file(plan.params_path).items()}
    assert params["scenario_clock"]["lockstep_members"] == 9 + 4 + 2
    assert params["scenario_clock"]["max_real_time_factor"] == 0.0  # generated: no rtf, no cap
    assert {v["physics_domain_id"] for v in params.values()} == {physics_domain_id(120)}
    assert all(params[n]["liveliness_lease_s"] == 0.0 for n in params if kind(n) == "meter")


# ----- the refusal ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("preset, section", [("dispatcher_restart", "faults.events"),
                                             ("bus5_link_cut", "faults.network")])
def test_lockstep_plans_with_launcher_actions_are_refused(tmp_path, preset, section):
    from pvq_nodes.core.scenario import load_fault_preset

    faults = load_fault_preset(preset)
    realtime = load_scenario("variable_load", overrides={"faults": faults, "duration_s": 3.0})
    plan_run(realtime, tmp_path / "rt", domain_id=150)              # realtime: planned as before
    lockstep = load_scenario("variable_load", overrides={"faults": faults, "duration_s": 3.0, "pace": "lockstep"})
    with pytest.raises(RunError) as info:
        plan_run(lockstep, tmp_path / "ls", domain_id=150)
    assert str(info.value) == (f"{lockstep.source}: {section} needs pace: realtime; lock-step pacing does not yet "
                               f"pause the clock for launcher actions")
    plan_run(load_scenario("variable_load", overrides={"pace": "lockstep", "faults": load_fault_preset("loss30")}),
             tmp_path / "loss", domain_id=150)                     # app-layer faults are fine in lockstep


def test_an_experiment_refuses_a_lockstep_variant_before_any_run():
    with pytest.raises(ExperimentError, match="variant dispatcher_restart__hold: .*faults.events needs pace"):
        plan_experiment("variable_load", "loss30,dispatcher_restart", "hold", local=(), pace="lockstep")
    variants = plan_experiment("variable_load", "loss30", "hold", local=(), pace="lockstep", rtf=2.0)
    assert {v.scenario.pace for v in variants} == {Pace.LOCKSTEP}
    assert {v.scenario.max_real_time_factor for v in variants} == {2.0}


# ----- results ----------------------------------------------------------------------------------------------
def health(lockstep: bool, recorded: dict[str, int], lag_s: float = 0.0, exempt: str = ""):
    topics = [TopicExpectation("/grid/state", 0.02), TopicExpectation("/meter/bus4/telemetry", 0.02, exempt)]
    return realtime_health(recorded, topics, duration_s=2.0, clock_step_s=0.005, dispatch_period_s=0.25,
                           dispatcher={"superseded": 0, "late": 0, "max_late_ms": None},
                           clock={"max_lag_s": lag_s}, lockstep=lockstep)


def test_lockstep_health_ignores_clock_lag_but_no_sample_may_be_lost():
    full = {"/grid/state": 100, "/meter/bus4/telemetry": 100}
    record, reasons = health(True, full, lag_s=5.0)               # a lag of 5 s: no real-time target
    assert reasons == [] and record["result"] == "ok" and record["clock"]["lag_limit_s"] is None
    assert health(False, full, lag_s=5.0)[1][0].startswith("clock: lagged its real-time factor")
    one_lost = {"/grid/state": 99, "/meter/bus4/telemetry": 100}
    assert health(False, one_lost)[1] == []                        # realtime: within the fraction
    record, reasons = health(True, one_lost)
    assert reasons == [f"{LOCKSTEP_LOST_REASON}: /grid/state 99 of 100"] and record["result"] == "degraded"
    assert reasons[0].startswith("lock-step run lost samples")
    # a topic the run's own faults stop is not judged, in lockstep either
    assert health(True, {"/grid/state": 100, "/meter/bus4/telemetry": 40}, exempt="faults")[1] == []
    lines = realtime_health_lines(record, "lockstep")
    assert lines[0] == "real-time health (pace lockstep): degraded, 1 samples lost"
    assert "(not judged: no real-time target)" in lines[-1]


def test_summary_text_shows_the_pace():
    base = {"scenario": "vl", "network": "thesis", "duration_s": 2.0, "rtf": 0.5}
    assert "2.00 s simulated at real-time factor 0.5" in format_summary(base)
    assert "2.00 s simulated at real-time factor 0.5" in format_summary({**base, "pace": "realtime"})
    assert "2.00 s simulated in lock-step, as fast as the CPUs allow" in format_summary(
        {**base, "pace": "lockstep", "max_real_time_factor": 0.0})
    assert "in lock-step, at most real-time factor 0.5" in format_summary(
        {**base, "pace": "lockstep", "max_real_time_factor": 0.5})


def test_execution_judges_a_lockstep_run_as_lockstep(tmp_path):
    """The launcher's own health gathering (launch/execution.py) on counts of a run it did not start: the
    clock's log holds a large lag, a meter lost one sample."""
    counts = {"/grid/state": 100, **{f"/inverter/bus{b}/telemetry": 100 for b in (3, 5)},
              **{f"/meter/bus{b}/telemetry": 100 for b in (2, 4, 6)}}
    counts["/meter/bus6/telemetry"] = 99
    for pace, expected in (("realtime", ["clock: lagged"]), ("lockstep", [LOCKSTEP_LOST_REASON])):
        plan = plan_run(load_scenario("variable_load", overrides={"pace": pace}), tmp_path / pace, domain_id=150)
        plan.logs_dir.mkdir(parents=True)
        (plan.logs_dir / "scenario_clock.log").write_text("[clock]: done, max clock lag 0.9 s of sim time\n")
        _, reasons = _realtime_health(plan, RunResult(out_dir=plan.out_dir, exit_code=0), counts)
        assert [r.split(":")[0] for r in reasons] == [e.split(":")[0] for e in expected], pace


def test_the_capacity_check_applies_to_realtime_only(tmp_path):
    fast = load_scenario("variable_load", overrides={"real_time_factor": 8.0})
    _, warnings = plan_capacity(plan_run(fast, tmp_path / "rt", domain_id=150))
    assert len(warnings) == 2
    lockstep = load_scenario("variable_load", overrides={"real_time_factor": 8.0, "pace": "lockstep"})
    line, warnings = plan_capacity(plan_run(lockstep, tmp_path / "ls", domain_id=150))
    assert warnings == [] and line.startswith("lockstep: no real-time target, no capacity check (at rtf 1: "
                                              "telemetry 250 msg/s")


def test_lockstep_runs_get_the_fast_acknowledgement_profile_realtime_ones_pvqs_own(tmp_path):
    from pvq_nodes.launch.session import prepare
    from pvq_nodes.process.contract import (LOCKSTEP_PROFILE_NAME, LOCKSTEP_PROFILE_PATH, PROFILE_PATH,
                                            PROFILES_FILE_VAR)

    base = {k: v for k, v in os.environ.items() if k != PROFILES_FILE_VAR}
    lock = load_scenario("variable_load", overrides={"pace": "lockstep"})
    plan = plan_run(lock, tmp_path / "a", domain_id=120, base_env=base)
    assert plan.env[PROFILES_FILE_VAR] == str(tmp_path / "a" / LOCKSTEP_PROFILE_NAME)
    prepare(plan)
    # 5 devices: the shortest period, 1 ms; the shipped profile otherwise unchanged
    written = (tmp_path / "a" / LOCKSTEP_PROFILE_NAME).read_text()
    assert "<heartbeat_period><sec>0</sec><nanosec>1000000</nanosec></heartbeat_period>" in written
    assert written == LOCKSTEP_PROFILE_PATH.read_text()
    real = plan_run(load_scenario("variable_load"), tmp_path / "b", domain_id=120, base_env=base)
    assert real.env[PROFILES_FILE_VAR] == str(PROFILE_PATH)
    assert "heartbeat_period" in LOCKSTEP_PROFILE_PATH.read_text() and "heartbeat" not in PROFILE_PATH.read_text()
    mine = plan_run(lock, tmp_path / "c", domain_id=120, base_env={**base, PROFILES_FILE_VAR: "/my/profile.xml"})
    assert mine.env[PROFILES_FILE_VAR] == "/my/profile.xml"
