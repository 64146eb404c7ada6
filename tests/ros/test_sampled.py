"""SampledInputs (pvq_nodes.ros.sampled): subscriptions the executor leaves alone, read on demand.

In one process, two contexts of the test's domain: a writer and a reader node. The reader's executor spins
while samples arrive and must not call the callback; ``read`` then hands over every held sample, oldest first,
with its MessageInfo where the callback takes it, and counts them per key.
"""

from __future__ import annotations

import contextlib
import time
from typing import Iterator

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Int32  # noqa: E402

from pvq_nodes.ros.qos import POLLED_TELEMETRY_QOS, TELEMETRY_QOS, lean_subscription_events  # noqa: E402
from pvq_nodes.ros.sampled import SampledInputs  # noqa: E402
from tests.ros.bench_node import BenchNode  # noqa: E402

pytestmark = pytest.mark.ros


@contextlib.contextmanager
def writer_and_reader(ros_domain: dict[str, str], prefix: str) -> Iterator[tuple[BenchNode, BenchNode]]:
    """A writer and a reader node (contexts of their own) in the test's domain, both closed at the end."""
    domain = int(ros_domain["ROS_DOMAIN_ID"])
    writer = BenchNode(f"{prefix}_writer", domain)
    reader = BenchNode(f"{prefix}_reader", domain)
    try:
        yield writer, reader
    finally:
        reader.close()
        writer.close()


QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)


def test_sampled_subscriptions_are_read_on_demand_only(ros_domain):
    with writer_and_reader(ros_domain, "_sampled") as (writer, reader):
        pub_a = writer.node.create_publisher(Int32, "/sampled/a", QOS)
        pub_b = writer.node.create_publisher(Int32, "/sampled/b", QOS)
        sampled = SampledInputs(reader.node)
        got_a: list[int] = []
        got_b: list[tuple[int, int]] = []
        sampled.subscribe("a", Int32, "/sampled/a", lambda msg: got_a.append(msg.data), QOS)
        sampled.subscribe("b", Int32, "/sampled/b", lambda msg, info: got_b.append(
            (msg.data, info["source_timestamp"])), QOS)
        assert sampled.keys == ["a", "b"]
        reader.spin_until(lambda: pub_a.get_subscription_count() and pub_b.get_subscription_count(), 20.0,
                          "the sampled readers to match")
        for k in range(7):
            pub_a.publish(Int32(data=k))
        pub_b.publish(Int32(data=42))
        end = time.monotonic() + 0.5
        while time.monotonic() < end:               # the executor runs; the samples must wait in the readers
            writer.executor.spin_once(timeout_sec=0.01)
            reader.executor.spin_once(timeout_sec=0.01)
        assert got_a == [] and got_b == []
        counts = sampled.read()
        assert counts == {"a": 5, "b": 1}            # depth 5 keeps the newest five of a's seven
        assert got_a == [2, 3, 4, 5, 6]
        assert got_b[0][0] == 42 and got_b[0][1] > 0
        assert sampled.read() == {"a": 0, "b": 0}


def test_a_subscription_with_event_handlers_or_another_group_is_refused(ros_domain):
    node = BenchNode("_sampled_refuse", int(ros_domain["ROS_DOMAIN_ID"]))
    try:
        sampled = SampledInputs(node.node)
        plain = node.node.create_subscription(Int32, "/sampled/c", lambda msg: None, QOS,
                                              event_callbacks=lean_subscription_events())
        with pytest.raises(ValueError, match="not in this SampledInputs' group"):
            sampled.adopt("c", plain)
        noisy = node.node.create_subscription(Int32, "/sampled/d", lambda msg: None, QOS,
                                              callback_group=sampled.group)
        with pytest.raises(ValueError, match="event handlers"):
            sampled.adopt("d", noisy)
    finally:
        node.close()


def test_a_polled_telemetry_reader_holds_the_newest_sample_only(ros_domain):
    """The dispatcher's at-tick readers (POLLED_TELEMETRY_QOS): a poll reads the present value, so of the samples
    written since the last read only the newest is taken and converted."""
    with writer_and_reader(ros_domain, "_polled") as (writer, reader):
        pub = writer.node.create_publisher(Int32, "/sampled/polled", TELEMETRY_QOS)
        sampled = SampledInputs(reader.node)
        got: list[int] = []
        sampled.subscribe("p", Int32, "/sampled/polled", lambda msg: got.append(msg.data), POLLED_TELEMETRY_QOS)
        reader.spin_until(pub.get_subscription_count, 20.0, "the polled reader to match")

        def publish_and_read() -> int:          # until both ends have matched (best-effort drops before)
            pub.publish(Int32(data=0))
            return sampled.read()["p"]

        reader.spin_until(publish_and_read, 20.0, "a sample in the polled reader")
        time.sleep(0.2)
        sampled.read()
        got.clear()
        for k in range(10, 15):
            pub.publish(Int32(data=k))
        time.sleep(0.2)                                 # best-effort, same host: all five delivered by then
        assert sampled.read() == {"p": 1} and got == [14]


def test_records_hand_over_decoded_samples_and_count_what_does_not_decode(ros_domain):
    """``records=True``: the sample is taken raw and decoded by pvq_nodes.ros.cdr; the callback gets a record
    with the message's values (and the MessageInfo); bytes that are no such message are counted, not handed on."""
    from pvq_msgs.msg import InverterTelemetry

    from pvq_nodes.ros.cdr import Record

    with writer_and_reader(ros_domain, "_records") as (writer, reader):
        pub = writer.node.create_publisher(InverterTelemetry, "/sampled/records", QOS)
        sampled = SampledInputs(reader.node)
        got: list[tuple[object, object]] = []
        sampled.subscribe("r", InverterTelemetry, "/sampled/records", lambda msg, info: got.append((msg, info)),
                          QOS, records=True)
        reader.spin_until(pub.get_subscription_count, 20.0, "the records reader to match")
        sent = InverterTelemetry(bus=12, p_mw=0.25, q_mvar=-0.01, v_pu=1.02, control_mode=3,
                                 last_rejection="forged: HMAC mismatch")
        sent.header.stamp.sec, sent.header.stamp.nanosec = 4, 250_000_000
        pub.publish(sent)
        pub.publish(b"\x00\x01\x00\x00\x01")             # raw bytes that are no InverterTelemetry
        counts: list[int] = []
        reader.spin_until(lambda: counts.append(sampled.read()["r"]) or sum(counts), 20.0,
                          "the samples in the reader")
        assert len(got) == 1 and isinstance(got[0][0], Record)
        record, info = got[0]
        assert (record.bus, record.p_mw, record.q_mvar, record.v_pu, record.control_mode) == (12, 0.25, -0.01,
                                                                                               1.02, 3)
        assert (record.header.stamp.sec, record.header.stamp.nanosec) == (4, 250_000_000)
        assert record.last_rejection == "forged: HMAC mismatch" and info["source_timestamp"] > 0
        reader.spin_until(lambda: counts.append(sampled.read()["r"]) or sampled.undecodable, 20.0,
                          "the undecodable sample to be counted")
        assert sampled.undecodable == 1 and "/sampled/records" in sampled.last_decode_error
        assert len(got) == 1 and sum(counts) == 1        # the undecodable sample is not counted as taken
