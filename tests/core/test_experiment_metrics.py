"""The comm-loss experiment's metrics on hand-made message streams whose answers are known in closed form."""

from __future__ import annotations

from types import SimpleNamespace as NS

import pytest

from pvq_nodes.report.experiment import compare, format_table, run_metrics, saving_split


def stamp(t_s: float) -> NS:
    sec = int(t_s)
    return NS(sec=sec, nanosec=int(round((t_s - sec) * 1e9)))


def grid(t_s: float, losses_kw: float, q_mvar: float, v_pu: tuple[float, ...]) -> tuple[str, NS]:
    return "/grid/state", NS(header=NS(stamp=stamp(t_s)), losses_kw=losses_kw, q_substation_mvar=q_mvar, v_pu=v_pu)


def telemetry(bus: int, t_s: float, mode: int, age_s: float = 0.1, q_cmd_mvar: float = 0.0) -> tuple[str, NS]:
    return f"/inverter/bus{bus}/telemetry", NS(header=NS(stamp=stamp(t_s)), control_mode=mode, command_age_s=age_s,
                                               q_cmd_mvar=q_cmd_mvar, s_rating_mva=0.5)


def status(t_s: float, q_cmd: dict[int, float], *, available=True, links=0, missing=()) -> tuple[str, NS]:
    """A /dispatcher/status message (full when every plant is available, every link OK, nothing missing)."""
    buses = sorted(q_cmd)
    return "/dispatcher/status", NS(header=NS(stamp=stamp(t_s)), success=True, enabled=True, inverter_bus=buses,
                                    q_cmd_mvar=[q_cmd[b] for b in buses], inverter_available=[available] * len(buses),
                                    inverter_link_state=[links] * len(buses), load_link_state=[0, 0],
                                    missing_inputs=list(missing))


def test_energy_utility_q_and_voltage_violation_integrals():
    # 3600 s at 100 kW = 0.1 kWh... on a 2-point ramp: trapezoid of 100 -> 300 kW over 36 s = 2 kWh/1000
    msgs = [grid(0.0, 100.0, 1.0, (1.0, 0.94)), grid(36.0, 300.0, 3.0, (1.06, 1.0)), grid(72.0, 300.0, 3.0, (1.0, 1.0))]
    m = run_metrics(msgs)
    assert m.energy_loss_kwh == pytest.approx((200.0 * 36 + 300.0 * 36) / 3600.0)
    assert m.utility_q_mvarh == pytest.approx((2.0 * 36 + 3.0 * 36) / 3600.0)
    # sample-and-hold: 0.01 pu low for 36 s, then 0.01 pu high for 36 s
    assert m.voltage_violation_pu_s == pytest.approx(0.01 * 36 + 0.01 * 36)


def test_command_age_fallback_time_and_recovery_after_a_clear():
    msgs = [grid(0.0, 1.0, 0.0, (1.0,)), grid(3.0, 1.0, 0.0, (1.0,))]
    for k in range(31):                      # bus 3 always dispatched; bus 5 out 1.0-1.6 s, back at 1.6
        t = k * 0.1
        msgs.append(telemetry(3, t, 0, q_cmd_mvar=0.3))
        out = 1.0 <= t < 1.6 - 1e-9
        # back in DISPATCHED at 1.6 s with the Q it was fixed at (0.1), the optimum's 0.4 in force from 1.8 s
        msgs.append(telemetry(5, t, 1 if out else 0, age_s=0.9 if out else 0.1, q_cmd_mvar=0.4 if t > 1.75 else 0.1))
    # the dispatch at 1.5 s still has bus 5 unavailable (its Q fixed); the one at 1.75 s is full
    msgs += [status(1.5, {3: 0.3, 5: 0.1}, available=False), status(1.75, {3: 0.3, 5: 0.4})]
    m = run_metrics(msgs, clear_times_s=[1.4], end_s=3.0)
    assert m.max_command_age_s == pytest.approx(0.9)
    assert m.fallback_s == pytest.approx(0.6)
    assert m.recovery_mode_s == pytest.approx(0.2)          # back in DISPATCHED at 1.6 s
    assert m.recovery_s == pytest.approx(0.4)               # the optimum's commands all in force at 1.8 s
    assert m.recovered and m.modes_seen == ("dispatched", "hold_last")
    # a later full dispatch's command in force counts too; a command 2 % of the rating off does not
    late = [x for x in msgs if not (x[0].endswith("bus5/telemetry") and x[1].header.stamp.sec >= 1)]
    late += [telemetry(5, 1.0 + k * 0.1, 0, q_cmd_mvar=0.41 if k < 15 else 0.45) for k in range(20)]
    assert run_metrics(late + [status(2.5, {3: 0.3, 5: 0.45})], clear_times_s=[1.4],
                       end_s=3.0).recovery_s == pytest.approx(1.1)


