"""The controller plug-in API (issue 18; pvq_nodes.core.controller): loading ``module:Class``, the shipped
plug-ins against the built-in OPF dispatcher on the thesis feeder, and a misbehaving plug-in that holds the
last good commands instead of taking the dispatcher down."""

from __future__ import annotations

import math
import textwrap

import pytest

from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.controller import (ControllerCommands, ControllerError, ControllerInputs, check_commands,
                                       load_controller, q_capability_mvar)
from pvq_nodes.core.dispatch import DispatchAlarm, Dispatcher, build_opf

PLANTS = (3, 5)
MONITORED = (4, 6)
HEAVY = {4: (3.0, 1.7), 6: (3.0, 1.7)}   # thesis 5.3, initial loads
OPF = "pvq_nodes.core.controllers.opf:ExactOpf"


@pytest.fixture(scope="module")
def network():
    return read_case("thesis").with_inverters({3: 0.5, 5: 0.5})


def feed(d: Dispatcher, stamp_s: float, p_mw=(0.3, 0.4), loads=HEAVY) -> None:
    for bus, p in zip(PLANTS, p_mw):
        assert d.book.record_inverter(bus, p, stamp_s, v_pu=1.01)
    for bus, (p, q) in loads.items():
        assert d.book.record_meter(bus, p, q, stamp_s)


def plugin(network, spec: str, **options) -> Dispatcher:
    return Dispatcher(network, PLANTS, MONITORED, controller=load_controller(spec, network, options),
                      controller_name=spec, staleness_limit_s=1.0)


def test_the_exact_opf_plugin_issues_what_the_built_in_dispatcher_issues(network):
    builtin = Dispatcher(network, PLANTS, MONITORED, problem=build_opf(network), staleness_limit_s=1.0)
    plug = plugin(network, OPF)
    for d in (builtin, plug):
        feed(d, 0.2)
    ours, theirs = plug.dispatch(0.25), builtin.dispatch(0.25)
    assert ours.success and ours.alarm == DispatchAlarm.NONE, ours.alarm_text
    assert ours.q_cmd_mvar == pytest.approx(theirs.q_cmd_mvar, abs=1e-6)
    assert ours.v_substation_pu == pytest.approx(theirs.v_substation_pu, abs=1e-6)
    assert ours.objective_losses_kw == pytest.approx(theirs.objective_losses_kw, rel=1e-6)
    assert ours.q_cmd_mvar[3] == pytest.approx(q_capability_mvar(0.3, 0.5), abs=1e-4)   # thesis 5.3: full +Q
    # bus 5 silent since 0.2 s: stale at 2.0 s; the plug-in's command for it is replaced by what its fallback
    # implies, as the OPF fixes it
    for d in (plug, builtin):
        assert d.book.record_inverter(3, 0.3, 1.9)
        for bus, (p, q) in HEAVY.items():
            assert d.book.record_meter(bus, p, q, 1.9)
    ours, theirs = plug.dispatch(2.0), builtin.dispatch(2.0)
    assert ours.inputs.available == theirs.inputs.available == {3: True, 5: False}
    assert ours.q_cmd_mvar == pytest.approx(theirs.q_cmd_mvar, abs=1e-6)


def test_unity_plugin_and_what_a_controller_is_given(network):
    seen: list[ControllerInputs] = []

    class Spy:
        def dispatch(self, inputs, t_s):
            seen.append(inputs)
            return {3: 0.9, 5: -0.1}                            # a plain mapping; bus 3 beyond its capability

    d = Dispatcher(network, PLANTS, MONITORED, controller=Spy(), controller_name="spy")
    feed(d, 0.2)
    outcome = d.dispatch(0.25)
    [given] = seen
    assert given.t_s == 0.25 and given.plant_buses == PLANTS and given.load_buses == MONITORED
    assert given.p_inv_mw == {3: 0.3, 5: 0.4} and given.loads == HEAVY and given.plant_v_pu == {3: 1.01, 5: 1.01}
    assert given.q_max_mvar[5] == pytest.approx(0.3) and given.s_rating_mva == {3: 0.5, 5: 0.5}
    assert given.last_q_mvar == {3: 0.0, 5: 0.0} and given.input_age_s["meter/bus4"] == pytest.approx(0.05)
    assert outcome.success and outcome.q_cmd_mvar == {3: pytest.approx(0.4), 5: -0.1}
    assert "bus 3 command +0.9 Mvar clipped to its capability +-0.4 Mvar" in outcome.alarm_text
    assert outcome.v_substation_pu == pytest.approx(network.slack_bus.v_pu)  # none given: the one in force
    unity = plugin(network, "pvq_nodes.core.controllers.unity:UnityPowerFactor")
    feed(unity, 0.2)
    assert unity.dispatch(0.25).q_cmd_mvar == {3: 0.0, 5: 0.0}


@pytest.mark.parametrize("returned, words", [
    (None, "returned NoneType"), ({3: 0.1}, "no command for plant bus(es) [5]"),
    ({3: math.nan, 5: 0.0}, "bus 3 is nan"), ({3: "x", 5: 0.0}, "bus 3 is 'x'"),
    (ControllerCommands(q_mvar={3: 0.0, 5: 0.0}, v_substation_pu=1.3), "setpoint 1.3 pu"),
    (RuntimeError("solver exploded"), "RuntimeError: solver exploded")])
