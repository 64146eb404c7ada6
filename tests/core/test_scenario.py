"""Scenario files: loading, validation messages, node parameters, params-file round trip, fuzzing."""

from __future__ import annotations

import copy
import subprocess
import sys
import json
import math
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pvq_nodes.core.breakers import BreakerAction
from pvq_nodes.core.casefile import read_case, shipped_cases
from pvq_nodes.core.local_control import FallbackSpec
from pvq_nodes.core.network import BusKind
from pvq_nodes.core.profiles import Profile
from pvq_nodes.core.scenario import (PlantModel, Scenario, ScenarioError, load_scenario, scenario_summary_text,
                                     shipped_scenarios)
from pvq_nodes.launch.node_params import node_parameters, read_params_file, write_params_file
from tests.core.scenario_helpers import delete_at, mutate, set_at, shipped_dict, write_scenario

THESIS_SCENARIOS = ("constant_q", "irradiance_ramp", "variable_load", "objective")


def _minimal() -> dict[str, Any]:
    return {"network": "thesis", "duration_s": 2.0, "plants": [{"bus": 3, "irradiance_w_m2": 1000}]}


# ================================================================================================
# shipped scenarios
# ================================================================================================
def test_the_four_thesis_scenarios_are_shipped():
    assert set(THESIS_SCENARIOS) <= set(shipped_scenarios())
    for name, path in shipped_scenarios().items():
        assert path.is_file() and path.stem == name


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_every_shipped_scenario_loads(name):
    scenario = load_scenario(name)
    assert isinstance(scenario, Scenario)
    assert scenario.name == name
    assert scenario.source == shipped_scenarios()[name].resolve()
    assert load_scenario(shipped_scenarios()[name]) == scenario          # by path as well as by name
    assert scenario_summary_text(scenario).startswith(f"scenario {name}")


@pytest.mark.parametrize("name", THESIS_SCENARIOS)
def test_thesis_scenarios_share_the_chapter_5_setup(name):
    s = load_scenario(name)
    assert s.network == "thesis" and s.case.name == "thesis"
    assert s.duration_s == 2.0 and s.real_time_factor == 0.5
    assert s.dispatch.period_s == 0.25 and s.dispatch.monitored_loads == (4, 6)
    assert s.plant_buses == [3, 5]
    assert all(p.s_rating_mva == 0.5 and p.p_rated_mw == pytest.approx(0.45) for p in s.plants)
    assert all(p.model is PlantModel.REDUCED for p in s.plants)
    assert s.meter_buses == [2, 4, 6]
    bus2 = s.load(2)
    assert bus2.from_case and bus2.schedule == () and bus2.branches == ()
    assert bus2.panel().names == () and bus2.panel().p_mw == 0.0
    assert (bus2.initial_p_mw, bus2.initial_q_mvar) == pytest.approx((5.0, 1.7))   # thesis table 4.1


def test_constant_q_is_unity_power_factor_with_high_and_minimal_sun():
    s = load_scenario("constant_q")
    assert s.dispatch.enabled is False
    assert s.plant(3).irradiance_w_m2 == Profile.constant(1000.0)
    assert s.plant(5).irradiance_w_m2 == Profile.constant(20.0)
    # loads as the case file (thesis table 4.1)
    flat = [x for ld in s.loads for x in (ld.initial_p_mw, ld.initial_q_mvar)]
    assert flat == pytest.approx([5.0, 1.7, 3.0, 1.0, 3.0, 1.7])
    assert all(ld.from_case and not ld.schedule for ld in s.loads)


def test_irradiance_ramp_profiles():
    s = load_scenario("irradiance_ramp")
    assert s.dispatch.enabled is True
    up, down = s.plant(3).irradiance_w_m2, s.plant(5).irradiance_w_m2
    assert [up.value(t) for t in (0.0, 1.0, 2.0, 3.0)] == pytest.approx([50.0, 525.0, 1000.0, 1000.0])
    assert [down.value(t) for t in (0.0, 1.0, 2.0)] == pytest.approx([1000.0, 525.0, 50.0])


def test_variable_load_breakers_reproduce_the_thesis_timeline():
    s = load_scenario("variable_load")
    assert s.dispatch.enabled is True
    assert all(p.irradiance_w_m2.value(1.0) == 1.0 for p in s.plants)
    expected = {4: lambda t: (3.0, 1.7) if t < 1.1 else (1.0, 0.0),
                6: lambda t: (3.0, 1.7) if t < 0.6 else (3.0, -1.2)}
    for bus, law in expected.items():
        panel = s.load(bus).panel()
        for k in range(0, 401):
            t = k * 0.005
            panel.advance(t)
            assert (panel.p_mw, panel.q_mvar) == pytest.approx(law(t + 1e-9)), (bus, t)


