"""The ROS verbs on a running run (issue 19): `pvq node list` sees every node of the run each time it is asked,
`pvq topic info` counts a topic's endpoints and shows their QoS, `pvq param list/get` read a node's parameters,
`pvq service list/call` find and call the breaker service (unsigned: refused, and said so), `pvq topic pub`
reaches `pvq topic echo`; what is not there is one line."""

from __future__ import annotations

import os
from pathlib import Path

from tests.system.helpers import Launched, domain_ids, run_pvq

import pytest

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 300
CALL_TIMEOUT_S = 60
domain_id = domain_ids(11, 60, offset=59)
NODES = {"/scenario_clock", "/feeder_solver", "/inverter_bus3", "/inverter_bus5", "/meter_bus2", "/meter_bus4",
         "/meter_bus6", "/opf_dispatcher", "/recorder"}


def pvq_lines(stderr: str) -> list[str]:
    """``stderr`` without Fast DDS's own log lines: with many participants of one domain starting at once its
    shared-memory transport may log a port it could not lock ("RTPS_TRANSPORT_SHM Error ... open_and_lock_file
    failed", seen once in CI) and go on over another; that line is the middleware's, not pvq's."""
    return [line for line in stderr.strip().splitlines() if "RTPS_" not in line]


def test_node_list_topic_info_and_parameters_of_a_running_run(tmp_path: Path, monkeypatch):
    domain = domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))        # the background echo below joins the run's domain
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    # long enough to outlast every call below (killed at the end): each call is a fresh participant taking 3-8 s
    # on a busy host, and with 60 s of sim time the run had ended before the last ones came (3 of 5 runs here);
    # the calls start with the clock, not at the first progress line (a quarter of the duration)
    run = Launched("run", "variable_load", "--domain-id", str(domain), "--out", str(tmp_path / "run"), "--no-plots",
                   "--pace", "realtime", "--rtf", "1", "--set", "duration_s=300")
    try:
        run.wait_for_line("starting the clock", RUN_TIMEOUT_S)

        def pvq(*args: str):
            return run_pvq(*args, timeout=CALL_TIMEOUT_S, env=env)

        for _ in range(3):                    # each a fresh participant: the whole graph every time
            listed = pvq("node", "list")
            assert listed.returncode == 0 and NODES <= set(listed.stdout.split()), listed.stdout + listed.stderr

        info = pvq("topic", "info", "/grid/state")
        assert info.returncode == 0, info.stderr
        assert info.stdout.splitlines()[:2] == ["Type: pvq_msgs/msg/FeederState", "Publisher count: 1"]
        verbose = pvq("topic", "info", "-v", "/inverter/bus5/q_cmd")
        assert verbose.returncode == 0, verbose.stderr
        text = verbose.stdout
        assert "Publisher count: 1" in text and "Node name: opf_dispatcher" in text
        assert "Node name: inverter_bus5" in text
        assert "Endpoint type: PUBLISHER" in text and "Reliability: RELIABLE" in text
        assert "Durability: TRANSIENT_LOCAL" in text
        missing = pvq("topic", "info", "/no/such", "--discovery-timeout", "1")
        assert missing.returncode == 1 and len(pvq_lines(missing.stderr)) == 1, missing.stderr

        params = pvq("param", "list", "/opf_dispatcher")
        assert params.returncode == 0 and params.stdout.startswith("/opf_dispatcher:\n"), params.stderr
        assert "  period_s" in params.stdout.splitlines() and "  plant_buses" in params.stdout.splitlines()
        period = pvq("param", "get", "/opf_dispatcher", "period_s")
        assert period.returncode == 0 and period.stdout == "Double value is: 0.25\n", period.stdout + period.stderr
        buses = pvq("param", "get", "opf_dispatcher", "plant_buses", "--hide-type")
        assert buses.stdout == "[3, 5]\n", buses.stdout + buses.stderr
        unset = pvq("param", "get", "/opf_dispatcher", "no_such_parameter")
        assert unset.returncode == 1 and unset.stdout == "Parameter not set.\n"
        services = pvq("service", "list", "-t", "--spin-time", "3")   # once seen with 1 of the 3 meters' services
        assert "/meter/bus4/operate_breaker [pvq_msgs/srv/OperateBreaker]" in services.stdout.splitlines()
        assert not [n for n in services.stdout.splitlines() if "/get_parameters" in n]
        called = pvq("service", "call", "/meter/bus4/operate_breaker", "pvq_msgs/srv/OperateBreaker",
                     "{breaker: BRK4a, action: 1}", "--timeout", "30")   # a fresh participant: discovery
        assert called.returncode == 0, called.stderr
        assert called.stdout.startswith("requester: making request: "
                                        "pvq_msgs.srv.OperateBreaker_Request(breaker='BRK4a'")
        assert "success=False" in called.stdout and "unauthenticated" in called.stdout, called.stdout

        # reliable and transient-local at both ends: the writer's match of the reader can come before the reader's
        # match of the writer, and a volatile reader that matches after the write need not be given it (the likely
        # cause of one CI failure under load, not reproduced here); a transient-local reader asks for it instead
        latched = ("--qos-reliability", "reliable", "--qos-durability", "transient_local")
        echo = Launched("topic", "echo", "/test/pub", "std_msgs/msg/Float64", "--once", "--timeout", "50", *latched)
        try:
            published = run_pvq("topic", "pub", "--once", "/test/pub", "std_msgs/msg/Float64", "{data: 2.5}",
                                "--discovery-timeout", "30", *latched, timeout=CALL_TIMEOUT_S, env=env)
            assert published.returncode == 0, published.stderr
            assert published.stdout == "publisher: beginning loop\npublishing #1: std_msgs.msg.Float64(data=2.5)\n\n"
        finally:
            code = echo.proc.wait(timeout=CALL_TIMEOUT_S)
            echoed = echo.proc.stdout.read()
        assert code == 0 and echoed == "data: 2.5\n---\n", echoed + "".join(echo.lines)

        nobody = pvq("param", "get", "/nobody", "x", "--timeout", "1")
        assert nobody.returncode == 1 and pvq_lines(nobody.stderr) == [
            f"pvq: error: no /nobody/get_parameters service within 1 s (ROS_DOMAIN_ID={domain}; is the run on "
            f"this domain?)"], nobody.stderr
    finally:
        run.kill()
