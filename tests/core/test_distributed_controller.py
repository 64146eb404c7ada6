"""The distributed controller's agents (issue 18) without DDS: they converge to the LinDistFlow optimum at the
substation voltage in force, which put through the exact power flow loses within a hair of the exact OPF's
optimum at that voltage; lost messages slow them but do not move the fixed point; every bus is in one area; the
messages' tags; the scenario's mode distributed."""

from __future__ import annotations

import dataclasses
import random

import pytest

from pvq_nodes.core.auth.exchange import ExchangeSigner, ExchangeVerifier
from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.controller import ControllerError, ControllerInputs, q_capability_mvar
from pvq_nodes.core.controllers.distributed import (AgentOptions, DistributedAgent, DistributedModel,
                                                    SubstationAgent, run_rounds)
from pvq_nodes.core.controllers.lindistflow import LinDistFlow
from pvq_nodes.core.controllers.opf import ExactOpf
from pvq_nodes.core.powerflow import PowerFlowSolver
from pvq_nodes.core.scenario import ScenarioError, load_scenario
from pvq_nodes.launch.node_params import lockstep_members, node_parameters

#: the excess of the agents' true losses over the exact OPF's at the same substation voltage (LinDistFlow's
#: linearisation error; measured here at most 0.002 %); never more than the solver tolerance below it
EXCESS_PCT = 0.05


def fixed_voltage(net, v_pu=1.0):
    """The network with its substation voltage held at ``v_pu`` (the OPF may not move it)."""
    buses = list(net.buses)
    buses[net.slack_index] = dataclasses.replace(buses[net.slack_index], v_min_pu=v_pu, v_max_pu=v_pu)
    return dataclasses.replace(net, buses=tuple(buses))


def controller_inputs(plants, p_mw, loads, rating=0.5):
    return ControllerInputs(t_s=0.0, plant_buses=tuple(plants), p_inv_mw={b: p_mw for b in plants},
                            s_rating_mva={b: rating for b in plants},
                            q_max_mvar={b: q_capability_mvar(p_mw, rating) for b in plants},
                            available={b: True for b in plants}, q_fixed_mvar={}, plant_v_pu={b: 1.0 for b in plants},
                            load_buses=tuple(loads), loads=dict(loads), last_q_mvar={b: 0.0 for b in plants},
                            last_v_substation_pu=1.0)


CASES = [
    ("thesis", (3, 5), 0.3, {4: (3.0, 1.7), 6: (3.0, 1.7)}),      # heavy: both at full +Q
    ("thesis", (3, 5), 0.45, {4: (1.0, 0.3), 6: (3.0, -1.2)}),    # after the switching: one absorbs
    ("thesis", (3, 5), 0.2, {4: (1.0, 0.3), 6: (1.0, -0.5)}),
    ("case33bw", (7, 13, 19, 25, 31), 0.3, {}),
    ("case33bw", (7, 13, 19, 25, 31), 0.45, {18: (0.09, 0.3), 33: (0.06, -0.2)}),
]


@pytest.mark.parametrize("case, plants, p_mw, loads", CASES)
def test_agents_converge_to_the_lindistflow_optimum_and_near_the_exact_opf(case, plants, p_mw, loads):
    net = fixed_voltage(read_case(case).with_inverters({b: 0.5 for b in plants}))
    given = controller_inputs(plants, p_mw, loads)
    model = DistributedModel.of(net)
    agents = [DistributedAgent(model, b) for b in plants]
    result = run_rounds(agents, given.q_max_mvar, loads, rounds=60, p_mw=given.p_inv_mw)
    qp = LinDistFlow(net, {}).dispatch(given, 0.0)
    for bus in plants:
        assert result.q_mvar[bus] == pytest.approx(qp.q_mvar[bus], abs=1e-6), (bus, result.q_mvar, qp.q_mvar)
        assert abs(result.q_mvar[bus]) <= given.q_max_mvar[bus] + 1e-12
    assert result.messages == 60 * len(plants) * (len(plants) - 1)
    # the oracle: the exact AC OPF at the same substation voltage, both put through the exact power flow
    exact = ExactOpf(net, {}).dispatch(given, 0.0)
    flow = PowerFlowSolver(net)
    agents_kw = flow.solve(p_inv_mw=given.p_inv_mw, q_inv_mvar=result.q_mvar, loads=loads or None,
                           v_slack_pu=1.0).losses_mw * 1e3
    exact_kw = flow.solve(p_inv_mw=given.p_inv_mw, q_inv_mvar=dict(exact.q_mvar), loads=loads or None,
                          v_slack_pu=1.0).losses_mw * 1e3
    assert exact_kw == pytest.approx(exact.losses_kw, rel=1e-6)
    assert exact_kw * (1 - 1e-5) <= agents_kw <= exact_kw * (1 + EXCESS_PCT / 100), (agents_kw, exact_kw)


