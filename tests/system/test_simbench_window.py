"""A SimBench grid over a real hour (issue 17), every device on DDS, against pandapower's runpp.

`pvq scenario generate simbench:1-LV-rural1--0-sw` for 10:00-11:00 on 2016-06-21 at one-minute dispatch, run
lock-step. Oracle: pandapower ``runpp`` on the SimBench net itself with its loads and generators set to the
profile row in force at each recorded /grid/state stamp (simbench's ``get_absolute_values``, not pvq's table).

* Qcmd 0 (``dispatch.mode=zero``), the substation at its setpoint: the hour's energy losses equal the oracle's
  over the same samples within 0.1 %, and every sample's voltages within 1e-6 pu.
* OPF: each dispatch replayed in runpp (its inputs, its Q commands) gives the losses the OPF reported and, at
  every bus, the voltage it found (``/dispatcher/status`` ``opf_v_pu``), within 1e-6 pu.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

pp = pytest.importorskip("pandapower")
sb = pytest.importorskip("simbench")

from pvq_nodes.core.scenario import load_scenario  # noqa: E402
from pvq_nodes.core.scenario.from_simbench import PROFILE_STEP_S, SimbenchSpec, write_simbench_scenario  # noqa: E402
from pvq_nodes.report.integrals import energy_kwh  # noqa: E402
from tests.system.helpers import domain_ids, messages, read_summary, run_pvq  # noqa: E402

pytestmark = pytest.mark.ros

CODE = "1-LV-rural1--0-sw"
START_LABEL = "21.06.2016 10:00"
DURATION_S = 3600.0
RUN_TIMEOUT_S = 600
domain_id = domain_ids(201, 32, offset=21)


@pytest.fixture(scope="module")
def window(tmp_path_factory):
    folder = tmp_path_factory.mktemp("simbench")
    path = write_simbench_scenario(SimbenchSpec(CODE, "2016-06-21T10:00", duration_s=DURATION_S), folder / "lv.yaml")
    net = sb.get_simbench_net(CODE)
    absolute = sb.get_absolute_values(net, profiles_instead_of_study_cases=True)
    row0 = list(net.profiles["load"]["time"]).index(START_LABEL)
    return path, net, absolute, row0


def run(path: Path, out: Path, *extra: str):
    done = run_pvq("run", str(path), "--out", str(out), "--domain-id", str(domain_id()), "--no-plots", *extra,
                   timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    return read_summary(out)


def oracle_at(net, absolute, row: int):
    net.load["p_mw"] = absolute[("load", "p_mw")].loc[row].to_numpy()
    net.load["q_mvar"] = absolute[("load", "q_mvar")].loc[row].to_numpy()
    net.sgen["p_mw"] = absolute[("sgen", "p_mw")].loc[row].to_numpy()
    net.sgen["q_mvar"] = 0.0
    pp.runpp(net, calculate_voltage_angles=True, tolerance_mva=1e-10)
    losses_kw = 1e3 * float(net.res_line.pl_mw.sum() + net.res_trafo.pl_mw.sum())
    return losses_kw, {str(net.bus.at[b, "name"]): float(net.res_bus.vm_pu.at[b]) for b in net.bus.index}


def test_an_hour_at_qcmd_0_has_pandapowers_losses(window, tmp_path):
    path, net, absolute, row0 = window
    summary = run(path, tmp_path / "zero", "--set", "dispatch.mode=zero")
    grid = messages(tmp_path / "zero" / "bag", "/grid/state")
    assert len(grid) >= DURATION_S / 60.0
    names = {b.number: b.name for b in load_scenario(path).case.buses}
    t_s, pvq_kw, oracle_kw, cache = [], [], [], {}
    for msg in grid:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        row = row0 + int(math.floor(t / PROFILE_STEP_S + 1e-9))
        if row not in cache:
            cache[row] = oracle_at(net, absolute, min(row, row0 + int(DURATION_S / PROFILE_STEP_S) - 1))
        losses_kw, vm = cache[row]
        t_s.append(t)
        pvq_kw.append(msg.losses_kw)
        oracle_kw.append(losses_kw)
        for bus, v in zip(msg.bus, msg.v_pu):
            if names[bus] in vm:          # auxiliary buses (none on this grid) have no pandapower twin
                assert v == pytest.approx(vm[names[bus]], abs=1e-6), (t, bus)
    assert len(cache) == 4 + (t_s[-1] >= DURATION_S)
    pvq_kwh = energy_kwh(t_s, pvq_kw, 0.0, DURATION_S)
    oracle_kwh = energy_kwh(t_s, oracle_kw, 0.0, DURATION_S)
    assert pvq_kwh == pytest.approx(oracle_kwh, rel=1e-3)
    assert summary["energy_losses_kwh"] == pytest.approx(pvq_kwh, rel=1e-9)
    print(f"losses over the hour: pvq {pvq_kwh:.6f} kWh, pandapower {oracle_kwh:.6f} kWh")


def test_every_opf_dispatch_replays_in_pandapower(window, tmp_path):
    path, net, absolute, row0 = window
    summary = run(path, tmp_path / "opf")
    dispatches = summary["dispatches"]
    assert len(dispatches) == int(DURATION_S / 60.0)
    status = {m.dispatch_id: m for m in messages(tmp_path / "opf" / "bag", "/dispatcher/status")}
    by_name = {str(net.bus.at[b, "name"]): b for b in net.bus.index}
    buses = {b.number: by_name[b.name] for b in load_scenario(path).case.buses}
    for d in dispatches:
        assert d["success"], d
        net.load["p_mw"], net.load["q_mvar"] = 0.0, 0.0
        net.sgen["p_mw"], net.sgen["q_mvar"] = 0.0, 0.0
        for bus, (p_mw, q_mvar) in d["inputs"]["loads"].items():
            first = net.load.index[net.load.bus == buses[int(bus)]][0]
            net.load.loc[first, ["p_mw", "q_mvar"]] = p_mw, q_mvar
        for bus, p_mw in d["inputs"]["pv_p_mw"].items():
            first = net.sgen.index[net.sgen.bus == buses[int(bus)]][0]
            net.sgen.loc[first, ["p_mw", "q_mvar"]] = p_mw, d["q_cmd_mvar"][bus]
        net.ext_grid["vm_pu"] = d["v_substation_pu"]
        pp.runpp(net, calculate_voltage_angles=True, tolerance_mva=1e-10)
        losses_kw = 1e3 * float(net.res_line.pl_mw.sum() + net.res_trafo.pl_mw.sum())
        assert d["objective_losses_kw"] == pytest.approx(losses_kw, abs=1e-6), d["dispatch_id"]
        opf_v = dict(zip(status[d["dispatch_id"]].opf_bus, status[d["dispatch_id"]].opf_v_pu))
        assert sorted(opf_v) == sorted(buses)
        for bus, v in opf_v.items():
            assert v == pytest.approx(float(net.res_bus.vm_pu.at[buses[int(bus)]]), abs=1e-6), (d["dispatch_id"], bus)
