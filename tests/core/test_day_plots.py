"""Study figures (report/day_plots.py): the grid as a whole for runs of many devices."""

from __future__ import annotations

import math

import pytest

from pvq_nodes.core.network import radial_feeder
from pvq_nodes.report.day_plots import MAX_DEVICE_FIGURES, feeder_depth, is_study, plot_study, profile_states
from pvq_nodes.report.summary import GridSample, InverterSample, MeterSample, RunSeries

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def study_series(n_plants: int, n_meters: int, hours: float = 3.0) -> RunSeries:
    series = RunSeries()
    times = [600.0 * k for k in range(int(hours * 6) + 1)]
    buses = tuple(range(1, 21))
    for t in times:
        v = tuple(1.0 - 0.002 * b * (1 + math.sin(t / 3600.0)) for b in buses)
        series.grid.append(GridSample(t, True, buses, v, 1.0, 1.0, 0.2, 10.0 + t / 3600.0))
    for b in range(2, 2 + n_plants):
        series.inverters[b] = [InverterSample(t, b, 0.3, 0.1 * math.cos(t / 3600.0), 0.1, 0.5, 0.4, 1.0, math.nan, 1)
                               for t in times]
    for b in range(2, 2 + n_meters):
        series.meters[b] = [MeterSample(t, b, 0.1, 0.05, 1.0) for t in times]
    return series


def test_many_devices_make_a_study():
    assert not is_study(study_series(2, 3))
    assert not is_study(study_series(MAX_DEVICE_FIGURES - 5, 5))
    assert is_study(study_series(MAX_DEVICE_FIGURES - 5, 6))


def test_feeder_depth_counts_branches_from_the_substation():
    net = radial_feeder(30, seed=3)
    depth = feeder_depth(net)
    assert depth[net.slack_bus.number] == 0
    assert set(depth) == set(net.bus_numbers)
    for br in net.branches:                    # radial: the two ends of every branch are one level apart
        assert abs(depth[br.from_bus] - depth[br.to_bus]) == 1


def test_plot_study_writes_the_five_figures(tmp_path):
    paths = plot_study(study_series(10, 10), radial_feeder(20, seed=1), tmp_path, title="t", duration_s=10800.0)
    assert [p.name for p in paths] == ["losses.png", "voltage_envelope.png", "utility_pq.png", "plant_q_heatmap.png",
                                       "voltage_profile.png"]
    for path in paths:
        assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 5000


def test_plot_study_without_grid_states_writes_nothing(tmp_path):
    assert plot_study(RunSeries(), radial_feeder(5), tmp_path) == []


@pytest.mark.parametrize("q_available", [0.0, 1e-15])
def test_a_plant_without_headroom_shows_zero_not_a_division_by_zero(tmp_path, q_available):
    series = study_series(13, 0)
    series.inverters[2] = [InverterSample(s.t_s, 2, 0.5, 0.0, 0.0, 0.5, q_available, 1.0, math.nan, 1)
                           for s in series.inverters[2]]
    assert (tmp_path / "plant_q_heatmap.png") in plot_study(series, radial_feeder(20, seed=1), tmp_path)


def test_the_voltage_profile_shows_the_times_asked_for():
    grid = study_series(2, 2).grid                        # samples every 600 s over 3 h
    picks = profile_states(grid, (0.0, 4000.0, 99999.0), 3600.0)
    assert [s.t_s for s in picks.values()] == [0.0, 3600.0, 10800.0]      # the state in force at each
    assert list(picks) == ["at 0 h", "at 1.111 h", "at 27.78 h"]
    default = profile_states(grid)
    assert default["lowest voltage"] is min(grid, key=lambda s: min(s.v_pu))
    assert default["middle of the run"] is grid[len(grid) // 2]


def test_a_scenario_chooses_the_profile_times(tmp_path):
    from pvq_nodes.core.scenario import ScenarioError, load_scenario

    assert load_scenario("variable_load").profile_at_s == ()
    s = load_scenario("variable_load", overrides={"report.profile_at_s": [0.5, 1.5]})
    assert s.profile_at_s == (0.5, 1.5)
    for value, field, words in (([3.0], "report.profile_at_s[0]", "must be <= 2"),
                                ("noon", "report.profile_at_s", "must be a list of sim times"),
                                (["x"], "report.profile_at_s[0]", "must be a number")):
        with pytest.raises(ScenarioError, match=words) as info:
            load_scenario("variable_load", overrides={"report.profile_at_s": value})
        assert info.value.field == field
