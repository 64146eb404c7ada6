"""recorder_node: every topic of the pvq graph (or a chosen few) into an MCAP rosbag2 bag.

Topics are discovered every ``discovery_period_s`` on both planes (the physics plane's ``/clock``,
``/grid/state`` and ``/physics/...`` from the physics domain, everything else from the SCADA domain; the
lock-step grants are not recorded) and recorded raw (CDR untouched) with their receive time
and DDS source timestamp; ``flush_period_s`` bounds what a SIGKILL loses (the bag is then recovered by
:func:`pvq_nodes.ros.bag.recover_bag`). A topic that cannot be described is logged once and skipped.
Parameters are listed in docs/architecture.md; the design is in docs/bag.md.
"""

from __future__ import annotations

import functools
import sys
import time
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from pvq_nodes.ros import topics as pvq_topics
from pvq_nodes.ros.bag import BagError, BagWriter, cdr_leading_stamp_ns, leads_with_stamp, make_typestore
from pvq_nodes.ros.graph import GraphError, adapt_qos, expand_topic, message_class
from pvq_nodes.ros.node_main import NodeConfigError, run_node
from pvq_nodes.ros.params import declare_double, declare_int, declare_string, declare_string_array
from pvq_nodes.ros.physics_plane import declare_plane_parameters, forget_plane, physics_plane
from pvq_nodes.ros.qos import PHYSICS_INJECTIONS_DEPTH, lean_subscription_events

NODE_NAME = "recorder"
SUBSCRIPTION_DEPTH = 100  # keep-last queue of each recording subscription (bursts must not be dropped)

RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=SUBSCRIPTION_DEPTH,
                        reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
#: lock-step: a deep queue (reliable, as the writers are: each then waits for the recorder's acknowledgement)
LOCKSTEP_DEPTH = 1000
LOCKSTEP_RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=LOCKSTEP_DEPTH,
                                 reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
NOT_RECORDED = {pvq_topics.PHYSICS_STEP, pvq_topics.PHYSICS_STEP_ACK}
#: wall time between two wake-ups of a lock-step recorder's executor (s)
LOCKSTEP_WAKE_GAP_S = 0.02


def recording_qos(base: QoSProfile, topic: str, publishers: list[Any]) -> tuple[QoSProfile, list[str]]:
    """The recording subscription's profile for ``topic``: ``base`` adapted to the publishers
    (:func:`~pvq_nodes.ros.graph.adapt_qos`), with a queue of at least ``PHYSICS_INJECTIONS_DEPTH`` for
    ``/physics/injections``, which every device process writes (in real time once per device and step)."""
    qos, warnings = adapt_qos(base, publishers)
    if topic == pvq_topics.PHYSICS_INJECTIONS:
        qos.depth = max(qos.depth, PHYSICS_INJECTIONS_DEPTH)
    return qos, warnings


