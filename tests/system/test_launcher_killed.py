"""A SIGKILLed launcher leaves no node behind: each node process ends with it (PR_SET_PDEATHSIG, the contract's
``end_with_launcher``), so that none goes on writing on the run's domain into a later run."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from tests.system.helpers import Launched, domain_ids, run_processes

pytestmark = pytest.mark.ros

domain_id = domain_ids(11, 60, offset=37)
GONE_WITHIN_S = 30.0


def test_the_nodes_end_when_the_launcher_is_killed(tmp_path: Path):
    out = tmp_path / "run"
    run = Launched("run", "variable_load", "--domain-id", str(domain_id()), "--out", str(out), "--no-plots",
                   "--rtf", "1", "--set", "duration_s=60")
    try:
        run.wait_for_sim_time(1.0, 240)
        before = run_processes(out)
        assert len(before) >= 8, before                 # every node of the run, the recorder among them
        os.kill(run.proc.pid, signal.SIGKILL)
        run.proc.wait(timeout=10)
        deadline = time.monotonic() + GONE_WITHIN_S
        while run_processes(out) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = run_processes(out)
    finally:
        run.kill()
        for pid in run_processes(out):
            os.kill(pid, signal.SIGKILL)
    assert left == {}, left
