"""Feeds an :class:`~pvq_nodes.ros.hmi.view.HmiView` from the DDS domain, as any other subscriber would.

:class:`HmiBridge` looks for the topics the HMI shows every ``discovery_period_s`` (steady clock) and subscribes
to each once it has a publisher: best effort and volatile whatever the writers offer (a viewer never holds a
reliable writer back, in lock-step least of all), a deep keep-last queue so that bursts are not lost. Each
message goes into the view under the lock the server reads it with. A topic it cannot subscribe to is named in
:attr:`HmiBridge.skipped`, and the others go on.
"""

from __future__ import annotations

import functools
import threading
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..graph import GraphError, message_class
from ..qos import lean_subscription_events
from .view import HmiView, shown

__all__ = ["HmiBridge"]

VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


class HmiBridge:
    """Subscribes ``node`` to every topic :func:`~pvq_nodes.ros.hmi.view.shown` names, into ``view``."""

    def __init__(self, node: Node, view: HmiView, lock: threading.Lock, *, discovery_period_s: float = 0.5) -> None:
        self._node = node
        self._view = view
        self._lock = lock
        self._subscriptions: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = node.create_timer(discovery_period_s, self.on_discovery, clock=steady)
        self.on_discovery()

    @property
    def topics(self) -> list[str]:
        """The topics subscribed so far."""
        return sorted(self._subscriptions)

    def on_discovery(self) -> None:
        for topic, types in self._node.get_topic_names_and_types():
            if topic in self._subscriptions or topic in self.skipped or not shown(topic):
                continue
            if len(types) != 1:
                self.skipped[topic] = f"{len(types)} types ({', '.join(types)})"
                continue
            if not self._node.get_publishers_info_by_topic(topic):
                continue
            try:
                msg_class = message_class(types[0])
            except GraphError as exc:
                self.skipped[topic] = str(exc)
                continue
            self._subscriptions[topic] = self._node.create_subscription(
                msg_class, topic, functools.partial(self.on_message, topic), VIEW_QOS,
                event_callbacks=lean_subscription_events())

    def on_message(self, topic: str, msg: Any) -> None:
        with self._lock:
            self._view.take(topic, msg)
