"""Generated scenarios (issue 7): placement rules, synthetic feeders, the written file loads, clear errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.scenario import load_scenario
from pvq_nodes.core.scenario.generate import GenerateError, GenerateSpec, place_buses, write_generated
from pvq_nodes.launch.node_params import node_parameters

CASE33 = read_case("case33bw")


@pytest.mark.parametrize("rule, expected", [
    ("all", list(range(2, 34))),
    ("none", []),
    ("every:8", [9, 17, 25, 33]),
    ("count:3", [2, 18, 33]),
    ("list:7,3", [7, 3]),
])
def test_placement_rules_select_the_buses_they_say(rule, expected):
    assert place_buses(rule, CASE33, option="plants") == expected


def test_share_and_loads_rules():
    share = place_buses("share:0.25", CASE33, option="plants")
    assert len(share) == 8 and share[0] == 2 and share[-1] == 33
    assert place_buses("loads", CASE33, option="meters") == [b for b in range(2, 34) if b in CASE33.load_buses]
    assert place_buses("inverters", read_case("thesis"), option="plants") == [3, 5]


@pytest.mark.parametrize("rule, words", [
    ("every:0", "not a placement rule"), ("share:1.5", "not a placement rule"), ("count:40", "only 32"),
    ("list:1", "bus 1 is not a non-slack bus"), ("list:3,3", "twice"), ("random", "not a placement rule"),
])
def test_bad_rules_name_the_option_and_value(rule, words):
    with pytest.raises(GenerateError, match=words) as info:
        place_buses(rule, CASE33, option="meters")
    assert str(info.value).startswith("meters:")


def test_case33bw_with_a_plant_at_every_bus_loads_and_gives_node_parameters(tmp_path: Path):
    path = write_generated(GenerateSpec(network="case33bw", plants="all", s_inverter_mva=0.1), tmp_path / "g.yaml")
    scenario = load_scenario(path)
    assert len(scenario.plants) == 32 and all(p.s_rating_mva == 0.1 for p in scenario.plants)
    assert scenario.meter_buses == CASE33.load_buses
    params = node_parameters(scenario)
    assert sum(name.startswith("inverter_bus") for name in params) == 32
    assert params["opf_dispatcher"]["ros__parameters"]["plant_buses"] == list(range(2, 34))


@pytest.mark.parametrize("periods, step_s", [((0.1, 0.1, 0.25), 0.05), ((0.02, 0.02, 0.25), 0.01),
                                             ((0.03, 0.1, 0.25), 0.01), ((0.5, 0.5, 1.0), 0.05)])
def test_generated_clock_step_is_the_longest_up_to_50_ms_that_every_period_falls_on(tmp_path: Path, periods,
                                                                                     step_s):
    telemetry, solver, dispatch = periods
    path = write_generated(GenerateSpec("case33bw", plants="all", telemetry_period_s=telemetry, solver_period_s=solver,
                                        dispatch_period_s=dispatch), tmp_path / "gen.yaml")
    scenario = load_scenario(path)
    assert scenario.clock_step_s == pytest.approx(step_s)
    for period in periods:
        assert period / step_s == pytest.approx(round(period / step_s), abs=1e-9)
    assert scenario.dispatch.read_telemetry == "at_tick"
    params = node_parameters(scenario)["opf_dispatcher"]["ros__parameters"]
    assert params["read_telemetry_at_tick"] is True


def test_synthetic_feeder_is_written_beside_the_scenario_and_is_reproducible(tmp_path: Path):
    spec = GenerateSpec(network="synthetic:300:seed=4", plants="count:30", meters="count:5", s_inverter_mva=0.05)
    first = write_generated(spec, tmp_path / "a" / "s.yaml")
    second = write_generated(spec, tmp_path / "b" / "s.yaml")
    assert (tmp_path / "a" / "s.m").read_text() == (tmp_path / "b" / "s.m").read_text()
    scenario = load_scenario(first)
    assert len(scenario.case.buses) == 300 and len(scenario.plants) == 30 and len(scenario.loads) == 5
    assert load_scenario(second).plant_buses == scenario.plant_buses


@pytest.mark.parametrize("network, words", [("synthetic:1", "2..20000"), ("no_such_case", "network:")])
def test_bad_network_is_named(tmp_path: Path, network, words):
    with pytest.raises(GenerateError, match=words):
        write_generated(GenerateSpec(network=network), tmp_path / "s.yaml")


def test_bad_numbers_and_suffix_are_named(tmp_path: Path):
    with pytest.raises(GenerateError, match="duration_s: must be a finite number > 0, got -1"):
        write_generated(GenerateSpec(network="thesis", duration_s=-1.0), tmp_path / "s.yaml")
    with pytest.raises(GenerateError, match=r"\.yaml or \.yml"):
        write_generated(GenerateSpec(network="thesis"), tmp_path / "s.txt")


def test_cli_generate_writes_a_scenario_and_refuses_to_overwrite(tmp_path: Path):
    out = tmp_path / "gen.yaml"
    cmd = [sys.executable, "-m", "pvq_nodes", "scenario", "generate", "case33bw", "--plants", "count:4",
           "--s-inverter-mva", "0.2", "--out", str(out)]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert first.returncode == 0, first.stderr
    assert "plants    4" in first.stdout and out.exists()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "--force" in again.stderr
    check = subprocess.run([sys.executable, "-m", "pvq_nodes", "scenario", "check", str(tmp_path / "nope.yaml")],
                           capture_output=True, text=True, timeout=60)
    assert check.returncode == 2 and "nope.yaml" in check.stderr


def test_many_generated_devices_are_grouped_and_the_summary_stays_short(tmp_path):
    from pvq_nodes.core.scenario import scenario_summary_text
    from pvq_nodes.core.scenario.generate import GenerateError, GenerateSpec, write_generated

    big = load_scenario(write_generated(GenerateSpec("synthetic:200", plants="count:20"), tmp_path / "big.yaml"))
    assert big.processes.grouped and big.processes.devices_per_process == 25
    text = scenario_summary_text(big)
    assert "... and 10 more plants" in text and "... and 189 more loads" in text
    nodes = text.splitlines()[-1]                        # 20 plants, 200 meters, clock, solver, dispatcher, recorder
    assert len(text.splitlines()) < 60 and nodes.startswith("nodes     223: ") and nodes.endswith("... and 213 more")
    small = load_scenario(write_generated(GenerateSpec("case33bw", plants="count:4", meters="count:4"),
                                          tmp_path / "small.yaml"))
    assert not small.processes.grouped
    with pytest.raises(GenerateError, match="devices_per_process: must be within 1.."):
        write_generated(GenerateSpec("case33bw", devices_per_process=0), tmp_path / "bad.yaml")
