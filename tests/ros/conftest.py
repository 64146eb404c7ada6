"""Fixtures for tests that start DDS participants: an own ROS_DOMAIN_ID per test, process handling, waits.

* ``ros_domain``: a ROS_DOMAIN_ID in 100..200 derived from the pid and a counter and leased for the test (so
  that no pvq run on this host takes it), set in this process' environment (for in-process rclpy contexts
  created afterwards) and returned with the environment that subprocesses get.
* ``processes``: starts ``python ...`` subprocesses in that environment, output to files, and ends every one
  of them at teardown (SIGINT, then SIGKILL after a timeout) by its own pid.
* ``wait_until(predicate, timeout_s, what)`` (also as the ``wait_until`` fixture): polls (20 ms) until
  truthy or fails the test naming ``what``.
* ``GraphProbe``: an in-process node of its own context for waiting on discovery (topic present, a node
  subscribed) with timeouts instead of sleeps.
* ``PUBLISHER_SCRIPT``: a publisher process driven by a JSON spec (topic, type, QoS name, messages).
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator, TypeVar

import pytest

from pvq_nodes.launch.domain_lease import DomainLease, claim_first

T = TypeVar("T")

REPO = Path(__file__).resolve().parents[2]
PYTHON = sys.executable
_DOMAIN_COUNTER = itertools.count()
DOMAIN_MIN, DOMAIN_MAX = 100, 200
DISCOVERY_TIMEOUT_S = 15.0  # generous: after a SIGKILLed participant, matching took ~3 s on these machines


def next_domain_id() -> DomainLease:
    """A lease on a domain id in 100..200 that differs between tests of this run and that no other run on this
    host (another pytest run's included) holds (docs/launcher.md, "Domain leases")."""
    span = DOMAIN_MAX - DOMAIN_MIN + 1
    lease = claim_first(DOMAIN_MIN + (os.getpid() * 7 + next(_DOMAIN_COUNTER)) % span for _ in range(span))
    if lease is not None:
        return lease
    pytest.fail(f"every ROS domain id in {DOMAIN_MIN}..{DOMAIN_MAX} is leased by other runs on this host")


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, str]]:
    """Set an own ROS_DOMAIN_ID for this test, leased for its length; yields the environment for subprocesses."""
    lease = next_domain_id()
    domain = lease.domain_ids[0]
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["PYTHONUNBUFFERED"] = "1"
    env.pop("ROS_LOCALHOST_ONLY", None)
    with lease:
        yield env


