"""Topic and node discovery for the observation tools and the recorder (what ros2cli's API does).

Graph queries read the middleware's discovery cache, which DDS fills in its own threads: no spinning is
needed, but a participant that just started must wait for discovery. Every wait here is bounded by a timeout.
"""

from __future__ import annotations

import importlib
import os
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator, Sequence, TypeVar

import rclpy
from rclpy.context import Context
from rclpy.expand_topic_name import expand_topic_name
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSPresetProfiles, QoSProfile, ReliabilityPolicy
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden
from rclpy.validate_full_topic_name import validate_full_topic_name

from pvq_nodes.process.contract import use_pvq_profile
from pvq_nodes.process.leave import keeping_participants, note_participant_kept

QUERY_NODE_PREFIX = "_pvq_cli"
POLL_PERIOD_S = 0.02

T = TypeVar("T")


class GraphError(Exception):
    """A discovery query failed; the message names the topic or type."""


class TopicNotFoundError(GraphError):
    """No publisher/subscriber of the topic was discovered within the timeout."""


class TopicTypeError(GraphError):
    """The topic has more than one type, or its type cannot be imported."""


def query_node_name() -> str:
    """The (hidden) name of this process' short-lived query node."""
    return f"{QUERY_NODE_PREFIX}_{os.getpid()}"


@contextmanager
def query_node(*, use_sim_time: bool = False, name: str | None = None) -> Iterator[Node]:
    """A node in a context of its own, for one CLI invocation; destroyed and shut down on exit, or, in a process
    that will leave without DDS teardown (:func:`pvq_nodes.process.leave.keep_participants_to_the_end`: the
    ``pvq`` command), left alive for that.

    The context reads ``ROS_DOMAIN_ID`` from the environment (rcl's default), so the tools see the graph of
    the domain they are started in. Ctrl-C raises ``KeyboardInterrupt`` or ``ExternalShutdownException``
    inside spins, which the caller handles.
    """
    use_pvq_profile()
    context = Context()
    rclpy.init(args=[], context=context)
    node = None
    try:
        overrides = [Parameter("use_sim_time", value=True)] if use_sim_time else []
        node = Node(name or query_node_name(), context=context, start_parameter_services=False,
                    enable_rosout=False, parameter_overrides=overrides)
        yield node
    finally:
        if keeping_participants():
            note_participant_kept()
        else:
            if node is not None:
                node.destroy_node()
            context.try_shutdown()


def poll_until(predicate: Callable[[], T | None], timeout_s: float) -> T | None:
    """Call ``predicate`` every 20 ms until it returns something truthy or ``timeout_s`` passes."""
    deadline = time.monotonic() + max(0.0, timeout_s)
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            return None
        time.sleep(POLL_PERIOD_S)


def expand_topic(node: Node, topic: str) -> str:
    """The fully-qualified form of ``topic`` (``grid/state`` -> ``/grid/state``); raises GraphError."""
    try:
        expanded = expand_topic_name(topic, node.get_name(), node.get_namespace())
        validate_full_topic_name(expanded)
    except Exception as exc:  # noqa: BLE001 - rclpy raises ValueError or its own InvalidTopicNameException
        raise GraphError(f"invalid topic name {topic!r}: {exc}") from exc
    return expanded


def topic_names_and_types(node: Node, *, include_hidden: bool = False) -> list[tuple[str, list[str]]]:
    """Discovered topics, sorted by name, with their types."""
    found = node.get_topic_names_and_types()
    return sorted((name, list(types)) for name, types in found
                  if include_hidden or not topic_or_service_is_hidden(name))


#: A graph query reads the discovery cache until it has not changed for this long (wall s) ...
GRAPH_SETTLE_S = 1.0
#: ... but for no longer than this after the spin time.
GRAPH_SETTLE_LIMIT_S = 10.0


def settled(read: Callable[[], T], spin_time_s: float, *, settle_s: float = GRAPH_SETTLE_S,
            limit_s: float = GRAPH_SETTLE_LIMIT_S) -> T:
    """``read()`` of the discovery cache once it has settled: after ``spin_time_s``, until it returned the same
    for ``settle_s`` (or ``limit_s`` passed). Without a daemon a new participant learns the graph for a second
    or so: a single look after 0.5 s saw 0 to 5 of a run's 9 nodes."""
    time.sleep(max(0.0, spin_time_s))
    last = read()
    since = deadline = time.monotonic()
    deadline += limit_s
    while time.monotonic() < deadline and time.monotonic() - since < settle_s:
        time.sleep(0.05)
        now = read()
        if now != last:
            last, since = now, time.monotonic()
    return last


def collect_topics(node: Node, spin_time_s: float, *, include_hidden: bool = False
                   ) -> list[tuple[str, list[str]]]:
    """Topics discovered once discovery has settled (:func:`settled`)."""
    return settled(lambda: topic_names_and_types(node, include_hidden=include_hidden), spin_time_s)


def node_names(node: Node, *, include_hidden: bool = False) -> list[str]:
    """Fully-qualified names of the discovered nodes, sorted, without this process' query node."""
    own = node.get_fully_qualified_name()
    names = []
    for name, namespace in node.get_node_names_and_namespaces():
        full = f"{namespace.rstrip('/')}/{name}"
        if full == own or name.startswith(QUERY_NODE_PREFIX):
            continue
        if not include_hidden and name.startswith("_"):
            continue
        names.append(full)
    return sorted(names)


