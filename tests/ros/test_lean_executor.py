"""LeanExecutor (pvq_nodes.ros.lean_executor): rclpy's callbacks, called the way rclpy calls them, from a planned
wait set.

Each test has two contexts of its own domain in this process: a peer (rclpy's own executor) that writes, answers
or asks, and the node under test, spun by a LeanExecutor. The tests check what a node sees: messages with and
without their MessageInfo, timers with and without TimerInfo, a service answered, QoS events, entities created
and destroyed while spinning, sampled subscriptions left alone, coroutine callbacks that wait, and that the
executor lets go of every handle at shutdown.
"""

# No ``from __future__ import annotations``: rclpy (and so LeanExecutor) passes TimerInfo only to a parameter
# annotated with the class itself, not with its name as a string.

import time
from typing import Any, Callable

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.duration import Duration  # noqa: E402
from rclpy.event_handler import SubscriptionEventCallbacks  # noqa: E402
from rclpy.exceptions import InvalidHandle  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.task import Future  # noqa: E402
from rclpy.timer import TimerInfo  # noqa: E402
from std_msgs.msg import Int32  # noqa: E402
from pvq_msgs.srv import OperateBreaker  # noqa: E402

from pvq_nodes.ros.lean_executor import EXECUTOR_ENV, LeanExecutor, executor_choice, make_executor  # noqa: E402
from pvq_nodes.ros.sampled import SampledInputs  # noqa: E402
from tests.ros.bench_node import BenchNode  # noqa: E402

pytestmark = pytest.mark.ros

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)
TIMEOUT_S = 20.0


class LeanNode(BenchNode):
    """A BenchNode spun by a LeanExecutor."""

    def __init__(self, name: str, domain_id: int) -> None:
        super().__init__(name, domain_id)
        self.executor.remove_node(self.node)
        self.executor.shutdown()
        self.executor = LeanExecutor(context=self.context)
        self.executor.add_node(self.node)


@pytest.fixture
def pair(ros_domain):
    domain = int(ros_domain["ROS_DOMAIN_ID"])
    peer = BenchNode("_lean_peer", domain)
    lean = LeanNode("_lean_node", domain)
    yield peer, lean
    lean.close()
    peer.close()


def spin_both(peer: BenchNode, lean: BenchNode, condition: Callable[[], Any], what: str) -> Any:
    deadline = time.monotonic() + TIMEOUT_S
    while not (value := condition()):
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {TIMEOUT_S:g} s waiting for {what}")
        peer.executor.spin_once(timeout_sec=0.005)
        lean.executor.spin_once(timeout_sec=0.005)
    return value


def test_subscriptions_get_their_messages_with_or_without_message_info(pair):
    peer, lean = pair
    pub = peer.node.create_publisher(Int32, "/lean/a", QOS)
    plain: list[int] = []
    with_info: list[tuple[int, int]] = []
    lean.node.create_subscription(Int32, "/lean/a", lambda msg: plain.append(msg.data), QOS)
    lean.node.create_subscription(Int32, "/lean/a", lambda msg, info: with_info.append(
        (msg.data, info["source_timestamp"])), QOS)
    spin_both(peer, lean, lambda: pub.get_subscription_count() == 2, "both subscriptions to match")
    for k in range(5):
        pub.publish(Int32(data=k))
    spin_both(peer, lean, lambda: len(plain) == 5 and len(with_info) == 5, "five messages on each subscription")
    assert plain == [0, 1, 2, 3, 4]
    assert [data for data, _ in with_info] == [0, 1, 2, 3, 4]
    assert all(stamp > 0 for _, stamp in with_info)


