"""Profiles from table files (issue 17): CSV columns as profiles, step-held or linear, in scenarios."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pvq_nodes.core.profile_table import STEP_EDGE_S, TableError, TableSpec, table_profile
from pvq_nodes.core.scenario import ScenarioError, load_scenario
from pvq_nodes.launch.node_params import node_parameters

LOADS_CSV = "t_s,p4_mw,q4_mvar,ghi\n0,3.0,1.7,100\n900,2.0,1.0,400\n1800,2.5,0.5,800\n"


def _csv(tmp_path: Path, text: str = LOADS_CSV, name: str = "loads.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_column_linear_and_step_held(tmp_path: Path):
    path = _csv(tmp_path)
    linear = table_profile(TableSpec(path), "p4_mw")
    assert linear.value(450.0) == pytest.approx(2.5) and linear.value(5000.0) == 2.5
    step = table_profile(TableSpec(path, hold="step", scale=2.0), "p4_mw")
    assert step.value(0.0) == 6.0 and step.value(899.0) == 6.0 and step.value(900.0) == 4.0
    assert step.value(900.0 - STEP_EDGE_S) == pytest.approx(6.0) and step.value(1799.9) == 4.0


def test_iso_times_count_from_start_or_the_first_row(tmp_path: Path):
    path = _csv(tmp_path, "time,p\n2016-06-01T00:00:00,1\n2016-06-01T00:15:00,2\n2016-06-01T00:30:00,3\n")
    first = table_profile(TableSpec(path, time_column="time"), "p")
    assert first.t_s == (0.0, 900.0, 1800.0)
    later = table_profile(TableSpec(path, time_column="time", start="2016-06-01T00:15:00"), "p")
    assert later.t_s == (-900.0, 0.0, 900.0) and later.value(0.0) == 2.0


@pytest.mark.parametrize("text, column, message", [
    (LOADS_CSV, "nope", "no column 'nope' (columns: t_s, p4_mw, q4_mvar, ghi)"),
    ("t_s,p\n0,1\n10,x\n", "p", "row 3, column 'p': 'x' is not a number"),
    ("t_s,p\n0,1\n0,2\n", "p", "row 3, column 't_s': time 0 s does not come after"),
    ("t_s,p\n0,inf\n", "p", "row 2, column 'p': 'inf' is not a finite number"),
    ("t_s,p\n", "p", "needs a header row and at least one row"),
])
def test_bad_tables_name_the_file_row_and_column(tmp_path: Path, text, column, message):
    path = _csv(tmp_path, text)
    with pytest.raises(TableError) as info:
        table_profile(TableSpec(path), column)
    assert str(path) in str(info.value) and message in str(info.value), str(info.value)
    with pytest.raises(TableError, match="cannot read the Parquet table"):
        table_profile(TableSpec(_csv(tmp_path, text, "loads.parquet")), column)       # CSV text, Parquet name
    with pytest.raises(TableError, match=r"CSV files \(.csv, with a header row\) or Parquet files"):
        table_profile(TableSpec(_csv(tmp_path, text, "loads.xlsx")), column)
    with pytest.raises(TableError, match="cannot read the table"):
        table_profile(TableSpec(tmp_path / "missing.csv"), column)


def test_a_parquet_table_gives_what_the_same_csv_gives(tmp_path: Path):
    import datetime as dt

    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    csv_path = _csv(tmp_path)
    seconds = tmp_path / "loads.parquet"
    pq.write_table(pa.table({"t_s": [0, 900, 1800], "p4_mw": [3.0, 2.0, 2.5], "q4_mvar": [1.7, 1.0, 0.5]}), seconds)
    for hold in ("linear", "step"):
        assert table_profile(TableSpec(seconds, hold=hold), "p4_mw") == table_profile(TableSpec(csv_path, hold=hold),
                                                                                      "p4_mw")
    start = dt.datetime(2016, 6, 1, 12, 0, tzinfo=dt.timezone.utc)
    stamped = tmp_path / "stamped.parquet"
    pq.write_table(pa.table({"time": [start + dt.timedelta(minutes=15 * k) for k in range(3)],
                             "p": [1.0, None, 3.0]}), stamped)
    with pytest.raises(TableError, match=r"row 3, column 'p': '' is not a number"):
        table_profile(TableSpec(stamped, time_column="time"), "p")
    pq.write_table(pa.table({"time": [start.replace(tzinfo=None) + dt.timedelta(minutes=15 * k) for k in range(3)],
                             "p": [1.0, 2.0, 3.0]}), stamped)
    profile = table_profile(TableSpec(stamped, time_column="time", start="2016-06-01T12:15:00Z"), "p")
    assert profile.t_s == (-900.0, 0.0, 900.0) and profile.value(0.0) == 2.0        # naive stamps are UTC


def _scenario(tmp_path: Path, **changes) -> Path:
    base = yaml.safe_load((Path(load_scenario("variable_load").source)).read_text())
    base.update(changes)
    path = tmp_path / "day.yaml"
    path.write_text(yaml.safe_dump(base, sort_keys=False))
    return path


def test_a_scenario_takes_loads_and_irradiance_from_a_table(tmp_path: Path):
    _csv(tmp_path)
    path = _scenario(tmp_path, duration_s=1800.0, pace="lockstep",
                     loads=[{"bus": 2}, {"bus": 4, "profile": {"file": "loads.csv", "p_column": "p4_mw",
                                                               "q_column": "q4_mvar", "hold": "step"}},
                            {"bus": 6, "profile": {"t_s": [0, 60], "p_mw": [1.0, 2.0], "q_mvar": [0.5, 0.5]}}],
                     plants=[{"bus": 3, "irradiance_w_m2": {"file": "loads.csv", "column": "ghi"}},
                             {"bus": 5, "irradiance_w_m2": 500}])
    scenario = load_scenario(path)
    bus4 = next(ld for ld in scenario.loads if ld.bus == 4)
    assert bus4.p_profile.value(1000.0) == 2.0 and bus4.q_profile.value(0.0) == 1.7 and bus4.initial_p_mw == 3.0
    assert scenario.plants[0].irradiance_w_m2.value(450.0) == pytest.approx(250.0)
    params = node_parameters(scenario)
    meter = params["meter_bus4"]["ros__parameters"]
    assert meter["profile_p_mw"][:2] == [3.0, 3.0] and meter["profile_p_t_s"][1] == pytest.approx(900 - 1e-6)
    assert params["meter_bus6"]["ros__parameters"]["profile_p_mw"] == [1.0, 2.0]
    assert "profile_p_mw" not in params["meter_bus2"]["ros__parameters"]


@pytest.mark.parametrize("load, field, text", [
    ({"bus": 4, "profile": {"file": "loads.csv", "p_column": "p4_mw"}}, "loads[0].profile", "missing key 'q_column'"),
    ({"bus": 4, "profile": {"file": "loads.csv", "p_column": "p4_mw", "q_column": "zz"}}, "loads[0].profile",
     "no column 'zz'"),
    ({"bus": 4, "profile": {"file": "loads.csv", "p_column": "p4_mw", "q_column": "q4_mvar", "hold": "cubic"}},
     "loads[0].profile", "hold must be one of linear, step"),
    ({"bus": 4, "branches": [{"breaker": "B", "p_mw": 1, "q_mvar": 0, "closed": True}],
      "profile": {"t_s": [0], "p_mw": [1], "q_mvar": [0]}}, "loads[0].profile", "has breakers"),
    ({"bus": 4, "profile": {"t_s": [0, 1], "p_mw": [1], "q_mvar": [0, 0]}}, "loads[0].profile.p_mw", "same length"),
])
def test_bad_profiles_name_the_field(tmp_path: Path, load, field, text):
    _csv(tmp_path)
    with pytest.raises(ScenarioError) as info:
        load_scenario(_scenario(tmp_path, loads=[load]))
    assert field in str(info.value) and text in str(info.value), str(info.value)
