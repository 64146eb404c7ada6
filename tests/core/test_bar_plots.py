"""The experiments' bar charts (issue 19): a panel whose values differ by a percent is not drawn from zero (it
says so), and a bar's label tells its value from "failed", "n/a" and "no value"."""

from __future__ import annotations

import math

from pvq_nodes.report.plots import _bar_label, bar_axis_range, plot_controllers


def test_close_values_get_an_axis_around_them_and_spread_ones_start_at_zero():
    losses = [0.065213, 0.065201, 0.072104, 0.072088]           # the controllers on variable_load: 10 % apart
    low, high = bar_axis_range(losses)
    assert 0.0 < low < min(losses) and max(losses) < high < 0.08
    assert bar_axis_range([0.065213, 0.065201]) is not None     # 0.02 % apart: would be one flat bar from zero
    assert bar_axis_range([0.0, 1.0]) is None                   # a zero among them: from zero
    assert bar_axis_range([0.5, 2.0]) is None                   # spread: from zero
    assert bar_axis_range([-1.0, 1.0]) is None
    assert bar_axis_range([3.0]) is None
    assert bar_axis_range([3.0, math.nan, 3.01]) is not None


def test_bar_labels_tell_zero_from_not_applicable_and_missing():
    assert _bar_label(0.0, False) == "0"
    assert _bar_label(0.065213, False) == "0.06521"
    assert _bar_label(None, False) == "n/a"
    assert _bar_label(math.nan, False) == "no value"
    assert _bar_label(1.0, True) == "failed"


def test_the_controllers_figure_is_written_with_every_kind_of_bar(tmp_path):
    records = [
        {"controller": "opf", "fault": "none", "energy_loss_kwh": 0.065213, "voltage_violation_pu_s": 0.0,
         "utility_q_mvarh": 0.001129, "solve_ms_mean": 2.9},
        {"controller": "volt_var", "fault": "none", "energy_loss_kwh": 0.072088, "voltage_violation_pu_s": 0.0,
         "utility_q_mvarh": 0.001303, "solve_ms_mean": None},
        {"controller": "distributed", "fault": "none", "failed": True},
    ]
    path = plot_controllers(records, tmp_path)
    assert path.exists() and path.stat().st_size > 10_000
