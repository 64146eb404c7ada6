"""A live bridge from the run's DDS domain to Foxglove, with foxglove-sdk's WebSocket server.

:class:`FoxgloveBridge` discovers the domain's topics as the recorder does, subscribes to each raw (best
effort: a viewer never holds a reliable writer back, in lock-step least of all) and logs every message,
CDR untouched, on a Foxglove channel of encoding ``cdr`` whose schema is the type's ``ros2msg`` definition, so
Foxglove decodes pvq's own messages. The log time is sim time: the message's header stamp (read from its CDR),
or for a message without one the node's sim time (``/clock``); the receive time with ``sim_time=False``. So plots
line up with the run, from its first message on (before this node has heard ``/clock``, its clock reads 0). Used by ``pvq foxglove``.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import foxglove
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from . import topics as pvq_topics
from .bag.typestore import cdr_leading_stamp_ns, leads_with_stamp, make_typestore
from .graph import GraphError, adapt_qos, message_class, sensor_data_qos
from .qos import lean_subscription_events

__all__ = ["FoxgloveBridge"]

#: topics a viewer has no use for (the lock-step protocol and the ROS internals)
SKIPPED = {pvq_topics.PHYSICS_STEP, pvq_topics.PHYSICS_STEP_ACK, "/parameter_events", "/rosout"}


class FoxgloveBridge:
    """Serves the topics of ``node``'s domain on ``ws://host:port``.

    :raises RuntimeError: the server cannot listen there (foxglove-sdk's error, e.g. the port is taken).
    """

    def __init__(self, node: Node, *, host: str = "127.0.0.1", port: int = 8765, sim_time: bool = True,
                 discovery_period_s: float = 0.5) -> None:
        self._node = node
        self._sim_time = sim_time
        self._typestore = make_typestore()
        self._server = foxglove.start_server(name="pvq", host=host, port=port)
        self.port = int(self._server.port)
        self.host = host
        self._channels: dict[str, Any] = {}
        self._subscriptions: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}
        self.messages = 0
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = node.create_timer(discovery_period_s, self.on_discovery, clock=steady)
        self.on_discovery()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    @property
    def topics(self) -> list[str]:
        """The topics bridged so far."""
        return sorted(self._channels)

    def on_discovery(self) -> None:
        """Bridge every topic that appeared since the last look and has a publisher (one bad topic is skipped,
        named in :attr:`skipped`, and never stops the others)."""
        for topic, types in self._node.get_topic_names_and_types():
            if topic in self._channels or topic in SKIPPED or topic in self.skipped:
                continue
            try:
                self._bridge(topic, list(types))
            except Exception as exc:  # noqa: BLE001 - a topic the bridge cannot take is skipped, not fatal
                self.skipped[topic] = f"{type(exc).__name__}: {exc}"

    def _bridge(self, topic: str, types: list[str]) -> None:
        if len(types) != 1:
            self.skipped[topic] = f"{len(types)} types ({', '.join(types)})"
            return
        publishers = list(self._node.get_publishers_info_by_topic(topic))
        if not publishers:
            return                               # its QoS are unknown until a publisher shows
        msgtype = types[0]
        try:
            msg_class = message_class(msgtype)
            definition, _ = self._typestore.generate_msgdef(msgtype)
        except (GraphError, KeyError, ValueError) as exc:
            self.skipped[topic] = str(exc)
            return
        schema = foxglove.Schema(name=msgtype, encoding="ros2msg", data=definition.encode())
        channel = foxglove.Channel(topic, schema=schema, message_encoding="cdr")
        qos, _ = adapt_qos(sensor_data_qos(), publishers)
        qos.reliability = ReliabilityPolicy.BEST_EFFORT      # matches every writer, holds none back
        qos.durability = DurabilityPolicy.VOLATILE
        stamped = leads_with_stamp(self._typestore, msgtype)
        self._subscriptions[topic] = self._node.create_subscription(
            msg_class, topic, functools.partial(self.on_message, channel, stamped), qos, raw=True,
            event_callbacks=lean_subscription_events())
        self._channels[topic] = channel

    def on_message(self, channel: Any, stamped: bool, data: bytes) -> None:
        if not self._sim_time:
            log_ns = time.time_ns()
        else:
            stamp_ns = cdr_leading_stamp_ns(data) if stamped else None
            log_ns = stamp_ns if stamp_ns is not None and stamp_ns >= 0 else self._node.get_clock().now().nanoseconds
        channel.log(bytes(data), log_time=int(log_ns))
        self.messages += 1

    def stop(self) -> None:
        for channel in self._channels.values():
            channel.close()
        self._server.stop()