def test_objective_has_support_enabled_and_no_breaker_operations():
    s = load_scenario("objective")
    assert s.dispatch.enabled is True
    assert all(not ld.schedule and ld.from_case for ld in s.loads)
    assert all(p.irradiance_w_m2.maximum <= 1.0 for p in s.plants)
    baseline = load_scenario("objective", overrides={"dispatch": {"enabled": False}})
    assert baseline.dispatch.enabled is False
    assert baseline.dispatch.period_s == 0.25 and baseline.plants == s.plants     # the rest kept


# ================================================================================================
# node parameters
# ================================================================================================
def _params(name: str = "variable_load", **kw: Any) -> dict[str, dict[str, Any]]:
    return {node: entry["ros__parameters"] for node, entry in node_parameters(load_scenario(name), **kw).items()}


COMMON = {"use_sim_time": True, "pace": "realtime", "physics_domain_id": -1}


def test_variable_load_node_parameters(tmp_path):
    params = _params(output_dir=tmp_path / "bag")
    assert set(params) == {"scenario_clock", "feeder_solver", "inverter_bus3", "inverter_bus5", "meter_bus2",
                           "meter_bus4", "meter_bus6", "opf_dispatcher", "recorder"}
    assert all(p["use_sim_time"] is True for p in params.values())
    thesis_cf = str(shipped_cases()["thesis"].resolve())
    # every node: the pace (a 2 s scenario without the key runs in real time) and the physics plane's domain
    # (-1, the SCADA domain itself, without a run's domain id)

    assert params["scenario_clock"] == {**COMMON, "duration_s": 2.0, "real_time_factor": 0.5,
                                        "clock_step_s": 0.005}
    assert params["feeder_solver"] == {**COMMON, "network": thesis_cf, "solve_period_s": 0.02,
                                       "plant_buses": [3, 5], "meter_buses": [2, 4, 6],
                                       "plant_s_rating_mva": [0.5, 0.5], "v_substation_pu": 1.0, "real_time_factor": 0.5}
    # the fallback parameters (docs/architecture.md "Node parameters added"), at their defaults; no faults: no
    # link_faults key at all. QoS deadlines are wall time: the sim-time 0.375 s / 0.1 s at rtf 0.5 are 0.75 / 0.2.
    fallback = {"fallback_mode": "hold", "reversion_timeout_s": 0.75, "ramp_time_s": 0.1,
                "fallback_power_factor": 0.95, "fallback_pf_absorbing": False,
                "volt_var_v_pu": [0.92, 0.98, 1.02, 1.08], "volt_var_q_pct": [44.0, 0.0, 0.0, -44.0],
                "start_in_fallback": False, "command_deadline_s": 0.75, "liveliness_lease_s": 1.0,
                "real_time_factor": 0.5}
    assert params["inverter_bus3"] == {**COMMON, "bus": 3, "s_rating_mva": 0.5,
                                       "p_rated_mw": pytest.approx(0.45), "model": "reduced",
                                       "response_time_s": 0.02, "telemetry_period_s": 0.02,
                                       "irradiance_t_s": [0.0], "irradiance_w_m2": [1.0],
                                       "temperature_t_s": [0.0], "temperature_c": [25.0], **fallback}
    link = {"liveliness_lease_s": 1.0, "real_time_factor": 0.5}
    assert params["meter_bus4"] == {**COMMON, "bus": 4, "telemetry_period_s": 0.02, **link,
                                    "breaker_names": ["BRK4a", "BRK4b"], "breaker_p_mw": [3.0, 1.0],
                                    "breaker_q_mvar": [1.7, 0.0], "breaker_closed": [True, False],
                                    "schedule_at_s": [1.1, 1.1], "schedule_breaker": ["BRK4a", "BRK4b"],
                                    "schedule_action": ["open", "close"], "breaker_interlocks": ["BRK4a,BRK4b"]}
    assert params["meter_bus6"]["breaker_q_mvar"] == [1.7, -1.2]
    assert params["meter_bus6"]["schedule_at_s"] == [0.6, 0.6]
    # a meter without breakers: the constant case-file load, no breaker or schedule lists at all
    assert params["meter_bus2"] == {**COMMON, "bus": 2, "telemetry_period_s": 0.02, **link,
                                    "p_mw": 5.0, "q_mvar": 1.7}
    assert params["opf_dispatcher"] == {**COMMON, "network": thesis_cf, "enabled": True,
                                        "q_support": True,
                                        "period_s": 0.25, "first_at_s": 0.25, "plant_buses": [3, 5],
                                        "plant_s_rating_mva": [0.5, 0.5], "monitored_loads": [4, 6],
                                        "command_valid_for_s": 1.0, "staleness_limit_s": 1.0,
                                        "telemetry_deadline_s": 0.2, "read_telemetry_at_tick": False,
                                        "dead_plant_ceases": True, **link,
                                        "plant_fallbacks": params["opf_dispatcher"]["plant_fallbacks"]}
    assert json.loads(params["opf_dispatcher"]["plant_fallbacks"]) == [FallbackSpec().to_dict()] * 2
    # the recorder must record the physical injections, each device's telemetry, the security events, the
    # commands, setpoint and status
    expect = ["/grid/state", "/security/events", "/substation/v_setpoint", "/dispatcher/status",
              "/physics/injections"]
    for bus in (3, 5):
        expect += [f"/inverter/bus{bus}/telemetry", f"/inverter/bus{bus}/q_cmd"]
    for bus in (2, 4, 6):
        expect += [f"/meter/bus{bus}/telemetry"]
    assert params["recorder"] == {**COMMON, "output_dir": str((tmp_path / "bag").resolve()), "expect_topics": expect,
                                  "expect_injection_writers": 5}          # a process per device


