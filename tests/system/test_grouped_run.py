"""``processes.mode: grouped`` (issue 7): field devices sharing processes give the same run as one process each.

A real ``pvq run`` of variable_load with its five field devices in two group processes (3 + 2): the bag has every
device's telemetry, the launcher reports the group processes, and every dispatch issues the thesis commands the
per-node run issues (tests/system/test_run.py checks those against the thesis and ``pvq opf``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pvq_nodes.core.scenario import shipped_scenarios

pytestmark = pytest.mark.ros

PVQ = Path(sys.executable).parent / "pvq"
RUN_TIMEOUT_S = 400
# thesis 5.3 at the dispatches (tests/system/test_run.py): both at +0.5, then Bus5 less, then Bus5 absorbing
EXPECTED = {0.5: (0.4999, 0.4999), 1.0: (0.4999, 0.2775), 1.5: (0.1851, -0.4999)}


def test_grouped_devices_give_the_per_node_run(tmp_path: Path):
    data = yaml.safe_load(shipped_scenarios()["variable_load"].read_text())
    data.update(name="variable_load_grouped", network="thesis",
                processes={"mode": "grouped", "devices_per_process": 3})
    scenario = tmp_path / "grouped.yaml"
    scenario.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(201 + os.getpid() % 30))
    done = subprocess.run([str(PVQ), "run", str(scenario), "--out", str(out), "--no-plots"], capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["nodes"]) == {"recorder", "devices1", "devices2", "feeder_solver", "opf_dispatcher",
                                     "scenario_clock"}
    assert all(code == 0 for code in summary["nodes"].values())
    for bus in ("3", "5"):
        assert summary["inverters"][bus]["samples"] > 50
    for bus in ("2", "4", "6"):
        assert summary["meters"][bus]["samples"] > 50
    for t_s, (q3, q5) in EXPECTED.items():
        hit = [d for d in summary["dispatches"] if abs(d["t_s"] - t_s) < 0.03]
        assert len(hit) == 1, (f"{len(hit)} dispatches at {t_s} s; dispatched at "
                               f"{[d['t_s'] for d in summary['dispatches']]}; dispatcher log:\n"
                               + (out / "logs" / "opf_dispatcher.log").read_text()[-3000:]
                               + "\nclock log:\n" + (out / "logs" / "scenario_clock.log").read_text()[-1500:])
        assert hit[0]["q_cmd_mvar"]["3"] == pytest.approx(q3, abs=2e-3)
        assert hit[0]["q_cmd_mvar"]["5"] == pytest.approx(q5, abs=2e-3)
    log = (out / "logs" / "devices1.log").read_text()
    assert "inverter_bus3" in log and "inverter_bus5" in log
