"""scenario_clock held up (SIGSTOP, as an overloaded host would): sim time is dilated, never jumps.

The real clock process is stopped for 0.6 s of wall time mid-run; every /clock sample received afterwards is at
most ``max_jump_s`` (0.05 s) after the previous one, the run still ends at its duration, and the clock's log
counts the dilation.
"""

from __future__ import annotations

import signal
import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from pvq_nodes.report.realtime_health import clock_lag_from_log  # noqa: E402
from pvq_nodes.ros.convert import NS_PER_S  # noqa: E402
from pvq_nodes.ros.qos import CLOCK_QOS  # noqa: E402

pytestmark = pytest.mark.ros


def test_held_up_clock_dilates_instead_of_jumping(processes, probe):
    clock = processes.python("-m", "pvq_nodes.nodes.scenario_clock_node", "--ros-args", "-p", "duration_s:=3.0",
                             "-p", "real_time_factor:=1.0", "-p", "expected_subscribers:=1",
                             "-p", "max_jump_s:=0.05", name="clock")
    node = rclpy.create_node("_clock_test", context=probe.context)
    executor = SingleThreadedExecutor(context=probe.context)
    executor.add_node(node)
    seen: list[int] = []
    node.create_subscription(Clock, "/clock", lambda m: seen.append(m.clock.sec * NS_PER_S + m.clock.nanosec),
                             CLOCK_QOS)
    try:
        deadline = time.monotonic() + 60
        while not seen or seen[-1] < 1.0 * NS_PER_S:
            executor.spin_once(timeout_sec=0.01)
            assert time.monotonic() < deadline and clock.popen.poll() is None, clock.stderr[-2000:]
        clock.signal(signal.SIGSTOP)
        stop_until = time.monotonic() + 0.6
        while time.monotonic() < stop_until:
            executor.spin_once(timeout_sec=0.01)
        resumed_at = len(seen)
        clock.signal(signal.SIGCONT)
        while clock.popen.poll() is None:
            executor.spin_once(timeout_sec=0.01)
            assert time.monotonic() < deadline, "the clock did not end"
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
    finally:
        node.destroy_node()
        executor.shutdown()
    assert clock.popen.returncode == 0, clock.stderr[-2000:]
    # the clock publishes at most 0.05 s steps; the test's own best-effort subscription may miss a sample or two
    # on a loaded host, so a step seen here may be a few samples wide -- but never the 0.6 s the clock was stopped
    steps = [b - a for a, b in zip(seen[resumed_at - 1:], seen[resumed_at:]) if b > a]
    assert steps and max(steps) <= 0.2 * NS_PER_S, f"largest step after the stop: {max(steps) / NS_PER_S} s"
    assert seen[-1] == 3 * NS_PER_S
    assert "held up" in clock.stderr + clock.stdout
    # its largest lag behind real time is the stop (less one step), in sim seconds: what realtime_health reads
    lag = clock_lag_from_log(clock.stderr + clock.stdout)
    assert lag["dilations"] >= 1 and 0.5 <= lag["max_lag_s"] <= 5.0, lag