@pytest.mark.parametrize("case, plants, p_mw, loads", CASES)
def test_with_the_substations_agent_they_decide_what_the_qp_and_near_what_the_exact_opf_decides(case, plants,
                                                                                                 p_mw, loads):
    net = read_case(case).with_inverters({b: 0.5 for b in plants})
    given = controller_inputs(plants, p_mw, loads)
    model = DistributedModel.of(net)
    agents = [DistributedAgent(model, b) for b in plants]
    substation = SubstationAgent(model)
    result = run_rounds(agents, given.q_max_mvar, loads, rounds=60, p_mw=given.p_inv_mw, substation=substation)
    v_pu = result.v_substation_pu
    qp = LinDistFlow(net, {}).dispatch(given, 0.0)
    assert v_pu == pytest.approx(qp.v_substation_pu, abs=1e-9)
    exact = ExactOpf(net, {}).dispatch(given, 0.0)
    flow = PowerFlowSolver(net)
    agents_kw = flow.solve(p_inv_mw=given.p_inv_mw, q_inv_mvar=result.q_mvar, loads=loads or None,
                           v_slack_pu=v_pu).losses_mw * 1e3
    assert exact.losses_kw * (1 - 1e-5) <= agents_kw <= exact.losses_kw * (1 + EXCESS_PCT / 100)
    with pytest.raises(ControllerError, match="outside its area"):
        substation.hear(plants[0], {model.area[plants[1]][0]: 0.0}, {})


@pytest.mark.parametrize("load_scale", [0.05, 1.0])
def test_shunt_conductance_pulls_the_substation_voltage_down_as_the_exact_opf_does(load_scale):
    """A transformer's magnetising losses rise with the voltage: with light loads the OPF lowers the voltage (a
    SimBench LV night), with heavy ones it raises it; the agents' and the QP's setpoint follow it."""
    base = read_case("thesis").with_inverters({3: 0.5, 5: 0.5})
    branches = list(base.branches)
    branches[0] = dataclasses.replace(branches[0], g_pu=0.05)        # the first branch off the substation
    net = dataclasses.replace(base, branches=tuple(branches))
    loads = {bus: (p * load_scale, q * load_scale) for bus, (p, q) in {4: (3.0, 1.7), 6: (3.0, 1.7)}.items()}
    given = controller_inputs((3, 5), 0.3, loads)
    model = DistributedModel.of(net)
    result = run_rounds([DistributedAgent(model, b) for b in (3, 5)], given.q_max_mvar, loads, rounds=60,
                        p_mw=given.p_inv_mw, substation=SubstationAgent(model))
    qp, exact = LinDistFlow(net, {}).dispatch(given, 0.0), ExactOpf(net, {}).dispatch(given, 0.0)
    assert result.v_substation_pu == pytest.approx(qp.v_substation_pu, abs=1e-6)
    assert result.v_substation_pu == pytest.approx(exact.v_substation_pu, abs=0.01)
    assert (exact.v_substation_pu < 1.0) == (load_scale < 0.5)
    flow = PowerFlowSolver(net)
    agents_kw = flow.solve(p_inv_mw=given.p_inv_mw, q_inv_mvar=result.q_mvar, loads=loads,
                           v_slack_pu=result.v_substation_pu).losses_mw * 1e3
    exact_kw = flow.solve(p_inv_mw=given.p_inv_mw, q_inv_mvar=dict(exact.q_mvar), loads=loads,
                          v_slack_pu=exact.v_substation_pu).losses_mw * 1e3
    # IPOPT's optimum is within its tolerance: the agents came out 2e-5 below it once
    assert exact_kw * (1 - 1e-4) <= agents_kw <= exact_kw * (1 + EXCESS_PCT / 100), (agents_kw, exact_kw)


def test_thirty_rounds_are_enough_on_the_33_bus_case():
    net = read_case("case33bw").with_inverters({b: 0.5 for b in (7, 13, 19, 25, 31)})
    agents = [DistributedAgent(DistributedModel.of(net), b) for b in (7, 13, 19, 25, 31)]
    q_max = {b: q_capability_mvar(0.3, 0.5) for b in (7, 13, 19, 25, 31)}
    result = run_rounds(agents, q_max, {}, rounds=30)
    assert result.max_change_mvar[-1] < 1e-5
    assert result.max_change_mvar[0] > 1e-2          # it did move: the first round is a real step


