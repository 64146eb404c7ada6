"""Real weather for the plants (issue 17): a TMY3 day through pvlib's solar geometry into plant profiles."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from pvq_nodes.cli import CliError
from pvq_nodes.cli.run_cmd import weather_override
from pvq_nodes.core.scenario import ScenarioError, load_scenario
from pvq_nodes.core.weather import WeatherError, resolve_tmy, tmy_day

GREENSBORO = "723170TYA.CSV"


def _raw_day(path: Path, mm_dd: str) -> list[dict[str, str]]:
    """The file's own rows of that day, read without pvlib (header on the second line)."""
    with open(path, newline="") as f:
        next(f)
        rows = list(csv.DictReader(f))
    month, day = mm_dd.split("-")
    return [r for r in rows if r["Date (MM/DD/YYYY)"].startswith(f"{month}/{day}/")]


def test_a_summer_day_in_greensboro():
    path = resolve_tmy(GREENSBORO)
    day = tmy_day(path, "06-21")
    poa, cell = day.irradiance_w_m2, day.temperature_c
    assert len(poa.t_s) == 24 and poa.t_s[0] == 1800.0 and poa.t_s[-1] == 23.5 * 3600
    assert all(v == 0.0 for t, v in zip(poa.t_s, poa.values) if t < 4 * 3600 or t > 21 * 3600)   # night
    assert 500.0 < poa.maximum < 1100.0
    raw = _raw_day(path, "06-21")
    assert len(raw) == 24
    air = [float(r["Dry-bulb (C)"]) for r in raw]
    noon = 12
    assert cell.values[noon] > air[noon] + 10.0                   # a sunny module runs well above the air
    assert cell.values[0] == pytest.approx(air[0], abs=0.5)       # at night it sits at the air's temperature
    # a horizontal plane gets about the file's global horizontal irradiance (the closure GHI = DNI cos z + DHI
    # holds only roughly in measured data)
    flat = tmy_day(path, "06-21", tilt_deg=0.0)
    ghi = [float(r["GHI (W/m^2)"]) for r in raw]
    assert sum(flat.irradiance_w_m2.values) == pytest.approx(sum(ghi), rel=0.1)
    assert "GREENSBORO" in day.site and "06-21" in day.site


def test_from_hour_moves_t0_and_bad_days_are_named():
    path = resolve_tmy(GREENSBORO)
    assert tmy_day(path, "06-21", from_hour=12.0).irradiance_w_m2.value(0.0) == pytest.approx(
        tmy_day(path, "06-21").irradiance_w_m2.value(12 * 3600.0))
    for day, text in (("02-30", "has 0 hours"), ("6/21", "must be MM-DD")):
        with pytest.raises(WeatherError, match=text):
            tmy_day(path, day)
    with pytest.raises(WeatherError, match="not found.*723170TYA.CSV"):
        resolve_tmy("nope.csv")


def test_a_scenario_s_weather_replaces_every_plant_s_inputs():
    scenario = load_scenario("variable_load", overrides={"weather": {"tmy": GREENSBORO, "day": "06-21",
                                                                     "from_hour": 12}})
    day = tmy_day(resolve_tmy(GREENSBORO), "06-21", from_hour=12)
    assert all(p.irradiance_w_m2 == day.irradiance_w_m2 and p.temperature_c == day.temperature_c
               for p in scenario.plants)
    assert scenario.weather.startswith(GREENSBORO)
    with pytest.raises(ScenarioError, match="weather: .*must be within \\[0, 90\\]"):
        load_scenario("variable_load", overrides={"weather": {"tmy": GREENSBORO, "tilt_deg": 95}})


def test_the_command_line_form():
    assert weather_override("tmy:723170TYA.CSV") == {"tmy": "723170TYA.CSV"}
    assert weather_override("tmy:x.csv:06-21:10.5") == {"tmy": "x.csv", "day": "06-21", "from_hour": 10.5}
    for bad in ("csv:x.csv", "tmy:", "tmy:x.csv:06-21:noon", "tmy:x:1:2:3"):
        with pytest.raises(CliError):
            weather_override(bad)
