"""The shipped plug-ins (issue 18) against the exact OPF: the LinDistFlow QP's commands, put through the exact AC
power flow, lose at most a hair more than the OPF's optimum on the thesis feeder and on the 33-bus case, within
its voltage band; an unavailable plant is held where the dispatcher says; networks it cannot model are named."""

from __future__ import annotations

from dataclasses import replace

import pytest

from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.controller import ControllerError, ControllerInputs, q_capability_mvar
from pvq_nodes.core.controllers.lindistflow import LinDistFlow
from pvq_nodes.core.controllers.opf import ExactOpf
from pvq_nodes.core.network import Branch
from pvq_nodes.core.powerflow import PowerFlowSolver

#: largest excess of LinDistFlow's true losses over the OPF's optimum measured here: 0.0017 % (33-bus case),
#: 0.0014 % (thesis, light loads); the bound leaves room for solver tolerances
EXCESS_PCT = 0.05
#: its voltages may leave the band by the linearisation's error (the dropped loss terms)
V_SLACK_PU = 0.005


def inputs_for(plants, p_mw, loads=None, rating=0.5, unavailable=None) -> ControllerInputs:
    p = {b: p_mw for b in plants}
    unavailable = unavailable or {}
    return ControllerInputs(t_s=0.0, plant_buses=tuple(plants), p_inv_mw=p, s_rating_mva={b: rating for b in plants},
                            q_max_mvar={b: q_capability_mvar(p_mw, rating) for b in plants},
                            available={b: b not in unavailable for b in plants}, q_fixed_mvar=dict(unavailable),
                            plant_v_pu={b: 1.0 for b in plants}, load_buses=tuple(loads or ()),
                            loads=dict(loads or {}), last_q_mvar={b: 0.0 for b in plants}, last_v_substation_pu=1.0)


def true_losses_kw(net, inputs, commands) -> tuple[float, object]:
    result = PowerFlowSolver(net).solve(p_inv_mw=inputs.p_inv_mw, q_inv_mvar=dict(commands.q_mvar),
                                        loads=dict(inputs.loads) or None, v_slack_pu=commands.v_substation_pu)
    return result.losses_mw * 1e3, result


@pytest.mark.parametrize("case, plants, p_mw, loads", [
    ("thesis", (3, 5), 0.3, {4: (3.0, 1.7), 6: (3.0, 1.7)}),      # thesis 5.3, heavy: both at full +Q
    ("thesis", (3, 5), 0.45, {4: (1.0, 0.3), 6: (3.0, -1.2)}),    # after the switching: one absorbs
    ("thesis", (3, 5), 0.45, {4: (1.0, 0.3), 6: (1.0, -0.5)}),
    ("case33bw", (7, 13, 19, 25, 31), 0.3, None)])
def test_lindistflow_decides_within_a_hair_of_the_exact_opf(case, plants, p_mw, loads):
    net = read_case(case).with_inverters({b: 0.5 for b in plants})
    given = inputs_for(plants, p_mw, loads)
    approx, exact = LinDistFlow(net, {}).dispatch(given, 0.0), ExactOpf(net, {}).dispatch(given, 0.0)
    approx_kw, flow = true_losses_kw(net, given, approx)
    exact_kw, _ = true_losses_kw(net, given, exact)
    assert exact_kw == pytest.approx(exact.losses_kw, rel=1e-6)          # the oracle: the OPF's own figure
    assert approx_kw <= exact_kw * (1 + EXCESS_PCT / 100), (approx_kw, exact_kw)
    assert approx_kw >= exact_kw * (1 - 1e-6)                            # never better than the optimum
    assert approx.v_substation_pu == pytest.approx(exact.v_substation_pu, abs=2e-3)
    for b, q in approx.q_mvar.items():
        assert abs(q) <= given.q_max_mvar[b] + 1e-6
    vm = flow.v_mag_pu
    assert vm.min() >= min(b.v_min_pu for b in net.buses) - V_SLACK_PU
    assert vm.max() <= max(b.v_max_pu for b in net.buses) + V_SLACK_PU
    assert approx.status == "lindistflow_optimal" and approx.iterations == 2     # QP solves


def test_lindistflow_holds_an_unavailable_plant_and_refuses_what_it_cannot_model():
    net = read_case("thesis").with_inverters({3: 0.5, 5: 0.5})
    held = LinDistFlow(net, {}).dispatch(inputs_for((3, 5), 0.3, {4: (3.0, 1.7), 6: (3.0, 1.7)},
                                                    unavailable={5: -0.1}), 0.0)
    assert held.q_mvar[5] == pytest.approx(-0.1, abs=1e-6) and held.q_mvar[3] == pytest.approx(0.4, abs=1e-4)
    meshed = replace(net, branches=net.branches + (Branch(from_bus=1, to_bus=6, r_pu=0.001, x_pu=0.001),))
    with pytest.raises(ControllerError, match="needs a radial network: 6 buses need 5 branches"):
        LinDistFlow(meshed, {})
    tapped = replace(net, branches=(replace(net.branches[0], tap_ratio=1.025),) + net.branches[1:])
    with pytest.raises(ControllerError, match="is a transformer"):
        LinDistFlow(tapped, {})
    with pytest.raises(ControllerError, match="takes no options"):
        LinDistFlow(net, {"rho": 1})
