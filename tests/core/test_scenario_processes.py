"""The ``processes`` scenario section (issue 7): per-node by default, grouped devices on request."""

from __future__ import annotations

import pytest

from pvq_nodes.core.scenario import ProcessLayout, ScenarioError, load_scenario


def test_default_is_one_process_per_node():
    layout = load_scenario("variable_load").processes
    assert layout.mode == ProcessLayout().mode == "per_node" and not layout.grouped
    assert layout.groups(["a", "b"]) == [["a"], ["b"]]


def test_grouped_cuts_devices_into_groups_of_the_given_size():
    scenario = load_scenario("variable_load", overrides={"processes": {"mode": "grouped", "devices_per_process": 2}})
    devices = [n for n in scenario.node_names if n.startswith(("inverter_", "meter_"))]
    groups = scenario.processes.groups(devices)
    assert [len(g) for g in groups] == [2, 2, 1]
    assert sum(groups, []) == devices


@pytest.mark.parametrize("n, size, sizes", [(100, 40, [34, 33, 33]), (5, 3, [3, 2]), (7, 7, [7]), (8, 1, [1] * 8),
                                             (0, 4, [])])
def test_groups_are_as_few_as_the_size_allows_and_balanced(n, size, sizes):
    devices = [f"meter_bus{k}" for k in range(n)]
    groups = ProcessLayout(mode="grouped", devices_per_process=size).groups(devices)
    assert [len(g) for g in groups] == sizes
    assert sum(groups, []) == devices


def test_realtime_is_on_by_default_and_may_be_turned_off():
    assert load_scenario("variable_load").processes.realtime
    assert not load_scenario("variable_load", overrides={"processes.realtime": False}).processes.realtime


def test_cpu_latency_limit_is_off_by_default_and_taken_in_microseconds():
    assert ProcessLayout().cpu_latency_us is None
    assert load_scenario("multi_host").processes.cpu_latency_us is None
    for name in ("constant_q", "irradiance_ramp", "variable_load", "objective"):   # the thesis cases ask for it
        assert load_scenario(name).processes.cpu_latency_us == 0, name
    assert load_scenario("variable_load", overrides={"processes.cpu_latency_us": 0}).processes.cpu_latency_us == 0
    assert load_scenario("variable_load", overrides={"processes.cpu_latency_us": 50}).processes.cpu_latency_us == 50


def test_grouped_devices_are_lean_unless_their_services_are_asked_for(tmp_path):
    from pvq_nodes.launch.plan import plan_run

    grouped = {"processes.mode": "grouped", "processes.devices_per_process": 3}
    for services, lean in ((None, True), (False, True), (True, False)):
        extra = {} if services is None else {"processes.device_services": services}
        scenario = load_scenario("variable_load", overrides={**grouped, **extra})
        assert scenario.processes.device_services is not lean
        plan = plan_run(scenario, tmp_path / f"run_{services}", domain_id=150, python="/venv/python")
        groups = [spec for spec in plan.specs if "--nodes" in spec.argv]
        assert len(groups) == 2 and all(("--lean" in spec.argv) is lean for spec in groups)
        assert all("--lean" not in spec.argv for spec in plan.specs if "--nodes" not in spec.argv)


def test_the_recorder_expects_a_physics_writer_per_device_process():
    from pvq_nodes.launch.node_params import injection_writers, node_parameters

    assert injection_writers(load_scenario("variable_load")) == 5
    grouped = load_scenario("variable_load",
                            overrides={"processes.mode": "grouped", "processes.devices_per_process": 2})
    assert injection_writers(grouped) == 3
    assert node_parameters(grouped)["recorder"]["ros__parameters"]["expect_injection_writers"] == 3


@pytest.mark.parametrize("overrides, field, words", [
    ({"processes.device_services": "no"}, "processes.device_services", "true or false|boolean"),
    ({"processes.realtime": "yes"}, "processes.realtime", "true or false|boolean"),
    ({"processes.cpu_latency_us": -1}, "processes.cpu_latency_us", "0..1000000 microseconds"),
    ({"processes.cpu_latency_us": 2_000_000}, "processes.cpu_latency_us", "got 2000000"),
    ({"processes.cpu_latency_us": 0.5}, "processes.cpu_latency_us", "integer"),
    ({"processes.cpu_latency_us": "0"}, "processes.cpu_latency_us", "integer"),
    ({"processes.mode": "threads"}, "processes.mode", "per_node, grouped"),
    ({"processes.devices_per_process": 0}, "processes.devices_per_process", "1..10000"),
    ({"processes.devices_per_process": 2.5}, "processes.devices_per_process", "integer"),
    ({"processes.mode": "grouped", "faults.events": [{"at_s": 1.0, "kill": "meter_bus4"}]},
     "faults.events[0].node", "shares a process"),
])
def test_bad_processes_values_are_named(overrides, field, words):
    with pytest.raises(ScenarioError, match=words) as info:
        load_scenario("variable_load", overrides=overrides)
    assert info.value.field == field


def test_grouped_run_may_still_kill_the_dispatcher():
    scenario = load_scenario("variable_load", overrides={
        "processes.mode": "grouped", "faults.events": [{"at_s": 1.0, "kill": "opf_dispatcher", "restart_after_s": 0.3}]})
    assert scenario.events[0].node == "opf_dispatcher"
