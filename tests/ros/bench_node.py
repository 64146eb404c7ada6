"""The in-process rclpy node several tests/ros tests drive their node processes with (``from tests.ros.bench_node
import BenchNode``): a context of its own in the test's domain, one node, one executor, waits that spin it."""

from __future__ import annotations

import time
from typing import Any, Callable, Iterable

import pytest


class BenchNode:
    """Node ``name`` in a context of its own (``domain_id``) with a single-threaded executor; :meth:`close` ends
    all three. Subclasses add their publishers, subscriptions and timers to ``self.node``."""

    #: Whether a watched process that ends with exit code 0 fails :meth:`spin_until` (any other code always does).
    FAIL_ON_CLEAN_EXIT = True

    def __init__(self, name: str, domain_id: int, **node_options: Any) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context, **node_options)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition: Callable[[], Any], timeout_s: float, what: str, procs: Iterable[Any] = ()) -> Any:
        """Spin the executor (10 ms at a time) until ``condition()`` is truthy and return that; fail the test after
        ``timeout_s`` (naming ``what`` and :meth:`state`) or when one of ``procs`` (tests/ros/conftest.py
        ``Process``) ends first."""
        deadline = time.monotonic() + timeout_s
        while not (value := condition()):
            for proc in procs:
                code = proc.popen.poll()
                if code is not None and (code != 0 or self.FAIL_ON_CLEAN_EXIT):
                    pytest.fail(f"{proc.name} exited with {proc.popen.returncode}:\n{proc.stderr[-3000:]}")
            if time.monotonic() > deadline:
                pytest.fail(f"timed out after {timeout_s:g} s waiting for {what}{self.state()}")
            self.executor.spin_once(timeout_sec=0.01)
        return value

    def state(self) -> str:
        """What a timed-out wait adds to its message, e.g. `` (sim 1.250 s)`` (nothing here)."""
        return ""

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


class TimeWriter:
    """What a test bench gives its node processes as their sim time: ``/clock``, and with a keystore (of the
    nodes' session) the clock's tagged time beacons, which keyed pvq nodes take their time from instead
    (docs/security.md, "Time beacon")."""

    def __init__(self, node: Any, keystore: Any = None) -> None:
        from pvq_msgs.msg import TimeBeacon
        from rosgraph_msgs.msg import Clock

        from pvq_nodes.core.auth.time_beacon import CLOCK_DEVICE, TimeBeaconSigner
        from pvq_nodes.ros import topics
        from pvq_nodes.ros.qos import CLOCK_QOS, TIME_BEACON_QOS

        self._clock_type, self._beacon_type = Clock, TimeBeacon
        self.clock_pub = node.create_publisher(Clock, topics.CLOCK, CLOCK_QOS)
        keyed = keystore is not None and CLOCK_DEVICE in keystore
        self._signer = TimeBeaconSigner(keystore.key(CLOCK_DEVICE)) if keyed else None
        self.beacon_pub = node.create_publisher(TimeBeacon, topics.TIME_BEACON, TIME_BEACON_QOS) if keyed else None
        self.sequence = 0

    def publish(self, t_s: float) -> None:
        sec, nanosec = divmod(int(round(t_s * 1e9)), 1_000_000_000)
        msg = self._clock_type()
        msg.clock.sec, msg.clock.nanosec = sec, nanosec
        if self.beacon_pub is not None:
            tag = self._signer.tag(sequence=self.sequence, sec=sec, nanosec=nanosec)
            self.beacon_pub.publish(self._beacon_type(clock=msg.clock, sequence=self.sequence, auth_tag=tag))
            self.sequence += 1
        self.clock_pub.publish(msg)
