"""Scenario keys of issue 5 (dispatch modes, fallbacks, faults), their node parameters, and the fault presets.

The contract is docs/architecture.md, "Communication faults, detection and fallbacks".
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pvq_nodes.core.local_control import VOLT_VAR_CATEGORY_B_Q_PCT, VOLT_VAR_CATEGORY_B_V_PU, FallbackSpec
from pvq_nodes.core.fault_events import NetworkAction, NetworkFaults, ProcessEvent
from pvq_nodes.core.faults import LinkFaultTable, LinkImpairment, Outage
from pvq_nodes.core.scenario import (DispatchMode, DispatchSpec, ScenarioError, fault_preset_description,
                                     load_fault_preset, load_scenario, run_node_names, scenario_summary_text,
                                     shipped_fault_presets, shipped_scenarios)
from pvq_nodes.launch.node_params import node_parameters, read_params_file, write_params_file
from tests.core.scenario_helpers import paths, set_at, shipped_dict, write_scenario

PRESETS = ("bus5_outage", "loss30", "dispatcher_restart", "meter_outage", "none")


def _full() -> dict[str, Any]:
    """variable_load with every new key set (the example of the contract)."""
    data = shipped_dict("variable_load")
    data["dispatch"].update({"mode": "opf", "staleness_limit_s": 1.0, "telemetry_deadline_s": 0.1})
    data["fallback"] = {"mode": "hold", "reversion_timeout_s": 0.75, "ramp_time_s": 0.1, "power_factor": 0.95,
                        "pf_absorbing": False,
                        "volt_var": {"v_pu": [0.92, 0.98, 1.02, 1.08], "q_pct": [44, 0, 0, -44]},
                        "command_deadline_s": 0.375, "liveliness_lease_s": 1.0}
    data["plants"][1]["fallback"] = {"mode": "volt_var", "ramp_time_s": 0.2}
    data["faults"] = {
        "seed": 1,
        "links": [{"link": "inverter/bus5", "direction": "both", "outages": [{"from_s": 0.6, "to_s": 1.2}],
                   "loss_pct": 0, "latency_s": 0, "jitter_s": 0, "from_s": 0, "to_s": 2.0},
                  {"link": "meter/bus4", "direction": "uplink", "loss_pct": 20, "latency_s": 0.05,
                   "jitter_s": 0.01, "from_s": 0.5},
                  {"link": "substation", "outages": [{"from_s": 1.0, "to_s": 1.5}]}],
        "events": [{"at_s": 1.0, "kill": "opf_dispatcher", "signal": "KILL", "restart_after_s": 0.25},
                   {"at_s": 0.5, "kill": "meter_bus2", "signal": "TERM"}],
        "network": {"hosts": ["inverter_bus5"],
                    "actions": [{"at_s": 0.6, "host": "inverter_bus5", "link": "down"},
                                {"at_s": 1.2, "host": "inverter_bus5", "link": "up"},
                                {"at_s": 0.3, "host": "inverter_bus5", "loss_pct": 30}]},
    }
    return data


def _load(tmp: Path, data: Any, **kw: Any):
    return load_scenario(write_scenario(tmp, data, "faulty.yaml"), **kw)


def _params(scenario) -> dict[str, dict[str, Any]]:
    return {node: entry["ros__parameters"] for node, entry in node_parameters(scenario).items()}


# ================================================================================================
# defaults and accepted keys
# ================================================================================================
def test_every_new_key_has_its_documented_default():
    s = load_scenario("variable_load")
    d = s.dispatch
    assert d.mode is DispatchMode.OPF and d.enabled is True and d.runs_dispatcher
    assert d.staleness_limit_s == 1.0                       # 4 * period_s
    assert d.telemetry_deadline_s == pytest.approx(0.1)     # 5 * telemetry_period_s
    expected = FallbackSpec(mode="hold", reversion_timeout_s=0.75, ramp_time_s=0.1, power_factor=0.95,
                            pf_absorbing=False, volt_var_v_pu=VOLT_VAR_CATEGORY_B_V_PU,
                            volt_var_q_pct=VOLT_VAR_CATEGORY_B_Q_PCT, start_in_fallback=False)
    assert s.fallback == expected and s.liveliness_lease_s == 1.0
    for plant in s.plants:
        assert plant.fallback == expected
        assert plant.command_deadline_s == 0.375 and plant.liveliness_lease_s == 1.0
    assert s.link_faults == LinkFaultTable(seed=0, links=())
    assert s.events == () and s.network_faults == NetworkFaults() and not s.network_faults.enabled
    assert not s.has_faults


def test_derived_defaults_follow_the_periods(tmp_path):
    data = shipped_dict("variable_load")
    data["dispatch"]["period_s"] = 0.5
    data["dispatch"].pop("first_at_s")
    data["telemetry_period_s"] = 0.05
    s = _load(tmp_path, data)
    assert s.dispatch.staleness_limit_s == 2.0 and s.dispatch.telemetry_deadline_s == pytest.approx(0.25)
    assert s.fallback.reversion_timeout_s == 1.5
    assert all(p.command_deadline_s == 0.75 for p in s.plants)


def test_the_contract_example_is_accepted_as_written(tmp_path):
    s = _load(tmp_path, _full())
    assert s.dispatch.mode is DispatchMode.OPF
    assert s.plant(3).fallback == s.fallback and s.fallback.mode == "hold"
    bus5 = s.plant(5).fallback
    assert bus5.mode == "volt_var" and bus5.ramp_time_s == 0.2
    assert bus5.reversion_timeout_s == 0.75 and bus5.volt_var_q_pct == (44.0, 0.0, 0.0, -44.0)   # the rest kept
    assert s.link_faults.seed == 1
    assert s.link_faults.links == (
        LinkImpairment("inverter/bus5", "uplink", (Outage(0.6, 1.2),), to_s=2.0),
        LinkImpairment("inverter/bus5", "downlink", (Outage(0.6, 1.2),), to_s=2.0),
        LinkImpairment("meter/bus4", "uplink", (), loss_pct=20.0, latency_s=0.05, jitter_s=0.01, from_s=0.5),
        LinkImpairment("substation", "downlink", (Outage(1.0, 1.5),)),
    )
    # events sorted by time; signal and restart as given
    assert s.events == (ProcessEvent(0.5, "meter_bus2", "TERM", None),
                        ProcessEvent(1.0, "opf_dispatcher", "KILL", 0.25))
    assert s.network_faults.hosts == ("inverter_bus5",) and s.network_faults.enabled
    assert s.network_faults.actions == (NetworkAction(0.3, "inverter_bus5", loss_pct=30.0),
                                        NetworkAction(0.6, "inverter_bus5", link="down"),
                                        NetworkAction(1.2, "inverter_bus5", link="up"))
    assert s.has_faults
    text = scenario_summary_text(s)
    assert "inverter/bus5 downlink: out 0.6-1.2 s" in text and "KILL opf_dispatcher" in text
    assert "network namespaces (root): inverter_bus5" in text


def test_fallback_overrides_keep_the_unnamed_keys(tmp_path):
    data = shipped_dict("variable_load")
    data["fallback"] = {"mode": "fixed_pf", "power_factor": 0.9, "pf_absorbing": True,
                        "volt_var": {"v_pu": [0.9, 0.97, 1.03, 1.1]}}
    data["plants"][0]["fallback"] = {"mode": "volt_var", "volt_var": {"q_pct": [30, 0, 0, -30]},
                                     "reversion_timeout_s": 0.5, "command_deadline_s": 0.3}
    s = _load(tmp_path, data)
    top, bus3, bus5 = s.fallback, s.plant(3).fallback, s.plant(5).fallback
    assert (top.mode, top.power_factor, top.pf_absorbing) == ("fixed_pf", 0.9, True)
    assert top.volt_var_v_pu == (0.9, 0.97, 1.03, 1.1) and top.volt_var_q_pct == VOLT_VAR_CATEGORY_B_Q_PCT
    assert bus5 == top and s.plant(5).command_deadline_s == 0.375
    assert bus3.mode == "volt_var" and bus3.volt_var_v_pu == (0.9, 0.97, 1.03, 1.1)   # from the top level
    assert bus3.volt_var_q_pct == (30.0, 0.0, 0.0, -30.0) and bus3.power_factor == 0.9
    assert bus3.reversion_timeout_s == 0.5 and s.plant(3).command_deadline_s == 0.3


# ================================================================================================
# dispatch.mode and dispatch.enabled
# ================================================================================================
@pytest.mark.parametrize("given, mode", [
    ({"mode": "opf"}, DispatchMode.OPF), ({"mode": "zero"}, DispatchMode.ZERO), ({"mode": "local"}, DispatchMode.LOCAL),
    ({"enabled": False}, DispatchMode.ZERO), ({"enabled": True}, DispatchMode.OPF), ({}, DispatchMode.OPF),
    ({"enabled": False, "mode": "zero"}, DispatchMode.ZERO), ({"enabled": True, "mode": "local"}, DispatchMode.LOCAL),
])
def test_mode_and_enabled(tmp_path, given, mode):
    data = shipped_dict("variable_load")
    data["dispatch"].pop("enabled")
    data["dispatch"].update(given)
    d = _load(tmp_path, data).dispatch
    assert d.mode is mode and d.enabled is (mode is not DispatchMode.ZERO)
    assert d.runs_dispatcher is (mode is not DispatchMode.LOCAL)


@pytest.mark.parametrize("enabled, mode", [(False, "opf"), (False, "local"), (True, "zero")])
def test_contradicting_mode_and_enabled_is_an_error(tmp_path, enabled, mode):
    data = shipped_dict("variable_load")
    data["dispatch"].update(enabled=enabled, mode=mode)
    with pytest.raises(ScenarioError) as info:
        _load(tmp_path, data)
    assert info.value.field == "dispatch.enabled" and "contradicts dispatch.mode" in info.value.message
    assert info.value.line is not None


def test_an_override_of_one_of_mode_and_enabled_wins():
    # variable_load.yaml says enabled: true
    assert load_scenario("variable_load", overrides={"dispatch.mode": "zero"}).dispatch.mode is DispatchMode.ZERO
    assert load_scenario("variable_load", overrides={"dispatch.mode": "local"}).dispatch.mode is DispatchMode.LOCAL
    # constant_q.yaml says enabled: false
    assert load_scenario("constant_q", overrides={"dispatch.mode": "opf"}).dispatch.mode is DispatchMode.OPF
    with pytest.raises(ScenarioError, match="contradicts"):
        load_scenario("variable_load", overrides={"dispatch": {"mode": "zero", "enabled": True}})


def test_dispatch_spec_keeps_enabled_and_mode_in_step():
    assert DispatchSpec(enabled=False).mode is DispatchMode.ZERO
    assert DispatchSpec(mode=DispatchMode.ZERO).enabled is False
    assert DispatchSpec(mode="local").mode is DispatchMode.LOCAL and DispatchSpec(mode="local").enabled
    assert DispatchSpec(enabled=False) == DispatchSpec(mode=DispatchMode.ZERO)
    with pytest.raises(ValueError, match="contradicts"):
        DispatchSpec(enabled=False, mode=DispatchMode.LOCAL)


# ================================================================================================
# link expansion
# ================================================================================================
def _links(tmp_path, *entries: dict[str, Any], **faults: Any) -> list[tuple[str, str]]:
    data = shipped_dict("variable_load")
    data["faults"] = {"links": list(entries), **faults}
    return [(imp.link, imp.direction) for imp in _load(tmp_path, data).link_faults.links]


def test_all_and_both_expand_to_every_link_and_direction_it_has(tmp_path):
    inverters_both = [("inverter/bus3", "uplink"), ("inverter/bus3", "downlink"),
                      ("inverter/bus5", "uplink"), ("inverter/bus5", "downlink")]
    meters_up = [("meter/bus2", "uplink"), ("meter/bus4", "uplink"), ("meter/bus6", "uplink")]
    assert _links(tmp_path, {"link": "all", "loss_pct": 10}) == inverters_both + meters_up
    assert _links(tmp_path, {"link": "all", "direction": "uplink", "loss_pct": 10}) == \
        [("inverter/bus3", "uplink"), ("inverter/bus5", "uplink")] + meters_up
    assert _links(tmp_path, {"link": "all", "direction": "downlink", "loss_pct": 10}) == \
        [("inverter/bus3", "downlink"), ("inverter/bus5", "downlink")]           # meters have no downlink
    assert _links(tmp_path, {"link": "meter/bus6", "loss_pct": 10}) == [("meter/bus6", "uplink")]
    assert _links(tmp_path, {"link": "substation", "loss_pct": 10}) == [("substation", "downlink")]
    assert _links(tmp_path, {"link": "inverter/bus3", "direction": "downlink", "loss_pct": 10}) == \
        [("inverter/bus3", "downlink")]


def test_entries_on_the_same_link_merge(tmp_path):
    data = shipped_dict("variable_load")
    data["faults"] = {"links": [{"link": "all", "loss_pct": 30},
                                {"link": "inverter/bus5", "outages": [{"from_s": 1.0, "to_s": 1.2}]},
                                {"link": "inverter/bus5", "direction": "uplink",
                                 "outages": [{"from_s": 0.2, "to_s": 0.4}]}]}
    table = _load(tmp_path, data).link_faults
    assert len(table.links) == 7                                 # still one per link and direction
    assert LinkFaultTable.from_dict(table.to_dict()) == table    # the fault layer accepts it
    up = table.impairment("inverter/bus5", "uplink")
    assert up.loss_pct == 30.0 and up.outages == (Outage(0.2, 0.4), Outage(1.0, 1.2))
    down = table.impairment("inverter/bus5", "downlink")
    assert down.loss_pct == 30.0 and down.outages == (Outage(1.0, 1.2),)
    assert table.impairment("inverter/bus3", "uplink").outages == ()


def test_link_names_are_normalised(tmp_path):
    assert _links(tmp_path, {"link": "inverter/bus05", "direction": "uplink", "loss_pct": 1}) == \
        [("inverter/bus5", "uplink")]


# ================================================================================================
# bad values: each names its field
# ================================================================================================
def _link(**entry: Any) -> Callable[[dict], None]:
    return set_at(("faults", "links"), [entry])


def _event(**entry: Any) -> Callable[[dict], None]:
    return set_at(("faults", "events"), [entry])


def _action(**action: Any) -> Callable[[dict], None]:
    """``faults.network`` with host meter_bus2 and one action."""
    return set_at(("faults", "network"), {"hosts": ["meter_bus2"], "actions": [action]})


BAD = [
    # dispatch
    ("mode-unknown", set_at(("dispatch", "mode"), "auto"), "dispatch.mode", "opf, zero, local"),
    ("mode-not-string", set_at(("dispatch", "mode"), 1), "dispatch.mode", "must be a string"),
    ("staleness-zero", set_at(("dispatch", "staleness_limit_s"), 0), "dispatch.staleness_limit_s", "> 0"),
    ("staleness-below-telemetry", set_at(("dispatch", "staleness_limit_s"), 0.01), "dispatch.staleness_limit_s",
     "telemetry_period_s = 0.02"),
    ("deadline-string", set_at(("dispatch", "telemetry_deadline_s"), "soon"), "dispatch.telemetry_deadline_s",
     "must be a number"),
    ("deadline-at-period", set_at(("dispatch", "telemetry_deadline_s"), 0.02), "dispatch.telemetry_deadline_s",
     "telemetry_period_s"),
    # fallback
    ("fallback-not-mapping", set_at(("fallback",), "hold"), "fallback", "must be a mapping"),
    ("fallback-typo", set_at(("fallback", "mdoe"), "hold"), "fallback.mdoe", "allowed keys: mode"),
    ("fallback-mode", set_at(("fallback", "mode"), "freeze"), "fallback.mode", "hold, unity, volt_var, fixed_pf"),
    ("reversion-below-period", set_at(("fallback", "reversion_timeout_s"), 0.2), "fallback.reversion_timeout_s",
     "dispatch.period_s = 0.25"),
    ("reversion-negative", set_at(("fallback", "reversion_timeout_s"), -1), "fallback.reversion_timeout_s", "> 0"),
    ("ramp-negative", set_at(("fallback", "ramp_time_s"), -0.1), "fallback.ramp_time_s", ">= 0"),
    ("pf-zero", set_at(("fallback", "power_factor"), 0), "fallback.power_factor", "> 0"),
    ("pf-above-one", set_at(("fallback", "power_factor"), 1.05), "fallback.power_factor", "<= 1"),
    ("pf-absorbing-string", set_at(("fallback", "pf_absorbing"), "yes"), "fallback.pf_absorbing", "true or false"),
    ("volt-var-three-points", set_at(("fallback", "volt_var", "v_pu"), [0.9, 1.0, 1.1]), "fallback.volt_var.v_pu",
     "4 points"),
    ("volt-var-decreasing", set_at(("fallback", "volt_var", "v_pu"), [0.92, 1.02, 0.98, 1.08]),
     "fallback.volt_var.v_pu[2]", "increase"),
    ("volt-var-v-range", set_at(("fallback", "volt_var", "v_pu"), [0.2, 0.98, 1.02, 1.08]),
     "fallback.volt_var.v_pu[0]", "> 0.5"),
    ("volt-var-q-range", set_at(("fallback", "volt_var", "q_pct"), [44, 0, 0, -144]), "fallback.volt_var.q_pct[3]",
     ">= -100"),
    ("volt-var-typo", set_at(("fallback", "volt_var", "q"), [1, 0, 0, -1]), "fallback.volt_var.q", "v_pu, q_pct"),
    ("command-deadline-below-period", set_at(("fallback", "command_deadline_s"), 0.25), "fallback.command_deadline_s",
     "dispatch.period_s"),
    ("lease-zero", set_at(("fallback", "liveliness_lease_s"), 0), "fallback.liveliness_lease_s", "> 0"),
    ("plant-fallback-mode", set_at(("plants", 1, "fallback"), {"mode": "off"}), "plants[1].fallback.mode", "hold"),
    ("plant-fallback-lease", set_at(("plants", 0, "fallback"), {"liveliness_lease_s": 2.0}),
     "plants[0].fallback.liveliness_lease_s", "top-level fallback section only"),
    ("plant-fallback-list", set_at(("plants", 0, "fallback"), ["hold"]), "plants[0].fallback", "must be a mapping"),
    # faults
    ("faults-typo", set_at(("faults", "link"), []), "faults.link", "allowed keys: seed"),
    ("seed-float", set_at(("faults", "seed"), 1.5), "faults.seed", "integer"),
    ("seed-negative", set_at(("faults", "seed"), -1), "faults.seed", "within [0"),
    ("links-mapping", set_at(("faults", "links"), {"link": "all"}), "faults.links", "must be a list"),
    ("link-missing", _link(loss_pct=5), "faults.links[0].link", "required"),
    ("link-unknown-form", _link(link="inverter5"), "faults.links[0].link", "inverter/bus<N>"),
    ("link-no-plant", _link(link="inverter/bus4", loss_pct=5), "faults.links[0].link", "bus 4 has no plant"),
    ("link-no-meter", _link(link="meter/bus3", loss_pct=5), "faults.links[0].link", "bus 3 has no load meter"),
    ("meter-downlink", _link(link="meter/bus6", direction="downlink"), "faults.links[0].direction",
     "meter/bus6 has no downlink"),
    ("substation-uplink", _link(link="substation", direction="uplink"), "faults.links[0].direction",
     "substation has no uplink"),
    ("direction-unknown", _link(link="all", direction="sideways"), "faults.links[0].direction",
     "uplink, downlink, both"),
    ("loss-over-100", _link(link="all", loss_pct=120), "faults.links[0].loss_pct", "<= 100"),
    ("latency-negative", _link(link="all", latency_s=-0.1), "faults.links[0].latency_s", ">= 0"),
    ("jitter-string", _link(link="all", jitter_s="lots"), "faults.links[0].jitter_s", "must be a number"),
    ("window-after-end", _link(link="all", loss_pct=5, from_s=3.0), "faults.links[0].from_s", "duration_s = 2.0"),
    ("window-reversed", _link(link="all", loss_pct=5, from_s=1.0, to_s=0.5), "faults.links[0].to_s",
     "> from_s = 1.0"),
    ("outage-reversed", _link(link="substation", outages=[{"from_s": 1.0, "to_s": 1.0}]),
     "faults.links[0].outages[0].to_s", "> from_s"),
    ("outage-negative", _link(link="substation", outages=[{"from_s": -0.5, "to_s": 1.0}]),
     "faults.links[0].outages[0].from_s", "within [0, duration_s"),
    ("outage-missing-end", _link(link="substation", outages=[{"from_s": 0.5}]),
     "faults.links[0].outages[0].to_s", "required"),
    ("outage-pair", _link(link="substation", outages=[[0.5, 1.0]]), "faults.links[0].outages[0]",
     "must be a mapping"),
    ("two-losses-on-one-link", set_at(("faults", "links"), [{"link": "all", "loss_pct": 10},
                                                          {"link": "meter/bus2", "latency_s": 0.1}]),
     "faults.links[1]", "meter/bus2 uplink already has loss/latency/jitter from faults.links[0]"),
    ("event-node-unknown", _event(at_s=1.0, kill="inverter_bus4"), "faults.events[0].kill", "no node 'inverter_bus4'"),
    ("event-kills-clock", _event(at_s=1.0, kill="scenario_clock"), "faults.events[0].kill", "cannot be killed"),
    ("event-kills-recorder", _event(at_s=1.0, kill="recorder"), "faults.events[0].kill", "cannot be killed"),
    ("event-after-end", _event(at_s=2.5, kill="opf_dispatcher"), "faults.events[0].at_s", "duration_s = 2.0"),
    ("event-negative", _event(at_s=-0.1, kill="opf_dispatcher"), "faults.events[0].at_s", "within [0"),
    ("event-restart-zero", _event(at_s=1.0, kill="opf_dispatcher", restart_after_s=0),
     "faults.events[0].restart_after_s", "> 0"),
    ("event-signal", _event(at_s=1.0, kill="opf_dispatcher", signal="HUP"), "faults.events[0].signal",
     "KILL, TERM, INT"),
    ("event-missing-node", _event(at_s=1.0), "faults.events[0].kill", "required"),
    ("event-while-down", set_at(("faults", "events"), [{"at_s": 1.0, "kill": "feeder_solver", "restart_after_s": 0.5},
                                                     {"at_s": 1.2, "kill": "feeder_solver"}]),
     "faults.events[1].at_s", "feeder_solver is down until 1.5 s (faults.events[0])"),
    ("event-after-kill-for-good", set_at(("faults", "events"), [{"at_s": 1.5, "kill": "meter_bus4"},
                                                              {"at_s": 0.5, "kill": "meter_bus4"}]),
     "faults.events[0].at_s", "meter_bus4 is down for good (faults.events[1])"),
    ("event-in-local-mode", lambda d: (d["dispatch"].update(mode="local"),
                                       _event(at_s=1.0, kill="opf_dispatcher")(d)),
     "faults.events[0].kill", "not started in dispatch.mode local"),
    ("network-host-unknown", set_at(("faults", "network"), {"hosts": ["recorder"]}), "faults.network.hosts[0]",
     "other than scenario_clock and recorder"),
    ("network-host-twice", set_at(("faults", "network"), {"hosts": ["meter_bus2", "meter_bus2"]}),
     "faults.network.hosts[1]", "twice"),
    ("network-action-host", _action(at_s=1, host="meter_bus4", link="down"),
     "faults.network.actions[0].host", "not in faults.network.hosts (meter_bus2)"),
    ("network-action-empty", _action(at_s=1, host="meter_bus2"),
     "faults.network.actions[0]", "sets nothing"),
    ("network-action-link", _action(at_s=1, host="meter_bus2", link="off"),
     "faults.network.actions[0].link", "down, up"),
    ("network-action-loss", _action(at_s=1, host="meter_bus2", loss_pct=-5),
     "faults.network.actions[0].loss_pct", ">= 0"),
    ("network-action-time", _action(at_s=9, host="meter_bus2", link="up"),
     "faults.network.actions[0].at_s", "duration_s"),
    ("network-typo", set_at(("faults", "network"), {"host": ["meter_bus2"]}), "faults.network.host", "hosts, actions"),
]


@pytest.mark.parametrize("mutate, field, fragment", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_values_name_file_field_and_line(tmp_path, mutate, field, fragment):
    data = _full()
    data["faults"]["events"] = []          # so that a mode or node change does not trip over the example events
    mutate(data)
    path = write_scenario(tmp_path, data, "faulty.yaml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert err.path == path and err.field == field, str(err)
    assert str(err).startswith(f"{path}: {field}: "), str(err)
    assert fragment in err.message, str(err)
    assert err.line is not None and str(err).endswith(f"(line {err.line})")


def test_line_number_points_at_the_fault_field(tmp_path):
    text = shipped_scenarios()["variable_load"].read_text(encoding="utf-8") + (
        "faults:\n"
        "  links:\n"
        "    - {link: inverter/bus5, outages: [{from_s: 0.6, to_s: 1.2}]}\n"
        "    - {link: meter/bus9, loss_pct: 5}\n")
    path = write_scenario(tmp_path, text, "faulty.yaml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.field == "faults.links[1].link"
    assert info.value.line == len(text.splitlines())


# ================================================================================================
# node parameters
# ================================================================================================
def test_each_receiving_node_gets_only_its_own_links(tmp_path):
    s = _load(tmp_path, _full())
    params = _params(s)
    tables = {node: LinkFaultTable.from_json(p["link_faults"]) for node, p in params.items() if "link_faults" in p}
    assert set(tables) == {"inverter_bus5", "opf_dispatcher", "feeder_solver"}
    assert all(t.seed == 1 for t in tables.values())
    assert [(i.link, i.direction) for i in tables["inverter_bus5"].links] == [("inverter/bus5", "downlink")]
    assert [(i.link, i.direction) for i in tables["opf_dispatcher"].links] == [("inverter/bus5", "uplink"),
                                                                              ("meter/bus4", "uplink")]
    assert [(i.link, i.direction) for i in tables["feeder_solver"].links] == [("substation", "downlink")]
    for node, table in tables.items():
        assert table == s.link_faults_for(node)
    assert tables["inverter_bus5"].links[0].outages == (Outage(0.6, 1.2),)
    assert "link_faults" not in params["inverter_bus3"]             # nothing to apply: left out


def test_all_links_give_every_inverter_its_own_downlink():
    s = load_scenario("variable_load", overrides={"faults": load_fault_preset("loss30")})
    params = _params(s)
    for bus in (3, 5):
        table = LinkFaultTable.from_json(params[f"inverter_bus{bus}"]["link_faults"])
        assert [(i.link, i.direction, i.loss_pct) for i in table.links] == [(f"inverter/bus{bus}", "downlink", 30.0)]
    uplinks = LinkFaultTable.from_json(params["opf_dispatcher"]["link_faults"]).links
    assert {i.link for i in uplinks} == {"inverter/bus3", "inverter/bus5", "meter/bus2", "meter/bus4", "meter/bus6"}
    assert {i.direction for i in uplinks} == {"uplink"}
    assert "link_faults" not in params["feeder_solver"]           # 'all' is not the substation
    assert all("link_faults" not in params[m] for m in ("meter_bus2", "meter_bus4", "meter_bus6"))


def test_fallback_parameters_per_inverter_and_for_the_dispatcher(tmp_path):
    s = _load(tmp_path, _full())
    params = _params(s)
    bus5 = params["inverter_bus5"]
    assert bus5["fallback_mode"] == "volt_var" and bus5["ramp_time_s"] == 0.2
    assert params["inverter_bus3"]["fallback_mode"] == "hold" and params["inverter_bus3"]["ramp_time_s"] == 0.1
    for node in ("inverter_bus3", "inverter_bus5"):
        p = params[node]
        assert p["reversion_timeout_s"] == 0.75 and p["fallback_power_factor"] == 0.95
        assert p["fallback_pf_absorbing"] is False and p["start_in_fallback"] is False
        assert p["volt_var_v_pu"] == [0.92, 0.98, 1.02, 1.08] and p["volt_var_q_pct"] == [44.0, 0.0, 0.0, -44.0]
        # QoS deadlines in wall time: sim 0.375 s at real-time factor 0.5
        assert p["command_deadline_s"] == 0.75 and p["liveliness_lease_s"] == 1.0 and p["real_time_factor"] == 0.5
    dispatcher = params["opf_dispatcher"]
    assert (dispatcher["staleness_limit_s"], dispatcher["telemetry_deadline_s"], dispatcher["liveliness_lease_s"]) \
        == (1.0, 0.2, 1.0)
    fallbacks = [FallbackSpec.from_dict(d) for d in json.loads(dispatcher["plant_fallbacks"])]
    assert fallbacks == [s.plant(3).fallback, s.plant(5).fallback]                # plant_buses order
    assert [f.mode for f in fallbacks] == ["hold", "volt_var"]


def test_mode_local_drops_the_dispatcher_and_starts_every_inverter_in_fallback():
    s = load_scenario("variable_load", overrides={"dispatch.mode": "local", "fallback.mode": "volt_var"})
    params = _params(s)
    assert "opf_dispatcher" not in params
    assert list(params) == s.node_names == run_node_names([3, 5], [2, 4, 6], "local")
    assert s.node_names == ["scenario_clock", "feeder_solver", "inverter_bus3", "inverter_bus5", "meter_bus2",
                            "meter_bus4", "meter_bus6", "recorder"]
    for bus in (3, 5):
        assert params[f"inverter_bus{bus}"]["start_in_fallback"] is True
        assert params[f"inverter_bus{bus}"]["fallback_mode"] == "volt_var"
        assert s.plant(bus).fallback.start_in_fallback is True
    assert "dispatch  local" in scenario_summary_text(s)


def test_mode_zero_keeps_the_dispatcher_disabled():
    s = load_scenario("variable_load", overrides={"dispatch.mode": "zero"})
    params = _params(s)
    assert params["opf_dispatcher"]["enabled"] is False
    assert all(params[f"inverter_bus{b}"]["start_in_fallback"] is False for b in (3, 5))
    assert list(params) == s.node_names and "opf_dispatcher" in s.node_names


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_node_names_are_the_parameter_entries(name):
    s = load_scenario(name)
    assert s.node_names == list(node_parameters(s))


def test_params_file_with_faults_round_trips(tmp_path):
    s = _load(tmp_path, _full())
    out = write_params_file(s, tmp_path / "params.yaml")
    expected = node_parameters(s)
    assert yaml.safe_load(out.read_text(encoding="utf-8")) == expected
    assert read_params_file(out) == expected
    text = out.read_text(encoding="utf-8")
    # JSON parameters are single-quoted (no escapes) and on one line
    line = next(ln for ln in text.splitlines() if ln.strip().startswith("plant_fallbacks:"))
    assert line.strip() == f"plant_fallbacks: '{expected['opf_dispatcher']['ros__parameters']['plant_fallbacks']}'"


# ================================================================================================
# fault presets
# ================================================================================================
def test_the_presets_are_shipped():
    shipped = shipped_fault_presets()
    assert set(PRESETS) <= set(shipped)
    for name, path in shipped.items():
        assert path.is_file() and path.stem == name and path.parent.name == "faults"
        assert fault_preset_description(name)


@pytest.mark.parametrize("name", sorted(shipped_fault_presets()))
def test_every_preset_merges_over_variable_load(name):
    preset = load_fault_preset(name)
    assert set(preset) == {"seed", "links", "events", "network"}
    s = load_scenario("variable_load", overrides={"faults": preset})
    assert node_parameters(s) and scenario_summary_text(s)
    assert load_fault_preset(shipped_fault_presets()[name]) == preset          # by path as well as by name


def test_preset_contents():
    def faults(name):
        return load_scenario("variable_load", overrides={"faults": load_fault_preset(name)})

    s = faults("bus5_outage")
    assert [(i.link, i.direction, i.outages) for i in s.link_faults.links] == [
        ("inverter/bus5", "uplink", (Outage(0.6, 1.4),)), ("inverter/bus5", "downlink", (Outage(0.6, 1.4),))]
    assert not s.events and not s.network_faults.enabled
    s = faults("loss30")
    assert s.link_faults.seed == 1 and len(s.link_faults.links) == 7
    assert all(i.loss_pct == 30.0 and i.outages == () and i.to_s is None for i in s.link_faults.links)
    s = faults("dispatcher_restart")
    assert s.events == (ProcessEvent(0.9, "opf_dispatcher", "KILL", 0.3),) and not s.link_faults.links
    s = faults("meter_outage")
    assert s.link_faults.links == (LinkImpairment("meter/bus6", "uplink", (Outage(0.5, 1.5),)),)
    s = faults("none")
    assert not s.has_faults


def test_a_preset_replaces_the_faults_of_the_scenario(tmp_path):
    path = write_scenario(tmp_path, _full(), "faulty.yaml")
    assert load_scenario(path).has_faults
    assert not load_scenario(path, overrides={"faults": load_fault_preset("none")}).has_faults
    s = load_scenario(path, overrides={"faults": load_fault_preset("dispatcher_restart")})
    assert s.events == (ProcessEvent(0.9, "opf_dispatcher", "KILL", 0.3),)
    assert not s.link_faults.links and not s.network_faults.enabled


def test_a_preset_can_ask_for_a_longer_run_and_the_experiment_lengthens_every_variant(tmp_path):
    """dispatcher_restart needs 3 s (the restarted dispatcher must start, be matched and dispatch); the
    experiment then runs every variant, baselines and local strategies included, 3 s, and only then."""
    from pvq_nodes.core.scenario import fault_preset_min_duration_s
    from pvq_nodes.launch.experiment import plan_experiment

    assert fault_preset_min_duration_s("dispatcher_restart") == 3.0
    assert fault_preset_min_duration_s("bus5_outage") is None
    variants = plan_experiment("variable_load", "bus5_outage,dispatcher_restart", "hold")
    assert {v.scenario.duration_s for v in variants} == {3.0} and len(variants) == 7   # 3 baselines, 2 local
    assert {v.scenario.duration_s for v in plan_experiment("variable_load", "bus5_outage", "hold")} == {2.0}
    short = write_scenario(tmp_path, "min_duration_s: 1.0\nfaults: {}\n", "short.yaml")
    assert fault_preset_min_duration_s(short) == 1.0
    assert {v.scenario.duration_s for v in plan_experiment("variable_load", str(short), "hold")} == {2.0}
    bad = write_scenario(tmp_path, "min_duration_s: -1\nfaults: {}\n", "bad_duration.yaml")
    with pytest.raises(ScenarioError) as info:
        fault_preset_min_duration_s(bad)
    assert "min_duration_s" in str(info.value)


def test_preset_errors(tmp_path):
    with pytest.raises(ScenarioError) as info:
        load_fault_preset("no_such_preset")
    assert "shipped fault presets: " in str(info.value) and "loss30" in str(info.value)
    bad = write_scenario(tmp_path, "description: x\nfault: {seed: 1}\n", "bad_preset.yaml")
    with pytest.raises(ScenarioError) as info:
        load_fault_preset(bad)
    assert str(info.value).startswith(f"{bad}: fault: unknown key") and info.value.line == 2
    bad = write_scenario(tmp_path, "faults:\n  links: {link: all}\n", "bad_preset.yaml")
    with pytest.raises(ScenarioError) as info:
        load_fault_preset(bad)
    assert info.value.field == "faults.links" and info.value.line == 2
    with pytest.raises(ScenarioError, match="empty file"):
        load_fault_preset(write_scenario(tmp_path, "", "empty.yaml"))
    # a preset that does not fit the scenario fails there, naming the field
    scenario = shipped_dict("variable_load")
    scenario["plants"] = scenario["plants"][:1]
    with pytest.raises(ScenarioError) as info:
        load_scenario(write_scenario(tmp_path, scenario, "faulty.yaml"),
                      overrides={"faults": load_fault_preset("bus5_outage")})
    assert info.value.field == "faults.links[0].link" and "set by an override" in info.value.message


# ================================================================================================
# fuzzing the new sections: only ScenarioError, and whatever loads gives parameters
# ================================================================================================
@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fault_fuzz")


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-3, 10), st.floats(allow_nan=True, allow_infinity=True),
                     st.sampled_from(["all", "both", "uplink", "downlink", "substation", "inverter/bus5",
                                      "meter/bus4", "opf_dispatcher", "inverter_bus5", "KILL", "down", "hold",
                                      "volt_var", "local", "zero", ""]))
_keys = st.sampled_from(["link", "direction", "outages", "loss_pct", "from_s", "to_s", "at_s", "kill",
                         "restart_after_s", "hosts", "actions", "host", "mode", "volt_var", "v_pu", "seed", "x"])
_values = st.recursive(_scalars, lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(_keys, c, max_size=4)),
                       max_leaves=10)


@settings(max_examples=100, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_fuzz_fault_and_fallback_sections(fuzz_dir, data):
    doc = _full()
    section = data.draw(st.sampled_from(["faults", "fallback", "dispatch"]))
    for _ in range(data.draw(st.integers(1, 3))):
        if section not in doc:
            break
        target = data.draw(st.sampled_from(paths(doc[section], (section,))))
        parent = doc
        for seg in target[:-1]:
            parent = parent[seg]
        if data.draw(st.booleans()) or not isinstance(parent, dict):
            parent[target[-1]] = data.draw(_values)
        else:
            del parent[target[-1]]
    path = fuzz_dir / "fuzz.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    try:
        scenario = load_scenario(path)
    except ScenarioError as exc:
        assert str(exc).startswith(f"{path}: ")
        return
    params = node_parameters(scenario)
    for entry in params.values():
        if "link_faults" in entry["ros__parameters"]:
            assert LinkFaultTable.from_json(entry["ros__parameters"]["link_faults"]).links
    assert scenario_summary_text(scenario)

