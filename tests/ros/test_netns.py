"""Test hosts in network namespaces (pvq_nodes.launch.netns): clean-up, and real DDS faults across them.

Needs root, ``ip`` and ``nft`` (skipped with the reason otherwise). The DDS tests run a small rclpy process in a
host's namespace (``ip netns exec``) that publishes a counter on ``/netns/up`` and echoes what it receives on
``/netns/down`` to ``/netns/echo``; the test's own node in the root namespace is the other end. Both use
:meth:`TestHosts.environment` (UDPv4 only, subnet discovery), so every sample crosses the veth and the bridge.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pvq_nodes.launch import netns
from pvq_nodes.launch.netns import NetnsError, TestHosts

UNAVAILABLE = netns.netns_unavailable_reason()
pytestmark = [pytest.mark.netns,
              pytest.mark.skipif(UNAVAILABLE is not None, reason=f"netns test hosts unavailable: {UNAVAILABLE}")]

REPO = Path(__file__).resolve().parents[2]
DISCOVERY_TIMEOUT_S = 20.0
PERIOD_S = 0.01  # 100 Hz: enough samples for a loss estimate within a few seconds

HOST_SCRIPT = r'''
"""In a test host: publish Int64 0, 1, 2, ... on /netns/up every argv[1] s (BEST_EFFORT), echo /netns/down
to /netns/echo (BEST_EFFORT)."""
import sys
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64

rclpy.init()
node = Node("netns_host")
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
up = node.create_publisher(Int64, "/netns/up", qos)
echo = node.create_publisher(Int64, "/netns/echo", qos)
node.create_subscription(Int64, "/netns/down", echo.publish, qos)
count = [0]

def tick():
    up.publish(Int64(data=count[0]))
    count[0] += 1

node.create_timer(float(sys.argv[1]), tick)
print("HOST UP", flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
'''


def _state_files(tag: str) -> list[Path]:
    return sorted(netns.STATE_DIR.glob(f"pvq-{tag}*"))


# ---- clean-up ---------------------------------------------------------------------------------------------

def test_close_removes_everything_also_when_the_body_raised() -> None:
    hosts = TestHosts(None, ["inverter_bus5", "meter_bus3"])
    with pytest.raises(RuntimeError, match="body failed"):
        with hosts:
            assert sorted(hosts.remaining()) == sorted(hosts.names())
            assert _state_files(hosts.tag)
            out = subprocess.run(hosts.argv_prefix("meter_bus3") + ["ip", "-4", "-o", "addr", "show"],
                                 capture_output=True, text=True, check=True).stdout
            assert hosts.address("meter_bus3") in out and hosts.address("inverter_bus5") not in out
            raise RuntimeError("body failed")
    assert hosts.remaining() == []
    assert _state_files(hosts.tag) == []


def test_failure_inside_open_names_the_command_and_leaves_nothing() -> None:
    hosts = TestHosts(None, ["a", "b"])
    blocker = hosts.bridge_link("b")  # occupy host b's veth name: its `ip link add` fails after a's was made
    subprocess.run(["ip", "link", "add", blocker, "type", "bridge"], check=True)
    try:
        with pytest.raises(NetnsError, match=rf"ip link add name {blocker} type veth.*exists"):
            with hosts:
                pass
        assert hosts.remaining() == [blocker]  # only what the test itself made
        assert _state_files(hosts.tag) == []
    finally:
        subprocess.run(["ip", "link", "del", blocker], check=False)


def test_bad_arguments_are_rejected_with_the_value() -> None:
    with pytest.raises(ValueError, match="'Bad-Tag'"):
        TestHosts("Bad-Tag", ["a"])
    with pytest.raises(ValueError, match=r"repeated: \['a'\]"):
        TestHosts(None, ["a", "a"])
    with TestHosts(None, ["a"]) as hosts:
        with pytest.raises(ValueError, match="within 0..100, got 130"):
            hosts.set_loss("a", 130)
        with pytest.raises(KeyError, match="'b' is not a test host"):
            hosts.set_link("b", False)


def test_remove_stale_removes_a_dead_runs_leftovers_only() -> None:
    script = ("import os, sys, json; from pvq_nodes.launch.netns import TestHosts\n"
              "h = TestHosts(None, ['x', 'y']).open(); print(json.dumps([h.tag, h.names()]), flush=True)\n"
              "os._exit(0)  # dies without close(), like a crashed launcher\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode == 0, done.stderr
    dead_tag, dead_names = json.loads(done.stdout.strip().splitlines()[-1])
    with TestHosts(None, ["live"]) as live:
        present = set(subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True).stdout.split())
        assert any(name.startswith(dead_names[0]) for name in present)
        removed = netns.remove_stale()
        assert set(dead_names) <= set(removed)
        assert sorted(live.remaining()) == sorted(live.names())  # a live run is kept
        assert _state_files(live.tag)
    assert _state_files(dead_tag) == []
    leftovers = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert f"pvq-{dead_tag}" not in leftovers


# ---- DDS across the namespaces ----------------------------------------------------------------------------

ROOT_SCRIPT = r'''
"""In the root namespace: print "up <monotonic_s> <value>" per /netns/up sample and "echo ..." per /netns/echo
sample; publish 0, 1, 2, ... on /netns/down every argv[1] s (all BEST_EFFORT)."""
import sys, time
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64

rclpy.init()
node = Node("netns_root_end")
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
node.create_subscription(Int64, "/netns/up", lambda m: print("up", time.monotonic(), m.data, flush=True), qos)
node.create_subscription(Int64, "/netns/echo", lambda m: print("echo", time.monotonic(), m.data, flush=True), qos)
down = node.create_publisher(Int64, "/netns/down", qos)
count = [0]

def tick():
    down.publish(Int64(data=count[0]))
    count[0] += 1

node.create_timer(float(sys.argv[1]), tick)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
'''


class RootEnd:
    """Reads what the ROOT_SCRIPT process received: (monotonic_s, value) per stream ("up", "echo").

    A process of its own, not an in-process node: Fast DDS takes the network interfaces of a process once, at
    its first participant, so a node made in the pytest process would not see the bridges of later tests.
    """

    def __init__(self, stdout_path: Path) -> None:
        self.path = stdout_path
        self._offset = 0
        self._samples: dict[str, list[tuple[float, int]]] = {"up": [], "echo": []}

    def _read(self) -> None:
        with self.path.open("rb") as stream:
            stream.seek(self._offset)
            chunk = stream.read()
        complete = chunk[:chunk.rfind(b"\n") + 1]
        self._offset += len(complete)
        for line in complete.decode(errors="replace").splitlines():
            parts = line.split()
            if len(parts) == 3 and parts[0] in self._samples:
                self._samples[parts[0]].append((float(parts[1]), int(parts[2])))

    def samples(self, stream: str) -> list[tuple[float, int]]:
        self._read()
        return list(self._samples[stream])

    def count(self, stream: str) -> int:
        return len(self.samples(stream))

    def values_after(self, stream: str, start_s: float) -> list[int]:
        return [value for stamp, value in self.samples(stream) if stamp >= start_s]


def _start(argv: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    with log.open("wb") as out:
        return subprocess.Popen(argv, env=env, cwd=str(REPO), stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def _stop(process: subprocess.Popen) -> None:
    """SIGINT, SIGKILL after 10 s; reaped."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)


