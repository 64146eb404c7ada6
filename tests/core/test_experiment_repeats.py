"""Repeats of the comm-loss experiment: the plan's seeds, and means with Student-t confidence intervals."""

from __future__ import annotations

import math
import statistics

import pytest

from pvq_nodes.launch.experiment import NO_SUPPORT_BASELINES, OPF_BASELINE, ExperimentError, plan_experiment
from pvq_nodes.report.experiment import METRIC_KEYS, compare, comparison_keys, format_table
from pvq_nodes.report.repeats import aggregate_repeats, mean_ci95, student_t_quantile


def test_plan_has_both_no_support_baselines_in_their_dispatch_modes():
    variants = plan_experiment("variable_load", "loss30", "hold", local=())
    modes = {v.key: v.scenario.dispatch.mode.value for v in variants}
    assert modes == {OPF_BASELINE: "opf", NO_SUPPORT_BASELINES["opf_voltage"]: "zero_q_opf_voltage",
                     NO_SUPPORT_BASELINES["case_voltage"]: "zero", "loss30__hold": "opf"}
    no_q = next(v for v in variants if v.key == NO_SUPPORT_BASELINES["opf_voltage"]).scenario.dispatch
    assert no_q.enabled and not no_q.q_support and no_q.runs_dispatcher


def test_repeats_run_every_variant_with_the_fault_seeds_counting_up():
    variants = plan_experiment("variable_load", "loss30", "hold", local=("unity",), repeats=3)
    assert [v.key for v in variants if v.kind == "fault"] == ["loss30__hold__r1", "loss30__hold__r2",
                                                              "loss30__hold__r3"]
    assert [v.seed for v in variants if v.kind == "fault"] == [1, 2, 3]          # loss30 has seed 1
    assert [v.scenario.link_faults.seed for v in variants if v.kind == "fault"] == [1, 2, 3]
    assert {v.record_id for v in variants} == {OPF_BASELINE, *NO_SUPPORT_BASELINES.values(), "local_unity",
                                              "loss30__hold"}
    assert len(variants) == 5 * 3 and all(v.seed is None for v in variants if v.kind != "fault")
    assert [v.key for v in plan_experiment("variable_load", "loss30", "hold", local=())][-1] == "loss30__hold"
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ExperimentError, match="--repeats"):
            plan_experiment("variable_load", "loss30", "hold", repeats=bad)


def test_student_t_quantile_and_interval_match_the_tables():
    assert student_t_quantile(1) == pytest.approx(12.7062, abs=1e-4)      # t(0.975, 1)
    assert student_t_quantile(4) == pytest.approx(2.7764, abs=1e-4)
    values = [1.0, 2.0, 4.0, 5.0, 8.0]
    mean, half = mean_ci95(values)
    assert mean == pytest.approx(4.0)
    assert half == pytest.approx(2.7764 * statistics.stdev(values) / math.sqrt(5), rel=1e-4)
    assert mean_ci95([3.0]) == (3.0, None)
    with pytest.raises(ValueError):
        mean_ci95([1.0, math.nan])


def test_repeats_aggregate_to_means_with_intervals_and_keep_every_run():
    base = {"kind": "fault", "fault": "loss30", "fallback": "hold", "failed": False, "recovered": True,
            "voltage_violation_pu_s": 0.0, "utility_q_mvarh": 0.001, "max_command_age_s": 0.5, "fallback_s": 0.0,
            "recovery_s": None, "recovery_mode_s": None, "dropped_messages": 10}
    runs = [dict(base, variant=f"loss30__hold__r{k + 1}", seed=k + 1, energy_loss_kwh=loss)
            for k, loss in enumerate([1.1, 1.2, 1.3])]
    bases = {"opf_voltage": {"energy_loss_kwh": 1.5}, "case_voltage": {"energy_loss_kwh": 2.0}}
    compared = [compare(r, opf={"energy_loss_kwh": 1.0}, no_support=bases) for r in runs]
    record = aggregate_repeats(compared, METRIC_KEYS + comparison_keys(bases), variant="loss30__hold")
    assert record["variant"] == "loss30__hold" and record["repeats"] == 3 and record["seeds"] == [1, 2, 3]
    assert record["energy_loss_kwh"] == pytest.approx(1.2)
    assert record["energy_loss_kwh_ci95"] == pytest.approx(student_t_quantile(2) * 0.1 / math.sqrt(3))
    assert record["energy_loss_kwh_values"] == [1.1, 1.2, 1.3]
    # the saving kept (against no support at the OPF's voltage: 0.5 kWh) is linear in the loss: 80, 60, 40 %
    assert record["saving_kept_opf_voltage_pct"] == pytest.approx(60.0)
    assert record["saving_kept_opf_voltage_pct_ci95"] == pytest.approx(student_t_quantile(2) * 20.0 / math.sqrt(3))
    assert record["recovery_s"] is None and record["recovery_s_ci95"] is None      # None in every repeat
    assert [r["variant"] for r in record["runs"]] == [r["variant"] for r in runs] and not record["failed"]
    table = format_table([record])
    assert "+-95% kWh" in table and "repeats" in table.splitlines()[0]
    assert "+-95%" not in format_table(compared[:1])                                # one run: no CI columns


def test_a_repeat_without_a_number_leaves_the_mean_out_rather_than_averaging_it_away():
    runs = [{"recovery_s": 0.2, "recovered": True}, {"recovery_s": None, "recovered": False}]
    record = aggregate_repeats(runs, ["recovery_s"], variant="v")
    assert record["recovery_s"] is None and record["recovery_s_values"] == [0.2, None] and not record["recovered"]


def test_cli_dry_run_lists_the_repeats_with_their_seeds_and_refuses_zero(capsys):
    from pvq_nodes.cli import main

    assert main(["experiment", "comm-loss", "variable_load", "--faults", "loss30", "--fallbacks", "hold",
                 "--no-local", "--repeats", "2", "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == [
        "full_communication_opf__r1", "full_communication_opf__r2", "no_support_opf_voltage__r1",
        "no_support_opf_voltage__r2", "no_support_case_voltage__r1", "no_support_case_voltage__r2",
        "loss30__hold__r1", "loss30__hold__r2"]
    assert lines[-2].endswith("seed 1") and lines[-1].endswith("seed 2")
    assert main(["experiment", "comm-loss", "variable_load", "--repeats", "0", "--dry-run"]) == 2
    assert "--repeats 0" in capsys.readouterr().err
