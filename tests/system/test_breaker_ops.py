"""Signed breaker operations against a real run (issue 16): ``pvq breaker`` calls the meter's service while
``pvq run variable_load`` runs (90 s at real-time factor 1, so that six calls on a slow host end inside it;
after the thesis' own switching at 1.1 s BRK4a is
open and BRK4b closed, and the scenario interlocks them).

- An anonymous call (no keys) is refused as unauthenticated, one signed with another run's session as forged;
  both are security events of the meter, and neither changes a breaker.
- The operator of the run's keystore (``--run``) cannot close BRK4a while BRK4b is closed (the interlock), can
  open BRK4b and then close BRK4a; the meter logs who did it; the meter's telemetry shows the load moved back.
- Role rights (``security.operators``: ``operator`` may operate bus 4, ``alice`` bus 6 only): alice's signed
  request at bus 4 is refused as not permitted.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.system.helpers import Launched, domain_ids, read_log, read_summary, run_pvq

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 300
CALL_TIMEOUT_S = 60
domain_id = domain_ids(11, 60, offset=31)


def test_breaker_requests_must_be_an_operators_and_keep_the_interlock(tmp_path: Path):
    domain = domain_id()
    out = tmp_path / "run"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    run = Launched("run", "variable_load", "--domain-id", str(domain), "--out", str(out), "--no-plots",
                   "--pace", "realtime", "--rtf", "1", "--set", "duration_s=90",
                   "--set", "security.operators={operator: [4], alice: [6]}")
    try:
        run.wait_for_sim_time(5.0, RUN_TIMEOUT_S)          # the thesis' switching at 1.1 s is done

        def breaker(*args: str):
            return run_pvq("breaker", "4", *args, "--timeout", "20", timeout=CALL_TIMEOUT_S, env=env)

        anonymous = breaker("BRK4a", "close")
        assert anonymous.returncode == 1 and "refused: unauthenticated: no auth_tag" in anonymous.stdout, \
            anonymous.stdout + anonymous.stderr
        interlocked = breaker("BRK4a", "close", "--run", str(out))
        assert interlocked.returncode == 1, interlocked.stdout + interlocked.stderr
        assert "interlock: closing BRK4a would leave BRK4a and BRK4b closed together" in interlocked.stdout
        assert "signed by operator operator" in interlocked.stdout
        opened = breaker("BRK4b", "open", "--run", str(out))
        assert opened.returncode == 0 and "done: BRK4b open (now open)" in opened.stdout, opened.stdout + opened.stderr
        closed = breaker("BRK4a", "close", "--run", str(out))
        assert closed.returncode == 0 and "(now closed)" in closed.stdout, closed.stdout + closed.stderr
        other_run = breaker("BRK4a", "open", "--keystore", str(out / "run.keys.json"), "--session", "ab" * 16)
        assert other_run.returncode == 1 and "refused: forged" in other_run.stdout, other_run.stdout
        alice = breaker("BRK4a", "open", "--run", str(out), "--operator", "alice")
        assert alice.returncode == 1, alice.stdout + alice.stderr
        assert "refused: not permitted: operator alice may not operate the breakers of bus 4" in alice.stdout
        code, stderr = run.finish(RUN_TIMEOUT_S)
    finally:
        run.kill()
    assert code == 0, stderr[-3000:]
    summary = read_summary(out)
    rows = {(r["reporter"], r["kind"], r["source"]): r for r in summary["security_events"]["events"]}
    refused = rows[("meter_bus4", "breaker_refused", "/meter/bus4/operate_breaker")]
    assert refused["count"] == 3 and "an unnamed caller: unauthenticated" in refused["detail"], refused
    log = read_log(out, "meter_bus4")
    assert "operate_breaker BRK4b open by operator operator (signed): ok" in log, log[-3000:]
    assert "operate_breaker BRK4a close by operator operator (signed): ok" in log, log[-3000:]
    assert "from an unnamed caller refused: unauthenticated" in log
    # BRK4a's 3 MW, BRK4b's 1 MW after 1.1 s, nothing while the operator had both open, then 3 MW again
    bus4 = summary["meters"]["4"]["p_mw"]
    assert bus4["min"] == pytest.approx(0.0) and bus4["max"] == pytest.approx(3.0), bus4
