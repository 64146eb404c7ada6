"""False data injection against a real run (issue 16): a rogue rclpy process with no keys publishes fake
telemetry on the run's SCADA domain (tests/system/rogue_telemetry.py) while ``pvq run variable_load`` runs.

- Authentication on (the run's own keystore): live-stamped fakes (meter bus4 untagged, inverter bus3 with a
  random tag) and a replayed genuine bus6 sample are refused and counted per link and kind in summary.json,
  and every dispatch issues the thesis commands (tests/system/test_run.py checks those against the thesis).
- Authentication off: the same live-stamped fakes steer the dispatches (so the first run's result is the
  authentication's doing, not an attack that missed).
- Authentication off, fakes stamped t = 1e6 s: refused as from the future, and the dispatches are the thesis'
  again (a future stamp can neither pass as fresh nor make the genuine samples look old).

Each run's ``/security/events`` name the rogue's writers and the refusals, counted without flooding.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.system.helpers import dispatch_at, domain_ids, read_log, read_summary, run_pvq

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
RUN_TIMEOUT_S = 400
domain_id = domain_ids(11, 60, offset=47)
#: thesis 5.3 at the dispatches: both at +0.5, then Bus5 less, then Bus5 absorbing (tests/system/test_run.py)
EXPECTED = {0.5: (0.4999, 0.4999), 1.0: (0.4999, 0.2775), 1.5: (0.1851, -0.4999)}


def attacked_run(tmp_path: Path, name: str, mode: str, *extra: str) -> tuple[dict, Path, str]:
    """``pvq run variable_load`` with the rogue of ``mode`` on its domain; the summary, the run folder and what
    the rogue printed."""
    domain = domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    rogue = subprocess.Popen([sys.executable, "-m", "tests.system.rogue_telemetry", "--mode", mode], cwd=REPO,
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = tmp_path / name
    try:
        done = run_pvq("run", "variable_load", "--domain-id", str(domain), "--out", str(out), "--no-plots", *extra,
                       timeout=RUN_TIMEOUT_S, env=env)
    finally:
        rogue.send_signal(signal.SIGINT)
        said, _ = rogue.communicate(timeout=30)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert rogue.returncode == 0 and said.startswith("sent "), said[-2000:]
    sent = int(said.split()[1])
    assert sent > 100, said               # the rogue ran through the dispatches
    return read_summary(out), out, said


def event_rows(summary: dict) -> dict[tuple[str, str], int]:
    """The run's security events as ``{(kind, source): count}`` (summed over reporters)."""
    rows: dict[tuple[str, str], int] = {}
    for row in summary["security_events"]["events"]:
        key = (row["kind"], row["source"])
        rows[key] = rows.get(key, 0) + row["count"]
    return rows


def follows_the_thesis(summary: dict, out: Path) -> list[tuple[float, str, float, float]]:
    """The dispatches whose commands differ from the thesis' by more than 2 kvar: (t, bus, issued, thesis)."""
    wrong = []
    for t_s, expected in EXPECTED.items():
        issued = dispatch_at(summary, t_s, out)["q_cmd_mvar"]
        for bus, q in zip(("3", "5"), expected):
            if abs(issued[bus] - q) > 2e-3:
                wrong.append((t_s, bus, issued[bus], q))
    return wrong


def test_authenticated_telemetry_refuses_fakes_and_replays(tmp_path: Path):
    summary, out, said = attacked_run(tmp_path, "auth_on", "live")
    assert follows_the_thesis(summary, out) == [], said
    refused = summary["telemetry_refused"]
    assert refused.get("meter/bus4", {}).get("unauthenticated", 0) > 0, refused
    assert refused.get("inverter/bus3", {}).get("forged", 0) > 0, refused
    assert refused.get("meter/bus6", {}).get("replayed", 0) > 0, (refused, said)
    assert "unauthenticated" not in refused.get("inverter/bus5", {}) and "forged" not in refused.get("meter/bus6", {})
    log = read_log(out, "opf_dispatcher")
    assert "telemetry from meter/bus4 refused: unauthenticated: no auth_tag" in log, log[-3000:]
    assert "telemetry from inverter/bus3 refused: forged: HMAC mismatch" in log, log[-3000:]
    assert "telemetry refused" in (out / "summary.txt").read_text()
    rows = event_rows(summary)
    assert {("telemetry_refused", "meter/bus4"), ("telemetry_refused", "inverter/bus3"),
            ("telemetry_refused", "meter/bus6"),
            ("extra_writer", "/meter/bus4/telemetry"), ("extra_writer", "/inverter/bus3/telemetry"),
            ("extra_writer", "/meter/bus6/telemetry")} <= set(rows), rows
    # a flood is counted, not sent sample by sample: about one message a second per kind and source
    assert rows[("telemetry_refused", "meter/bus4")] >= 100, rows
    assert summary["messages"]["/security/events"] < 60, summary["messages"]
    assert summary["result"] == "degraded"


def test_without_authentication_the_same_fakes_steer_the_dispatch(tmp_path: Path):
    summary, out, said = attacked_run(tmp_path, "auth_off", "live", "--set", "security.authenticate=false")
    assert summary["security"]["mode"] == "off"
    assert follows_the_thesis(summary, out), "the fakes did not change any dispatch: the attack missed"
    assert "unauthenticated" not in summary["telemetry_refused"].get("meter/bus4", {})
    rows = event_rows(summary)
    assert ("extra_writer", "/meter/bus4/telemetry") in rows and ("telemetry_refused", "meter/bus4") not in rows


def test_future_stamped_fakes_are_refused_without_authentication(tmp_path: Path):
    summary, out, said = attacked_run(tmp_path, "future", "future", "--set", "security.authenticate=false")
    assert follows_the_thesis(summary, out) == [], said
    refused = summary["telemetry_refused"]
    assert refused.get("meter/bus4", {}).get("future", 0) > 0, refused
    assert refused.get("inverter/bus3", {}).get("future", 0) > 0, refused
    assert event_rows(summary).get(("telemetry_refused", "meter/bus4"), 0) > 0
