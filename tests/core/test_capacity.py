"""A plan's load per wall second against the machine's measured capacity, and ``pvq run --dry-run``'s warning."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pvq_nodes.core.scenario import load_scenario
from pvq_nodes.core.scenario.generate import GenerateSpec, write_generated
from pvq_nodes.launch.capacity import (CAPACITY_PATH, CapacityError, capacity_warnings, load_capacity, plan_load)
from pvq_nodes.launch.plan import plan_run


def variable_load_plan(tmp_path, rtf):
    return plan_run(load_scenario("variable_load", overrides={"real_time_factor": rtf}), tmp_path / "run",
                    domain_id=150)


def test_the_shipped_capacity_file_reads_with_its_date_and_source():
    capacity = load_capacity()
    assert capacity.path == CAPACITY_PATH and capacity.measured == "2026-12-21"
    assert capacity.source == "benchmarks/RESULTS.md"
    assert capacity.limits["telemetry_msgs_per_s"].per_wall_s == 1400
    assert capacity.limits["clock_deliveries_per_s"].per_wall_s == 4800
    assert all(limit.held for limit in capacity.limits.values())


def test_load_of_the_thesis_feeder_is_devices_x_rates_x_rtf(tmp_path):
    plan = variable_load_plan(tmp_path, 0.5)
    load = plan_load(plan)
    # 2 plants + 3 meters every 0.02 s; /clock every 0.005 s to 8 processes; 6 buses every 0.02 s; 4 OPF/s
    assert plan.expected_subscribers == 8 and plan.scenario.case.n_bus == 6
    assert load.figures() == pytest.approx({"telemetry_msgs_per_s": 125.0, "clock_deliveries_per_s": 800.0,
                                            "bus_solves_per_s": 150.0, "opf_bus_solves_per_s": 12.0})
    assert capacity_warnings(load, load_capacity()) == []
    # rtf 4 (the run that kept 12 of 100 grid samples): the clock's deliveries are beyond the soak's
    warnings = capacity_warnings(plan_load(variable_load_plan(tmp_path, 4.0)), load_capacity())
    assert len(warnings) == 1 and warnings[0].startswith("clock_deliveries_per_s 6,400 is 1.3 x the 4,800")
    assert "2026-12-21" in warnings[0] and "benchmarks/RESULTS.md" in warnings[0]


def test_the_scale_benchmarks_largest_point_is_at_the_limit_and_beyond_it_faster(tmp_path):
    path = write_generated(GenerateSpec(network="synthetic:1000", plants="count:100", meters="count:40",
                                        s_inverter_mva=0.1, duration_s=20.0), tmp_path / "scale.yaml")
    capacity = load_capacity()
    at_1 = plan_load(plan_run(load_scenario(path), tmp_path / "r1", domain_id=150))
    assert at_1.telemetry_msgs_per_s == pytest.approx(1400) and at_1.bus_solves_per_s == pytest.approx(10000)
    assert capacity_warnings(at_1, capacity) == []
    faster = plan_load(plan_run(load_scenario(path, overrides={"real_time_factor": 1.5}), tmp_path / "r2",
                                domain_id=150))
    names = sorted(w.split()[0] for w in capacity_warnings(faster, capacity))
    assert names == ["bus_solves_per_s", "opf_bus_solves_per_s", "telemetry_msgs_per_s"]


@pytest.mark.parametrize("text, words", [
    ("measured: x\nmachine: m\nsource: s\n", "limits: missing"),
    ("measured: x\nmachine: m\nsource: s\nlimits: {telemetry_msgs_per_s: {value: -3, held: h}}\n",
     "limits.telemetry_msgs_per_s.value: -3 must be a positive number"),
    ("measured: x\nmachine: m\nsource: s\nlimits: {telemetry_msgs_per_s: {value: 3}}\n",
     "limits.telemetry_msgs_per_s.held: missing"),
    ("measured: x\nmachine: m\nsource: s\nlimits: {frames_per_s: {value: 3, held: h}}\n",
     "limits.frames_per_s: unknown load figure"),
    ("[1, 2]\n", "must be a mapping"),
])
def test_a_bad_capacity_file_is_refused_naming_file_field_and_value(tmp_path, text, words):
    path = tmp_path / "capacity.yaml"
    path.write_text(text)
    with pytest.raises(CapacityError) as info:
        load_capacity(path)
    assert str(path) in str(info.value) and words in str(info.value)


def test_dry_run_prints_the_load_and_warns_beyond_the_capacity(tmp_path):
    def dry_run(rtf):
        done = subprocess.run([sys.executable, "-m", "pvq_nodes", "run", "variable_load", "--rtf", rtf, "--dry-run",
                               "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        return done.stdout
    calm = dry_run("0.5")
    assert "load      telemetry 125 msg/s, clock 800 deliveries/s" in calm and "warning" not in calm
    fast = dry_run("8")
    assert "warning   the run may fall behind real time: telemetry_msgs_per_s 2,000 is 1.4 x the 1,400" in fast
    assert "warning   the run may fall behind real time: clock_deliveries_per_s 12,800 is 2.7 x the 4,800" in fast
    assert not (tmp_path / "run").exists()            # a dry run starts and writes nothing
