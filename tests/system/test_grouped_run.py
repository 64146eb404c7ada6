"""``processes.mode: grouped`` (issue 7): field devices sharing processes give the same run as one process each.

A real ``pvq run`` of variable_load with its five field devices in two group processes (3 + 2): the bag has every
device's telemetry, the launcher reports the group processes, and every dispatch issues the thesis commands the
per-node run issues (tests/system/test_run.py checks those against the thesis and ``pvq opf``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.system.helpers import assert_nodes_ended_cleanly, dispatch_at, read_log, read_summary, run_pvq, scenario_file

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 400
# thesis 5.3 at the dispatches (tests/system/test_run.py): both at +0.5, then Bus5 less, then Bus5 absorbing
EXPECTED = {0.5: (0.4999, 0.4999), 1.0: (0.4999, 0.2775), 1.5: (0.1851, -0.4999)}


def test_grouped_devices_give_the_per_node_run(tmp_path: Path):
    scenario = scenario_file(tmp_path, "variable_load_grouped",
                             processes={"mode": "grouped", "devices_per_process": 3})
    out = tmp_path / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(201 + os.getpid() % 30))
    done = run_pvq("run", str(scenario), "--out", str(out), "--no-plots", timeout=RUN_TIMEOUT_S, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = read_summary(out)
    assert set(summary["nodes"]) == {"recorder", "devices1", "devices2", "feeder_solver", "opf_dispatcher",
                                     "scenario_clock"}
    assert_nodes_ended_cleanly(summary, out)
    for bus in ("3", "5"):
        assert summary["inverters"][bus]["samples"] > 50
    for bus in ("2", "4", "6"):
        assert summary["meters"][bus]["samples"] > 50
    for t_s, (q3, q5) in EXPECTED.items():
        d = dispatch_at(summary, t_s, out)
        assert d["q_cmd_mvar"]["3"] == pytest.approx(q3, abs=2e-3)
        assert d["q_cmd_mvar"]["5"] == pytest.approx(q5, abs=2e-3)
    log = read_log(out, "devices1")
    assert "inverter_bus3" in log and "inverter_bus5" in log