def _walk_values(value: Any):
    if isinstance(value, dict):
        for v in value.values():
            yield from _walk_values(v)
    else:
        yield value


DOUBLE_KEYS = {"p_mw", "q_mvar", "duration_s", "real_time_factor", "clock_step_s", "solve_period_s", "v_substation_pu",
               "s_rating_mva", "p_rated_mw", "response_time_s", "telemetry_period_s", "period_s", "first_at_s",
               "command_valid_for_s", "staleness_limit_s", "telemetry_deadline_s", "liveliness_lease_s",
               "reversion_timeout_s", "ramp_time_s", "fallback_power_factor", "command_deadline_s"}
DOUBLE_LIST_KEYS = {"plant_s_rating_mva", "irradiance_t_s", "irradiance_w_m2", "temperature_t_s", "temperature_c",
                    "breaker_p_mw", "breaker_q_mvar", "schedule_at_s", "volt_var_v_pu", "volt_var_q_pct"}
INT_KEYS = {"bus"}
INT_LIST_KEYS = {"plant_buses", "meter_buses", "monitored_loads"}


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_parameter_types_are_what_rclpy_infers(name):
    """Doubles are floats (never ints), ints are ints (never bools), lists are non-empty and uniform."""
    for node, params in _params(name).items():
        for key, value in params.items():
            where = f"{node}.{key}"
            if isinstance(value, list):
                assert value, f"{where} is an empty list"
                assert len({type(v) for v in value}) == 1, where
            if key in DOUBLE_KEYS:
                assert type(value) is float, where
            if key in DOUBLE_LIST_KEYS:
                assert all(type(v) is float for v in value), where
            if key in INT_KEYS:
                assert type(value) is int, where
            if key in INT_LIST_KEYS:
                assert all(type(v) is int for v in value), where
        if "network" in params:
            assert Path(params["network"]).is_absolute() and Path(params["network"]).is_file()


def test_recorder_output_dir_left_out_without_one():
    recorder = _params("objective")["recorder"]
    assert {k: v for k, v in recorder.items() if k not in ("expect_topics", "expect_injection_writers")} == COMMON


def test_constant_q_parameters_say_disabled_and_profiles_are_single_points():
    params = _params("constant_q")
    assert params["opf_dispatcher"]["enabled"] is False
    assert params["inverter_bus3"]["irradiance_w_m2"] == [1000.0]
    assert params["inverter_bus5"]["irradiance_w_m2"] == [20.0]
    ramp = _params("irradiance_ramp")
    assert ramp["inverter_bus3"]["irradiance_t_s"] == [0.0, 2.0]
    assert ramp["inverter_bus3"]["irradiance_w_m2"] == [50.0, 1000.0]
    assert ramp["inverter_bus5"]["irradiance_w_m2"] == [1000.0, 50.0]


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_params_file_round_trip(name, tmp_path):
    scenario = load_scenario(name)
    out = write_params_file(scenario, tmp_path / "sub" / "params.yaml", output_dir=tmp_path / "bag")
    assert out.is_file()
    expected = node_parameters(scenario, output_dir=tmp_path / "bag")
    text = out.read_text(encoding="utf-8")
    # plain PyYAML reads it back to the same values and types
    back = yaml.safe_load(text)
    assert back == expected
    for node, entry in expected.items():
        for key, value in entry["ros__parameters"].items():
            assert type(back[node]["ros__parameters"][key]) is type(value), (node, key)
    assert read_params_file(out) == expected
    # strings are quoted so rcl never reads a name as a number; keys are plain
    assert '"reduced"' in text and "ros__parameters:" in text and '"ros__parameters"' not in text


def test_params_file_quotes_number_like_breaker_names(tmp_path):
    text = shipped_scenarios()["variable_load"].read_text(encoding="utf-8")
    text = text.replace("BRK4a", '"1e3"').replace("BRK4b", "'nan'")
    scenario = load_scenario(write_scenario(tmp_path, text, "names.yaml"))
    assert scenario.load(4).panel().names == ("1e3", "nan")
    out = write_params_file(scenario, tmp_path / "p.yaml")
    text = out.read_text(encoding="utf-8")
    assert '"1e3"' in text and '"nan"' in text
    assert yaml.safe_load(text)["meter_bus4"]["ros__parameters"]["breaker_names"] == ["1e3", "nan"]


