"""The results API's tables (issue 19): sim-time index, a voltage column per bus, device rows by bus; a folder
without a run is named."""

from __future__ import annotations

import pytest

from pvq_nodes.report.results import ResultsError, from_series
from pvq_nodes.report.summary import CommandSample, GridSample, InverterSample, RunSeries
from pvq_nodes.results import load


def series() -> RunSeries:
    run = RunSeries()
    run.grid = [GridSample(t_s=t, converged=True, bus=(1, 3, 5), v_pu=(1.0, 0.99, 0.98 - t / 100),
                           v_substation_pu=1.0, p_substation_mw=5.0, q_substation_mvar=1.0, losses_kw=70.0 + t)
                for t in (0.04, 0.02)]
    run.inverters = {b: [InverterSample(t_s=t, bus=b, p_mw=0.3, q_mvar=0.1 * b, q_cmd_mvar=0.1 * b, s_rating_mva=0.5,
                                        q_available_mvar=0.4, v_pu=0.99, irradiance_w_m2=800.0, control_mode=0)
                         for t in (0.02, 0.04)] for b in (3, 5)}
    run.commands = {5: [CommandSample(t_s=0.25, bus=5, q_mvar=0.2, dispatch_id=1)]}
    return run


def test_tables_are_in_sim_time_and_labelled_by_bus(tmp_path):
    results = from_series(series(), tmp_path, {"result": "ok"})
    assert list(results.voltages_pu.columns) == ["bus 1", "bus 3", "bus 5"]
    assert results.voltages_pu.index.tolist() == [0.02, 0.04]              # sorted by sim time
    assert results.voltages_pu.loc[0.04, "bus 5"] == pytest.approx(0.9796)
    assert results.grid.loc[0.02, "losses_kw"] == pytest.approx(70.02) and "v_pu" not in results.grid
    assert results.inverter(5)["q_mvar"].tolist() == pytest.approx([0.5, 0.5])
    assert "bus" not in results.inverter(5) and results.commands.loc[0.25, "dispatch_id"] == 1
    assert results.meters.empty and results.summary == {"result": "ok"}
    with pytest.raises(KeyError, match=r"no plant at bus 4 in this run \(plant buses: \[3, 5\]\)"):
        results.inverter(4)


def test_a_folder_without_a_run_is_named(tmp_path):
    with pytest.raises(ResultsError, match="no run here"):
        load(tmp_path)
