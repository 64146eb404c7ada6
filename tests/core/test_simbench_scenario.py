"""`pvq scenario generate simbench:CODE` (core/scenario/from_simbench.py) and plants given their AC output.

Oracle for the profile table: simbench's own ``get_absolute_values`` (rows 96 d .. of its year, oracles.md 8),
summed per bus here by hand from the net's load and sgen tables.
"""

from __future__ import annotations

import csv
import math

import pytest

sb = pytest.importorskip("simbench")

from pvq_nodes.core.inverter_reduced import ReducedPlant, ReducedPlantParams  # noqa: E402
from pvq_nodes.core.plant import PlantInputError  # noqa: E402
from pvq_nodes.core.scenario import ScenarioError, load_scenario  # noqa: E402
from pvq_nodes.core.scenario.from_simbench import SimbenchError, SimbenchSpec, write_simbench_scenario  # noqa: E402

LV = "1-LV-rural1--0-sw"
JUNE_21_ROW = 172 * 96          # 2016 is a leap year: June 21 is day 172 (0-based)


@pytest.fixture(scope="module")
def lv(tmp_path_factory):
    out = tmp_path_factory.mktemp("sb") / "lv.yaml"
    path = write_simbench_scenario(SimbenchSpec(LV, "2016-06-21T10:00", duration_s=3600.0), out)
    net = sb.get_simbench_net(LV)
    return path, net, sb.get_absolute_values(net, profiles_instead_of_study_cases=True)


def read_table(path):
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {key: [float(r[key]) for r in rows] for key in rows[0]}


def test_the_three_files_and_a_scenario_that_loads(lv):
    path, net, _ = lv
    assert {p.name for p in path.parent.iterdir()} >= {"lv.yaml", "lv.m", "lv_profiles.csv"}
    scenario = load_scenario(path)
    assert scenario.pace.value == "lockstep"
    assert scenario.dispatch.period_s == scenario.telemetry_period_s == scenario.solver_period_s == 60.0
    assert scenario.clock_step_s == 60.0
    assert scenario.processes.mode == "grouped" and scenario.processes.devices_per_process == 100
    assert scenario.v_substation_pu == pytest.approx(float(net.ext_grid.vm_pu.iloc[0]))
    assert len(scenario.plants) == len(set(net.sgen.bus))             # every LV generator here is PV
    assert len(scenario.loads) == len(set(net.load.bus))
    assert all(p.p_mw is not None for p in scenario.plants)


def test_the_table_holds_simbenchs_values_for_the_window(lv):
    """10:00 local (CEST) on June 21 is label row 172 * 96 + 40 (no DST shift in the labels' arithmetic:
    the labels skip 02:00-03:00 on March 27, so the row is the label's)."""
    path, net, absolute = lv
    table = read_table(path.parent / "lv_profiles.csv")
    assert table["t_s"] == [0.0, 900.0, 1800.0, 2700.0]
    labels = list(net.profiles["load"]["time"])
    row0 = labels.index("21.06.2016 10:00")
    scenario = load_scenario(path)
    case = scenario.case
    by_name = {b.name: b.number for b in case.buses}
    for bus_index, rows in net.load.groupby("bus").groups.items():
        number = by_name[net.bus.at[bus_index, "name"]]
        expected = [sum(absolute[("load", "p_mw")].at[row0 + k, i] for i in rows) for k in range(4)]
        assert table[f"load_bus{number}_p_mw"] == pytest.approx(expected, rel=1e-12)
    for bus_index, rows in net.sgen.groupby("bus").groups.items():
        number = by_name[net.bus.at[bus_index, "name"]]
        expected = [sum(absolute[("sgen", "p_mw")].at[row0 + k, i] for i in rows) for k in range(4)]
        assert table[f"plant_bus{number}_p_mw"] == pytest.approx(expected, rel=1e-12)
        plant = next(p for p in scenario.plants if p.bus == number)
        assert plant.p_mw.value(1000.0) == pytest.approx(expected[1], rel=1e-12)   # step-held
        assert plant.s_rating_mva == pytest.approx(float(net.sgen.loc[rows, "sn_mva"].sum()))


