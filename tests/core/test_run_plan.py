"""The run plan (pvq_nodes.launch.plan) and the run folder (pvq_nodes.launch.session): ROS-free, nothing runs."""

from __future__ import annotations

import os

import pytest

from pvq_nodes.core.fault_events import ProcessEvent


def event(at_s, node, sig="KILL", restart_after_s=None):
    return ProcessEvent(at_s=at_s, node=node, signal=sig, restart_after_s=restart_after_s)


def test_plan_orders_processes_and_counts_clock_subscribers(tmp_path):
    from pvq_nodes.core.scenario import load_scenario
    from pvq_nodes.launch.plan import node_module, plan_run

    plan = plan_run(load_scenario("variable_load"), tmp_path / "run", domain_id=177, python="/venv/python",
                    base_env={"PATH": "/bin"})
    assert plan.node_names == ["recorder", "inverter_bus3", "inverter_bus5", "meter_bus2", "meter_bus4",
                               "meter_bus6", "feeder_solver", "opf_dispatcher", "scenario_clock"]
    assert plan.expected_subscribers == 8  # every node but the clock follows /clock
    params = str(tmp_path / "run" / "params.yaml")
    inverter = plan.specs[1]
    assert inverter.argv == ("/venv/python", "-m", "pvq_nodes.nodes.inverter_node", "--ros-args", "-r",
                             "__node:=inverter_bus3", "--params-file", params)
    assert inverter.log_path == tmp_path / "run" / "logs" / "inverter_bus3.log"
    assert plan.specs[-1].argv[-2:] == ("-p", "expected_subscribers:=8")
    assert plan.env["ROS_DOMAIN_ID"] == "177" and plan.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert plan.env["PATH"] == "/bin"
    assert plan.bag_dir == tmp_path / "run" / "bag"
    by_name = {p.name: p for p in plan.specs}
    assert by_name["opf_dispatcher"].environment({})["RMW_FASTRTPS_PUBLICATION_MODE"] == "ASYNCHRONOUS"
    assert "RMW_FASTRTPS_PUBLICATION_MODE" not in by_name["inverter_bus3"].environment({})
    rt = {p.name: p.rt_priority for p in plan.specs}
    assert rt["opf_dispatcher"] > rt["inverter_bus3"] == rt["inverter_bus5"] > 0
    assert all(rt[n] == 0 for n in ("recorder", "meter_bus4", "feeder_solver", "scenario_clock"))
    nice = {p.name: p.nice for p in plan.specs}
    assert nice["opf_dispatcher"] < 0 and nice["inverter_bus3"] == nice["inverter_bus5"] < 0
    assert nice["meter_bus4"] == nice["recorder"] == 0
    plain = plan_run(load_scenario("variable_load", overrides={"processes.realtime": False}), tmp_path / "run2",
                     domain_id=177)
    assert all(p.rt_priority == 0 for p in plain.specs)
    stepped = plan_run(load_scenario("variable_load", overrides={"pace": "lockstep"}), tmp_path / "run3",
                       domain_id=177)
    assert all(p.rt_priority == 0 and p.nice == 0 for p in stepped.specs)   # no member may starve the others
    assert all(p.batch and p.environment({})["PVQ_SCHED_BATCH"] == "1" for p in stepped.specs)
    assert not any(p.batch or "PVQ_SCHED_BATCH" in p.environment({}) for p in plan.specs + plain.specs)
    assert "/inverter/bus5/q_cmd" in plan.recorder_topics and "/meter/bus6/telemetry" in plan.recorder_topics
    assert "/clock" not in plan.recorder_topics  # its publisher starts last
    assert node_module("meter_bus12") == "pvq_nodes.nodes.load_meter_node"
    assert not (tmp_path / "run").exists()  # planning writes nothing


def test_prepare_writes_params_and_refuses_an_existing_bag(tmp_path):
    from pvq_nodes.core.scenario import load_scenario
    from pvq_nodes.launch.node_params import read_params_file
    from pvq_nodes.launch.plan import RunError, node_module, plan_run
    from pvq_nodes.launch.session import prepare

    plan = plan_run(load_scenario("constant_q"), tmp_path / "run", domain_id=150)
    prepare(plan)
    params = read_params_file(plan.params_path)
    assert params["recorder"]["ros__parameters"]["output_dir"] == str(plan.bag_dir)
    assert set(params) == set(plan.node_names)
    assert plan.logs_dir.is_dir()
    plan.bag_dir.mkdir()
    with pytest.raises(RunError, match="already holds a bag"):
        prepare(plan)
    with pytest.raises(RunError, match="no node executable for node name 'weather_station'"):
        node_module("weather_station")


