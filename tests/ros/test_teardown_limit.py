"""A node process whose teardown hangs leaves after TEARDOWN_LIMIT_S with every thread's stack in its log.

A real rclpy node process, stopped by SIGINT like the launcher stops it; its ``destroy_node`` blocks for good
(as rclpy's did in runs with test hosts, pvq_nodes.process.contract.TEARDOWN_LIMIT_S). Its ``close()`` must still
have run, and the process must end by itself with TEARDOWN_HUNG_EXIT_CODE, well before the launcher's SIGKILL.
The launcher's own graph watcher (a child process) whose teardown hangs is killed after GRAPH_WATCHER_CLOSE_S,
its stacks in its log.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from pvq_nodes.process.contract import TEARDOWN_HUNG_EXIT_CODE, TEARDOWN_LIMIT_S

pytestmark = pytest.mark.ros

HANGS_IN_DESTROY = """
import sys, time
import rclpy
from rclpy.node import Node
from pvq_nodes.ros.node_main import serve

class Hangs(Node):
    def __init__(self):
        super().__init__("hangs_in_destroy")
        self.spinning = False
        self.create_timer(0.05, self.tick)
    def tick(self):
        if not self.spinning:
            self.spinning = True
            print("spinning", flush=True)
    def close(self):
        print("closed", flush=True)
    def destroy_node(self):
        while True:            # stands for a teardown blocked inside rcl / DDS
            time.sleep(0.05)

rclpy.init()
sys.exit(serve(lambda: [Hangs()]))
"""


def test_a_hanging_teardown_ends_the_process_with_its_stacks(ros_domain):
    proc = subprocess.Popen([sys.executable, "-c", HANGS_IN_DESTROY], env=ros_domain, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "spinning"   # its first timer call: the executor spins
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        out, err = proc.communicate(timeout=TEARDOWN_LIMIT_S + 30)
        took_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == TEARDOWN_HUNG_EXIT_CODE, err[-3000:]
    assert "closed" in out                           # the node's close() ran before the bounded part
    assert f"Timeout (0:00:0{int(TEARDOWN_LIMIT_S)})!" in err and "in destroy_node" in err, err[-3000:]
    assert TEARDOWN_LIMIT_S - 0.5 < took_s < TEARDOWN_LIMIT_S + 20


#: Runs the launcher's real graph watcher child (``sys.argv[2]``: the code :class:`RemoteGraphWatcher` passes
#: after ``-c``), with a watcher whose teardown blocks for good.
WATCHER_WHOSE_TEARDOWN_HANGS = """
import sys, time
import pvq_nodes.launch.graph_watcher as graph_watcher
def close(self):
    print("watcher close", file=sys.stderr, flush=True)
    while True:                # stands for a participant's teardown blocked inside Fast DDS
        time.sleep(0.05)
graph_watcher.GraphWatcher.close = close
exec(sys.argv[2])
"""


def test_the_launchers_graph_watcher_is_killed_with_its_stacks_when_its_teardown_hangs(ros_domain, tmp_path):
    from pvq_nodes.launch.graph_watcher import GRAPH_WATCHER_CLOSE_S, RemoteGraphWatcher

    patch = tmp_path / "hanging_watcher.py"
    patch.write_text(WATCHER_WHOSE_TEARDOWN_HANGS)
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
    assert watcher._proc.returncode == -signal.SIGKILL, text[-3000:]
    assert "watcher close" in text and "did not end 5 s after its pipe closed" in text, text[-3000:]
    assert "in graph_watcher_main" in text and "in close" in text, text[-3000:]   # faulthandler's stacks
    assert GRAPH_WATCHER_CLOSE_S - 0.5 < took_s < GRAPH_WATCHER_CLOSE_S + 10