def test_a_node_s_wake_gap_spaces_the_waits_and_loses_no_message(pair, monkeypatch):
    from pvq_nodes.ros import rclpy_private

    peer, lean = pair
    gap_s = 0.05
    lean.executor.remove_node(lean.node)
    lean.node.wake_gap_s = gap_s                 # as a lock-step recorder asks
    lean.executor.add_node(lean.node)
    assert lean.executor.wake_gap_s == gap_s
    waits: list[float] = []
    real_wait = rclpy_private.wait
    monkeypatch.setattr(rclpy_private, "wait", lambda ws, ns: (waits.append(time.monotonic()), real_wait(ws, ns)))
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
    pub = peer.node.create_publisher(Int32, "/lean/gap", deep)
    got: list[int] = []
    lean.node.create_subscription(Int32, "/lean/gap", lambda msg: got.append(msg.data), deep)
    spin_both(peer, lean, lambda: pub.get_subscription_count() == 1, "the subscription to match")
    for k in range(20):                          # all queued at the reader before its next wake-up
        pub.publish(Int32(data=k))
        peer.executor.spin_once(timeout_sec=0.002)
    pub.wait_for_all_acked(Duration(seconds=TIMEOUT_S))
    waits_before = len(waits)
    spin_both(peer, lean, lambda: len(got) == 20, "twenty messages")
    assert got == list(range(20))
    assert len(waits) - waits_before < 20        # a wake-up took every queued message, not one
    for _ in range(3):                           # each at once ready to wait again: the gap holds it back
        lean.executor.spin_once(timeout_sec=0)
    spacing = [b - a for a, b in zip(waits, waits[1:])]
    assert len(spacing) >= 3 and min(spacing) >= gap_s - 0.002, spacing


def test_a_drained_subscription_gives_every_queued_message_before_the_timers_run(pair):
    """A reader marked drain_each_wake (the physics plane's shared readers): one wake-up takes all that is
    queued, so a timer of the same wake-up sees every sample; an unmarked reader gives one per wake-up."""
    from pvq_nodes.ros.lean_executor import DRAIN_EACH_WAKE

    peer, lean = pair
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
    seen_by_timer: dict[str, list[int]] = {}
    for name, drained in (("drained", True), ("plain", False)):
        pub = peer.node.create_publisher(Int32, f"/lean/{name}", deep)
        got: list[int] = []
        sub = lean.node.create_subscription(Int32, f"/lean/{name}", lambda msg, got=got: got.append(msg.data), deep)
        if drained:
            setattr(sub, DRAIN_EACH_WAKE, True)
        spin_both(peer, lean, lambda: pub.get_subscription_count() == 1, "the subscription to match")
        for k in range(5):
            pub.publish(Int32(data=k))
        pub.wait_for_all_acked(Duration(seconds=TIMEOUT_S))
        timer = lean.node.create_timer(0.0001, lambda got=got, name=name: seen_by_timer.setdefault(name, list(got)))
        spin_both(peer, lean, lambda name=name: name in seen_by_timer, f"the {name} timer")
        lean.node.destroy_timer(timer)
    assert seen_by_timer["drained"] == [0, 1, 2, 3, 4]
    assert len(seen_by_timer["plain"]) < 5


def test_timers_run_with_timer_info_where_the_callback_asks_for_it(pair):
    peer, lean = pair
    plain: list[float] = []
    infos: list[TimerInfo] = []

    def with_info(info: TimerInfo) -> None:
        infos.append(info)

    lean.node.create_timer(0.01, lambda: plain.append(time.monotonic()))
    lean.node.create_timer(0.01, with_info)
    spin_both(peer, lean, lambda: len(plain) >= 3 and len(infos) >= 3, "three calls of each timer")
    assert all(isinstance(info, TimerInfo) for info in infos)
    assert infos[1].expected_call_time.nanoseconds > infos[0].expected_call_time.nanoseconds
    assert infos[0].actual_call_time.nanoseconds >= infos[0].expected_call_time.nanoseconds


def test_a_service_is_answered(pair):
    peer, lean = pair

    def serve(request: OperateBreaker.Request, response: OperateBreaker.Response) -> OperateBreaker.Response:
        response.success = True
        response.closed = request.action == OperateBreaker.Request.ACTION_CLOSE
        response.reason = f"lean closed {request.breaker}"
        return response

    lean.node.create_service(OperateBreaker, "/lean/ask", serve)
    client = peer.node.create_client(OperateBreaker, "/lean/ask")
    spin_both(peer, lean, client.service_is_ready, "the service to be discovered")
    future = client.call_async(OperateBreaker.Request(breaker="BRK6a", action=OperateBreaker.Request.ACTION_CLOSE))
    spin_both(peer, lean, future.done, "the answer")
    assert future.result().success is True and future.result().closed is True
    assert future.result().reason == "lean closed BRK6a"


