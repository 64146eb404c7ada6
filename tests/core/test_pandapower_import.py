"""pandapower nets as pvq cases (core/casefile/from_pandapower.py), against pandapower's own power flow.

Oracle: pandapower ``runpp`` on the same net. With every PV inverter at its static generator's P and Q 0 (as
pandapower has them), pvq's power flow on the converted case must give the same voltage magnitudes (1e-9 pu) and
losses (1e-9 relative): that checks the transformers (tap, magnetising branch), line charging, merged and open
switches, fixed injections and the substation voltage in one number. SimBench grids are real ones
(``../shared/oracles.md`` items 8-11).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

pp = pytest.importorskip("pandapower")
pn = pytest.importorskip("pandapower.networks")
sb = pytest.importorskip("simbench")

from pvq_nodes.core.casefile import CaseFileError, read_matpower, write_matpower  # noqa: E402
from pvq_nodes.core.casefile.from_pandapower import import_pandapower, is_pv_type  # noqa: E402
from pvq_nodes.core.powerflow import PowerFlowSolver  # noqa: E402

LV = "1-LV-rural1--0-sw"
MV = "1-MV-rural--0-sw"


@pytest.fixture(scope="module")
def nets():
    return {code: sb.get_simbench_net(code) for code in (LV, MV)}


def pandapower_losses_mw(net) -> float:
    pp.runpp(net, calculate_voltage_angles=True, tolerance_mva=1e-10)
    return float(net.res_line.pl_mw.sum() + net.res_trafo.pl_mw.sum())


def assert_same_power_flow(net, case) -> None:
    losses_pp = pandapower_losses_mw(net)
    network = case.network
    result = PowerFlowSolver(network).solve(p_inv_mw={g.bus: g.p_mw for g in network.inverters})
    assert result.losses_mw == pytest.approx(losses_pp, rel=1e-9)
    vm = np.abs(result.v)
    for pd_bus, number in case.bus_number.items():
        assert vm[network.bus_index(number)] == pytest.approx(net.res_bus.vm_pu.at[pd_bus], abs=1e-9), pd_bus
    assert result.p_substation_mw == pytest.approx(float(net.res_ext_grid.p_mw.sum()), abs=1e-9)


@pytest.mark.parametrize("code", [LV, MV])
def test_simbench_grid_gives_pandapowers_power_flow(nets, code):
    net = nets[code]
    case = import_pandapower(net)
    assert_same_power_flow(net, case)
    # the magnetising branch is in: a transformer has shunt conductance pfe_kw (on the 1 MVA base)
    g_total = sum(br.g_pu for br in case.network.branches) * case.network.s_base_mva * 1e3
    assert g_total == pytest.approx(float(net.trafo.pfe_kw.sum()), rel=1e-3)
    assert case.network.slack_bus.v_pu == pytest.approx(float(net.ext_grid.vm_pu.iloc[0]))


def test_a_pandapower_network_gives_pandapowers_power_flow():
    """CIGRE's MV benchmark with PV and wind (pandapower.networks): one substation, two 25 MVA transformers
    (Dyn1, 30 degrees), open loop switches, eight PV plants and a wind turbine."""
    net = pn.create_cigre_network_mv(with_der="pv_wind")
    case = import_pandapower(net)
    assert len(case.network.inverters) == 8 and sum(len(r) for r in case.fixed.values()) == 1
    assert_same_power_flow(net, case)


def test_mv_rural_keeps_its_structure(nets):
    """97 buses, 2 merged by a bus-bus switch, 6 auxiliary buses behind the 6 open line switches; 102
    generators of which the 92 PV ones (90 lv_RES + 2 PV_MV) make inverters at 90 buses."""
    net = nets[MV]
    case = import_pandapower(net)
    assert case.network.n_bus == 97 - 2 + 6
    assert len(net.switch[~net.switch.closed]) == 6
    assert sum(len(rows) for rows in case.pv.values()) == 92
    assert len(case.network.inverters) == len(case.pv) == 90
    assert sum(len(rows) for rows in case.fixed.values()) == 10       # wind, biomass, hydro
    for bus, rows in case.pv.items():
        gen = next(g for g in case.network.inverters if g.bus == bus)
        assert gen.s_rating_mva == pytest.approx(float(net.sgen.loc[list(rows), "sn_mva"].sum()))
    assert any("150" in note for note in case.notes)                  # the YNd5 shift, dropped and said so


def test_tap_position_and_open_line_carry_into_the_case(nets):
    net = copy.deepcopy(nets[MV])
    net.trafo.loc[:, "tap_pos"] = 4                      # +6 % on the HV side (SimBench's taps have no type:
    net.trafo.loc[:, "tap_changer_type"] = "Ratio"       # pandapower 3 ignores them until given one)
    net.switch.loc[net.switch.index[net.switch.et == "l"][10], "closed"] = False
    case = import_pandapower(net)
    assert_same_power_flow(net, case)
    taps = [br.tap_ratio for br in case.network.branches if br.tap_ratio != 1.0]
    assert taps and all(t == pytest.approx(1.06) for t in taps)


def test_matpower_file_reads_back_as_the_same_network(nets, tmp_path):
    case = import_pandapower(nets[MV])
    path = write_matpower(case.network, tmp_path / "mv.m")
    back = read_matpower(path)
    assert back.buses == case.network.buses              # names through mpc.bus_name
    assert back.branches == case.network.branches        # magnetising conductance through mpc.branch_g
    assert back.generators == case.network.generators
    assert "mpc.branch_g" in path.read_text()


def test_json_file_imports_like_the_net(nets, tmp_path):
    path = tmp_path / "lv.json"
    pp.to_json(nets[LV], str(path))
    assert import_pandapower(path).network.buses == import_pandapower(nets[LV]).network.buses


def test_loads_at_one_bus_are_summed_and_fixed_generators_subtracted():
    net = pp.create_empty_network()
    b0, b1 = pp.create_bus(net, 20.0), pp.create_bus(net, 20.0)
    pp.create_ext_grid(net, b0, vm_pu=1.01)
    pp.create_line_from_parameters(net, b0, b1, 1.0, 0.2, 0.3, 10.0, 0.4)
    pp.create_load(net, b1, p_mw=0.5, q_mvar=0.1)
    pp.create_load(net, b1, p_mw=0.25, q_mvar=0.05, scaling=2.0)
    pp.create_sgen(net, b1, p_mw=0.3, type="Wind")
    pp.create_sgen(net, b1, p_mw=0.2, sn_mva=0.4, type="PV")
    case = import_pandapower(net)
    bus = case.network.buses[case.network.bus_index(case.bus_number[b1])]
    assert bus.p_load_mw == pytest.approx(0.5 + 0.5 - 0.3)
    assert bus.q_load_mvar == pytest.approx(0.1 + 0.1)
    [inverter] = case.network.inverters
    assert (inverter.s_rating_mva, inverter.p_mw) == (pytest.approx(0.4), pytest.approx(0.2))
    assert_same_power_flow(net, case)


@pytest.mark.parametrize("make, table", [
    (lambda net, b: pp.create_gen(net, b, p_mw=0.1, vm_pu=1.0), "net.gen"),
    (lambda net, b: pp.create_ext_grid(net, b), "net.ext_grid"),
])
def test_what_pvq_cannot_model_is_refused_naming_the_table(make, table):
    net = pp.create_empty_network()
    b0, b1 = pp.create_bus(net, 20.0), pp.create_bus(net, 20.0)
    pp.create_ext_grid(net, b0)
    pp.create_line_from_parameters(net, b0, b1, 1.0, 0.2, 0.3, 10.0, 0.4)
    make(net, b1)
    with pytest.raises(CaseFileError, match=table.replace(".", r"\.")):
        import_pandapower(net)


def test_a_loop_with_a_net_phase_shift_is_refused():
    net = pp.create_empty_network()
    hv, lv = pp.create_bus(net, 110.0), pp.create_bus(net, 20.0)
    pp.create_ext_grid(net, hv)
    pp.create_transformer(net, hv, lv, "25 MVA 110/20 kV")             # shift 150 degrees
    pp.create_transformer_from_parameters(net, hv, lv, 25.0, 110.0, 20.0, 0.4, 12.0, 14.0, 0.07, shift_degree=0.0)
    with pytest.raises(CaseFileError, match="net phase shift"):
        import_pandapower(net)


def test_a_missing_or_unreadable_file_is_named(tmp_path):
    with pytest.raises(CaseFileError, match="no such file"):
        import_pandapower(tmp_path / "absent.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CaseFileError, match="bad.json: pandapower cannot read it"):
        import_pandapower(bad)


@pytest.mark.parametrize("kind, pv", [("PV_MV", True), ("lv_RES", True), ("pv", True), ("Wind_MV", False),
                                      ("Biomass_MV", False), (None, False), (float("nan"), False)])
def test_pv_types(kind, pv):
    assert is_pv_type(kind) is pv
