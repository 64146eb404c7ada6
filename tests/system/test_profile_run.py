"""A load following a profile table over real DDS (issue 17): the meter's telemetry and the grid follow a CSV.

variable_load with the Bus6 load taken from a CSV file step-held at 0.5 s and 1.5 s instead of its breakers, in
lock-step: every Bus6 telemetry sample carries the table's value at its stamp, and the dispatcher's inputs for
Bus6 change with it.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pvq_nodes.core.scenario import load_scenario
from tests.system.helpers import domain_ids, messages, read_summary, run_pvq

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 300
domain_id = domain_ids(201, 32, offset=13)
TABLE = "t_s,p6_mw,q6_mvar\n0,3.0,1.7\n0.5,2.0,0.4\n1.5,1.0,-0.6\n"


def _table_value(t_s: float) -> tuple[float, float]:
    return (3.0, 1.7) if t_s < 0.5 else (2.0, 0.4) if t_s < 1.5 else (1.0, -0.6)


def test_a_meter_follows_its_table(tmp_path: Path):
    (tmp_path / "bus6.csv").write_text(TABLE)
    base = yaml.safe_load(Path(load_scenario("variable_load").source).read_text())
    base["loads"] = [ld for ld in base["loads"] if ld["bus"] != 6] + [
        {"bus": 6, "profile": {"file": "bus6.csv", "p_column": "p6_mw", "q_column": "q6_mvar", "hold": "step"}}]
    path = tmp_path / "profiled.yaml"
    path.write_text(yaml.safe_dump(base, sort_keys=False))
    out = tmp_path / "run"
    done = run_pvq("run", str(path), "--pace", "lockstep", "--out", str(out), "--domain-id", str(domain_id()),
                   "--no-plots", timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    samples = messages(out / "bag", "/meter/bus6/telemetry")
    assert len(samples) > 50
    for m in samples:
        t_s = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        assert (m.p_mw, m.q_mvar) == pytest.approx(_table_value(t_s), abs=1e-9), t_s
    summary = read_summary(out)
    seen = {round(d["inputs"]["loads"]["6"][0], 6) for d in summary["dispatches"]}
    assert {3.0, 2.0, 1.0} <= seen, seen
