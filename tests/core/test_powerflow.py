"""AC power flow (``pvq_nodes.core.powerflow``) against pandapower's Newton-Raphson as the oracle.

pandapower gets the same feeder through ``tests/oracles/pandapower_net.to_pandapower`` (and, for case33bw,
also pandapower's own shipped ``case33bw()`` net, so the conversion itself is not the only link), runs from
a flat start at a tight tolerance, and must agree to 1e-9 pu in voltage magnitude, 1e-8 degrees in angle
and 1e-8 MW / Mvar in branch flows, losses and the substation exchange.
"""

from __future__ import annotations

import math

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.network import Branch, Bus, BusKind, Generator, Network, NetworkError, radial_feeder
from pvq_nodes.core.powerflow import (PowerFlowNotConverged, PowerFlowResult, PowerFlowSolver,
                                      solve_power_flow)
from tests.oracles.pandapower_net import run_pandapower_pf, to_pandapower

V_TOL_PU = 1e-9
ANGLE_TOL_DEG = 1e-8
MVA_TOL = 1e-8


# ----- networks built from the published numbers (checked against the shipped case files) --------------
def thesis_from_numbers() -> Network:
    """Trimble 2013 tables 4.1-4.3: 6 buses at 12.47 kV, 1 MVA base, 0.1 + j0.05 ohm between neighbours."""
    kv = 12.47
    z_base_ohm = kv ** 2 / 1.0
    loads = {2: (5.0, 1.7), 4: (3.0, 1.0), 6: (3.0, 1.7)}
    kinds = {1: BusKind.SLACK, 3: BusKind.PV, 5: BusKind.PV}
    buses = tuple(Bus(k, f"Bus{k}", kinds.get(k, BusKind.PQ), kv, p_load_mw=loads.get(k, (0, 0))[0],
                      q_load_mvar=loads.get(k, (0, 0))[1]) for k in range(1, 7))
    branches = tuple(Branch(k, k + 1, 0.1 / z_base_ohm, 0.05 / z_base_ohm) for k in range(1, 6))
    gens = (Generator(1, 20.0, -20.0, 20.0, -20.0),
            Generator(3, 0.5, -0.5, 0.5, -0.5, s_rating_mva=0.5),
            Generator(5, 0.5, -0.5, 0.5, -0.5, s_rating_mva=0.5))
    return Network("thesis", 1.0, buses, branches, gens)


def case33bw_from_pandapower() -> Network:
    """pandapower's ``case33bw()`` (in-service lines only) as a Network, bus k+1 = pandapower bus k."""
    net = pn.case33bw()
    s_base = float(net.sn_mva)
    buses = []
    for idx, row in net.bus.iterrows():
        kind = BusKind.SLACK if idx == net.ext_grid.bus.iloc[0] else BusKind.PQ
        loads = net.load[net.load.bus == idx]
        buses.append(Bus(int(idx) + 1, f"Bus{int(idx) + 1}", kind, float(row.vn_kv),
                         p_load_mw=float(loads.p_mw.sum()), q_load_mvar=float(loads.q_mvar.sum())))
    branches = []
    for _, line in net.line[net.line.in_service].iterrows():
        z_base_ohm = float(net.bus.vn_kv[line.from_bus]) ** 2 / s_base
        branches.append(Branch(int(line.from_bus) + 1, int(line.to_bus) + 1,
                               line.r_ohm_per_km * line.length_km / z_base_ohm,
                               line.x_ohm_per_km * line.length_km / z_base_ohm))
    gens = (Generator(1, 10.0, 0.0, 10.0, -10.0),)
    return Network("case33bw", s_base, tuple(buses), tuple(branches), gens)


@pytest.fixture(scope="module")
def thesis() -> Network:
    return read_case("thesis")


@pytest.fixture(scope="module")
def case33bw() -> Network:
    return read_case("case33bw")