# ================================================================================================
# defaults, network model, overrides, paths
# ================================================================================================
def test_defaults_follow_the_architecture_document(tmp_path):
    data = _minimal()
    data["loads"] = [{"bus": 2}, {"bus": 4}, {"bus": 6}]
    s = load_scenario(write_scenario(tmp_path, data, "mini.yaml"))
    assert s.name == "mini" and s.description == ""
    assert (s.real_time_factor, s.clock_step_s, s.telemetry_period_s, s.solver_period_s) == (1.0, 0.005, 0.02, 0.02)
    d = s.dispatch
    assert (d.enabled, d.period_s, d.first_at_s, d.command_valid_for_s) == (True, 0.25, 0.25, 1.0)
    assert d.monitored_loads == (4, 6)                       # the thesis' Bus4 and Bus6
    plant = s.plant(3)
    assert plant.s_rating_mva == 0.5                          # the case file's rating (500000 VA)
    assert plant.p_rated_mw == pytest.approx(0.45)           # 0.9 * s_rating
    assert plant.model is PlantModel.REDUCED and plant.response_time_s == 0.02
    assert plant.temperature_c == Profile.constant(25.0)
    assert s.v_substation_pu == read_case("thesis").slack_bus.v_pu


def test_default_monitored_loads_and_derived_defaults(tmp_path):
    data = _minimal()
    data["loads"] = [{"bus": 2}]
    data["dispatch"] = {"period_s": 0.5}
    s = load_scenario(write_scenario(tmp_path, data, "mini.yaml"))
    assert s.dispatch.monitored_loads == (2,)                # no Bus4/Bus6 metered: every meter bus
    assert s.dispatch.first_at_s == 0.5 and s.dispatch.command_valid_for_s == 2.0
    assert "monitored_loads" in node_parameters(s)["opf_dispatcher"]["ros__parameters"]
    del data["loads"]
    s = load_scenario(write_scenario(tmp_path, data, "mini.yaml"))
    assert s.loads == () and s.dispatch.monitored_loads == ()
    params = node_parameters(s)
    assert "monitored_loads" not in params["opf_dispatcher"]["ros__parameters"]    # empty list left out
    assert "meter_buses" not in params["feeder_solver"]["ros__parameters"]


def test_network_model_places_exactly_the_plants(tmp_path):
    s = load_scenario("variable_load")
    net = s.network_model()
    assert net.inverter_buses == [3, 5]
    assert [g.s_rating_mva for g in net.inverters] == [0.5, 0.5]
    assert net.substation is not None and net.substation.bus == 1
    loaded = s.network_model(initial_loads=True)
    assert (loaded.buses[loaded.bus_index(4)].p_load_mw, loaded.buses[loaded.bus_index(4)].q_load_mvar) == (3.0, 1.7)
    assert s.case.buses[s.case.bus_index(4)].q_load_mvar == 1.0              # the case itself untouched

    data = _minimal()
    data["plants"] = [{"bus": 4, "s_rating_mva": 0.3, "irradiance_w_m2": 500}]
    moved = load_scenario(write_scenario(tmp_path, data, "moved.yaml")).network_model()
    assert moved.inverter_buses == [4] and moved.inverters[0].s_rating_mva == 0.3


def test_overrides_nested_and_dotted():
    s = load_scenario("variable_load", overrides={"real_time_factor": 2.0, "dispatch.enabled": False,
                                                   "plants[1].irradiance_w_m2": 500,
                                                   "loads[1].schedule[0].at_s": 1.5,
                                                   "loads[1].interlocks": []})   # (1.5 s would break it)
    assert s.real_time_factor == 2.0 and s.dispatch.enabled is False
    assert s.plant(5).irradiance_w_m2 == Profile.constant(500.0)
    assert s.load(4).schedule[0].at_s == 1.5 and s.load(4).schedule[1].at_s == 1.1
    ramp = load_scenario("constant_q", overrides={"plants[0].irradiance_w_m2": {"t_s": [0, 1], "value": [0, 800]}})
    assert ramp.plant(3).irradiance_w_m2.value(0.5) == pytest.approx(400.0)
    assert load_scenario("objective") == load_scenario("objective", overrides={})


@pytest.mark.parametrize("overrides, field, fragment", [
    ({"real_time_factor": 0}, "real_time_factor", "set by an override"),
    ({"dispatch": {"period_s": "fast"}}, "dispatch.period_s", "must be a number"),
    ({"plants[7].bus": 3}, "plants[7]", "no such list entry"),
    ({"no such key": 1}, "", "not a field path"),
    ({"duration_s.x": 1}, "duration_s", "not a mapping"),
])
def test_bad_overrides_are_scenario_errors(overrides, field, fragment):
    with pytest.raises(ScenarioError) as info:
        load_scenario("variable_load", overrides=overrides)
    assert info.value.field == field and fragment in str(info.value)
    assert str(info.value).startswith("variable_load.yaml: ")


