"""Run summaries from decoded messages, without ROS: messages are plain namespaces with the pvq_msgs fields."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace as NS

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pvq_nodes.report import load_series, write_summary
from pvq_nodes.report.plots import plot_objective, plot_run
from pvq_nodes.report.summary import (GridSample, InverterSample, RunSeries, SeriesError, capability_excess_mvar,
                                      energy_losses_kwh, format_summary, objective_comparison,
                                      series_from_messages, summarize, time_mean, utility_q_stats,
                                      voltage_range)


def header(t_s: float) -> NS:
    sec = math.floor(t_s)
    return NS(stamp=NS(sec=int(sec), nanosec=int(round((t_s - sec) * 1e9))))


def grid_msg(t_s, q_mvar, losses_kw=100.0, v=(1.0, 0.99, 0.98), converged=True):
    return NS(header=header(t_s), converged=converged, iterations=3, solve_ms=1.0, bus=[1, 2, 3], v_pu=list(v),
              angle_deg=[0.0] * len(v), p_injection_mw=[0.0] * len(v), q_injection_mvar=[0.0] * len(v),
              v_substation_pu=v[0], p_substation_mw=5.0, q_substation_mvar=q_mvar, losses_kw=losses_kw,
              losses_kvar=50.0)


def inverter_msg(t_s, bus, p, q, q_cmd, s=0.5):
    return NS(header=header(t_s), bus=bus, p_mw=p, q_mvar=q, q_cmd_mvar=q_cmd, s_rating_mva=s,
              q_available_mvar=math.sqrt(max(0.0, s * s - p * p)), v_pu=1.0, irradiance_w_m2=10.0,
              temperature_c=25.0, control_mode=0, command_age_s=0.1, link_state=0, commands_rejected=0)


def meter_msg(t_s, bus, p, q):
    return NS(header=header(t_s), bus=bus, p_mw=p, q_mvar=q, v_pu=0.99, breaker_names=["a"], breaker_closed=[True])


def status_msg(t_s, dispatch_id, q_cmd, p_pv=(0.01, 0.02), loads=((3.0, 1.7), (3.0, -1.2))):
    return NS(header=header(t_s), dispatch_id=dispatch_id, enabled=True, solver_status="Solve_Succeeded",
              success=True, iterations=9, solve_ms=12.5, cycle_ms=13.0, objective_losses_kw=80.0,
              v_substation_pu=1.02, inverter_bus=[3, 5], inverter_p_mw=list(p_pv),
              inverter_input_age_s=[0.01, 0.01], q_cmd_mvar=list(q_cmd), load_bus=[4, 6],
              load_p_mw=[ld[0] for ld in loads], load_q_mvar=[ld[1] for ld in loads], load_input_age_s=[0.0, 0.0],
              missing_inputs=[], alarm=0, alarm_text="")


def command_msg(t_s, bus, q, dispatch_id):
    return NS(header=header(t_s), target_bus=bus, q_mvar=q, sequence=dispatch_id, issue_time=header(t_s).stamp,
              valid_for_s=1.0, dispatch_id=dispatch_id, auth_tag=[])


def example_messages():
    msgs = []
    for k in range(11):  # 0 .. 1 s every 0.1 s; Q ramps 2 -> 4 Mvar, losses constant 360 kW
        t = 0.1 * k
        msgs.append(("/grid/state", grid_msg(t, 2.0 + 2.0 * t, losses_kw=360.0, v=(1.0, 0.97 - 0.01 * t, 1.01))))
        msgs.append(("/inverter/bus3/telemetry", inverter_msg(t, 3, 0.01, 0.5 if t >= 0.3 else 0.0, 0.5)))
        msgs.append(("/meter/bus4/telemetry", meter_msg(t, 4, 3.0, 1.7)))
    msgs.append(("/dispatcher/status", status_msg(0.5, 2, (0.3, -0.1))))
    msgs.append(("/dispatcher/status", status_msg(0.25, 1, (0.5, 0.5))))
    msgs.append(("/inverter/bus3/q_cmd", command_msg(0.25, 3, 0.5, 1)))
    msgs.append(("/scenario/progress", NS(data=0.5)))
    msgs.append(("/rosout", NS(msg="hello")))
    return msgs


def test_series_routes_topics_sorts_by_stamp_and_counts():
    series = series_from_messages(reversed(example_messages()))
    assert [round(s.t_s, 9) for s in series.grid] == [round(0.1 * k, 9) for k in range(11)]
    assert list(series.inverters) == [3] and len(series.inverters[3]) == 11
    assert series.inverters[3][0].bus == 3 and series.inverters[3][-1].q_mvar == 0.5
    assert list(series.meters) == [4] and series.meters[4][0].q_mvar == 1.7
    assert [d.dispatch_id for d in series.dispatches] == [1, 2]  # time order, not arrival order
    assert series.commands[3][0].q_mvar == 0.5 and series.commands[3][0].dispatch_id == 1
    assert series.progress_s == [0.5]
    assert series.message_counts["/rosout"] == 1 and series.message_counts["/grid/state"] == 11


def test_stamp_with_nanoseconds():
    series = series_from_messages([("/grid/state", grid_msg(0.0, 1.0))])
    msg = grid_msg(0.0, 1.0)
    msg.header.stamp = NS(sec=2, nanosec=250_000_000)
    series = series_from_messages([("/grid/state", msg)])
    assert series.grid[0].t_s == pytest.approx(2.25, abs=1e-12)


def test_missing_field_is_named():
    bad = grid_msg(0.0, 1.0)
    del bad.losses_kw
    with pytest.raises(SeriesError, match=r"/grid/state: .* no field 'losses_kw'"):
        series_from_messages([("/grid/state", bad)])


def _grid(t, q, losses=None, v=None):
    return [GridSample(t_s=ti, converged=True, bus=(1, 2), v_pu=tuple(v[i]) if v else (1.0, 1.0),
                       v_substation_pu=1.0, p_substation_mw=0.0, q_substation_mvar=qi,
                       losses_kw=losses[i] if losses else 0.0) for i, (ti, qi) in enumerate(zip(t, q))]


def test_energy_losses_constant_and_ramp():
    # 360 kW for 10 s = 1 kWh; a ramp 0 -> 720 kW over 10 s is 1 kWh too (trapezoid is exact for linear)
    assert energy_losses_kwh(_grid([0, 4, 10], [0, 0, 0], losses=[360, 360, 360])) == pytest.approx(1.0)
    assert energy_losses_kwh(_grid([0, 2.5, 10], [0, 0, 0], losses=[0, 180, 720])) == pytest.approx(1.0)
    assert energy_losses_kwh(_grid([3], [0], losses=[500])) == 0.0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.001, 1.0), st.floats(-10, 10)), min_size=2, max_size=30))
def test_time_mean_and_losses_match_numpy_trapezoid(steps):
    t = np.cumsum([dt for dt, _ in steps])
    y = np.array([v for _, v in steps])
    expected = np.trapezoid(y, t) / (t[-1] - t[0])
    assert time_mean(list(t), list(y)) == pytest.approx(expected, rel=1e-9, abs=1e-9)
    grid = _grid(list(t), list(y), losses=list(y))
    assert energy_losses_kwh(grid) == pytest.approx(np.trapezoid(y, t) / 3600, rel=1e-9, abs=1e-12)
    stats = utility_q_stats(grid)
    assert stats["min"] == y.min() and stats["max"] == y.max()


def test_time_mean_weights_by_time_not_by_sample():
    # held at 1 for 2 s, then 1 -> 4 within 1 s: time mean 1.5, sample mean 2.0
    assert time_mean([0, 2, 3], [1, 1, 4]) == pytest.approx(1.5)
    assert time_mean([0, 1, 2, 3], [0, 0, 10, 10], t_from_s=2) == pytest.approx(10)
    assert time_mean([1.0], [7.0]) == 7.0
    assert time_mean([], []) is None
    assert time_mean([0, 1], [5, 5], t_from_s=3) is None
    with pytest.raises(ValueError, match="2 times but 1 values"):
        time_mean([0, 1], [1])


def test_utility_q_window_and_voltage_range():
    grid = _grid([0, 1, 2, 3], [1, 1, 3, 3], v=[(1.0, 0.95), (1.0, 0.96), (1.02, 0.97), (1.0, 0.99)])
    assert utility_q_stats(grid, t_from_s=2) == {"mean": 3.0, "min": 3.0, "max": 3.0}
    assert utility_q_stats([]) == {"mean": None, "min": None, "max": None}
    assert voltage_range(grid) == (0.95, 1.02)
    assert voltage_range([]) == (None, None)


def test_capability_excess():
    def inv(p, q, s=0.5):
        return InverterSample(t_s=0, bus=3, p_mw=p, q_mvar=q, q_cmd_mvar=q, s_rating_mva=s, q_available_mvar=0,
                              v_pu=1, irradiance_w_m2=0, control_mode=0)
    assert capability_excess_mvar([inv(0.3, 0.4)]) == pytest.approx(0.0, abs=1e-12)
    assert capability_excess_mvar([inv(0.3, -0.3), inv(0.0, 0.1)]) == pytest.approx(-0.1)
    assert capability_excess_mvar([inv(0.3, 0.45), inv(0.0, 0.1)]) == pytest.approx(0.05)
    assert capability_excess_mvar([inv(0.6, 0.0)]) == pytest.approx(0.0)  # P above S: no Q capability left
    assert capability_excess_mvar([]) is None


def test_summary_content_and_json():
    series = series_from_messages(example_messages())
    s = summarize(series, scenario="variable_load", network="thesis", duration_s=1.0, rtf=0.5,
                  nodes={"recorder": 0, "inverter_bus3": -9}, substation_bus=1, extra={"result": "ok"})
    assert s["scenario"] == "variable_load" and s["network"] == "thesis"
    assert s["duration_s"] == 1.0 and s["rtf"] == 0.5 and s["substation_bus"] == 1
    assert s["energy_losses_kwh"] == pytest.approx(360.0 * 1.0 / 3600)
    assert s["utility_q_mvar"]["mean"] == pytest.approx(3.0)   # linear 2 -> 4
    assert s["utility_q_mvar"]["min"] == pytest.approx(2.0) and s["utility_q_mvar"]["max"] == pytest.approx(4.0)
    assert s["utility_q_mvar_second_half_mean"] == pytest.approx(3.5)  # 3 -> 4 over 0.5..1.0 s
    assert s["v_min_pu"] == pytest.approx(0.96) and s["v_max_pu"] == pytest.approx(1.01)
    assert s["nodes"] == {"recorder": 0, "inverter_bus3": -9}
    assert s["result"] == "ok"
    first, second = s["dispatches"]
    assert first["t_s"] == pytest.approx(0.25)
    assert first["inputs"] == {"pv_p_mw": {"3": 0.01, "5": 0.02}, "loads": {"4": [3.0, 1.7], "6": [3.0, -1.2]}}
    assert first["q_cmd_mvar"] == {"3": 0.5, "5": 0.5} and second["q_cmd_mvar"] == {"3": 0.3, "5": -0.1}
    assert first["v_substation_pu"] == 1.02 and first["status"] == "Solve_Succeeded" and first["solve_ms"] == 12.5
    assert s["inverters"]["3"]["max_capability_excess_mvar"] == pytest.approx(0.5 - math.sqrt(0.25 - 1e-4))
    assert s["meters"]["4"]["p_mw"]["mean"] == pytest.approx(3.0)
    json.dumps(s, allow_nan=False)


def test_summary_without_messages_is_valid_json_with_nulls():
    s = summarize(RunSeries(), scenario="x", network="thesis", duration_s=2.0, rtf=1.0)
    assert s["energy_losses_kwh"] is None and s["v_min_pu"] is None and s["dispatches"] == []
    assert s["utility_q_mvar"] == {"mean": None, "min": None, "max": None}
    json.dumps(s, allow_nan=False)
    assert "dispatches: 0" in format_summary(s)


def test_nan_values_become_null():
    grid = _grid([0, 1], [float("nan"), 1.0])
    series = RunSeries(grid=grid)
    s = summarize(series, scenario="x", network="n", duration_s=1.0, rtf=1.0)
    json.dumps(s, allow_nan=False)


def test_objective_comparison_difference():
    out = objective_comparison({"utility_q_mvar_second_half_mean": 3.2, "energy_losses_kwh": 0.1},
                               {"utility_q_mvar_second_half_mean": 4.25, "energy_losses_kwh": 0.12})
    assert out["utility_q_mvar_with_support"] == 3.2 and out["utility_q_mvar_without_support"] == 4.25
    assert out["utility_q_mvar_difference"] == pytest.approx(1.05)
    assert objective_comparison({}, {"utility_q_mvar_second_half_mean": 1})["utility_q_mvar_difference"] is None


def test_text_summary_and_files(tmp_path):
    series = series_from_messages(example_messages())
    s = summarize(series, scenario="variable_load", network="thesis", duration_s=1.0, rtf=0.5,
                  nodes={"recorder": 0}, substation_bus=1, extra={"result": "ok"})
    json_path, text_path = write_summary(s, tmp_path)
    assert json.loads(json_path.read_text()) == s
    text = text_path.read_text()
    assert "scenario variable_load on network thesis" in text
    assert "energy losses              0.100000 kWh" in text
    assert "at Bus1" in text and "mean 3.0000" in text
    assert "dispatches: 2" in text and "Solve_Succeeded" in text
    assert "recorder 0" in text
    comparison = {"scenario": "objective", "network": "thesis", "duration_s": 1.0, "rtf": 1.0,
                  **objective_comparison({"utility_q_mvar_second_half_mean": 3.0},
                                         {"utility_q_mvar_second_half_mean": 4.0})}
    text = format_summary({**s, **comparison})
    assert "difference                1.0000 Mvar" in text and "the run with inverter support:" in text
    assert "dispatches: 2" in text


def test_plots_are_png_files(tmp_path):
    series = series_from_messages(example_messages())
    paths = plot_run(series, tmp_path, title="variable_load", duration_s=1.0, substation_bus=1)
    names = sorted(p.name for p in paths)
    assert names == ["bus_voltages.png", "inverter_bus3.png", "load_bus4.png", "utility_q.png"]
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    comparison = plot_objective(series, series, tmp_path, duration_s=1.0, substation_bus=1)
    assert comparison.read_bytes()[:4] == b"\x89PNG"
    assert plot_run(RunSeries(), tmp_path / "empty") == []


def test_load_series_reads_a_bag_written_with_the_bag_helpers(tmp_path):
    """A real MCAP bag (rosbags writer through pvq_nodes.ros.bag), read back into the series."""
    bag = pytest.importorskip("pvq_nodes.ros.bag")
    typestore = bag.make_typestore()
    FeederState = typestore.types["pvq_msgs/msg/FeederState"]
    Header = typestore.types["std_msgs/msg/Header"]
    Time = typestore.types["builtin_interfaces/msg/Time"]
    with bag.BagWriter(tmp_path / "bag", typestore) as writer:
        writer.add_topic("/grid/state", "pvq_msgs/msg/FeederState")
        for k, q in enumerate((1.0, 2.0, 3.0)):
            msg = FeederState(header=Header(stamp=Time(sec=k, nanosec=0), frame_id=""), converged=True,
                              iterations=2, solve_ms=0.5, bus=np.array([1, 2], dtype=np.uint32),
                              v_pu=np.array([1.0, 0.98]), angle_deg=np.array([0.0, -0.1]),
                              p_injection_mw=np.array([1.0, -1.0]), q_injection_mvar=np.array([0.5, -0.5]),
                              v_substation_pu=1.0, p_substation_mw=1.0, q_substation_mvar=q, losses_kw=360.0,
                              losses_kvar=1.0, setpoints_rejected=k, last_rejection="expired: ..." if k else "")
            writer.write("/grid/state", k * 1_000_000_000, typestore.serialize_cdr(msg, "pvq_msgs/msg/FeederState"))
    series = load_series(tmp_path / "bag")
    assert [s.setpoints_rejected for s in series.grid] == [0, 1, 2]
    assert [s.last_rejection for s in series.grid] == ["", "expired: ...", "expired: ..."]
    summary = summarize(series, scenario="s", network="thesis", duration_s=2.0, rtf=1.0)
    assert summary["setpoints_rejected"] == 2 and summary["setpoint_last_rejection"] == "expired: ..."
    assert "substation setpoints       2 refused (last: expired: ...)" in format_summary(summary)
    assert [s.q_substation_mvar for s in series.grid] == [1.0, 2.0, 3.0]
    assert [s.t_s for s in series.grid] == [0.0, 1.0, 2.0]
    assert series.grid[0].bus == (1, 2) and series.grid[0].v_pu == (1.0, 0.98)
    assert energy_losses_kwh(series.grid) == pytest.approx(360 * 2 / 3600)


def test_summary_text_says_which_authentication_mode_the_run_was_in():
    from pvq_nodes.report.summary import security_text

    per_run = {"mode": "per_run", "keystore": "/r/run.keys.json", "require_auth": True, "session": "ab" * 16}
    assert security_text(per_run) == f"HMAC-SHA256, per-run keystore /r/run.keys.json, session {'ab' * 16}; " \
                                     "untagged refused"
    assert "transition mode" in security_text({"mode": "keystore", "keystore": "/k", "require_auth": False})
    assert security_text({"mode": "off"}).startswith("off (security.authenticate: false)")
    text = format_summary({"scenario": "s", "security": per_run})
    assert f"authentication             HMAC-SHA256, per-run keystore /r/run.keys.json" in text
    assert "authentication" not in format_summary({"scenario": "s"})
