"""``pvq experiment attacks`` over real DDS (issue 16): the scenario unattacked, then a false inverter sample
(P = 0.45 MW, a random tag) and an unsigned breaker request (open BRK4a), each with authentication on and off.

With authentication the dispatches are the unattacked run's; without, the fake sample cuts bus 3's Qcmd (its
headroom) and the rogue breaker moves the load. Every attack is detected with authentication (refusals); without,
the fake sample still is (the writer guard needs no keys), the breaker request is not (nothing refuses it). The
unattacked run has no security event, and experiment.json, experiment.txt and the figure are written.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from tests.system.helpers import domain_ids, run_pvq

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
