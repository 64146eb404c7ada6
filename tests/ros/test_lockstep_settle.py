"""A lock-step clock whose graph does not settle fails the run instead of starting without a member.

The real scenario_clock process in lock-step, told to wait for one stepped node that never comes, with a short
``lockstep_settle_s``: it must publish no step, log which member is missing, and exit with
step_coordinator.UNSETTLED_EXIT_CODE once the limit has passed (a run that started anyway would not be
reproducible: docs/lockstep.md, "Before t = 0: settling").
"""

from __future__ import annotations

import time

import pytest

pytest.importorskip("rclpy")

from pvq_nodes.ros.step_coordinator import UNSETTLED_EXIT_CODE  # noqa: E402

pytestmark = pytest.mark.ros

SETTLE_S = 1.5


def test_an_unsettled_lockstep_clock_exits_without_a_step(processes):
    t0 = time.monotonic()
    clock = processes.python("-m", "pvq_nodes.nodes.scenario_clock_node", "--ros-args", "-p", "duration_s:=1.0",
                             "-p", "pace:=lockstep", "-p", "lockstep_members:=1",
                             "-p", f"lockstep_settle_s:={SETTLE_S}", name="clock")
    code = clock.wait(60.0)
    took_s = time.monotonic() - t0
    log = clock.stderr
    assert code == UNSETTLED_EXIT_CODE, log[-3000:]
    assert "the graph did not settle" in log and "0 of 1 stepped node(s) have reported" in log, log[-3000:]
    assert "starting at t = 0" not in log and "reached duration" not in log, log[-3000:]
    assert took_s > SETTLE_S, took_s