def test_relative_network_path_is_relative_to_the_scenario_file(tmp_path):
    (tmp_path / "cases").mkdir()
    shutil.copy(shipped_cases()["thesis"], tmp_path / "cases" / "mine.cf")
    (tmp_path / "scen").mkdir()
    data = _minimal()
    data["network"] = "../cases/mine.cf"
    s = load_scenario(write_scenario(tmp_path / "scen", data, "rel.yaml"))
    assert s.network_path == (tmp_path / "cases" / "mine.cf").resolve()
    assert node_parameters(s)["feeder_solver"]["ros__parameters"]["network"] == str(s.network_path)
    data["network"] = str(tmp_path / "cases" / "mine.cf")          # absolute works too
    assert load_scenario(write_scenario(tmp_path / "scen", data, "abs.yaml")).network_path == s.network_path


def test_broken_case_file_is_reported_on_the_network_field(tmp_path):
    (tmp_path / "broken.cf").write_text("this is not a case file\n", encoding="utf-8")
    data = _minimal()
    data["network"] = "broken.cf"
    with pytest.raises(ScenarioError) as info:
        load_scenario(write_scenario(tmp_path, data))
    assert info.value.field == "network"
    assert "broken.cf" in str(info.value)


def test_exponent_floats_without_dot_are_numbers(tmp_path):
    text = ("network: thesis\nduration_s: 2e0\nclock_step_s: 5e-3\nplants:\n"
            "  - {bus: 3, irradiance_w_m2: 1E3, p_rated_mw: 4.5e-1}\n")
    s = load_scenario(write_scenario(tmp_path, text, "exp.yaml"))
    assert (s.duration_s, s.clock_step_s) == (2.0, 0.005)
    assert s.plant(3).irradiance_w_m2.value(0) == 1000.0 and s.plant(3).p_rated_mw == 0.45


