"""Optimised Volt-VAR over real DDS (issue 18): curves set centrally from the OPF keep working when the link is
lost.

variable_load, lock-step, with the ``volt_var_opt`` plug-in and every inverter's fallback ``volt_var``; the Bus5
inverter's downlink is cut from 0.6 s to the end. Checked from the bag: the dispatcher sent Bus5 a curve at each
dispatch, each through that dispatch's (V, Q) for Bus5; once its commands went stale the inverter ran
``volt_var`` on the last curve that reached it (the last one issued before the cut), not on IEEE 1547's: its Q is
that curve at its own PCC voltage.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from pvq_nodes.core.local_control import FallbackSpec, implied_q_mvar
from tests.system.helpers import domain_ids, messages, read_summary, run_pvq

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 400
domain_id = domain_ids(201, 32, offset=29)
CUT_FROM_S = 0.6
MODE_VOLT_VAR = 3


def _t(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def test_a_cut_inverter_regulates_on_the_last_curve_the_opf_set(tmp_path: Path):
    preset = tmp_path / "bus5_cut.yaml"
    preset.write_text(yaml.safe_dump({"description": "Bus5 commands cut from 0.6 s to the end", "faults": {
        "links": [{"link": "inverter/bus5", "direction": "downlink", "outages": [{"from_s": CUT_FROM_S,
                                                                                    "to_s": 2.0}]}]}}))
    out = tmp_path / "run"
    done = run_pvq("run", "variable_load", "--pace", "lockstep", "--set", "dispatch.mode=plugin", "--set",
                   "dispatch.controller=pvq_nodes.core.controllers.volt_var_opt:OptimisedVoltVar", "--set",
                   "fallback.mode=volt_var", "--faults", str(preset), "--out", str(out), "--domain-id",
                   str(domain_id()), "--no-plots", timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = read_summary(out)
    assert summary["result"] == "ok", summary["degraded_reasons"]
    bag = out / "bag"
    curves = messages(bag, "/inverter/bus5/volt_var_curve")
    # a curve at every dispatch until Bus5 counts as unavailable, all recorded: the writers exist (and are
    # recorded) from t = 0
    by_dispatch = {d["dispatch_id"]: d for d in summary["dispatches"]}
    ids = [c.dispatch_id for c in curves]
    assert ids == list(range(1, len(ids) + 1)) and _t(curves[-1].issue_time) > CUT_FROM_S, ids
    for c in curves:                               # each through its dispatch's Qcmd for Bus5 at V2
        q_cmd = by_dispatch[c.dispatch_id]["q_cmd_mvar"]["5"]
        assert c.q_pct[1] == pytest.approx(100.0 * q_cmd / 0.5, abs=1e-6), (c.dispatch_id, list(c.q_pct))
    in_force = [c for c in curves if _t(c.issue_time) < CUT_FROM_S][-1]
    assert _t(in_force.issue_time) == pytest.approx(0.5)       # the dispatch just before the cut
    spec = FallbackSpec(mode="volt_var", volt_var_v_pu=tuple(in_force.v_pu), volt_var_q_pct=tuple(in_force.q_pct))
    ieee = FallbackSpec(mode="volt_var")
    late = [m for m in messages(bag, "/inverter/bus5/telemetry") if _t(m.header.stamp) > 1.6]
    assert late and all(m.control_mode == MODE_VOLT_VAR for m in late), {m.control_mode for m in late}
    for m in late:
        expected = implied_q_mvar(spec, last_command_mvar=None, p_mw=m.p_mw, s_rating_mva=0.5, v_pu=m.v_pu)
        assert m.q_mvar == pytest.approx(expected, abs=0.01), (_t(m.header.stamp), m.q_mvar, expected, m.v_pu)
    sample = late[-1]
    other = implied_q_mvar(ieee, last_command_mvar=None, p_mw=sample.p_mw, s_rating_mva=0.5, v_pu=sample.v_pu)
    assert not math.isclose(sample.q_mvar, other, abs_tol=0.05), (sample.q_mvar, other)
