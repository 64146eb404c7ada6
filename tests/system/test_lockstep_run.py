"""Lock-step pacing on real runs: the same results whatever the host is doing and whatever ``--rtf`` says.

Issue 15's acceptance: two lockstep runs of ``variable_load`` with the ``loss30`` preset give identical figures
(energy, every dispatch's inputs and Qcmd), also when the second runs beside a CPU hog on both cores and under
a speed cap; a lockstep run agrees with a calm real-time run within the real-time run's noise; and the physics
plane carries every device's injection at every step into the bag.
"""

from __future__ import annotations

import re
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import pytest

from pvq_nodes.ros import topics
from tests.system.helpers import domain_ids, injections, messages, read_log, read_summary, run_pvq

pytestmark = [pytest.mark.ros]

RUN_TIMEOUT_S = 400
domain_id = domain_ids(11, 60, offset=31)
#: summary.json figures that a run's physics and dispatch decide (wall-clock figures such as solve times and
#: latencies are not among them)
DISPATCH_FIELDS = ("t_s", "dispatch_id", "inputs", "q_cmd_mvar", "v_substation_pu", "status", "success", "alarm",
                   "alarm_text")


@contextmanager
def cpu_hog(cores: int = 2) -> Iterator[None]:
    """``cores`` busy-looping processes at normal priority for the duration of the block."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(cores)]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def lockstep_run(tmp_path: Path, name: str, *extra: str) -> dict[str, Any]:
    out = tmp_path / name
    done = run_pvq("run", "variable_load", "--pace", "lockstep", "--faults", "loss30", "--out", str(out),
                   "--domain-id", str(domain_id()), "--no-plots", *extra, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    summary = read_summary(out)
    summary["_out"] = out
    return summary


def figures(summary: dict[str, Any]) -> dict[str, Any]:
    """What must be identical between repeats."""
    dispatches = [{k: d[k] for k in DISPATCH_FIELDS} for d in summary["dispatches"]]
    return {"energy_losses_kwh": summary["energy_losses_kwh"], "utility_q_mvar": summary["utility_q_mvar"],
            "v_min_pu": summary["v_min_pu"], "v_max_pu": summary["v_max_pu"], "dispatches": dispatches,
            "grid_states": summary["grid_states"]}


def test_lockstep_runs_are_identical_also_beside_a_cpu_hog_and_under_a_speed_cap(tmp_path):
    first = lockstep_run(tmp_path, "calm")
    assert first["pace"] == "lockstep" and first["result"] == "ok", first.get("degraded_reasons")
    assert len(first["dispatches"]) == 8 and first["grid_states"] == 100
    # the loss preset dropped something, or the comparison would not be of a comm-loss run
    assert "dropped" in read_log(first["_out"], "opf_dispatcher") or any(
        m.dropped for m in messages(first["_out"] / "bag", topics.FAULTS_LINK_STATE))
    with cpu_hog():
        second = lockstep_run(tmp_path, "hogged", "--rtf", "3")
    assert second["result"] == "ok", second.get("degraded_reasons")
    assert figures(second) == figures(first)
    # every device's injection at every step reached the bag over the physics plane
    for bus in (3, 5):
        stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                  for m in injections(first["_out"] / "bag", bus, load=False)]
        assert len(stamps) == 100 and stamps[0] == pytest.approx(0.02) and stamps[-1] == pytest.approx(2.0)
    # the same steps, the second run under the cap
    steps = [re.search(r"lock-step: (\d+) steps in", read_log(run["_out"], "scenario_clock")) for run in (first, second)]
    assert steps[0] and steps[1] and steps[0].group(1) == steps[1].group(1)
    assert "at most 3x real time" in read_log(second["_out"], "scenario_clock")


def test_lockstep_agrees_with_a_calm_realtime_run(tmp_path):
    base = ("variable_load", "--no-plots")
    out_l, out_r = tmp_path / "lockstep", tmp_path / "realtime"
    done = run_pvq("run", *base, "--pace", "lockstep", "--out", str(out_l), "--domain-id", str(domain_id()),
                   timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    done = run_pvq("run", *base, "--pace", "realtime", "--out", str(out_r), "--domain-id", str(domain_id()),
                   timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    lock, real = read_summary(out_l), read_summary(out_r)
    if real["result"] != "ok":
        pytest.skip(f"the real-time run was not calm: {real.get('degraded_reasons')}")
    # five identical real-time runs spanned 0.065236..0.065499 kWh (issue 15): 0.4 %
    assert lock["energy_losses_kwh"] == pytest.approx(real["energy_losses_kwh"], rel=0.01)
    assert lock["utility_q_mvar"]["mean"] == pytest.approx(real["utility_q_mvar"]["mean"], rel=0.05)
    assert len(lock["dispatches"]) == len(real["dispatches"]) == 8
    for a, b in zip(lock["dispatches"], real["dispatches"]):
        assert a["t_s"] == pytest.approx(b["t_s"], abs=1e-6)
        for bus, q_mvar in a["q_cmd_mvar"].items():
            assert q_mvar == pytest.approx(b["q_cmd_mvar"][bus], abs=0.03), (a["t_s"], bus, a, b)