def _assert_same_feeder(mine: Network, shipped: Network) -> None:
    """Every number the power flow uses agrees (names, sources and OPF-only limits may differ)."""
    assert mine.s_base_mva == shipped.s_base_mva
    assert [b.number for b in mine.buses] == [b.number for b in shipped.buses]
    for a, b in zip(mine.buses, shipped.buses):
        assert (a.kind, a.base_kv) == (b.kind, b.base_kv), a.number
        assert (a.p_load_mw, a.q_load_mvar) == pytest.approx((b.p_load_mw, b.q_load_mvar), abs=1e-12), a.number
        assert (a.g_shunt_mw, a.b_shunt_mvar) == (b.g_shunt_mw, b.b_shunt_mvar), a.number
    assert [(x.from_bus, x.to_bus) for x in mine.branches] == [(x.from_bus, x.to_bus) for x in shipped.branches]
    for a, b in zip(mine.branches, shipped.branches):
        assert (a.r_pu, a.x_pu, a.b_pu) == pytest.approx((b.r_pu, b.x_pu, b.b_pu), rel=1e-12, abs=0)
        assert (a.tap_ratio, a.shift_deg) == (b.tap_ratio, b.shift_deg)
    assert mine.inverter_buses == shipped.inverter_buses
    for a, b in zip(mine.inverters, shipped.inverters):
        assert a.s_rating_mva == pytest.approx(b.s_rating_mva)


def test_thesis_fixture_equals_read_case(thesis):
    _assert_same_feeder(thesis_from_numbers(), thesis)


def test_case33bw_fixture_equals_read_case(case33bw):
    _assert_same_feeder(case33bw_from_pandapower(), case33bw)


