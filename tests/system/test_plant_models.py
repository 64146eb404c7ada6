"""The inverter node running the detailed dq plant model (thesis chapter 2) inside a whole run.

Thesis section 5.1 with ``model: detailed``: under high irradiance the Bus3 plant delivers about the array's
maximum power, at Qcmd = 0 its reactive power at the PCC stays near zero (unity power factor), and the
low-irradiance Bus5 plant produces almost nothing.
"""

from __future__ import annotations

import pytest
import yaml

from pvq_nodes.core.pv_array import thesis_array
from pvq_nodes.core.scenario import shipped_scenarios
from tests.system.helpers import domain_ids, read_summary, run_pvq

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 400
#: A ROS_DOMAIN_ID of its own per run (201..232 as the other system tests, offset so that they rarely meet).
domain_id = domain_ids(201, 32, offset=8)


def test_constant_q_with_the_detailed_plant_model(tmp_path):
    spec = yaml.safe_load(shipped_scenarios()["constant_q"].read_text())
    for plant in spec["plants"]:
        plant["model"] = "detailed"
    scenario = tmp_path / "constant_q_detailed.yaml"
    scenario.write_text(yaml.safe_dump(spec))
    out = tmp_path / "run"

    proc = run_pvq("run", str(scenario), "--out", str(out), "--no-plots", "--domain-id", str(domain_id()),
                   timeout=RUN_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    summary = read_summary(out)
    bus3, bus5 = summary["inverters"]["3"], summary["inverters"]["5"]

    p_mpp_mw = thesis_array().max_power_point(1000.0, 25.0).p_mp_kw / 1e3
    s_mva = bus3["s_rating_mva"]
    # High irradiance: P close to the array's MPP (less inverter losses), never above the rating.
    assert 0.9 * p_mpp_mw <= bus3["p_mw"]["mean"] <= min(p_mpp_mw, s_mva)
    # Qcmd = 0: unity power factor at the PCC, |Q| below 1 % of S at every telemetry sample.
    assert max(abs(bus3["q_mvar"]["min"]), abs(bus3["q_mvar"]["max"])) < 0.01 * s_mva
    assert max(abs(bus5["q_mvar"]["min"]), abs(bus5["q_mvar"]["max"])) < 0.01 * s_mva
    # Minimal irradiance at Bus5: essentially no real power.
    assert abs(bus5["p_mw"]["mean"]) < 0.05 * s_mva
    assert bus3["max_capability_excess_mvar"] <= 1e-6
