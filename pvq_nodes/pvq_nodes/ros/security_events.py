"""The ROS side of security events: one ``/security/events`` writer per process, and a guard of its topics.

:func:`security_reporter` gives a node its :class:`SecurityReporter` (the node's
:class:`~pvq_nodes.core.security_events.EventBook`; the process' one writer, made by the first node that asks).
:meth:`SecurityReporter.guard` puts a topic under the process' :class:`WriterGuard`, which looks at the
topic's writers in the SCADA graph (a few topics per :data:`GUARD_PERIOD_S` of wall time; a topic this process
reads only when its reader's matched writers change, or every :data:`FULL_LOOK_EVERY`-th turn) and reports each
writer not of the expected nodes as ``extra_writer``; a second writer under an expected node's name only once
it has outlived :data:`GHOST_GRACE_S` (a restarted node's old writer stays in the graph until its lease ends),
one whose node is not known yet only after :data:`UNKNOWN_GRACE_S`.
Node names in the graph are not authenticated: a rogue named like the device is left to the tags. Details:
docs/security.md, "Security events".
"""

from __future__ import annotations

import time
from typing import Any, Collection

from pvq_msgs.msg import SecurityEvent as SecurityEventMsg
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node

from pvq_nodes.core.security_events import (KIND_EXTRA_WRITER, KIND_INCOMPATIBLE_WRITER, REPEAT_PERIOD_S, EventBook,
                                            SecurityEvent)

from . import topics
from .convert import NS_PER_S, ns_to_time_msg
from .qos import SECURITY_EVENTS_QOS

__all__ = ["FULL_LOOK_EVERY", "GHOST_GRACE_S", "GUARD_PERIOD_S", "SecurityReporter", "WriterGuard",
           "forget_reporter", "security_reporter"]

GUARD_PERIOD_S = 0.125        # wall time between two looks of the guard
#: topics looked at per look: a process of 140 devices has looked at all in 4.4 s, and a look (about 0.2 ms a
#: topic, benchmarks/RESULTS.md "security-guard") never holds a dispatch tick up for long
GUARD_BATCH = 4
#: rclpy's name of a writer whose node it does not know (yet): a ROS node's announcement may come after its
#: writers'; a writer still without a name this long after it was first seen (wall s) is reported
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
UNKNOWN_GRACE_S = 5.0
#: A second writer under an expected name is an intruder only once it is older than this (wall s): more than
#: twice the 10 s participant lease of pvq's DDS profiles (data/dds/), after which a dead process' writer is gone.
GHOST_GRACE_S = 25.0
#: A topic that a node of this process reads is looked at in full (the graph's writers of the topic: a walk over
#: every writer of the domain in rmw, about 1.5 ms on a SimBench MV run's graph) only when its reader's count of
#: matched writers changed, while a writer waits out a grace, and at every this-many-th turn otherwise (a
#: writer the reader cannot match is found then); a topic nobody here reads, at every turn.
FULL_LOOK_EVERY = 8

#: the process' writer and guard, per rclpy context (a group process has one context for all its nodes)
_SHARED: dict[int, "_ProcessEvents"] = {}


class _ProcessEvents:
    """The ``/security/events`` writer, the flush timer and the guard of one process (one context)."""

    def __init__(self, owner: Node) -> None:
        self.owner = owner
        self.publisher = owner.create_publisher(SecurityEventMsg, topics.SECURITY_EVENTS, SECURITY_EVENTS_QOS)
        self.reporters: list[SecurityReporter] = []
        self.guard = WriterGuard(owner, self)
        wall = RosClock(clock_type=ClockType.STEADY_TIME)
        self._timer = owner.create_timer(REPEAT_PERIOD_S, self.flush, clock=wall)

    def flush(self) -> None:
        now = time.monotonic()
        for reporter in self.reporters:
            for event in reporter.book.due(now):
                reporter.send(event)