def collect_nodes(node: Node, spin_time_s: float, *, include_hidden: bool = False) -> list[str]:
    """Nodes discovered once discovery has settled (:func:`settled`)."""
    return settled(lambda: node_names(node, include_hidden=include_hidden), spin_time_s)


def topic_types(node: Node, topic: str) -> list[str]:
    """The types of ``topic`` in the current discovery cache (empty when unknown)."""
    for name, types in node.get_topic_names_and_types():
        if name == topic:
            return list(types)
    return []


def wait_for_topic_type(node: Node, topic: str, timeout_s: float) -> str:
    """Wait up to ``timeout_s`` for ``topic`` to be discovered and return its single type.

    Raises :class:`TopicNotFoundError` or :class:`TopicTypeError` (several types on one topic).
    """
    types = poll_until(lambda: topic_types(node, topic), timeout_s)
    if not types:
        raise TopicNotFoundError(f"topic {topic} not found within {timeout_s:g} s "
                                 f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})")
    if len(types) > 1:
        raise TopicTypeError(f"topic {topic} has more than one type: [{', '.join(types)}]")
    return types[0]


def wait_for_publishers(node: Node, topic: str, timeout_s: float) -> list:
    """The publishers' endpoint infos of ``topic``, waiting up to ``timeout_s`` for at least one."""
    return poll_until(lambda: list(node.get_publishers_info_by_topic(topic)), timeout_s) or []


def message_class(msgtype: str) -> type:
    """Import the rclpy message class of ``'pkg/msg/Type'`` (``'pkg/Type'`` accepted); raises TopicTypeError."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise TopicTypeError(f"invalid message type {msgtype!r}: expected 'package/msg/Type'")
    package, kind, name = parts
    try:
        module = importlib.import_module(f"{package}.{kind}")
        cls = getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise TopicTypeError(f"message type {msgtype} cannot be imported: {exc}") from exc
    if not hasattr(cls, "get_fields_and_field_types"):
        raise TopicTypeError(f"{msgtype} is not a message type")
    return cls


def copy_qos(profile: QoSProfile) -> QoSProfile:
    return QoSProfile(
        history=profile.history, depth=profile.depth, reliability=profile.reliability,
        durability=profile.durability, lifespan=profile.lifespan, deadline=profile.deadline,
        liveliness=profile.liveliness, liveliness_lease_duration=profile.liveliness_lease_duration,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def adapt_qos(base: QoSProfile, publishers: Sequence) -> tuple[QoSProfile, list[str]]:
    """``base`` with reliability and durability mirrored from the publishers, as ``ros2 topic echo`` does.

    Reliable only if every publisher is reliable, transient-local only if every one is; with no publisher
    the base profile is returned. Returns the profile and warnings for mixed publishers.
    """
    profile = copy_qos(base)
    warnings: list[str] = []
    if not publishers:
        return profile, warnings
    reliable = sum(1 for p in publishers if p.qos_profile.reliability == ReliabilityPolicy.RELIABLE)
    transient = sum(1 for p in publishers if p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL)
    if reliable == len(publishers):
        profile.reliability = ReliabilityPolicy.RELIABLE
    else:
        if reliable:
            warnings.append("Some, but not all, publishers are offering QoSReliabilityPolicy.RELIABLE. "
                            "Falling back to QoSReliabilityPolicy.BEST_EFFORT as it will connect to all "
                            "publishers")
        profile.reliability = ReliabilityPolicy.BEST_EFFORT
    if transient == len(publishers):
        profile.durability = DurabilityPolicy.TRANSIENT_LOCAL
    else:
        if transient:
            warnings.append("Some, but not all, publishers are offering "
                            "QoSDurabilityPolicy.TRANSIENT_LOCAL. Falling back to "
                            "QoSDurabilityPolicy.VOLATILE as it will connect to all publishers")
        profile.durability = DurabilityPolicy.VOLATILE
    return profile, warnings


def sensor_data_qos() -> QoSProfile:
    """The ``sensor_data`` preset (best effort, keep last 5, volatile): ros2 echo's starting point."""
    return copy_qos(QoSPresetProfiles.SENSOR_DATA.value)


class ServiceError(GraphError):
    """A service that is not there or did not answer in time (the message names it)."""


def call_service(node: Node, srv_type: Any, service: str, request: Any, timeout_s: float,
                 executor: Any = None) -> Any:
    """Call ``service`` once and return its response: wait up to ``timeout_s`` for the server, then as long
    again for the answer, spinning ``executor`` (a single-threaded one over ``node`` when None).

    :raises ServiceError: no server, or no answer, in time."""
    from rclpy.executors import SingleThreadedExecutor

    if executor is None:
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
    client = node.create_client(srv_type, service)
    try:
        ready = poll_until(lambda: (executor.spin_once(timeout_sec=0.02), client.service_is_ready())[1], timeout_s)
        if not ready:
            raise ServiceError(f"no {service} service within {timeout_s:g} s (ROS_DOMAIN_ID="
                               f"{os.environ.get('ROS_DOMAIN_ID', '0')}; is the run on this domain?)")
        future = client.call_async(request)
        if not poll_until(lambda: (executor.spin_once(timeout_sec=0.02), future.done())[1], timeout_s):
            raise ServiceError(f"{service} did not answer within {timeout_s:g} s")
        return future.result()
    finally:
        node.destroy_client(client)