def wait_until(predicate: Callable[[], T], timeout_s: float, what: str) -> T:
    """Poll ``predicate`` until it returns something truthy; fail the test after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.02)


@pytest.fixture(name="wait_until")
def wait_until_fixture() -> Callable[..., Any]:
    """:func:`wait_until` for test modules (conftest modules are not imported by name)."""
    return wait_until


class Process:
    """One subprocess with stdout/stderr in files, readable while it runs."""

    def __init__(self, argv: list[str], env: dict[str, str], workdir: Path, name: str,
                 ignore_sigint: bool = False) -> None:
        self.name = name
        self.stdout_path = workdir / f"{name}.stdout"
        self.stderr_path = workdir / f"{name}.stderr"
        self._out = self.stdout_path.open("wb")
        self._err = self.stderr_path.open("wb")
        # ignore_sigint: start it as a shell starts a background job (SIGINT ignored, inherited over exec)
        preexec = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore_sigint else None
        self.popen = subprocess.Popen(argv, env=env, cwd=str(REPO), stdout=self._out, stderr=self._err,
                                      stdin=subprocess.DEVNULL, preexec_fn=preexec)

    @property
    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    @property
    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def signal(self, signum: int) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signum)

    def wait(self, timeout_s: float) -> int:
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{self.name} did not exit within {timeout_s:g} s\nstderr:\n{self.stderr[-3000:]}")

    def stop(self) -> None:
        """SIGINT, SIGTERM after 10 s, SIGKILL after 10 more; closes the output files."""
        for send in (lambda: self.popen.send_signal(signal.SIGINT), self.popen.terminate, self.popen.kill):
            if self.popen.poll() is not None:
                break
            send()
            try:
                self.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                continue
        self._out.close()
        self._err.close()


class Processes:
    """Starts subprocesses in the test's ROS domain and stops all of them at teardown."""

    def __init__(self, env: dict[str, str], workdir: Path) -> None:
        self.env = env
        self.workdir = workdir
        self._started: list[Process] = []
        self._names = itertools.count()

    def python(self, *args: str, name: str | None = None, env: dict[str, str] | None = None,
               ignore_sigint: bool = False) -> Process:
        name = name or f"proc{next(self._names)}"
        process = Process([PYTHON, *args], env or self.env, self.workdir, name, ignore_sigint)
        self._started.append(process)
        return process

    def publisher(self, spec: dict[str, Any], name: str | None = None) -> Process:
        """Start :data:`PUBLISHER_SCRIPT` with ``spec`` (see its docstring)."""
        return self.python("-c", PUBLISHER_SCRIPT, json.dumps(spec), name=name)

    def pvq(self, *args: str, name: str | None = None, ignore_sigint: bool = False) -> Process:
        return self.python("-m", "pvq_nodes", *args, name=name, ignore_sigint=ignore_sigint)

    def run_pvq(self, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
        """Run ``pvq ARGS`` to completion and return its result (text)."""
        return subprocess.run([PYTHON, "-m", "pvq_nodes", *args], env=self.env, cwd=str(REPO),
                              capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)

    def stop_all(self) -> None:
        for process in reversed(self._started):
            process.stop()


@pytest.fixture
def processes(ros_domain: dict[str, str], tmp_path: Path) -> Processes:
    group = Processes(ros_domain, tmp_path)
    yield group
    group.stop_all()


class GraphProbe:
    """A node in a context of its own (this test's domain) for discovery waits."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node

        self.context = Context()
        rclpy.init(args=[], context=self.context)
        self.node = Node("_pvq_test_probe", context=self.context, start_parameter_services=False,
                         enable_rosout=False)

    def topic_types(self, topic: str) -> list[str]:
        return next((list(t) for n, t in self.node.get_topic_names_and_types() if n == topic), [])

    def wait_for_topic(self, topic: str, timeout_s: float = DISCOVERY_TIMEOUT_S) -> list[str]:
        return wait_until(lambda: self.topic_types(topic), timeout_s, f"topic {topic} to be discovered")

    def subscriber_nodes(self, topic: str) -> list[str]:
        return [info.node_name for info in self.node.get_subscriptions_info_by_topic(topic)]

    def wait_for_subscriber(self, topic: str, node_name: str, timeout_s: float = DISCOVERY_TIMEOUT_S) -> None:
        wait_until(lambda: node_name in self.subscriber_nodes(topic), timeout_s,
                   f"node {node_name} to subscribe to {topic}")

    def close(self) -> None:
        self.node.destroy_node()
        self.context.try_shutdown()


@pytest.fixture
def probe(ros_domain: dict[str, str]) -> GraphProbe:
    graph = GraphProbe()
    yield graph
    graph.close()


PUBLISHER_SCRIPT = r'''
"""Test publisher. argv[1] is JSON: {"topic", "type" ('pkg/msg/Type'), "qos" (a name in pvq_nodes.ros.qos),
"messages": [field dicts], "period_s" (default 0.05), "mode": "cycle" (publish the messages in a loop,
forever), "once" (publish them once, then idle), "counter" (message 0 with the field "counter_field" set to
0, 1, 2, ... forever), "wait_for_subscribers" (default 0: number of matched subscriptions before starting),
"node" (node name, default test_publisher)}. Prints "PUBLISHED <n>" after every publish, flushing."""
import importlib, json, sys
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from pvq_nodes.ros import qos as qos_module

spec = json.loads(sys.argv[1])
package, kind, name = spec["type"].split("/")
cls = getattr(importlib.import_module(f"{package}.{kind}"), name)

def fill(msg, values):
    for key, value in values.items():
        current = getattr(msg, key)
        if isinstance(value, dict):
            fill(current, value)
        else:
            setattr(msg, key, value)
    return msg

rclpy.init()
node = Node(spec.get("node", "test_publisher"))
publisher = node.create_publisher(cls, spec["topic"], getattr(qos_module, spec["qos"]))
messages = spec.get("messages") or [{}]
mode = spec.get("mode", "cycle")
state = {"n": 0}

def tick():
    if publisher.get_subscription_count() < spec.get("wait_for_subscribers", 0) and state["n"] == 0:
        return
    if mode == "once" and state["n"] >= len(messages):
        return
    if mode == "counter":
        values = dict(messages[0]); values[spec["counter_field"]] = state["n"]
    else:
        values = messages[state["n"] % len(messages)]
    publisher.publish(fill(cls(), values))
    state["n"] += 1
    print(f"PUBLISHED {state['n']}", flush=True)

node.create_timer(spec.get("period_s", 0.05), tick)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    node.destroy_node()
    if rclpy.ok():
        rclpy.shutdown()
'''