# ================================================================================================
# validation errors: each names the file and the field
# ================================================================================================
# (id, mutation of variable_load.yaml, field, message fragment)
BAD_VARIANTS = [
    ("unknown-top-key", set_at(("durations",), 2.0), "durations", "allowed keys: name, description, network"),
    ("missing-duration", delete_at(("duration_s",)), "duration_s", "required"),
    ("zero-duration", set_at(("duration_s",), 0), "duration_s", "must be > 0"),
    ("string-duration", set_at(("duration_s",), "2 s"), "duration_s", "must be a number"),
    ("nan-duration", set_at(("duration_s",), math.nan), "duration_s", "finite"),
    ("negative-rtf", set_at(("real_time_factor",), -1.0), "real_time_factor", "must be > 0"),
    ("zero-clock-step", set_at(("clock_step_s",), 0.0), "clock_step_s", "must be > 0"),
    ("clock-step-over-duration", set_at(("clock_step_s",), 3.0), "clock_step_s", "duration_s"),
    ("zero-telemetry-period", set_at(("telemetry_period_s",), 0), "telemetry_period_s", "must be > 0"),
    ("negative-solver-period", set_at(("solver_period_s",), -0.02), "solver_period_s", "must be > 0"),
    ("dispatch-faster-than-solver", set_at(("dispatch", "period_s"), 0.01), "dispatch.period_s", "solver_period_s"),
    ("dispatch-typo", set_at(("dispatch", "perod_s"), 0.25), "dispatch.perod_s", "allowed keys: enabled"),
    ("enabled-string", set_at(("dispatch", "enabled"), "yes"), "dispatch.enabled", "true or false"),
    ("first-at-negative", set_at(("dispatch", "first_at_s"), -0.25), "dispatch.first_at_s", ">= 0"),
    ("valid-for-zero", set_at(("dispatch", "command_valid_for_s"), 0), "dispatch.command_valid_for_s", "> 0"),
    ("monitored-not-a-meter", set_at(("dispatch", "monitored_loads"), [4, 5]), "dispatch.monitored_loads[1]",
     "no loads entry"),
    ("monitored-twice", set_at(("dispatch", "monitored_loads"), [4, 4]), "dispatch.monitored_loads[1]", "twice"),
    ("unknown-network", set_at(("network",), "no_such_case"), "network", "shipped cases"),
    ("network-not-string", set_at(("network",), 6), "network", "must be a string"),
    ("plant-at-slack", set_at(("plants", 0, "bus"), 1), "plants[0].bus", "slack"),
    ("plant-unknown-bus", set_at(("plants", 0, "bus"), 99), "plants[0].bus", "no bus 99"),
    ("plant-bus-bool", set_at(("plants", 0, "bus"), True), "plants[0].bus", "integer"),
    ("plant-bus-float", set_at(("plants", 0, "bus"), 3.5), "plants[0].bus", "integer"),
    ("duplicate-plant", set_at(("plants", 1, "bus"), 3), "plants[1].bus", "already has a plant"),
    ("plant-no-inverter-no-rating", lambda d: (d["plants"][0].update(bus=4), d["plants"][0].pop("s_rating_mva")),
     "plants[0].bus", "give s_rating_mva"),
    ("zero-rating", set_at(("plants", 0, "s_rating_mva"), 0.0), "plants[0].s_rating_mva", "> 0"),
    ("p-rated-over-s", set_at(("plants", 0, "p_rated_mw"), 0.6), "plants[0].p_rated_mw", "s_rating_mva = 0.5"),
    ("negative-irradiance", set_at(("plants", 0, "irradiance_w_m2"), -5), "plants[0].irradiance_w_m2",
     "within [0.0, 2000.0]"),
    ("negative-irradiance-in-profile", set_at(("plants", 1, "irradiance_w_m2"), {"t_s": [0, 1], "value": [10, -1]}),
     "plants[1].irradiance_w_m2.value[1]", "within"),
    ("profile-not-increasing", set_at(("plants", 1, "irradiance_w_m2"), {"t_s": [1, 0], "value": [10, 20]}),
     "plants[1].irradiance_w_m2", "strictly increasing"),
    ("profile-bad-time", set_at(("plants", 1, "irradiance_w_m2"), {"t_s": [0, "x"], "value": [10, 20]}),
     "plants[1].irradiance_w_m2.t_s[1]", "must be a number"),
    ("hot-temperature", set_at(("plants", 0, "temperature_c"), 500), "plants[0].temperature_c", "within"),
    ("unknown-model", set_at(("plants", 0, "model"), "fancy"), "plants[0].model", "reduced, detailed"),
    ("negative-response", set_at(("plants", 0, "response_time_s"), -0.1), "plants[0].response_time_s", ">= 0"),
    ("missing-irradiance", delete_at(("plants", 0, "irradiance_w_m2")), "plants[0].irradiance_w_m2", "required"),
    ("no-plants", set_at(("plants",), []), "plants", "at least one plant"),
    ("plants-not-list", set_at(("plants",), {"bus": 3}), "plants", "must be a list"),
    ("duplicate-load", set_at(("loads", 1, "bus"), 2), "loads[1].bus", "already has a load entry"),
    ("load-bus-unknown", set_at(("loads", 0, "bus"), 7), "loads[0].bus", "no bus 7"),
    ("schedule-negative-time", set_at(("loads", 1, "schedule", 0, "at_s"), -1), "loads[1].schedule[0].at_s",
     "must be within [0, duration_s"),
    ("schedule-after-end", set_at(("loads", 2, "schedule", 1, "at_s"), 2.5), "loads[2].schedule[1].at_s",
     "duration_s = 2.0"),
    ("schedule-unknown-breaker", set_at(("loads", 1, "schedule", 0, "breaker"), "BRK9"),
     "loads[1].schedule[0].breaker", "BRK4a, BRK4b"),
    ("schedule-bad-action", set_at(("loads", 1, "schedule", 1, "action"), "toggle"), "loads[1].schedule[1].action",
     "open, close"),
    ("schedule-missing-action", delete_at(("loads", 1, "schedule", 1, "action")), "loads[1].schedule[1].action",
     "required"),
    ("duplicate-breaker", set_at(("loads", 1, "branches", 1, "breaker"), "BRK4a"), "loads[1].branches[1].breaker",
     "duplicate"),
    ("bad-breaker-name", set_at(("loads", 1, "branches", 0, "breaker"), "BRK 4a"), "loads[1].branches[0].breaker",
     "letters"),
    ("schedule-without-branches", set_at(("loads", 0, "schedule"), [{"at_s": 1.0, "breaker": "X", "action": "open"}]),
     "loads[0].schedule", "no breakers"),
    ("empty-branches", set_at(("loads", 2, "branches"), []), "loads[2].branches", "at least one branch"),
    ("closed-string", set_at(("loads", 1, "branches", 0, "closed"), "true"), "loads[1].branches[0].closed",
     "true or false"),
    ("q-infinite", set_at(("loads", 2, "branches", 1, "q_mvar"), math.inf), "loads[2].branches[1].q_mvar", "finite"),
    ("bad-name", set_at(("name",), "my scenario/1"), "name", "letters"),
    ("bad-v-substation", set_at(("v_substation_pu",), 1.5), "v_substation_pu", "<= 1.2"),
]


@pytest.mark.parametrize("mutate, field, fragment", [v[1:] for v in BAD_VARIANTS], ids=[v[0] for v in BAD_VARIANTS])
def test_validation_error_names_file_and_field(tmp_path, mutate, field, fragment):
    data = copy.deepcopy(shipped_dict("variable_load"))
    mutate(data)
    path = write_scenario(tmp_path, data)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert err.path == path
    assert err.field == field
    assert str(err).startswith(f"{path}: {field}: "), str(err)
    assert fragment in err.message, str(err)
    assert err.line is not None and str(err).endswith(f"(line {err.line})")


def test_message_matches_the_documented_example():
    data = shipped_dict("variable_load")
    data["loads"][1]["schedule"][0]["at_s"] = -1
    with tempfile.TemporaryDirectory() as tmp:
        path = write_scenario(Path(tmp), data, "variable_load.yaml")
        with pytest.raises(ScenarioError) as info:
            load_scenario(path)
    assert str(info.value).startswith(f"{path}: loads[1].schedule[0].at_s: must be within [0, duration_s = 2.0], "
                                      f"got -1.0")