def test_a_placement_rule_chooses_the_plants_and_the_rest_stays_fixed(lv, tmp_path):
    path, net, absolute = lv
    every = load_scenario(path)
    pv_buses = [p.bus for p in every.plants]
    fewer = write_simbench_scenario(SimbenchSpec(LV, "2016-06-21T10:00", duration_s=3600.0, plants="count:2"),
                                    tmp_path / "two.yaml")
    two = load_scenario(fewer)
    chosen = [p.bus for p in two.plants]
    assert len(chosen) == 2 and set(chosen) < set(pv_buses)
    assert sorted(two.case.inverter_buses) == chosen
    full, table = read_table(path.parent / "lv_profiles.csv"), read_table(tmp_path / "two_profiles.csv")
    for bus in set(pv_buses) - set(chosen):       # its PV now lowers its meter's net load, row by row
        load_p = full.get(f"load_bus{bus}_p_mw", [0.0] * 4)
        expected = [lp - pv for lp, pv in zip(load_p, full[f"plant_bus{bus}_p_mw"])]
        assert table[f"load_bus{bus}_p_mw"] == pytest.approx(expected, abs=1e-12)
        assert f"plant_bus{bus}_p_mw" not in table
        assert any(ld.bus == bus for ld in two.loads)
    listed = write_simbench_scenario(SimbenchSpec(LV, "2016-06-21T10:00", duration_s=900.0,
                                                  plants=f"list:{pv_buses[0]}"), tmp_path / "one.yaml")
    assert [p.bus for p in load_scenario(listed).plants] == [pv_buses[0]]
    slack = every.case.slack_bus.number
    for rule, words in ((f"list:{slack}", f"bus {slack} is not a PV bus"), ("count:999", "PV buses"),
                        ("bogus", "is not a placement rule")):
        with pytest.raises(SimbenchError, match=words):
            write_simbench_scenario(SimbenchSpec(LV, "2016-06-21T10:00", duration_s=900.0, plants=rule),
                                    tmp_path / "bad.yaml")


def test_an_unknown_code_lists_the_codes(tmp_path):
    with pytest.raises(SimbenchError) as err:
        write_simbench_scenario(SimbenchSpec("1-LV-nowhere--0-sw", "2016-06-21T00:00"), tmp_path / "x.yaml")
    assert "is not a SimBench code" in str(err.value) and "1-MV-rural--0-sw" in str(err.value)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("start, duration_s, words", [
    ("2017-06-21T00:00", 3600.0, "outside the profiles' range 2016-01-01T00:00:00 .. 2017-01-01T00:00:00"),
    ("2016-12-31T12:00", 86400.0, "at most 43200 s from this start"),
    ("2016-03-27T02:30", 3600.0, "daylight saving time skips"),
    ("21 June", 3600.0, "is not an ISO time"),
])
def test_a_window_outside_the_year_gives_the_range(tmp_path, start, duration_s, words):
    with pytest.raises(SimbenchError, match=words):
        write_simbench_scenario(SimbenchSpec(LV, start, duration_s=duration_s), tmp_path / "x.yaml")


def test_a_plant_given_its_ac_output_delivers_it_within_its_rating():
    plant = ReducedPlant(ReducedPlantParams(s_rating_mva=0.1))
    out = plant.step(1.0, irradiance_w_m2=0.0, temperature_c=25.0, v_pcc_pu=1.0, q_cmd_mvar=0.05,
                     p_available_mw=0.06)
    assert out.p_mw == pytest.approx(0.06, rel=1e-12)             # no array losses: P is the AC output
    assert out.q_mvar == pytest.approx(0.05, rel=1e-6)
    assert math.isnan(out.v_dc_v)
    out = plant.step(10.0, irradiance_w_m2=0.0, temperature_c=25.0, v_pcc_pu=1.0, q_cmd_mvar=0.05,
                     p_available_mw=0.2)
    assert out.p_mw == pytest.approx(0.1, rel=1e-9)               # real power first, capped by S
    assert out.q_mvar == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(PlantInputError, match="p_available_mw"):
        plant.step(1.0, irradiance_w_m2=0.0, temperature_c=25.0, v_pcc_pu=1.0, q_cmd_mvar=0.0,
                   p_available_mw=-0.1)


