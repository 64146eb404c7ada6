"""Sampled subscriptions: messages that wait in their DDS reader until the node reads them, SCADA-poll style.

Subscriptions created in :attr:`SampledInputs.group` are never in the executor's wait set;
:meth:`SampledInputs.read` takes what each reader holds, oldest first, runs the callbacks (with records decoded
by :mod:`pvq_nodes.ros.cdr` for ``records=True``) and says how many samples each held, so the node supervises
its links itself. They must have no QoS event handlers (:func:`pvq_nodes.ros.qos.lean_subscription_events`).
Why and how: docs/msgpath.md ("Sampled subscriptions").
"""

from __future__ import annotations

import inspect
from typing import Any, Callable

from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from rclpy.subscription import Subscription

from pvq_nodes.ros.cdr import CdrError, MessageCodec, codec_for
from pvq_nodes.ros.qos import lean_subscription_events
from pvq_nodes.ros.rclpy_private import take_message_now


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
            raw = subscription.raw or codec is not None
            while True:
                pair = take_message_now(subscription, raw)
                if pair is None:           # none left (or destroyed meanwhile)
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