class SecurityReporter:
    """A node's security events: counted in its book, the first of each kind and source sent at once, the
    rest by the process' timer with their running count."""

    def __init__(self, node: Node, shared: _ProcessEvents) -> None:
        self.node = node
        self.book = EventBook()
        self._shared = shared
        self._said: set[tuple[str, str]] = set()

    def report(self, kind: str, source: str, detail: str, *, count: int = 1, log: bool = True) -> None:
        """Count ``count`` events of ``kind`` about ``source``; send and (``log``) log the first of each."""
        now_s = self.node.get_clock().now().nanoseconds / NS_PER_S
        event = self.book.note(kind, source, detail, now_s=now_s, wall_s=time.monotonic(), count=count)
        if event is None:
            return
        self.send(event)
        if log and (kind, source) not in self._said:
            self._said.add((kind, source))
            self.node.get_logger().warning(f"security event {kind} ({source}): {detail} (further ones are "
                                           f"counted on {topics.SECURITY_EVENTS})")

    def unheard_writer(self, topic: str, event: Any) -> None:
        """A writer on the command or setpoint ``topic`` whose QoS the device's reader cannot take (rclpy's
        requested-incompatible-QoS ``event``): DDS never delivers what it writes, so it is an
        ``incompatible_writer`` event and an error in the log, not a silent fallback (docs/controllers.md)."""
        policy = getattr(event.last_policy_kind, "name", str(event.last_policy_kind))
        detail = (f"a writer on {topic} offers QoS this device cannot take ({policy}): nothing it writes is "
                  f"delivered; offer what the devices request (the qos of a run's controller.json, docs/controllers.md)")
        if (KIND_INCOMPATIBLE_WRITER, topic) not in self._said:
            self.node.get_logger().error(detail)
        self._said.add((KIND_INCOMPATIBLE_WRITER, topic))
        self.report(KIND_INCOMPATIBLE_WRITER, topic, detail, log=False)

    def send(self, event: SecurityEvent) -> None:
        msg = SecurityEventMsg(reporter=self.node.get_name(), kind=event.kind, source=event.source,
                               detail=event.detail, count=int(event.count), first_s=float(event.first_s))
        msg.header.stamp = ns_to_time_msg(int(round(event.last_s * NS_PER_S)))
        try:
            self._shared.publisher.publish(msg)
        except InvalidHandle:          # the writer's node was destroyed (the process is ending)
            pass

    def guard(self, topic: str, expected_nodes: Collection[str], *, graph: Node | None = None) -> None:
        """Report writers of ``topic`` that are not of ``expected_nodes`` (this node's own are), in the graph
        of ``graph`` (a node of the physics plane; default: this node's, the SCADA domain)."""
        own = {self.node.get_name()} | ({graph.get_name()} if graph is not None else set())
        self._shared.guard.add(topic, {*expected_nodes, *own}, self, graph=graph)


def security_reporter(node: Node) -> SecurityReporter:
    """The :class:`SecurityReporter` of ``node``, on its process' shared writer (made by the first node)."""
    key = id(node.context)
    shared = _SHARED.get(key)
    if shared is None or shared.owner.context is not node.context:
        shared = _SHARED[key] = _ProcessEvents(node)
    reporter = SecurityReporter(node, shared)
    shared.reporters.append(reporter)
    return reporter


def forget_reporter(node: Node) -> None:
    """Before ``node`` is destroyed: drop its reporters, and its process' writer if the node holds it (a node
    made afterwards in the same context makes a new one)."""
    for key, shared in list(_SHARED.items()):
        shared.reporters = [r for r in shared.reporters if r.node is not node]
        if shared.owner is node:
            _SHARED.pop(key)


class _Guarded:
    """One guarded topic and what the guard knows of it since its last full look."""

    def __init__(self, topic: str, expected: frozenset[str], reporter: SecurityReporter, graph: Node) -> None:
        self.topic, self.expected, self.reporter, self.graph = topic, expected, reporter, graph
        self.reader: Any = None           # a subscription of this process to the topic, once found
        self.matched = -1                 # its matched-writer count at the last full look (-1: no full look yet)
        self.turns = 0                    # turns since the last full look
        self.pending = False              # a writer seen at the last full look waits out a grace

    def local_reader(self) -> Any:
        """A subscription of the reporter's or the graph's node to the topic (None: none)."""
        if self.reader is None:
            for node in (self.reporter.node, self.graph):
                self.reader = next((s for s in node.subscriptions if s.topic_name == self.topic), None)
                if self.reader is not None:
                    break
        return self.reader


