"""``pvq experiment comm-loss`` end to end (issue 5): real runs, experiment.json, and the faults in the bags.

One small experiment on variable_load: a fault preset of the test's own with 30 % random loss, added latency
and jitter on every link (the Bus5 inverter's downlink: latency and jitter, no loss) plus an outage of that
downlink, under the ``fixed_pf`` fallback, against the full-communication OPF and no-support baselines and one
local strategy (Volt-VAR). Checked: exit 0, every key the issue names in each record, the local strategy's
record with its named fields, the baselines ordered as physics says (support lowers losses), the faulted run's
bag holds the fault layer's link-state reports with drops, and the Bus5 inverter ran its fixed-power-factor
fallback during the outage and came back to dispatched commands within one dispatch period after it, and to
the optimum (every plant on a full dispatch's command, ``recovery_s``) within two: a downlink-only outage
leaves the uplink fresh, so the first dispatch after it still fixes Bus5 at the Q it reports and the next
optimises it. The runs are in lock-step, so that a late tick on a loaded host cannot move the dispatches
around the outage (in real time one such run ended with no full dispatch left after it, issue 15).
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
DISPATCH_PERIOD_S = 0.25             # variable_load
TELEMETRY_PERIOD_S = 0.02
#: Recovery after the downlink returns: the outage ends on a dispatch tick (1.5 s), but in general the link can
#: come back just after one, so one dispatch period until the next command, plus the link's latency and jitter
#: (0.03 s), plus one telemetry period until the inverter reports DISPATCHED. Measured 0.04 s here (0.12 s for
#: bus5_outage, whose outage ends 0.1 s before a tick); the rest is margin for a dispatch that runs late on a
#: loaded 2-core host (70 ms of sim time seen, docs/comm-loss.md).
#: The returning link has no random loss: a lost first command would cost a second period.
RECOVERY_BOUND_S = DISPATCH_PERIOD_S + 0.03 + TELEMETRY_PERIOD_S
#: Back to the optimum: one more dispatch period (see the module docstring).
OPTIMUM_RECOVERY_BOUND_S = RECOVERY_BOUND_S + DISPATCH_PERIOD_S
RECORD_KEYS = {"fault", "fallback", "energy_loss_kwh", "voltage_violation_pu_s", "utility_q_mvarh",
               "max_command_age_s", "recovery_s"}


def test_comm_loss_experiment_writes_its_records_and_the_bags_show_the_faults(tmp_path: Path):
    preset = tmp_path / "lossy.yaml"
    preset.write_text(yaml.safe_dump({
        "description": "30 % loss, 20 ms latency, 10 ms jitter everywhere; Bus5 commands out 0.5-1.5 s",
        "faults": {"seed": 3, "links": [
            *({"link": link, "direction": direction, "loss_pct": 30, "latency_s": 0.02, "jitter_s": 0.01}
              for link, direction in (("inverter/bus3", "both"), ("inverter/bus5", "uplink"),
                                      ("meter/bus4", "uplink"), ("meter/bus6", "uplink"))),
            {"link": "inverter/bus5", "direction": "downlink", "latency_s": 0.02, "jitter_s": 0.01,
             "outages": [{"from_s": 0.5, "to_s": 1.5}]}]}}))
    out = tmp_path / "exp"
    env = dict(os.environ, ROS_DOMAIN_ID=str(171 + os.getpid() % 25))
    done = run_pvq("experiment", "comm-loss", "variable_load", "--faults", str(preset), "--fallbacks", "fixed_pf",
                   "--local", "volt_var", "--pace", "lockstep", "--out", str(out), "--no-plots", timeout=RUN_TIMEOUT_S,
                   env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    doc = json.loads((out / "experiment.json").read_text())
    assert [r["variant"] for r in doc["records"]] == ["lossy__fixed_pf"]
    record = doc["records"][0]
    assert RECORD_KEYS <= set(record) and record["fault"] == "lossy" and record["fallback"] == "fixed_pf"
    base = doc["baselines"]
    assert set(base) == {"full_communication_opf", "no_support_opf_voltage", "no_support_case_voltage"}
    assert base["no_support_case_voltage"]["energy_loss_kwh"] > base["full_communication_opf"]["energy_loss_kwh"] * 1.05
    # the OPF's own voltage with no Q support lies between: part of the saving is the substation setpoint
    assert (base["full_communication_opf"]["energy_loss_kwh"] < base["no_support_opf_voltage"]["energy_loss_kwh"]
            < base["no_support_case_voltage"]["energy_loss_kwh"])
    assert doc["saving_split"]["voltage_setpoint_share_pct"] is not None
    assert record["saving_kept_opf_voltage_pct"] is not None and record["saving_kept_case_voltage_pct"] is not None
    assert "fixed_pf" in record["modes_seen"] and record["fallback_s"] > 0.1
    assert record["recovery_mode_s"] is not None
    assert 0.0 < record["recovery_mode_s"] <= RECOVERY_BOUND_S, record["recovery_mode_s"]
    assert record["recovered"] and record["recovery_s"] is not None
    assert 0.0 < record["recovery_s"] <= OPTIMUM_RECOVERY_BOUND_S, record["recovery_s"]
    assert record["max_command_age_s"] > 0.75            # the downlink outage outlived the reversion timer
    assert record["link_state_messages"] > 0 and record["dropped_messages"] > 0
    rows = [line.split() for line in (out / "experiment.txt").read_text().splitlines()]
    assert any(row[:2] == ["lossy", "fixed_pf"] for row in rows if len(row) > 2)
    assert any(row[:2] == ["local", "volt_var"] for row in rows if len(row) > 2)
    # the local strategy: no dispatcher, every inverter on Volt-VAR from t = 0, with the record's named fields
    [local] = doc["local_strategies"]
    assert RECORD_KEYS <= set(local) and local["variant"] == "local_volt_var" and local["kind"] == "local"
    assert local["fault"] is None and local["fallback"] == "volt_var" and not local["failed"]
    assert local["modes_seen"] == ["volt_var"] and local["max_command_age_s"] is None
    assert local["recovery_s"] is None and local["fallback_s"] > 0.9 * 2 * 2.0        # 2 inverters x 2 s
    assert local["energy_loss_kwh"] > base["full_communication_opf"]["energy_loss_kwh"]
    assert local["utility_q_mvarh"] is not None and local["loss_vs_opf_pct"] is not None

    states = messages(out / "lossy__fixed_pf" / "bag", "/faults/link_state")
    downlink5 = [s for s in states if s.link == "inverter/bus5" and s.direction == "downlink"]
    assert any(s.state == 1 for s in downlink5), "no STATE_DOWN report of the Bus5 downlink outage"
    uplinks = [s for s in states if s.direction == "uplink"]
    assert uplinks and max(s.dropped for s in uplinks) > 0 and all(s.loss_pct == 30.0 for s in uplinks)
