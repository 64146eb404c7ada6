"""``pvq experiment observability`` without running (issue 20): the variants, the metering levels, the estimation
error of an estimate against the physics, and the table."""

from __future__ import annotations

from types import SimpleNamespace as NS

import pytest

from pvq_nodes.launch.experiment import ExperimentError
from pvq_nodes.launch.observability_experiment import format_observability, metered_buses, plan_observability
from pvq_nodes.report.estimation_metrics import estimation_metrics


def test_perfect_then_telemetry_and_estimator_per_level_and_holding_under_faults():
    variants = plan_observability("variable_load", "substation,50", "meter_outage")
    keys = [v.key for v in variants]
    assert keys == ["perfect__none", "telemetry_0__none", "se_0__none", "telemetry_50__none", "se_50__none",
                    "perfect__meter_outage", "telemetry_0__meter_outage", "se_0__meter_outage",
                    "telemetry_50__meter_outage", "se_50__meter_outage", "se_hold_50__meter_outage"]
    by_key = {v.key: v.scenario for v in variants}
    assert by_key["perfect__none"].dispatch.monitored_loads == (2, 4, 6)
    assert not by_key["perfect__none"].estimation.enabled
    assert by_key["se_0__none"].dispatch.monitored_loads == () and by_key["se_0__none"].estimation.enabled
    assert by_key["se_50__none"].dispatch.monitored_loads == (2, 6)
    assert by_key["se_hold_50__meter_outage"].estimation.lost_meter == "hold"
    assert by_key["se_50__meter_outage"].link_faults.links and all(s.lockstep for s in by_key.values())


@pytest.mark.parametrize("levels, faults, words", [
    ("0,120", "", "'120' is not a share"), ("ten", "", "'ten' is not a share"), ("0,0", "", "names one twice"),
    ("0", "nowhere", "not a shipped fault preset"),
])
def test_bad_choices_are_refused_before_anything_runs(levels, faults, words):
    with pytest.raises(ExperimentError, match=words):
        plan_observability("variable_load", levels, faults)


def test_metered_buses_are_spread_evenly():
    meters = list(range(1, 11))
    assert metered_buses(meters, 0) == [] and metered_buses(meters, 100) == meters
    assert metered_buses(meters, 20) == [1, 10] and len(metered_buses(meters, 50)) == 5


def _stamp(t):
    return NS(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))


def test_the_error_is_taken_against_the_state_solved_before_and_the_loads_in_force():
    """The estimate of 0.5 s had the substation measurement of the state solved at 0 s (in lock-step the state of
    0.5 s is solved after it): its voltages are compared with that one; its loads with the loads of 0.5 s."""
    grid = [("/grid/state", NS(header=NS(stamp=_stamp(t)), bus=[1, 2], v_pu=[1.0, v])) for t, v in
            ((0.0, 0.99), (0.5, 0.98))]
    loads = [("/physics/injections", NS(inverters=[NS(bus=2, p_mw=9.0, header=NS(stamp=_stamp(t)))],
                                         loads=[NS(bus=2, header=NS(stamp=_stamp(t)), p_mw=p)]))
             for t, p in ((0.0, 1.0), (0.5, 2.0))]
    est = [("/estimator/state", NS(header=NS(stamp=_stamp(0.5)), success=True, dropped=["p@meter/bus2"], bus=[1, 2],
                                   v_pu=[1.0, 0.97], load_bus=[2, 3], load_p_mw=[2.5, 0.4])),
           ("/estimator/state", NS(header=NS(stamp=_stamp(0.75)), success=False, dropped=[], bus=[], v_pu=[],
                                   load_bus=[], load_p_mw=[]))]
    m = estimation_metrics(grid + loads + est, case_loads={3: (0.5, 0.1)})
    assert m["estimates"] == 2 and m["estimates_failed"] == 1 and m["bad_data_dropped"] == 1
    assert m["v_error_max_pu"] == pytest.approx(0.02) and m["v_error_mean_pu"] == pytest.approx(0.01)
    assert m["load_error_max_mw"] == pytest.approx(0.5) and m["load_error_mean_mw"] == pytest.approx(0.3)
    assert estimation_metrics([])["v_error_mean_pu"] is None


def test_the_table_marks_failed_runs_and_missing_values():
    text = format_observability([
        {"knowledge": "perfect", "fault": "none", "meters": 3, "energy_loss_kwh": 0.06, "loss_vs_perfect_pct": 0.0,
         "failed": False},
        {"knowledge": "se_0", "fault": "none", "meters": 0, "energy_loss_kwh": None, "failed": True}])
    lines = text.splitlines()
    assert lines[1].endswith("ok") and "0.060000" in lines[1] and lines[2].endswith("failed") and " - " in lines[2]
