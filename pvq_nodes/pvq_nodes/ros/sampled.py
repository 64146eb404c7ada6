"""Sampled subscriptions: messages that wait in their DDS reader until the node reads them, SCADA-poll style.

A node that only needs the newest inputs at its own instants (the dispatcher at each dispatch tick) does not
have to wake up for every message. rclpy's executor rebuilds its wait set over every entity of the process on
every wake-up, so a dispatcher with a hundred telemetry subscriptions at 10 Hz spent most of a CPU core in the
executor, not in its own code (benchmarks/RESULTS.md, scale). The subscriptions made here are left out of the
executor's wait set; :meth:`SampledInputs.read` takes what each reader holds (up to its QoS depth, oldest
first) and calls the subscription's callback with it, inside the node's own callback, and says how many
samples each reader held, so that the node can supervise its links itself (a reader that held nothing for
longer than a deadline).

They must have no QoS event handlers (create them with
:func:`pvq_nodes.ros.qos.lean_subscription_events`): rclpy puts a subscription's event handlers in its
callback group, and a reader whose data wait untaken keeps waking a wait set that holds its events (Fast DDS
signals them through the reader's one status condition) -- measured: the process spun at 100 % of a core.

The group lends itself to nothing else: the executor asks the callback group whether an entity may run
(:meth:`rclpy.callback_groups.CallbackGroup.can_execute`), and for these subscriptions the answer is no, so
they are never added to a wait set. Taking a message is the call rclpy's own executor makes for a ready
subscription (``Subscription.handle.take_message``); the callback then receives the message (and its
``MessageInfo`` if it takes two arguments) exactly as from the executor -- or, for a subscription adopted with
``records=True``, the sample taken raw and decoded by :mod:`pvq_nodes.ros.cdr` into a record with the
message's attributes, 4-5x cheaper than rclpy's conversion through the message class (the dispatcher of a
1,000-bus feeder reads up to 140 telemetry samples at a tick).
"""

from __future__ import annotations

import inspect
from typing import Any, Callable

from rclpy.callback_groups import CallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.subscription import Subscription

from pvq_nodes.ros.cdr import CdrError, MessageCodec, codec_for
from pvq_nodes.ros.qos import lean_subscription_events


class _ReadOnDemand(CallbackGroup):
    """Callback group whose entities the executor never waits on."""

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        return None


class SampledInputs:
    """The sampled subscriptions of one node.

    ``group`` is the callback group to create them in (directly, or through a layer that creates the
    subscription, e.g. :meth:`pvq_nodes.ros.impaired.LinkFaultLayer.subscribe`); :meth:`adopt` registers each
    one under a key so that :meth:`read` takes its messages.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self.group: CallbackGroup = _ReadOnDemand()
        self._subscriptions: list[tuple[str, Subscription, bool, MessageCodec | None]] = []
        #: samples :meth:`read` took but could not decode (``records=True``), with the last one's error
        self.undecodable = 0
        self.last_decode_error = ""

    def adopt(self, key: str, subscription: Subscription, *, records: bool = False) -> Subscription:
        """Read ``subscription`` (created in :attr:`group`, without event handlers) in every :meth:`read`, its
        count reported under ``key``; returns it.

        ``records``: take its samples raw and hand the callback a :class:`pvq_nodes.ros.cdr.Record` (the
        message's attributes, not its class) instead of rclpy's message; a type the codec does not compile
        keeps rclpy's message. A sample that does not decode is counted in :attr:`undecodable`, not handed on and
        not in :meth:`read`'s count.

        :raises ValueError: the subscription is in another group, or has QoS event handlers."""
        if subscription.callback_group is not self.group:
            raise ValueError(f"subscription on {subscription.topic_name} is not in this SampledInputs' group")
        if getattr(subscription, "event_handlers", None):
            raise ValueError(f"subscription on {subscription.topic_name} has QoS event handlers; a sampled "
                             f"subscription must be created with lean_subscription_events()")
        codec = codec_for(subscription.msg_type) if records and not subscription.raw else None
        self._subscriptions.append((key, subscription, _wants_info(subscription.callback), codec))
        return subscription

    def subscribe(self, key: str, msg_type: Any, topic: str, callback: Callable[..., Any], qos: Any, *,
                  records: bool = False, **kwargs: Any) -> Subscription:
        """``node.create_subscription(...)`` in :attr:`group`, without event handlers, adopted under ``key``
        (``records`` as in :meth:`adopt`)."""
        kwargs.setdefault("event_callbacks", lean_subscription_events())
        return self.adopt(key, self._node.create_subscription(msg_type, topic, callback, qos,
                                                              callback_group=self.group, **kwargs),
                          records=records)

    @property
    def keys(self) -> list[str]:
        return [entry[0] for entry in self._subscriptions]

    def read(self) -> dict[str, int]:
        """Take every message the readers hold, oldest first per reader, and run the callbacks on them.

        Returns the number of messages taken under each key. A destroyed subscription is skipped."""
        counts: dict[str, int] = {}
        for key, subscription, wants_info, codec in self._subscriptions:
            taken = 0
            handle = subscription.handle
            raw = subscription.raw or codec is not None
            while True:
                try:
                    with handle:
                        pair = handle.take_message(subscription.msg_type, raw)
                except InvalidHandle:      # destroyed meanwhile
                    break
                if pair is None:
                    break
                msg = pair[0]
                if codec is not None:
                    try:
                        msg = codec.decode(msg)
                    except CdrError as exc:   # not counted as taken: a link of garbage only is a silent one
                        self.undecodable += 1
                        self.last_decode_error = f"{subscription.topic_name}: {exc}"
                        continue
                taken += 1
                if wants_info:
                    subscription.callback(msg, pair[1])
                else:
                    subscription.callback(msg)
            counts[key] = counts.get(key, 0) + taken
        return counts


def _wants_info(callback: Callable[..., Any]) -> bool:
    """Whether rclpy calls ``callback(msg, info)``: only if it cannot be called with the message alone (the rule
    of ``rclpy.subscription.Subscription.callback``)."""
    try:
        inspect.signature(callback).bind(object())
    except TypeError:
        return True
    return False