def test_a_full_dispatch_needs_every_plant_available_every_link_ok_and_nothing_missing():
    msgs = [telemetry(3, t / 10, 0, q_cmd_mvar=0.2) for t in range(10)]
    for partial in (status(0.5, {3: 0.2}, available=False), status(0.5, {3: 0.2}, links=2),
                    status(0.5, {3: 0.2}, missing=("meter/bus4",))):
        m = run_metrics(msgs + [partial], clear_times_s=[0.4], end_s=1.0)
        assert m.recovery_s is None and not m.recovered and m.recovery_mode_s == 0.0


def test_no_recovery_before_the_end_is_reported_as_such():
    msgs = [telemetry(5, 0.0, 0), telemetry(5, 1.0, 2), telemetry(5, 2.0, 2)]
    m = run_metrics(msgs + [status(1.75, {5: 0.0})], clear_times_s=[1.5], end_s=2.5)
    assert m.recovery_s is None and not m.recovered and m.recovery_mode_s is None
    assert m.energy_loss_kwh is None      # no grid samples: no number rather than a zero


def test_recovery_zero_when_nothing_was_out_and_none_without_clear_times():
    msgs = [telemetry(3, t / 10, 0) for t in range(10)]
    assert run_metrics(msgs, clear_times_s=[0.5], end_s=1.0).recovery_mode_s == 0.0
    assert run_metrics(msgs + [status(0.5, {3: 0.0})], clear_times_s=[0.5], end_s=1.0).recovery_s == 0.0
    assert run_metrics(msgs, clear_times_s=[0.5], end_s=1.0).recovery_s is None     # no full dispatch seen
    assert run_metrics(msgs, end_s=1.0).recovery_s is None


def test_link_state_counts():
    link = NS(header=NS(stamp=stamp(1.0)), link="inverter/bus5", direction="downlink", dropped=7)
    later = NS(header=NS(stamp=stamp(2.0)), link="inverter/bus5", direction="downlink", dropped=12)
    m = run_metrics([("/faults/link_state", link), ("/faults/link_state", later)])
    assert m.link_state_messages == 2 and m.dropped_messages == 12


def test_compare_against_both_no_support_baselines_and_table():
    opf = {"energy_loss_kwh": 1.0}
    bases = {"opf_voltage": {"energy_loss_kwh": 1.5}, "case_voltage": {"energy_loss_kwh": 2.0}}
    rec = compare({"fault": "f", "fallback": "hold", "energy_loss_kwh": 1.25}, opf=opf, no_support=bases)
    assert rec["loss_vs_opf_pct"] == pytest.approx(25.0)
    assert rec["loss_vs_no_support_case_voltage_pct"] == pytest.approx(-37.5)
    assert rec["loss_vs_no_support_opf_voltage_pct"] == pytest.approx(100.0 * (1.25 - 1.5) / 1.5)
    assert rec["saving_kept_case_voltage_pct"] == pytest.approx(75.0)     # 0.75 of the 1.0 kWh saving
    assert rec["saving_kept_opf_voltage_pct"] == pytest.approx(50.0)      # 0.25 of the 0.5 kWh saving
    table = format_table([rec])
    assert "hold" in table and "+25.00" in table and "75.0" in table and "50.0" in table
    assert compare({"energy_loss_kwh": None}, opf=opf, no_support=bases)["loss_vs_opf_pct"] is None
    missing = compare({"energy_loss_kwh": 1.25}, opf=opf, no_support={"opf_voltage": None})
    assert missing["saving_kept_opf_voltage_pct"] is None and "saving_kept_case_voltage_pct" not in missing


def test_saving_split_between_the_substation_setpoint_and_the_inverters():
    split = saving_split({"energy_loss_kwh": 1.0}, {"energy_loss_kwh": 1.2}, {"energy_loss_kwh": 2.0})
    assert split["total_saving_kwh"] == pytest.approx(1.0)
    assert split["voltage_setpoint_saving_kwh"] == pytest.approx(0.8)
    assert split["inverter_q_saving_kwh"] == pytest.approx(0.2)
    assert split["voltage_setpoint_share_pct"] == pytest.approx(80.0)
    assert saving_split({"energy_loss_kwh": 1.0}, None, {"energy_loss_kwh": 2.0})["total_saving_kwh"] is None


