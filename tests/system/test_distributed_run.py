"""The distributed controller over real DDS (issue 18): an agent process beside each plant and one at the
substation, no dispatcher, on the thesis' variable-load scenario in lock-step.

Checked against the LinDistFlow plug-in run on the same scenario (the agents' fixed point is its optimum,
tests/core/test_distributed_controller.py): every dispatch's Qcmds within 1e-4 Mvar and setpoint within 1e-6 pu,
the energy losses within 1e-4; the agents' messages are in the bag, signed, counted as sent, with a compute
time. Under bus5_outage (Bus5's link cut both ways, 0.6-1.4 s) the other agents stop hearing Bus5's agent and
the commands differ from the calm run while the run stays ok.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.system.helpers import controller_experiment, messages

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 600


def commands(bag: Path) -> dict[int, dict[int, float]]:
    """``{dispatch_id: {bus: Qcmd}}`` of a run's bag."""
    out: dict[int, dict[int, float]] = {}
    for bus in (3, 5):
        for msg in messages(bag, f"/inverter/bus{bus}/q_cmd"):
            out.setdefault(int(msg.dispatch_id), {})[bus] = float(msg.q_mvar)
    return out


def setpoints(bag: Path) -> dict[int, float]:
    return {int(m.dispatch_id): float(m.v_pu) for m in messages(bag, "/substation/v_setpoint")}


def test_agents_dispatch_what_the_linearised_opf_does_and_a_cut_link_changes_it(tmp_path: Path):
    out = tmp_path / "dist"
    doc, records = controller_experiment(out, "lindistflow,distributed", "bus5_outage",
                                         domain_id=188 + os.getpid() % 4, timeout=RUN_TIMEOUT_S)
    assert all(not r["failed"] and not r["degraded"] for r in records.values()), doc["records"]
    qp, agents = out / "lindistflow__none" / "bag", out / "distributed__none" / "bag"
    expected, got = commands(qp), commands(agents)
    assert sorted(got) == sorted(expected) and len(got) >= 7
    for dispatch_id, per_bus in expected.items():
        for bus, q in per_bus.items():
            assert got[dispatch_id][bus] == pytest.approx(q, abs=1e-4), (dispatch_id, bus)
    qp_v, agents_v = setpoints(qp), setpoints(agents)
    assert sorted(agents_v) == sorted(qp_v)
    for dispatch_id, v in qp_v.items():
        assert agents_v[dispatch_id] == pytest.approx(v, abs=1e-6), dispatch_id
    calm = records[("distributed", "none")]
    assert calm["energy_loss_kwh"] == pytest.approx(records[("lindistflow", "none")]["energy_loss_kwh"], rel=1e-4)
    exchanged = messages(agents, "/agent/bus3/exchange")
    assert calm["dispatches"] == len(got) and calm["solve_ms_mean"] > 0.0
    assert len(exchanged) == 31 * len(got) and all(len(m.auth_tag) == 32 for m in exchanged)
    assert calm["messages_sent"] == 2 * 31 * len(got) + 2 * len(got) + len(agents_v)
    # the cut: Bus3's agent decides without Bus5's news; the commands move off the calm run's
    cut = commands(out / "distributed__bus5_outage" / "bag")
    moved = [d for d in cut if any(abs(cut[d][b] - got[d][b]) > 1e-3 for b in (3, 5))]
    assert moved and min(moved) * 0.25 >= 0.6 - 1e-9, moved
    log = (out / "distributed__bus5_outage" / "logs" / "agent_bus3.log").read_text()
    assert "Qcmd" in log