def test_a_bad_controller_holds_the_last_good_commands(network, returned, words):
    class Fickle:
        calls = 0

        def dispatch(self, inputs, t_s):
            Fickle.calls += 1
            if Fickle.calls == 1:
                return ControllerCommands(q_mvar={3: 0.2, 5: 0.1}, v_substation_pu=1.02)
            if isinstance(returned, Exception):
                raise returned
            return returned

    d = Dispatcher(network, PLANTS, MONITORED, controller=Fickle(), controller_name="fickle")
    feed(d, 0.2)
    assert d.dispatch(0.25).q_cmd_mvar == {3: 0.2, 5: 0.1}
    bad = d.dispatch(0.5)
    assert not bad.success and bad.alarm == DispatchAlarm.OPF_FAILED and bad.solver_status == "controller_failed"
    assert bad.q_cmd_mvar == {3: 0.2, 5: 0.1} and bad.v_substation_pu == 1.02
    assert "controller fickle failed" in bad.alarm_text and words in bad.alarm_text, bad.alarm_text


def test_loading_names_what_is_wrong(network, tmp_path):
    (tmp_path / "mine.py").write_text(textwrap.dedent("""
        class NoDispatch:
            def __init__(self, network, options): pass
        class Picky:
            def __init__(self, network, options):
                raise ValueError(f"unknown option(s) {sorted(options)}")
            def dispatch(self, inputs, t_s): return {}
        class Fine:
            def __init__(self, network, options): self.gain = options.get("gain", 1.0)
            def dispatch(self, inputs, t_s): return {}
        """))
    (tmp_path / "broken.py").write_text("import no_such_module_anywhere\n")
    assert load_controller("mine:Fine", network, {"gain": 2.0}, search_path=[tmp_path]).gain == 2.0
    for spec, words in (("mine", "is not 'package.module:Class'"), ("mine:Nope", "has no 'Nope'"),
                        ("mine:NoDispatch", "has no dispatch(inputs, t_s) method"),
                        ("broken:X", "module 'broken' does not import: ModuleNotFoundError"),
                        ("mine:Picky", "Picky(network, options) raised ValueError: unknown option(s) ['k']"),
                        (OPF, "ExactOpf takes no options")):
        with pytest.raises(ControllerError, match=words.replace("(", r"\(").replace(")", r"\)")
                           .replace("[", r"\[").replace("]", r"\]")):
            load_controller(spec, network, {"k": 1}, search_path=[tmp_path])


def test_check_commands_keeps_an_unavailable_plants_fixed_q(network):
    inputs = ControllerInputs(t_s=1.0, plant_buses=PLANTS, p_inv_mw={3: 0.3, 5: 0.4}, s_rating_mva={3: 0.5, 5: 0.5},
                              q_max_mvar={3: 0.4, 5: 0.3}, available={3: True, 5: False}, q_fixed_mvar={5: 0.25},
                              plant_v_pu={3: 1.0, 5: 1.0}, load_buses=(), loads={}, last_q_mvar={3: 0, 5: 0},
                              last_v_substation_pu=1.01)
    checked = check_commands({"3": -0.2, 5: -0.3}, inputs)
    assert checked.q_mvar == {3: -0.2, 5: 0.25} and checked.v_substation_pu == 1.01 and checked.notes == ()


def test_mode_plugin_in_a_scenario_reaches_the_dispatcher_and_bad_ones_are_named(tmp_path, monkeypatch):
    import json
    import os

    from pvq_nodes.core.scenario import ScenarioError, load_scenario
    from pvq_nodes.launch.node_params import node_parameters, recorded_topics

    monkeypatch.chdir(tmp_path)
    (tmp_path / "here_controller.py").write_text("class Mine:\n    def __init__(self, network, options): pass\n"
                                                 "    def dispatch(self, inputs, t_s): return {}\n")
    s = load_scenario("variable_load", overrides={"dispatch.mode": "plugin",
                                                  "dispatch.controller": "here_controller:Mine",
                                                  "dispatch.options": {"gain": 2, "curve": [1, 2]}})
    params = node_parameters(s)["opf_dispatcher"]["ros__parameters"]
    assert params["controller"] == "here_controller:Mine" and params["enabled"] is True
    assert json.loads(params["controller_options"]) == {"curve": [1, 2], "gain": 2}
    assert str(tmp_path) in params["controller_path"].split(os.pathsep)          # the working directory
    assert "controller" not in node_parameters(load_scenario("variable_load"))["opf_dispatcher"]["ros__parameters"]
    # the curves of plants whose fallback is volt_var are recorded from t = 0; no curve topic otherwise
    curves = {"/inverter/bus3/volt_var_curve", "/inverter/bus5/volt_var_curve"}
    assert not curves & set(recorded_topics(s))
    vv = load_scenario("variable_load", overrides={"dispatch.mode": "plugin", "dispatch.controller": OPF,
                                                   "fallback.mode": "volt_var"})
    assert curves <= set(recorded_topics(vv))
    assert not curves & set(recorded_topics(load_scenario("variable_load", overrides={"fallback.mode": "volt_var"})))
    for overrides, field, words in (
            ({"dispatch.mode": "plugin"}, "dispatch", "mode plugin needs controller"),
            ({"dispatch.controller": OPF}, "dispatch.controller", "only for dispatch.mode plugin"),
            ({"dispatch.mode": "plugin", "dispatch.controller": OPF, "dispatch.options": [1]}, "dispatch.options",
             "must be a mapping"),
            ({"dispatch.mode": "plugin", "dispatch.controller": "here_controller:Other"}, "dispatch.controller",
             "has no 'Other'")):
        with pytest.raises(ScenarioError, match=words) as info:
            load_scenario("variable_load", overrides=overrides)
        assert info.value.field == field