def test_qos_events_reach_their_callbacks(pair):
    peer, lean = pair
    deadline_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE, deadline=Duration(seconds=0.05))
    pub = peer.node.create_publisher(Int32, "/lean/deadline", deadline_qos)
    missed: list[int] = []
    got: list[int] = []
    events = SubscriptionEventCallbacks(deadline=lambda event: missed.append(event.total_count))
    lean.node.create_subscription(Int32, "/lean/deadline", lambda msg: got.append(msg.data), deadline_qos,
                                  event_callbacks=events)
    spin_both(peer, lean, pub.get_subscription_count, "the subscription to match")
    pub.publish(Int32(data=1))
    spin_both(peer, lean, lambda: got and missed, "the message, then a missed deadline")
    assert got == [1] and missed[0] >= 1


def test_entities_created_and_destroyed_while_spinning(pair):
    peer, lean = pair
    pub = peer.node.create_publisher(Int32, "/lean/late", QOS)
    late: list[int] = []
    ticks: list[int] = []
    holder: dict[str, Any] = {}

    def tick_once() -> None:
        ticks.append(1)
        lean.node.destroy_timer(holder["timer"])        # a timer destroying itself from its own callback
        holder["sub"] = lean.node.create_subscription(Int32, "/lean/late", lambda msg: late.append(msg.data), QOS)

    holder["timer"] = lean.node.create_timer(0.01, tick_once)
    spin_both(peer, lean, lambda: "sub" in holder and pub.get_subscription_count(),
              "the subscription made in the timer callback to match")
    pub.publish(Int32(data=7))
    spin_both(peer, lean, lambda: late, "a message on the new subscription")
    end = time.monotonic() + 0.2
    while time.monotonic() < end:
        lean.executor.spin_once(timeout_sec=0.01)
    assert ticks == [1] and late == [7]
    handle = holder["sub"].handle
    lean.node.destroy_subscription(holder["sub"])
    pub.publish(Int32(data=8))
    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        peer.executor.spin_once(timeout_sec=0.005)
        lean.executor.spin_once(timeout_sec=0.005)
    assert late == [7]                                  # destroyed: not called again
    with pytest.raises(InvalidHandle):                  # and really destroyed once the plan let it go
        with handle:
            pass


def test_sampled_subscriptions_are_left_to_their_reader(pair):
    peer, lean = pair
    pub = peer.node.create_publisher(Int32, "/lean/sampled", QOS)
    got: list[int] = []
    sampled = SampledInputs(lean.node)
    sampled.subscribe("s", Int32, "/lean/sampled", lambda msg: got.append(msg.data), QOS)
    spin_both(peer, lean, pub.get_subscription_count, "the sampled reader to match")
    pub.publish(Int32(data=3))
    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        peer.executor.spin_once(timeout_sec=0.005)
        lean.executor.spin_once(timeout_sec=0.005)
    assert got == []
    assert spin_both(peer, lean, lambda: sampled.read()["s"] or got, "the sample to be read") and got == [3]


def test_a_coroutine_callback_that_waits_becomes_a_task(pair):
    peer, lean = pair
    future: Future = Future()
    done: list[str] = []
    holder: dict[str, Any] = {}

    async def waits() -> None:
        lean.node.destroy_timer(holder["timer"])
        done.append("started")
        value = await future
        done.append(value)

    holder["timer"] = lean.node.create_timer(0.01, waits)
    spin_both(peer, lean, lambda: done == ["started"], "the coroutine to start")
    lean.node.create_timer(0.05, lambda: future.done() or future.set_result("finished"))
    spin_both(peer, lean, lambda: len(done) == 2, "the coroutine to finish")
    assert done == ["started", "finished"]


def test_shutdown_lets_every_handle_go(ros_domain):
    lean = LeanNode("_lean_alone", int(ros_domain["ROS_DOMAIN_ID"]))
    sub = lean.node.create_subscription(Int32, "/lean/x", lambda msg: None, QOS)
    timer = lean.node.create_timer(0.01, lambda: None)
    lean.executor.spin_once(timeout_sec=0.05)
    handles = [sub.handle, timer.handle]
    lean.close()                # executor.shutdown(), then destroy_node()
    for handle in handles:
        with pytest.raises(InvalidHandle):
            with handle:
                pass


def test_the_executor_choice_comes_from_the_environment():
    assert executor_choice({}) == "lean"
    assert executor_choice({EXECUTOR_ENV: " RCLPY "}) == "rclpy"
    assert executor_choice({EXECUTOR_ENV: "events"}) == "events"
    with pytest.raises(ValueError, match=f"{EXECUTOR_ENV} must be one of lean, rclpy, events, got 'fast'"):
        executor_choice({EXECUTOR_ENV: "fast"})
    rclpy.init()
    try:
        assert type(make_executor({})) is LeanExecutor
        assert type(make_executor({EXECUTOR_ENV: "rclpy"})) is SingleThreadedExecutor
        assert type(make_executor({EXECUTOR_ENV: "events"})).__name__ == "EventsExecutor"
    finally:
        rclpy.shutdown()