class RecorderNode(Node):
    """Discovers topics, subscribes raw with publisher-compatible QoS, writes every message to the bag."""

    def __init__(self, **node_kwargs: object) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self._bag: BagWriter | None = None
        output_dir = declare_string(self, "output_dir", "", "bag folder to create (must not exist)",
                                    allow_empty=False)
        topics = declare_string_array(self, "topics", "topics to record; empty = every topic discovered")
        expect = declare_string_array(self, "expect_topics", "lock-step: topics the recorder must record before "
                                      "it reports ready for t = 0 (empty = none)")
        self._injection_writers = declare_int(
            self, "expect_injection_writers", 0, "the processes writing /physics/injections: the topic counts as "
            "matched once that many are (0: one)", min_value=0, max_value=100_000)
        discovery_period_s = declare_double(
            self, "discovery_period_s", 0.5, "period of the search for new topics (steady clock)",
            min_value=0.01, max_value=60.0)
        self._sim_log_time = declare_string(
            self, "log_time", "receive", "the bag's log time: receive (each message's receive time, wall clock) or "
            "sim (the message's header stamp, or for a message without one this node's sim time when it took it)"
        ) == "sim"
        flush_period_s = declare_double(
            self, "flush_period_s", 1.0, "period of pushing buffered data to the file; 0 = only on close",
            min_value=0.0, max_value=3600.0)

        pace, domain = declare_plane_parameters(self)
        path = Path(output_dir).expanduser()
        if path.exists():
            raise NodeConfigError(f"parameter 'output_dir': {path} exists already; refusing to overwrite it",
                                  node_name=self.get_name())
        try:
            self._wanted = {expand_topic(self, t) for t in topics} or None
            self._expected = {expand_topic(self, t) for t in expect}
        except GraphError as exc:
            raise NodeConfigError(f"parameter 'topics': {exc}", node_name=self.get_name()) from None
        try:
            self._typestore = make_typestore()
            self._bag = BagWriter(path, self._typestore).open()
        except BagError as exc:
            raise NodeConfigError(f"parameter 'output_dir': {exc}", node_name=self.get_name()) from None

        self.physics = physics_plane(self, pace, domain)
        if self.physics.stepper is not None:       # lock-step: an observer, ready once it records its topics
            self.physics.stepper.add_node(self, ())
            self.physics.stepper.add_readiness(self.readiness)
        self._base_qos = LOCKSTEP_RECORD_QOS if self.physics.lockstep else RECORD_QOS
        # lock-step: the writers' acknowledgements come from the readers' DDS queues (1,000 samples deep), not
        # from this node's takes, so its executor may let messages gather (pvq_nodes.ros.lean_executor)
        self.wake_gap_s = LOCKSTEP_WAKE_GAP_S if self.physics.lockstep else 0.0
        self._subscriptions_by_topic: dict[str, object] = {}
        self._stamped: set[str] = set()   # topics whose messages lead with a header stamp (or are a Time)
        self._matched_reported: set[str] = set()
        self._skipped: dict[str, str] = {}
        self._write_errors = 0
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery_timer = self.create_timer(discovery_period_s, self.on_discovery, clock=steady)
        self._flush_timer = (self.create_timer(flush_period_s, self.on_flush, clock=steady)
                             if flush_period_s > 0 else None)
        self.get_logger().info(
            f"recording {'every topic' if self._wanted is None else ', '.join(sorted(self._wanted))} "
            f"to {path}")
        self.on_discovery()

    @property
    def bag_path(self) -> Path | None:
        return self._bag.path if self._bag is not None else None

    @property
    def recorded_topics(self) -> dict[str, str]:
        return self._bag.topics if self._bag is not None else {}

    def _skip(self, topic: str, reason: str) -> None:
        if self._skipped.get(topic) != reason:
            self._skipped[topic] = reason
            self.get_logger().error(f"not recording {topic}: {reason}")

    def on_discovery(self) -> None:
        """Subscribe to every wanted topic that appeared since the last search and has a publisher."""
        if self._bag is None or not self._bag.is_open:
            return
        self._report_matches()
        for node, topic, types in self._discovered():
            if topic in self._subscriptions_by_topic:
                continue
            if self._wanted is None:
                if topic_or_service_is_hidden(topic) or topic in NOT_RECORDED:
                    continue
            elif topic not in self._wanted:
                continue
            try:
                self._start_recording(node, topic, list(types))
            except Exception as exc:  # noqa: BLE001 - one bad topic must never stop the recording
                self._skip(topic, f"{type(exc).__name__}: {exc}")

    def _discovered(self) -> list[tuple[Node, str, list[str]]]:
        """``(node to subscribe with, topic, types)`` of every topic in the graph: physics-plane topics from
        the plane's node (their SCADA-domain copies are not recorded), the others from this node."""
        if not self.physics.separate:
            return [(self, topic, types) for topic, types in self.get_topic_names_and_types()]
        found = [(self.physics.node, topic, types) for topic, types in self.physics.node.get_topic_names_and_types()
                 if pvq_topics.on_physics_plane(topic)]
        found += [(self, topic, types) for topic, types in self.get_topic_names_and_types()
                  if not pvq_topics.on_physics_plane(topic)]
        return found

    def readiness(self) -> tuple[bool, str]:
        """Lock-step: ready once every wanted and expected topic is recorded from a matched publisher."""
        missing = sorted(t for t in (self._wanted or set()) | self._expected if t not in self._matched_reported)
        return (not missing), (f"recorder: {len(missing)} topic(s) not yet matched, e.g. {missing[0]}"
                               if missing else "")

    def _start_recording(self, node: Node, topic: str, types: list[str]) -> None:
        if len(types) != 1:
            self._skip(topic, f"it has {len(types)} types ({', '.join(types)})")
            return
        msgtype = types[0]
        # only subscribers so far (a plant's curve topic without Volt-VAR, say): its publishers' QoS are unknown;
        # look again next time. The count first: on a 190-node graph the endpoint infos of each such topic at
        # every search were a seventh of a lock-step recorder's busy samples (py-spy; the count costs a third)
        if node.count_publishers(topic) == 0:
            return
        publishers = list(node.get_publishers_info_by_topic(topic))
        if not publishers:
            return
        try:
            msg_class = message_class(msgtype)
        except GraphError as exc:
            self._skip(topic, str(exc))
            return
        try:
            local_hash = self._bag.type_hash(msgtype)
        except BagError as exc:
            self._skip(topic, str(exc))
            return
        remote_hashes = {str(p.topic_type_hash) for p in publishers}
        foreign = sorted(h for h in remote_hashes  # an unset hash (version 0, all zeros) is not compared
                         if h.startswith("RIHS01_") and set(h[len("RIHS01_"):]) != {"0"} and h != local_hash)
        if foreign:
            self._skip(topic, f"its publishers' type hash {foreign[0]} differs from the local definition of "
                              f"{msgtype} ({local_hash})")
            return
        qos, warnings = recording_qos(self._base_qos, topic, publishers)
        for warning in warnings:
            self.get_logger().warning(f"{topic}: {warning}")
        self._bag.add_topic(topic, msgtype, [p.qos_profile for p in publishers])
        if leads_with_stamp(self._typestore, msgtype):
            self._stamped.add(topic)
        self._subscriptions_by_topic[topic] = node.create_subscription(
            msg_class, topic, functools.partial(self.on_message, topic), qos, raw=True,
            event_callbacks=lean_subscription_events())
        self._report_matches()
        self._skipped.pop(topic, None)
        self.get_logger().info(
            f"recording {topic} [{msgtype}] ({qos.reliability.name.lower()}, {qos.durability.name.lower()})")

    def _report_matches(self) -> None:
        """Log ``matched <topic>`` once per topic when DDS has matched its subscription to a publisher, or for
        ``/physics/injections`` to ``expect_injection_writers`` of them: every device process writes it (the
        launcher waits for these lines before it starts the clock, so that nothing published from t = 0 on is
        missed). Polled from the discovery timer: a subscription's ``matched`` event callback, tried first,
        kept firing after a matched publisher's process was SIGKILLed and starved every other callback."""
        for topic, subscription in self._subscriptions_by_topic.items():
            needed = max(1, self._injection_writers) if topic == pvq_topics.PHYSICS_INJECTIONS else 1
            if topic not in self._matched_reported and subscription.get_publisher_count() >= needed:
                self._matched_reported.add(topic)
                self.get_logger().info(f"matched {topic}: {subscription.get_publisher_count()} publisher(s)")

    def on_message(self, topic: str, data: bytes, info: dict) -> None:
        """Write one raw message, stamped with its receive time and its source timestamp (wall clock, ns).

        With ``log_time`` sim the log time is the message's own stamp where it leads with one (a lock-step
        recorder is an observer: its clock may have moved on by the time it takes a message), else this node's
        sim time."""
        if self._bag is None or not self._bag.is_open:
            return
        timestamp_ns = int(info.get("received_timestamp") or 0) or time.time_ns()
        source_ns = int(info.get("source_timestamp") or 0) or None
        if self._sim_log_time:             # report.bag_log_time: sim (the DDS source time stays publish_time)
            source_ns = source_ns or timestamp_ns
            stamp_ns = cdr_leading_stamp_ns(data) if topic in self._stamped else None
            timestamp_ns = stamp_ns if stamp_ns is not None and stamp_ns >= 0 else self.get_clock().now().nanoseconds
        try:
            self._bag.write(topic, timestamp_ns, data, publish_time_ns=source_ns)
            if self._bag.message_count(topic) == 1:
                self.get_logger().info(f"first message on {topic}")
        except Exception as exc:  # noqa: BLE001 - a failing write is logged, the recording goes on
            self._write_errors += 1
            if self._write_errors <= 5:
                self.get_logger().error(f"cannot write a message of {topic}: {exc}")

    def on_flush(self) -> None:
        if self._bag is not None and self._bag.is_open:
            try:
                self._bag.flush()
            except Exception as exc:  # noqa: BLE001
                self.get_logger().warning(f"cannot flush {self._bag.path}: {exc}")

    def close(self) -> None:
        """Close the bag (writes the MCAP summary and metadata.yaml); idempotent."""
        bag, self._bag = self._bag, None
        if bag is None:
            return
        try:
            bag.close()
        finally:
            counts = bag.message_counts
            summary = f"closed {bag.path}: {sum(counts.values())} messages on {len(counts)} topics"
            if self.context.ok():
                self.get_logger().info(summary)
            else:  # after Ctrl-C the context is shut down and /rosout can no longer be published
                print(f"[{NODE_NAME}] {summary}", file=sys.stderr)

    def destroy_node(self) -> None:
        self.close()
        forget_plane(self)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    sys.exit(main())
