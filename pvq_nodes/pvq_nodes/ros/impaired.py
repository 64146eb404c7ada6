"""The application-layer fault layer: a node's receiving subscriptions, impaired as the scenario says.

A node subscribes over a SCADA link through :meth:`LinkFaultLayer.subscribe`, naming the link and direction;
each delivered message is dropped or handed over (after a delay on the node's clock) as
:func:`pvq_nodes.core.faults.decide` says from the message's ``sequence`` field (a type without one is refused),
and the state of every impaired link is published on
``/faults/link_state``. Callbacks are called as rclpy would call them. :func:`declare_link_faults` reads the
``link_faults`` parameter, the same way for every node. A *covert* table (a delay attack's man in the middle,
docs/security.md "Attacks") is applied the same way but never published, counted or shown in :attr:`table`,
so nothing else of the node learns of it. Design: docs/msgpath.md ("The fault layer").
"""

from __future__ import annotations

import functools
import heapq
import inspect
import itertools
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from builtin_interfaces.msg import Time as TimeMsg
from pvq_msgs.msg import LinkState
from rclpy.callback_groups import CallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.subscription import Subscription

from pvq_nodes.core.faults import DIRECTIONS, FaultSpecError, LinkFaultTable, LinkImpairment, decide

from . import topics
from .params import config_error, declare_string
from .qos import LINK_STATE_QOS

__all__ = ["LinkFaultLayer", "declare_link_faults"]

_NS_PER_S = 1_000_000_000
_MIN_WAIT_NS = 100_000            # shortest timer period used for re-arming (0.1 ms)
_REPORT_PERIOD_NS = _NS_PER_S     # periodic reports at whole seconds of sim time
_SEQUENCE_TYPES = ("uint8", "uint16", "uint32", "uint64")   # what get_fields_and_field_types() calls them


@dataclass
class _LinkRecord:
    """Counts and last reported state of one impaired (link, direction)."""

    impairment: LinkImpairment
    delivered: int = 0
    dropped: int = 0
    last_delivery_mono_s: float | None = None   # time.monotonic() of the last message handed over
    reported: tuple[int, float, float, float] | None = None   # (state, loss, latency, jitter) last published
    covert: bool = False                         # an attack's: never published, no silence reported


def _takes_message_only(callback: Callable[..., Any]) -> bool:
    """rclpy's rule: a callback that binds one argument gets the message only."""
    try:
        inspect.signature(callback).bind(object())
        return True
    except TypeError:
        return False


def _require_sequence(msg_type: Any, topic: str) -> None:
    """Refuse a message type without an integer ``sequence`` field: the draws key on it (see the module)."""
    fields = getattr(msg_type, "get_fields_and_field_types", None)
    kind = fields().get("sequence") if callable(fields) else None
    if kind not in _SEQUENCE_TYPES:
        name = getattr(msg_type, "__name__", repr(msg_type))
        found = f"its 'sequence' is {kind}" if kind is not None else "it has no 'sequence' field"
        raise TypeError(f"{name} on {topic}: the fault layer needs an unsigned integer 'sequence' field to key its "
                        f"loss and jitter draws on, and {found}")


def _takes_two(callback: Callable[..., Any]) -> bool:
    try:
        inspect.signature(callback).bind(object(), object())
        return True
    except TypeError:
        return False


def declare_link_faults(node: Node, description: str, name: str = "link_faults") -> LinkFaultTable | None:
    """Declare the parameter ``name`` (``link_faults``: JSON of a :class:`~pvq_nodes.core.faults.LinkFaultTable`)
    and parse it; ``""`` = no faults (None).

    :raises NodeConfigError: not JSON or not a valid table, naming the parameter.
    """
    text = declare_string(node, name, "", description)
    try:
        return LinkFaultTable.from_json(text)
    except (FaultSpecError, TypeError, ValueError) as exc:
        raise config_error(node, name, str(exc)) from None