def test_line_numbers_point_at_the_field(tmp_path):
    text = shipped_scenarios()["variable_load"].read_text(encoding="utf-8")
    bad = text.replace("{at_s: 1.1, breaker: BRK4b, action: close}", "{at_s: 1.1, breaker: BRK4c, action: close}")
    path = write_scenario(tmp_path, bad, "lines.yaml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    expected_line = next(i for i, line in enumerate(bad.splitlines(), 1) if "BRK4c" in line)
    assert info.value.field == "loads[1].schedule[1].breaker" and info.value.line == expected_line


@pytest.mark.parametrize("text, fragment", [
    ("", "empty file"),
    ("# only a comment\n", "empty file"),
    ("- 1\n- 2\n", "must be a mapping"),
    ("network: thesis\n  duration_s: [\n", "invalid YAML"),
    ("network: thesis\nnetwork: thesis\n", "duplicate key"),
    ("just a string", "must be a mapping"),
    ("? [1, 2]\n: 3\n", "invalid YAML"),
    ("!!timestamp name: x\nduration_s: 2\n", "invalid YAML: a tag or value PyYAML cannot construct"),  # fuzzer find
])
def test_file_level_errors(tmp_path, text, fragment):
    path = write_scenario(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert fragment in str(info.value)
    assert str(info.value).startswith(f"{path}: ")


def test_unknown_name_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="shipped scenarios: .*variable_load") as info:
        load_scenario("no_such_scenario")
    assert info.value.field == ""
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "absent.yaml")
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario(tmp_path)
    (tmp_path / "latin1.yaml").write_bytes(b"name: caf\xe9\n")
    with pytest.raises(ScenarioError, match="UTF-8"):
        load_scenario(tmp_path / "latin1.yaml")


def _alias_bomb(indent: str) -> str:
    """A "billion laughs" list: 10 levels of 9 aliases each, 9**10 leaves when expanded."""
    rows = [f"{indent}- &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    rows += [f"{indent}- &a{k} [{', '.join([f'*a{k - 1}'] * 9)}]" for k in range(1, 10)]
    return "\n".join(rows) + "\n"


@pytest.mark.parametrize("where", ["description", "irradiance"])
@pytest.mark.parametrize("overrides", [None, {"real_time_factor": 2.0}])
def test_alias_bomb_is_rejected_quickly(tmp_path, where, overrides):
    """Shared aliases are never expanded: not when parsing, copying for overrides, or writing the message."""
    head = "network: thesis\nduration_s: 2.0\n"
    if where == "description":
        text = head + "plants: [{bus: 3, irradiance_w_m2: 1}]\ndescription:\n" + _alias_bomb("  ")
    else:
        text = head + "plants:\n  - bus: 3\n    irradiance_w_m2:\n" + _alias_bomb("      ")
    path = write_scenario(tmp_path, text)
    start = time.monotonic()
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, overrides=overrides)
    assert time.monotonic() - start < 2.0
    assert len(str(info.value)) < 400
    assert info.value.field == {"description": "description", "irradiance": "plants[0].irradiance_w_m2"}[where]


def test_recursive_structure_is_rejected(tmp_path):
    path = write_scenario(tmp_path, "network: thesis\nduration_s: 2.0\nplants: &p [*p]\n")
    with pytest.raises(ScenarioError, match=r"plants\[0\]"):
        load_scenario(path)


# ================================================================================================
# fuzzing: only ScenarioError, never another exception, never a hang
# ================================================================================================
@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("scenario_fuzz")


