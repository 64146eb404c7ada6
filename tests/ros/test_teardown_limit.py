"""A node process whose teardown hangs leaves after TEARDOWN_LIMIT_S with every thread's stack in its log.

A real rclpy node process, stopped by SIGINT like the launcher stops it; its ``destroy_node`` blocks for good
(as rclpy's did in runs with test hosts, pvq_nodes.ros.node_main.TEARDOWN_LIMIT_S). Its ``close()`` must still
have run, and the process must end by itself with TEARDOWN_HUNG_EXIT_CODE, well before the launcher's SIGKILL.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from pvq_nodes.ros.node_main import TEARDOWN_HUNG_EXIT_CODE, TEARDOWN_LIMIT_S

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
