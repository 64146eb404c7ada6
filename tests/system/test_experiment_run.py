"""``pvq experiment comm-loss`` end to end (issue 5): real runs, experiment.json, and the faults in the bags.

One small experiment on variable_load: a fault preset of the test's own with 30 % random loss, added latency
and jitter on every link plus an outage of the Bus5 inverter's downlink, under the ``fixed_pf`` fallback, against
the full-communication OPF and no-support baselines (no local strategies, to keep it short). Checked: exit 0,
every key the issue names in each record, the baselines ordered as physics says (support lowers losses), the
faulted run's bag holds the fault layer's link-state reports with drops, and the Bus5 inverter ran its
fixed-power-factor fallback during the outage and came back to dispatched commands afterwards.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from tests.system.helpers import messages, run_pvq

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 600
RECORD_KEYS = {"fault", "fallback", "energy_loss_kwh", "voltage_violation_pu_s", "utility_q_mvarh",
               "max_command_age_s", "recovery_s"}


def test_comm_loss_experiment_writes_its_records_and_the_bags_show_the_faults(tmp_path: Path):
    preset = tmp_path / "lossy.yaml"
    preset.write_text(yaml.safe_dump({
        "description": "30 % loss, 20 ms latency, 10 ms jitter everywhere; Bus5 commands out 0.5-1.5 s",
        "faults": {"seed": 3, "links": [
            {"link": "all", "loss_pct": 30, "latency_s": 0.02, "jitter_s": 0.01},
            {"link": "inverter/bus5", "direction": "downlink", "outages": [{"from_s": 0.5, "to_s": 1.5}]}]}}))
    out = tmp_path / "exp"
    env = dict(os.environ, ROS_DOMAIN_ID=str(171 + os.getpid() % 25))
    done = run_pvq("experiment", "comm-loss", "variable_load", "--faults", str(preset), "--fallbacks", "fixed_pf",
                   "--no-local", "--out", str(out), "--no-plots", timeout=RUN_TIMEOUT_S, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    doc = json.loads((out / "experiment.json").read_text())
    assert [r["variant"] for r in doc["records"]] == ["lossy__fixed_pf"]
    record = doc["records"][0]
    assert RECORD_KEYS <= set(record) and record["fault"] == "lossy" and record["fallback"] == "fixed_pf"
    base = doc["baselines"]
    assert set(base) == {"full_communication_opf", "no_support"}
    assert base["no_support"]["energy_loss_kwh"] > base["full_communication_opf"]["energy_loss_kwh"] * 1.05
    assert "fixed_pf" in record["modes_seen"] and record["fallback_s"] > 0.1
    assert record["recovered"] and record["recovery_s"] is not None and record["recovery_s"] < 0.5
    assert record["max_command_age_s"] > 0.75            # the downlink outage outlived the reversion timer
    assert record["link_state_messages"] > 0 and record["dropped_messages"] > 0
    rows = [line.split() for line in (out / "experiment.txt").read_text().splitlines()]
    assert any(row[:2] == ["lossy", "fixed_pf"] for row in rows if len(row) > 2)

    states = messages(out / "lossy__fixed_pf" / "bag", "/faults/link_state")
    downlink5 = [s for s in states if s.link == "inverter/bus5" and s.direction == "downlink"]
    assert any(s.state == 1 for s in downlink5), "no STATE_DOWN report of the Bus5 downlink outage"
    uplinks = [s for s in states if s.direction == "uplink"]
    assert uplinks and max(s.dropped for s in uplinks) > 0 and all(s.loss_pct == 30.0 for s in uplinks)