_scalars = st.one_of(
    st.none(), st.booleans(),
    st.integers(min_value=-10**30, max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.sampled_from(["thesis", "open", "close", "BRK4a", "reduced", "detailed", "1e3", "-1", "", "yes"]),
    st.sampled_from([0, 1, 2, 3, 4, 5, 6, 7, 0.0, 0.25, 0.5, 2.0, -1.0, 1e9]),
)
_keys = st.one_of(st.sampled_from(["bus", "t_s", "value", "at_s", "breaker", "action", "branches", "schedule",
                                   "enabled", "period_s", "p_mw", "q_mvar", "closed", "network", "plants",
                                   "loads", "dispatch", "irradiance_w_m2"]), st.text(max_size=8))
_values = st.recursive(_scalars, lambda children: st.one_of(st.lists(children, max_size=4),
                                                            st.dictionaries(_keys, children, max_size=4)),
                       max_leaves=12)


def _load_fuzzed(directory: Path, text: str, overrides: dict | None = None) -> None:
    path = directory / "fuzz.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        scenario = load_scenario(path, overrides=overrides)
    except ScenarioError as exc:
        assert str(exc).startswith(f"{path}: ")
        assert exc.path == path
        return
    # whatever passed validation must also give parameters and a summary without raising
    assert node_parameters(scenario)
    assert scenario_summary_text(scenario)


_FUZZ_SETTINGS = settings(max_examples=150, deadline=2000,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@_FUZZ_SETTINGS
@given(base=st.sampled_from(THESIS_SCENARIOS), data=st.data())
def test_fuzz_mutations_of_shipped_scenarios(fuzz_dir, base, data):
    doc = mutate(copy.deepcopy(shipped_dict(base)), data, _values, _keys)
    _load_fuzzed(fuzz_dir, yaml.safe_dump(doc, sort_keys=False))


@_FUZZ_SETTINGS
@given(doc=st.dictionaries(st.sampled_from(["name", "description", "network", "duration_s", "real_time_factor",
                                            "clock_step_s", "telemetry_period_s", "solver_period_s",
                                            "v_substation_pu", "dispatch", "plants", "loads", "other"]),
                           _values, max_size=8))
def test_fuzz_random_structures(fuzz_dir, doc):
    doc.setdefault("network", "thesis")
    _load_fuzzed(fuzz_dir, yaml.safe_dump(doc, sort_keys=False))


@_FUZZ_SETTINGS
@given(text=st.one_of(st.text(max_size=200),
                      st.lists(st.sampled_from(["network: thesis\n", "duration_s: 2\n", "plants:\n", "  - bus: 3\n",
                                                "    irradiance_w_m2: 5\n", "loads: [", "{", "}", "]", "&a ", "*a",
                                                "  ", "- ", ": ", "!!python/object:os.system ", "'", '"', "\t",
                                                "? ", "%YAML 1.1\n", "---\n", "...\n", "<<: *a\n", "1e3", ".nan"]),
                               max_size=25).map("".join)))
def test_fuzz_raw_text(fuzz_dir, text):
    _load_fuzzed(fuzz_dir, text)


@_FUZZ_SETTINGS
@given(overrides=st.dictionaries(st.one_of(_keys, st.sampled_from(["dispatch.enabled", "plants[0].bus",
                                                                   "loads[1].schedule[0].at_s", "plants[9].bus",
                                                                   "a..b", "[0]", "x[0]y"])),
                                 _values, max_size=3))
def test_fuzz_overrides(fuzz_dir, overrides):
    _load_fuzzed(fuzz_dir, shipped_scenarios()["variable_load"].read_text(encoding="utf-8"), overrides)


def test_thesis_case_is_what_the_scenarios_assume():
    """Guard for the chapter-5 set-up: slack Bus1, inverters at Bus3 and Bus5, loads of table 4.1."""
    case = read_case("thesis")
    assert case.slack_bus.number == 1 and case.slack_bus.kind is BusKind.SLACK
    assert case.inverter_buses == [3, 5]
    loads = {b.number: (b.p_load_mw, b.q_load_mvar) for b in case.buses if b.number in case.load_buses}
    assert loads == {2: (5.0, 1.7), 4: (3.0, 1.0), 6: (3.0, 1.7)}
    assert BreakerAction.parse("open") is BreakerAction.OPEN


def test_no_monitored_meter_at_all_is_allowed():
    """``monitored_loads: []``: the dispatcher has no meter, only the substation (what a state estimator starts
    from, docs/estimation.md); the meters still exist and draw their loads."""
    scenario = load_scenario("variable_load", overrides={"dispatch.monitored_loads": []})
    assert scenario.dispatch.monitored_loads == () and [ld.bus for ld in scenario.loads] == [2, 4, 6]
    assert "monitored_loads" not in node_parameters(scenario)["opf_dispatcher"]["ros__parameters"]


def test_an_islanded_case_and_an_endless_run_are_refused_before_the_start(tmp_path):
    from pvq_nodes.core.casefile import write_matpower
    from pvq_nodes.core.network import Branch, Bus, BusKind, Generator, Network

    buses = (Bus(1, "a", BusKind.SLACK, 12.47), Bus(2, "b", BusKind.PQ, 12.47, p_load_mw=1.0),
             Bus(3, "c", BusKind.PQ, 12.47), Bus(4, "d", BusKind.PQ, 12.47, p_load_mw=0.5))
    island = Network("island", 1.0, buses, (Branch(1, 2, 0.01, 0.01), Branch(3, 4, 0.01, 0.01)),
                     (Generator(1, 20.0, -20.0, 20.0, -20.0), Generator(2, 0.5, 0.0, 0.5, -0.5, s_rating_mva=0.5)))
    assert island.islanded_buses() == [3, 4] and "not connected to the slack bus: 3, 4" in island.island_error()
    write_matpower(island, tmp_path / "island.m")
    (tmp_path / "s.yaml").write_text("network: island.m\nduration_s: 1\nplants: [{bus: 2}]\n")
    with pytest.raises(ScenarioError, match=r"cannot run on case 'island.m': .*2 bus\(es\) not connected") as info:
        load_scenario(tmp_path / "s.yaml")
    assert info.value.field == "network"
    with pytest.raises(ScenarioError, match="must be <= 31622400") as info:
        load_scenario("variable_load", overrides={"duration_s": 1e12})
    assert info.value.field == "duration_s"
    done = subprocess.run([sys.executable, "-m", "pvq_nodes", "opf", str(tmp_path / "island.m")], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2 and "not connected to the slack bus: 3, 4" in done.stderr, done.stderr