class LinkFaultLayer:
    """Impairs one node's receiving subscriptions by a :class:`~pvq_nodes.core.faults.LinkFaultTable`.

    :param node: the receiving node; its clock (sim time with ``use_sim_time``) times outages and delays.
    :param table: the impairments this node applies (``None`` or empty = none: plain subscriptions).
    :param covert: impairments applied as well, on (link, direction) pairs ``table`` has none for, but kept out
        of :attr:`table`, :meth:`counts`, :meth:`silent_s` and ``/faults/link_state``.
    """

    def __init__(self, node: Node, table: LinkFaultTable | None, covert: LinkFaultTable | None = None) -> None:
        self._node = node
        self._table = table if table is not None and table.links else None
        self._covert = covert if covert is not None and covert.links else None
        self._seed = table.seed if table is not None else 0
        self._records: dict[tuple[str, str], _LinkRecord] = {}
        self._queue: list[tuple[int, int, Callable[[], None], _LinkRecord]] = []
        self._arrivals = itertools.count()
        self._lock = threading.Lock()
        self._publisher = None
        self._timer = None
        self._boundaries_ns: list[int] = []
        self._next_report_ns = 0
        self._armed_for_ns: int | None = None

    # ----- public API ---------------------------------------------------------------------------------
    @property
    def table(self) -> LinkFaultTable | None:
        """The impairments in force (``None`` when there are none)."""
        return self._table

    def subscribe(self, msg_type: Any, topic: str, callback: Callable[..., Any], qos: Any, *, link: str,
                  direction: str, event_callbacks: SubscriptionEventCallbacks | None = None,
                  raw_info: bool = False, callback_group: CallbackGroup | None = None) -> Subscription:
        """``node.create_subscription(...)`` over ``link`` in ``direction``, impaired if the table says so.

        :param raw_info: call ``callback(msg, info)`` even if it also accepts one argument.
        :raises ValueError: ``direction`` not uplink/downlink.
        :raises TypeError: ``msg_type`` has no unsigned integer ``sequence`` field (whether or not the link is
            impaired); ``raw_info`` with a callback that cannot take two arguments; a coroutine callback on an
            impaired link.
        """
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
        _require_sequence(msg_type, topic)
        if raw_info and not _takes_two(callback):
            raise TypeError(f"raw_info=True but the callback for {topic} cannot take (msg, info)")
        impairment = self._table.impairment(link, direction) if self._table is not None else None
        covert = impairment is None and self._covert is not None
        if covert:
            impairment = self._covert.impairment(link, direction)
        if impairment is None:
            if raw_info and _takes_message_only(callback):
                user_callback = callback

                def callback(msg: Any, info: Any) -> None:   # noqa: F811  (force rclpy's two-argument form)
                    user_callback(msg, info)
            return self._node.create_subscription(msg_type, topic, callback, qos, event_callbacks=event_callbacks,
                                                  callback_group=callback_group)
        if inspect.iscoroutinefunction(callback):
            raise TypeError(f"coroutine callbacks are not supported on impaired subscriptions ({topic})")
        key = (link, direction)
        record = self._records.get(key)
        if record is None:
            record = self._records[key] = _LinkRecord(impairment, covert=covert)
            self._add_boundaries(impairment)
        wants_info = raw_info or not _takes_message_only(callback)
        handler = functools.partial(self._on_message, record, callback, wants_info)
        subscription = self._node.create_subscription(msg_type, topic, handler, qos,
                                                      event_callbacks=event_callbacks,
                                                      callback_group=callback_group)
        self._start()
        return subscription

    def counts(self, link: str, direction: str) -> tuple[int, int]:
        """``(delivered, dropped)`` so far on an impaired ``(link, direction)``; ``(0, 0)`` for any other
        (an unimpaired subscription is a plain one and is not counted)."""
        record = self._records.get((link, direction))
        return (record.delivered, record.dropped) if record is not None and not record.covert else (0, 0)

    def silent_s(self, link: str, direction: str, now_mono_s: float | None = None) -> float | None:
        """Wall seconds (``time.monotonic``) since the layer last handed a message of ``(link, direction)`` to
        its callback; ``None`` before the first one and for a pair that is not impaired (a plain subscription,
        which DDS's own deadline supervises)."""
        record = self._records.get((link, direction))
        if record is None or record.covert or record.last_delivery_mono_s is None:
            return None
        return (time.monotonic() if now_mono_s is None else now_mono_s) - record.last_delivery_mono_s

    @property
    def pending(self) -> int:
        """Messages held for later delivery."""
        return len(self._queue)

    # ----- receiving ------------------------------------------------------------------------------------
    def _on_message(self, record: _LinkRecord, callback: Callable[..., Any], wants_info: bool, msg: Any,
                    info: Any) -> None:
        """Decide on one message from DDS: drop, hand over now, or queue it for later."""
        now_ns = self._node.get_clock().now().nanoseconds
        decision = decide(record.impairment, self._seed, int(msg.sequence), now_ns / _NS_PER_S)
        if decision.drop:
            record.dropped += 1
            return
        if decision.delay_s <= 0.0:
            record.delivered += 1
            record.last_delivery_mono_s = time.monotonic()
            if wants_info:
                callback(msg, info)
            else:
                callback(msg)
            return
        deliver = functools.partial(callback, msg, info) if wants_info else functools.partial(callback, msg)
        release_ns = now_ns + max(1, round(decision.delay_s * _NS_PER_S))
        with self._lock:
            heapq.heappush(self._queue, (release_ns, next(self._arrivals), deliver, record))
            if self._armed_for_ns is None or release_ns < self._armed_for_ns:
                self._arm(now_ns, release_ns)

    # ----- the timer: releases, state changes, periodic reports ----------------------------------------
    def _start(self) -> None:
        """Create the report publisher and the timer at the first impaired subscription; tick soon."""
        if self._publisher is None:
            self._publisher = self._node.create_publisher(LinkState, topics.FAULTS_LINK_STATE, LINK_STATE_QOS)
            self._timer = self._node.create_timer(_MIN_WAIT_NS / _NS_PER_S, self._on_tick)
            self._armed_for_ns = 0
            return
        now_ns = self._node.get_clock().now().nanoseconds
        with self._lock:
            self._arm(now_ns, now_ns)      # report the new link at the next tick

    def _add_boundaries(self, impairment: LinkImpairment) -> None:
        times = set(self._boundaries_ns)
        times.update(round(t * _NS_PER_S) for t in impairment.boundaries_s())
        self._boundaries_ns = sorted(times)

    def _arm(self, now_ns: int, wake_ns: int) -> None:
        """Make the timer fire at the first clock time >= ``wake_ns`` (call with the lock held)."""
        self._armed_for_ns = wake_ns
        self._timer.timer_period_ns = max(_MIN_WAIT_NS, wake_ns - now_ns)
        self._timer.reset()

    def _on_tick(self) -> None:
        now_ns = self._node.get_clock().now().nanoseconds
        try:
            while True:
                with self._lock:
                    if not self._queue or self._queue[0][0] > now_ns:
                        break
                    _, _, deliver, record = heapq.heappop(self._queue)
                record.delivered += 1
                record.last_delivery_mono_s = time.monotonic()
                deliver()
            self._report(now_ns)
        finally:
            with self._lock:
                self._arm(now_ns, self._next_wake_ns(now_ns))

    def _next_wake_ns(self, now_ns: int) -> int:
        candidates = [self._next_report_ns]
        if self._queue:
            candidates.append(self._queue[0][0])
        boundary = next((t for t in self._boundaries_ns if t > now_ns), None)
        if boundary is not None:
            candidates.append(boundary)
        return max(now_ns + _MIN_WAIT_NS, min(candidates))

    def _report(self, now_ns: int) -> None:
        """Publish every link whose state changed, or all of them at a whole second."""
        periodic = now_ns >= self._next_report_ns
        if periodic:
            self._next_report_ns = (now_ns // _REPORT_PERIOD_NS + 1) * _REPORT_PERIOD_NS
        now_s = now_ns / _NS_PER_S
        stamp = TimeMsg(sec=now_ns // _NS_PER_S, nanosec=now_ns % _NS_PER_S)
        for (link, direction), record in self._records.items():
            if record.covert:
                continue
            loss_pct, latency_s, jitter_s = record.impairment.in_force_at(now_s)
            current = (record.impairment.state_at(now_s), loss_pct, latency_s, jitter_s)
            if not periodic and current == record.reported:
                continue
            record.reported = current
            msg = LinkState()
            msg.header.stamp = stamp
            msg.header.frame_id = self._node.get_name()
            msg.link = link
            msg.direction = direction
            msg.state = current[0]
            msg.loss_pct = float(loss_pct)
            msg.latency_s = float(latency_s)
            msg.jitter_s = float(jitter_s)
            msg.delivered = record.delivered
            msg.dropped = record.dropped
            self._publisher.publish(msg)
