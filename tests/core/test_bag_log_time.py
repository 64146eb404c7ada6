"""``report.bag_log_time`` (issue 19): the recorder's parameter from the scenario, and a bad value named."""

from __future__ import annotations

import pytest

from pvq_nodes.core.scenario import ScenarioError, load_scenario
from pvq_nodes.launch.node_params import node_parameters


def test_the_recorder_gets_the_log_time_the_report_section_names():
    assert "log_time" not in node_parameters(load_scenario("variable_load"))["recorder"]["ros__parameters"]
    sim = load_scenario("variable_load", overrides={"report": {"bag_log_time": "sim"}})
    assert sim.bag_log_time == "sim"
    assert node_parameters(sim)["recorder"]["ros__parameters"]["log_time"] == "sim"
    with pytest.raises(ScenarioError, match=r"report\.bag_log_time.*must be one of receive, sim, got 'wall'"):
        load_scenario("variable_load", overrides={"report": {"bag_log_time": "wall"}})
