"""What a run's figures mark (issue 19): the scenario's breaker operations (grouped by time), the dispatches of
the bag, the link faults' windows and the case's voltage band; the figures are drawn with them."""

from __future__ import annotations

from pvq_nodes.core.scenario import load_fault_preset, load_scenario
from pvq_nodes.launch.execution import run_marks
from pvq_nodes.report.plots import RunMarks, plot_run
from pvq_nodes.report.summary import CommandSample, GridSample, MeterSample, RunSeries


def test_breakers_dispatches_faults_and_the_band_are_marked():
    scenario = load_scenario("variable_load", overrides={"faults": load_fault_preset("bus5_outage")})
    series = RunSeries()
    series.commands = {3: [CommandSample(t_s=t, bus=3, q_mvar=0.1, dispatch_id=k) for k, t in enumerate((0.25, 0.5))],
                       5: [CommandSample(t_s=0.25, bus=5, q_mvar=0.1, dispatch_id=0)]}
    marks = run_marks(scenario, series)
    assert marks.breaker_events == ((0.6, "BRK6a open, BRK6b close"), (1.1, "BRK4a open, BRK4b close"))
    assert marks.dispatch_s == (0.25, 0.5)
    assert marks.fault_windows == ((0.6, 1.4, "inverter/bus5 cut"),)
    assert marks.v_band_pu == (0.95, 1.05)
    lossy = run_marks(load_scenario("variable_load", overrides={"faults": load_fault_preset("loss30")}), series)
    assert len(lossy.fault_windows) == 1 and lossy.fault_windows[0][2].endswith("links 30 % lost")


def test_the_run_figures_take_the_marks(tmp_path):
    series = RunSeries()
    series.grid = [GridSample(t_s=t, converged=True, bus=(1, 2), v_pu=(1.0, 0.97 + t / 100), v_substation_pu=1.0,
                              p_substation_mw=1.0, q_substation_mvar=0.2, losses_kw=10.0) for t in (0.0, 1.0, 2.0)]
    series.meters = {2: [MeterSample(t_s=t, bus=2, p_mw=1.0 + (t > 1.1), q_mvar=0.3, v_pu=0.98) for t in (0, 1, 2)]}
    marks = RunMarks(breaker_events=((1.1, "BRK4a open"),), dispatch_s=(0.25, 0.5), fault_windows=((0.6, 1.4, "cut"),),
                     v_band_pu=(0.95, 1.05))
    written = plot_run(series, tmp_path, duration_s=2.0, marks=marks)
    assert sorted(p.name for p in written) == ["bus_voltages.png", "load_bus2.png", "utility_q.png"]
    assert all(p.stat().st_size > 10_000 for p in written)