# ----- comparison helpers ---------------------------------------------------------------------------------
def _pp_branch_results(net: pp.pandapowerNet, n_branch: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(s_from, s_to, losses_mw, losses_mvar) of a net made by to_pandapower (branch k = line/impedance k)."""
    s_from = np.full(n_branch, np.nan, dtype=complex)
    s_to = np.full(n_branch, np.nan, dtype=complex)
    for table in (net.res_line, net.res_impedance):
        for k, row in table.iterrows():
            s_from[k] = row.p_from_mw + 1j * row.q_from_mvar
            s_to[k] = row.p_to_mw + 1j * row.q_to_mvar
    losses_mw = float(net.res_line.pl_mw.sum() + net.res_impedance.pl_mw.sum())
    losses_mvar = float(net.res_line.ql_mvar.sum() + net.res_impedance.ql_mvar.sum())
    return s_from, s_to, losses_mw, losses_mvar


def assert_matches_pandapower(network: Network, result: PowerFlowResult, net: pp.pandapowerNet) -> None:
    numbers = network.bus_numbers
    np.testing.assert_allclose(result.v_mag_pu, net.res_bus.vm_pu.loc[numbers].to_numpy(), rtol=0, atol=V_TOL_PU)
    np.testing.assert_allclose(np.rad2deg(np.angle(result.v)), net.res_bus.va_degree.loc[numbers].to_numpy(),
                               rtol=0, atol=ANGLE_TOL_DEG)
    s_from, s_to, losses_mw, losses_mvar = _pp_branch_results(net, len(network.branches))
    np.testing.assert_allclose(result.s_from_mva, s_from, rtol=0, atol=MVA_TOL)
    np.testing.assert_allclose(result.s_to_mva, s_to, rtol=0, atol=MVA_TOL)
    assert result.losses_mw == pytest.approx(losses_mw, abs=MVA_TOL)
    assert result.losses_mvar == pytest.approx(losses_mvar, abs=MVA_TOL)
    assert result.p_substation_mw == pytest.approx(float(net.res_ext_grid.p_mw.iloc[0]), abs=MVA_TOL)
    assert result.q_substation_mvar == pytest.approx(float(net.res_ext_grid.q_mvar.iloc[0]), abs=MVA_TOL)


def solve_both(network: Network, **inputs) -> tuple[PowerFlowResult, pp.pandapowerNet]:
    result = PowerFlowSolver(network).solve(**inputs)
    net = run_pandapower_pf(to_pandapower(network, **inputs))
    return result, net


# ----- thesis feeder: several operating points vs pandapower ----------------------------------------------
THESIS_CASES = {
    "no_inverter_output": {},
    "pv_only": dict(p_inv_mw={3: 0.45, 5: 0.3}),
    "pv_and_supplying_q": dict(p_inv_mw={3: 0.3, 5: 0.2}, q_inv_mvar={3: 0.4, 5: 0.45}, v_slack_pu=1.02),
    "inverters_absorbing_q": dict(p_inv_mw={3: 0.5, 5: 0.5}, q_inv_mvar={3: -0.5, 5: -0.3}, v_slack_pu=1.05),
    "capacitive_loads": dict(loads={2: (5.0, -1.7), 6: (3.0, -0.8)}, q_inv_mvar={3: 0.2}),
    "low_substation_voltage": dict(p_inv_mw={5: 0.4}, q_inv_mvar={3: 0.3, 5: 0.3}, v_slack_pu=0.95),
    "load_at_slack_and_zeroed_load": dict(loads={1: (0.7, 0.2), 4: (0.0, 0.0)}, p_inv_mw={3: 0.1}),
    "reverse_flow": dict(loads={2: (0.1, 0.05), 4: (0.1, 0.0), 6: (0.1, 0.05)},
                         p_inv_mw={3: 0.5, 5: 0.5}, q_inv_mvar={3: -0.2}),
}


@pytest.mark.parametrize("inputs", THESIS_CASES.values(), ids=THESIS_CASES.keys())
def test_thesis_matches_pandapower(thesis, inputs):
    result, net = solve_both(thesis, **inputs)
    assert result.converged
    assert result.max_mismatch_pu <= 1e-10
    assert_matches_pandapower(thesis, result, net)


def test_thesis_base_case_numbers(thesis):
    """Sanity anchor: 11 MW of load, a few hundred kW of loss, the far end lowest."""
    result = solve_power_flow(thesis)
    assert 0.0 < result.losses_mw < 0.5
    assert result.p_substation_mw == pytest.approx(11.0 + result.losses_mw, abs=1e-9)
    assert result.q_substation_mvar == pytest.approx(4.4 + result.losses_mvar, abs=1e-9)
    vm = result.v_pu
    assert vm[1] == 1.0
    assert [vm[k] for k in range(1, 7)] == sorted(vm.values(), reverse=True)
    assert set(result.angle_deg) == set(range(1, 7)) and result.angle_deg[1] == 0.0


def test_pv_buses_are_pq_and_injections_are_exact(thesis):
    """Buses 3 and 5 are PV in the case file; they hold the commanded P/Q, not a voltage."""
    p_inv, q_inv = {3: 0.35, 5: 0.25}, {3: -0.4, 5: 0.1}
    loads = {2: (4.0, -0.5)}
    result = solve_power_flow(thesis, p_inv_mw=p_inv, q_inv_mvar=q_inv, loads=loads)
    s_bus_mva = result.v * np.conj(thesis.ybus() @ result.v) * thesis.s_base_mva
    for bus in thesis.buses:
        if bus.kind == BusKind.SLACK:
            continue
        p_load, q_load = loads.get(bus.number, (bus.p_load_mw, bus.q_load_mvar))
        expected = p_inv.get(bus.number, 0.0) - p_load + 1j * (q_inv.get(bus.number, 0.0) - q_load)
        assert s_bus_mva[thesis.bus_index(bus.number)] == pytest.approx(expected, abs=1e-9), bus.number
    assert result.v_pu[3] != pytest.approx(thesis.buses[2].v_pu, abs=1e-3)   # not voltage-controlled


def test_generator_schedule_is_not_used(thesis):
    """The case file schedules 0.4 Mvar at buses 3 and 5; solve() uses only what it is given (default 0)."""
    assert any(g.q_mvar != 0 for g in thesis.inverters)
    result = solve_power_flow(thesis)
    explicit_zero = solve_power_flow(thesis, p_inv_mw={3: 0.0, 5: 0.0}, q_inv_mvar={3: 0.0, 5: 0.0})
    np.testing.assert_array_equal(result.v, explicit_zero.v)
    partial = solve_power_flow(thesis, q_inv_mvar={3: 0.4})
    both = solve_power_flow(thesis, q_inv_mvar={3: 0.4, 5: 0.0})
    np.testing.assert_array_equal(partial.v, both.v)


def test_power_balance(thesis):
    p_inv, q_inv = {3: 0.4, 5: 0.2}, {3: 0.3, 5: -0.25}
    result = solve_power_flow(thesis, p_inv_mw=p_inv, q_inv_mvar=q_inv, v_slack_pu=1.01)
    p_load = sum(b.p_load_mw for b in thesis.buses)
    q_load = sum(b.q_load_mvar for b in thesis.buses)
    assert result.p_substation_mw + sum(p_inv.values()) - p_load == pytest.approx(result.losses_mw, abs=1e-9)
    assert result.q_substation_mvar + sum(q_inv.values()) - q_load == pytest.approx(result.losses_mvar, abs=1e-9)
    # series losses I^2 R, independently from the branch currents
    f, t = thesis.branch_ends()
    r_pu = np.array([br.r_pu for br in thesis.branches])
    x_pu = np.array([br.x_pu for br in thesis.branches])
    i_pu = (result.v[f] - result.v[t]) / (r_pu + 1j * x_pu)
    assert result.losses_mw == pytest.approx(float(np.sum(np.abs(i_pu) ** 2 * r_pu)) * thesis.s_base_mva, abs=1e-12)
    assert result.losses_mvar == pytest.approx(float(np.sum(np.abs(i_pu) ** 2 * x_pu)) * thesis.s_base_mva,
                                               abs=1e-12)


# ----- case33bw ------------------------------------------------------------------------------------------
def test_case33bw_base_case_anchor(case33bw):
    """Baran-Wu: 202.68 kW of losses at 1.0 pu, lowest voltage about 0.913 pu at bus 18."""
    result = solve_power_flow(case33bw, v_slack_pu=1.0)
    assert result.losses_mw * 1e3 == pytest.approx(202.68, abs=0.01)
    v_pu = result.v_pu
    assert min(v_pu, key=v_pu.get) == 18
    assert v_pu[18] == pytest.approx(0.9131, abs=1e-4)


def test_case33bw_matches_shipped_pandapower_net(case33bw):
    """Against pandapower's own case33bw net (not our conversion): buses k+1 <-> k, lines by their ends."""
    result = solve_power_flow(case33bw)
    net = pn.case33bw()
    pp.runpp(net, init="flat", tolerance_mva=1e-10, numba=False, calculate_voltage_angles=True)
    idx = [k - 1 for k in case33bw.bus_numbers]
    np.testing.assert_allclose(result.v_mag_pu, net.res_bus.vm_pu.loc[idx].to_numpy(), rtol=0, atol=V_TOL_PU)
    np.testing.assert_allclose(np.rad2deg(np.angle(result.v)), net.res_bus.va_degree.loc[idx].to_numpy(),
                               rtol=0, atol=ANGLE_TOL_DEG)
    lines = net.line[net.line.in_service]
    by_ends = {(int(r.from_bus) + 1, int(r.to_bus) + 1): k for k, r in lines.iterrows()}
    for k, br in enumerate(case33bw.branches):
        res = net.res_line.loc[by_ends[(br.from_bus, br.to_bus)]]
        assert result.s_from_mva[k] == pytest.approx(res.p_from_mw + 1j * res.q_from_mvar, abs=MVA_TOL)
        assert result.s_to_mva[k] == pytest.approx(res.p_to_mw + 1j * res.q_to_mvar, abs=MVA_TOL)
    assert result.losses_mw == pytest.approx(float(net.res_line.pl_mw.sum()), abs=MVA_TOL)
    assert result.p_substation_mw == pytest.approx(float(net.res_ext_grid.p_mw.iloc[0]), abs=MVA_TOL)
    assert result.q_substation_mvar == pytest.approx(float(net.res_ext_grid.q_mvar.iloc[0]), abs=MVA_TOL)


CASE33_CASES = {
    "base": {},
    "high_slack": dict(v_slack_pu=1.05),
    "pv_and_q": dict(p_inv_mw={18: 0.4, 25: 0.3, 33: 0.5}, q_inv_mvar={18: 0.3, 25: -0.2, 33: 0.6}),
    "absorbing_and_capacitive_loads": dict(q_inv_mvar={18: -0.5, 33: -0.8}, loads={30: (0.2, -0.6), 7: (0.2, -0.1)},
                                           v_slack_pu=1.03),
}


@pytest.mark.parametrize("inputs", CASE33_CASES.values(), ids=CASE33_CASES.keys())
def test_case33bw_with_inverters_matches_pandapower(case33bw, inputs):
    network = case33bw.with_inverters({18: 0.5, 25: 0.5, 33: 1.0})
    result, net = solve_both(network, **inputs)
    assert_matches_pandapower(network, result, net)


@settings(max_examples=15, deadline=None)
@given(p=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3),
       q=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       load_scale=st.floats(0.2, 1.5), v_slack=st.floats(0.95, 1.05))