def test_lost_messages_slow_the_agents_but_do_not_move_their_fixed_point():
    plants = (7, 13, 19, 25, 31)
    net = read_case("case33bw").with_inverters({b: 0.5 for b in plants})
    q_max = {b: q_capability_mvar(0.3, 0.5) for b in plants}
    exact = run_rounds([DistributedAgent(DistributedModel.of(net), b) for b in plants], q_max, {}, rounds=60)
    draw = random.Random(7)
    lossy_agents = [DistributedAgent(DistributedModel.of(net), b) for b in plants]
    lossy = run_rounds(lossy_agents, q_max, {}, rounds=60, heard=lambda r, s, t: draw.random() >= 0.3)
    assert lossy.max_change_mvar != exact.max_change_mvar                 # the losses changed the path
    again = run_rounds(lossy_agents, q_max, {}, rounds=200)               # the next dispatch, all heard
    for bus in plants:
        assert again.q_mvar[bus] == pytest.approx(exact.q_mvar[bus], abs=1e-6)


def test_every_bus_is_in_exactly_one_area_near_its_plant():
    net = read_case("case33bw").with_inverters({b: 0.5 for b in (7, 13, 19, 25, 31)})
    model = DistributedModel.of(net)
    buses = [b for area in model.area.values() for b in area]
    assert sorted(buses) == sorted(net.bus_numbers)
    for plant, area in model.area.items():
        assert plant in area
    assert model.area_of(1) == 19         # by hops: 1-2-19 (the lateral at bus 2), against 1-2-...-7
    with pytest.raises(ControllerError, match="not a plant"):
        DistributedAgent(model, 2)


def test_a_network_or_options_the_agents_cannot_take_are_named():
    with pytest.raises(ControllerError, match="needs plants"):
        DistributedModel.of(read_case("thesis").with_inverters({}, replace_existing=True))
    with pytest.raises(ControllerError, match="rounds"):
        AgentOptions.from_mapping({"rounds": 0})
    with pytest.raises(ControllerError, match="round_timeout_s"):
        AgentOptions.from_mapping({"round_timeout_s": -1})
    with pytest.raises(ControllerError, match="unknown option"):
        AgentOptions.from_mapping({"step": 1})
    agent = DistributedAgent(DistributedModel.of(read_case("thesis").with_inverters({3: 0.5, 5: 0.5})), 3)
    with pytest.raises(ControllerError, match="outside its area"):
        agent.hear(5, {2: 0.1})
    with pytest.raises(ControllerError, match="not in its area"):
        agent.begin(0.5, {6: (1.0, 0.3)})


def test_agent_messages_are_tagged_with_the_plants_key():
    fields = dict(bus=5, dispatch_id=3, round_index=2, sequence=70, stamp_sec=0, stamp_nanosec=750_000_000,
                  q_mvar=0.25, area_bus=[5, 6], net_q_mvar=[-0.25, 1.7], net_p_mw=[-0.3, 3.0])
    key = bytes(range(32))
    tag = ExchangeSigner(key).tag(**fields)
    verifier = ExchangeVerifier({5: key})
    assert verifier.check(tag, **fields) is None
    assert verifier.check(tag, **{**fields, "net_q_mvar": [-0.25, -2.5]}).startswith("forged")
    assert verifier.check(b"", **fields).startswith("unauthenticated")
    assert ExchangeVerifier({5: key}, allow_untagged=True).check(b"", **fields) is None
    assert verifier.check(tag, **{**fields, "bus": 3}).startswith("forged")


def test_scenario_mode_distributed_starts_an_agent_beside_each_plant():
    scenario = load_scenario("variable_load", overrides={"dispatch.mode": "distributed", "pace": "lockstep",
                                                         "dispatch.options": {"rounds": 12}})
    assert "opf_dispatcher" not in scenario.node_names
    agents = [n for n in scenario.node_names if n.startswith("agent_")]
    assert agents == ["agent_bus3", "agent_bus5", "agent_substation"]
    assert lockstep_members(scenario) == 9           # 2 plants, 3 meters, the solver, 3 agents
    params = node_parameters(scenario)
    agent = params["agent_bus5"]["ros__parameters"]
    assert agent["bus"] == 5 and agent["plant_buses"] == [3, 5]
    assert AgentOptions.from_mapping(__import__("json").loads(agent["options"])).rounds == 12
    assert params["inverter_bus5"]["ros__parameters"]["command_writer"] == "agent_bus5"
    with pytest.raises(ScenarioError, match="rounds"):
        load_scenario("variable_load", overrides={"dispatch.mode": "distributed", "dispatch.options": {"rounds": -2}})
    with pytest.raises(ScenarioError, match="controller"):
        load_scenario("variable_load", overrides={"dispatch.mode": "distributed", "dispatch.controller": "x:Y"})
    assert params["feeder_solver"]["ros__parameters"]["command_writer"] == "agent_substation"
    assert "bus" not in params["agent_substation"]["ros__parameters"]
