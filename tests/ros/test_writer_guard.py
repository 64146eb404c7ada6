"""pvq_nodes.ros.security_events over real DDS: the guard reports another node's writer on a guarded topic once
and never the owner's; a flood of events goes out as one message at once and one a period later with the count;
a listener that joins late still gets them (transient local).

Three participants of the test's own domain in this process: the guarded node (its reporter and guard), the
topic's owner, and a rogue that writes the same topic; the owner's participant also listens to
``/security/events``.
"""

from __future__ import annotations

from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

from pvq_msgs.msg import SecurityEvent  # noqa: E402
from std_msgs.msg import Int32  # noqa: E402

from pvq_nodes.core.security_events import KIND_EXTRA_WRITER, KIND_TELEMETRY_REFUSED  # noqa: E402
from pvq_nodes.ros import topics  # noqa: E402
from pvq_nodes.ros.qos import SECURITY_EVENTS_QOS, STATE_QOS  # noqa: E402
from pvq_nodes.ros.security_events import FULL_LOOK_EVERY, GUARD_PERIOD_S, security_reporter  # noqa: E402
from tests.ros.bench_node import BenchNode  # noqa: E402

pytestmark = pytest.mark.ros

TOPIC = "/pvq_test/guarded"
TIMEOUT_S = 30.0


def spin_all(benches: list[BenchNode], condition: Any, what: str) -> Any:
    """Spin every bench's executor in turn until ``condition()`` is truthy (the first bench's wait fails the test
    after TIMEOUT_S)."""
    def step() -> Any:
        for bench in benches[1:]:
            bench.executor.spin_once(timeout_sec=0.0)
        return condition()
    return benches[0].spin_until(step, TIMEOUT_S, what)


@pytest.fixture
def trio(ros_domain):
    """The guarded node, the topic's owner (its writer made, listening to the events) and the rogue, their list,
    and the events the owner has seen; closed at teardown."""
    domain = int(ros_domain["ROS_DOMAIN_ID"])
    guarded, owner, rogue = BenchNode("guarded", domain), BenchNode("owner", domain), BenchNode("rogue_node", domain)
    benches = [guarded, owner, rogue]
    seen: list[SecurityEvent] = []
    try:
        owner.node.create_subscription(SecurityEvent, topics.SECURITY_EVENTS, seen.append, SECURITY_EVENTS_QOS)
        owner.node.create_publisher(Int32, TOPIC, STATE_QOS)
        yield guarded, rogue, benches, seen
    finally:
        for bench in benches:
            bench.close()


def test_the_guard_reports_a_rogue_writer_once_and_a_flood_is_counted(trio):
    guarded, rogue, benches, seen = trio
    reporter = security_reporter(guarded.node)
    reporter.guard(TOPIC, ["owner"])
    # the owner's writer is known to the guard, and looked at, before the rogue writes
    spin_all(benches, lambda: guarded.node.count_publishers(TOPIC) == 1, "the owner's writer in the graph")
    spin_all(benches, lambda: guarded.node.get_publishers_info_by_topic(TOPIC)[0].node_name == "owner",
             "the owner's node name in the graph")
    looks = [0]
    guard = reporter._shared.guard
    look = guard.look

    def counted_look() -> None:
        looks[0] += 1
        look()
    guard.look = counted_look                       # (the timer calls the bound method it was given)
    guard._timer.callback = counted_look
    spin_all(benches, lambda: looks[0] >= 3, "three looks of the guard")
    assert seen == []                                # the owner's writer is no event

    rogue.node.create_publisher(Int32, TOPIC, STATE_QOS)
    extra = spin_all(benches, lambda: [e for e in seen if e.kind == KIND_EXTRA_WRITER],
                     "the guard's extra_writer event")
    [event] = extra
    assert (event.reporter, event.source, event.count) == ("guarded", TOPIC, 1)
    assert event.detail.startswith(f"node /rogue_node writes {TOPIC} (writers expected: guarded, owner;"), \
        event.detail
    before = looks[0]
    spin_all(benches, lambda: looks[0] >= before + 10, "ten more looks")
    assert len([e for e in seen if e.kind == KIND_EXTRA_WRITER]) == 1        # once per writer

    for _ in range(100):
        reporter.report(KIND_TELEMETRY_REFUSED, "meter/bus4", "unauthenticated sample(s) refused", log=False)
    flood = spin_all(benches, lambda: [e.count for e in seen if e.kind == KIND_TELEMETRY_REFUSED][-1:] == [100]
                     and [e.count for e in seen if e.kind == KIND_TELEMETRY_REFUSED],
                     "the flood's running count")
    assert flood == [1, 100]                         # the first at once, the rest with its count

    late: list[SecurityEvent] = []
    rogue.node.create_subscription(SecurityEvent, topics.SECURITY_EVENTS, late.append, SECURITY_EVENTS_QOS)
    spin_all(benches, lambda: len(late) >= 3, "the earlier events at a late listener")
    assert {(e.kind, e.count) for e in late} == {(KIND_EXTRA_WRITER, 1), (KIND_TELEMETRY_REFUSED, 1),
                                                  (KIND_TELEMETRY_REFUSED, 100)}
    assert GUARD_PERIOD_S < 1.0


def test_a_topic_the_process_reads_is_looked_at_in_full_only_when_its_writers_change(trio):
    """The guarded node reads the topic: once the owner's writer is known, a turn of the guard asks the graph for
    the topic's writers only every FULL_LOOK_EVERY-th time, yet a rogue writer, which the reader matches, is
    reported at once."""
    guarded, rogue, benches, seen = trio
    reader = guarded.node.create_subscription(Int32, TOPIC, lambda _msg: None, STATE_QOS)
    reporter = security_reporter(guarded.node)
    spin_all(benches, lambda: reader.get_publisher_count() == 1, "the reader to match the owner")
    spin_all(benches, lambda: [i.node_name for i in guarded.node.get_publishers_info_by_topic(TOPIC)] == ["owner"],
             "the owner's node name in the graph")
    queries = [0]
    ask = guarded.node.get_publishers_info_by_topic

    def counted(topic: str) -> Any:
        queries[0] += 1
        return ask(topic)
    guarded.node.get_publishers_info_by_topic = counted      # the guard's graph is the guarded node
    reporter.guard(TOPIC, ["owner"])
    guard = reporter._shared.guard
    turns = [0]
    look = guard.look

    def counted_look() -> None:
        turns[0] += 1
        look()
    guard._timer.callback = counted_look
    spin_all(benches, lambda: turns[0] >= 2 * FULL_LOOK_EVERY + 1, "two rounds of the guard's turns")
    assert queries[0] == 3 and seen == []       # the first turn, then every FULL_LOOK_EVERY-th

    rogue.node.create_publisher(Int32, TOPIC, STATE_QOS)
    spin_all(benches, lambda: reader.get_publisher_count() == 2, "the reader to match the rogue")
    before = turns[0]
    [event] = spin_all(benches, lambda: [e for e in seen if e.kind == KIND_EXTRA_WRITER],
                       "the guard's extra_writer event")
    assert event.detail.startswith(f"node /rogue_node writes {TOPIC}"), event.detail
    assert turns[0] - before < FULL_LOOK_EVERY      # found before the periodic full look was due