def test_window_holds_the_first_and_last_samples_out_to_its_edges():
    msgs = [grid(1.0, 100.0, 2.0, (1.0,)), grid(2.0, 100.0, 2.0, (0.9,))]
    m = run_metrics(msgs, start_s=0.0, end_s=4.0)
    assert m.energy_loss_kwh == pytest.approx(100.0 * 4.0 / 3600.0)
    assert m.utility_q_mvarh == pytest.approx(2.0 * 4.0 / 3600.0)
    assert m.voltage_violation_pu_s == pytest.approx(0.05 * 2.0)      # 0.9 pu held from 2 s to 4 s
    late = run_metrics([grid(0.5, 50.0, 0.0, (1.0,)), grid(1.0, 100.0, 0.0, (1.0,)), grid(3.0, 100.0, 0.0, (1.0,))],
                       start_s=1.0, end_s=2.0)
    assert late.energy_loss_kwh == pytest.approx(100.0 / 3600.0)       # samples outside the window only hold


def test_experiment_figure_has_utility_q_and_recovery_panels(tmp_path):
    """One panel per metric (losses, voltage violation, utility Q, command age, recovery time), a run that never
    recovered included; the figure's height says how many panels were drawn."""
    pytest.importorskip("matplotlib")
    import matplotlib.image

    from pvq_nodes.report.plots import _DPI, EXPERIMENT_METRICS, plot_experiment

    assert [key for key, _ in EXPERIMENT_METRICS] == ["energy_loss_kwh", "voltage_violation_pu_s",
                                                      "utility_q_mvarh", "max_command_age_s", "recovery_s"]
    base = {"energy_loss_kwh": 0.066, "voltage_violation_pu_s": 0.0, "utility_q_mvarh": 0.0012,
            "max_command_age_s": 0.29, "recovery_s": None, "recovered": True}
    rows = [dict(base, variant="full_communication_opf", kind="baseline", fault=None, fallback=None),
            dict(base, variant="local_volt_var", kind="local", fault=None, fallback="volt_var", max_command_age_s=None),
            dict(base, variant="bus5_outage__hold", kind="fault", fault="bus5_outage", fallback="hold",
                 recovery_s=0.12),
            dict(base, variant="dispatcher_restart__hold", kind="fault", fault="dispatcher_restart", fallback="hold",
                 recovered=False)]
    written = plot_experiment(rows, {}, tmp_path)
    assert tmp_path / "experiment_metrics.png" in written
    height_px = matplotlib.image.imread(tmp_path / "experiment_metrics.png").shape[0]
    assert height_px == round(2.6 * len(EXPERIMENT_METRICS) * _DPI)


def test_summary_and_experiment_integrate_the_energy_over_the_same_interval():
    """Grid samples from 0.1 s to 1.9 s of a 2 s run: both reports hold the first and last samples out to
    [0, 2] s, so summary.json's energy_losses_kwh equals experiment.json's energy_loss_kwh."""
    from pvq_nodes.report.summary import series_from_messages, summarize

    msgs = [grid(0.1, 100.0, 1.0, (1.0,)), grid(1.0, 300.0, 1.0, (1.0,)), grid(1.9, 200.0, 1.0, (1.0,))]
    expected_kwh = (100.0 * 0.1 + 0.5 * (100 + 300) * 0.9 + 0.5 * (300 + 200) * 0.9 + 200.0 * 0.1) / 3600.0
    metrics = run_metrics(msgs, start_s=0.0, end_s=2.0)
    assert metrics.energy_loss_kwh == pytest.approx(expected_kwh, rel=1e-12)
    summary_msgs = [(topic, NS(**vars(msg), converged=True, bus=(1,), v_substation_pu=1.0, p_substation_mw=0.0,
                               setpoints_rejected=0, last_rejection="")) for topic, msg in msgs]
    summary = summarize(series_from_messages(summary_msgs), scenario="s", network="thesis", duration_s=2.0,
                        rtf=1.0)
    assert summary["energy_losses_kwh"] == pytest.approx(metrics.energy_loss_kwh, rel=1e-12)
    assert summary["energy_interval_s"] == [0.0, 2.0]
