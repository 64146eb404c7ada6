"""The one-line diagram's layout and branch flows (issue 19, the HMI): every bus at a place of its own, trunks
straight down, laterals to their right, the substation on top, compact; flows from a voltage state equal pandapower's
branch results for the same state (the oracle), on the thesis feeder and case33bw."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.network import radial_feeder
from pvq_nodes.core.one_line import branch_flows, tree_layout
from tests.oracles.pandapower_net import run_pandapower_pf, to_pandapower


@pytest.mark.parametrize("network", [read_case("thesis"), read_case("case33bw"), radial_feeder(1000, seed=3)],
                         ids=["thesis", "case33bw", "radial1000"])
def test_the_tree_layout_gives_each_bus_its_own_place_under_its_parent(network):
    places = tree_layout(network)
    assert sorted(places) == sorted(network.bus_numbers)
    assert len(set(places.values())) == network.n_bus                    # no two buses drawn on one spot
    assert places[network.slack_bus.number][1] == 0.0
    depth = {bus: -y for bus, (_, y) in places.items()}
    kids: dict[int, list[int]] = {}
    for branch in network.branches:                                      # radial: one parent per bus
        parent, child = sorted((branch.from_bus, branch.to_bus), key=lambda b: depth[b])
        assert depth[child] == depth[parent] + 1
        kids.setdefault(parent, []).append(child)
    for parent, children in kids.items():                                # laterals hang to the right
        assert all(places[c][0] >= places[parent][0] for c in children)
    here = network.slack_bus.number                                      # the trunk: a straight line down
    while here in kids:
        here = min(kids[here], key=lambda c: places[c][0])
        assert places[here][0] == 0.0
    width = max(x for x, _ in places.values()) + 1
    widest_level = max(collections.Counter(y for _, y in places.values()).values())
    assert width <= 2 * widest_level                                     # compact: no column per leaf


@pytest.mark.parametrize("case", ["thesis", "case33bw"])
def test_branch_flows_from_a_state_equal_pandapowers(case):
    network = read_case(case)
    net = run_pandapower_pf(to_pandapower(network))
    numbers = network.bus_numbers
    flows = branch_flows(network, net.res_bus.vm_pu.loc[numbers].to_numpy(),
                         net.res_bus.va_degree.loc[numbers].to_numpy())
    expected = {}
    for table in (net.res_line, net.res_impedance, net.res_trafo):
        for k, row in table.iterrows():
            ends = ("p_hv_mw", "q_hv_mvar", "p_lv_mw", "q_lv_mvar") if table is net.res_trafo else \
                ("p_from_mw", "q_from_mvar", "p_to_mw", "q_to_mvar")
            expected[k] = [row[e] for e in ends]
    assert len(expected) == len(network.branches)
    got = np.column_stack([flows.p_from_mw, flows.q_from_mvar, flows.p_to_mw, flows.q_to_mvar])
    np.testing.assert_allclose(got, np.array([expected[k] for k in range(len(network.branches))]), atol=1e-6)


def test_branch_flows_name_a_state_of_the_wrong_size():
    network = read_case("thesis")
    with pytest.raises(ValueError, match=r"6 buses in .*got 5 voltages"):
        branch_flows(network, np.ones(5), np.zeros(5))
