"""The results API and its example notebook on a real run (issue 19): a lock-step thesis run over DDS, then
every code cell of docs/examples/results.ipynb, as a user would run them; the notebook's energy equals the run's
summary, and its tables equal the bag's. The run writes its bag in sim time (``report.bag_log_time: sim``): each
grid state's log time is its stamp, and the clock's its sim time."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pvq_nodes.report.summary import stamp_s
from pvq_nodes.ros.bag import read_messages
from tests.system.helpers import messages, run_pvq

pytestmark = pytest.mark.ros

NOTEBOOK = Path(__file__).resolve().parents[2] / "docs" / "examples" / "results.ipynb"


def test_the_example_notebook_runs_on_a_real_run(tmp_path, monkeypatch):
    out = tmp_path / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(184 + os.getpid() % 4))
    done = run_pvq("run", "variable_load", "--pace", "lockstep", "--out", str(out), "--no-plots",
                   "--set", "report.bag_log_time=sim", timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    monkeypatch.setenv("PVQ_RUN", str(out))
    monkeypatch.setenv("PVQ_FIGURE", str(tmp_path / "voltages.png"))
    namespace: dict = {}
    for cell in json.loads(NOTEBOOK.read_text())["cells"]:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), f"{NOTEBOOK.name} cell", "exec"), namespace)
    run = namespace["run"]
    assert namespace["energy"] == pytest.approx(run.summary["energy_losses_kwh"], rel=1e-9)
    assert (tmp_path / "voltages.png").stat().st_size > 10_000
    commands = messages(out / "bag", "/inverter/bus5/q_cmd")
    assert namespace["cmds"]["q_mvar"].tolist() == pytest.approx([float(m.q_mvar) for m in commands])
    grid = messages(out / "bag", "/grid/state")
    assert len(run.voltages_pu) == len(grid) and run.voltages_pu["bus 6"].iloc[-1] == pytest.approx(
        float(grid[-1].v_pu[list(grid[-1].bus).index(6)]))
    logged = [(meta.timestamp_ns * 1e-9, stamp_s(reader.deserialize(meta.rawdata, meta.msgtype).header.stamp))
              for meta, reader in read_messages(out / "bag", ["/grid/state"])]
    assert logged and all(abs(log_s - t_s) < 1e-9 for log_s, t_s in logged), logged[:5]
    ticks = [(meta.timestamp_ns * 1e-9, stamp_s(reader.deserialize(meta.rawdata, meta.msgtype).clock))
             for meta, reader in read_messages(out / "bag", ["/clock"])]
    assert ticks and all(abs(log_s - t_s) < 1e-9 for log_s, t_s in ticks), ticks[:5]
