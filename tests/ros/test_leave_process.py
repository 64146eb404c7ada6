"""A node process leaves without a DDS teardown (node_main.leave_process): stopped by SIGINT as the launcher stops
it, it runs its nodes' ``close()`` and exits with code 0 at once, and never calls ``destroy_node`` (which in Fast
DDS 3.2 can block for good, eProsima/Fast-DDS#6502; here it would block for good, so the test would time out).
Its output, Python's and rcutils' (C stdio), is all in the pipe although the process skips interpreter
finalisation. The launcher's graph watcher child leaves the same way when its pipe closes, without closing
its watcher.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.ros

#: Well under the 5 s a graceful teardown got before it was cut short (the old limit): leaving takes ms.
LEAVE_BOUND_S = 3.0

CLOSES_BUT_NEVER_DESTROYS = """
import sys, time
import rclpy
from rclpy.node import Node
from pvq_nodes.ros.node_main import serve

class Node1(Node):
    def __init__(self):
        super().__init__("leaves_without_teardown")
        self.spinning = False
        self.create_timer(0.05, self.tick)
    def tick(self):
        if not self.spinning:
            self.spinning = True
            print("spinning", flush=True)
    def close(self):
        print("closed")                         # not flushed: leave_process must flush it
        sys.stderr.write("stderr after close")  # nor this
    def destroy_node(self):
        while True:            # stands for a teardown blocked inside rcl / DDS
            time.sleep(0.05)

rclpy.init()
serve(lambda: [Node1()])
print("serve returned")        # it must not: the process ends inside serve
"""


def test_a_node_process_closes_its_nodes_and_leaves_without_destroying_them(ros_domain):
    proc = subprocess.Popen([sys.executable, "-c", CLOSES_BUT_NEVER_DESTROYS], env=ros_domain,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "spinning"   # its first timer call: the executor spins
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        out, err = proc.communicate(timeout=30)
        took_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err[-3000:]
    assert "closed" in out and "serve returned" not in out, out
    assert err.endswith("stderr after close"), err[-3000:]
    assert took_s < LEAVE_BOUND_S, took_s


#: A node whose constructor fails with a configuration error: exit code 2 and one line, still without teardown.
FAILS_TO_BUILD = """
import rclpy
from pvq_nodes.ros.node_main import NodeConfigError, serve

def build():
    raise NodeConfigError("parameter 'bus' must be > 0, got -1", node_name="bad_node")

rclpy.init()
serve(build)
"""


def test_a_node_that_fails_to_build_exits_2_with_one_line(ros_domain):
    done = subprocess.run([sys.executable, "-c", FAILS_TO_BUILD], env=ros_domain, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2, done.stderr[-3000:]
    assert done.stderr.strip().splitlines()[-1] == "bad_node: error: parameter 'bus' must be > 0, got -1"


#: Runs the launcher's real graph watcher child (``sys.argv[2]``: the code :class:`RemoteGraphWatcher` passes
#: after ``-c``), with a watcher whose close would block for good.
WATCHER_WHOSE_CLOSE_HANGS = """
import sys, time
import pvq_nodes.launch.graph_watcher as graph_watcher
def close(self):
    print("watcher close", file=sys.stderr, flush=True)
    while True:                # stands for a participant's teardown blocked inside Fast DDS
        time.sleep(0.05)
graph_watcher.GraphWatcher.close = close
exec(sys.argv[2])
"""


def test_the_launchers_graph_watcher_leaves_without_teardown_when_its_pipe_closes(ros_domain, tmp_path):
    from pvq_nodes.launch.graph_watcher import RemoteGraphWatcher

    patch = tmp_path / "hanging_watcher.py"
    patch.write_text(WATCHER_WHOSE_CLOSE_HANGS)
    python = tmp_path / "python"   # the interpreter the watcher is started with: ours, patched as above
    python.write_text(f"#!/bin/sh\nexec {sys.executable} {patch} \"$@\"\n")
    python.chmod(0o755)
    log = tmp_path / "launcher_graph_watcher.log"
    watcher = RemoteGraphWatcher(int(ros_domain["ROS_DOMAIN_ID"]), watch_clock=False, env=ros_domain,
                                  log_path=log, python=str(python))
    deadline = time.monotonic() + 30
    while "_pvq_launcher_" not in " ".join(watcher.node_names()):   # its node is in the graph: it runs
        assert time.monotonic() < deadline, log.read_text(errors="replace")[-3000:]
        watcher.spin(0.1)
    t0 = time.monotonic()
    watcher.close()
    took_s = time.monotonic() - t0
    text = log.read_text(errors="replace")
    assert watcher._proc.returncode == 0, text[-3000:]
    assert "watcher close" not in text, text[-3000:]
    assert took_s < LEAVE_BOUND_S, took_s
