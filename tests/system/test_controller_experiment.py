"""``pvq experiment controllers`` end to end (issue 18): every controller on the thesis' variable-load scenario in
lock-step, with and without a fault, over real DDS.

Checked: one record per (controller, fault) with its ``controller`` field; LinDistFlow's energy losses within
0.1 % of the exact OPF's (its linearisation error at one dispatch is 0.002 % on this feeder,
tests/core/test_shipped_controllers.py; over a run with load steps between dispatches either may lose less), no
support (zero) and local Volt-VAR more; every dispatching controller has a compute time and sent its commands, the local
Volt-VAR strategy sent none; the figure is written.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.system.helpers import controller_experiment

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 900


def test_controllers_compared_on_the_thesis_scenario(tmp_path: Path):
    out = tmp_path / "ctl"
    doc, records = controller_experiment(out, "opf,lindistflow,zero,volt_var", "loss30",
                                         domain_id=196 + os.getpid() % 4, timeout=RUN_TIMEOUT_S)
    assert doc["experiment"] == "controllers" and doc["faults"] == ["none", "loss30"]
    assert set(records) == {(c, f) for c in ("opf", "lindistflow", "zero", "volt_var") for f in ("none", "loss30")}
    assert all(r["pace"] == "lockstep" and not r["failed"] for r in records.values()), doc["failed"]
    loss = {c: records[(c, "none")]["energy_loss_kwh"] for c in ("opf", "lindistflow", "zero", "volt_var")}
    # each dispatch optimises one instant; over the run the two may come out in either order (0.02 % apart seen)
    assert loss["lindistflow"] == pytest.approx(loss["opf"], rel=1e-3), loss
    assert loss["zero"] > loss["opf"] * 1.05 and loss["volt_var"] > loss["opf"] * 1.05, loss
    for c in ("opf", "lindistflow"):
        r = records[(c, "none")]
        assert r["dispatches"] >= 7 and r["solve_ms_mean"] > 0.0 and r["messages_sent"] >= 3 * 7, r
    assert records[("volt_var", "none")]["messages_sent"] == 0 and records[("volt_var", "none")]["dispatches"] == 0
    # the fault costs the OPF: messages dropped on the links
    assert records[("opf", "loss30")]["dropped_messages"] > 0
    assert (out / "experiment_controllers.png").stat().st_size > 0
    assert "lindistflow" in (out / "experiment.txt").read_text()