def test_a_service_is_answered_by_a_spin_without_timeout(pair):
    """Services are waited on only every SLOW_PERIOD_S: a spin with nothing else to do must still wake up for
    them (its waits are cut short), here in a thread running ``spin()`` with the service as its only entity."""
    import threading

    peer, lean = pair

    def serve(request: OperateBreaker.Request, response: OperateBreaker.Response) -> OperateBreaker.Response:
        response.success = True
        response.reason = request.breaker
        return response

    lean.node.create_service(OperateBreaker, "/lean/idle", serve)
    client = peer.node.create_client(OperateBreaker, "/lean/idle")
    spinner = threading.Thread(target=lean.executor.spin, daemon=True)
    spinner.start()
    try:
        peer.spin_until(client.service_is_ready, TIMEOUT_S, "the service to be discovered")
        future = client.call_async(OperateBreaker.Request(breaker="BRK4a", action=OperateBreaker.Request.ACTION_OPEN))
        peer.spin_until(future.done, 5.0, "the answer of a spin without timeout")
        assert future.result().reason == "BRK4a"
    finally:
        lean.executor.shutdown()
        spinner.join(timeout=5.0)
    assert not spinner.is_alive()


def test_an_incompatible_qos_event_reaches_its_callback(pair):
    peer, lean = pair
    best_effort = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
    seen: list[str] = []
    peer.node.create_publisher(Int32, "/lean/mismatch", best_effort)
    events = SubscriptionEventCallbacks(incompatible_qos=lambda event: seen.append(
        getattr(event.last_policy_kind, "name", str(event.last_policy_kind))))
    lean.node.create_subscription(Int32, "/lean/mismatch", lambda msg: None, QOS, event_callbacks=events)
    spin_both(peer, lean, lambda: seen, "the incompatible-QoS event (RELIABLE requested, BEST_EFFORT offered)")
    assert "RELIABILITY" in seen[0]


def test_shutdown_leaves_the_sigint_guard_condition_registered(ros_domain):
    """rclpy's deferred signal thread walks its guard-condition list without a lock: the executor's SIGINT guard
    condition outlives its shutdown (destroying it raced that thread: general protection faults at exit)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    from pvq_nodes.ros import rclpy_private

    lean = LeanNode("_lean_sigint", int(ros_domain["ROS_DOMAIN_ID"]))
    own = rclpy_private.executor_guard_conditions(lean.executor)
    assert len(own) == 2                         # the wake-up guard and the SIGINT guard
    sigint_gc = own[1]
    lean.executor.spin_once(timeout_sec=0.01)
    lean.close()
    assert rclpy_private.take_sigint_guard_condition(lean.executor) is None
    with sigint_gc.handle:                       # still valid, and still in rclpy's list: registering it again
        with pytest.raises(ValueError, match="already registered"):
            _rclpy.register_sigint_guard_condition(sigint_gc.handle)


SIGINT_AT_SHUTDOWN = """
import os, signal, sys
import rclpy
from rclpy.node import Node
from pvq_nodes.ros.lean_executor import LeanExecutor
rclpy.init()
executor = LeanExecutor()
node = Node("sigint_race")
executor.add_node(node)
try:
    os.kill(os.getpid(), signal.SIGINT)       # rclpy's deferred thread triggers while this thread shuts down
    executor.spin_once(timeout_sec=1.0)
    executor.spin_once(timeout_sec=1.0)
except KeyboardInterrupt:
    pass
executor.shutdown()
node.destroy_node()
rclpy.shutdown()
"""


@pytest.mark.slow
def test_processes_stopped_by_sigint_at_once_end_cleanly(ros_domain):
    """The race itself, in 60 processes (before the fix about 2 in 100 ended by SIGSEGV)."""
    import subprocess
    import sys

    codes = [subprocess.run([sys.executable, "-c", SIGINT_AT_SHUTDOWN], env=ros_domain, capture_output=True,
                            timeout=60).returncode for _ in range(60)]
    assert codes == [0] * 60, [c for c in codes if c]
