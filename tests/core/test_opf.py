"""Tests of the loss-minimising OPF (pvq_nodes.core.opf) against PYPOWER and the thesis' observations.

Oracle: PYPOWER ``runopf`` on the same feeder and parameters (tests/oracles/pypower_case.py), at tolerances of
1e-10. Feeders: the shipped case files (``read_case``), checked against an independent build from the thesis'
tables and pandapower's Baran-Wu copy.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from oracles.pypower_case import case33bw_network, run_opf, thesis_network
from pvq_nodes.core.casefile import read_case
from pvq_nodes.core.network import radial_feeder
from pvq_nodes.core.opf import OpfFailed, OpfInputError, OpfProblem, OpfResult

#: Eight 0.5 MVA inverters spread over case33bw's main feeder and its three laterals.
CASE33_INVERTER_BUSES = (8, 12, 15, 18, 21, 24, 29, 33)
ORACLE_ABS = 1e-6                     # MW / Mvar agreement with PYPOWER required by the brief
#: The losses are very flat in Q (oracles.md pitfall 7) and some optima are degenerate (an inverter within
#: 1e-6 Mvar of its limit with a multiplier of ~1e-5): Q agrees with PYPOWER to 1e-6 only at tol 1e-12.
#: At the default tol of 1e-8 the losses still agree to ~1e-8 MW, Q to ~2e-3 Mvar (see test below).
ORACLE_OPTIONS = {"tol": 1e-12}
NEAR_ZERO_P_MW = 1e-3                 # "irradiance held at practically zero" (thesis 5.3)


# ----- fixtures ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def thesis():
    return read_case("thesis")


@pytest.fixture(scope="module")
def case33():
    return read_case("case33bw").with_inverters({bus: 0.5 for bus in CASE33_INVERTER_BUSES})


@pytest.fixture(scope="module")
def thesis_opf(thesis):
    return OpfProblem(thesis, options=ORACLE_OPTIONS)


@pytest.fixture(scope="module")
def case33_opf(case33):
    return OpfProblem(case33, options=ORACLE_OPTIONS)


def _assert_matches_oracle(network, result: OpfResult, **parameters) -> None:
    oracle = run_opf(network, **parameters)
    assert oracle.success
    assert result.losses_mw == pytest.approx(oracle.losses_mw, abs=ORACLE_ABS)
    for bus, q_mvar in oracle.q_inv_mvar.items():
        assert result.q_inv_mvar[bus] == pytest.approx(q_mvar, abs=ORACLE_ABS), f"Q at bus {bus}"
    assert result.v_substation_pu == pytest.approx(oracle.v_pu[network.slack_bus.number], abs=1e-5)


# ----- the case files agree with the independent builds ---------------------------------------------
def test_shipped_thesis_case_matches_thesis_tables(thesis):
    reference = thesis_network()
    assert [b.number for b in thesis.buses] == [b.number for b in reference.buses]
    for ours, theirs in zip(thesis.buses, reference.buses):
        assert (ours.p_load_mw, ours.q_load_mvar) == pytest.approx((theirs.p_load_mw, theirs.q_load_mvar))
    for ours, theirs in zip(thesis.branches, reference.branches):
        assert (ours.r_pu, ours.x_pu) == pytest.approx((theirs.r_pu, theirs.x_pu), rel=1e-6)
    assert thesis.inverter_buses == [3, 5]
    assert all(g.s_rating_mva == 0.5 for g in thesis.inverters)


def test_shipped_case33bw_matches_pandapower_copy(case33):
    reference = case33bw_network()
    assert case33.n_bus == reference.n_bus == 33
    for ours, theirs in zip(case33.buses, reference.buses):
        assert (ours.p_load_mw, ours.q_load_mvar) == pytest.approx((theirs.p_load_mw, theirs.q_load_mvar))
    ours_z = sorted((br.from_bus, br.to_bus, br.r_pu / case33.s_base_mva, br.x_pu / case33.s_base_mva)
                    for br in case33.branches)
    theirs_z = sorted((br.from_bus, br.to_bus, br.r_pu / reference.s_base_mva, br.x_pu / reference.s_base_mva)
                      for br in reference.branches)
    assert [z[:2] for z in ours_z] == [z[:2] for z in theirs_z]
    assert np.array(ours_z)[:, 2:] == pytest.approx(np.array(theirs_z)[:, 2:], rel=1e-6)


def test_default_tolerance_is_close_to_the_oracle(case33):
    """The shipped default (tol 1e-8) on the near-degenerate base case: losses exact, Q close."""
    result = OpfProblem(case33).solve()
    oracle = run_opf(case33)
    assert result.losses_mw == pytest.approx(oracle.losses_mw, abs=1e-7)
    for bus, q_mvar in oracle.q_inv_mvar.items():
        assert result.q_inv_mvar[bus] == pytest.approx(q_mvar, abs=5e-3)


# ----- oracle comparisons ---------------------------------------------------------------------------
THESIS_STATES = {
    "night, table loads": dict(p_inv_mw={3: 0.0, 5: 0.0}),
    "midday": dict(p_inv_mw={3: 0.2, 5: 0.3}),
    "near rating": dict(p_inv_mw={3: 0.45, 5: 0.49}),
    "uneven": dict(p_inv_mw={3: 0.05, 5: 0.4}, loads={2: (4.0, 1.2), 6: (2.0, 0.8)}),
    "5.3 initial: Bus4/Bus6 3+j1.7": dict(p_inv_mw={3: NEAR_ZERO_P_MW, 5: NEAR_ZERO_P_MW},
                                           loads={4: (3.0, 1.7), 6: (3.0, 1.7)}),
    "5.3 Bus6 3-j1.2 capacitive": dict(p_inv_mw={3: NEAR_ZERO_P_MW, 5: NEAR_ZERO_P_MW},
                                        loads={4: (3.0, 1.7), 6: (3.0, -1.2)}),
    "5.3 Bus4 1+j0": dict(p_inv_mw={3: NEAR_ZERO_P_MW, 5: NEAR_ZERO_P_MW},
                          loads={4: (1.0, 0.0), 6: (3.0, -1.2)}),
    "Bus5 unavailable at 0.2": dict(p_inv_mw={3: 0.3, 5: 0.1}, available={5: False}, q_fixed_mvar={5: 0.2}),
}


@pytest.mark.parametrize("state", list(THESIS_STATES))
def test_thesis_matches_pypower(thesis, thesis_opf, state):
    parameters = THESIS_STATES[state]
    result = thesis_opf.solve(**parameters)
    _assert_matches_oracle(thesis, result, **parameters)


CASE33_STATES = {
    "night": dict(p_inv_mw={bus: 0.0 for bus in CASE33_INVERTER_BUSES}),
    "half": dict(p_inv_mw={bus: 0.25 for bus in CASE33_INVERTER_BUSES}),
    "mixed, heavy load": dict(p_inv_mw=dict(zip(CASE33_INVERTER_BUSES, (0.5, 0.1, 0.45, 0.0, 0.3, 0.2, 0.49, 0.05))),
                              loads={18: (0.3, 0.2), 33: (0.25, 0.15), 30: (0.4, 0.8)}),
    "two unavailable": dict(p_inv_mw={bus: 0.4 for bus in CASE33_INVERTER_BUSES},
                            available={18: False, 33: False}, q_fixed_mvar={18: -0.1}),
}


@pytest.mark.parametrize("state", list(CASE33_STATES))
def test_case33bw_with_eight_inverters_matches_pypower(case33, case33_opf, state):
    parameters = CASE33_STATES[state]
    result = case33_opf.solve(**parameters)
    _assert_matches_oracle(case33, result, **parameters)


def test_branch_rating_binds_and_matches_pypower(thesis):
    # Bus6 capacitive: the optimum sends about 0.96 Mvar back through branch 4 (Bus4-Bus5); a 3.1 MVA rating
    # forces the Bus5 inverter to absorb more.
    parameters = dict(p_inv_mw={3: 0.0, 5: 0.0}, loads={4: (3.0, 1.7), 6: (3.0, -1.2)})
    branches = list(thesis.branches)
    assert (branches[3].from_bus, branches[3].to_bus) == (4, 5)
    branches[3] = dataclasses.replace(branches[3], rate_mva=3.1)
    rated = dataclasses.replace(thesis, branches=tuple(branches))
    unrated = OpfProblem(thesis, options=ORACLE_OPTIONS).solve(**parameters)
    result = OpfProblem(rated, options=ORACLE_OPTIONS).solve(**parameters)

    def flows(res: OpfResult) -> tuple[float, float]:
        i, j = thesis.bus_index(4), thesis.bus_index(5)
        y = 1.0 / (branches[3].r_pu + 1j * branches[3].x_pu)
        s_from = res.v[i] * np.conj((res.v[i] - res.v[j]) * y) * thesis.s_base_mva
        s_to = res.v[j] * np.conj((res.v[j] - res.v[i]) * y) * thesis.s_base_mva
        return abs(s_from), abs(s_to)

    assert max(flows(unrated)) > 3.1 + 0.01                      # the rating really binds
    assert max(flows(result)) <= 3.1 + 1e-7
    assert result.q_inv_mvar[5] < unrated.q_inv_mvar[5] - 0.05
    _assert_matches_oracle(rated, result, **parameters)


def test_substation_q_limit_binds_and_matches_pypower(thesis):
    # Bus4 tripped: the optimum keeps Bus3 well below its limit and draws ~0.85 Mvar from the substation.
    parameters = dict(p_inv_mw={3: 0.0, 5: 0.0}, loads={4: (1.0, 0.0), 6: (3.0, -1.2)})
    generators = (dataclasses.replace(thesis.generators[0], q_max_mvar=0.6),) + thesis.generators[1:]
    limited = dataclasses.replace(thesis, generators=generators)
    free = OpfProblem(thesis, options=ORACLE_OPTIONS).solve(**parameters)
    result = OpfProblem(limited, options=ORACLE_OPTIONS).solve(**parameters)
    assert free.q_substation_mvar > 0.6 + 0.05
    assert result.q_substation_mvar == pytest.approx(0.6, abs=1e-7)
    assert result.q_inv_mvar[3] > free.q_inv_mvar[3] + 0.05
    _assert_matches_oracle(limited, result, **parameters)


def _with_shunts(thesis, b_bus4_mvar: float, g_bus6_mw: float):
    buses = list(thesis.buses)
    buses[3] = dataclasses.replace(buses[3], b_shunt_mvar=b_bus4_mvar)    # a capacitor at Bus4
    buses[5] = dataclasses.replace(buses[5], g_shunt_mw=g_bus6_mw)        # a resistive shunt at Bus6
    return dataclasses.replace(thesis, buses=tuple(buses))


def test_shunts_match_pypower(thesis):
    network = _with_shunts(thesis, 0.6, 0.02)
    parameters = dict(p_inv_mw={3: 0.1, 5: 0.2})
    result = OpfProblem(network, options=ORACLE_OPTIONS).solve(**parameters)
    # The objective counts what the shunt conductance draws, as PYPOWER's generation minus demand does.
    assert result.losses_mw > 0.02 * 0.95 ** 2
    _assert_matches_oracle(network, result, **parameters)


def test_large_shunt_conductance_lowers_the_voltage_as_pandapower_does(thesis):
    """0.2 MW of shunt conductance: the optimum trades branch losses for shunt draw and leaves 1.05 pu.

    PYPOWER's runopf does not converge on this case (PIPS success False), pandapower's runopp does.
    """
    pp = pytest.importorskip("pandapower")
    from oracles.pandapower_net import to_pandapower

    network = _with_shunts(thesis, 0.0, 0.2)
    p_inv = {3: 0.1, 5: 0.2}
    result = OpfProblem(network, options=ORACLE_OPTIONS).solve(p_inv_mw=p_inv)
    net = to_pandapower(network, p_inv_mw=p_inv, controllable=True, ext_grid_controllable=True,
                        slack_cost_per_mw=1e6)
    pp.runopp(net, delta=1e-10, init="flat", calculate_voltage_angles=True)
    losses = float(net.res_ext_grid.p_mw.sum() + net.res_sgen.p_mw.sum() - net.res_load.p_mw.sum())
    assert result.v_substation_pu < 1.0
    assert result.v_substation_pu == pytest.approx(float(net.res_bus.vm_pu.at[1]), abs=1e-6)
    assert result.losses_mw == pytest.approx(losses, abs=1e-7)


# ----- the thesis' observations (section 5.3) --------------------------------------------------------
def test_thesis_variable_load_sequence(thesis):
    """Heavy loads: both inverters at +0.5 Mvar; Bus6 capacitive: Bus5 backs off; Bus4 trips: Bus5 absorbs."""
    opf = OpfProblem(thesis)
    p_inv = {3: NEAR_ZERO_P_MW, 5: NEAR_ZERO_P_MW}
    q_max = math.sqrt(0.5 ** 2 - NEAR_ZERO_P_MW ** 2)

    heavy = opf.solve(p_inv_mw=p_inv, loads={4: (3.0, 1.7), 6: (3.0, 1.7)})
    assert heavy.q_inv_mvar[3] == pytest.approx(q_max, abs=1e-6)
    assert heavy.q_inv_mvar[5] == pytest.approx(q_max, abs=1e-6)

    capacitor = opf.solve(p_inv_mw=p_inv, loads={4: (3.0, 1.7), 6: (3.0, -1.2)})
    assert capacitor.q_inv_mvar[3] == pytest.approx(q_max, abs=1e-6)
    assert capacitor.q_inv_mvar[5] < 0.5 - 0.05

    fuse = opf.solve(p_inv_mw=p_inv, loads={4: (1.0, 0.0), 6: (3.0, -1.2)})
    assert fuse.q_inv_mvar[5] < -0.05
    assert fuse.q_inv_mvar[3] < capacitor.q_inv_mvar[3] - 0.05


def test_inverters_relieve_the_substation_by_about_one_mvar(thesis, thesis_opf):
    """Thesis 5.4: with low irradiance the utility supplies roughly 1 Mvar less than at unity power factor."""
    p_inv = {3: NEAR_ZERO_P_MW, 5: NEAR_ZERO_P_MW}
    with_support = thesis_opf.solve(p_inv_mw=p_inv)
    without = thesis_opf.solve(p_inv_mw=p_inv, available={3: False, 5: False})
    assert without.q_inv_mvar == {3: 0.0, 5: 0.0}
    relief = without.q_substation_mvar - with_support.q_substation_mvar
    assert relief == pytest.approx(1.0, abs=0.05)
    assert with_support.losses_mw < without.losses_mw


def test_opf_losses_not_above_unity_power_factor_power_flow(thesis, case33):
    powerflow = pytest.importorskip("pvq_nodes.core.powerflow")
    for network, p_inv in ((thesis, {3: 0.1, 5: 0.2}), (case33, {bus: 0.2 for bus in CASE33_INVERTER_BUSES})):
        v_slack = network.slack_bus.v_max_pu
        pf = powerflow.PowerFlowSolver(network).solve(p_inv_mw=p_inv, v_slack_pu=v_slack)
        v_mag = np.abs(pf.v)
        low = np.array([b.v_min_pu for b in network.buses])
        assert (v_mag >= low).all(), "the Q = 0 power flow must be a feasible OPF point for the comparison"
        result = OpfProblem(network).solve(p_inv_mw=p_inv)
        assert result.losses_mw <= pf.losses_mw + 1e-9
        assert result.losses_mw < 0.99 * pf.losses_mw          # reactive support does reduce the losses


# ----- constraints hold -----------------------------------------------------------------------------
@pytest.mark.parametrize("fraction", [0.999, 1 - 1e-6, 1 - 1e-9, 1.0])
def test_capability_never_violated_near_rating(thesis, thesis_opf, fraction):
    p_mw = 0.5 * fraction
    for loads in ({}, {4: (1.0, 0.0), 6: (3.0, -1.2)}):          # supplying and absorbing
        result = thesis_opf.solve(p_inv_mw={3: p_mw, 5: p_mw}, loads=loads)
        for bus in (3, 5):
            q = result.q_inv_mvar[bus]
            assert p_mw ** 2 + q ** 2 <= 0.5 ** 2 + 1e-12, f"bus {bus}: P={p_mw}, Q={q}"
    if fraction == 1.0:
        assert result.q_inv_mvar == {3: 0.0, 5: 0.0}


def test_solution_satisfies_network_equations_and_bounds(case33, case33_opf):
    """Check the result with the network's own Ybus, independently of the OPF's branch-flow expressions."""
    p_inv = dict(zip(CASE33_INVERTER_BUSES, (0.5, 0.1, 0.45, 0.0, 0.3, 0.2, 0.49, 0.05)))
    result = case33_opf.solve(p_inv_mw=p_inv)
    base = case33.s_base_mva
    s_calc = result.v * np.conj(case33.ybus() @ result.v) * base       # MVA injected at every bus
    s_spec = -(case33.p_load_mw() + 1j * case33.q_load_mvar())
    for bus in CASE33_INVERTER_BUSES:
        s_spec[case33.bus_index(bus)] += p_inv[bus] + 1j * result.q_inv_mvar[bus]
    s_spec[case33.slack_index] += result.p_substation_mw + 1j * result.q_substation_mvar
    assert np.max(np.abs(s_calc - s_spec)) < 1e-7
    losses = result.p_substation_mw + sum(p_inv.values()) - case33.p_load_mw().sum()
    assert result.losses_mw == pytest.approx(losses, abs=1e-9)
    for bus in case33.buses:
        assert bus.v_min_pu <= result.v_pu[bus.number] <= bus.v_max_pu
        assert abs(result.v[case33.bus_index(bus.number)]) == pytest.approx(result.v_pu[bus.number])
    assert result.angle_deg[case33.slack_bus.number] == 0.0
    assert all(abs(a) <= 50.0 for a in result.angle_deg.values())
    assert result.p_inv_mw == p_inv


def test_unavailable_inverter_keeps_fixed_q(case33, case33_opf):
    # 0.45 MW with 0.4 Mvar is beyond 0.5 MVA: an unavailable inverter holds what it holds.
    result = case33_opf.solve(p_inv_mw={bus: 0.45 for bus in CASE33_INVERTER_BUSES},
                              available={12: False, 24: False}, q_fixed_mvar={12: 0.4})
    assert result.q_inv_mvar[12] == 0.4
    assert result.q_inv_mvar[24] == 0.0
    q_circle = math.sqrt(0.5 ** 2 - 0.45 ** 2)
    for bus in set(CASE33_INVERTER_BUSES) - {12, 24}:
        assert abs(result.q_inv_mvar[bus]) <= q_circle + 1e-12


def test_result_is_frozen_and_complete(thesis_opf):
    result = thesis_opf.solve()
    assert result.success and result.status == "Solve_Succeeded"
    assert result.iterations > 0 and result.solve_ms > 0
    assert thesis_opf.build_ms > 0
    assert set(result.q_inv_mvar) == {3, 5}
    assert result.v.dtype == complex and result.v.shape == (6,)
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.losses_mw = 0.0  # type: ignore[misc]


# ----- warm start and failure handling ----------------------------------------------------------------
def test_warm_start_uses_fewer_iterations(case33):
    state_a = dict(p_inv_mw={bus: 0.2 for bus in CASE33_INVERTER_BUSES})
    state_b = dict(p_inv_mw={bus: 0.22 for bus in CASE33_INVERTER_BUSES}, loads={18: (0.1, 0.05)})
    warm_opf = OpfProblem(case33)
    first = warm_opf.solve(**state_a)
    assert not first.warm_started
    warm = warm_opf.solve(**state_b)
    cold = OpfProblem(case33).solve(**state_b)
    assert warm.warm_started and not cold.warm_started
    assert warm.iterations < cold.iterations
    tight = OpfProblem(case33, options=ORACLE_OPTIONS).solve(**state_b)
    for result in (warm, cold):
        assert result.losses_mw == pytest.approx(tight.losses_mw, abs=1e-7)
        for bus in CASE33_INVERTER_BUSES:           # losses are flat in Q: agreement to 1e-4 Mvar
            assert result.q_inv_mvar[bus] == pytest.approx(tight.q_inv_mvar[bus], abs=1e-4)


def test_infeasible_loads_raise_opf_failed_and_keep_last_good_solution(thesis):
    opf = OpfProblem(thesis)
    good = opf.solve(p_inv_mw={3: 0.1, 5: 0.1})
    with pytest.raises(OpfFailed) as failure:
        opf.solve(p_inv_mw={3: 0.1, 5: 0.1}, loads={2: (60.0, 30.0), 4: (40.0, 20.0), 6: (40.0, 20.0)})
    assert failure.value.status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level", "")
    assert isinstance(failure.value.iterations, int)
    assert isinstance(failure.value, RuntimeError)
    again = opf.solve(p_inv_mw={3: 0.1, 5: 0.1})
    assert again.warm_started
    assert again.iterations <= 3                                # started from the last good solution
    assert again.losses_mw == pytest.approx(good.losses_mw, abs=1e-9)


def test_substation_voltage_band_too_narrow_is_infeasible(thesis):
    buses = tuple(dataclasses.replace(b, v_min_pu=0.999, v_max_pu=1.0) for b in thesis.buses)
    with pytest.raises(OpfFailed) as failure:
        OpfProblem(dataclasses.replace(thesis, buses=buses)).solve()
    assert failure.value.status


# ----- bad input --------------------------------------------------------------------------------------
def test_measured_p_above_rating_is_rejected_naming_the_bus(thesis_opf):
    with pytest.raises(ValueError, match="bus 5"):
        thesis_opf.solve(p_inv_mw={3: 0.2, 5: 0.51})
    with pytest.raises(OpfInputError, match="bus 3"):
        thesis_opf.solve(p_inv_mw={3: -0.6})


@pytest.mark.parametrize("kwargs, message", [
    (dict(p_inv_mw={4: 0.1}), "bus 4 has no inverter"),
    (dict(p_inv_mw={3: float("nan")}), r"p_inv_mw\[3\]"),
    (dict(p_inv_mw={3: "lots"}), r"p_inv_mw\[3\]"),
    (dict(loads={7: (1.0, 0.0)}), "no bus 7"),
    (dict(loads={4: (1.0,)}), r"loads\[4\]"),
    (dict(loads={4: (1.0, float("inf"))}), r"loads\[4\]"),
    (dict(available={2: False}), "bus 2 has no inverter"),
    (dict(available={3: False}, q_fixed_mvar={3: float("nan")}), r"q_fixed_mvar\[3\]"),
])
def test_bad_solve_input_is_rejected(thesis_opf, kwargs, message):
    with pytest.raises(OpfInputError, match=message):
        thesis_opf.solve(**kwargs)


def test_bad_options_are_rejected(thesis):
    with pytest.raises(OpfInputError, match="no_such_option"):
        OpfProblem(thesis, options={"no_such_option": 1})
    with pytest.raises(OpfInputError, match="symbolic"):
        OpfProblem(thesis, options={"symbolic": "CX"})
    with pytest.raises(OpfInputError, match="linear_solver"):
        OpfProblem(thesis, options={"linear_solver": "not-a-solver"})


def test_unavailable_linear_solver_fails_with_invalid_option(thesis):
    """A valid IPOPT setting whose library is missing (HSL MA57 here) only shows when solving."""
    opf = OpfProblem(thesis, options={"linear_solver": "ma57"})
    try:
        opf.solve()
    except OpfFailed as failure:
        assert failure.status == "Invalid_Option"
        assert "rejected an option" in str(failure)
    else:
        pytest.skip("HSL MA57 is installed on this machine")


# ----- formulation variants and sizes ---------------------------------------------------------------
@pytest.mark.parametrize("options", [{"symbolic": "MX"}, {"symbolic": "MX", "expand": True},
                                     {"warm_start": "primal"}, {"warm_start": "none"}])
def test_formulation_variants_agree(thesis, options):
    parameters = THESIS_STATES["midday"]
    reference = OpfProblem(thesis).solve(**parameters)
    opf = OpfProblem(thesis, options=options)
    for _ in range(2):
        result = opf.solve(**parameters)
        assert result.losses_mw == pytest.approx(reference.losses_mw, abs=1e-9)


def test_radial_feeder_of_1000_buses_is_feasible_in_band():
    network = radial_feeder(1000)
    result = OpfProblem(network).solve(p_inv_mw={g.bus: 0.5 * g.s_rating_mva for g in network.inverters})
    assert all(0.95 - 1e-9 <= v <= 1.05 + 1e-9 for v in result.v_pu.values())
    assert result.losses_mw > 0


def test_casadi_blas_is_limited_to_one_thread(thesis):
    import ctypes
    from pathlib import Path

    import casadi

    OpfProblem(thesis)
    library = ctypes.CDLL(str(Path(casadi.__file__).with_name("libcasadi-tp-openblas.so.0")))
    assert library.openblas_get_num_threads() == 1
    with pytest.raises(OpfInputError, match="blas_threads"):
        OpfProblem(thesis, options={"blas_threads": -1})


def test_objective_scale_keeps_large_feeders_accurate():
    """On a large feeder with small inverters the losses are very flat in Q; the automatic objective scale
    keeps warm solves within 1e-8 MW of a tight (tol 1e-12) solution, where scale 1 is 1e-7 off."""
    network = radial_feeder(1000)
    rng = np.random.default_rng(5)
    states = [dict(p_inv_mw={g.bus: float(rng.uniform(0.3, 0.7)) * g.s_rating_mva for g in network.inverters})
              for _ in range(3)]
    tight = OpfProblem(network, options={"tol": 1e-12, "mu_min": 1e-13, "max_iter": 500})
    reference = [tight.solve(**state).losses_mw for state in states]
    auto = OpfProblem(network)
    fixed = OpfProblem(network, options={"objective_scale": 1.0})
    auto.solve(**states[0])
    fixed.solve(**states[0])
    for state, losses in zip(states[1:], reference[1:]):
        assert auto.solve(**state).losses_mw == pytest.approx(losses, abs=1e-8)
        assert abs(fixed.solve(**state).losses_mw - losses) > 2e-8
    with pytest.raises(OpfInputError, match="objective_scale"):
        OpfProblem(network, options={"objective_scale": 0.0})