def test_case33bw_random_operating_points_match_pandapower(case33bw, p, q, load_scale, v_slack):
    network = case33bw.with_inverters({12: 1.0, 22: 1.0, 31: 1.0})
    inputs = dict(p_inv_mw=dict(zip((12, 22, 31), p)), q_inv_mvar=dict(zip((12, 22, 31), q)),
                  loads={b.number: (b.p_load_mw * load_scale, b.q_load_mvar * load_scale) for b in network.buses},
                  v_slack_pu=v_slack)
    result, net = solve_both(network, **inputs)
    assert_matches_pandapower(network, result, net)


# ----- a meshed network with everything the pi model has ------------------------------------------------
def meshed_network() -> Network:
    """Loop 2-3-5, line charging, bus shunts (capacitor + conductance), a tap-changing phase-shifting
    transformer to a 4.16 kV bus, and a load at the slack bus."""
    buses = (Bus(1, "sub", BusKind.SLACK, 12.47, v_pu=1.02, angle_deg=0.0, p_load_mw=0.3, q_load_mvar=0.1),
             Bus(2, "b2", BusKind.PQ, 12.47, p_load_mw=1.2, q_load_mvar=0.5),
             Bus(3, "b3", BusKind.PQ, 12.47, p_load_mw=0.8, q_load_mvar=0.3, g_shunt_mw=0.02, b_shunt_mvar=0.6),
             Bus(4, "b4", BusKind.PV, 4.16, p_load_mw=0.9, q_load_mvar=0.4, b_shunt_mvar=-0.1),
             Bus(5, "b5", BusKind.PQ, 12.47, p_load_mw=0.4, q_load_mvar=-0.2))
    branches = (Branch(1, 2, 0.010, 0.020, b_pu=0.004),
                Branch(2, 3, 0.015, 0.025, b_pu=0.003),
                Branch(3, 5, 0.020, 0.030, b_pu=0.002),
                Branch(2, 5, 0.030, 0.035, b_pu=0.001),
                Branch(3, 4, 0.005, 0.060, tap_ratio=0.975, shift_deg=2.5))
    gens = (Generator(1, 20, -20, 20, -20), Generator(4, 1, 0, 1, -1, 1.0), Generator(5, 1, 0, 1, -1, 1.0))
    return Network("meshed", 10.0, buses, branches, gens)


