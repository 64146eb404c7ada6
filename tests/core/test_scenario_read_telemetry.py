"""``dispatch.read_telemetry`` (issue 7): the dispatcher reads its inputs as they arrive (default) or at the ticks;
``dispatch.dead_plant`` (issue 16): what it takes a plant whose telemetry writer is gone to do."""

from __future__ import annotations

import pytest

from pvq_nodes.core.scenario import ScenarioError, load_scenario
from pvq_nodes.launch.node_params import node_parameters


def test_default_reads_on_arrival_and_at_tick_reaches_the_dispatcher():
    assert load_scenario("variable_load").dispatch.read_telemetry == "on_arrival"
    params = node_parameters(load_scenario("variable_load"))["opf_dispatcher"]["ros__parameters"]
    assert params["read_telemetry_at_tick"] is False
    polled = load_scenario("variable_load", overrides={"dispatch.read_telemetry": "at_tick"})
    assert node_parameters(polled)["opf_dispatcher"]["ros__parameters"]["read_telemetry_at_tick"] is True


@pytest.mark.parametrize("value, words", [("polling", "on_arrival, at_tick"), (1, "string")])
def test_bad_read_telemetry_is_named(value, words):
    with pytest.raises(ScenarioError, match=words) as info:
        load_scenario("variable_load", overrides={"dispatch.read_telemetry": value})
    assert info.value.field == "dispatch.read_telemetry"


def test_dead_plant_ceases_by_default_and_fallback_reaches_the_dispatcher():
    assert load_scenario("variable_load").dispatch.dead_plant == "cease_to_energise"
    held = load_scenario("variable_load", overrides={"dispatch.dead_plant": "fallback"})
    assert node_parameters(held)["opf_dispatcher"]["ros__parameters"]["dead_plant_ceases"] is False


def test_bad_dead_plant_is_named():
    with pytest.raises(ScenarioError, match="cease_to_energise, fallback") as info:
        load_scenario("variable_load", overrides={"dispatch.dead_plant": "trip"})
    assert info.value.field == "dispatch.dead_plant"