@pytest.fixture
def network(ros_domain: dict[str, str], tmp_path: Path, wait_until):
    """A test host 'h' running HOST_SCRIPT and the root end; yields (hosts, root_end, host_process)."""
    with TestHosts(None, ["h"]) as hosts:
        env = hosts.environment(ros_domain)
        host = _start(hosts.argv_prefix("h") + [sys.executable, "-c", HOST_SCRIPT, str(PERIOD_S)], env,
                      tmp_path / "host.log")
        root = _start([sys.executable, "-c", ROOT_SCRIPT, str(PERIOD_S)], env, tmp_path / "root.log")
        root_end = RootEnd(tmp_path / "root.log")
        try:
            wait_until(lambda: root_end.count("up") > 10 and root_end.count("echo") > 10, DISCOVERY_TIMEOUT_S,
                     "samples both ways between the namespace and the root namespace")
            yield hosts, root_end, host
        finally:
            _stop(root)
            _stop(host)
    assert hosts.remaining() == [] and _state_files(hosts.tag) == []


@pytest.mark.ros
def test_link_down_stops_delivery_and_up_resumes_it(network, wait_until, record_property) -> None:
    hosts, root_end, host = network
    # the process in the namespace is the one started (ip netns exec execs, keeping the pid)
    assert Path(f"/proc/{host.pid}/cmdline").read_bytes().split(b"\0")[0] == sys.executable.encode()
    hosts.set_link("h", False)
    down_s = time.monotonic()
    # watch a window of 100 periods: nothing may arrive in either direction (after in-flight samples)
    wait_until(lambda: time.monotonic() > down_s + 100 * PERIOD_S + 0.2, 5.0, "the outage window")
    assert root_end.values_after("up", down_s + 0.2) == []
    assert root_end.values_after("echo", down_s + 0.2) == []
    before_up = root_end.count("up")
    hosts.set_link("h", True)
    up_s = time.monotonic()
    wait_until(lambda: root_end.count("up") > before_up and root_end.values_after("echo", up_s),
             DISCOVERY_TIMEOUT_S, "delivery to resume after link up")
    resumed_s = max(root_end.samples("up")[before_up][0], next(t for t, _ in root_end.samples("echo") if t >= up_s))
    resumed_s -= up_s
    record_property("resumed_after_link_up_s", round(resumed_s, 3))
    print(f"delivery resumed {resumed_s:.3f} s after link up")
    assert host.poll() is None