class WriterGuard:
    """Looks at the writers of guarded topics, round robin, and reports the unexpected ones once each."""

    def __init__(self, node: Node, shared: _ProcessEvents) -> None:
        self._node = node
        self._guarded: list[_Guarded] = []
        self._next = 0
        self._reported: set[tuple[str, bytes]] = set()
        self._first_seen: dict[bytes, float] = {}
        self._timer: Any = None
        self._shared = shared

    def add(self, topic: str, expected: Collection[str], reporter: SecurityReporter, *,
            graph: Node | None = None) -> None:
        self._guarded.append(_Guarded(topic, frozenset(expected), reporter, self._node if graph is None else graph))
        if self._timer is None:
            wall = RosClock(clock_type=ClockType.STEADY_TIME)
            self._timer = self._node.create_timer(GUARD_PERIOD_S, self.look, clock=wall)

    def look(self) -> None:
        """Look at the next :data:`GUARD_BATCH` guarded topics."""
        if not self._guarded:
            return
        now = time.monotonic()
        for _ in range(min(GUARD_BATCH, len(self._guarded))):
            entry = self._guarded[self._next % len(self._guarded)]
            self._next += 1
            matched = self._matched(entry)
            entry.turns += 1
            if (matched is not None and matched == entry.matched and not entry.pending
                    and entry.turns < FULL_LOOK_EVERY):
                continue
            entry.matched, entry.turns = -1 if matched is None else matched, 0
            entry.pending = self._look_at(entry.topic, entry.expected, entry.reporter, entry.graph, now)

    @staticmethod
    def _matched(entry: _Guarded) -> int | None:
        """The matched-writer count of the topic's local reader (None: no reader, or it was destroyed)."""
        reader = entry.local_reader()
        if reader is None:
            return None
        try:
            return reader.get_publisher_count()
        except InvalidHandle:
            entry.reader = None
            return None

    def _look_at(self, topic: str, expected: frozenset[str], reporter: SecurityReporter, graph: Node,
                 now: float) -> bool:
        """Report the unexpected writers of ``topic``; True if one of them still waits out a grace."""
        pending = False
        infos = graph.get_publishers_info_by_topic(topic)
        by_name: dict[str, list[Any]] = {}
        for info in infos:
            by_name.setdefault(info.node_name, []).append(info)
        for name, writers in by_name.items():
            if name in expected:
                if len(writers) <= 1:
                    continue
                # the owner's name twice: the writer seen first passes, the later ones are the second writers
                for info in writers:
                    self._first_seen.setdefault(bytes(info.endpoint_gid), now)
                writers = sorted(writers, key=lambda w: self._first_seen[bytes(w.endpoint_gid)])[1:]
            for info in writers:
                gid = bytes(info.endpoint_gid)
                if (topic, gid) in self._reported:
                    continue
                first = self._first_seen.setdefault(gid, now)
                if name in expected and now - first < GHOST_GRACE_S:
                    pending = True
                    continue           # maybe a restarted node's old writer, gone with its lease
                if name == UNKNOWN_NODE and now - first < UNKNOWN_GRACE_S:
                    pending = True
                    continue           # its node's announcement may still be on the way
                self._reported.add((topic, gid))
                who = (f"node {info.node_namespace.rstrip('/')}/{name}" if name and name != UNKNOWN_NODE else
                       "a writer of no known ROS node")
                if name in expected:
                    who = f"a second writer of node {name}"
                reporter.report(KIND_EXTRA_WRITER, topic, f"{who} writes {topic} (writers expected: "
                                                          f"{', '.join(sorted(expected))}; gid {gid[:16].hex()})")
        return pending