def test_oracle_conversion_reproduces_ybus():
    """The pandapower net's own admittance matrix equals Network.ybus() (lines, impedances, shunts)."""
    network = meshed_network()
    net = run_pandapower_pf(to_pandapower(network))
    lookup = net._pd2ppc_lookups["bus"]
    order = [int(lookup[b]) for b in network.bus_numbers]
    y_pp = net._ppc["internal"]["Ybus"].toarray()[np.ix_(order, order)]
    # pandapower's Ybus is on net.sn_mva = s_base_mva, as ours
    np.testing.assert_allclose(y_pp, network.ybus().toarray(), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("inputs", [{}, dict(p_inv_mw={4: 0.6, 5: 0.3}, q_inv_mvar={4: 0.5, 5: -0.4},
                                            v_slack_pu=0.98)], ids=["base", "inverters"])
def test_meshed_network_with_taps_and_shunts_matches_pandapower(inputs):
    network = meshed_network()
    result, net = solve_both(network, **inputs)
    assert_matches_pandapower(network, result, net)


# ----- warm start, non-convergence ----------------------------------------------------------------------
def test_warm_start_needs_fewer_iterations(case33bw):
    network = case33bw.with_inverters({18: 0.5, 33: 0.5})
    solver = PowerFlowSolver(network)
    first = solver.solve(p_inv_mw={18: 0.3, 33: 0.3}, q_inv_mvar={18: 0.1})
    inputs = dict(p_inv_mw={18: 0.32, 33: 0.28}, q_inv_mvar={18: 0.15, 33: 0.05})
    flat = solver.solve(**inputs)
    v0 = first.v.copy()
    warm = solver.solve(v0=v0, **inputs)
    assert warm.iterations < flat.iterations
    np.testing.assert_allclose(warm.v, flat.v, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(v0, first.v)          # the start vector is not modified
    again = solver.solve(v0=flat.v, **inputs)
    assert again.iterations == 0 and again.max_mismatch_pu <= 1e-10


def test_warm_start_slack_entry_is_reset(thesis):
    """A v0 from a run at another substation voltage still converges to the requested one."""
    low = solve_power_flow(thesis, v_slack_pu=0.95)
    high = PowerFlowSolver(thesis).solve(v_slack_pu=1.05, v0=low.v)
    assert high.v_pu[1] == 1.05
    np.testing.assert_allclose(high.v, solve_power_flow(thesis, v_slack_pu=1.05).v, rtol=0, atol=1e-12)


def test_absurd_load_raises_not_converged(thesis):
    solver = PowerFlowSolver(thesis)
    with pytest.raises(PowerFlowNotConverged) as info:
        solver.solve(loads={6: (1000.0, 0.0)})
    err = info.value
    assert isinstance(err, RuntimeError)
    assert 0 <= err.iterations <= 30
    assert math.isnan(err.max_mismatch_pu) or err.max_mismatch_pu > 1e-10
    assert "thesis" in str(err)
    # the solver is still usable afterwards
    assert solver.solve().converged


def test_iteration_limit_raises_with_details(case33bw):
    with pytest.raises(PowerFlowNotConverged, match="did not converge in 1 iterations") as info:
        PowerFlowSolver(case33bw).solve(max_iter=1)
    assert info.value.iterations == 1
    assert 1e-10 < info.value.max_mismatch_pu < 1.0


# ----- bad input -----------------------------------------------------------------------------------------
BAD_INPUTS = [
    (dict(p_inv_mw={99: 0.1}), r"p_inv_mw: no bus 99"),
    (dict(q_inv_mvar={2: 0.1}), r"q_inv_mvar: bus 2 has no inverter \(inverter buses: \[3, 5\]\)"),
    (dict(q_inv_mvar={1: 0.1}), r"q_inv_mvar: bus 1 has no inverter"),
    (dict(p_inv_mw={3: float("nan")}), r"p_inv_mw\[3\] must be finite, got nan"),
    (dict(q_inv_mvar={5: float("inf")}), r"q_inv_mvar\[5\] must be finite, got inf"),
    (dict(q_inv_mvar={5: "lots"}), r"q_inv_mvar\[5\] must be a number, got 'lots'"),
    (dict(loads={42: (1.0, 0.0)}), r"loads: no bus 42"),
    (dict(loads={4: (float("nan"), 0.0)}), r"loads\[4\] p_mw must be finite, got nan"),
    (dict(loads={4: (1.0, -float("inf"))}), r"loads\[4\] q_mvar must be finite, got -inf"),
    (dict(loads={4: 1.0}), r"loads\[4\] must be a \(p_mw, q_mvar\) pair, got 1.0"),
    (dict(v_slack_pu=float("nan")), r"v_slack_pu \(slack bus 1\) must be finite, got nan"),
    (dict(v_slack_pu=-1.0), r"v_slack_pu \(slack bus 1\) must be positive, got -1.0"),
    (dict(v0=np.ones(5)), r"v0 must have shape \(6,\)"),
    (dict(v0=np.array([1, 1, 0, 1, 1, 1], dtype=complex)), r"v0 at bus 3 must be finite and non-zero"),
    (dict(v0=np.array([1, 1, 1, np.nan, 1, 1])), r"v0 at bus 4 must be finite and non-zero, got \(?nan"),
    (dict(tol_pu=0.0), r"tol_pu must be a positive finite number"),
    (dict(max_iter=-1), r"max_iter must be a non-negative integer"),
    (dict(p_inv_mw=[0.1, 0.2]), r"p_inv_mw must be a mapping"),
]


@pytest.mark.parametrize("inputs, message", BAD_INPUTS, ids=[m.split(" ")[0] for _, m in BAD_INPUTS])
def test_bad_input_raises_value_error_naming_it(thesis, inputs, message):
    with pytest.raises(ValueError, match=message):
        PowerFlowSolver(thesis).solve(**inputs)


def test_islanded_bus_is_rejected():
    buses = (Bus(1, "a", BusKind.SLACK, 12.47), Bus(2, "b", BusKind.PQ, 12.47), Bus(3, "c", BusKind.PQ, 12.47),
             Bus(4, "d", BusKind.PQ, 12.47))
    network = Network("island", 1.0, buses, (Branch(1, 2, 0.01, 0.01), Branch(3, 4, 0.01, 0.01)), ())
    with pytest.raises(NetworkError, match=r"2 bus\(es\) not connected to the slack bus: 3, 4"):
        PowerFlowSolver(network)


# ----- result object -------------------------------------------------------------------------------------
def test_result_is_immutable_and_solver_reusable(thesis):
    solver = PowerFlowSolver(thesis)
    a = solver.solve(q_inv_mvar={3: 0.5})
    with pytest.raises(AttributeError):
        a.losses_mw = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        a.v[0] = 0.0
    solver.solve(loads={2: (1.0, 0.0)}, v_slack_pu=0.97)        # a different solve in between
    b = solver.solve(q_inv_mvar={3: 0.5})
    np.testing.assert_array_equal(a.v, b.v)
    fresh = PowerFlowSolver(thesis).solve(q_inv_mvar={3: 0.5})
    np.testing.assert_array_equal(a.v, fresh.v)
    assert a.bus_numbers == tuple(thesis.bus_numbers)
    assert a.s_from_mva.shape == a.s_to_mva.shape == (len(thesis.branches),)
    assert a.solve_ms > 0


# ----- large radial feeders ------------------------------------------------------------------------------
def test_radial_feeder_1000_matches_pandapower():
    network = radial_feeder(1000)
    inv = network.inverter_buses
    rng = np.random.default_rng(7)
    inputs = dict(p_inv_mw={b: float(v) for b, v in zip(inv, rng.uniform(0.0, 0.02, len(inv)))},
                  q_inv_mvar={b: float(v) for b, v in zip(inv, rng.uniform(-0.02, 0.02, len(inv)))},
                  v_slack_pu=1.02)
    result, net = solve_both(network, **inputs)
    assert_matches_pandapower(network, result, net)


def test_radial_feeder_5000_converges_in_a_few_iterations():
    """Newton on 5,000 buses converges quadratically from the flat start (speed is bench_core's job)."""
    result = PowerFlowSolver(radial_feeder(5000)).solve()
    assert 2 <= result.iterations <= 6
    assert result.max_mismatch_pu <= 1e-8


def test_mismatch_floor_keeps_stiff_feeders_solvable():
    """On 20,000 buses |Y| ~ 1e6 pu, so 1e-10 pu is below double precision; the solver still converges."""
    solver = PowerFlowSolver(radial_feeder(20000))
    assert solver.mismatch_floor_pu > 1e-10
    result = solver.solve(tol_pu=1e-12)
    assert result.max_mismatch_pu <= solver.mismatch_floor_pu
    small = PowerFlowSolver(read_case("thesis"))
    assert small.mismatch_floor_pu < 1e-11
