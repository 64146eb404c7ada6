"""Writers where only pvq's owners write, against a real run (issue 16): a rogue rclpy process with no keys
(tests/system/rogue_writers.py) writes ``/clock`` at t = 1000 s and ``/grid/state`` at 1.10 pu on the run's
SCADA domain and offers meter bus4's telemetry without the supervised QoS, while ``pvq run variable_load`` runs.

- The run's time and grid are the physics plane's: it ends at its 2 s, every dispatch issues the thesis'
  commands, and the recorded voltages and losses are the real ones (the bag takes ``/grid/state`` from the
  physics plane), not the fakes.
- The dispatcher keeps supervising meter bus4; the incompatible writer's untagged fakes are heard on a second
  reader and refused.
- ``/security/events`` (in the bag) and the summary name the three writers, and the result says so.

A second rogue joins the run's physics domain itself and writes ``/clock`` and made-up time beacons at
t = 1000 s there, and a ``/grid/state``: every node takes its time only from the clock's tagged beacons, so the
run's time does not move, and the writers and the refused beacons are reported.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from pvq_nodes.process.contract import physics_domain_id
from tests.system.helpers import dispatch_at, domain_ids, read_log, read_summary, run_pvq

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
RUN_TIMEOUT_S = 400
domain_id = domain_ids(11, 60, offset=23)
#: thesis 5.3 at the dispatches (tests/system/test_run.py)
EXPECTED = {0.5: (0.4999, 0.4999), 1.0: (0.4999, 0.2775), 1.5: (0.1851, -0.4999)}


def run_beside_rogue(tmp_path: Path, *, physics: bool) -> tuple[Path, dict]:
    """``pvq run variable_load`` on a domain of its own while tests/system/rogue_writers.py runs on that domain
    (``physics``: on its physics domain, with ``--physics``); the run's folder and summary once both ended
    cleanly."""
    domain = domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    rogue_env = dict(env, ROS_DOMAIN_ID=str(physics_domain_id(domain))) if physics else env
    rogue = subprocess.Popen([sys.executable, "-m", "tests.system.rogue_writers", *(["--physics"] if physics else [])],
                             cwd=REPO, env=rogue_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = tmp_path / "attacked"
    try:
        done = run_pvq("run", "variable_load", "--domain-id", str(domain), "--out", str(out), "--no-plots",
                       timeout=RUN_TIMEOUT_S, env=env)
    finally:
        rogue.send_signal(signal.SIGINT)
        said, _ = rogue.communicate(timeout=30)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    assert rogue.returncode == 0 and said.splitlines()[-1].startswith("sent "), said[-2000:]
    return out, read_summary(out)


def assert_thesis_dispatches(out: Path, summary: dict) -> None:
    """Every dispatch issued the thesis' commands (EXPECTED) at its time, none after the run's end."""
    for t_s, expected in EXPECTED.items():
        issued = dispatch_at(summary, t_s, out)["q_cmd_mvar"]
        assert [issued["3"], issued["5"]] == pytest.approx(list(expected), abs=2e-3), (t_s, issued)
    assert max(d["t_s"] for d in summary["dispatches"]) <= summary["duration_s"] + 1e-9


def test_rogue_clock_grid_state_and_an_incompatible_writer_are_reported_and_change_nothing(tmp_path: Path):
    out, summary = run_beside_rogue(tmp_path, physics=False)
    # nothing of the fakes reached the run
    assert_thesis_dispatches(out, summary)
    assert summary["v_max_pu"] < 1.09 and summary["energy_losses_kwh"] > 0.05, summary
    # the incompatible writer is heard beside the supervised reader, and its untagged fakes refused
    assert summary["telemetry_refused"].get("meter/bus4", {}).get("unauthenticated", 0) > 0, summary

    # ... and all of it was seen
    events = summary["security_events"]
    rows = {(r["reporter"], r["kind"], r["source"]) for r in events["events"]}
    assert ("scenario_clock", "extra_writer", "/clock") in rows, events
    assert ("feeder_solver", "extra_writer", "/grid/state") in rows, events
    assert ("opf_dispatcher", "extra_writer", "/meter/bus4/telemetry") in rows, events
    assert ("opf_dispatcher", "incompatible_writer", "/meter/bus4/telemetry") in rows, events
    assert ("opf_dispatcher", "telemetry_refused", "meter/bus4") in rows, events
    assert all("rogue_writers" in r["detail"] for r in events["events"] if r["kind"] == "extra_writer"), events
    assert summary["result"] == "degraded" and any(
        reason.startswith("security events") for reason in summary["degraded_reasons"]), summary["result"]
    assert "security events" in (out / "summary.txt").read_text()
    assert summary["messages"].get("/security/events", 0) >= 4
    log = read_log(out, "opf_dispatcher")
    assert "stays supervised" in log and "now heard without" not in log, log[-3000:]


def test_rogue_time_on_the_physics_plane_is_refused_by_every_node(tmp_path: Path):
    out, summary = run_beside_rogue(tmp_path, physics=True)
    assert_thesis_dispatches(out, summary)           # every dispatch at its time, the thesis' commands
    events = summary["security_events"]
    rows = {(r["reporter"], r["kind"], r["source"]) for r in events["events"]}
    assert ("scenario_clock", "extra_writer", "/clock") in rows, events
    assert ("scenario_clock", "extra_writer", "/physics/time_beacon") in rows, events
    assert ("feeder_solver", "extra_writer", "/grid/state") in rows, events
    refusing = {r["reporter"] for r in events["events"] if r["kind"] == "clock_refused"}
    # one reporter per process: the dispatcher, the feeder solver, both inverters, all three meters
    assert refusing == {"opf_dispatcher", "feeder_solver", "inverter_bus3", "inverter_bus5", "meter_bus2",
                        "meter_bus4", "meter_bus6"}, events
    assert all("forged" in r["detail"] for r in events["events"] if r["kind"] == "clock_refused"), events
    assert summary["result"] == "degraded"
    for node in ("opf_dispatcher", "inverter_bus5", "meter_bus4"):
        assert "sim time from the clock's authenticated beacons" in read_log(out, node), node
