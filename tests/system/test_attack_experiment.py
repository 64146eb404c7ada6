"""``pvq experiment attacks`` over real DDS (issue 16): the scenario unattacked, then a false inverter sample
(P = 0.45 MW, a random tag) and an unsigned breaker request (open BRK4a), each with authentication on and off.

With authentication the dispatches are the unattacked run's; without, the fake sample cuts bus 3's Qcmd (its
headroom) and the rogue breaker moves the load. Every attack is detected with authentication (refusals); without,
the fake sample still is (the writer guard needs no keys), the breaker request is not (nothing refuses it). The
unattacked run has no security event, and experiment.json, experiment.txt and the figure are written.

A delay attack (a man in the middle holding meter bus4's genuine samples back 0.5 s, played by the dispatcher's
fault layer, which tells nothing else of it) makes the dispatcher see the 1.1 s switching at 1.6 s, and the
lag of bus4's samples behind the others is reported.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

from tests.system.helpers import dispatch_at, domain_ids, read_summary, run_pvq

pytestmark = pytest.mark.ros

domain_id = domain_ids(11, 60, offset=41)


def test_attacks_are_refused_and_seen_with_authentication_and_change_the_grid_without(tmp_path: Path):
    out = tmp_path / "exp"
    done = run_pvq("experiment", "attacks", "variable_load", "--attacks", "fdi_inverter,rogue_breaker",
                   "--out", str(out), "--domain-id", str(domain_id()), timeout=900, env=dict(os.environ))
    assert done.returncode == 0, done.stderr[-4000:]
    doc = json.loads((out / "experiment.json").read_text())
    assert doc["baseline_clean"] and doc["failed"] == []
    rows = {(r["attack"], r["authenticated"]): r for r in doc["records"]}
    assert set(rows) == {("fdi_inverter", True), ("fdi_inverter", False), ("rogue_breaker", True),
                         ("rogue_breaker", False)}
    seen = {key for key, r in rows.items() if r["detected"]}
    assert seen == {("fdi_inverter", True), ("fdi_inverter", False), ("rogue_breaker", True)}, rows
    assert all(rows[key]["detect_s"] < 2.0 for key in seen), rows
    # authenticated: nothing of the attacks reached the grid
    assert rows[("fdi_inverter", True)]["max_qcmd_change_mvar"] < 2e-3, rows[("fdi_inverter", True)]
    assert rows[("rogue_breaker", True)]["max_qcmd_change_mvar"] < 2e-3, rows[("rogue_breaker", True)]
    assert "breaker_refused" in rows[("rogue_breaker", True)]["event_kinds"]
    assert "telemetry_refused" in rows[("fdi_inverter", True)]["event_kinds"]
    # without: the fake headroom and the opened breaker change the dispatches and the losses
    assert rows[("fdi_inverter", False)]["max_qcmd_change_mvar"] > 0.1, rows[("fdi_inverter", False)]
    assert rows[("rogue_breaker", False)]["max_qcmd_change_mvar"] > 0.05, rows[("rogue_breaker", False)]
    assert rows[("rogue_breaker", False)]["losses_vs_baseline_pct"] < -5.0, rows[("rogue_breaker", False)]
    assert "extra_writer" in rows[("fdi_inverter", False)]["event_kinds"]
    text = (out / "experiment.txt").read_text()
    assert "rogue_breaker     meter/bus4:BRK4a   off  no" in text, text
    assert (out / "attacks.png").stat().st_size > 10_000


def test_a_delay_attack_is_found_by_the_lag_of_the_held_samples(tmp_path: Path):
    out = tmp_path / "delayed"
    done = run_pvq("run", "variable_load", "--set", "attacks=[{kind: delay, bus: 4, from_s: 0.2}]", "--out",
                   str(out), "--domain-id", str(domain_id()), "--no-plots", timeout=400, env=dict(os.environ))
    assert done.returncode == 0, done.stderr[-4000:]
    summary = read_summary(out)
    # thesis 5.3's commands after the switching (tests/system/test_run.py) come one dispatch late
    before, after = (0.4999, 0.2775), (0.1851, -0.4999)
    for t_s, expected in ((1.0, before), (1.5, before), (2.0, after)):
        issued = dispatch_at(summary, t_s, out)["q_cmd_mvar"]
        assert [issued["3"], issued["5"]] == pytest.approx(list(expected), abs=2e-3), (t_s, issued)
    rows = {(r["reporter"], r["kind"], r["source"]): r for r in summary["security_events"]["events"]}
    delayed = rows[("opf_dispatcher", "telemetry_delayed", "meter/bus4")]
    lag_s = float(re.search(r"lag ([0-9.]+) s", delayed["detail"]).group(1))
    assert 0.7 <= delayed["first_s"] < 1.2 and 0.4 <= lag_s <= 0.55, delayed
    assert set(summary["security_events"]["by_kind"]) == {"telemetry_delayed"}, summary["security_events"]
    assert summary["result"] == "degraded"
    assert summary["attacks"] == [{"kind": "delay", "from_s": 0.2, "to_s": 2.0, "target": "meter/bus4"}]
    assert not summary["messages"].get("/faults/link_state")         # the man in the middle tells nobody
    assert not (out / "logs" / "attacker_1.log").exists()             # and has no process