def test_a_plant_without_an_array_model_steps_like_one_given_its_ac_output():
    from pvq_nodes.core.plant import PlantParameterError
    from pvq_nodes.core.plant_factory import make_plant

    params = {"s_rating_mva": 0.1, "p_time_constant_s": 0.2, "q_time_constant_s": 0.2}
    lean, full = make_plant("reduced", ac_only=True, **params), make_plant("reduced", **params)
    assert lean.array is None and full.array is not None
    for dt_s, p_mw, q_mw in ((1.0, 0.06, 0.05), (0.1, 0.09, -0.03), (5.0, 0.2, 0.05)):
        kwargs = {"irradiance_w_m2": math.nan, "temperature_c": math.nan, "v_pcc_pu": 0.98, "q_cmd_mvar": q_mw,
                  "p_available_mw": p_mw}
        assert lean.step(dt_s, **kwargs) == full.step(dt_s, **kwargs)
    with pytest.raises(PlantInputError, match="no array model"):
        lean.step(1.0, irradiance_w_m2=800.0, temperature_c=25.0, v_pcc_pu=1.0, q_cmd_mvar=0.0)
    with pytest.raises(PlantParameterError, match="needs model 'reduced'"):
        make_plant("detailed", ac_only=True)


def _scenario_with_plant(tmp_path, plant: str) -> str:
    path = tmp_path / "s.yaml"
    path.write_text(f"name: s\nnetwork: thesis\nduration_s: 2\nplants:\n  - {plant}\n")
    return str(path)


@pytest.mark.parametrize("plant, words", [
    ("{bus: 3, p_mw: 0.2, irradiance_w_m2: 800}", "give either p_mw or irradiance_w_m2"),
    ("{bus: 3, p_mw: 0.2, model: detailed}", "p_mw needs the reduced model"),
    ("{bus: 3, s_rating_mva: 0.5, p_mw: 0.6}", r"plants\[0\].p_mw: must be <= s_rating_mva = 0.5 MW, got 0.6"),
])
def test_a_plant_p_mw_that_cannot_be_is_refused_naming_the_field(tmp_path, plant, words):
    with pytest.raises(ScenarioError, match=words):
        load_scenario(_scenario_with_plant(tmp_path, plant))


def test_a_plant_p_mw_profile_reads(tmp_path):
    scenario = load_scenario(_scenario_with_plant(tmp_path, "{bus: 3, p_mw: {t_s: [0, 1], value: [0.1, 0.3]}}"))
    assert scenario.plants[0].p_mw.value(0.5) == pytest.approx(0.2)


def test_each_load_expects_its_typical_day(lv):
    """The pseudo-measurement column: the mean of the bus's load at the same quarter-hour over June 7..July 5."""
    path, net, absolute = lv
    table = read_table(path.parent / "lv_profiles.csv")
    scenario = load_scenario(path)
    labels = list(net.profiles["load"]["time"])
    row0 = labels.index("21.06.2016 10:00")
    by_name = {b.name: b.number for b in scenario.case.buses}
    bus_index, rows = next(iter(net.load.groupby("bus").groups.items()))
    number = by_name[net.bus.at[bus_index, "name"]]
    days = [row0 + 96 * d for d in range(-14, 15)]
    expected = sum(absolute[("load", "p_mw")].loc[days, list(rows)].to_numpy().sum(axis=1)) / len(days)
    assert table[f"pseudo_bus{number}_p_mw"][0] == pytest.approx(expected, rel=1e-12)
    load = next(ld for ld in scenario.loads if ld.bus == number)
    assert load.pseudo[0].value(0.0) == pytest.approx(expected, rel=1e-12)
    assert table[f"pseudo_bus{number}_p_mw"] != table[f"load_bus{number}_p_mw"]