@pytest.mark.ros
def test_loss_drops_that_share_of_best_effort_samples(network, wait_until, record_property) -> None:
    hosts, root_end, _ = network

    def loss_over(samples: int) -> tuple[float, float]:
        """Share of /netns/up counter values missed, and of /netns/echo, over the next ``samples`` periods."""
        start_s = time.monotonic()
        first = wait_until(lambda: root_end.values_after("up", start_s), 5.0, "a sample")[0]
        wait_until(lambda: any(v >= first + samples for v in root_end.values_after("up", start_s)),
                 10.0 + samples * PERIOD_S * 3, f"{samples} periods of samples")
        got = {v for v in root_end.values_after("up", start_s) if first <= v < first + samples}
        echo = root_end.values_after("echo", start_s + 0.1)
        echo_span = max(echo) - min(echo) + 1 if echo else 1
        return 1 - len(got) / samples, 1 - len(set(echo)) / echo_span

    clean_up, clean_echo = loss_over(200)
    assert clean_up < 0.05 and clean_echo < 0.05
    hosts.set_loss("h", 30)
    lossy_up, lossy_echo = loss_over(400)
    hosts.set_loss("h", 0)
    record_property("loss_up", round(lossy_up, 3))
    record_property("loss_echo", round(lossy_echo, 3))
    print(f"loss at 30 %: uplink {lossy_up:.3f}, round trip {lossy_echo:.3f} (expected 0.30 and 0.51)")
    assert 0.18 <= lossy_up <= 0.42  # binomial sd 2.3 % at 400 samples; the margin covers CPU noise
    assert 0.36 <= lossy_echo <= 0.66  # in and out each: 1 - 0.7 ** 2 = 0.51
    restored_up, _ = loss_over(200)
    assert restored_up < 0.05
