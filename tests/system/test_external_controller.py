"""External controllers over real DDS (issue 18, docs/controllers.md "External controllers"):
``pvq run variable_load --set dispatch.mode=external`` with a controller node of the user's.

- The shipped example node (launch_scripts/examples/external_controller.py), started from the run's
  controller.json only, commands both inverters with a share of their headroom; they follow it (signed with
  the controller's key of the run's session) and the run is ok.
- The controller of docs/controllers.md, taken from the doc alone (its own QoS and HMAC tags), is followed.
- A controller written as the issue's new user wrote one, with a default ``QoSProfile(depth=10)`` writer, is
  heard by nobody: the inverters report an ``incompatible_writer`` security event and the run is degraded,
  naming each inverter that never followed a command.
- A controller with the right QoS but unsigned commands: ``command_refused`` (unauthenticated), degraded.
- No controller at all: the run fails after ``dispatch.wait_for_controller_s``, naming it.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.system.helpers import Launched, domain_ids, read_summary, run_pvq

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "launch_scripts" / "examples" / "external_controller.py"
RUN_TIMEOUT_S = 300
CONTRACT_WAIT_S = 120
domain_id = domain_ids(11, 60, offset=53)
NAME = "half_headroom"

#: a controller node as a new user writes one from rclpy's tutorials: default QoS, or the right QoS but no tags
NAIVE_CONTROLLER = r'''
import json, sys, time
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from pvq_msgs.msg import ReactivePowerCommand
from pvq_nodes.ros.qos import COMMAND_WRITER_QOS, with_deadline

contract = json.load(open(sys.argv[-1]))
right_qos = sys.argv[1] == "right_qos"
rclpy.init(domain_id=contract["domain_id"])
node = rclpy.create_node(contract["controller"], parameter_overrides=[Parameter("use_sim_time", value=True)])
offered = contract["qos"]
qos = (with_deadline(COMMAND_WRITER_QOS, offered["deadline_s"], offered["liveliness_lease_s"] or None) if right_qos
       else QoSProfile(depth=10))
pubs = {p["bus"]: node.create_publisher(ReactivePowerCommand, p["command"], qos) for p in contract["plants"]}
state = {"seq": 0}

def send():
    state["seq"] += 1
    for bus, pub in pubs.items():
        msg = ReactivePowerCommand(target_bus=bus, q_mvar=0.2, sequence=state["seq"], valid_for_s=1.0,
                                   dispatch_id=state["seq"])
        msg.issue_time = node.get_clock().now().to_msg()
        msg.header.stamp = msg.issue_time
        pub.publish(msg)

node.create_timer(0.25, send)
end = time.monotonic() + 60
while time.monotonic() < end and node.get_clock().now().nanoseconds < contract["duration_s"] * 1e9:
    rclpy.spin_once(node, timeout_sec=0.1)
'''


#: the degraded reasons of a real-time run the host held up (docs/realtime-health.md): no fault of the controller
BEHIND = re.compile(r"(/\S+: \d+ of \d+ samples recorded|clock: lagged)")


def assert_followed_and_healthy(summary: dict) -> None:
    """The run is ok, or degraded only because the loaded host held the real-time run up: never for a security
    event or an inverter that did not follow the controller."""
    reasons = summary["degraded_reasons"]
    assert summary["result"] in ("ok", "degraded") and all(BEHIND.match(r) for r in reasons), reasons


def _external_run(tmp_path: Path, controller: list[str] | None, *extra: str) -> tuple[int, str, Path, str]:
    """``pvq run variable_load`` in mode external with ``controller`` (argv; the contract's path appended)
    started once the run has written its contract; the exit code, stderr, output folder and controller output."""
    out = tmp_path / "external"
    run = Launched("run", "variable_load", "--set", "dispatch.mode=external", "--set",
                   f"dispatch.controller={NAME}", *extra, "--out", str(out), "--domain-id", str(domain_id()),
                   "--no-plots")
    ctl = None
    try:
        contract = out / "controller.json"
        run.wait_for(contract.exists, CONTRACT_WAIT_S, "controller.json")
        if controller is not None:
            ctl = subprocess.Popen([*controller, str(contract)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   text=True, env=dict(os.environ))
        code, stderr = run.finish(RUN_TIMEOUT_S)
        said = ""
        if ctl is not None:
            said = ctl.communicate(timeout=60)[0]
        return code, stderr, out, said
    finally:
        run.kill()
        if ctl is not None and ctl.poll() is None:
            ctl.kill()
            ctl.wait()


def test_the_example_node_commands_the_run_over_the_contract(tmp_path: Path):
    code, stderr, out, said = _external_run(tmp_path, [sys.executable, str(EXAMPLE), "--share", "0.5",
                                                       "--contract"])
    assert code == 0, stderr + said
    contract = json.loads((out / "controller.json").read_text())
    assert contract["controller"] == NAME and contract["authentication"]["key"] == f"controller/{NAME}"
    assert len(contract["authentication"]["session"]) == 32 and (out / "controller.json").stat().st_mode & 0o077 == 0
    summary = read_summary(out)
    assert_followed_and_healthy(summary)
    assert summary["dispatch_mode"] == "external" and "opf_dispatcher" not in summary["nodes"]
    plants = summary["external_controller"]["plants"]
    for bus in ("3", "5"):
        assert plants[bus]["commands_recorded"] >= 4 and plants[bus]["followed_share"] > 0.5, plants
        # irradiance ~0: the headroom is the whole 0.5 MVA, and half of it is what the inverter ends up at
        assert summary["inverters"][bus]["q_mvar"]["max"] == pytest.approx(0.25, abs=0.005)
    assert "dispatch" in said and "Mvar" in said


def test_the_controller_written_from_the_doc_alone_is_followed(tmp_path: Path):
    """docs/controllers.md's raw controller (rclpy, pvq_msgs and the standard library: its own QoS and tags)."""
    doc = (REPO / "docs" / "controllers.md").read_text()
    script = tmp_path / "raw_controller.py"
    script.write_text(re.search(r"```python\n(# raw_controller\.py.*?)```", doc, re.S).group(1))
    code, stderr, out, said = _external_run(tmp_path, [sys.executable, str(script)])
    assert code == 0, stderr + said
    summary = read_summary(out)
    assert_followed_and_healthy(summary)
    for bus in ("3", "5"):
        assert summary["external_controller"]["plants"][bus]["followed_share"] > 0.5
        assert summary["inverters"][bus]["q_mvar"]["min"] == pytest.approx(-0.1, abs=0.002)


def test_a_default_qos_controller_is_reported_not_silently_ignored(tmp_path: Path):
    code, stderr, out, said = _external_run(tmp_path, [sys.executable, "-c", NAIVE_CONTROLLER, "default_qos"])
    assert code == 0, stderr + said                              # degraded is not a failure
    summary = read_summary(out)
    reasons = summary["degraded_reasons"]
    assert summary["result"] == "degraded"
    assert any("incompatible_writer" in r and "/inverter/bus3/q_cmd" in r for r in reasons), reasons
    for bus in (3, 5):
        assert any(f"the inverter at bus {bus} never followed a command" in r for r in reasons), reasons
    log = (out / "logs" / "inverter_bus3.log").read_text()
    assert "offers QoS this device cannot take" in log and "controller.json" in log


def test_unsigned_commands_are_refused_loudly(tmp_path: Path):
    code, stderr, out, said = _external_run(tmp_path, [sys.executable, "-c", NAIVE_CONTROLLER, "right_qos"])
    assert code == 0, stderr + said
    summary = read_summary(out)
    reasons = summary["degraded_reasons"]
    assert any("command_refused" in r for r in reasons), reasons
    assert any("the inverter at bus 5 never followed a command" in r and "none taken" in r for r in reasons), reasons


def test_a_run_whose_controller_never_comes_fails_naming_it(tmp_path: Path):
    done = run_pvq("run", "variable_load", "--set", "dispatch.mode=external", "--set",
                   f"dispatch.controller={NAME}", "--set", "dispatch.wait_for_controller_s=3", "--out",
                   str(tmp_path / "alone"), "--domain-id", str(domain_id()), "--no-plots", timeout=RUN_TIMEOUT_S)
    assert done.returncode == 1, done.stderr
    assert f"the external controller '{NAME}' (dispatch.controller) did not join the ROS graph within 3 s" \
        in done.stderr


def test_the_example_says_so_when_its_run_is_gone(tmp_path: Path):
    """A contract left by a run that has ended: the example node finds no clock and ends with an error."""
    contract = {"format": "pvq-controller-contract", "version": 1, "controller": NAME, "domain_id": domain_id(),
                "duration_s": 2.0, "authentication": {"enabled": False}, "setpoint": "/substation/v_setpoint",
                "timing": {"period_s": 0.25, "first_at_s": 0.25, "command_valid_for_s": 1.0, "clock": "/clock"},
                "qos": {"deadline_s": 0.5, "liveliness_lease_s": 1.0},
                "plants": [{"bus": 3, "s_rating_mva": 0.5, "command": "/inverter/bus3/q_cmd",
                            "telemetry": "/inverter/bus3/telemetry"}]}
    path = tmp_path / "controller.json"
    path.write_text(json.dumps(contract))
    done = subprocess.run([sys.executable, str(EXAMPLE), "--contract", str(path), "--wait", "3"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and "no sim time on /clock" in done.stderr and str(path) in done.stderr, done.stderr