def test_default_out_dir_is_timestamped_and_unique(tmp_path):
    from datetime import datetime

    from pvq_nodes.launch.plan import default_out_dir

    now = datetime(2026, 3, 1, 14, 5, 9)
    first = default_out_dir("variable_load", root=tmp_path, now=now)
    assert first == tmp_path / "variable_load-20260301-140509"
    first.mkdir()
    assert default_out_dir("variable_load", root=tmp_path, now=now) == tmp_path / "variable_load-20260301-140509-2"


def test_plan_in_local_mode_has_no_dispatcher_and_waits_for_no_dispatcher_topic(tmp_path):
    import dataclasses

    from pvq_nodes.core.scenario import load_scenario
    from pvq_nodes.launch.plan import dispatch_mode, plan_run

    base = load_scenario("variable_load")
    local = dataclasses.replace(base, dispatch=dataclasses.replace(base.dispatch, mode="local"))
    assert dispatch_mode(local) == "local" and dispatch_mode(base) == "opf"
    plan = plan_run(local, tmp_path / "run", domain_id=150)
    assert "opf_dispatcher" not in plan.node_names and plan.expected_subscribers == 7
    assert "/dispatcher/status" not in plan.recorder_topics and "/inverter/bus3/q_cmd" not in plan.recorder_topics
    assert "/inverter/bus3/telemetry" in plan.recorder_topics and "/grid/state" in plan.recorder_topics
    assert not plan.watches_clock


def test_plan_with_events_watches_the_clock_and_refuses_impossible_events(tmp_path):
    import dataclasses

    from pvq_nodes.core.scenario import load_scenario
    from pvq_nodes.launch.plan import RunError, event_schedule, plan_run
    from pvq_nodes.launch.session import prepare

    base = load_scenario("variable_load")
    faulty = dataclasses.replace(base, events=(event(0.9, "opf_dispatcher", restart_after_s=0.3),))
    plan = plan_run(faulty, tmp_path / "run", domain_id=150)
    assert plan.watches_clock and plan.expected_subscribers == 9  # the launcher's /clock subscription too
    assert [(a.kind, a.at_s) for a in event_schedule(plan).pending] == [("kill", 0.9), ("restart", 1.2)]
    local = dataclasses.replace(faulty, dispatch=dataclasses.replace(base.dispatch, mode="local"))
    with pytest.raises(RunError, match=r"variable_load.yaml: faults.events\[0\].node: no node 'opf_dispatcher'"):
        prepare(plan_run(local, tmp_path / "local", domain_id=150))
    recorder = dataclasses.replace(base, events=(event(0.5, "recorder"),))
    with pytest.raises(RunError, match=r"recorder cannot be killed: it writes the run's bag"):
        prepare(plan_run(recorder, tmp_path / "rec", domain_id=150))
    assert not (tmp_path / "local").exists() and not (tmp_path / "rec").exists()  # refused before writing


def test_node_wrapper_prefixes_one_command_and_adds_its_environment(tmp_path):
    from pvq_nodes.core.scenario import load_scenario
    from pvq_nodes.launch.plan import plan_run

    plan = plan_run(load_scenario("variable_load"), tmp_path / "run", domain_id=150, python="/venv/python")
    wrapped = plan.with_node_wrapper("inverter_bus5", ("ip", "netns", "exec", "pvq_h5"),
                                     {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"})
    spec5 = wrapped.spec("inverter_bus5")
    assert spec5.command[:5] == ("ip", "netns", "exec", "pvq_h5", "/venv/python")
    assert spec5.environment({"A": "1"}) == {"A": "1", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
                                             "PVQ_RT_PRIORITY": str(spec5.rt_priority),
                                             "PVQ_LAUNCHER_PID": str(os.getpid())}
    assert wrapped.spec("inverter_bus3") == plan.spec("inverter_bus3")
    assert wrapped.command_lines()[2].startswith("ip netns exec pvq_h5 /venv/python -m pvq_nodes.nodes.inverter_node")
    with pytest.raises(KeyError, match="no node 'inverter_bus9'"):
        plan.with_node_wrapper("inverter_bus9")
